"""Reading a trial table into float64 columns: format detection, CSV (plain or gzip) and
Parquet through pyarrow, and error messages that locate a bad cell by column and row."""

from __future__ import annotations

import csv
import gzip
import io
import json
import re
from pathlib import Path
from typing import Any

import numpy as np

from .._trial import TRIAL_FORMAT
from ._trial_issues import TrialFormatError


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
