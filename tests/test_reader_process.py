"""Every shipped reader's output processes through ``jaxmocap process`` (issue 16 item 4):
read -> write_trial -> the command line, on small excerpts of the shared data; a trial that
cannot give an output says which sensors it would need."""

from __future__ import annotations

import json

import numpy as np
from conftest import shared_data

from jaxmocap._trial import Trial
from jaxmocap.cli import main
from jaxmocap.io import write_trial


def _excerpt(trial: Trial, seconds: float, *, keep_reference: bool = False) -> Trial:
    """The first ``seconds`` of a trial (sensors, masks, meta; references dropped unless
    ``keep_reference``: then its per-sample ones are cut alike)."""
    t = np.asarray(trial.time_s)
    n = int(np.searchsorted(t, t[0] + seconds))
    sensors = {
        p: {
            k: None if getattr(s, k) is None else np.asarray(getattr(s, k))[:n]
            for k in ("acc", "gyr", "mag")
        }
        for p, s in trial.sensors.items()
    }
    mask = {p: np.asarray(m)[:n] for p, m in trial.mask.items()}
    reference = None
    if keep_reference:
        reference = {
            k: np.asarray(v)[:n]
            for k, v in trial.reference.items()
            if np.ndim(v) >= 1 and np.shape(v)[0] == t.size
        }
    return Trial.from_arrays(t[:n], sensors, mask=mask, reference=reference, meta=dict(trial.meta))


def _process(tmp_path, trial: Trial, capsys) -> dict:
    path = tmp_path / "trial.csv"
    write_trial(trial, path)
    assert main(["process", str(path), "--out", str(tmp_path / "out.csv"), "--no-plots"]) == 0
    return json.loads((tmp_path / "out.json").read_text())


def test_xio_ngimu_processes(tmp_path, capsys):
    from jaxmocap.io.datasets import xio

    trial = xio.read_ngimu(shared_data("xio-gait-tracking-ngimu", "short_walk.csv"))
    assert trial.placements == ("foot_r",) and trial.meta["placement_assumed"]
    s = _process(tmp_path, _excerpt(trial, 8.0), capsys)
    assert "foot_r_distance_m" in s and s["gait"]["l"] is None
    assert any("need all seven placements" in w for w in s["warnings"])


def test_skkinematics_thigh_shank_says_what_it_needs(tmp_path, capsys):
    from jaxmocap.io.datasets import skkinematics

    trial = skkinematics.read_walking(shared_data("scikit-kinematics-sensor-samples"))
    s = _process(tmp_path, _excerpt(trial, 4.0), capsys)
    (w,) = [w for w in s["warnings"] if "no joint angles" in w]
    assert "foot_l and/or foot_r" in w and "pelvis" in w
    assert "thigh_r" in w and "shank_r" in w
