"""Cohort inputs: finding the trials of a cohort, and reading and checking each one.

:func:`discover_trials` turns files, folders, glob patterns and manifests (CSV/JSON with a
``path`` column and optional ``subject``, ``sidecar``, ``subject_record``) into
:class:`TrialSpec` s; :func:`read_spec` reads one (its sidecar and subject record applied);
:func:`check_trial` refuses, before any filter runs, a trial that the configuration cannot
process. The driver is :func:`jaxmocap.process_cohort` (``_cohort.py``).
"""

from __future__ import annotations

import csv
import dataclasses
import glob
import json
import os
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import numpy as np

__all__ = [
    "TRIAL_SUFFIXES",
    "TrialSpec",
    "check_trial",
    "discover_trials",
    "is_manifest",
    "read_spec",
]

TRIAL_SUFFIXES = (".csv", ".csv.gz", ".parquet")


@dataclasses.dataclass(frozen=True)
class TrialSpec:
    """One trial of a cohort.

    Attributes:
        path: the trial table (``.csv``, ``.csv.gz``, ``.parquet``).
        name: unique output name (the file stem, made unique within the cohort).
        subject: subject id (manifest or sidecar), or ``None``.
        sidecar: a sidecar JSON to use instead of the one beside the table, or ``None``.
        subject_record: a JSON/TOML subject record (``id``, ``height_m``,
            ``segment_lengths_m``) that replaces the sidecar's ``subject``, or ``None``.
    """

    path: Path
    name: str
    subject: str | None = None
    sidecar: Path | None = None
    subject_record: Path | None = None

    def inputs(self) -> tuple[Path, ...]:
        """Every file this trial reads (those that exist), resolved."""
        out = [self.path, _sidecar_of(self.path)]
        out += [p for p in (self.sidecar, self.subject_record) if p is not None]
        return tuple(p.resolve() for p in out if p.exists())


# --------------------------------------------------------------------------------------------
# finding trials
# --------------------------------------------------------------------------------------------


def _is_trial_file(p: Path) -> bool:
    name = p.name.lower()
    if not any(name.endswith(s) for s in TRIAL_SUFFIXES):
        return False
    stem = name.split(".")[0]
    return not stem.endswith("_results") and stem != "cohort"


def _sidecar_of(path: Path) -> Path:
    name = path.name
    for s in TRIAL_SUFFIXES:
        if name.lower().endswith(s):
            return path.with_name(name[: -len(s)] + ".json")
    return path.with_suffix(".json")


def _csv_header(path: Path) -> list[str]:
    import gzip

    opener = gzip.open if path.name.lower().endswith(".gz") else open
    with opener(path, "rt", newline="") as f:  # type: ignore[operator]
        return next(csv.reader(f), [])


def is_manifest(p: Path) -> bool:
    low = p.name.lower()
    if low.endswith(".json"):
        try:
            d = json.loads(p.read_text())
        except (OSError, ValueError):
            return False
        return isinstance(d, list) or (isinstance(d, dict) and "trials" in d)
    if low.endswith(".csv"):
        try:
            head = _csv_header(p)
        except (OSError, UnicodeDecodeError):
            return False
        return "path" in head and "time_s" not in head
    return False


def _read_manifest(p: Path) -> list[dict[str, Any]]:
    """Rows ``{"path", "subject"?, "sidecar"?, "subject_record"?}``, paths relative to ``p``."""
    if p.name.lower().endswith(".json"):
        d = json.loads(p.read_text())
        rows = d["trials"] if isinstance(d, dict) else d
        rows = [{"path": r} if isinstance(r, str) else dict(r) for r in rows]
    else:
        with open(p, newline="") as f:
            rows = [dict(r) for r in csv.DictReader(f)]
    out = []
    for i, r in enumerate(rows):
        if not r.get("path"):
            raise ValueError(f"manifest {p}: row {i + 1} has no 'path'")
        row: dict[str, Any] = {"subject": (str(r["subject"]) if r.get("subject") else None)}
        for k in ("path", "sidecar", "subject_record"):
            v = r.get(k)
            row[k] = (
                None if not v else (p.parent / str(v)) if not Path(v).is_absolute() else Path(v)
            )
        out.append(row)
    return out


