"""Reading and writing trial files in the ``jaxmocap-trial/1`` format (CSV or Parquet + JSON).

One row per sample, one column per channel (see ``DESIGN.md``, "The trial format"):

- ``time_s`` — seconds, strictly increasing;
- ``<P>_acc_x .. _z`` (m/s², specific force), ``<P>_gyr_x .. _z`` (rad/s) and optionally
  ``<P>_mag_x .. _z`` (µT) for any subset of the placements ``pelvis, thigh_l, shank_l, foot_l,
  thigh_r, shank_r, foot_r`` (other names only with ``strict=False``);
- optionally ``<P>_valid`` (0/1): the sensor's mask, written only where some sample is invalid,
  so that masks survive a round trip (an extension of the DESIGN schema, read and written here);
- reference columns ``ref_*`` grouped by the rule in :mod:`jaxmocap._trial`:
  ``ref_<n>_x_m, _y_m, _z_m`` → ``reference["<n>_m"]`` ``(T, 3)``; ``ref_<n>_qw .. _qz`` →
  ``reference["<n>_q"]`` ``(T, 4)``; any other ``ref_<n>`` → ``reference["<n>"]`` ``(T,)``.

The sidecar ``<stem>.json`` holds the metadata (``format: "jaxmocap-trial/1"``, rate, subject,
sensor-to-segment rotations, route); Parquet files also carry it in their schema metadata.

Reading is vectorised (``pyarrow.csv`` / ``pyarrow.parquet`` into float64 columns, NumPy
checks). Structural problems raise :class:`TrialFormatError` naming the file, column and row;
problems in the data (gaps, jitter, non-finite runs, implausible units) never raise by default:
they are listed in a :class:`TrialReport`, and :func:`read_trial` emits them as one
:class:`TrialWarning`. Rows are numbered from 0 over the data rows (the first row under the CSV
header is row 0, which is CSV line 2).
"""

from __future__ import annotations

import csv
import dataclasses
import difflib
import gzip
import io
import json
import math
import os
import re
import warnings
from collections.abc import Mapping
from pathlib import Path
from typing import Any, Literal, TypeGuard

import jax
import numpy as np

from .._conventions import GRAVITY_M_S2, PLACEMENTS
from .._trial import TRIAL_FORMAT, Trial

__all__ = [
    "TrialFormatError",
    "TrialIssue",
    "TrialReport",
    "TrialWarning",
    "read_trial",
    "read_trial_with_report",
    "trial_columns",
    "write_trial",
]

_KINDS = ("acc", "gyr", "mag")
_AXES = ("x", "y", "z")
_QUAT = ("qw", "qx", "qy", "qz")
_SENSOR_RE = re.compile(r"^(?P<p>.+)_(?P<k>acc|gyr|mag)_(?P<a>[xyz])$")
_TRIPLE_RE = re.compile(r"^ref_(?P<n>.+)_(?P<a>[xyz])_m$")
_QUAT_RE = re.compile(r"^ref_(?P<n>.+)_(?P<c>q[wxyz])$")

GAP_FACTOR = 1.5
"""An interval longer than this many median sample periods is a gap."""
JITTER_TOL = 0.1
"""An interval deviating from the median period by more than this fraction is non-uniform."""
GYR_DEG_S_THRESHOLD_RAD_S = 35.0
"""Sustained angular rates above this are not human segment motion in rad/s (deg/s data)."""
MAX_RUNS_LISTED = 20
"""At most this many runs of one kind are listed per column; the rest are summarised."""

# Unit name -> factor to the canonical unit (m/s², rad/s, µT, s).
_UNITS: dict[str, dict[str, float]] = {
    "acc": {"m/s^2": 1.0, "m/s2": 1.0, "m/s²": 1.0, "g": GRAVITY_M_S2, "mg": GRAVITY_M_S2 / 1e3},
    "gyr": {"rad/s": 1.0, "deg/s": math.pi / 180.0, "dps": math.pi / 180.0},
    "mag": {
        "ut": 1.0,
        "µt": 1.0,
        "μt": 1.0,
        "gauss": 100.0,
        "g": 100.0,
        "mgauss": 0.1,
        "mg": 0.1,
        "nt": 1e-3,
        "t": 1e6,
    },
    "time": {"s": 1.0, "ms": 1e-3, "us": 1e-6, "µs": 1e-6, "ns": 1e-9},
}


class TrialFormatError(ValueError):
    """A trial file that cannot be read as ``jaxmocap-trial/1``; the message names file,
    column and row."""


class TrialWarning(UserWarning):
    """Problems found in a trial's data (gaps, non-finite runs, units...), raised by
    :func:`read_trial` as one warning; :func:`read_trial_with_report` returns them instead."""


@dataclasses.dataclass(frozen=True)
class TrialIssue:
    """One finding about a trial file.

    Attributes:
        kind: ``"gap"``, ``"non_uniform"``, ``"nonfinite"``, ``"units"``, ``"sampling_rate"``,
            ``"precision"``, ``"resampled"``, ``"filled"``, ``"ignored_column"`` or
            ``"segment_lengths"`` (sidecar segment lengths filled from anthropometric ratios).
        file: the file it is about.
        column: the column (or column pattern such as ``"pelvis_gyr_*"``), or ``None``.
        rows: ``(first, last)`` data rows (0-based, inclusive) of the original file, or ``None``.
        message: what was found and what was done about it.
        fix: how to fix it when reading (e.g. ``"units={'gyr': 'deg/s'}"``), or ``None``.
    """

    kind: str
    file: str
    column: str | None
    rows: tuple[int, int] | None
    message: str
    fix: str | None = None

    def __str__(self) -> str:
        where = [self.file]
        if self.column is not None:
            where.append(f"column {self.column!r}")
        if self.rows is not None:
            a, b = self.rows
            where.append(f"row {a}" if a == b else f"rows {a}-{b}")
        text = f"{', '.join(where)}: {self.message}"
        if self.fix:
            text += f" (fix: {self.fix})"
        return text


