"""Support-leg (stance) detection from foot-mounted inertial sensors.

Three detectors, all pure JAX, jit/vmap-able, for one foot's ``(T, 3)`` streams:

- :func:`paper_stance`: the method of record (Gong & Ding, §2 end, Eq. 11): Euclidean norm of
  the foot accelerometer, smoothed by a Hamming-window FIR filter, thresholded. The paper gives
  neither the window nor the threshold nor what exactly is compared; here the statistic is the
  smoothed deviation of the norm from gravity, ``hamming * |‖a‖ − g|`` (``statistic="deviation"``,
  default) or the smoothed norm itself compared with a band around ``g`` (``statistic="norm"``,
  the literal reading). Hysteresis (separate enter/leave thresholds) and minimum stance/swing
  durations — which any working implementation needs and the paper does not mention — are
  applied on top.
- :func:`shoe_stance`: the stance hypothesis optimal detector (SHOE) of Skog, Händel, Nilsson
  and Rantakokko, "Zero-velocity detection — an algorithm evaluation", IEEE TBME 57(11), 2010,
  doi:10.1109/TBME.2010.2060723: a generalised likelihood-ratio statistic using accelerometer and
  gyroscope together over a sliding window.
- :func:`stance_probability`: a soft, differentiable stance probability from either statistic,
  ``sigmoid((log γ − log T) / τ)``, whose threshold ``γ`` and temperature ``τ`` can be fitted.

Windows are centred (non-causal, for offline processing); their lengths in samples are static
Python ints, thresholds and noise levels are traced array leaves.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._conventions import GRAVITY_M_S2
from .._custom_types import Array, ArrayLike, Bool, Float

__all__ = [
    "PaperStanceConfig",
    "ShoeConfig",
    "acc_norm",
    "hamming_smooth",
    "paper_statistic",
    "paper_stance",
    "shoe_statistic",
    "shoe_stance",
    "stance_probability",
    "hysteresis",
    "enforce_min_durations",
    "step_minima",
]


def _check_series(x: Array, name: str) -> None:
    if x.ndim < 2 or x.shape[-1] != 3:
        raise ValueError(f"{name} must have shape (..., T, 3), got {tuple(x.shape)}")


def _window_samples(seconds: float, sampling_rate_hz: float, name: str, odd: bool = True) -> int:
    if not np.isfinite(seconds) or seconds <= 0:
        raise ValueError(f"{name} must be a positive duration in seconds, got {seconds}")
    if not np.isfinite(sampling_rate_hz) or sampling_rate_hz <= 0:
        raise ValueError(f"sampling_rate_hz must be positive, got {sampling_rate_hz}")
    n = max(1, int(round(seconds * sampling_rate_hz)))
    if odd and n % 2 == 0:
        n += 1
    return n


def _moving_sum(x: Array, n: int) -> Array:
    """Centred moving sum over ``n`` samples along axis -1 (zero-padded, same length)."""
    kernel = jnp.ones((n,), dtype=x.dtype)
    return _conv_same(x, kernel)


def _conv_same(x: Array, kernel: Array) -> Array:
    """Centred 'same' convolution along the last axis, batched over leading axes."""
    flat = x.reshape((-1, x.shape[-1]))
    out = jax.vmap(lambda s: jnp.convolve(s, kernel, mode="same"))(flat)
    return out.reshape(x.shape)


def _edge_counts(t: int, n: int, dtype) -> Array:
    """How many samples of a centred window of ``n`` fall inside ``[0, t)`` at each index."""
    return _moving_sum(jnp.ones((t,), dtype=dtype), n)


def acc_norm(acc: ArrayLike) -> Float[Array, "*batch time"]:
    """Euclidean norm of the accelerometer, the paper's Eq. 11 (m/s²)."""
    acc = jnp.asarray(acc)
    _check_series(acc, "acc")
    return jnp.sqrt(jnp.sum(acc * acc, axis=-1))


def _valid_weights(valid: ArrayLike | None, t: int, dtype) -> Array | None:
    """``(T,)`` 0/1 weights of the samples that exist, or ``None`` (all exist)."""
    if valid is None:
        return None
    v = jnp.asarray(valid)
    if v.shape != (t,):
        raise ValueError(f"valid must have shape ({t},), got {tuple(v.shape)}")
    return v.astype(dtype)


