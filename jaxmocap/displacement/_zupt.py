"""Zero-velocity-aided inertial navigation of a foot (error-state Kalman filter with ZUPT).

A strapdown integration of one foot IMU in the ENU world frame, corrected whenever the foot is
in stance by the pseudo-measurement "velocity is zero" (Foxlin, IEEE CG&A 25(6), 2005,
doi:10.1109/MCG.2005.140; Nilsson, Skog, Händel, Rantakokko, "Foot-mounted INS for everybody —
an open-source embedded implementation", IEEE/ION PLANS 2012, doi:10.1109/PLANS.2012.6236875).
The error state is ``δx = (δp, δv, δθ, δb_a, δb_g)`` (position, velocity, global attitude
error, accelerometer and gyroscope bias; 15 states); attitude errors are applied on the left,
``q ← exp(δθ) ⊗ q``, and the biases are subtracted from the readings, ``f = acc − b_a``,
``ω = gyr − b_g``. With ``acc_bias_std = gyr_bias_std = 0`` (the default) the bias states
stay at zero and the filter is the classic 9-state one. The specific force of each interval
is rotated with the attitude at the interval's midpoint (the end-point attitude lags a foot
that pitches at up to 10 rad/s in swing and overestimated strides by about 1 % at 100 Hz).
Heading is unobservable from ZUPTs: it drifts with the gyro bias; combine with a heading
reference where one exists (:func:`~jaxmocap.displacement.fused_displacement` does).

Stance comes in as a weight per sample in ``[0, 1]``: 1 applies a full ZUPT with noise
``sigma_zupt``, ``w`` in between inflates the measurement noise to ``sigma_zupt² / w`` (a soft,
differentiable ZUPT for fitting detector parameters), 0 skips the update. A boolean stance mask
is the special case of 0/1 weights.

Sampling noise. A sampled accelerometer integrated over ``dt`` misses what the signal does
between samples: for a signal linear between samples the rectangle rule is off by
``½ (f_k − f_{k−1}) dt`` in velocity, along the change of the signal, and by more where a peak
falls between samples (aliasing). In walking this is no small effect: at heel strike the
specific force changes by 5-15 g within a few samples. On the gaitmap walk (204.8 Hz) the
velocity error a swing brings to the next zero-velocity update grows in its last fifth (the
landing) as much as in the four fifths before it, while the white-noise model spreads it evenly
over the swing; the filter then takes the position correction ``≈ δv·T_swing/2`` that a steady
drift would need, and the stride length error followed the forward velocity innovation
(−17 cm per m/s, r = −0.86; ``benchmarks/results/bench_gaitmap.md``). ``acc_sampling_noise =
c_a`` adds the covariance of ``c_a (f_k − f_{k−1})`` rotated into the world (rank one along the
change, ``sampling_noise="directional"``, the default; ``"isotropic"`` spreads its variance
over all axes) to the sample's accelerometer noise; ``gyr_sampling_noise`` does the same for
the gyroscope and the attitude. ``c = ½`` is the linear-signal bound above, not a fitted value.
Sensors that deliver integrated increments (Δv, Δθ over each interval) instead of point samples
have no such error: set 0 for them.

``level_floor`` adds a second pseudo-measurement at every zero-velocity sample: the foot's height
equals its starting height with std ``sigma_floor`` (level walking). It bounds the vertical
drift that ZUPTs alone leave (velocity errors in swing integrate into height); do not use it on
stairs or slopes.
"""

from __future__ import annotations

from typing import NamedTuple

import equinox as eqx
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

__all__ = ["ZuptConfig", "ZuptState", "ZuptOutput", "zupt_init", "zupt_step"]

N_ERR = 15  # error states per foot: δp, δv, δθ, δb_a, δb_g


