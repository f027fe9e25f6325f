"""The sensor error model: each effect switched on alone, checked against its definition."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("mujoco")

import equinox as eqx  # noqa: E402
import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
from scipy.spatial.transform import Rotation  # noqa: E402

from jaxmocap import default_skeleton  # noqa: E402
from jaxmocap.conventions import GRAVITY_M_S2, PLACEMENTS  # noqa: E402
from jaxmocap.rotations import quat_angle  # noqa: E402
from jaxmocap.sim import (  # noqa: E402
    EFFECTS,
    apply_sensor_errors,
    sensor_model,
    simulate_motion,
    sinusoidal_motion,
    still_motion,
)
from jaxmocap.sim._sensors import (  # noqa: E402
    dipole_field_uT,
    perturb_mounts,
    sample_dipoles,
    wobble_rotations,
)

MPU = sensor_model("mpu6050")
FS = 100.0


def signals(t=400, n=7, seed=0):
    rng = np.random.default_rng(seed)
    acc = jnp.asarray(rng.normal(0, 5, (t, n, 3)))
    gyr = jnp.asarray(rng.normal(0, 2, (t, n, 3)))
    mag = jnp.asarray(rng.normal(0, 30, (t, n, 3)))
    return acc, gyr, mag


def run(model, acc, gyr, mag, key=0, **kw):
    return apply_sensor_errors(model, acc, gyr, mag, FS, key, **kw)


def test_presets_and_switches():
    assert sensor_model("ideal").enabled == ()
    assert set(MPU.enabled) == set(EFFECTS)
    assert MPU.only("bias").enabled == ("bias",)
    assert "noise" not in MPU.without("noise").enabled
    noisy = sensor_model("noisy")
    assert noisy.gyr_noise_density == pytest.approx(3 * MPU.gyr_noise_density)
    # datasheet figures (MPU6050 PS-MPU-6000A-00, HMC5883L)
    assert MPU.gyr_noise_density == pytest.approx(np.deg2rad(0.005))
    assert MPU.acc_noise_density == pytest.approx(400e-6 * GRAVITY_M_S2)
    assert MPU.mag_full_scale_uT / 2**11 == pytest.approx(100 / 1090)
    with pytest.raises(ValueError, match="preset"):
        sensor_model("bmi160")
    with pytest.raises(ValueError, match="effect"):
        MPU.only("nosie")
    d = MPU.describe()
    assert d["name"] == "mpu6050" and "acc_noise_density" in d


def test_ideal_is_identity():
    acc, gyr, mag = signals()
    a, g, m, truth = run(sensor_model("ideal"), acc, gyr, mag)
    np.testing.assert_array_equal(a, acc)
    np.testing.assert_array_equal(g, gyr)
    np.testing.assert_array_equal(m, mag)
    np.testing.assert_array_equal(truth["acc_bias"], 0.0)


def test_bias_appears_as_bias():
    acc, gyr, mag = signals()
    a, g, m, truth = run(MPU.only("bias"), acc, gyr, mag, key=4)
    np.testing.assert_allclose(a - acc, jnp.broadcast_to(truth["acc_bias"], acc.shape), atol=1e-12)
    np.testing.assert_allclose(g - gyr, jnp.broadcast_to(truth["gyr_bias"], gyr.shape), atol=1e-12)
    np.testing.assert_array_equal(m, mag)
    assert 0.2 * MPU.gyr_bias_std < float(jnp.std(truth["gyr_bias"])) < 3 * MPU.gyr_bias_std


def test_saturation_clips_at_range():
    acc, gyr, mag = signals()
    model = MPU.only("saturation").replace(acc_full_scale=6.0, gyr_full_scale=1.5)
    a, g, m, _ = run(model, acc, gyr, mag)
    assert float(jnp.max(jnp.abs(a))) == pytest.approx(6.0)
    np.testing.assert_allclose(a, jnp.clip(acc, -6.0, 6.0))
    np.testing.assert_allclose(g, jnp.clip(gyr, -1.5, 1.5))
    np.testing.assert_allclose(m, mag)  # within ±187.9 µT


def test_quantisation_step_is_lsb():
    acc, gyr, mag = signals()
    a, g, m, _ = run(MPU.only("quantisation"), acc, gyr, mag)
    for x, y, fs, bits in (
        (a, acc, MPU.acc_full_scale, 16),
        (g, gyr, MPU.gyr_full_scale, 16),
        (m, mag, MPU.mag_full_scale_uT, 12),
    ):
        lsb = fs / 2 ** (bits - 1)
        counts = np.asarray(x) / lsb
        np.testing.assert_allclose(counts, np.round(counts), atol=1e-6)
        assert float(jnp.max(jnp.abs(x - y))) <= 0.5 * lsb * (1 + 1e-9)
        steps = np.unique(np.round(np.diff(np.sort(np.unique(np.asarray(x).ravel()))) / lsb))
        assert steps.min() == 1.0
    # the MPU6050 at ±2000 °/s: 16.4 LSB per °/s
    assert np.deg2rad(1.0) / (MPU.gyr_full_scale / 2**15) == pytest.approx(16.384)


def test_quantisation_with_saturation_uses_int16_limits():
    x = jnp.full((3, 7, 3), 1e3)
    a, _, _, _ = run(MPU.only("quantisation", "saturation"), x, x * 0, x * 0)
    lsb = MPU.acc_full_scale / 2**15
    np.testing.assert_allclose(a, (2**15 - 1) * lsb)


def test_noise_std_matches_density():
    z = jnp.zeros((20000, 7, 3))
    a, g, m, _ = run(MPU.only("noise"), z, z, z, key=1)
    for x, want in (
        (a, MPU.acc_noise_density * np.sqrt(FS / 2)),
        (g, MPU.gyr_noise_density * np.sqrt(FS / 2)),
        (m, MPU.mag_noise_std_uT),
    ):
        assert float(jnp.std(x)) == pytest.approx(want, rel=0.02)
        assert abs(float(jnp.mean(x))) < 0.02 * want


def test_bias_drift_is_a_random_walk():
    z = jnp.zeros((1000, 700, 3))  # 10 s, 700 independent units
    _, g, _, _ = run(MPU.only("bias_drift"), z, z, z[:, :, :], key=2)
    end = np.asarray(g[-1]).ravel()
    assert np.std(end) == pytest.approx(MPU.gyr_bias_rw * np.sqrt(10.0), rel=0.05)
    mid = np.asarray(g[249]).ravel()  # 2.5 s: std grows with sqrt(t)
    assert np.std(mid) == pytest.approx(MPU.gyr_bias_rw * np.sqrt(2.5), rel=0.06)


def test_scale_and_cross_axis():
    acc, gyr, mag = signals()
    a, g, m, truth = run(MPU.only("scale_misalignment"), acc, gyr, mag, key=3)
    np.testing.assert_allclose(a, jnp.einsum("nij,tnj->tni", truth["acc_scale"], acc), atol=1e-12)
    np.testing.assert_allclose(g, jnp.einsum("nij,tnj->tni", truth["gyr_scale"], gyr), atol=1e-12)
    off = np.asarray(truth["acc_scale"])[:, ~np.eye(3, dtype=bool)]
    assert 0.3 * MPU.cross_axis_std < np.std(off) < 2 * MPU.cross_axis_std


def test_hard_and_soft_iron():
    acc, gyr, mag = signals()
    a, g, m, truth = run(MPU.only("iron"), acc, gyr, mag, key=5)
    want = jnp.einsum("nij,tnj->tni", truth["soft_iron"], mag) + truth["hard_iron_uT"][None]
    np.testing.assert_allclose(m, want, atol=1e-10)
    np.testing.assert_allclose(truth["soft_iron"], jnp.swapaxes(truth["soft_iron"], -1, -2))
    np.testing.assert_array_equal(a, acc)


def test_dipole_field_on_axis_and_disturbance():
    # on the axis of a dipole m at distance r: B = mu0/(4 pi) 2 m / r^3 = 0.1 µT·m/A · 2m/r³
    b = dipole_field_uT(jnp.array([[0.0, 0.0, 0.5]]), jnp.zeros((1, 3)), jnp.array([[0, 0, 2.0]]))
    np.testing.assert_allclose(b, [[0.0, 0.0, 0.1 * 2 * 2.0 / 0.125]])
    # equatorial: -mu0/(4 pi) m / r^3
    b = dipole_field_uT(jnp.array([[0.5, 0.0, 0.0]]), jnp.zeros((1, 3)), jnp.array([[0, 0, 2.0]]))
    np.testing.assert_allclose(b, [[0.0, 0.0, -0.1 * 2.0 / 0.125]], atol=1e-12)
    acc, gyr, mag = signals(50)
    dip = sample_dipoles(MPU, [0.0, -1.0], [5.0, 1.0], jax.random.key(0))
    assert dip[0].shape == (MPU.mag_dipoles, 3)
    pos = jnp.broadcast_to(jnp.array([1.0, 0.0, 0.1]), acc.shape)
    q = jnp.asarray(Rotation.random(7, random_state=1).as_quat(scalar_first=True))
    q = jnp.broadcast_to(q, acc.shape[:2] + (4,))
    _, _, m, _ = run(
        MPU.only("mag_disturbance"), acc, gyr, mag, q_world_sensor=q, imu_pos_m=pos, dipoles=dip
    )
    bw = dipole_field_uT(pos[0, 0][None], *dip)[0]
    want = Rotation.from_quat(np.array(q[0]), scalar_first=True).inv().apply(np.array(bw))
    np.testing.assert_allclose(m[0] - mag[0], want, atol=1e-10)
    with pytest.raises(ValueError, match="mag_disturbance"):
        run(MPU.only("mag_disturbance"), acc, gyr, mag)


def test_effects_draw_from_independent_streams():
    acc, gyr, mag = signals()
    a1, *_, t1 = run(MPU.only("bias"), acc, gyr, mag, key=9)
    a2, *_, t2 = run(MPU.only("bias", "noise", "scale_misalignment"), acc, gyr, mag, key=9)
    np.testing.assert_array_equal(t1["acc_bias"], t2["acc_bias"])
    a3, *_ = run(MPU.only("bias"), acc, gyr, mag, key=9)
    np.testing.assert_array_equal(a1, a3)  # deterministic by seed
    a4, *_ = run(MPU.only("bias"), acc, gyr, mag, key=10)
    assert not np.allclose(a1, a4)


def test_jit_vmap_grad():
    acc, gyr, mag = signals(20, 3)
    model = MPU.without("mag_disturbance")
    f = eqx.filter_jit(apply_sensor_errors)
    out_j = f(model, acc, gyr, mag, FS, jax.random.key(3))
    out_e = apply_sensor_errors(model, acc, gyr, mag, FS, jax.random.key(3))
    for x, y in zip(out_j[:3], out_e[:3]):
        np.testing.assert_allclose(x, y, atol=1e-12)
    keys = jax.random.split(jax.random.key(0), 3)
    vm = jax.jit(jax.vmap(lambda k: apply_sensor_errors(model, acc, gyr, mag, FS, k)[0]))(keys)
    np.testing.assert_allclose(
        vm[1], apply_sensor_errors(model, acc, gyr, mag, FS, keys[1])[0], atol=1e-12
    )
    # grad through scale/cross-axis, bias and noise: d(sum acc)/d(acc) = column sums of (I + S)
    sm = MPU.only("scale_misalignment", "bias", "noise")
    grad = jax.jit(jax.grad(lambda x: jnp.sum(apply_sensor_errors(sm, x, gyr, mag, FS, 1)[0])))(acc)
    scale = apply_sensor_errors(sm, acc, gyr, mag, FS, 1)[3]["acc_scale"]
    np.testing.assert_allclose(grad[0], jnp.sum(scale, axis=1), atol=1e-12)


def test_bad_shapes_raise():
    acc, gyr, mag = signals(10)
    with pytest.raises(ValueError, match="gyr"):
        apply_sensor_errors(MPU, acc, gyr[:, :, :2], mag, FS, 0)
    with pytest.raises(ValueError, match="contact"):
        wobble_rotations(MPU, jnp.zeros((10, 3)), FS, 0)


def test_mount_misalignment():
    q0 = jnp.tile(jnp.array([1.0, 0, 0, 0]), (7, 1))
    np.testing.assert_array_equal(perturb_mounts(MPU.only(), q0, 0), q0)
    angles = []
    for s in range(40):
        angles.append(np.asarray(quat_angle(perturb_mounts(MPU, q0, s))))
    a = np.concatenate(angles)
    # |δ| of a 3-D Gaussian with σ per axis: RMS = σ·√3
    assert np.sqrt(np.mean(a**2)) == pytest.approx(np.deg2rad(5.0) * np.sqrt(3), rel=0.1)


def test_wobble_is_damped_oscillation_after_heel_strike():
    fs = 1000.0
    contact = np.zeros((600, 2))
    contact[100:, 1] = 1.0  # right heel strike at sample 100
    q = np.asarray(wobble_rotations(MPU.only("wobble"), contact, fs, 0))
    ang = np.asarray(quat_angle(jnp.asarray(q)))
    np.testing.assert_allclose(ang[:100], 0.0, atol=1e-12)
    thigh_r = PLACEMENTS.index("thigh_r")
    np.testing.assert_allclose(ang[:, PLACEMENTS.index("thigh_l")], 0.0, atol=1e-12)
    a = ang[:, thigh_r]
    assert a.max() <= np.deg2rad(1.0) * 1.25 + 1e-9
    assert a[100:150].max() > 0.3 * np.deg2rad(1.0)
    assert a[500:].max() < 0.01 * a.max()  # decayed
    # signed angle crosses zero every half damped period (12 Hz, ζ = 0.3)
    rv = Rotation.from_quat(q[:, thigh_r], scalar_first=True).as_rotvec()
    axis = rv[np.argmax(a)] / np.linalg.norm(rv[np.argmax(a)])
    s = rv @ axis
    z = np.flatnonzero(np.diff(np.sign(s[102:400])) != 0)
    half = np.median(np.diff(z)) / fs
    wd = 2 * np.pi * 12.0 * np.sqrt(1 - 0.3**2)
    assert half == pytest.approx(np.pi / wd, rel=0.05)
    off = np.asarray(wobble_rotations(MPU.only(), contact, fs, 0))
    np.testing.assert_array_equal(off[..., 0], 1.0)


SK = default_skeleton(1.75)


def test_simulated_still_trial_and_sidecar():
    tr = simulate_motion(SK, still_motion(0.5, 400.0), MPU.only("bias"), 100.0, seed=3)
    assert tr.n_samples == 50 and set(tr.placements) == set(PLACEMENTS)
    meta = tr.meta
    bias = np.asarray(meta["simulator"]["sensor_errors"]["gyr_bias"]["foot_l"])
    np.testing.assert_allclose(tr.sensors["foot_l"].gyr, np.broadcast_to(bias, (50, 3)), atol=1e-9)
    np.testing.assert_allclose(
        np.linalg.norm(
            np.asarray(tr.sensors["pelvis"].acc)
            - np.asarray(meta["simulator"]["sensor_errors"]["acc_bias"]["pelvis"]),
            axis=-1,
        ),
        GRAVITY_M_S2,
    )
    assert meta["sampling_rate_hz"] == 100.0
    assert set(meta["sensor_to_segment"]) == set(PLACEMENTS)
    assert meta["subject"]["segment_lengths_lr_m"]["thigh"] == pytest.approx(
        [float(x) for x in SK.thigh_m]
    )
    assert meta["subject"]["segment_lengths_m"]["thigh"] == pytest.approx(float(SK.thigh_m[0]))
    for k in ("pelvis_m", "foot_l_q", "contact_r", "knee_l_flexion_deg", "foot_r_m"):
        assert k in tr.reference
    np.testing.assert_allclose(tr.reference["hip_l_flexion_deg"], 0.0, atol=1e-9)


def test_wobble_and_misalignment_are_physically_consistent():
    """With wobble, the accelerometer still equals the FD specific force of the moving unit."""
    from jaxmocap.sim import build_model, default_mounts, model_layout, motion_qpos, playback_mujoco
    from jaxmocap.sim._playback import differentiate_qpos_mujoco

    fs = 1000.0
    mo = sinusoidal_motion(0.6, fs, stepping_hz=2.0, seed=4)
    model = MPU.only("wobble", "mount_misalignment")
    tr = simulate_motion(SK, mo, model, fs, seed=1)
    plain = simulate_motion(SK, mo, MPU.only("mount_misalignment"), fs, seed=1)
    dg = np.abs(tr.sensors["thigh_l"].gyr - plain.sensors["thigh_l"].gyr).max()
    assert dg > 0.05  # wobble shows in the gyro
    # consistency: replay with the same mounts and wobble, differentiate the site positions
    q_true = np.array([tr.meta["sensor_to_segment"][p] for p in PLACEMENTS])
    mounts = default_mounts(SK).replace(sensor_to_segment=q_true)
    m = build_model(SK, mounts)
    layout = model_layout(m)
    wob = wobble_rotations(model, mo.contact, fs, jax.random.key(1))
    qpos = np.asarray(motion_qpos(layout, jnp.asarray(mo.pelvis_pos_m), mo.q_world_segment, wob))
    qv, qa = differentiate_qpos_mujoco(m, qpos, 1 / fs)
    out = playback_mujoco(m, qpos, qv, qa)
    np.testing.assert_allclose(
        out["acc"], np.stack([tr.sensors[p].acc for p in PLACEMENTS], 1), atol=1e-9
    )
    p = out["imu_pos_m"]
    f = (p[2:] - 2 * p[1:-1] + p[:-2]) * fs**2 - np.array([0, 0, -GRAVITY_M_S2])
    R = Rotation.from_quat(out["quat"][1:-1].reshape(-1, 4), scalar_first=True)
    f_s = R.inv().apply(f.reshape(-1, 3)).reshape(f.shape)
    np.testing.assert_allclose(out["acc"][2:-2], f_s[1:-1], rtol=1e-3, atol=2e-2)
