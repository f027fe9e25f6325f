"""The whole-trial smoother (:func:`jaxmocap.displacement.smooth_trajectories`): it recovers a
known walk from a perturbed start, and it is the same under jit, vmap and grad."""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxmocap import default_skeleton
from jaxmocap.displacement import TrialSmootherConfig, smooth_trajectories
from jaxmocap.rotations import quat_exp

RATE = 100.0
OFFSET = np.array([[-0.1, 0.0, 0.05], [0.08, 0.0, 0.03], [0.08, 0.0, 0.03]])


def synthetic_walk(n: int, speed: float = 0.6) -> dict:
    """A straight walk on which every residual of the smoother is zero: the pelvis at constant
    speed, each ankle still in stance and lifted on a smooth arc in swing (0.4 s of each 1 s
    stride), thigh and shank from the two-link inverse kinematics in the sagittal plane
    (pelvis and feet level), accelerometers the exact second differences of the sensor points
    plus gravity."""
    sk = default_skeleton(1.75)
    thigh, shank = float(sk.thigh_m[0]), float(sk.shank_m[0])
    width = float(sk.hip_width_m)
    t = np.arange(n) / RATE
    h = 0.85 * (thigh + shank)
    pelvis = np.stack([speed * t, 0 * t, h + 0 * t], -1)
    ankles = np.zeros((n, 2, 3))
    stance = np.zeros((n, 2), bool)
    for i, phase in enumerate((0.0, 0.5)):
        u = t + phase
        f = u - np.floor(u)
        swing = f < 0.4
        s = np.clip(f / 0.4, 0, 1)
        progress = np.where(swing, 0.5 * (1 - np.cos(np.pi * s)), 1.0)
        x = (np.floor(u) - phase + progress - 0.5) * speed
        z = np.where(swing, 0.05 * np.sin(np.pi * s) ** 2, 0.0)
        ankles[:, i] = np.stack([x, (0.5 - i) * width + 0 * t, z], -1)
        stance[:, i] = ~swing
    q = np.zeros((n, 7, 4))
    q[..., 0] = 1.0
    for i, (it, ish) in enumerate(((1, 2), (4, 5))):
        d = ankles[:, i] - pelvis - np.array([0.0, (0.5 - i) * width, 0.0])
        r = np.hypot(d[:, 0], d[:, 2])
        knee = np.pi - np.arccos((thigh**2 + shank**2 - r**2) / (2 * thigh * shank))
        th = np.arctan2(d[:, 0], -d[:, 2]) + np.arcsin(shank * np.sin(knee) / r)
        for seg, pitch in ((it, th), (ish, th - knee)):  # forward pitch: about -y
            q[:, seg] = np.asarray(quat_exp(np.stack([0 * pitch, -pitch, 0 * pitch], -1)))
    points = np.concatenate([pelvis[:, None], ankles], 1) + OFFSET[None]
    acc = np.zeros((n, 3, 3))
    acc[1:-1] = (points[2:] - 2 * points[1:-1] + points[:-2]) * RATE**2
    acc[0], acc[-1] = acc[1], acc[-2]
    acc[..., 2] += 9.80665
    return dict(
        sk=sk,
        q=q,
        q_sensor=q[:, [0, 3, 6]],
        acc=acc,
        stance=stance.astype(float),
        pelvis=pelvis,
        ankles=ankles,
        t=t,
    )


def perturbation(t: np.ndarray) -> np.ndarray:
    """A smooth, zero-mean error of the forward estimate (drift, sway): up to 10 cm."""
    u = t / t[-1]
    return np.stack(
        [0.2 * (u - 0.5), 0.1 * np.sin(2 * np.pi * u), 0.05 * np.cos(2 * np.pi * u)], -1
    )


def _solve(cfg, w, pelvis0, ankles0):
    return smooth_trajectories(
        cfg, w["sk"], w["q"], w["q_sensor"], w["acc"], w["stance"], pelvis0, ankles0, OFFSET, RATE
    )


_solve_jit = eqx.filter_jit(_solve)


def test_recovers_a_known_walk_from_a_perturbed_start():
    w = synthetic_walk(300)
    d = perturbation(w["t"])
    ankle_d = d[:, None] + 0.02 * np.sin(7 * w["t"] / w["t"][-1])[:, None, None]
    cfg = TrialSmootherConfig(knot_s=0.05, cg_max_steps=2000)
    sol = _solve_jit(cfg, w, w["pelvis"] + d, w["ankles"] + ankle_d)
    assert float(sol.cost_final) < 0.1 * float(sol.cost_initial)
    # the 10 cm error is gone to below a centimetre (what is left: the spline's smoothing of
    # the stance-swing corners and the weak prior's pull on the start position, which nothing
    # else in the data sees)
    for est, true in ((sol.pelvis_m, w["pelvis"]), (sol.ankles_m, w["ankles"])):
        err = np.linalg.norm(np.asarray(est) - true, axis=-1)
        assert np.sqrt(np.mean(err**2)) < 8e-3 and err.max() < 1.5e-2
    np.testing.assert_allclose(sol.q_world_segment, w["q"], atol=1e-12)


