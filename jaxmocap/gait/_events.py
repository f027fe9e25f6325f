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
    ic, to = (np.asarray(e) for e in contact_events(s))
    ic_idx = np.flatnonzero(ic)
    to_idx = np.flatnonzero(to)
    starts, ends, toes, durs, fracs = [], [], [], [], []
    for a, b in zip(ic_idx[:-1], ic_idx[1:]):
        d = t[b] - t[a]
        if not (min_duration_s <= d <= max_duration_s):
            continue
        inside = to_idx[(to_idx > a) & (to_idx < b)]
        starts.append(a)
        ends.append(b)
        toes.append(int(inside[0]) if inside.size else -1)
        durs.append(d)
        fracs.append(float(np.mean(s[a:b])))
    as_i = lambda x: np.asarray(x, dtype=np.int64)
    return Strides(as_i(starts), as_i(ends), as_i(toes), np.asarray(durs), np.asarray(fracs))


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
    phase = np.asarray(gait_phase(stance_l, stance_r))
    walking = np.zeros_like(phase, dtype=bool)
    for st in (sl, sr):
        for a, b in zip(st.start, st.end):
            walking[a:b] = True
    ds = float(np.mean(phase[walking] == DOUBLE_SUPPORT)) if walking.any() else float("nan")
    ratio = "n/a" if not np.isfinite(frac) else f"{10 * frac:.1f} : {10 * (1 - frac):.1f}"
    return GaitSummary(len(sl.start), len(sr.start), cadence, stride_t, frac, ds, ratio)