def hamming_smooth(
    x: ArrayLike, n: int, valid: ArrayLike | None = None
) -> Float[Array, "*batch time"]:
    """Smooth ``(..., T)`` with a normalised ``n``-tap Hamming-window FIR (centred, zero phase).

    Near the ends the window is renormalised over the samples that exist, so a constant signal
    stays constant (no droop towards zero at the edges). ``valid`` (``(T,)`` bool, default all)
    marks the samples that exist: a trial padded at the end to a bucket length gives, on its
    valid samples, exactly the result of the unpadded trial.
    """
    x = jnp.asarray(x)
    if n < 1:
        raise ValueError(f"window must have at least 1 sample, got {n}")
    w = jnp.asarray(np.hamming(n) if n > 1 else np.ones(1), dtype=x.dtype)
    v = _valid_weights(valid, x.shape[-1], x.dtype)
    ones = jnp.ones(x.shape[-1:], dtype=x.dtype) if v is None else v
    num = _conv_same(x if v is None else x * v, w)
    den = jnp.broadcast_to(_conv_same(ones, w), num.shape)
    # padded samples have no window weight: keep them finite (they are masked downstream)
    return num / jnp.where(den > 0, den, 1.0)


class PaperStanceConfig(eqx.Module):
    """Parameters of the paper's accelerometer-norm detector.

    Attributes:
        window_s: Hamming window length (s); static. 0.1 s keeps heel strikes sharp at walking
            cadence while removing the impact ringing.
        enter: statistic below this (m/s²) enters stance.
        leave: statistic above this (m/s²) leaves stance (``leave >= enter``: hysteresis).
        min_stance_s, min_swing_s: shorter runs are removed (static).
        statistic: ``"deviation"`` (smoothed ``|‖a‖ − g|``) or ``"norm"`` (``|smoothed ‖a‖ − g|``).
        gravity: local gravity magnitude (m/s²).
    """

    window_s: float = eqx.field(static=True, default=0.1)
    enter: Float[Array, ""] | float = 1.0
    leave: Float[Array, ""] | float = 1.5
    min_stance_s: float = eqx.field(static=True, default=0.1)
    min_swing_s: float = eqx.field(static=True, default=0.15)
    statistic: str = eqx.field(static=True, default="deviation")
    gravity: Float[Array, ""] | float = GRAVITY_M_S2

    def __check_init__(self):
        if self.statistic not in ("deviation", "norm"):
            raise ValueError(
                f"PaperStanceConfig.statistic must be 'deviation' or 'norm', got {self.statistic!r}"
            )


def paper_statistic(
    acc: ArrayLike,
    sampling_rate_hz: float,
    config: PaperStanceConfig = PaperStanceConfig(),
    valid: ArrayLike | None = None,
) -> Float[Array, "*batch time"]:
    """The filtered accelerometer-norm statistic (m/s²; small in stance) for ``(..., T, 3)``.

    ``valid``: ``(T,)`` bool, the samples that exist (default all); see :func:`hamming_smooth`.
    """
    acc = jnp.asarray(acc)
    norm = acc_norm(acc)
    n = _window_samples(config.window_s, sampling_rate_hz, "window_s")
    g = jnp.asarray(config.gravity, dtype=norm.dtype)
    if config.statistic == "deviation":
        return hamming_smooth(jnp.abs(norm - g), n, valid)
    return jnp.abs(hamming_smooth(norm, n, valid) - g)


