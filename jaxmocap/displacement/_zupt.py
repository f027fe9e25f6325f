"""Zero-velocity-aided inertial navigation of a foot (error-state Kalman filter with ZUPT).

A strapdown integration of one foot IMU in the ENU world frame, corrected whenever the foot is
in stance by the pseudo-measurement "velocity is zero" (Foxlin, IEEE CG&A 25(6), 2005,
doi:10.1109/MCG.2005.140; Nilsson, Skog, Händel, Rantakokko, "Foot-mounted INS for everybody —
an open-source embedded implementation", IEEE/ION PLANS 2012, doi:10.1109/PLANS.2012.6236875).
The error state is ``δx = (δp, δv, δθ)`` (position, velocity, global attitude error, 9 states);
attitude errors are applied on the left, ``q ← exp(δθ) ⊗ q``. Heading is unobservable from
ZUPTs: it drifts with the gyro bias; combine with a heading reference where one exists.

Stance comes in as a weight per sample in ``[0, 1]``: 1 applies a full ZUPT with noise
``sigma_zupt``, ``w`` in between inflates the measurement noise to ``sigma_zupt² / w`` (a soft,
differentiable ZUPT for fitting detector parameters), 0 skips the update. A boolean stance mask
is the special case of 0/1 weights.
"""

from __future__ import annotations

from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp

from .._conventions import GRAVITY_M_S2
from .._custom_types import Array, ArrayLike, Float
from .._rotations import (
    quat_exp,
    quat_from_two_vectors,
    quat_mul,
    quat_normalize,
    quat_rotate,
    quat_to_matrix,
)

__all__ = ["ZuptConfig", "ZuptState", "ZuptOutput", "zupt_init", "zupt_step", "zupt_run"]


class ZuptConfig(eqx.Module):
    """Noise parameters of the foot INS (all traced: they can be fitted).

    Attributes:
        sigma_acc: accelerometer white noise (m/s² per sample) driving velocity uncertainty.
        sigma_gyr: gyroscope white noise (rad/s per sample) driving attitude uncertainty.
        sigma_zupt: zero-velocity measurement std (m/s); the foot is never perfectly still.
        gravity: local gravity magnitude (m/s²).
        init_tilt_samples: how many leading samples (assumed still) set the initial tilt (static).
    """

    sigma_acc: Float[Array, ""] | float = 0.5
    sigma_gyr: Float[Array, ""] | float = 0.01
    sigma_zupt: Float[Array, ""] | float = 0.01
    gravity: Float[Array, ""] | float = GRAVITY_M_S2
    init_tilt_samples: int = eqx.field(static=True, default=20)


class ZuptState(NamedTuple):
    pos: Float[Array, "3"]
    vel: Float[Array, "3"]
    q: Float[Array, "4"]
    P: Float[Array, "9 9"]


class ZuptOutput(NamedTuple):
    """Per-sample results, each ``(T, ...)``: position (m, world ENU), velocity (m/s),
    ``q_world_sensor`` and the position standard deviation (m)."""

    pos: Float[Array, "time 3"]
    vel: Float[Array, "time 3"]
    q: Float[Array, "time 4"]
    pos_std: Float[Array, "time 3"]


def _skew(v: Array) -> Array:
    z = jnp.zeros_like(v[..., 0])
    return jnp.stack(
        [
            jnp.stack([z, -v[..., 2], v[..., 1]], -1),
            jnp.stack([v[..., 2], z, -v[..., 0]], -1),
            jnp.stack([-v[..., 1], v[..., 0], z], -1),
        ],
        -2,
    )


def zupt_init(
    config: ZuptConfig, acc: ArrayLike, heading_rad: ArrayLike = 0.0, pos: ArrayLike | None = None
) -> ZuptState:
    """Initial state: tilt from the mean of the first ``init_tilt_samples`` accelerometer
    samples (the foot must be still there), the given heading, zero velocity.

    Args:
        acc: ``(T, 3)`` specific force (m/s²); only the leading samples are used.
        heading_rad: initial yaw about world ``z`` (rad), e.g. from a magnetometer.
        pos: initial world position (m), default the origin.
    """
    acc = jnp.asarray(acc)
    if acc.ndim != 2 or acc.shape[-1] != 3:
        raise ValueError(f"acc must have shape (T, 3), got {tuple(acc.shape)}")
    n = min(config.init_tilt_samples, acc.shape[0])
    f0 = jnp.mean(acc[:n], axis=0)
    up = jnp.asarray([0.0, 0.0, 1.0], dtype=acc.dtype)
    q_tilt = quat_from_two_vectors(f0, up)  # rotates the measured "up" onto world up
    yaw = jnp.asarray(heading_rad, dtype=acc.dtype)
    q_yaw = jnp.stack([jnp.cos(yaw / 2), 0.0 * yaw, 0.0 * yaw, jnp.sin(yaw / 2)])
    q = quat_mul(q_yaw, q_tilt)
    p0 = jnp.zeros(3, acc.dtype) if pos is None else jnp.asarray(pos, dtype=acc.dtype)
    P = jnp.diag(jnp.asarray([1e-8] * 3 + [1e-6] * 3 + [1e-4, 1e-4, 1e-8], dtype=acc.dtype))
    return ZuptState(p0, jnp.zeros(3, acc.dtype), q, P)


