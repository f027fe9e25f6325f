"""Method (d)+(c): both feet's zero-velocity-aided INS fused with the leg chain.

One error-state Kalman filter carries the two foot INS of :mod:`._zupt` jointly (30 error
states: ``(δp, δv, δθ, δb_a, δb_g)`` per foot) and takes, besides each foot's zero-velocity update,
two measurements from the seven-segment chain:

1. **inter-foot vector** — the forward kinematics with the pelvis at the origin gives the
   position of each foot sensor relative to the pelvis, ``s_i(t) = ankle_i(t) + R_foot,i(t)
   o_i`` (``o_i`` the sensor's offset on the foot, segment frame); the chain therefore measures
   ``p_r − p_l = s_r − s_l``. This is the information of method (c) (the step vectors the
   anchored chain strings together) without its anchor hand-over, and it ties the two feet's
   INS together: their relative heading and their relative drift become observable
   (dual-foot INS with an inter-foot constraint: Skog, Nilsson, Zachariah, Händel, "Fusing
   the information from two navigation systems using an upper bound on their maximum spatial
   separation", IPIN 2012, doi:10.1109/IPIN.2012.6418862; here the full 3-D vector from the
   chain instead of a range bound);
2. **foot attitude** — each foot sensor's orientation from the orientation filter (with
   magnetometer where available) measures the INS attitude, which bounds the INS heading
   drift that ZUPTs cannot see; or, with ``use_mag_heading``,
3. **magnetometer heading** — each foot magnetometer, turned into the world by the INS's *own*
   attitude, measures the INS heading directly (the field's horizontal part points north,
   world +y). The INS tilt is held by the zero-velocity updates, so the heading is free of
   what a complementary filter's tilt suffers while the walker speeds up or slows down: the
   filter reads the forward acceleration as a tilt of up to a degree or two, and through the
   field's dip (``tan`` 65° ≈ 2 at mid latitudes) the tilt becomes a heading error of twice
   that, which the walk then carries in every later step. Samples where the field's norm or
   dip departs from the walk's own (median over stance) are down-weighted smoothly: ferrous
   objects in the floor act on feet first (Bird & Arden, "Indoor navigation with
   foot-mounted strapdown inertial navigation and magnetic sensors", IEEE Wireless Commun.
   18(2), 2011, doi:10.1109/MWC.2011.5751292, gate the same way).

Both chain measurements have errors that are correlated in time (segment orientation errors
vary slowly): their noise is given as a standard deviation ``σ`` together with a correlation
time ``τ``, and each sample is applied with variance ``σ² τ / dt``, the information of one
independent measurement per ``τ`` seconds, independent of the sampling rate.

The pelvis is then placed from each foot, ``p_i − s_i(t)``, weighted by the inverse of each
foot's horizontal position variance (the foot in stance, pinned by its ZUPTs, counts most).
Every step is differentiable (segment lengths, soft stance weights, noise parameters).
"""

from __future__ import annotations

from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._custom_types import Array, ArrayLike, Float
from .._kinematics import forward_kinematics
from .._rotations import quat_conj, quat_exp, quat_mul, quat_normalize, quat_rotate
from .._skeleton import Skeleton
from ._zupt import (
    N_ERR,
    ZuptConfig,
    initial_covariance,
    inject,
    kalman_update,
    propagate,
    soft_noise,
)

__all__ = [
    "FusedConfig",
    "FusedTrajectory",
    "chain_foot_sensors",
    "fused_block",
    "fused_block_start",
    "fused_displacement",
    "fused_mag_reference",
    "fused_mag_stats",
]

FOOT_IDX = (3, 6)  # foot_l, foot_r in PLACEMENTS


