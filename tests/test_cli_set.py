"""``jaxmocap process`` options: every ProcessConfig field from the command line (the stage
configs' options, ``--set FIELD=VALUE``), and impossible combinations refused before any work."""

from __future__ import annotations

import json
import time

import numpy as np
import pytest

from jaxmocap import DisplacementConfig, StanceConfig
from jaxmocap._commands.process import config_from_argv
from jaxmocap.gait import ShoeConfig
from jaxmocap.orientation import MadgwickConfig, VqfConfig
from jaxmocap.pipeline import ProcessConfig


def test_set_reaches_nested_fields_and_keeps_the_rest():
    cfg = config_from_argv(
        [
            "w.csv",
            "--set",
            "stance.shoe.threshold=3e4",
            "--set",
            "displacement.fused.use_chain=false",
            "--set",
            "displacement.zupt.sigma_zupt=0.02",
            "--orientation",
            "vqf",
            "--set",
            "orientation.tau_acc=2",
            "--set",
            "stance.method=shoe",
        ]
    )
    d = ProcessConfig()
    st, dd = cfg.stance, cfg.displacement
    assert st.shoe.threshold == 3e4 and isinstance(st.shoe.threshold, float)
    assert (
        dd.fused.use_chain is False and dd.fused.use_attitude == d.displacement.fused.use_attitude
    )
    assert dd.zupt.sigma_zupt == 0.02 and st.method == "shoe"
    assert isinstance(cfg.orientation, VqfConfig) and cfg.orientation.tau_acc == 2.0
    assert cfg.orientation.tau_mag == VqfConfig().tau_mag
    assert st.shoe.window_s == d.stance.shoe.window_s and dd.method == d.displacement.method
    # the flat paths of earlier versions reach the same fields
    old = config_from_argv(
        ["w.csv", "--set", "shoe.threshold=3e4", "--set", "stance=shoe", "--set", "knee_zero=floor"]
    )
    assert old.stance == StanceConfig(method="shoe", shoe=ShoeConfig(threshold=3e4))
    assert old.displacement == DisplacementConfig(knee_zero="floor")


@pytest.mark.parametrize(
    "item, message",
    [
        ("stance.shoe.nope=1", "ShoeConfig has no field 'nope'; its fields: window_s"),
        ("stance=walk", "StanceConfig.method"),
        ("fused.use_chain=1", "is true or false"),
        ("shoe.threshold=abc", "is a number"),
        ("orientation.tau_acc=2", "pick a filter first"),
        ("shoe", "expected FIELD=VALUE"),
        ("stance.method.x=1", "stance.method has no fields"),
        ("alignment.long_axis=diagonal", "AlignmentConfig.long_axis"),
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
        ("strict", ["--stance", "shoe", "--stance-threshold", "1e9"]),
    ):
        rc = main(["process", str(path), "--out", str(tmp_path / name) + "/", "--no-plots", *extra])
        assert rc == 0, capsys.readouterr().err
        outs[name] = json.loads((tmp_path / name / "walk_results.json").read_text())
    # a threshold of 1e9 (default 50) calls every sample still: the ZUPTs hold both feet and
    # the walk's distance is far off the 5 m of the default threshold
    good, bad = outs["shoe"]["distance_m"], outs["strict"]["distance_m"]
    assert abs(good - 5.0) < 1.0
    assert bad is None or not np.isfinite(bad) or abs(bad - good) > 1.0


def test_every_stage_choice_is_an_option():
    """Filter and gains, the offline smoother, knee zero, long axis, stance method and
    threshold, displacement method and the ZUPT smoother, each by its own option."""
    cfg = config_from_argv(
        [
            "w.csv",
            "--orientation",
            "madgwick",
            "--gain",
            "beta=0.05",
            "--knee-zero",
            "floor",
            "--alignment",
            "functional",
            "--long-axis",
            "joint_centres",
            "--heading-reference",
            "pelvis",
            "--tie-headings",
            "--standing-s",
            "1.5",
            "--stance",
            "shoe",
            "--stance-threshold",
            "3e4",
            "--displacement",
            "fused",
            "--foot-heading",
            "filter",
            "--support",
            "stance",
            "--zupt-smoother",
            "--no-flat-ground",
        ]
    )
    assert isinstance(cfg.orientation, MadgwickConfig)
    assert float(cfg.orientation.beta) == pytest.approx(0.05)
    al, st, dd = cfg.alignment, cfg.stance, cfg.displacement
    assert (al.method, al.long_axis, al.heading_reference) == (
        "functional",
        "joint_centres",
        "pelvis",
    )
    assert al.tie_headings and al.standing_s == 1.5
    assert st.method == "shoe" and st.shoe.threshold == 3e4
    assert (dd.method, dd.knee_zero, dd.foot_heading, dd.support) == (
        "fused",
        "floor",
        "filter",
        "stance",
    )
    assert dd.zupt.smoother and not dd.flat_ground
    assert config_from_argv(["w.csv", "--orientation", "smoother"]).orientation == "smoother"
    ad = config_from_argv(["w.csv", "--stance-threshold", "0.4"]).stance
    assert ad.method == "adaptive" and ad.adaptive.threshold_frac == 0.4


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--stance", "paper", "--stance-threshold", "2"], "--stance-threshold: the 'paper'"),
        (["--stance", "reference", "--stance-threshold", "2"], "has no threshold"),
        (["--stance-threshold", "2"], r"in \(0, 1\)"),
        (["--foot-heading", "filter"], "add --displacement fused or --all-displacements"),
        (["--displacement", "fused", "--foot-heading", "magnetometer", "--no-mag"], "--no-mag"),
        (["--alignment", "standing", "--long-axis", "joint_centres"], "--long-axis applies"),
        (["--alignment", "none", "--heading-reference", "pelvis"], "--heading-reference"),
        (["--orientation", "kalman"], "--orientation: one of auto, vqf"),
        (["--gain", "tau_acc=2"], "pick a filter first"),
        (["--knee-zero", "sideways"], "--knee-zero: DisplacementConfig.knee_zero"),
        (["--stance-threshold", "0.4", "--subject", "s.toml"], "give one of them"),
    ],
)
def test_impossible_combinations_refused_before_any_work(argv, message, tmp_path, capsys):
    from jaxmocap.cli import main

    with pytest.raises(ValueError, match=message):
        config_from_argv(["w.csv", *argv])
    missing = tmp_path / "nothing_here.csv"  # never read: the options are refused first
    t0 = time.perf_counter()
    assert main(["process", str(missing), *argv, "--no-plots"]) == 2
    assert time.perf_counter() - t0 < 30
    assert "nothing_here" not in capsys.readouterr().err


