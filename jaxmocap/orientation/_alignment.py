"""Sensor-to-segment alignment from a standing pose and walking, and heading ties between segments.

Convention (see :mod:`jaxmocap._conventions`): ``q_world_segment = q_world_sensor ⊗
q_sensor_segment``; segment frames in neutral standing have x forward, y left, z up. The columns
of ``R(q_sensor_segment)`` are the segment's axes written in sensor coordinates.

Method:

1. **Standing** (still, upright, given as a mask or found by :func:`detect_still`): each
   segment's z axis is vertical, so it is the direction of the mean specific force in that
   sensor's frame.
2. **Walking**: for thigh, shank and foot the medio-lateral axis y is the dominant rotation axis,
   the principal eigenvector of ``Σ ω ωᵀ`` (Seel, Raisch, Schauer, Sensors 14(4):6891, 2014,
   doi:10.3390/s140406891; Müller et al., "Alignment-free, self-calibrating elbow angles
   measurement using inertial sensors", IEEE JBHI 21(2), 2017, doi:10.1109/JBHI.2016.2639537).
   Its sign: in swing all three segments rotate fast about ``-y`` (y pointing left: thigh and
   shank swing forward, the foot turns from toe-down to toe-up), so ``y`` is chosen with
   ``E[(ω·y)³] < 0``. ``y`` is made orthogonal to ``z`` and ``x = y × z``.
3. **Pelvis**: x is the walking direction: the principal horizontal direction of the pelvis'
   own world-frame acceleration during walking (antero-posterior, at twice the stride frequency,
   uncorrelated with the medio-lateral sway), signed by the mean forward axis of the leg segments
   in the world (a 180° decision only, so a few degrees of heading disagreement between sensors
   do not matter).

:func:`tie_headings` (6-axis mode, or a magnetometer disturbed): every segment's heading is tied
to the pelvis heading through the chain: the heading of a segment relative to the pelvis varies
within a gait cycle but its mean over cycles stays constant while walking, so its slow change
(a moving average over ``window_s``) is gyroscope drift or magnetic disturbance and is removed.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from .._conventions import PLACEMENTS
from .._custom_types import Array, ArrayLike, Bool, Float
from .._rotations import matrix_to_quat, quat_canonical, quat_mul, quat_normalize
from ._common import quat_rotate_fast, quat_z, safe_atan2, wrap_pi

__all__ = [
    "AlignmentOut",
    "detect_still",
    "align_segments",
    "segment_orientations",
    "heading_of",
    "tie_headings",
]

_LEGS = ("thigh_l", "shank_l", "foot_l", "thigh_r", "shank_r", "foot_r")


class AlignmentOut(NamedTuple):
    """What :func:`align_segments` returns (placements in the order of ``placements``).

    Attributes:
        q_sensor_segment: ``(N, 4)`` mounting rotations, ``(w, x, y, z)``.
        heading_offset_rad: ``(N,)`` rotation about the world vertical applied to each sensor's
            world at standing so that all segments share the pelvis heading (0 for the pelvis):
            ``q_world_segment = R_z(offset) ⊗ q_world_sensor ⊗ q_sensor_segment``.
        axis_ratio: ``(N,)`` second over first eigenvalue of ``Σ ω ωᵀ`` while walking (legs;
            small = a clear hinge axis) or of the pelvis horizontal acceleration; ``nan`` where
            unused.
        ok: ``(N,)`` bool, the functional axis was well defined (``axis_ratio < 0.5``).
    """

    q_sensor_segment: Float[Array, "N 4"]
    heading_offset_rad: Float[Array, " N"]
    axis_ratio: Float[Array, " N"]
    ok: Bool[Array, " N"]


def _moving_mean(x: Array, n: int) -> Array:
    """Centered moving mean over ``n`` samples along axis 0 (edges: shorter windows)."""
    c = jnp.cumsum(jnp.concatenate([jnp.zeros_like(x[:1]), x], axis=0), axis=0)
    t = x.shape[0]
    i = jnp.arange(t)
    lo = jnp.clip(i - n // 2, 0, t)
    hi = jnp.clip(i + n - n // 2, 0, t)
    cnt = (hi - lo).astype(x.dtype).reshape((t,) + (1,) * (x.ndim - 1))
    return (c[hi] - c[lo]) / cnt


def detect_still(
    gyr: Float[ArrayLike, "T N 3"],
    acc: Float[ArrayLike, "T N 3"],
    rate_hz: float,
    *,
    window_s: float = 0.5,
    gyr_th_rad_s: float = 0.1,
    acc_th_m_s2: float = 0.4,
) -> Bool[Array, " T"]:
    """Samples where every sensor is still: windowed ``|ω|`` and ``|a - mean a|`` below thresholds.

    Args:
        gyr: ``(T, N, 3)`` rad/s; acc: ``(T, N, 3)`` m/s² (sensor frames, N sensors).
        rate_hz: sampling rate.
        window_s: moving window, s. gyr_th_rad_s, acc_th_m_s2: thresholds on the window RMS.

    Returns:
        ``(T,)`` bool mask.
    """
    gyr = jnp.asarray(gyr)
    acc = jnp.asarray(acc, gyr.dtype)
    if gyr.ndim != 3 or gyr.shape[-1] != 3 or acc.shape != gyr.shape:
        raise ValueError(
            f"detect_still: gyr and acc must be (T, N, 3) alike, got {gyr.shape}, {acc.shape}"
        )
    n = max(int(round(window_s * rate_hz)), 1)
    g2 = _moving_mean(jnp.sum(gyr * gyr, axis=-1), n)
    am = _moving_mean(acc, n)
    a2 = _moving_mean(jnp.sum((acc - am) ** 2, axis=-1), n)
    still = (g2 < gyr_th_rad_s**2) & (a2 < acc_th_m_s2**2)
    return jnp.all(still, axis=1)


def heading_of(q_world_segment: Float[ArrayLike, "... 4"]) -> Float[Array, "..."]:
    """Heading (rad, counter-clockwise from world +x) of a segment's forward (x) axis."""
    q = jnp.asarray(q_world_segment)
    x = quat_rotate_fast(
        q, jnp.broadcast_to(jnp.asarray([1.0, 0.0, 0.0], q.dtype), q.shape[:-1] + (3,))
    )
    return safe_atan2(x[..., 1], x[..., 0])


