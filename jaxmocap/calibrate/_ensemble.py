"""One emcee run with the convergence report that every posterior of the package gives.

Shared by :func:`jaxmocap.calibrate.sample_limb_lengths` and
:func:`jaxmocap.calibrate.subject_posterior`: an ensemble over a vectorised log-probability,
the integrated autocorrelation time per parameter, a burn-in and thinning chosen from it, the
effective sample count, and a message that starts with ``WARNING`` when the chain is shorter
than 50 autocorrelation times (Foreman-Mackey et al., "emcee: The MCMC Hammer", PASP 125, 2013,
doi:10.1086/670067, recommend at least that).
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable

import numpy as np

__all__ = ["EnsembleChain", "check_sampler_arguments", "run_ensemble"]


def check_sampler_arguments(what: str, n_params: int, n_walkers, n_steps, burn_in, thin) -> None:
    """Refuse sampler settings emcee cannot use, naming the calling function ``what``.

    Raises:
        ValueError: ``n_walkers`` not an even integer >= 2 x ``n_params``, ``n_steps`` < 10,
            ``burn_in`` outside ``[0, n_steps - 1)``, or ``thin`` < 1.
    """
    p = n_params
    if not (isinstance(n_walkers, int) and n_walkers >= 2 * p and n_walkers % 2 == 0):
        raise ValueError(
            f"{what}: n_walkers must be an even integer >= 2 x {p} parameters, got {n_walkers!r}"
        )
    if not (isinstance(n_steps, int) and n_steps >= 10):
        raise ValueError(f"{what}: n_steps must be an integer >= 10, got {n_steps!r}")
    if burn_in is not None and not (isinstance(burn_in, int) and 0 <= burn_in < n_steps - 1):
        raise ValueError(f"{what}: burn_in must be an integer in [0, n_steps-1), got {burn_in!r}")
    if thin is not None and not (isinstance(thin, int) and thin >= 1):
        raise ValueError(f"{what}: thin must be a positive integer, got {thin!r}")


@dataclasses.dataclass(frozen=True)
class EnsembleChain:
    """What :func:`run_ensemble` returns (samples after burn-in and thinning, flat)."""

    samples: np.ndarray
    log_prob: np.ndarray
    chain: np.ndarray
    acceptance_fraction: np.ndarray
    autocorr_time: np.ndarray
    effective_samples: np.ndarray
    chain_too_short: bool
    message: str
    burn_in: int
    thin: int
    wall_s: float


def run_ensemble(
    log_prob: Callable[[np.ndarray], np.ndarray],
    p0: np.ndarray,
    n_steps: int,
    *,
    seed: int,
    burn_in: int | None,
    thin: int | None,
    progress: bool = False,
) -> EnsembleChain:
    """emcee over ``log_prob`` (``(n_walkers, p) -> (n_walkers,)``, vectorised) from ``p0``;
    convergence as :func:`jaxmocap.calibrate.sample_limb_lengths` reports it, plus the
    effective sample count ``n_walkers (n_steps − burn_in) / τ`` per parameter."""
    try:
        import emcee
    except ImportError as e:  # pragma: no cover
        raise ImportError("the posterior needs emcee: pip install jaxmocap[mcmc]") from e
    n_walkers, p = p0.shape
    sampler = emcee.EnsembleSampler(n_walkers, p, log_prob, vectorize=True)
    sampler.random_state = np.random.RandomState(seed).get_state()
    t0 = time.perf_counter()
    sampler.run_mcmc(p0, n_steps, progress=progress)
    wall = time.perf_counter() - t0
    tau = np.asarray(sampler.get_autocorr_time(tol=0), dtype=float)
    tau_max = float(np.nanmax(tau))
    if burn_in is None:
        burn_in = int(min(n_steps // 2, max(n_steps // 4, math.ceil(3 * tau_max))))
    if thin is None:
        thin = max(1, int(np.nanmin(tau) // 2))
    kept = n_steps - burn_in
    too_short = bool(kept < 50 * tau_max)
    if too_short:
        msg = (
            f"WARNING: chain too short: {kept} steps after burn-in < 50 x tau_max = "
            f"{50 * tau_max:.0f}; run about {int(math.ceil(50 * tau_max + burn_in))} steps for "
            "reliable intervals"
        )
    else:
        msg = f"chain length ok: {kept} steps after burn-in >= 50 x tau_max ({tau_max:.1f})"
    return EnsembleChain(
        samples=np.asarray(sampler.get_chain(discard=burn_in, thin=thin, flat=True)),
        log_prob=np.asarray(sampler.get_log_prob(discard=burn_in, thin=thin, flat=True)),
        chain=np.asarray(sampler.get_chain()),
        acceptance_fraction=np.asarray(sampler.acceptance_fraction),
        autocorr_time=tau,
        effective_samples=n_walkers * kept / tau,
        chain_too_short=too_short,
        message=msg,
        burn_in=burn_in,
        thin=thin,
        wall_s=wall,
    )
