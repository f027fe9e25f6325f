"""Every shipped reader's output processes through ``jaxmocap process`` (issue 16 item 4):
read -> write_trial -> the command line, on small excerpts of the shared data; a trial that
cannot give an output says which sensors it would need."""

from __future__ import annotations

import json

from conftest import shared_data
from conftest import trial_excerpt as _excerpt

from jaxmocap import Trial
from jaxmocap.cli import main
from jaxmocap.io import write_trial


def _process(tmp_path, trial: Trial, capsys) -> dict:
    path = tmp_path / "trial.csv"
    write_trial(trial, path)
    assert main(["process", str(path), "--out", str(tmp_path / "out.csv"), "--no-plots"]) == 0
    return json.loads((tmp_path / "out.json").read_text())


def test_xio_ngimu_processes(tmp_path, capsys):
    from jaxmocap.io.datasets import xio

    trial = xio.read_trial(shared_data("xio-gait-tracking-ngimu", "short_walk.csv"))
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


def _needs_note(s: dict, trial: Trial) -> str:
    """The summary's note on what the trial's sensors cannot give, naming the missing ones."""
    (w,) = [w for w in s["warnings"] if "no joint angles" in w]
    for p in ("pelvis", "thigh_l", "shank_l", "foot_l", "thigh_r", "shank_r", "foot_r"):
        if p not in trial.placements:
            assert repr(p) in w, (p, w)
    return w


def _columns(tmp_path) -> list[str]:
    return [c.strip('"') for c in (tmp_path / "out.csv").read_text().splitlines()[0].split(",")]


def test_broad_processes_with_a_placement_and_says_what_it_needs(tmp_path, capsys):
    """BROAD's hand-held IMU: its default name 'imu' is refused with the way past it; named
    'pelvis' it gives its orientation, and the summary says what other sensors would add."""
    from jaxmocap.io.datasets import broad

    path = shared_data("broad", "data_hdf5", "02_undisturbed_slow_rotation_B.hdf5")
    raw = _excerpt(broad.read_trial(path), 4.0)
    write_trial(raw, tmp_path / "imu.csv")
    assert main(["process", str(tmp_path / "imu.csv"), "--out", str(tmp_path / "x.csv")]) == 2
    err = capsys.readouterr().err
    assert "unknown placement 'imu'" in err and "placement='pelvis'" in err
    trial = broad.read_trial(path, placement="pelvis")
    assert {"pelvis_q", "pelvis_q_valid", "pelvis_m"} <= set(trial.reference)
    s = _process(tmp_path, _excerpt(trial, 4.0), capsys)
    w = _needs_note(s, trial)
    assert "foot_l and/or foot_r" in w
    assert {"pelvis_qw", "pelvis_qz"} <= set(_columns(tmp_path))


def test_gaitmap_feet_process_with_both_sides(tmp_path, capsys):
    from jaxmocap.io.datasets import gaitmap

    trial = gaitmap.read_trial(shared_data("gaitmap-example"))
    s = _process(tmp_path, _excerpt(trial, 12.0), capsys)
    assert s["gait"]["l"]["n_strides"] > 0 and s["gait"]["r"]["n_strides"] > 0
    assert "foot_l_distance_m" in s and "foot_r_distance_m" in s
    assert "foot_l" not in _needs_note(s, trial).split("missing")[1]


def test_imucal_session_processes_with_a_placement(tmp_path, capsys):
    from jaxmocap.io.datasets import imucal

    path = shared_data("imucal-ferraris-calibration", "example_ferraris_session.csv")
    trial = imucal.read_session(path, placement="pelvis")
    assert trial.placements == ("pelvis",) and "pelvis" in trial.meta["sensors"]
    s = _process(tmp_path, _excerpt(trial, 8.0), capsys)
    assert "foot_l and/or foot_r" in _needs_note(s, trial)


def test_ipol_pelvis_and_feet_process(tmp_path, capsys):
    from jaxmocap.io.datasets import ipol

    trial = ipol.read_trial("1-1", folder=shared_data("ipol-gait-voisard2023"))
    s = _process(tmp_path, _excerpt(trial, 10.0), capsys)
    assert s["gait"]["l"] is not None and s["gait"]["r"] is not None
    w = _needs_note(s, trial)
    assert "'thigh_l'" in w and "'pelvis'" not in w.split("missing")[1]


def test_kiel_seven_sensors_give_every_output(tmp_path, capsys):
    from jaxmocap.io.datasets import kiel

    trial = kiel.read_trial(shared_data("kiel-keepcontrol"))
    s = _process(tmp_path, _excerpt(trial, 8.0), capsys)
    assert not [w for w in s["warnings"] if "no joint angles" in w]
    cols = _columns(tmp_path)
    assert {"knee_l_flexion_deg", "hip_r_flexion_deg", "pelvis_x_m", "contact_l"} <= set(cols)
    assert s["gait"]["l"]["n_strides"] > 0 and s["distance_m"] > 3.0


def test_pyshoe_right_foot_processes(tmp_path, capsys):
    from jaxmocap.io.datasets import pyshoe

    trial = pyshoe.read_trial(pyshoe.list_trials(shared_data("pyshoe-vicon"))[0])
    s = _process(tmp_path, _excerpt(trial, 10.0), capsys)
    assert s["gait"]["l"] is None and s["gait"]["r"]["n_strides"] > 0
    assert "foot_r_distance_m" in s
    _needs_note(s, trial)


def test_sunsided_log_processes_with_a_placement(tmp_path, capsys):
    from jaxmocap.io.datasets import sunsided

    folder = shared_data("mpu6050-hmc5883l-sunsided", "set-2", "full-sphere")
    trial = sunsided.read_log(folder, placement="pelvis")
    assert trial.sensors["pelvis"].mag is not None
    s = _process(tmp_path, _excerpt(trial, 8.0), capsys)
    assert "foot_l and/or foot_r" in _needs_note(s, trial)
    assert "pelvis_qw" in _columns(tmp_path)


def test_skkinematics_single_units_process(tmp_path, capsys):
    """The scikit-kinematics sample files: an Xsens unit named as a shank, and the foot IMU of
    the C3D file (contact of that foot, the other unknown)."""
    from jaxmocap.io.datasets import skkinematics

    folder = shared_data("scikit-kinematics-sensor-samples")
    trial = skkinematics.read_xsens(folder / "data_xsens.txt", placement="shank_l")
    s = _process(tmp_path, _excerpt(trial, 10.0), capsys)
    assert "'thigh_l'" in _needs_note(s, trial)
    c3d = skkinematics.read_c3d_imu(folder / "LeftFoot-marche01.c3d")
    assert c3d.placements == ("foot_l",)
    s = _process(tmp_path, _excerpt(c3d, 8.0), capsys)
    assert s["gait"]["r"] is None and "foot_l_distance_m" in s
    assert any("contact of the other foot is unknown" in w for w in s["warnings"])
