"""Per-subject limb-length calibration from a walk: MAP fit (optimistix) and posterior (emcee).

What identifies a subject's thigh and shank lengths in seven-IMU data
------------------------------------------------------------------------
**No-slip of the stance foot, observed by the pelvis accelerometer.** While a foot is on the
ground it does not move, so the pelvis is at ``anchor − chain(L, q(t))``: the leg chain of
segment lengths ``L`` and measured orientations ``q(t)``, hung from the fixed foot (with the
heel → flat → toe hand-over of :func:`jaxmocap.displacement.fk_displacement`). Twice
differentiated, the chain predicts the pelvis **acceleration**, linearly in ``L``; the pelvis
unit measures it (specific force rotated into the world, gravity added back). With the right
lengths the two agree; with wrong ones the stance foot would have to slide for the measured
pelvis motion to happen. The prediction scales with ``L`` while the measurement does not, so
the walk alone fixes the scale, and thigh and shank are told apart because their directions
move differently through stance (the knee flexes); foot, heel and ankle height through the heel
and toe rockers. All eleven lengths are fitted by default. The unit sits off the
hip-joint-centre midpoint (sacrum, ~10 cm behind): its lever arm ``r`` (pelvis segment frame)
is fitted too, also linearly (``p_sensor = p_pelvis + R_pelvis r``). Both signals pass through
the same band-pass FIR (Hann low-pass ``lowpass_s`` minus a Hann low-pass ``highpass_s``),
which removes accelerometer bias, the gravity leak of slow tilt errors, and the sub-millimetre
kinks of the heel/toe hand-over that raw second differences turn into spikes.

**A walk of known distance** (the 20 m of clinical protocols): the straight-line horizontal
displacement of the FK pelvis from the first to the last sample against the measured one,
with its own standard deviation (``distance_sd_m``, default 5 cm: tape marks and where the
walker stops).

**The prior from stature**: Drillis & Contini ratios (``calibration/anthropometrics.toml``,
Winter 2009 Fig. 4.1, doi:10.1002/9780470549148) times the height. Spread — *assumption,
stated*: a 4 % coefficient of variation of each segment/stature ratio between subjects
(segment/stature ratios of adults vary by a few per cent between individuals; Winter's ratios
are population means without spreads, so the value is ours, chosen wider than the 3 % the
simulator of ``jaxmocap.sim.sample_skeletons`` uses), 1 % for left/right asymmetry of one
segment, and the height measurement error (1 cm) on top. Segments left out of
``LimbModel.segments`` stay at the prior mean.

Noise model: Gaussian residuals with standard deviation ``acc_noise_m_s2``, correlated in time
(band-passed signals and gait errors that repeat within a stride are not white): the white
log-likelihood is divided by ``acc_corr_samples`` (≥ 1), chosen by :func:`fit_limb_lengths`
so that the posterior is at least as wide as the block-sandwich covariance of the estimate
(blocks of about one stride treated as independent; Ribatet, Cooley & Davison 2012,
doi:10.5705/ss.2009.248). The fit returns a model carrying both for
:func:`sample_limb_lengths`.

Systematic sensor errors are not in the noise model. An accelerometer scale error of *s* %
biases the lengths by about *s* % (calibrate the pelvis unit first,
:func:`jaxmocap.calibrate.ferraris_calibrate`). Errors in the segment orientations are errors
in the regressors: the chain's predicted acceleration then carries extra motion, and least
squares shrinks the lengths towards zero (attenuation). With the simulator's orientations
the fit is within about a millimetre; with orientations from the default pipeline on
uncalibrated units the acceleration term alone fits the legs centimetres short (numbers
in ``benchmarks/results/bench_limbs.md``, with and without the known distance: the scale
comes from the distance, the thigh/shank split from the walk). :attr:`LimbFit.prior_z`
flags such fits (the walk then contradicts the stature prior by many standard
deviations); the known distance alone (``LimbModel(use_acceleration=False)``) does not
suffer from it.

Public API: :func:`limb_data`, :func:`limb_data_from_result`, :class:`LimbData`,
:func:`stature_prior`, :class:`LimbPrior`, :class:`LimbModel`, :func:`limb_parameter_names`,
:func:`theta_to_skeleton`, :func:`limb_residuals`, :func:`limb_log_posterior`,
:func:`fit_limb_lengths`, :class:`LimbFit`, :func:`sample_limb_lengths`,
:class:`LimbPosterior`, :func:`propagate_lengths`, :class:`LengthPropagation`.

This module holds the model (data, prior, parameters, residuals, log posterior); the MAP fit is
in :mod:`._limb_fit`, the posterior in :mod:`._limb_posterior` and the propagation in
:mod:`._limb_propagation`.
"""

