"""Reader error paths on small synthetic files (no shared data needed): file, row, column named."""

from __future__ import annotations

import json
import math

import h5py
import numpy as np
import pytest

from jaxmocap.io.datasets import imucal, sunsided


def _cont(tmp_path, rows=None, header="n_samples,gyr_x,gyr_y,gyr_z,acc_x,acc_y,acc_z"):
    p = tmp_path / "sess.csv"
    rows = rows or [f"{i},0.0,0.0,57.29577951308232,0,0,9.81" for i in range(20)]
    p.write_text(header + "\n" + "\n".join(rows) + "\n")
    return p


def test_imucal_continuous_units_and_sections(tmp_path):
    p = _cont(tmp_path)
    (tmp_path / "sess_list.json").write_text(json.dumps({"x_p": {"start": 2, "end": 5}}))
    t = imucal.read_session(p)
    np.testing.assert_allclose(t.sensors["imu"].gyr[0], [0, 0, 1.0])  # deg/s -> rad/s
    assert t.meta["sections"] == {"x_p": [2, 5]} and t.sampling_rate_hz == 102.4
    t2 = imucal.read_session(p, sections={"z_rot": [0, 20]}, sampling_rate_hz=50.0)
    assert t2.meta["sections"] == {"z_rot": [0, 20]} and t2.sampling_rate_hz == 50.0
    np.testing.assert_allclose(t2.time_s[1], 1 / 50.0)


@pytest.mark.parametrize(
    "sections,match",
    [
        ({"q_p": [0, 2]}, "section 'q_p': unknown"),
        ({"x_p": [5, 40]}, r"section 'x_p': range \[5, 40\) outside"),
        ({"x_p": {"start": 1}}, "needs 'start' and 'end'"),
    ],
)
def test_imucal_bad_sections(tmp_path, sections, match):
    with pytest.raises(ValueError, match=match):
        imucal.read_session(_cont(tmp_path), sections=sections)


def test_imucal_bad_cells_and_headers(tmp_path):
    rows = [f"{i},0,0,0,0,0,9.81" for i in range(5)]
    rows[3] = "3,0,abc,0,0,0,9.81"
    with pytest.raises(ValueError, match=r"sess.csv: row 5, column 'gyr_y': not a number"):
        imucal.read_session(_cont(tmp_path, rows))
    rows[3] = "3,0,0,0,0,nan,9.81"
    with pytest.raises(ValueError, match=r"row 5, column 'acc_y': non-finite"):
        imucal.read_session(_cont(tmp_path, rows))
    rows[3] = "1,0,0,0,0,0,9.81"
    with pytest.raises(ValueError, match="'n_samples': not strictly increasing"):
        imucal.read_session(_cont(tmp_path, rows))
    with pytest.raises(ValueError, match="expected columns"):
        imucal.read_session(_cont(tmp_path, header="t,a,b"))


def test_imucal_annotated_layout(tmp_path):
    p = tmp_path / "ann.csv"
    lines = ["part,samples,acc_x,acc_y,acc_z,gyr_x,gyr_y,gyr_z"]
    lines += [f"x_a,{i},1,2,3,4,5,6" for i in range(3, 6)] + [
        f"x_p,{i},1,2,3,4,5,6" for i in range(3)
    ]
    p.write_text("\n".join(lines) + "\n")
    t = imucal.read_session(p)
    assert t.meta["sections"] == {"x_p": [0, 3], "x_a": [3, 6]}
    assert t.meta["units"] == {"acc": "a.u.", "gyr": "a.u."}
    p.write_text("\n".join([*lines, "y_q,9,1,2,3,4,5,6"]) + "\n")
    with pytest.raises(ValueError, match=r"ann.csv: row 8, column 'part': unknown section 'y_q'"):
        imucal.read_session(p)
    p.write_text("\n".join([*lines, "x_p,9,1,2,3,4,5,6"]) + "\n")
    with pytest.raises(ValueError, match="'x_p' is not contiguous"):
        imucal.read_session(p)


def test_imucal_read_expected_errors(tmp_path):
    p = tmp_path / "cal.json"
    good = {k: np.eye(3).tolist() for k in ("K_a", "R_a", "K_g", "R_g", "K_ga")}
    good |= {"b_a": [0, 0, 0], "b_g": [0, 0, 0], "gyr_unit": "deg/s"}
    p.write_text(json.dumps(good))
    r = imucal.read_expected(p)
    np.testing.assert_allclose(r.K_g, np.eye(3) * 180 / math.pi)
    p.write_text(json.dumps({**good, "b_g": [0, 0]}))
    with pytest.raises(ValueError, match=r"cal.json: key 'b_g': expected shape \(3,\)"):
        imucal.read_expected(p)
    p.write_text(json.dumps({k: v for k, v in good.items() if k != "R_a"}))
    with pytest.raises(ValueError, match="key 'R_a': missing"):
        imucal.read_expected(p)
    p.write_text(json.dumps({**good, "cal_type": "Ellipsoid"}))
    with pytest.raises(ValueError, match="key 'cal_type'"):
        imucal.read_expected(p)


