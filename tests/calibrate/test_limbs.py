"""Limb-length calibration (jaxmocap.calibrate._limbs): fit, posterior, propagation.

Simulated walks with known segment lengths (a sampled subject whose lengths differ from the
stature ratios by a few per cent). Orientations and contacts are the simulator's references,
so these tests isolate the calibration from the orientation pipeline (the benchmark
``benchmarks/bench_limbs.py`` runs the full pipeline on realistic sensors).
"""

from __future__ import annotations

import emcee  # noqa: F401  (the optional dependency these tests need)
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx
import pytest
from conftest import tol

from jaxmocap.calibrate import (
    LimbModel,
    fit_limb_lengths,
    limb_data,
    limb_log_posterior,
    limb_parameter_names,
    limb_residuals,
    propagate_lengths,
    sample_limb_lengths,
    stature_prior,
    theta_to_skeleton,
)
from jaxmocap.rotations import quat_mul

sim = pytest.importorskip("jaxmocap.sim")

PLACEMENTS = ("pelvis", "thigh_l", "shank_l", "foot_l", "thigh_r", "shank_r", "foot_r")
ALL = ("thigh_m", "shank_m", "foot_m", "heel_m", "ankle_height_m", "hip_width_m")
LENGTH = 8.0  # m, a short straight walk (about 6 strides)


def _walk(sensor_model, seed=0):
    sks, heights = sim.sample_skeletons(1, seed=3)
    tr = sim.simulate_walk(
        sks[0],
        sim.GaitParams(seed=1),
        sim.straight(LENGTH),
        sensor_model,
        sampling_rate_hz=100.0,
        seed=seed,
    )
    return sks[0], float(heights[0]), tr


def _data(tr, **kw):
    q = np.stack([np.asarray(tr.reference[f"{p}_q"]) for p in PLACEMENTS], 1)
    st = np.stack([np.asarray(tr.reference[f"contact_{s}"]) for s in "lr"], -1)
    q_ws = np.asarray(quat_mul(q[:, 0], np.asarray(tr.meta["sensor_to_segment"]["pelvis"])))
    return limb_data(q, st, np.asarray(tr.sensors["pelvis"].acc), q_ws, 100.0, **kw)


def _truth(sk, names):
    out = []
    for n in names:
        f, _, side = n.partition("[")
        if not hasattr(sk, f):
            out.append(np.nan)
            continue
        v = np.asarray(getattr(sk, f))
        out.append(float(v[0 if side.startswith("l") else 1]) if side else float(v))
    return np.asarray(out)


@pytest.fixture(scope="module")
def ideal():
    sk, h, tr = _walk("ideal")
    return sk, h, tr, _data(tr)


@pytest.fixture(scope="module")
def noisy():
    # white noise and bias of an MPU6050 on every unit (reference orientations: the
    # pipeline's own orientation errors are measured in the benchmark)
    model = sim.sensor_model("mpu6050").only("noise", "bias")
    sk, h, tr = _walk(model, seed=5)
    return sk, h, tr, _data(tr)


@pytest.fixture(scope="module")
def ideal_fit(ideal):
    sk, h, tr, data = ideal
    prior = stature_prior(h)
    model = LimbModel(segments=ALL)
    return prior, model, fit_limb_lengths(data, prior, model)


def test_fit_recovers_lengths_noise_free(ideal, ideal_fit):
    sk, h, tr, data = ideal
    prior, model, fit = ideal_fit
    assert fit.result == optx.RESULTS.successful
    names = fit.names
    truth = _truth(sk, names)
    est = np.asarray(fit.theta)
    prior_mean = _truth(prior.mean, names)
    legs = [i for i, n in enumerate(names) if n.startswith(("thigh", "shank"))]
    err = np.abs(est[legs] - truth[legs])
    err_prior = np.abs(prior_mean[legs] - truth[legs])
    # Stature ratios miss this subject's legs by 5-35 mm; the residual of the simulated walk at
    # the true lengths is 0.005 m/s^2 (the simulator's discretisation), which leaves < 1 mm.
    assert err_prior.max() > 0.02
    assert err.max() < 0.002, (names, est, truth)
    assert np.isfinite(np.asarray(fit.sd)).all()
    assert float(fit.prior_z) < 3.0  # a fit the stature prior does not contradict
    # the fitted skeleton carries the same numbers
    np.testing.assert_allclose(np.asarray(fit.skeleton.thigh_m), est[:2], rtol=0, atol=0)
    # the lever arm of the sacral unit (simulator: (-0.12, 0, 0.08) m) is found too
    np.testing.assert_allclose(np.asarray(fit.offset_m), [-0.12, 0.0, 0.08], atol=0.005)