def _unit(v):
    return v / jnp.linalg.norm(v, axis=-1, keepdims=True)


def _principal(cov):
    w, v = jnp.linalg.eigh(cov)  # ascending
    return v[..., :, -1], w[..., -2] / w[..., -1]


def _frame(x_s, z_s):
    """Right-handed matrix with columns x, y = z × x, z, from z and an approximate x."""
    z = _unit(z_s)
    x = _unit(x_s - jnp.sum(x_s * z, -1, keepdims=True) * z)
    y = jnp.cross(z, x)
    return jnp.stack([x, y, z], axis=-1)


def _triad(u, v):
    """Orthonormal columns (u, v ⊥ u, u × v) from a primary and a secondary direction."""
    u = _unit(u)
    v = _unit(v - jnp.sum(v * u, -1, keepdims=True) * u)
    return jnp.stack([u, v, jnp.cross(u, v)], axis=-1)


def _two_vector(up_s, y_s, up_seg):
    """Rotation (segment → sensor coordinates) that maps ``up_seg`` to ``up_s`` exactly and
    the segment's y axis as close as possible to ``y_s``."""
    ey = jnp.broadcast_to(jnp.asarray([0.0, 1.0, 0.0], up_s.dtype), up_s.shape)
    return _triad(up_s, y_s) @ jnp.swapaxes(_triad(up_seg, ey), -1, -2)


