"""Posterior of a subject's calibration parameters on the pipeline's own outputs (emcee).

The model is the one :func:`jaxmocap.calibrate.fit_subject` fits, with nothing added: the
whitened residuals of :func:`jaxmocap.calibrate.subject_residuals` (the walks' fk and zupt
distances against the known route length, then the anthropometric prior of
:func:`jaxmocap.calibrate.subject_prior`), read as a Gaussian log-posterior

    log p(y | walks) = −½ ‖r(y)‖² + const,      y = (thigh_scale, shank_scale, stance_threshold),

truncated to a support: scales in ``(0.5, 1.5)`` and the stance parameter within 6 prior sd
of its prior mean (for the adaptive detector's ``threshold_frac`` also within ``(0.01,
0.99)``: outside it the threshold leaves the two class means it interpolates between).

Measurement noise: **stated, not marginalised.** The fk residual follows the config's fk
distance error model (:func:`jaxmocap.calibrate.fk_distance_residual`): by default a
zero-mean Gaussian of sd ``SubjectFitConfig.distance_sd_frac × route length`` (2 %); with a
model learned on a simulated calibration cohort (:func:`jaxmocap.calibrate.fit_fk_error_model`,
``calibration/fk_distance_error.toml``) a bias and a Student-t spread, whose ``−½ r²`` is
the Student-t log density. The zupt residual keeps the Gaussian of ``distance_sd_frac``.
One walk gives one residual per method, so the data cannot estimate the noise; its
parameters come from simulation, and the coverage benchmark
(``benchmarks/bench_subject_coverage.py``) is what tests them.

Priors: exactly the fit's, :func:`subject_prior` (independent ``N(1, cv²)`` scales when the
height is known, plus a shared stature factor when not; the stance parameter ``N(detector
default, stance_prior_sd²)``), truncated to the support above.

How the log-posterior is evaluated (``stance_grid``): the residuals split into a lengths
block (fk distance, a function of the scales only) and a stance block (zupt distance, a
function of the threshold only, see :func:`jaxmocap.calibrate.walk_distances`), and the prior
of :func:`subject_prior` is block-diagonal between them, so the log-posterior is a sum of a
lengths term and a stance term. The lengths term is cheap: for a fixed support foot and
fixed orientations the fk pelvis path is *affine* in the thigh and shank lengths (the chain
hangs from the anchored foot, ``p = anchor − Σ R_k L_k e_k``; the heel/toe hand-over depends
on the foot's geometry only), so each walk's net displacement is ``c₀ + s_thigh c₁ + s_shank
c₂`` with ``c`` read off the chain once (checked at run time at two other points; if the
check fails the chain is evaluated directly at every step). The stance term runs the two
foot INS of the ``zupt`` method per value, ~10 ms per walker on a 2-core CPU: it is
evaluated on ``stance_grid`` nodes across the support and interpolated linearly between them
(its prior part is added exactly). ``stance_grid=None`` evaluates the full
:func:`subject_residuals` for every walker at every step instead (exact; 0.35 s per step of
32 walkers on a shared 2-core CPU against ~1.5 ms for the fast form).

Sampler: emcee's affine-invariant ensemble (Foreman-Mackey et al. 2013,
doi:10.1086/670067), all walkers in one jitted, ``vmap``-ed call per step
(``vectorize=True``), started in a ball around the :func:`fit_subject` MAP; the conventions
of :func:`jaxmocap.calibrate.sample_limb_lengths` (``get_autocorr_time(tol=0)``, burn-in
``max(n_steps/4, 3 τ_max)`` at most half, the ``50 τ`` rule).

What the data do not identify stays visible: a straight walk fixes (roughly) thigh + shank,
not the split, and the zupt distance barely moves with the stance threshold. The result
reports each parameter's posterior against its prior sd (``identified``: posterior sd <
prior sd / √2, :class:`SubjectFit`'s criterion), the posterior of thigh + shank and the
thigh/shank correlation.

Public API: :func:`subject_posterior`, :class:`SubjectPosterior`,
:func:`subject_log_posterior`.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Sequence

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._custom_types import Array, ArrayLike, Float
from .._skeleton import Skeleton
from ..displacement import fk_displacement
from ._ensemble import check_sampler_arguments
from ._ensemble import run_ensemble as _run_ensemble
from ._limb_propagation import _stance_mids
from ._subject import (
    _HALF_VAR,
    PARAMETER_NAMES,
    CalibrationWalk,
    SubjectFit,
    SubjectFitConfig,
    SubjectPrior,
    _scaled_skeleton,
    _strong_arrays,
    _traced,
    fit_subject,
    fk_distance_residual,
    stack_walks,
    subject_residuals,
    walk_distances,
)

__all__ = ["SubjectPosterior", "subject_log_posterior", "subject_posterior"]

SCALE_BOUNDS = (0.5, 1.5)
"""Support of ``thigh_scale`` and ``shank_scale`` (a leg half or one and a half times the
prior's is not a person's)."""

_STANCE_SD_SPAN = 6.0  # stance support: prior mean ± 6 prior sd
_ADAPTIVE_BOUNDS = (0.01, 0.99)  # threshold_frac interpolates between two class means
_QUANTILES = (0.05, 0.5, 0.95)


# --------------------------------------------------------------------------------------------
# the log-posterior (pure: jit, vmap, grad inside the support)
# --------------------------------------------------------------------------------------------


def _bounds(prior: SubjectPrior, config: SubjectFitConfig, dtype) -> tuple[Array, Array]:
    mu = prior.mean[..., 2]
    sd = jnp.sqrt(prior.covariance[..., 2, 2])
    lo_t, hi_t = mu - _STANCE_SD_SPAN * sd, mu + _STANCE_SD_SPAN * sd
    if config.stance == "adaptive":
        lo_t = jnp.maximum(lo_t, _ADAPTIVE_BOUNDS[0])
        hi_t = jnp.minimum(hi_t, _ADAPTIVE_BOUNDS[1])
    lo = jnp.stack([jnp.asarray(SCALE_BOUNDS[0], dtype)] * 2 + [jnp.asarray(lo_t, dtype)])
    hi = jnp.stack([jnp.asarray(SCALE_BOUNDS[1], dtype)] * 2 + [jnp.asarray(hi_t, dtype)])
    return lo, hi


def _truncate(y: Array, lo: Array, hi: Array, fn: Callable[[Array], Array]) -> Array:
    """``fn(y)`` inside ``(lo, hi)``, ``−inf`` outside or where not finite (emcee raises on a
    NaN). ``fn`` is evaluated at a clipped point outside, so its gradient stays finite there
    (the double-``where`` of jaxlie/mjx: a NaN in the untaken branch would poison ``grad``)."""
    inside = jnp.all((y > lo) & (y < hi))
    lp = fn(jnp.where(inside, y, jnp.clip(y, lo, hi)))
    return jnp.where(inside & jnp.isfinite(lp), lp, -jnp.inf)


def subject_log_posterior(
    params: Float[ArrayLike, "3"],
    walks: CalibrationWalk,
    prior: SubjectPrior,
    config: SubjectFitConfig = SubjectFitConfig(),
) -> Float[Array, ""]:
    """Log posterior (up to a constant) of :data:`PARAMETER_NAMES`: ``−½ ‖subject_residuals‖²``
    on the support (module docstring), ``−inf`` outside it and where not finite.

    The exact, full evaluation (both foot INS per call): the reference that the fast form of
    :func:`subject_posterior` is tested against. ``walks`` carries a leading walk axis
    (:func:`stack_walks`). Pure: ``jit``, ``vmap`` and ``grad`` (inside the support) apply.
    """
    y = jnp.asarray(params)
    lo, hi = _bounds(prior, config, y.dtype)

    def lp(x):
        r = subject_residuals(x, walks, prior, config)
        return -0.5 * jnp.sum(r * r)

    return _truncate(y, lo, hi, lp)


class _Tables(eqx.Module):
    """What the fast log-posterior needs (module docstring): per walk the affine fk
    displacement ``c0 + s_t c1 + s_s c2`` (``(W, 3, 2)``), or the walks themselves; the stance
    term's data part on a grid; the prior blocks."""

    coef: Float[Array, "walks 3 2"]
    length_m: Float[Array, " walks"]
    fk_config: SubjectFitConfig
    mean: Float[Array, "3"]
    sqrt_info_len: Float[Array, "2 2"]
    sqrt_info_stance: Float[Array, ""]
    grid: Float[Array, " nodes"]
    grid_logl: Float[Array, " nodes"]
    lo: Float[Array, "3"]
    hi: Float[Array, "3"]


