"""Warnings that name things: where in the data (file, columns, samples, times) and what was done.

The pipeline is pure and sees a :class:`~jaxmocap.Trial`, not a file; the file is the trial's
``meta["trial_file"]`` (set in memory by the command line's and the cohort's reader,
``jaxmocap._cohort_inputs.read_spec``), else ``meta["source_file"]`` (dataset readers), else
``"trial"``.
"""

from __future__ import annotations

from typing import Any

import numpy as np

__all__ = [
    "masked_samples_note",
    "missing_mag_note",
    "missing_outputs_note",
    "named",
    "source_of",
    "runs_text",
]

MAX_RUNS = 5
"""Runs listed one by one in a note; the rest are summarised."""


def _runs(bad: np.ndarray) -> np.ndarray:
    """``(R, 2)`` first and last index (inclusive) of the True runs of a ``(T,)`` mask."""
    d = np.diff(np.concatenate([[0], bad.astype(np.int8), [0]]))
    return np.stack([np.flatnonzero(d == 1), np.flatnonzero(d == -1) - 1], axis=1)


def runs_text(bad, time_s=None, max_runs: int = MAX_RUNS) -> str:
    """``"samples 120-179 (t 1.200-1.790 s), 300 (t 3.000 s)"`` for a ``(T,)`` bool mask;
    beyond ``max_runs`` runs, ``"and N more runs (M samples)"``."""
    b = np.asarray(bad, bool)
    t = None if time_s is None else np.asarray(time_s, float)
    runs = _runs(b)
    parts = []
    for a, z in runs[:max_runs]:
        s = f"{a}" if a == z else f"{a}-{z}"
        if t is not None:
            s += f" (t {t[a]:.3f} s)" if a == z else f" (t {t[a]:.3f}-{t[z]:.3f} s)"
        parts.append(s)
    text = ("sample " if b.sum() == 1 else "samples ") + ", ".join(parts)
    if len(runs) > max_runs:
        rest = runs[max_runs:]
        text += f" and {len(rest)} more runs ({int((rest[:, 1] - rest[:, 0] + 1).sum())} samples)"
    return text


def masked_samples_note(
    placement: str, valid, time_s, meta: dict[str, Any] | None = None, has_mag: bool = False
) -> str | None:
    """The pipeline's note on a sensor's invalid samples, or ``None`` if all are valid.

    Args:
        placement: e.g. ``"thigh_l"``.
        valid: ``(T,)`` bool validity mask of that sensor (``Trial.mask[placement]``).
        time_s: ``(T,)`` sample times (s).
        meta: the trial's metadata (for ``source_file``).
        has_mag: the sensor has magnetometer columns.

    Returns:
        e.g. ``"walk.csv, columns thigh_l_acc_*, thigh_l_gyr_*, samples 120-179 (t 1.200-1.790
        s): 60 samples marked invalid in the trial; processed with the trial's values there
        (...); nothing masked downstream"``.
    """
    bad = ~np.asarray(valid, bool)
    if not bad.any():
        return None
    src = _source(meta)
    kinds = ("acc", "gyr", "mag") if has_mag else ("acc", "gyr")
    cols = ", ".join(f"{placement}_{k}_*" for k in kinds)
    return (
        f"{src}, columns {cols}, {runs_text(bad, time_s)}: {int(bad.sum())} samples marked "
        "invalid in the trial; processed with the trial's values there (the recorded ones "
        "where a validity column marked them; jaxmocap.io.read_trial fills empty or "
        "non-finite cells by linear interpolation in time, held at the ends); nothing masked "
        "downstream"
    )


def missing_outputs_note(placements, all_placements, *, has_stance: bool) -> str | None:
    """What a trial with only ``placements`` cannot give, and which sensors it would need.

    Joint angles, knee zero and the pelvis trajectory need every one of ``all_placements``
    (the seven-segment chain); stance, contacts, strides and foot trajectories need a foot
    sensor (or reference contacts, ``has_stance``). Returns ``None`` when nothing is missing.
    """
    have = list(placements)
    missing = [p for p in all_placements if p not in have]
    if not missing:
        return None
    text = (
        f"sensors {have}: no joint angles and no pelvis trajectory (they need all seven "
        f"placements; missing {missing})"
    )
    if not has_stance:
        text += "; no stance, contacts, strides or foot trajectory (they need foot_l and/or foot_r)"
    return text + "; orientations of the sensors present are given"


def missing_mag_note(placements, has_mag, meta: dict[str, Any] | None = None) -> str:
    """The note that magnetometers are not used because some sensors have none.

    Args:
        placements: the sensors run together.
        has_mag: one bool per placement: it has magnetometer columns.
        meta: the trial's metadata (for the file name).
    """
    without = [p for p, h in zip(placements, has_mag) if not h]
    cols = ", ".join(f"{p}_mag_*" for p in without)
    return (
        f"{_source(meta)}, columns {cols}: absent (sensors {without} have no magnetometer); "
        "every sensor's orientation is 6-axis, its heading drifts"
    )


def source_of(meta: dict[str, Any] | None) -> str:
    """The trial's file for messages: ``meta["trial_file"]``, else ``meta["source_file"]``,
    else ``"trial"``."""
    meta = meta or {}
    return str(meta.get("trial_file") or meta.get("source_file") or "trial")


_source = source_of


def named(warning: str, source: str) -> str:
    """``warning`` prefixed with ``source`` (the trial file) unless it names it already."""
    return warning if warning.startswith(source) else f"{source}: {warning}"