@jax.jit
def _align(q_ws, acc, gyr, stand_w, walk_w, is_leg, pelvis_idx, up_seg, pelvis_from_legs, q_ref):
    """Core of :func:`align_segments` (all masks as weights; shapes (T, N, ...))."""
    dtype = acc.dtype
    sw = stand_w / jnp.sum(stand_w)
    ww = walk_w / jnp.sum(walk_w)
    # 1. z from standing
    z_s = _unit(jnp.einsum("t,tni->ni", sw, acc))  # (N, 3)
    # 2. y from the principal rotation axis while walking
    cov = jnp.einsum("t,tni,tnj->nij", ww, gyr, gyr)
    y_s, ratio_g = _principal(cov)
    proj = jnp.einsum("tni,ni->tn", gyr, y_s)
    skew = jnp.einsum("t,tn->n", ww, proj**3)
    y_s = jnp.where((skew > 0)[:, None], -y_s, y_s)
    r_leg = _two_vector(z_s, y_s, up_seg)  # (N, 3, 3)
    q_stand = quat_normalize(jnp.einsum("t,tnq->nq", sw, q_ws))
    # 3. pelvis: principal horizontal direction of its world acceleration while walking
    qp = q_ws[:, pelvis_idx]
    a_w = quat_rotate_fast(qp, acc[:, pelvis_idx])
    a_h = a_w[:, :2] - jnp.einsum("t,ti->i", ww, a_w[:, :2])[None]
    cov_p = jnp.einsum("t,ti,tj->ij", ww, a_h, a_h)
    ap, ratio_p = _principal(cov_p)
    # the legs' forward axes in a world whose heading all sensors share (9-axis), carried into
    # the pelvis' world through the pelvis' own two orientations at standing
    q_ref_stand = quat_normalize(jnp.einsum("t,tnq->nq", sw, q_ref))
    x_ref = quat_rotate_fast(q_ref_stand, r_leg[..., 0])
    d_heading = heading_of(q_stand[pelvis_idx]) - heading_of(q_ref_stand[pelvis_idx])
    x_ref = quat_rotate_fast(jnp.broadcast_to(quat_z(d_heading), q_ref_stand.shape), x_ref)
    legs_fwd = jnp.sum(jnp.where(is_leg[:, None], _unit(x_ref[:, :2]), 0.0), axis=0)
    ap = jnp.where(jnp.dot(ap, legs_fwd) < 0, -ap, ap)
    ap = jnp.where(pelvis_from_legs, _unit(legs_fwd), ap)
    x_pw = jnp.concatenate([ap, jnp.zeros(1, dtype)])
    x_ps = quat_rotate_fast(q_stand[pelvis_idx] * jnp.asarray([1.0, -1.0, -1.0, -1.0], dtype), x_pw)
    up_p = up_seg[pelvis_idx]
    r_pel = _frame(x_ps, z_s[pelvis_idx]) @ _frame(jnp.asarray([1.0, 0.0, 0.0], dtype), up_p).T
    r = jnp.where(is_leg[:, None, None], r_leg, r_pel[None])
    q_ss = quat_canonical(matrix_to_quat(r))
    # heading offsets: each segment's heading at standing made equal to the pelvis'
    q_seg = quat_mul(q_stand, q_ss)
    h = heading_of(q_seg)
    offset = wrap_pi(h[pelvis_idx] - h)
    ratio = jnp.where(is_leg, ratio_g, ratio_p)
    return q_ss, offset, ratio