from __future__ import annotations

import math
from typing import Any

import equinox as eqx
import jax.numpy as jnp
import numpy as np

from .._custom_types import Array, ArrayLike, Float
from .._rotations import quat_rotate
from .._skeleton import (
    SKELETON_FIELDS,
    Skeleton,
    anthropometric_ratios,
    plausible_ranges_m,
)
from ..displacement import fk_displacement, support_side

__all__ = [
    "LimbData",
    "LimbPrior",
    "LimbModel",
    "limb_data",
    "limb_data_from_result",
    "stature_prior",
    "limb_parameter_names",
    "theta_to_skeleton",
    "limb_residuals",
    "limb_log_posterior",
]

_PER_SIDE = ("thigh_m", "shank_m", "foot_m", "heel_m", "ankle_height_m")
GRAVITY_M_S2 = 9.81


# --------------------------------------------------------------------------------------------
# data, prior, model
# --------------------------------------------------------------------------------------------


class LimbData(eqx.Module):
    """The observations of one walk that limb lengths are fitted to (build with
    :func:`limb_data` or :func:`limb_data_from_result`, which validate them).

    Attributes:
        q_world_segment: ``(T, 7, 4)`` segment orientations, wxyz, ``PLACEMENTS`` order.
        stance: ``(T, 2)`` ground contact ``[left, right]`` in ``[0, 1]`` (some foot always
            in contact while walking).
        acc_world_m_s2: ``(T, 3)`` acceleration of the pelvis unit in the ENU world frame
            (specific force rotated into the world, gravity added back), m/s².
        dt_s: ``()`` sample interval, s.
        kernel: ``(K,)`` band-pass FIR applied to measured and predicted acceleration.
        distance_m: ``()`` measured straight-line horizontal distance from the first to the
            last sample (m); unused unless ``has_distance``.
        distance_sd_m: ``()`` its standard deviation (m).
        has_distance: static; whether the known-distance term is in the likelihood.
        sampling_rate_hz: static; the sampling rate (``1 / dt_s``), for sizes decided at trace time.
    """

    q_world_segment: Float[Array, "time 7 4"]
    stance: Float[Array, "time 2"]
    acc_world_m_s2: Float[Array, "time 3"]
    dt_s: Float[Array, ""]
    kernel: Float[Array, " taps"]
    distance_m: Float[Array, ""]
    distance_sd_m: Float[Array, ""]
    has_distance: bool = eqx.field(static=True, default=False)
    sampling_rate_hz: float = eqx.field(static=True, default=100.0)

    @property
    def n_samples(self) -> int:
        return int(self.q_world_segment.shape[0])


