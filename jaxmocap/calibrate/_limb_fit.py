"""The limb-length MAP fit (:func:`fit_limb_lengths`): Levenberg-Marquardt through optimistix on
the residuals of :mod:`._limbs`, optionally with the accelerometer noise estimated from the
fit, a magnitude adjustment for residuals correlated in time, and the Laplace covariance
(:class:`LimbFit`)."""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import lineax as lx
import optimistix as optx

from .._custom_types import Array, ArrayLike, Float
from .._skeleton import Skeleton
from ._limbs import (
    LimbData,
    LimbModel,
    LimbPrior,
    _acc_residual,
    _prior_residual,
    _theta_from,
    limb_parameter_names,
    limb_residuals,
    theta_to_skeleton,
)

__all__ = ["LimbFit", "fit_limb_lengths"]


class LimbFit(eqx.Module):
    """Result of :func:`fit_limb_lengths`.

    Attributes:
        skeleton: the fitted :class:`~jaxmocap.Skeleton` (unfitted fields: prior mean).
        theta: ``(p,)`` MAP parameters (:func:`limb_parameter_names` order).
        offset_m: ``(3,)`` lever arm of the pelvis unit (pelvis frame, m).
        cov: ``(p, p)`` Laplace covariance at the MAP (inverse Gauss–Newton Hessian).
        sd: ``(p,)`` its standard deviations.
        result: ``optx.RESULTS`` of the final solve (``successful`` or why not).
        steps: ``()`` solver steps of the final solve.
        acc_rms_m_s2: ``()`` RMS band-passed acceleration residual at the MAP.
        prior_z: ``()`` largest whitened prior residual at the MAP (how many prior standard
            deviations the fit moved a side-mean, side-difference or lever-arm component).
            Above about 3, the walk contradicts the stature prior: check the orientations
            (errors in them shrink the fitted lengths, see the module docstring).
        model: the :class:`LimbModel` used last (with the estimated noise when
            ``estimate_noise``): pass it to :func:`sample_limb_lengths`.
        names: static parameter names.
    """

    skeleton: Skeleton
    theta: Float[Array, " p"]
    offset_m: Float[Array, " 3"]
    cov: Float[Array, "p p"]
    sd: Float[Array, " p"]
    result: optx.RESULTS
    steps: Array
    acc_rms_m_s2: Float[Array, ""]
    prior_z: Float[Array, ""]
    model: LimbModel
    names: tuple[str, ...] = eqx.field(static=True)


