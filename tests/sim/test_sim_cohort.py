"""Generated walks in the MuJoCo model, the vmapped-MJX cohort, trial files and the CLI."""

from __future__ import annotations

import json

import numpy as np
import pytest

pytest.importorskip("mujoco")

import jax.numpy as jnp  # noqa: E402

from jaxmocap import default_skeleton  # noqa: E402
from jaxmocap.conventions import PLACEMENTS  # noqa: E402
from jaxmocap.sim import (  # noqa: E402
    GaitParams,
    _simulate,
    build_model,
    default_mounts,
    generate_walk,
    model_layout,
    motion_qpos,
    playback_mujoco,
    sample_skeletons,
    simulate_cohort,
    simulate_motion,
    simulate_walk,
    straight,
)
from jaxmocap.sim._playback import differentiate_qpos_mujoco  # noqa: E402

SK = default_skeleton(1.75)
SHORT = GaitParams(stand_start_s=0.5, stand_end_s=0.5)


@pytest.fixture(scope="module")
def walk():
    mo = generate_walk(SK, SHORT, straight(6.0), 200.0)
    m = build_model(SK, default_mounts(SK))
    layout = model_layout(m)
    qpos = np.asarray(motion_qpos(layout, jnp.asarray(mo.pelvis_pos_m), mo.q_world_segment))
    qvel, qacc = differentiate_qpos_mujoco(m, qpos, 1 / 200)
    return mo, playback_mujoco(m, qpos, qvel, qacc)


def test_stance_feet_do_not_slide_in_the_model(walk):
    """Heel (heel rocker, foot flat) and toe (toe rocker) sites stay put within 1 mm."""
    mo, out = walk
    for side in (0, 1):
        c = np.asarray(mo.contact[:, side], bool)
        pts = np.stack([out["heel_pos_m"][:, side], out["toe_pos_m"][:, side]], 1)
        d = np.linalg.norm(pts - mo.foot_contact_point_m[:, side, None], axis=-1)
        pivot = np.argmin(d, axis=1)
        assert np.all(d[c].min(axis=1) < 1e-6)  # the model's sole points are the generator's
        edges = np.flatnonzero(np.diff(np.r_[0, c.astype(int), 0]))
        runs = 0
        for a, b in zip(edges[::2], edges[1::2]):
            for which in (0, 1):
                idx = np.arange(a, b)[pivot[a:b] == which]
                if idx.size < 2:
                    continue
                p = pts[idx, which]
                assert np.ptp(p, axis=0).max() < 1e-3, (side, a, which)
                runs += 1
        assert runs >= 4


def test_straight_walk_length_within_one_percent(walk):
    mo, out = walk
    ankles = out["ankle_pos_m"][-1]
    start = out["ankle_pos_m"][0]
    walked = float(np.mean(ankles[:, 0] - start[:, 0]))
    assert walked == pytest.approx(6.0, rel=0.01)
    assert float(mo.pelvis_pos_m[-1, 0] - mo.pelvis_pos_m[0, 0]) == pytest.approx(6.0, rel=0.01)


def test_simulate_walk_trial_and_file_round_trip(tmp_path):
    from jaxmocap.io import read_trial, write_trial

    tr = simulate_walk(SK, SHORT, straight(3.0), "mpu6050", 50.0, seed=2, oversample=4)
    assert tr.meta["route"]["kind"] == "straight"
    assert tr.meta["events_s"]["heel_strike_l"]
    assert set(tr.placements) == set(PLACEMENTS)
    for p in PLACEMENTS:
        a = np.asarray(tr.sensors[p].acc)
        assert np.all(np.isfinite(a)) and np.abs(a).max() <= 8 * 9.80665 + 1e-9
    # the contact reference switches
    assert 0 < float(np.mean(tr.reference["contact_l"])) < 1
    path = write_trial(tr, tmp_path / "walk.parquet")
    back = read_trial(path)
    np.testing.assert_array_equal(back.sensors["foot_r"].gyr, tr.sensors["foot_r"].gyr)
    np.testing.assert_array_equal(back.reference["pelvis_m"], tr.reference["pelvis_m"])
    np.testing.assert_array_equal(
        back.reference["knee_l_flexion_deg"], tr.reference["knee_l_flexion_deg"]
    )
    assert back.meta["sensor_to_segment"] == tr.meta["sensor_to_segment"]


