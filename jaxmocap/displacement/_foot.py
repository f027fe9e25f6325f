"""Higher-level helpers on a zero-velocity-aided foot trajectory: stride segmentation and
stride lengths (NumPy, outside jit: the number of strides is data-dependent).

A *stride* here runs from one zero-velocity (foot-flat) phase of a foot to its next one; its
length is the horizontal distance between the foot positions at the two phases (the mean
position over each stance run, where the ZUPT filter holds the foot still). This is the
definition of Rampp et al., IEEE TBME 62(4), 2015, doi:10.1109/TBME.2014.2368211 (stride
length from the double-integrated foot trajectory between two mid-stances), up to the choice
of mid-stance sample.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

__all__ = ["FootStrides", "stance_runs", "foot_strides"]


def stance_runs(stance) -> np.ndarray:
    """``(N, 2)`` ``[start, end)`` sample indices of the ``True`` runs of a ``(T,)`` mask."""
    s = np.asarray(stance, dtype=bool)
    if s.ndim != 1:
        raise ValueError(f"stance must have shape (T,), got {s.shape}")
    d = np.diff(np.concatenate([[0], s.astype(np.int8), [0]]))
    return np.stack([np.flatnonzero(d == 1), np.flatnonzero(d == -1)], axis=-1)


class FootStrides(NamedTuple):
    """Strides of one foot from its ZUPT trajectory, each ``(N,)`` (``(N, 3)`` for vectors).

    Attributes:
        start, end: sample index of the middle of the stance run that opens / closes the stride.
        length_m: horizontal (world x-y) distance between the two stance positions (m).
        displacement_m: ``(N, 3)`` world displacement between the two stance positions (m).
        duration_s: time between the two mid-stances (s).
        max_height_m: highest foot elevation above the opening stance during the stride (m).
    """

    start: np.ndarray
    end: np.ndarray
    length_m: np.ndarray
    displacement_m: np.ndarray
    duration_s: np.ndarray
    max_height_m: np.ndarray


def foot_strides(
    pos,
    stance,
    time_s,
    *,
    min_stance_s: float = 0.0,
    min_duration_s: float = 0.4,
    max_duration_s: float = 3.0,
) -> FootStrides:
    """Segment a foot trajectory into strides between consecutive stance (zero-velocity) runs.

    Args:
        pos: ``(T, 3)`` foot position (m, world frame with z up), e.g. ``zupt_run(...).pos``.
        stance: ``(T,)`` bool zero-velocity mask used for the ZUPT.
        time_s: ``(T,)`` sample times (s).
        min_stance_s: stance runs shorter than this are ignored (s); the default keeps every
            run, including the short forced updates of ``ShoeConfig.step_window_s``.
        min_duration_s, max_duration_s: strides outside this range are dropped (a pause or a
            turn on the spot), s.

    Returns:
        :class:`FootStrides`.

    Raises:
        ValueError: shapes that do not match, or non-finite positions.
    """
    p = np.asarray(pos, dtype=float)
    t = np.asarray(time_s, dtype=float)
    s = np.asarray(stance, dtype=bool)
    if p.ndim != 2 or p.shape[1] != 3 or s.shape != (p.shape[0],) or t.shape != s.shape:
        raise ValueError(
            f"pos (T, 3), stance (T,) and time_s (T,) expected; got {p.shape}, {s.shape}, {t.shape}"
        )
    if not np.isfinite(p).all():
        raise ValueError(
            f"pos: non-finite value at sample {int(np.argmax(~np.isfinite(p).all(1)))}"
        )
    runs = [
        (a, b) for a, b in stance_runs(s) if t[b - 1] - t[a] >= min_stance_s - 1e-12 and b - a >= 1
    ]
    starts, ends, lengths, disps, durs, heights = [], [], [], [], [], []
    for (a0, b0), (a1, b1) in zip(runs[:-1], runs[1:]):
        m0, m1 = (a0 + b0 - 1) // 2, (a1 + b1 - 1) // 2
        d = t[m1] - t[m0]
        if not (min_duration_s <= d <= max_duration_s):
            continue
        p0 = p[a0:b0].mean(axis=0)
        p1 = p[a1:b1].mean(axis=0)
        disp = p1 - p0
        starts.append(m0)
        ends.append(m1)
        lengths.append(float(np.hypot(disp[0], disp[1])))
        disps.append(disp)
        durs.append(d)
        heights.append(float(np.max(p[m0 : m1 + 1, 2]) - p0[2]))
    as_i = lambda x: np.asarray(x, dtype=np.int64)  # noqa: E731
    return FootStrides(
        as_i(starts),
        as_i(ends),
        np.asarray(lengths, dtype=float),
        np.asarray(disps, dtype=float).reshape(-1, 3),
        np.asarray(durs, dtype=float),
        np.asarray(heights, dtype=float),
    )