class FusedConfig(eqx.Module):
    """Parameters of :func:`fused_displacement` (noise levels traced, switches static).

    Attributes:
        zupt: each foot INS's noise parameters (and the level-floor prior, ``level_floor``).
        sigma_chain_m: std (m, per axis) of the chain's inter-foot vector.
        chain_correlation_s: correlation time (s) of the chain's errors.
        sigma_attitude_rad: std (rad, per axis) of the orientation filter's foot attitude.
        attitude_correlation_s: correlation time (s) of the attitude errors.
        sigma_mag_heading_rad: std (rad) of the magnetometer heading (``use_mag_heading``).
        mag_heading_correlation_s: correlation time (s) of its errors (unit misalignment,
            residual iron: slow).
        mag_gate_norm_uT, mag_gate_dip_rad: scales of the soft disturbance gate: a sample whose
            field norm is ``k`` scales off the walk's median weighs ``exp(−k²/2)`` (both
            factors multiply).
        mag_gate_innovation_rad: scale ``c`` of a Cauchy weight ``1 / (1 + (ν/c)²)`` on the
            heading innovation ``ν`` (the INS's gyroscope heading is good to a fraction of a
            degree over seconds; a field turned by iron nearby is not): a disturbance that
            turns the field without changing its norm or dip. ``0`` switches it off.
        mag_heading_reference: ``"north"`` (the field's horizontal part points to world +y,
            the orientation filter's convention) or ``"start"`` (each foot's own field heading
            over the first ``mag_reference_s`` seconds, seen through its starting attitude:
            the magnetometer then gives heading changes only).
        mag_heading_stance_only: apply the magnetometer heading only at zero-velocity samples
            (weighted by the stance weight).
        mag_reference_s: the still start used by ``"start"`` (s).
        use_chain, use_attitude: apply the two chain measurements (static; both off = two
            independent foot INS, method (d) alone).
        use_mag_heading: measure the INS heading from the foot magnetometers (needs
            ``mag_feet``); usually with ``use_attitude=False``, the filter's attitude then
            only starts the INS.
    """

    zupt: ZuptConfig = ZuptConfig(
        acc_bias_std=0.1, acc_bias_rw=1e-3, gyr_bias_std=0.02, gyr_bias_rw=1e-4
    )
    sigma_chain_m: Float[Array, ""] | float = 0.03
    chain_correlation_s: Float[Array, ""] | float = 0.2
    sigma_attitude_rad: Float[Array, ""] | float = 0.03
    attitude_correlation_s: Float[Array, ""] | float = 0.5
    sigma_mag_heading_rad: Float[Array, ""] | float = 0.02
    mag_heading_correlation_s: Float[Array, ""] | float = 1.0
    mag_gate_norm_uT: Float[Array, ""] | float = 2.0
    mag_gate_dip_rad: Float[Array, ""] | float = 0.05
    mag_gate_innovation_rad: Float[Array, ""] | float = 0.06
    use_chain: bool = eqx.field(static=True, default=True)
    use_attitude: bool = eqx.field(static=True, default=True)
    use_mag_heading: bool = eqx.field(static=True, default=False)
    mag_heading_reference: str = eqx.field(static=True, default="north")
    mag_heading_stance_only: bool = eqx.field(static=True, default=False)
    mag_reference_s: float = eqx.field(static=True, default=0.5)

    def __check_init__(self):
        if self.mag_heading_reference not in ("north", "start"):
            raise ValueError(
                "FusedConfig.mag_heading_reference: 'north' or 'start', got "
                f"{self.mag_heading_reference!r}"
            )
        if not self.mag_reference_s > 0:
            raise ValueError(f"FusedConfig.mag_reference_s must be > 0, got {self.mag_reference_s}")


class FusedTrajectory(NamedTuple):
    """Result of :func:`fused_displacement`.

    Attributes:
        pelvis_m: ``(T, 3)`` world pelvis position (m).
        feet_m: ``(T, 2, 3)`` world position of each foot *sensor* ``[left, right]`` (m).
        feet_std_m: ``(T, 2, 3)`` their standard deviations (m).
        chain_residual_m: ``(T, 3)`` ``(p_r − p_l) − (s_r − s_l)`` after the update (m).
        acc_bias: ``(T, 2, 3)`` accelerometer bias estimates (m/s², sensor frames).
    """

    pelvis_m: Float[Array, "time 3"]
    feet_m: Float[Array, "time 2 3"]
    feet_std_m: Float[Array, "time 2 3"]
    chain_residual_m: Float[Array, "time 3"]
    acc_bias: Float[Array, "time 2 3"]