def test_fit_default_model_and_distance_term(ideal):
    sk, h, tr, _ = ideal
    prior = stature_prior(h)
    # thigh and shank only (others at the stature prior) with and without the known distance
    data_d = _data(tr, distance_m=LENGTH, distance_sd_m=0.02)
    only_d = LimbModel(use_acceleration=False, fit_offset=False)
    fit_d = fit_limb_lengths(data_d, prior, only_d)
    assert fit_d.result == optx.RESULTS.successful
    # the distance alone fixes the overall leg scale, not thigh vs shank
    leg = np.asarray(fit_d.skeleton.thigh_m + fit_d.skeleton.shank_m)
    leg_true = np.asarray(sk.thigh_m + sk.shank_m)
    leg_prior = np.asarray(prior.mean.thigh_m + prior.mean.shank_m)
    assert np.abs(leg - leg_true).max() < 0.5 * np.abs(leg_prior - leg_true).max()


def test_posterior_covers_truth_noise_free(ideal, ideal_fit):
    sk, h, tr, data = ideal
    prior, model, fit = ideal_fit
    post = sample_limb_lengths(data, prior, fit=fit, n_walkers=32, n_steps=400, seed=0)
    truth = _truth(sk, post.names)
    mean = np.array([post.mean[n] for n in post.names])
    std = np.array([post.std[n] for n in post.names])
    legs = [i for i, n in enumerate(post.names) if n.startswith(("thigh", "shank"))]
    z = (mean[legs] - truth[legs]) / std[legs]
    assert np.all(np.abs(z) < 3.0), dict(zip(np.array(post.names)[legs], z))
    # the sampler agrees with the Laplace approximation (a near-Gaussian posterior)
    np.testing.assert_allclose(std[legs], np.asarray(fit.sd)[legs], rtol=0.35)
    assert 0.15 < post.acceptance_fraction.mean() < 0.7
    assert post.autocorr_time.shape == (len(post.names),)
    assert post.chain.shape == (400, 32, len(post.names))
    # 300 kept steps are far fewer than 50 tau: the result says so
    assert post.chain_too_short and "too short" in post.message


def test_posterior_covers_truth_noisy(noisy):
    sk, h, tr, data = noisy
    prior = stature_prior(h)
    model = LimbModel(segments=ALL)
    fit = fit_limb_lengths(data, prior, model)
    assert fit.result == optx.RESULTS.successful
    post = sample_limb_lengths(data, prior, fit=fit, n_walkers=32, n_steps=300, seed=1)
    truth = _truth(sk, post.names)
    legs = [i for i, n in enumerate(post.names) if n.startswith(("thigh", "shank"))]
    mean = np.array([post.mean[n] for n in post.names])
    std = np.array([post.std[n] for n in post.names])
    z = (mean[legs] - truth[legs]) / std[legs]
    assert np.all(np.abs(z) < 3.0), z
    assert np.abs(mean[legs] - truth[legs]).max() < 0.005


def test_emcee_reproducible_with_seed(ideal, ideal_fit):
    sk, h, tr, data = ideal
    prior, model, fit = ideal_fit
    a = sample_limb_lengths(data, prior, fit=fit, n_walkers=28, n_steps=12, seed=7)
    b = sample_limb_lengths(data, prior, fit=fit, n_walkers=28, n_steps=12, seed=7)
    c = sample_limb_lengths(data, prior, fit=fit, n_walkers=28, n_steps=12, seed=8)
    np.testing.assert_array_equal(a.chain, b.chain)
    assert not np.array_equal(a.chain, c.chain)