class ZuptConfig(eqx.Module):
    """Noise parameters of the foot INS (all traced: they can be fitted).

    Attributes:
        sigma_acc: accelerometer white noise (m/s² per sample) driving velocity uncertainty.
        sigma_gyr: gyroscope white noise (rad/s per sample) driving attitude uncertainty.
        sigma_zupt: zero-velocity measurement std (m/s); the foot is never perfectly still.
        acc_bias_std: prior std of the accelerometer bias (m/s², per axis); 0 disables the
            bias states (classic 9-state filter).
        acc_bias_rw: random walk of the accelerometer bias (m/s²/√s).
        gyr_bias_std: prior std of the gyroscope bias (rad/s, per axis); 0 disables them.
        gyr_bias_rw: random walk of the gyroscope bias (rad/s/√s).
        sigma_floor: std (m) of the level-floor height measurement at zero-velocity samples.
        acc_sampling_noise: dimensionless ``c_a``: each sample's accelerometer noise gains the
            covariance of ``c_a (f_k − f_{k−1})`` (the change of the specific force since the
            previous sample, rotated into the world): the integration error of a sampled signal
            (see "Sampling noise" in the module docstring). 0 (default) turns it off; 0.5 is
            the bound for a signal linear between samples.
        gyr_sampling_noise: the same for the gyroscope, ``c_g (ω_k − ω_{k−1})``, on the
            attitude error.
        gravity: local gravity magnitude (m/s²).
        level_floor: apply the level-floor height measurement (static).
        sampling_noise: ``"directional"`` (default): the sampling noise of a sample lies along
            the change of the reading (rank-one covariance of the world-frame vector, as the
            integration error of that sample does); ``"isotropic"``: the same variance on
            every axis (static).
        smoother: :func:`~jaxmocap.displacement.zupt_run` returns the offline
            Rauch-Tung-Striebel smoothed trajectory
            (:func:`~jaxmocap.displacement.zupt_smooth`) instead of the causal filter's (static).
        init_tilt_samples: how many leading samples (assumed still) set the initial tilt (static).
    """

    sigma_acc: Float[Array, ""] | float = 0.5
    sigma_gyr: Float[Array, ""] | float = 0.01
    sigma_zupt: Float[Array, ""] | float = 0.01
    acc_bias_std: Float[Array, ""] | float = 0.0
    acc_bias_rw: Float[Array, ""] | float = 0.0
    gyr_bias_std: Float[Array, ""] | float = 0.0
    gyr_bias_rw: Float[Array, ""] | float = 0.0
    sigma_floor: Float[Array, ""] | float = 0.01
    acc_sampling_noise: Float[Array, ""] | float = 0.0
    gyr_sampling_noise: Float[Array, ""] | float = 0.0
    gravity: Float[Array, ""] | float = GRAVITY_M_S2
    level_floor: bool = eqx.field(static=True, default=False)
    smoother: bool = eqx.field(static=True, default=False)
    sampling_noise: str = eqx.field(static=True, default="directional")
    init_tilt_samples: int = eqx.field(static=True, default=20)


class ZuptState(NamedTuple):
    """Nominal state of one foot and the error covariance ``P (15, 15)``
    (order δp, δv, δθ, δb_a, δb_g); ``floor_z`` is the level-floor height (m); ``acc_prev`` and
    ``gyr_prev`` are the previous sample's readings (sensor frame), for the sampling noise."""

    pos: Float[Array, "3"]
    vel: Float[Array, "3"]
    q: Float[Array, "4"]
    P: Float[Array, "15 15"]
    acc_bias: Float[Array, "3"]
    floor_z: Float[Array, ""]
    gyr_bias: Float[Array, "3"]
    acc_prev: Float[Array, "3"]
    gyr_prev: Float[Array, "3"]


class ZuptOutput(NamedTuple):
    """Per-sample results, each ``(T, ...)``: position (m, world ENU), velocity (m/s),
    ``q_world_sensor``, the position standard deviation (m) and the accelerometer bias
    estimate (m/s², sensor frame)."""

    pos: Float[Array, "time 3"]
    vel: Float[Array, "time 3"]
    q: Float[Array, "time 4"]
    pos_std: Float[Array, "time 3"]
    acc_bias: Float[Array, "time 3"]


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


