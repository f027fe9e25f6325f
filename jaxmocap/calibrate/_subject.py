"""Subject calibration on the pipeline's own outputs: leg scale and stance threshold.

A calibration walk is a straight walk of known length (e.g. between two floor marks). The
chain's forward-kinematics distance (method (c), :func:`jaxmocap.displacement.fk_displacement`)
scales with the thigh and shank lengths; the two foot INS of the default ``"zupt"``
displacement do not depend on them, but on where the stance detector puts the zero-velocity
updates. So one straight walk gives two residuals,

    r_fk = (d_fk(s_thigh, s_shank) − L) / σ_L,        r_zupt = (d_zupt(θ) − L) / σ_L,

with ``d`` the net horizontal displacement of the pelvis from the first to the last sample,
``s_thigh, s_shank`` scales of the prior's thigh and shank lengths, and ``θ`` the stance
detector's threshold parameter (the adaptive detector's ``threshold_frac``, or SHOE's
``log threshold``), fed through a soft stance probability
(:func:`jaxmocap.gait.stance_probability` and its adaptive counterpart) so that the loss is
differentiable. Everything upstream (orientation filter, alignment, the chain's support foot)
is the pipeline's own output for that trial, computed once by :func:`prepare_walk`; nothing is
taken from reference columns.

One straight walk fixes only a combination of thigh and shank, and not their sum: the fk
distance moves about twice as much with the shank scale as with the thigh scale (the shank
turns through the larger angle over a stance; ``benchmarks/results/bench_subject_fit.md``
gives each walk's combination). The anthropometric prior (``calibration/
anthropometrics.toml``, Winter 2009 ratios, doi:10.1002/9780470549148; between-subject
spread of the ratios ~3-4 %, Trotter & Gleser 1952, doi:10.1002/ajpa.1330100407) enters as
regularising residuals, and :class:`SubjectFit`
reports what the data identified: the singular values and right singular vectors of the
whitened data Jacobian, the Gauss–Newton posterior covariance ``(JᵀJ)⁻¹`` (priors included)
and its correlations, per parameter whether the walks carry more information about it than
the prior, and the combination of the two lengths the walks fix best (``leg_combination_*``:
the generalised eigenvector of the data information against the prior's, with the ratio of
the two along it) and whether they fix it better than the prior.

Solved with Levenberg–Marquardt (:class:`optimistix.LevenbergMarquardt`), ``throw=False``;
the optimistix result code is returned. :func:`fit_subjects` maps the same compiled fit over
a cohort (``lax.map``: under ``vmap`` LM pays for both branches of each accept/reject).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx

from .._custom_types import Array, ArrayLike, Bool, Float, Int
from .._rotations import quat_conj, quat_mul
from .._skeleton import Skeleton, default_skeleton, skeleton_from_dict
from .._trial_record import trial_record
from ..displacement import (
    DisplacementConfig,
    FusedConfig,
    chain_support,
    fk_displacement,
    fused_displacement,
)
from ..gait import AdaptiveStanceConfig, ShoeConfig, shoe_statistic, stance_probability
from ..gait._adaptive import _prepare, _run_min

__all__ = [
    "PARAMETER_NAMES",
    "CalibrationWalk",
    "SubjectFit",
    "SubjectFitConfig",
    "SubjectPrior",
    "fit_subject",
    "fit_subjects",
    "fk_distance_residual",
    "leg_identifiability",
    "prepare_walk",
    "result_name",
    "stack_walks",
    "subject_prior",
    "subject_residuals",
    "walk_distances",
]

PARAMETER_NAMES = ("thigh_scale", "shank_scale", "stance_threshold")
"""Order of the fitted parameter vector: thigh and shank scales of the prior's lengths
(dimensionless), and the stance detector's threshold parameter (``threshold_frac`` for the
adaptive detector, ``log threshold`` for SHOE)."""

_HALF_VAR = 1.0 / math.sqrt(2.0)
"""A parameter is *identified* when its posterior sd is below ``prior sd / √2``: the walks
carry more information about it than the prior does."""

_FEET = (3, 6)  # foot_l, foot_r in PLACEMENTS / SEGMENTS order


class SubjectFitConfig(eqx.Module):
    """How :func:`fit_subject` weighs data and priors (static choices, traced spreads).

    Attributes:
        stance: the detector whose threshold is fitted: ``"adaptive"`` (the pipeline's
            default, :func:`jaxmocap.gait.adaptive_stance`; parameter ``threshold_frac``) or
            ``"shoe"`` (fixed-threshold SHOE; parameter ``log threshold``).
        adaptive, shoe: the detectors' other parameters (as in ``ProcessConfig``).
        temperature: softness of the stance probability (log units of the SHOE statistic).
        distance_sd_frac: standard deviation of one walk's distance residual, as a fraction
            of the route length: the route's measurement error plus the methods' per-walk
            error (orientation and heading errors, not modelled); 2 % by default: on 15 m
            simulated walks the fk distance at the true lengths was off by −1.8 % and +2.1 %
            (two subjects), the real walks' path error of
            ``benchmarks/results/bench_real_walks.md`` is 1-3 %. With the fk error model below
            left at its defaults this is also the fk residual's scale.
        fk_bias_frac, fk_sd_frac, fk_df: the fk distance's error model (the likelihood of the
            fk residual, :func:`fk_distance_residual`): the fk distance at the true lengths is
            ``L (1 + fk_bias_frac + fk_sd_frac ε)`` with ``ε`` standard normal
            (``fk_df=None``) or Student-t with ``fk_df`` degrees of freedom. Defaults: no bias,
            ``fk_sd_frac=None`` (= ``distance_sd_frac``), Gaussian (the stated model). Learned
            on a simulated calibration cohort by :func:`jaxmocap.calibrate.fit_fk_error_model`
            (``calibration/fk_distance_error.toml``, written by
            ``benchmarks/bench_subject_coverage.py``): the chain's distance on the pipeline's
            own orientations is biased short with a heavy tail (see that module).
        length_cv: between-subject spread of the thigh/shank-to-stature ratios (4 %,
            :func:`jaxmocap.calibrate.stature_prior`'s assumption).
        height_sd_m: measurement error of a given height (m).
        stature_cv: spread of stature when no height is given (0.09 m / 1.70 m: adult
            stature, NCD-RisC 2016, doi:10.7554/eLife.13410).
        stance_prior_sd: prior standard deviation of the stance parameter around the
            detector's default; ``None``: 0.25 (``threshold_frac``) or 1.0 (SHOE, log units:
            a factor e either way).
        max_steps: Levenberg–Marquardt steps.
        rtol, atol: its tolerances.
    """

    stance: str = eqx.field(static=True, default="adaptive")
    adaptive: AdaptiveStanceConfig = AdaptiveStanceConfig()
    shoe: ShoeConfig = ShoeConfig()
    temperature: Float[Array, ""] | float = 0.25
    distance_sd_frac: Float[Array, ""] | float = 0.02
    fk_bias_frac: Float[Array, ""] | float = 0.0
    fk_sd_frac: Float[Array, ""] | float | None = None
    fk_df: float | None = eqx.field(static=True, default=None)
    length_cv: float = eqx.field(static=True, default=0.04)
    height_sd_m: float = eqx.field(static=True, default=0.01)
    stature_cv: float = eqx.field(static=True, default=0.09 / 1.70)
    stance_prior_sd: float | None = eqx.field(static=True, default=None)
    max_steps: int = eqx.field(static=True, default=40)
    rtol: float = eqx.field(static=True, default=1e-8)
    atol: float = eqx.field(static=True, default=1e-8)

    def __check_init__(self):
        if self.stance not in ("adaptive", "shoe"):
            raise ValueError(f"SubjectFitConfig.stance: 'adaptive' or 'shoe', got {self.stance!r}")
        for name in ("length_cv", "height_sd_m", "stature_cv", "stance_prior_sd"):
            v = getattr(self, name)
            if v is None:
                continue
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"SubjectFitConfig.{name} must be > 0, got {v!r}")
        if self.fk_df is not None and not (math.isfinite(self.fk_df) and self.fk_df > 0):
            raise ValueError(f"SubjectFitConfig.fk_df must be > 0 or None, got {self.fk_df!r}")
        for name in ("distance_sd_frac", "fk_sd_frac", "fk_bias_frac"):
            v = getattr(self, name)
            if v is None or np.ndim(v) != 0:
                continue
            try:
                v = float(v)
            except jax.errors.ConcretizationTypeError:  # traced: checked where built
                continue
            ok = math.isfinite(v) and (v > -1.0 if name == "fk_bias_frac" else v > 0)
            if not ok:
                raise ValueError(f"SubjectFitConfig.{name}: got {v!r} (finite, sd > 0)")

    def stance_sd(self) -> float:
        """The prior standard deviation of ``stance_threshold``."""
        if self.stance_prior_sd is not None:
            return float(self.stance_prior_sd)
        return 0.25 if self.stance == "adaptive" else 1.0

    def stance_default(self) -> float:
        """The detector's own threshold parameter (the prior mean of ``stance_threshold``)."""
        if self.stance == "adaptive":
            return float(self.adaptive.threshold_frac)
        return float(np.log(float(self.shoe.threshold)))


