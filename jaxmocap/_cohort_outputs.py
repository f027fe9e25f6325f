"""Cohort outputs: where each trial's results go (atomically, never over an input), one
cohort-table row per trial, and the resume fingerprint.

Every output path is checked against the resolved paths of all inputs (trial tables,
sidecars, manifests, subject records); files are written to a temporary name in the same
folder and moved into place. A row holds :data:`COHORT_COLUMNS`. ``done.json`` keeps, per
finished trial, the SHA-256 of its inputs and :func:`config_fingerprint` of its
configuration. The driver is :func:`jaxmocap.process_cohort` (``_cohort.py``).
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import math
import os
import tempfile
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ._atomic import atomic_write_bytes as _atomic_write_bytes
from ._cohort_inputs import TRIAL_SUFFIXES, TrialSpec

__all__ = [
    "COHORT_COLUMNS",
    "DONE_FILE",
    "OutputClashError",
    "cohort_row",
    "config_fingerprint",
    "failed_row",
    "load_done",
    "planned_outputs",
    "refuse_clash",
    "sha256_of",
    "single_output_path",
    "write_results_safe",
    "write_table",
]

DONE_FILE = "done.json"

COHORT_COLUMNS: tuple[str, ...] = (
    "trial",
    "subject",
    "status",
    "reason",
    "path",
    "n_samples",
    "bucket_samples",
    "duration_s",
    "distance_m",
    "strides",
    "cadence_steps_min",
    "stride_length_mean_m",
    "stride_length_cv",
    "stance_fraction",
    "double_support_fraction",
    "gait_speed_m_s",
    "stride_time_s",
    "step_time_s",
    "step_length_m",
    "step_width_m",
    "stance_pct_l",
    "stance_pct_r",
    "swing_pct_l",
    "swing_pct_r",
    "double_support_pct",
    "si_step_time_pct",
    "si_step_length_pct",
    "si_stance_time_pct",
    "si_swing_time_pct",
    "hip_flexion_range_l_deg",
    "hip_flexion_range_r_deg",
    "knee_flexion_range_l_deg",
    "knee_flexion_range_r_deg",
    "ankle_flexion_range_l_deg",
    "ankle_flexion_range_r_deg",
    "n_warnings",
    "results",
)
"""Columns of the cohort table, in order (units in the names; ranges are max − min, degrees;
``stride_length_cv`` is std/mean of both feet's stride lengths; ``results`` the per-trial table
relative to the output folder). The gait-lab outcomes come from the summary's ``gait`` block
(:func:`jaxmocap.gait.gait_outcomes`, definitions there): ``gait_speed_m_s`` is the summary's
walked-distance speed where the pelvis is tracked, else the mean stride velocity of the feet;
``stride_time_s``, ``step_time_s``, ``step_length_m`` average the per-side means of the known
sides; ``si_*_pct`` are symmetry indices 100|L-R|/(0.5(L+R)); empty (null) where unknown."""


class OutputClashError(ValueError):
    """An output path would replace an input file."""


# --------------------------------------------------------------------------------------------
# safe, atomic writing
# --------------------------------------------------------------------------------------------


def planned_outputs(out: Path, *, plots: bool = True) -> list[Path]:
    """The files :func:`jaxmocap.pipeline.write_results` writes for table path ``out``."""
    out = Path(out)
    if out.suffix not in (".csv", ".parquet"):
        out = out.with_suffix(".csv")
    paths = [out, out.with_suffix(".json")]
    if plots:
        paths += [out.with_name(out.stem + "_trajectory.png")]
        paths += [out.with_name(out.stem + "_phases.png")]
        paths += [out.with_name(out.stem + "_gait_cycles.png")]
    return paths


def refuse_clash(outputs: Iterable[Path], inputs: Iterable[Path]) -> None:
    ins = {Path(p).resolve(): Path(p) for p in inputs}
    for o in outputs:
        r = Path(o).resolve()
        if r in ins:
            raise OutputClashError(
                f"refusing to write {o}: it is the input file {ins[r]} (resolved {r}); "
                "choose another --out (a folder, or a name that is not an input's)"
            )


def single_output_path(trial_path: Path, out: str | os.PathLike | None) -> Path:
    """The results table of one trial: ``TRIAL_results.csv`` beside it by default; inside
    ``out`` when ``out`` is an existing folder or ends with ``/``; else ``out`` (``.csv``
    appended when it has neither ``.csv`` nor ``.parquet``)."""
    trial_path = Path(trial_path)
    stem = trial_path.name
    for s in TRIAL_SUFFIXES:
        if stem.lower().endswith(s):
            stem = stem[: -len(s)]
            break
    if out is None:
        return trial_path.with_name(stem + "_results.csv")
    s = os.fspath(out)
    p = Path(s)
    if s.endswith(("/", os.sep)) or p.is_dir():
        return p / (stem + "_results.csv")
    return p if p.suffix in (".csv", ".parquet") else p.with_name(p.name + ".csv")


def write_results_safe(
    result, out: Path, *, inputs: Iterable[Path], plots: bool = True
) -> dict[str, Path]:
    """:func:`jaxmocap.pipeline.write_results`, refusing to replace any of ``inputs`` and
    writing atomically (into a temporary folder beside ``out``, then ``os.replace``).

    Raises:
        OutputClashError: an output would replace an input (both paths named).
    """
    from .pipeline import write_results

    out = Path(out)
    if out.suffix not in (".csv", ".parquet"):
        out = out.with_suffix(".csv")
    refuse_clash(planned_outputs(out, plots=plots), inputs)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmpdir = Path(tempfile.mkdtemp(prefix=f".{out.stem}.", dir=out.parent))
    try:
        written = write_results(result, tmpdir / out.name, plots=plots)
        final: dict[str, Path] = {}
        for key, p in written.items():
            dest = out.parent / Path(p).name
            os.replace(p, dest)
            final[key] = dest
        return final
    finally:
        for p in tmpdir.iterdir():
            with contextlib.suppress(OSError):
                p.unlink()
        with contextlib.suppress(OSError):
            tmpdir.rmdir()


def write_table(rows: Sequence[Mapping[str, Any]], csv_path: Path, pq_path: Path) -> None:
    import pyarrow as pa
    import pyarrow.csv as pacsv
    import pyarrow.parquet as pq

    cols: dict[str, list[Any]] = {c: [r.get(c) for r in rows] for c in COHORT_COLUMNS}
    types = {
        "trial": pa.string(),
        "subject": pa.string(),
        "status": pa.string(),
        "reason": pa.string(),
        "path": pa.string(),
        "results": pa.string(),
        "n_samples": pa.int64(),
        "bucket_samples": pa.int64(),
        "strides": pa.int64(),
        "n_warnings": pa.int64(),
    }
    table = pa.table({c: pa.array(v, type=types.get(c, pa.float64())) for c, v in cols.items()})
    sink = pa.BufferOutputStream()
    pacsv.write_csv(table, sink)
    _atomic_write_bytes(csv_path, sink.getvalue().to_pybytes())
    sink = pa.BufferOutputStream()
    pq.write_table(table, sink)
    _atomic_write_bytes(pq_path, sink.getvalue().to_pybytes())


# --------------------------------------------------------------------------------------------
# one row
# --------------------------------------------------------------------------------------------


def _f(x: Any) -> float | None:
    try:
        v = float(x)
    except (TypeError, ValueError):
        return None
    return v if math.isfinite(v) else None


def cohort_row(spec: TrialSpec, result, n: int, bucket: int, results_rel: str) -> dict[str, Any]:
    """The cohort row of a processed trial (see :data:`COHORT_COLUMNS`)."""
    from ._conventions import JOINTS

    s = result.summary
    subj = spec.subject
    row: dict[str, Any] = {c: None for c in COHORT_COLUMNS}
    row.update(
        trial=spec.name,
        subject=subj,
        status="ok",
        reason="",
        path=str(spec.path),
        n_samples=int(n),
        bucket_samples=int(bucket),
        duration_s=_f(s.get("duration_s")),
        cadence_steps_min=_f(s.get("cadence_steps_min")),
        stance_fraction=_f(s.get("stance_fraction")),
        double_support_fraction=_f(s.get("double_support_fraction")),
        n_warnings=len(s.get("warnings", [])),
        results=results_rel,
    )
    if "distance_m" in s:
        row["distance_m"] = _f(s["distance_m"])
    else:
        ds = [s[k] for k in ("foot_l_distance_m", "foot_r_distance_m") if k in s]
        row["distance_m"] = _f(np.mean(ds)) if ds else None
    if "strides_l" in s or "strides_r" in s:  # a foot-only trial may have one foot
        row["strides"] = sum(int(s[k]) for k in ("strides_l", "strides_r") if k in s)
    lengths = [x for v in (s.get("stride_lengths_m") or {}).values() for x in v]
    if lengths:
        a = np.asarray(lengths, float)
        row["stride_length_mean_m"] = _f(a.mean())
        row["stride_length_cv"] = _f(a.std() / a.mean()) if a.mean() > 0 else None
    row.update(_gait_columns(s))
    if result.joint_angles_deg is not None:
        ang = np.asarray(result.joint_angles_deg)
        for j, joint in enumerate(JOINTS):
            name, side = joint.rsplit("_", 1)
            row[f"{name}_flexion_range_{side}_deg"] = _f(np.ptp(ang[:, j, 0]))
    return row


def _gait_columns(s: Mapping[str, Any]) -> dict[str, float | None]:
    """The gait-lab outcome columns of one summary (see :data:`COHORT_COLUMNS`)."""
    g = s.get("gait") or {}
    sides = {k: g.get(k) for k in ("l", "r") if g.get(k)}

    def mean_of(key: str) -> float | None:
        v = [_f(side.get(key)) for side in sides.values()]
        v = [x for x in v if x is not None]
        return float(np.mean(v)) if v else None

    si = g.get("symmetry_index_pct") or {}
    speed = _f(s.get("gait_speed_m_s"))
    out: dict[str, float | None] = {
        "gait_speed_m_s": speed if speed is not None else _f(g.get("gait_speed_m_s")),
        "stride_time_s": mean_of("stride_time_s"),
        "step_time_s": mean_of("step_time_s"),
        "step_length_m": mean_of("step_length_m"),
        "step_width_m": _f(g.get("step_width_m")),
        "double_support_pct": _f(g.get("double_support_pct")),
        "si_step_time_pct": _f(si.get("step_time_s")),
        "si_step_length_pct": _f(si.get("step_length_m")),
        "si_stance_time_pct": _f(si.get("stance_time_s")),
        "si_swing_time_pct": _f(si.get("swing_time_s")),
    }
    for k in ("l", "r"):
        side = sides.get(k) or {}
        out[f"stance_pct_{k}"] = _f(side.get("stance_pct"))
        out[f"swing_pct_{k}"] = _f(side.get("swing_pct"))
    return out


def failed_row(spec: TrialSpec, reason: str, status: str = "failed") -> dict[str, Any]:
    row: dict[str, Any] = {c: None for c in COHORT_COLUMNS}
    row.update(
        trial=spec.name, subject=spec.subject, status=status, reason=reason, path=str(spec.path)
    )
    return row


# --------------------------------------------------------------------------------------------
# resuming
# --------------------------------------------------------------------------------------------


def sha256_of(paths: Iterable[Path]) -> str:
    h = hashlib.sha256()
    for p in paths:
        h.update(str(p.name).encode())
        with open(p, "rb") as f:
            for block in iter(lambda: f.read(1 << 20), b""):
                h.update(block)
    return h.hexdigest()


def config_fingerprint(config, extra: Mapping[str, Any] | None = None) -> str:
    """A stable hash of a :class:`ProcessConfig` (its ``repr``: every leaf and choice) and of
    the other options that change results."""
    text = repr(config) + json.dumps(dict(extra or {}), sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def load_done(path: Path) -> dict[str, Any]:
    try:
        d = json.loads(path.read_text())
    except (OSError, ValueError):
        return {}
    return d.get("trials", {}) if isinstance(d, dict) else {}
