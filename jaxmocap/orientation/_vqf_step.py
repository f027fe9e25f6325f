"""A VQF-class orientation filter, one sample at a time: its config, state, ``init`` and the
per-sample update (decoupled inclination and heading, Kalman bias, rest and
magnetic-disturbance handling), written as pure JAX.

This is the reference of the other implementations (:mod:`._vqf_fast`, the batch-last cohort
scan; :mod:`._vqf_block`, corrections at block rate), which import it and are tested against
it; :mod:`._vqf` puts them together as the filter that :func:`~jaxmocap.orientation.run`
knows. The algebra they share is :mod:`._vqf_ops`.

The structure follows the method of Laidig & Seel (2023):

1. **Strapdown integration** of the bias-corrected gyroscope gives ``q_I_S``, the orientation of
   the sensor in an *almost inertial* frame ``I`` that only drifts slowly.
2. **Inclination**: the specific force is rotated into ``I`` and low-pass filtered there (a
   second-order Butterworth filter with time constant ``tau_acc``). In ``I`` the motion
   acceleration averages out while gravity stays fixed, so the filtered vector is a clean
   gravity direction. A rotation ``q_E6_I`` (no heading component) is updated every sample so
   that this direction is exactly vertical: ``q_6 = q_E6_I ⊗ q_I_S`` is the 6-axis estimate.
3. **Heading**: the magnetometer, rotated into the 6-axis world ``E6``, yields a heading
   disagreement; a first-order filter (``tau_mag``) drives the offset ``δ`` so that
   ``q_9 = R_z(δ) ⊗ q_6``. The magnetometer thus never changes the inclination.
4. **Gyroscope bias**: a 3-state Kalman filter. During motion, the inclination correction rate
   (how fast ``q_E6_I`` has to turn) measures the horizontal part of the world-frame bias
   drift, with the rotation matrix and the predicted drift low-pass filtered like the
   accelerometer; at **rest** (low-passed gyroscope and accelerometer inside thresholds for
   ``rest_min_t``) the low-passed gyroscope measures the bias directly and precisely.
5. **Magnetic disturbances**: the field's norm and dip angle in ``E6`` are compared with a
   reference; while they deviate, heading corrections stop (for at most
   ``mag_max_rejection_time``, then at a reduced gain); a new, steady field seen while turning is
   adopted as the new reference after ``mag_new_time``.

All gains, time constants and thresholds are traced leaves (differentiable where the maths is
smooth; thresholds only switch logic); the enabled features are static. Internally the bias
covariance is kept in (0.01 °/s)² for float32 conditioning. Unlike the reference C++ code every
step takes its own ``dt`` (filter coefficients are recomputed per sample), so irregular
sampling is handled.

Reference:
    D. Laidig, T. Seel, "VQF: Highly accurate IMU orientation estimation with bias estimation and
    magnetic disturbance rejection", Information Fusion 91, 187-204, 2023,
    doi:10.1016/j.inffus.2022.10.014.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import equinox as eqx
import jax.numpy as jnp
import numpy as np

from .._custom_types import Array, Bool, Float
from . import _vqf_ops as ops
from ._common import (
    FilterOut,
    ImuSample,
    back_rotate,
    quat_from_acc_mag,
    quat_rotate_fast,
    safe_atan2,
    wrap_pi,
)

__all__ = ["VqfConfig", "VqfState", "vqf_init", "sample_step", "zero_summary"]

_DEG = jnp.pi / 180.0
_SCALE = 100.0 / _DEG  # rad/s -> 0.01 °/s, the unit of the bias covariance


def _f(default):
    return eqx.field(default=default, converter=jnp.asarray)


class VqfConfig(eqx.Module):
    """Settings of the VQF-class filter (defaults are those of the paper).

    Attributes:
        tau_acc: s, time constant of the accelerometer low-pass in the almost-inertial frame.
        tau_mag: s, time constant of the heading correction.
        bias_sigma_init: °/s, initial bias standard deviation.
        bias_forgetting_time: s, time for the bias variance to grow back by (0.1 °/s)².
        bias_clip: °/s, bound on bias estimate and on bias innovations.
        bias_sigma_motion: °/s, steady bias uncertainty reached through motion updates.
        bias_vertical_forgetting: relative weight of the unobservable vertical bias component.
        bias_sigma_rest: °/s, steady bias uncertainty reached at rest.
        rest_min_t: s, time inside the thresholds before rest is declared.
        rest_filter_tau: s, low-pass time constant of the rest detector.
        rest_th_gyr: °/s, rest threshold on the gyroscope deviation from its low-pass.
        rest_th_acc: m/s², rest threshold on the accelerometer deviation from its low-pass.
        mag_current_tau: s, low-pass of the field norm and dip used for disturbance detection.
        mag_ref_tau: s, adaptation time of the accepted field reference.
        mag_norm_th: relative norm deviation that flags a disturbance.
        mag_dip_th: °, dip deviation that flags a disturbance.
        mag_new_time: s, steady new field (while turning) before it becomes the reference.
        mag_new_first_time: s, the same for the first reference.
        mag_new_min_gyr: °/s, minimum turn rate for the new-field timer to run.
        mag_min_undisturbed_time: s, agreement needed before a disturbance is cleared.
        mag_max_rejection_time: s, longest full rejection; afterwards the gain is reduced.
        mag_rejection_factor: gain divisor after the rejection time; also rejection-time
            recovery rate.
        use_mag, motion_bias, rest_bias, mag_rejection: static feature switches.
        correction_every: static int ``K >= 1``. With ``K = 1`` (default) every correction
            runs at every sample, as in the paper. With ``K > 1`` the gyroscope is still
            integrated at every sample, but the inclination, bias, rest and heading updates run
            once per block of ``K`` samples on the block's summary (its preintegrated rotation,
            the accelerometer and magnetometer means in the block-start frame, the
            within-block variances for the rest tests); see :mod:`._vqf_block`. The filter
            stays causal (a correction acts from the end of its block on). Choose ``K`` so
            that a block lasts 20-40 ms (4 at 100 Hz, 8 at 200-300 Hz): the low-pass time
            constants are ≥ 0.05 s, and a cohort runs several times faster.
    """

    tau_acc: Float[Array, ""] = _f(3.0)
    tau_mag: Float[Array, ""] = _f(9.0)
    bias_sigma_init: Float[Array, ""] = _f(0.5)
    bias_forgetting_time: Float[Array, ""] = _f(100.0)
    bias_clip: Float[Array, ""] = _f(2.0)
    bias_sigma_motion: Float[Array, ""] = _f(0.1)
    bias_vertical_forgetting: Float[Array, ""] = _f(1e-4)
    bias_sigma_rest: Float[Array, ""] = _f(0.03)
    rest_min_t: Float[Array, ""] = _f(1.5)
    rest_filter_tau: Float[Array, ""] = _f(0.5)
    rest_th_gyr: Float[Array, ""] = _f(2.0)
    rest_th_acc: Float[Array, ""] = _f(0.5)
    mag_current_tau: Float[Array, ""] = _f(0.05)
    mag_ref_tau: Float[Array, ""] = _f(20.0)
    mag_norm_th: Float[Array, ""] = _f(0.1)
    mag_dip_th: Float[Array, ""] = _f(10.0)
    mag_new_time: Float[Array, ""] = _f(20.0)
    mag_new_first_time: Float[Array, ""] = _f(5.0)
    mag_new_min_gyr: Float[Array, ""] = _f(20.0)
    mag_min_undisturbed_time: Float[Array, ""] = _f(0.5)
    mag_max_rejection_time: Float[Array, ""] = _f(60.0)
    mag_rejection_factor: Float[Array, ""] = _f(2.0)
    use_mag: bool = eqx.field(static=True, default=True)
    motion_bias: bool = eqx.field(static=True, default=True)
    rest_bias: bool = eqx.field(static=True, default=True)
    mag_rejection: bool = eqx.field(static=True, default=True)
    correction_every: int = eqx.field(static=True, default=1)

    def __check_init__(self):
        k = self.correction_every
        if not isinstance(k, (int, np.integer)) or isinstance(k, bool) or k < 1:
            raise ValueError(f"VqfConfig.correction_every: must be an int >= 1, got {k!r}")


# ---------------------------------------------------------------------------------------------
# second-order Butterworth low-pass with mean initialisation
# ---------------------------------------------------------------------------------------------


class LowPass(NamedTuple):
    """State of a vector low-pass: direct-form-II-transposed ``z`` ``(2, N, *B)``, and, until
    ``tau`` has elapsed, the running sum/count/time used to start it at the mean."""

    z: Float[Array, "..."]
    total: Float[Array, "..."]
    count: Float[Array, "..."]
    elapsed: Float[Array, "..."]
    ready: Bool[Array, "..."]


def _lp_new(n: int, dtype) -> LowPass:
    zero = jnp.zeros((), dtype)
    return LowPass(jnp.zeros((2, n), dtype), jnp.zeros((n,), dtype), zero, zero, jnp.array(False))


def _butter(tau: Array, dt: Array) -> tuple[Array, Array, Array, Array, Array]:
    """Coefficients ``b0, b1, b2, a1, a2`` of a 2nd-order Butterworth low-pass whose
    non-oscillating step-response part has time constant ``tau`` (cut-off ``√2/(2πτ)``);
    pass-through when ``tau < dt/2`` (cut-off beyond 90 % of Nyquist, unstable otherwise)."""
    through = tau < 0.5 * dt
    tau_s = jnp.where(through, dt, tau)  # keep the unused branch finite under grad
    c = jnp.tan(jnp.pi * (jnp.sqrt(2.0) / (2.0 * jnp.pi * tau_s)) * dt)
    d = c * c + jnp.sqrt(2.0) * c + 1.0
    b0 = c * c / d
    a1 = 2.0 * (c * c - 1.0) / d
    a2 = (1.0 - jnp.sqrt(2.0) * c + c * c) / d
    one, zero = jnp.ones_like(b0), jnp.zeros_like(b0)
    b0 = jnp.where(through, one, b0)
    b1 = jnp.where(through, zero, 2.0 * b0)
    b2 = jnp.where(through, zero, b0)
    return b0, b1, b2, jnp.where(through, zero, a1), jnp.where(through, zero, a2)


def _lp_step(lp: LowPass, x: Array, coeffs, tau: Array, dt: Array) -> tuple[LowPass, Array]:
    """:func:`._vqf_ops.lowpass_step` on a :class:`LowPass` (``x`` ``(N, *B)``)."""
    (z0, z1, total, count, elapsed, ready), y = ops.lowpass_step(
        lp.z[0], lp.z[1], lp.total, lp.count, lp.elapsed, lp.ready, x, coeffs, tau, dt
    )
    return LowPass(jnp.stack([z0, z1]), total, count, elapsed, ready), y


# ---------------------------------------------------------------------------------------------
# state
# ---------------------------------------------------------------------------------------------


class VqfState(NamedTuple):
    """The filter state (one sensor). Angles in rad, rates in rad/s, times in s."""

    q_gyr: Float[Array, "..."]  # q_I_S, strapdown integration
    q_acc: Float[Array, "..."]  # q_E6_I, inclination correction
    delta: Float[Array, "..."]  # heading offset E6 -> E
    acc_lp: LowPass  # specific force in I
    bias: Float[Array, "..."]
    bias_p: Float[Array, "..."]  # (0.01 °/s)²
    r_lp: LowPass  # R(q_6), 9 entries
    rb_lp: LowPass  # (R b)_xy
    rest: Bool[Array, "..."]
    rest_t: Float[Array, "..."]
    rest_gyr_lp: LowPass
    rest_acc_lp: LowPass
    rest_gyr_mean: Float[Array, "..."]  # latest output of rest_gyr_lp
    k_mag_init: Float[Array, "..."]
    mag_dist: Bool[Array, "..."]
    mag_ref_norm: Float[Array, "..."]
    mag_ref_dip: Float[Array, "..."]
    mag_undisturbed_t: Float[Array, "..."]
    mag_reject_t: Float[Array, "..."]
    mag_cand_norm: Float[Array, "..."]
    mag_cand_dip: Float[Array, "..."]
    mag_cand_t: Float[Array, "..."]
    mag_nd_lp: LowPass
    # the running block summary of VqfConfig(correction_every=K > 1) (see _vqf_block), else None
    block: Any = None


def zero_summary(like: Array, use_mag: bool) -> dict[str, Any]:
    """An empty block summary (``VqfState.block`` for ``correction_every > 1``, filled by
    :func:`._vqf_block.accumulate`) shaped like ``like`` (``()`` for one sequence, ``(B,)``)."""
    z = jnp.zeros_like(like)
    o = jnp.ones_like(like)
    out = {
        "dq": [o, z, z, z],
        "jac": [z] * 9,
        "a_loc": [z] * 3,
        "a_shift": [z] * 3,
        "a_s1": [z] * 3,
        "a_s2": z,
        "w_a": z,
        "g_shift": [z] * 3,
        "g_s1": [z] * 3,
        "g_s2": z,
        "t": z,
        "n": z,
    }
    if use_mag:
        out["m_loc"] = [z] * 3
        out["w_m"] = z
    return out


def vqf_init(config: VqfConfig, sample: ImuSample) -> VqfState:
    """State just before ``sample``, with tilt (and heading) already set from that sample.

    The strapdown part starts one gyroscope step back (``exp(−gyr·dt)``), so the first
    :func:`~jaxmocap.orientation.vqf_step` on the same sample lands on the measured attitude
    and starts the accelerometer and rest low-passes from it. From a sample with zero rate
    this is the reference implementation's start from the identity, with tilt and heading
    preset.
    """
    dtype = sample.acc.dtype
    z = jnp.zeros((), dtype)
    q_tilt = quat_from_acc_mag(sample.acc, None).astype(dtype)
    delta = z
    if config.use_mag:
        assert sample.mag is not None  # checked by run/step: use_mag needs a magnetometer
        m_w = quat_rotate_fast(q_tilt, sample.mag.astype(dtype))
        delta = safe_atan2(m_w[0], m_w[1])
    p0 = (jnp.asarray(config.bias_sigma_init, dtype) * 100.0) ** 2
    # q_gyr one gyroscope step back, so that step(sample) lands on the measured tilt
    one = jnp.zeros((4,), dtype).at[0].set(1.0)
    block = None
    if config.correction_every > 1:
        block = zero_summary(z, config.use_mag)
    return VqfState(
        q_gyr=back_rotate(one, sample),
        q_acc=q_tilt,
        delta=delta,
        acc_lp=_lp_new(3, dtype),
        bias=jnp.zeros((3,), dtype),
        bias_p=p0 * jnp.eye(3, dtype=dtype),
        r_lp=_lp_new(9, dtype),
        rb_lp=_lp_new(2, dtype),
        rest=jnp.array(False),
        rest_t=z,
        rest_gyr_lp=_lp_new(3, dtype),
        rest_acc_lp=_lp_new(3, dtype),
        rest_gyr_mean=jnp.zeros((3,), dtype),
        k_mag_init=jnp.ones((), dtype),
        mag_dist=jnp.array(True),
        mag_ref_norm=z,
        mag_ref_dip=z,
        mag_undisturbed_t=z,
        mag_reject_t=jnp.asarray(config.mag_max_rejection_time, dtype),
        mag_cand_norm=-jnp.ones((), dtype),
        mag_cand_dip=z,
        mag_cand_t=z,
        mag_nd_lp=_lp_new(2, dtype),
        block=block,
    )


# ---------------------------------------------------------------------------------------------
# step
# ---------------------------------------------------------------------------------------------


def _gain(tau: Array, dt: Array) -> Array:
    """First-order filter gain ``1 − exp(−dt/τ)`` (1 for ``τ = 0``, 0 for ``τ < 0``)."""
    pos = tau > 0
    k = 1.0 - jnp.exp(-dt / jnp.where(pos, tau, 1.0))
    return jnp.where(pos, k, jnp.where(tau == 0, 1.0, 0.0))


def _vqf_consts(config: VqfConfig, dt: Array, dtype) -> dict[str, Array]:
    """Everything the update derives from the config and ``dt`` alone (filter coefficients,
    gains, thresholds in internal units), shaped like ``dt``. Split from the update so that a
    cohort run computes it once per time step (or once per run), outside the scan body."""
    c = config
    dt = jnp.asarray(dt, dtype)
    cast = lambda v: jnp.broadcast_to(jnp.asarray(v, dtype), dt.shape)  # noqa: E731
    k: dict[str, Any] = {
        "bias_clip": cast(c.bias_clip) * _DEG,
        "tau_acc": cast(c.tau_acc),
        "tau_rest": cast(c.rest_filter_tau),
        "rest_th_gyr2": (cast(c.rest_th_gyr) * _DEG) ** 2,
        "rest_th_acc2": cast(c.rest_th_acc) ** 2,
        "rest_min_t": cast(c.rest_min_t),
    }
    k["co_acc"] = _butter(k["tau_acc"], dt)
    k["co_rest"] = _butter(k["tau_rest"], dt)
    # noise model, in (0.01 °/s)² (the paper's parametrisation by steady-state sigmas)
    k["p0"] = (cast(c.bias_sigma_init) * 100.0) ** 2
    v = (0.1 * 100.0) ** 2 * dt / cast(c.bias_forgetting_time)
    p_motion = (cast(c.bias_sigma_motion) * 100.0) ** 2
    w_motion = p_motion**2 / v + p_motion
    k["v"] = v
    k["w_motion"] = w_motion
    k["w_vert"] = w_motion / jnp.maximum(cast(c.bias_vertical_forgetting), 1e-10)
    p_rest = (cast(c.bias_sigma_rest) * 100.0) ** 2
    k["w_rest"] = p_rest**2 / v + p_rest
    if c.use_mag:
        k["tau_mag"] = cast(c.tau_mag)
        k["k_mag"] = _gain(k["tau_mag"], dt)
        if c.mag_rejection:
            tau_cur = cast(c.mag_current_tau)
            k["tau_cur"] = tau_cur
            k["co_cur"] = _butter(tau_cur, dt)
            k["k_ref"] = _gain(cast(c.mag_ref_tau), dt)
            k["norm_th"] = cast(c.mag_norm_th)
            k["dip_th"] = cast(c.mag_dip_th) * _DEG
            k["min_undisturbed_t"] = cast(c.mag_min_undisturbed_time)
            k["new_min_gyr"] = cast(c.mag_new_min_gyr) * _DEG
            k["new_time"] = cast(c.mag_new_time)
            k["new_first_time"] = cast(c.mag_new_first_time)
            k["max_rejection_time"] = cast(c.mag_max_rejection_time)
            k["rejection_factor"] = cast(c.mag_rejection_factor)
    return k


def sample_step(config: VqfConfig, s: VqfState, sample: ImuSample) -> tuple[VqfState, FilterOut]:
    """:func:`~jaxmocap.orientation.vqf_step` for ``correction_every = 1``: gyroscope
    prediction, inclination correction, bias update, heading update, every sample.

    One sample: ``acc (3,)``, state as from :func:`vqf_init` (batch with ``vmap``).
    """
    if config.correction_every > 1:
        raise ValueError(
            "sample_step runs VqfConfig.correction_every = 1; for block-rate corrections "
            f"(correction_every = {config.correction_every}) use vqf_step"
        )
    if s.block is not None:
        raise ValueError(
            "VqfConfig.correction_every = 1, but the state carries a block summary: it was "
            "made by vqf_init with correction_every > 1; use the same config for both"
        )
    dtype = s.q_gyr.dtype
    return _vqf_update(config, _vqf_consts(config, sample.dt, dtype), s, sample)


def _vqf_update(
    config: VqfConfig, kc: dict[str, Array], s: VqfState, sample: ImuSample
) -> tuple[VqfState, FilterOut]:
    """:func:`sample_step` given the constants ``kc`` of :func:`_vqf_consts` (leaves shaped like
    ``dt``). One sample. The ``batched`` update of the filter's definition (``_vqf.VQF``,
    ``vmap``-ed over a batch by ``_run._scan_prepared``, with ``kc`` shared when all sequences
    have the same intervals); :func:`run_batched` itself runs
    :func:`._vqf_fast.vqf_scan_batch_last`, which repeats these operations on a batch-last
    state and is tested against this function."""
    c = config
    dtype = s.q_gyr.dtype
    acc, gyr, dt = sample.acc.astype(dtype), sample.gyr.astype(dtype), sample.dt.astype(dtype)
    bias_clip = kc["bias_clip"]
    use_rest = c.rest_bias or (c.use_mag and c.mag_rejection)
    tau_acc, tau_rest = kc["tau_acc"], kc["tau_rest"]
    co_acc, co_rest = kc["co_acc"], kc["co_rest"]

    # --- rest detection, gyroscope part ------------------------------------------------------
    rest, rest_t = s.rest, s.rest_t
    rest_gyr_lp, rest_gyr_mean = s.rest_gyr_lp, s.rest_gyr_mean
    if use_rest:
        rest_gyr_lp, rest_gyr_mean = _lp_step(s.rest_gyr_lp, gyr, co_rest, tau_rest, dt)
        dev = gyr - rest_gyr_mean
        g_abs = jnp.abs(rest_gyr_mean)
        moving = (ops.dot(dev, dev) >= kc["rest_th_gyr2"]) | (
            jnp.maximum(g_abs[0], jnp.maximum(g_abs[1], g_abs[2])) > bias_clip
        )
        rest_t = jnp.where(moving, 0.0, rest_t)
        rest = rest & ~moving

    # --- gyroscope strapdown integration in I --------------------------------------------
    q_gyr = ops.qnormalize(ops.qmul(s.q_gyr, ops.qexp((gyr - s.bias) * ops.lead(dt, gyr))))

    # --- inclination correction ------------------------------------------------------------
    acc_ok = (acc[0] != 0.0) | (acc[1] != 0.0) | (acc[2] != 0.0)  # all-zero: no information
    rest_acc_lp = s.rest_acc_lp
    if c.rest_bias:
        rest_acc_lp_new, acc_mean = _lp_step(s.rest_acc_lp, acc, co_rest, tau_rest, dt)
        dev = acc - acc_mean
        quiet = ops.dot(dev, dev) < kc["rest_th_acc2"]
        rest_t_new = jnp.where(quiet, rest_t + dt, 0.0)
        rest_new = jnp.where(quiet, rest | (rest_t_new >= kc["rest_min_t"]), False)
        rest_acc_lp = ops.select(acc_ok, rest_acc_lp_new, s.rest_acc_lp)
        rest_t = jnp.where(acc_ok, rest_t_new, rest_t)
        rest = jnp.where(acc_ok, rest_new, rest)

    acc_lp_new, a_i = _lp_step(s.acc_lp, ops.qrot(q_gyr, acc), co_acc, tau_acc, dt)
    a_e = ops.unit(ops.qrot(s.q_acc, a_i))
    q_acc_new = ops.qnormalize(ops.qmul(ops.inclination_correction(a_e), s.q_acc))
    q_acc = ops.select(acc_ok, q_acc_new, s.q_acc)
    acc_lp = ops.select(acc_ok, acc_lp_new, s.acc_lp)

    # --- gyroscope bias (Kalman filter) ----------------------------------------------------
    bias, bias_p, r_lp, rb_lp = s.bias, s.bias_p, s.r_lp, s.rb_lp
    if c.motion_bias or c.rest_bias:
        rot = ops.qmat(ops.qmul(q_acc, q_gyr))
        r_lp_new, r_f = _lp_step(s.r_lp, rot.reshape((9, *rot.shape[2:])), co_acc, tau_acc, dt)
        rb_lp_new, rb_f = _lp_step(s.rb_lp, ops.matvec(rot, bias)[:2], co_acc, tau_acc, dt)
        r_f = r_f.reshape(rot.shape)

        p0, v = kc["p0"], kc["v"]
        # dt may be shared by a batch (shape ()): the weights take the batch shape of the state
        w_motion, w_vert, w_rest = (
            jnp.broadcast_to(kc[n], rest.shape) for n in ("w_motion", "w_vert", "w_rest")
        )

        # measurement: the inclination-correction rate in E6 plus the predicted bias drift,
        # modelled as the low-passed rotation times the bias
        zero = jnp.zeros_like(a_e[0])
        corr = jnp.stack([-a_e[1] / dt + rb_f[0], a_e[0] / dt + rb_f[1], zero])
        e_motion = corr - ops.matvec(r_f, bias)
        e_rest = rest_gyr_mean - bias
        at_rest = rest if c.rest_bias else jnp.zeros_like(rest)
        eye = jnp.broadcast_to(
            jnp.eye(3, dtype=dtype).reshape((3, 3) + (1,) * (r_f.ndim - 2)), r_f.shape
        )
        h = ops.select(at_rest, eye, r_f)
        e = ops.select(at_rest, e_rest, e_motion)
        w = ops.select(
            at_rest, jnp.stack([w_rest, w_rest, w_rest]), jnp.stack([w_motion, w_motion, w_vert])
        )
        update = at_rest | c.motion_bias

        grow = jnp.stack([jnp.where(s.bias_p[i, i] < p0, v, 0.0) for i in range(3)])
        p = s.bias_p + eye * grow[:, None]  # P += V on the diagonal, up to p0
        clip = ops.lead(bias_clip, e)
        e = jnp.clip(e, -clip, clip) * _SCALE
        hp = ops.matmul(h, p)
        s_mat = ops.matmul(hp, jnp.swapaxes(h, 0, 1)) + eye * w[:, None]
        k_t = ops.matmul(ops.inv_sym3(s_mat), hp)  # Kᵀ = S⁻¹ H P  (S, P symmetric)
        k = jnp.swapaxes(k_t, 0, 1)
        bias_upd = jnp.clip(bias + ops.matvec(k, e) / _SCALE, -clip, clip)
        p_upd = p - ops.matmul(k, hp)
        bias_new = ops.select(update, bias_upd, bias)
        p_new = ops.select(update, p_upd, p)

        bias = ops.select(acc_ok, bias_new, bias)
        bias_p = ops.select(acc_ok, p_new, s.bias_p)
        r_lp = ops.select(acc_ok, r_lp_new, s.r_lp)
        rb_lp = ops.select(acc_ok, rb_lp_new, s.rb_lp)

    q6 = ops.qmul(q_acc, q_gyr)

    # --- heading (magnetometer) ------------------------------------------------------------
    delta, k_mag_init = s.delta, s.k_mag_init
    mag_state = (
        s.mag_dist,
        s.mag_ref_norm,
        s.mag_ref_dip,
        s.mag_undisturbed_t,
        s.mag_reject_t,
        s.mag_cand_norm,
        s.mag_cand_dip,
        s.mag_cand_t,
        s.mag_nd_lp,
    )
    if c.use_mag:
        assert sample.mag is not None  # checked by run/step: use_mag needs a magnetometer
        mag = sample.mag.astype(dtype)
        mag_ok = (mag[0] != 0.0) | (mag[1] != 0.0) | (mag[2] != 0.0)
        m_e = ops.qrot(q6, mag)
        new_mag_state = mag_state
        k = kc["k_mag"]
        if c.mag_rejection:
            new_mag_state, k = _mag_disturbance(kc, mag_state, m_e, rest_gyr_mean, k, dt)
        dis = wrap_pi(safe_atan2(m_e[0], m_e[1]) - delta)
        # fast start: the gain is at least 1/N for the first samples, until tau_mag has passed
        k = jnp.where(k_mag_init != 0.0, jnp.maximum(k, k_mag_init), k)
        k_next = k_mag_init / (k_mag_init + 1.0)
        k_next = jnp.where(k_next * kc["tau_mag"] < dt, 0.0, k_next)
        k_mag_init = jnp.where(mag_ok & (k_mag_init != 0.0), k_next, k_mag_init)
        delta = jnp.where(mag_ok, wrap_pi(delta + k * dis), delta)
        mag_state = tuple(ops.select(mag_ok, n, o) for n, o in zip(new_mag_state, mag_state))
        q_out = ops.qmul(jnp.stack(ops.qz(delta)), q6)
    else:
        q_out = q6

    new = VqfState(
        q_gyr=q_gyr,
        q_acc=q_acc,
        delta=delta,
        acc_lp=acc_lp,
        bias=bias,
        bias_p=bias_p,
        r_lp=r_lp,
        rb_lp=rb_lp,
        rest=rest,
        rest_t=rest_t,
        rest_gyr_lp=rest_gyr_lp,
        rest_acc_lp=rest_acc_lp,
        rest_gyr_mean=rest_gyr_mean,
        k_mag_init=k_mag_init,
        mag_dist=mag_state[0],
        mag_ref_norm=mag_state[1],
        mag_ref_dip=mag_state[2],
        mag_undisturbed_t=mag_state[3],
        mag_reject_t=mag_state[4],
        mag_cand_norm=mag_state[5],
        mag_cand_dip=mag_state[6],
        mag_cand_t=mag_state[7],
        mag_nd_lp=mag_state[8],
    )
    out = FilterOut(
        q_world_sensor=ops.canonical(q_out),
        bias_rad_s=bias,
        rest=rest,
        mag_disturbed=mag_state[0] if c.use_mag else jnp.zeros_like(rest),
    )
    return new, out


def _mag_disturbance(
    kc: dict[str, Array],
    st,
    m_e: Array,
    gyr_lp: Array,
    k: Array,
    dt: Array,
    *,
    lp_step=None,
    arcsin=jnp.arcsin,
    pack=jnp.stack,
):
    """Norm/dip disturbance detection, new-field acceptance and the resulting heading gain.

    One definition for both layouts: the one-sample update calls it with its defaults (arrays,
    XLA's ``arcsin``, the :class:`LowPass` step); the batch-last scan of :mod:`._vqf_fast`
    passes its own low-pass step on component lists, the polynomial ``arcsin`` and ``list``.
    """
    lp_step = _lp_step if lp_step is None else lp_step
    dist, ref_n, ref_d, und_t, rej_t, cand_n, cand_d, cand_t, nd_lp = st
    norm = ops.norm(m_e)
    dip = -arcsin(jnp.clip(m_e[2] / jnp.where(norm > 0, norm, 1.0), -1.0 + 1e-7, 1.0 - 1e-7))
    nd = pack([norm, dip])
    tau_cur = kc["tau_cur"]
    nd_lp_new, nd_f = lp_step(nd_lp, nd, kc["co_cur"], tau_cur, dt)
    use_lp = tau_cur > 0
    nd = ops.select(use_lp, nd_f, nd)
    nd_lp = ops.select(use_lp, nd_lp_new, nd_lp)
    turning = ops.norm(gyr_lp) >= kc["new_min_gyr"]
    (dist, ref_n, ref_d, und_t, rej_t, cand_n, cand_d, cand_t), k = _mag_reference(
        kc, nd[0], nd[1], turning, (dist, ref_n, ref_d, und_t, rej_t, cand_n, cand_d, cand_t), k, dt
    )
    return (dist, ref_n, ref_d, und_t, rej_t, cand_n, cand_d, cand_t, nd_lp), k


def _mag_reference(kc: dict[str, Array], n, d, turning, st, k, dt):
    """The layout-free part of :func:`_mag_disturbance` (also used by the batch-last scan):
    from the filtered field norm ``n`` and dip ``d`` and whether the sensor is ``turning``,
    update the accepted reference, the candidate field and the rejection timers, and scale the
    heading gain ``k``. Elementwise, so any common shape of the arguments works."""
    dist, ref_n, ref_d, und_t, rej_t, cand_n, cand_d, cand_t = st
    k_ref = kc["k_ref"]
    norm_th, dip_th = kc["norm_th"], kc["dip_th"]

    # agreement with the accepted reference
    agree = (jnp.abs(n - ref_n) < norm_th * ref_n) & (jnp.abs(d - ref_d) < dip_th)
    und_t = jnp.where(agree, und_t + dt, 0.0)
    settled = agree & (und_t >= kc["min_undisturbed_t"])
    dist = jnp.where(agree, jnp.where(settled, False, dist), True)
    ref_n = jnp.where(settled, ref_n + k_ref * (n - ref_n), ref_n)
    ref_d = jnp.where(settled, ref_d + k_ref * (d - ref_d), ref_d)

    # a new steady field, seen while turning, becomes the reference
    same = (jnp.abs(n - cand_n) < norm_th * cand_n) & (jnp.abs(d - cand_d) < dip_th)
    cand_t = jnp.where(same, cand_t + jnp.where(turning, dt, 0.0), 0.0)
    cand_n = jnp.where(same, cand_n + k_ref * (n - cand_n), n)
    cand_d = jnp.where(same, cand_d + k_ref * (d - cand_d), d)
    adopt = (
        same
        & dist
        & ((cand_t >= kc["new_time"]) | ((ref_n == 0.0) & (cand_t >= kc["new_first_time"])))
    )
    ref_n = jnp.where(adopt, cand_n, ref_n)
    ref_d = jnp.where(adopt, cand_d, ref_d)
    dist = jnp.where(adopt, False, dist)
    und_t = jnp.where(adopt, kc["min_undisturbed_t"], und_t)

    # rejection: no heading correction while disturbed (for a limited time), then reduced gain
    reject_full = dist & (rej_t <= kc["max_rejection_time"])
    factor = kc["rejection_factor"]
    k = jnp.where(dist, jnp.where(reject_full, 0.0, k / factor), k)
    rej_t = jnp.where(
        dist, jnp.where(reject_full, rej_t + dt, rej_t), jnp.maximum(rej_t - factor * dt, 0.0)
    )
    return (dist, ref_n, ref_d, und_t, rej_t, cand_n, cand_d, cand_t), k
