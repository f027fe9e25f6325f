"""Offline Rauch-Tung-Striebel smoother over the zero-velocity-aided foot INS.

The causal filter of :mod:`._zupt` learns at the first zero-velocity sample of a stance how
much velocity error the swing before it accumulated, and corrects the position only through the
cross-covariance it has at that sample. Offline, every sample can use the whole recording: a
backward Rauch-Tung-Striebel pass (Rauch, Tung, Striebel, AIAA J. 3(8), 1965,
doi:10.2514/3.3166) spreads each correction back over the swing in proportion to where the
model says the error entered, the standard offline improvement of foot-mounted INS (e.g.
Colomar, Nilsson, Händel, "Smoothing for ZUPT-aided INSs", IPIN 2012,
doi:10.1109/IPIN.2012.6418869).

Error-state form. The forward filter resets its error state after each injection, so at sample
``k`` its posterior error ``δx_k`` (relative to the corrected nominal ``x̂_k``) has mean 0 and
covariance ``P_k``; the prediction to ``k+1`` has ``P⁻_{k+1} = F_{k+1} P_k F_{k+1}ᵀ + Q_{k+1}``
and the update injects ``d_{k+1}``. With ``e_k`` the smoothed error relative to ``x̂_k``
(``e_{T-1} = 0``), relative to the *predicted* nominal at ``k+1`` it is ``e_{k+1} + d_{k+1}``,
and the RTS recursion reads

    C_k   = P_k F_{k+1}ᵀ (P⁻_{k+1})⁻¹
    e_k   = C_k (e_{k+1} + d_{k+1})
    P^s_k = P_k + C_k (P^s_{k+1} − P⁻_{k+1}) C_kᵀ

and the smoothed state is ``x̂_k ⊕ e_k`` (position, velocity and biases added, attitude
``exp(e_θ) ⊗ q``; the attitude composition is first order in ``e_θ``, like the filter's own).
``P⁻`` is solved in Jacobi-scaled form (unit diagonal), and error states with exactly zero
variance (the bias states when their prior is 0) are decoupled, where they would make ``P⁻``
singular. Everything is one forward and one backward ``lax.scan``: jit, vmap and grad work.

Memory: the forward pass keeps ``P_k``, ``F_k`` and ``Q_k`` per sample (3 × 225 numbers),
about 5.4 kB per sample in float64 (43 MB for a 40 s walk at 200 Hz; more under ``grad``).
"""

from __future__ import annotations

from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp

from .._custom_types import Array, ArrayLike
from ._zupt import (
    ZuptConfig,
    ZuptOutput,
    ZuptState,
    check_inputs,
    filter_step,
    inject,
    zupt_init,
)

__all__ = [
    "zupt_smooth",
    "smooth_from",
    "rts_gain",
    "calibrate_sampling_noise",
    "SamplingNoiseFit",
    "onset_nis",
]


def rts_gain(P: Array, F: Array, Q: Array) -> tuple[Array, Array]:
    """RTS gain ``C = P Fᵀ (F P Fᵀ + Q)⁻¹`` and the prediction ``P⁻ = F P Fᵀ + Q``.

    Args:
        P: ``(n, n)`` posterior covariance at ``k``.
        F: ``(n, n)`` error transition from ``k`` to ``k+1``.
        Q: ``(n, n)`` process noise of that transition.

    Returns:
        ``(C (n, n), P⁻ (n, n))``. States whose predicted variance is exactly zero get a zero
        column in ``C`` (they carry no information); the others are solved after scaling
        ``P⁻`` to unit diagonal, which keeps float32 usable when variances span decades.
    """
    FP = F @ P
    P_pred = FP @ F.T + Q
    P_pred = 0.5 * (P_pred + P_pred.T)
    d = jnp.diagonal(P_pred)
    zero = d <= 0.0
    s = jnp.where(zero, 0.0, jax.lax.rsqrt(jnp.where(zero, 1.0, d)))
    Pn = s[:, None] * P_pred * s[None, :] + jnp.diag(zero.astype(P.dtype))
    L = jnp.linalg.cholesky(Pn)
    # C^T = P_pred^-1 F P = S Pn^-1 S F P  (S = diag(s))
    y = jax.scipy.linalg.cho_solve((L, True), s[:, None] * FP)
    return (s[:, None] * y).T, P_pred


