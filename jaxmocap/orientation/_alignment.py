"""Sensor-to-segment alignment from a standing pose and walking, and heading ties between segments.

Convention (see :mod:`jaxmocap._conventions`): ``q_world_segment = q_world_sensor ⊗
q_sensor_segment``; segment frames in neutral standing have x forward, y left, z up. The columns
of ``R(q_sensor_segment)`` are the segment's axes written in sensor coordinates.

Method (every step orientation-free or drift-free, so 6-axis filters serve as well as 9-axis):

1. **Standing** (still, given as a mask or found by :func:`detect_still`): the mean specific
   force is each segment's vertical in its sensor (a long average); the mean angular rate is
   each gyroscope's bias, removed before the walking steps. With the default posture every
   segment's z axis is vertical; ``standing_up`` gives another (e.g. knees flexed).
2. **Knees as hinges**: thigh and shank share the knee's flexion axis, which is their y axis.
   It is fitted in both sensor frames from ``|ω_thigh × j_thigh| = |ω_shank × j_shank|``
   (Seel, Raisch & Schauer 2014, Sensors 14(4):6891, doi:10.3390/s140406891) by
   Levenberg–Marquardt (optimistix) with a Cauchy loss (soft-tissue transients), started from
   the principal rotation axis, the eigenvector of ``Σ ω ωᵀ`` (the start, and the foot's axis;
   Müller et al. 2017, IEEE JBHI 21(2), doi:10.1109/JBHI.2016.2639537). The principal axis
   alone is biased by the hip's rotation and adduction (1–4° on simulated walks).
   Sign: in swing all leg segments rotate fast about ``-y`` (thigh and shank swing forward,
   the foot turns from toe-down to toe-up), so ``y`` is chosen with ``E[(ω·y)³] < 0``.
3. **Long axes** (``long_axis="joint_centres"``): the thigh's z runs from the knee centre to
   the hip centre and the shank's from the ankle centre to the knee centre (the ISB long
   axes). The centres are fitted in each sensor frame from the constraint that the point two
   segments share has one acceleration, ``|a₁ + Γ₁ o₁| = |a₂ + Γ₂ o₂|`` (Seel et al. 2014),
   so no standing posture is assumed; z is made orthogonal to the hinge axis. Otherwise z is
   the standing vertical and y is made orthogonal to it.
4. **Pelvis**: x is the walking direction: the horizontal direction of the pelvis'
   acceleration (in the sensor's own horizontal frame, so heading drift does not enter) that is
   coherent with its vertical acceleration at step frequency; the stride frequency is the
   frequency at which the left and right legs' rates are in anti-phase. The sign: the pelvis
   moves forward in the first two strides (its integrated acceleration).

:func:`tie_headings` (6-axis mode, or a magnetometer disturbed): every segment's heading is tied
to the pelvis heading through the chain: the heading of a segment relative to the pelvis varies
within a gait cycle but its mean over cycles stays constant while walking, so its slow change
(a moving average over ``window_s``) is gyroscope drift or magnetic disturbance and is removed.

The steps live beside this module, one each: standing (:mod:`._standing`), hinge axes and joint
centres (:mod:`._joint_axes`), the walking direction (:mod:`._walking_direction`) and the
heading ties (:mod:`._heading_ties`); this module assembles them.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from .._conventions import PLACEMENTS
from .._custom_types import Array, ArrayLike, Bool, Float
from .._rotations import matrix_to_quat, quat_canonical, quat_mul, quat_normalize
from ._common import quat_rotate_fast, quat_z, unit, wrap_pi
from ._heading_ties import heading_of
from ._joint_axes import _centre_fit, _hinge_fit
from ._walking_direction import _forward_sign, _stride_frequency, _walking_direction

__all__ = ["AlignmentOut", "align_segments", "segment_orientations"]

_PELVIS_HEADINGS = ("coherence", "acceleration", "legs")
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
        ok: ``(N,)`` bool, the functional axis was well defined (``axis_ratio < 0.5``) and,
            for thighs and shanks, the knee-hinge fit converged.
        hinge_residual_rad_s: ``(N,)`` RMS over walking of ``|ω_thigh × j_thigh| −
            |ω_shank × j_shank|`` at the fitted knee axes (thighs and shanks; ``nan``
            elsewhere): how well the knee behaves as a hinge (soft tissue, noise).
    """

    q_sensor_segment: Float[Array, "N 4"]
    heading_offset_rad: Float[Array, " N"]
    axis_ratio: Float[Array, " N"]
    ok: Bool[Array, " N"]
    hinge_residual_rad_s: Float[Array, " N"] | None = None


