"""Calibration on the real shared datasets (skipped where ../shared/data is absent)."""

from __future__ import annotations

import math

import jax.numpy as jnp
import numpy as np
import optimistix as optx
import pytest
from conftest import shared_data

from jaxmocap import calibrate as cal
from jaxmocap.io.datasets import imucal, sunsided

pytestmark = pytest.mark.data

IMUCAL = "imucal-ferraris-calibration"
SUN = ("mpu6050-hmc5883l-sunsided", "set-2")


def test_imucal_annotated_session_matches_expected_result():
    trial = imucal.read_session(shared_data(IMUCAL, "annotated_session.csv"))
    assert trial.n_samples == 9414 and trial.meta["units"] == {"acc": "a.u.", "gyr": "a.u."}
    # imucal's defaults: g = 9.81, clockwise turns (expected angle -360 deg)
    got = cal.ferraris_from_trial(trial, gravity_m_s2=9.81, expected_angle_rad=-2 * math.pi)
    exp = imucal.read_expected(
        shared_data(IMUCAL, "reference_results", "example_cal_from_annotated_session.json")
    )
    for k in ("K_a", "R_a", "b_a", "K_g", "R_g", "K_ga", "b_g"):
        a, b = np.asarray(getattr(got, k)), np.asarray(getattr(exp, k))
        np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-12 * np.max(np.abs(b)), err_msg=k)
    assert got.acc_input_unit == exp.acc_input_unit == "a.u."


def test_imucal_continuous_session_calibrates_to_gravity_and_full_turns():
    path = shared_data(IMUCAL, "example_ferraris_session.csv")
    trial = imucal.read_session(path)
    assert trial.n_samples == 10376 and trial.sampling_rate_hz == 102.4
    assert set(trial.meta["sections"]) == set(cal.FERRARIS_SECTIONS)
    res = cal.ferraris_from_trial(trial, expected_angle_rad=-2 * math.pi)
    labels = cal.section_labels(trial.n_samples, trial.meta["sections"])
    s = trial.sensors["imu"]
    q = cal.ferraris_quality(res, s.acc, s.gyr, labels, 102.4, expected_angle_rad=-2 * math.pi)
    assert q["gravity_norm_rms_m_s2"] < 0.05
    assert q["rotation_angle_error_deg"] < 1e-9  # the turns define the scale exactly
    assert q["g_sensitivity_max_abs_over_se"] > 0
    # the sensor is already in SI: the model is near identity (rad/s and m/s^2)
    np.testing.assert_allclose(np.abs(np.diag(res.R_a)), 1.0, atol=0.01)
    np.testing.assert_allclose(np.abs(np.diag(np.asarray(res.K_g))), 1.0, atol=0.1)
    # the accelerometer-only fallback finds the six poses by itself and agrees
    auto = cal.six_pose_labels(s.gyr, s.acc, 102.4, min_duration_s=2.0)
    a6 = cal.acc_six_pose(s.acc, auto)
    np.testing.assert_allclose(a6.matrix, res.acc_calibration().matrix, atol=5e-3)
    np.testing.assert_allclose(a6.bias, res.b_a, atol=0.02)


def test_read_expected_legacy_format():
    r = imucal.read_expected(shared_data(IMUCAL, "legacy_calibration_pre_2.0.json"))
    np.testing.assert_allclose(r.K_g[0, 0], 16.84151216420952 * 180 / math.pi)
    assert r.acc_input_unit == "a.u."


def test_sunsided_static_poses_read_as_specific_force():
    base = shared_data(*SUN)
    up = sunsided.read_log(base / "unmoved-with-x-pointing-forward")
    a = np.asarray(up.sensors["imu"].acc).mean(0)
    assert a[2] > 9.5 and abs(a[0]) < 0.5 and abs(a[1]) < 0.5
    xup = sunsided.read_log(base / "unmoved-with-z-pointing-front-and-x-up")
    assert np.asarray(xup.sensors["imu"].acc).mean(0)[0] > 9.5
    ydown = sunsided.read_log(base / "unmoved-with-z-pointing-front-and-y-down")
    assert np.asarray(ydown.sensors["imu"].acc).mean(0)[1] < -9.5
    assert abs(up.sampling_rate_hz - 99.0) < 2.0
    assert up.reference["temperature_c"].shape == (up.n_samples,)


