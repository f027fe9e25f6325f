"""A differentiable loss over the whole chain: sensor data → orientation → stance → kinematics
→ displacement, and its fit (issue 13).

:func:`jaxmocap.calibrate.fit_subject` fits leg scales and the stance threshold over the
orientations :func:`jaxmocap.process` computed once; the orientation filter and the alignment
lie outside its loss. Here they lie inside: :func:`chain_residuals` is a pure function of
(:class:`ChainParams`, the trial's own sensor arrays, the fixed standing-pose alignment) that

1. runs the VQF filter (:func:`jaxmocap.orientation.run`) on all seven sensors with
   ``tau_acc`` and ``tau_mag`` as traced parameters;
2. turns sensor into segment orientations through the standing pose's ``q_sensor_segment``
   (fixed, from :func:`prepare_chain_walk`) and a small correction per segment (a rotation
   vector, segment frame), ``q_world_segment = q_world_sensor ⊗ q_sensor_segment ⊗ exp(δ)``;
3. computes the soft stance of both feet (the adaptive detector's soft probability of
   :func:`jaxmocap.calibrate.fit_subject`, threshold fraction and softness as parameters);
4. runs the chain's forward kinematics displacement (method (c),
   :func:`jaxmocap.displacement.fk_displacement`) with thigh, shank, foot and hip width as
   parameters, on the chain's support foot of the pipeline (a discrete decision, held fixed
   as in :func:`jaxmocap.calibrate.prepare_walk`: the soft stance as the chain's support put
   the pelvis 60 % short on a simulated walk), and the two foot INS of the ``"zupt"`` method
   (:func:`jaxmocap.displacement.fused_displacement`) with the soft stance as ZUPT weights;
5. returns whitened residuals: the net distance of both methods against the walk's known
   straight-line length, the horizontal pelvis path of both against the trial's reference
   trajectory (where it has one, rotated by a heading bias parameter), and the priors
   (:func:`jaxmocap.calibrate.subject_prior` for thigh, shank and threshold; independent
   normals for the rest) as regularising residuals.

What is *not* in the loss (held as :func:`jaxmocap.process` does it, or left out): the
alignment itself (the standing pose's rotations are inputs, the corrections ``δ`` are
parameters), the heading ties between segments, the knee-zero correction and the chain's
discrete support decision (the soft stance supports the chain instead), and the foot INS'
stride-heading turn (yaw-invariant: it changes no distance). So at the prior the loss's
distances differ from ``process``'s by these (millimetres to centimetres on a short walk).

The lengths are one value per segment for both sides (a symmetric chain): a straight walk
cannot tell the sides apart, and the parameter count stays small enough for the
forward-mode Jacobian of a seven-sensor filter scan.

Identifiability: :class:`ChainFit` carries the singular values and right singular vectors of
the data Jacobian whitened by the residuals' spreads and scaled by the prior spreads of the
fitted parameters (a singular value above 1: the data know that direction better than the
prior), and a sentence naming what was and was not fixed. A straight walk of known length
alone fixes one combination of thigh and shank (and, through the zupt distance, the
threshold); a reference trajectory adds the heading bias and the path's shape.

Solved with Levenberg–Marquardt (:class:`optimistix.LevenbergMarquardt`, ``throw=False``)
over the parameters named in ``fit=``; :func:`fit_chains` runs the same compiled fit over a
cohort (``lax.map``, as :func:`jaxmocap.calibrate.fit_subjects`).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from types import SimpleNamespace

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx

from .._custom_types import Array, Bool, Float, Int
from .._rotations import quat_conj, quat_exp, quat_mul, quat_normalize
from .._skeleton import Skeleton
from ..displacement import DisplacementConfig, FusedConfig, fk_displacement, fused_displacement
from ._subject import (
    SubjectFitConfig,
    _hard_support,
    _net,
    _soft_stance,
    _strong_arrays,
    _traced,
    _trial_skeleton,
    subject_prior,
)

__all__ = [
    "CHAIN_PARAMETERS",
    "ChainFit",
    "ChainLossConfig",
    "ChainParams",
    "ChainPrior",
    "ChainWalk",
    "chain_distances",
    "chain_made_targets",
    "chain_prior",
    "chain_residuals",
    "fit_chain",
    "fit_chains",
    "flatten_chain_params",
    "identifiability_note",
    "unflatten_chain_params",
    "prepare_chain_walk",
    "stack_chain_walks",
]

CHAIN_PARAMETERS = (
    "thigh_m",
    "shank_m",
    "foot_m",
    "hip_width_m",
    "stance_threshold",
    "log_stance_softness",
    "heading_bias_rad",
    "log_tau_acc",
    "log_tau_mag",
    "mounting_rotvec",
)
"""The fields of :class:`ChainParams`, the names ``fit=`` chooses from."""

_FEET = (3, 6)  # foot_l, foot_r in PLACEMENTS order
_HALF_VAR = 1.0 / math.sqrt(2.0)


class ChainParams(eqx.Module):
    """Parameters of the whole-chain loss (all traced leaves; leading axes: subjects).

    Attributes:
        thigh_m, shank_m, foot_m: ``()`` segment lengths (m), both sides.
        hip_width_m: ``()`` distance between the hip joint centres (m).
        stance_threshold: ``()`` the adaptive detector's ``threshold_frac``.
        log_stance_softness: ``()`` log of the soft stance's temperature (log units of the
            detector statistic; ``SubjectFitConfig.temperature``).
        heading_bias_rad: ``()`` yaw (rad, about world ``z``) from the estimate's world to the
            reference's; enters only the reference-trajectory residuals.
        log_tau_acc, log_tau_mag: ``()`` logs of VQF's ``tau_acc`` and ``tau_mag`` (s).
        mounting_rotvec: ``(7, 3)`` sensor-to-segment corrections (rad, rotation vectors in
            the segment frame, ``PLACEMENTS`` order).
    """

    thigh_m: Float[Array, "*batch"]
    shank_m: Float[Array, "*batch"]
    foot_m: Float[Array, "*batch"]
    hip_width_m: Float[Array, "*batch"]
    stance_threshold: Float[Array, "*batch"]
    log_stance_softness: Float[Array, "*batch"]
    heading_bias_rad: Float[Array, "*batch"]
    log_tau_acc: Float[Array, "*batch"]
    log_tau_mag: Float[Array, "*batch"]
    mounting_rotvec: Float[Array, "*batch 7 3"]


class ChainWalk(eqx.Module):
    """One calibration walk's own sensor data and fixed inputs (leading axes: subjects).

    Built by :func:`prepare_chain_walk`; padded at the end (``valid``) so that walks of
    different lengths stack into one compiled call.

    Attributes:
        acc, gyr: ``(T, 7, 3)`` specific force (m/s²) and rate (rad/s), sensor frames.
        mag: ``(T, 7, 3)`` magnetic field (sensor frames), or ``None`` (6-axis filter).
        dt: ``(T,)`` sample intervals (s).
        valid: ``(T,)`` bool, the trial's own samples.
        q_sensor_segment: ``(7, 4)`` the standing pose's sensor-to-segment rotations.
        q_process_fix: ``(T, 7, 4)`` what ``process`` turned the segments by after the
            alignment (heading ties, knee zero), as a world-frame rotation per sample,
            ``q_world_segment ⊗ (q_world_sensor ⊗ q_sensor_segment)⁻¹`` of its result; held
            fixed (computed at the default gains), so that at the prior the chain's segments
            are ``process``'s.
        support: ``(T, 2)`` the chain's support foot (:func:`jaxmocap.displacement.chain_support`
            on the pipeline's hard stance; held fixed).
        skeleton: the base :class:`jaxmocap.Skeleton` (heel and ankle height are taken from
            it; the fitted lengths replace the others).
        sensor_offset_m: ``(2, 3)`` foot sensor offsets (foot frame, m).
        first, last: ``()`` samples between which the distance is measured.
        route_length_m: ``()`` the straight-line length walked (m).
        reference_xy_m: ``(T, 2)`` horizontal reference pelvis path (m), zeros where none.
        reference_weight: ``(T,)`` 1 at the samples whose reference enters the loss, else 0.
        vqf: the filter config (its ``tau_acc``, ``tau_mag`` are replaced by the parameters).
        sampling_rate_hz: static.
    """

    acc: Float[Array, "*batch time 7 3"]
    gyr: Float[Array, "*batch time 7 3"]
    mag: Float[Array, "*batch time 7 3"] | None
    dt: Float[Array, "*batch time"]
    valid: Bool[Array, "*batch time"]
    q_sensor_segment: Float[Array, "*batch 7 4"]
    q_process_fix: Float[Array, "*batch time 7 4"]
    support: Float[Array, "*batch time 2"]
    skeleton: Skeleton
    sensor_offset_m: Float[Array, "*batch 2 3"]
    first: Int[Array, "*batch"]
    last: Int[Array, "*batch"]
    route_length_m: Float[Array, "*batch"]
    reference_xy_m: Float[Array, "*batch time 2"]
    reference_weight: Float[Array, "*batch time"]
    vqf: eqx.Module
    sampling_rate_hz: float = eqx.field(static=True)


class ChainPrior(eqx.Module):
    """Prior of :class:`ChainParams`.

    Attributes:
        mean: :class:`ChainParams` prior means.
        sd: :class:`ChainParams` prior standard deviations (for thigh, shank and threshold the
            marginal sds of ``sqrt_info``'s covariance).
        sqrt_info: ``(3, 3)`` of :func:`jaxmocap.calibrate.subject_prior` on
            ``(thigh / base thigh, shank / base shank, stance_threshold)`` (correlated
            through stature when no height is given).
        base_thigh_m, base_shank_m: ``()`` the lengths the scales refer to.
    """

    mean: ChainParams
    sd: ChainParams
    sqrt_info: Float[Array, "*batch 3 3"]
    base_thigh_m: Float[Array, "*batch"]
    base_shank_m: Float[Array, "*batch"]


class ChainFit(eqx.Module):
    """Result of :func:`fit_chain` (leading axes: subjects, for :func:`fit_chains`).

    Attributes:
        params: the fitted :class:`ChainParams` (unfitted ones as given).
        fitted: static tuple of the fitted parameter names (``CHAIN_PARAMETERS`` order).
        column_names: static names of the columns of the flattened fitted vector (a
            ``mounting_rotvec`` column is e.g. ``"mounting_rotvec[3,1]"``).
        std_err: ``(P,)`` Gauss–Newton standard errors of the flattened fitted vector
            (priors included).
        prior_sd: ``(P,)`` their prior standard deviations.
        identified: ``(P,)`` bool: posterior sd < prior sd / √2.
        singular_values: ``(P,)`` of the data Jacobian, whitened by the residual spreads and
            scaled by the prior sds (descending; below 1: the data know less than the prior).
        singular_vectors: ``(P, P)`` rows: the matching directions (prior-sd units).
        distances_m: ``(2,)`` ``(fk, zupt)`` net distances at the estimate.
        route_length_m: ``()``.
        cost: ``()`` half the sum of squared residuals at the estimate.
        result: optimistix ``RESULTS``.
        steps: LM steps.
    """

    params: ChainParams
    std_err: Float[Array, "*batch P"]
    prior_sd: Float[Array, "*batch P"]
    identified: Bool[Array, "*batch P"]
    singular_values: Float[Array, "*batch P"]
    singular_vectors: Float[Array, "*batch P P"]
    distances_m: Float[Array, "*batch 2"]
    route_length_m: Float[Array, "*batch"]
    cost: Float[Array, "*batch"]
    result: optx.RESULTS
    steps: Int[Array, "*batch"]
    fitted: tuple[str, ...] = eqx.field(static=True)
    column_names: tuple[str, ...] = eqx.field(static=True)

    @property
    def ok(self) -> Bool[Array, "*batch"]:
        """The solve converged (``result == RESULTS.successful``)."""
        return self.result == optx.RESULTS.successful

    def note(self) -> str:
        """What the data identified, in words (one subject; see :func:`identifiability_note`)."""
        return identifiability_note(self)


class ChainLossConfig(eqx.Module):
    """Weights and solver settings of the whole-chain loss.

    Attributes:
        distance_sd_frac: sd of a walk's net-distance residual, fraction of the route (2 %, as
            :class:`jaxmocap.calibrate.SubjectFitConfig`).
        reference_sd_m: sd of one reference-path residual (m, per horizontal axis).
        use_fk, use_zupt: static: which displacement methods enter the residuals.
        max_steps, rtol, atol: Levenberg–Marquardt settings (static).
    """

    distance_sd_frac: Float[Array, ""] | float = 0.02
    reference_sd_m: Float[Array, ""] | float = 0.05
    use_fk: bool = eqx.field(static=True, default=True)
    use_zupt: bool = eqx.field(static=True, default=True)
    max_steps: int = eqx.field(static=True, default=30)
    rtol: float = eqx.field(static=True, default=1e-7)
    atol: float = eqx.field(static=True, default=1e-7)


# --------------------------------------------------------------------------------------------
# preparation (NumPy, outside jit)
# --------------------------------------------------------------------------------------------


def prepare_chain_walk(
    trial,
    route_length_m: float,
    process_config=None,
    *,
    result=None,
    pad_to: int | None = None,
    window: tuple[int, int] | None = None,
    reference: bool = True,
    reference_every_s: float = 0.5,
) -> ChainWalk:
    """The sensor arrays and standing-pose alignment of one calibration walk.

    Runs :func:`jaxmocap.process` once (unless ``result`` is given) only for the alignment:
    ``q_sensor_segment = q_world_sensor[0]⁻¹ ⊗ q_world_segment[0]`` (the standing pose, as
    :func:`jaxmocap.calibrate.prepare_walk`). The filter inputs are the pipeline's own
    (:func:`jaxmocap.orientation._trial_orientation.orientation_inputs`).

    Args:
        trial: a seven-sensor :class:`jaxmocap.Trial`.
        route_length_m: the straight-line distance walked (m).
        process_config: :class:`jaxmocap.ProcessConfig` (default ``ProcessConfig()``); its
            orientation config must be VQF.
        result: the trial's :class:`jaxmocap.Result` under that config, if computed.
        pad_to: pad at the end to this many samples (``≥ T``).
        window: ``(first, last)`` samples between which ``route_length_m`` was walked.
        reference: use the trial's reference pelvis path (``trial.reference["pelvis_m"]``)
            where it has one.
        reference_every_s: spacing (s) of the reference samples that enter the loss
            (neighbouring samples' errors are not independent).

    Raises:
        ValueError: not seven sensors, not VQF, a non-positive length, ``pad_to < T``.
    """
    from .._conventions import PLACEMENTS
    from .._trial_record import trial_record
    from ..orientation import VqfConfig
    from ..orientation._trial_orientation import orientation_inputs
    from ..pipeline import ProcessConfig, process

    cfg = ProcessConfig() if process_config is None else process_config
    if tuple(p for p in PLACEMENTS if p in trial.sensors) != PLACEMENTS:
        raise ValueError(
            f"prepare_chain_walk: needs all seven placements {PLACEMENTS}; the trial has "
            f"{sorted(trial.sensors)}"
        )
    length = float(route_length_m)
    if not (math.isfinite(length) and length > 0):
        raise ValueError(f"prepare_chain_walk: route_length_m must be > 0, got {route_length_m!r}")
    ocfg, acc, gyr, mag = orientation_inputs(trial, cfg.orientation, cfg.use_mag, PLACEMENTS)
    if not isinstance(ocfg, VqfConfig):
        raise ValueError(
            f"prepare_chain_walk: the chain loss traces VQF's gains; the config's orientation "
            f"filter is {type(ocfg).__name__}"
        )
    if result is None:
        result = process(trial, cfg)
    q_ws = np.asarray(result.q_world_sensor)
    q_wg = np.asarray(result.q_world_segment)
    # the chain's support foot exactly as prepare_walk (and process) decide it (without
    # prepare_walk's foot-INS heading probe, which the chain loss does not use)
    support = _hard_support(trial, cfg, q_wg)[3]
    q_sg = np.asarray(quat_normalize(quat_mul(quat_conj(q_ws[0]), q_wg[0])))
    q_plain = np.asarray(quat_mul(q_ws, np.broadcast_to(q_sg, q_ws.shape)))
    q_fix = np.asarray(quat_normalize(quat_mul(q_wg, quat_conj(q_plain))))
    rate = float(trial.sampling_rate_hz)
    t = np.asarray(trial.time_s, float)
    n = t.size
    dt = np.diff(t, prepend=t[0] - 1.0 / rate)
    a, b = (0, n - 1) if window is None else (int(window[0]), int(window[1]))
    if not 0 <= a < b < n:
        raise ValueError(f"prepare_chain_walk: window needs 0 <= first < last < {n}, got {window}")
    m = n if pad_to is None else int(pad_to)
    if m < n:
        raise ValueError(f"prepare_chain_walk: pad_to={pad_to} is shorter than the trial ({n})")
    ref = np.zeros((n, 2))
    wref = np.zeros(n)
    ref_cols = getattr(trial, "reference", None) or {}
    if reference and "pelvis_m" in ref_cols:
        p = np.asarray(ref_cols["pelvis_m"], float)[:, :2]
        ok = np.isfinite(p).all(axis=1)
        ref = np.where(ok[:, None], p, 0.0)
        step = max(1, int(round(reference_every_s * rate)))
        idx = np.arange(a + step, b + 1, step)
        wref[idx] = ok[idx] & ok[a]
    offsets = trial_record(trial).sensor_offset_m
    off = np.array([offsets.get(f, np.zeros(3)) for f in ("foot_l", "foot_r")], float)

    def pad(x, fill=None):
        if x is None:
            return None
        widths = [(0, m - n)] + [(0, 0)] * (x.ndim - 1)
        if fill is None:
            return np.pad(x, widths, mode="edge")
        return np.pad(x, widths, mode="constant", constant_values=fill)

    return ChainWalk(
        acc=jnp.asarray(pad(acc)),
        gyr=jnp.asarray(pad(gyr)),
        mag=None if mag is None else jnp.asarray(pad(mag)),
        dt=jnp.asarray(pad(dt)),
        valid=jnp.asarray(np.arange(m) < n),
        q_sensor_segment=jnp.asarray(q_sg),
        q_process_fix=jnp.asarray(pad(q_fix)),
        support=jnp.asarray(pad(support, 0.0)),
        skeleton=_trial_skeleton(trial),
        sensor_offset_m=jnp.asarray(off),
        first=jnp.asarray(a),
        last=jnp.asarray(b),
        route_length_m=jnp.asarray(length),
        reference_xy_m=jnp.asarray(pad(ref)),
        reference_weight=jnp.asarray(pad(wref, 0.0)),
        vqf=ocfg,
        sampling_rate_hz=rate,
    )


def stack_chain_walks(walks: Sequence[ChainWalk]) -> ChainWalk:
    """Stack subjects' walks of one padded length along a new leading axis."""
    if not walks:
        raise ValueError("stack_chain_walks: no walks")
    shapes = {w.dt.shape for w in walks}
    rates = {w.sampling_rate_hz for w in walks}
    if len(shapes) != 1 or len(rates) != 1:
        raise ValueError(
            "stack_chain_walks: walks need one length and rate (pad with "
            f"prepare_chain_walk(pad_to=)); got lengths {sorted(s[-1] for s in shapes)} and "
            f"rates {sorted(rates)}"
        )
    return jax.tree_util.tree_map(lambda *x: jnp.stack(x), *walks)


def chain_prior(
    config: SubjectFitConfig = SubjectFitConfig(),
    *,
    height_m: float | None = None,
    skeleton: Skeleton | None = None,
    vqf=None,
    foot_cv: float = 0.05,
    hip_width_cv: float = 0.08,
    softness_log_sd: float = 0.5,
    heading_sd_rad: float = math.radians(30.0),
    tau_log_sd: float = 1.0,
    mounting_sd_rad: float = math.radians(5.0),
) -> ChainPrior:
    """Prior of :class:`ChainParams`: :func:`jaxmocap.calibrate.subject_prior` for thigh,
    shank and the threshold (same arguments), and independent normals for the rest.

    Foot and hip width: ``N(base, (cv · base)²)``; softness: ``log temperature`` around the
    config's; gains: ``log tau`` around the filter's (``vqf``, default ``VqfConfig()``) with
    sd ``tau_log_sd`` (a factor e); heading bias ``N(0, heading_sd_rad²)``; mounting
    corrections ``N(0, mounting_sd_rad²)`` per component.
    """
    from ..orientation import VqfConfig

    sp = subject_prior(config, height_m=height_m, skeleton=skeleton)
    sk = sp.skeleton
    v = VqfConfig() if vqf is None else vqf
    sd3 = np.sqrt(np.diag(np.asarray(sp.covariance)))
    thigh = float(np.mean(np.asarray(sk.thigh_m)))
    shank = float(np.mean(np.asarray(sk.shank_m)))
    foot = float(np.mean(np.asarray(sk.foot_m)))
    hip = float(np.asarray(sk.hip_width_m))

    def f(x):
        return jnp.asarray(float(x))

    mean = ChainParams(
        thigh_m=f(thigh),
        shank_m=f(shank),
        foot_m=f(foot),
        hip_width_m=f(hip),
        stance_threshold=f(config.stance_default()),
        log_stance_softness=f(np.log(float(config.temperature))),
        heading_bias_rad=f(0.0),
        log_tau_acc=f(np.log(float(v.tau_acc))),
        log_tau_mag=f(np.log(float(v.tau_mag))),
        mounting_rotvec=jnp.zeros((7, 3)),
    )
    sd = ChainParams(
        thigh_m=f(sd3[0] * thigh),
        shank_m=f(sd3[1] * shank),
        foot_m=f(foot_cv * foot),
        hip_width_m=f(hip_width_cv * hip),
        stance_threshold=f(sd3[2]),
        log_stance_softness=f(softness_log_sd),
        heading_bias_rad=f(heading_sd_rad),
        log_tau_acc=f(tau_log_sd),
        log_tau_mag=f(tau_log_sd),
        mounting_rotvec=jnp.full((7, 3), float(mounting_sd_rad)),
    )
    return ChainPrior(
        mean=mean,
        sd=sd,
        sqrt_info=sp.sqrt_info,
        base_thigh_m=f(thigh),
        base_shank_m=f(shank),
    )


# --------------------------------------------------------------------------------------------
# the differentiable chain (pure: jit / vmap / grad)
# --------------------------------------------------------------------------------------------


def _skeleton(params: ChainParams, base: Skeleton) -> Skeleton:
    two = jnp.ones_like(base.thigh_m)
    return dataclasses.replace(
        base,
        thigh_m=params.thigh_m * two,
        shank_m=params.shank_m * two,
        foot_m=params.foot_m * two,
        hip_width_m=params.hip_width_m * jnp.ones_like(base.hip_width_m),
    )


def _orientations(params: ChainParams, walk: ChainWalk) -> Array:
    """``(T, 7, 4)`` sensor orientations of the filter at the parameters' gains."""
    from ..orientation import run

    vqf = eqx.tree_at(
        lambda c: (c.tau_acc, c.tau_mag),
        walk.vqf,
        (jnp.exp(params.log_tau_acc), jnp.exp(params.log_tau_mag)),
    )
    mag_axis = None if walk.mag is None else 1

    def one(acc, gyr, mag):
        return run(vqf, acc, gyr, mag, walk.dt)

    q = jax.vmap(one, in_axes=(1, 1, mag_axis), out_axes=1)(walk.acc, walk.gyr, walk.mag)
    return q


def _chain_outputs(params: ChainParams, walk: ChainWalk, config: ChainLossConfig):
    q_ws = _orientations(params, walk)  # (T, 7, 4)
    q_corr = quat_exp(params.mounting_rotvec)  # (7, 4)
    q_sg = quat_mul(walk.q_sensor_segment, q_corr)
    q_wg = quat_mul(walk.q_process_fix, quat_mul(q_ws, jnp.broadcast_to(q_sg, q_ws.shape)))
    feet = list(_FEET)
    stance_walk = SimpleNamespace(
        acc_feet=walk.acc[:, feet],
        gyr_feet=walk.gyr[:, feet],
        valid=walk.valid,
        sampling_rate_hz=walk.sampling_rate_hz,
    )
    scfg = SubjectFitConfig(temperature=jnp.exp(params.log_stance_softness))
    w = _soft_stance(stance_walk, params.stance_threshold, scfg)  # (T, 2)
    w = jnp.where(walk.valid[:, None], w, 0.0)
    sk = _skeleton(params, walk.skeleton)
    out = {}
    if config.use_fk:
        out["fk"] = fk_displacement(sk, q_wg, walk.support).pelvis_m
    if config.use_zupt:
        zcfg = dataclasses.replace(  # process()'s zupt method: its one foot INS config
            FusedConfig(),
            zupt=DisplacementConfig().zupt,
            use_chain=False,
            use_attitude=False,
            use_mag_heading=False,
        )
        out["zupt"] = fused_displacement(
            sk,
            q_wg,
            walk.acc[:, feet],
            walk.gyr[:, feet],
            w,
            walk.dt,
            config=zcfg,
            q_world_sensor_feet=q_ws[:, feet],
            sensor_offset_m=walk.sensor_offset_m,
        ).pelvis_m
    return out


def chain_distances(
    params: ChainParams, walk: ChainWalk, config: ChainLossConfig = ChainLossConfig()
) -> Float[Array, " methods"]:
    """Net horizontal pelvis displacement (m) from ``walk.first`` to ``walk.last`` of each
    method in the loss (``fk``, then ``zupt``), through the whole chain at ``params``."""
    out = _chain_outputs(params, walk, config)
    return jnp.stack([_net(p, walk.first, walk.last) for p in out.values()])


def chain_made_targets(
    params: ChainParams, walk: ChainWalk, config: ChainLossConfig = ChainLossConfig()
) -> ChainWalk:
    """``walk`` with its route length and reference path replaced by what the chain itself
    gives at ``params`` (the first method of ``config``; the path rotated by
    ``params.heading_bias_rad``): a walk whose targets the loss can meet exactly, to test
    that a fit recovers known parameters and to see what the data can identify."""
    out = _chain_outputs(params, walk, config)
    p = next(iter(out.values()))
    c, s = jnp.cos(params.heading_bias_rad), jnp.sin(params.heading_bias_rad)
    rot = jnp.stack([jnp.stack([c, -s]), jnp.stack([s, c])])
    xy = (p[:, :2] - p[walk.first, :2][None]) @ rot.T
    return dataclasses.replace(
        walk, route_length_m=_net(p, walk.first, walk.last), reference_xy_m=xy
    )


def _prior_residuals(params: ChainParams, prior: ChainPrior) -> Array:
    z3 = jnp.stack(
        [
            params.thigh_m / prior.base_thigh_m,
            params.shank_m / prior.base_shank_m,
            params.stance_threshold,
        ]
    )
    m3 = jnp.stack([jnp.ones_like(prior.base_thigh_m), jnp.ones_like(prior.base_shank_m)])
    m3 = jnp.concatenate([m3, prior.mean.stance_threshold[None]])
    r3 = prior.sqrt_info @ (z3 - m3)
    rest = []
    for name in CHAIN_PARAMETERS:
        if name in ("thigh_m", "shank_m", "stance_threshold"):
            continue
        x, mu, sd = (getattr(t, name) for t in (params, prior.mean, prior.sd))
        rest.append(jnp.ravel((x - mu) / sd))
    return jnp.concatenate([r3, *rest])


def _data_residuals(params: ChainParams, walk: ChainWalk, config: ChainLossConfig) -> Array:
    out = _chain_outputs(params, walk, config)
    dtype = walk.dt.dtype
    sd_d = jnp.asarray(config.distance_sd_frac, dtype) * walk.route_length_m
    sd_r = jnp.asarray(config.reference_sd_m, dtype)
    c, s = jnp.cos(params.heading_bias_rad), jnp.sin(params.heading_bias_rad)
    rot = jnp.stack([jnp.stack([c, -s]), jnp.stack([s, c])])  # estimate world -> reference
    ref = walk.reference_xy_m - walk.reference_xy_m[walk.first][None]
    res = []
    for p in out.values():
        res.append(((_net(p, walk.first, walk.last) - walk.route_length_m) / sd_d)[None])
        xy = p[:, :2] - p[walk.first, :2][None]
        e = (xy @ rot.T - ref) / sd_r
        res.append(jnp.ravel(e * walk.reference_weight[:, None]))
    return jnp.concatenate(res)


def chain_residuals(
    params: ChainParams,
    walk: ChainWalk,
    prior: ChainPrior,
    config: ChainLossConfig = ChainLossConfig(),
) -> Float[Array, " R"]:
    """Whitened residuals of the whole chain: data, then priors.

    Data, per method (``fk``, ``zupt``): one net-distance residual
    ``(d − L) / (distance_sd_frac · L)``, then ``2 T`` reference-path residuals
    ``w_t (R(heading_bias) (p_t − p_first) − (r_t − r_first)) / reference_sd_m`` (zero where
    the walk has no reference, ``w_t = 0``). Priors: three from ``prior.sqrt_info`` (thigh and
    shank scales, threshold), then one per remaining leaf of :class:`ChainParams` in
    :data:`CHAIN_PARAMETERS` order. Half the sum of squares is the negative log posterior up to
    a constant. Pure: ``jit``, ``vmap`` (over subjects: leading axes on all three) and
    ``grad`` apply.
    """
    data = _data_residuals(params, walk, config)
    return jnp.concatenate([data, _prior_residuals(params, prior)])


# --------------------------------------------------------------------------------------------
# the fit
# --------------------------------------------------------------------------------------------


def _check_fit(fit: Sequence[str]) -> tuple[str, ...]:
    fit = tuple(fit)
    unknown = [n for n in fit if n not in CHAIN_PARAMETERS]
    if unknown or not fit or len(set(fit)) != len(fit):
        raise ValueError(
            f"fit: a non-empty tuple of distinct names of {CHAIN_PARAMETERS}, got {fit!r}"
        )
    return tuple(n for n in CHAIN_PARAMETERS if n in fit)


def _columns(fit: tuple[str, ...]) -> tuple[str, ...]:
    names = []
    for n in fit:
        if n == "mounting_rotvec":
            names += [f"mounting_rotvec[{i},{k}]" for i in range(7) for k in range(3)]
        else:
            names.append(n)
    return tuple(names)


def _flat(params: ChainParams, fit: tuple[str, ...]) -> Array:
    return jnp.concatenate([jnp.ravel(getattr(params, n)) for n in fit])


def flatten_chain_params(params: ChainParams, names: Sequence[str]) -> Float[Array, " P"]:
    """The leaves ``names`` of ``params`` as one vector (:data:`CHAIN_PARAMETERS` order)."""
    return _flat(params, _check_fit(names))


def unflatten_chain_params(
    y: Float[Array, " P"], params: ChainParams, names: Sequence[str]
) -> ChainParams:
    """``params`` with the leaves ``names`` replaced from the vector ``y`` (inverse of
    :func:`flatten_chain_params`)."""
    return _unflat(y, params, _check_fit(names))


def _unflat(y: Array, params: ChainParams, fit: tuple[str, ...]) -> ChainParams:
    vals, i = {}, 0
    for n in fit:
        shape = jnp.shape(getattr(params, n))
        k = int(np.prod(shape))
        vals[n] = y[i : i + k].reshape(shape)
        i += k
    return dataclasses.replace(params, **vals)


def _fit_one(walk, prior, params0, config, fit):
    data_n = jax.eval_shape(lambda: _data_residuals(params0, walk, config)).shape[0]

    def fn(y, _):
        return chain_residuals(_unflat(y, params0, fit), walk, prior, config)

    solver = optx.LevenbergMarquardt(rtol=config.rtol, atol=config.atol)
    y0 = _flat(params0, fit)
    sol = optx.least_squares(fn, solver, y0, None, max_steps=config.max_steps, throw=False)
    y = sol.value
    jac = jax.jacfwd(fn)(y, None)  # (R, P)
    r = fn(y, None)
    cov = jnp.linalg.pinv(jac.T @ jac)
    se = jnp.sqrt(jnp.diag(cov))
    prior_sd = _flat(prior.sd, fit)
    _, sv, vt = jnp.linalg.svd(jac[:data_n] * prior_sd[None], full_matrices=True)
    p = y.shape[0]
    sv = jnp.concatenate([sv, jnp.zeros(p - sv.shape[0], sv.dtype)])[:p]
    params = _unflat(y, params0, fit)
    return ChainFit(
        params=params,
        std_err=se,
        prior_sd=prior_sd,
        identified=se < prior_sd * _HALF_VAR,
        singular_values=sv,
        singular_vectors=vt,
        distances_m=_distances_or_nan(params, walk, config),
        route_length_m=walk.route_length_m,
        cost=0.5 * jnp.sum(r * r),
        result=sol.result,
        steps=sol.stats["num_steps"],
        fitted=fit,
        column_names=_columns(fit),
    )


def _distances_or_nan(params, walk, config):
    d = chain_distances(params, walk, config)
    return jnp.concatenate([d, jnp.full(2 - d.shape[0], jnp.nan, d.dtype)])


_fit_one_jit = eqx.filter_jit(_fit_one)


@eqx.filter_jit
def _fit_many(walks, priors, params0, config, fit):
    dyn, static = eqx.partition((walks, priors, params0), eqx.is_array)

    def one(d):
        w, p, y0 = eqx.combine(d, static)
        return _fit_one(w, p, y0, config, fit)

    return jax.lax.map(one, dyn)


def fit_chain(
    walk: ChainWalk,
    prior: ChainPrior,
    config: ChainLossConfig = ChainLossConfig(),
    *,
    fit: Sequence[str] = ("thigh_m", "shank_m", "stance_threshold"),
    params0: ChainParams | None = None,
) -> ChainFit:
    """Fit the parameters named in ``fit`` of one subject through the whole chain (LM).

    Args:
        walk: :func:`prepare_chain_walk`.
        prior: :func:`chain_prior`.
        config: :class:`ChainLossConfig`.
        fit: names of :data:`CHAIN_PARAMETERS` to fit; the others stay at ``params0``.
        params0: start (and the values of the unfitted parameters); default the prior mean.

    Returns:
        :class:`ChainFit` (check ``fit.ok``; ``fit.note()`` says what was identified).

    Raises:
        ValueError: an unknown name in ``fit``.
    """
    names = _check_fit(fit)
    y0 = prior.mean if params0 is None else params0
    args = _strong_arrays((walk, prior, y0))
    return _fit_one_jit(*args, _traced(config), names)


def fit_chains(
    walks: ChainWalk,
    priors: ChainPrior,
    config: ChainLossConfig = ChainLossConfig(),
    *,
    fit: Sequence[str] = ("thigh_m", "shank_m", "stance_threshold"),
    params0: ChainParams | None = None,
) -> ChainFit:
    """:func:`fit_chain` over a cohort in one compiled call (``lax.map`` over subjects: under
    ``vmap`` LM pays for both branches of each accept/reject, see ``fit_subjects``).

    Args:
        walks: leading axis ``(subjects,)`` (:func:`stack_chain_walks`).
        priors: leading axis ``(subjects,)`` (``jax.tree.map(jnp.stack, *priors)``).
        params0: leading axis ``(subjects,)``, default the priors' means.
    """
    names = _check_fit(fit)
    y0 = priors.mean if params0 is None else params0
    args = _strong_arrays((walks, priors, y0))
    return _fit_many(*args, _traced(config), names)


def identifiability_note(fit: ChainFit) -> str:
    """A sentence saying which fitted parameters (and combinations) the data fixed, for one
    subject's :class:`ChainFit`."""
    cols = fit.column_names
    sv = np.asarray(fit.singular_values, float)
    vt = np.asarray(fit.singular_vectors, float)
    ident = [c for c, i in zip(cols, np.asarray(fit.identified)) if i]
    parts = [
        ("identified by the data: " + ", ".join(ident))
        if ident
        else "no single fitted parameter identified by the data"
    ]
    known = [(s, v) for s, v in zip(sv, vt) if s > 1.0]
    for s, v in known:
        terms = " ".join(f"{c:+.2f}*{n}" for c, n in zip(v, cols) if abs(c) > 0.1)
        parts.append(f"fixed combination (prior-sd units): {terms} (singular value {s:.3g})")
    weak = [(s, v) for s, v in zip(sv, vt) if s <= 1.0]
    for s, v in weak:
        terms = " ".join(f"{c:+.2f}*{n}" for c, n in zip(v, cols) if abs(c) > 0.1)
        parts.append(f"left to the prior: {terms} (singular value {s:.3g})")
    return "; ".join(parts)
