"""Spatiotemporal gait outcomes as gait labs report them, from contacts and foot positions.

NumPy, outside jit: the number of strides and steps is data-dependent. The definitions are the
standard ones of instrumented walkways and of gaitmap's parameter modules: Hollman, McDade &
Petersen, "Normative spatiotemporal gait parameters in older adults", Gait & Posture 34(1),
111-118, 2011, doi:10.1016/j.gaitpost.2011.03.024 (GAITRite definitions), and the gaitmap
documentation (``gaitmap.parameters``: stride time, stance/swing time, stride length and gait
velocity per stride; Küderle et al., gaitmap, https://gaitmap.readthedocs.io).

Definitions (one foot ``X``, the other ``O``; IC initial contact, TO toe-off):

- *stride* of ``X``: from one IC of ``X`` to its next IC. *Stride time*: its duration.
  *Stride length*: horizontal distance between the two footprints of ``X`` that bound it
  (a footprint is the median foot position over the foot-flat samples of one contact).
- *stance time*: IC to the TO inside the stride; *swing time*: that TO to the closing IC;
  *stance %*, *swing %*: shares of the stride time (× 100).
- *double support %*: share of the stride (× 100) with both feet in contact (initial plus
  terminal double support).
- *step* ending with ``X``: from the IC of ``O`` to the next IC of ``X``. *Step time*: its
  duration. *Step length*: distance from ``O``'s footprint to ``X``'s new one along the line of
  progression (``O``'s footprint to ``O``'s next footprint; where ``O`` has no next one, ``X``'s
  previous footprint to its new one). *Step width*: the distance of ``X``'s footprint from that
  line (Hollman et al. 2011: perpendicular distance from the line joining two consecutive
  footprints of one foot to the contralateral footprint).
- *cadence* (steps/min): 60 / mean step time; with one foot, 120 / mean stride time.
- *stride velocity* (gaitmap's ``gait_velocity``): stride length / stride time, per stride;
  *gait speed* here is its mean over strides.
- *symmetry index* (%): ``100 |L - R| / (0.5 (L + R))`` of the per-side means (Robinson,
  Herzog & Nigg, J. Manipulative Physiol. Ther. 10(4), 172-176, 1987; the absolute value so
  that 0 is symmetric whichever side is larger, as in Błażkiewicz et al., Acta Bioeng. Biomech.
  16(1), 29-35, 2014, doi:10.5277/abb140104).

What is not a stride: IC-to-IC intervals outside ``[min_stride_s, max_stride_s]`` (standing,
turning on the spot), and the *closing half stride*: when a walker stops, the last foot to move
only joins the other (about one step length, not a stride). With both feet a stride counts only
if the other foot leaves the ground (TO) within half a stride time after the stride's closing IC,
i.e. walking went on; with one foot, the last stride before the foot stays in contact for more
than one stride time is dropped (it cannot be told whether that foot closed the walk). A step
counts only inside a counted stride of either foot. Unknown values are ``NaN`` in the arrays and
``None`` (JSON ``null``) in :meth:`GaitOutcomes.to_json`, never 0.
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple

import numpy as np

from ._events import contact_events_np, strides

__all__ = ["SideOutcomes", "GaitOutcomes", "gait_outcomes", "symmetry_index", "OUTCOME_DEFINITIONS"]

OUTCOME_DEFINITIONS = (
    "Hollman et al. 2011 doi:10.1016/j.gaitpost.2011.03.024 (stride, step, stance, swing, "
    "double support, step width); gaitmap.parameters (stride velocity); symmetry index "
    "100|L-R|/(0.5(L+R)) of per-side means (Robinson et al. 1987, J Manipulative Physiol Ther "
    "10(4):172-176); closing half strides excluded (see jaxmocap.gait.gait_outcomes)"
)
"""One-line provenance of the definitions, written into the JSON summary."""

SI_PARAMETERS = (
    "step_time_s",
    "step_length_m",
    "stride_time_s",
    "stride_length_m",
    "stance_time_s",
    "swing_time_s",
    "stance_pct",
)
"""Per-side parameters whose symmetry index is reported."""


class SideOutcomes(NamedTuple):
    """Outcomes of one foot. Per-stride arrays are ``(N,)`` over its counted strides, per-step
    arrays ``(M,)`` over the counted steps that end with this foot's IC; ``NaN`` = unknown.

    Attributes:
        stride_start_s, stride_end_s: times of the bounding ICs (s, trial time base).
        stride_time_s, stance_time_s, swing_time_s: (s).
        stance_pct, swing_pct, double_support_pct: shares of each stride (%).
        stride_length_m: horizontal footprint-to-footprint distance (m), NaN without positions.
        stride_velocity_m_s: stride length / stride time (m/s).
        step_time_s, step_length_m, step_width_m: steps ending with this foot (s, m, m).
        initial_contact_s, toe_off_s: every IC and TO of this foot in the trial (s), counted
            strides or not (the first sample is never an event).
    """

    stride_start_s: np.ndarray
    stride_end_s: np.ndarray
    stride_time_s: np.ndarray
    stance_time_s: np.ndarray
    swing_time_s: np.ndarray
    stance_pct: np.ndarray
    swing_pct: np.ndarray
    double_support_pct: np.ndarray
    stride_length_m: np.ndarray
    stride_velocity_m_s: np.ndarray
    step_time_s: np.ndarray
    step_length_m: np.ndarray
    step_width_m: np.ndarray
    initial_contact_s: np.ndarray
    toe_off_s: np.ndarray

    @property
    def n_strides(self) -> int:
        return int(self.stride_time_s.size)

    @property
    def n_steps(self) -> int:
        return int(self.step_time_s.size)

    def mean(self, name: str) -> float:
        """Mean of one per-stride or per-step field over its known values (NaN if none)."""
        return _nanmean(getattr(self, name))


class GaitOutcomes(NamedTuple):
    """Spatiotemporal outcomes of one trial (see the module docstring for the definitions).

    Attributes:
        left, right: :class:`SideOutcomes`, or ``None`` for a foot whose contact is unknown.
        cadence_steps_min: steps per minute (NaN if no step or stride).
        gait_speed_m_s: mean stride velocity over both feet's strides (m/s; NaN without foot
            positions).
        step_width_m: mean step width over both feet (m; NaN unless both feet are known and
            have positions).
        double_support_pct: mean double-support share of all strides (%; NaN with one foot).
    """

    left: SideOutcomes | None
    right: SideOutcomes | None
    cadence_steps_min: float
    gait_speed_m_s: float
    step_width_m: float
    double_support_pct: float

    def symmetry_indices(self) -> dict[str, float]:
        """``{parameter: symmetry index (%)}`` for :data:`SI_PARAMETERS` (NaN if one side is
        unknown)."""
        if self.left is None or self.right is None:
            return {k: math.nan for k in SI_PARAMETERS}
        return {k: symmetry_index(self.left.mean(k), self.right.mean(k)) for k in SI_PARAMETERS}

    def to_json(self) -> dict[str, Any]:
        """Plain-JSON view: per-side means and counts, events, indices; unknowns ``None``."""

        def side(s: SideOutcomes | None) -> dict[str, Any] | None:
            if s is None:
                return None
            out: dict[str, Any] = {"n_strides": s.n_strides, "n_steps": s.n_steps}
            for k in (
                "stride_time_s",
                "stride_length_m",
                "stride_velocity_m_s",
                "stance_time_s",
                "swing_time_s",
                "stance_pct",
                "swing_pct",
                "double_support_pct",
                "step_time_s",
                "step_length_m",
                "step_width_m",
            ):
                out[k] = _json(s.mean(k))
            out["stride_time_sd_s"] = _json(_nanstd(s.stride_time_s))
            out["stride_length_sd_m"] = _json(_nanstd(s.stride_length_m))
            out["initial_contact_s"] = [float(x) for x in s.initial_contact_s]
            out["toe_off_s"] = [float(x) for x in s.toe_off_s]
            return out

        return {
            "definitions": OUTCOME_DEFINITIONS,
            "cadence_steps_min": _json(self.cadence_steps_min),
            "gait_speed_m_s": _json(self.gait_speed_m_s),
            "step_width_m": _json(self.step_width_m),
            "double_support_pct": _json(self.double_support_pct),
            "l": side(self.left),
            "r": side(self.right),
            "symmetry_index_pct": {k: _json(v) for k, v in self.symmetry_indices().items()},
        }


def symmetry_index(left: float, right: float) -> float:
    """``100 |L - R| / (0.5 (L + R))`` (%), NaN if either is unknown or the mean is 0
    (Robinson et al. 1987; see the module docstring)."""
    if not (math.isfinite(left) and math.isfinite(right)):
        return math.nan
    m = 0.5 * (left + right)
    return 100.0 * abs(left - right) / m if m != 0 else math.nan


def _nanmean(x) -> float:
    a = np.asarray(x, float)
    a = a[np.isfinite(a)]
    return float(a.mean()) if a.size else math.nan


def _nanstd(x) -> float:
    a = np.asarray(x, float)
    a = a[np.isfinite(a)]
    return float(a.std(ddof=1)) if a.size > 1 else math.nan


def _json(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None


def _runs(mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Start and end (exclusive) indices of the True runs of a ``(T,)`` mask."""
    d = np.diff(np.concatenate([[0], mask.astype(np.int8), [0]]))
    return np.flatnonzero(d == 1), np.flatnonzero(d == -1)