def hysteresis(
    stat: ArrayLike, enter: ArrayLike, leave: ArrayLike, initial: bool | ArrayLike = True
) -> Bool[Array, "*batch time"]:
    """Two-threshold switching along the last axis: stance starts when ``stat < enter`` and ends
    when ``stat > leave``; between the thresholds the previous state is kept.

    Args:
        stat: ``(..., T)`` statistic (low in stance).
        enter, leave: thresholds (broadcast against the batch dims).
        initial: state before the first sample (a recording usually starts standing).
    """
    stat = jnp.asarray(stat)
    enter = jnp.broadcast_to(jnp.asarray(enter, dtype=stat.dtype), stat.shape[:-1])
    leave = jnp.broadcast_to(jnp.asarray(leave, dtype=stat.dtype), stat.shape[:-1])
    init = jnp.broadcast_to(jnp.asarray(initial, dtype=bool), stat.shape[:-1])

    def step(state, s):
        new = jnp.where(s < enter, True, jnp.where(s > leave, False, state))
        return new, new

    _, out = jax.lax.scan(step, init, jnp.moveaxis(stat, -1, 0))
    return jnp.moveaxis(out, 0, -1)


def _dilate(mask: Array, n: int, valid: Array | None = None) -> Array:
    if n <= 1:
        return mask
    out = _moving_sum(mask.astype(jnp.float32), n) > 0.5
    return out if valid is None else out & valid


def _erode(mask: Array, n: int, valid: Array | None = None) -> Array:
    if n <= 1:
        return mask
    t = mask.shape[-1]
    counts = _moving_sum(mask.astype(jnp.float32), n)
    if valid is None:
        full = jnp.broadcast_to(_edge_counts(t, n, jnp.float32), counts.shape)
        return counts > full - 0.5
    full = jnp.broadcast_to(_moving_sum(valid.astype(jnp.float32), n), counts.shape)
    return (counts > full - 0.5) & valid


def enforce_min_durations(
    stance: ArrayLike, min_stance: int, min_swing: int, valid: ArrayLike | None = None
) -> Bool[Array, "*batch time"]:
    """Remove swing gaps shorter than ``min_swing`` samples, then stance runs shorter than
    ``min_stance`` samples (morphological closing then opening along the last axis).

    Windows are rounded up to odd lengths, so runs of exactly the limit survive. ``valid``
    (``(T,)`` bool, default all): samples past the end of a padded trial, which count as
    absent (as beyond the ends of an unpadded one) and come out ``False``.
    """
    m = jnp.asarray(stance, dtype=bool)
    v = None if valid is None else jnp.asarray(valid, dtype=bool)
    if v is not None:
        m = m & v
    ks = int(min_swing) | 1
    kt = int(min_stance) | 1
    m = _erode(_dilate(m, ks, v), ks, v)  # closing fills short swings
    m = _dilate(_erode(m, kt, v), kt, v)  # opening removes short stances
    return m


def paper_stance(
    acc: ArrayLike,
    sampling_rate_hz: float,
    config: PaperStanceConfig = PaperStanceConfig(),
    valid: ArrayLike | None = None,
) -> Bool[Array, "*batch time"]:
    """Stance (``True``) per sample from one foot's accelerometer ``(..., T, 3)`` (paper §2).

    Args:
        acc: specific force in m/s², sensor frame (any orientation: only the norm is used).
        sampling_rate_hz: sampling rate (static: sets the window lengths).
        config: thresholds and windows, see :class:`PaperStanceConfig`.
        valid: ``(T,)`` bool, the samples that exist (default all); padding at the end of a
            trial (to a bucket length) leaves the valid samples' result unchanged and is
            ``False``.
    """
    stat = paper_statistic(acc, sampling_rate_hz, config, valid)
    raw = hysteresis(stat, config.enter, config.leave)
    return enforce_min_durations(
        raw,
        _window_samples(config.min_stance_s, sampling_rate_hz, "min_stance_s", odd=False),
        _window_samples(config.min_swing_s, sampling_rate_hz, "min_swing_s", odd=False),
        valid,
    )