def discover_trials(paths: Iterable[str | os.PathLike]) -> tuple[list[TrialSpec], list[Path]]:
    """Trials named by files, folders (their trial files, not recursive), glob patterns or
    manifests (CSV with a ``path`` column, or JSON: a list of paths or of
    ``{"path", "subject", "sidecar", "subject_record"}``, or ``{"trials": [...]}``).

    Returns:
        ``(specs, manifests)``: the trials in the order given (duplicates of one resolved file
        kept once), and the manifest files read (inputs too, never to be overwritten).

    Raises:
        FileNotFoundError: a path or pattern that names nothing.
    """
    rows: list[dict[str, Any]] = []
    manifests: list[Path] = []
    for raw in paths:
        s = str(raw)
        if any(c in s for c in "*?["):
            hits = sorted(Path(h) for h in glob.glob(s, recursive=True))
            hits = [h for h in hits if h.is_file() and _is_trial_file(h)]
            if not hits:
                raise FileNotFoundError(f"no trial files match {s!r}")
            rows += [{"path": h} for h in hits]
            continue
        p = Path(s)
        if p.is_dir():
            hits = sorted(h for h in p.iterdir() if h.is_file() and _is_trial_file(h))
            if not hits:
                raise FileNotFoundError(f"no trial files ({', '.join(TRIAL_SUFFIXES)}) in {p}")
            rows += [{"path": h} for h in hits]
        elif p.is_file() and is_manifest(p):
            manifests.append(p)
            rows += _read_manifest(p)
        elif p.exists() or p.name.lower().endswith(TRIAL_SUFFIXES):
            rows.append({"path": p})  # a missing trial file fails as that trial, by name
        else:
            raise FileNotFoundError(f"{p}: no such file or folder")
    specs: list[TrialSpec] = []
    seen: set[Path] = set()
    used: set[str] = set()
    for r in rows:
        path = Path(r["path"])
        key = path.resolve()
        if key in seen:
            continue
        seen.add(key)
        base = path.name
        for suf in TRIAL_SUFFIXES:
            if base.lower().endswith(suf):
                base = base[: -len(suf)]
                break
        name = base
        if name in used:
            name = f"{path.parent.name}__{base}"
        k = 2
        while name in used:
            name = f"{base}_{k}"
            k += 1
        used.add(name)
        specs.append(
            TrialSpec(
                path=path,
                name=name,
                subject=r.get("subject"),
                sidecar=r.get("sidecar"),
                subject_record=r.get("subject_record"),
            )
        )
    return specs, manifests


# --------------------------------------------------------------------------------------------
# reading and checking one trial
# --------------------------------------------------------------------------------------------


def _read_subject_record(path: Path) -> dict[str, Any]:
    if path.suffix.lower() == ".toml":
        import tomllib

        d = tomllib.loads(path.read_text())
    else:
        d = json.loads(path.read_text())
    d = d.get("subject", d)
    if not isinstance(d, dict):
        raise ValueError(f"subject record {path}: expected a table of subject keys")
    return d


def read_spec(spec: TrialSpec):
    """``(trial, reader_warnings)`` of one spec: the table, its sidecar (or the spec's), the
    subject record and id applied. Raises what the reader raises."""
    from .io import read_trial_with_report

    trial, report = read_trial_with_report(spec.path)
    if spec.sidecar is not None:
        meta = json.loads(Path(spec.sidecar).read_text())
        if not isinstance(meta, dict):
            raise ValueError(f"sidecar {spec.sidecar}: expected a JSON object")
        trial = trial.with_meta(**meta)
    if spec.subject_record is not None:
        trial = trial.with_meta(subject=_read_subject_record(Path(spec.subject_record)))
    if spec.subject is not None:
        subject = dict(trial.meta.get("subject") or {})
        subject["id"] = spec.subject
        trial = trial.with_meta(subject=subject)
    # the file the pipeline's notes name (never written back: results carry no trial meta)
    trial = trial.with_meta(trial_file=str(spec.path))
    return trial, [str(w) for w in report.warnings]


def check_trial(trial, config, *, require: str = "gait", min_walk_s: float = 2.0) -> None:
    """Refuse, before any filter runs, a trial that ``config`` cannot process.

    Args:
        trial: the :class:`~jaxmocap.Trial`.
        config: :class:`~jaxmocap.pipeline.ProcessConfig`.
        require: which sensors a trial needs: ``"gait"`` (all seven placements, or both feet:
            the sets that give stance and a trajectory), ``"seven"`` (all seven) or ``"any"``.
        min_walk_s: seconds needed after the standing period
            (``config.alignment.standing_s``).

    Raises:
        ValueError: naming what is missing.
    """
    from ._conventions import PLACEMENTS

    have = set(trial.sensors)
    feet = {"foot_l", "foot_r"}
    if require not in ("gait", "seven", "any"):
        raise ValueError(f"require: 'gait', 'seven' or 'any', got {require!r}")
    if require == "any":
        need: set[str] = set()
    elif require == "gait" and have & set(PLACEMENTS) <= feet:
        need = feet  # a foot-only trial: stance and each foot's trajectory
    else:
        need = set(PLACEMENTS)
    missing = [p for p in PLACEMENTS if p in need and p not in have]
    if missing:
        raise ValueError(
            f"missing sensor(s) {', '.join(missing)}: the pipeline needs "
            + ("all seven placements" if need == set(PLACEMENTS) else "both feet")
            + f" for gait and displacement (the trial has {', '.join(sorted(have)) or 'none'})"
        )
    by_reference = config.stance.method == "reference"
    if by_reference and not all(f"contact_{s}" in trial.reference for s in "lr"):
        raise ValueError(
            "--stance reference (StanceConfig.method='reference') needs the ref_contact_l/r "
            "columns, which this trial does not have"
        )
    t = np.asarray(trial.time_s)
    dur = float(t[-1] - t[0]) if t.size > 1 else 0.0
    standing_s = float(config.alignment.standing_s)
    need_s = standing_s + float(min_walk_s)
    if dur < need_s:
        raise ValueError(
            f"too short: {dur:.2f} s ({t.size} samples); needs at least {need_s:g} s "
            f"({standing_s:g} s standing + {min_walk_s:g} s walking)"
        )
