"""Madgwick's gradient-descent orientation filter (6-axis IMU and 9-axis MARG forms).

The orientation ``q = q_world_sensor`` is propagated with the gyroscope and pulled, at a rate
``β`` (rad/s), along the normalised gradient of ``½|f(q)|²`` where ``f`` stacks the mismatch
between the measured direction of the specific force and the world vertical seen from the
sensor (``f_g``) and, 9-axis, between the measured field direction and the reference field
``b = (|h_xy|, 0, h_z)`` rebuilt from the current estimate (``f_b``, ``h = q ⊗ m̂ ⊗ q*``).
The update runs in the report's own north-west-up world, with its polynomial forms of ``f``
(which assume ``|q| = 1`` and so fix the gradient's radial part); input and output are ENU
(``q_enu = R_z(90°) ⊗ q_nwu``). The gradient is taken by automatic differentiation of
``½|f|²`` with ``b`` held constant, which is the report's closed-form ``Jᵀ f``.

References:
    S. O. H. Madgwick, "An efficient orientation filter for inertial and inertial/magnetic sensor
    arrays", internal report, University of Bristol, 2010.
    S. O. H. Madgwick, A. J. L. Harrison, R. Vaidyanathan, "Estimation of IMU and MARG
    orientation using a gradient descent algorithm", IEEE ICORR 2011,
    doi:10.1109/ICORR.2011.5975346.

Note: the widely copied C implementation (also used by BROAD's example code) builds the
reference field at half its length (``_2bx = |h_xy|`` where ``2 b_x`` is meant; dlaidig/broad#1).
This implementation follows the report's equations.
"""

from __future__ import annotations

from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp

from .._custom_types import Array, Float
from .._rotations import quat_canonical, quat_mul, quat_normalize
from ._common import (
    FilterDef,
    FilterOut,
    ImuSample,
    back_rotate,
    quat_from_acc_mag,
    quat_rotate_fast,
    safe_norm,
    safe_unit,
)

__all__ = ["MadgwickConfig", "MadgwickState", "madgwick_init", "madgwick_step", "MADGWICK"]


class MadgwickConfig(eqx.Module):
    """Madgwick filter settings.

    Attributes:
        beta: gradient-descent rate β in rad/s (traced; the report's ``β = √(3/4)·ω̃_β`` for a
            gyroscope error ``ω̃_β``). BROAD's best common value at 285.7 Hz is about 0.12.
        use_mag: 9-axis (MARG) update when ``True`` (static choice); 6-axis otherwise.
    """

    beta: Float[Array, ""] = eqx.field(default=0.1, converter=jnp.asarray)
    use_mag: bool = eqx.field(static=True, default=True)


class MadgwickState(NamedTuple):
    """``q``: ``(4,)`` current ``q_world_sensor``."""

    q: Float[Array, "4"]


def madgwick_init(config: MadgwickConfig, sample: ImuSample) -> MadgwickState:
    """State just before ``sample``: tilt from its accelerometer, heading from its magnetometer
    (9-axis), rotated back by ``gyr·dt`` so that ``step(sample)`` lands on that attitude."""
    mag = sample.mag if config.use_mag else None
    return MadgwickState(q=back_rotate(quat_from_acc_mag(sample.acc, mag), sample))


# ENU -> the report's north-west-up frame: q_nwu = R_z(-90°) ⊗ q_enu (a constant rotation of
# the world, so the update is the report's, term by term, and equals other implementations).
_SQH = 0.7071067811865476


def _to_nwu(q: Array) -> Array:
    return quat_mul(jnp.array([_SQH, 0.0, 0.0, -_SQH], q.dtype), q)


def _to_enu(q: Array) -> Array:
    return quat_mul(jnp.array([_SQH, 0.0, 0.0, _SQH], q.dtype), q)


def _objective(q: Array, a: Array, m: Array | None, bx: Array, bz: Array) -> Array:
    """½|f|² with the report's f_g (Eq. 25) and f_b (Eq. 29), NWU, ``q = (q1, q2, q3, q4)``."""
    w, x, y, z = q[0], q[1], q[2], q[3]
    fg = jnp.stack(
        [
            2.0 * (x * z - w * y) - a[0],
            2.0 * (w * x + y * z) - a[1],
            2.0 * (0.5 - x * x - y * y) - a[2],
        ]
    )
    cost = 0.5 * jnp.sum(fg * fg)
    if m is not None:
        fb = jnp.stack(
            [
                2.0 * bx * (0.5 - y * y - z * z) + 2.0 * bz * (x * z - w * y) - m[0],
                2.0 * bx * (x * y - w * z) + 2.0 * bz * (w * x + y * z) - m[1],
                2.0 * bx * (w * y + x * z) + 2.0 * bz * (0.5 - x * x - y * y) - m[2],
            ]
        )
        cost = cost + 0.5 * jnp.sum(fb * fb)
    return cost


def madgwick_step(
    config: MadgwickConfig, state: MadgwickState, sample: ImuSample
) -> tuple[MadgwickState, FilterOut]:
    """One Madgwick update: ``q̇ = ½ q ⊗ (0, ω) − β ∇/|∇|``, integrated over ``dt``.

    ``∇ = Jᵀ f`` is the gradient of ``½|f|²`` (automatic differentiation of the report's
    polynomials, reference field held constant). A zero accelerometer sample skips the
    correction; a zero magnetometer sample falls back to the 6-axis objective, as in the report.
    """
    dtype = state.q.dtype
    q = _to_nwu(state.q)
    acc, gyr, dt = sample.acc.astype(dtype), sample.gyr.astype(dtype), sample.dt.astype(dtype)
    beta = jnp.asarray(config.beta, dtype)
    omega = jnp.concatenate([jnp.zeros((1,), dtype), gyr])
    q_dot = 0.5 * quat_mul(q, omega)

    a_hat, a_ok = safe_unit(acc)
    m_hat = None
    bx = bz = jnp.zeros((), dtype)
    if config.use_mag:
        assert sample.mag is not None  # checked by run/step: use_mag needs a magnetometer
        m_hat, m_ok = safe_unit(sample.mag.astype(dtype))
        h = quat_rotate_fast(q, m_hat)
        # b enters the inner gradient as a constant (an argument); the outer derivative through
        # b (e.g. with respect to beta) is kept
        bx = jnp.where(m_ok, safe_norm(h[:2]), 0.0)
        bz = jnp.where(m_ok, h[2], 0.0)
        m_hat = jnp.where(m_ok, m_hat, 0.0)  # zero field sample: the 6-axis objective
    grad = jax.grad(_objective)(q, a_hat, m_hat, bx, bz)
    step_dir, _ = safe_unit(grad)
    # At exact agreement the gradient is rounding noise and its direction random: no step there
    # (the report normalises unconditionally; this only differs below 1e3·eps).
    g_ok = safe_norm(grad) > 1e3 * jnp.finfo(dtype).eps
    q_dot = q_dot - jnp.where(a_ok & g_ok, beta, 0.0) * step_dir
    q_new = _to_enu(quat_normalize(q + q_dot * dt))
    out = FilterOut(
        q_world_sensor=quat_canonical(q_new),
        bias_rad_s=jnp.zeros((3,), dtype),
        rest=jnp.zeros((), bool),
        mag_disturbed=jnp.zeros((), bool),
    )
    return MadgwickState(q=q_new), out


MADGWICK = FilterDef(MadgwickConfig, madgwick_init, madgwick_step)
"""The filter's contract (see :class:`~._common.FilterDef`)."""