def test_cohort_vmapped_mjx_matches_plain_mujoco_and_compiles_once(monkeypatch):
    """4 subjects × ~5 s walks in one vmapped MJX call each for playback and errors."""
    traces = []
    orig = _simulate.differentiate_qpos

    def counting(*a, **k):
        traces.append(1)
        return orig(*a, **k)

    monkeypatch.setattr(_simulate, "differentiate_qpos", counting)
    params = GaitParams(stand_start_s=1.0, stand_end_s=1.0)
    route = straight(3.5)
    trials = simulate_cohort(
        4,
        params=params,
        route=route,
        sensor_model_="ideal",
        sampling_rate_hz=50.0,
        oversample=2,
        seed=7,
        batch_size=4,
    )
    assert len(trials) == 4 and len(traces) == 1
    durations = [float(t.time_s[-1]) for t in trials]
    assert 4.0 < min(durations) and max(durations) < 7.0
    heights = [t.meta["subject"]["height_m"] for t in trials]
    assert len(set(heights)) == 4
    sks, h = sample_skeletons(4, 7)
    np.testing.assert_allclose(heights, h)
    for i in (0, 3):
        mo = generate_walk(sks[i], params, route, 100.0)
        ref = simulate_motion(sks[i], mo, "ideal", 50.0, seed=7 * 1_000_003 + i)
        assert ref.n_samples == trials[i].n_samples
        for p in PLACEMENTS:
            for k in ("acc", "gyr", "mag"):
                np.testing.assert_allclose(
                    getattr(trials[i].sensors[p], k), getattr(ref.sensors[p], k), atol=1e-7
                )
    # a second cohort of other subjects reuses the compiled playback
    again = simulate_cohort(
        4,
        params=params,
        route=route,
        sensor_model_="ideal",
        sampling_rate_hz=50.0,
        oversample=2,
        seed=8,
        batch_size=4,
    )
    assert len(again) == 4
    assert len(traces) == 1 or any(t.n_samples != trials[0].n_samples for t in again)


def test_cli_simulate(tmp_path, capsys):
    from jaxmocap.cli import main
    from jaxmocap.io import read_trial

    out = tmp_path / "w.parquet"
    rc = main(
        [
            "simulate",
            "--route",
            "straight",
            "--length-m",
            "2",
            "--height-m",
            "1.6",
            "--noise",
            "ideal",
            "--sampling-rate-hz",
            "50",
            "--seed",
            "1",
            "--out",
            str(out),
        ]
    )
    assert rc == 0
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert summary["route"]["length_m"] == 2.0
    tr = read_trial(out)
    assert tr.meta["subject"]["height_m"] == 1.6
    assert tr.sampling_rate_hz == 50.0
    rc = main(["simulate", "--height-m", "175", "--out", str(out)])
    assert rc == 2  # height in cm: a clear error, not a crash


def test_dividing_head_runs():
    from jaxmocap.sim import PAPER_TABLE1, dividing_head_trials

    trials = dividing_head_trials(
        SK, "ideal", angles_deg=(45.0,), repetitions=2, sampling_rate_hz=50.0, n_kicks=1, rest_s=1.0
    )
    assert list(trials) == ["45°-1", "45°-2"] and "45°-1" in PAPER_TABLE1
    tr = trials["45°-1"]
    hip = np.asarray(tr.reference["hip_l_flexion_deg"])
    assert hip.max() == pytest.approx(45.0, abs=1e-6) and abs(hip[0]) < 1e-9
    np.testing.assert_allclose(tr.reference["knee_l_flexion_deg"], 0.0, atol=1e-9)
    # the head turns about the sensors' x axes (the paper's mounting); the pelvis stays still
    for p in ("thigh_l", "shank_l"):
        g = np.asarray(tr.sensors[p].gyr)
        assert np.abs(g[:, 0]).max() > 0.5 and np.abs(g[:, 1:]).max() < 1e-9
    np.testing.assert_allclose(tr.sensors["pelvis"].gyr, 0.0, atol=1e-12)
    assert tr.meta["experiment"]["angle_deg"] == 45.0


def test_cohort_parallel_generation_equals_serial():
    """``workers=2`` generates the walks in spawned CPU-only processes: the same trials."""
    params = GaitParams(stand_start_s=0.5, stand_end_s=0.5)
    kw = dict(
        params=params,
        route=straight(2.0),
        sensor_model_="ideal",
        sampling_rate_hz=50.0,
        oversample=2,
        seed=3,
        batch_size=2,
    )
    serial = simulate_cohort(2, **kw)
    parallel = simulate_cohort(2, workers=2, **kw)
    for a, b in zip(serial, parallel, strict=True):
        assert a.n_samples == b.n_samples
        for p in PLACEMENTS:
            np.testing.assert_array_equal(a.sensors[p].acc, b.sensors[p].acc)
            np.testing.assert_array_equal(a.sensors[p].gyr, b.sensors[p].gyr)
    with pytest.raises(ValueError, match="workers"):
        simulate_cohort(1, workers=0, **kw)
