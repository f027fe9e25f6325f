"""Vectorised NumPy helpers for a trial's time base: filling non-finite runs, and
resampling by linear interpolation, nearest sample or slerp (reference quaternions)."""

from __future__ import annotations

import numpy as np


def _fill_nonfinite(t: np.ndarray, x: np.ndarray) -> np.ndarray:
    """Linear interpolation in time over the non-finite samples of 1-D ``x``; held at the ends;
    zeros when nothing is finite."""
    ok = np.isfinite(x)
    if ok.all():
        return x
    if not ok.any():
        return np.zeros_like(x)
    y = x.copy()
    y[~ok] = np.interp(t[~ok], t[ok], x[ok])
    return y


def _bracket(t: np.ndarray, t_new: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Left bracket index and fraction of ``t_new`` inside ``t`` (both ``(N,)``)."""
    n = t.shape[0]
    if n == 1:
        return np.zeros(t_new.shape, np.int64), np.zeros(t_new.shape)
    i = np.clip(np.searchsorted(t, t_new, side="right") - 1, 0, n - 2)
    frac = np.clip((t_new - t[i]) / (t[i + 1] - t[i]), 0.0, 1.0)
    return i, frac


def _lerp(x: np.ndarray, i: np.ndarray, frac: np.ndarray) -> np.ndarray:
    """Linear interpolation of ``x`` ``(T, ...)`` at brackets; exact at ``frac`` 0 and 1 and
    without NaN leaking from the unused neighbour."""
    j = np.minimum(i + 1, x.shape[0] - 1)
    f = frac.reshape(frac.shape + (1,) * (x.ndim - 1))
    a, b = x[i], x[j]
    with np.errstate(invalid="ignore"):
        out = a + f * (b - a)
    out = np.where(f <= 0.0, a, out)
    return np.where(f >= 1.0, b, out)


def _nearest(x: np.ndarray, i: np.ndarray, frac: np.ndarray) -> np.ndarray:
    j = np.minimum(i + 1, x.shape[0] - 1)
    return np.where(frac > 0.5, x[j], x[i])


def _slerp(q: np.ndarray, i: np.ndarray, frac: np.ndarray) -> np.ndarray:
    """Spherical linear interpolation of ``(T, 4)`` unit quaternions ``(w, x, y, z)`` at brackets
    (shortest arc; Shoemake 1985, doi:10.1145/325165.325242)."""
    j = np.minimum(i + 1, q.shape[0] - 1)
    with np.errstate(invalid="ignore", divide="ignore"):
        q0 = q[i] / np.linalg.norm(q[i], axis=1, keepdims=True)
        q1 = q[j] / np.linalg.norm(q[j], axis=1, keepdims=True)
        dot = np.sum(q0 * q1, axis=1)
        q1 = np.where((dot < 0.0)[:, None], -q1, q1)
        dot = np.abs(dot)
        theta = np.arccos(np.clip(dot, -1.0, 1.0))
        s = np.sin(theta)
        small = s < 1e-9  # nearly equal: linear interpolation is exact to rounding there
        s_safe = np.where(small, 1.0, s)
        w0 = np.where(small, 1.0 - frac, np.sin((1.0 - frac) * theta) / s_safe)
        w1 = np.where(small, frac, np.sin(frac * theta) / s_safe)
        out = w0[:, None] * q0 + w1[:, None] * q1
        out = out / np.linalg.norm(out, axis=1, keepdims=True)
    out = np.where((frac <= 0.0)[:, None], q[i], out)
    return np.where((frac >= 1.0)[:, None], q[j], out)


def _is_integer_like(x: np.ndarray) -> bool:
    f = x[np.isfinite(x)]
    return bool(f.size) and bool(np.all(f == np.round(f)))
