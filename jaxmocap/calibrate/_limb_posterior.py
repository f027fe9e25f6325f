"""The limb-length posterior (:func:`sample_limb_lengths`): emcee over the log posterior of
:mod:`._limbs`, one jitted log-probability for all walkers, and its result
(:class:`LimbPosterior`)."""

from __future__ import annotations

import dataclasses

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ._ensemble import check_sampler_arguments, run_ensemble
from ._limb_fit import LimbFit, fit_limb_lengths
from ._limbs import LimbData, LimbModel, LimbPrior, limb_log_posterior, limb_parameter_names

__all__ = ["LimbPosterior", "sample_limb_lengths"]


@dataclasses.dataclass(frozen=True)
class LimbPosterior:
    """Result of :func:`sample_limb_lengths` (NumPy).

    Attributes:
        names: parameter names.
        samples: ``(N, p)`` flat posterior samples after burn-in and thinning.
        log_prob: ``(N,)`` their log posterior.
        chain: ``(n_steps, n_walkers, p)`` the full chain (burn-in included).
        acceptance_fraction: ``(n_walkers,)``.
        autocorr_time: ``(p,)`` integrated autocorrelation time (steps) from emcee
            (``tol=0``: an estimate even on a short chain).
        chain_too_short: ``n_steps − burn_in < 50 τ_max`` (emcee's rule of thumb): the
            estimate of τ and the posterior tails are then unreliable.
        message: human-readable statement of the above.
        burn_in, thin: what was discarded and the thinning used.
        mean, std: ``{name: value}`` posterior mean and standard deviation per parameter.
    """

    names: tuple[str, ...]
    samples: np.ndarray
    log_prob: np.ndarray
    chain: np.ndarray
    acceptance_fraction: np.ndarray
    autocorr_time: np.ndarray
    chain_too_short: bool
    message: str
    burn_in: int
    thin: int
    mean: dict[str, float]
    std: dict[str, float]


@eqx.filter_jit
def _log_prob_batch(theta, data, prior, model):
    return jax.vmap(lambda th: limb_log_posterior(th, data, prior, model))(theta)


def sample_limb_lengths(
    data: LimbData,
    prior: LimbPrior,
    model: LimbModel | None = None,
    *,
    fit: LimbFit | None = None,
    n_walkers: int = 32,
    n_steps: int = 1500,
    burn_in: int | None = None,
    thin: int | None = None,
    seed: int = 0,
    init_scale: float = 0.5,
    progress: bool = False,
) -> LimbPosterior:
    """Sample the posterior of :func:`limb_log_posterior` with emcee's affine-invariant
    ensemble sampler (Foreman-Mackey et al. 2013, doi:10.1086/670067).

    The log posterior of all walkers is one jit-compiled, ``vmap``-ed JAX call per step
    (``vectorize=True``). Walkers start in a Gaussian ball around the MAP (``fit``, computed
    here if not given) with ``init_scale`` times the Laplace standard deviations.

    Args:
        data, prior: as for :func:`fit_limb_lengths`.
        model: default ``fit.model`` (the model with the estimated noise).
        fit: a :class:`LimbFit` of the same data (default: fitted here).
        n_walkers: ≥ 2 × the number of parameters, even.
        n_steps: steps per walker.
        burn_in: discarded steps (default ``max(n_steps // 4, 3 τ_max)``, at most half).
        thin: thinning (default ``max(1, τ_min // 2)``).
        seed: seeds the starting ball and emcee's generator (same seed, same chain).
        init_scale: width of the starting ball in Laplace standard deviations.
        progress: emcee's progress bar (needs tqdm).

    Returns:
        :class:`LimbPosterior`.

    Raises:
        ValueError: bad ``n_walkers`` / ``n_steps`` / ``burn_in`` / ``thin`` (naming it), or a
            starting ball outside the support.
    """
    try:
        import emcee  # noqa: F401 - refused before any work, not after the fit
    except ImportError as e:  # pragma: no cover
        raise ImportError("sample_limb_lengths needs emcee: pip install jaxmocap[mcmc]") from e
    if fit is None:
        fit = fit_limb_lengths(data, prior, model or LimbModel())
    model = fit.model if model is None else model
    names = limb_parameter_names(model)
    p = len(names)
    if fit.theta.shape != (p,):
        raise ValueError(f"sample_limb_lengths: fit has {fit.theta.shape[0]} parameters, model {p}")
    check_sampler_arguments("sample_limb_lengths", p, n_walkers, n_steps, burn_in, thin)
    if not (init_scale > 0):
        raise ValueError(f"sample_limb_lengths: init_scale must be positive, got {init_scale!r}")
    dtype = data.q_world_segment.dtype
    theta_map = np.asarray(fit.theta, dtype=float)
    sd = np.asarray(fit.sd, dtype=float)
    if not (np.isfinite(theta_map).all() and np.isfinite(sd).all()):
        raise ValueError("sample_limb_lengths: the MAP fit is not finite (check fit.result)")

    def log_prob(x: np.ndarray) -> np.ndarray:
        return np.asarray(_log_prob_batch(jnp.asarray(x, dtype), data, prior, model), float)

    rng = np.random.default_rng(seed)
    p0 = theta_map[None, :] + init_scale * sd[None, :] * rng.standard_normal((n_walkers, p))
    lp0 = log_prob(p0)
    if not np.isfinite(lp0).all():
        raise ValueError(
            "sample_limb_lengths: some starting walkers are outside the support; lower init_scale"
        )
    ch = run_ensemble(
        log_prob, p0, n_steps, seed=seed, burn_in=burn_in, thin=thin, progress=progress
    )
    flat, lp = ch.samples, ch.log_prob
    mean = flat.mean(axis=0)
    std = flat.std(axis=0, ddof=1)
    return LimbPosterior(
        names=names,
        samples=flat,
        log_prob=lp,
        chain=ch.chain,
        acceptance_fraction=ch.acceptance_fraction,
        autocorr_time=ch.autocorr_time,
        chain_too_short=ch.chain_too_short,
        message=ch.message,
        burn_in=ch.burn_in,
        thin=ch.thin,
        mean={n: float(v) for n, v in zip(names, mean)},
        std={n: float(v) for n, v in zip(names, std)},
    )