def align_segments(
    q_world_sensor: Float[ArrayLike, "T N 4"],
    acc: Float[ArrayLike, "T N 3"],
    gyr: Float[ArrayLike, "T N 3"],
    standing: Bool[ArrayLike, " T"],
    walking: Bool[ArrayLike, " T"],
    placements: tuple[str, ...] = PLACEMENTS,
    *,
    standing_up: Float[ArrayLike, "N 3"] | None = None,
    pelvis_heading: str = "acceleration",
    q_heading_reference: Float[ArrayLike, "T N 4"] | None = None,
) -> AlignmentOut:
    """Sensor-to-segment rotations from a standing period and a walking period.

    Args:
        q_world_sensor: ``(T, N, 4)`` each sensor's orientation from a filter or the smoother
            (any heading per sensor; only used for the pelvis' walking direction and the
            heading offsets).
        acc: ``(T, N, 3)`` specific force, m/s², sensor frames.
        gyr: ``(T, N, 3)`` rad/s, sensor frames (bias-corrected if possible).
        standing: ``(T,)`` bool, still upright standing (e.g. from :func:`detect_still`).
        walking: ``(T,)`` bool, walking (at least a few strides).
        placements: names of the N sensors; must include ``"pelvis"`` and at least one leg
            segment.
        standing_up: ``(N, 3)`` the world vertical in each segment's frame during the standing
            period, for a calibration posture that is not neutral (e.g. knees slightly
            flexed: ``(sin θ, 0, cos θ)`` for a forward pitch θ of the segment's z axis);
            default ``(0, 0, 1)`` for all (every segment upright).
        pelvis_heading: ``"acceleration"`` (principal horizontal direction of the pelvis'
            acceleration, signed by the legs) or ``"legs"`` (the mean forward axis of the leg
            segments in the world; needs the sensors' headings to agree, i.e. 9-axis).
        q_heading_reference: ``(T, N, 4)`` orientations whose headings agree across sensors
            (a 9-axis filter), used only for the 180° sign of the pelvis' walking direction
            (and by ``pelvis_heading="legs"``) when ``q_world_sensor`` is 6-axis; default
            ``q_world_sensor``.

    Returns:
        :class:`AlignmentOut`. Raises ``ValueError`` if there is no standing sample, fewer than
        1 s of walking-like rotation (no hinge axis: "standing only"), or bad shapes.
    """
    q = jnp.asarray(q_world_sensor)
    acc = jnp.asarray(acc, q.dtype)
    gyr = jnp.asarray(gyr, q.dtype)
    t, n = acc.shape[:2]
    if q.shape != (t, n, 4) or gyr.shape != (t, n, 3) or acc.shape != (t, n, 3):
        raise ValueError(
            f"align_segments: expected q (T, N, 4), acc and gyr (T, N, 3); got {q.shape}, "
            f"{acc.shape}, {gyr.shape}"
        )
    if len(placements) != n:
        raise ValueError(f"align_segments: {len(placements)} placements for {n} sensors")
    if "pelvis" not in placements or not any(p in _LEGS for p in placements):
        raise ValueError("align_segments: needs 'pelvis' and at least one leg placement")
    unknown = [p for p in placements if p not in PLACEMENTS]
    if unknown:
        raise ValueError(f"align_segments: unknown placements {unknown}")
    standing = np.asarray(standing, bool)
    walking = np.asarray(walking, bool)
    if standing.shape != (t,) or walking.shape != (t,):
        raise ValueError(f"align_segments: standing and walking must be ({t},) masks")
    if not standing.any():
        raise ValueError("align_segments: no standing sample (standing mask is empty)")
    if not walking.any():
        raise ValueError("align_segments: no walking sample (walking mask is empty)")
    is_leg = np.array([p in _LEGS for p in placements])
    # a walk turns every leg segment well over 30 °/s RMS about its hinge axis
    g = np.asarray(gyr)[walking][:, is_leg]
    rms = np.sqrt(np.mean(np.sum(g * g, axis=-1), axis=0))
    if (rms < np.deg2rad(30.0)).any():
        bad = [p for p, r in zip(np.array(placements)[is_leg], rms) if r < np.deg2rad(30.0)]
        raise ValueError(
            "align_segments: no walking in the walking period (angular rate RMS below 30 °/s "
            f"for {bad}); the medio-lateral axes cannot be found from standing alone"
        )
    dtype = acc.dtype
    if pelvis_heading not in ("acceleration", "legs"):
        raise ValueError(
            f"align_segments: pelvis_heading must be 'acceleration' or 'legs', got "
            f"{pelvis_heading!r}"
        )
    if standing_up is None:
        up = jnp.zeros((n, 3), dtype).at[:, 2].set(1.0)
    else:
        up = jnp.asarray(standing_up, dtype)
        if up.shape != (n, 3) or not np.all(np.isfinite(np.asarray(up))):
            raise ValueError(f"align_segments: standing_up must be finite ({n}, 3)")
    q_ss, offset, ratio = _align(
        q,
        acc,
        gyr,
        jnp.asarray(standing, dtype),
        jnp.asarray(walking, dtype),
        jnp.asarray(is_leg),
        placements.index("pelvis"),
        up,
        pelvis_heading == "legs",
        q if q_heading_reference is None else jnp.asarray(q_heading_reference, dtype),
    )
    return AlignmentOut(q_ss, offset, ratio, ratio < 0.5)