def initial_attitude(config: ZuptConfig, acc: Array, heading_rad: ArrayLike) -> Array:
    """``q_world_sensor`` from the mean of the leading still samples and a heading (rad)."""
    n = min(config.init_tilt_samples, acc.shape[0])
    f0 = jnp.mean(acc[:n], axis=0)
    up = jnp.asarray([0.0, 0.0, 1.0], dtype=acc.dtype)
    q_tilt = quat_from_two_vectors(f0, up)  # rotates the measured "up" onto world up
    yaw = jnp.asarray(heading_rad, dtype=acc.dtype)
    q_yaw = jnp.stack([jnp.cos(yaw / 2), 0.0 * yaw, 0.0 * yaw, jnp.sin(yaw / 2)])
    return quat_mul(q_yaw, q_tilt)


def initial_covariance(config: ZuptConfig, dtype) -> Array:
    """``(15, 15)`` initial error covariance: still, level, known position; bias priors."""
    sb = jnp.asarray(config.acc_bias_std, dtype) ** 2
    sg = jnp.asarray(config.gyr_bias_std, dtype) ** 2
    d = jnp.concatenate(
        [
            jnp.asarray([1e-8] * 3 + [1e-6] * 3 + [1e-4, 1e-4, 1e-8], dtype),
            jnp.full((3,), sb),
            jnp.full((3,), sg),
        ]
    )
    return jnp.diag(d)


def zupt_init(
    config: ZuptConfig,
    acc: ArrayLike,
    heading_rad: ArrayLike = 0.0,
    pos: ArrayLike | None = None,
    gyr: ArrayLike | None = None,
) -> ZuptState:
    """Initial state: tilt from the mean of the first ``init_tilt_samples`` accelerometer
    samples (the foot must be still there), the given heading, zero velocity and bias.

    Args:
        acc: ``(T, 3)`` specific force (m/s²); only the leading samples are used.
        heading_rad: initial yaw about world ``z`` (rad), e.g. from a magnetometer.
        pos: initial world position (m), default the origin; its height is the level floor.
        gyr: ``(T, 3)`` angular rate (rad/s); its first sample starts the sampling-noise
            differences (default zeros: a live start at rest).
    """
    acc = jnp.asarray(acc)
    if acc.ndim != 2 or acc.shape[-1] != 3:
        raise ValueError(f"acc must have shape (T, 3), got {tuple(acc.shape)}")
    q = initial_attitude(config, acc, heading_rad)
    p0 = jnp.zeros(3, acc.dtype) if pos is None else jnp.asarray(pos, dtype=acc.dtype)
    P = initial_covariance(config, acc.dtype)
    z3 = jnp.zeros(3, acc.dtype)
    g0 = jnp.zeros(3, acc.dtype) if gyr is None else jnp.asarray(gyr, acc.dtype)[0]
    return ZuptState(p0, z3, q, P, z3, p0[2], z3, acc[0], g0)