def _block_adjustment(r: Array, jac: Array, sigma: Array, block: int) -> Array:
    """Magnitude adjustment of a likelihood whose residuals are correlated in time.

    With ``H = Σ_t J_tᵀJ_t / σ²`` (the white-noise information) and the per-block scores
    ``g_b = Σ_{t∈b} J_tᵀ r_t / σ²`` over blocks of ``block`` samples treated as independent,
    the robust ("sandwich") covariance of the estimate is ``H⁻¹ (Σ_b g_b g_bᵀ) H⁻¹``; the
    returned factor is the largest ratio of its variances to those of ``H⁻¹`` (≥ 1). Dividing
    the log-likelihood by it makes the posterior at least as wide as the sandwich in every
    parameter (the magnitude adjustment of composite likelihoods, Ribatet, Cooley & Davison
    2012, doi:10.5705/ss.2009.248).

    Args:
        r: ``(n, 3)`` residuals; jac: ``(n, 3, p)`` their Jacobian; sigma: noise level.
    """
    n, _, p = jac.shape
    nb = max(2, n // block)
    use = nb * block if n >= 2 * block else n - n % nb
    bl = use // nb
    jr = jnp.einsum("tcp,tc->tp", jac[:use], r[:use]) / sigma**2
    g = jnp.sum(jr.reshape(nb, bl, p), axis=1)
    g = g - jnp.mean(g, axis=0, keepdims=True)
    meat = g.T @ g * (nb / (nb - 1.0))
    h = jnp.einsum("tcp,tcq->pq", jac, jac) / sigma**2
    hinv = jnp.linalg.inv(h)
    sand = hinv @ meat @ hinv
    ratio = jnp.diagonal(sand) / jnp.diagonal(hinv)
    return jnp.maximum(jnp.max(ratio), 1.0)


def _solve(theta0, data, prior, model, max_steps):
    dtype = theta0.dtype
    tol = 1e-10 if dtype == jnp.float64 else 1e-5
    solver = optx.LevenbergMarquardt(rtol=tol, atol=tol, linear_solver=lx.Normal(lx.Cholesky()))
    fn = lambda th, args: limb_residuals(th, *args)
    return optx.least_squares(
        fn, solver, theta0, args=(data, prior, model), max_steps=max_steps, throw=False
    )


@eqx.filter_jit
def _fit(data, prior, model, theta0, max_steps, estimate_noise, min_noise, block):
    sol = _solve(theta0, data, prior, model, max_steps)
    theta = sol.value
    result, steps = sol.result, sol.stats["num_steps"]
    if estimate_noise and model.use_acceleration:
        acc_fn = lambda th: _acc_residual(th, data, prior, model)
        r = acc_fn(theta)
        sigma = jnp.maximum(jnp.sqrt(jnp.mean(r * r)), min_noise)
        tau = _block_adjustment(r, jax.jacfwd(acc_fn)(theta), sigma, block)
        model = eqx.tree_at(
            lambda m: (m.acc_noise_m_s2, m.acc_corr_samples),
            model,
            (sigma.astype(theta.dtype), tau.astype(theta.dtype)),
        )
        sol2 = _solve(theta, data, prior, model, max_steps)
        theta = sol2.value
        result = optx.RESULTS.where(result == optx.RESULTS.successful, sol2.result, result)
        steps = sol2.stats["num_steps"]
    jac = jax.jacfwd(lambda th: limb_residuals(th, data, prior, model))(theta)
    cov = jnp.linalg.inv(jac.T @ jac)
    if model.use_acceleration:
        rms = jnp.sqrt(jnp.mean(_acc_residual(theta, data, prior, model) ** 2))
    else:
        rms = jnp.asarray(jnp.nan, theta.dtype)
    sk, off = theta_to_skeleton(theta, prior, model)
    prior_z = jnp.max(jnp.abs(_prior_residual(theta, prior, model)))
    return sk, theta, off, cov, result, steps, rms, prior_z, model


def fit_limb_lengths(
    data: LimbData,
    prior: LimbPrior,
    model: LimbModel = LimbModel(),
    *,
    theta0: ArrayLike | None = None,
    max_steps: int = 100,
    estimate_noise: bool = True,
    min_noise_m_s2: float = 1e-3,
    block_s: float = 1.0,
    throw: bool = False,
) -> LimbFit:
    """MAP segment lengths of one walk: Levenberg–Marquardt (optimistix) on
    :func:`limb_residuals`.

    The solve is jit-compiled (``eqx.filter_jit``; the whole function can be wrapped in
    another ``eqx.filter_jit`` or ``vmap``-ed over subjects with ``throw=False``). With
    ``estimate_noise`` the noise level of the acceleration residuals and the magnitude
    adjustment for their correlation (blocks of ``block_s`` treated as independent, see
    ``_block_adjustment``) are estimated at a first MAP and the fit is repeated with them,
    so that the prior and the known distance get their proper weight and ``cov`` and
    :func:`sample_limb_lengths` are calibrated.

    Args:
        data: :func:`limb_data`.
        prior: :func:`stature_prior`.
        model: :class:`LimbModel` (what to fit, residual weights).
        theta0: start (default: the prior mean).
        max_steps: LM steps per solve.
        estimate_noise: see above.
        min_noise_m_s2: floor of the estimated noise (a perfect simulation gives ~0).
        block_s: length of the blocks (s) treated as independent by the magnitude
            adjustment (about one stride: gait errors repeat within a stride).
        throw: raise (outside jit) when the solver did not succeed; otherwise check
            ``fit.result``.

    Returns:
        :class:`LimbFit`, in the dtype of ``data``.
    """
    dtype = data.q_world_segment.dtype
    if theta0 is None:
        th0 = _theta_from(prior.mean, prior.offset_mean_m, model).astype(dtype)
    else:
        th0 = jnp.asarray(theta0, dtype)
        p = len(limb_parameter_names(model))
        if th0.shape != (p,):
            raise ValueError(f"fit_limb_lengths: theta0 must have shape ({p},), got {th0.shape}")
    if not (isinstance(block_s, int | float) and block_s > 0):
        raise ValueError(f"fit_limb_lengths: block_s must be positive, got {block_s!r}")
    block = max(2, int(round(block_s * data.sampling_rate_hz)))
    sk, theta, off, cov, result, steps, rms, prior_z, model_out = _fit(
        data,
        prior,
        model,
        th0,
        int(max_steps),
        bool(estimate_noise),
        float(min_noise_m_s2),
        block,
    )
    fit = LimbFit(
        skeleton=sk,
        theta=theta,
        offset_m=off,
        cov=cov,
        sd=jnp.sqrt(jnp.diagonal(cov)),
        result=result,
        steps=steps,
        acc_rms_m_s2=rms,
        prior_z=prior_z,
        model=model_out,
        names=limb_parameter_names(model),
    )
    if throw:
        fit = eqx.error_if(fit, result != optx.RESULTS.successful, "limb-length fit failed")
    return fit
