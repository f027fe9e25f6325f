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

from typing import NamedTuple

import jax
import jax.numpy as jnp

from .._custom_types import Array, ArrayLike, Float, Int
from .._kinematics import forward_kinematics, vector_plane_angles, vector_plane_angles_signed
from .._rotations import quat_rotate
from .._skeleton import Skeleton

__all__ = [
    "pelvis_heading",
    "support_side",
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


def pelvis_heading(q_world_pelvis: ArrayLike) -> Float[Array, "*batch"]:
    """Heading ψ (rad) of the pelvis forward axis, counter-clockwise from east (+x)."""
    q = jnp.asarray(q_world_pelvis)
    fwd = quat_rotate(
        q, jnp.broadcast_to(jnp.asarray([1.0, 0.0, 0.0], q.dtype), q.shape[:-1] + (3,))
    )
    return jnp.arctan2(fwd[..., 1], fwd[..., 0])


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


def _integrate_planar(step_len: Array, heading: Array, start_xy: Array) -> Array:
    """``S(t+1) = S(t) + S_root(t) (cos ψ(t), sin ψ(t))`` → ``(T, 2)`` starting at ``start_xy``."""
    d = jnp.stack([step_len * jnp.cos(heading), step_len * jnp.sin(heading)], axis=-1)
    d = jnp.concatenate([jnp.zeros((1, 2), d.dtype), d[:-1]], axis=0)
    return start_xy[None, :] + jnp.cumsum(d, axis=0)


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
    delta = vector_plane_angles(skeleton, q)  # (T, 2 sides, [thigh, shank])
    L = jnp.stack(
        [jnp.asarray(skeleton.thigh_m, q.dtype), jnp.asarray(skeleton.shank_m, q.dtype)], -1
    )
    h = jnp.sum(jnp.broadcast_to(L, delta.shape) * jnp.sin(delta), axis=-1)  # (T, 2)
    side = support_side(st)
    inc = jnp.take_along_axis(h[1:] - h[:-1], side[1:, None], axis=1)[:, 0]
    inc = jnp.abs(inc) if mode == "abs" else inc
    inc = jnp.concatenate([inc, jnp.zeros((1,), q.dtype)])
    psi = pelvis_heading(q[:, 0])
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
    psi = pelvis_heading(q[:, 0])
    delta = vector_plane_angles_signed(skeleton, q, psi)  # (T, 2, 2)
    L = jnp.stack(
        [jnp.asarray(skeleton.thigh_m, q.dtype), jnp.asarray(skeleton.shank_m, q.dtype)], -1
    )
    h = jnp.sum(jnp.broadcast_to(L, delta.shape) * jnp.sin(delta), axis=-1)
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
    t = q.shape[0]
    rel = forward_kinematics(skeleton, q, jnp.zeros((t, 3), dtype))
    pts = jnp.stack([rel.heel, rel.toe], axis=-2)  # (T, 2 sides, 2 points, 3), pelvis at 0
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
    floor = jnp.asarray(floor_z_m, dtype)

    # initial pelvis: horizontal start, height such that the lowest point touches the floor
    lowest = jnp.min(pts[0, ..., 2])
    start = jnp.asarray(start_xy, dtype)
    pelvis0 = jnp.stack([start[0], start[1], floor - lowest])
    anchors0 = pelvis0[None, None, :] + pts[0]
    eps = jnp.asarray(1e-9, dtype)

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

    carry0 = (pelvis0, anchors0, hold[0])
    _, (pelvis, anchors) = jax.lax.scan(step, carry0, (pts, weight, hold))
    return FkTrajectory(pelvis, weight, anchors)
