"""Gait phases, events, strides and their summary statistics from per-foot stance masks.

Phases follow the paper (§2 end): process I both legs support (double support), process II the
left leg swings while the right supports, process III the reverse; a fourth state, no support
(flight, running or a detection failure), is kept apart rather than hidden.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
import numpy as np

from .._custom_types import Array, ArrayLike, Bool, Int

__all__ = [
    "PHASE_NAMES",
    "DOUBLE_SUPPORT",
    "LEFT_SWING",
    "RIGHT_SWING",
    "NO_SUPPORT",
    "gait_phase",
    "contact_events",
    "Strides",
    "strides",
    "GaitSummary",
    "summarize",
    "GaitEvents",
    "detect_events",
]

DOUBLE_SUPPORT, LEFT_SWING, RIGHT_SWING, NO_SUPPORT = 0, 1, 2, 3
PHASE_NAMES = ("double_support", "left_swing", "right_swing", "no_support")


def gait_phase(stance_l: ArrayLike, stance_r: ArrayLike) -> Int[Array, "*batch time"]:
    """Three-state phase of the paper (+ no support): 0 double support, 1 left swing (right
    supports), 2 right swing (left supports), 3 neither foot on the ground."""
    sl = jnp.asarray(stance_l, dtype=bool)
    sr = jnp.asarray(stance_r, dtype=bool)
    if sl.shape != sr.shape:
        raise ValueError(f"stance_l and stance_r shapes differ: {sl.shape} vs {sr.shape}")
    return jnp.where(
        sl & sr,
        DOUBLE_SUPPORT,
        jnp.where(sr, LEFT_SWING, jnp.where(sl, RIGHT_SWING, NO_SUPPORT)),
    ).astype(jnp.int32)


def contact_events(
    stance: ArrayLike,
) -> tuple[Bool[Array, "*batch time"], Bool[Array, "*batch time"]]:
    """Initial contacts (swing→stance, at the first stance sample) and toe-offs (stance→swing,
    at the first swing sample), as boolean masks along the last axis. The first sample is never
    an event (its previous state is unknown)."""
    s = jnp.asarray(stance, dtype=bool)
    prev = jnp.concatenate([s[..., :1], s[..., :-1]], axis=-1)
    return s & ~prev, ~s & prev


def contact_events_np(stance: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """:func:`contact_events` in NumPy, for summaries of concrete arrays: an eager ``jnp``
    call compiles anew for every trial length (a cohort of many lengths fills memory)."""
    s = np.asarray(stance, dtype=bool)
    prev = np.concatenate([s[..., :1], s[..., :-1]], axis=-1)
    return s & ~prev, ~s & prev


class Strides(NamedTuple):
    """Strides of one foot, from one initial contact to the next (NumPy, outside jit).

    Attributes:
        start, end: sample indices of the bounding initial contacts, ``(N,)``.
        toe_off: sample index of the toe-off inside each stride, ``(N,)`` (-1 if none).
        duration_s: ``(N,)`` stride time.
        stance_fraction: ``(N,)`` share of the stride in stance.
    """

    start: np.ndarray
    end: np.ndarray
    toe_off: np.ndarray
    duration_s: np.ndarray
    stance_fraction: np.ndarray


def strides(stance, time_s, *, min_duration_s: float = 0.4, max_duration_s: float = 3.0) -> Strides:
    """Segment one foot's stance mask ``(T,)`` into strides (initial contact to initial contact).

    Strides outside ``[min_duration_s, max_duration_s]`` (turns on the spot, standing pauses) are
    dropped. Runs on concrete arrays (NumPy) because the number of strides is data-dependent.
    """
    s = np.asarray(stance, dtype=bool)
    t = np.asarray(time_s, dtype=float)
    if s.ndim != 1 or t.shape != s.shape:
        raise ValueError(
            f"stance and time_s must be (T,) of equal length, got {s.shape}, {t.shape}"
        )
    ic, to = contact_events_np(s)
    ic_idx = np.flatnonzero(ic)
    to_idx = np.flatnonzero(to)
    a, b = ic_idx[:-1], ic_idx[1:]
    d = t[b] - t[a]
    keep = (min_duration_s <= d) & (d <= max_duration_s)
    a, b, d = a[keep], b[keep], d[keep]
    # the first toe-off after each stride's start, where it comes before the stride's end
    k = np.searchsorted(to_idx, a, side="right")
    first = to_idx[np.minimum(k, max(to_idx.size - 1, 0))] if to_idx.size else np.zeros_like(a)
    toes = np.where((k < to_idx.size) & (first < b), first, -1)
    # stance share: the count of stance samples over the stride's samples (np.mean's value:
    # the sum of zeros and ones is exact)
    cs = np.concatenate([[0], np.cumsum(s, dtype=np.int64)])
    fracs = (cs[b] - cs[a]).astype(float) / (b - a)
    as_i = lambda x: np.asarray(x, dtype=np.int64)
    return Strides(as_i(a), as_i(b), as_i(toes), np.asarray(d, float), np.asarray(fracs, float))


class GaitSummary(NamedTuple):
    """Per-trial temporal gait parameters (from concrete arrays)."""

    n_strides_l: int
    n_strides_r: int
    cadence_steps_min: float
    stride_time_s: float
    stance_fraction: float
    double_support_fraction: float
    stance_to_swing: str


def summarize(stance_l, stance_r, time_s) -> GaitSummary:
    """Cadence (steps/min), mean stride time, stance share and double-support share.

    ``stance_to_swing`` is reported as ``"a : b"`` with ``a + b = 10``; normal walking is
    usually near 6 : 4 (the paper states about 3 : 7 — the data decide).
    """
    time_s = np.asarray(time_s, dtype=float)
    sl = strides(stance_l, time_s)
    sr = strides(stance_r, time_s)
    durs = np.concatenate([sl.duration_s, sr.duration_s])
    fracs = np.concatenate([sl.stance_fraction, sr.stance_fraction])
    stride_t = float(np.median(durs)) if durs.size else float("nan")
    cadence = 120.0 / stride_t if durs.size else float("nan")  # two steps per stride
    frac = float(np.mean(fracs)) if fracs.size else float("nan")
    sl_, sr_ = np.asarray(stance_l, bool), np.asarray(stance_r, bool)
    # gait_phase in NumPy (no compilation per trial length)
    phase = np.where(
        sl_ & sr_, DOUBLE_SUPPORT, np.where(sr_, LEFT_SWING, np.where(sl_, RIGHT_SWING, NO_SUPPORT))
    )
    walking = np.zeros_like(phase, dtype=bool)
    for st in (sl, sr):
        for a, b in zip(st.start, st.end):
            walking[a:b] = True
    ds = float(np.mean(phase[walking] == DOUBLE_SUPPORT)) if walking.any() else float("nan")
    ratio = "n/a" if not np.isfinite(frac) else f"{10 * frac:.1f} : {10 * (1 - frac):.1f}"
    return GaitSummary(len(sl.start), len(sr.start), cadence, stride_t, frac, ds, ratio)


class GaitEvents(NamedTuple):
    """Initial contacts and toe-offs of one foot from its sagittal angular rate (NumPy).

    Attributes:
        ic, to: ``(N,)`` sample indices of initial contact (heel strike) and toe-off, one of
            each per detected swing (``-1`` where the feature was not found).
        mid_swing: ``(N,)`` sample index of the mid-swing angular-rate peak.
        axis: ``(3,)`` unit sensor-frame axis of the sagittal rotation, signed so that the
            swing peak is positive (foot rotating toes-up).
        rate: ``(T,)`` angular rate about ``axis`` (rad/s).
    """

    ic: np.ndarray
    to: np.ndarray
    mid_swing: np.ndarray
    axis: np.ndarray
    rate: np.ndarray


def detect_events(
    gyr,
    sampling_rate_hz: float,
    stance,
    *,
    axis=None,
    max_swing_s: float = 1.5,
    search_s: float = 0.15,
) -> GaitEvents:
    """Initial contact and toe-off from a foot gyroscope (NumPy, outside jit).

    Zero-velocity detectors find foot-flat, so the edges of their stance masks are late initial
    contacts and early toe-offs. Here the events come from the foot's sagittal angular rate
    ``ω_s``, as in Salarian et al., IEEE TBME 51(8), 2004, doi:10.1109/TBME.2004.827933 (shank)
    and Rampp et al., IEEE TBME 62(4), 2015, doi:10.1109/TBME.2014.2368211 (foot):

    1. the sagittal axis is the principal axis (largest variance, PCA) of the gyroscope over the
       swing samples, so no mounting needs to be known; its sign is chosen so that the middle
       of the swing (foot rotating toes-up before heel strike) is positive;
    2. in each swing (a gap between two stance runs of ``stance``, at most ``max_swing_s``)
       the mid-swing peak is the maximum of ``ω_s`` in the middle half of the gap;
    3. toe-off: the minimum of ``ω_s`` (fastest toes-down rotation at push-off) between
       ``search_s`` before the gap and the peak;
    4. initial contact: the first zero crossing of ``ω_s`` after the peak (the toes-up rotation
       of the late swing is stopped by the heel), searched up to ``search_s`` into the next
       stance run, linearly refined to the nearest sample.

    Args:
        gyr: ``(T, 3)`` angular rate (rad/s), sensor frame (any mounting on the foot).
        sampling_rate_hz: sampling rate (Hz).
        stance: ``(T,)`` bool zero-velocity mask of the same foot (e.g. :func:`shoe_stance`).
        axis: optional ``(3,)`` sensor-frame sagittal axis to use instead of the PCA one
            (its sign is still chosen from the data).
        max_swing_s: longer gaps (standing up, turning on the spot) are skipped (s).
        search_s: how far the searches may reach outside the gap (s).

    Returns:
        :class:`GaitEvents`.

    Raises:
        ValueError: wrong shapes, a non-positive rate, non-finite samples or a mask with no
            swing.
    """
    w = np.asarray(gyr, dtype=float)
    st = np.asarray(stance, dtype=bool)
    if w.ndim != 2 or w.shape[1] != 3 or st.shape != (w.shape[0],):
        raise ValueError(f"gyr (T, 3) and stance (T,) expected, got {w.shape} and {st.shape}")
    if not np.isfinite(sampling_rate_hz) or sampling_rate_hz <= 0:
        raise ValueError(f"sampling_rate_hz must be positive, got {sampling_rate_hz}")
    if not np.isfinite(w).all():
        raise ValueError(
            f"gyr: non-finite value at sample {int(np.argmax(~np.isfinite(w).all(1)))}"
        )
    if st.all() or not st.any():
        raise ValueError("stance: needs both stance and swing samples to find gait events")
    d = np.diff(np.concatenate([[0], st.astype(np.int8), [0]]))
    starts, ends = np.flatnonzero(d == 1), np.flatnonzero(d == -1)
    gaps = [
        (b0, a1)
        for b0, a1 in zip(ends[:-1], starts[1:])
        if 0 < a1 - b0 <= max_swing_s * sampling_rate_hz
    ]
    if axis is None:
        sw = ~st
        c = np.cov((w[sw] - w[sw].mean(0)).T)
        e = np.linalg.eigh(c)[1][:, -1]
    else:
        e = np.asarray(axis, dtype=float)
        if e.shape != (3,) or not np.linalg.norm(e) > 0:
            raise ValueError(f"axis must be a non-zero (3,) vector, got {e}")
        e = e / np.linalg.norm(e)
    ws = w @ e

    def middle(b0, a1):
        q = (a1 - b0) // 4
        return b0 + q, max(b0 + q + 1, a1 - q)

    mids = [np.mean(ws[slice(*middle(b0, a1))]) for b0, a1 in gaps]
    if mids and np.median(mids) < 0:
        e, ws = -e, -ws
    m = int(round(search_s * sampling_rate_hz))
    t_n = ws.shape[0]
    ics, tos, peaks = [], [], []
    for (b0, a1), nxt_end in zip(gaps, [ends[np.searchsorted(starts, a1)] for _, a1 in gaps]):
        lo, hi = middle(b0, a1)
        p = lo + int(np.argmax(ws[lo:hi]))
        t0 = max(0, b0 - m)
        to = t0 + int(np.argmin(ws[t0 : p + 1])) if p > t0 else -1
        h = min(t_n, a1 + m, nxt_end)
        neg = np.flatnonzero(ws[p:h] <= 0.0)
        if neg.size:
            k = p + int(neg[0])
            ic = k if abs(ws[k]) <= abs(ws[k - 1]) else k - 1
        else:
            ic = -1
        ics.append(ic)
        tos.append(to)
        peaks.append(p)
    as_i = lambda x: np.asarray(x, dtype=np.int64)  # noqa: E731
    return GaitEvents(as_i(ics), as_i(tos), as_i(peaks), e, ws)