def _footprints(
    contact: np.ndarray, flat: np.ndarray, pos: np.ndarray | None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Contact runs of one foot and their footprints: ``(starts, ends, xy (R, 2))``; the
    footprint is the median horizontal position over the run's foot-flat samples (its whole
    run where none is flat), NaN without positions."""
    a, b = _runs(contact)
    xy = np.full((a.size, 2), np.nan)
    if pos is not None:
        for r, (i, j) in enumerate(zip(a, b)):
            sel = np.arange(i, j)
            f = sel[flat[i:j]]
            xy[r] = np.median(pos[f if f.size else sel, :2], axis=0)
    return a, b, xy


def gait_outcomes(
    time_s,
    contact,
    *,
    feet_m=None,
    foot_flat=None,
    sides: tuple[str, ...] = ("l", "r"),
    min_stride_s: float = 0.4,
    max_stride_s: float = 3.0,
) -> GaitOutcomes:
    """Spatiotemporal outcomes of one walk (definitions in the module docstring).

    Args:
        time_s: ``(T,)`` sample times (s), increasing.
        contact: ``(T, 2)`` bool ground contact (IC to TO) of the left and right foot.
        feet_m: optional ``(T, 2, 3)`` world foot positions (m, ENU; horizontal = x, y); a foot
            whose column is not finite everywhere has no spatial outcomes.
        foot_flat: optional ``(T, 2)`` bool zero-velocity mask used to place the footprints
            (default: ``contact``).
        sides: the feet whose contact is known (``"l"``, ``"r"``); the others are ``None``.
        min_stride_s, max_stride_s: IC-to-IC intervals outside this range are not strides.

    Returns:
        :class:`GaitOutcomes`.

    Raises:
        ValueError: wrong shapes or unknown side names.
    """
    t = np.asarray(time_s, float)
    c = np.asarray(contact, bool)
    n = t.shape[0]
    if t.ndim != 1 or c.shape != (n, 2):
        raise ValueError(f"time_s (T,) and contact (T, 2) expected, got {t.shape}, {c.shape}")
    if not set(sides) <= {"l", "r"}:
        raise ValueError(f"sides must be a subset of ('l', 'r'), got {sides}")
    flat = c if foot_flat is None else np.asarray(foot_flat, bool)
    if flat.shape != (n, 2):
        raise ValueError(f"foot_flat must be (T, 2) = {(n, 2)}, got {flat.shape}")
    pos: list[np.ndarray | None] = [None, None]
    if feet_m is not None:
        f = np.asarray(feet_m, float)
        if f.shape != (n, 2, 3):
            raise ValueError(f"feet_m must be (T, 2, 3) = {(n, 2, 3)}, got {f.shape}")
        pos = [f[:, i] if np.isfinite(f[:, i]).all() else None for i in range(2)]
    known = [s in sides for s in "lr"]
    both = all(known)

    st = [
        strides(c[:, i], t, min_duration_s=min_stride_s, max_duration_s=max_stride_s)
        for i in (0, 1)
    ]
    ev = [tuple(np.flatnonzero(e) for e in contact_events_np(c[:, i])) for i in (0, 1)]
    fp = [_footprints(c[:, i], flat[:, i], pos[i]) for i in (0, 1)]

    # which strides count (the closing half stride does not)
    keep: list[np.ndarray] = []
    for i in (0, 1):
        s = st[i]
        k = np.ones(s.start.size, bool)
        for m, (b, d) in enumerate(zip(s.end, s.duration_s)):
            if both:
                to_o = ev[1 - i][1]
                k[m] = bool(np.any((t[to_o] > t[b]) & (t[to_o] <= t[b] + 0.5 * d)))
            else:
                runs_a, runs_b, _ = fp[i]
                r = np.searchsorted(runs_a, b)
                stays = t[min(runs_b[r], n - 1)] - t[b] if r < runs_a.size else 0.0
                k[m] = stays <= d
        keep.append(k)

    sides_out: list[SideOutcomes | None] = []
    for i in (0, 1):
        if not known[i]:
            sides_out.append(None)
            continue
        s, k = st[i], keep[i]
        a, b, to = s.start[k], s.end[k], s.toe_off[k]
        dur = t[b] - t[a]
        has_to = to >= 0
        stance = np.where(has_to, t[np.maximum(to, 0)] - t[a], np.nan)
        swing = np.where(has_to, t[b] - t[np.maximum(to, 0)], np.nan)
        if both:
            dbl = np.array([100.0 * np.mean(c[x:y, 0] & c[x:y, 1]) for x, y in zip(a, b)])
        else:
            dbl = np.full(a.size, np.nan)
        runs_a, _, xy = fp[i]
        ra, rb = np.searchsorted(runs_a, a), np.searchsorted(runs_a, b)
        length = np.linalg.norm(xy[rb] - xy[ra], axis=1) if a.size else np.zeros(0)
        steps = _steps(i, t, st, keep, fp) if both else (np.zeros(0),) * 3
        sides_out.append(
            SideOutcomes(
                stride_start_s=t[a],
                stride_end_s=t[b],
                stride_time_s=dur,
                stance_time_s=stance,
                swing_time_s=swing,
                stance_pct=100.0 * stance / dur,
                swing_pct=100.0 * swing / dur,
                double_support_pct=dbl,
                stride_length_m=length,
                stride_velocity_m_s=length / dur,
                step_time_s=steps[0],
                step_length_m=steps[1],
                step_width_m=steps[2],
                initial_contact_s=t[ev[i][0]],
                toe_off_s=t[ev[i][1]],
            )
        )
    left, right = sides_out
    present = [s for s in sides_out if s is not None]
    step_t = np.concatenate([s.step_time_s for s in present]) if present else np.zeros(0)
    stride_t = np.concatenate([s.stride_time_s for s in present]) if present else np.zeros(0)
    if step_t.size:
        cadence = 60.0 / float(np.mean(step_t))
    elif stride_t.size:
        cadence = 120.0 / float(np.mean(stride_t))
    else:
        cadence = math.nan

    def pooled(name: str) -> float:
        return (
            _nanmean(np.concatenate([getattr(s, name) for s in present])) if present else math.nan
        )

    return GaitOutcomes(
        left=left,
        right=right,
        cadence_steps_min=cadence,
        gait_speed_m_s=pooled("stride_velocity_m_s"),
        step_width_m=pooled("step_width_m") if both else math.nan,
        double_support_pct=pooled("double_support_pct") if both else math.nan,
    )


def _steps(i, t, st, keep, fp) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Steps ending with an IC of foot ``i``: ``(time_s, length_m, width_m)``, each ``(M,)``."""
    o = 1 - i
    runs_x, _, xy_x = fp[i]
    runs_o, _, xy_o = fp[o]
    # counted strides of either foot, as [start, end] sample intervals
    span_a = np.concatenate([np.asarray(st[j].start)[np.asarray(keep[j], bool)] for j in (0, 1)])
    span_b = np.concatenate([np.asarray(st[j].end)[np.asarray(keep[j], bool)] for j in (0, 1)])
    times, lengths, widths = [], [], []
    for r, k in enumerate(runs_x):
        if r == 0 and k == 0:  # contact from the first sample: not an IC
            continue
        prev_o = np.flatnonzero(runs_o < k)
        if not prev_o.size:
            continue
        q = int(prev_o[-1])
        j = runs_o[q]
        if j == 0:  # the other foot's contact since the first sample: no IC to start from
            continue
        if r > 0 and runs_x[r - 1] > j:  # two ICs of this foot in a row: no step
            continue
        if not np.any((span_a <= j) & (k <= span_b)):
            continue
        p_x, p_o = xy_x[r], xy_o[q]
        if q + 1 < runs_o.size:
            line = xy_o[q + 1] - p_o
        elif r > 0:
            line = p_x - xy_x[r - 1]
        else:
            line = np.full(2, np.nan)
        norm = float(np.linalg.norm(line))
        v = p_x - p_o
        if np.isfinite(norm) and norm > 1e-9 and np.isfinite(v).all():
            u = line / norm
            length = float(v @ u)
            width = float(abs(u[0] * v[1] - u[1] * v[0]))
        else:
            length = width = math.nan
        times.append(float(t[k] - t[j]))
        lengths.append(length)
        widths.append(width)
    return np.asarray(times), np.asarray(lengths), np.asarray(widths)