def _fk_vector(scales: Array, walk: CalibrationWalk, skeleton: Skeleton) -> Array:
    """Net horizontal fk pelvis displacement vector ``(2,)`` of one walk (as
    :func:`walk_distances` measures it, before the norm)."""
    sk = _scaled_skeleton(skeleton, scales)
    p = fk_displacement(sk, walk.q_world_segment, walk.support).pelvis_m
    return p[walk.last, :2] - p[walk.first, :2]


def _fk_vectors(scales, walks, skeleton):
    return jax.vmap(lambda w: _fk_vector(scales, w, skeleton))(walks)  # (W, 2)


@eqx.filter_jit
def _fk_vectors_many(scales, walks, skeleton):
    return jax.lax.map(lambda x: _fk_vectors(x, walks, skeleton), scales, batch_size=64)


def _fast_log_posterior(y: Array, t: _Tables) -> Array:
    def lp(x):
        v = t.coef[:, 0] + x[0] * t.coef[:, 1] + x[1] * t.coef[:, 2]  # (W, 2)
        # +tiny as in walk_distances: a finite gradient of the norm at zero displacement
        d = jnp.sqrt(jnp.sum(v * v, -1) + jnp.finfo(v.dtype).tiny)
        r = fk_distance_residual(d, t.length_m, t.fk_config)
        z_len = t.sqrt_info_len @ (x[:2] - t.mean[:2])
        z_st = t.sqrt_info_stance * (x[2] - t.mean[2])
        stance_data = jnp.interp(x[2], t.grid, t.grid_logl)
        return -0.5 * (jnp.sum(r * r) + jnp.sum(z_len * z_len) + z_st * z_st) + stance_data

    return _truncate(y, t.lo, t.hi, lp)