class CalibrationWalk(eqx.Module):
    """One calibration walk as the pipeline saw it (leading axes: walks, subjects).

    Built by :func:`prepare_walk`; trials may be padded at the end (``valid``) so that walks
    of different lengths stack and share one compilation.

    Attributes:
        q_world_segment: ``(T, 7, 4)`` segment orientations of :func:`jaxmocap.process`.
        q_world_sensor_feet: ``(T, 2, 4)`` foot sensor orientations (the INS's attitude).
        acc_feet, gyr_feet: ``(T, 2, 3)`` foot specific force (m/s²) and rate (rad/s).
        dt: ``(T,)`` sample intervals (s).
        support: ``(T, 2)`` the chain's support foot for the fk method (held fixed: a
            discrete decision, :func:`jaxmocap.displacement.chain_support`).
        sensor_offset_m: ``(2, 3)`` foot sensor offsets (foot frame, m).
        valid: ``(T,)`` bool, the trial's own samples.
        first, last: ``()`` int, the samples between which the distance is measured (default
            the trial's first and last).
        route_length_m: ``()`` the known straight-line length walked (m).
        sampling_rate_hz: sampling rate (Hz; static).
    """

    q_world_segment: Float[Array, "*batch time 7 4"]
    q_world_sensor_feet: Float[Array, "*batch time 2 4"]
    acc_feet: Float[Array, "*batch time 2 3"]
    gyr_feet: Float[Array, "*batch time 2 3"]
    dt: Float[Array, "*batch time"]
    support: Float[Array, "*batch time 2"]
    sensor_offset_m: Float[Array, "*batch 2 3"]
    valid: Bool[Array, "*batch time"]
    first: Int[Array, "*batch"]
    last: Int[Array, "*batch"]
    route_length_m: Float[Array, "*batch"]
    sampling_rate_hz: float = eqx.field(static=True)


