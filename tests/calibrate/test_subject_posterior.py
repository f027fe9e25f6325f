"""emcee posterior of a subject's calibration on the pipeline's own outputs
(jaxmocap.calibrate._subject_posterior).

The sampler path (start ball, jitted vmapped fast log-posterior, emcee, convergence report)
against an analytic linear-Gaussian posterior; the fast log-posterior against the exact
``−½ ‖subject_residuals‖²``; the posterior of one short simulated walk (8 m, 50 Hz,
uncalibrated ``mpu6050`` units; the sidecar carries only the height).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

pytest.importorskip("emcee")
pytest.importorskip("mujoco")

import jaxmocap as jm  # noqa: E402
from jaxmocap.calibrate import FkErrorModel  # noqa: E402
from jaxmocap.calibrate import _subject as subj  # noqa: E402
from jaxmocap.calibrate import _subject_posterior as sp  # noqa: E402
from jaxmocap.pipeline import ProcessConfig, bucket_length, process  # noqa: E402

HEIGHT, LONG, ROUTE_M = 1.75, 1.03, 8.0
GRID = 33  # stance grid nodes in these tests


# --------------------------------------------------------------------------------------------
# the sampler on a linear-Gaussian case (analytic posterior)
# --------------------------------------------------------------------------------------------


def _linear_gaussian_tables():
    """Tables of the fast log-posterior whose lengths term is linear-Gaussian: a 1-D fk
    displacement ``a + b·s`` (kept far from 0, so the norm is the identity) and a stance
    data term that is an exact quadratic on the grid."""
    a, b = 0.3, np.array([4.0, 5.5])  # one walk: only b·s is seen (the ridge)
    length, sd = 10.0, 0.1
    mu = np.array([1.0, 1.0, 0.5])
    cov = np.diag([0.04**2, 0.05**2, 0.25**2])
    cov[0, 1] = cov[1, 0] = 0.2 * 0.04 * 0.05
    info = np.linalg.inv(cov[:2, :2])
    m_st, s_st = 0.6, 0.2  # stance data term: −½ ((θ − m) / s)²
    grid = np.linspace(0.01, 0.99, 2001)
    tables = sp._Tables(
        coef=jnp.asarray([[[a, 0.0], [b[0], 0.0], [b[1], 0.0]]]),
        length_m=jnp.asarray([length]),
        fk_config=subj._traced(subj.SubjectFitConfig(distance_sd_frac=sd / length)),
        mean=jnp.asarray(mu),
        sqrt_info_len=jnp.asarray(np.linalg.cholesky(info).T),
        sqrt_info_stance=jnp.asarray(1.0 / 0.25),
        grid=jnp.asarray(grid),
        grid_logl=jnp.asarray(-0.5 * ((grid - m_st) / s_st) ** 2),
        lo=jnp.asarray([0.5, 0.5, 0.01]),
        hi=jnp.asarray([1.5, 1.5, 0.99]),
    )
    # analytic: lengths block N(m, P⁻¹), P = info + bbᵀ/sd², P m = info μ + b (L − a)/sd²
    p_len = info + np.outer(b, b) / sd**2
    m_len = np.linalg.solve(p_len, info @ mu[:2] + b * (length - a) / sd**2)
    c_len = np.linalg.inv(p_len)
    p_st = 1 / 0.25**2 + 1 / s_st**2
    m_t = (mu[2] / 0.25**2 + m_st / s_st**2) / p_st
    mean = np.concatenate([m_len, [m_t]])
    cov_post = np.zeros((3, 3))
    cov_post[:2, :2] = c_len
    cov_post[2, 2] = 1 / p_st
    return tables, mean, cov_post


def test_sampler_matches_linear_gaussian_posterior():
    tables, mean, cov = _linear_gaussian_tables()

    def log_prob(x):
        return np.asarray(sp._fast_batch(jnp.asarray(x), tables), float)

    sd = np.sqrt(np.diag(cov))
    rng = np.random.default_rng(3)
    p0 = sp._start_ball(
        mean + 0.5 * sd, sd, np.asarray(tables.lo), np.asarray(tables.hi), 32, 0.5, rng, log_prob
    )
    ch = sp._run_ensemble(log_prob, p0, 4000, seed=3, burn_in=None, thin=None)
    assert not ch.chain_too_short, ch.message
    assert 0.2 < ch.acceptance_fraction.mean() < 0.9
    s = ch.samples
    ess = ch.effective_samples
    # means within 4 Monte-Carlo standard errors; spreads within 8 %; the ridge's correlation
    np.testing.assert_array_less(np.abs(s.mean(0) - mean), 4 * sd / np.sqrt(ess))
    np.testing.assert_allclose(s.std(0, ddof=1), sd, rtol=0.08)
    rho = cov[0, 1] / (sd[0] * sd[1])
    assert rho < -0.5  # the data fix b·s, not the split
    assert abs(np.corrcoef(s.T)[0, 1] - rho) < 0.05
    # the 90 % interval of a Gaussian: mean ± 1.645 sd
    q = np.quantile(s, [0.05, 0.95], axis=0)
    np.testing.assert_allclose(q[1] - q[0], 2 * 1.6449 * sd, rtol=0.1)


def test_chain_too_short_warns():
    tables, mean, cov = _linear_gaussian_tables()

    def log_prob(x):
        return np.asarray(sp._fast_batch(jnp.asarray(x), tables), float)

    sd = np.sqrt(np.diag(cov))
    p0 = sp._start_ball(
        mean,
        sd,
        np.asarray(tables.lo),
        np.asarray(tables.hi),
        8,
        0.5,
        np.random.default_rng(0),
        log_prob,
    )
    ch = sp._run_ensemble(log_prob, p0, 60, seed=0, burn_in=None, thin=None)
    assert ch.chain_too_short and ch.message.startswith("WARNING")


# --------------------------------------------------------------------------------------------
# one short simulated walk
# --------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def walk():
    from jaxmocap.sim import simulate_walk, straight

    base = jm.default_skeleton(HEIGHT)
    true = dataclasses.replace(base, thigh_m=base.thigh_m * LONG, shank_m=base.shank_m * LONG)
    trial = simulate_walk(true, None, straight(ROUTE_M), "mpu6050", 50.0, 2)
    trial = trial.with_meta(subject={"id": "t13p", "height_m": HEIGHT})
    res = process(trial, ProcessConfig())
    w = subj.prepare_walk(trial, ROUTE_M, result=res, pad_to=bucket_length(trial.n_samples))
    cfg = subj.SubjectFitConfig()
    prior = subj.subject_prior(cfg, height_m=HEIGHT)
    fit = subj.fit_subject([w], prior, cfg)
    return w, cfg, prior, fit, true


def _tables(walk):
    w, cfg, prior, fit, _ = walk
    ws = subj._strong_arrays(subj.stack_walks([w]))
    pr = subj._strong_arrays(prior)
    lo, hi = (np.asarray(b) for b in sp._bounds(pr, cfg, jnp.float64))
    tables, _, misfit, grid, _ = sp._build_tables(
        ws, pr, subj._traced(cfg), np.asarray(fit.params), GRID, lo, hi
    )
    assert tables is not None
    return ws, pr, tables, misfit, np.asarray(grid)


def test_fast_log_posterior_is_the_exact_one(walk):
    w, cfg, prior, fit, _ = walk
    ws, pr, tables, misfit, grid = _tables(walk)
    assert tables is not None and misfit < 1e-9  # the fk chain is affine in the lengths
    # at grid nodes the interpolation is exact: fast == −½‖subject_residuals‖²
    # six points: the walker count of test_exact_form_samples (one compilation)
    ys = jnp.asarray(
        [
            [1.0, 1.02, grid[3]],
            [0.97, 1.06, grid[16]],
            [1.05, 0.98, grid[30]],
            [0.92, 1.1, grid[1]],
            [1.1, 0.9, grid[-2]],
            [1.01, 1.0, grid[20]],
        ]
    )
    exact = np.asarray(sp._exact_batch(ys, ws, pr, subj._traced(cfg)))
    fast = np.asarray(sp._fast_batch(ys, tables))
    assert np.isfinite(fast).all()
    np.testing.assert_allclose(fast, exact, rtol=1e-9, atol=1e-9)
    # outside the support: −inf, never NaN
    out = np.asarray(sp._fast_batch(jnp.asarray([[0.4, 1.0, 0.5], [1.0, 1.0, 1.5]]), tables))
    assert np.all(out == -np.inf)


def test_fast_log_posterior_jit_vmap_grad(walk):
    ws, pr, tables, _, grid = _tables(walk)
    rng = np.random.default_rng(1)
    mid = 0.5 * (grid[:-1] + grid[1:])  # between nodes: the interpolant is smooth there
    ys = np.column_stack([1 + 0.04 * rng.standard_normal((5, 2)), rng.choice(mid, 5)])
    f = lambda y: sp._fast_log_posterior(y, tables)  # noqa: E731
    batched = np.asarray(sp._fast_batch(jnp.asarray(ys), tables))
    looped = np.array([float(f(jnp.asarray(y))) for y in ys])
    jitted = np.array([float(jax.jit(f)(jnp.asarray(y))) for y in ys])
    np.testing.assert_allclose(batched, looped, rtol=1e-12)
    np.testing.assert_allclose(jitted, looped, rtol=1e-12)
    g = np.asarray(jax.vmap(jax.grad(f))(jnp.asarray(ys)))
    h = 1e-6
    for k in range(3):
        e = np.zeros(3)
        e[k] = h
        fd = np.array(
            [(float(f(jnp.asarray(y + e))) - float(f(jnp.asarray(y - e)))) / (2 * h) for y in ys]
        )
        np.testing.assert_allclose(g[:, k], fd, rtol=1e-5, atol=1e-5)
    # grad at a point outside the support is finite (the double where)
    assert np.isfinite(np.asarray(jax.grad(f)(jnp.asarray([0.3, 1.0, 0.5])))).all()


def test_fast_log_posterior_student_t(walk):
    """The learned fk error model in the fast form: against the Gaussian default at the same
    points, the difference is the fk term alone, computed here from the chain's direct (not
    affine) distance and SciPy's Student-t density."""
    from scipy import stats

    w, cfg, prior, fit, _ = walk
    ws, pr, tables, _, grid = _tables(walk)
    model = FkErrorModel(bias_frac=-0.03, sd_frac=0.025, df=2.5, n=30)
    tables_t = dataclasses.replace(tables, fk_config=subj._traced(model.config(cfg)))
    ys = np.array([[1.0, 1.02, grid[3]], [0.93, 1.08, grid[16]], [1.06, 0.97, grid[30]]])
    lp_g = np.asarray(sp._fast_batch(jnp.asarray(ys), tables))
    lp_t = np.asarray(sp._fast_batch(jnp.asarray(ys), tables_t))
    length = float(np.asarray(ws.route_length_m)[0])
    d = np.array(
        [
            np.linalg.norm(np.asarray(sp._fk_vectors(jnp.asarray(y[:2]), ws, pr.skeleton))[0])
            for y in ys
        ]
    )
    z_g = (d - length) / (0.02 * length)
    z_t = (d / length - 1 + 0.03) / 0.025
    want = (stats.t.logpdf(z_t, 2.5) - stats.t.logpdf(0, 2.5)) + 0.5 * z_g**2
    np.testing.assert_allclose(lp_t - lp_g, want, rtol=1e-8, atol=1e-8)


