"""Magnetometer hard- and soft-iron calibration: an ellipsoid fit solved with optimistix.

Model: ``m_cal = S (m_raw - b)`` with ``b`` the hard-iron offset and ``S`` symmetric positive
definite (soft iron and scale), fitted so that ``|m_cal| = B`` (the local field magnitude) over
a sweep through many orientations. Parameterisation: ``S = L L^T`` with ``L`` lower triangular
and ``log`` diagonal (so ``S`` stays symmetric positive definite for every step). When ``B`` is
not given it is fitted too and ``det S = 1`` is imposed (otherwise ``S`` and ``B`` trade off).

Steps: (1) algebraic least-squares quadric fit (linear, closed form) for the start; (2)
Levenberg–Marquardt on pseudo-Huber-weighted residuals ``|m_cal| - B`` (robust to outliers);
(3) samples further than ``reject_mad`` scaled MADs from the median residual get weight 0 and
the fit is refined once more. References: the ellipsoid model and its algebraic start follow
Vasconcelos et al., IEEE TIM 2011, doi:10.1109/TIM.2010.2062030, and Renaudin et al., Meas.
Sci. Technol. 2010, doi:10.1088/0957-0233/21/6/065201; the pseudo-Huber loss is from Hartley &
Zisserman, *Multiple View Geometry*, 2nd ed., App. 6.8.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import lineax as lx
import numpy as np
import optimistix as optx

from .._custom_types import Array, Bool, Float
from ._models import MagCalibration

__all__ = [
    "MagFit",
    "ellipsoid_fit_algebraic",
    "field_norm_spread",
    "fit_magnetometer",
    "magnetometer_quality",
    "mag_residuals",
    "soft_iron_from_params",
]

_TRIL = np.tril_indices(3)
_DIAG_IN_TRIL = np.array([i for i, (r, c) in enumerate(zip(*_TRIL)) if r == c])


def ellipsoid_fit_algebraic(
    m: Float[Array, "n 3"], weights: Float[Array, " n"] | None = None
) -> tuple[Float[Array, "3"], Float[Array, "3 3"]]:
    """Closed-form ellipsoid fit: centre ``c`` and ``M`` (SPD) with ``(m-c)^T M (m-c) ≈ 1``.

    Least squares on ``[x², y², z², 2xy, 2xz, 2yz, 2x, 2y, 2z] v = 1`` after centring and
    scaling the data (conditioning); the eigenvalues of ``M`` are floored at a small positive
    value so a degenerate sweep (e.g. a single plane) still yields a valid SPD start.

    Args:
        m: ``(N, 3)`` raw readings. weights: optional ``(N,)`` non-negative sample weights.
    Returns:
        ``(centre (3,), M (3, 3))`` in the units of ``m``.
    """
    m = jnp.asarray(m)
    w = jnp.ones(m.shape[:1], m.dtype) if weights is None else jnp.asarray(weights, m.dtype)
    mu = jnp.sum(m * w[:, None], axis=0) / jnp.sum(w)
    scale = jnp.sqrt(jnp.sum(jnp.sum((m - mu[None, :]) ** 2, axis=1) * w) / jnp.sum(w))
    x = (m - mu[None, :]) / scale
    d = jnp.stack(
        [
            x[:, 0] ** 2,
            x[:, 1] ** 2,
            x[:, 2] ** 2,
            2 * x[:, 0] * x[:, 1],
            2 * x[:, 0] * x[:, 2],
            2 * x[:, 1] * x[:, 2],
            2 * x[:, 0],
            2 * x[:, 1],
            2 * x[:, 2],
        ],
        axis=1,
    )
    sw = jnp.sqrt(w)
    v = jnp.linalg.lstsq(d * sw[:, None], sw, rcond=None)[0]
    a = jnp.array(
        [[v[0], v[3], v[4]], [v[3], v[1], v[5]], [v[4], v[5], v[2]]],
        dtype=m.dtype,
    )
    g = v[6:9]
    # Floor eigenvalues before inverting: the fit of a non-ellipsoidal (or flat) cloud may give
    # an indefinite quadric; the start only needs to be a valid ellipsoid.
    ev, evec = jnp.linalg.eigh(a)
    ev = jnp.maximum(ev, 1e-6 * jnp.max(jnp.abs(ev)))
    a = (evec * ev[None, :]) @ evec.T
    c = -jnp.linalg.solve(a, g)
    k = 1.0 + c @ a @ c
    k = jnp.where(k > 0, k, 1.0)
    m_mat = a / k / scale**2
    return mu + c * scale, m_mat


def _sqrtm_spd(a):
    ev, evec = jnp.linalg.eigh(a)
    return (evec * jnp.sqrt(jnp.maximum(ev, 0.0))[None, :]) @ evec.T


def soft_iron_from_params(params: dict, fit_field: bool) -> Float[Array, "3 3"]:
    """``S = L L^T`` from the packed parameters (``det S = 1`` when the field is fitted)."""
    l_vec = params["l"]
    diag = jnp.exp(l_vec[_DIAG_IN_TRIL])
    vals = l_vec.at[_DIAG_IN_TRIL].set(diag)
    lower = jnp.zeros((3, 3), l_vec.dtype).at[_TRIL].set(vals)
    s = lower @ lower.T
    if fit_field:
        # det(L L^T) = prod(diag)^2 → normalise to unit determinant.
        s = s * jnp.exp(-2.0 / 3.0 * jnp.sum(l_vec[_DIAG_IN_TRIL]))
    return s


def _field(params, field_ut, fit_field):
    return jnp.exp(params["log_field"]) if fit_field else field_ut


def mag_residuals(
    params: dict,
    m: Float[Array, "n 3"],
    field_ut: Float[Array, ""] | None = None,
) -> Float[Array, " n"]:
    """Plain residuals ``|S (m - b)| - B`` of the packed parameters (µT or input units).

    ``params``: ``{"b": (3,), "l": (6,) [, "log_field": ()]}`` (lower-triangular ``L`` entries
    row by row with the diagonal as logs); ``field_ut`` given ⇔ ``"log_field"`` absent.
    Smooth in the parameters wherever ``S (m - b) != 0``.
    """
    fit_field = "log_field" in params
    s = soft_iron_from_params(params, fit_field)
    b_field = _field(params, field_ut, fit_field)
    v = (m - params["b"][None, :]) @ s.T
    return jnp.linalg.norm(v, axis=1) - b_field


def _robust(r, delta):
    # pseudo-Huber as a residual transform: f(r)^2 = 2 δ² (sqrt(1 + (r/δ)²) - 1), written as
    # r * sqrt(2 / (1 + sqrt(1 + (r/δ)²))) so that it is smooth (and exact) at r = 0.
    return r * jnp.sqrt(2.0 / (1.0 + jnp.sqrt(1.0 + (r / delta) ** 2)))


class MagFit(eqx.Module):
    """Result of :func:`fit_magnetometer`.

    Attributes:
        calibration: the fitted :class:`MagCalibration`.
        result: ``optx.RESULTS`` of the last solve (``optx.RESULTS.successful`` when it
            converged; ``nonlinear_max_steps_reached`` otherwise).
        n_steps: solver steps of the two robust passes together.
        inliers: ``(N,)`` bool, samples kept by the MAD rejection.
        rms_residual: RMS of ``|m_cal| - B`` over the inliers (µT).
        start: the algebraic start as a :class:`MagCalibration`.
    """

    calibration: MagCalibration
    result: optx.RESULTS
    n_steps: Array
    inliers: Bool[Array, " n"]
    rms_residual: Float[Array, ""]
    start: MagCalibration


@eqx.filter_jit
def _fit(m, weights, field_ut, fit_field, robust_scale, reject_mad, max_steps, rtol, atol):
    dt = m.dtype
    c0, m0 = ellipsoid_fit_algebraic(m, weights)
    s0 = _sqrtm_spd(m0)  # |s0 (m - c0)| ≈ 1
    if fit_field:
        det = jnp.linalg.det(s0)
        b0 = det ** (-1.0 / 3.0)
        s_start = s0 / det ** (1.0 / 3.0)
    else:
        b0 = field_ut
        s_start = s0 * field_ut
    lower = jnp.linalg.cholesky(s_start)
    if fit_field:
        # store L of unit-determinant S; the normalisation in soft_iron_from_params is then 1.
        pass
    l_vec = lower[_TRIL]
    l_vec = l_vec.at[_DIAG_IN_TRIL].set(jnp.log(l_vec[_DIAG_IN_TRIL]))
    y0 = {"b": c0, "l": l_vec}
    if fit_field:
        y0["log_field"] = jnp.log(b0)
    delta = robust_scale * b0
    solver = optx.LevenbergMarquardt(rtol=rtol, atol=atol, linear_solver=lx.Normal(lx.Cholesky()))

    def fn(y, args):
        w, fld = args
        return jnp.sqrt(w) * _robust(mag_residuals(y, m, fld), delta)

    sol1 = optx.least_squares(
        fn, solver, y0, args=(weights, field_ut), max_steps=max_steps, throw=False
    )
    r1 = mag_residuals(sol1.value, m, field_ut)
    med = jnp.median(r1)
    mad = 1.4826 * jnp.median(jnp.abs(r1 - med))
    inl = (jnp.abs(r1 - med) <= reject_mad * jnp.maximum(mad, jnp.finfo(dt).eps)) & (weights > 0)
    w2 = weights * inl.astype(dt)
    sol2 = optx.least_squares(
        fn, solver, sol1.value, args=(w2, field_ut), max_steps=max_steps, throw=False
    )
    y = sol2.value
    s = soft_iron_from_params(y, fit_field)
    fld = _field(y, field_ut, fit_field)
    r2 = mag_residuals(y, m, field_ut)
    rms = jnp.sqrt(jnp.sum(w2 * r2**2) / jnp.maximum(jnp.sum(w2), 1.0))
    result = optx.RESULTS.where(sol1.result == optx.RESULTS.successful, sol2.result, sol1.result)
    return (
        y["b"],
        s,
        jnp.asarray(fld, dt),
        result,
        sol1.stats["num_steps"] + sol2.stats["num_steps"],
        inl,
        rms,
        c0,
        s_start,
        jnp.asarray(b0, dt),
    )


def fit_magnetometer(
    mag: Float[Array, "n 3"],
    *,
    field_ut: float | Float[Array, ""] | None = None,
    weights: Float[Array, " n"] | None = None,
    robust_scale: float | Float[Array, ""] = 0.02,
    reject_mad: float | Float[Array, ""] = 5.0,
    max_steps: int = 200,
    rtol: float | None = None,
    atol: float | None = None,
    input_unit: str = "uT",
    throw: bool = False,
) -> MagFit:
    """Fit hard iron ``b``, soft iron ``S`` (SPD) and, unless given, the field ``B``.

    Args:
        mag: ``(N, 3)`` readings from a sweep through as many orientations as possible (a
            full sphere; a single plane leaves the out-of-plane axis unobservable), sensor
            frame, in ``input_unit``. Solved in float64 when x64 is enabled (float32 input
            is upcast, the results cast back); otherwise in float32 with tolerances 1e-5.
        field_ut: known local field magnitude (µT, e.g. from a geomagnetic model). If
            ``None`` it is fitted and ``det S = 1`` (``|m_cal|`` then stays in input units).
        weights: ``(N,)`` optional non-negative weights (``0`` drops a sample).
        robust_scale: pseudo-Huber scale as a fraction of the field (traced).
        reject_mad: samples beyond this many scaled MADs are dropped in the refit (traced).
        max_steps: LM step limit per pass (static).
        rtol, atol: solver tolerances (default 1e-10 in float64, 1e-5 in float32).
        throw: raise if the solver did not converge (outside ``vmap``); else check
            ``MagFit.result``.

    Returns:
        :class:`MagFit`. Pure and jittable (``eqx.filter_jit``); ``vmap`` over sensors works
        (slower than ``lax.map`` for LM, see STACK.md).
    """
    m = jnp.asarray(mag)
    if m.ndim != 2 or m.shape[-1] != 3:
        raise ValueError(f"mag: expected shape (N, 3), got {tuple(m.shape)}")
    if not jnp.issubdtype(m.dtype, jnp.floating):
        m = m.astype(jnp.result_type(float))
    if m.shape[0] < 10:
        raise ValueError(
            f"mag: need at least 10 samples for a 9/10-parameter fit, got {m.shape[0]}"
        )
    if not isinstance(m, jax.core.Tracer) and not bool(jnp.all(jnp.isfinite(m))):
        bad = int(np.flatnonzero(~np.all(np.isfinite(np.asarray(m)), axis=1))[0])
        raise ValueError(f"mag: non-finite value at sample {bad}")
    out_dt = m.dtype
    # Solve in the widest enabled float (float64 under x64): LM's termination test needs the
    # precision (STACK.md), and optimistix mixes its float64 damping state into float32
    # problems when x64 is on. Results are cast back to the input dtype.
    dt = jnp.promote_types(out_dt, jnp.result_type(float))
    m = m.astype(dt)
    tight = 1e-10 if dt == jnp.float64 else 1e-5
    w = jnp.ones(m.shape[:1], dt) if weights is None else jnp.asarray(weights, dt)
    if w.shape != m.shape[:1]:
        raise ValueError(f"weights: expected shape ({m.shape[0]},), got {tuple(w.shape)}")
    fit_field = field_ut is None
    fld = jnp.asarray(1.0 if field_ut is None else field_ut, dt)
    if field_ut is not None and not isinstance(fld, jax.core.Tracer) and not float(fld) > 0:
        raise ValueError(f"field_ut must be > 0, got {field_ut!r}")
    out = _fit(
        m,
        w,
        fld,
        fit_field,
        jnp.asarray(robust_scale, dt),
        jnp.asarray(reject_mad, dt),
        int(max_steps),
        tight if rtol is None else rtol,
        tight if atol is None else atol,
    )
    b, s, field, result, steps, inl, rms, c0, s0, b0 = out
    b, s, field, rms, c0, s0, b0 = (x.astype(out_dt) for x in (b, s, field, rms, c0, s0, b0))
    fit = MagFit(
        calibration=MagCalibration(hard_iron=b, soft_iron=s, field_ut=field, input_unit=input_unit),
        result=result,
        n_steps=steps,
        inliers=inl,
        rms_residual=rms,
        start=MagCalibration(hard_iron=c0, soft_iron=s0, field_ut=b0, input_unit=input_unit),
    )
    if throw:
        fit = eqx.error_if(fit, result != optx.RESULTS.successful, "magnetometer fit failed")
    return fit


def field_norm_spread(mag) -> dict[str, float]:
    """Spread of ``|m|`` over samples (NumPy): mean, std, ``std/|mean|``, ``max - min``."""
    n = np.linalg.norm(np.asarray(mag, float), axis=-1).ravel()
    mean = float(np.mean(n))
    return {
        "norm_mean": mean,
        "norm_std": float(np.std(n)),
        "norm_rel_std": float(np.std(n) / abs(mean)),
        "norm_range": float(np.max(n) - np.min(n)),
    }


def magnetometer_quality(fit: MagFit, mag) -> dict:
    """A record's ``quality`` entries for a sweep fit (NumPy): spreads before/after, solver."""
    from ._models import apply_mag

    raw = np.asarray(mag, float)
    before = field_norm_spread(raw)
    after = field_norm_spread(np.asarray(apply_mag(fit.calibration, raw)))
    return {
        "protocol": "mag_sweep",
        "mag_n_samples": int(raw.shape[0]),
        "mag_n_inliers": int(np.sum(np.asarray(fit.inliers))),
        "mag_norm_rel_std_before": before["norm_rel_std"],
        "mag_norm_rel_std_after": after["norm_rel_std"],
        "mag_norm_range_before": before["norm_range"],
        "mag_norm_range_after": after["norm_range"],
        "mag_rms_residual": float(fit.rms_residual),
        "mag_converged": bool(fit.result == optx.RESULTS.successful),
    }
