"""Curves normalised to the gait cycle: 0-100 % from one initial contact to the next.

NumPy, outside jit (the number of cycles is data-dependent). A gait cycle of one foot is one of
its counted strides (:func:`jaxmocap.gait.gait_outcomes`: the closing half stride is not one);
each cycle's samples are linearly interpolated in time onto ``n_points`` equally spaced
percentages (101: every 1 %), the convention of clinical gait analysis (Perry & Burnfield,
*Gait Analysis: Normal and Pathological Function*, 2nd ed., 2010, ch. 1; the normalisation of
Winter's normative curves, *Biomechanics and Motor Control of Human Movement*, 4th ed., 2009,
doi:10.1002/9780470549148).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ._outcomes import gait_outcomes

__all__ = ["CycleCurves", "cycle_bounds", "normalise_cycles"]

N_POINTS = 101
"""Samples of a normalised cycle: 0, 1, ..., 100 % of the gait cycle."""


class CycleCurves(NamedTuple):
    """Curves of one signal over gait cycles.

    Attributes:
        percent: ``(n_points,)`` 0 to 100 (% gait cycle).
        cycles: ``(N, n_points, ...)`` each cycle's curve (``...`` the signal's trailing axes).
        mean: ``(n_points, ...)`` mean over cycles (NaN if none).
        sd: ``(n_points, ...)`` sample standard deviation over cycles (``ddof=1``; NaN for fewer
            than two cycles: unknown, not 0).
        start_s, end_s: ``(N,)`` the bounding initial contacts of the cycles kept (s).
        n_dropped: cycles given but not kept (a non-finite sample inside, or outside the
            signal's time range).
    """

    percent: np.ndarray
    cycles: np.ndarray
    mean: np.ndarray
    sd: np.ndarray
    start_s: np.ndarray
    end_s: np.ndarray
    n_dropped: int

    @property
    def n_cycles(self) -> int:
        return int(self.cycles.shape[0])


def normalise_cycles(time_s, signal, start_s, end_s, n_points: int = N_POINTS) -> CycleCurves:
    """Resample ``signal`` over each cycle ``[start_s[k], end_s[k]]`` onto 0-100 %.

    Args:
        time_s: ``(T,)`` sample times (s), increasing.
        signal: ``(T, ...)`` values (any unit; e.g. joint angles in degrees).
        start_s, end_s: ``(N,)`` times (s) bounding each cycle (an initial contact and the
            same foot's next one).
        n_points: points per cycle (default 101, every 1 %).

    Returns:
        :class:`CycleCurves`. A cycle with a non-finite sample inside it, or reaching outside
        ``time_s``, is dropped (counted in ``n_dropped``).

    Raises:
        ValueError: mismatched shapes, ``n_points < 2`` or a cycle that does not end after it
            starts.
    """
    t = np.asarray(time_s, float)
    x = np.asarray(signal, float)
    a = np.atleast_1d(np.asarray(start_s, float))
    b = np.atleast_1d(np.asarray(end_s, float))
    if t.ndim != 1 or x.shape[:1] != t.shape:
        raise ValueError(f"time_s (T,) and signal (T, ...) expected, got {t.shape}, {x.shape}")
    if a.shape != b.shape or a.ndim != 1:
        raise ValueError(f"start_s and end_s must be (N,) alike, got {a.shape}, {b.shape}")
    if n_points < 2:
        raise ValueError(f"n_points must be >= 2, got {n_points}")
    if np.any(b <= a):
        k = int(np.flatnonzero(b <= a)[0])
        raise ValueError(f"cycle {k} does not end after it starts: {a[k]} s to {b[k]} s")
    trail = x.shape[1:]
    flat = x.reshape(t.size, -1)
    u = np.linspace(0.0, 1.0, n_points)
    curves, kept = [], []
    for k, (ta, tb) in enumerate(zip(a, b)):
        if t.size < 2 or ta < t[0] or tb > t[-1]:
            continue
        # the samples the interpolation reads: those inside the cycle and its two neighbours
        lo = max(int(np.searchsorted(t, ta, side="right")) - 1, 0)
        hi = min(int(np.searchsorted(t, tb, side="left")) + 1, t.size)
        if not np.isfinite(flat[lo:hi]).all():
            continue
        tq = ta + u * (tb - ta)
        curves.append(
            np.stack(
                [np.interp(tq, t[lo:hi], flat[lo:hi, j]) for j in range(flat.shape[1])], -1
            ).reshape((n_points, *trail))
        )
        kept.append(k)
    cyc = np.stack(curves) if curves else np.zeros((0, n_points, *trail))
    nan = np.full((n_points, *trail), np.nan)
    mean = cyc.mean(0) if len(curves) else nan
    sd = cyc.std(0, ddof=1) if len(curves) > 1 else nan
    idx = np.asarray(kept, int)
    return CycleCurves(
        percent=100.0 * u,
        cycles=cyc,
        mean=mean,
        sd=sd,
        start_s=a[idx],
        end_s=b[idx],
        n_dropped=int(a.size - idx.size),
    )


def cycle_bounds(time_s, contact, sides=("l", "r")) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """``{side: (start_s (N,), end_s (N,))}``: each known foot's gait cycles, its counted
    strides from initial contact to initial contact (:func:`jaxmocap.gait.gait_outcomes`; the
    closing half stride is not a cycle).

    Args:
        time_s: ``(T,)`` sample times (s).
        contact: ``(T, 2)`` bool ground contact of the left and right foot.
        sides: the feet whose contact is known.
    """
    out = gait_outcomes(time_s, contact, sides=tuple(sides))
    return {
        s: (o.stride_start_s, o.stride_end_s)
        for s, o in (("l", out.left), ("r", out.right))
        if o is not None
    }