def chain_foot_sensors(
    skeleton: Skeleton, q_world_segment: ArrayLike, sensor_offset_m: ArrayLike | None = None
) -> Float[Array, "time 2 3"]:
    """Position of each foot sensor relative to the pelvis origin, ``(T, 2, 3)`` (m, world
    axes): ankle from the chain plus ``R_foot o_i`` (``o_i`` ``(2, 3)``, foot segment frame,
    default the ankle itself)."""
    q = jnp.asarray(q_world_segment)
    rel = forward_kinematics(skeleton, q, jnp.zeros((q.shape[0], 3), q.dtype))
    if sensor_offset_m is None:
        return rel.ankle
    off = jnp.broadcast_to(jnp.asarray(sensor_offset_m, q.dtype), (q.shape[0], 2, 3))
    q_feet = jnp.stack([q[:, FOOT_IDX[0]], q[:, FOOT_IDX[1]]], axis=1)
    return rel.ankle + quat_rotate(q_feet, off)


def _att_innovation(q_meas: Array, q_nom: Array) -> Array:
    """Small-angle rotation vector of ``q_meas ⊗ q_nom⁻¹`` (global frame, rad)."""
    d = quat_mul(q_meas, quat_conj(q_nom))
    d = jnp.where(d[..., :1] < 0.0, -d, d)
    return 2.0 * d[..., 1:]


def _norm_dip(acc: Array, mag: Array) -> tuple[Array, Array]:
    """``(T, 2)`` field norm and dip, the dip from the angle between the accelerometer
    (gravity at stance) and the field."""
    norm = jnp.linalg.norm(mag, axis=-1)
    cos_ = jnp.sum(acc * mag, -1) / (jnp.linalg.norm(acc, axis=-1) * norm + 1e-12)
    dip = jnp.arcsin(jnp.clip(-cos_, -1.0, 1.0))  # below the horizontal (acc points up)
    return norm, dip


def _mag_reference(acc: Array, mag: Array, w: Array) -> tuple[Array, Array]:
    """Each foot's field norm and dip ``(2,)``, medians over its stance samples (weight > ½),
    the dip from the angle between the accelerometer (gravity at stance) and the field."""
    norm, dip = _norm_dip(acc, mag)  # (T, 2)
    sel = w > 0.5
    return (
        jnp.nanmedian(jnp.where(sel, norm, jnp.nan), axis=0),
        jnp.nanmedian(jnp.where(sel, dip, jnp.nan), axis=0),
    )


def _mag_heading(q: Array, m: Array, norm_ref: Array, dip_ref: Array, config: FusedConfig):
    """Heading innovation (rad, about world z, wrapped) of one foot's field ``m`` (sensor frame)
    seen through the INS attitude ``q``, and its gate weight in ``[0, 1]``."""
    m_w = quat_rotate(q, m)
    horiz = jnp.sqrt(m_w[0] ** 2 + m_w[1] ** 2) + 1e-12
    # turning the attitude by δ about z turns the field's horizontal direction by δ: the
    # innovation is the turn that brings it to north (+y)
    innov = jnp.arctan2(m_w[0], m_w[1])
    norm = jnp.linalg.norm(m)
    dip = jnp.arctan2(-m_w[2], horiz)
    k_n = (norm - norm_ref) / jnp.asarray(config.mag_gate_norm_uT, m.dtype)
    k_d = (dip - dip_ref) / jnp.asarray(config.mag_gate_dip_rad, m.dtype)
    return innov, jnp.exp(-0.5 * (k_n**2 + k_d**2))


def _scan_start(config: FusedConfig, n_feet: int, per_foot, dtype):
    """The filter state at the first sample: ``(pos, vel, q, b_a, b_g, P)`` of ``n_feet``
    feet (``per_foot`` as in :func:`_scan_feet`)."""
    p0, q0 = per_foot[0], per_foot[1]
    P1 = initial_covariance(config.zupt, dtype)
    P0 = jax.scipy.linalg.block_diag(*([P1] * n_feet))
    z3 = jnp.zeros((n_feet, 3), dtype)
    return (p0, z3, q0, z3, z3, P0)


