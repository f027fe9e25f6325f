"""Root (pelvis) displacement from the support leg: the paper's method, a signed version, and
3-D forward kinematics anchored on the stance foot.

Inputs are the world orientations of the seven segments ``q_world_segment (T, 7, 4)``
(``PLACEMENTS`` order), a :class:`~jaxmocap.Skeleton`, and per-foot stance ``(T, 2)``
``[left, right]`` (bool, or probabilities in ``[0, 1]`` for the differentiable variants).

(a) :func:`paper_displacement` — Gong & Ding Eq. 12–15 as printed: the support leg's thigh and
    shank vector plane angles ``δ`` (Eq. 12, unsigned, from the vertical), the horizontal step
    ``S_root = L_thigh Δ(sin δ_hip) + L_shank Δ(sin δ_knee)`` over ``t → t+Δt``
    (Eq. 13–14) and ``S_{x,y}(t+Δt) = S(t) + S_root (cos ψ, sin ψ)`` with ψ the pelvis heading
    (Eq. 15). Because ``sin(arccos(·)) ≥ 0``, a leg that passes the vertical during stance (every
    normal step does) contributes ``+`` before and ``−`` after mid-stance: the printed increments
    largely cancel. ``mode="abs"`` is the charitable reading (sum of ``|S_root|``), which only
    works when the walker never steps backwards or sideways. Both are kept to measure the defect.
(b) :func:`signed_displacement` — the same support-leg geometry with the *signed* sagittal-plane
    angles (:func:`~jaxmocap.vector_plane_angles_signed`): the pelvis moves by
    ``−Δ(L_thigh sin δ_s,thigh + L_shank sin δ_s,shank)`` along the heading, which is the exact
    horizontal kinematics of a planar leg pivoting on the ankle.
(c) :func:`fk_displacement` — full 3-D forward kinematics from the stance foot: each candidate
    contact point (heel and toe of each foot) keeps a world anchor while it is in contact; the
    pelvis is the contact-weighted mean of ``anchor − chain(point)``, so the anchor hands over
    at every support change and from heel to toe as the foot rolls. With ``flat_ground`` the
    anchors of points in contact sit on the floor plane, so the pelvis height never drifts. The
    weights are smooth (stance probability × a soft-min over the points' heights), which makes
    the trajectory differentiable with respect to segment lengths, orientations and detector
    parameters; with 0/1 stance and ``contact_softness_m → 0`` it is the hard anchored chain.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from .._custom_types import Array, ArrayLike, Float, Int
from .._kinematics import forward_kinematics, vector_plane_angles, vector_plane_angles_signed
from .._rotations import quat_mul
from .._skeleton import Skeleton
from ..orientation._heading_ties import heading_of

__all__ = [
    "support_side",
    "chain_support",
    "apply_knee_zero",
    "fit_knee_zero",
    "paper_displacement",
    "signed_displacement",
    "FkTrajectory",
    "fk_displacement",
]


def _check(q: Array, stance: Array | None, fn: str) -> None:
    if q.ndim != 3 or q.shape[-2:] != (7, 4):
        raise ValueError(f"{fn}: q_world_segment must have shape (T, 7, 4), got {tuple(q.shape)}")
    if stance is not None and stance.shape != (q.shape[0], 2):
        raise ValueError(
            f"{fn}: stance must have shape ({q.shape[0]}, 2) [left, right], got "
            f"{tuple(stance.shape)}"
        )


def support_side(stance: ArrayLike, initial: int = 0) -> Int[Array, " time"]:
    """Support leg per sample (0 left, 1 right) from ``(T, 2)`` stance: the only foot in stance;
    in double support or flight, the previous support leg (the trailing leg keeps support until
    it lifts off)."""
    s = jnp.asarray(stance) > 0.5

    def step(prev, st):
        left_only = st[0] & ~st[1]
        right_only = st[1] & ~st[0]
        cur = jnp.where(left_only, 0, jnp.where(right_only, 1, prev))
        return cur, cur

    _, out = jax.lax.scan(step, jnp.asarray(initial, jnp.int32), s)
    return out


def chain_support(
    skeleton: Skeleton,
    q_world_segment: ArrayLike,
    stance: ArrayLike,
    sampling_rate_hz: float,
    *,
    lead_s: float = 0.2,
    still_mps: float = 0.1,
) -> Float[Array, "time 2"]:
    """Support foot from the chain's geometry: the hand-over happens at touch-down.

    In walking some foot always carries the body and its contact point does not move; the
    contact point rolls heel → sole → toe with the foot's pitch (the lower of heel and toe tip).
    The trailing foot carries the body, rolling on its toe, until the leading heel is down;
    from then until the trailing toe lifts off (double support) both contact points are still,
    and any hand-over in that window is exact. Zero-velocity detectors find foot-flat, which
    comes *after* the trailing toe has lifted: handing over there (:func:`support_side`) drags
    the pelvis with the lifting toe (about −2 % of the walked distance).

    Here the leading foot takes over at the first sample where its contact point is still
    *relative to the current support point*: the relative velocity of the two points comes
    from the chain alone (the time derivative of the segment orientations, which is far more
    accurate than the orientations' absolute error, and no foot height enters), and it is
    ``≈ 0`` exactly when both points are on the floor. The leading foot may take over only
    while it is, or within ``lead_s`` seconds will be, in zero-velocity ``stance`` (so a
    swing foot slowing down is never taken); if the current support foot has left stance
    while the other foot is in stance, the other foot takes over regardless (gait initiation,
    a missed touch-down). At each hand-over both feet are given for one sample (the landing
    point is anchored while the old support still places the pelvis), which
    :func:`fk_displacement` needs.

    Args:
        skeleton: segment lengths (heel, toe and ankle height of the feet).
        q_world_segment: ``(T, 7, 4)`` segment orientations.
        stance: ``(T, 2)`` zero-velocity stance ``[left, right]`` (bool or probability).
        sampling_rate_hz: sampling rate (Hz; static: converts ``lead_s`` to samples).
        lead_s: how long before its detected stance a foot may take over (s).
        still_mps: relative speed (m/s) below which the landing point counts as still.

    Returns:
        ``(T, 2)`` support ``[left, right]`` in ``{0, 1}`` (dtype of ``q_world_segment``),
        for the ``stance`` argument of :func:`fk_displacement`.
    """
    q = jnp.asarray(q_world_segment)
    st = jnp.asarray(stance) > 0.5
    _check(q, st, "chain_support")
    if not sampling_rate_hz > 0 or not lead_s >= 0 or not still_mps > 0:
        raise ValueError(
            f"chain_support: sampling_rate_hz > 0, lead_s >= 0 and still_mps > 0 needed, got "
            f"{sampling_rate_hz}, {lead_s}, {still_mps}"
        )
    dtype = q.dtype
    t = q.shape[0]
    pts = _contact_points(skeleton, q)  # (T, 2 feet, 2 points, 3), pelvis at 0
    prev = jnp.concatenate([pts[:1], pts[:-1]], axis=0)
    speed = _relative_speed(pts, prev, sampling_rate_hz)  # (T,)
    # gate[t] = stance somewhere in [t, t + n]: backward dilation of the stance by n samples
    n = int(round(lead_s * sampling_rate_hz))
    cs = jnp.concatenate([jnp.zeros((1, 2), jnp.int32), jnp.cumsum(st.astype(jnp.int32), 0)])
    hi = jnp.minimum(jnp.arange(t) + n + 1, t)
    gate = (cs[hi] - cs[:t]) > 0
    side0 = _first_side(pts)
    _, side = jax.lax.scan(_support_step(jnp.asarray(still_mps, dtype)), side0, (speed, gate, st))
    last = jnp.concatenate([side[:1], side[:-1]])
    feet = jnp.arange(2)[None, :]
    onehot = (feet == side[:, None]) | (feet == last[:, None])
    return onehot.astype(dtype)


def _contact_points(skeleton: Skeleton, q: Array) -> Array:
    """Heel and toe of both feet with the pelvis at the origin: ``(T, 2 feet, 2 points, 3)``."""
    rel = forward_kinematics(skeleton, q, jnp.zeros((q.shape[0], 3), q.dtype))
    return jnp.stack([rel.heel, rel.toe], axis=-2)


def _relative_speed(pts: Array, prev: Array, sampling_rate_hz: float) -> Array:
    """``(T,)`` speed (m/s) of one foot's contact point relative to the other's, from the
    contact points now (``pts``) and one sample before (``prev``); each foot's contact point is
    the lower of heel and toe now, taken at both times."""
    dtype = pts.dtype
    k = (pts[..., 1, 2] < pts[..., 0, 2]).astype(jnp.int32)  # (T, 2)
    sel = jax.nn.one_hot(k, 2, dtype=dtype)[..., None]  # (T, 2, 2, 1)
    now = jnp.sum(sel * pts, axis=-2)  # (T, 2, 3)
    before = jnp.sum(sel * prev, axis=-2)
    d = (now[:, 1] - now[:, 0]) - (before[:, 1] - before[:, 0])
    return jnp.sqrt(jnp.sum(d * d, axis=-1) + jnp.asarray(1e-30, dtype)) * sampling_rate_hz


def _first_side(pts: Array) -> Array:
    """The support foot at the first sample: the one with the lowest point (int32)."""
    z0 = jnp.min(pts[0, ..., 2], axis=-1)
    return jnp.argmin(z0).astype(jnp.int32)


def _support_step(thr: Array):
    """The causal hand-over of :func:`chain_support`: ``(side, (speed, gate, stance)) ->
    (side, side)``."""

    def step(side, x):
        v_t, g_t, s_t = x
        other = 1 - side
        take = (g_t[other] & (v_t < thr)) | (s_t[other] & ~s_t[side])
        new = jnp.where(take, other, side)
        return new, new

    return step


def chain_support_gate(stance, sampling_rate_hz: float, lead_s: float = 0.2):
    """``(T, 2)`` bool: stance somewhere in ``[t, t + n]``, ``n = round(lead_s · rate)``
    samples (NumPy; :func:`chain_support`'s look-ahead, exact integer arithmetic)."""
    import numpy as np

    st = np.asarray(stance) > 0.5
    t = st.shape[0]
    n = int(round(lead_s * sampling_rate_hz))
    cs = np.concatenate([np.zeros((1, 2), np.int64), np.cumsum(st.astype(np.int64), 0)])
    hi = np.minimum(np.arange(t) + n + 1, t)
    return (cs[hi] - cs[:t]) > 0


def chain_support_block(
    skeleton: Skeleton,
    q_ext: ArrayLike,
    stance: ArrayLike,
    gate: ArrayLike,
    side: ArrayLike,
    last: ArrayLike,
    sampling_rate_hz: float,
    still_mps: float = 0.1,
):
    """One time block of :func:`chain_support`, from the state the block before left.

    Args:
        skeleton: as in :func:`chain_support`.
        q_ext: ``(1 + K, 7, 4)``: the sample before the block (the first sample itself for
            the first block), then the block's ``K``.
        stance: ``(K, 2)`` stance of the block's samples.
        gate: ``(K, 2)`` the look-ahead of :func:`chain_support_gate` on the whole trial.
        side: int32, the support foot before the block (the first block: the foot with the
            lowest point at sample 0, :func:`chain_support_first_side`).
        last: int32, the support foot of the sample before the block, or ``-1`` for the first
            block.
        sampling_rate_hz, still_mps: as in :func:`chain_support`.

    Returns:
        ``(side, support)``: the ``(K,)`` int32 support foot and the ``(K, 2)`` support of
        :func:`chain_support` (dtype of ``q_ext``); consecutive blocks give the whole-array
        result.
    """
    q = jnp.asarray(q_ext)
    st = jnp.asarray(stance) > 0.5
    pts_ext = _contact_points(skeleton, q)
    speed = _relative_speed(pts_ext[1:], pts_ext[:-1], sampling_rate_hz)
    step = _support_step(jnp.asarray(still_mps, q.dtype))
    _, sides = jax.lax.scan(step, jnp.asarray(side, jnp.int32), (speed, jnp.asarray(gate), st))
    before = jnp.asarray(last, jnp.int32)
    before = jnp.where(before < 0, sides[0], before)
    prev = jnp.concatenate([before[None], sides[:-1]])
    feet = jnp.arange(2)[None, :]
    onehot = (feet == sides[:, None]) | (feet == prev[:, None])
    return sides, onehot.astype(q.dtype)


def chain_support_first_side(skeleton: Skeleton, q0: ArrayLike) -> Array:
    """The support foot :func:`chain_support` starts from, from ``(1, 7, 4)`` (int32)."""
    return _first_side(_contact_points(skeleton, jnp.asarray(q0)))


def apply_knee_zero(
    skeleton: Skeleton, q_world_segment: ArrayLike, kappa_rad: ArrayLike
) -> Float[Array, "time 7 4"]:
    """Re-zero the knees: flex each knee by ``kappa_rad`` in the standing reference pose.

    Thigh and shank are pitched about their own ``y`` (flexion) axis by ``+κ L_shank / L`` and
    ``−κ L_thigh / L`` (``L = L_thigh + L_shank``), so the hip stays above the ankle in the
    standing pose while the knee angle changes by ``κ``. ``q_world_segment`` is ``(T, 7, 4)``;
    ``kappa_rad`` a scalar or ``(2,)`` ``[left, right]``. Differentiable in both.
    """
    q = jnp.asarray(q_world_segment)
    dtype = q.dtype
    k = jnp.broadcast_to(jnp.asarray(kappa_rad, dtype), (2,))
    lt = jnp.asarray(skeleton.thigh_m, dtype)
    ls = jnp.asarray(skeleton.shank_m, dtype)
    ang = jnp.stack([k * ls / (lt + ls), -k * lt / (lt + ls)], -1)  # (2 sides, thigh/shank)
    zero = jnp.zeros_like(ang)
    qy = jnp.stack([jnp.cos(ang / 2), zero, jnp.sin(ang / 2), zero], -1)  # (2, 2, 4)
    idx = jnp.asarray([[1, 2], [4, 5]])
    seg = q[:, idx]  # (T, 2, 2, 4)
    return q.at[:, idx].set(quat_mul(seg, jnp.broadcast_to(qy[None], seg.shape)))


def fit_knee_zero(
    skeleton: Skeleton,
    q_world_segment: ArrayLike,
    support: ArrayLike,
    *,
    window: int = 4,
    iterations: int = 3,
    per_side: bool = False,
    valid: ArrayLike | None = None,
) -> Float[Array, "*sides"]:
    """Standing knee flexion ``κ`` (rad) from the floor: both contact points level in double
    support.

    A standing-pose alignment makes every segment's axis vertical in standing; people (and the
    simulator) stand with the knees flexed a few degrees, which pitches thigh and shank by
    opposite angles for the whole walk and lengthens the chain's steps (thigh +3.0°, shank
    −3.5° in a simulated walk: +2.1 % of the distance). Gravity in standing cannot see this
    (the hip stays above the ankle), but the floor can: from touch-down to the trailing toe's
    lift-off both feet's contact points are on the floor, so their heights from the chain must
    be equal. ``κ`` (applied by :func:`apply_knee_zero`, the same for both knees) is fitted by
    Gauss–Newton to those height differences over the first ``window`` samples of every
    hand-over (where :func:`chain_support` gives both feet).

    Args:
        skeleton: segment lengths.
        q_world_segment: ``(T, 7, 4)`` segment orientations.
        support: ``(T, 2)`` from :func:`chain_support`.
        window: samples after each hand-over used (double support lasts ~0.1 s).
        iterations: Gauss–Newton steps (static; the residual is nearly linear in ``κ``).
        valid: ``(T,)`` bool, the samples that exist (default all): a trial padded at the end
            to a bucket length fits the same ``κ`` as the unpadded one.

    Returns:
        ``κ`` (rad, scalar); 0 if there is no hand-over.
    """
    q = jnp.asarray(q_world_segment)
    sup = jnp.asarray(support)
    _check(q, sup, "fit_knee_zero")
    dtype = q.dtype
    t = q.shape[0]
    both = (jnp.sum(sup > 0.5, axis=-1) == 2).astype(dtype)
    cs = jnp.concatenate([jnp.zeros((1,), dtype), jnp.cumsum(both)])
    lo = jnp.maximum(jnp.arange(t) - window + 1, 0)
    w = ((cs[jnp.arange(t) + 1] - cs[lo]) > 0).astype(dtype)  # within `window` of a hand-over
    if valid is not None:
        w = w * jnp.asarray(valid, dtype)  # padding past the end never enters the fit

    def resid(kappa):
        rel = forward_kinematics(
            skeleton, apply_knee_zero(skeleton, q, kappa), jnp.zeros((t, 3), dtype)
        )
        z = jnp.minimum(rel.heel[..., 2], rel.toe[..., 2])
        return (z[:, 0] - z[:, 1]) * w

    if per_side:
        kappa = jnp.zeros((2,), dtype)
        for _ in range(iterations):
            r = resid(kappa)
            jac = jax.jacfwd(resid)(kappa)  # (T, 2)
            h = jac.T @ jac + jnp.asarray(1e-12, dtype) * jnp.eye(2, dtype=dtype)
            kappa = kappa - jnp.linalg.solve(h, jac.T @ r)
        return kappa
    kappa = jnp.zeros((), dtype)
    for _ in range(iterations):
        r, jv = jax.jvp(resid, (kappa,), (jnp.ones((), dtype),))
        kappa = kappa - jnp.sum(jv * r) / (jnp.sum(jv * jv) + jnp.asarray(1e-12, dtype))
    return kappa


def _integrate_planar(step_len: Array, heading: Array, start_xy: Array) -> Array:
    """``S(t+1) = S(t) + S_root(t) (cos ψ(t), sin ψ(t))`` → ``(T, 2)`` starting at ``start_xy``."""
    d = jnp.stack([step_len * jnp.cos(heading), step_len * jnp.sin(heading)], axis=-1)
    d = jnp.concatenate([jnp.zeros((1, 2), d.dtype), d[:-1]], axis=0)
    return start_xy[None, :] + jnp.cumsum(d, axis=0)


def _planar_heights(skeleton: Skeleton, q: Array, psi: Array | None) -> Array:
    """``(T, 2)`` horizontal offset ``L_thigh sin δ_thigh + L_shank sin δ_shank`` of each
    ankle: unsigned plane angles (``psi`` ``None``, the paper's), or signed ones along the
    heading ``psi`` ``(T,)``."""
    if psi is None:
        delta = vector_plane_angles(skeleton, q)  # (T, 2 sides, [thigh, shank])
    else:
        delta = vector_plane_angles_signed(skeleton, q, psi)  # (T, 2, 2)
    L = jnp.stack(
        [jnp.asarray(skeleton.thigh_m, q.dtype), jnp.asarray(skeleton.shank_m, q.dtype)], -1
    )
    return jnp.sum(jnp.broadcast_to(L, delta.shape) * jnp.sin(delta), axis=-1)


def paper_displacement(
    skeleton: Skeleton,
    q_world_segment: ArrayLike,
    stance: ArrayLike,
    *,
    mode: str = "printed",
    start_xy: ArrayLike | tuple[float, float] = (0.0, 0.0),
) -> Float[Array, "time 2"]:
    """Horizontal pelvis trajectory by the paper's Eq. 12–15 (see the module docstring).

    Args:
        skeleton: thigh and shank lengths are used (``L_thigh``, ``L_shank``; per side).
        q_world_segment: ``(T, 7, 4)``.
        stance: ``(T, 2)`` per-foot stance, selecting the support leg (:func:`support_side`).
        mode: ``"printed"`` (Eq. 13 literally) or ``"abs"`` (magnitudes of the increments).
        start_xy: initial horizontal position (m).

    Returns:
        ``(T, 2)`` east/north position of the root, m.
    """
    q = jnp.asarray(q_world_segment)
    st = jnp.asarray(stance)
    _check(q, st, "paper_displacement")
    if mode not in ("printed", "abs"):
        raise ValueError(f"paper_displacement: mode must be 'printed' or 'abs', got {mode!r}")
    h = _planar_heights(skeleton, q, None)  # (T, 2)
    side = support_side(st)
    inc = jnp.take_along_axis(h[1:] - h[:-1], side[1:, None], axis=1)[:, 0]
    inc = jnp.abs(inc) if mode == "abs" else inc
    inc = jnp.concatenate([inc, jnp.zeros((1,), q.dtype)])
    psi = heading_of(q[:, 0])
    return _integrate_planar(inc, psi, jnp.asarray(start_xy, q.dtype))


def signed_displacement(
    skeleton: Skeleton,
    q_world_segment: ArrayLike,
    stance: ArrayLike,
    *,
    start_xy: ArrayLike | tuple[float, float] = (0.0, 0.0),
) -> Float[Array, "time 2"]:
    """Horizontal pelvis trajectory from signed sagittal angles of the support leg.

    The horizontal offset of the support ankle ahead of the hip is
    ``h = L_thigh sin δ_s,thigh + L_shank sin δ_s,shank`` (signed angles, positive with the distal
    end ahead along the heading); with the ankle fixed the hip moves by ``−Δh``. Unlike
    :func:`paper_displacement` the sign survives the leg passing the vertical.

    Returns:
        ``(T, 2)`` east/north position, m.
    """
    q = jnp.asarray(q_world_segment)
    st = jnp.asarray(stance)
    _check(q, st, "signed_displacement")
    psi = heading_of(q[:, 0])
    h = _planar_heights(skeleton, q, psi)
    side = support_side(st)
    inc = -jnp.take_along_axis(h[1:] - h[:-1], side[1:, None], axis=1)[:, 0]
    inc = jnp.concatenate([inc, jnp.zeros((1,), q.dtype)])
    return _integrate_planar(inc, psi, jnp.asarray(start_xy, q.dtype))


class FkTrajectory(NamedTuple):
    """Result of :func:`fk_displacement`.

    Attributes:
        pelvis_m: ``(T, 3)`` world pelvis position (m).
        contact_weight: ``(T, 2, 2)`` weight of each candidate contact point
            ``[left, right] × [heel, toe]`` (sums to ≤ 1 per sample).
        anchors_m: ``(T, 2, 2, 3)`` the anchors of those points.
    """

    pelvis_m: Float[Array, "time 3"]
    contact_weight: Float[Array, "time 2 2"]
    anchors_m: Float[Array, "time 2 2 3"]


def fk_displacement(
    skeleton: Skeleton,
    q_world_segment: ArrayLike,
    stance: ArrayLike,
    *,
    contact_softness_m: float = 0.003,
    flat_ground: bool = True,
    floor_z_m: ArrayLike = 0.0,
    start_xy: ArrayLike | tuple[float, float] = (0.0, 0.0),
) -> FkTrajectory:
    """3-D pelvis trajectory from the stance foot through the leg chain (method (c)).

    Args:
        skeleton: segment lengths (traced; differentiable).
        q_world_segment: ``(T, 7, 4)`` segment orientations.
        stance: ``(T, 2)`` per-foot stance: bool, or probabilities in ``[0, 1]``.
        contact_softness_m: height difference (m) over which contact passes between heel and
            toe of the same foot (3 mm: the foot rolls from heel to toe; both count when flat).
        flat_ground: anchors of points in contact lie on the plane ``z = floor_z_m``
            (level walking); ``False`` for stairs and slopes (heights then come from the chain).
        floor_z_m: floor height (m).
        start_xy: horizontal position of the pelvis at the first sample (m).

    Returns:
        :class:`FkTrajectory`.
    """
    q = jnp.asarray(q_world_segment)
    p = jnp.clip(jnp.asarray(stance, dtype=q.dtype), 0.0, 1.0)
    _check(q, p, "fk_displacement")
    dtype = q.dtype
    pts, weight, hold = _fk_inputs(skeleton, q, p, contact_softness_m)
    carry0 = _fk_start(pts, hold, floor_z_m, start_xy)
    step = _fk_step(flat_ground, jnp.asarray(floor_z_m, dtype))
    _, (pelvis, anchors) = jax.lax.scan(step, carry0, (pts, weight, hold))
    return FkTrajectory(pelvis, weight, anchors)


def _fk_inputs(skeleton: Skeleton, q: Array, p: Array, contact_softness_m: float):
    """:func:`fk_displacement`'s per-sample inputs: contact points ``(T, 2, 2, 3)`` (pelvis at
    the origin), their weights and their hold flags ``(T, 2, 2)``."""
    dtype = q.dtype
    pts = _contact_points(skeleton, q)  # (T, 2 sides, 2 points, 3), pelvis at 0
    delta = jnp.asarray(contact_softness_m, dtype)
    # A point is in contact when it is the lower of heel/toe or within `delta` of it:
    # c = clip(1 + (z_other - z_self)/delta, 0, 1): exactly 1 for a flat foot (both points on
    # the floor), 0 once the point is `delta` above the other, linear in between.
    dz = pts[..., 1, 2] - pts[..., 0, 2]  # toe height minus heel height, (T, 2)
    c_heel = jnp.clip(1.0 + dz / delta, 0.0, 1.0)
    c_toe = jnp.clip(1.0 - dz / delta, 0.0, 1.0)
    within = jnp.stack([c_heel, c_toe], axis=-1)  # (T, 2, 2)
    # Anchors are held by the hard stance decision (a soft hold would leak a fraction of the
    # anchor every sample); the soft stance probability weights the points' pelvis predictions,
    # which is what carries the gradient with respect to detector parameters.
    hold = (p > 0.5).astype(dtype)[..., None] * within
    weight = p[..., None] * within
    return pts, weight, hold


def _fk_start(pts: Array, hold: Array, floor_z_m: ArrayLike, start_xy: ArrayLike):
    """The anchored chain's state before sample 0: ``(pelvis, anchors, hold)``."""
    dtype = pts.dtype
    floor = jnp.asarray(floor_z_m, dtype)
    # initial pelvis: horizontal start, height such that the lowest point touches the floor
    lowest = jnp.min(pts[0, ..., 2])
    start = jnp.asarray(start_xy, dtype)
    pelvis0 = jnp.stack([start[0], start[1], floor - lowest])
    anchors0 = pelvis0[None, None, :] + pts[0]
    return (pelvis0, anchors0, hold[0])


def _fk_step(flat_ground: bool, floor: Array):
    """The anchored chain's causal update ``(carry, (pts, weight, hold)) -> (carry, out)``."""
    eps = jnp.asarray(1e-9, floor.dtype)

    def step(carry, x):
        pelvis_prev, anchors_prev, hold_prev = carry
        pts_t, w_t, h_t = x
        # points held at t-1 and still held now have a fixed world anchor: they place the pelvis
        valid = hold_prev * h_t
        wv = w_t * valid
        pred = anchors_prev - pts_t  # pelvis implied by each point, (2, 2, 3)
        wsum = jnp.sum(wv) + eps
        pelvis = (jnp.sum(wv[..., None] * pred, axis=(0, 1)) + eps * pelvis_prev) / wsum
        # then every other point is re-anchored where it is now (a landing point starts here)
        keep = valid[..., None]
        anchors = keep * anchors_prev + (1.0 - keep) * (pelvis[None, None, :] + pts_t)
        if flat_ground:
            anchors = anchors.at[..., 2].set(h_t * floor + (1.0 - h_t) * anchors[..., 2])
        return (pelvis, anchors, h_t), (pelvis, anchors)

    return step


def chain_methods_start(
    skeleton: Skeleton,
    q0: ArrayLike,
    fk_stance0: ArrayLike,
    *,
    contact_softness_m: float = 0.003,
    floor_z_m: ArrayLike = 0.0,
    start_xy: ArrayLike | tuple[float, float] = (0.0, 0.0),
) -> dict[str, Any]:
    """The state of :func:`chain_methods_block` before the first sample, from the first
    sample's ``(1, 7, 4)`` orientations and ``(1, 2)`` stance of :func:`fk_displacement`."""
    q = jnp.asarray(q0)
    dtype = q.dtype
    p = jnp.clip(jnp.asarray(fk_stance0, dtype=dtype), 0.0, 1.0)
    pts, _, hold = _fk_inputs(skeleton, q, p, contact_softness_m)
    start = jnp.asarray(start_xy, dtype)
    fk = _fk_start(pts, hold, floor_z_m, start_xy)
    return {"fk": fk, "signed": start, "paper": start, "paper_abs": start}


def chain_methods_block(
    skeleton: Skeleton,
    state: dict[str, Any],
    q_ext: ArrayLike,
    fk_stance: ArrayLike,
    side_ext: ArrayLike,
    *,
    contact_softness_m: float = 0.003,
    flat_ground: bool = True,
    floor_z_m: ArrayLike = 0.0,
) -> tuple[dict[str, Any], dict[str, Array]]:
    """One time block of the chain methods: :func:`fk_displacement` (its pelvis),
    :func:`signed_displacement` and :func:`paper_displacement` (``"printed"`` and ``"abs"``).

    Args:
        skeleton: as in the methods.
        state: from :func:`chain_methods_start` or the block before.
        q_ext: ``(K + 1, 7, 4)``: the block's ``K`` samples, then the one after it (the
            planar methods' step at a sample reaches the next; past the trial's end, its last
            sample repeated).
        fk_stance: ``(K, 2)`` the anchored chain's stance of the block's samples.
        side_ext: ``(K + 1,)`` int32 support leg (:func:`support_side` of the planar methods'
            stance over the whole trial) of the samples of ``q_ext``.
        contact_softness_m, flat_ground, floor_z_m: as in :func:`fk_displacement`.

    Returns:
        ``(state, {"fk": (K, 3), "signed", "paper", "paper_abs": (K, 2)})``: consecutive blocks
        give the whole-array methods' trajectories (to the rounding of the running sums).
    """
    q_all = jnp.asarray(q_ext)
    dtype = q_all.dtype
    q = q_all[:-1]
    p = jnp.clip(jnp.asarray(fk_stance, dtype=dtype), 0.0, 1.0)
    pts, weight, hold = _fk_inputs(skeleton, q, p, contact_softness_m)
    step = _fk_step(flat_ground, jnp.asarray(floor_z_m, dtype))
    fk, (pelvis, _) = jax.lax.scan(step, state["fk"], (pts, weight, hold))
    side = jnp.asarray(side_ext)
    psi = heading_of(q_all[:, 0])  # (K + 1,)
    h_signed = _planar_heights(skeleton, q_all, psi)
    h_paper = _planar_heights(skeleton, q_all, None)

    def integrate(h, sign: float, absolute: bool, pos0):
        inc = jnp.take_along_axis(h[1:] - h[:-1], side[1:, None], axis=1)[:, 0]  # (K,)
        inc = sign * inc if sign != 1.0 else inc
        inc = jnp.abs(inc) if absolute else inc
        d = jnp.stack([inc * jnp.cos(psi[:-1]), inc * jnp.sin(psi[:-1])], axis=-1)
        d_before = jnp.concatenate([jnp.zeros((1, 2), d.dtype), d[:-1]], axis=0)
        pos = pos0[None, :] + jnp.cumsum(d_before, axis=0)
        return pos, pos[-1] + d[-1]

    signed, s_end = integrate(h_signed, -1.0, False, state["signed"])
    paper, p_end = integrate(h_paper, 1.0, False, state["paper"])
    paper_abs, a_end = integrate(h_paper, 1.0, True, state["paper_abs"])
    new = {"fk": fk, "signed": s_end, "paper": p_end, "paper_abs": a_end}
    return new, {"fk": pelvis, "signed": signed, "paper": paper, "paper_abs": paper_abs}