class LimbPrior(eqx.Module):
    """Gaussian prior over segment lengths and the pelvis unit's lever arm.

    For a per-side segment with lengths ``(a, b)`` ``[left, right]`` the prior is
    ``a = μ + c + e_l``, ``b = μ + c + e_r`` with ``c ~ N(0, common_sd²)`` (between subjects)
    and ``e ~ N(0, asymmetry_sd²)`` (left/right), i.e. the side mean and the side difference
    are independent Gaussians.

    Attributes:
        mean: :class:`~jaxmocap.Skeleton` of prior means (m); unfitted segments take these.
        common_sd: :class:`~jaxmocap.Skeleton` of between-subject standard deviations (m).
        asymmetry_sd: :class:`~jaxmocap.Skeleton` of per-side deviations (m; ``hip_width_m``
            unused).
        offset_mean_m: ``(3,)`` pelvis-unit position relative to the hip-joint-centre midpoint,
            pelvis segment frame (x forward, y left, z up), m.
        offset_sd_m: ``(3,)`` its standard deviation, m.
    """

    mean: Skeleton
    common_sd: Skeleton
    asymmetry_sd: Skeleton
    offset_mean_m: Float[Array, " 3"]
    offset_sd_m: Float[Array, " 3"]


class LimbModel(eqx.Module):
    """What is fitted and how residuals are weighted. Choices static, weights traced.

    Attributes:
        segments: static; :class:`~jaxmocap.Skeleton` fields that are fitted (per-side fields
            give a left and a right parameter, ``hip_width_m`` one). Default: all of them
            (11 lengths). Foot, heel and ankle height shape the heel and toe rockers of
            stance: left at the stature prior (3 % off in a simulated cohort) they bias the
            fitted thigh and shank by up to 4 %; the prior keeps the weakly observed ones
            (hip width) where the walk says nothing.
        fit_offset: static; fit the pelvis unit's lever arm (3 parameters).
        use_acceleration: static; include the stance no-slip / pelvis-accelerometer term.
        acc_noise_m_s2: standard deviation of a band-passed acceleration residual (m/s²).
        acc_corr_samples: how many residual samples count as one independent one (≥ 1): the
            log-likelihood of the acceleration term is divided by it. Estimated by
            :func:`fit_limb_lengths` from a block sandwich (magnitude adjustment).
        contact_softness_m: heel/toe hand-over of the FK chain (as in ``fk_displacement``).
    """

    segments: tuple[str, ...] = eqx.field(static=True, default=SKELETON_FIELDS)
    fit_offset: bool = eqx.field(static=True, default=True)
    use_acceleration: bool = eqx.field(static=True, default=True)
    acc_noise_m_s2: float | Array = 0.1
    acc_corr_samples: float | Array = 10.0
    contact_softness_m: float | Array = 0.003

    def __check_init__(self):
        bad = [s for s in self.segments if s not in SKELETON_FIELDS]
        if bad or len(set(self.segments)) != len(self.segments) or not self.segments:
            raise ValueError(
                f"LimbModel.segments: distinct Skeleton fields of {SKELETON_FIELDS}, got "
                f"{self.segments!r}"
            )


def limb_parameter_names(model: LimbModel) -> tuple[str, ...]:
    """Names of the entries of the parameter vector ``theta`` (e.g. ``thigh_m[l]``)."""
    names: list[str] = []
    for f in model.segments:
        names += [f"{f}[l]", f"{f}[r]"] if f in _PER_SIDE else [f]
    if model.fit_offset:
        names += ["offset_x_m", "offset_y_m", "offset_z_m"]
    return tuple(names)


def _theta_from(sk: Skeleton, offset: Array, model: LimbModel) -> Array:
    parts = [jnp.atleast_1d(getattr(sk, f)) for f in model.segments]
    if model.fit_offset:
        parts.append(jnp.asarray(offset))
    return jnp.concatenate(parts)


