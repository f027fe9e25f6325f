"""Functional joint axes and centres from two segments' inertial data (Seel, Raisch & Schauer
2014, Sensors 14(4):6891, doi:10.3390/s140406891): the knee's hinge axis in both sensor frames,
and the centre two segments share, each by Levenberg-Marquardt (optimistix) with a Cauchy loss."""

from __future__ import annotations

import jax.numpy as jnp
import optimistix as optx

from ._common import safe_norm, unit


def _tangent(j):
    """Orthonormal ``(3, 2)`` basis of the plane orthogonal to the unit vector ``j``."""
    ex = jnp.asarray([1.0, 0.0, 0.0], j.dtype)
    ey = jnp.asarray([0.0, 1.0, 0.0], j.dtype)
    a = jnp.where(jnp.abs(j[0]) < 0.9, ex, ey)
    b1 = unit(jnp.cross(j, a))
    return jnp.stack([b1, jnp.cross(j, b1)], axis=-1)


def _cauchy(r, c):
    """Residual ``r̃`` with ``r̃² = c² log(1 + (r/c)²)`` (Cauchy loss), smooth through 0.

    ``log1p(u)/u → 1`` as ``u → 0``; the series branch keeps value and gradient finite there
    (double ``where``).
    """
    u = (r / c) ** 2
    small = u < 1e-6
    us = jnp.where(small, 1.0, u)
    f = jnp.where(small, 1.0 - 0.5 * u, jnp.log1p(us) / us)
    return r * jnp.sqrt(f)


def _hinge_residuals(p, args):
    g1, g2, sw, j10, b1, j20, b2, c = args
    j1 = unit(j10 + b1 @ p[:2])
    j2 = unit(j20 + b2 @ p[2:])
    n1 = safe_norm(jnp.cross(g1, j1[None]), axis=-1)
    n2 = safe_norm(jnp.cross(g2, j2[None]), axis=-1)
    return sw * _cauchy(n1 - n2, c)


def _hinge_fit(g1, g2, w, j10, j20, c):
    """Axis of a hinge joint in both sensor frames from their angular rates.

    For a hinge the two segments' angular velocities differ only along the joint axis, so the
    norms of their components orthogonal to the axis agree at every sample:
    ``|ω₁ × j₁| = |ω₂ × j₂|`` (Seel, Raisch & Schauer 2014, doi:10.3390/s140406891, Eq. 3),
    whatever the segments' headings. Solved by Levenberg–Marquardt (optimistix) with a Cauchy
    loss of scale ``c`` (rad/s), so that soft-tissue transients after heel strikes weigh
    little, from ``j10``, ``j20`` (e.g. principal rotation axes), each axis varied in its
    tangent plane.

    Returns ``(j1, j2, rms, ok)``: the axes, the RMS of the plain residual ``|ω₁×j₁| − |ω₂×j₂|``
    over the weighted samples (rad/s), and whether the solver converged.
    """
    dtype = g1.dtype
    f64 = dtype == jnp.float64
    b1, b2 = _tangent(j10), _tangent(j20)
    args = (g1, g2, jnp.sqrt(w), j10, b1, j20, b2, c)
    solver = optx.LevenbergMarquardt(rtol=1e-10 if f64 else 1e-5, atol=1e-12 if f64 else 1e-6)
    sol = optx.least_squares(
        _hinge_residuals, solver, jnp.zeros(4, dtype), args, max_steps=64, throw=False
    )
    p = sol.value
    j1 = unit(j10 + b1 @ p[:2])
    j2 = unit(j20 + b2 @ p[2:])
    r = safe_norm(jnp.cross(g1, j1[None]), axis=-1) - safe_norm(jnp.cross(g2, j2[None]), axis=-1)
    rms = jnp.sqrt(jnp.sum(w * r * r))
    return j1, j2, rms, sol.result == optx.RESULTS.successful


def _point_acc(w, dw, o):
    """Acceleration of the point ``o`` (sensor frame, m) of a rigid body relative to its sensor:
    ``ω̇ × o + ω × (ω × o)`` for ``w, dw (T, 3)``."""
    ob = jnp.broadcast_to(o, w.shape)
    return jnp.cross(dw, ob) + jnp.cross(w, jnp.cross(w, ob))


def _centre_residuals(p, args):
    a1, w1, dw1, a2, w2, dw2, sw, c = args
    n1 = safe_norm(a1 + _point_acc(w1, dw1, p[:3]), axis=-1)
    n2 = safe_norm(a2 + _point_acc(w2, dw2, p[3:]), axis=-1)
    return sw * _cauchy(n1 - n2, c)


def _centre_fit(a1, w1, dw1, a2, w2, dw2, w, c):
    """Joint centre in both sensor frames: the point both segments share has one acceleration,
    so ``|a₁ + Γ₁ o₁| = |a₂ + Γ₂ o₂|`` at every sample (``Γ o = ω̇ × o + ω × (ω × o)``; Seel,
    Raisch & Schauer 2014, doi:10.3390/s140406891, Eq. 7, with ``o`` from sensor to joint).
    Levenberg–Marquardt with a Cauchy loss of scale ``c`` (m/s²) from ``o = 0``. Along a hinge
    axis the centre is not observable: the damping keeps that component near its start, and
    only the components orthogonal to the axis are used.

    Returns ``(o1, o2, ok)``, metres.
    """
    dtype = a1.dtype
    f64 = dtype == jnp.float64
    solver = optx.LevenbergMarquardt(rtol=1e-10 if f64 else 1e-5, atol=1e-12 if f64 else 1e-6)
    args = (a1, w1, dw1, a2, w2, dw2, jnp.sqrt(w), c)
    sol = optx.least_squares(
        _centre_residuals, solver, jnp.zeros(6, dtype), args, max_steps=200, throw=False
    )
    return sol.value[:3], sol.value[3:], sol.result == optx.RESULTS.successful