def test_trial_dependent_choices_refused_before_the_filters(tmp_path, capsys, monkeypatch):
    """Choices that a trial's columns or sensors cannot serve are refused once the trial is
    read, before any filter runs (``process`` is never called)."""
    pytest.importorskip("mujoco")
    import jaxmocap.pipeline as pipeline
    from jaxmocap import Trial, default_skeleton
    from jaxmocap.cli import main
    from jaxmocap.io import write_trial
    from jaxmocap.sim import GaitParams, simulate_walk, straight

    walk = simulate_walk(default_skeleton(1.75), GaitParams(), straight(3.0), "mpu6050", 50.0, 3)
    seven = write_trial(walk, tmp_path / "seven.parquet")
    feet = Trial.from_arrays(walk.time_s, {p: walk.sensors[p] for p in ("foot_l", "foot_r")})
    feet = write_trial(feet, tmp_path / "feet.parquet")
    pelvis = Trial.from_arrays(walk.time_s, {"pelvis": walk.sensors["pelvis"]})
    pelvis = write_trial(pelvis, tmp_path / "pelvis.parquet")

    def never(*a, **k):
        raise AssertionError("process ran")

    monkeypatch.setattr(pipeline, "process", never)
    cases = [
        (feet, ["--stance", "reference"], "ref_contact"),
        (seven, ["--zupt-smoother"], "--zupt-smoother smooths"),
        (pelvis, ["--zupt-smoother"], "no foot sensor"),
        (feet, ["--knee-zero", "floor"], "--knee-zero need all seven"),
        (feet, ["--tie-headings"], "--tie-headings need all seven"),
        (feet, ["--smooth"], "--smooth need all seven"),
        (pelvis, ["--stance", "shoe"], "--stance need foot sensors"),
        (
            seven,
            ["--long-axis", "joint_centres"],
            "the 'auto' alignment of this trial is 'standing'",
        ),
    ]
    for path, argv, message in cases:
        rc = main(["process", str(path), "--no-plots", "--out", str(tmp_path / "o") + "/", *argv])
        err = capsys.readouterr().err
        assert rc == 2 and message in err, (argv, err)
        assert not (tmp_path / "o").exists() or not any((tmp_path / "o").iterdir())


def test_smooth_runs_the_whole_trial_smoother_and_is_refused_for_a_cohort(tmp_path, capsys):
    """``--smooth``: the forward pelvis is kept beside the smoothed one, the solve is reported
    in the summary; several trials are refused before any is read."""
    pytest.importorskip("mujoco")
    from jaxmocap import default_skeleton
    from jaxmocap.cli import main
    from jaxmocap.io import write_trial
    from jaxmocap.sim import GaitParams, simulate_walk, straight

    walk = simulate_walk(default_skeleton(1.75), GaitParams(), straight(3.0), "mpu6050", 50.0, 4)
    path = write_trial(walk, tmp_path / "walk.parquet")
    out = tmp_path / "o"
    argv = ["process", str(path), "--out", str(out) + "/", "--no-plots", "--smooth"]
    argv += ["--set", "displacement.smoother.max_steps=2"]
    assert main(argv) == 0, capsys.readouterr().err
    summ = json.loads((out / "walk_results.json").read_text())
    assert summ["trial_smoother"]["steps"] <= 2
    assert summ["trial_smoother"]["cost_final"] < summ["trial_smoother"]["cost_initial"]
    assert {"forward", "smoothed"} <= set(summ["displacement_methods"])
    rc = main(["process", str(path), str(path), "--smooth", "--no-plots", "--out", str(out)])
    assert rc == 2 and "--smooth applies to one trial" in capsys.readouterr().err