@dataclasses.dataclass(frozen=True)
class TrialReport:
    """What :func:`read_trial_with_report` found and did.

    Attributes:
        file: the trial file.
        n_rows: data rows in the file.
        n_samples: samples in the returned trial (differs after resampling or gap filling).
        warnings: the :class:`TrialIssue` s, in the order found.
    """

    file: str
    n_rows: int
    n_samples: int
    warnings: tuple[TrialIssue, ...] = ()

    @property
    def ok(self) -> bool:
        """``True`` when nothing but requested actions (resampling, filling) and the documented
        completion of partial segment lengths from anthropometric ratios was reported."""
        return all(w.kind in ("resampled", "filled", "segment_lengths") for w in self.warnings)

    def of_kind(self, kind: str) -> tuple[TrialIssue, ...]:
        return tuple(w for w in self.warnings if w.kind == kind)

    def as_dicts(self) -> list[dict[str, Any]]:
        """The findings as JSON-ready dicts (for result summaries)."""
        return [dataclasses.asdict(w) for w in self.warnings]

    def __str__(self) -> str:
        head = f"{self.file}: {self.n_rows} rows -> {self.n_samples} samples"
        if not self.warnings:
            return head + ", no issues"
        return "\n".join(
            [head + f", {len(self.warnings)} issue(s):"] + [f"  - {w}" for w in self.warnings]
        )


# --------------------------------------------------------------------------------------------
# Column schema
# --------------------------------------------------------------------------------------------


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


def trial_columns(trial: Trial) -> list[str]:
    """The column names :func:`write_trial` writes for ``trial``, in order."""
    return _plan_columns(trial)[0]


# --------------------------------------------------------------------------------------------
# Low-level table reading
# --------------------------------------------------------------------------------------------


def _is_gz(path: Path) -> bool:
    return path.suffix.lower() == ".gz"


def _stem_path(path: Path) -> Path:
    p = path.with_suffix("") if _is_gz(path) else path
    return p.with_suffix("")


def _detect_format(path: Path, fmt: str | None) -> str:
    if fmt is not None:
        f = fmt.lower()
        if f not in ("csv", "parquet"):
            raise ValueError(f"format must be 'csv' or 'parquet', got {fmt!r}")
        return f
    suffixes = [s.lower() for s in path.suffixes]
    if suffixes[-1:] == [".parquet"] or suffixes[-1:] == [".pq"]:
        return "parquet"
    if suffixes[-1:] == [".csv"] or suffixes[-2:] == [".csv", ".gz"]:
        return "csv"
    raise ValueError(
        f"{path}: cannot tell the format from the suffix {''.join(path.suffixes)!r}; use .csv, "
        ".csv.gz or .parquet, or pass format='csv' / 'parquet'"
    )


def _open_text(path: Path):
    if _is_gz(path):
        return io.TextIOWrapper(gzip.open(path, "rb"), encoding="utf-8-sig", newline="")
    return open(path, encoding="utf-8-sig", newline="")


def _csv_header(path: Path) -> list[str]:
    with _open_text(path) as fh:
        line = fh.readline()
    if not line.strip():
        raise TrialFormatError(f"{path}: empty file or empty header line (line 1)")
    return next(csv.reader([line]))


def _locate_nonnumeric(values: list[Any], file: str, column: str, line_offset: int | None):
    bad = []
    for r, v in enumerate(values):
        if v is None:
            continue
        try:
            float(v)
        except (TypeError, ValueError):
            bad.append((r, v))
            if len(bad) > 5:
                break
    if not bad:
        return None
    r, v = bad[0]
    line = f" (line {r + line_offset})" if line_offset is not None else ""
    more = (
        f"; also rows {[b[0] for b in bad[1:]]}{'...' if len(bad) > 5 else ''}" if bad[1:] else ""
    )
    return TrialFormatError(
        f"{file}: column {column!r}, row {r}{line}: non-numeric cell {v!r}{more}"
    )


def _locate_csv_parse_error(path: Path, n_fields: int, err: Exception) -> TrialFormatError:
    with _open_text(path) as fh:
        for lineno, row in enumerate(csv.reader(fh), start=1):
            if row and len(row) != n_fields:
                return TrialFormatError(
                    f"{path}: row {lineno - 2} (line {lineno}) has {len(row)} fields, the header "
                    f"has {n_fields}"
                )
    return TrialFormatError(f"{path}: CSV parse error: {err}")


def _read_csv(path: Path) -> tuple[list[str], _Columns]:
    import pyarrow as pa
    import pyarrow.csv as pacsv

    names = _csv_header(path)
    if len(names) == 1:
        for sep, label in ((";", "semicolon"), ("\t", "tab")):
            if sep in names[0]:
                raise TrialFormatError(
                    f"{path}: the header (line 1) is {label}-separated; jaxmocap-trial/1 CSV "
                    "files are comma-separated with '.' decimals"
                )
    convert = pacsv.ConvertOptions(
        column_types={n: pa.float64() for n in names},
        null_values=["", "nan", "NaN", "NAN", "NA", "N/A", "null", "NULL", "None"],
        strings_can_be_null=True,
    )
    read = pacsv.ReadOptions(use_threads=True)
    try:
        table = pacsv.read_csv(path, read_options=read, convert_options=convert)
    except pa.ArrowInvalid as err:
        msg = str(err)
        if "conversion error" in msg:
            table = pacsv.read_csv(
                path,
                read_options=read,
                convert_options=pacsv.ConvertOptions(
                    column_types={n: pa.string() for n in names}, strings_can_be_null=True
                ),
            )
            m = re.search(r"column #(\d+)", msg)
            order = [int(m[1])] if m else []
            order += [i for i in range(len(names)) if i not in order]
            for i in order:
                e = _locate_nonnumeric(table.column(i).to_pylist(), str(path), names[i], 2)
                if e is not None:
                    raise e from None
            raise TrialFormatError(f"{path}: {msg}") from None
        raise _locate_csv_parse_error(path, len(names), err) from None
    return names, _table_to_columns(table, str(path), names)