@eqx.filter_jit
def _fast_batch(y, tables):
    return jax.vmap(lambda x: _fast_log_posterior(x, tables))(y)


@eqx.filter_jit
def _exact_batch(y, walks, prior, config):
    return jax.vmap(lambda x: subject_log_posterior(x, walks, prior, config))(y)


@eqx.filter_jit
def _affine_coefficients(y_map, walks, skeleton):
    """``(W, 3, 2)`` coefficients of the affine fk displacement (Jacobian at the MAP), and the
    largest relative misfit of the affine form at two other points (the check)."""
    f = lambda s: _fk_vectors(s, walks, skeleton)  # noqa: E731
    s0 = y_map[:2]
    v0 = f(s0)
    jac = jax.jacfwd(f)(s0)  # (W, 2, 2): d v / d s
    c1, c2 = jac[..., 0], jac[..., 1]
    c0 = v0 - s0[0] * c1 - s0[1] * c2
    coef = jnp.stack([c0, c1, c2], 1)
    misfit = []
    for s in (jnp.stack([s0[0] * 0.9, s0[1] * 1.07]), jnp.stack([s0[0] * 1.08, s0[1] * 0.93])):
        pred = c0 + s[0] * c1 + s[1] * c2
        misfit.append(jnp.max(jnp.abs(f(s) - pred)) / jnp.max(jnp.abs(v0)))
    return coef, jnp.max(jnp.stack(misfit))


@eqx.filter_jit
def _stance_grid_logl(grid, s_map, walks, prior, config):
    """Data part of the stance term, ``−½ Σ_w r_zupt,w(θ)²``, at each grid node."""

    def one(theta):
        y = jnp.concatenate([s_map, theta[None]])
        d = jax.vmap(lambda w: walk_distances(y, w, prior.skeleton, config))(walks)  # (W, 2)
        sd = jnp.asarray(config.distance_sd_frac, d.dtype) * walks.route_length_m
        r = (d[:, 1] - walks.route_length_m) / sd
        return -0.5 * jnp.sum(r * r), d[:, 1]

    return jax.lax.map(one, grid, batch_size=16)


# --------------------------------------------------------------------------------------------
# the sampler (emcee, outside jit)
# --------------------------------------------------------------------------------------------