def test_posterior_of_a_short_walk(walk):
    w, cfg, prior, fit, true = walk
    # the grid of _tables (one compilation of the stance term for both tests)
    post = sp.subject_posterior(
        [w], prior, cfg, fit=fit, n_walkers=24, n_steps=2000, seed=4, stance_grid=GRID
    )
    assert post.method == "factorised"
    assert post.samples.shape[1] == 3 and np.isfinite(post.samples).all()
    assert 0.2 < post.acceptance_fraction.mean() < 0.9
    assert np.all(post.autocorr_time > 0) and np.all(post.effective_samples > 100)
    # the posterior mean of the leg near the MAP (a few mm on a ridge that is nearly linear)
    leg = post.leg_summary
    assert abs(leg["mean"] - leg["map"]) < 0.3 * leg["std"]
    # the identified combination's interval contains the truth
    true_leg = float(np.mean(np.asarray(true.thigh_m + true.shank_m)))
    lo, hi = leg["ci90"]
    assert lo < true_leg < hi, (lo, true_leg, hi)
    # what the data do not identify shows: the split (negative correlation, sd near the
    # prior's) and the stance threshold (its posterior is its truncated prior)
    assert post.correlation[0, 1] < 0
    assert not post.identified[2]
    assert post.std[2] > 0.7 * post.prior_sd[2]
    assert leg["std"] < leg["prior_sd"]
    # predictive bands are ordered; strides found on both feet
    assert post.distance_zupt_m is not None
    for band in (post.distance_fk_m, post.distance_fk_predictive_m, post.distance_zupt_m):
        assert np.all(np.diff(band, axis=-1) >= 0)
    assert post.stride_length_m["l"].shape[0] >= 2 and post.stride_length_m["r"].shape[0] >= 2
    assert "mean" in post.summary()["leg"]
    _check_trajectory_band(post, w, prior)