def zupt_smooth(
    config: ZuptConfig,
    acc: ArrayLike,
    gyr: ArrayLike,
    stance: ArrayLike,
    dt: ArrayLike,
    *,
    heading_rad: ArrayLike = 0.0,
    pos0: ArrayLike | None = None,
) -> ZuptOutput:
    """Foot INS trajectory smoothed over the whole recording (forward ZUPT ESKF + backward RTS).

    Same inputs and output type as :func:`~jaxmocap.displacement.zupt_run` (which calls this
    when ``config.smoother`` is set).

    Args:
        config: noise parameters (:class:`~jaxmocap.displacement.ZuptConfig`).
        acc: ``(T, 3)`` specific force (m/s², sensor frame).
        gyr: ``(T, 3)`` angular rate (rad/s, sensor frame).
        stance: ``(T,)`` bool mask or weights in ``[0, 1]`` (1 = foot still).
        dt: scalar sample interval (s) or ``(T,)`` intervals.
        heading_rad: initial yaw (rad) about world ``z``.
        pos0: initial position (m, world).

    Returns:
        :class:`~jaxmocap.displacement.ZuptOutput`: smoothed position (m, world ENU),
        velocity (m/s), ``q_world_sensor``, the smoothed position std (m) and accelerometer
        bias (m/s², sensor frame). The last sample equals the filter's (nothing comes after
        it). Differentiable with respect to the noise levels, soft stance weights and inputs.
    """
    acc, gyr, w, dt = check_inputs(acc, gyr, stance, dt)
    state = zupt_init(config, acc, heading_rad, pos0, gyr)
    return smooth_from(config, state, acc, gyr, dt, w)


def smooth_from(
    config: ZuptConfig, state: ZuptState, acc: Array, gyr: Array, dt: Array, weight: Array
) -> ZuptOutput:
    """:func:`zupt_smooth` from a given initial state (e.g. a custom prior covariance).

    Args:
        config: noise parameters.
        state: the state before the first sample (:func:`~jaxmocap.displacement.zupt_init`).
        acc, gyr: ``(T, 3)`` readings (m/s², rad/s, sensor frame).
        dt: ``(T,)`` sample intervals (s).
        weight: ``(T,)`` zero-velocity weights in ``[0, 1]``.

    Returns:
        The smoothed :class:`~jaxmocap.displacement.ZuptOutput`.
    """

    def forward(s, x):
        new, (F, Q, dx) = filter_step(config, s, *x)
        return new, (new.pos, new.vel, new.q, new.acc_bias, new.gyr_bias, new.P, F, Q, dx)

    _, (pos, vel, q, ba, bg, P, F, Q, dx) = jax.lax.scan(forward, state, (acc, gyr, dt, weight))

    def backward(carry, x):
        e_next, Ps_next = carry
        P_k, F_n, Q_n, dx_n = x
        C, P_pred = rts_gain(P_k, F_n, Q_n)
        e = C @ (e_next + dx_n)
        Ps = P_k + C @ (Ps_next - P_pred) @ C.T
        Ps = 0.5 * (Ps + Ps.T)
        return (e, Ps), (e, jnp.diagonal(Ps)[:3])

    n = dx.shape[-1]
    last = (jnp.zeros(n, acc.dtype), P[-1])
    _, (e, var) = jax.lax.scan(backward, last, (P[:-1], F[1:], Q[1:], dx[1:]), reverse=True)
    e = jnp.concatenate([e, jnp.zeros((1, n), acc.dtype)])
    var = jnp.concatenate([var, jnp.diagonal(P[-1])[None, :3]])
    ps, vs, qs, bas, _ = jax.vmap(inject)(pos, vel, q, ba, bg, e)
    return ZuptOutput(ps, vs, qs, jnp.sqrt(jnp.maximum(var, 0.0)), bas)


# chi-square median with 3 degrees of freedom (scipy.stats.chi2(3).median())
_CHI2_3_MEDIAN = 2.3659738843753377
_C_GRID = (0.0, 1 / 32, 1 / 16, 1 / 8, 1 / 4, 1 / 2, 1.0, 2.0, 4.0)


class SamplingNoiseFit(NamedTuple):
    """Result of :func:`calibrate_sampling_noise`.

    Attributes:
        c: the sampling-noise factor to use for ``acc_sampling_noise`` and
            ``gyr_sampling_noise`` (dimensionless).
        grid: ``(G,)`` candidate factors tried.
        median_nis: ``(G,)`` median normalised innovation squared at the stance onsets for each
            candidate (a consistent filter gives the χ²(3) median, 2.366).
        onsets: number of stance onsets (zero-velocity updates after a swing) used.
    """

    c: Array
    grid: Array
    median_nis: Array
    onsets: Array


