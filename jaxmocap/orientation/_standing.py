"""Standing still: the samples where every sensor of a trial is still at once (windowed angular
rate and acceleration deviation below thresholds), the standing pose of the alignment."""

from __future__ import annotations

import jax.numpy as jnp

from .._custom_types import Array, ArrayLike, Bool, Float

__all__ = ["detect_still"]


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
    sampling_rate_hz: float,
    *,
    window_s: float = 0.5,
    gyr_rms_threshold_rad_s: float = 0.1,
    acc_std_threshold_m_s2: float = 0.4,
) -> Bool[Array, " T"]:
    """Samples where every sensor is still: windowed ``|ω|`` and ``|a - mean a|`` below thresholds.

    The trial-wide counterpart of :func:`jaxmocap.calibrate.detect_still` (one sensor, the
    variance of both signals, a minimum duration): the thresholds are named alike, by the
    statistic they bound.

    Args:
        gyr: ``(T, N, 3)`` rad/s; acc: ``(T, N, 3)`` m/s² (sensor frames, N sensors).
        sampling_rate_hz: sampling rate.
        window_s: moving window, s.
        gyr_rms_threshold_rad_s: still if the window's RMS angular rate ``sqrt(mean |ω|²)`` is
            below this (rad/s; the raw rate, so a gyroscope bias counts as motion).
        acc_std_threshold_m_s2: and the window's ``sqrt(mean |a - mean a|²)`` (the same
            statistic as :func:`jaxmocap.calibrate.detect_still`'s) below this (m/s²).

    Returns:
        ``(T,)`` bool mask.
    """
    gyr = jnp.asarray(gyr)
    acc = jnp.asarray(acc, gyr.dtype)
    if gyr.ndim != 3 or gyr.shape[-1] != 3 or acc.shape != gyr.shape:
        raise ValueError(
            f"detect_still: gyr and acc must be (T, N, 3) alike, got {gyr.shape}, {acc.shape}"
        )
    n = max(int(round(window_s * sampling_rate_hz)), 1)
    g2 = _moving_mean(jnp.sum(gyr * gyr, axis=-1), n)
    am = _moving_mean(acc, n)
    a2 = _moving_mean(jnp.sum((acc - am) ** 2, axis=-1), n)
    still = (g2 < gyr_rms_threshold_rad_s**2) & (a2 < acc_std_threshold_m_s2**2)
    return jnp.all(still, axis=1)