def theta_to_skeleton(
    theta: Float[ArrayLike, "*batch p"], prior: LimbPrior, model: LimbModel
) -> tuple[Skeleton, Float[Array, "*batch 3"]]:
    """Unpack a parameter vector into a :class:`~jaxmocap.Skeleton` and the lever arm.

    Unfitted fields come from ``prior.mean``. Works on batches ``(*batch, p)`` (leaves get the
    batch axes), so posterior samples become a batched skeleton for ``vmap``.

    Returns:
        ``(skeleton, offset_m)``: lengths in m; ``offset_m`` ``(*batch, 3)`` pelvis frame.
    """
    theta = jnp.asarray(theta)
    batch = theta.shape[:-1]
    leaves: dict[str, Array] = {}
    k = 0
    for f in SKELETON_FIELDS:
        base = jnp.asarray(getattr(prior.mean, f), theta.dtype)
        if f in model.segments:
            n = 2 if f in _PER_SIDE else 1
            v = theta[..., k : k + n]
            leaves[f] = v if f in _PER_SIDE else v[..., 0]
            k += n
        else:
            leaves[f] = jnp.broadcast_to(base, batch + base.shape)
    if model.fit_offset:
        off = theta[..., k : k + 3]
    else:
        off = jnp.broadcast_to(jnp.asarray(prior.offset_mean_m, theta.dtype), batch + (3,))
    return Skeleton(**leaves), off


# --------------------------------------------------------------------------------------------
# building the inputs (outside jit, validated)
# --------------------------------------------------------------------------------------------


def _hann(n: int) -> np.ndarray:
    w = np.hanning(n + 2)[1:-1]
    return w / w.sum()


def bandpass_kernel(
    sampling_rate_hz: float, lowpass_s: float = 0.2, highpass_s: float = 2.0
) -> np.ndarray:
    """Zero-DC band-pass FIR: Hann low-pass of ``lowpass_s`` minus that smoothed by a Hann
    window of ``highpass_s`` (passes ~0.7–5 Hz for the defaults: the step harmonics)."""
    ns = max(3, int(round(lowpass_s * sampling_rate_hz)) | 1)
    nl = max(ns + 2, int(round(highpass_s * sampling_rate_hz)) | 1)
    ks = _hann(ns)
    kl = np.convolve(ks, _hann(nl))
    pad = (kl.size - ks.size) // 2
    return np.pad(ks, (pad, pad)) - kl


