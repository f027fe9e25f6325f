"""Method (d)+(c): both foot INS fused with the leg chain, on simulated walks."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

pytest.importorskip("mujoco")

from jaxmocap import (  # noqa: E402
    DisplacementConfig,
    Trial,
    default_skeleton,
    skeleton_from_dict,
)
from jaxmocap.conventions import PLACEMENTS  # noqa: E402
from jaxmocap.displacement import (  # noqa: E402
    FusedConfig,
    ZuptConfig,
    chain_foot_sensors,
    fused_displacement,
)
from jaxmocap.evaluate import trajectory_errors  # noqa: E402
from jaxmocap.gait import shoe_statistic, stance_probability  # noqa: E402
from jaxmocap.pipeline import ProcessConfig, _stance, process  # noqa: E402
from jaxmocap.rotations import quat_mul  # noqa: E402

FEET = ("foot_l", "foot_r")


def _walk(noise: str, seed: int):
    from jaxmocap.sim import GaitParams, simulate_walk, straight

    gp = GaitParams(seed=seed, variability=0.02, cadence_steps_min=110.0)
    return simulate_walk(default_skeleton(1.75), gp, straight(12.0), noise, 100.0, seed)


@pytest.fixture(scope="module")
def ideal_walk():
    return _walk("ideal", 5)


@pytest.fixture(scope="module")
def noisy_walk():
    return _walk("mpu6050", 6)


def _inputs(trial):
    sk = skeleton_from_dict(trial.meta["subject"]["segment_lengths_m"])
    q = np.stack([np.asarray(trial.reference[f"{p}_q"]) for p in PLACEMENTS], 1)
    acc = np.stack([np.asarray(trial.sensors[f].acc) for f in FEET], 1)
    gyr = np.stack([np.asarray(trial.sensors[f].gyr) for f in FEET], 1)
    mount = np.array([trial.meta["sensor_to_segment"][f] for f in FEET])  # q_segment_sensor
    q_ws = np.asarray(quat_mul(q[:, [3, 6]], mount[None]))
    off = np.array([trial.meta["sensor_offset_m"][f] for f in FEET])
    zv = _stance(ProcessConfig(), trial, trial.sampling_rate_hz, [])
    return sk, q, acc, gyr, q_ws, off, zv


def test_exact_on_noise_free_walk(ideal_walk):
    """Ideal sensors, true orientations and lengths: pelvis and feet follow the truth."""
    sk, q, acc, gyr, q_ws, off, zv = _inputs(ideal_walk)
    out = fused_displacement(
        sk, q, acc, gyr, zv, 0.01, q_world_sensor_feet=q_ws, sensor_offset_m=off
    )
    ref = np.asarray(ideal_walk.reference["pelvis_m"])
    e = trajectory_errors(np.asarray(out.pelvis_m), ref)
    assert e["final_error_m"] < 0.005 * e["distance_m"]
    assert e["rmse_m"] < 0.03
    s_true = np.asarray(chain_foot_sensors(sk, q, off)) + ref[:, None, :]
    np.testing.assert_allclose(np.asarray(out.feet_m)[..., :2], s_true[..., :2], atol=0.05)
    # the chain vector agrees with the fused feet to within a centimetre or two
    assert np.sqrt(np.mean(np.asarray(out.chain_residual_m) ** 2)) < 0.02


def test_beats_both_inputs_on_noisy_walk(noisy_walk):
    """mpu6050 units (uncalibrated gyro bias, iron) and segment lengths mis-measured by +6 %:
    the chain alone (c) over-steps, the two INS alone (d) drift in heading; fused beats both.
    With the bias states on (FusedConfig's own foot INS parameters): on these simulated units'
    gyro biases (uncalibrated) they are what lets the fused filter win; the
    process default (no bias states) was chosen on real walks, where they cost accuracy."""
    meta = dict(noisy_walk.meta)
    subj = dict(meta["subject"])
    subj["segment_lengths_m"] = {k: 1.06 * v for k, v in subj["segment_lengths_m"].items()}
    meta["subject"] = subj
    trial = Trial.from_arrays(
        np.asarray(noisy_walk.time_s),
        {
            p: {k: np.asarray(getattr(s, k)) for k in ("acc", "gyr", "mag")}
            for p, s in noisy_walk.sensors.items()
        },
        reference={k: np.asarray(v) for k, v in noisy_walk.reference.items()},
        meta=meta,
    )
    dcfg = DisplacementConfig(all_methods=True, zupt=FusedConfig().zupt)
    res = process(trial, ProcessConfig(displacement=dcfg))
    ref = np.asarray(trial.reference["pelvis_m"])
    err = {k: trajectory_errors(res.displacements[k], ref) for k in ("fk", "zupt", "fused")}
    for metric in ("rmse_rot_m", "final_error_rot_m"):
        assert err["fused"][metric] < err["fk"][metric], (metric, err)
        assert err["fused"][metric] < err["zupt"][metric], (metric, err)


def _small(ideal_walk, n=300):
    sk, q, acc, gyr, q_ws, off, zv = _inputs(ideal_walk)
    sl = slice(0, n)
    return sk, q[sl], acc[sl], gyr[sl], q_ws[sl], off, zv[sl]


def test_jit_vmap(ideal_walk):
    sk, q, acc, gyr, q_ws, off, zv = _small(ideal_walk)

    def f(acc, gyr):
        return fused_displacement(
            sk, q, acc, gyr, zv, 0.01, q_world_sensor_feet=q_ws, sensor_offset_m=off
        ).pelvis_m

    p1 = jax.jit(f)(acc, gyr)
    np.testing.assert_allclose(p1, f(acc, gyr), atol=1e-10)
    batch = jax.vmap(jax.jit(f))(jnp.stack([acc, acc * 1.001]), jnp.stack([gyr, gyr]))
    np.testing.assert_allclose(batch[0], p1, atol=1e-10)
    assert not np.allclose(batch[1], p1)


def test_gradient_wrt_lengths_and_stance_temperature_matches_fd(ideal_walk):
    sk, q, acc, gyr, q_ws, off, _ = _small(ideal_walk, 250)
    stat = np.stack([np.asarray(shoe_statistic(acc[:, i], gyr[:, i], 100.0)) for i in range(2)], -1)

    def final_x(thigh, temp):
        s = dataclasses.replace(sk, thigh_m=jnp.stack([thigh, thigh]))
        w = stance_probability(jnp.asarray(stat), 50.0, temp)
        out = fused_displacement(
            s, q, acc, gyr, w, 0.01, q_world_sensor_feet=q_ws, sensor_offset_m=off
        )
        return out.pelvis_m[-1, 0] + out.feet_m[-1, 1, 0]

    th0, t0 = float(np.mean(sk.thigh_m)), 0.5
    g = jax.jit(jax.grad(final_x, argnums=(0, 1)))(th0, t0)
    assert all(np.isfinite(float(x)) for x in g)
    h = 1e-6
    fd0 = (final_x(th0 + h, t0) - final_x(th0 - h, t0)) / (2 * h)
    fd1 = (final_x(th0, t0 + h) - final_x(th0, t0 - h)) / (2 * h)
    np.testing.assert_allclose(g[0], fd0, rtol=1e-4, atol=1e-8)
    np.testing.assert_allclose(g[1], fd1, rtol=1e-4, atol=1e-8)
    assert abs(float(g[0])) > 1e-3  # the lengths do reach the result


def test_without_chain_measurements_the_feet_are_independent(ideal_walk):
    sk, q, acc, gyr, q_ws, off, zv = _small(ideal_walk)
    cfg = FusedConfig(use_chain=False, use_attitude=False)
    a = fused_displacement(sk, q, acc, gyr, zv, 0.01, config=cfg, q_world_sensor_feet=q_ws)
    acc2 = acc.copy()
    acc2[:, 1] += 0.3  # disturb the right foot only
    b = fused_displacement(sk, q, acc2, gyr, zv, 0.01, config=cfg, q_world_sensor_feet=q_ws)
    np.testing.assert_allclose(a.feet_m[:, 0], b.feet_m[:, 0], atol=1e-12)
    assert not np.allclose(a.feet_m[:, 1], b.feet_m[:, 1])


def test_two_15_state_filters_equal_the_joint_filter_without_the_chain(ideal_walk):
    """Without the chain the feet run as two vmapped 15-state filters; the reference is the
    joint 30-state filter of the chain path with the chain measurement made uninformative."""
    sk, q, acc, gyr, q_ws, off, zv = _small(ideal_walk)
    kw = dict(q_world_sensor_feet=q_ws, sensor_offset_m=off)
    for att in (False, True):
        two = fused_displacement(
            sk, q, acc, gyr, zv, 0.01, config=FusedConfig(use_chain=False, use_attitude=att), **kw
        )
        ref_cfg = FusedConfig(use_chain=True, use_attitude=att, sigma_chain_m=1e7)
        joint = fused_displacement(sk, q, acc, gyr, zv, 0.01, config=ref_cfg, **kw)
        np.testing.assert_allclose(two.feet_m, joint.feet_m, atol=1e-9)
        np.testing.assert_allclose(two.feet_std_m, joint.feet_std_m, rtol=1e-7, atol=1e-12)
        np.testing.assert_allclose(two.acc_bias, joint.acc_bias, atol=1e-9)
    cfg = FusedConfig(use_chain=False, use_attitude=False)

    def final(thigh, acc):
        s = dataclasses.replace(sk, thigh_m=jnp.stack([thigh, thigh]))
        out = fused_displacement(s, q, acc, gyr, zv, 0.01, config=cfg, **kw)
        return out.pelvis_m[-1, 0] + out.feet_m[-1, 1, 1]

    th0 = float(np.mean(sk.thigh_m))
    g = jax.jit(jax.grad(final))(th0, acc)
    h = 1e-6
    np.testing.assert_allclose(g, (final(th0 + h, acc) - final(th0 - h, acc)) / (2 * h), rtol=1e-4)
    both = jax.vmap(jax.jit(final), in_axes=(None, 0))(th0, jnp.stack([acc, acc * 1.001]))
    np.testing.assert_allclose(both[0], final(th0, acc), atol=1e-10)


def test_bad_shapes(ideal_walk):
    sk, q, acc, gyr, q_ws, off, zv = _small(ideal_walk, 50)
    with pytest.raises(ValueError, match=r"acc_feet must have shape \(50, 2, 3\)"):
        fused_displacement(sk, q, acc[:, 0], gyr, zv, 0.01)
    with pytest.raises(ValueError, match=r"stance must have shape \(50, 2\)"):
        fused_displacement(sk, q, acc, gyr, zv[:, 0], 0.01)
    with pytest.raises(ValueError, match=r"q_world_sensor_feet must have shape"):
        fused_displacement(sk, q, acc, gyr, zv, 0.01, q_world_sensor_feet=q_ws[:10])


def _rot_z(q, deg):
    """``q`` turned by ``deg`` about the world vertical."""
    h = np.deg2rad(deg) / 2
    return np.asarray(quat_mul(np.array([np.cos(h), 0.0, 0.0, np.sin(h)]), q))


def _foot_heading_error_deg(out, trial):
    """Direction of each foot's whole-walk displacement, estimated minus true (deg)."""
    errs = []
    for i, f in enumerate("lr"):
        fr = np.asarray(trial.reference[f"foot_{f}_m"])[:, :2]
        fe = np.asarray(out.feet_m)[:, i, :2]
        dr, de = fr[-1] - fr[0], fe[-1] - fe[0]
        d = np.arctan2(de[1], de[0]) - np.arctan2(dr[1], dr[0])
        errs.append(np.rad2deg(np.angle(np.exp(1j * d))))
    return np.array(errs)


def test_magnetometer_heading_corrects_a_wrong_start(ideal_walk):
    """Both foot INS start 4° off in heading. Without a heading aid the error stays (ZUPTs
    cannot see heading); the magnetometer through the INS's own tilt pulls it back."""
    sk, q, acc, gyr, q_ws, off, zv = _inputs(ideal_walk)
    mag = np.stack([np.asarray(ideal_walk.sensors[f].mag) for f in FEET], 1)
    q_bad = _rot_z(q_ws, 4.0)
    free = FusedConfig(use_chain=False, use_attitude=False)
    aided = dataclasses.replace(free, use_mag_heading=True)
    a = fused_displacement(sk, q, acc, gyr, zv, 0.01, config=free, q_world_sensor_feet=q_bad)
    b = fused_displacement(
        sk, q, acc, gyr, zv, 0.01, config=aided, q_world_sensor_feet=q_bad, mag_feet=mag
    )
    ea, eb = _foot_heading_error_deg(a, ideal_walk), _foot_heading_error_deg(b, ideal_walk)
    assert np.all(np.abs(ea - 4.0) < 0.5), ea
    assert np.all(np.abs(eb) < 0.5), eb


def test_magnetometer_heading_reference_start_ignores_a_misaligned_unit(ideal_walk):
    """A magnetometer turned 5° about its own z axis (what an ellipsoid fit leaves) biases the
    "north" reference by about that much; "start" takes heading changes only."""
    sk, q, acc, gyr, q_ws, off, zv = _inputs(ideal_walk)
    mag = np.stack([np.asarray(ideal_walk.sensors[f].mag) for f in FEET], 1)
    c, s = np.cos(np.deg2rad(5.0)), np.sin(np.deg2rad(5.0))
    rz = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    mag_bad = mag @ rz.T
    base = FusedConfig(use_chain=False, use_attitude=False, use_mag_heading=True)
    errs = {}
    for ref in ("north", "start"):
        cfg = dataclasses.replace(base, mag_heading_reference=ref)
        out = fused_displacement(
            sk, q, acc, gyr, zv, 0.01, config=cfg, q_world_sensor_feet=q_ws, mag_feet=mag_bad
        )
        errs[ref] = _foot_heading_error_deg(out, ideal_walk)
    assert np.all(np.abs(errs["north"]) > 2.0), errs
    assert np.all(np.abs(errs["start"]) < 0.5), errs


def test_magnetometer_gate_rejects_a_disturbance(ideal_walk):
    """One second of a strongly disturbed field (iron under the left foot, +15 µT along the
    sensor's x axis) is gated: the heading hardly moves, unlike with the gates opened."""
    sk, q, acc, gyr, q_ws, off, zv = _inputs(ideal_walk)
    mag = np.stack([np.asarray(ideal_walk.sensors[f].mag) for f in FEET], 1)
    dist = mag.copy()
    dist[400:500, 0, 0] += 15.0
    base = FusedConfig(use_chain=False, use_attitude=False, use_mag_heading=True)
    opened = dataclasses.replace(
        base, mag_gate_norm_uT=1e6, mag_gate_dip_rad=1e6, mag_gate_innovation_rad=0.0
    )
    run = lambda cfg, m: fused_displacement(  # noqa: E731
        sk, q, acc, gyr, zv, 0.01, config=cfg, q_world_sensor_feet=q_ws, mag_feet=m
    )
    clean = _foot_heading_error_deg(run(base, mag), ideal_walk)[0]
    gated = _foot_heading_error_deg(run(base, dist), ideal_walk)[0]
    open_ = _foot_heading_error_deg(run(opened, dist), ideal_walk)[0]
    assert abs(gated - clean) < 0.1, (clean, gated, open_)
    assert abs(open_ - clean) > 3 * abs(gated - clean) + 0.05, (clean, gated, open_)


def test_magnetometer_heading_gradient_matches_fd(ideal_walk):
    sk, q, acc, gyr, q_ws, off, zv = _small(ideal_walk, 250)
    mag = np.stack([np.asarray(ideal_walk.sensors[f].mag)[:250] for f in FEET], 1)
    q_bad = _rot_z(q_ws, 3.0)

    def final_y(sigma):
        cfg = FusedConfig(use_attitude=False, use_mag_heading=True, sigma_mag_heading_rad=sigma)
        out = fused_displacement(
            sk, q, acc, gyr, zv, 0.01, config=cfg, q_world_sensor_feet=q_bad, mag_feet=mag
        )
        return out.feet_m[-1, 0, 1] + out.pelvis_m[-1, 1]

    s0 = 0.02
    # vmap over two field recordings (the second turned 2° about the vertical): each equals
    # its own run
    c, s_ = np.cos(np.deg2rad(2.0)), np.sin(np.deg2rad(2.0))
    mag2 = mag @ np.array([[c, -s_, 0.0], [s_, c, 0.0], [0.0, 0.0, 1.0]]).T
    cfg = FusedConfig(use_attitude=False, use_mag_heading=True)

    def run(m):
        return fused_displacement(
            sk, q, acc, gyr, zv, 0.01, config=cfg, q_world_sensor_feet=q_bad, mag_feet=m
        ).feet_m

    both = jax.vmap(run)(jnp.stack([mag, mag2]))
    np.testing.assert_allclose(both[0], run(mag), atol=1e-9)
    np.testing.assert_allclose(both[1], run(mag2), atol=1e-9)
    assert not np.allclose(both[0], both[1])
    g = jax.jit(jax.grad(final_y))(s0)
    h = 1e-7
    fd = (final_y(s0 + h) - final_y(s0 - h)) / (2 * h)
    assert np.isfinite(float(g)) and abs(float(g)) > 1e-6
    np.testing.assert_allclose(g, fd, rtol=1e-4, atol=1e-9)


def test_magnetometer_heading_needs_mag(ideal_walk):
    sk, q, acc, gyr, q_ws, off, zv = _small(ideal_walk, 50)
    cfg = FusedConfig(use_mag_heading=True)
    with pytest.raises(ValueError, match="needs mag_feet"):
        fused_displacement(sk, q, acc, gyr, zv, 0.01, config=cfg)
    with pytest.raises(ValueError, match=r"mag_feet must have shape \(50, 2, 3\)"):
        fused_displacement(sk, q, acc, gyr, zv, 0.01, config=cfg, mag_feet=np.zeros((50, 3)))
    bad = np.ones((50, 2, 3))
    bad[7, 1, 2] = np.nan
    with pytest.raises(ValueError, match="mag_feet sample 7 of foot right is not finite"):
        fused_displacement(sk, q, acc, gyr, zv, 0.01, config=cfg, mag_feet=bad)
    with pytest.raises(ValueError, match="mag_heading_reference"):
        FusedConfig(mag_heading_reference="south")


def test_one_foot_ins_config_reaches_the_seven_sensor_methods(noisy_walk):
    """``DisplacementConfig.zupt`` is the foot INS of the seven-sensor methods too: changing it
    changes their trajectories (and a ``fused`` carrying its own ``zupt`` is refused)."""
    default = process(noisy_walk, ProcessConfig(displacement=DisplacementConfig(all_methods=True)))
    bias = process(
        noisy_walk,
        ProcessConfig(displacement=DisplacementConfig(all_methods=True, zupt=FusedConfig().zupt)),
    )
    for method in ("zupt", "fused"):
        a, b = np.asarray(default.displacements[method]), np.asarray(bias.displacements[method])
        assert np.all(np.isfinite(a)) and np.all(np.isfinite(b))
        assert np.max(np.abs(a - b)) > 1e-3, method
    with pytest.raises(
        ValueError, match=r"DisplacementConfig\.fused\.zupt.*DisplacementConfig\.zupt"
    ):
        DisplacementConfig(fused=FusedConfig(zupt=ZuptConfig(sigma_zupt=0.02)))
    DisplacementConfig(fused=dataclasses.replace(FusedConfig(), sigma_chain_m=0.05))  # accepted
