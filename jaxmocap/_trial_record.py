"""The sidecar of a trial as one typed record, parsed and checked once.

A trial's metadata (``Trial.meta``, the sidecar JSON of the trial format,
``jaxmocap/docs/pages/trial-format.md``) is a free-form dict that dataset readers, the
simulator and users fill. The stages need a few of its entries: who walked
(subject id, height, measured segment lengths), how the sensors sit on the segments (the true
or nominal ``sensor_to_segment`` quaternions and the sensors' offsets on the feet) and which
units were calibrated how (``calibration[placement]["mag_aligned"]``). :func:`trial_record`
reads those once, checks their shapes and values, and names the file and the key of anything
wrong, before any filter runs; the pipeline reads the record, never the dict.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ._notes import source_of

__all__ = ["TrialRecord", "trial_record"]


@dataclass(frozen=True)
class TrialRecord:
    """What the stages read from a trial's sidecar (see :func:`trial_record`).

    Attributes:
        source: the trial's file (``meta["trial_file"]`` or ``meta["source_file"]``), or
            ``"trial"``; used in messages.
        subject_id: ``subject.id`` or ``None``.
        height_m: ``subject.height_m`` (m) or ``None``.
        segment_lengths_m: ``subject.segment_lengths_m``, measured lengths by skeleton field
            (m, or ``[left, right]`` for the per-side segments; any subset, the rest from
            anthropometric ratios).
        sensor_to_segment: ``sensor_to_segment``: per placement ``q_segment_sensor`` ``(4,)``
            (w, x, y, z), normalised; empty if absent.
        sensor_to_segment_nominal: ``sensor_to_segment_nominal`` (the mounting as intended,
            e.g. the simulator's before its mounting errors), as above.
        sensor_offset_m: ``sensor_offset_m``: per placement the sensor's position ``(3,)`` in
            its segment frame (m); empty if absent.
        mag_aligned: per placement, whether its calibration record applied a magnetometer
            alignment (``calibration[placement]["mag_aligned"]``).
    """

    source: str = "trial"
    subject_id: str | None = None
    height_m: float | None = None
    segment_lengths_m: Mapping[str, Any] = field(default_factory=dict)
    sensor_to_segment: Mapping[str, np.ndarray] = field(default_factory=dict)
    sensor_to_segment_nominal: Mapping[str, np.ndarray] = field(default_factory=dict)
    sensor_offset_m: Mapping[str, np.ndarray] = field(default_factory=dict)
    mag_aligned: Mapping[str, bool] = field(default_factory=dict)

    @property
    def mounting(self) -> Mapping[str, np.ndarray]:
        """The mounting the standing alignment starts from: the nominal one where the sidecar
        has it, else ``sensor_to_segment`` (empty: identity)."""
        return self.sensor_to_segment_nominal or self.sensor_to_segment


def _vectors(meta: Mapping[str, Any], key: str, n: int, source: str, unit: bool):
    raw = meta.get(key)
    if raw is None:
        return {}
    if not isinstance(raw, Mapping):
        raise ValueError(
            f"{source}: sidecar {key} must map placements to {n} numbers, got {type(raw).__name__}"
        )
    out = {}
    for p, v in raw.items():
        try:
            a = np.asarray(v, dtype=float)
        except (TypeError, ValueError):
            a = np.full(0, np.nan)
        if a.shape != (n,) or not np.isfinite(a).all():
            raise ValueError(f"{source}: sidecar {key}.{p} must be {n} finite numbers, got {v!r}")
        if unit:
            norm = float(np.linalg.norm(a))
            if not norm > 1e-6:
                raise ValueError(f"{source}: sidecar {key}.{p} is not a rotation (norm {norm:g})")
            a = a / norm
        out[str(p)] = a
    return out


def trial_record(trial) -> TrialRecord:
    """Parse and check the sidecar entries the stages use (see the module docstring).

    Args:
        trial: a :class:`jaxmocap.Trial` (its ``meta``).

    Returns:
        :class:`TrialRecord`.

    Raises:
        ValueError: an entry of the wrong shape or value (a quaternion that is not 4 finite
            numbers, an offset that is not 3, a height or segment length that is not a
            positive number), naming the trial's file and the sidecar key.
    """
    meta = trial.meta or {}
    source = source_of(meta)
    subject = meta.get("subject") or {}
    if not isinstance(subject, Mapping):
        raise ValueError(f"{source}: sidecar subject must be an object, got {subject!r}")
    height = subject.get("height_m")
    if height is not None:
        if isinstance(height, bool) or not isinstance(height, (int, float)):
            raise ValueError(f"{source}: sidecar subject.height_m must be a number, got {height!r}")
        if not (math.isfinite(height) and height > 0):
            raise ValueError(f"{source}: sidecar subject.height_m must be > 0 m, got {height!r}")
        height = float(height)
    lengths = subject.get("segment_lengths_m") or {}
    if not isinstance(lengths, Mapping):
        raise ValueError(
            f"{source}: sidecar subject.segment_lengths_m must map segments to metres, got "
            f"{lengths!r}"
        )
    seg: dict[str, Any] = {}
    for k, v in lengths.items():
        # a length, or a (left, right) pair for the per-side segments
        vals = list(v) if isinstance(v, (list, tuple)) else [v]
        ok = 1 <= len(vals) <= 2 and all(
            isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x) and x > 0
            for x in vals
        )
        if not ok:
            raise ValueError(
                f"{source}: sidecar subject.segment_lengths_m.{k} must be a length > 0 m (or a "
                f"left, right pair), got {v!r}"
            )
        seg[str(k)] = [float(x) for x in vals] if isinstance(v, (list, tuple)) else float(v)
    cal = meta.get("calibration") or {}
    if not isinstance(cal, Mapping):
        raise ValueError(f"{source}: sidecar calibration must be an object, got {cal!r}")
    sid = subject.get("id")
    return TrialRecord(
        source=source,
        subject_id=None if sid is None else str(sid),
        height_m=height,
        segment_lengths_m=seg,
        sensor_to_segment=_vectors(meta, "sensor_to_segment", 4, source, True),
        sensor_to_segment_nominal=_vectors(meta, "sensor_to_segment_nominal", 4, source, True),
        sensor_offset_m=_vectors(meta, "sensor_offset_m", 3, source, False),
        mag_aligned={
            str(p): bool((c or {}).get("mag_aligned")) for p, c in cal.items() if c is not None
        },
    )