def test_log_posterior_jit_vmap_grad(ideal, ideal_fit):
    sk, h, tr, data = ideal
    prior, model, fit = ideal_fit
    model = fit.model
    th = fit.theta + 1e-3 * jnp.arange(fit.theta.shape[0]) / fit.theta.shape[0]
    f = lambda x: limb_log_posterior(x, data, prior, model)
    v = f(th)
    np.testing.assert_allclose(jax.jit(f)(th), v, **tol(np.float64))
    batch = jnp.stack([th, th * 1.01, th * 0.99])
    vb = jax.vmap(f)(batch)
    np.testing.assert_allclose(vb, jnp.stack([f(b) for b in batch]), **tol(np.float64))
    g = jax.jit(jax.grad(f))(th)
    fj = jax.jit(f)
    eps = 1e-6
    fd = np.array(
        [(fj(th.at[i].add(eps)) - fj(th.at[i].add(-eps))) / (2 * eps) for i in range(th.shape[0])]
    )
    np.testing.assert_allclose(np.asarray(g), fd, rtol=1e-4, atol=1e-3 * np.abs(fd).max())
    # the residual Jacobian (what LM uses, forward mode) agrees with reverse mode:
    # u . (J v) == (J^T u) . v for random u, v
    r = lambda x: limb_residuals(x, data, prior, model)
    rng = np.random.default_rng(0)
    v = jnp.asarray(rng.standard_normal(th.shape[0]))
    r0, jv = jax.jvp(r, (th,), (v,))
    u = jnp.asarray(rng.standard_normal(r0.shape[0]))
    (jtu,) = jax.vjp(r, th)[1](u)
    np.testing.assert_allclose(float(u @ jv), float(jtu @ v), rtol=1e-9)
    # outside the plausible lengths: -inf with a finite (zero) gradient, never NaN
    bad = th.at[0].set(-0.1)
    assert f(bad) == -jnp.inf
    assert np.isfinite(np.asarray(jax.grad(f)(bad))).all()


def test_log_posterior_float32(ideal, ideal_fit):
    sk, h, tr, data = ideal
    prior, model, fit = ideal_fit
    d32 = jax.tree.map(
        lambda x: x.astype(jnp.float32) if jnp.issubdtype(x.dtype, jnp.floating) else x, data
    )
    p32 = jax.tree.map(lambda x: x.astype(jnp.float32), prior)
    v32 = limb_log_posterior(fit.theta.astype(jnp.float32), d32, p32, fit.model)
    v64 = limb_log_posterior(fit.theta, data, prior, fit.model)
    assert v32.dtype == jnp.float32
    np.testing.assert_allclose(float(v32), float(v64), rtol=1e-2, atol=1.0)


def test_propagation_to_distance(ideal, ideal_fit):
    sk, h, tr, data = ideal
    prior, model, fit = ideal_fit
    # samples from the Laplace approximation (propagation does not care where they come from)
    rng = np.random.default_rng(0)
    theta = np.asarray(fit.theta)
    samples = rng.multivariate_normal(theta, np.asarray(fit.cov), size=40)
    long = theta.copy()
    long[:4] *= 1.05  # a leg 5 % longer, as the last sample
    pr = propagate_lengths(np.concatenate([samples, long[None, :]]), data, prior, fit.model)
    assert pr.distance_m.shape == (41,)
    dist = pr.distance_m[:40]
    pelvis = np.asarray(tr.reference["pelvis_m"])
    d_true = float(np.linalg.norm(pelvis[-1, :2] - pelvis[0, :2]))
    assert abs(dist.mean() - d_true) < 0.03
    assert 0 < dist.std() < 0.03
    # ... walks about 5 % further: the propagation is not a constant
    assert pr.distance_m[-1] > 1.03 * dist.mean()
    # stride lengths: every stride of the 8 m walk, near the simulator's strides
    for s in "lr":
        sl = pr.stride_length_m[s][:40]
        assert sl.shape[1] >= 3
        assert 0.9 < np.median(sl) < 1.8
        assert np.isfinite(pr.mean[f"stride_length_m_{s}"]) and pr.std[f"stride_length_m_{s}"] > 0


