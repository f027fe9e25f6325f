"""End to end: simulated walks through ``process`` and the command line."""

from __future__ import annotations

import dataclasses
import json
import warnings

import numpy as np
import pytest

pytest.importorskip("mujoco")

from jaxmocap import (  # noqa: E402
    AlignmentConfig,
    DisplacementConfig,
    StanceConfig,
    default_skeleton,
)
from jaxmocap.cli import main  # noqa: E402
from jaxmocap.evaluate import trajectory_errors  # noqa: E402
from jaxmocap.io import read_trial, write_trial  # noqa: E402
from jaxmocap.pipeline import ProcessConfig, process, result_columns, write_results  # noqa: E402


@pytest.fixture(scope="module")
def walk():
    from jaxmocap.sim import GaitParams, simulate_walk, straight

    return simulate_walk(default_skeleton(1.75), GaitParams(), straight(10.0), "mpu6050", 50.0, 3)


def test_full_chain_on_simulated_walk(walk, tmp_path):
    r = process(walk, ProcessConfig())
    ref = np.asarray(walk.reference["pelvis_m"])
    errs = {m: trajectory_errors(v, ref) for m, v in r.displacements.items()}
    print({m: {k: round(v, 2) for k, v in e.items()} for m, e in errs.items()})
    # an uncalibrated magnetometer (the "mpu6050" preset has hard iron and floor dipoles)
    # rotates the whole path; the shape after the best rotation about the start is the check
    assert errs["fk"]["final_error_rot_pct"] < 10.0
    assert abs(errs["fk"]["distance_error_pct"]) < 10.0
    # Eq. 12-15 as printed loses the sign as the leg passes the vertical: far worse
    assert errs["paper"]["final_error_rot_pct"] > 3 * errs["fk"]["final_error_rot_pct"]
    assert errs["signed"]["final_error_rot_pct"] < errs["paper"]["final_error_rot_pct"]
    # joint angles against the simulator's reference (standing alignment: a few degrees)
    knee = r.joint_angles_deg[:, 1, 0]
    ref_knee = np.asarray(walk.reference["knee_l_flexion_deg"])
    assert np.sqrt(np.mean((knee - ref_knee) ** 2)) < 10.0
    assert np.corrcoef(knee, ref_knee)[0, 1] > 0.95
    s = r.summary
    # the standing pose is the knees' zero by default: nothing fitted from the floor
    assert "knee_zero_deg" not in s
    assert s["strides_l"] >= 4 and s["strides_r"] >= 4
    assert 80 < s["cadence_steps_min"] < 140
    assert abs(s["net_displacement_m"] - 10.0) < 1.0
    cols = result_columns(r)
    for c in (
        "pelvis_x_m",
        "heading_rad",
        "contact_l",
        "phase",
        "knee_r_flexion_deg",
        "foot_l_qw",
        "foot_r_z_m",
    ):
        assert c in cols and cols[c].shape == r.time_s.shape
    paths = write_results(r, tmp_path / "walk.csv")
    assert paths["table"].exists() and paths["summary"].exists()
    assert paths["trajectory_png"].stat().st_size > 1000


def test_only_the_chosen_foot_ins_method_runs_unless_all_are_asked(walk):
    """The foot-INS methods cost a Kalman filter each: the default runs the chosen one only;
    ``all_displacements`` adds the others without changing the chosen one's result."""
    one = process(walk, ProcessConfig())
    both = process(walk, ProcessConfig(displacement=DisplacementConfig(all_methods=True)))
    cheap = {"fk", "signed", "paper", "paper_abs"}
    assert set(one.displacements) == cheap | {"zupt"}
    assert set(both.displacements) == cheap | {"zupt", "fused"}
    np.testing.assert_array_equal(one.pelvis_m, both.pelvis_m)
    for m, d in both.displacements.items():
        np.testing.assert_array_equal(d, one.displacements.get(m, d))
    side = both.summary["displacement_methods"]
    assert set(side) == set(both.displacements)
    assert side["zupt"]["walked_m"] == pytest.approx(both.summary["distance_m"])
    assert abs(side["fused"]["net_m"] - 10.0) < 1.0
    fused = process(walk, ProcessConfig(displacement=DisplacementConfig(method="fused")))
    assert "zupt" not in fused.displacements
    np.testing.assert_array_equal(fused.displacements["fused"], both.displacements["fused"])


