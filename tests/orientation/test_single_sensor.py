"""Trials with fewer than seven sensors through ``process``: a lone sensor keeps its own frame,
the orientation presets, and sidecar segment lengths completed from anthropometric ratios."""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from jaxmocap import Trial
from jaxmocap.conventions import PLACEMENTS
from jaxmocap.io import read_trial_with_report, write_trial
from jaxmocap.orientation import (
    ORIENTATION_PRESETS,
    AlignmentConfig,
    SmootherConfig,
    VqfConfig,
    orientation_preset,
)
from jaxmocap.pipeline import ProcessConfig, _orientation_config, process

RATE = 50.0
T = 400  # 8 s


def _imu(seed: int, tilt_deg: float = 20.0) -> dict:
    """A sensor held still for 1.5 s with a tilted mounting, then turned about (smooth random
    rates), in the ENU world with a field of (0, 20, -40) µT; small noise."""
    rng = np.random.default_rng(seed)
    t = np.arange(T) / RATE
    w = np.zeros((T, 3))
    for j in range(3):
        w[:, j] = 1.2 * np.sin(2 * np.pi * 0.4 * t + rng.uniform(0, 2 * np.pi))
    w[t < 1.5] = 0.0
    rot = [Rotation.from_rotvec(np.deg2rad([tilt_deg, 0.0, 30.0]))]
    for i in range(1, T):
        rot.append(rot[-1] * Rotation.from_rotvec(w[i] / RATE))
    r = Rotation.concatenate(rot)
    acc = r.inv().apply(np.tile([0.0, 0.0, 9.81], (T, 1))) + rng.normal(0, 0.03, (T, 3))
    gyr = w + rng.normal(0, 0.003, (T, 3))
    mag = r.inv().apply(np.tile([0.0, 20.0, -40.0], (T, 1))) + rng.normal(0, 0.2, (T, 3))
    return {"acc": acc, "gyr": gyr, "mag": mag}


def _trial(placements, meta=None) -> Trial:
    sensors = {p: _imu(i) for i, p in enumerate(placements)}
    meta = {"sampling_rate_hz": RATE, **(meta or {})}
    return Trial.from_arrays(np.arange(T) / RATE, sensors, meta=meta)


def _same_rotation(a, b, atol=1e-9):
    a, b = np.asarray(a), np.asarray(b)
    d = np.abs(np.sum(a * b, axis=-1))
    np.testing.assert_allclose(d, 1.0, atol=atol)


def test_single_sensor_keeps_its_own_frame_by_default():
    tr = _trial(("thigh_l",))
    r = process(tr, ProcessConfig(orientation="vqf"))
    assert r.placements == ("thigh_l",) and r.q_world_segment.shape == (T, 1, 4)
    _same_rotation(r.q_world_segment, r.q_world_sensor)
    assert r.joint_angles_deg is None and r.pelvis_m is None
    # an explicit alignment is still honoured: the standing one makes the tilted sensor's
    # segment z vertical at standing (so the segment is no longer the sensor)
    s = process(tr, ProcessConfig(orientation="vqf", alignment=AlignmentConfig(method="standing")))
    np.testing.assert_allclose(s.q_world_sensor, r.q_world_sensor)
    z = Rotation.from_quat(s.q_world_segment[:50, 0][:, [1, 2, 3, 0]]).apply([0.0, 0.0, 1.0])
    np.testing.assert_allclose(z[:, 2], 1.0, atol=2e-3)
    d = np.abs(np.sum(s.q_world_segment * s.q_world_sensor, axis=-1))
    assert np.all(d < np.cos(np.deg2rad(15.0) / 2))  # the 20° mounting tilt removed
    none = process(tr, ProcessConfig(orientation="vqf", alignment=AlignmentConfig(method="none")))
    np.testing.assert_allclose(none.q_world_segment, r.q_world_segment)


def test_auto_choices_by_sensor_count():
    cfg = ProcessConfig()
    assert cfg.orientation == "auto" and cfg.alignment.method == "auto"
    assert isinstance(_orientation_config(cfg, 1), SmootherConfig)
    for n in (2, 3, 7):
        assert isinstance(_orientation_config(cfg, n), VqfConfig)
    explicit = VqfConfig(tau_mag=25.0)
    assert _orientation_config(ProcessConfig(orientation=explicit), 1) is explicit


def test_unknown_preset_refused_naming_the_valid_ones():
    with pytest.raises(ValueError, match="vqf, vqf_tuned, smoother"):
        orientation_preset("madgwick")
    with pytest.raises(ValueError, match=r"ProcessConfig.orientation.*vqf, vqf_tuned, smoother"):
        ProcessConfig(orientation="kalman")
    with pytest.raises(ValueError, match="AlignmentConfig.method"):
        AlignmentConfig(method="best")