def onset_nis(
    config: ZuptConfig, acc: Array, gyr: Array, dt: Array, weight: Array, state: ZuptState
) -> Array:
    """``(T,)`` normalised innovation squared ``νᵀ S⁻¹ ν`` of the zero-velocity update at each
    sample (``ν`` the predicted velocity, ``S`` its predicted covariance plus the ZUPT noise),
    computed whether or not the sample has an update."""

    def body(s, x):
        new, (F, Q, dx) = filter_step(config, s, *x)
        P_pred = F @ s.P @ F.T + Q
        nu = new.vel - dx[3:6]  # the velocity before this sample's update
        r = jnp.asarray(config.sigma_zupt, acc.dtype) ** 2
        S = P_pred[3:6, 3:6] + r * jnp.eye(3, dtype=acc.dtype)
        return new, nu @ jnp.linalg.solve(S, nu)

    _, nis = jax.lax.scan(body, state, (acc, gyr, dt, weight))
    return nis


def calibrate_sampling_noise(
    config: ZuptConfig,
    acc: ArrayLike,
    gyr: ArrayLike,
    stance: ArrayLike,
    dt: ArrayLike,
    *,
    grid: tuple[float, ...] = _C_GRID,
) -> SamplingNoiseFit:
    """Sampling-noise factor of a recording from the consistency of its own ZUPT innovations.

    At the first zero-velocity sample after each swing the filter predicts the velocity it
    carries with covariance ``S``; if its noise model is right, ``νᵀ S⁻¹ ν`` follows χ²(3)
    (innovation-based noise identification: Mehra, IEEE TAC 15(2), 1970,
    doi:10.1109/TAC.1970.1099422). How much error a swing brings is a property of the sensor
    and its sampling (point samples of a fast, band-limited MEMS chip show it; integrated
    increments do not), so the factor ``c`` is chosen per recording, from the IMU alone, as the
    smallest one whose median onset NIS is at most the χ²(3) median (log-linear interpolation
    between grid points; 0 if the white-noise model is already consistent, the largest grid
    value if none is). No reference enters.

    Args:
        config: the other noise parameters (its own sampling-noise factors are replaced).
        acc, gyr: ``(T, 3)`` readings (m/s², rad/s, sensor frame).
        stance: ``(T,)`` zero-velocity mask or weights (onsets: weight > ½ after ≤ ½).
        dt: scalar or ``(T,)`` sample intervals (s).
        grid: increasing candidate factors (static); the first may be 0.

    Returns:
        :class:`SamplingNoiseFit`. jit-able (the grid is vmapped: one compile).
    """
    acc, gyr, w, dt = check_inputs(acc, gyr, stance, dt)
    g = jnp.asarray(grid, acc.dtype)
    if g.ndim != 1 or g.shape[0] < 2:
        raise ValueError(f"grid must hold at least two increasing factors, got {grid}")
    on = w > 0.5
    onset = on & ~jnp.concatenate([jnp.ones(1, bool), on[:-1]])
    state = zupt_init(config, acc, 0.0, None, gyr)

    def med(c):
        cfg = eqx.tree_at(lambda m: (m.acc_sampling_noise, m.gyr_sampling_noise), config, (c, c))
        nis = onset_nis(cfg, acc, gyr, dt, w, state)
        return jnp.nanmedian(jnp.where(onset, nis, jnp.nan))

    m = jax.vmap(med)(g)
    ok = m <= _CHI2_3_MEDIAN
    i = jnp.argmax(ok)  # first consistent candidate
    i0 = jnp.maximum(i - 1, 0)
    lc0 = jnp.log(jnp.maximum(g[i0], g[1] / 2))  # a 0 entry stands for half the next one
    lc1 = jnp.log(g[i])
    lm0, lm1 = jnp.log(m[i0]), jnp.log(m[i])
    frac = jnp.clip((lm0 - jnp.log(_CHI2_3_MEDIAN)) / jnp.where(lm0 > lm1, lm0 - lm1, 1.0), 0, 1)
    c_interp = jnp.exp(lc0 + frac * (lc1 - lc0))
    c = jnp.where(~jnp.any(ok), g[-1], jnp.where(i == 0, g[0], c_interp))
    return SamplingNoiseFit(c, g, m, jnp.sum(onset))