def propagate(
    config: ZuptConfig,
    pos: Array,
    vel: Array,
    q: Array,
    acc_bias: Array,
    gyr_bias: Array,
    acc: Array,
    gyr: Array,
    dt: Array,
    acc_extra: Array | None = None,
    gyr_extra: Array | None = None,
    directional: bool = True,
) -> tuple[Array, Array, Array, Array, Array]:
    """Strapdown step of one foot: ``(pos, vel, q, F (15, 15), Q (15, 15))``.

    ``acc_extra`` (m/s², sensor frame) and ``gyr_extra`` (rad/s, sensor frame) are this
    sample's sampling-noise vectors (``c (x_k − x_{k−1})``): ``directional`` adds the rank-one
    covariance ``(R u)(R u)ᵀ dt²`` of the world-frame vector, otherwise ``‖u‖² dt² I``.

    Attitude update ``q ← q ⊗ exp((gyr − b_g) dt)``, specific force ``acc − b_a`` rotated into
    the world with the midpoint attitude, gravity removed; ``F`` and ``Q`` propagate the error
    state."""
    dtype = acc.dtype
    g = jnp.asarray(config.gravity, dtype)
    w_dt = (gyr - gyr_bias) * dt
    q_mid = quat_normalize(quat_mul(q, quat_exp(0.5 * w_dt)))
    q = quat_normalize(quat_mul(q, quat_exp(w_dt)))
    f_world = quat_rotate(q_mid, acc - acc_bias)
    a_world = f_world - jnp.stack([0.0 * g, 0.0 * g, g])
    pos_n = pos + vel * dt + 0.5 * a_world * dt * dt
    vel_n = vel + a_world * dt
    eye = jnp.eye(3, dtype=dtype)
    zero = jnp.zeros((3, 3), dtype)
    R_ws = quat_to_matrix(q)
    F = jnp.block(
        [
            [eye, eye * dt, zero, zero, zero],
            [zero, eye, -_skew(f_world) * dt, -R_ws * dt, zero],
            [zero, zero, eye, zero, -R_ws * dt],
            [zero, zero, zero, eye, zero],
            [zero, zero, zero, zero, eye],
        ]
    )
    sa2 = jnp.asarray(config.sigma_acc, dtype) ** 2
    sg2 = jnp.asarray(config.sigma_gyr, dtype) ** 2
    sb = jnp.asarray(config.acc_bias_rw, dtype)
    sbg = jnp.asarray(config.gyr_bias_rw, dtype)
    # R R^T = I: isotropic white noise stays isotropic in the world frame
    Q = jnp.diag(
        jnp.concatenate(
            [
                jnp.zeros(3, dtype),
                jnp.full((3,), sa2 * dt**2),
                jnp.full((3,), sg2 * dt**2),
                jnp.full((3,), sb**2 * dt),
                jnp.full((3,), sbg**2 * dt),
            ]
        )
    )
    for extra, rot, i in ((acc_extra, quat_to_matrix(q_mid), 3), (gyr_extra, R_ws, 6)):
        if extra is None:
            continue
        u = rot @ extra
        blk = jnp.outer(u, u) if directional else jnp.sum(u * u) * eye
        Q = Q.at[i : i + 3, i : i + 3].add(blk * dt**2)
    return pos_n, vel_n, q, F, Q


def kalman_update(
    P: Array, dx: Array, H: Array, innovation: Array, R: Array, active: ArrayLike
) -> tuple[Array, Array]:
    """One (sequential) Kalman update of an error state.

    ``innovation`` is ``z − h(nominal)`` (the measurement minus its prediction from the
    nominal state); the already accumulated correction ``dx`` is accounted for, so several
    updates can run before the correction is injected. Joseph form. Skipped where not
    ``active`` (values and gradients pass through unchanged).

    Returns:
        ``(dx, P)`` updated.
    """
    S = H @ P @ H.T + R
    K = _solve_small(S, H @ P).T  # P H^T S^-1 (S, P symmetric)
    dx_u = dx + K @ (innovation - H @ dx)
    I_KH = jnp.eye(P.shape[0], dtype=P.dtype) - K @ H
    P_u = I_KH @ P @ I_KH.T + K @ R @ K.T
    return jnp.where(active, dx_u, dx), jnp.where(active, P_u, P)


def _solve_small(S: Array, B: Array) -> Array:
    """``S⁻¹ B`` for the innovation covariance ``S`` of a Kalman update: by division (1×1) or
    the adjugate (3×3, the ZUPT, attitude and chain measurements), else ``jnp.linalg.solve``.

    XLA:CPU runs ``solve`` as a LAPACK call per matrix (per foot, trial and sample inside the
    filter's scan): the closed forms are elementwise and fuse with the rest of the step
    (measured: the cohort's batched foot INS 2.2x faster; trajectories equal to ~1e-13
    relative). ``S`` is symmetric positive definite (``H P Hᵀ + R``, ``R > 0``)."""
    n = S.shape[-1]
    if n == 1:
        return B / S[..., :1, :1]
    if n != 3:
        return jnp.linalg.solve(S, B)
    (a, b, c), (d, e, f), (g, h, i) = [[S[..., r, k] for k in range(3)] for r in range(3)]
    cof = [
        [e * i - f * h, c * h - b * i, b * f - c * e],
        [f * g - d * i, a * i - c * g, c * d - a * f],
        [d * h - e * g, b * g - a * h, a * e - b * d],
    ]
    det = a * cof[0][0] + b * cof[1][0] + c * cof[2][0]
    inv = jnp.stack([jnp.stack(row, -1) for row in cof], -2) / det[..., None, None]
    return inv @ B