def _mat(folder, name, key, a):
    with h5py.File(folder / name, "w") as f:
        f[key] = a


def _log(folder, n=200, m=150):
    folder.mkdir(parents=True, exist_ok=True)
    t = np.linspace(0, 2, n)
    tm = np.linspace(0, 2, m)
    acc = np.stack([t, np.zeros(n), np.zeros(n), -np.ones(n)])  # z up reads -1 g (gravity dir.)
    gyr = np.stack([t, np.full(n, 10.0), np.full(n, 20.0), np.full(n, 30.0)])
    mag = np.stack([tm, np.full(m, 0.2), np.full(m, 0.0), np.full(m, -0.4)])
    _mat(folder, "mpu6050_accelerometer.mat", "accelBuffer", acc)
    _mat(folder, "mpu6050_gyroscope.mat", "gyroBuffer", gyr)
    _mat(folder, "hmc5883l_compass.mat", "compassBuffer", mag)
    _mat(folder, "mpu6050_temperature.mat", "temperatureBuffer", np.stack([t, np.full(n, 25.0)]))
    return folder


def test_sunsided_conversion_on_a_synthetic_log(tmp_path):
    t = sunsided.read_log(_log(tmp_path / "rec"))
    s = t.sensors["imu"]
    np.testing.assert_allclose(s.acc[0], [0, 0, 9.80665])
    np.testing.assert_allclose(s.gyr[0], np.radians([-10.0, -20.0, 30.0]))
    np.testing.assert_allclose(s.mag[0], [20.0, 0.0, -40.0])
    assert t.meta["saturated"] == {"gyr": 0} and t.meta["source"]["recording"] == "rec"
    np.testing.assert_allclose(t.sampling_rate_hz, 199 / 2)
    t2 = sunsided.read_log(tmp_path / "rec", time_base="timestamps")
    np.testing.assert_allclose(t2.time_s[-1], 2.0)
    with pytest.raises(ValueError, match="time_base"):
        sunsided.read_log(tmp_path / "rec", time_base="host")
    tm, mag = sunsided.read_magnetometer(tmp_path / "rec")
    assert mag.shape == (150, 3) and tm.shape == (150,)


def test_sunsided_errors_name_the_file(tmp_path):
    f = _log(tmp_path / "a")
    (f / "hmc5883l_compass.mat").unlink()
    with pytest.raises(ValueError, match=r"hmc5883l_compass.mat: file not found"):
        sunsided.read_log(f)
    f = _log(tmp_path / "b")
    _mat(f, "hmc5883l_compass.mat", "other", np.zeros((4, 5)))
    with pytest.raises(ValueError, match=r"hmc5883l_compass.mat: no dataset 'compassBuffer'"):
        sunsided.read_log(f)
    f = _log(tmp_path / "c")
    _mat(f, "mpu6050_gyroscope.mat", "gyroBuffer", np.zeros((3, 200)))
    with pytest.raises(
        ValueError, match=r"mpu6050_gyroscope.mat: gyroBuffer: expected shape \(4, N\)"
    ):
        sunsided.read_log(f)
    f = _log(tmp_path / "d")
    a = np.stack([np.linspace(0, 2, 200), np.zeros(200), np.zeros(200), -np.ones(200)])
    a[2, 17] = np.nan
    _mat(f, "mpu6050_accelerometer.mat", "accelBuffer", a)
    with pytest.raises(ValueError, match="accelBuffer: non-finite value at sample 17"):
        sunsided.read_log(f)
    a[2, 17] = 0.0
    a[0, 50] = -1.0
    _mat(f, "mpu6050_accelerometer.mat", "accelBuffer", a)
    with pytest.raises(ValueError, match="accelBuffer: time decreases at sample 50"):
        sunsided.read_log(f)
    f = _log(tmp_path / "e")
    g = np.stack([np.linspace(0, 2.1, 200), np.zeros(200), np.zeros(200), np.zeros(200)])
    _mat(f, "mpu6050_gyroscope.mat", "gyroBuffer", g)
    with pytest.raises(ValueError, match="accelerometer and gyroscope time stamps differ"):
        sunsided.read_log(f)