class SubjectPrior(eqx.Module):
    """Prior of one subject: the base skeleton the scales multiply, and parameter spreads.

    Attributes:
        skeleton: base :class:`jaxmocap.Skeleton` (height-based lengths, or the sidecar's).
        mean: ``(3,)`` prior mean of :data:`PARAMETER_NAMES`.
        sqrt_info: ``(3, 3)`` lower-triangular ``R`` with ``RᵀR`` the prior information
            (inverse covariance): the prior residual is ``R (y − mean)``.
        covariance: ``(3, 3)`` the prior covariance.
    """

    skeleton: Skeleton
    mean: Float[Array, "*batch 3"]
    sqrt_info: Float[Array, "*batch 3 3"]
    covariance: Float[Array, "*batch 3 3"]


class SubjectFit(eqx.Module):
    """Result of :func:`fit_subject` (leading axes: subjects, for :func:`fit_subjects`).

    Attributes:
        params: ``(3,)`` estimates of :data:`PARAMETER_NAMES`.
        std_err: ``(3,)`` Gauss–Newton standard errors (priors included).
        covariance: ``(3, 3)`` posterior covariance ``(JᵀJ)⁻¹`` of the whitened residuals.
        correlation: ``(3, 3)``.
        prior_sd: ``(3,)`` prior standard deviations.
        identified: ``(3,)`` bool: posterior sd < prior sd / √2 (the walks carry more
            information about it than the prior).
        singular_values: ``(3,)`` of the whitened data Jacobian (descending; a zero one is a
            direction the walks do not see).
        singular_vectors: ``(3, 3)`` rows: the matching parameter directions.
        skeleton: the fitted :class:`jaxmocap.Skeleton` (thigh, shank scaled).
        thigh_plus_shank_m: ``(2,)`` fitted thigh + shank per side (m), with
            ``thigh_plus_shank_sd_m`` ``(2,)`` its standard error, ``thigh_plus_shank_prior_sd_m``
            its prior sd and ``thigh_plus_shank_identified`` ``()`` bool (the same criterion for
            the sum: what a straight walk can identify).
        leg_information_ratio: ``(2,)`` data information over prior information along the
            generalised eigen-directions of the length block (descending): above 1 the walks
            know that combination of thigh and shank better than the prior does (its
            posterior variance is ``prior / (1 + ratio)``, below half the prior's).
        leg_combination_weights: ``(2 sides, 2)`` weights ``(w_thigh, w_shank)`` on the
            lengths in metres of the best-determined combination, scaled to sum to 2 (so that
            ``(1, 1)`` would be thigh + shank); ``leg_combination_m`` ``(2,)`` its fitted
            value per side, ``leg_combination_sd_m`` and ``leg_combination_prior_sd_m`` its
            posterior and prior sd, ``leg_combination_identified`` ``()`` bool: the largest
            ``leg_information_ratio`` is above 1 (the same criterion as ``identified``).
        distances_prior_m, distances_fit_m: ``(W, 2)`` (fk, zupt) distances of each walk at
            the prior mean and at the estimate (soft stance).
        route_length_m: ``(W,)``.
        result: optimistix ``RESULTS`` (``successful``, ``nonlinear_max_steps_reached``...).
        steps: LM steps taken.
    """

    params: Float[Array, "*batch 3"]
    std_err: Float[Array, "*batch 3"]
    covariance: Float[Array, "*batch 3 3"]
    correlation: Float[Array, "*batch 3 3"]
    prior_sd: Float[Array, "*batch 3"]
    identified: Bool[Array, "*batch 3"]
    singular_values: Float[Array, "*batch 3"]
    singular_vectors: Float[Array, "*batch 3 3"]
    skeleton: Skeleton
    thigh_plus_shank_m: Float[Array, "*batch 2"]
    thigh_plus_shank_sd_m: Float[Array, "*batch 2"]
    thigh_plus_shank_prior_sd_m: Float[Array, "*batch 2"]
    thigh_plus_shank_identified: Bool[Array, "*batch"]
    leg_information_ratio: Float[Array, "*batch 2"]
    leg_combination_weights: Float[Array, "*batch 2 2"]
    leg_combination_m: Float[Array, "*batch 2"]
    leg_combination_sd_m: Float[Array, "*batch 2"]
    leg_combination_prior_sd_m: Float[Array, "*batch 2"]
    leg_combination_identified: Bool[Array, "*batch"]
    distances_prior_m: Float[Array, "*batch walks 2"]
    distances_fit_m: Float[Array, "*batch walks 2"]
    route_length_m: Float[Array, "*batch walks"]
    result: optx.RESULTS
    steps: Int[Array, "*batch"]

    @property
    def ok(self) -> Bool[Array, "*batch"]:
        """The solve converged (``result == RESULTS.successful``)."""
        return self.result == optx.RESULTS.successful


# --------------------------------------------------------------------------------------------
# priors and prepared walks (NumPy, outside jit)
# --------------------------------------------------------------------------------------------