def soft_noise(sigma: ArrayLike, weight: ArrayLike, dtype) -> tuple[Array, Array]:
    """``(active, sigma² / w)`` for a soft measurement of weight ``w`` in ``[0, 1]``."""
    w = jnp.clip(jnp.asarray(weight, dtype), 0.0, 1.0)
    active = w > 1e-6
    w_safe = jnp.where(active, w, 1.0)
    return active, jnp.asarray(sigma, dtype) ** 2 / w_safe


def inject(pos, vel, q, acc_bias, gyr_bias, dx):
    """Apply an error-state correction ``dx (15,)`` to one foot's nominal state."""
    return (
        pos + dx[:3],
        vel + dx[3:6],
        quat_normalize(quat_mul(quat_exp(dx[6:9]), q)),
        acc_bias + dx[9:12],
        gyr_bias + dx[12:15],
    )


def filter_step(
    config: ZuptConfig,
    state: ZuptState,
    acc: Array,
    gyr: Array,
    dt: Array,
    weight: Array,
) -> tuple[ZuptState, tuple[Array, Array, Array]]:
    """:func:`zupt_step` that also returns what a smoother needs: ``(F (15, 15), Q (15, 15),
    dx (15,))``, the error transition and process noise of this sample's propagation and the
    correction injected at this sample (zero without an update)."""
    dtype = acc.dtype
    ca = jnp.asarray(config.acc_sampling_noise, dtype)
    cg = jnp.asarray(config.gyr_sampling_noise, dtype)
    pos, vel, q, F, Q = propagate(
        config,
        state.pos,
        state.vel,
        state.q,
        state.acc_bias,
        state.gyr_bias,
        acc,
        gyr,
        dt,
        ca * (acc - state.acc_prev),
        cg * (gyr - state.gyr_prev),
        config.sampling_noise == "directional",
    )
    P = F @ state.P @ F.T + Q
    eye = jnp.eye(3, dtype=dtype)
    dx = jnp.zeros(N_ERR, dtype)
    active, r = soft_noise(config.sigma_zupt, weight, dtype)
    H = jnp.zeros((3, N_ERR), dtype).at[:, 3:6].set(eye)
    dx, P = kalman_update(P, dx, H, -vel, eye * r, active)
    if config.level_floor:
        active_f, rf = soft_noise(config.sigma_floor, weight, dtype)
        Hf = jnp.zeros((1, N_ERR), dtype).at[0, 2].set(1.0)
        dx, P = kalman_update(P, dx, Hf, (state.floor_z - pos[2])[None], rf[None, None], active_f)
    pos, vel, q, ba, bg = inject(pos, vel, q, state.acc_bias, state.gyr_bias, dx)
    P = 0.5 * (P + P.T)
    new = ZuptState(pos, vel, q, P, ba, state.floor_z, bg, acc, gyr)
    return new, (F, Q, dx)


def zupt_step(
    config: ZuptConfig,
    state: ZuptState,
    acc: Array,
    gyr: Array,
    dt: Array,
    weight: Array,
) -> tuple[ZuptState, tuple[Array, Array, Array, Array, Array]]:
    """One propagation (gyro/accelerometer at this sample over ``dt``) and, when
    ``weight > 0``, a zero-velocity update (and the level-floor update if configured). Pure;
    the live path can call it sample by sample.

    Returns:
        ``(state, (pos, vel, q, pos_std, acc_bias))`` after this sample.
    """
    new, _ = filter_step(config, state, acc, gyr, dt, weight)
    pos_std = jnp.sqrt(jnp.maximum(jnp.diagonal(new.P)[:3], 0.0))
    return new, (new.pos, new.vel, new.q, pos_std, new.acc_bias)


def check_inputs(acc: ArrayLike, gyr: ArrayLike, stance: ArrayLike, dt: ArrayLike):
    """``(acc, gyr, weights, dt (T,))`` as arrays of ``acc``'s dtype; ``ValueError`` on bad
    shapes (outside jit)."""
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
    dt = jnp.asarray(dt, dtype=acc.dtype)
    if dt.ndim > 1 or (dt.ndim == 1 and dt.shape != (t,)):
        raise ValueError(f"dt must be a scalar or have shape ({t},), got {tuple(dt.shape)}")
    return acc, gyr, w, jnp.broadcast_to(dt, (t,))