class _Columns:
    """The table as float64 NumPy columns, indexed like a 2-D block: ``cols[:, i]`` is a
    ``(T,)`` array, ``cols[:, [i, j, k]]`` a fresh ``(T, 3)``. Each column is kept as Arrow's
    chunks viewed zero-copy, so that stacking channels copies every value exactly once."""

    def __init__(self, chunks: list[list[np.ndarray]], n: int):
        self.chunks = chunks
        self.shape = (n, len(chunks))

    def __getitem__(self, key):
        _, c = key
        if isinstance(c, list):
            out = np.empty((self.shape[0], len(c)), dtype=np.float64)
            for j, i in enumerate(c):
                r = 0
                for ch in self.chunks[i]:
                    out[r : r + ch.size, j] = ch
                    r += ch.size
            return out
        parts = self.chunks[c]
        return parts[0] if len(parts) == 1 else np.concatenate(parts)


def _table_to_columns(table, file: str, names: list[str]) -> _Columns:
    import pyarrow as pa
    import pyarrow.compute as pc

    n = table.num_rows
    columns: list[list[np.ndarray]] = []
    for i, name in enumerate(names):
        col = table.column(i)
        t = col.type
        if pa.types.is_floating(t) or pa.types.is_integer(t) or pa.types.is_boolean(t):
            if not pa.types.is_float64(t):
                col = pc.cast(col, pa.float64())
            # Chunks with nulls come back as float arrays with NaN there (a copy); the others
            # are zero-copy views.
            parts = [ch.to_numpy(zero_copy_only=False) for ch in col.chunks if len(ch)]
            columns.append(parts or [np.zeros(0)])
        elif pa.types.is_null(t):
            columns.append([np.full(n, np.nan)])
        elif pa.types.is_string(t) or pa.types.is_large_string(t):
            values = col.to_pylist()
            e = _locate_nonnumeric(values, file, name, None)
            if e is not None:
                raise e
            columns.append([np.array([np.nan if v is None else float(v) for v in values])])
        else:
            raise TrialFormatError(
                f"{file}: column {name!r} has type {t}; trial columns are numbers "
                "(time_s in seconds as a float)"
            )
    return _Columns(columns, n)


def _read_parquet(path: Path) -> tuple[list[str], _Columns, dict | None]:
    import pyarrow.parquet as pq

    try:
        table = pq.read_table(path)
    except Exception as err:  # pyarrow raises several types for a damaged file
        raise TrialFormatError(f"{path}: not a readable Parquet file: {err}") from None
    keep = [i for i, n in enumerate(table.column_names) if not n.startswith("__index_level_")]
    table = table.select(keep)
    names = list(table.column_names)
    embedded = None
    md = table.schema.metadata or {}
    if TRIAL_FORMAT.encode() in md:
        try:
            embedded = json.loads(md[TRIAL_FORMAT.encode()])
        except json.JSONDecodeError:
            embedded = None
    return names, _table_to_columns(table, str(path), names), embedded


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


# --------------------------------------------------------------------------------------------
# Vectorised helpers
# --------------------------------------------------------------------------------------------


def _runs(flags: np.ndarray) -> np.ndarray:
    """``(n, 2)`` inclusive ``[first, last]`` indices of the runs of ``True`` in ``flags``."""
    f = np.concatenate([[False], np.asarray(flags, bool), [False]])
    d = np.diff(f.astype(np.int8))
    return np.stack([np.flatnonzero(d == 1), np.flatnonzero(d == -1) - 1], axis=1)


def _fill_nonfinite(t: np.ndarray, x: np.ndarray) -> np.ndarray:
    """Linear interpolation in time over the non-finite samples of 1-D ``x``; held at the ends;
    zeros when nothing is finite."""
    ok = np.isfinite(x)
    if ok.all():
        return x
    if not ok.any():
        return np.zeros_like(x)
    y = x.copy()
    y[~ok] = np.interp(t[~ok], t[ok], x[ok])
    return y