def test_floor_knee_zero_is_bounded_by_the_standing_pose(walk):
    """A floor-fitted knee zero is applied only within KNEE_ZERO_MAX_DEG of the standing pose;
    beyond, it is refused with a warning that gives the fitted value."""
    from jaxmocap.pipeline import KNEE_ZERO_MAX_DEG

    r = process(walk, ProcessConfig(displacement=DisplacementConfig(knee_zero="floor")))
    refused = [w for w in r.warnings if "contradicts the standing pose" in w]
    if "knee_zero_deg" in r.summary:
        assert abs(r.summary["knee_zero_deg"]) <= KNEE_ZERO_MAX_DEG and not refused
    else:
        assert len(refused) == 1 and "°" in refused[0]
    # the refusal keeps the standing pose: the joint angles equal the default's
    if refused:
        np.testing.assert_allclose(
            r.joint_angles_deg, process(walk, ProcessConfig()).joint_angles_deg, atol=1e-9
        )


def test_foot_only_trial_gives_foot_trajectories_and_no_pelvis(walk):
    from jaxmocap import Trial

    feet = {k: walk.sensors[k] for k in ("foot_l", "foot_r")}
    tr = Trial.from_arrays(walk.time_s, feet, meta=walk.meta)
    r = process(tr, ProcessConfig())
    assert r.pelvis_m is None and r.joint_angles_deg is None
    cols = result_columns(r)
    assert "pelvis_x_m" not in cols and "foot_l_x_m" in cols
    ref = np.asarray(walk.reference["foot_l_m"])
    e = trajectory_errors(r.feet_m[:, 0], ref)
    # plumbing check at 50 Hz with uncalibrated sensors; accuracy lives in benchmarks/
    assert abs(e["distance_error_pct"]) < 20.0
    assert e["final_error_rot_pct"] < 20.0


def test_process_command_on_a_trial_file(walk, tmp_path, capsys):
    path = tmp_path / "walk.parquet"
    write_trial(walk, path)
    assert read_trial(path).n_samples == walk.n_samples
    rc = main(["process", str(path), "--no-plots", "--out", str(tmp_path / "res.csv")])
    assert rc == 0
    out = json.loads(capsys.readouterr().out)
    assert out["strides_l"] >= 4
    assert (tmp_path / "res.csv").exists() and (tmp_path / "res.json").exists()


def test_bad_config_and_input_errors(walk):
    with pytest.raises(ValueError, match="StanceConfig.method"):
        StanceConfig(method="magic")
    with pytest.raises(ValueError, match="DisplacementConfig.support"):
        DisplacementConfig(support="lowest")
    with pytest.raises(ValueError, match="DisplacementConfig.knee_zero"):
        DisplacementConfig(knee_zero="guess")
    with pytest.raises(ValueError, match="DisplacementConfig.method"):
        DisplacementConfig(method="teleport")
    with pytest.raises(ValueError, match="AlignmentConfig.heading_reference"):
        AlignmentConfig(heading_reference="north")
    with pytest.raises(ValueError, match="AlignmentConfig.long_axis"):
        AlignmentConfig(long_axis="diagonal")
    with pytest.raises(ValueError, match="AlignmentConfig.method"):
        AlignmentConfig(method="guess")
    with pytest.raises(TypeError, match="a StanceConfig"):
        ProcessConfig(stance=AlignmentConfig())
    with pytest.raises(TypeError, match="unexpected keyword"):
        ProcessConfig(threshold=3.0)
    from jaxmocap import Trial

    tr = Trial.from_arrays(walk.time_s, {"wrist": walk.sensors["foot_l"]})
    with pytest.raises(ValueError, match="no sensors of the lower-body placements"):
        process(tr)