def _check_trajectory_band(post, w, prior):
    """The pelvis trajectory band against an independent reference: the chain's pelvis path
    is affine in the two scales, so its coefficients from three direct chain evaluations give
    every draw's path by NumPy, whose quantiles must be the band."""
    from jaxmocap.displacement import fk_displacement

    n = int(np.asarray(w.valid).sum())
    band = post.trajectory_m
    assert band.shape == (1, w.dt.shape[0], 3, 3)
    assert np.isnan(band[0, n:]).all() and np.isfinite(band[0, :n]).all()
    assert np.all(np.diff(band[0, :n], axis=1) >= -1e-12)  # 5 <= 50 <= 95 %

    def path(s):
        sk = subj._scaled_skeleton(prior.skeleton, jnp.asarray(s))
        p = np.asarray(fk_displacement(sk, w.q_world_segment, w.support).pelvis_m, float)
        return p - p[int(w.first)]

    p0, p1, p2 = path([1.0, 1.0]), path([1.1, 1.0]), path([1.0, 1.1])
    c1, c2 = (p1 - p0) / 0.1, (p2 - p0) / 0.1
    c0 = p0 - c1 - c2
    pick = np.linspace(0, post.samples.shape[0] - 1, min(400, post.samples.shape[0])).astype(int)
    s = post.samples[pick, :2]
    paths = c0[None] + s[:, :1, None] * c1[None] + s[:, 1:2, None] * c2[None]  # (N, T, 3)
    ref = np.moveaxis(np.quantile(paths, (0.05, 0.5, 0.95), axis=0), 0, -2)
    np.testing.assert_allclose(band[0, :n], ref[:n], atol=1e-6)
    # its end is the fk distance's band (the distance is the horizontal end point's norm)
    last = int(w.last)
    end = np.linalg.norm(paths[:, last, :2], axis=-1)
    np.testing.assert_allclose(
        np.quantile(end, (0.05, 0.5, 0.95)), post.distance_fk_m[0], atol=0.03
    )
    assert post.summary()["trajectory_end_m"][0] == band[0, n - 1].tolist()


def test_exact_form_samples(walk):
    """``stance_grid=None``: the full residuals at every step (slow: a short chain), which
    must say that it is too short."""
    w, cfg, prior, fit, _ = walk
    post = sp.subject_posterior(
        [w], prior, cfg, fit=fit, n_walkers=6, n_steps=12, seed=0, stance_grid=None
    )
    assert post.method == "exact" and post.distance_zupt_m is None
    assert np.isfinite(post.log_prob).all()
    assert post.chain_too_short and post.message.startswith("WARNING")


def test_rejects_bad_arguments(walk):
    w, cfg, prior, fit, _ = walk
    bad: list[tuple[str, dict]] = [
        ("n_walkers", {"n_walkers": 5}),
        ("n_steps", {"n_steps": 3}),
        ("stance_grid", {"stance_grid": 2}),
        ("burn_in", {"burn_in": 10**6}),
    ]
    for name, kw in bad:
        with pytest.raises(ValueError, match=name):
            sp.subject_posterior([w], prior, cfg, fit=fit, **kw)
