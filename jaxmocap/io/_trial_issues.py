"""What a trial reader reports: the error for unreadable files, the warning class, and the
findings (:class:`TrialIssue`) collected in a :class:`TrialReport`."""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

MAX_RUNS_LISTED = 20


"""At most this many runs of one kind are listed per column; the rest are summarised."""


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


def _runs(flags: np.ndarray) -> np.ndarray:
    """``(n, 2)`` inclusive ``[first, last]`` indices of the runs of ``True`` in ``flags``."""
    f = np.concatenate([[False], np.asarray(flags, bool), [False]])
    d = np.diff(f.astype(np.int8))
    return np.stack([np.flatnonzero(d == 1), np.flatnonzero(d == -1) - 1], axis=1)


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