def test_foot_heading_choice():
    """``foot_heading="auto"`` takes the foot magnetometers only where the sidecar says both
    were calibrated with an alignment (as ``apply_calibration`` records it)."""
    from types import SimpleNamespace

    from jaxmocap.pipeline import _foot_heading_config

    aligned = {f: {"parts": ["mag"], "mag_aligned": True} for f in ("foot_l", "foot_r")}
    half = {"foot_l": {"mag_aligned": True}, "foot_r": {"mag_aligned": False}}
    cases = [
        ("auto", aligned, True, True, 0),
        ("auto", half, True, False, 0),
        ("auto", {}, True, False, 0),
        ("auto", aligned, False, False, 0),
        ("magnetometer", {}, True, True, 1),  # forced: allowed, with a warning
        ("magnetometer", aligned, False, False, 1),  # no magnetometer: filter, warned
        ("filter", aligned, True, False, 0),
    ]
    for mode, cal, has_mag, want_mag, n_warn in cases:
        w: list[str] = []
        cfg = _foot_heading_config(
            ProcessConfig(displacement=DisplacementConfig(foot_heading=mode)),
            SimpleNamespace(meta={"calibration": cal}),
            has_mag,
            w,
        )
        assert cfg.use_mag_heading is want_mag, (mode, cal, has_mag)
        assert cfg.use_attitude is (not want_mag)
        assert len(w) == n_warn, (mode, w)
    with pytest.raises(ValueError, match="foot_heading"):
        DisplacementConfig(foot_heading="compass")


def test_flat_keywords_still_build_the_same_config_with_a_warning():
    """The flat ProcessConfig of earlier versions: each old keyword builds the stage config's
    field, with a FutureWarning that gives the new spelling; the old names still read."""
    from jaxmocap.gait import ShoeConfig

    old_kw = dict(
        stance="shoe",
        shoe=ShoeConfig(threshold=3e4),
        displacement="fused",
        all_displacements=True,
        knee_zero="floor",
        support="stance",
        flat_ground=False,
        foot_heading="filter",
        alignment="functional",
        long_axis="joint_centres",
        heading_reference="pelvis",
        tie_headings=True,
        standing_s=1.5,
    )
    with pytest.warns(FutureWarning, match=r"write ProcessConfig\(alignment=AlignmentConfig\("):
        old = ProcessConfig(orientation="vqf", **old_kw)
    new = ProcessConfig(
        orientation="vqf",
        alignment=AlignmentConfig(
            method="functional",
            long_axis="joint_centres",
            heading_reference="pelvis",
            tie_headings=True,
            standing_s=1.5,
        ),
        stance=StanceConfig(method="shoe", shoe=ShoeConfig(threshold=3e4)),
        displacement=DisplacementConfig(
            method="fused",
            all_methods=True,
            knee_zero="floor",
            support="stance",
            flat_ground=False,
            foot_heading="filter",
        ),
    )
    assert old == new and repr(old) == repr(new)
    with pytest.warns(FutureWarning, match="read ProcessConfig.displacement.knee_zero"):
        assert old.knee_zero == "floor"
    # flat keywords on top of a stage config given: that config with those fields changed
    with pytest.warns(FutureWarning, match="on the one given"):
        both = ProcessConfig(stance=StanceConfig(method="paper"), shoe=ShoeConfig(threshold=3e4))
    assert both.stance == StanceConfig(method="paper", shoe=ShoeConfig(threshold=3e4))
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the new spelling warns about nothing
        ProcessConfig(stance=StanceConfig(method="shoe"))
        dataclasses.replace(new, use_mag=False)