def _start_ball(center, sd, lo, hi, n_walkers, init_scale, rng, log_prob) -> np.ndarray:
    """Walkers around ``center`` (``init_scale`` sd), redrawn where outside the support."""
    p0 = center[None] + init_scale * sd[None] * rng.standard_normal((n_walkers, center.size))
    for _ in range(100):
        bad = ~np.all((p0 > lo) & (p0 < hi), axis=1)
        if not bad.any():
            break
        p0[bad] = center[None] + init_scale * sd[None] * rng.standard_normal((bad.sum(), sd.size))
    lp0 = log_prob(p0)
    if not np.isfinite(lp0).all():
        raise ValueError(
            "subject_posterior: some starting walkers are outside the support; lower init_scale"
        )
    return p0


# --------------------------------------------------------------------------------------------
# result
# --------------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class SubjectPosterior:
    """Result of :func:`subject_posterior` (NumPy; one subject).

    Attributes:
        names: :data:`PARAMETER_NAMES`.
        samples: ``(N, 3)`` flat posterior samples after burn-in and thinning.
        log_prob: ``(N,)`` their log posterior (the form that was sampled).
        chain: ``(n_steps, n_walkers, 3)`` the full chain (burn-in included).
        acceptance_fraction: ``(n_walkers,)``.
        autocorr_time: ``(3,)`` integrated autocorrelation time (steps), emcee ``tol=0``.
        effective_samples: ``(3,)`` ``n_walkers (n_steps − burn_in) / τ``.
        chain_too_short: ``n_steps − burn_in < 50 τ_max``.
        message: the convergence statement (starts with ``WARNING`` when too short).
        burn_in, thin: what was discarded, and the thinning.
        map: ``(3,)`` the :func:`fit_subject` estimate the walkers started around.
        mean, std: ``(3,)`` posterior mean and standard deviation.
        ci90: ``(3, 2)`` central 90 % credible intervals.
        prior_sd: ``(3,)``.
        identified: ``(3,)`` bool, posterior sd < prior sd / √2 (``SubjectFit``'s criterion).
        correlation: ``(3, 3)`` posterior correlation; ``[0, 1]`` is thigh/shank (a strong
            negative value is the ridge: the walks fix a combination, not the split).
        thigh_plus_shank_m: ``(N, 2)`` samples of thigh + shank per side (m).
        leg_m: ``(N,)`` the mean of the two sides (m).
        leg_summary: ``{"mean", "std", "ci90", "prior_sd", "identified"}`` of ``leg_m``.
        distance_fk_m: ``(W, 3)`` 5/50/95 % posterior quantiles of each walk's fk distance
            (parameter uncertainty only).
        distance_fk_predictive_m: ``(W, 3)`` the same with the fk error model's spread added
            (scale ``fk_sd_frac × route length``, Gaussian or Student-t as configured; a band
            for the distance a repeat of the walk would give).
        distance_zupt_m: ``(W, 3)`` the zupt distance's quantiles (interpolated on the stance
            grid; ``None`` quantiles when the exact form was sampled).
        trajectory_m: ``(W, T, 3, 3)`` posterior predictive band of the fk pelvis path: per walk
            and sample, the 5/50/95 % quantiles (axis 2) of the pelvis position (x, y, z, axis
            3; m, world) relative to its position at the walk's ``first`` sample, over the
            same posterior draws as the stride bands (lengths uncertainty only: the chain at
            each drawn thigh/shank, on the walk's own orientations); NaN past a walk's own
            samples (padding).
        stride_length_m: ``{"l": (S_l, 3), "r": (S_r, 3)}`` per stride of the walks, 5/50/95 %
            quantiles of the horizontal ankle displacement between the middles of
            consecutive supports of that foot (fk chain; standing periods left out).
        route_length_m: ``(W,)``.
        distance_sd_frac: the stated walk-distance noise (fraction of the route length).
        method: ``"factorised"`` (affine fk, stance on a grid) or ``"exact"``.
        fk_affine_misfit: relative misfit of the affine fk form at the check points.
        sampler_s: emcee wall time (s); ``n_steps``, ``n_walkers``.
    """

    names: tuple[str, ...]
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
    map: np.ndarray
    mean: np.ndarray
    std: np.ndarray
    ci90: np.ndarray
    prior_sd: np.ndarray
    identified: np.ndarray
    correlation: np.ndarray
    thigh_plus_shank_m: np.ndarray
    leg_m: np.ndarray
    leg_summary: dict
    distance_fk_m: np.ndarray
    distance_fk_predictive_m: np.ndarray
    distance_zupt_m: np.ndarray | None
    stride_length_m: dict
    trajectory_m: np.ndarray
    route_length_m: np.ndarray
    distance_sd_frac: float
    method: str
    fk_affine_misfit: float
    sampler_s: float
    n_steps: int
    n_walkers: int

    def summary(self) -> dict:
        """JSON-ready summary (no samples)."""
        out = {
            "method": self.method,
            "message": self.message,
            "chain_too_short": self.chain_too_short,
            "n_walkers": self.n_walkers,
            "n_steps": self.n_steps,
            "burn_in": self.burn_in,
            "thin": self.thin,
            "acceptance_fraction_mean": float(np.mean(self.acceptance_fraction)),
            "sampler_s": self.sampler_s,
            "distance_sd_frac": self.distance_sd_frac,
            "thigh_shank_correlation": float(self.correlation[0, 1]),
            "leg": {k: _jsonable(v) for k, v in self.leg_summary.items()},
        }
        for i, n in enumerate(self.names):
            out[n] = {
                "map": float(self.map[i]),
                "mean": float(self.mean[i]),
                "std": float(self.std[i]),
                "ci90": self.ci90[i].tolist(),
                "prior_sd": float(self.prior_sd[i]),
                "identified": bool(self.identified[i]),
                "autocorr_time": float(self.autocorr_time[i]),
                "effective_samples": float(self.effective_samples[i]),
            }
        out["distance_fk_m"] = self.distance_fk_m.tolist()
        out["distance_fk_predictive_m"] = self.distance_fk_predictive_m.tolist()
        if self.distance_zupt_m is not None:
            out["distance_zupt_m"] = self.distance_zupt_m.tolist()
        out["stride_length_m"] = {k: v.tolist() for k, v in self.stride_length_m.items()}
        # the trajectory band at each walk's last sample (the whole band: trajectory_m)
        ends = []
        for band in self.trajectory_m:
            ok = np.flatnonzero(np.isfinite(band[:, 1, 0]))
            ends.append(band[ok[-1]].tolist() if ok.size else None)
        out["trajectory_end_m"] = ends
        return out