def zupt_step(
    config: ZuptConfig,
    state: ZuptState,
    acc: Array,
    gyr: Array,
    dt: Array,
    weight: Array,
) -> tuple[ZuptState, tuple[Array, Array, Array, Array]]:
    """One propagation (gyro/accelerometer at this sample over ``dt``) and, when
    ``weight > 0``, a zero-velocity update. Pure; the live path can call it sample by sample."""
    dtype = acc.dtype
    g = jnp.asarray(config.gravity, dtype)
    # --- propagate the nominal state (first-order attitude, trapezoid-free velocity)
    q = quat_normalize(quat_mul(state.q, quat_exp(gyr * dt)))
    f_world = quat_rotate(q, acc)
    a_world = f_world - jnp.stack([0.0 * g, 0.0 * g, g])
    vel = state.vel + a_world * dt
    pos = state.pos + state.vel * dt + 0.5 * a_world * dt * dt
    # --- propagate the error covariance
    eye = jnp.eye(3, dtype=dtype)
    zero = jnp.zeros((3, 3), dtype)
    F = jnp.block(
        [
            [eye, eye * dt, zero],
            [zero, eye, -_skew(f_world) * dt],
            [zero, zero, eye],
        ]
    )
    R_ws = quat_to_matrix(q)
    sa = jnp.asarray(config.sigma_acc, dtype)
    sg = jnp.asarray(config.sigma_gyr, dtype)
    Gv = R_ws * dt
    Gq = -R_ws * dt
    Q = jnp.block(
        [
            [zero, zero, zero],
            [zero, sa**2 * (Gv @ Gv.T), zero],
            [zero, zero, sg**2 * (Gq @ Gq.T)],
        ]
    )
    P = F @ state.P @ F.T + Q
    # --- zero-velocity update with noise sigma^2 / weight (skipped at weight 0)
    w = jnp.clip(jnp.asarray(weight, dtype), 0.0, 1.0)
    active = w > 1e-6
    w_safe = jnp.where(active, w, 1.0)
    sz = jnp.asarray(config.sigma_zupt, dtype)
    H = jnp.concatenate([zero, eye, zero], axis=1)  # (3, 9)
    S = H @ P @ H.T + eye * (sz**2 / w_safe)
    K = jnp.linalg.solve(S, H @ P).T  # (9, 3): P H^T S^-1 (S, P symmetric)
    dx = K @ (-vel)
    I_KH = jnp.eye(9, dtype=dtype) - K @ H
    P_upd = I_KH @ P @ I_KH.T + K @ (eye * (sz**2 / w_safe)) @ K.T
    pos_u = pos + dx[:3]
    vel_u = vel + dx[3:6]
    q_u = quat_normalize(quat_mul(quat_exp(dx[6:]), q))
    pos = jnp.where(active, pos_u, pos)
    vel = jnp.where(active, vel_u, vel)
    q = jnp.where(active, q_u, q)
    P = jnp.where(active, P_upd, P)
    P = 0.5 * (P + P.T)
    new = ZuptState(pos, vel, q, P)
    pos_std = jnp.sqrt(jnp.maximum(jnp.diagonal(P)[:3], 0.0))
    return new, (pos, vel, q, pos_std)


def zupt_run(
    config: ZuptConfig,
    acc: ArrayLike,
    gyr: ArrayLike,
    stance: ArrayLike,
    dt: ArrayLike,
    *,
    heading_rad: ArrayLike = 0.0,
    pos0: ArrayLike | None = None,
) -> ZuptOutput:
    """Run the foot INS over a whole recording (``lax.scan`` of :func:`zupt_step`).

    Args:
        config: noise parameters.
        acc: ``(T, 3)`` specific force (m/s², sensor frame).
        gyr: ``(T, 3)`` angular rate (rad/s, sensor frame).
        stance: ``(T,)`` bool mask or weights in ``[0, 1]`` (1 = foot still).
        dt: scalar sample interval (s) or ``(T,)`` intervals (variable sampling).
        heading_rad: initial yaw (rad) about world ``z``.
        pos0: initial position (m, world).

    Returns:
        :class:`ZuptOutput` with ``(T, ·)`` arrays. Differentiable with respect to the
        config's noise levels, soft stance weights and the inputs.
    """
    acc = jnp.asarray(acc)
    gyr = jnp.asarray(gyr, dtype=acc.dtype)
    if acc.ndim != 2 or acc.shape[-1] != 3 or gyr.shape != acc.shape:
        raise ValueError(
            f"acc and gyr must both have shape (T, 3); got {tuple(acc.shape)}, {tuple(gyr.shape)}"
        )
    t = acc.shape[0]
    w = jnp.asarray(stance, dtype=acc.dtype)
    if w.shape != (t,):
        raise ValueError(f"stance must have shape ({t},), got {tuple(w.shape)}")
    dt = jnp.broadcast_to(jnp.asarray(dt, dtype=acc.dtype), (t,))
    state = zupt_init(config, acc, heading_rad, pos0)

    def body(s, x):
        return zupt_step(config, s, *x)

    _, (pos, vel, q, std) = jax.lax.scan(body, state, (acc, gyr, dt, w))
    return ZuptOutput(pos, vel, q, std)