def test_sunsided_gyro_axes_are_kinematically_consistent():
    """d f / dt = f x w for specific force f of a rotating sensor: fit per-axis gains."""
    trial = sunsided.read_log(shared_data(*SUN, "full-sphere"))
    s = trial.sensors["imu"]
    t = np.asarray(trial.time_s)
    still = cal.detect_still(s.gyr, s.acc, trial.sampling_rate_hz)
    w = np.asarray(s.gyr) - np.asarray(cal.gyro_bias(s.gyr, still).bias)
    k = np.ones(9) / 9
    f = np.stack([np.convolve(np.asarray(s.acc)[:, i], k, "same") for i in range(3)], 1)
    w = np.stack([np.convolve(w[:, i], k, "same") for i in range(3)], 1)
    dfdt = np.gradient(f, t, axis=0)[20:-20]
    f, w = f[20:-20], w[20:-20]
    cols = [np.cross(f, np.eye(3)[j] * w[:, j : j + 1]).ravel() for j in range(3)]
    gains = np.linalg.lstsq(np.stack(cols, 1), dfdt.ravel(), rcond=None)[0]
    np.testing.assert_allclose(gains, 1.0, atol=0.15)


def test_sunsided_full_sphere_magnetometer_fit():
    path = shared_data(*SUN, "full-sphere")
    _, mag = sunsided.read_magnetometer(path)
    before = cal.field_norm_spread(mag)
    fit = cal.fit_magnetometer(mag)
    assert fit.result == optx.RESULTS.successful
    after = cal.field_norm_spread(cal.apply_mag(fit.calibration, mag))
    assert before["norm_rel_std"] > 0.1 and after["norm_rel_std"] < 0.006
    assert after["norm_range"] < 0.1 * before["norm_range"]
    assert 40.0 < float(fit.calibration.field_ut) < 65.0  # µT, plausible Earth field
    q = cal.magnetometer_quality(fit, mag)
    assert q["mag_converged"] and q["mag_norm_rel_std_after"] == after["norm_rel_std"]
    # dip: the angle between calibrated field and specific force stays put across the sweep
    trial = sunsided.read_log(path)
    m = np.asarray(cal.apply_mag(fit.calibration, trial.sensors["imu"].mag))
    f = np.asarray(trial.sensors["imu"].acc)
    c = np.sum(m * f, 1) / np.linalg.norm(m, axis=1) / np.linalg.norm(f, axis=1)
    ang = np.degrees(np.arccos(np.clip(c, -1, 1)))
    assert np.std(ang) < 5.0 and 140 < np.mean(ang) < 170  # field points down, inclination ~66°


def test_sunsided_still_start_bias_and_record(tmp_path):
    trial = sunsided.read_log(shared_data(*SUN, "unmoved-with-x-pointing-forward"))
    s = trial.sensors["imu"]
    g_cal, q = cal.gyro_bias_from_still_start(s.gyr, s.acc, trial.sampling_rate_hz)
    # SOURCE.md: about +4.5 deg/s on the logged x axis at rest (negated by the axis fix)
    np.testing.assert_allclose(np.degrees(np.asarray(g_cal.bias))[0], -4.5, atol=0.2)
    assert q["still_duration_s"] > 60
    rec = cal.SensorRecord.create("sunsided-mpu6050-hmc5883l", gyr=g_cal, quality=q)
    out = cal.apply_calibration(
        trial, cal.read_records(cal.write_record(tmp_path / "r.toml", rec).parent)
    )
    assert float(jnp.max(jnp.abs(jnp.mean(out.sensors["imu"].gyr, axis=0)))) < 1e-3


def test_shipped_example_records_calibrate_their_session():
    from pathlib import Path

    recs = cal.read_records(Path(__file__).resolve().parents[2] / "calibration" / "sensors")
    assert {"imucal-annotated-session", "imucal-example-session"} <= set(recs)
    trial = imucal.read_session(
        shared_data(IMUCAL, "annotated_session.csv"), sensor_id="imucal-annotated-session"
    )
    out = cal.apply_calibration(trial, recs)
    assert out.meta["units"]["imu"] == {"acc": "m/s^2", "gyr": "rad/s", "mag": "uT"}
    lab = cal.section_labels(trial.n_samples, trial.meta["sections"])
    a = np.asarray(out.sensors["imu"].acc)
    np.testing.assert_allclose(np.linalg.norm(a[lab == 4], axis=1).mean(), 9.81, atol=0.05)
    # z_rot turns counter-clockwise: +2 pi about +z after calibration
    w = np.asarray(out.sensors["imu"].gyr)
    np.testing.assert_allclose(w[lab == 8, 2].sum() / 204.8, 2 * math.pi, rtol=1e-9)