def _jsonable(v):
    if isinstance(v, np.ndarray):
        return v.tolist()
    if isinstance(v, np.generic):
        return v.item()
    return v


# --------------------------------------------------------------------------------------------
# predictive quantities
# --------------------------------------------------------------------------------------------


def _support_mids(
    support: np.ndarray, valid: np.ndarray, sampling_rate_hz: float
) -> list[np.ndarray]:
    """Per foot, the middles of its support runs, without flickers (< 0.2 s) and without the
    first and last run (the standing periods at both ends, not a stride's stance)."""
    n = int(valid.sum())
    min_len = max(1, int(round(0.2 * sampling_rate_hz)))
    out = []
    for i in range(2):
        s = support[:n, i] > 0.5
        pad = np.concatenate([[False], s, [False]])
        d = np.diff(pad.astype(int))
        lengths = np.flatnonzero(d == -1) - np.flatnonzero(d == 1)
        mids = _stance_mids(s)[lengths >= min_len]
        out.append(mids[1:-1] if mids.size > 2 else mids[:0])
    return out


@eqx.filter_jit
def _ankles(scales, walk, skeleton, idx):
    from .._kinematics import forward_kinematics

    def one(s):
        sk = _scaled_skeleton(skeleton, s)
        pel = fk_displacement(sk, walk.q_world_segment, walk.support).pelvis_m
        return forward_kinematics(sk, walk.q_world_segment[idx], pel[idx]).ankle[..., :2]

    return jax.lax.map(one, scales)  # (N, len(idx), 2, 2)


@eqx.filter_jit
def _pelvis_paths(scales, walk, skeleton):
    """``(N, T, 3)`` fk pelvis path of one walk at each of ``N`` scale draws."""

    def one(s):
        sk = _scaled_skeleton(skeleton, s)
        return fk_displacement(sk, walk.q_world_segment, walk.support).pelvis_m

    return jax.lax.map(one, scales, batch_size=32)