def _scan_feet(
    config: FusedConfig, n_feet: int, xs, per_foot, dtype, chain: bool = False, carry=None
):
    """The Kalman scan over ``n_feet`` foot INS in one error state (``n_feet * 15``).

    ``xs``: ``(acc, gyr, w, s, q_sf, mag, dt)``, time first, feet second (``n_feet`` of them;
    ``s`` is not used without the chain); ``per_foot``: ``(p0 (n, 3), q0 (n, 4), mag norm
    (n,), mag dip (n,), mag heading offset (n,))``; ``chain``: apply the chain's inter-foot
    measurement (two feet); ``carry``: the state to start from (default
    :func:`_scan_start`: the first sample), so that a trial can run in time blocks. Returns
    ``(state after the last sample, (feet, std, bias))``, the latter each
    ``(T, n_feet, 3)``."""
    zc = config.zupt
    p0, q0, mag_norm, mag_dip, offset = per_foot
    n = n_feet * N_ERR
    eye3 = jnp.eye(3, dtype=dtype)

    def sel(i: int, k: int) -> Array:
        """(3, n) selector of block k (0 p, 1 v, 2 θ, 3 b_a) of foot i."""
        return jnp.zeros((3, n), dtype).at[:, N_ERR * i + 3 * k : N_ERR * i + 3 * k + 3].set(eye3)

    H_v = [sel(i, 1) for i in range(n_feet)]
    H_th = [sel(i, 2) for i in range(n_feet)]
    H_z = [sel(i, 0)[2:3] for i in range(n_feet)]
    H_chain = sel(1, 0) - sel(0, 0) if chain and n_feet == 2 else None
    prop = jax.vmap(propagate, in_axes=(None, 0, 0, 0, 0, 0, 0, 0, None))

    def step(carry, x):
        pos, vel, qn, ba, bg, P = carry
        a_t, g_t, w_t, s_t, qm_t, m_t, dt_t = x
        pos, vel, qn, F2, Q2 = prop(zc, pos, vel, qn, ba, bg, a_t, g_t, dt_t)
        F = jax.scipy.linalg.block_diag(*[F2[i] for i in range(n_feet)])
        Q = jax.scipy.linalg.block_diag(*[Q2[i] for i in range(n_feet)])
        P = F @ P @ F.T + Q
        dx = jnp.zeros(n, dtype)
        for i in range(n_feet):
            act, r = soft_noise(zc.sigma_zupt, w_t[i], dtype)
            dx, P = kalman_update(P, dx, H_v[i], -vel[i], eye3 * r, act)
            if zc.level_floor:
                act_f, rf = soft_noise(zc.sigma_floor, w_t[i], dtype)
                dx, P = kalman_update(
                    P, dx, H_z[i], (p0[i, 2] - pos[i, 2])[None], rf[None, None], act_f
                )
        if config.use_attitude:
            tau = jnp.asarray(config.attitude_correlation_s, dtype)
            r_att = jnp.asarray(config.sigma_attitude_rad, dtype) ** 2 * tau / dt_t
            for i in range(n_feet):
                dx, P = kalman_update(
                    P, dx, H_th[i], _att_innovation(qm_t[i], qn[i]), eye3 * r_att, True
                )
        if config.use_mag_heading:
            tau = jnp.asarray(config.mag_heading_correlation_s, dtype)
            r_m = jnp.asarray(config.sigma_mag_heading_rad, dtype) ** 2 * tau / dt_t
            for i in range(n_feet):
                # the nominal attitude with the corrections so far (tilt from this sample's ZUPT)
                q_i = quat_mul(quat_exp(dx[N_ERR * i + 6 : N_ERR * i + 9]), qn[i])
                innov, gate = _mag_heading(q_i, m_t[i], mag_norm[i], mag_dip[i], config)
                innov = jnp.arctan2(jnp.sin(innov - offset[i]), jnp.cos(innov - offset[i]))
                if config.mag_heading_stance_only:
                    gate = gate * w_t[i]
                c_in = jnp.asarray(config.mag_gate_innovation_rad, dtype)
                c_safe = jnp.where(c_in > 0, c_in, 1.0)
                gate = jnp.where(c_in > 0, gate / (1.0 + (innov / c_safe) ** 2), gate)
                act, r = soft_noise(1.0, gate, dtype)
                dx, P = kalman_update(
                    P, dx, H_th[i][2:3], innov[None] + H_th[i][2:3] @ dx, (r_m * r)[None, None], act
                )
        if H_chain is not None:
            tau = jnp.asarray(config.chain_correlation_s, dtype)
            r_ch = jnp.asarray(config.sigma_chain_m, dtype) ** 2 * tau / dt_t
            innov = (s_t[1] - s_t[0]) - (pos[1] - pos[0])
            dx, P = kalman_update(P, dx, H_chain, innov, eye3 * r_ch, True)
        new = [
            inject(pos[i], vel[i], qn[i], ba[i], bg[i], dx[N_ERR * i : N_ERR * (i + 1)])
            for i in range(n_feet)
        ]
        pos, vel, qn, ba, bg = (jnp.stack([nw[k] for nw in new]) for k in range(5))
        P = 0.5 * (P + P.T)
        d = jnp.diagonal(P)
        var = jnp.stack([d[N_ERR * i : N_ERR * i + 3] for i in range(n_feet)])
        return (pos, vel, qn, ba, bg, P), (pos, jnp.sqrt(jnp.maximum(var, 0.0)), ba)

    carry0 = _scan_start(config, n_feet, per_foot, dtype) if carry is None else carry
    return jax.lax.scan(step, carry0, xs)


