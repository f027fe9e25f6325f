"""Offline RTS smoother over the foot INS, and the sampling noise of the foot INS.

References: a dense Gaussian conditioning of the same linear model (the smoother must equal it),
an analytic walking foot with exact IMU data (``test_zupt.analytic_foot``), finite differences.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import tol
from test_zupt import RATE, analytic_foot

from jaxmocap.displacement import (
    ZuptConfig,
    ZuptState,
    calibrate_sampling_noise,
    stance_runs,
    zupt_run,
    zupt_smooth,
)
from jaxmocap.displacement._smoother import rts_gain, smooth_from


def mid_stance_strides(pos, stance):
    runs = stance_runs(stance)
    m = [(a + b - 1) // 2 for a, b in runs]
    return np.array([np.linalg.norm(pos[j, :2] - pos[i, :2]) for i, j in zip(m[:-1], m[1:])])


# --- exactness on a linear-Gaussian case ------------------------------------------------------


@pytest.mark.parametrize("shape", ["directional", "isotropic"])
def test_smoother_equals_dense_gaussian_conditioning(shape):
    """No gravity, no rotation and an attitude prior of exactly zero: position and velocity form
    an exactly linear-Gaussian system (x_k = A x_{k-1} + b_k + w_k, ZUPTs z = v + r). The RTS
    result must equal the posterior mean and std of the dense joint Gaussian of all states."""
    rng = np.random.default_rng(3)
    n, dt = 36, 0.02
    acc = rng.normal(scale=0.8, size=(n, 3))
    gyr = np.zeros((n, 3))
    w = np.zeros(n)
    w[10:16] = 1.0
    w[28:] = 0.5  # soft updates: noise sigma^2 / w
    cfg = ZuptConfig(
        sigma_acc=0.3,
        sigma_gyr=0.0,
        sigma_zupt=0.05,
        gravity=0.0,
        acc_sampling_noise=0.5,
        sampling_noise=shape,
    )
    P0 = np.zeros((15, 15))
    P0[:3, :3] = np.diag([1e-4, 2e-4, 3e-4])
    P0[3:6, 3:6] = np.diag([1e-2, 2e-2, 5e-3])
    P0[0:3, 3:6] = P0[3:6, 0:3] = np.diag([5e-4, -3e-4, 1e-4])
    z3 = jnp.zeros(3)
    q0 = jnp.asarray([1.0, 0.0, 0.0, 0.0])
    s0 = ZuptState(z3, z3, q0, jnp.asarray(P0), z3, jnp.zeros(()), z3, jnp.asarray(acc[0]), z3)
    out = smooth_from(cfg, s0, jnp.asarray(acc), jnp.asarray(gyr), jnp.full(n, dt), jnp.asarray(w))

    # dense reference: eps = (x_init, w_0, ..., w_{n-1}), x_k = A^{k+1} x_init + sum A^{k-j} w_j
    A = np.block([[np.eye(3), dt * np.eye(3)], [np.zeros((3, 3)), np.eye(3)]])
    da = np.diff(acc, axis=0, prepend=acc[:1])
    if shape == "directional":  # attitude stays the identity: world frame = sensor frame
        qv = [(0.3**2 * np.eye(3) + 0.25 * np.outer(d, d)) * dt**2 for d in da]
    else:
        qv = [(0.3**2 + 0.25 * d @ d) * dt**2 * np.eye(3) for d in da]
    mean = np.zeros((n, 6))
    x = np.zeros(6)
    for k in range(n):
        x = A @ x + np.concatenate([0.5 * acc[k] * dt**2, acc[k] * dt])
        mean[k] = x
    M = np.zeros((6 * n, 6 * (n + 1)))
    Apow = [np.linalg.matrix_power(A, p) for p in range(n + 1)]
    for k in range(n):
        M[6 * k : 6 * k + 6, 0:6] = Apow[k + 1]
        for j in range(k + 1):
            M[6 * k : 6 * k + 6, 6 * (j + 1) : 6 * (j + 2)] = Apow[k - j]
    S_eps = np.zeros((6 * (n + 1), 6 * (n + 1)))
    S_eps[:6, :6] = P0[:6, :6]
    for j in range(n):
        S_eps[6 * (j + 1) + 3 : 6 * (j + 2), 6 * (j + 1) + 3 : 6 * (j + 2)] = qv[j]
    S = M @ S_eps @ M.T
    rows = [k for k in range(n) if w[k] > 0]
    H = np.zeros((3 * len(rows), 6 * n))
    Rm = np.zeros((3 * len(rows), 3 * len(rows)))
    for i, k in enumerate(rows):
        H[3 * i : 3 * i + 3, 6 * k + 3 : 6 * k + 6] = np.eye(3)
        Rm[3 * i : 3 * i + 3, 3 * i : 3 * i + 3] = 0.05**2 / w[k] * np.eye(3)
    m = mean.reshape(-1)
    G = S @ H.T @ np.linalg.inv(H @ S @ H.T + Rm)
    post = (m + G @ (0.0 - H @ m)).reshape(n, 6)
    cov = S - G @ H @ S
    std = np.sqrt(np.diagonal(cov).reshape(n, 6)[:, :3])
    np.testing.assert_allclose(np.asarray(out.pos), post[:, :3], rtol=1e-9, atol=1e-11)
    np.testing.assert_allclose(np.asarray(out.vel), post[:, 3:], rtol=1e-9, atol=1e-11)
    np.testing.assert_allclose(np.asarray(out.pos_std), std, rtol=1e-8, atol=1e-11)


def test_rts_gain_decouples_zero_variance_states(dtype):
    rng = np.random.default_rng(0)
    B = rng.normal(size=(4, 4))
    P = np.zeros((6, 6))
    P[:4, :4] = B @ B.T + 0.1 * np.eye(4)
    F = np.eye(6) + 0.1 * rng.normal(size=(6, 6))
    F[4:, :] = 0.0
    F[4:, 4:] = np.eye(2)  # states 4, 5: zero variance, no process noise (disabled biases)
    F[:4, 4:] = 0.3
    Q = np.diag([0.01, 0.02, 0.0, 0.05, 0.0, 0.0])
    Q[0, 1] = Q[1, 0] = 0.005
    C, P_pred = rts_gain(jnp.asarray(P, dtype), jnp.asarray(F, dtype), jnp.asarray(Q, dtype))
    Pp = F @ P @ F.T + Q
    ref = P[:, :4] @ F[:4, :4].T @ np.linalg.inv(Pp[:4, :4])  # the informative block
    assert C.dtype == dtype
    np.testing.assert_allclose(np.asarray(P_pred), Pp, **tol(dtype))
    np.testing.assert_allclose(
        np.asarray(C)[:, :4],
        ref,
        rtol=1e-8 if dtype == np.float64 else 2e-4,
        atol=1e-6 if dtype == np.float32 else 1e-12,
    )
    np.testing.assert_array_equal(np.asarray(C)[:, 4:], 0.0)


# --- walking foot ------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def noisy_walk():
    t, acc, gyr, stance, pos, q = analytic_foot(n_steps=6)
    rng = np.random.default_rng(7)
    acc_n = acc + rng.normal(scale=0.1, size=acc.shape) + np.array([0.04, -0.03, 0.02])
    gyr_n = gyr + rng.normal(scale=0.01, size=gyr.shape) + np.array([0.003, -0.002, 0.0])
    return t, acc_n, gyr_n, stance, pos, acc, gyr


def test_smoother_tracks_the_swing_better_than_the_filter(noisy_walk):
    """The filter drifts through each swing and snaps back at the next ZUPT; the smoother spreads
    that correction over the swing. Stride lengths between mid-stances are what both get from
    the stances around them: the smoother must not make them worse."""
    t, acc, gyr, stance, pos, acc0, gyr0 = noisy_walk
    cfg = ZuptConfig(acc_sampling_noise=0.5, gyr_sampling_noise=0.5)
    filt = zupt_run(cfg, acc, gyr, stance, 1.0 / RATE, heading_rad=0.4)
    smo = zupt_smooth(cfg, acc, gyr, stance, 1.0 / RATE, heading_rad=0.4)
    # the noise-induced swing error: against the same INS on the exact readings (the analytic
    # samples are not exactly a strapdown integration: ~1 cm per swing even noise-free), relative
    # to the stride's opening mid-stance, in horizontal distance from it and height (heading,
    # which no ZUPT can see, taken out)
    clean = np.asarray(zupt_run(cfg, acc0, gyr0, stance, 1.0 / RATE, heading_rad=0.4).pos)
    runs = stance_runs(stance)
    e_f, e_s = [], []
    for (a0, b0), (a1, _) in zip(runs[:-1], runs[1:]):
        m0 = (a0 + b0 - 1) // 2
        sw = np.arange(b0, a1)
        for est, out in ((filt, e_f), (smo, e_s)):
            p = np.asarray(est.pos)
            d, d_ref = p[sw] - p[m0], clean[sw] - clean[m0]
            dh = np.linalg.norm(d[:, :2], axis=1) - np.linalg.norm(d_ref[:, :2], axis=1)
            out.append(np.hypot(dh, d[:, 2] - d_ref[:, 2]))
    e_f, e_s = np.concatenate(e_f), np.concatenate(e_s)
    # measured: 2.7 mm vs 4.9 mm RMSE
    assert np.sqrt(np.mean(e_s**2)) < 0.7 * np.sqrt(np.mean(e_f**2)), (e_s.max(), e_f.max())
    assert np.all(np.isfinite(np.asarray(smo.vel)))
    ref_len = mid_stance_strides(pos, stance)
    err_f = np.abs(mid_stance_strides(np.asarray(filt.pos), stance) - ref_len)
    err_s = np.abs(mid_stance_strides(np.asarray(smo.pos), stance) - ref_len)
    assert err_s.mean() <= err_f.mean() + 5e-4 and err_s.max() < 0.01
    # the smoothed std is never larger than the filtered one, and both agree at the last sample
    assert np.all(np.asarray(smo.pos_std) <= np.asarray(filt.pos_std) + 1e-12)
    np.testing.assert_allclose(np.asarray(smo.pos)[-1], np.asarray(filt.pos)[-1], atol=1e-12)
    # ZuptConfig(smoother=True) routes zupt_run to the smoother
    via = zupt_run(
        ZuptConfig(acc_sampling_noise=0.5, gyr_sampling_noise=0.5, smoother=True),
        acc,
        gyr,
        stance,
        1.0 / RATE,
        heading_rad=0.4,
    )
    np.testing.assert_allclose(np.asarray(via.pos), np.asarray(smo.pos), atol=1e-12)


def test_sampling_noise_puts_a_landing_impulse_at_the_landing():
    """An impact the samples do not resolve leaves a velocity error at the landing, not a drift
    over the swing. The white-noise filter turns the velocity innovation at the next ZUPT into a
    position correction ``≈ δv T/2`` over the swing and shortens the stride; with the sampling
    noise the uncertainty sits at the jump and the stride stays right (filter and smoother)."""
    t, acc, gyr, stance, pos, q = analytic_foot(n_steps=4)
    acc = acc.copy()
    runs = stance_runs(stance)
    for a, _ in runs[1:]:
        acc[a - 3, 0] -= 0.25 * RATE  # a 0.25 m/s velocity step 3 samples before foot-flat
    ref_len = mid_stance_strides(pos, stance)
    errs = {}
    for c in (0.0, 0.5):
        for smooth in (False, True):
            cfg = ZuptConfig(acc_sampling_noise=c, gyr_sampling_noise=c, smoother=smooth)
            out = zupt_run(cfg, acc, gyr, stance, 1.0 / RATE, heading_rad=0.4)
            errs[c, smooth] = np.abs(mid_stance_strides(np.asarray(out.pos), stance) - ref_len)
    assert errs[0.0, False].mean() > 0.02  # centimetres off without the sampling noise
    for smooth in (False, True):
        assert errs[0.5, smooth].mean() < 0.25 * errs[0.0, smooth].mean(), errs


def test_jit_vmap_and_grad_match_finite_differences():
    t, acc, gyr, stance, pos, _ = analytic_foot(n_steps=2)
    rng = np.random.default_rng(1)
    acc = acc + rng.normal(scale=0.05, size=acc.shape)
    k_mid = int(np.flatnonzero(~stance)[10])  # a swing sample: the smoother moves it most

    def run(log_sz, log_ca, a):
        cfg = ZuptConfig(sigma_zupt=jnp.exp(log_sz), acc_sampling_noise=jnp.exp(log_ca))
        return zupt_smooth(cfg, a, gyr, stance, 1.0 / RATE, heading_rad=0.4).pos

    def loss(log_sz, log_ca):
        p = run(log_sz, log_ca, acc)
        return jnp.sum((p[k_mid] - pos[k_mid]) ** 2) + jnp.sum(p[-1] ** 2) * 1e-3

    x0 = (np.log(0.02), np.log(0.5))
    g = jax.jit(jax.grad(loss, argnums=(0, 1)))(*x0)
    h = 1e-5
    for i in range(2):
        xp = list(x0)
        xm = list(x0)
        xp[i] += h
        xm[i] -= h
        fd = (loss(*xp) - loss(*xm)) / (2 * h)
        assert np.isfinite(float(g[i]))
        np.testing.assert_allclose(g[i], fd, rtol=1e-4, atol=1e-12)
    # jit equals eager; vmap over two walks equals one at a time
    eager = run(*x0, acc)
    jitted = jax.jit(run)(*x0, acc)
    np.testing.assert_allclose(jitted, eager, atol=1e-12)
    acc2 = acc + rng.normal(scale=0.05, size=acc.shape)
    batch = jax.vmap(run, in_axes=(None, None, 0))(*x0, jnp.stack([acc, acc2]))
    np.testing.assert_allclose(batch[0], eager, atol=1e-12)
    np.testing.assert_allclose(batch[1], run(*x0, acc2), atol=1e-12)


def test_float32_follows_input_dtype(noisy_walk):
    t, acc, gyr, stance, pos, _, _ = noisy_walk
    cfg = ZuptConfig(acc_sampling_noise=0.5, gyr_sampling_noise=0.5)
    ref = zupt_smooth(cfg, acc, gyr, stance, 1.0 / RATE, heading_rad=0.4)
    out = zupt_smooth(
        cfg,
        acc.astype(np.float32),
        gyr.astype(np.float32),
        stance,
        np.float32(1 / RATE),
        heading_rad=np.float32(0.4),
    )
    assert out.pos.dtype == jnp.float32 and out.pos_std.dtype == jnp.float32
    assert np.all(np.isfinite(np.asarray(out.pos)))
    # float32 strapdown over 10 s: millimetres, not a broken smoother
    assert np.max(np.abs(np.asarray(out.pos) - np.asarray(ref.pos))) < 5e-3


def test_bad_inputs_raise():
    with pytest.raises(ValueError, match=r"acc and gyr must both have shape \(T, 3\)"):
        zupt_smooth(ZuptConfig(), np.zeros((10, 3)), np.zeros((10, 2)), np.zeros(10), 0.01)
    with pytest.raises(ValueError, match=r"stance must have shape \(10,\)"):
        zupt_smooth(ZuptConfig(), np.zeros((10, 3)), np.zeros((10, 3)), np.zeros(11), 0.01)
    with pytest.raises(ValueError, match=r"dt must be a scalar or have shape \(10,\)"):
        zupt_smooth(ZuptConfig(), np.zeros((10, 3)), np.zeros((10, 3)), np.zeros(10), np.ones(9))


# --- sampling-noise factor from the innovations ---------------------------------------------


def test_calibrated_sampling_noise_sees_landing_impulses():
    """Exact readings: the white-noise filter is already consistent (c = 0). With unresolved
    landing impulses the onset innovations are far too large for it, and the factor brings the
    median onset NIS to the chi-square(3) median."""
    t, acc, gyr, stance, pos, q = analytic_foot(n_steps=5)
    cal = jax.jit(calibrate_sampling_noise)
    fit0 = cal(ZuptConfig(), acc, gyr, stance, 1.0 / RATE)
    assert float(fit0.c) == 0.0 and int(fit0.onsets) == 5
    hit = acc.copy()
    rng = np.random.default_rng(5)
    for a, _ in stance_runs(stance)[1:]:
        hit[a - 3] += rng.normal(scale=0.2, size=3) * RATE  # ~0.2 m/s per axis, one sample
    fit = cal(ZuptConfig(), hit, gyr, stance, 1.0 / RATE)
    g, m, c = np.asarray(fit.grid), np.asarray(fit.median_nis), float(fit.c)
    assert np.all(np.diff(m) < 0)  # more sampling noise, smaller normalised innovations
    i = int(np.argmax(m <= 2.3659738843753377))
    assert m[0] > 20 and i > 0 and g[i - 1] <= c <= g[i], (c, m)
    # and with it the strides come back (the impulses are not a swing-long drift)
    ref_len = mid_stance_strides(pos, stance)
    cfg = ZuptConfig(acc_sampling_noise=c, gyr_sampling_noise=c, smoother=True)
    err_c = np.abs(
        mid_stance_strides(
            np.asarray(zupt_run(cfg, hit, gyr, stance, 1 / RATE, heading_rad=0.4).pos), stance
        )
        - ref_len
    )
    err_0 = np.abs(
        mid_stance_strides(
            np.asarray(
                zupt_run(ZuptConfig(smoother=True), hit, gyr, stance, 1 / RATE, heading_rad=0.4).pos
            ),
            stance,
        )
        - ref_len
    )
    assert err_c.mean() < 0.5 * err_0.mean(), (err_c, err_0)
    with pytest.raises(ValueError, match="grid"):
        calibrate_sampling_noise(ZuptConfig(), acc, gyr, stance, 1.0 / RATE, grid=(0.5,))
