"""IPOL reference gait data (Voisard et al. 2023): feet and lower back, 10 m – U-turn – 10 m.

Repository ``CyrilVoisard/ipol_dataset_1`` (commit ``b9f4bbb``), article IPOL 2023,
https://www.ipol.im/pub/art/2023/497/ ; events annotated after Barrois et al. 2017 and manually
checked. **Licence AGPL-3.0: for evaluation only.** This module reads the files where they lie
(``../shared/data/ipol-gait-voisard2023``); nothing of them is copied into jaxmocap.

Each trial ``<subject>-<trial>`` has three Xsens MTw Awinda units at 100 Hz: ``_lb`` lower back
at L5 (placement ``pelvis``), ``_lf`` left foot (``foot_l``) and ``_rf`` right foot
(``foot_r``), and a JSON file with the subject (age, sex, height, weight), the walking and U-turn
boundaries and the annotated footsteps of each foot.

Time base: the Awinda packet counter, shared by the three units. Packets one unit dropped (and
samples before a unit's first or after its last packet) are filled with that unit's previous
sample and masked ``False``; a repeated counter keeps its first packet. ``time_s = counter / 100``.

Event indices: the published indices count 100 Hz samples on the packet-counter grid, from each
unit's own first packet (this is what the authors' loader does: it re-bases ``PacketCounter``
per file and interpolates over dropped packets). They are shifted onto the shared grid here.
Checked: on this grid the foot's ``|gyr|`` inside the annotated swings is more than twice its
stance value in all 19 trials, while indexing file rows instead fails where packets were
dropped (trial 16-1). The 0-2 sample re-basing shift itself is too small to verify this way.
"""

from __future__ import annotations

import json
import os
import re
from pathlib import Path
from typing import Any

import numpy as np

from ..._trial import Trial
from ._common import (
    as_dir,
    as_file,
    check_finite,
    fill_gaps_by_counter,
    make_trial,
    read_xsens_text,
    xsens_columns,
)

__all__ = ["PLACEMENTS", "list_trials", "read_trial"]

_WHAT = "IPOL gait (Voisard 2023)"
_RATE_HZ = 100.0

PLACEMENTS: dict[str, str] = {"lb": "pelvis", "lf": "foot_l", "rf": "foot_r"}
"""File suffix → jaxmocap placement (``lb`` is the lower-back unit at L5, called ``pelvis``)."""

_SENSOR = {
    "pelvis": "Xsens MTw Awinda on the lower back (L5)",
    "foot_l": "Xsens MTw Awinda on the left foot (instep)",
    "foot_r": "Xsens MTw Awinda on the right foot (instep)",
}
_ID = re.compile(r"^(\d+)-(\d+)$")


def list_trials(folder: str | os.PathLike) -> list[str]:
    """Trial ids (``"<subject>-<trial>"``) with a JSON and all three sensor files, in numeric order.

    ``folder`` is the dataset folder or its ``GaitData`` sub-folder.
    """
    d = _data_dir(as_dir(folder, _WHAT))
    ids = []
    for j in d.glob("*.json"):
        m = _ID.match(j.stem)
        if m and all((d / f"{j.stem}_{s}.txt").is_file() for s in PLACEMENTS):
            ids.append((int(m[1]), int(m[2]), j.stem))
    return [i for *_, i in sorted(ids)]


def _data_dir(d: Path) -> Path:
    return d / "GaitData" if (d / "GaitData").is_dir() else d


def _resolve(
    path_or_id: str | int | os.PathLike, folder: str | os.PathLike | None
) -> tuple[Path, str]:
    """The folder holding the trial files and the trial id."""
    if isinstance(path_or_id, int):
        path_or_id = f"{path_or_id}-1"
    s = os.fspath(path_or_id)
    if _ID.match(s):
        if folder is None:
            raise ValueError(
                f"{_WHAT}: trial id {s!r} given without folder=; pass the dataset folder "
                "or the path of the trial's .json file"
            )
        return _data_dir(as_dir(folder, _WHAT)), s
    p = Path(s)
    stem = p.stem
    for suffix in ("_lb", "_lf", "_rf"):
        stem = stem.removesuffix(suffix)
    if not _ID.match(stem):
        raise ValueError(
            f"{_WHAT}: {p}: not an IPOL trial name (expected '<subject>-<trial>' such as "
            "'1-1', or its .json / _lb.txt / _lf.txt / _rf.txt file)"
        )
    as_file(p, _WHAT)
    return p.parent, stem