class ShoeConfig(eqx.Module):
    """Parameters of the SHOE zero-velocity detector (Skog et al. 2010).

    Attributes:
        window_s: sliding window (s); static. Skog et al. use 3 samples at 100 Hz for running
            speed data; for gait analysis at 100–200 Hz a 30–60 ms window is a robust choice.
        sigma_acc: accelerometer noise std (m/s²) used to weight the statistic.
        sigma_gyr: gyroscope noise std (rad/s).
        threshold: detection threshold ``γ`` on the (dimensionless) statistic.
        min_stance_s, min_swing_s: minimum run lengths (s); static.
        gravity: local gravity magnitude (m/s²).
        step_window_s: ``None`` (default, off) or a duration ``W`` (s; static): where no stance
            was detected within ``±W/2`` of a sample and the statistic has its minimum over that
            window there, a short stance of ``forced_stance_s`` is inserted around it. In running
            or fast walking the foot is never still long enough for the fixed threshold, but each
            footfall is still the window minimum of the statistic (one zero-velocity update per
            step; fixed thresholds failing in running is the motivation of Wagstaff et al.,
            IEEE Sensors J. 20(2), 2020, arXiv:1910.00529). ``W`` must be shorter than the
            shortest stride and longer than one swing: 0.6 s suits walking and running. On the
            PyShoe VICON walks it fixed all running trials (RMSE from metres to ~0.1-0.3 m);
            it fires in any motion without rest (crawling, cycling): keep it off there.
        forced_stance_s: length of each inserted stance (s; static).
    """

    window_s: float = eqx.field(static=True, default=0.05)
    sigma_acc: Float[Array, ""] | float = 0.4
    sigma_gyr: Float[Array, ""] | float = 0.1
    threshold: Float[Array, ""] | float = 50.0
    min_stance_s: float = eqx.field(static=True, default=0.08)
    min_swing_s: float = eqx.field(static=True, default=0.15)
    gravity: Float[Array, ""] | float = GRAVITY_M_S2
    step_window_s: float | None = eqx.field(static=True, default=None)
    forced_stance_s: float = eqx.field(static=True, default=0.02)


