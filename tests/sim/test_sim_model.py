"""MuJoCo model from a skeleton, and kinematic playback against independent references.

References are computed here without MuJoCo: forward kinematics of the segment chain with SciPy
rotations, finite differences of the resulting sensor positions and orientations.
"""

from __future__ import annotations

import numpy as np
import pytest

mujoco = pytest.importorskip("mujoco")

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
from scipy.spatial.transform import Rotation  # noqa: E402

from jaxmocap import default_skeleton  # noqa: E402
from jaxmocap.conventions import GRAVITY_M_S2, PLACEMENTS  # noqa: E402
from jaxmocap.sim import (  # noqa: E402
    DEFAULT_MAGNETIC_FIELD_UT,
    Mounts,
    build_mjcf,
    build_model,
    default_mounts,
    differentiate_qpos,
    magnetic_field_enu,
    model_layout,
    motion_qpos,
    playback_mjx,
    playback_mujoco,
    put_model,
    sinusoidal_motion,
    still_motion,
)
from jaxmocap.sim._playback import differentiate_qpos_mujoco  # noqa: E402

SK = default_skeleton(1.75)
PARENT = (None, 0, 1, 2, 0, 4, 5)


def random_mounts(seed=3):
    rng = np.random.default_rng(seed)
    base = default_mounts(SK)
    q = Rotation.random(7, random_state=rng).as_quat(scalar_first=True)
    return base.replace(sensor_to_segment=q)


def fk_sensors(mounts, pos, q_seg):
    """World position and orientation of every sensor, from the chain (SciPy, no MuJoCo)."""
    t = pos.shape[0]
    R = Rotation.from_quat(q_seg.reshape(-1, 4), scalar_first=True)
    Rm = R.as_matrix().reshape(t, 7, 3, 3)
    origin = np.zeros((t, 7, 3))
    origin[:, 0] = pos
    hw = float(SK.hip_width_m)
    for side, k in ((1.0, 1), (-1.0, 4)):
        i = 0 if side > 0 else 1
        origin[:, k] = pos + Rm[:, 0] @ np.array([0.0, side * hw / 2, 0.0])
        origin[:, k + 1] = origin[:, k] + Rm[:, k] @ np.array([0, 0, -float(SK.thigh_m[i])])
        origin[:, k + 2] = origin[:, k + 1] + Rm[:, k + 1] @ np.array([0, 0, -float(SK.shank_m[i])])
    site = origin + np.einsum("tnij,nj->tni", Rm, mounts.offset_m)
    Rs = R * Rotation.from_quat(np.tile(mounts.sensor_to_segment, (t, 1)), scalar_first=True)
    return site, Rs


@pytest.fixture(scope="module")
def fine():
    """1 s of every joint swinging, at 1 kHz, with random mounting rotations (plain MuJoCo)."""
    mounts = random_mounts()
    m = build_model(SK, mounts)
    layout = model_layout(m)
    mo = sinusoidal_motion(1.0, 1000.0, amplitude_rad=0.5, seed=5)
    qpos = np.asarray(motion_qpos(layout, jnp.asarray(mo.pelvis_pos_m), mo.q_world_segment))
    qvel, qacc = differentiate_qpos_mujoco(m, qpos, 1e-3)
    out = playback_mujoco(m, qpos, qvel, qacc)
    return dict(m=m, layout=layout, mounts=mounts, mo=mo, qpos=qpos, out=out, qvel=qvel, qacc=qacc)


def test_mjcf_structure():
    xml = build_mjcf(SK)
    for p in PLACEMENTS:
        for s in ("accelerometer", "gyro", "magnetometer", "framequat"):
            assert f'<{s} name="{p}_' in xml
    m = build_model(SK)
    assert m.njnt == 1 + 6 + 7
    assert m.nq == 7 + 13 * 4 and m.nv == 6 + 13 * 3
    np.testing.assert_allclose(m.opt.gravity, [0, 0, -GRAVITY_M_S2])
    np.testing.assert_allclose(m.opt.magnetic, DEFAULT_MAGNETIC_FIELD_UT)
    # a mid-latitude field: 50 µT dipping 65° below the horizontal towards north
    b = magnetic_field_enu(50.0, 65.0)
    assert np.rad2deg(np.arctan2(-b[2], b[1])) == pytest.approx(65.0)
    # segment lengths are where the skeleton says
    bid = lambda n: mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, n)
    np.testing.assert_allclose(m.body_pos[bid("shank_l")], [0, 0, -float(SK.thigh_m[0])])
    np.testing.assert_allclose(m.body_pos[bid("foot_r")], [0, 0, -float(SK.shank_m[1])])
    np.testing.assert_allclose(m.body_pos[bid("thigh_r")], [0, -float(SK.hip_width_m) / 2, 0])
    assert np.all(m.body_mass[1:] > 0)


