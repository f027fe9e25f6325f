"""Warnings that name things, seen from the command line (issue 16 item 3).

One crafted trial file (pelvis with magnetometer, right foot without) carries one instance of
every warning class the trial-file reader and the pipeline emit for such a trial; ``jaxmocap
process`` runs on it once, and each test checks that its class reaches both stderr and the JSON
summary naming the file, the column (or sidecar key / sensors) and the rows or samples, and
what was done. The seven-sensor notes are checked on a real walk (Kiel, skipped where absent).

Not reachable from the command line, so tested in Python elsewhere: ``precision`` (the CLI
turns float64 on), ``resampled``/``filled`` (no resampling option), ``ignored_column``
(``strict=False`` only); see ``tests/io/test_warnings.py`` and ``tests/io/test_trialfile.py``.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from conftest import shared_data

from jaxmocap.cli import main

RATE = 100.0
N = 420  # 4.2 s: shorter than the adaptive detector's two strides of 2.5 s


def _write_trial(folder):
    rng = np.random.default_rng(16)
    t = np.arange(N) / RATE
    t[150:] += 0.05  # a gap of 60 ms between rows 149 and 150 (5 samples missing)
    t[300] += 0.003  # one jittered sample: intervals 299->300 and 300->301 off by 30 %
    cols: dict[str, np.ndarray] = {"time_s": t}
    for p in ("pelvis", "foot_r"):
        acc = np.array([0.0, 0.0, 9.81]) + 0.05 * rng.standard_normal((N, 3))
        gyr = 0.02 * rng.standard_normal((N, 3))
        for i, a in enumerate("xyz"):
            cols[f"{p}_acc_{a}"] = acc[:, i]
            cols[f"{p}_gyr_{a}"] = gyr[:, i]
    mag_gauss = np.array([0.2, 0.0, -0.4]) + 0.002 * rng.standard_normal((N, 3))
    for i, a in enumerate("xyz"):
        cols[f"pelvis_mag_{a}"] = mag_gauss[:, i]  # written in gauss, read as µT
    cols["foot_r_acc_y"][100:160] = np.nan  # 60 empty cells
    cols["pelvis_valid"] = np.ones(N)
    cols["pelvis_valid"][200:220] = 0.0  # marked invalid by the recorder
    ref = (np.arange(N) % 100 < 60).astype(float)
    ref[380:390] = np.nan
    cols["ref_contact_r"] = ref
    path = folder / "crafted.csv"
    lines = [",".join(cols)]
    for r in range(N):
        lines.append(",".join("" if np.isnan(c[r]) else f"{c[r]:.9g}" for c in cols.values()))
    path.write_text("\n".join(lines) + "\n")
    sidecar = {
        "format": "jaxmocap-trial/1",
        "sampling_rate_hz": 200.0,  # time_s gives 100 Hz
        "subject": {"segment_lengths_m": {"thigh": 0.45}},
    }
    (folder / "crafted.json").write_text(json.dumps(sidecar))
    return path


@pytest.fixture(scope="module")
def crafted(tmp_path_factory):
    """``(path, stderr, summary)`` of one ``jaxmocap process`` run on the crafted trial."""
    folder = tmp_path_factory.mktemp("crafted")
    path = _write_trial(folder)
    import contextlib
    import io

    err, out = io.StringIO(), io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(out):
        rc = main(["process", str(path), "--out", str(folder / "out.csv"), "--no-plots"])
    assert rc == 0, err.getvalue()
    summary = json.loads((folder / "out.json").read_text())
    assert json.loads(out.getvalue())["warnings"] == summary["warnings"]
    return path, err.getvalue(), summary


def _one(crafted, *needles):
    """The one warning holding every needle, found alike on stderr and in the summary."""
    path, err, summary = crafted
    found = [w for w in summary["warnings"] if all(n in w for n in needles)]
    assert len(found) == 1, (needles, summary["warnings"])
    w = found[0]
    assert f"warning: {w}" in err.splitlines(), (w, err)
    return w


# (class, words that pick the warning, column or sensors named, rows/samples named, what done)
CASES = {
    "nonfinite": ("empty or non-finite cells", "'foot_r_acc_y'", "rows 100-159", "interpolated"),
    "nonfinite_reference": (
        "reference cells",
        "'ref_contact_r'",
        "rows 380-389",
        "kept as NaN",
    ),
    "gap": ("gap of", "'time_s'", "rows 149-150", "kept as recorded"),
    "non_uniform": ("deviate", "'time_s'", "rows 299-301", "used as recorded"),
    "units": ("magnetic field", "'pelvis_mag_*'", "rows 0-", "kept as read"),
    "sampling_rate": ("sidecar says", "'time_s'", "rows 0-419", "time_s used"),
    "masked_samples": ("marked invalid", "pelvis_acc_*", "samples 200-219", "processed with"),
    "masked_samples_nan": ("marked invalid", "foot_r_acc_*", "samples 100-159", "interpolation"),
    "no_magnetometer": ("no magnetometer", "foot_r_mag_*", "foot_r", "6-axis"),
    "one_foot": ("has a foot sensor", "['foot_r']", "foot", "unknown"),
    "adaptive_too_short": ("too short", "foot_r", "two strides", "SHOE used"),
    "missing_outputs": ("no joint angles", "'thigh_l'", "foot_l", "orientations"),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_cli_warning_names_file_column_samples_and_action(crafted, case):
    path = crafted[0]
    pick, column, where, done = CASES[case]
    w = _one(crafted, pick, column)
    assert w.startswith(str(path)), w
    assert where in w and done in w, w


def test_sidecar_segment_lengths_note_names_the_sidecar_and_key(crafted):
    path = crafted[0]
    w = _one(crafted, "anthropometric ratios")
    assert w.startswith(str(path.with_suffix(".json")))
    assert "'subject.segment_lengths_m'" in w and "filled" in w


def test_every_warning_names_a_file(crafted):
    path, err, summary = crafted
    assert summary["warnings"] and all(
        w.startswith((str(path), str(path.with_suffix(".json")))) for w in summary["warnings"]
    )
    assert all(line.startswith("warning: ") for line in err.splitlines() if line.strip())


def test_seven_sensor_notes_name_the_file(tmp_path, capsys):
    """On a real seven-sensor walk without a subject height, the whole-trial notes (default
    skeleton, feet heading off the body) carry the file, and the sidecar key to give."""
    from conftest import trial_excerpt as _excerpt

    from jaxmocap.io import write_trial
    from jaxmocap.io.datasets import kiel

    trial = kiel.read_trial(shared_data("kiel-keepcontrol"))
    ex = _excerpt(trial, 6.0)
    meta = {k: v for k, v in ex.meta.items() if k != "subject"}
    ex = type(ex).from_arrays(
        ex.time_s,
        {p: {"acc": s.acc, "gyr": s.gyr, "mag": s.mag} for p, s in ex.sensors.items()},
        mask=dict(ex.mask),
        meta=meta,
    )
    path = tmp_path / "walk.csv"
    write_trial(ex, path)
    assert main(["process", str(path), "--out", str(tmp_path / "o.csv"), "--no-plots"]) == 0
    err = capsys.readouterr().err
    s = json.loads((tmp_path / "o.json").read_text())
    (w,) = [w for w in s["warnings"] if "default skeleton" in w]
    assert w.startswith(str(path)) and "subject.height_m" in w
    assert f"warning: {w}" in err.splitlines()