def _principal(cov):
    w, v = jnp.linalg.eigh(cov)  # ascending
    return v[..., :, -1], w[..., -2] / w[..., -1]


def _frame(x_s, z_s):
    """Right-handed matrix with columns x, y = z × x, z, from z and an approximate x."""
    z = unit(z_s)
    x = unit(x_s - jnp.sum(x_s * z, -1, keepdims=True) * z)
    y = jnp.cross(z, x)
    return jnp.stack([x, y, z], axis=-1)


def _triad(u, v):
    """Orthonormal columns (u, v ⊥ u, u × v) from a primary and a secondary direction."""
    u = unit(u)
    v = unit(v - jnp.sum(v * u, -1, keepdims=True) * u)
    return jnp.stack([u, v, jnp.cross(u, v)], axis=-1)


def _two_vector(up_s, y_s, up_seg):
    """Rotation (segment → sensor coordinates) that maps ``up_seg`` to ``up_s`` exactly and
    the segment's y axis as close as possible to ``y_s``."""
    ey = jnp.broadcast_to(jnp.asarray([0.0, 1.0, 0.0], up_s.dtype), up_s.shape)
    return _triad(up_s, y_s) @ jnp.swapaxes(_triad(up_seg, ey), -1, -2)


# ---------------------------------------------------------------------------------------------
# hinge joint axes (Seel, Raisch & Schauer 2014)
# ---------------------------------------------------------------------------------------------


# ---------------------------------------------------------------------------------------------
# joint centres (Seel, Raisch & Schauer 2014) for the segments' long axes
# ---------------------------------------------------------------------------------------------


# ---------------------------------------------------------------------------------------------
# pelvis: walking direction
# ---------------------------------------------------------------------------------------------