def subject_prior(
    config: SubjectFitConfig = SubjectFitConfig(),
    *,
    height_m: float | None = None,
    skeleton: Skeleton | None = None,
) -> SubjectPrior:
    """Prior of one subject's parameters.

    With ``height_m`` the base skeleton is :func:`jaxmocap.default_skeleton` of that height
    and the thigh and shank scales are independent ``N(1, cv²)`` with
    ``cv = hypot(length_cv, height_sd_m / height_m)``. Without it the base is ``skeleton``
    (e.g. the sidecar's, default 1.75 m) and both scales also share an unknown stature factor
    of spread ``stature_cv`` (covariance ``stature_cv² 11ᵀ + length_cv² I``): a walk that
    fixes their sum then also moves the split only as the prior's correlation says. The
    stance parameter is ``N(detector default, stance_prior_sd²)``.
    """
    if height_m is not None:
        h = float(height_m)
        if not (math.isfinite(h) and 0.5 <= h <= 2.6):
            raise ValueError(f"subject_prior: height_m outside 0.5..2.6 m, got {height_m!r}")
        base = default_skeleton(h)
        cv = math.hypot(config.length_cv, config.height_sd_m / h)
        cov_len = np.eye(2) * cv**2
    else:
        base = default_skeleton(1.75) if skeleton is None else skeleton
        cov_len = np.full((2, 2), config.stature_cv**2) + np.eye(2) * config.length_cv**2
    cov = np.zeros((3, 3))
    cov[:2, :2] = cov_len
    cov[2, 2] = config.stance_sd() ** 2
    # R = L⁻¹ with L the lower Cholesky factor of cov: RᵀR = (L Lᵀ)⁻¹ = cov⁻¹ (whitening)
    sqrt_info = np.linalg.inv(np.linalg.cholesky(cov))
    mean = np.array([1.0, 1.0, config.stance_default()])
    return SubjectPrior(
        skeleton=base,
        mean=jnp.asarray(mean),
        sqrt_info=jnp.asarray(sqrt_info),
        covariance=jnp.asarray(cov),
    )


def _trial_skeleton(trial) -> Skeleton:
    """The skeleton ``process`` uses for ``trial`` (sidecar lengths, height, or 1.75 m)."""
    subject = trial.meta.get("subject") or {}
    lengths = subject.get("segment_lengths_m")
    height = subject.get("height_m")
    if lengths:
        return skeleton_from_dict(lengths, height_m=height, notes=[])
    return default_skeleton(float(height) if height else 1.75)


def prepare_walk(
    trial,
    route_length_m: float,
    process_config=None,
    *,
    result=None,
    pad_to: int | None = None,
    window: tuple[int, int] | None = None,
) -> CalibrationWalk:
    """The pipeline's outputs of one calibration walk, for :func:`fit_subject`.

    Runs :func:`jaxmocap.process` (unless its ``result`` is given) for the segment and sensor
    orientations, and the chain's support foot from the configured hard stance, exactly as
    ``process`` computes them. Nothing is read from the trial's reference columns.

    Args:
        trial: a seven-sensor :class:`jaxmocap.Trial`.
        route_length_m: the straight-line distance walked (m).
        process_config: :class:`jaxmocap.ProcessConfig` (default ``ProcessConfig()``).
        result: the trial's :class:`jaxmocap.Result` under that config, if already computed.
        pad_to: pad at the end to this many samples (``≥ T``), e.g. the longest walk of a
            cohort, so that walks stack (the fit's scans are causal and the distance is read
            at the last valid sample; the stance statistic is masked).
        window: ``(first, last)`` sample indices between which ``route_length_m`` was walked
            (e.g. where a reference system saw the walker); default the whole trial.

    Raises:
        ValueError: not seven sensors, a non-positive length, ``pad_to < T``.
    """
    from .._conventions import PLACEMENTS
    from ..pipeline import ProcessConfig, process

    cfg = ProcessConfig() if process_config is None else process_config
    if tuple(p for p in PLACEMENTS if p in trial.sensors) != PLACEMENTS:
        raise ValueError(
            f"prepare_walk: a calibration walk needs all seven placements {PLACEMENTS}; the "
            f"trial has {sorted(trial.sensors)}"
        )
    length = float(route_length_m)
    if not (math.isfinite(length) and length > 0):
        raise ValueError(f"prepare_walk: route_length_m must be > 0, got {route_length_m!r}")
    if result is None:
        result = process(trial, cfg)
    q_wg = np.asarray(result.q_world_segment)
    q_ws = np.asarray(result.q_world_sensor)
    # the constant sensor-to-segment rotation process used, from its own two outputs
    q_sg = np.asarray(quat_mul(quat_conj(q_ws[0]), q_wg[0]))  # (7, 4)
    feet = list(_FEET)
    q_ws_feet = np.asarray(quat_mul(q_wg[:, feet], quat_conj(q_sg[feet])[None]))
    rate = float(trial.sampling_rate_hz)
    t = np.asarray(trial.time_s, float)
    n = t.size
    dt = np.diff(t, prepend=t[0] - 1.0 / rate)
    acc, gyr, zv, support = _hard_support(trial, cfg, q_wg)
    sk = _trial_skeleton(trial)
    offsets = trial_record(trial).sensor_offset_m  # as process() reads the sidecar
    off = np.array([offsets.get(f, np.zeros(3)) for f in ("foot_l", "foot_r")], float)
    q_ws_feet = _turn_feet_like_process(cfg, trial, sk, q_wg, q_ws_feet, acc, gyr, zv, dt, off)
    a, b = (0, n - 1) if window is None else (int(window[0]), int(window[1]))
    if not 0 <= a < b < n:
        raise ValueError(f"prepare_walk: window needs 0 <= first < last < {n}, got {window}")
    m = n if pad_to is None else int(pad_to)
    if m < n:
        raise ValueError(f"prepare_walk: pad_to={pad_to} is shorter than the trial ({n})")

    def pad(x, fill=None):
        widths = [(0, m - n)] + [(0, 0)] * (x.ndim - 1)
        if fill is None:
            return np.pad(x, widths, mode="edge")
        return np.pad(x, widths, mode="constant", constant_values=fill)

    return CalibrationWalk(
        q_world_segment=jnp.asarray(pad(q_wg)),
        q_world_sensor_feet=jnp.asarray(pad(q_ws_feet)),
        acc_feet=jnp.asarray(pad(acc)),
        gyr_feet=jnp.asarray(pad(gyr)),
        dt=jnp.asarray(pad(dt)),
        support=jnp.asarray(pad(support, 0.0)),
        sensor_offset_m=jnp.asarray(off),
        valid=jnp.asarray(np.arange(m) < n),
        first=jnp.asarray(a),
        last=jnp.asarray(b),
        route_length_m=jnp.asarray(length),
        sampling_rate_hz=rate,
    )


