"""The column schema of ``jaxmocap-trial/1``: which columns a file may hold (``time_s``,
``<P>_<kind>_<axis>``, ``<P>_valid``, ``ref_*``), how they group into sensors and references,
and the suggestions offered for a misspelt column."""

from __future__ import annotations

import dataclasses
import difflib
import re

from .._conventions import PLACEMENTS
from ._trial_issues import TrialFormatError

_KINDS = ("acc", "gyr", "mag")


_AXES = ("x", "y", "z")


_QUAT = ("qw", "qx", "qy", "qz")


_SENSOR_RE = re.compile(r"^(?P<p>.+)_(?P<k>acc|gyr|mag)_(?P<a>[xyz])$")


_TRIPLE_RE = re.compile(r"^ref_(?P<n>.+)_(?P<a>[xyz])_m$")


_QUAT_RE = re.compile(r"^ref_(?P<n>.+)_(?P<c>q[wxyz])$")


def _canonical_names() -> list[str]:
    names = ["time_s"]
    for p in PLACEMENTS:
        names += [f"{p}_{k}_{a}" for k in _KINDS for a in _AXES]
        names.append(f"{p}_valid")
    return names


def _reference_names() -> list[str]:
    from .._conventions import JOINT_ANGLE_NAMES, JOINTS

    names = [f"ref_pelvis_{a}_m" for a in _AXES] + ["ref_contact_l", "ref_contact_r"]
    names += [f"ref_{p}_{c}" for p in PLACEMENTS for c in _QUAT]
    names += [f"ref_{j}_{a}_deg" for j in JOINTS for a in JOINT_ANGLE_NAMES]
    return names


# Valid names to suggest from when a column is not recognised (any ref_* is valid, these are
# the documented ones).
_CANONICAL = _canonical_names() + _reference_names()


def _suggest(name: str, candidates: list[str]) -> str:
    low = {c.lower(): c for c in candidates}
    if name.strip().lower() in low:
        return f"; did you mean {low[name.strip().lower()]!r}?"
    match = difflib.get_close_matches(name.lower(), list(low), n=1, cutoff=0.6)
    return f"; did you mean {low[match[0]]!r}?" if match else ""


@dataclasses.dataclass
class _Schema:
    time: int
    sensors: dict[str, dict[str, list[int]]]  # placement -> kind -> 3 column indices
    valid: dict[str, int]
    triples: dict[str, list[int]]  # reference key "<n>_m" -> 3 indices
    quats: dict[str, list[int]]  # reference key "<n>_q" -> 4 indices
    scalars: dict[str, int]  # reference key -> index
    ignored: list[int]


def _parse_schema(names: list[str], file: str, strict: bool) -> _Schema:
    seen: dict[str, int] = {}
    for i, n in enumerate(names):
        if n in seen:
            raise TrialFormatError(
                f"{file}: column {n!r} appears twice (columns {seen[n]} and {i}, 0-based)"
            )
        seen[n] = i
    if "time_s" not in seen:
        raise TrialFormatError(
            f"{file}: no 'time_s' column (seconds){_suggest('time_s', names) or '.'}"
            f" Columns are: {', '.join(names[:8])}{' ...' if len(names) > 8 else ''}"
        )
    sensors: dict[str, dict[str, dict[str, int]]] = {}
    valid_cols: dict[str, int] = {}
    triples: dict[str, dict[str, int]] = {}
    quats: dict[str, dict[str, int]] = {}
    scalars: dict[str, int] = {}
    pending_valid: dict[str, int] = {}
    unknown: list[int] = []
    for i, n in enumerate(names):
        if n == "time_s":
            continue
        if n.startswith("ref_"):
            if m := _TRIPLE_RE.match(n):
                triples.setdefault(m["n"], {})[m["a"]] = i
            elif m := _QUAT_RE.match(n):
                quats.setdefault(m["n"], {})[m["c"]] = i
            elif len(n) > 4:
                scalars[n[4:]] = i
            else:
                raise TrialFormatError(f"{file}: column {n!r}: a reference column needs a name")
            continue
        if m := _SENSOR_RE.match(n):
            p = m["p"]
            if p not in PLACEMENTS and strict:
                raise TrialFormatError(
                    f"{file}: column {n!r}: unknown placement {p!r} (known: "
                    f"{', '.join(PLACEMENTS)}){_suggest(n, _CANONICAL)} "
                    "To process it, name the sensor after the segment it sits on (rename the "
                    "columns, or pass placement='pelvis' etc. to the dataset reader before "
                    "write_trial); in Python, strict=False accepts other placement names."
                )
            sensors.setdefault(p, {}).setdefault(m["k"], {})[m["a"]] = i
            continue
        if n.endswith("_valid"):
            pending_valid[n[: -len("_valid")]] = i
            continue
        unknown.append(i)
    for p, i in pending_valid.items():
        if p in sensors:
            valid_cols[p] = i
        else:
            unknown.append(i)
    if unknown and strict:
        n = names[unknown[0]]
        raise TrialFormatError(
            f"{file}: column {n!r} is not a jaxmocap-trial/1 column"
            f"{_suggest(n, _CANONICAL + [names[i] for i in range(len(names)) if i not in unknown])}"
            " (sensor columns are <placement>_<acc|gyr|mag>_<x|y|z>, references start with"
            " 'ref_'; pass strict=False to ignore unknown columns)"
        )
    out_sensors: dict[str, dict[str, list[int]]] = {}
    for p in sensors:  # file order, so that write -> read keeps the trial's order
        kinds = sensors[p]
        out_sensors[p] = {}
        for k in _KINDS:
            have = kinds.get(k, {})
            if k == "mag" and not have:
                continue
            missing = [f"{p}_{k}_{a}" for a in _AXES if a not in have]
            if missing:
                present = sorted(names[i] for kk in kinds.values() for i in kk.values())
                raise TrialFormatError(
                    f"{file}: placement {p!r} has columns {present} but lacks "
                    f"{missing} (a sensor needs all of acc_x..z and gyr_x..z; mag_x..z is "
                    "optional but must be complete)"
                )
            out_sensors[p][k] = [have[a] for a in _AXES]
    if not out_sensors and strict:
        raise TrialFormatError(
            f"{file}: no sensor columns (<placement>_acc_x ...); columns are "
            f"{', '.join(names[:8])}{' ...' if len(names) > 8 else ''}"
        )
    out_triples = {}
    for n, d in triples.items():
        missing = [f"ref_{n}_{a}_m" for a in _AXES if a not in d]
        if missing:
            raise TrialFormatError(
                f"{file}: reference position {n!r} has "
                f"{sorted('ref_' + n + '_' + a + '_m' for a in d)} but lacks {missing}"
            )
        out_triples[f"{n}_m"] = [d[a] for a in _AXES]
    out_quats = {}
    for n, d in quats.items():
        missing = [f"ref_{n}_{c}" for c in _QUAT if c not in d]
        if missing:
            raise TrialFormatError(
                f"{file}: reference quaternion {n!r} has "
                f"{sorted('ref_' + n + '_' + c for c in d)} but lacks {missing}"
            )
        out_quats[f"{n}_q"] = [d[c] for c in _QUAT]
    for key in scalars:
        if key in out_triples or key in out_quats:
            raise TrialFormatError(
                f"{file}: column 'ref_{key}' clashes with the grouped reference {key!r}"
            )
    return _Schema(
        time=seen["time_s"],
        sensors=out_sensors,
        valid=valid_cols,
        triples=out_triples,
        quats=out_quats,
        scalars=scalars,
        ignored=sorted(unknown),
    )