def test_bad_inputs_raise():
    class Bad:
        thigh_m = np.array([0.4, -0.4])
        shank_m = foot_m = heel_m = ankle_height_m = np.array([0.4, 0.4])
        hip_width_m = np.array(0.2)

    with pytest.raises(ValueError, match="thigh_m"):
        build_model(Bad())
    with pytest.raises(ValueError, match="sensor_to_segment"):
        Mounts(np.ones((7, 4)), np.zeros((7, 3)))
    with pytest.raises(ValueError, match="offset_m"):
        Mounts(np.tile([1.0, 0, 0, 0], (7, 1)), np.zeros((6, 3)))
    with pytest.raises(ValueError, match="magnetic"):
        build_model(SK, magnetic_field_uT=(0.0, np.nan, 1.0))
    layout = model_layout(build_model(SK))
    with pytest.raises(ValueError, match="q_world_segment"):
        motion_qpos(layout, jnp.zeros((5, 3)), jnp.zeros((5, 6, 4)))


def test_still_readings_are_gravity_and_field():
    mounts = random_mounts(7)
    m = build_model(SK, mounts)
    layout = model_layout(m)
    mo = still_motion(0.05, 200.0)
    qpos = np.asarray(motion_qpos(layout, jnp.asarray(mo.pelvis_pos_m), mo.q_world_segment))
    qvel, qacc = differentiate_qpos_mujoco(m, qpos, 1 / 200)
    out = playback_mujoco(m, qpos, qvel, qacc)
    Rs = Rotation.from_quat(mounts.sensor_to_segment, scalar_first=True)
    np.testing.assert_allclose(out["acc"][3], Rs.inv().apply([0, 0, GRAVITY_M_S2]), atol=1e-9)
    np.testing.assert_allclose(out["gyr"], 0.0, atol=1e-12)
    np.testing.assert_allclose(out["mag"][3], Rs.inv().apply(DEFAULT_MAGNETIC_FIELD_UT), atol=1e-9)


def test_accelerometer_is_specific_force_by_finite_differences(fine):
    h = 1e-3
    site, _ = fk_sensors(fine["mounts"], fine["mo"].pelvis_pos_m, fine["mo"].q_world_segment)
    np.testing.assert_allclose(fine["out"]["imu_pos_m"], site, atol=1e-12)
    a_world = (site[2:] - 2 * site[1:-1] + site[:-2]) / h**2
    f_world = a_world - np.array([0.0, 0.0, -GRAVITY_M_S2])
    q = fine["out"]["quat"][1:-1].reshape(-1, 4)
    f_sensor = Rotation.from_quat(q, scalar_first=True).inv().apply(f_world.reshape(-1, 3))
    f_sensor = f_sensor.reshape(f_world.shape)
    acc = fine["out"]["acc"][1:-1]
    assert np.abs(acc).max() > 12.0  # a real motion, not gravity alone
    # both sides are second-order finite differences at 1 kHz: they agree to O(h²), here
    # ~1e-4 relative on accelerations up to ~70 m/s²
    np.testing.assert_allclose(acc[2:-2], f_sensor[2:-2], rtol=2e-4, atol=5e-3)


def test_gyro_and_orientation_by_finite_differences(fine):
    h = 1e-3
    _, Rs = fk_sensors(fine["mounts"], fine["mo"].pelvis_pos_m, fine["mo"].q_world_segment)
    q_ref = Rs.as_quat(scalar_first=True).reshape(-1, 7, 4)
    q = fine["out"]["quat"]
    dots = np.abs(np.sum(q * q_ref, axis=-1))
    np.testing.assert_allclose(dots, 1.0, atol=1e-12)  # framequat = segment ⊗ mounting
    Rq = Rotation.from_quat(q.reshape(-1, 4), scalar_first=True)
    Rq = [Rotation.from_quat(q[:, i], scalar_first=True) for i in range(7)]
    w = np.stack([(Rq[i][:-2].inv() * Rq[i][2:]).as_rotvec() / (2 * h) for i in range(7)], 1)
    # both O(h²): the 2h-wide central difference here errs by ~(2h)²/6·ω″ ≈ 5e-4 rad/s
    np.testing.assert_allclose(fine["out"]["gyr"][1:-1], w, rtol=1e-4, atol=1e-3)
    assert np.abs(w).max() > 1.0


