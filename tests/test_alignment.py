"""Sensor-to-segment alignment on a simulated walk with random mounting rotations (truth in the
trial sidecar), sign resolution on both legs, a standing-only recording, and heading ties."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from jaxmocap import orientation as ori
from jaxmocap._conventions import PLACEMENTS
from jaxmocap.orientation._alignment import (
    align_segments,
    detect_still,
    heading_of,
    segment_orientations,
    tie_headings,
)

sim = pytest.importorskip("jaxmocap.sim")

RATE = 100.0


def _r(q):
    return Rotation.from_quat(np.asarray(q)[..., [1, 2, 3, 0]])


@pytest.fixture(scope="module")
def walk():
    from jaxmocap._skeleton import default_skeleton
    from jaxmocap.sim import _routes as routes
    from jaxmocap.sim._gait import GaitParams

    sk = default_skeleton(1.75)
    rng = np.random.default_rng(11)
    mounts_q = Rotation.random(7, random_state=rng).as_quat()[:, [3, 0, 1, 2]]
    mounts = sim.default_mounts(sk, mounts_q)
    # calibrated units (no constant bias / scale / iron errors), everything else on: noise,
    # bias drift, quantisation, floor dipoles, extra random mount misalignment, soft tissue
    model = sim.sensor_model("mpu6050").without("bias", "scale_misalignment", "iron")
    params = GaitParams(stand_start_s=2.0, stand_end_s=0.5)
    tr = sim.simulate_walk(sk, params, routes.straight(6.0), model, RATE, seed=5, mounts=mounts)
    acc = np.stack([np.asarray(tr.sensors[p].acc) for p in PLACEMENTS], 1)
    gyr = np.stack([np.asarray(tr.sensors[p].gyr) for p in PLACEMENTS], 1)
    mag = np.stack([np.asarray(tr.sensors[p].mag) for p in PLACEMENTS], 1)
    q6 = np.asarray(ori.run_batched(ori.VqfConfig(use_mag=False), acc, gyr, None, 1 / RATE))
    q9 = np.asarray(ori.run_batched(ori.VqfConfig(), acc, gyr, mag, 1 / RATE))
    t = np.asarray(tr.time_s)
    still = np.asarray(detect_still(gyr, acc, RATE))
    standing = still & (t < params.stand_start_s)
    walking = ~still & (t > params.stand_start_s)
    # the simulator's sidecar holds q_segment_sensor (framequat = q_world_segment ⊗ it)
    truth = np.stack([np.asarray(tr.meta["sensor_to_segment"][p]) for p in PLACEMENTS])
    q_ss_true = _r(truth).inv()
    q_seg = np.stack([np.asarray(tr.reference[f"{p}_q"]) for p in PLACEMENTS], 1)
    # the calibration posture of the simulated standing (knees slightly flexed): the world
    # vertical in each segment frame, known like a protocol's posture
    up = np.stack([_r(q_seg[standing, i]).inv().apply([0, 0, 1]).mean(0) for i in range(7)])
    return dict(
        acc=acc,
        gyr=gyr,
        q6=q6,
        q9=q9,
        standing=standing,
        walking=walking,
        truth=q_ss_true,
        q_seg=q_seg,
        up=up,
        t=t,
    )


def _errors_deg(out, truth):
    return np.rad2deg((_r(out.q_sensor_segment).inv() * truth).magnitude())


def test_detects_the_standing_period(walk):
    assert walk["standing"].sum() > 0.5 * RATE
    assert walk["walking"].sum() > 3 * RATE


def test_recovers_random_mounting_rotations_within_2_deg(walk):
    out = align_segments(
        walk["q6"],
        walk["acc"],
        walk["gyr"],
        walk["standing"],
        walk["walking"],
        standing_up=walk["up"],
        q_heading_reference=walk["q9"],
    )
    err = _errors_deg(out, walk["truth"])
    legs = err[1:]
    assert np.all(legs < 2.0), dict(zip(PLACEMENTS, err.round(2)))
    # the pelvis has no hinge axis: its heading comes from the walking direction (weaker)
    assert err[0] < 4.0, dict(zip(PLACEMENTS, err.round(2)))
    assert np.all(np.asarray(out.ok))


def test_signs_on_both_legs(walk):
    """y points left on both legs (and x forward), with the calibration posture given and with
    the default upright assumption: the estimated axes agree in sign with the truth."""
    for up in (walk["up"], None):
        out = align_segments(
            walk["q6"],
            walk["acc"],
            walk["gyr"],
            walk["standing"],
            walk["walking"],
            standing_up=up,
            q_heading_reference=walk["q9"],
        )
        r_est = _r(np.asarray(out.q_sensor_segment))
        for i in range(1, 7):
            for axis in ([0, 1, 0], [1, 0, 0]):
                cos = np.dot(r_est[i].apply(axis), walk["truth"][i].apply(axis))
                assert cos > 0.99, (PLACEMENTS[i], axis, cos)


def test_standing_only_is_a_clear_error(walk):
    st = walk["standing"]
    with pytest.raises(ValueError, match="no walking"):
        align_segments(walk["q6"], walk["acc"], walk["gyr"], st, st)
    with pytest.raises(ValueError, match="standing"):
        align_segments(walk["q6"], walk["acc"], walk["gyr"], np.zeros_like(st), walk["walking"])


def test_tie_headings_removes_a_slow_heading_drift(walk):
    out = align_segments(
        walk["q6"],
        walk["acc"],
        walk["gyr"],
        walk["standing"],
        walk["walking"],
        standing_up=walk["up"],
        q_heading_reference=walk["q9"],
    )
    q = np.asarray(segment_orientations(walk["q6"], out))
    # add a slow drift (2 deg/s) to the left shank's heading after standing
    drift = np.deg2rad(2.0) * np.clip(walk["t"] - 2.0, 0.0, None)
    dq = Rotation.from_rotvec(np.outer(drift, [0, 0, 1]))
    qd = q.copy()
    qd[:, 2] = (dq * _r(q[:, 2])).as_quat()[:, [3, 0, 1, 2]]
    tied, corr = tie_headings(qd, walk["walking"], RATE, window_s=2.0)

    def rel_err(qq):
        h = np.asarray(heading_of(qq))
        ht = np.asarray(heading_of(walk["q_seg"]))
        e = np.unwrap(h - h[:, :1], axis=0) - np.unwrap(ht - ht[:, :1], axis=0)
        e = e - e[walk["standing"]].mean(0)
        return np.rad2deg(np.sqrt(np.mean(e[walk["walking"]] ** 2, axis=0)))

    before, after = rel_err(qd)[2], rel_err(np.asarray(tied))[2]
    assert after < 0.35 * before, (before, after)
    assert np.all(np.isfinite(np.asarray(corr)))