def fused_displacement(
    skeleton: Skeleton,
    q_world_segment: ArrayLike,
    acc_feet: ArrayLike,
    gyr_feet: ArrayLike,
    stance: ArrayLike,
    dt: ArrayLike,
    *,
    config: FusedConfig = FusedConfig(),
    q_world_sensor_feet: ArrayLike | None = None,
    sensor_offset_m: ArrayLike | None = None,
    mag_feet: ArrayLike | None = None,
    floor_z_m: ArrayLike = 0.0,
    start_xy: ArrayLike | tuple[float, float] = (0.0, 0.0),
) -> FusedTrajectory:
    """Pelvis and feet from both foot INS fused with the chain (see the module docstring).

    Args:
        skeleton: segment lengths (traced; differentiable).
        q_world_segment: ``(T, 7, 4)`` segment orientations (``PLACEMENTS`` order).
        acc_feet, gyr_feet: ``(T, 2, 3)`` foot sensors' specific force (m/s²) and angular rate
            (rad/s), sensor frames, ``[left, right]``.
        stance: ``(T, 2)`` zero-velocity weights in ``[0, 1]`` (bool or soft probabilities).
        dt: scalar or ``(T,)`` sample intervals (s).
        config: :class:`FusedConfig`.
        q_world_sensor_feet: ``(T, 2, 4)`` foot *sensor* orientations (the orientation
            filter's output); default: the foot segment orientations (sensor = segment). They
            set the INS's initial attitude and are its attitude measurement.
        sensor_offset_m: ``(2, 3)`` foot sensor position relative to the ankle, foot segment
            frame (m); default the ankle.
        mag_feet: ``(T, 2, 3)`` calibrated foot magnetometers (µT, sensor frames), for
            ``config.use_mag_heading``; any unit works, the gate's norm scale is in the same.
            The gate's reference norm and dip are medians over each foot's stance samples
            (weight > ½): a foot that is never in stance gets no magnetometer heading.
        floor_z_m: floor height (m); the pelvis starts with its lowest foot point on it.
        start_xy: horizontal pelvis position at the first sample (m).

    Returns:
        :class:`FusedTrajectory`.

    Raises:
        ValueError: shapes that do not match (outside ``jit``).
    """
    q, acc, gyr, w, q_sf, mag, dt = _fused_arrays(
        q_world_segment, acc_feet, gyr_feet, stance, dt, config, q_world_sensor_feet, mag_feet
    )
    dtype = q.dtype
    if config.use_mag_heading:
        if not isinstance(mag, jax.core.Tracer):
            bad = jnp.argwhere(~jnp.all(jnp.isfinite(mag), axis=-1))
            if bad.size:
                k, i = (int(v) for v in bad[0])
                raise ValueError(
                    f"fused_displacement: mag_feet sample {k} of foot {('left', 'right')[i]} "
                    "is not finite"
                )
        mag_ref = _mag_reference(acc, mag, w)
        if config.mag_heading_reference == "start":
            # each foot's field heading through its starting attitude, over the still start:
            # the INS then takes heading *changes* from its magnetometer and its absolute
            # heading from the start (the body heading of the alignment, many units averaged)
            first = _mag_first(dt, config)
            ang = _mag_angle(q_sf, mag)
            offset = jnp.arctan2(jnp.sum(first * jnp.sin(ang), 0), jnp.sum(first * jnp.cos(ang), 0))
        else:
            offset = jnp.zeros((2,), dtype)
    else:
        mag_ref = (jnp.ones((2,), dtype), jnp.zeros((2,), dtype))
        offset = jnp.zeros((2,), dtype)

    s = chain_foot_sensors(skeleton, q, sensor_offset_m)  # (T, 2, 3)
    per_foot = _per_foot(skeleton, q[:1], s[0], q_sf[0], mag_ref, offset, floor_z_m, start_xy)
    xs = (acc, gyr, w, s, q_sf, mag, dt)
    _, (feet, std, bias) = _scan_trial(config, xs, per_foot, dtype)
    return _trajectory(feet, std, bias, s)