def _hard_support(trial, cfg, q_wg):
    """The foot sensors' ``acc, gyr`` ``(T, 2, 3)``, the configured hard stance ``(T, 2)``
    and the chain's support foot ``(T, 2)`` from it, exactly as ``process`` decides them."""
    from ..gait import adaptive_stance, shoe_stance

    rate = float(trial.sampling_rate_hz)
    n = int(np.asarray(trial.time_s).size)
    acc = np.stack([np.asarray(trial.sensors[f].acc) for f in ("foot_l", "foot_r")], 1)
    gyr = np.stack([np.asarray(trial.sensors[f].gyr) for f in ("foot_l", "foot_r")], 1)
    zv = []
    for i in range(2):
        st = cfg.stance
        if st.method == "adaptive" and n >= 2 * math.ceil(st.adaptive.max_period_s * rate):
            zv.append(np.asarray(adaptive_stance(acc[:, i], gyr[:, i], rate, st.adaptive)))
        else:
            zv.append(np.asarray(shoe_stance(acc[:, i], gyr[:, i], rate, st.shoe)))
    zv = np.stack(zv, -1)
    support = np.asarray(chain_support(_trial_skeleton(trial), q_wg, zv, rate))
    return acc, gyr, zv, support


def _turn_feet_like_process(cfg, trial, sk, q_wg, q_ws_feet, acc, gyr, zv, dt, off):
    """The foot INS attitudes ``(T, 2, 4)`` as ``process`` starts them: with the standing
    alignment each foot INS is turned so that its strides go the way the pelvis faces
    (:func:`jaxmocap.displacement._stride_heading.stride_heading_offsets`). Unchanged where
    ``process`` does not turn them."""
    from .._conventions import PLACEMENTS
    from ..displacement._stride_heading import stride_heading_offsets
    from ..orientation import heading_of

    alignment = cfg.alignment.method
    if alignment == "auto":
        has_mag = all(trial.sensors[p].mag is not None for p in PLACEMENTS)
        alignment = "standing" if has_mag and cfg.use_mag else "functional"
    if alignment != "standing":
        return q_ws_feet
    body = np.asarray(heading_of(q_wg[:, 0]))  # (T,) the pelvis' heading, as process
    zcfg = dataclasses.replace(
        cfg.displacement.fused, use_chain=False, use_attitude=False, use_mag_heading=False
    )
    probe = fused_displacement(
        sk,
        q_wg,
        acc,
        gyr,
        zv.astype(float),
        dt,
        config=zcfg,
        q_world_sensor_feet=q_ws_feet,
        sensor_offset_m=off,
    )
    dpsi = stride_heading_offsets(np.asarray(probe.feet_m), zv, body)
    q_yaw = np.stack([np.cos(dpsi / 2), 0 * dpsi, 0 * dpsi, np.sin(dpsi / 2)], -1)
    q = np.asarray(quat_mul(np.broadcast_to(q_yaw, q_ws_feet.shape), q_ws_feet))
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def stack_walks(walks: Sequence[CalibrationWalk]) -> CalibrationWalk:
    """Stack walks of equal padded length along a new leading axis (same ``sampling_rate_hz``)."""
    if not walks:
        raise ValueError("stack_walks: no walks")
    shapes = {w.dt.shape for w in walks}
    rates = {w.sampling_rate_hz for w in walks}
    if len(shapes) != 1 or len(rates) != 1:
        raise ValueError(
            f"stack_walks: walks need one length and rate (pad with prepare_walk(pad_to=)); "
            f"got lengths {sorted(s[-1] for s in shapes)} and rates {sorted(rates)}"
        )
    return jax.tree_util.tree_map(lambda *x: jnp.stack(x), *walks)


# --------------------------------------------------------------------------------------------
# the differentiable model (pure, jit / vmap / grad)
# --------------------------------------------------------------------------------------------


def _scaled_skeleton(base: Skeleton, scales: Array) -> Skeleton:
    return dataclasses.replace(
        base, thigh_m=base.thigh_m * scales[0], shank_m=base.shank_m * scales[1]
    )