def test_presets_are_what_they_say():
    assert ORIENTATION_PRESETS == ("vqf", "vqf_tuned", "smoother")
    assert orientation_preset("vqf") == VqfConfig()
    tuned = orientation_preset("vqf_tuned")
    assert float(tuned.tau_mag) == 25.0 and tuned.correction_every == 4
    assert isinstance(orientation_preset("smoother"), SmootherConfig)


@pytest.mark.slow
@pytest.mark.parametrize("name", ORIENTATION_PRESETS)
def test_every_preset_runs_through_process_on_two_sensors(name):
    """Each preset on a short (T, P = 2) trial: unit quaternions close to the truth's tilt
    (the smoother runs per sensor)."""
    tr = _trial(("thigh_l", "shank_l"))
    r = process(tr, ProcessConfig(orientation=name))
    assert r.q_world_sensor.shape == (T, 2, 4)
    np.testing.assert_allclose(np.linalg.norm(r.q_world_sensor, axis=-1), 1.0, atol=1e-9)
    _same_rotation(r.q_world_segment, r.q_world_sensor)
    for k in range(2):
        # gravity direction in the sensor frame against the accelerometer at rest
        z = Rotation.from_quat(r.q_world_sensor[:60, k][:, [1, 2, 3, 0]]).inv().apply([0, 0, 1])
        a = tr.sensors[r.placements[k]].acc[:60]
        a = np.asarray(a) / np.linalg.norm(np.asarray(a), axis=1, keepdims=True)
        assert np.rad2deg(np.arccos(np.clip(np.sum(z * a, 1), -1, 1))).mean() < 3.0


@pytest.mark.slow
def test_single_sensor_default_runs_the_smoother():
    tr = _trial(("pelvis",))
    r = process(tr)
    _same_rotation(r.q_world_segment, r.q_world_sensor)
    vqf = process(tr, ProcessConfig(orientation="vqf"))
    # the smoother starts from VqfConfig() and changes it
    assert not np.allclose(r.q_world_sensor, vqf.q_world_sensor)


@pytest.mark.slow
def test_sidecar_segment_subset_round_trip_through_file_and_process(tmp_path):
    """A lab sidecar with thigh, shank and hip width only (no height): read with a report
    naming what was filled, and the same note in the result's warnings and summary."""
    lab = {"thigh_m": 0.45, "shank_m": 0.43, "pelvis_width_m": 0.25}
    tr = _trial(PLACEMENTS, {"subject": {"id": "s1", "segment_lengths_m": lab}})
    path = tmp_path / "lab.csv"
    write_trial(tr, path)
    assert json.loads((tmp_path / "lab.json").read_text())["subject"]["segment_lengths_m"] == lab
    back, report = read_trial_with_report(path)
    (issue,) = report.of_kind("segment_lengths")
    assert "foot_m, heel_m, ankle_height_m filled from anthropometric ratios" in issue.message
    assert "estimated from" in issue.message and issue.file.endswith("lab.json")
    r = process(back, ProcessConfig(orientation="vqf"))
    notes = [w for w in r.warnings if w.startswith("segment_lengths_m:")]
    assert len(notes) == 1 and "foot_m, heel_m, ankle_height_m filled" in notes[0]
    assert notes[0] in r.summary["warnings"]
    # an implausible given value is refused when the file is read, by name
    (tmp_path / "lab.json").write_text(
        json.dumps({"subject": {"segment_lengths_m": {"thigh": 0.45, "shank": 0.05}}})
    )
    with pytest.raises(ValueError, match=r"lab\.json: subject\.segment_lengths_m\.shank_m"):
        read_trial_with_report(path)


def test_no_mag_reaches_the_filter_auto_picks():
    """``--no-mag`` (``ProcessConfig(use_mag=False)``) makes the filter that ``"auto"`` picks
    6-axis: the smoother for one sensor, VQF for seven (it used to turn a lone sensor's
    smoother into VQF)."""
    from jaxmocap._commands.process import config_from_argv
    from jaxmocap.orientation import SmootherConfig, VqfConfig
    from jaxmocap.pipeline import _orientation_config

    cfg = config_from_argv(["x.csv", "--no-mag"])
    one, seven = _orientation_config(cfg, 1), _orientation_config(cfg, 7)
    assert isinstance(one, SmootherConfig) and not one.use_mag
    assert isinstance(seven, VqfConfig) and not seven.use_mag
    assert _orientation_config(config_from_argv(["x.csv"]), 1).use_mag