def _fused_arrays(q_world_segment, acc_feet, gyr_feet, stance, dt, config, q_sensor, mag_feet):
    """The inputs of :func:`fused_displacement` as arrays of ``q``'s dtype, shapes checked:
    ``(q, acc, gyr, w, q_sf, mag, dt)`` (``w`` the stance clipped to ``[0, 1]``, ``q_sf``
    the normalised foot sensor orientations, ``mag`` zeros without ``use_mag_heading``,
    ``dt`` ``(T,)``). Pointwise along time, so a block of samples gives those samples'
    values."""
    q = jnp.asarray(q_world_segment)
    dtype = q.dtype
    acc = jnp.asarray(acc_feet, dtype)
    gyr = jnp.asarray(gyr_feet, dtype)
    w = jnp.clip(jnp.asarray(stance, dtype), 0.0, 1.0)
    if q.ndim != 3 or q.shape[1:] != (7, 4):
        raise ValueError(f"fused_displacement: q_world_segment (T, 7, 4), got {q.shape}")
    t = q.shape[0]
    for name, x in (("acc_feet", acc), ("gyr_feet", gyr)):
        if x.shape != (t, 2, 3):
            raise ValueError(
                f"fused_displacement: {name} must have shape ({t}, 2, 3), got {x.shape}"
            )
    if w.shape != (t, 2):
        raise ValueError(f"fused_displacement: stance must have shape ({t}, 2), got {w.shape}")
    if q_sensor is None:
        q_sf = jnp.stack([q[:, FOOT_IDX[0]], q[:, FOOT_IDX[1]]], axis=1)
    else:
        q_sf = quat_normalize(jnp.asarray(q_sensor, dtype))
        if q_sf.shape != (t, 2, 4):
            raise ValueError(
                f"fused_displacement: q_world_sensor_feet must have shape ({t}, 2, 4), got "
                f"{q_sf.shape}"
            )
    dt = jnp.broadcast_to(jnp.asarray(dt, dtype), (t,))
    if config.use_mag_heading:
        if mag_feet is None:
            raise ValueError("fused_displacement: config.use_mag_heading needs mag_feet (T, 2, 3)")
        mag = jnp.asarray(mag_feet, dtype)
        if mag.shape != (t, 2, 3):
            raise ValueError(
                f"fused_displacement: mag_feet must have shape ({t}, 2, 3), got {mag.shape}"
            )
    else:
        mag = jnp.zeros((t, 2, 3), dtype)
    return q, acc, gyr, w, q_sf, mag, dt


def _mag_first(dt: Array, config: FusedConfig) -> Array:
    """``(T, 1)`` 1.0 on the samples of the still start (``mag_reference_s``), else 0."""
    t_rel = jnp.cumsum(dt) - dt[0]
    return (t_rel <= config.mag_reference_s).astype(dt.dtype)[:, None]


def _mag_angle(q_sf: Array, mag: Array) -> Array:
    """``(T, 2)`` each foot's field heading in the world through its sensor orientation."""
    m_w = quat_rotate(q_sf, mag)  # (T, 2, 3)
    return jnp.arctan2(m_w[..., 0], m_w[..., 1])


