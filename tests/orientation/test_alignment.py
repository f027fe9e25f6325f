"""Sensor-to-segment alignment: the hinge and joint-centre fits on synthetic rigid-body data
(exact answers), simulated walks with random mounting rotations (truth in the trial sidecar) on
ideal and on calibrated units, invariance to each sensor's world heading, equivariance under a
re-mounted sensor, derivatives through the fits, clear errors, and heading ties."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from jaxmocap import orientation as ori
from jaxmocap.conventions import PLACEMENTS
from jaxmocap.orientation import _alignment as A  # the assembly's private steps, tested alone
from jaxmocap.orientation import (
    align_segments,
    detect_still,
    heading_of,
    segment_orientations,
    tie_headings,
)
from jaxmocap.orientation._common import quat_rotate_fast
from jaxmocap.orientation._joint_axes import _centre_fit, _hinge_fit
from jaxmocap.orientation._walking_direction import _stride_frequency
from jaxmocap.rotations import quat_mul

sim = pytest.importorskip("jaxmocap.sim")

RATE = 100.0


def _r(q):
    return Rotation.from_quat(np.asarray(q)[..., [1, 2, 3, 0]])


def _q(r):
    return r.as_quat()[..., [3, 0, 1, 2]]


# --------------------------------------------------------------------------------------------
# synthetic rigid bodies: exact answers
# --------------------------------------------------------------------------------------------


def _smooth_noise(rng, t, n, scale):
    """Sum of a few random sinusoids per column: a smooth generic signal ``(len(t), n)``."""
    out = np.zeros((t.size, n))
    for _ in range(4):
        f = rng.uniform(0.3, 2.0, n)
        ph = rng.uniform(0, 2 * np.pi, n)
        out += rng.uniform(0.3, 1.0, n) * np.sin(2 * np.pi * f * t[:, None] + ph)
    return scale * out


_hinge_fit = jax.jit(_hinge_fit)  # one compile for the tests below (same shapes)


def _hinge_data(seed=0, t_n=600):
    """Angular rates of two bodies joined by a hinge: ``ω₂ = R₂₁ (ω₁ + θ̇ j₁)`` with
    ``R₂₁ j₁ = j₂`` (the relative rotation is about the axis)."""
    rng = np.random.default_rng(seed)
    t = np.arange(t_n) / RATE
    j1 = Rotation.random(random_state=rng).apply([0, 0, 1])
    m = Rotation.random(random_state=rng)  # frame 2 = m applied to frame 1 at θ = 0
    j2 = m.apply(j1)
    w1 = _smooth_noise(rng, t, 3, 1.5)
    theta = _smooth_noise(rng, t, 1, 1.0)[:, 0]
    dtheta = np.gradient(theta, t)
    rel = m * Rotation.from_rotvec(-theta[:, None] * j1[None])  # frame 1 -> frame 2
    w2 = rel.apply(w1 + dtheta[:, None] * j1[None])
    return w1, w2, j1, j2


def test_hinge_fit_recovers_the_axes_exactly():
    w1, w2, j1, j2 = _hinge_data()
    rng = np.random.default_rng(1)
    # start 8° off in a random direction on each side
    start = [
        Rotation.from_rotvec(
            np.deg2rad(8) * Rotation.random(random_state=rng).apply([1, 0, 0])
        ).apply(j)
        for j in (j1, j2)
    ]
    w = np.ones(len(w1)) / len(w1)
    e1, e2, rms, ok = _hinge_fit(w1, w2, w, start[0], start[1], 0.5)
    assert bool(ok)
    for est, true in ((e1, j1), (e2, j2)):
        assert abs(np.dot(np.asarray(est), true)) > np.cos(1e-6)
    assert float(rms) < 1e-8


def test_hinge_fit_is_robust_to_sparse_transients():
    w1, w2, j1, j2 = _hinge_data(seed=3)
    rng = np.random.default_rng(4)
    bad = rng.random(len(w1)) < 0.05
    w2 = w2 + bad[:, None] * rng.normal(0.0, 2.0, w2.shape)  # 5 % of samples, 2 rad/s spikes
    w = np.ones(len(w1)) / len(w1)
    e1, e2, _, _ = _hinge_fit(w1, w2, w, j1, j2, 0.2)
    e1n, _, _, _ = _hinge_fit(w1, w2, w, j1, j2, 1e3)  # practically least squares
    err = np.rad2deg(np.arccos(min(1.0, abs(float(np.dot(np.asarray(e1), j1))))))
    err_ls = np.rad2deg(np.arccos(min(1.0, abs(float(np.dot(np.asarray(e1n), j1))))))
    assert err < 0.5 and err < err_ls, (err, err_ls)


def test_centre_fit_recovers_a_shared_point():
    """Two bodies share a point: the point's acceleration written in each sensor frame is
    ``a_s + Γ o``; generic motion recovers both lever arms exactly."""
    rng = np.random.default_rng(5)
    t = np.arange(800) / RATE
    o1, o2 = rng.normal(0, 0.2, 3), rng.normal(0, 0.2, 3)
    a_joint_w = _smooth_noise(rng, t, 3, 3.0) + np.array([0.0, 0.0, 9.81])
    r1 = Rotation.from_rotvec(_smooth_noise(rng, t, 3, 1.0))
    r2 = Rotation.from_rotvec(_smooth_noise(rng, t, 3, 1.0))
    out = []
    for r, o in ((r1, o1), (r2, o2)):
        w = _smooth_noise(rng, t, 3, 4.0)
        dw = np.gradient(w, t, axis=0)
        gam = np.cross(dw, o) + np.cross(w, np.cross(w, o))
        out.append((r.inv().apply(a_joint_w) - gam, w, dw))
    (a1, w1, dw1), (a2, w2, dw2) = out
    e1, e2, ok = jax.jit(_centre_fit)(a1, w1, dw1, a2, w2, dw2, np.ones(t.size) / t.size, 100.0)
    assert bool(ok)
    np.testing.assert_allclose(np.asarray(e1), o1, atol=1e-6)
    np.testing.assert_allclose(np.asarray(e2), o2, atol=1e-6)


def test_stride_frequency_is_the_anti_phase_of_the_legs():
    """Shank-like rates with a 2nd harmonic stronger than the fundamental: the power peak is
    the step frequency, the left-right anti-phase finds the stride."""
    t = np.arange(1500)
    f = 0.009  # cycles per sample
    left = 0.5 * np.sin(2 * np.pi * f * t) + 1.0 * np.sin(4 * np.pi * f * t + 0.3)
    right = 0.5 * np.sin(2 * np.pi * f * t + np.pi) + 1.0 * np.sin(
        4 * np.pi * f * t + 0.3 + 2 * np.pi
    )
    rates = np.stack([np.zeros_like(left), left, right], 1)
    w = np.ones(t.size)
    got = float(_stride_frequency(rates, w, ((1, 2),)))
    assert abs(got - f) < 0.05 * f, got
    power_only = float(_stride_frequency(rates, w, ()))
    assert abs(power_only - 2 * f) < 0.05 * f  # what a power peak would have picked


# --------------------------------------------------------------------------------------------
# simulated walks
# --------------------------------------------------------------------------------------------


def _walk(model, seed, mount_seed, length_m):
    from jaxmocap import default_skeleton

    sk = default_skeleton(1.75)
    rng = np.random.default_rng(mount_seed)
    mounts = sim.default_mounts(sk, _q(Rotation.random(7, random_state=rng)))
    params = sim.GaitParams(stand_start_s=2.0, stand_end_s=0.5)
    tr = sim.simulate_walk(
        sk, params, sim.straight(length_m), model, RATE, seed=seed, mounts=mounts
    )
    acc = np.stack([np.asarray(tr.sensors[p].acc) for p in PLACEMENTS], 1)
    gyr = np.stack([np.asarray(tr.sensors[p].gyr) for p in PLACEMENTS], 1)
    mag = np.stack([np.asarray(tr.sensors[p].mag) for p in PLACEMENTS], 1)
    t = np.asarray(tr.time_s)
    still = np.asarray(detect_still(gyr, acc, RATE))
    standing = still & (t < params.stand_start_s)
    walking = ~still & (t > params.stand_start_s)
    # the simulator's sidecar holds q_segment_sensor (framequat = q_world_segment ⊗ it)
    truth = _r(np.stack([np.asarray(tr.meta["sensor_to_segment"][p]) for p in PLACEMENTS])).inv()
    q_seg = np.stack([np.asarray(tr.reference[f"{p}_q"]) for p in PLACEMENTS], 1)
    q_true = np.stack([_q(_r(q_seg[:, i]) * truth[i].inv()) for i in range(7)], 1)
    # the calibration posture of the simulated standing (knees slightly flexed): the world
    # vertical in each segment frame, known like a protocol's posture
    up = np.stack([_r(q_seg[standing, i]).inv().apply([0, 0, 1]).mean(0) for i in range(7)])
    return dict(
        acc=acc,
        gyr=gyr,
        mag=mag,
        standing=standing,
        walking=walking,
        truth=truth,
        q_seg=q_seg,
        q_true=q_true,
        up=up,
        t=t,
    )


@pytest.fixture(scope="module")
def ideal():
    """A short walk of ideal units (no sensor error, no wobble, exact mounts)."""
    return _walk(sim.sensor_model("ideal"), seed=3, mount_seed=7, length_m=5.0)


@pytest.fixture(scope="module")
def walk():
    """Calibrated units (no constant bias / scale / iron errors), everything else on: noise, bias
    drift, quantisation, floor dipoles, extra random mount misalignment, soft tissue."""
    model = sim.sensor_model("mpu6050").without("bias", "scale_misalignment", "iron")
    w = _walk(model, seed=5, mount_seed=11, length_m=6.0)
    w["q6"] = np.asarray(
        ori.run_batched(ori.VqfConfig(use_mag=False), w["acc"], w["gyr"], None, 1 / RATE)
    )
    w["q9"] = np.asarray(ori.run_batched(ori.VqfConfig(), w["acc"], w["gyr"], w["mag"], 1 / RATE))
    return w


def _errors_deg(out, truth):
    return np.rad2deg((_r(out.q_sensor_segment).inv() * truth).magnitude())


def _align(w, q=None, **kw):
    q = w["q_true"] if q is None else q
    return align_segments(q, w["acc"], w["gyr"], w["standing"], w["walking"], **kw)


def test_detects_the_standing_period(walk):
    assert walk["standing"].sum() > 0.5 * RATE
    assert walk["walking"].sum() > 3 * RATE


def test_noise_free_walk_is_recovered_tightly(ideal):
    """Ideal units and true orientations: what is left is the method's own error (knees: the
    hinge fit is exact; pelvis: its walking direction from 3 s of walking; feet: the principal
    rotation axis)."""
    given = _errors_deg(
        _align(ideal, standing_up=ideal["up"], long_axis="standing"), ideal["truth"]
    )
    limit = np.array([1.0, 0.01, 0.01, 0.3, 0.01, 0.01, 0.3])
    assert np.all(given < limit), dict(zip(PLACEMENTS, given.round(3)))
    # no posture knowledge: thigh/shank through the joint centres (the finite-difference
    # angular acceleration at 100 Hz limits them)
    centres = _errors_deg(_align(ideal, sampling_rate_hz=RATE), ideal["truth"])
    assert np.all(centres < np.maximum(limit, 0.5)), dict(zip(PLACEMENTS, centres.round(3)))
    # the upright assumption is the simulated standing posture's error, no more
    upright = _errors_deg(_align(ideal, long_axis="standing"), ideal["truth"])
    pitch = np.rad2deg(np.arctan2(np.abs(ideal["up"][:, 0]), ideal["up"][:, 2]))
    legs = [1, 2, 4, 5]
    np.testing.assert_allclose(upright[legs], pitch[legs], atol=0.05)
    assert np.all(pitch[legs] > 2.0)  # the simulated standing has the knees flexed


def test_calibrated_walk_within_2_deg_every_segment(walk):
    """A few steps of calibrated units with the 6-axis filter's orientations: all seven segments
    within 2° with the posture given, and without any posture knowledge (joint centres)."""
    for kw in (dict(standing_up=walk["up"], long_axis="standing"), dict(sampling_rate_hz=RATE)):
        out = _align(walk, walk["q6"], **kw)
        err = _errors_deg(out, walk["truth"])
        assert np.all(err < 2.0), (kw.keys(), dict(zip(PLACEMENTS, err.round(2))))
        assert np.all(np.asarray(out.ok))
        h = np.asarray(out.hinge_residual_rad_s)
        assert np.all(np.isfinite(h[[1, 2, 4, 5]])) and np.all(np.isnan(h[[0, 3, 6]]))


def test_signs_on_both_legs(walk):
    """y points left on both legs (and x forward), with and without the posture."""
    for kw in (dict(standing_up=walk["up"], long_axis="standing"), dict(long_axis="standing")):
        r_est = _r(np.asarray(_align(walk, walk["q6"], **kw).q_sensor_segment))
        for i in range(7):
            for axis in ([0, 1, 0], [1, 0, 0]):
                cos = np.dot(r_est[i].apply(axis), walk["truth"][i].apply(axis))
                assert cos > 0.99, (PLACEMENTS[i], axis, cos)


def test_invariant_to_each_sensors_world_heading(walk):
    """Each sensor's world turned about the vertical by its own angle (a 6-axis filter's
    arbitrary heading): the mounting rotations do not change."""
    rng = np.random.default_rng(2)
    yaw = rng.uniform(-np.pi, np.pi, 7)
    qz = _q(Rotation.from_rotvec(np.outer(yaw, [0, 0, 1])))
    q_rot = np.asarray(quat_mul(np.broadcast_to(qz, walk["q6"].shape), walk["q6"]))
    kw = dict(sampling_rate_hz=RATE)
    a = _align(walk, walk["q6"], **kw)
    b = _align(walk, q_rot, **kw)
    ang = np.rad2deg((_r(a.q_sensor_segment).inv() * _r(b.q_sensor_segment)).magnitude())
    assert np.all(ang < 1e-6), ang


def test_equivariant_under_a_remounted_sensor(walk):
    """Rotating one unit on its segment by ``M`` (its readings become ``Mᵀ`` of them) turns its
    estimated ``q_sensor_segment`` into ``Mᵀ ⊗ q`` and leaves the others unchanged."""
    m = Rotation.from_rotvec([0.4, -1.1, 0.7])
    i = PLACEMENTS.index("shank_l")
    acc, gyr, q6 = walk["acc"].copy(), walk["gyr"].copy(), walk["q6"].copy()
    acc[:, i] = m.inv().apply(acc[:, i])
    gyr[:, i] = m.inv().apply(gyr[:, i])
    q6[:, i] = _q(_r(q6[:, i]) * m)
    a = _align(walk, walk["q6"], sampling_rate_hz=RATE)
    b = align_segments(q6, acc, gyr, walk["standing"], walk["walking"], sampling_rate_hz=RATE)
    expect = _r(a.q_sensor_segment)
    expect = Rotation.concatenate([expect[:i], m.inv() * expect[i : i + 1], expect[i + 1 :]])
    ang = np.rad2deg((expect.inv() * _r(b.q_sensor_segment)).magnitude())
    assert np.all(ang < 1e-5), ang


def test_derivative_through_the_fits_matches_finite_differences(walk):
    """``d q_sensor_segment / dθ`` for the thigh unit turned by θ about a fixed axis (through
    the hinge and joint-centre solves, implicit differentiation): finite, equal to central
    differences, and equal to the analytic rate of the equivariance ``Mᵀ(θ) ⊗ q``."""
    i = PLACEMENTS.index("thigh_l")
    axis = np.array([0.3, -0.5, 0.8]) / np.linalg.norm([0.3, -0.5, 0.8])
    t = walk["t"].size
    dtype = jnp.float64
    sw = jnp.asarray(walk["standing"], dtype)
    ww = jnp.asarray(walk["walking"], dtype)
    is_leg = jnp.asarray([p != "pelvis" for p in PLACEMENTS])
    up = jnp.zeros((7, 3), dtype).at[:, 2].set(1.0)
    joints = ((0, 1), (1, 2), (2, 3), (0, 4), (4, 5), (5, 6))
    long_axes = ((1, 0, 1), (2, 1, 2), (4, 3, 4), (5, 4, 5))
    acc0, gyr0, q0 = (jnp.asarray(walk[k]) for k in ("acc", "gyr", "q6"))

    def f(theta):
        half = 0.5 * theta
        mq = jnp.concatenate([jnp.cos(half)[None], jnp.sin(half) * jnp.asarray(axis)])
        mq_inv = jnp.broadcast_to(mq * jnp.asarray([1.0, -1, -1, -1]), (t, 4))
        rot_inv = lambda v: quat_rotate_fast(mq_inv, v)  # noqa: E731
        acc = acc0.at[:, i].set(rot_inv(acc0[:, i]))
        gyr = gyr0.at[:, i].set(rot_inv(gyr0[:, i]))
        q = q0.at[:, i].set(quat_mul(q0[:, i], jnp.broadcast_to(mq, (t, 4))))
        q_ss = A._align(
            q,
            acc,
            gyr,
            sw,
            ww,
            is_leg,
            up,
            q,
            jnp.asarray(0.5, dtype),
            jnp.asarray(0.5, dtype),
            jnp.asarray(1 / RATE, dtype),
            pelvis_idx=0,
            pairs=((1, 2), (4, 5)),
            options=("coherence", True),
            joints=joints,
            long_axes=long_axes,
            lr_pairs=((1, 4), (2, 5), (3, 6)),
        )[0]
        return q_ss[i] * jnp.sign(q_ss[i, 0])

    th = 0.2
    _, tangent = jax.jvp(f, (jnp.asarray(th),), (jnp.asarray(1.0),))
    tangent = np.asarray(tangent)
    assert np.all(np.isfinite(tangent))
    h = 1e-4
    fd = (np.asarray(f(jnp.asarray(th + h))) - np.asarray(f(jnp.asarray(th - h)))) / (2 * h)
    np.testing.assert_allclose(tangent, fd, atol=2e-5)
    # analytic: q(θ) = Mᵀ(θ) ⊗ q(0) turns at unit rate about -axis (in the sensor frame)
    q_conj = np.asarray(f(jnp.asarray(th))) * np.array([1.0, -1, -1, -1])
    omega = 2 * (quat_mul(jnp.asarray(tangent), jnp.asarray(q_conj)))[1:]
    np.testing.assert_allclose(np.asarray(omega), -axis, atol=1e-4)


def test_standing_only_is_a_clear_error(walk):
    st = walk["standing"]
    with pytest.raises(ValueError, match="no walking"):
        align_segments(walk["q6"], walk["acc"], walk["gyr"], st, st)
    with pytest.raises(ValueError, match="standing"):
        align_segments(walk["q6"], walk["acc"], walk["gyr"], np.zeros_like(st), walk["walking"])
    with pytest.raises(ValueError, match="sampling_rate_hz"):
        _align(walk, walk["q6"], long_axis="joint_centres")
    with pytest.raises(ValueError, match="pelvis_heading"):
        _align(walk, walk["q6"], pelvis_heading="compass")
    with pytest.raises(ValueError, match="long_axis"):
        _align(walk, walk["q6"], long_axis="vertical")


def test_former_method_still_available(walk):
    """The former defaults stay reachable by keyword (and are worse on the thighs)."""
    old = dict(pelvis_heading="acceleration", knee_hinge=False, remove_gyro_bias=False)
    out = _align(walk, walk["q6"], standing_up=walk["up"], q_heading_reference=walk["q9"], **old)
    new = _align(walk, walk["q6"], standing_up=walk["up"], long_axis="standing")
    e_old, e_new = _errors_deg(out, walk["truth"]), _errors_deg(new, walk["truth"])
    assert np.all(np.isnan(np.asarray(out.hinge_residual_rad_s)))
    assert e_new[[1, 4]].max() < e_old[[1, 4]].max()


def test_tie_headings_removes_a_slow_heading_drift(walk):
    out = _align(walk, walk["q6"], standing_up=walk["up"], long_axis="standing")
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
