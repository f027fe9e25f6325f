"""The fk distance's error model (jaxmocap.calibrate._fk_error) and the residual that uses it
(jaxmocap.calibrate.fk_distance_residual), against SciPy's Student-t and finite differences."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy import stats

from jaxmocap.calibrate import (
    FkErrorModel,
    SubjectFitConfig,
    fit_fk_error_model,
    fk_distance_residual,
    fk_error_nll,
    read_fk_error_model,
    write_fk_error_model,
)

L = 10.0


def test_residual_gaussian_default_is_the_stated_one():
    d = jnp.asarray([9.4, 10.0, 10.3])
    cfg = SubjectFitConfig(distance_sd_frac=0.02)
    np.testing.assert_allclose(fk_distance_residual(d, L, cfg), (d - L) / (0.02 * L), rtol=1e-12)
    biased = SubjectFitConfig(fk_bias_frac=-0.03, fk_sd_frac=0.05)
    np.testing.assert_allclose(
        fk_distance_residual(d, L, biased), (d / L - 1 + 0.03) / 0.05, rtol=1e-12
    )


@pytest.mark.parametrize("df", [1.0, 2.3, 30.0])
def test_residual_student_t_is_scipy_log_density(df):
    cfg = SubjectFitConfig(fk_bias_frac=-0.025, fk_sd_frac=0.03, fk_df=df)
    d = np.array([7.9, 9.2, 9.7500001, 10.4, 12.0])
    r = np.asarray(fk_distance_residual(jnp.asarray(d), L, cfg))
    z = (d / L - 1 + 0.025) / 0.03
    want = stats.t.logpdf(z, df) - stats.t.logpdf(0.0, df)
    np.testing.assert_allclose(-0.5 * r**2, want, rtol=1e-10, atol=1e-12)
    assert np.all(np.sign(r) == np.sign(z))


def test_residual_jit_vmap_grad():
    cfg = SubjectFitConfig(fk_bias_frac=-0.025, fk_sd_frac=0.03, fk_df=2.0)
    f = lambda d: fk_distance_residual(d, L, cfg)  # noqa: E731
    d = jnp.asarray([8.5, 9.749, 9.75, 10.2])  # 9.75: z = 0 exactly
    np.testing.assert_allclose(jax.jit(f)(d), f(d), rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(jax.vmap(f)(d), f(d), rtol=1e-12, atol=1e-12)
    g = np.asarray(jax.vmap(jax.grad(f))(d))
    assert np.isfinite(g).all()
    h = 1e-6
    fd = (np.asarray(f(d + h)) - np.asarray(f(d - h))) / (2 * h)
    np.testing.assert_allclose(g, fd, rtol=1e-6, atol=1e-8)
    # at z = 0 the slope is that of the Gaussian of variance nu / (nu + 1)
    np.testing.assert_allclose(g[2], np.sqrt(3.0 / 2.0) / (0.03 * L), rtol=1e-9)


def test_nll_is_scipy_and_differentiable():
    e = np.random.default_rng(0).standard_t(3.0, 40) * 0.02 - 0.03
    p = np.array([-0.028, np.log(0.021), np.log(3.5)])
    want = -np.sum(stats.t.logpdf(e, 3.5, -0.028, 0.021))
    np.testing.assert_allclose(float(fk_error_nll(p, e)), want, rtol=1e-12)
    np.testing.assert_allclose(float(jax.jit(fk_error_nll)(p, e)), want, rtol=1e-12)
    g = np.asarray(jax.grad(fk_error_nll)(jnp.asarray(p), e))
    h = 1e-6
    fd = [
        (
            float(fk_error_nll(p + h * np.eye(3)[k], e))
            - float(fk_error_nll(p - h * np.eye(3)[k], e))
        )
        / (2 * h)
        for k in range(3)
    ]
    np.testing.assert_allclose(g, fd, rtol=1e-6, atol=1e-6)
    two = np.stack([p, p + 0.01])
    np.testing.assert_allclose(
        jax.vmap(fk_error_nll, in_axes=(0, None))(two, e),
        [float(fk_error_nll(x, e)) for x in two],
        rtol=1e-12,
    )


def test_fit_matches_scipy_mle():
    e = np.random.default_rng(5).standard_t(2.5, 300) * 0.025 - 0.03
    m = fit_fk_error_model(e, provenance={"source": "test"})
    df, loc, scale = stats.t.fit(e)
    np.testing.assert_allclose([m.bias_frac, m.sd_frac, m.df], [loc, scale, df], rtol=2e-3)
    assert m.n == 300 and m.provenance == {"source": "test"}
    g = fit_fk_error_model(e, likelihood="gaussian")
    assert g.df is None
    np.testing.assert_allclose([g.bias_frac, g.sd_frac], [e.mean(), e.std(ddof=1)], rtol=1e-12)
    cfg = m.config()
    assert cfg.fk_df == m.df and cfg.fk_sd_frac == m.sd_frac and cfg.fk_bias_frac == m.bias_frac


def test_fit_rejects_bad_input():
    with pytest.raises(ValueError, match="at least 5"):
        fit_fk_error_model([0.0, 0.01])
    with pytest.raises(ValueError, match=r"errors_frac\[3\]"):
        fit_fk_error_model([0.0, 0.01, -0.02, np.nan, 0.03, 0.0])
    with pytest.raises(ValueError, match="likelihood"):
        fit_fk_error_model(np.zeros(6) + np.arange(6) * 0.01, likelihood="cauchy")
    with pytest.raises(ValueError, match="sd_frac"):
        FkErrorModel(bias_frac=0.0, sd_frac=-0.1, df=None, n=3)
    with pytest.raises(ValueError, match="fk_df"):
        SubjectFitConfig(fk_df=-1.0)
    with pytest.raises(ValueError, match="fk_sd_frac"):
        SubjectFitConfig(fk_sd_frac=0.0)


def test_record_round_trip_and_errors(tmp_path):
    m = FkErrorModel(-0.0264, 0.0262, 2.0, 30, {"cohort": "sim", "seed": 2626})
    path = write_fk_error_model(tmp_path / "fk.toml", m)
    assert read_fk_error_model(path) == m
    g = FkErrorModel(-0.04, 0.05, None, 30)
    assert read_fk_error_model(write_fk_error_model(tmp_path / "g.toml", g)) == g
    bad = tmp_path / "bad.toml"
    bad.write_text(
        'format = "jaxmocap-fk-distance-error/1"\nlikelihood = "student_t"\n'
        "bias_frac = -0.02\nsd_frac = 0.03\nn = 30\n"
    )
    with pytest.raises(ValueError, match=r"bad\.toml.*'df'"):
        read_fk_error_model(bad)
    bad.write_text('format = "other/1"\n')
    with pytest.raises(ValueError, match=r"bad\.toml.*format"):
        read_fk_error_model(bad)


def test_committed_model_reads():
    """The model the coverage benchmark wrote (calibration/fk_distance_error.toml) is valid
    and says where it came from."""
    from pathlib import Path

    path = Path(__file__).resolve().parents[2] / "calibration" / "fk_distance_error.toml"
    m = read_fk_error_model(path)
    assert m.df is not None and m.n >= 5 and -0.2 < m.bias_frac < 0.0
    assert "cohort" in m.provenance and "script" in m.provenance