def test_a_tilted_foot_is_corrected():
    """A foot sensor whose orientation is tilted by 2° reads gravity into the horizontal (0.34
    m/s²), which stance and the chain contradict: the correction finds the tilt."""
    w = synthetic_walk(300)
    tilt = np.array([0.0, np.deg2rad(2.0), 0.0])
    dq = np.asarray(quat_exp(-tilt))
    from jaxmocap.rotations import quat_mul

    w["q"] = np.array(w["q"])
    w["q"][:, 3] = np.asarray(quat_mul(dq, w["q"][:, 3]))
    w["q_sensor"] = w["q"][:, [0, 3, 6]]
    cfg = TrialSmootherConfig(knot_s=0.05, cg_max_steps=2000, correct_orientation=True)
    sol = _solve_jit(cfg, w, w["pelvis"], w["ankles"])
    theta = np.asarray(sol.theta_rad)[:, 1]  # foot_l
    np.testing.assert_allclose(np.median(theta, axis=0), tilt, atol=np.deg2rad(0.3))


def _tiny():
    w = synthetic_walk(60)
    d = 0.3 * perturbation(w["t"])
    return w, w["pelvis"] + d, w["ankles"] + d[:, None]


def test_jit_equals_eager_and_vmap_equals_each():
    w, p0, a0 = _tiny()
    cfg = TrialSmootherConfig()
    eager = _solve(cfg, w, p0, a0)
    jitted = _solve_jit(cfg, w, p0, a0)
    np.testing.assert_allclose(jitted.pelvis_m, eager.pelvis_m, rtol=1e-6, atol=1e-6)
    p0b = np.stack([p0, p0 + np.array([0.05, 0.0, 0.0])])
    a0b = np.stack([a0, a0 - 0.02])
    batched = eqx.filter_jit(eqx.filter_vmap(lambda p, a: _solve(cfg, w, p, a)))(p0b, a0b)
    for i in range(2):
        one = _solve_jit(cfg, w, p0b[i], a0b[i])
        np.testing.assert_allclose(batched.pelvis_m[i], one.pelvis_m, rtol=1e-6, atol=1e-6)
        np.testing.assert_allclose(batched.ankles_m[i], one.ankles_m, rtol=1e-6, atol=1e-6)


def test_grad_matches_finite_differences():
    """d(mean smoothed pelvis height)/d(thigh length): through the chain residual, by the
    implicit function theorem, against central differences."""
    w, p0, a0 = _tiny()
    cfg = TrialSmootherConfig(dense_adjoint=True, cg_max_steps=2000, fit_offset=False)

    def height(thigh):
        sk = eqx.tree_at(lambda s: s.thigh_m, w["sk"], jnp.stack([thigh, thigh]))
        sol = smooth_trajectories(
            cfg, sk, w["q"], w["q_sensor"], w["acc"], w["stance"], p0, a0, OFFSET, RATE
        )
        return jnp.mean(sol.pelvis_m[:, 2])

    x = jnp.asarray(float(w["sk"].thigh_m[0]))
    g = jax.jit(jax.grad(height))(x)
    f = jax.jit(height)
    eps = 1e-3  # the solves are exact to the CG tolerance: a wider step keeps that out
    fd = (f(x + eps) - f(x - eps)) / (2 * eps)
    assert abs(float(fd)) > 0.05  # the chain carries it: a longer thigh lifts the pelvis
    np.testing.assert_allclose(g, fd, rtol=2e-3)


def test_bad_shapes_and_configs_are_refused():
    w, p0, a0 = _tiny()
    cfg = TrialSmootherConfig()
    with pytest.raises(ValueError, match="pelvis_m must have shape"):
        smooth_trajectories(
            cfg, w["sk"], w["q"], w["q_sensor"], w["acc"], w["stance"], p0[:-1], a0, OFFSET, RATE
        )
    with pytest.raises(ValueError, match="knot_s"):
        TrialSmootherConfig(knot_s=0.0)


def test_process_with_the_smoother_equals_smooth_trial_on_its_forward_result():
    """``DisplacementConfig(smoother=...)`` is ``smooth_trial`` after the forward methods;
    ``process_cohort`` refuses it before any trial is read."""
    pytest.importorskip("mujoco")
    from jaxmocap import DisplacementConfig, default_skeleton, process, process_cohort
    from jaxmocap.displacement import TrialSmootherConfig, smooth_trial
    from jaxmocap.pipeline import ProcessConfig
    from jaxmocap.sim import GaitParams, simulate_walk, straight

    walk = simulate_walk(default_skeleton(1.75), GaitParams(), straight(3.0), "mpu6050", 50.0, 2)
    sm = TrialSmootherConfig(max_steps=2)
    forward = process(walk)
    both = process(walk, ProcessConfig(displacement=DisplacementConfig(smoother=sm)))
    alone, _ = smooth_trial(walk, forward, sm)
    np.testing.assert_allclose(both.displacements["forward"], forward.pelvis_m, rtol=0, atol=0)
    np.testing.assert_allclose(both.pelvis_m, alone.pelvis_m, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(both.feet_m, alone.feet_m, rtol=1e-9, atol=1e-9)
    cfg = ProcessConfig(displacement=DisplacementConfig(smoother=sm))
    with pytest.raises(ValueError, match="once per trial length"):
        process_cohort(["never_read.parquet"], cfg, "never_written")