def test_theta_roundtrip_and_names():
    prior = stature_prior(1.75)
    model = LimbModel(segments=("thigh_m", "hip_width_m"))
    names = limb_parameter_names(model)
    assert names == (
        "thigh_m[l]",
        "thigh_m[r]",
        "hip_width_m",
        "offset_x_m",
        "offset_y_m",
        "offset_z_m",
    )
    theta = jnp.asarray([0.41, 0.42, 0.18, -0.1, 0.0, 0.05])
    sk, off = theta_to_skeleton(theta, prior, model)
    np.testing.assert_allclose(sk.thigh_m, [0.41, 0.42])
    np.testing.assert_allclose(sk.hip_width_m, 0.18)
    np.testing.assert_allclose(sk.shank_m, prior.mean.shank_m)
    np.testing.assert_allclose(off, [-0.1, 0.0, 0.05])
    skb, offb = theta_to_skeleton(jnp.stack([theta, theta]), prior, model)
    assert skb.shank_m.shape == (2, 2) and skb.hip_width_m.shape == (2,) and offb.shape == (2, 3)
    # prior residual: at the prior mean it is zero
    ratios = stature_prior(1.75).mean
    np.testing.assert_allclose(ratios.thigh_m, 0.245 * 1.75)


def test_validation_errors(ideal, ideal_fit):
    sk, h, tr, data = ideal
    q = np.asarray(data.q_world_segment)
    st = np.asarray(data.stance)
    acc = np.asarray(tr.sensors["pelvis"].acc)
    qp = q[:, 0]
    with pytest.raises(ValueError, match="q_world_segment must be"):
        limb_data(q[:, :6], st, acc, qp, 100.0)
    with pytest.raises(ValueError, match="stance must be"):
        limb_data(q, st[:, :1], acc, qp, 100.0)
    bad = acc.copy()
    bad[17, 1] = np.nan
    with pytest.raises(ValueError, match="pelvis_acc_m_s2 is not finite at sample 17"):
        limb_data(q, st, bad, qp, 100.0)
    with pytest.raises(ValueError, match="sampling_rate_hz"):
        limb_data(q, st, acc, qp, -1.0)
    with pytest.raises(ValueError, match="distance_m must be positive"):
        limb_data(q, st, acc, qp, 100.0, distance_m=-3.0)
    with pytest.raises(ValueError, match="not a unit quaternion at sample 3"):
        q2 = q.copy()
        q2[3, 2] *= 2
        limb_data(q2, st, acc, qp, 100.0)
    with pytest.raises(ValueError, match="too short"):
        limb_data(q[:100], st[:100], acc[:100], qp[:100], 100.0)
    with pytest.raises(ValueError, match="height_m"):
        stature_prior(175.0)
    with pytest.raises(ValueError, match="cv"):
        stature_prior(1.75, cv=0.0)
    with pytest.raises(ValueError, match="LimbModel.segments"):
        LimbModel(segments=("femur",))
    prior, model, fit = ideal_fit
    with pytest.raises(ValueError, match="theta0"):
        fit_limb_lengths(data, prior, model, theta0=np.zeros(3))
    with pytest.raises(ValueError, match="n_walkers"):
        sample_limb_lengths(data, prior, fit=fit, n_walkers=5, n_steps=20)
    with pytest.raises(ValueError, match="n_steps"):
        sample_limb_lengths(data, prior, fit=fit, n_steps=2)
    with pytest.raises(ValueError, match="samples must be"):
        propagate_lengths(np.zeros((3, 2)), data, prior, fit.model)


def test_fit_reports_max_steps(ideal):
    sk, h, tr, data = ideal
    prior = stature_prior(h)
    # the whole fit under an outer jit (data traced), and its result code
    fit = eqx.filter_jit(
        lambda d: fit_limb_lengths(d, prior, LimbModel(), max_steps=1, estimate_noise=False)
    )(data)
    assert fit.result == optx.RESULTS.nonlinear_max_steps_reached
    with pytest.raises(Exception, match="limb-length fit failed"):
        fit_limb_lengths(data, prior, LimbModel(), max_steps=1, estimate_noise=False, throw=True)