@functools.partial(
    jax.jit, static_argnames=("pelvis_idx", "pairs", "options", "joints", "long_axes", "lr_pairs")
)
def _align(
    q_ws,
    acc,
    gyr,
    stand_w,
    walk_w,
    is_leg,
    up_seg,
    q_ref,
    hinge_scale,
    centre_scale,
    dt,
    n_valid=None,
    *,
    pelvis_idx,
    pairs,
    options,
    joints=(),
    long_axes=(),
    lr_pairs=(),
):
    """Core of :func:`align_segments` (masks as weights; shapes (T, N, ...)).

    ``pairs``: static ``((i_thigh, i_shank), ...)`` knee pairs fitted as hinges; ``options``:
    static ``(pelvis_heading, remove_gyro_bias)``; ``joints``: static ``((i_proximal,
    i_distal), ...)`` whose centres are fitted; ``long_axes``: static ``((i_segment, k_top,
    k_bottom), ...)``: the segment's z runs from the centre of ``joints[k_bottom]`` (where it
    is proximal) to that of ``joints[k_top]`` (where it is distal). ``n_valid``: traced int,
    the trial's samples are the first ``n_valid`` of ``T`` (padding has zero weight in the
    masks; the spectra and the angular accelerations' last sample are those of the trial);
    ``None``: all ``T``.
    """
    pelvis_heading, remove_bias = options
    dtype = acc.dtype
    sw = stand_w / jnp.sum(stand_w)
    ww = walk_w / jnp.sum(walk_w)
    if remove_bias:
        # still standing: the gyroscopes read their bias (long average, weighted by stillness)
        gyr = gyr - jnp.einsum("t,tni->ni", sw, gyr)[None]
    # 1. z from standing: long average of the specific force
    z_s = unit(jnp.einsum("t,tni->ni", sw, acc))  # (N, 3)
    # 2. y from the principal rotation axis while walking (start, and the foot's axis)
    cov = jnp.einsum("t,tni,tnj->nij", ww, gyr, gyr)
    y_pca, ratio_g = _principal(cov)
    y_s = y_pca
    n = acc.shape[1]
    hinge_rms = jnp.full((n,), jnp.nan, dtype)
    hinge_ok = jnp.ones((n,), bool)
    # knees: hinge axes common to thigh and shank (Seel et al. 2014) refine both y axes
    if pairs:
        # one solver vmapped over the knees (compiles once)
        i1 = np.array([p[0] for p in pairs])
        i2 = np.array([p[1] for p in pairs])
        j1, j2, rms, ok = jax.vmap(_hinge_fit, in_axes=(1, 1, None, 0, 0, None))(
            gyr[:, i1], gyr[:, i2], ww, y_pca[i1], y_pca[i2], hinge_scale
        )
        y_s = y_s.at[i1].set(j1).at[i2].set(j2)
        hinge_rms = hinge_rms.at[i1].set(rms).at[i2].set(rms)
        hinge_ok = hinge_ok.at[i1].set(ok).at[i2].set(ok)
    # sign: in swing all leg segments turn fast about -y (y points left)
    proj = jnp.einsum("tni,ni->tn", gyr, y_s)
    skew = jnp.einsum("t,tn->n", ww, proj**3)
    y_s = jnp.where((skew > 0)[:, None], -y_s, y_s)
    proj = jnp.where((skew > 0)[None], -proj, proj)
    r_leg = _two_vector(z_s, y_s, up_seg)  # (N, 3, 3)
    jc_ok = jnp.ones((n,), bool)
    if long_axes:
        # long axes through the joint centres: y (hinge) kept, z from the centres made ⊥ y
        dw = jnp.gradient(gyr, axis=0) / dt
        if n_valid is not None:  # the trial's last sample: one-sided, as without padding
            last = (gyr[n_valid - 1] - gyr[n_valid - 2]) / dt
            at_end = (jnp.arange(gyr.shape[0]) == n_valid - 1)[:, None, None]
            dw = jnp.where(at_end, last[None], dw)
        i1 = np.array([j[0] for j in joints])
        i2 = np.array([j[1] for j in joints])
        o1, o2, c_ok = jax.vmap(_centre_fit, in_axes=(1, 1, 1, 1, 1, 1, None, None))(
            acc[:, i1], gyr[:, i1], dw[:, i1], acc[:, i2], gyr[:, i2], dw[:, i2], ww, centre_scale
        )
        for i, k_top, k_bot in long_axes:
            v = o2[k_top] - o1[k_bot]
            r_i = _triad(y_s[i], v)  # columns y, z, y × z = x
            r_leg = r_leg.at[i].set(jnp.stack([r_i[:, 2], r_i[:, 0], r_i[:, 1]], axis=-1))
            jc_ok = jc_ok.at[i].set(c_ok[k_top] & c_ok[k_bot])
    q_stand = quat_normalize(jnp.einsum("t,tnq->nq", sw, q_ws))
    # 3. pelvis forward axis from walking
    qp = q_ws[:, pelvis_idx]
    if pelvis_heading == "coherence":
        # spectra and the start-from-rest integral need contiguous samples: the span from
        # the first to the last walking sample (a mask from a rate threshold has holes at
        # each reversal of the legs; the direction is taken in the sensor's own horizontal
        # frame, so turns inside the span do not matter)
        on = walk_w > 0
        span = (
            jax.lax.cummax(on.astype(jnp.int32), axis=0)
            * jax.lax.cummax(on[::-1].astype(jnp.int32), axis=0)[::-1]
        ).astype(dtype)
        f_stride = _stride_frequency(
            jnp.where(is_leg[None], proj, 0.0), span, lr_pairs, n_valid=n_valid
        )
        x_ps, ratio_p = _walking_direction(
            qp, acc[:, pelvis_idx], z_s[pelvis_idx], span, 2.0 * f_stride, n_valid=n_valid
        )
        x_pw = quat_rotate_fast(q_stand[pelvis_idx], x_ps)
        ap = unit(x_pw[:2])
        ap = ap * _forward_sign(qp, acc[:, pelvis_idx], span, sw, f_stride, ap, n_valid)
    else:
        # principal horizontal direction of its world acceleration
        a_w = quat_rotate_fast(qp, acc[:, pelvis_idx])
        a_h = a_w[:, :2] - jnp.einsum("t,ti->i", ww, a_w[:, :2])[None]
        cov_p = jnp.einsum("t,ti,tj->ij", ww, a_h, a_h)
        ap, ratio_p = _principal(cov_p)
    # its sign: the legs' forward axes in a world whose heading all sensors share (9-axis),
    # carried into the pelvis' world through the pelvis' own two orientations at standing
    q_ref_stand = quat_normalize(jnp.einsum("t,tnq->nq", sw, q_ref))
    x_ref = quat_rotate_fast(q_ref_stand, r_leg[..., 0])
    d_heading = heading_of(q_stand[pelvis_idx]) - heading_of(q_ref_stand[pelvis_idx])
    x_ref = quat_rotate_fast(jnp.broadcast_to(quat_z(d_heading), q_ref_stand.shape), x_ref)
    legs_fwd = jnp.sum(jnp.where(is_leg[:, None], unit(x_ref[:, :2]), 0.0), axis=0)
    if pelvis_heading != "coherence":
        ap = jnp.where(jnp.dot(ap, legs_fwd) < 0, -ap, ap)
    if pelvis_heading == "legs":
        ap = unit(legs_fwd)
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
    return q_ss, offset, ratio, hinge_rms, hinge_ok & jc_ok


