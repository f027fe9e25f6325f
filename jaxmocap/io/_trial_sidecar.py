"""The JSON sidecar of a trial file (``<stem>.json``): reading it and checking its keys
(rate, subject, segment lengths, sensor-to-segment rotations) before any data is used."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any, TypeGuard

from .._trial import TRIAL_FORMAT
from ._trial_issues import TrialFormatError
from ._trial_tables import _stem_path


def _read_sidecar(path: Path, notes: list[str] | None = None) -> dict | None:
    side = _stem_path(path).with_suffix(".json")
    if not side.exists():
        return None
    try:
        meta = json.loads(side.read_text(encoding="utf-8"))
    except json.JSONDecodeError as err:
        raise TrialFormatError(
            f"{side}: sidecar is not valid JSON: {err.msg} at line {err.lineno}"
        ) from None
    if not isinstance(meta, dict):
        raise TrialFormatError(f"{side}: sidecar must be a JSON object, got {type(meta).__name__}")
    fmt = meta.get("format", TRIAL_FORMAT)
    if fmt != TRIAL_FORMAT:
        raise TrialFormatError(
            f"{side}: key 'format' is {fmt!r}; this reader understands {TRIAL_FORMAT!r}"
        )
    _validate_sidecar(meta, str(side), notes)
    return meta


def _is_number(v: Any) -> TypeGuard[float]:
    return isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)


def _validate_sidecar(meta: dict, side: str, notes: list[str] | None = None) -> None:
    """Check the documented sidecar keys (all optional); others pass through untouched.

    ``subject.segment_lengths_m`` must build a skeleton (:func:`jaxmocap.skeleton_from_dict`,
    any subset: the rest is filled from anthropometric ratios); what was filled is appended to
    ``notes``.
    """

    def need(ok: bool, key: str, what: str, value: Any) -> None:
        if not ok:
            raise TrialFormatError(f"{side}: key {key!r} must be {what}, got {value!r}")

    if (v := meta.get("sampling_rate_hz")) is not None:
        need(_is_number(v) and v > 0, "sampling_rate_hz", "a positive number (Hz)", v)
    if (subj := meta.get("subject")) is not None:
        need(isinstance(subj, dict), "subject", "an object", subj)
        if (v := subj.get("height_m")) is not None:
            need(_is_number(v) and 0 < v < 3, "subject.height_m", "a height in metres", v)
        if (seg := subj.get("segment_lengths_m")) is not None:
            need(isinstance(seg, dict), "subject.segment_lengths_m", "an object", seg)
            for k, v in seg.items():
                # a scalar (both sides) or [left, right], as skeleton_to_dict writes
                vals = v if isinstance(v, list) and len(v) == 2 else [v]
                need(
                    all(_is_number(x) and 0 < x < 2 for x in vals),
                    f"subject.segment_lengths_m.{k}",
                    "a length in metres, or [left, right] lengths",
                    v,
                )
            from .._skeleton import skeleton_from_dict

            height = subj.get("height_m")
            try:
                skeleton_from_dict(
                    seg,
                    height_m=height,
                    name="subject.segment_lengths_m",
                    notes=notes if notes is not None else [],
                )
            except ValueError as err:
                raise TrialFormatError(f"{side}: {err}") from None
    if (s2s := meta.get("sensor_to_segment")) is not None:
        need(isinstance(s2s, dict), "sensor_to_segment", "an object", s2s)
        for k, q in s2s.items():
            ok = (
                isinstance(q, list)
                and len(q) == 4
                and all(_is_number(c) for c in q)
                and abs(math.sqrt(sum(c * c for c in q)) - 1.0) < 1e-3
            )
            need(ok, f"sensor_to_segment.{k}", "a unit quaternion [w, x, y, z]", q)
    if (route := meta.get("route")) is not None:
        need(isinstance(route, dict), "route", "an object", route)
        if (v := route.get("kind")) is not None:
            # DESIGN lists straight|circle|free; the simulator adds "waypoints": any name.
            need(isinstance(v, str) and bool(v), "route.kind", "a name (straight, circle, ...)", v)
        if (v := route.get("length_m")) is not None:
            need(_is_number(v) and v >= 0, "route.length_m", "a length in metres", v)