def _soft_stance(walk: CalibrationWalk, theta: Array, config: SubjectFitConfig) -> Array:
    """``(T, 2)`` stance probability of both feet at stance parameter ``theta``."""
    acc = jnp.moveaxis(walk.acc_feet, 1, 0)  # (2, T, 3)
    gyr = jnp.moveaxis(walk.gyr_feet, 1, 0)
    tau = jnp.asarray(config.temperature, acc.dtype)
    if config.stance == "shoe":
        stat = jax.vmap(
            lambda a, g: shoe_statistic(a, g, walk.sampling_rate_hz, config.shoe, walk.valid)
        )(acc, gyr)
        return stance_probability(stat, jnp.exp(theta), tau).T
    # the soft adaptive detector (as jaxmocap.gait.adaptive_stance_probability, here with the
    # validity mask of a padded walk and the threshold fraction as a traced argument)
    acfg = dataclasses.replace(config.adaptive, threshold_frac=theta)
    rate = walk.sampling_rate_hz
    max_half = int(np.ceil(acfg.max_period_s * rate / 2))

    def one(a, g):
        ls, period, strength, lg = _prepare(a, g, rate, acfg, walk.valid)
        h = jnp.round(0.5 * jax.lax.stop_gradient(period) * rate).astype(jnp.int32)
        q = jax.nn.sigmoid((lg - ls) / tau)
        q_near = -_run_min(-q, h, max_half)
        gate = jax.nn.sigmoid((strength - acfg.min_strength) / 0.02)
        m = jnp.asarray(acfg.margin, ls.dtype)
        # padding has log T = +inf: both terms are 0 there
        p_min = jax.nn.sigmoid((m + _run_min(ls, h, max_half) - ls) / tau)
        return jnp.maximum(q, gate * (1.0 - q_near) * p_min)

    return jax.vmap(one)(acc, gyr).T


def _net(p: Array, first: Array, last: Array) -> Array:
    d = p[last, :2] - p[first, :2]
    # +tiny: finite gradient of the norm at a zero displacement (never reached by a walk)
    return jnp.sqrt(jnp.sum(d * d) + jnp.finfo(p.dtype).tiny)


def walk_distances(
    params: Float[Array, "3"],
    walk: CalibrationWalk,
    skeleton: Skeleton,
    config: SubjectFitConfig = SubjectFitConfig(),
) -> Float[Array, "2"]:
    """Net horizontal pelvis displacement (m) of one walk by ``(fk, zupt)`` at ``params``,
    from sample ``walk.first`` to ``walk.last``.

    ``fk``: :func:`jaxmocap.displacement.fk_displacement` with the thigh and shank of
    ``skeleton`` scaled by ``params[:2]``, on the walk's fixed support foot. ``zupt``: the two
    foot INS of :func:`jaxmocap.displacement.fused_displacement` (no chain, no attitude, the
    default ``DisplacementConfig().zupt``: the pipeline's ``"zupt"`` method) with
    zero-velocity weights from the soft stance at ``params[2]``, placed through the unscaled
    ``skeleton`` (its lengths move only the pelvis' offset from the feet, the same at the
    standing start and end). Differentiable in ``params``.
    """
    sk = _scaled_skeleton(skeleton, params[:2])
    fk = fk_displacement(sk, walk.q_world_segment, walk.support)
    w = _soft_stance(walk, params[2], config)
    w = jnp.where(walk.valid[:, None], w, 0.0)
    zcfg = dataclasses.replace(  # process()'s zupt method: its one foot INS config
        FusedConfig(),
        zupt=DisplacementConfig().zupt,
        use_chain=False,
        use_attitude=False,
        use_mag_heading=False,
    )
    # the zupt branch keeps the base skeleton: its lengths enter only the pelvis' offset from
    # the feet, which cancels between the standing start and end to millimetres, and with it
    # the distance residuals split into a lengths block (fk) and a threshold block (zupt)
    zu = fused_displacement(
        skeleton,
        walk.q_world_segment,
        walk.acc_feet,
        walk.gyr_feet,
        w,
        walk.dt,
        config=zcfg,
        q_world_sensor_feet=walk.q_world_sensor_feet,
        sensor_offset_m=walk.sensor_offset_m,
    )
    net_fk = _net(fk.pelvis_m, walk.first, walk.last)
    return jnp.stack([net_fk, _net(zu.pelvis_m, walk.first, walk.last)])


def _robust(z: Array, df: float | None) -> Array:
    """The whitened residual whose half square is the negative log density of ``z``:
    ``z`` itself (Gaussian), or ``sign(z) √((ν+1) log(1 + z²/ν))`` (Student-t, ``ν = df``),
    written as ``z √((ν+1) g(z²/ν) / ν)`` with ``g(u) = log1p(u)/u`` (1 at 0) so that it is
    smooth through ``z = 0``."""
    if df is None:
        return z
    nu = jnp.asarray(df, z.dtype)
    u = z * z / nu
    small = u < 1e-8
    u_safe = jnp.where(small, 1.0, u)
    g = jnp.where(small, 1.0 - 0.5 * u, jnp.log1p(u_safe) / u_safe)
    return z * jnp.sqrt((nu + 1.0) * g / nu)


def fk_distance_residual(
    d_fk: Float[ArrayLike, "*batch"],
    route_length_m: Float[ArrayLike, "*batch"],
    config: SubjectFitConfig = SubjectFitConfig(),
) -> Float[Array, "*batch"]:
    """Whitened fk distance residual under the config's fk error model.

    ``z = (d_fk / L − 1 − fk_bias_frac) / fk_sd_frac`` (``fk_sd_frac=None``: the config's
    ``distance_sd_frac``), returned as is for the Gaussian model and as
    ``sign(z) √((ν+1) log(1 + z²/ν))`` for Student-t (``fk_df = ν``): in both cases
    ``−½ r²`` is the log likelihood of the walk up to a constant, so a least-squares fit of
    these residuals is the maximum a posteriori estimate and ``−½ ‖r‖²`` the log posterior.
    Pure: ``jit``, ``vmap`` and ``grad`` apply (smooth through ``z = 0``).
    """
    d = jnp.asarray(d_fk)
    length = jnp.asarray(route_length_m, d.dtype)
    sd = config.distance_sd_frac if config.fk_sd_frac is None else config.fk_sd_frac
    z = (d / length - 1.0 - jnp.asarray(config.fk_bias_frac, d.dtype)) / jnp.asarray(sd, d.dtype)
    return _robust(z, config.fk_df)


