"""Still-period detection and gyroscope bias from still periods.

A sample is *still* when, in a centred window around it, both the gyroscope and the
accelerometer vary less than a threshold (the sum of the per-axis variances, so the test does
not depend on the unknown gyroscope bias or on which way gravity points), and it belongs to a
run of such samples at least ``min_duration_s`` long. Window lengths are static (they set array
shapes); thresholds are traced leaves, so they can be swept under ``vmap`` or differentiated
through a smooth surrogate elsewhere.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from .._custom_types import Array, Bool, Float

__all__ = [
    "GyrBias",
    "detect_still",
    "gyro_bias",
    "gyro_bias_from_still_start",
    "still_segments",
]


def _window_samples(duration_s: float, sampling_rate_hz: float, name: str) -> int:
    if not (
        isinstance(sampling_rate_hz, int | float)
        and math.isfinite(sampling_rate_hz)
        and sampling_rate_hz > 0
    ):
        raise ValueError(
            f"sampling_rate_hz must be a positive Python number (static), got {sampling_rate_hz!r}"
        )
    if not (isinstance(duration_s, int | float) and math.isfinite(duration_s) and duration_s >= 0):
        raise ValueError(
            f"{name} must be a non-negative Python number (static), got {duration_s!r}"
        )
    return max(1, int(round(duration_s * sampling_rate_hz)))


def _moving_sum(x: Float[Array, " time"], width: int, mode: str) -> Float[Array, " t"]:
    # A direct windowed sum (convolution with ones) rather than a cumulative sum: no drift over
    # long float32 recordings, and O(T * width) is cheap for the window sizes used here.
    return jnp.convolve(x, jnp.ones((width,), x.dtype), mode=mode)


def _centred_variance(x: Float[Array, "time 3"], half: int) -> Float[Array, " time"]:
    """Sum over axes of the variance in a centred window of ``2 half + 1`` (truncated at edges)."""
    width = 2 * half + 1
    # Remove the global mean first: E[x^2] - E[x]^2 then cancels far less (acc sits near 9.81).
    xc = x - jnp.mean(x, axis=0, keepdims=True)
    n = _moving_sum(jnp.ones(x.shape[:1], x.dtype), width, "same")

    def one_axis(v):
        s1 = _moving_sum(v, width, "same")
        s2 = _moving_sum(v * v, width, "same")
        return s2 / n - (s1 / n) ** 2

    var = jax.vmap(one_axis, in_axes=1, out_axes=1)(xc)
    return jnp.sum(jnp.maximum(var, 0.0), axis=1)


def detect_still(
    gyr: Float[Array, "time 3"],
    acc: Float[Array, "time 3"],
    sampling_rate_hz: float,
    *,
    window_s: float = 0.5,
    gyr_std_threshold_rad_s: float | Float[Array, ""] = 0.03,
    acc_std_threshold_m_s2: float | Float[Array, ""] = 0.15,
    min_duration_s: float = 1.0,
) -> Bool[Array, " time"]:
    """Mask of samples that lie in still periods (sensor not moving).

    Args:
        gyr: ``(T, 3)`` angular rate, sensor frame (rad/s, or any unit matching the threshold).
        acc: ``(T, 3)`` specific force, sensor frame (m/s², or a unit matching the threshold).
        sampling_rate_hz: sampling rate (static Python number).
        window_s: length of the centred variance window (static).
        gyr_std_threshold_rad_s: still if ``sqrt(sum_axes var(gyr)) <`` this (traced).
        acc_std_threshold_m_s2: and ``sqrt(sum_axes var(acc)) <`` this (traced).
        min_duration_s: runs of still samples shorter than this are dropped (static).

    Returns:
        ``(T,)`` bool, ``True`` in still periods.

    The test is the windowed-variance detector common to zero-velocity and calibration work
    (e.g. Skog et al., IEEE TBME 2010, doi:10.1109/TBME.2010.2060723, for the variance form).
    It cannot tell a perfectly constant rotation (turntable) from rest: use it on hand-held or
    worn recordings, or mask turntable sections yourself.
    """
    gyr = jnp.asarray(gyr)
    acc = jnp.asarray(acc)
    if gyr.ndim != 2 or gyr.shape[-1] != 3:
        raise ValueError(f"gyr: expected shape (T, 3), got {tuple(gyr.shape)}")
    if acc.shape != gyr.shape:
        raise ValueError(f"acc: expected shape {tuple(gyr.shape)} like gyr, got {tuple(acc.shape)}")
    t = gyr.shape[0]
    half = _window_samples(window_s, sampling_rate_hz, "window_s") // 2
    run = _window_samples(min_duration_s, sampling_rate_hz, "min_duration_s")
    dtype = jnp.result_type(gyr, acc)
    g_thr = jnp.asarray(gyr_std_threshold_rad_s, dtype)
    a_thr = jnp.asarray(acc_std_threshold_m_s2, dtype)
    raw = (_centred_variance(gyr.astype(dtype), half) < g_thr**2) & (
        _centred_variance(acc.astype(dtype), half) < a_thr**2
    )
    if run <= 1:
        return raw
    if run > t:
        return jnp.zeros((t,), bool)
    # Opening with a flat element of `run` samples: keep samples covered by a fully-still window.
    full = _moving_sum(raw.astype(dtype), run, "valid") > run - 0.5
    return _moving_sum(full.astype(dtype), run, "full") > 0.5


def still_segments(mask) -> list[tuple[int, int]]:
    """``[(start, end), ...]`` sample ranges (end exclusive) of the ``True`` runs of a mask.

    NumPy, outside ``jit``: for choosing sections, reporting, plotting.
    """
    m = np.asarray(mask, dtype=bool)
    if m.ndim != 1:
        raise ValueError(f"mask: expected shape (T,), got {m.shape}")
    d = np.diff(np.concatenate([[0], m.astype(np.int8), [0]]))
    starts = np.flatnonzero(d == 1)
    ends = np.flatnonzero(d == -1)
    return [(int(a), int(b)) for a, b in zip(starts, ends)]


class GyrBias(NamedTuple):
    """Gyroscope bias: ``bias`` ``(3,)`` (input unit), ``n_samples`` used, ``std`` ``(3,)``.

    ``n_samples == 0`` means there was no still sample; ``bias`` is then zero (not ``nan``):
    check ``n_samples`` (the convenience wrappers raise).
    """

    bias: Float[Array, "3"]
    n_samples: Array
    std: Float[Array, "3"]


def gyro_bias(gyr: Float[Array, "time 3"], still: Bool[Array, " time"]) -> GyrBias:
    """Mean gyroscope reading over the still samples (pure; jit/vmap friendly).

    Args:
        gyr: ``(T, 3)`` angular rate, sensor frame.
        still: ``(T,)`` bool mask, e.g. from :func:`detect_still`.

    Returns:
        :class:`GyrBias`. The Earth's rate (≤ 7.3e-5 rad/s) is part of the estimate, as in
        every static bias estimate; it is far below consumer-gyro bias stability.
    """
    gyr = jnp.asarray(gyr)
    w = jnp.asarray(still).astype(gyr.dtype)
    if gyr.ndim != 2 or gyr.shape[-1] != 3 or w.shape != gyr.shape[:1]:
        raise ValueError(
            "gyro_bias: expected gyr (T, 3) and still (T,), got "
            f"{tuple(gyr.shape)}, {tuple(w.shape)}"
        )
    n = jnp.sum(w)
    safe_n = jnp.maximum(n, 1.0)  # no division by zero when nothing is still; n reports it
    mean = jnp.sum(gyr * w[:, None], axis=0) / safe_n
    var = jnp.sum(((gyr - mean[None, :]) ** 2) * w[:, None], axis=0) / safe_n
    return GyrBias(bias=mean, n_samples=n.astype(jnp.int32), std=jnp.sqrt(var))


def gyro_bias_from_still_start(
    gyr,
    acc,
    sampling_rate_hz: float,
    *,
    min_duration_s: float = 2.0,
    start_within_s: float = 1.0,
    input_unit: str = "rad/s",
    **still_kwargs,
):
    """Gyroscope calibration (bias only) from the still period a trial starts with.

    For users without a Ferraris session: record the first few seconds of every trial with the
    sensors lying or standing still (``calibration/README.md``, "still start").

    Args:
        gyr, acc: ``(T, 3)`` readings (thresholds of :func:`detect_still` are in their units).
        sampling_rate_hz: sampling rate.
        min_duration_s: the still start must last at least this long.
        start_within_s: and begin within this time of the first sample.

    Returns:
        ``(GyrCalibration, quality)``: identity matrix, zero g-sensitivity, bias = mean rate of
        that still period; ``quality`` has ``protocol``, ``still_start_s``, ``still_duration_s``,
        ``bias_std`` (per-axis std of the rate there, input units).

    Raises:
        ValueError: no still period of ``min_duration_s`` starting within ``start_within_s``.
    """
    from ._models import GyrCalibration

    gyr = jnp.asarray(gyr)
    still = detect_still(
        gyr, jnp.asarray(acc), sampling_rate_hz, min_duration_s=min_duration_s, **still_kwargs
    )
    segs = still_segments(still)
    if not segs or segs[0][0] > start_within_s * sampling_rate_hz:
        first = (
            f"first still period starts at {segs[0][0] / sampling_rate_hz:.2f} s"
            if segs
            else "none found"
        )
        raise ValueError(
            f"gyro_bias_from_still_start: no still period of >= {min_duration_s} s starting "
            f"within {start_within_s} s of the start ({first})"
        )
    a, b = segs[0]
    mask = jnp.zeros(gyr.shape[:1], bool).at[a:b].set(True)
    est = gyro_bias(gyr, mask)
    dt = gyr.dtype
    cal = GyrCalibration(
        bias=est.bias,
        matrix=jnp.eye(3, dtype=dt),
        g_sensitivity=jnp.zeros((3, 3), dt),
        input_unit=input_unit,
    )
    quality = {
        "protocol": "still_start",
        "still_start_s": a / sampling_rate_hz,
        "still_duration_s": (b - a) / sampling_rate_hz,
        "bias_std": np.asarray(est.std).tolist(),
    }
    return cal, quality