def segment_orientations(
    q_world_sensor: Float[ArrayLike, "T N 4"],
    alignment: AlignmentOut,
    *,
    common_heading: bool = True,
) -> Float[Array, "T N 4"]:
    """``q_world_segment = R_z(offset) ⊗ q_world_sensor ⊗ q_sensor_segment`` for all sensors.

    ``common_heading=False`` keeps each sensor's own world heading (trust the magnetometers).
    """
    q = jnp.asarray(q_world_sensor)
    off = (
        alignment.heading_offset_rad
        if common_heading
        else jnp.zeros_like(alignment.heading_offset_rad)
    )
    qz = quat_z(off.astype(q.dtype))[None]
    return quat_canonical(
        quat_mul(quat_mul(jnp.broadcast_to(qz, q.shape), q), alignment.q_sensor_segment[None])
    )


def tie_headings(
    q_world_segment: Float[ArrayLike, "T N 4"],
    walking: Bool[ArrayLike, " T"],
    rate_hz: float,
    *,
    pelvis_index: int = 0,
    window_s: float = 4.0,
) -> tuple[Float[Array, "T N 4"], Float[Array, "T N"]]:
    """Remove slow heading drift of every segment relative to the pelvis (the kinematic chain).

    While walking, the heading of segment ``i`` relative to the pelvis, ``ψ_i(t)``, oscillates
    within each gait cycle about a constant mean (toe-out, hip rotation); the change of its
    moving mean (``window_s``, a few strides) since the start of walking is taken as drift and
    removed: ``ψ_i ← ψ_i − (MA[ψ_i](t) − MA[ψ_i](t_0))``, ``t_0`` half a window into walking
    (so that gait initiation is not the reference). Outside walking the last correction
    is held (before the first walking sample: none).

    Args:
        q_world_segment: ``(T, N, 4)`` segment orientations with a common heading at standing
            (e.g. from :func:`segment_orientations`).
        walking: ``(T,)`` bool walking mask.
        rate_hz: sampling rate, Hz.
        pelvis_index: index of the pelvis in N.
        window_s: moving-mean window, s (several strides).

    Returns:
        ``(q_world_segment_tied (T, N, 4), correction_rad (T, N))``.
    """
    q = jnp.asarray(q_world_segment)
    walking = np.asarray(walking, bool)
    if q.ndim != 3 or q.shape[-1] != 4 or walking.shape != q.shape[:1]:
        raise ValueError(f"tie_headings: expected q (T, N, 4) and walking (T,); got {q.shape}")
    if not walking.any():
        raise ValueError("tie_headings: walking mask is empty")
    n = max(int(round(window_s * rate_hz)), 1)
    return _tie(q, jnp.asarray(walking), pelvis_index, n)


def _tie(q, walking, pelvis_index, n):
    h = heading_of(q)  # (T, N)
    rel = wrap_pi(h - h[:, pelvis_index : pelvis_index + 1])
    # unwrap over time so that the moving mean does not average across ±π
    rel = jnp.asarray(np.unwrap(np.asarray(rel), axis=0))
    w = walking.astype(q.dtype)[:, None]
    # moving mean over walking samples only
    num = _moving_mean(rel * w, n)
    den = _moving_mean(jnp.broadcast_to(w, rel.shape), n)
    ma = num / jnp.maximum(den, 1e-12)
    # reference: the first full window inside walking (the gait-initiation steps at the very
    # start are not representative of the walking mean)
    w_np = np.asarray(walking)
    first = int(np.argmax(w_np))
    first = int(np.nonzero(w_np)[0][min(n // 2, int(w_np.sum()) - 1)])
    # hold the last walking value outside walking; none before walking starts
    idx = jnp.arange(q.shape[0])
    last_walk = jax.lax.cummax(jnp.where(walking, idx, -1), axis=0)
    held = jnp.where((last_walk >= 0)[:, None], ma[jnp.maximum(last_walk, 0)], ma[first][None])
    corr = held - ma[first][None]
    corr = corr.at[:, pelvis_index].set(0.0)
    qz = quat_z(-corr)
    return quat_canonical(quat_mul(qz, q)), corr
