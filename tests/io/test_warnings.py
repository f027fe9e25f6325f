"""Warnings that name things (issue 16 item 3): every reader finding says file, column and rows
and what was done; the pipeline's note on invalid samples agrees with the reader's."""

from __future__ import annotations

import numpy as np
import pytest

from jaxmocap._cohort_inputs import TrialSpec, read_spec
from jaxmocap._notes import masked_samples_note, runs_text
from jaxmocap.io import read_trial_with_report

RATE = 100.0
# what each reader finding says it did (one of these words in its message)
DONE = {
    "nonfinite": ("interpolated",),
    "gap": ("masked", "fill", "kept"),
    "non_uniform": ("kept", "resample", "used"),
    "units": ("convert", "scaled", "units="),
    "ignored_column": ("not read",),
    "sampling_rate": ("used", "kept"),
    "resampled": ("resampled", "interpolat"),
    "filled": ("inserted", "masked"),
}
LOCATED = {"nonfinite", "gap", "non_uniform"}  # findings about rows: column and rows named


def _csv(path, t, gyr_scale=1.0, nan_rows=(), extra=False):
    cols = ["time_s"] + [f"pelvis_{k}_{a}" for k in ("acc", "gyr") for a in "xyz"]
    if extra:
        cols.append("notes_x")
    lines = [",".join(cols)]
    for i, ti in enumerate(t):
        g = 3.0 * np.sin(2 * np.pi * ti) * gyr_scale
        acc_y = "" if i in nan_rows else f"{0.2 + ti:.6f}"
        row = [f"{ti:.6f}", "0.1", acc_y, "9.8", f"{g:.6f}", "0.02", "0.03"]
        if extra:
            row.append("1")
        lines.append(",".join(row))
    path.write_text("\n".join(lines) + "\n")
    return path


def _check(issue, path):
    text = str(issue)
    assert path.name in text, text
    if issue.kind in LOCATED:
        assert issue.column is not None and issue.rows is not None, text
        assert issue.column in text and f"{issue.rows[0]}" in text
    words = DONE.get(issue.kind)
    if words is not None:
        assert any(w in (issue.message + (issue.fix or "")) for w in words), text


@pytest.mark.parametrize(
    "case", ["nonfinite", "gap", "non_uniform", "ignored_column", "units", "resampled"]
)
def test_reader_findings_name_file_column_rows_and_action(tmp_path, case):
    t = np.arange(300) / RATE
    kw: dict = {}
    read_kw: dict = {}
    if case == "nonfinite":
        kw["nan_rows"] = range(100, 160)
    elif case == "gap":
        t = np.concatenate([t[:150], t[155:]])
    elif case == "non_uniform":
        t = t.copy()
        t[40] += 0.003
    elif case == "ignored_column":
        kw["extra"] = True
        read_kw["strict"] = False
    elif case == "units":
        kw["gyr_scale"] = 180 / np.pi  # deg/s written as if rad/s
    elif case == "resampled":
        read_kw["resample_hz"] = 50.0
    path = _csv(tmp_path / f"{case}.csv", t, **kw)
    _, rep = read_trial_with_report(path, **read_kw)
    found = rep.of_kind(case)
    assert found, [str(w) for w in rep.warnings]
    for w in rep.warnings:
        _check(w, path)


def test_pipeline_note_names_file_columns_samples_and_agrees_with_reader(tmp_path):
    """60 NaN samples: the reader says it interpolated rows 100-159 of pelvis_acc_y; the
    pipeline's note names the same file, the sensor's columns and samples 100-159, and says
    the trial's (interpolated) values were used, not 'held values'."""
    t = np.arange(300) / RATE
    path = _csv(tmp_path / "walk.csv", t, nan_rows=range(100, 160))
    trial, reader = read_spec(TrialSpec(path=path, name="walk"))
    (issue,) = [w for w in reader if "pelvis_acc_y" in w]
    assert "rows 100-159" in issue and "interpolated" in issue
    note = masked_samples_note(
        "pelvis", np.asarray(trial.mask["pelvis"]), np.asarray(trial.time_s), trial.meta
    )
    assert note.startswith(str(path))
    assert "pelvis_acc_*" in note and "pelvis_gyr_*" in note and "pelvis_mag_*" not in note
    assert "samples 100-159 (t 1.000-1.590 s)" in note and "60 samples" in note
    assert "interpolation" in note and "held values used" not in note
    assert masked_samples_note("pelvis", np.ones(5, bool), np.arange(5.0)) is None


def test_runs_text_lists_and_summarises():
    bad = np.zeros(100, bool)
    bad[[3, 10, 11, 12]] = True
    assert runs_text(bad) == "samples 3, 10-12"
    one = np.zeros(4, bool)
    one[2] = True
    assert runs_text(one, np.arange(4) / 10) == "sample 2 (t 0.200 s)"
    many = np.zeros(100, bool)
    many[::4] = True  # 25 runs of one sample
    text = runs_text(many, max_runs=5)
    assert text.startswith("samples 0, 4, 8, 12, 16") and "and 20 more runs (20 samples)" in text