def _per_foot(skeleton, q0, s0, q_sf0, mag_ref, offset, floor_z_m, start_xy):
    """The per-foot constants of :func:`_scan_feet` from the first sample: ``(p0 (2, 3), q0
    (2, 4), mag norm (2,), mag dip (2,), mag heading offset (2,))``; the pelvis starts at
    ``start_xy`` with its lowest foot point on the floor."""
    dtype = q0.dtype
    rel = forward_kinematics(skeleton, q0, jnp.zeros((1, 3), dtype))
    lowest = jnp.min(jnp.stack([rel.heel[0, :, 2], rel.toe[0, :, 2]]))
    start = jnp.asarray(start_xy, dtype)
    floor = jnp.asarray(floor_z_m, dtype)
    pelvis0 = jnp.stack([start[0], start[1], floor - lowest])
    p0 = pelvis0[None, :] + s0  # (2, 3)
    return (p0, q_sf0, mag_ref[0], mag_ref[1], offset)


def _scan_trial(config: FusedConfig, xs, per_foot, dtype, carry=None):
    """Both feet's filter over ``xs`` from ``carry`` (default the first sample's state):
    ``(state after the last sample, (feet, std, bias))``, each ``(T, 2, 3)``."""
    if config.use_chain:  # the chain ties the feet: one filter of both (30 error states)
        return _scan_feet(config, 2, xs, per_foot, dtype, chain=True, carry=carry)

    # without the chain every measurement is one foot's, P stays block-diagonal: two
    # 15-state filters (vmapped) give the 30-state one's result at an eighth of the
    # covariance arithmetic (the cost of every method built on the foot INS alone)
    def one(xi, pf, c):
        xi = (*(x[:, None] for x in xi[:-1]), xi[-1])  # this foot as a filter of one
        return _scan_feet(config, 1, xi, tuple(v[None] for v in pf), dtype, carry=c)

    c_axes = None if carry is None else 0
    state, out = jax.vmap(one, in_axes=((1,) * 6 + (None,), 0, c_axes), out_axes=(0, 1))(
        xs, per_foot, carry
    )
    return state, tuple(x[:, :, 0] for x in out)


def _trajectory(feet, std, bias, s) -> FusedTrajectory:
    """The result from the filter's feet: the pelvis from each foot, inverse-variance weighted
    on the horizontal position variance (pointwise along time)."""
    dtype = feet.dtype
    var_h = std[..., 0] ** 2 + std[..., 1] ** 2 + jnp.asarray(1e-8, dtype)  # (T, 2)
    wt = (1.0 / var_h) / jnp.sum(1.0 / var_h, axis=1, keepdims=True)
    pelvis = jnp.sum(wt[..., None] * (feet - s), axis=1)
    resid = (feet[:, 1] - feet[:, 0]) - (s[:, 1] - s[:, 0])
    return FusedTrajectory(pelvis, feet, std, resid, bias)


# --------------------------------------------------------------------------------------------
# the same filter in time blocks (a cohort's trials of every length share one compilation)
# --------------------------------------------------------------------------------------------


def fused_block_start(
    skeleton: Skeleton,
    q_world_segment: ArrayLike,
    stance: ArrayLike,
    dt: ArrayLike,
    *,
    config: FusedConfig = FusedConfig(),
    q_world_sensor_feet: ArrayLike | None = None,
    sensor_offset_m: ArrayLike | None = None,
    mag_feet: ArrayLike | None = None,
    mag_ref: tuple[ArrayLike, ArrayLike] | None = None,
    mag_offset: ArrayLike | None = None,
    floor_z_m: ArrayLike = 0.0,
    start_xy: ArrayLike | tuple[float, float] = (0.0, 0.0),
):
    """The state that :func:`fused_block` starts a trial from: ``(per-foot constants, filter
    state)``, from the trial's first block of samples (arguments as
    :func:`fused_displacement`; only the first sample is read) and, with
    ``config.use_mag_heading``, the trial's magnetometer reference (``mag_ref`` = (norm, dip),
    each ``(2,)``, and ``mag_offset`` ``(2,)``: see :func:`fused_mag_reference`)."""
    q, _, _, _, q_sf, _, _ = _fused_arrays(
        q_world_segment,
        jnp.zeros(np.shape(q_world_segment)[:1] + (2, 3)),
        jnp.zeros(np.shape(q_world_segment)[:1] + (2, 3)),
        stance,
        dt,
        config,
        q_world_sensor_feet,
        mag_feet,
    )
    dtype = q.dtype
    if config.use_mag_heading:
        ref = (jnp.asarray(mag_ref[0], dtype), jnp.asarray(mag_ref[1], dtype))
        off = jnp.asarray(mag_offset, dtype)
    else:
        ref = (jnp.ones((2,), dtype), jnp.zeros((2,), dtype))
        off = jnp.zeros((2,), dtype)
    s0 = chain_foot_sensors(skeleton, q[:1], sensor_offset_m)[0]
    per_foot = _per_foot(skeleton, q[:1], s0, q_sf[0], ref, off, floor_z_m, start_xy)
    if config.use_chain:
        carry = _scan_start(config, 2, per_foot, dtype)
    else:
        carry = jax.vmap(lambda pf: _scan_start(config, 1, tuple(v[None] for v in pf), dtype))(
            per_foot
        )
    return per_foot, carry