def _bracket(t: np.ndarray, t_new: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Left bracket index and fraction of ``t_new`` inside ``t`` (both ``(N,)``)."""
    n = t.shape[0]
    if n == 1:
        return np.zeros(t_new.shape, np.int64), np.zeros(t_new.shape)
    i = np.clip(np.searchsorted(t, t_new, side="right") - 1, 0, n - 2)
    frac = np.clip((t_new - t[i]) / (t[i + 1] - t[i]), 0.0, 1.0)
    return i, frac


def _lerp(x: np.ndarray, i: np.ndarray, frac: np.ndarray) -> np.ndarray:
    """Linear interpolation of ``x`` ``(T, ...)`` at brackets; exact at ``frac`` 0 and 1 and
    without NaN leaking from the unused neighbour."""
    j = np.minimum(i + 1, x.shape[0] - 1)
    f = frac.reshape(frac.shape + (1,) * (x.ndim - 1))
    a, b = x[i], x[j]
    with np.errstate(invalid="ignore"):
        out = a + f * (b - a)
    out = np.where(f <= 0.0, a, out)
    return np.where(f >= 1.0, b, out)


def _nearest(x: np.ndarray, i: np.ndarray, frac: np.ndarray) -> np.ndarray:
    j = np.minimum(i + 1, x.shape[0] - 1)
    return np.where(frac > 0.5, x[j], x[i])


def _slerp(q: np.ndarray, i: np.ndarray, frac: np.ndarray) -> np.ndarray:
    """Spherical linear interpolation of ``(T, 4)`` unit quaternions ``(w, x, y, z)`` at brackets
    (shortest arc; Shoemake 1985, doi:10.1145/325165.325242)."""
    j = np.minimum(i + 1, q.shape[0] - 1)
    with np.errstate(invalid="ignore", divide="ignore"):
        q0 = q[i] / np.linalg.norm(q[i], axis=1, keepdims=True)
        q1 = q[j] / np.linalg.norm(q[j], axis=1, keepdims=True)
        dot = np.sum(q0 * q1, axis=1)
        q1 = np.where((dot < 0.0)[:, None], -q1, q1)
        dot = np.abs(dot)
        theta = np.arccos(np.clip(dot, -1.0, 1.0))
        s = np.sin(theta)
        small = s < 1e-9  # nearly equal: linear interpolation is exact to rounding there
        s_safe = np.where(small, 1.0, s)
        w0 = np.where(small, 1.0 - frac, np.sin((1.0 - frac) * theta) / s_safe)
        w1 = np.where(small, frac, np.sin(frac * theta) / s_safe)
        out = w0[:, None] * q0 + w1[:, None] * q1
        out = out / np.linalg.norm(out, axis=1, keepdims=True)
    out = np.where((frac <= 0.0)[:, None], q[i], out)
    return np.where((frac >= 1.0)[:, None], q[j], out)


def _is_integer_like(x: np.ndarray) -> bool:
    f = x[np.isfinite(x)]
    return bool(f.size) and bool(np.all(f == np.round(f)))


# --------------------------------------------------------------------------------------------
# Reading
# --------------------------------------------------------------------------------------------


def _unit_factor(units: Mapping[str, str] | None, placement: str, kind: str) -> float:
    if not units:
        return 1.0
    name = units.get(f"{placement}_{kind}", units.get(kind))
    if name is None:
        return 1.0
    table = _UNITS[kind]
    key = str(name).strip().lower().replace("μ", "µ")
    if key not in table:
        raise ValueError(
            f"units[{kind!r}] = {name!r} is not known; choose one of {sorted(set(table))}"
        )
    return table[key]


def _check_units_arg(units: Mapping[str, str] | None, placements: list[str]) -> None:
    for key in units or {}:
        kind = key.rsplit("_", 1)[-1]
        if key in _UNITS:
            continue
        if kind in ("acc", "gyr", "mag") and key[: -len(kind) - 1] in placements:
            continue
        raise ValueError(
            f"units: unknown key {key!r}; use 'acc', 'gyr', 'mag', 'time' or '<placement>_<kind>'"
            f" for a placement in the file ({', '.join(placements)})"
        )


def _detect_units(
    file: str, p: str, kind: str, x: np.ndarray, ok: np.ndarray, rate_hz: float, given: bool
) -> list[TrialIssue]:
    all_ok = bool(ok.all())
    if not all_ok and ok.sum() < 10 or ok.size < 10:
        return []
    col = f"{p}_{kind}_*"
    whole = (0, ok.size - 1)  # a median over the whole recording
    hint = " (after the units you passed)" if given else ""
    if kind == "gyr":
        # A sample over the threshold has a component over threshold/sqrt(3): two cheap
        # reductions rule out the usual case before any norm is computed.
        if max(x.max(), -x.min()) <= GYR_DEG_S_THRESHOLD_RAD_S / math.sqrt(3.0):
            return []
        with np.errstate(over="ignore"):  # absurd values give inf, which is flagged
            sq = x[:, 0] ** 2 + x[:, 1] ** 2 + x[:, 2] ** 2
        hot = sq > GYR_DEG_S_THRESHOLD_RAD_S**2
        if not hot.any():
            return []
        if not all_ok:
            hot &= ok
        runs = _runs(hot)
        if not len(runs):
            return []
        length = runs[:, 1] - runs[:, 0] + 1
        need = max(3, int(round(0.05 * rate_hz))) if np.isfinite(rate_hz) else 3
        k = int(np.argmax(length))
        if length[k] < need:
            return []
        a, b = int(runs[k, 0]), int(runs[k, 1])
        return [
            TrialIssue(
                "units",
                file,
                col,
                (a, b),
                f"|angular rate| stays above {GYR_DEG_S_THRESHOLD_RAD_S:g} rad/s for "
                f"{length[k]} samples (max {np.sqrt(sq[a : b + 1].max()):.4g}){hint}; no human "
                "segment turns that fast, the gyroscope is probably in deg/s; values kept as "
                "read (not converted)",
                None if given else "units={'gyr': 'deg/s'}",
            )
        ]
    # A strided subsample is plenty for a median that only has to tell g from m/s² etc.
    step = max(1, ok.size // 20000)
    sub = x[::step] if all_ok else x[np.flatnonzero(ok)[::step]]
    with np.errstate(over="ignore"):
        med = float(np.median(np.sqrt(np.einsum("ij,ij->i", sub, sub))))
    if kind == "acc":
        if 0.5 < med < 2.0:
            msg, fix = "probably in g", "units={'acc': 'g'}"
        elif 500.0 < med < 20000.0:
            msg, fix = "probably in milli-g", "units={'acc': 'mg'}"
        elif not 5.0 < med < 20.0:
            msg, fix = "not near 9.81 m/s²: unknown unit or a broken sensor", None
        else:
            return []
        return [
            TrialIssue(
                "units",
                file,
                col,
                whole,
                f"median |specific force| is {med:.4g}{hint}, expected about 9.81 m/s²: {msg}; "
                "values kept as read (not converted)",
                None if given else fix,
            )
        ]
    if 0.2 < med < 0.8:
        msg, fix = "probably in gauss", "units={'mag': 'gauss'}"
    elif 200.0 < med < 800.0:
        msg, fix = "probably in milligauss", "units={'mag': 'mgauss'}"
    elif 20000.0 < med < 80000.0:
        msg, fix = "probably in nT", "units={'mag': 'nT'}"
    else:
        return []
    return [
        TrialIssue(
            "units",
            file,
            col,
            whole,
            f"median |magnetic field| is {med:.4g}{hint}, Earth's field is 25-65 µT: {msg}; "
            "values kept as read (not converted)",
            None if given else fix,
        )
    ]


def _precision_issue(file: str, t: np.ndarray, med: float, x64: bool) -> TrialIssue | None:
    """With ``jax_enable_x64`` off the trial's arrays become float32: say so when the time
    base then loses more than 0.1 % of a sample period."""
    if x64 or not np.isfinite(med):
        return None
    res = float(np.spacing(np.float32(np.abs(t).max())))
    if res <= 1e-3 * med:
        return None
    return TrialIssue(
        "precision",
        file,
        "time_s",
        (0, t.size - 1),
        f"jax_enable_x64 is off, so time_s is held as float32: its resolution at "
        f"t={np.abs(t).max():.6g} s is {res:.3g} s, {res / med:.2%} of the sample period",
        "jax.config.update('jax_enable_x64', True) before reading",
    )


def _run_issues(file: str, column: str, runs: np.ndarray, kind: str, what: str) -> list[TrialIssue]:
    out = [
        TrialIssue(kind, file, column, (int(a), int(b)), what) for a, b in runs[:MAX_RUNS_LISTED]
    ]
    if len(runs) > MAX_RUNS_LISTED:
        rest = runs[MAX_RUNS_LISTED:]
        out.append(
            TrialIssue(
                kind,
                file,
                column,
                (int(rest[0, 0]), int(rest[-1, 1])),
                f"and {len(rest)} more such runs ({int((rest[:, 1] - rest[:, 0] + 1).sum())} rows)",
            )
        )
    return out


def read_trial_with_report(
    path: str | Path,
    *,
    resample_hz: float | None = None,
    units: Mapping[str, str] | None = None,
    on_gap: Literal["report", "raise", "fill"] = "report",
    strict: bool = True,
    format: str | None = None,
) -> tuple[Trial, TrialReport]:
    """Read a ``jaxmocap-trial/1`` file into a :class:`~jaxmocap.Trial`, with a report.

    Args:
        path: ``.csv``, ``.csv.gz`` or ``.parquet`` file; its sidecar ``<stem>.json`` is read
            when present (for Parquet, the copy embedded in the file is the fallback).
        resample_hz: if given, resample everything onto the uniform grid
            ``t0 + k / resample_hz`` spanning the recording: linear interpolation for acc, gyr,
            mag and reference positions/angles; slerp for reference quaternions; nearest sample
            for contacts and other integer-valued reference columns. Grid samples that fall
            inside a gap, or next to an invalid sample, are masked invalid. The sidecar's
            ``sampling_rate_hz`` becomes ``resample_hz``.
        units: units of the file's columns when they are not m/s², rad/s, µT and s, e.g.
            ``{"gyr": "deg/s", "acc": "g", "mag": "gauss", "time": "ms"}``; a key
            ``"<placement>_<kind>"`` applies to one sensor only. Converted on read.
            Known: acc ``m/s^2, g, mg``; gyr ``rad/s, deg/s``; mag ``uT, gauss, mgauss, nT, T``;
            time ``s, ms, us, ns``.
        on_gap: what to do with gaps (intervals over 1.5 median periods): ``"report"`` lists
            them and keeps the time base as recorded; ``"raise"`` raises
            :class:`TrialFormatError`; ``"fill"`` inserts samples at the median period inside
            each gap, masked invalid, values interpolated (ignored with ``resample_hz``).
        strict: when ``True`` (default), placement names outside
            ``jaxmocap.conventions.PLACEMENTS``, unknown columns and files without any sensor
            are errors; when ``False`` other placements are read as sensors and unknown columns
            are reported and skipped.
        format: ``"csv"`` or ``"parquet"`` to override the suffix.

    Returns:
        ``(trial, report)``. ``trial.time_s`` is ``(T,)`` seconds; sensors are ``(T, 3)`` in
        m/s², rad/s, µT (sensor frame); masks are ``(T,)`` bool; references follow the grouping
        rule of :mod:`jaxmocap._trial`. All float64 (JAX may narrow them to float32 when x64 is
        off). Non-finite acc/gyr samples are masked invalid and interpolated in time (held at
        the ends); non-finite magnetometer samples are interpolated without touching the mask
        (magnetometers often run slower than acc/gyr); an all-non-finite magnetometer is dropped
        (``mag=None``). Reference columns keep their non-finite values (a reference is never
        invented); every such run is reported.

    Raises:
        TrialFormatError: missing, misspelt, duplicated or incomplete columns, non-numeric
            cells, non-finite, duplicated or decreasing ``time_s``, a bad sidecar, and gaps with
            ``on_gap="raise"``; the message names file, column and row.
        FileNotFoundError: no such file.
    """
    path = Path(path)
    file = str(path)
    if not path.exists():
        raise FileNotFoundError(f"no such trial file: {path}")
    if on_gap not in ("report", "raise", "fill"):
        raise ValueError(f"on_gap must be 'report', 'raise' or 'fill', got {on_gap!r}")
    if resample_hz is not None and not (np.isfinite(resample_hz) and resample_hz > 0):
        raise ValueError(f"resample_hz must be a positive number, got {resample_hz!r}")
    fmt = _detect_format(path, format)
    embedded = None
    if fmt == "csv":
        names, block = _read_csv(path)
    else:
        names, block, embedded = _read_parquet(path)
    schema = _parse_schema(names, file, strict)
    _check_units_arg(units, list(schema.sensors))
    side_notes: list[str] = []
    side = _read_sidecar(path, side_notes)
    meta = dict(side if side is not None else (embedded or {}))
    meta.setdefault("format", TRIAL_FORMAT)
    issues: list[TrialIssue] = [
        TrialIssue("ignored_column", file, names[i], None, "not a trial column; not read")
        for i in schema.ignored
    ]
    sidecar_file = str(_stem_path(path).with_suffix(".json"))
    issues += [
        TrialIssue(
            "segment_lengths",
            sidecar_file,
            "subject.segment_lengths_m",
            None,
            m.removeprefix("subject.segment_lengths_m: "),
        )
        for m in side_notes
    ]

    n_rows = block.shape[0]
    if n_rows == 0:
        raise TrialFormatError(f"{file}: no data rows")
    t = block[:, schema.time]
    if (f := _unit_factor(units, "", "time")) != 1.0:
        t = t * f
    bad_t = ~np.isfinite(t)
    if bad_t.any():
        r = np.flatnonzero(bad_t)
        raise TrialFormatError(
            f"{file}: column 'time_s', row {r[0]}: time is empty or not finite "
            f"({r.size} such rows{', e.g. ' + str(r[:5].tolist()) if r.size > 1 else ''})"
        )
    dt = np.diff(t)
    bad_dt = dt <= 0
    if bad_dt.any():
        r = np.flatnonzero(bad_dt)
        details = ", ".join(
            f"row {i}->{i + 1}: {t[i]!r} then {t[i + 1]!r}"
            f" ({'duplicated' if t[i + 1] == t[i] else 'decreasing'})"
            for i in r[:5]
        )
        raise TrialFormatError(
            f"{file}: column 'time_s' is not strictly increasing at {r.size} place(s): {details}"
            f"{' ...' if r.size > 5 else ''}"
        )

    # Sampling: period, gaps, jitter.
    med = float(np.median(dt)) if dt.size else float("nan")
    rate = 1.0 / med if dt.size else float("nan")
    if dt.size and med > 0.5 and not (units and "time" in units):
        issues.append(
            TrialIssue(
                "units",
                file,
                "time_s",
                (0, n_rows - 1),
                f"median sample period is {med:.4g} s ({rate:.4g} Hz), slow for an IMU: "
                "time_s is probably in milliseconds; read as seconds",
                "units={'time': 'ms'}",
            )
        )
    gap = dt > GAP_FACTOR * med if dt.size else np.zeros(0, bool)
    for i in np.flatnonzero(gap)[:MAX_RUNS_LISTED]:
        missing = int(np.round(dt[i] / med)) - 1
        issues.append(
            TrialIssue(
                "gap",
                file,
                "time_s",
                (int(i), int(i) + 1),
                f"gap of {dt[i]:.6g} s between t={t[i]:.6g} and t={t[i + 1]:.6g} s "
                f"(about {missing} missing samples at {rate:.6g} Hz); kept as recorded: no "
                "samples inserted, the filters step across it",
                "on_gap='fill' or resample_hz=...",
            )
        )
    if gap.sum() > MAX_RUNS_LISTED:
        rest = np.flatnonzero(gap)[MAX_RUNS_LISTED:]
        issues.append(
            TrialIssue(
                "gap",
                file,
                "time_s",
                (int(rest[0]), int(rest[-1]) + 1),
                f"and {rest.size} more gaps",
            )
        )
    if on_gap == "raise" and gap.any():
        g = [w for w in issues if w.kind == "gap"]
        raise TrialFormatError("; ".join(str(w) for w in g[:5]))
    jitter = (np.abs(dt - med) > JITTER_TOL * med) & ~gap if dt.size else gap
    if jitter.any():
        r = np.flatnonzero(jitter)
        rel = np.abs(dt[~gap] - med) / med
        issues.append(
            TrialIssue(
                "non_uniform",
                file,
                "time_s",
                (int(r[0]), int(r[-1]) + 1),
                f"{r.size} sample intervals deviate more than {JITTER_TOL:.0%} from the median "
                f"period {med:.6g} s (worst {rel.max():.1%}, between rows {r[:5].tolist()}"
                f"{'...' if r.size > 5 else ''}); time stamps used as recorded",
                "resample_hz=...",
            )
        )
    if (w := _precision_issue(file, t, med, bool(jax.config.jax_enable_x64))) is not None:
        issues.append(w)
    side_rate = meta.get("sampling_rate_hz")
    if side_rate and np.isfinite(rate) and abs(float(side_rate) - rate) > 0.01 * rate:
        issues.append(
            TrialIssue(
                "sampling_rate",
                file,
                "time_s",
                (0, n_rows - 1),
                f"sidecar says sampling_rate_hz={side_rate}, time_s gives {rate:.6g} Hz; "
                "time_s used",
            )
        )

    # Sensors: units, non-finite runs, masks.
    sensors: dict[str, dict[str, np.ndarray | None]] = {}
    masks: dict[str, np.ndarray] = {}
    for p, kinds in schema.sensors.items():
        mask = np.ones(n_rows, bool)
        arrays: dict[str, np.ndarray | None] = {}
        for k in _KINDS:
            if k not in kinds:
                arrays[k] = None
                continue
            x = block[:, kinds[k]]
            if (f := _unit_factor(units, p, k)) != 1.0:
                x *= f
            fin = np.isfinite(x)
            if fin.all():  # the common case: skip the per-axis work
                arrays[k] = x
                continue
            for a, ci in enumerate(kinds[k]):
                if not fin[:, a].all():
                    what = (
                        "empty or non-finite cells: sensor masked invalid there, values "
                        "interpolated in time"
                        if k != "mag"
                        else "empty or non-finite cells: values interpolated in time (mask "
                        "unchanged: magnetometers often run slower)"
                    )
                    issues += _run_issues(file, names[ci], _runs(~fin[:, a]), "nonfinite", what)
            if k == "mag" and not fin.any():
                arrays[k] = None
                issues.append(
                    TrialIssue(
                        "nonfinite",
                        file,
                        f"{p}_mag_*",
                        (0, n_rows - 1),
                        "magnetometer has no finite sample; read as a 6-axis sensor (mag=None)",
                    )
                )
                continue
            if k != "mag":
                mask &= fin[:, 0] & fin[:, 1] & fin[:, 2]
            arrays[k] = np.stack([_fill_nonfinite(t, x[:, a]) for a in range(3)], axis=1)
        if p in schema.valid:
            v = block[:, schema.valid[p]]
            bad = ~(np.isfinite(v) & ((v == 0) | (v == 1)))
            if bad.any():
                r = int(np.flatnonzero(bad)[0])
                raise TrialFormatError(
                    f"{file}: column '{p}_valid', row {r}: {v[r]!r} is not 0 or 1"
                )
            mask &= v == 1
        for k in _KINDS:
            if (xk := arrays[k]) is not None:
                given = bool(units) and (f"{p}_{k}" in units or k in units)
                issues += _detect_units(file, p, k, xk, mask, rate, given)
        sensors[p] = arrays
        masks[p] = mask

    # References: grouped, non-finite reported and kept.
    refs: dict[str, np.ndarray] = {}
    for key, cols in schema.triples.items():
        refs[key] = block[:, cols]
    for key, cols in schema.quats.items():
        refs[key] = block[:, cols]
    for key, ci in schema.scalars.items():
        refs[key] = block[:, ci]
    ref_cols = {
        **{k: [names[c] for c in v] for k, v in schema.triples.items()},
        **{k: [names[c] for c in v] for k, v in schema.quats.items()},
        **{k: [names[c]] for k, c in schema.scalars.items()},
    }
    for key, arr in refs.items():
        a2 = arr.reshape(n_rows, -1)
        fin = np.isfinite(a2)
        for j, cname in enumerate(ref_cols[key]):
            if not fin[:, j].all():
                issues += _run_issues(
                    file,
                    cname,
                    _runs(~fin[:, j]),
                    "nonfinite",
                    "empty or non-finite reference cells, kept as NaN (a reference is never "
                    "invented)",
                )

    # Resampling / gap filling.
    t_out = t
    if resample_hz is not None or (on_gap == "fill" and gap.any()):
        if resample_hz is not None:
            n_new = int(np.floor((t[-1] - t[0]) * resample_hz + 1e-9)) + 1
            t_out = t[0] + np.arange(n_new) / resample_hz
        else:
            inserts = []
            for i in np.flatnonzero(gap):
                m = int(np.round(dt[i] / med)) - 1
                if m > 0:
                    inserts.append(t[i] + (t[i + 1] - t[i]) * np.arange(1, m + 1) / (m + 1))
            t_out = np.sort(np.concatenate([t, *inserts]))
        idx, frac = _bracket(t, t_out)
        j = np.minimum(idx + 1, n_rows - 1)
        inside = (frac > 0.0) & (frac < 1.0)
        in_gap = inside & (gap[np.minimum(idx, max(gap.size - 1, 0))] if gap.size else False)
        for p in sensors:
            m = masks[p]
            m_new = np.where(frac <= 0.0, m[idx], np.where(frac >= 1.0, m[j], m[idx] & m[j]))
            masks[p] = m_new & ~in_gap
            for k, x in sensors[p].items():
                if x is not None:
                    sensors[p][k] = _lerp(x, idx, frac)
        for key, arr in refs.items():
            if key in schema.quats:
                refs[key] = _slerp(arr, idx, frac)
            elif arr.ndim == 1 and _is_integer_like(arr):
                refs[key] = _nearest(arr, idx, frac)
            else:
                refs[key] = _lerp(arr, idx, frac)
        if resample_hz is not None:
            meta["sampling_rate_hz"] = float(resample_hz)
            issues.append(
                TrialIssue(
                    "resampled",
                    file,
                    "time_s",
                    (0, n_rows - 1),
                    f"resampled from {rate:.6g} Hz ({n_rows} rows) to {resample_hz:g} Hz "
                    f"({t_out.size} samples); {int(in_gap.sum())} samples inside gaps masked",
                )
            )
        else:
            issues.append(
                TrialIssue(
                    "filled",
                    file,
                    "time_s",
                    (0, n_rows - 1),
                    f"{t_out.size - n_rows} samples inserted in {int(gap.sum())} gap(s), masked "
                    "invalid",
                )
            )

    # One batched device_put of the whole tree: ~3x faster than jnp.asarray per array for
    # large arrays, and one call instead of ~30 for small trials (same dtype rules).
    # Pytree flattening sorts dict keys: restore the file's order afterwards.
    t_dev, sens_dev, mask_dev, ref_dev = jax.device_put((t_out, sensors, masks, refs))
    trial = Trial.from_arrays(
        t_dev,
        {p: sens_dev[p] for p in sensors},
        mask={p: mask_dev[p] for p in masks},
        reference={k: ref_dev[k] for k in refs},
        meta=meta,
    )
    report = TrialReport(
        file=file, n_rows=n_rows, n_samples=int(t_out.size), warnings=tuple(issues)
    )
    return trial, report


def read_trial(
    path: str | Path,
    *,
    resample_hz: float | None = None,
    units: Mapping[str, str] | None = None,
    on_gap: Literal["report", "raise", "fill"] = "report",
    strict: bool = True,
    format: str | None = None,
) -> Trial:
    """Read a ``jaxmocap-trial/1`` file; problems in the data are emitted as one
    :class:`TrialWarning` (use :func:`read_trial_with_report` to get them as data).

    Arguments, returns and errors as :func:`read_trial_with_report`.
    """
    trial, report = read_trial_with_report(
        path, resample_hz=resample_hz, units=units, on_gap=on_gap, strict=strict, format=format
    )
    if not report.ok:
        warnings.warn(str(report), TrialWarning, stacklevel=2)
    return trial


# --------------------------------------------------------------------------------------------
# Writing
# --------------------------------------------------------------------------------------------


def _plan_columns(trial: Trial) -> tuple[list[str], list[np.ndarray]]:
    names: list[str] = ["time_s"]
    cols: list[np.ndarray] = [np.asarray(trial.time_s, dtype=np.float64)]
    n = cols[0].shape[0]
    for p, s in trial.sensors.items():
        if not re.fullmatch(r"[A-Za-z0-9_]+", p) or p.startswith("ref_") or p == "time_s":
            raise ValueError(f"placement name {p!r} cannot be a column prefix")
        for k in _KINDS:
            v = getattr(s, k)
            if v is None:
                continue
            # Channel-major copy: each column contiguous, so Arrow takes it without a copy.
            v = np.ascontiguousarray(np.asarray(v, dtype=np.float64).T).T
            for a, ax in enumerate(_AXES):
                names.append(f"{p}_{k}_{ax}")
                cols.append(v[:, a])
        m = np.asarray(trial.mask[p], dtype=bool)
        if not m.all():
            names.append(f"{p}_valid")
            cols.append(m.astype(np.float64))
    for key, v in trial.reference.items():
        v = np.asarray(v)
        if v.dtype == bool:
            v = v.astype(np.float64)
        v = v.astype(np.float64)
        if v.ndim == 2 and v.shape[1] == 3 and key.endswith("_m"):
            for a, ax in enumerate(_AXES):
                names.append(f"ref_{key[:-2]}_{ax}_m")
                cols.append(v[:, a])
        elif v.ndim == 2 and v.shape[1] == 4 and key.endswith("_q"):
            for a, c in enumerate(_QUAT):
                names.append(f"ref_{key[:-2]}_{c}")
                cols.append(v[:, a])
        elif v.ndim == 1:
            if _TRIPLE_RE.match(f"ref_{key}") or _QUAT_RE.match(f"ref_{key}"):
                raise ValueError(
                    f"reference {key!r}: a (T,) array with this name would be read back as "
                    "part of a grouped reference; store positions as reference['<name>_m'] "
                    "(T, 3) and quaternions as reference['<name>_q'] (T, 4)"
                )
            names.append(f"ref_{key}")
            cols.append(v)
        else:
            raise ValueError(
                f"reference {key!r} has shape {v.shape}: the trial format stores (T,) arrays, "
                "(T, 3) arrays named '<name>_m' and (T, 4) quaternions named '<name>_q'"
            )
        if cols[-1].shape[0] != n:
            raise ValueError(f"reference {key!r}: {cols[-1].shape[0]} samples, time_s has {n}")
    return names, cols


def write_trial(trial: Trial, path: str | Path, *, format: str | None = None) -> Path:
    """Write ``trial`` as a ``jaxmocap-trial/1`` table plus its sidecar ``<stem>.json``.

    Float64 values round-trip exactly (CSV uses the shortest representation that reads back
    to the same double). Masks are written as ``<P>_valid`` columns only where some sample is
    invalid. References are written by the grouping rule of :mod:`jaxmocap._trial`.

    Args:
        trial: the trial; ``time_s`` must be finite and strictly increasing.
        path: ``.csv``, ``.csv.gz`` or ``.parquet`` (or any name with ``format``).
        format: ``"csv"`` or ``"parquet"`` to override the suffix.

    Returns:
        The path written.

    Raises:
        ValueError: non-increasing or non-finite time, or a reference that the format cannot
            hold (names and shapes are in the message).
    """
    import pyarrow as pa

    path = Path(path)
    fmt = _detect_format(path, format)
    names, cols = _plan_columns(trial)
    t = cols[0]
    if not np.isfinite(t).all():
        raise ValueError(f"time_s row {int(np.flatnonzero(~np.isfinite(t))[0])} is not finite")
    if t.size > 1 and not (np.diff(t) > 0).all():
        r = int(np.flatnonzero(np.diff(t) <= 0)[0])
        raise ValueError(f"time_s is not strictly increasing at rows {r}->{r + 1}")
    meta = trial.meta
    meta.setdefault("format", TRIAL_FORMAT)
    side = _stem_path(path).with_suffix(".json")
    _validate_sidecar(meta, f"{side} (from trial.meta)")
    side_text = json.dumps(meta, indent=2, sort_keys=True)
    table = pa.table(dict(zip(names, cols)))
    path.parent.mkdir(parents=True, exist_ok=True)
    # Write next to the target and rename: a crash (or a recorder killed mid-write) never
    # leaves a truncated trial under the real name.
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        if fmt == "parquet":
            import pyarrow.parquet as pq

            table = table.replace_schema_metadata({TRIAL_FORMAT: json.dumps(meta, sort_keys=True)})
            pq.write_table(table, tmp, compression="zstd")
        else:
            import pyarrow.csv as pacsv

            # The header is written by hand: pyarrow quotes header names whatever the options.
            opts = pacsv.WriteOptions(include_header=False, quoting_style="none")
            header = (",".join(names) + "\n").encode()
            if _is_gz(path):
                out = pa.CompressedOutputStream(str(tmp), "gzip")
            else:
                out = pa.OSFile(str(tmp), "wb")
            with out:
                out.write(header)
                pacsv.write_csv(table, out, write_options=opts)
        side_tmp = side.with_name(f".{side.name}.{os.getpid()}.tmp")
        side_tmp.write_text(side_text + "\n", encoding="utf-8")
        os.replace(tmp, path)
        os.replace(side_tmp, side)
    finally:
        for leftover in (tmp, side.with_name(f".{side.name}.{os.getpid()}.tmp")):
            leftover.unlink(missing_ok=True)
    return path