def _trajectory_bands(scales, walks, skeleton) -> np.ndarray:
    """``(W, T, 3 quantiles, 3 axes)``: per walk and sample, the 5/50/95 % quantiles over the
    draws of the fk pelvis position relative to its position at ``walk.first`` (NaN past the
    walk's own samples)."""
    out = []
    for k in range(walks.dt.shape[0]):
        w = jax.tree_util.tree_map(lambda x, k=k: x[k] if eqx.is_array(x) else x, walks)
        p = np.asarray(_pelvis_paths(jnp.asarray(scales), w, skeleton), float)  # (N, T, 3)
        p = p - p[:, int(w.first)][:, None]
        band = np.moveaxis(np.quantile(p, _QUANTILES, axis=0), 0, -2)  # (T, 3 q, 3 axes)
        band[~np.asarray(w.valid)] = np.nan
        out.append(band)
    return np.stack(out)


def _stride_bands(scales, walks, skeleton, sampling_rate_hz) -> dict:
    bands: dict[str, list] = {"l": [], "r": []}
    n_walks = walks.dt.shape[0]
    for k in range(n_walks):
        w = jax.tree_util.tree_map(lambda x, k=k: x[k] if eqx.is_array(x) else x, walks)
        mids = _support_mids(np.asarray(w.support), np.asarray(w.valid), sampling_rate_hz)
        idx = np.concatenate(mids).astype(np.int32)
        if idx.size == 0:
            continue
        ank = np.asarray(_ankles(jnp.asarray(scales), w, skeleton, jnp.asarray(idx)))
        start = 0
        for side, key in enumerate(("l", "r")):
            m = mids[side].size
            a = ank[:, start : start + m, side]  # (N, m, 2)
            start += m
            if m >= 2:
                strides = np.linalg.norm(np.diff(a, axis=1), axis=-1)  # (N, m − 1)
                bands[key].append(np.quantile(strides, _QUANTILES, axis=0).T)
    return {k: np.concatenate(v, 0) if v else np.zeros((0, 3)) for k, v in bands.items()}


# --------------------------------------------------------------------------------------------
# the public entry point
# --------------------------------------------------------------------------------------------


def _build_tables(walks, prior, config, y_map, stance_grid, lo, hi):
    """The fast form's tables (module docstring), or ``None`` where it does not apply (no
    grid asked for, a prior coupling lengths and stance, an fk chain failing the affine
    check). Also returns the affine coefficients, the check's misfit, the stance grid and the
    zupt distances ``(nodes, W)`` on it."""
    dtype = walks.q_world_segment.dtype
    cov = np.asarray(prior.covariance, float)
    coef, misfit = _affine_coefficients(jnp.asarray(y_map, dtype), walks, prior.skeleton)
    misfit = float(misfit)
    split = np.all(cov[:2, 2] == 0.0) and np.all(cov[2, :2] == 0.0)
    if stance_grid is None or not split or not misfit < 1e-9:
        return None, coef, misfit, None, None
    lengths = walks.route_length_m
    grid = jnp.linspace(lo[2], hi[2], stance_grid, dtype=dtype)
    logl, zupt_grid = _stance_grid_logl(grid, jnp.asarray(y_map[:2], dtype), walks, prior, config)
    info = np.linalg.inv(cov)
    tables = _Tables(
        coef=coef,
        length_m=jnp.asarray(lengths, dtype),
        fk_config=config,
        mean=jnp.asarray(prior.mean, dtype),
        # info = L Lᵀ: ‖Lᵀ x‖² = xᵀ info x (the block is inv(cov[:2, :2]) as cov is split)
        sqrt_info_len=jnp.asarray(np.linalg.cholesky(info[:2, :2]).T, dtype),
        sqrt_info_stance=jnp.asarray(math.sqrt(info[2, 2]), dtype),
        grid=grid,
        grid_logl=logl,
        lo=jnp.asarray(lo, dtype),
        hi=jnp.asarray(hi, dtype),
    )
    return tables, coef, misfit, grid, zupt_grid