def fused_block(
    skeleton: Skeleton,
    state,
    q_world_segment: ArrayLike,
    acc_feet: ArrayLike,
    gyr_feet: ArrayLike,
    stance: ArrayLike,
    dt: ArrayLike,
    *,
    config: FusedConfig = FusedConfig(),
    q_world_sensor_feet: ArrayLike | None = None,
    sensor_offset_m: ArrayLike | None = None,
    mag_feet: ArrayLike | None = None,
):
    """One time block of :func:`fused_displacement`: ``(state, FusedTrajectory of the
    block)`` from the state after the previous block (:func:`fused_block_start` for the
    first). The blocks of a trial, handed their state in order, give the whole-trial
    filter's result (the same operations in the same order)."""
    q, acc, gyr, w, q_sf, mag, dt = _fused_arrays(
        q_world_segment, acc_feet, gyr_feet, stance, dt, config, q_world_sensor_feet, mag_feet
    )
    per_foot, carry = state
    s = chain_foot_sensors(skeleton, q, sensor_offset_m)
    xs = (acc, gyr, w, s, q_sf, mag, dt)
    carry, (feet, std, bias) = _scan_trial(config, xs, per_foot, q.dtype, carry=carry)
    return (per_foot, carry), _trajectory(feet, std, bias, s)


def fused_mag_stats(acc_feet: ArrayLike, mag_feet: ArrayLike, q_world_sensor_feet: ArrayLike):
    """Pointwise inputs of the magnetometer reference: ``(norm, dip, heading)``, each
    ``(T, 2)`` (field norm, dip below the horizontal, world heading through the sensor
    orientation); :func:`fused_mag_reference` reduces them over the whole trial."""
    acc = jnp.asarray(acc_feet)
    mag = jnp.asarray(mag_feet, acc.dtype)
    q_sf = quat_normalize(jnp.asarray(q_world_sensor_feet, acc.dtype))
    norm, dip = _norm_dip(acc, mag)
    return norm, dip, _mag_angle(q_sf, mag)


def fused_mag_reference(
    norm: np.ndarray,
    dip: np.ndarray,
    heading: np.ndarray,
    stance: np.ndarray,
    dt: np.ndarray,
    config: FusedConfig,
) -> tuple[tuple[np.ndarray, np.ndarray], np.ndarray]:
    """The magnetometer reference of a whole trial from :func:`fused_mag_stats` (NumPy, any
    length): ``((norm, dip), offset)``, each ``(2,)``, as :func:`fused_displacement` takes
    them: medians over each foot's stance samples (weight > ½; NaN for a foot never in
    stance: equal to ``jnp.nanmedian``, the same middle values and halves), and with
    ``mag_heading_reference="start"`` each foot's mean heading over the still start (to
    rounding: the sums run in NumPy)."""
    sel = np.clip(np.asarray(stance, float), 0.0, 1.0) > 0.5

    def med(x):
        x = np.asarray(x)
        return np.array(
            [np.median(x[sel[:, i], i]) if sel[:, i].any() else np.nan for i in range(2)],
            dtype=x.dtype,
        )

    ref = (med(norm), med(dip))
    ang = np.asarray(heading)
    if config.mag_heading_reference == "start":
        dt = np.broadcast_to(np.asarray(dt, ang.dtype), ang.shape[:1])
        first = (np.cumsum(dt) - dt[0] <= config.mag_reference_s).astype(ang.dtype)[:, None]
        offset = np.arctan2(np.sum(first * np.sin(ang), 0), np.sum(first * np.cos(ang), 0))
    else:
        offset = np.zeros((2,), ang.dtype)
    return ref, offset