def limb_data(
    q_world_segment: ArrayLike,
    stance: ArrayLike,
    pelvis_acc_m_s2: ArrayLike,
    q_world_pelvis_sensor: ArrayLike,
    sampling_rate_hz: float,
    *,
    distance_m: float | None = None,
    distance_sd_m: float = 0.05,
    lowpass_s: float = 0.2,
    highpass_s: float = 2.0,
    gravity_m_s2: float = GRAVITY_M_S2,
) -> LimbData:
    """Validate and assemble the observations of one walk (outside ``jit``).

    Args:
        q_world_segment: ``(T, 7, 4)`` segment orientations (e.g. ``Result.q_world_segment``).
        stance: ``(T, 2)`` ground contact ``[left, right]`` (bool or ``[0, 1]``). Where no foot
            is in contact, the last support foot is kept (walking has no flight).
        pelvis_acc_m_s2: ``(T, 3)`` pelvis accelerometer, specific force, sensor frame, m/s².
        q_world_pelvis_sensor: ``(T, 4)`` world orientation of the pelvis *unit*, wxyz.
        sampling_rate_hz: sampling rate (uniform), Hz.
        distance_m: measured straight-line horizontal distance between the pelvis positions
            at the first and last sample (standing to standing), m; ``None``: not known.
        distance_sd_m: its standard deviation, m.
        lowpass_s, highpass_s: band-pass windows (s), see :func:`bandpass_kernel`.
        gravity_m_s2: magnitude of gravity.

    Raises:
        ValueError: naming the parameter (shape, non-finite sample, rate, distance, window).
    """
    q = np.asarray(q_world_segment)
    if q.ndim != 3 or q.shape[1:] != (7, 4):
        raise ValueError(f"limb_data: q_world_segment must be (T, 7, 4), got {q.shape}")
    if not np.issubdtype(q.dtype, np.floating):
        raise ValueError(f"limb_data: q_world_segment must be floating, got {q.dtype}")
    dtype = q.dtype
    t = q.shape[0]
    st = np.asarray(stance)
    if st.shape != (t, 2):
        raise ValueError(f"limb_data: stance must be ({t}, 2) [left, right], got {st.shape}")
    acc = np.asarray(pelvis_acc_m_s2, dtype=dtype)
    if acc.shape != (t, 3):
        raise ValueError(f"limb_data: pelvis_acc_m_s2 must be ({t}, 3), got {acc.shape}")
    qp = np.asarray(q_world_pelvis_sensor, dtype=dtype)
    if qp.shape != (t, 4):
        raise ValueError(f"limb_data: q_world_pelvis_sensor must be ({t}, 4), got {qp.shape}")
    for name, arr in (
        ("q_world_segment", q),
        ("stance", st.astype(float)),
        ("pelvis_acc_m_s2", acc),
        ("q_world_pelvis_sensor", qp),
    ):
        bad = ~np.isfinite(arr.reshape(t, -1)).all(axis=1)
        if bad.any():
            raise ValueError(f"limb_data: {name} is not finite at sample {int(np.argmax(bad))}")
    for name, arr in (("q_world_segment", q), ("q_world_pelvis_sensor", qp)):
        n = np.linalg.norm(arr, axis=-1)
        bad = np.abs(n - 1.0) > 1e-3
        if bad.any():
            idx = np.unravel_index(int(np.argmax(bad)), bad.shape)
            raise ValueError(
                f"limb_data: {name} is not a unit quaternion at sample {int(idx[0])} "
                f"(norm {float(n[idx]):.4g})"
            )
    stf = st.astype(float)
    if (stf < 0).any() or (stf > 1).any():
        raise ValueError("limb_data: stance values must lie in [0, 1]")
    if not (
        isinstance(sampling_rate_hz, int | float)
        and math.isfinite(sampling_rate_hz)
        and sampling_rate_hz > 0
    ):
        raise ValueError(
            f"limb_data: sampling_rate_hz must be a positive number, got {sampling_rate_hz!r}"
        )
    if not (0 < lowpass_s < highpass_s):
        raise ValueError(
            f"limb_data: need 0 < lowpass_s < highpass_s, got {lowpass_s!r}, {highpass_s!r}"
        )
    kernel = bandpass_kernel(float(sampling_rate_hz), lowpass_s, highpass_s)
    if t < kernel.size + 3:
        raise ValueError(
            f"limb_data: {t} samples is too short for the band-pass of {kernel.size} taps "
            f"(highpass_s={highpass_s} s at {sampling_rate_hz} Hz); record a longer walk"
        )
    has_d = distance_m is not None
    if has_d:
        if not (isinstance(distance_m, int | float) and math.isfinite(distance_m)):
            raise ValueError(f"limb_data: distance_m must be a finite number, got {distance_m!r}")
        if distance_m <= 0:
            raise ValueError(f"limb_data: distance_m must be positive, got {distance_m!r}")
    if not (math.isfinite(distance_sd_m) and distance_sd_m > 0):
        raise ValueError(f"limb_data: distance_sd_m must be positive, got {distance_sd_m!r}")
    # some foot always carries the body: keep the last support foot where none is in contact
    hard = stf > 0.5
    side = np.asarray(support_side(hard))
    none = ~hard.any(axis=1)
    stf = stf.copy()
    stf[none, side[none]] = 1.0
    g = np.array([0.0, 0.0, -gravity_m_s2], dtype=dtype)
    acc_w = np.asarray(quat_rotate(qp, acc)) + g[None, :]
    return LimbData(
        q_world_segment=jnp.asarray(q),
        stance=jnp.asarray(stf, dtype),
        acc_world_m_s2=jnp.asarray(acc_w, dtype),
        dt_s=jnp.asarray(1.0 / sampling_rate_hz, dtype),
        kernel=jnp.asarray(kernel, dtype),
        distance_m=jnp.asarray(distance_m if has_d else np.nan, dtype),
        distance_sd_m=jnp.asarray(distance_sd_m, dtype),
        has_distance=has_d,
        sampling_rate_hz=float(sampling_rate_hz),
    )


