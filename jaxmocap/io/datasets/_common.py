"""Helpers shared by the dataset readers: loud file errors, small text parsers, gap filling.

Everything here runs on the host with NumPy (readers are I/O, not numeric core); the arrays end
up in a :class:`jaxmocap.Trial` built by :meth:`jaxmocap.Trial.from_arrays`.
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from ..._conventions import GRAVITY_M_S2

__all__ = [
    "DatasetFileNotFoundError",
    "DEG_TO_RAD",
    "G_TO_M_S2",
    "as_file",
    "as_dir",
    "check_finite",
    "fill_gaps_by_counter",
    "fill_gaps_by_time",
    "make_trial",
    "read_delimited",
]

DEG_TO_RAD = math.pi / 180.0
"""deg/s → rad/s."""

G_TO_M_S2 = GRAVITY_M_S2
"""Accelerometer unit ``g`` → m/s² (standard gravity, 9.80665 m/s², the datasheet meaning of g)."""

GAUSS_TO_UT = 100.0
"""Magnetometer unit gauss → µT (1 G = 100 µT)."""


class DatasetFileNotFoundError(FileNotFoundError, ValueError):
    """A dataset file or folder that a reader needs is missing.

    It is both a :class:`FileNotFoundError` (what it is) and a :class:`ValueError` (the project's
    rule for bad input), so either ``except`` clause catches it.
    """


def as_file(path: str | os.PathLike, what: str) -> Path:
    """``path`` as a :class:`Path` to an existing regular file, else a loud error naming it."""
    p = Path(path)
    if not p.exists():
        raise DatasetFileNotFoundError(f"{what}: file not found: {p}")
    if not p.is_file():
        raise ValueError(f"{what}: expected a file, got a folder: {p}")
    return p


def as_dir(path: str | os.PathLike, what: str) -> Path:
    """``path`` as a :class:`Path` to an existing folder, else a loud error naming it."""
    p = Path(path)
    if not p.exists():
        raise DatasetFileNotFoundError(f"{what}: folder not found: {p}")
    if not p.is_dir():
        raise ValueError(f"{what}: expected a folder, got a file: {p}")
    return p


def read_delimited(
    path: Path,
    *,
    what: str,
    header_line: int,
    delimiter: str | None,
    expect_columns: Sequence[str] | None = None,
    min_rows: int = 1,
) -> tuple[list[str], np.ndarray]:
    """Read a numeric table whose column names are on line ``header_line`` (0-based).

    Lines before the header are returned nowhere (callers parse them themselves); every line after
    it must hold exactly one number per column. ``delimiter=None`` splits on any whitespace (tabs
    and stray spaces of vendor exports); empty trailing fields (a trailing tab) are ignored.

    Returns:
        ``(names, values)``: the stripped column names and a ``(rows, columns)`` float64 array.

    Raises:
        ValueError: naming the file, the line number (1-based) and what was expected, when a
            column is missing, a row is short or long (a truncated file), a field is not a
            number, or there are fewer than ``min_rows`` rows.
    """
    with open(path, encoding="utf-8-sig", errors="replace") as fh:
        lines = fh.read().splitlines()
    if len(lines) <= header_line:
        raise ValueError(
            f"{what}: {path}: expected a header on line {header_line + 1}, "
            f"the file has {len(lines)} lines"
        )

    def split(line: str) -> list[str]:
        parts = line.split(delimiter) if delimiter is not None else line.split()
        parts = [s.strip() for s in parts]
        while parts and parts[-1] == "":
            parts.pop()
        return parts

    names = split(lines[header_line])
    if expect_columns is not None:
        missing = [c for c in expect_columns if c not in names]
        if missing:
            raise ValueError(
                f"{what}: {path}: missing column(s) {missing} on line {header_line + 1}; "
                f"found {names} (is this a file of another dataset?)"
            )
    body = lines[header_line + 1 :]
    try:
        # Fast path (NumPy's C parser); any irregularity falls through to the line-by-line
        # parse below, which finds and names the offending line.
        fast = np.loadtxt(body, delimiter=delimiter, comments=None, ndmin=2, dtype=np.float64)
    except ValueError:
        fast = None
    if fast is not None and fast.shape[1] == len(names) and fast.shape[0] >= min_rows:
        return names, fast
    rows: list[list[float]] = []
    for i, line in enumerate(body, start=header_line + 2):
        if not line.strip():
            continue
        parts = split(line)
        if len(parts) != len(names):
            raise ValueError(
                f"{what}: {path}: line {i} has {len(parts)} fields, expected {len(names)} "
                f"({', '.join(names)}); the file may be truncated or of another format"
            )
        try:
            rows.append([float(s) for s in parts])
        except ValueError as err:
            raise ValueError(f"{what}: {path}: line {i}: not a number ({err})") from None
    if len(rows) < min_rows:
        raise ValueError(f"{what}: {path}: expected at least {min_rows} data rows, got {len(rows)}")
    return names, np.asarray(rows, dtype=np.float64).reshape(len(rows), len(names))


def check_finite(values: np.ndarray, names: Sequence[str], *, what: str, path: Path) -> None:
    """Raise ``ValueError`` naming the first non-finite sample (row) and column, if any."""
    bad = ~np.isfinite(values)
    if bad.any():
        row, col = np.argwhere(bad)[0]
        raise ValueError(
            f"{what}: {path}: non-finite value in column {names[col]!r} at data row {row} "
            f"({int(bad.sum())} non-finite values in all)"
        )


def fill_gaps_by_counter(
    counter: np.ndarray, values: np.ndarray, start: int, stop: int, *, what: str = "data"
) -> tuple[np.ndarray, np.ndarray, dict]:
    """Place samples on the integer packet-counter grid ``start .. stop - 1``.

    A counter that is missing (a dropped packet, or before the first / after the last recorded
    sample) gets the nearest earlier recorded value (the first recorded value before it) and
    mask ``False``; a repeated counter keeps its first sample (the repeats are counted).

    Args:
        counter: ``(N,)`` integer-valued, non-decreasing packet counters.
        values: ``(N, C)`` samples.
        start, stop: the grid ``[start, stop)``.

    Returns:
        ``(grid_values (stop - start, C), mask (stop - start,), report)`` with ``report`` =
        ``{"dropped": n_missing_inside, "padded_start": n, "padded_end": n, "repeated": n}``.
    """
    c = np.asarray(counter, dtype=np.int64)
    if c.size == 0:
        raise ValueError(f"{what}: no samples")
    back = np.flatnonzero(np.diff(c) < 0)
    if back.size:
        row = int(back[0]) + 1
        raise ValueError(f"{what}: packet counter goes backwards at data row {row}")
    if c[0] < start or c[-1] >= stop:
        raise ValueError(f"{what}: counters {c[0]}..{c[-1]} outside the grid [{start}, {stop})")
    keep = np.ones(c.shape, dtype=bool)
    keep[1:] = np.diff(c) != 0
    repeated = int((~keep).sum())
    c, v = c[keep], values[keep]
    n = stop - start
    idx = c - start
    mask = np.zeros((n,), dtype=bool)
    mask[idx] = True
    # Index of the last recorded sample at or before each grid point (the first one before it).
    pos = np.maximum(np.searchsorted(idx, np.arange(n), side="right") - 1, 0)
    out = v[pos]
    report = {
        "dropped": int(n - mask.sum() - idx[0] - (n - 1 - idx[-1])),
        "padded_start": int(idx[0]),
        "padded_end": int(n - 1 - idx[-1]),
        "repeated": repeated,
    }
    return out, mask, report


def fill_gaps_by_time(
    time_s: np.ndarray, values: np.ndarray, dt_s: float, *, factor: float = 1.5, what: str = "data"
) -> tuple[np.ndarray, np.ndarray, np.ndarray, dict]:
    """Fill timestamp gaps longer than ``factor * dt_s`` with held samples marked invalid.

    Exact repeats (same time and same values as the row before) are removed first; a repeated
    time with different values is an error (no order can be trusted). A gap of ``k`` nominal
    steps gets ``k - 1`` inserted samples at evenly spaced times, holding the last recorded value,
    with mask ``False``; recorded samples keep their own timestamps.

    Returns:
        ``(time_s, values, mask, report)``; ``report`` = ``{"repeated_rows": n, "gaps": n,
        "inserted": n, "longest_gap_s": s}``.
    """
    t = np.asarray(time_s, dtype=np.float64)
    d = np.diff(t)
    rep = np.zeros(t.shape, dtype=bool)
    rep[1:] = d == 0
    if rep.any():
        same = np.all(values[1:][rep[1:]] == values[:-1][rep[1:]], axis=1)
        if not same.all():
            row = int(np.flatnonzero(rep)[~same][0])
            raise ValueError(
                f"{what}: data row {row} repeats the previous timestamp with other values"
            )
    t, v = t[~rep], values[~rep]
    d = np.diff(t)
    if (d <= 0).any():
        row = int(np.flatnonzero(d <= 0)[0]) + 1
        raise ValueError(
            f"{what}: time goes backwards at data row {row} ({t[row - 1]} -> {t[row]} s)"
        )
    steps = np.rint(d / dt_s).astype(np.int64)
    gap = d > factor * dt_s
    counts = np.where(gap, np.maximum(steps, 1), 1)
    n_out = int(counts.sum()) + 1
    out_t = np.empty((n_out,), dtype=np.float64)
    out_v = np.empty((n_out, v.shape[1]), dtype=v.dtype)
    mask = np.zeros((n_out,), dtype=bool)
    starts = np.concatenate([[0], np.cumsum(counts)])
    mask[starts] = True
    out_v[:] = v[np.searchsorted(starts, np.arange(n_out), side="right") - 1]
    out_t[starts] = t
    for i in np.flatnonzero(gap):
        k = counts[i]
        out_t[starts[i] : starts[i] + k] = t[i] + d[i] * np.arange(k) / k
    report = {
        "repeated_rows": int(rep.sum()),
        "gaps": int(gap.sum()),
        "inserted": int(n_out - t.shape[0]),
        "longest_gap_s": float(d.max()) if d.size else 0.0,
    }
    return out_t, out_v, mask, report


def read_xsens_text(path: Path, *, what: str) -> tuple[list[str], np.ndarray, dict]:
    """An Xsens MT Manager text export (tab-separated, one header line of column names).

    The header is the first line that starts with ``PacketCounter`` or ``Counter``; the lines
    before it are comments (``// Sample rate: 120.0Hz``, ``Acquisition frequency: 100 Hz``, ...)
    from which the sampling rate is taken when given.

    Returns:
        ``(names, values (rows, columns), info)`` with ``info = {"sampling_rate_hz": float | None,
        "comments": [str, ...]}``.
    """
    with open(path, encoding="utf-8-sig", errors="replace") as fh:
        head = [fh.readline() for _ in range(64)]
    header_line = None
    for i, line in enumerate(head):
        first = line.strip().split("\t")[0].strip()
        if first in ("PacketCounter", "Counter"):
            header_line = i
            break
    if header_line is None:
        raise ValueError(
            f"{what}: {path}: no 'PacketCounter'/'Counter' header line in the first 64 lines; "
            "expected an Xsens MT Manager text export"
        )
    comments = [ln.strip() for ln in head[:header_line] if ln.strip()]
    rate = None
    for c in comments:
        low = c.lstrip("/ ").lower()
        if low.startswith(("sample rate:", "acquisition frequency:")):
            txt = low.split(":", 1)[1].strip().removesuffix("hz").strip()
            try:
                rate = float(txt)
            except ValueError:
                raise ValueError(
                    f"{what}: {path}: cannot read the sampling rate from {c!r}"
                ) from None
    names, values = read_delimited(path, what=what, header_line=header_line, delimiter=None)
    return names, values, {"sampling_rate_hz": rate, "comments": comments}


def xsens_columns(
    names: Sequence[str], values: np.ndarray, prefix: str, *, what: str, path: Path
) -> np.ndarray:
    """Columns ``<prefix>_X, _Y, _Z`` (Xsens naming) as an ``(N, 3)`` array; missing ones raise."""
    out = xsens_columns_optional(names, values, prefix)
    if out is None:
        keys = [f"{prefix}_{a}" for a in "XYZ"]
        raise ValueError(
            f"{what}: {path}: missing column(s) {[k for k in keys if k not in names]}; "
            f"found {list(names)}"
        )
    return out


def xsens_columns_optional(
    names: Sequence[str], values: np.ndarray, prefix: str
) -> np.ndarray | None:
    """Columns ``<prefix>_X, _Y, _Z`` as an ``(N, 3)`` array, or ``None`` where any is absent."""
    keys = [f"{prefix}_{a}" for a in "XYZ"]
    if not all(k in names for k in keys):
        return None
    return values[:, [list(names).index(k) for k in keys]]


def make_trial(time_s, sensors, *, mask=None, reference=None, meta=None):
    """:meth:`Trial.from_arrays` fed with arrays already on the device.

    Measured with jax 0.10 on CPU: ``jnp.asarray`` of a NumPy array (and ``jnp.ones``) compiles a
    small program once per new shape (30-150 ms each on 2 loaded cores), so a reader of many
    trials of different lengths spent most of its time compiling; ``jax.device_put`` only
    copies. Missing masks are made on the host for the same reason.
    """
    import jax

    from ..._trial import Trial

    n = int(np.shape(time_s)[0])
    masks = {p: np.ones((n,), dtype=bool) for p in sensors}
    masks.update({p: np.asarray(m, dtype=bool) for p, m in (mask or {}).items()})

    def put(x):
        return None if x is None else jax.device_put(np.asarray(x))

    return Trial.from_arrays(
        put(time_s),
        {p: {k: put(v) for k, v in s.items()} for p, s in sensors.items()},
        mask={p: put(m) for p, m in masks.items()},
        reference={k: put(v) for k, v in (reference or {}).items()},
        meta=meta,
    )
