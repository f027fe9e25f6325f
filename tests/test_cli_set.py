"""``jaxmocap process --set FIELD=VALUE``: every ProcessConfig field from the command line."""

from __future__ import annotations

import json
import time

import numpy as np
import pytest

from jaxmocap._commands.process import config_from_argv
from jaxmocap.orientation import VqfConfig
from jaxmocap.pipeline import ProcessConfig


def test_set_reaches_nested_fields_and_keeps_the_rest():
    cfg = config_from_argv(
        [
            "w.csv",
            "--set",
            "shoe.threshold=3e4",
            "--set",
            "fused.use_chain=false",
            "--set",
            "zupt.sigma_zupt=0.02",
            "--orientation",
            "vqf",
            "--set",
            "orientation.tau_acc=2",
            "--set",
            "stance=shoe",
        ]
    )
    d = ProcessConfig()
    assert cfg.shoe.threshold == 3e4 and isinstance(cfg.shoe.threshold, float)
    assert cfg.fused.use_chain is False and cfg.fused.use_attitude == d.fused.use_attitude
    assert cfg.zupt.sigma_zupt == 0.02 and cfg.stance == "shoe"
    assert isinstance(cfg.orientation, VqfConfig) and cfg.orientation.tau_acc == 2.0
    assert cfg.orientation.tau_mag == VqfConfig().tau_mag
    assert cfg.shoe.window_s == d.shoe.window_s and cfg.displacement == d.displacement


@pytest.mark.parametrize(
    "item, message",
    [
        ("shoe.nope=1", "ShoeConfig has no field 'nope'; its fields: window_s"),
        ("stance=walk", "ProcessConfig.stance"),
        ("fused.use_chain=1", "is true or false"),
        ("shoe.threshold=abc", "is a number"),
        ("orientation.tau_acc=2", "pick a preset first"),
        ("shoe", "expected FIELD=VALUE"),
        ("stance.x=1", "stance has no fields"),
    ],
)
def test_bad_set_refused_before_any_work(item, message, tmp_path, capsys):
    from jaxmocap.cli import main

    with pytest.raises(ValueError, match=message):
        config_from_argv(["w.csv", "--set", item])
    missing = tmp_path / "nothing_here.csv"  # never read: the option is refused first
    t0 = time.perf_counter()
    rc = main(["process", str(missing), "--set", item, "--no-plots"])
    assert rc == 2 and time.perf_counter() - t0 < 30
    err = capsys.readouterr().err
    assert message.split(";")[0][:20] in err and "nothing_here" not in err


def test_set_changes_what_process_computes(tmp_path, capsys):
    pytest.importorskip("mujoco")
    from jaxmocap import default_skeleton
    from jaxmocap.cli import main
    from jaxmocap.io import write_trial
    from jaxmocap.sim import GaitParams, simulate_walk, straight

    walk = simulate_walk(default_skeleton(1.75), GaitParams(), straight(5.0), "mpu6050", 50.0, 3)
    path = write_trial(walk, tmp_path / "walk.parquet")
    outs = {}
    for name, extra in (
        ("shoe", ["--stance", "shoe"]),
        ("strict", ["--stance", "shoe", "--set", "shoe.threshold=1e9"]),
    ):
        rc = main(["process", str(path), "--out", str(tmp_path / name) + "/", "--no-plots", *extra])
        assert rc == 0, capsys.readouterr().err
        outs[name] = json.loads((tmp_path / name / "walk_results.json").read_text())
    # a threshold of 1e9 (default 50) calls every sample still: the ZUPTs hold both feet and
    # the walk's distance is far off the 5 m of the default threshold
    good, bad = outs["shoe"]["distance_m"], outs["strict"]["distance_m"]
    assert abs(good - 5.0) < 1.0
    assert bad is None or not np.isfinite(bad) or abs(bad - good) > 1.0