def limb_data_from_result(
    trial: Any,
    result: Any,
    *,
    distance_m: float | None = None,
    start_s: float | None = None,
    end_s: float | None = None,
    **kwargs: Any,
) -> LimbData:
    """:func:`limb_data` from a seven-sensor trial and its :func:`jaxmocap.pipeline.process`
    result: the processed segment orientations and contacts, the pelvis unit's accelerometer
    and its filtered world orientation.

    Args:
        trial: the :class:`jaxmocap.Trial` that was processed (its ``pelvis`` accelerometer).
        result: the :class:`jaxmocap.pipeline.Result` of it (all seven placements).
        distance_m: see :func:`limb_data`.
        start_s, end_s: optional time window (s) to keep (e.g. to drop a turn).
        kwargs: passed to :func:`limb_data`.
    """
    if tuple(result.placements)[:1] != ("pelvis",) or result.contact is None:
        raise ValueError(
            "limb_data_from_result: the result needs all seven placements and ground contact "
            f"(got placements {tuple(result.placements)})"
        )
    if result.q_world_segment.shape[1] != 7:
        raise ValueError("limb_data_from_result: the result has not all seven segments")
    t = np.asarray(result.time_s)
    keep = np.ones(t.size, dtype=bool)
    if start_s is not None:
        keep &= t >= start_s
    if end_s is not None:
        keep &= t <= end_s
    if keep.sum() < 10:
        raise ValueError(f"limb_data_from_result: window [{start_s}, {end_s}] s keeps no walk")
    return limb_data(
        result.q_world_segment[keep],
        result.contact[keep],
        np.asarray(trial.sensors["pelvis"].acc)[keep],
        result.q_world_sensor[keep, 0],
        float(trial.sampling_rate_hz),
        distance_m=distance_m,
        **kwargs,
    )


def stature_prior(
    height_m: float,
    *,
    cv: float = 0.04,
    asymmetry_cv: float = 0.01,
    height_sd_m: float = 0.01,
    offset_mean_m: ArrayLike | tuple[float, float, float] = (-0.10, 0.0, 0.05),
    offset_sd_m: ArrayLike | tuple[float, float, float] = (0.08, 0.05, 0.08),
    dtype=None,
) -> LimbPrior:
    """Prior over segment lengths from stature (see the module docstring for the sources and
    the stated assumptions).

    Args:
        height_m: standing height (m).
        cv: between-subject coefficient of variation of each segment/stature ratio (4 %,
            assumption).
        asymmetry_cv: left/right deviation of one segment, fraction of its length (1 %).
        height_sd_m: measurement error of the height (m), added to the between-subject spread.
        offset_mean_m, offset_sd_m: pelvis unit relative to the hip-joint-centre midpoint,
            pelvis frame (m). Default: a sacral unit about 10 cm behind and 5 cm above.

    Raises:
        ValueError: implausible height or non-positive spreads (naming the parameter).
    """
    lo, hi = plausible_ranges_m()["height_m"]
    try:
        h = float(height_m)
    except (TypeError, ValueError) as e:
        raise ValueError(f"stature_prior: height_m must be a number, got {height_m!r}") from e
    if not (math.isfinite(h) and lo <= h <= hi):
        raise ValueError(f"stature_prior: height_m={height_m!r} outside {lo}..{hi} m")
    for name, v in (("cv", cv), ("asymmetry_cv", asymmetry_cv), ("height_sd_m", height_sd_m)):
        if not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
            raise ValueError(f"stature_prior: {name} must be a positive number, got {v!r}")
    om = np.asarray(offset_mean_m, dtype=float)
    osd = np.asarray(offset_sd_m, dtype=float)
    if om.shape != (3,) or not np.isfinite(om).all():
        raise ValueError(f"stature_prior: offset_mean_m must be 3 finite numbers, got {om}")
    if osd.shape != (3,) or not (np.isfinite(osd).all() and (osd > 0).all()):
        raise ValueError(f"stature_prior: offset_sd_m must be 3 positive numbers, got {osd}")
    dtype = jnp.result_type(float) if dtype is None else dtype
    r = anthropometric_ratios()
    mean, sd, asym = {}, {}, {}
    for f in SKELETON_FIELDS:
        m = r[f] * h
        s = math.hypot(cv * m, r[f] * height_sd_m)
        a = asymmetry_cv * m
        shape = (2,) if f in _PER_SIDE else ()
        mean[f] = jnp.full(shape, m, dtype)
        sd[f] = jnp.full(shape, s, dtype)
        asym[f] = jnp.full(shape, a, dtype)
    return LimbPrior(
        mean=Skeleton(**mean),
        common_sd=Skeleton(**sd),
        asymmetry_sd=Skeleton(**asym),
        offset_mean_m=jnp.asarray(om, dtype),
        offset_sd_m=jnp.asarray(osd, dtype),
    )