def _data_residuals(params, walks, skeleton, config):
    d = jax.vmap(lambda w: walk_distances(params, w, skeleton, config))(walks)  # (W, 2)
    sd = jnp.asarray(config.distance_sd_frac, d.dtype) * walks.route_length_m
    r_fk = fk_distance_residual(d[:, 0], walks.route_length_m, config)
    r_zupt = (d[:, 1] - walks.route_length_m) / sd
    return jnp.stack([r_fk, r_zupt], -1).reshape(-1), d


def subject_residuals(
    params: Float[Array, "3"],
    walks: CalibrationWalk,
    prior: SubjectPrior,
    config: SubjectFitConfig = SubjectFitConfig(),
) -> Float[Array, " 2*walks+3"]:
    """Whitened residuals: ``2 W`` distance residuals (fk, zupt per walk), then 3 prior ones.

    ``walks`` carries a leading walk axis (:func:`stack_walks`). The sum of squares is
    ``−2 log posterior`` up to a constant under Gaussian errors.
    """
    r, _ = _data_residuals(params, walks, prior.skeleton, config)
    return jnp.concatenate([r, prior.sqrt_info @ (params - prior.mean)])


def leg_identifiability(
    jac_scales: Float[ArrayLike, "n 2"],
    prior_cov: Float[ArrayLike, "2 2"],
    lengths_m: Float[ArrayLike, "sides 2"],
) -> dict[str, Any]:
    """The combination of thigh and shank that whitened data residuals fix best.

    With ``D = JᵀJ`` the data information about the two scales and ``P`` their prior
    covariance (``P = L Lᵀ``), the eigenvectors ``e`` of ``Lᵀ D L`` (eigenvalues ``λ``) give
    the functionals ``a = L⁻ᵀ e`` of the scales whose prior variance is 1 and whose posterior
    variance (prior and data, linearised) is ``1 / (1 + λ)``: ``λ`` is the data's information
    about that combination over the prior's, and ``λ > 1`` means the data halve its variance,
    the criterion of :attr:`SubjectFit.identified`. The thigh + shank sum is such a
    combination only where the walks see both scales alike.

    Args:
        jac_scales: ``(n, 2)`` Jacobian of the whitened data residuals with respect to the
            thigh and shank scales.
        prior_cov: ``(2, 2)`` prior covariance of the scales.
        lengths_m: ``(sides, 2)`` base thigh and shank lengths the scales multiply.

    Returns:
        ``{"ratio": (2,) λ descending, "weights": (sides, 2)`` weights on the lengths in
        metres of the top combination, summing to 2 per side, ``"sd": f(cov) -> (sides,)``
        the sd of that combination in metres under a scale covariance ``cov``}``.
    """
    jac = jnp.asarray(jac_scales)
    p = jnp.asarray(prior_cov, jac.dtype)
    base = jnp.asarray(lengths_m, jac.dtype)
    chol = jnp.linalg.cholesky(p)
    lam, vec = jnp.linalg.eigh(chol.T @ (jac.T @ jac) @ chol)  # ascending
    lam, vec = lam[::-1], vec[:, ::-1]
    a = jnp.linalg.solve(chol.T, vec[:, 0])  # the top functional of the scales
    w = a[None, :] / base  # on the lengths: a · s = Σ (a_k / base_k) length_k
    w = 2.0 * w / jnp.sum(w, -1, keepdims=True)  # sign and scale: weights sum to 2

    def sd(cov):
        b = w * base  # the combination's coefficients on the scales, per side
        return jnp.sqrt(jnp.einsum("si,ij,sj->s", b, jnp.asarray(cov, b.dtype), b))

    return {"ratio": jnp.maximum(lam, 0.0), "weights": w, "sd": sd}


