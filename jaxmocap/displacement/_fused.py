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
   drift that ZUPTs cannot see.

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

from .._custom_types import Array, ArrayLike, Float
from .._kinematics import forward_kinematics
from .._rotations import quat_conj, quat_mul, quat_normalize, quat_rotate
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

__all__ = ["FusedConfig", "FusedTrajectory", "fused_displacement", "chain_foot_sensors"]

FOOT_IDX = (3, 6)  # foot_l, foot_r in PLACEMENTS


class FusedConfig(eqx.Module):
    """Parameters of :func:`fused_displacement` (noise levels traced, switches static).

    Attributes:
        zupt: each foot INS's noise parameters (and the level-floor prior, ``level_floor``).
        sigma_chain_m: std (m, per axis) of the chain's inter-foot vector.
        chain_correlation_s: correlation time (s) of the chain's errors.
        sigma_attitude_rad: std (rad, per axis) of the orientation filter's foot attitude.
        attitude_correlation_s: correlation time (s) of the attitude errors.
        use_chain, use_attitude: apply the two chain measurements (static; both off = two
            independent foot INS, method (d) alone).
    """

    zupt: ZuptConfig = ZuptConfig(
        acc_bias_std=0.1, acc_bias_rw=1e-3, gyr_bias_std=0.02, gyr_bias_rw=1e-4
    )
    sigma_chain_m: Float[Array, ""] | float = 0.03
    chain_correlation_s: Float[Array, ""] | float = 0.2
    sigma_attitude_rad: Float[Array, ""] | float = 0.03
    attitude_correlation_s: Float[Array, ""] | float = 0.5
    use_chain: bool = eqx.field(static=True, default=True)
    use_attitude: bool = eqx.field(static=True, default=True)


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
        floor_z_m: floor height (m); the pelvis starts with its lowest foot point on it.
        start_xy: horizontal pelvis position at the first sample (m).

    Returns:
        :class:`FusedTrajectory`.

    Raises:
        ValueError: shapes that do not match (outside ``jit``).
    """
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
    if q_world_sensor_feet is None:
        q_sf = jnp.stack([q[:, FOOT_IDX[0]], q[:, FOOT_IDX[1]]], axis=1)
    else:
        q_sf = quat_normalize(jnp.asarray(q_world_sensor_feet, dtype))
        if q_sf.shape != (t, 2, 4):
            raise ValueError(
                f"fused_displacement: q_world_sensor_feet must have shape ({t}, 2, 4), got "
                f"{q_sf.shape}"
            )
    dt = jnp.broadcast_to(jnp.asarray(dt, dtype), (t,))
    zc = config.zupt

    s = chain_foot_sensors(skeleton, q, sensor_offset_m)  # (T, 2, 3)
    rel = forward_kinematics(skeleton, q[:1], jnp.zeros((1, 3), dtype))
    lowest = jnp.min(jnp.stack([rel.heel[0, :, 2], rel.toe[0, :, 2]]))
    start = jnp.asarray(start_xy, dtype)
    floor = jnp.asarray(floor_z_m, dtype)
    pelvis0 = jnp.stack([start[0], start[1], floor - lowest])
    p0 = pelvis0[None, :] + s[0]  # (2, 3)
    P1 = initial_covariance(zc, dtype)
    zero12 = jnp.zeros((N_ERR, N_ERR), dtype)
    P0 = jnp.block([[P1, zero12], [zero12, P1]])
    z23 = jnp.zeros((2, 3), dtype)
    eye3 = jnp.eye(3, dtype=dtype)
    n = 2 * N_ERR

    def sel(i: int, k: int) -> Array:
        """(3, 24) selector of block k (0 p, 1 v, 2 θ, 3 b_a) of foot i."""
        return jnp.zeros((3, n), dtype).at[:, N_ERR * i + 3 * k : N_ERR * i + 3 * k + 3].set(eye3)

    H_v = (sel(0, 1), sel(1, 1))
    H_th = (sel(0, 2), sel(1, 2))
    H_chain = sel(1, 0) - sel(0, 0)
    H_z = (sel(0, 0)[2:3], sel(1, 0)[2:3])
    prop = jax.vmap(propagate, in_axes=(None, 0, 0, 0, 0, 0, 0, 0, None))

    def step(carry, x):
        pos, vel, qn, ba, bg, P = carry
        a_t, g_t, w_t, s_t, qm_t, dt_t = x
        pos, vel, qn, F2, Q2 = prop(zc, pos, vel, qn, ba, bg, a_t, g_t, dt_t)
        F = jax.scipy.linalg.block_diag(F2[0], F2[1])
        Q = jax.scipy.linalg.block_diag(Q2[0], Q2[1])
        P = F @ P @ F.T + Q
        dx = jnp.zeros(n, dtype)
        for i in range(2):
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
            for i in range(2):
                dx, P = kalman_update(
                    P, dx, H_th[i], _att_innovation(qm_t[i], qn[i]), eye3 * r_att, True
                )
        if config.use_chain:
            tau = jnp.asarray(config.chain_correlation_s, dtype)
            r_ch = jnp.asarray(config.sigma_chain_m, dtype) ** 2 * tau / dt_t
            innov = (s_t[1] - s_t[0]) - (pos[1] - pos[0])
            dx, P = kalman_update(P, dx, H_chain, innov, eye3 * r_ch, True)
        new = [
            inject(pos[i], vel[i], qn[i], ba[i], bg[i], dx[N_ERR * i : N_ERR * (i + 1)])
            for i in (0, 1)
        ]
        pos, vel, qn, ba, bg = (jnp.stack([new[0][k], new[1][k]]) for k in range(5))
        P = 0.5 * (P + P.T)
        var = jnp.stack([jnp.diagonal(P)[0:3], jnp.diagonal(P)[N_ERR : N_ERR + 3]])
        return (pos, vel, qn, ba, bg, P), (pos, jnp.sqrt(jnp.maximum(var, 0.0)), ba)

    carry0 = (p0, z23, q_sf[0], z23, z23, P0)
    _, (feet, std, bias) = jax.lax.scan(step, carry0, (acc, gyr, w, s, q_sf, dt))
    # pelvis from each foot, inverse-variance weighted on the horizontal position variance
    var_h = std[..., 0] ** 2 + std[..., 1] ** 2 + jnp.asarray(1e-8, dtype)  # (T, 2)
    wt = (1.0 / var_h) / jnp.sum(1.0 / var_h, axis=1, keepdims=True)
    pelvis = jnp.sum(wt[..., None] * (feet - s), axis=1)
    resid = (feet[:, 1] - feet[:, 0]) - (s[:, 1] - s[:, 0])
    return FusedTrajectory(pelvis, feet, std, resid, bias)
