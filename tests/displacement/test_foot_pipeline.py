"""Foot pipeline end to end: stance → ZUPT → strides and gait events, on real excerpts
(gaitmap, PyShoe; skipped where the shared data is absent), a simulated walk, and analytic
cases of the stride helper."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import shared_data

from jaxmocap import gait
from jaxmocap.displacement import ZuptConfig, foot_strides, stance_runs, zupt_run
from jaxmocap.gait import detect_events
from jaxmocap.presets import FOOT_INS_SMOOTH, FOOT_STANCE

SHOE = FOOT_STANCE
# the published foot parameter sets (jaxmocap.presets, which benchmarks/_foot_common.py uses)
SHARED_ZUPT = FOOT_INS_SMOOTH


# --- analytic cases of foot_strides ----------------------------------------------------------


def staircase_walk(n=5, length=1.3, rate=100.0, heading=0.4, stance_s=0.4, swing_s=0.6):
    """Foot still at k·length along ``heading`` in stance, moving on a sine-height arc between."""
    per = int(stance_s * rate), int(swing_s * rate)
    pos, st = [], []
    u = np.array([np.cos(heading), np.sin(heading), 0.0])
    for k in range(n + 1):
        pos.append(np.tile(k * length * u, (per[0], 1)))
        st.append(np.ones(per[0], bool))
        if k < n:
            s = np.linspace(0.0, 1.0, per[1], endpoint=False)
            arc = (k + s)[:, None] * length * u
            arc[:, 2] = 0.12 * np.sin(np.pi * s)
            pos.append(arc)
            st.append(np.zeros(per[1], bool))
    pos = np.concatenate(pos)
    st = np.concatenate(st)
    return pos, st, np.arange(len(st)) / rate


def test_foot_strides_analytic():
    pos, st, t = staircase_walk()
    fs = foot_strides(pos, st, t)
    assert len(fs.length_m) == 5
    np.testing.assert_allclose(fs.length_m, 1.3, atol=1e-12)
    np.testing.assert_allclose(fs.duration_s, 1.0, atol=1e-12)
    np.testing.assert_allclose(
        fs.displacement_m[:, :2],
        np.tile(1.3 * np.array([np.cos(0.4), np.sin(0.4)]), (5, 1)),
        atol=1e-12,
    )
    np.testing.assert_allclose(fs.max_height_m, 0.12, atol=2e-3)
    assert np.all(st[fs.start]) and np.all(st[fs.end])
    # a long pause drops that stride; short stance blips are ignored
    fs2 = foot_strides(pos, st, t, max_duration_s=0.9)
    assert len(fs2.length_m) == 0
    np.testing.assert_array_equal(
        stance_runs(np.array([1, 1, 0, 1, 0, 0, 1], bool)), [[0, 2], [3, 4], [6, 7]]
    )


def test_foot_strides_errors():
    pos, st, t = staircase_walk()
    with pytest.raises(ValueError, match="pos"):
        foot_strides(pos[:, :2], st, t)
    bad = pos.copy()
    bad[11, 0] = np.nan
    with pytest.raises(ValueError, match="sample 11"):
        foot_strides(bad, st, t)
    with pytest.raises(ValueError, match="stance"):
        stance_runs(np.zeros((3, 2), bool))


# --- real excerpts ---------------------------------------------------------------------------


def test_gaitmap_excerpt_stance_zupt_strides():
    folder = shared_data("gaitmap-example")
    from jaxmocap.io.datasets import gaitmap

    tr = gaitmap.read_trial(folder, "healthy")
    ref = {r["s_id"]: r for r in gaitmap.read_stride_reference(folder)["foot_l"]}
    n = 2300  # ~11 s: standing, then about 7 strides
    rate = tr.sampling_rate_hz
    acc = np.asarray(tr.sensors["foot_l"].acc)[:n]
    gyr = np.asarray(tr.sensors["foot_l"].gyr)[:n]
    t = np.asarray(tr.time_s)[:n]
    st = np.asarray(gait.shoe_stance(acc, gyr, rate, SHOE))
    pos = np.asarray(zupt_run(ZuptConfig(), acc, gyr, st, 1.0 / rate).pos)
    ours = foot_strides(pos, st, t)
    events = [e for e in tr.meta["stride_events"]["foot_l"] if e["end"] < n - 50]
    assert abs(len(ours.length_m) - len(events)) <= 1
    errs = []
    for e in events[:4]:
        k = int(np.argmin(np.abs(ours.end - e["end"])))
        assert abs(ours.end[k] - e["end"]) < 0.3 * rate
        errs.append(ours.length_m[k] - np.hypot(*ref[e["s_id"]]["pos_m"][-1, :2]))
    errs = np.abs(errs)
    assert errs.max() < 0.08 and errs.mean() < 0.06, errs
    # gyro events against the mocap initial contacts / terminal contacts (ms-level)
    ev = detect_events(gyr, rate, st)
    for key, det in (("ic", ev.ic), ("tc", ev.to)):
        d = [np.min(np.abs(det - e[key])) for e in events]
        assert np.median(d) <= 3, (key, d)  # 15 ms at 204.8 Hz


def test_pyshoe_excerpt_trajectory_and_stride_count():
    folder = shared_data("pyshoe-vicon")
    from jaxmocap.io.datasets import pyshoe

    tr = pyshoe.read_trial(pyshoe.list_trials(folder)[0])
    n = 3000  # 15 s at 200 Hz
    acc = np.asarray(tr.sensors["foot_r"].acc)[:n]
    gyr = np.asarray(tr.sensors["foot_r"].gyr)[:n]
    t = np.asarray(tr.time_s)[:n]
    ref_st = np.asarray(tr.reference["contact_r"])[:n] > 0
    st = np.asarray(gait.shoe_stance(acc, gyr, 200.0, SHOE))

    def swings(m):  # swing phases of at least 0.2 s (the labels have short blips)
        r = stance_runs(m)
        return int(np.sum((r[1:, 0] - r[:-1, 1]) >= 40))

    assert abs(swings(st) - swings(ref_st)) <= 1
    dt = np.diff(t, prepend=t[0] - 0.005)
    pos = np.asarray(zupt_run(ZuptConfig(), acc, gyr, st, dt).pos)
    gt = np.asarray(tr.reference["foot_r_m"])[:n].copy()
    gt[:, 1] *= -1.0  # the VICON x-y plane is mirrored (see benchmarks/bench_pyshoe.py)
    # best rigid 2-D fit (Kabsch)
    a = pos[:, :2] - pos[:, :2].mean(0)
    b = gt[:, :2] - gt[:, :2].mean(0)
    h = a.T @ b
    ang = np.arctan2(h[0, 1] - h[1, 0], h[0, 0] + h[1, 1])
    r = np.array([[np.cos(ang), -np.sin(ang)], [np.sin(ang), np.cos(ang)]])
    rmse = np.sqrt(np.mean(np.sum((a @ r.T - b) ** 2, axis=1)))
    assert rmse < 0.12, rmse
    # unmirrored, no rotation fits: the reflection is real, not an artefact of this test
    bm = b.copy()
    bm[:, 1] *= -1.0
    h = a.T @ bm
    ang = np.arctan2(h[0, 1] - h[1, 0], h[0, 0] + h[1, 1])
    r = np.array([[np.cos(ang), -np.sin(ang)], [np.sin(ang), np.cos(ang)]])
    assert np.sqrt(np.mean(np.sum((a @ r.T - bm) ** 2, axis=1))) > 3 * rmse


# --- simulated walk: the simulator's events and route are the truth ---------------------------


@pytest.fixture(scope="module")
def sim_walk():
    pytest.importorskip("mujoco")
    from jaxmocap import default_skeleton
    from jaxmocap.sim import GaitParams, simulate_walk, straight

    # the lead's pipeline case: 10 m straight, "mpu6050" preset, 50 Hz
    return simulate_walk(default_skeleton(1.75), GaitParams(), straight(10.0), "mpu6050", 50.0, 3)


def test_simulated_walk_events_and_distance(sim_walk):
    tr = sim_walk
    rate = tr.sampling_rate_hz
    t = np.asarray(tr.time_s)
    truth = tr.meta["events_s"]
    for foot, s in (("foot_l", "l"), ("foot_r", "r")):
        acc = np.asarray(tr.sensors[foot].acc)
        gyr = np.asarray(tr.sensors[foot].gyr)
        st = np.asarray(gait.shoe_stance(acc, gyr, rate, SHOE))
        ev = detect_events(gyr, rate, st)
        for key, det in (("heel_strike", ev.ic), ("toe_off", ev.to)):
            ref = np.asarray(truth[f"{key}_{s}"])
            assert len(det) == len(ref), (foot, key)
            err = np.array([np.min(np.abs(t[det] - r)) for r in ref])
            # the simulated foot has a weaker push-off roll than a real one: toe-off is found
            # ~130 ms early here (0-10 ms on the gaitmap mocap events, test above)
            assert np.max(err) < (0.07 if key == "heel_strike" else 0.17), (foot, key, err)
        # distance: the sum of ZUPT stride lengths is right to a few percent; the raw path
        # length of the IMU point over-counts (its loops during swing), the cause of the
        # pipeline's "13 % long" foot distance at 50 Hz
        dt = np.diff(t, prepend=t[0] - 1.0 / rate)
        ref_pos = np.asarray(tr.reference[f"{foot}_m"])
        net_ref = np.linalg.norm(ref_pos[-1, :2] - ref_pos[0, :2])
        # the white-noise filter and the benchmarks' shared set (sampling noise + RTS smoother)
        paths, sums = [], []
        for cfg in (ZuptConfig(), SHARED_ZUPT):
            pos = np.asarray(zupt_run(cfg, acc, gyr, st, dt).pos)
            fs = foot_strides(pos, st, t)
            paths.append(np.sum(np.linalg.norm(np.diff(pos[:, :2], axis=0), axis=1)))
            sums.append(fs.length_m.sum())
            assert abs(fs.length_m.sum() - net_ref) / net_ref < 0.03, cfg
        assert paths[0] > sums[0] * 1.03
        # the smoother removes the filter's snap-back at each ZUPT: a shorter raw path
        assert paths[1] < paths[0]