def subject_posterior(
    walks: CalibrationWalk | Sequence[CalibrationWalk],
    prior: SubjectPrior,
    config: SubjectFitConfig = SubjectFitConfig(),
    *,
    n_walkers: int = 32,
    n_steps: int = 3000,
    seed: int = 0,
    fit: SubjectFit | None = None,
    burn_in: int | None = None,
    thin: int | None = None,
    init_scale: float = 0.5,
    stance_grid: int | None = 129,
    n_predictive: int = 400,
    progress: bool = False,
) -> SubjectPosterior:
    """Sample the posterior of one subject's thigh/shank scales and stance threshold.

    The likelihood and prior are :func:`fit_subject`'s (module docstring): Gaussian walk
    distance residuals of stated sd ``config.distance_sd_frac × route length`` (default 2 %),
    the anthropometric prior of :func:`subject_prior`, truncated to a support.

    Args:
        walks: the subject's calibration walks (:func:`prepare_walk`; a list, padded to one
            length, or stacked with a leading walk axis).
        prior: :func:`subject_prior`.
        config: :class:`SubjectFitConfig` (the noise scale ``distance_sd_frac`` included).
        n_walkers: even, ≥ 6.
        n_steps: steps per walker (≥ 10).
        seed: seeds the starting ball, emcee's generator and the predictive noise.
        fit: the :func:`fit_subject` result of the same walks (fitted here if not given).
        burn_in, thin: default ``max(n_steps // 4, 3 τ_max)`` (at most half), ``τ_min // 2``.
        init_scale: starting ball width in the fit's standard errors.
        stance_grid: nodes of the stance term's grid (≥ 9); ``None``: the exact
            :func:`subject_log_posterior` at every step (slow). The exact form is also used
            when the prior couples lengths and stance, or the fk chain fails the affine check.
        n_predictive: posterior samples (thinned evenly) pushed through the chain for the
            stride and trajectory bands.
        progress: emcee's progress bar (needs tqdm).

    Returns:
        :class:`SubjectPosterior`.

    Raises:
        ValueError: bad ``n_walkers`` / ``n_steps`` / ``burn_in`` / ``thin`` / ``stance_grid``
            (naming it), a non-finite MAP, or a starting ball outside the support.
    """
    if not isinstance(walks, CalibrationWalk):
        walks = stack_walks(list(walks))
    elif walks.dt.ndim == 1:
        walks = stack_walks([walks])
    p = len(PARAMETER_NAMES)
    check_sampler_arguments("subject_posterior", p, n_walkers, n_steps, burn_in, thin)
    if stance_grid is not None and not (isinstance(stance_grid, int) and stance_grid >= 9):
        raise ValueError(
            f"subject_posterior: stance_grid must be an integer >= 9 or None, got {stance_grid!r}"
        )
    if not init_scale > 0:
        raise ValueError(f"subject_posterior: init_scale must be positive, got {init_scale!r}")
    walks = _strong_arrays(walks)
    prior = _strong_arrays(prior)
    tcfg = _traced(config)
    if fit is None:
        fit = fit_subject(walks, prior, config)
    dtype = walks.q_world_segment.dtype
    y_map = np.asarray(fit.params, float)
    se = np.asarray(fit.std_err, float)
    if not (np.isfinite(y_map).all() and np.isfinite(se).all()):
        raise ValueError("subject_posterior: the MAP fit is not finite (check fit.result)")
    lo, hi = (np.asarray(b, float) for b in _bounds(prior, config, dtype))
    cov = np.asarray(prior.covariance, float)
    lengths = np.asarray(walks.route_length_m, float)
    fk_sd = config.distance_sd_frac if config.fk_sd_frac is None else config.fk_sd_frac
    sd_m = float(fk_sd) * lengths

    tables, coef, misfit, grid, zupt_grid = _build_tables(
        walks, prior, tcfg, y_map, stance_grid, lo, hi
    )
    factorised = tables is not None
    if factorised:

        def log_prob(x: np.ndarray) -> np.ndarray:
            return np.asarray(_fast_batch(jnp.asarray(x, dtype), tables), float)
    else:

        def log_prob(x: np.ndarray) -> np.ndarray:
            return np.asarray(_exact_batch(jnp.asarray(x, dtype), walks, prior, tcfg), float)

    rng = np.random.default_rng(seed)
    center = np.clip(y_map, lo + 1e-6 * (hi - lo), hi - 1e-6 * (hi - lo))
    p0 = _start_ball(center, se, lo, hi, n_walkers, init_scale, rng, log_prob)
    ch = _run_ensemble(
        log_prob, p0, n_steps, seed=seed, burn_in=burn_in, thin=thin, progress=progress
    )

    s = ch.samples
    mean = s.mean(0)
    std = s.std(0, ddof=1)
    ci90 = np.quantile(s, [0.05, 0.95], axis=0).T
    prior_sd = np.sqrt(np.diag(cov))
    corr = np.corrcoef(s.T)
    base = np.stack(
        [np.asarray(prior.skeleton.thigh_m, float), np.asarray(prior.skeleton.shank_m, float)], -1
    )  # (2 sides, 2)
    ts = s[:, :2] @ base.T  # (N, 2 sides)
    leg = ts.mean(1)
    w_leg = base.mean(0)  # leg = w_leg · scales
    leg_prior_sd = float(np.sqrt(w_leg @ cov[:2, :2] @ w_leg))
    leg_sd = float(leg.std(ddof=1))
    leg_summary = {
        "mean": float(leg.mean()),
        "std": leg_sd,
        "ci90": np.quantile(leg, [0.05, 0.95]).tolist(),
        "map": float(w_leg @ y_map[:2]),
        "prior_mean": float(w_leg @ np.asarray(prior.mean, float)[:2]),
        "prior_sd": leg_prior_sd,
        "identified": bool(leg_sd < leg_prior_sd * _HALF_VAR),
    }

    if misfit < 1e-9:  # the affine form gives each sample's fk distance at once
        c = np.asarray(coef, float)
        v = c[None, :, 0] + s[:, None, 0:1] * c[None, :, 1] + s[:, None, 1:2] * c[None, :, 2]
    else:
        v = np.asarray(_fk_vectors_many(jnp.asarray(s[:, :2], dtype), walks, prior.skeleton))
    d_fk = np.linalg.norm(v, axis=-1)  # (N, W)
    if config.fk_df is None:
        eps = rng.standard_normal(d_fk.shape)
    else:
        eps = rng.standard_t(float(config.fk_df), d_fk.shape)
    noise = eps * sd_m[None]
    dist_fk = np.quantile(d_fk, _QUANTILES, axis=0).T
    dist_fk_pred = np.quantile(d_fk + noise, _QUANTILES, axis=0).T
    dist_zupt = None
    if zupt_grid is not None:
        zg = np.asarray(zupt_grid, float)  # (nodes, W)
        gr = np.asarray(grid, float)
        d_z = np.stack([np.interp(s[:, 2], gr, zg[:, k]) for k in range(zg.shape[1])], 1)
        dist_zupt = np.quantile(d_z, _QUANTILES, axis=0).T
    pick = np.linspace(0, s.shape[0] - 1, min(n_predictive, s.shape[0])).astype(int)
    strides = _stride_bands(
        s[pick, :2].astype(dtype), walks, prior.skeleton, walks.sampling_rate_hz
    )
    trajectory = _trajectory_bands(s[pick, :2].astype(dtype), walks, prior.skeleton)

    return SubjectPosterior(
        names=PARAMETER_NAMES,
        samples=s,
        log_prob=ch.log_prob,
        chain=ch.chain,
        acceptance_fraction=ch.acceptance_fraction,
        autocorr_time=ch.autocorr_time,
        effective_samples=ch.effective_samples,
        chain_too_short=ch.chain_too_short,
        message=ch.message,
        burn_in=ch.burn_in,
        thin=ch.thin,
        map=y_map,
        mean=mean,
        std=std,
        ci90=ci90,
        prior_sd=prior_sd,
        identified=std < prior_sd * _HALF_VAR,
        correlation=corr,
        thigh_plus_shank_m=ts,
        leg_m=leg,
        leg_summary=leg_summary,
        distance_fk_m=dist_fk,
        distance_fk_predictive_m=dist_fk_pred,
        distance_zupt_m=dist_zupt,
        stride_length_m=strides,
        trajectory_m=trajectory,
        route_length_m=lengths,
        distance_sd_frac=float(config.distance_sd_frac),
        method="factorised" if factorised else "exact",
        fk_affine_misfit=misfit,
        sampler_s=ch.wall_s,
        n_steps=n_steps,
        n_walkers=n_walkers,
    )
