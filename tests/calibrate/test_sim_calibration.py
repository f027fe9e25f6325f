"""Simulated calibration sessions (jaxmocap.sim.simulate_calibration) and their fits."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("mujoco")

from jaxmocap import (  # noqa: E402
    calibrate,
    default_skeleton,
)
from jaxmocap.rotations import (  # noqa: E402
    quat_conj,
    quat_mul,
    quat_rotate,
    quat_to_axis_angle,
)
from jaxmocap.sim import (  # noqa: E402
    GaitParams,
    ferraris_motion,
    sensor_model,
    simulate_calibration,
    simulate_walk,
    straight,
)

SEED = 3


def _walk_and_records():
    sk = default_skeleton(1.75)
    # the floor's dipoles off: this test is about the unit, not the building
    model = sensor_model("mpu6050").without("mag_disturbance")
    walk = simulate_walk(sk, GaitParams(seed=SEED), straight(6.0), model, 100.0, SEED)
    rec, sess = simulate_calibration(
        sk, walk.meta["sensor_to_segment"], "mpu6050", 100.0, SEED, placements=("foot_l",)
    )
    return sk, walk, rec, sess


def test_ferraris_motion_poses_the_sensor():
    """The prescribed segment motion puts the *sensor* axes up and down (its mounting
    undone) in the static sections, and turns it by 2π about each axis in the turns."""
    q_ss = np.array([0.99, 0.05, -0.08, 0.1])
    q_ss /= np.linalg.norm(q_ss)
    motion, sections = ferraris_motion(q_ss)
    n = motion.time_s.size
    q_sensor = np.asarray(quat_mul(motion.q_world_segment[:, 3], np.broadcast_to(q_ss, (n, 4))))
    for name in calibrate.FERRARIS_SECTIONS[:6]:
        a, b = sections[name]
        i = np.flatnonzero((motion.time_s >= a) & (motion.time_s <= b))
        e = np.zeros(3)
        e["xyz".index(name[0])] = 1.0
        world = np.asarray(quat_rotate(q_sensor[i], np.broadcast_to(e, (i.size, 3))))
        np.testing.assert_allclose(world[:, 2], 1.0 if name[2] == "p" else -1.0, atol=1e-9)
    for name in calibrate.FERRARIS_SECTIONS[6:]:
        a, b = sections[name]
        i = np.flatnonzero((motion.time_s >= a) & (motion.time_s <= b))
        # body-frame turn over the section: 2π about the named axis (the rotation is about
        # the world vertical, along which that axis points)
        rel = quat_mul(quat_conj(q_sensor[i[:-1]]), q_sensor[i[1:]])
        axis, angle = quat_to_axis_angle(rel)  # each step's rotation
        total = (np.asarray(axis) * np.asarray(angle)[:, None]).sum(axis=0)
        e = np.zeros(3)
        e["xyz".index(name[0])] = 2 * np.pi
        np.testing.assert_allclose(total, e, atol=1e-6)
    assert set(sections) == set(calibrate.FERRARIS_SECTIONS)
    with pytest.raises(ValueError, match=r"\(4,\)"):
        ferraris_motion(np.zeros(3))


def test_records_recover_the_unit_errors_and_the_heading():
    """One simulated unit's records (one test: the sessions take ~30 s to simulate, and a
    module fixture would be built once per xdist worker).

    Fitted against the simulator's realised errors (the same seed draws the same unit):
    accelerometer A S = I to 1e-3 and bias to 1 cm/s², gyroscope matrix to 3e-3. Through the
    true sensor orientation the calibrated field points north: to 0.25° with the alignment,
    against the ellipsoid alone (the unit's cross-axis rotation left in)."""
    sk, walk, rec, sess = _walk_and_records()
    err = walk.meta["simulator"]["sensor_errors"]
    r = rec["foot_l"]
    assert r.acc is not None and r.gyr is not None and r.mag is not None
    a_err = np.abs(np.asarray(r.acc.matrix) @ np.asarray(err["acc_scale"]["foot_l"]) - np.eye(3))
    g_err = np.abs(np.asarray(r.gyr.matrix) @ np.asarray(err["gyr_scale"]["foot_l"]) - np.eye(3))
    assert a_err.max() < 1e-3, a_err
    assert np.linalg.norm(np.asarray(r.acc.bias) - err["acc_bias"]["foot_l"]) < 0.01
    assert g_err.max() < 3e-3, g_err
    assert r.mag.alignment is not None

    q_ss = np.asarray(walk.meta["sensor_to_segment"]["foot_l"])
    q_seg = np.asarray(walk.reference["foot_l_q"])
    q_ws = np.asarray(quat_mul(q_seg, np.broadcast_to(q_ss, q_seg.shape)))
    n = 80  # the standing start
    raw = np.asarray(walk.sensors["foot_l"].mag)[:n]
    heading = {}
    for name, cal in (
        ("aligned", rec["foot_l"].mag),
        (
            "ellipsoid",
            calibrate.fit_magnetometer(np.asarray(sess["sweep"].sensors["foot_l"].mag)).calibration,
        ),
    ):
        m = np.asarray(calibrate.apply_mag(cal, raw))
        w = np.asarray(quat_rotate(q_ws[:n], m))
        heading[name] = np.rad2deg(np.mean(np.arctan2(w[:, 0], w[:, 1])))
    assert abs(heading["aligned"]) < 0.25, heading
    assert abs(heading["ellipsoid"]) > abs(heading["aligned"]), heading


def test_bad_arguments():
    sk = default_skeleton(1.75)
    with pytest.raises(ValueError, match="unknown placements"):
        simulate_calibration(sk, {}, placements=("hand",))
    with pytest.raises(ValueError, match="lacks"):
        simulate_calibration(sk, {}, placements=("foot_l",))
