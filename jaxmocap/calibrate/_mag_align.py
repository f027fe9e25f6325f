"""Magnetometer-to-inertial alignment: the rotation an ellipsoid fit cannot see.

An ellipsoid fit (:func:`~jaxmocap.calibrate.fit_magnetometer`) makes ``|m|`` constant; any
rotation of the calibrated field keeps it constant, so the fit leaves the magnetometer's axes
wherever its cross-axis errors and the soft iron's antisymmetric part put them, typically
half a degree to a degree from the accelerometer/gyroscope axes. Every heading computed from
that unit is off by about that much (more through the field's dip when the unit is tilted),
and a walk carries a heading error into every later step.

The gyroscope sees the rotation: for a constant world field, the field in a rotating sensor
frame obeys ``m(t+N) = Φᵀ m(t)``, with ``Φ`` the sensor's own rotation from ``t`` to ``t+N``,
integrated from the (calibrated) gyroscope. With ``m`` the ellipsoid-calibrated field turned
by the unknown alignment ``R``, the residuals

    r_t = R m_cal(t+N) − Φ_tᵀ R m_cal(t)

vanish only at the true ``R`` (a rotation that commutes with every cross product is the
identity: with rotations about two or more axes in the sweep, ``R`` is fully determined).
Solved as nonlinear least squares over the rotation vector (optimistix Levenberg-Marquardt).
This is the inertial part of the joint calibration of Kok & Schön ("Magnetometer calibration
using inertial sensors", IEEE Sensors J. 16(14), 2016, doi:10.1109/JSEN.2016.2569160), here
after the ellipsoid and with the gyroscope's rotation in place of the accelerometer's
inclination, so that a moving sweep (not only static poses) serves.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import optimistix as optx

from .._custom_types import Array, ArrayLike, Float
from .._rotations import quat_conj, quat_exp, quat_mul, quat_normalize, quat_rotate, quat_to_matrix
from ._models import MagCalibration

__all__ = ["MagAlignment", "fit_mag_alignment", "with_alignment"]


class MagAlignment(eqx.Module):
    """Result of :func:`fit_mag_alignment`.

    Attributes:
        rotation: ``(3, 3)`` ``R``: calibrated field (magnetometer axes) → inertial axes.
        rotvec_rad: ``(3,)`` its rotation vector (rad).
        rms_residual: ``()`` RMS of the window residuals after the fit (field units).
        rms_residual_identity: ``()`` the same with ``R = I`` (the fit's gain).
        n_windows: number of window pairs used.
        result: the optimistix result code.
    """

    rotation: Float[Array, "3 3"]
    rotvec_rad: Float[Array, "3"]
    rms_residual: Float[Array, ""]
    rms_residual_identity: Float[Array, ""]
    n_windows: int = eqx.field(static=True)
    result: optx.RESULTS


def _window_rotations(gyr: Array, dt: Array, n: int) -> Array:
    """``(T − n, 4)`` rotation of the sensor from sample ``t`` to ``t + n`` (body frame)."""

    def step(q, x):
        w, d = x
        q = quat_normalize(quat_mul(q, quat_exp(w * d)))
        return q, q

    one = jnp.zeros((4,), gyr.dtype).at[0].set(1.0)
    # q(t): the attitude at sample t relative to sample 0; each interval turns by the mean of
    # its two end rates (the rectangle rule's lag of half a sample would tilt the fitted
    # alignment by about a tenth of a degree in a sweep turning at a few rad/s)
    _, q = jax.lax.scan(step, one, (0.5 * (gyr[:-1] + gyr[1:]), dt[:-1]))
    q = jnp.concatenate([one[None], q], axis=0)
    return quat_mul(quat_conj(q[:-n]), q[n:])


def _residuals(rotvec: Array, args) -> Array:
    m0, m1, phi = args
    r = quat_exp(rotvec)
    u0 = quat_rotate(jnp.broadcast_to(r, (m0.shape[0], 4)), m0)
    u1 = quat_rotate(jnp.broadcast_to(r, (m1.shape[0], 4)), m1)
    return (u1 - quat_rotate(quat_conj(phi), u0)).reshape(-1)


@eqx.filter_jit
def _solve(m0, m1, phi, max_steps: int):
    dtype = m0.dtype
    tol = 1e-10 if dtype == jnp.float64 else 1e-6
    solver = optx.LevenbergMarquardt(rtol=tol, atol=tol)
    x0 = jnp.zeros((3,), dtype)
    sol = optx.least_squares(
        _residuals, solver, x0, args=(m0, m1, phi), max_steps=max_steps, throw=False
    )
    return sol.value, sol.result


def fit_mag_alignment(
    gyr: Float[ArrayLike, "time 3"],
    mag: Float[ArrayLike, "time 3"],
    sampling_rate_hz: float,
    *,
    window_s: float = 0.25,
    max_steps: int = 50,
) -> MagAlignment:
    """Rotation from the (ellipsoid-)calibrated magnetometer axes to the gyroscope's axes.

    Args:
        gyr: ``(T, 3)`` calibrated angular rate (rad/s, sensor frame), bias removed.
        mag: ``(T, 3)`` ellipsoid-calibrated field (any unit, e.g. µT), same samples, from a
            sweep that turns the unit about at least two different axes, away from iron (a
            disturbed field violates the constant-field model the fit rests on).
        sampling_rate_hz: sampling rate (Hz).
        window_s: time between the two samples of each residual (s): long enough that the
            unit turns by a good fraction of a radian, short enough that the gyroscope's
            residual bias does not.
        max_steps: Levenberg-Marquardt step limit (static).

    Returns:
        :class:`MagAlignment`; apply with :func:`with_alignment`. Pure JAX (jit inside);
        differentiable with respect to the data through the solution.

    Raises:
        ValueError: shapes that differ or are not ``(T, 3)``, non-finite samples (naming the
            first), or a sweep shorter than two windows.
    """
    g = jnp.asarray(gyr)
    m = jnp.asarray(mag)
    if not jnp.issubdtype(g.dtype, jnp.floating):
        g = g.astype(jnp.result_type(float))
    m = m.astype(g.dtype)
    for name, x in (("gyr", g), ("mag", m)):
        if x.ndim != 2 or x.shape[-1] != 3:
            raise ValueError(f"fit_mag_alignment: {name} must have shape (T, 3), got {x.shape}")
        if not isinstance(x, jax.core.Tracer):
            bad = jnp.flatnonzero(~jnp.all(jnp.isfinite(x), axis=-1))
            if bad.size:
                raise ValueError(f"fit_mag_alignment: {name} sample {int(bad[0])} is not finite")
    if g.shape != m.shape:
        raise ValueError(f"fit_mag_alignment: gyr {g.shape} and mag {m.shape} differ")
    if not sampling_rate_hz > 0:
        raise ValueError(
            f"fit_mag_alignment: sampling_rate_hz must be positive, got {sampling_rate_hz}"
        )
    n = max(1, int(round(window_s * sampling_rate_hz)))
    if g.shape[0] < 2 * n + 1:
        raise ValueError(
            f"fit_mag_alignment: {g.shape[0]} samples, need more than two windows ({2 * n})"
        )
    dt = jnp.full((g.shape[0],), 1.0 / sampling_rate_hz, g.dtype)
    phi = _window_rotations(g, dt, n)
    m0, m1 = m[:-n], m[n:]
    rv, result = _solve(m0, m1, phi, max_steps)
    rms = jnp.sqrt(jnp.mean(_residuals(rv, (m0, m1, phi)) ** 2))
    rms0 = jnp.sqrt(jnp.mean(_residuals(jnp.zeros_like(rv), (m0, m1, phi)) ** 2))
    return MagAlignment(
        rotation=quat_to_matrix(quat_exp(rv)),
        rotvec_rad=rv,
        rms_residual=rms,
        rms_residual_identity=rms0,
        n_windows=int(m0.shape[0]),
        result=result,
    )


def with_alignment(cal: MagCalibration, alignment: MagAlignment | ArrayLike) -> MagCalibration:
    """``cal`` with its output turned into the inertial axes: ``m = R S (u − h)``.

    ``alignment``: a :class:`MagAlignment` or a ``(3, 3)`` rotation matrix.
    """
    r = alignment.rotation if isinstance(alignment, MagAlignment) else jnp.asarray(alignment)
    if r.shape != (3, 3):
        raise ValueError(f"with_alignment: rotation must be (3, 3), got {r.shape}")
    prev = cal.alignment if cal.alignment is not None else jnp.eye(3, dtype=r.dtype)
    return MagCalibration(
        hard_iron=cal.hard_iron,
        soft_iron=cal.soft_iron,
        field_ut=cal.field_ut,
        input_unit=cal.input_unit,
        alignment=r @ prev,
    )