def _events(raw: Any, key: str, path: Path) -> list[list[int]]:
    if not isinstance(raw, list) or not all(
        isinstance(e, list) and len(e) == 2 and all(isinstance(x, int | float) for x in e)
        for e in raw
    ):
        raise ValueError(f"{_WHAT}: {path}: {key!r} must be a list of [start, end] sample pairs")
    return [[int(a), int(b)] for a, b in raw]


def read_trial(
    path_or_id: str | int | os.PathLike,
    *,
    folder: str | os.PathLike | None = None,
    mag_field_ut: float | None = None,
) -> Trial:
    """Read one IPOL trial: three Xsens units, subject data and the annotated footsteps.

    Args:
        path_or_id: the trial's ``.json`` or one of its ``_lb/_lf/_rf.txt`` files, or a trial
            id ``"<subject>-<trial>"`` / a subject number (trial 1) together with ``folder``.
        folder: the dataset folder (or its ``GaitData``) when ``path_or_id`` is an id.
        mag_field_ut: the local field strength in µT to scale the magnetometer by. Xsens
            exports the magnetometer normalised to the field at the unit's calibration
            (arbitrary units, norm about 1); without it the values are kept in those units.

    Returns:
        A trial with placements ``pelvis`` (lower back), ``foot_l``, ``foot_r``: ``acc``
        ``(T, 3)`` m/s² specific force, ``gyr`` ``(T, 3)`` rad/s, ``mag`` ``(T, 3)`` (see
        ``mag_field_ut``), in each MTw's own axes (not rotated: the foot units sit tilted on the
        instep), on the packet-counter time base at 100 Hz (``mask`` marks dropped packets).
        Reference ``contact_l``/``contact_r`` ``(T,)``: 0 from each annotated footstep's start
        (foot-off) to its end (foot-strike), 1 elsewhere. Sidecar: ``subject`` (``id``,
        ``age``, ``sex``, ``height_m``, ``weight_kg``), ``trial_boundaries`` and
        ``uturn_boundaries`` ``[start, end]`` and ``footsteps`` ``{foot_l: [[off, strike],
        ...], foot_r: ...}`` as sample indices of this trial, ``route`` (20 m: 10 m, U-turn,
        10 m back), per-unit ``gaps`` and ``first_packet_counter``.

    Raises:
        ValueError: missing files, a file of another format, a truncated file, a counter that
            goes backwards, or non-finite samples (naming the file and line or sample).
    """
    d, tid = _resolve(path_or_id, folder)
    jpath = as_file(d / f"{tid}.json", _WHAT)
    try:
        info = json.loads(jpath.read_text(encoding="utf-8"))
    except json.JSONDecodeError as err:
        raise ValueError(f"{_WHAT}: {jpath}: not valid JSON ({err})") from None
    need = ("TrialBoundaries", "UTurnBoundaries", "LeftFootEvents", "RightFootEvents")
    if not isinstance(info, dict) or any(k not in info for k in need):
        raise ValueError(
            f"{_WHAT}: {jpath}: expected keys {list(need)} (is this an IPOL trial file?)"
        )

    raw: dict[str, tuple[np.ndarray, np.ndarray, Path]] = {}
    for suffix, placement in PLACEMENTS.items():
        p = as_file(d / f"{tid}_{suffix}.txt", _WHAT)
        names, values, head = read_xsens_text(p, what=_WHAT)
        if names[0] != "PacketCounter":
            raise ValueError(
                f"{_WHAT}: {p}: first column must be 'PacketCounter', got {names[0]!r}"
            )
        if head["sampling_rate_hz"] not in (None, _RATE_HZ):
            raise ValueError(
                f"{_WHAT}: {p}: sampling rate {head['sampling_rate_hz']} Hz, expected 100 Hz"
            )
        check_finite(values, names, what=_WHAT, path=p)
        cols = [xsens_columns(names, values, k, what=_WHAT, path=p) for k in ("Acc", "Gyr", "Mag")]
        if not np.all(values[:, 0] == np.rint(values[:, 0])):
            raise ValueError(f"{_WHAT}: {p}: PacketCounter must hold whole numbers")
        raw[placement] = (values[:, 0].astype(np.int64), np.concatenate(cols, axis=1), p)

    start = min(int(c[0]) for c, _, _ in raw.values())
    stop = max(int(c[-1]) for c, _, _ in raw.values()) + 1
    sensors, mask, gaps, first = {}, {}, {}, {}
    mag_scale = 1.0 if mag_field_ut is None else float(mag_field_ut)
    for placement, (counter, vals, p) in raw.items():
        grid, m, report = fill_gaps_by_counter(counter, vals, start, stop, what=f"{_WHAT}: {p}")
        sensors[placement] = {
            "acc": grid[:, 0:3],
            "gyr": grid[:, 3:6],
            "mag": grid[:, 6:9] * mag_scale,
        }
        mask[placement] = m
        gaps[placement] = report
        first[placement] = int(counter[0])
    n = stop - start
    time_s = (start + np.arange(n)) / _RATE_HZ

    def to_trial(index: int, placement: str) -> int:
        # The published indices count from each unit's own first packet (the authors' loader
        # re-bases PacketCounter per file); shift them onto the shared counter grid.
        return int(index + first[placement] - start)

    footsteps = {}
    contact = {}
    for key, placement in (("LeftFootEvents", "foot_l"), ("RightFootEvents", "foot_r")):
        ev = [
            [to_trial(a, placement), to_trial(b, placement)]
            for a, b in _events(info[key], key, jpath)
        ]
        for a, b in ev:
            if not 0 <= a <= b < n:
                raise ValueError(
                    f"{_WHAT}: {jpath}: {key} pair {[a, b]} outside the {n} samples or reversed"
                )
        footsteps[placement] = ev
        c = np.ones((n,), dtype=np.int32)
        for a, b in ev:
            c[a:b] = 0
        contact[f"contact_{placement[-1]}"] = c
    bounds = {}
    for key, name in (
        ("TrialBoundaries", "trial_boundaries"),
        ("UTurnBoundaries", "uturn_boundaries"),
    ):
        b = info[key]
        if not (isinstance(b, list) and len(b) == 2):
            raise ValueError(f"{_WHAT}: {jpath}: {key!r} must be [start, end]")
        bounds[name] = [to_trial(int(b[0]), "pelvis"), to_trial(int(b[1]), "pelvis")]

    def num(key: str, scale: float = 1.0) -> float | None:
        v = info.get(key)
        return None if v is None or not np.isfinite(v) else round(float(v) * scale, 9)

    meta: dict[str, Any] = {
        "dataset": "ipol-gait-voisard2023",
        "trial": tid,
        "source_files": [f"{tid}.json"] + [f"{tid}_{s}.txt" for s in PLACEMENTS],
        "sampling_rate_hz": _RATE_HZ,
        "licence": "AGPL-3.0 (CyrilVoisard/ipol_dataset_1): evaluation only, not redistributed",
        "subject": {
            "id": str(info.get("Subject", tid.split("-")[0])),
            "age": num("Age"),
            "sex": info.get("Gender"),
            "height_m": num("Height", 0.01),
            "weight_kg": num("Weight"),
        },
        "route": {"kind": "free", "length_m": 20.0, "description": "10 m, U-turn, 10 m back"},
        "sensor": {p: _SENSOR[p] for p in sensors},
        "axes": {p: "Xsens MTw body axes (not rotated into a segment frame)" for p in sensors},
        "units_in_file": {
            "acc": "m/s^2",
            "gyr": "rad/s",
            "mag": "a.u. (Xsens normalised to the local field, norm ~1)",
        },
        "mag_unit": "uT" if mag_field_ut is not None else "a.u. (Xsens normalised, norm ~1)",
        "footsteps": footsteps,
        "footstep_convention": "[start, end] = [foot-off, foot-strike] of one swing (inferred from "
        "durations in SOURCE.md, not stated by the authors); contact_<s> is 0 inside",
        **bounds,
        "event_index_unit": "sample index of this trial "
        "(time_s[i] = (i + grid_start_counter) / 100); "
        "published indices count from each unit's own first packet and were shifted accordingly",
        "grid_start_counter": start,
        "first_packet_counter": first,
        "gaps": gaps,
    }
    return make_trial(time_s, sensors, mask=mask, reference=contact, meta=meta)