def align_segments(
    q_world_sensor: Float[ArrayLike, "T N 4"],
    acc: Float[ArrayLike, "T N 3"],
    gyr: Float[ArrayLike, "T N 3"],
    standing: Bool[ArrayLike, " T"],
    walking: Bool[ArrayLike, " T"],
    placements: tuple[str, ...] = PLACEMENTS,
    *,
    standing_up: Float[ArrayLike, "N 3"] | None = None,
    pelvis_heading: str = "coherence",
    q_heading_reference: Float[ArrayLike, "T N 4"] | None = None,
    knee_hinge: bool = True,
    hinge_loss_scale_rad_s: float = 0.5,
    remove_gyro_bias: bool = True,
    long_axis: str = "auto",
    sampling_rate_hz: float | None = None,
    centre_loss_scale_m_s2: float = 0.5,
    valid: Bool[ArrayLike, " T"] | None = None,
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
        pelvis_heading: ``"coherence"`` (default: the horizontal direction of the pelvis'
            acceleration coherent with its vertical acceleration at step frequency, signed by
            its velocity in the first two strides; see the module docstring),
            ``"acceleration"`` (the former default: principal horizontal direction of the
            pelvis' world acceleration, signed by the legs in ``q_heading_reference``; biased
            by gait start and sway) or ``"legs"`` (the mean forward axis of the leg segments in
            the world; needs the sensors' headings to agree, i.e. 9-axis).
        q_heading_reference: ``(T, N, 4)`` orientations whose headings agree across sensors
            (a 9-axis filter), used only by ``pelvis_heading="acceleration"`` (its 180° sign)
            and ``"legs"``; default ``q_world_sensor``.
        knee_hinge: fit the knee axis as a hinge common to thigh and shank (default; else the
            principal rotation axis of each segment, the former behaviour).
        hinge_loss_scale_rad_s: scale of the Cauchy loss of the hinge fit, rad/s (residuals
            well above it, such as soft-tissue transients, are down-weighted).
        remove_gyro_bias: subtract each gyroscope's mean over the standing period (its bias)
            before the walking steps (default).
        long_axis: ``"joint_centres"`` (thigh and shank z through the fitted hip, knee and ankle
            centres; needs ``sampling_rate_hz``, the pelvis for the hip and the feet for the ankles;
            no standing posture is assumed for those segments), ``"standing"`` (z is the
            standing vertical, through ``standing_up``) or ``"auto"`` (default: joint centres
            when ``sampling_rate_hz`` is given and ``standing_up`` is not, else standing).
        sampling_rate_hz: sampling rate, Hz (for the angular accelerations of the joint-centre fit).
        centre_loss_scale_m_s2: scale of the Cauchy loss of the joint-centre fit, m/s².
        valid: ``(T,)`` bool, ``True`` on the trial's samples, which must come first (a trial
            padded at the end to a length bucket); ``standing`` and ``walking`` are taken
            only there, and the spectra (stride frequency, step band) and angular
            accelerations are those of the trial's own samples, so the result equals the
            unpadded trial's (to rounding) while every trial of a bucket shares one
            compilation. ``None`` (default): every sample is the trial's.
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
    n_valid = None
    if valid is not None:
        valid = np.asarray(valid, bool)
        n_valid = int(valid.sum())
        if valid.shape != (t,) or not valid[:n_valid].all():
            raise ValueError(
                f"align_segments: valid must be a ({t},) mask True on a leading run of samples "
                "(the trial before its end padding)"
            )
        if n_valid < 2:
            raise ValueError(f"align_segments: {n_valid} valid samples; needs at least 2")
        standing = standing & valid
        walking = walking & valid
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
    if pelvis_heading not in _PELVIS_HEADINGS:
        raise ValueError(
            f"align_segments: pelvis_heading must be one of {_PELVIS_HEADINGS}, got "
            f"{pelvis_heading!r}"
        )
    if not (np.isfinite(hinge_loss_scale_rad_s) and hinge_loss_scale_rad_s > 0):
        raise ValueError(
            f"align_segments: hinge_loss_scale_rad_s must be > 0, got {hinge_loss_scale_rad_s}"
        )
    if standing_up is None:
        up = jnp.zeros((n, 3), dtype).at[:, 2].set(1.0)
    else:
        up = jnp.asarray(standing_up, dtype)
        if up.shape != (n, 3) or not np.all(np.isfinite(np.asarray(up))):
            raise ValueError(f"align_segments: standing_up must be finite ({n}, 3)")
    pairs = ()
    if knee_hinge:
        pairs = tuple(
            (placements.index(f"thigh_{s}"), placements.index(f"shank_{s}"))
            for s in "lr"
            if f"thigh_{s}" in placements and f"shank_{s}" in placements
        )
    joints: tuple[tuple[int, int], ...] = ()
    long_axes: tuple[tuple[int, int, int], ...] = ()
    if long_axis not in ("auto", "standing", "joint_centres"):
        raise ValueError(
            "align_segments: long_axis must be 'auto', 'standing' or 'joint_centres', got "
            f"{long_axis!r}"
        )
    if long_axis == "auto":
        long_axis = (
            "joint_centres" if sampling_rate_hz is not None and standing_up is None else "standing"
        )
    if long_axis == "joint_centres":
        if sampling_rate_hz is None or not (np.isfinite(sampling_rate_hz) and sampling_rate_hz > 0):
            raise ValueError(
                "align_segments: long_axis='joint_centres' needs sampling_rate_hz > 0, "
                f"got {sampling_rate_hz!r}"
            )
        if not (np.isfinite(centre_loss_scale_m_s2) and centre_loss_scale_m_s2 > 0):
            raise ValueError(
                f"align_segments: centre_loss_scale_m_s2 must be > 0, got {centre_loss_scale_m_s2}"
            )
        chain = {"hip": ("pelvis", "thigh"), "knee": ("thigh", "shank"), "ankle": ("shank", "foot")}
        jl: list[tuple[int, int]] = []
        la: list[tuple[int, int, int]] = []

        def joint(name, s):
            a, b = chain[name]
            a = a if a == "pelvis" else f"{a}_{s}"
            b = f"{b}_{s}"
            if a not in placements or b not in placements:
                return None
            key = (placements.index(a), placements.index(b))
            if key not in jl:
                jl.append(key)
            return jl.index(key)

        for s in "lr":
            for seg, top, bot in (("thigh", "hip", "knee"), ("shank", "knee", "ankle")):
                if f"{seg}_{s}" not in placements:
                    continue
                k_top, k_bot = joint(top, s), joint(bot, s)
                if k_top is not None and k_bot is not None:
                    la.append((placements.index(f"{seg}_{s}"), k_top, k_bot))
        joints, long_axes = tuple(jl), tuple(la)
    q_ss, offset, ratio, hinge_rms, hinge_ok = _align(
        q,
        acc,
        gyr,
        jnp.asarray(standing, dtype),
        jnp.asarray(walking, dtype),
        jnp.asarray(is_leg),
        up,
        q if q_heading_reference is None else jnp.asarray(q_heading_reference, dtype),
        jnp.asarray(hinge_loss_scale_rad_s, dtype),
        jnp.asarray(centre_loss_scale_m_s2, dtype),
        jnp.asarray(1.0 / (sampling_rate_hz or 1.0), dtype),
        None if n_valid is None else jnp.asarray(n_valid, jnp.int32),
        pelvis_idx=placements.index("pelvis"),
        pairs=pairs,
        options=(pelvis_heading, bool(remove_gyro_bias)),
        joints=joints,
        long_axes=long_axes,
        lr_pairs=tuple(
            (placements.index(f"{k}_l"), placements.index(f"{k}_r"))
            for k in ("thigh", "shank", "foot")
            if f"{k}_l" in placements and f"{k}_r" in placements
        ),
    )
    return AlignmentOut(q_ss, offset, ratio, (ratio < 0.5) & hinge_ok, hinge_rms)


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