def _fit_one(walks: CalibrationWalk, prior: SubjectPrior, config: SubjectFitConfig):
    def fn(y, _):
        return subject_residuals(y, walks, prior, config)

    solver = optx.LevenbergMarquardt(rtol=config.rtol, atol=config.atol)
    sol = optx.least_squares(fn, solver, prior.mean, None, max_steps=config.max_steps, throw=False)
    y = sol.value
    jac = jax.jacfwd(fn)(y, None)  # (2W + 3, 3)
    n_data = jac.shape[0] - 3
    cov = jnp.linalg.inv(jac.T @ jac)
    se = jnp.sqrt(jnp.diag(cov))
    prior_sd = jnp.sqrt(jnp.diag(prior.covariance))
    _, sv, vt = jnp.linalg.svd(jac[:n_data], full_matrices=False)
    sv = jnp.concatenate([sv, jnp.zeros(3 - sv.shape[0], sv.dtype)])
    if vt.shape[0] < 3:  # fewer data residuals than parameters: complete the basis
        _, _, vt_full = jnp.linalg.svd(jac[:n_data], full_matrices=True)
        vt = vt_full
    sk = _scaled_skeleton(prior.skeleton, y[:2])
    # thigh + shank per side and its sd, from the 2×2 length block of the covariance
    a = jnp.stack([prior.skeleton.thigh_m, prior.skeleton.shank_m], -1)  # (2 sides, 2)
    ts = jnp.sum(a * y[None, :2], -1)
    ts_sd = jnp.sqrt(jnp.einsum("si,ij,sj->s", a, cov[:2, :2], a))
    ts_prior = jnp.sqrt(jnp.einsum("si,ij,sj->s", a, prior.covariance[:2, :2], a))
    leg = leg_identifiability(jac[:n_data, :2], prior.covariance[:2, :2], a)
    _, d0 = _data_residuals(prior.mean, walks, prior.skeleton, config)
    _, d1 = _data_residuals(y, walks, prior.skeleton, config)
    return SubjectFit(
        params=y,
        std_err=se,
        covariance=cov,
        correlation=cov / (se[:, None] * se[None, :]),
        prior_sd=prior_sd,
        identified=se < prior_sd * _HALF_VAR,
        singular_values=sv,
        singular_vectors=vt,
        skeleton=sk,
        thigh_plus_shank_m=ts,
        thigh_plus_shank_sd_m=ts_sd,
        thigh_plus_shank_prior_sd_m=ts_prior,
        thigh_plus_shank_identified=jnp.all(ts_sd < ts_prior * _HALF_VAR),
        leg_information_ratio=leg["ratio"],
        leg_combination_weights=leg["weights"],
        leg_combination_m=jnp.sum(leg["weights"] * a * y[None, :2], -1),
        leg_combination_sd_m=leg["sd"](cov[:2, :2]),
        leg_combination_prior_sd_m=leg["sd"](prior.covariance[:2, :2]),
        leg_combination_identified=leg["ratio"][0] > 1.0,
        distances_prior_m=d0,
        distances_fit_m=d1,
        route_length_m=walks.route_length_m,
        result=sol.result,
        steps=sol.stats["num_steps"],
    )


_fit_one_jit = eqx.filter_jit(_fit_one)


def _traced(config: SubjectFitConfig) -> SubjectFitConfig:
    """Python-number leaves as arrays, so that ``filter_jit`` traces them: another
    temperature or distance weight reuses the compiled fit."""
    return jax.tree_util.tree_map(
        lambda x: _strong(x) if isinstance(x, float | int) and not isinstance(x, bool) else x,
        config,
    )


def _strong(x):
    """``x`` as an array of its own dtype, never weakly typed: a Python float and a computed
    float64 would otherwise be two compilation keys of the same fit."""
    x = jnp.asarray(x)
    return jnp.asarray(x, dtype=x.dtype)


def _strong_arrays(tree):
    return jax.tree_util.tree_map(lambda x: _strong(x) if eqx.is_array(x) else x, tree)


def fit_subject(
    walks: CalibrationWalk | Sequence[CalibrationWalk],
    prior: SubjectPrior,
    config: SubjectFitConfig = SubjectFitConfig(),
) -> SubjectFit:
    """Fit thigh and shank scales and the stance threshold of one subject (LM, ``throw=False``).

    Args:
        walks: the subject's calibration walks (:func:`prepare_walk`), a list (stacked here;
            pad them to one length) or already stacked with a leading walk axis.
        prior: :func:`subject_prior`.
        config: :class:`SubjectFitConfig`.

    Returns:
        :class:`SubjectFit`; ``fit.result`` is optimistix's result code (check ``fit.ok``).
    """
    if not isinstance(walks, CalibrationWalk):
        walks = stack_walks(list(walks))
    elif walks.dt.ndim == 1:
        walks = stack_walks([walks])
    return _fit_one_jit(_strong_arrays(walks), _strong_arrays(prior), _traced(config))


@eqx.filter_jit
def _fit_many(walks, priors, config):
    dyn_w, st_w = eqx.partition(walks, eqx.is_array)
    dyn_p, st_p = eqx.partition(priors, eqx.is_array)

    def one(args):
        w, p = args
        return _fit_one(eqx.combine(w, st_w), eqx.combine(p, st_p), config)

    return jax.lax.map(one, (dyn_w, dyn_p))


def fit_subjects(
    walks: CalibrationWalk, priors: SubjectPrior, config: SubjectFitConfig = SubjectFitConfig()
) -> SubjectFit:
    """:func:`fit_subject` over a cohort in one compiled call (``lax.map`` over subjects).

    Args:
        walks: leading axes ``(subjects, walks)``, all padded to one length.
        priors: leading axis ``(subjects,)`` (e.g. ``jax.tree.map(jnp.stack, *priors)``).

    Returns:
        :class:`SubjectFit` with a leading subject axis; one subject that does not converge
        is reported in its ``result`` and does not stop the others.
    """
    return _fit_many(_strong_arrays(walks), _strong_arrays(priors), _traced(config))


def stance_config_values(fit_params: ArrayLike, config: SubjectFitConfig) -> dict[str, Any]:
    """The process-config values of a fitted stance parameter, e.g.
    ``{"detector": "adaptive", "threshold_frac": 0.42}`` or ``{"detector": "shoe",
    "threshold": 61.0}``."""
    theta = float(np.asarray(fit_params)[2])
    if config.stance == "adaptive":
        return {"detector": "adaptive", "threshold_frac": theta}
    return {"detector": "shoe", "threshold": float(np.exp(theta))}


def result_name(result) -> str:
    """The optimistix result's message, e.g. ``"successful"``."""
    for name in ("successful", "nonlinear_max_steps_reached", "nonlinear_divergence"):
        if bool(np.asarray(result == getattr(optx.RESULTS, name))):
            return name
    return "failed"