def test_magnetometer_is_field_in_sensor_frame(fine):
    q = fine["out"]["quat"].reshape(-1, 4)
    ref = Rotation.from_quat(q, scalar_first=True).inv().apply(DEFAULT_MAGNETIC_FIELD_UT)
    # framequat is MuJoCo's quaternion of site_xmat (the magnetometer uses the matrix): 1e-8
    np.testing.assert_allclose(fine["out"]["mag"].reshape(-1, 3), ref, atol=1e-7)


def test_jax_differentiation_matches_mj_differentiatePos(fine):
    qv, qa = differentiate_qpos(fine["layout"], jnp.asarray(fine["qpos"]), 1e-3)
    np.testing.assert_allclose(qv, fine["qvel"], atol=1e-10)
    np.testing.assert_allclose(qa, fine["qacc"], rtol=1e-9, atol=1e-6)
    # and under jit
    f = jax.jit(lambda x: differentiate_qpos(fine["layout"], x, 1e-3)[0])
    np.testing.assert_allclose(f(jnp.asarray(fine["qpos"])), qv, atol=1e-12)


@pytest.fixture(scope="module")
def short():
    mounts = random_mounts(11)
    m = build_model(SK, mounts)
    layout = model_layout(m)
    mo = sinusoidal_motion(0.2, 200.0, seed=2)
    qpos = np.asarray(motion_qpos(layout, jnp.asarray(mo.pelvis_pos_m), mo.q_world_segment))
    qvel, qacc = differentiate_qpos_mujoco(m, qpos, 1 / 200)
    return dict(
        m=m,
        layout=layout,
        qpos=qpos,
        qvel=qvel,
        qacc=qacc,
        ref=playback_mujoco(m, qpos, qvel, qacc),
    )


@pytest.mark.parametrize("dt", ["float64", "float32"])
def test_mjx_agrees_with_mujoco(short, dt):
    import equinox as eqx

    mx = put_model(short["m"], dtype=dt)
    f = eqx.filter_jit(playback_mjx)
    out = f(mx, short["layout"], short["qpos"], short["qvel"], short["qacc"])
    tols = {"float64": dict(acc=1e-8, other=1e-10), "float32": dict(acc=3e-3, other=2e-4)}[dt]
    assert out["acc"].dtype == np.dtype(dt)
    np.testing.assert_allclose(out["acc"], short["ref"]["acc"], atol=tols["acc"])
    for k in ("gyr", "quat", "imu_pos_m"):
        np.testing.assert_allclose(out[k], short["ref"][k], atol=tols["other"])
    np.testing.assert_allclose(out["mag"], short["ref"]["mag"], atol=50 * tols["other"])


def test_mjx_playback_grad_wrt_segment_length(short):
    """d(thigh-sensor reading)/d(thigh length) through mjx.inverse equals finite differences."""
    import equinox as eqx

    mx = put_model(short["m"])
    bid = mujoco.mj_name2id(short["m"], mujoco.mjtObj.mjOBJ_BODY, "shank_l")
    sid = PLACEMENTS.index("shank_l")
    qs = tuple(jnp.asarray(short[k][::8]) for k in ("qpos", "qvel", "qacc"))

    @eqx.filter_jit
    def reading(length):
        bp = mx.body_pos.at[bid, 2].set(-length)
        out = playback_mjx(mx.replace(body_pos=bp), short["layout"], *qs)
        return jnp.sum(out["acc"][:, sid] ** 2)

    L0 = float(SK.thigh_m[0])
    g = jax.grad(reading)(L0)
    eps = 1e-5
    fd = (reading(L0 + eps) - reading(L0 - eps)) / (2 * eps)
    assert abs(float(fd)) > 1e-3
    np.testing.assert_allclose(g, fd, rtol=1e-5)
