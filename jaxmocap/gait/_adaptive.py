"""Pace-adaptive stance detection: a threshold and windows fitted from the recording itself.

A fixed SHOE threshold (Skog et al. 2010, doi:10.1109/TBME.2010.2060723) is tuned on walking:
at fast pace the foot-flat phase shrinks to ~50-100 ms and the statistic's minimum in it rises
by one or two decades (the foot never comes to rest), so the fixed threshold misses steps and the
fixed minimum stance duration removes what it finds. Wagstaff, Peretroukhin and Kelly (IEEE
Sensors J. 20(2), 2020, arXiv:1910.00529; and "Improving foot-mounted inertial navigation
through real-time motion classification", IPIN 2017) show that the threshold has to follow the
motion. Here everything is derived from the recording, per foot:

1. **Stride period** ``P`` from the autocorrelation of the gyroscope norm (the foot's angular
   rate is large in swing and small in stance, once per stride of that foot).
2. **Threshold** from the bimodality of ``log T`` (``T`` the SHOE statistic): Otsu's split of
   the recording's own values into a stance and a swing class; the threshold is placed a fixed
   fraction of the way from the stance class mean to the split (in log units), and clipped to a
   range around the fixed default.
3. **One stance per stride**: where the threshold found no stance within ``±P/2`` of a sample
   and the statistic has its minimum over that window there, the samples around it within a
   factor ``exp(margin)`` of that minimum are stance (the per-step local minimum; it is what
   a zero-velocity update per step needs in running).
4. **Pace-adapted durations**: swings shorter than ``min_swing_frac · P`` are filled and
   threshold stances shorter than ``min_stance_frac · P`` removed (windows scale with pace).

Numeric parts are pure JAX; the period and the threshold are traced values (no recompilation per
recording), the windows that depend on them use sparse-table running minima with traced widths.
:func:`adaptive_stance_probability` is the soft, differentiable counterpart.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._custom_types import Array, ArrayLike, Bool, Float
from ._stance import ShoeConfig, _check_series, shoe_statistic

__all__ = [
    "AdaptiveStanceConfig",
    "AdaptiveStanceFit",
    "adaptive_stance",
    "adaptive_stance_fit",
    "adaptive_stance_probability",
    "otsu_split",
    "stride_period",
]


class AdaptiveStanceConfig(eqx.Module):
    """Parameters of :func:`adaptive_stance` (one set for slow walking to running).

    Attributes:
        shoe: the SHOE statistic's window and noise levels (its ``threshold``, durations and
            ``step_window_s`` are not used here).
        min_period_s, max_period_s: search range of the stride period (s; static). One foot's
            stride lasts ~0.6 s in sprinting to ~1.6 s in slow walking.
        threshold_frac: where the threshold sits between the stance class mean (0) and the
            Otsu split (1) of ``log T``, in log units.
        threshold_min, threshold_max: clip range of the fitted threshold (SHOE units; the fixed
            default is 50).
        margin: samples within ``exp(margin)`` of a per-stride minimum of ``T`` are stance (log
            units; ``log 4``: the statistic grows about quadratically with the angular rate, so
            the rate is within a factor ~2 of its minimum).
        min_swing_frac, min_stance_frac: shortest swing and threshold stance, as fractions of
            the stride period.
        min_strength: below this autocorrelation (at the period, of the zero-lag value) the
            recording is not periodic (standing, shuffling): no per-stride minima are added.
    """

    shoe: ShoeConfig = ShoeConfig()
    min_period_s: float = eqx.field(static=True, default=0.45)
    max_period_s: float = eqx.field(static=True, default=2.5)
    threshold_frac: Float[Array, ""] | float = 0.5
    threshold_min: Float[Array, ""] | float = 30.0
    threshold_max: Float[Array, ""] | float = 500.0
    margin: Float[Array, ""] | float = float(np.log(4.0))
    min_swing_frac: Float[Array, ""] | float = 0.2
    min_stance_frac: Float[Array, ""] | float = 0.04
    min_strength: Float[Array, ""] | float = 0.15

    def __check_init__(self):
        if not (0 < self.min_period_s < self.max_period_s):
            raise ValueError(
                "AdaptiveStanceConfig: need 0 < min_period_s < max_period_s, got "
                f"{self.min_period_s} and {self.max_period_s}"
            )


class AdaptiveStanceFit(eqx.Module):
    """What :func:`adaptive_stance_fit` found in one recording (leading dims = batch).

    Attributes:
        stance: ``(..., T)`` bool stance mask.
        period_s: ``(...)`` stride period of this foot (s).
        strength: ``(...)`` autocorrelation at the period over the zero-lag value (0..1).
        threshold: ``(...)`` the fitted SHOE threshold (dimensionless).
        log_stat: ``(..., T)`` ``log T`` of the SHOE statistic.
    """

    stance: Bool[Array, "*batch time"]
    period_s: Float[Array, "*batch"]
    strength: Float[Array, "*batch"]
    threshold: Float[Array, "*batch"]
    log_stat: Float[Array, "*batch time"]


# --------------------------------------------------------------------------------------------
# building blocks (one series, last axis = time)
# --------------------------------------------------------------------------------------------


def _running(x: Array, half: Array, max_half: int, op, ident) -> Array:
    """``op`` over ``x[i-half : i+half+1]`` at each ``i`` for a traced ``0 <= half <= max_half``.

    A sparse table (levels of power-of-two windows) answers any window with two overlapping
    look-ups, so the width can be a traced value (the stride period) at ``O(T log W)`` cost.
    """
    t = x.shape[-1]
    xp = jnp.pad(x, (max_half, max_half), constant_values=ident)
    n_levels = max(1, (2 * max_half + 1).bit_length())
    levels = [xp]
    for k in range(1, n_levels):
        s = 1 << (k - 1)
        prev = levels[-1]
        shifted = jnp.concatenate([prev[s:], jnp.full((s,), ident, dtype=prev.dtype)])
        levels.append(op(prev, shifted))
    table = jnp.stack(levels)
    half = jnp.clip(jnp.asarray(half, dtype=jnp.int32), 0, max_half)
    n = 2 * half + 1
    k = jnp.sum(n >= 2 ** jnp.arange(n_levels)) - 1  # floor(log2 n), exactly
    i = jnp.arange(t) + max_half
    return op(table[k, i - half], table[k, i + half - (1 << k) + 1])


def _run_min(x, half, max_half):
    return _running(x, half, max_half, jnp.minimum, jnp.inf)


def _run_max_bool(m, half, max_half):
    return _running(m.astype(jnp.int8), half, max_half, jnp.maximum, 0) > 0


def _run_min_bool(m, half, max_half):
    # outside the recording counts as True (no erosion from the ends)
    return _running(m.astype(jnp.int8), half, max_half, jnp.minimum, 1) > 0


def stride_period(
    gyr: ArrayLike,
    sampling_rate_hz: float,
    min_period_s: float = 0.45,
    max_period_s: float = 2.5,
    valid: ArrayLike | None = None,
) -> tuple[Float[Array, "*batch"], Float[Array, "*batch"]]:
    """Stride period of one foot from the autocorrelation of its gyroscope norm.

    Args:
        gyr: ``(..., T, 3)`` angular rate (rad/s, any frame).
        sampling_rate_hz: sampling rate (Hz; static).
        min_period_s, max_period_s: lag range searched (s; static).
        valid: ``(T,)`` bool, the samples that exist (default all): padding at the end of a
            bucketed trial is left out of the mean and contributes zero to the correlation.

    Returns:
        ``(period_s, strength)``, each ``(...)``: the lag of the largest autocorrelation in the
        range (parabolic sub-sample refinement), and that autocorrelation over the zero-lag
        value (near 1 for a regular walk, near 0 without periodic motion).
    """
    gyr = jnp.asarray(gyr)
    _check_series(gyr, "gyr")
    _check_rate(sampling_rate_hz)
    t = gyr.shape[-2]
    lo = max(1, int(np.floor(min_period_s * sampling_rate_hz)))
    hi = int(np.ceil(max_period_s * sampling_rate_hz))
    if t < 2 * lo + 3:
        raise ValueError(
            f"gyr: need at least {2 * lo + 3} samples (two strides of min_period_s="
            f"{min_period_s} s at {sampling_rate_hz} Hz), got {t}"
        )
    hi = min(hi, t - 2)
    w = jnp.sqrt(jnp.sum(gyr * gyr, axis=-1) + jnp.finfo(gyr.dtype).tiny)
    if valid is None:
        w = w - jnp.mean(w, axis=-1, keepdims=True)
    else:
        v = jnp.broadcast_to(jnp.asarray(valid, dtype=bool), w.shape)
        n_v = jnp.maximum(jnp.sum(v, axis=-1, keepdims=True), 1)
        mean = jnp.sum(jnp.where(v, w, 0.0), axis=-1, keepdims=True) / n_v
        w = jnp.where(v, w - mean, 0.0)
    nfft = int(2 ** np.ceil(np.log2(2 * t)))
    f = jnp.fft.rfft(w, nfft, axis=-1)
    ac = jnp.fft.irfft(f * jnp.conj(f), nfft, axis=-1)[..., :t]
    ac0 = jnp.maximum(ac[..., 0], jnp.finfo(gyr.dtype).tiny)
    seg = ac[..., lo : hi + 1]
    k = jnp.argmax(seg, axis=-1)
    peak = jnp.take_along_axis(seg, k[..., None], -1)[..., 0]
    left = jnp.take_along_axis(seg, jnp.maximum(k - 1, 0)[..., None], -1)[..., 0]
    right = jnp.take_along_axis(seg, jnp.minimum(k + 1, hi - lo)[..., None], -1)[..., 0]
    den = left - 2.0 * peak + right
    # parabolic vertex; where the peak is at the range edge or flat, no refinement
    safe = jnp.where(jnp.abs(den) > 0, den, 1.0)
    delta = jnp.where(jnp.abs(den) > 0, 0.5 * (left - right) / safe, 0.0)
    delta = jnp.clip(delta, -0.5, 0.5)
    period = (lo + k + delta) / sampling_rate_hz
    return period.astype(gyr.dtype), (peak / ac0).astype(gyr.dtype)


def otsu_split(x: ArrayLike, valid: ArrayLike | None = None) -> Float[Array, "*batch 3"]:
    """Otsu's two-class split of the values along the last axis (no histogram: sorted sums).

    Returns ``(..., 3)``: ``[split, lower class mean, upper class mean]``; the split maximises
    the between-class variance ``w0 w1 (μ0 − μ1)²`` (Otsu, IEEE TSMC 9(1), 1979,
    doi:10.1109/TSMC.1979.4310076) and lies halfway between the two neighbouring sorted values.
    ``valid`` (``(..., T)`` bool, default all) leaves values out (they sort last, weight 0).
    """
    x = jnp.asarray(x)
    n = x.shape[-1]
    if n < 2:
        raise ValueError(f"otsu_split needs at least 2 values along the last axis, got {n}")
    v = jnp.ones(x.shape, bool) if valid is None else jnp.broadcast_to(valid, x.shape)
    big = jnp.max(jnp.where(v, x, -jnp.inf), axis=-1, keepdims=True)
    order = jnp.argsort(jnp.where(v, x, jnp.inf), axis=-1)
    s = jnp.take_along_axis(jnp.where(v, x, big), order, -1)
    w = jnp.take_along_axis(v, order, -1).astype(x.dtype)
    c = jnp.cumsum(s * w, axis=-1)
    k = jnp.cumsum(w, axis=-1)[..., :-1]
    n_v = jnp.sum(w, axis=-1, keepdims=True)
    tot = c[..., -1:]
    mu0 = c[..., :-1] / jnp.maximum(k, 1.0)
    mu1 = (tot - c[..., :-1]) / jnp.maximum(n_v - k, 1.0)
    between = jnp.where((k >= 1) & (k < n_v), k * (n_v - k) * (mu0 - mu1) ** 2, -1.0)
    i = jnp.argmax(between, axis=-1)[..., None]
    split = 0.5 * (jnp.take_along_axis(s, i, -1) + jnp.take_along_axis(s, i + 1, -1))
    return jnp.concatenate(
        [split, jnp.take_along_axis(mu0, i, -1), jnp.take_along_axis(mu1, i, -1)], -1
    )


def _check_rate(sampling_rate_hz) -> None:
    if not np.isfinite(sampling_rate_hz) or sampling_rate_hz <= 0:
        raise ValueError(f"sampling_rate_hz must be positive, got {sampling_rate_hz}")


def _check_inputs(acc, gyr, sampling_rate_hz, config):
    _check_series(acc, "acc")
    _check_series(gyr, "gyr")
    if acc.shape != gyr.shape:
        raise ValueError(f"acc and gyr must have the same shape, got {acc.shape} and {gyr.shape}")
    _check_rate(sampling_rate_hz)
    need = 2 * int(np.ceil(config.max_period_s * sampling_rate_hz))
    if acc.shape[-2] < need:
        raise ValueError(
            f"acc/gyr: need at least {need} samples (two strides of max_period_s="
            f"{config.max_period_s} s at {sampling_rate_hz} Hz), got {acc.shape[-2]}"
        )


def _log_threshold(log_stat: Array, config: AdaptiveStanceConfig, valid=None) -> Array:
    split, mu0, _ = jnp.moveaxis(otsu_split(log_stat, valid), -1, 0)
    frac = jnp.asarray(config.threshold_frac, dtype=log_stat.dtype)
    lg = mu0 + frac * (split - mu0)
    lo = jnp.log(jnp.asarray(config.threshold_min, dtype=log_stat.dtype))
    hi = jnp.log(jnp.asarray(config.threshold_max, dtype=log_stat.dtype))
    return jnp.clip(lg, lo, hi)


def _one_foot(log_stat, period_s, strength, log_gamma, sampling_rate_hz, config, valid=None):
    """Hard stance of one ``(T,)`` series given its fitted period and threshold.

    ``valid`` (``(T,)`` bool or ``None``): padding at the end counts as beyond the series'
    end, as in an unpadded series (erosions see it as stance, dilations as swing), so the
    valid samples' stance does not depend on how much padding follows; padding is ``False``.
    """
    max_half = int(np.ceil(config.max_period_s * sampling_rate_hz / 2))
    if valid is None:
        erode, dilate = _run_min_bool, _run_max_bool
    else:

        def erode(m, h, mh):
            return _run_min_bool(m | ~valid, h, mh) & valid

        def dilate(m, h, mh):
            return _run_max_bool(m & valid, h, mh) & valid

    p = period_s * sampling_rate_hz  # samples per stride
    h_step = jnp.round(0.5 * p).astype(jnp.int32)
    h_swing = jnp.round(0.5 * config.min_swing_frac * p).astype(jnp.int32)
    h_stance = jnp.round(0.5 * config.min_stance_frac * p).astype(jnp.int32)
    raw = log_stat < log_gamma
    # opening (remove short stances), then closing (fill short swings)
    raw = dilate(erode(raw, h_stance, max_half), h_stance, max_half)
    raw = erode(dilate(raw, h_swing, max_half), h_swing, max_half)
    local_min = _run_min(log_stat, h_step, max_half)
    at_min = log_stat <= local_min
    far = ~dilate(raw, h_step, max_half)
    seeds = at_min & far & (strength >= config.min_strength)
    # value of the nearest seed's minimum (inf where none within a quarter stride)
    h_grow = jnp.round(0.25 * p).astype(jnp.int32)
    seed_val = _run_min(jnp.where(seeds, log_stat, jnp.inf), h_grow, max_half)
    margin = jnp.asarray(config.margin, dtype=log_stat.dtype)
    grown = jnp.isfinite(seed_val) & (log_stat <= seed_val + margin)
    st = raw | grown
    # fill short swings once more (a grown stance split by a bump of the statistic)
    return erode(dilate(st, h_swing, max_half), h_swing, max_half)


def _prepare(acc, gyr, sampling_rate_hz, config, valid):
    acc = jnp.asarray(acc)
    gyr = jnp.asarray(gyr, dtype=acc.dtype)
    _check_inputs(acc, gyr, sampling_rate_hz, config)
    if valid is not None:
        valid = jnp.asarray(valid)
        if valid.shape != acc.shape[-2:-1]:
            raise ValueError(f"valid must have shape ({acc.shape[-2]},), got {valid.shape}")
    stat = shoe_statistic(acc, gyr, sampling_rate_hz, config.shoe, valid=valid)
    log_stat = jnp.log(jnp.maximum(stat, jnp.finfo(stat.dtype).tiny))
    period, strength = stride_period(
        gyr, sampling_rate_hz, config.min_period_s, config.max_period_s, valid=valid
    )
    log_gamma = _log_threshold(log_stat, config, valid)
    if valid is not None:
        # padding is never stance and never a per-stride minimum
        log_stat = jnp.where(valid, log_stat, jnp.inf)
    return log_stat, period, strength, log_gamma


def adaptive_stance_fit(
    acc: ArrayLike,
    gyr: ArrayLike,
    sampling_rate_hz: float,
    config: AdaptiveStanceConfig = AdaptiveStanceConfig(),
    valid: ArrayLike | None = None,
) -> AdaptiveStanceFit:
    """Stance of one foot with the threshold, period and windows fitted from the recording.

    Args:
        acc: ``(..., T, 3)`` specific force (m/s², sensor frame).
        gyr: ``(..., T, 3)`` angular rate (rad/s, sensor frame).
        sampling_rate_hz: sampling rate (Hz; static: sets the window limits).
        config: :class:`AdaptiveStanceConfig`.
        valid: ``(T,)`` bool, the samples that exist (default all): a trial padded at the end
            to a length bucket; padding is never stance and is left out of every fit.

    Returns:
        :class:`AdaptiveStanceFit` (mask, period, periodicity strength, threshold, ``log T``).
        Raises ``ValueError`` naming the argument for wrong shapes, ``sampling_rate_hz <= 0`` or
        fewer
        samples than two strides of ``max_period_s``.
    """
    log_stat, period, strength, log_gamma = _prepare(acc, gyr, sampling_rate_hz, config, valid)
    lead = log_stat.shape[:-1]
    flat = log_stat.reshape((-1, log_stat.shape[-1]))

    v = None if valid is None else jnp.asarray(valid, dtype=bool)

    def one(ls, p, s, g):
        return _one_foot(ls, p, s, g, sampling_rate_hz, config, v)

    st = jax.vmap(one)(flat, period.reshape(-1), strength.reshape(-1), log_gamma.reshape(-1))
    return AdaptiveStanceFit(
        stance=st.reshape(log_stat.shape),
        period_s=period,
        strength=strength,
        threshold=jnp.exp(log_gamma).reshape(lead),
        log_stat=log_stat,
    )


def adaptive_stance(
    acc: ArrayLike,
    gyr: ArrayLike,
    sampling_rate_hz: float,
    config: AdaptiveStanceConfig = AdaptiveStanceConfig(),
    valid: ArrayLike | None = None,
) -> Bool[Array, "*batch time"]:
    """Stance (``True``) per sample, pace-adaptive (see the module docstring and
    :func:`adaptive_stance_fit`, whose ``stance`` this is)."""
    return adaptive_stance_fit(acc, gyr, sampling_rate_hz, config, valid).stance


def adaptive_stance_probability(
    acc: ArrayLike,
    gyr: ArrayLike,
    sampling_rate_hz: float,
    config: AdaptiveStanceConfig = AdaptiveStanceConfig(),
    temperature: ArrayLike = 0.5,
) -> Float[Array, "*batch time"]:
    """Soft counterpart of :func:`adaptive_stance`: a stance probability in ``(0, 1)``.

    ``p = max(σ((log γ − log T)/τ), s · (1 − q) · σ((m + log T_min − log T)/τ))`` with ``γ`` the
    fitted threshold, ``T_min`` the running minimum of ``T`` over one stride period, ``m`` the
    margin, ``q`` the largest threshold probability within that window (no forced stance next to
    a detected one) and ``s`` a soft periodicity gate. Differentiable with respect to the
    signals and the traced config leaves (threshold fraction, margin, temperature); the period
    and the Otsu split index are piecewise constant (their gradient is zero, the values at the
    split are not).

    Args:
        acc, gyr: ``(..., T, 3)`` as :func:`adaptive_stance`.
        sampling_rate_hz: sampling rate (Hz; static).
        config: :class:`AdaptiveStanceConfig`.
        temperature: ``τ`` (log units).
    """
    log_stat, period, strength, log_gamma = _prepare(acc, gyr, sampling_rate_hz, config, None)
    tau = jnp.asarray(temperature, dtype=log_stat.dtype)
    max_half = int(np.ceil(config.max_period_s * sampling_rate_hz / 2))
    flat = log_stat.reshape((-1, log_stat.shape[-1]))

    def one(ls, p_s, s, lg):
        h = jnp.round(0.5 * jax.lax.stop_gradient(p_s) * sampling_rate_hz).astype(jnp.int32)
        q = jax.nn.sigmoid((lg - ls) / tau)
        q_near = -_run_min(-q, h, max_half)
        gate = jax.nn.sigmoid((s - config.min_strength) / 0.02)
        m = jnp.asarray(config.margin, dtype=ls.dtype)
        p_min = jax.nn.sigmoid((m + _run_min(ls, h, max_half) - ls) / tau)
        return jnp.maximum(q, gate * (1.0 - q_near) * p_min)

    out = jax.vmap(one)(flat, period.reshape(-1), strength.reshape(-1), log_gamma.reshape(-1))
    return out.reshape(log_stat.shape)
