"""Writing a :class:`~jaxmocap.Trial` as a ``jaxmocap-trial/1`` table (CSV or Parquet)
plus its sidecar, atomically (temporary file, then rename)."""

from __future__ import annotations

import json
import os
import re
from pathlib import Path

import numpy as np

from .._trial import TRIAL_FORMAT, Trial
from ._trial_schema import _AXES, _KINDS, _QUAT, _QUAT_RE, _TRIPLE_RE
from ._trial_sidecar import _validate_sidecar
from ._trial_tables import _detect_format, _is_gz, _stem_path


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


def trial_columns(trial: Trial) -> list[str]:
    """The column names :func:`write_trial` writes for ``trial``, in order."""
    return _plan_columns(trial)[0]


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
