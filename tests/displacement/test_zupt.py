"""Foot INS with zero-velocity updates on an analytic walking foot."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxmocap as jm
from jaxmocap.conventions import GRAVITY_M_S2
from jaxmocap.displacement import ZuptConfig, zupt_run

RATE = 200.0


def analytic_foot(n_steps=10, step_m=1.3, stride_s=1.1, stance_frac=0.6, heading=0.4, rate=RATE):
    """Foot: still in stance; in swing moves ``step_m`` forward along ``heading`` with a
    minimum-jerk profile, lifts 8 cm and pitches by up to 30 degrees. Returns exact IMU data."""
    dt = 1.0 / rate
    stand = 1.0
    total = 2 * stand + n_steps * stride_s
    t = np.arange(0.0, total, dt)
    s = np.zeros_like(t)  # forward progress (m)
    s_d = np.zeros_like(t)
    s_dd = np.zeros_like(t)
    z = np.zeros_like(t)
    z_d = np.zeros_like(t)
    z_dd = np.zeros_like(t)
    th = np.zeros_like(t)  # pitch about the lateral axis
    th_d = np.zeros_like(t)
    stance = np.ones_like(t, dtype=bool)
    for k in range(n_steps):
        t0 = stand + k * stride_s + stance_frac * stride_s
        T = (1 - stance_frac) * stride_s
        m = (t >= t0) & (t < t0 + T)
        stance[m] = False
        u = (t[m] - t0) / T
        s[m] = k * step_m + step_m * (10 * u**3 - 15 * u**4 + 6 * u**5)
        s_d[m] = step_m * (30 * u**2 - 60 * u**3 + 30 * u**4) / T
        s_dd[m] = step_m * (60 * u - 180 * u**2 + 120 * u**3) / T**2
        z[m] = 0.08 * np.sin(np.pi * u) ** 2
        z_d[m] = 0.08 * np.pi * np.sin(2 * np.pi * u) / T
        z_dd[m] = 0.08 * 2 * np.pi**2 * np.cos(2 * np.pi * u) / T**2
        th[m] = 0.5 * np.sin(np.pi * u) ** 2
        th_d[m] = 0.5 * np.pi * np.sin(2 * np.pi * u) / T
        after = t >= t0 + T
        s[after] = (k + 1) * step_m
    fwd = np.array([np.cos(heading), np.sin(heading), 0.0])
    left = np.array([-np.sin(heading), np.cos(heading), 0.0])
    pos = s[:, None] * fwd + z[:, None] * np.array([0, 0, 1.0])
    acc_w = s_dd[:, None] * fwd + z_dd[:, None] * np.array([0, 0, 1.0])
    # orientation: heading yaw, then pitch th about the foot's lateral (y) axis (toes down > 0)
    q_yaw = np.stack(
        [np.cos(heading / 2) * np.ones_like(t), 0 * t, 0 * t, np.sin(heading / 2) + 0 * t], -1
    )
    q_pitch = np.stack([np.cos(th / 2), 0 * t, np.sin(th / 2), 0 * t], -1)
    q = np.asarray(jm.rotations.quat_mul(q_yaw, q_pitch))
    f_world = acc_w + np.array([0, 0, GRAVITY_M_S2])
    acc = np.asarray(jm.rotations.quat_rotate(jm.rotations.quat_conj(q), f_world))
    gyr = np.zeros((t.size, 3))
    gyr[:, 1] = th_d  # body rate of a pure pitch about body y
    del left
    return t, acc, gyr, stance, pos, q


def test_noise_free_walk_is_tracked():
    t, acc, gyr, stance, pos, q = analytic_foot()
    out = zupt_run(ZuptConfig(), acc, gyr, stance, 1.0 / RATE, heading_rad=0.4)
    err = np.linalg.norm(np.asarray(out.pos)[-1] - pos[-1])
    dist = np.linalg.norm(pos[-1] - pos[0])
    assert dist == pytest.approx(13.0)
    assert err / dist < 0.005
    np.testing.assert_allclose(np.asarray(out.vel)[stance], 0.0, atol=0.02)
    assert np.max(np.asarray(jm.rotations.quat_angle_between(out.q, q))) < np.deg2rad(1.0)


def test_noise_and_bias_drift_is_bounded_by_zupts():
    t, acc, gyr, stance, pos, q = analytic_foot(n_steps=12)
    rng = np.random.default_rng(0)
    acc_n = acc + rng.normal(scale=0.05, size=acc.shape) + np.array([0.02, -0.01, 0.03])
    gyr_n = gyr + rng.normal(scale=0.005, size=gyr.shape)
    dt = 1.0 / RATE
    with_zupt = zupt_run(ZuptConfig(), acc_n, gyr_n, stance, dt, heading_rad=0.4)
    without = zupt_run(ZuptConfig(), acc_n, gyr_n, np.zeros_like(stance), dt, heading_rad=0.4)
    e_z = np.linalg.norm(np.asarray(with_zupt.pos)[-1] - pos[-1])
    e_n = np.linalg.norm(np.asarray(without.pos)[-1] - pos[-1])
    dist = np.linalg.norm(pos[-1] - pos[0])
    assert e_z / dist < 0.02
    assert e_n > 20 * e_z  # free integration drifts quadratically
    assert np.all(np.isfinite(np.asarray(with_zupt.pos_std)))


def test_variable_dt_and_jit_vmap():
    t, acc, gyr, stance, pos, _ = analytic_foot(n_steps=3)
    dt = np.full(t.size, 1.0 / RATE)
    run = jax.jit(lambda a, g, s, d: zupt_run(ZuptConfig(), a, g, s, d, heading_rad=0.4).pos)
    p1 = run(acc, gyr, stance.astype(float), dt)
    batch = jax.vmap(run)(
        jnp.stack([acc, acc]),
        jnp.stack([gyr, gyr]),
        jnp.stack([stance, stance]).astype(float),
        jnp.stack([dt, dt]),
    )
    np.testing.assert_allclose(batch[1], p1, atol=1e-12)


def test_gradient_wrt_noise_and_soft_stance_matches_fd():
    t, acc, gyr, stance, pos, _ = analytic_foot(n_steps=2)
    rng = np.random.default_rng(1)
    acc = acc + rng.normal(scale=0.05, size=acc.shape)
    target = pos[-1]
    w0 = np.where(stance, 0.9, 0.0)

    def loss(log_sz, w_scale):
        cfg = ZuptConfig(sigma_zupt=jnp.exp(log_sz))
        out = zupt_run(cfg, acc, gyr, w0 * w_scale, 1.0 / RATE, heading_rad=0.4)
        return jnp.sum((out.pos[-1] - target) ** 2)

    g = jax.grad(loss, argnums=(0, 1))(np.log(0.01), 1.0)
    assert all(np.isfinite(float(x)) for x in g)
    h = 1e-5
    fd0 = (loss(np.log(0.01) + h, 1.0) - loss(np.log(0.01) - h, 1.0)) / (2 * h)
    fd1 = (loss(np.log(0.01), 1.0 + h) - loss(np.log(0.01), 1.0 - h)) / (2 * h)
    np.testing.assert_allclose(g[0], fd0, rtol=1e-3, atol=1e-10)
    np.testing.assert_allclose(g[1], fd1, rtol=1e-3, atol=1e-10)


def test_bad_shapes():
    with pytest.raises(ValueError, match=r"acc and gyr must both have shape \(T, 3\)"):
        zupt_run(ZuptConfig(), np.zeros((10, 3)), np.zeros((9, 3)), np.zeros(10), 0.01)
    with pytest.raises(ValueError, match=r"stance must have shape \(10,\)"):
        zupt_run(ZuptConfig(), np.zeros((10, 3)), np.zeros((10, 3)), np.zeros(9), 0.01)