# --------------------------------------------------------------------------------------------
# residuals and log posterior (pure, jit/vmap/grad)
# --------------------------------------------------------------------------------------------


def _bandpass(x: Array, kernel: Array) -> Array:
    return jnp.stack([jnp.convolve(x[:, i], kernel, mode="valid") for i in range(3)], axis=-1)


def _sensor_path(theta: Array, data: LimbData, prior: LimbPrior, model: LimbModel):
    sk, off = theta_to_skeleton(theta, prior, model)
    q = data.q_world_segment.astype(theta.dtype)
    fk = fk_displacement(
        sk,
        q,
        data.stance.astype(theta.dtype),
        contact_softness_m=model.contact_softness_m,  # pyright: ignore[reportArgumentType]
    )
    lever = quat_rotate(q[:, 0], jnp.broadcast_to(off, (q.shape[0], 3)))
    return fk.pelvis_m, fk.pelvis_m + lever


def _acc_residual(theta: Array, data: LimbData, prior: LimbPrior, model: LimbModel) -> Array:
    """Unweighted band-passed acceleration residual ``(T - 2 - K + 1, 3)`` (m/s²)."""
    _, pos = _sensor_path(theta, data, prior, model)
    dt = data.dt_s.astype(theta.dtype)
    a_pred = (pos[2:] - 2.0 * pos[1:-1] + pos[:-2]) / (dt * dt)
    a_meas = data.acc_world_m_s2[1:-1].astype(theta.dtype)
    k = data.kernel.astype(theta.dtype)
    return _bandpass(a_pred, k) - _bandpass(a_meas, k)


def _prior_residual(theta: Array, prior: LimbPrior, model: LimbModel) -> Array:
    sk, off = theta_to_skeleton(theta, prior, model)
    parts = []
    for f in model.segments:
        v = getattr(sk, f)
        mu = jnp.asarray(getattr(prior.mean, f), theta.dtype)
        sc = jnp.asarray(getattr(prior.common_sd, f), theta.dtype)
        if f in _PER_SIDE:
            se = jnp.asarray(getattr(prior.asymmetry_sd, f), theta.dtype)
            mean_sd = jnp.sqrt(sc[0] ** 2 + 0.5 * se[0] ** 2)
            parts.append(jnp.atleast_1d((0.5 * (v[0] + v[1]) - 0.5 * (mu[0] + mu[1])) / mean_sd))
            parts.append(jnp.atleast_1d((v[0] - v[1] - (mu[0] - mu[1])) / (jnp.sqrt(2.0) * se[0])))
        else:
            parts.append(jnp.atleast_1d((v - mu) / sc))
    if model.fit_offset:
        om = jnp.asarray(prior.offset_mean_m, theta.dtype)
        osd = jnp.asarray(prior.offset_sd_m, theta.dtype)
        parts.append((off - om) / osd)
    return jnp.concatenate(parts)


