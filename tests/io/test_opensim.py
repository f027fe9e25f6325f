"""OpenSim files: OpenSense .sto orientation tables and .mot joint angles."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from jaxmocap.io.opensim import (
    OPENSIM_IMU_NAMES,
    PLACEMENT_FROM_OPENSIM,
    Q_OPENSIM_FROM_ENU,
    RAJAGOPAL_COORDINATES,
    OpenSimFormatError,
    read_mot,
    read_sto,
    write_mot,
    write_sto,
)

# A hand-written table in the documented OpenSense layout (as in its Xsens example files:
# DataRate with 6 decimals, a 4.x version string, tab-separated, w,x,y,z cells of ~6 digits).
OPENSENSE_STO = (
    "DataRate=100.000000\n"
    "DataType=Quaternion\n"
    "version=3\n"
    "OpenSimVersion=4.1\n"
    "endheader\n"
    "time\tpelvis_imu\ttorso_imu\tfemur_r_imu\ttibia_r_imu\tcalcn_r_imu\n"
    "0\t0.999487,-0.00920686,0.0288926,0.00994686\t1,0,0,0\t0.707107,0.707107,0,0"
    "\t0.5,0.5,0.5,0.5\t0,0,0,1\n"
    "0.01\t0.999481,-0.00923339,0.0290869,0.00982197\t1,0,0,0\t0.707107,0.707107,0,0"
    "\t0.5,0.5,0.5,0.5\t0,0,0,1\n"
)


def _random_quats(n, seed):
    return Rotation.random(n, random_state=seed).as_quat(scalar_first=True)


def test_names_mapping_covers_placements():
    assert OPENSIM_IMU_NAMES["thigh_l"] == "femur_l_imu"
    assert OPENSIM_IMU_NAMES["shank_r"] == "tibia_r_imu"
    assert OPENSIM_IMU_NAMES["foot_l"] == "calcn_l_imu"
    assert PLACEMENT_FROM_OPENSIM["pelvis_imu"] == "pelvis"
    assert len(PLACEMENT_FROM_OPENSIM) == 7


def test_default_world_rotation_is_enu_to_y_up():
    r = Rotation.from_quat(Q_OPENSIM_FROM_ENU, scalar_first=True)
    np.testing.assert_allclose(r.apply([0, 0, 1]), [0, 1, 0], atol=1e-15)  # up -> +Y
    np.testing.assert_allclose(r.apply([1, 0, 0]), [1, 0, 0], atol=1e-15)  # east -> +X
    np.testing.assert_allclose(r.apply([0, 1, 0]), [0, 0, -1], atol=1e-15)  # north -> -Z
    # same as OpenSense's sensor_to_opensim_rotations = -pi/2 0 0 (space-fixed XYZ)
    ref = Rotation.from_euler("XYZ", [-np.pi / 2, 0, 0])
    assert (r.inv() * ref).magnitude() < 1e-12


def test_read_handwritten_opensense_file(tmp_path):
    p = tmp_path / "orientations.sto"
    p.write_text(OPENSENSE_STO)
    tab = read_sto(p, world_rotation=(1, 0, 0, 0))
    np.testing.assert_array_equal(tab.time_s, [0.0, 0.01])
    assert list(tab.q_world_sensor) == ["pelvis", "torso_imu", "thigh_r", "shank_r", "foot_r"]
    q = tab.q_world_sensor["pelvis"]
    raw = np.array([0.999487, -0.00920686, 0.0288926, 0.00994686])
    np.testing.assert_allclose(q[0], raw / np.linalg.norm(raw), rtol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, rtol=1e-14)
    assert tab.header["DataRate"] == "100.000000" and tab.header["OpenSimVersion"] == "4.1"
    # default world rotation: OpenSim ground -> ENU, checked against SciPy
    enu = read_sto(p).q_world_sensor["thigh_r"][0]
    want = (
        Rotation.from_quat(Q_OPENSIM_FROM_ENU, scalar_first=True).inv()
        * Rotation.from_quat([0.707107, 0.707107, 0, 0], scalar_first=True)
    ).as_quat(scalar_first=True)
    assert abs(abs(np.dot(enu, want)) - 1.0) < 1e-12
    # placements=False keeps the OpenSim names
    assert "femur_r_imu" in read_sto(p, placements=False).q_world_sensor


def test_sto_round_trip_exact_with_world_rotation(tmp_path):
    n = 50
    t = np.arange(n) / 60.0
    q = {
        "pelvis": _random_quats(n, 1),
        "foot_l": _random_quats(n, 2),
        "torso_imu": _random_quats(n, 3),
    }
    p = write_sto(tmp_path / "o.sto", t, q)
    lines = p.read_text().splitlines()
    assert lines[:5] == [
        "DataRate=60.000000",
        "DataType=Quaternion",
        "version=3",
        "OpenSimVersion=4.5",
        "endheader",
    ]
    assert lines[5].split("\t") == ["time", "pelvis_imu", "calcn_l_imu", "torso_imu"]
    cells = lines[6].split("\t")
    assert len(cells) == 4 and all(len(c.split(",")) == 4 for c in cells[1:])
    # the file holds q_opensim_sensor = q_opensim_world * q_world_sensor
    stored = np.array([float(v) for v in cells[1].split(",")])
    want = (
        Rotation.from_quat(Q_OPENSIM_FROM_ENU, scalar_first=True)
        * Rotation.from_quat(q["pelvis"][0], scalar_first=True)
    ).as_quat(scalar_first=True)
    assert abs(abs(stored @ want) - 1.0) < 1e-14
    back = read_sto(p)
    np.testing.assert_array_equal(back.time_s, t)
    for k in q:
        np.testing.assert_allclose(back.q_world_sensor[k], q[k], atol=1e-15)


def test_sto_identity_world_is_exact(tmp_path):
    t = np.arange(5) * 0.01
    q = {"shank_l": _random_quats(5, 4)}
    p = write_sto(tmp_path / "i.sto", t, q, world_rotation=(1, 0, 0, 0), data_rate_hz=100)
    back = read_sto(p, world_rotation=(1, 0, 0, 0))
    np.testing.assert_array_equal(back.q_world_sensor["shank_l"], q["shank_l"])


@pytest.mark.parametrize(
    "mutate,needles",
    [
        (lambda s: s.replace("endheader\n", ""), ["endheader"]),
        (lambda s: s.replace("DataType=Quaternion", "DataType=Vec3"), ["DataType=Vec3"]),
        (lambda s: s.replace("time\t", "t\t"), ["'t'", "expected 'time'"]),
        (
            lambda s: s.replace(
                "\t1,0,0,0\t0.707107,0.707107,0,0\t0.5,0.5,0.5,0.5\t0,0,0,1\n0.01",
                "\t1,0,0\t0.707107,0.707107,0,0\t0.5,0.5,0.5,0.5\t0,0,0,1\n0.01",
            ),
            ["'torso_imu'", "row 0", "line 7", "3 comma-separated"],
        ),
        (
            lambda s: s.replace("0.999481", "O.999481"),
            ["'pelvis_imu'", "row 1", "line 8", "'O.999481'"],
        ),
        (lambda s: s.replace("0.01\t", "0\t"), ["'time'", "rows 0->1"]),
        (lambda s: s.replace("\t0,0,0,1\n0.01", "\n0.01"), ["row 0", "5 tab-separated"]),
        (lambda s: s.replace("1,0,0,0", "2,0,0,0"), ["'torso_imu'", "row 0", "unit"]),
    ],
)
def test_sto_errors_name_column_and_row(tmp_path, mutate, needles):
    p = tmp_path / "bad.sto"
    p.write_text(mutate(OPENSENSE_STO))
    with pytest.raises(OpenSimFormatError) as info:
        read_sto(p)
    msg = str(info.value)
    assert str(p) in msg
    for n in needles:
        assert n in msg, (n, msg)


def test_write_sto_rejects_bad_input(tmp_path):
    t = np.arange(3) * 0.01
    q = _random_quats(3, 0)
    with pytest.raises(ValueError, match="shape"):
        write_sto(tmp_path / "x.sto", t, {"pelvis": q[:2]})
    bad = q.copy()
    bad[1] = np.nan
    with pytest.raises(ValueError, match="'pelvis' row 1"):
        write_sto(tmp_path / "x.sto", t, {"pelvis": bad})
    with pytest.raises(ValueError, match="increasing"):
        write_sto(tmp_path / "x.sto", t[::-1], {"pelvis": q})
    with pytest.raises(ValueError, match="world_rotation"):
        write_sto(tmp_path / "x.sto", t, {"pelvis": q}, world_rotation=(2, 0, 0, 0))
    with pytest.raises(ValueError, match="pelvis_imu"):
        write_sto(tmp_path / "x.sto", t, {"pelvis": q, "pelvis_imu": q})


def test_mot_header_and_round_trip(tmp_path):
    n = 30
    t = np.arange(n) / 100.0
    rng = np.random.default_rng(0)
    angles = {
        "hip_l_flexion_deg": rng.normal(size=n) * 20,
        "knee_l_flexion_deg": rng.normal(size=n),
    }
    p = write_mot(tmp_path / "ik.mot", t, angles)
    lines = p.read_text().splitlines()
    assert lines[:6] == [
        "ik",
        "version=1",
        f"nRows={n}",
        "nColumns=3",
        "inDegrees=yes",
        "endheader",
    ]
    assert lines[6] == "time\thip_l_flexion_deg\tknee_l_flexion_deg"
    tab = read_mot(p)
    assert tab.in_degrees and tab.name == "ik"
    np.testing.assert_array_equal(tab.time_s, t)
    for k, v in angles.items():
        np.testing.assert_array_equal(tab.columns[k], v)
    # radians and renaming to the Rajagopal coordinates
    p2 = write_mot(
        tmp_path / "rad.mot",
        t,
        angles,
        in_degrees=False,
        column_names=RAJAGOPAL_COORDINATES,
        name="Coordinates",
    )
    tab2 = read_mot(p2)
    assert not tab2.in_degrees and tab2.name == "Coordinates"
    assert list(tab2.columns) == ["hip_flexion_l", "knee_angle_l"]
    np.testing.assert_allclose(
        np.rad2deg(tab2.columns["hip_flexion_l"]), angles["hip_l_flexion_deg"], rtol=1e-15
    )


def test_mot_reads_opensim_style_header(tmp_path):
    text = (
        "Coordinates\nversion=1\nnRows=2\nnColumns=3\ninDegrees=yes\n\n"
        "Units are S.I. units (second, meters, Newtons, ...)\n"
        "If the header above contains a line with 'inDegrees', this indicates whether rotational"
        " values are in degrees (yes) or radians (no).\n\nendheader\n"
        "time\thip_flexion_r\tknee_angle_r\n"
        "      0.00000000\t     10.5\t     -3.25\n"
        "      0.01000000\t     11.0\t     -3.5\n"
    )
    p = tmp_path / "os.mot"
    p.write_text(text)
    tab = read_mot(p)
    np.testing.assert_array_equal(tab.columns["knee_angle_r"], [-3.25, -3.5])
    p.write_text(text.replace("nRows=2", "nRows=3"))
    with pytest.raises(OpenSimFormatError, match="nRows=3"):
        read_mot(p)


def test_write_mot_rejects_bad_input(tmp_path):
    t = np.arange(3) * 0.01
    with pytest.raises(ValueError, match="'a'"):
        write_mot(tmp_path / "x.mot", t, {"a": np.zeros(2)})
    with pytest.raises(ValueError, match="unique"):
        write_mot(tmp_path / "x.mot", t, {"time": np.zeros(3)})


@settings(max_examples=20, deadline=None)
@given(n=st.integers(1, 8), k=st.integers(1, 4), seed=st.integers(0, 2**16))
def test_hypothesis_sto_round_trip(n, k, seed):
    import tempfile
    from pathlib import Path

    rng = np.random.default_rng(seed)
    t = np.cumsum(rng.uniform(0.001, 0.1, n))
    names = list(OPENSIM_IMU_NAMES)[:k]
    q = {p: _random_quats(n, seed + i) for i, p in enumerate(names)}
    with tempfile.TemporaryDirectory() as d:
        back = read_sto(write_sto(Path(d) / "h.sto", t, q))
    np.testing.assert_array_equal(back.time_s, t)
    assert list(back.q_world_sensor) == names
    for p in names:
        np.testing.assert_allclose(back.q_world_sensor[p], q[p], atol=2e-16 * 8)