def _min_filter(x: Array, n: int) -> Array:
    """Centred running minimum over ``n`` (odd) samples along the last axis (+inf padded)."""
    flat = x.reshape((-1, x.shape[-1]))
    out = jax.lax.reduce_window(
        flat, jnp.inf, jax.lax.min, (1, n), (1, 1), ((0, 0), (n // 2, n // 2))
    )
    return out.reshape(x.shape)


def step_minima(
    stance: ArrayLike,
    stat: ArrayLike,
    n_window: int,
    n_forced: int,
    valid: ArrayLike | None = None,
) -> Array:
    """Stance ``|`` short stances at the window minima of ``stat`` that lie farther than
    ``n_window // 2`` samples from any detected stance (see ``ShoeConfig.step_window_s``).
    ``valid``: ``(T,)`` bool, the samples that exist (default all; padding comes out ``False``).
    """
    st = jnp.asarray(stance, dtype=bool)
    stat = jnp.asarray(stat)
    v = None if valid is None else jnp.asarray(valid, dtype=bool)
    if v is not None:
        # padding is absent, as the +inf beyond the ends of the running minimum
        st = st & v
        stat = jnp.where(v, stat, jnp.inf)
    n = int(n_window) | 1
    local_min = stat <= _min_filter(stat, n)
    if v is not None:
        local_min = local_min & v
    far = ~_dilate(st, n, v)
    return st | _dilate(local_min & far, int(n_forced) | 1, v)


def shoe_statistic(
    acc: ArrayLike,
    gyr: ArrayLike,
    sampling_rate_hz: float,
    config: ShoeConfig = ShoeConfig(),
    valid: ArrayLike | None = None,
) -> Float[Array, "*batch time"]:
    """SHOE generalised likelihood-ratio statistic ``T(k)`` (dimensionless; small at rest).

    ``T = 1/W Σ_window [ ‖a − g ā/‖ā‖‖² / σa² + ‖ω‖² / σω² ]`` with ``ā`` the window mean of
    the specific force. With window sums this is exactly
    ``(Σ‖a‖² − 2 g W ‖ā‖ + W g²)/σa² + Σ‖ω‖²/σω²``, all over ``W``, which costs three moving
    sums. Near the ends ``W`` counts the samples that exist; ``valid`` (``(T,)`` bool, default
    all) says which do in a trial padded at the end (the padding's statistic is ``+inf``).
    """
    acc = jnp.asarray(acc)
    gyr = jnp.asarray(gyr, dtype=acc.dtype)
    _check_series(acc, "acc")
    _check_series(gyr, "gyr")
    if acc.shape != gyr.shape:
        raise ValueError(f"acc and gyr must have the same shape, got {acc.shape} and {gyr.shape}")
    n = _window_samples(config.window_s, sampling_rate_hz, "window_s")
    t = acc.shape[-2]
    v = _valid_weights(valid, t, acc.dtype)
    if v is None:
        w = jnp.broadcast_to(_edge_counts(t, n, acc.dtype), acc.shape[:-1])
    else:
        acc = acc * v[:, None]
        gyr = gyr * v[:, None]
        w = jnp.broadcast_to(_moving_sum(v, n), acc.shape[:-1])
        w = jnp.where(w > 0, w, 1.0)  # no sample in the window: padding, set to +inf below
    a_t = jnp.moveaxis(acc, -1, 0)  # (3, ..., T)
    sum_a = _moving_sum(a_t, n)
    mean_a = sum_a / jnp.broadcast_to(w, sum_a.shape)
    sum_a2 = _moving_sum(jnp.sum(acc * acc, axis=-1), n)
    sum_w2 = _moving_sum(jnp.sum(gyr * gyr, axis=-1), n)
    norm_mean = jnp.sqrt(jnp.sum(mean_a * mean_a, axis=0) + jnp.finfo(acc.dtype).tiny)
    g = jnp.asarray(config.gravity, dtype=acc.dtype)
    acc_term = sum_a2 - 2.0 * g * w * norm_mean + w * g * g
    sa = jnp.asarray(config.sigma_acc, dtype=acc.dtype)
    sg = jnp.asarray(config.sigma_gyr, dtype=acc.dtype)
    stat = (jnp.maximum(acc_term, 0.0) / sa**2 + sum_w2 / sg**2) / w
    return stat if v is None else jnp.where(v > 0, stat, jnp.inf)


def shoe_stance(
    acc: ArrayLike,
    gyr: ArrayLike,
    sampling_rate_hz: float,
    config: ShoeConfig = ShoeConfig(),
    valid: ArrayLike | None = None,
) -> Bool[Array, "*batch time"]:
    """Stance (``True``) per sample from one foot's accelerometer and gyroscope (SHOE).

    ``valid``: ``(T,)`` bool, the samples that exist (default all). A trial padded at the end
    to a bucket length gives on its valid samples exactly the unpadded result; padding is
    ``False``.
    """
    stat = shoe_statistic(acc, gyr, sampling_rate_hz, config, valid)
    raw = stat < jnp.asarray(config.threshold, dtype=stat.dtype)
    st = enforce_min_durations(
        raw,
        _window_samples(config.min_stance_s, sampling_rate_hz, "min_stance_s", odd=False),
        _window_samples(config.min_swing_s, sampling_rate_hz, "min_swing_s", odd=False),
        valid,
    )
    if config.step_window_s is None:
        return st
    return step_minima(
        st,
        stat,
        _window_samples(config.step_window_s, sampling_rate_hz, "step_window_s"),
        _window_samples(config.forced_stance_s, sampling_rate_hz, "forced_stance_s"),
        valid,
    )


def stance_probability(
    stat: ArrayLike, threshold: ArrayLike, temperature: ArrayLike = 0.5
) -> Float[Array, "*batch time"]:
    """Soft stance probability ``sigmoid((log γ − log T) / τ)`` in ``(0, 1)``.

    Working in log space makes one temperature serve statistics spanning decades (SHOE values
    range from ~1 at rest to ~1e6 in swing). Differentiable with respect to the statistic, the
    threshold ``γ`` and the temperature ``τ`` (dimensionless, in log units); as ``τ → 0`` it
    approaches the hard detector ``T < γ``.
    """
    stat = jnp.asarray(stat)
    tiny = jnp.finfo(stat.dtype).tiny
    gamma = jnp.asarray(threshold, dtype=stat.dtype)
    tau = jnp.asarray(temperature, dtype=stat.dtype)
    return jax.nn.sigmoid((jnp.log(gamma) - jnp.log(jnp.maximum(stat, tiny))) / tau)