def limb_residuals(
    theta: Float[ArrayLike, " p"], data: LimbData, prior: LimbPrior, model: LimbModel
) -> Float[Array, " n"]:
    """Whitened residual vector whose half squared norm is the negative log posterior.

    Blocks, in order: the band-passed acceleration residuals of the pelvis unit
    ``(BP(D² p_sensor(θ)) − BP(a_measured)) / (σ √τ)`` (``σ = acc_noise_m_s2``,
    ``τ = acc_corr_samples``) flattened ``(n_acc·3,)`` if ``use_acceleration``; the
    known-distance residual ``(|Δp_xy(θ)| − D) / σ_D`` if ``data.has_distance``; the prior
    residuals (side mean and side difference of each fitted per-side segment, each fitted
    scalar, the lever arm).

    Args:
        theta: ``(p,)`` parameters in :func:`limb_parameter_names` order (m).
    """
    theta = jnp.asarray(theta)
    parts = []
    if model.use_acceleration:
        sig = jnp.asarray(model.acc_noise_m_s2, theta.dtype) * jnp.sqrt(
            jnp.asarray(model.acc_corr_samples, theta.dtype)
        )
        parts.append((_acc_residual(theta, data, prior, model) / sig).ravel())
    if data.has_distance:
        pel, _ = _sensor_path(theta, data, prior, model)
        d = pel[-1, :2] - pel[0, :2]
        dist = jnp.sqrt(jnp.sum(d * d))
        parts.append(
            jnp.atleast_1d(
                (dist - data.distance_m.astype(theta.dtype))
                / data.distance_sd_m.astype(theta.dtype)
            )
        )
    parts.append(_prior_residual(theta, prior, model))
    return jnp.concatenate(parts)


def _bounds(model: LimbModel, dtype) -> tuple[Array, Array]:
    rng = plausible_ranges_m()
    lo, hi = [], []
    for f in model.segments:
        n = 2 if f in _PER_SIDE else 1
        lo += [rng[f][0]] * n
        hi += [rng[f][1]] * n
    if model.fit_offset:
        lo += [-0.5] * 3
        hi += [0.5] * 3
    return jnp.asarray(lo, dtype), jnp.asarray(hi, dtype)


def limb_log_posterior(
    theta: Float[ArrayLike, " p"], data: LimbData, prior: LimbPrior, model: LimbModel
) -> Float[Array, ""]:
    """Log posterior (up to a constant): ``−½ ‖limb_residuals‖²``; ``−inf`` outside the
    plausible lengths of :func:`jaxmocap.plausible_ranges_m` (or a lever arm beyond 0.5 m)
    and where the residuals are not finite, so emcee never sees a NaN. Pure: ``jit``,
    ``vmap`` (over walkers) and ``grad`` (inside the support) apply.
    """
    theta = jnp.asarray(theta)
    lo, hi = _bounds(model, theta.dtype)
    inside = jnp.all((theta > lo) & (theta < hi))
    # evaluate at a safe point outside the support, so the gradient there is finite (zero)
    safe = jnp.where(inside, theta, jnp.clip(theta, lo, hi))
    r = limb_residuals(safe, data, prior, model)
    lp = -0.5 * jnp.sum(r * r)
    ok = inside & jnp.isfinite(lp)
    return jnp.where(ok, lp, -jnp.inf)


# --------------------------------------------------------------------------------------------
# MAP fit (optimistix)
# --------------------------------------------------------------------------------------------


# --------------------------------------------------------------------------------------------
# posterior (emcee)
# --------------------------------------------------------------------------------------------


# --------------------------------------------------------------------------------------------
# propagation to distances and stride lengths
# --------------------------------------------------------------------------------------------
