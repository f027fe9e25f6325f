"""Madgwick's gradient-descent orientation filter (6-axis IMU and 9-axis MARG forms).

The orientation ``q = q_world_sensor`` is propagated with the gyroscope and pulled, at a rate
``β`` (rad/s), along the normalised gradient of ``½|f(q)|²`` where ``f`` stacks the mismatch
between the measured direction of the specific force and the world ``+z`` seen from the sensor,
``f_g = R(q)ᵀ e_z − â``, and (9-axis) between the measured field direction and the reference
field ``b = (0, |h_xy|, h_z)`` built from the current estimate, ``f_b = R(q)ᵀ b − m̂``
(``h = R(q) m̂``; north is world ``+y`` in the ENU frame used here, where Madgwick's report uses
x-north). The gradient is computed by automatic differentiation of ``½|f|²`` with ``b`` held
constant, which equals the report's closed-form ``Jᵀ f``.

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
    FilterOut,
    ImuSample,
    quat_from_acc_mag,
    quat_rotate_fast,
    quat_rotate_inv,
    register_filter,
    safe_norm,
    safe_unit,
)

__all__ = ["MadgwickConfig", "MadgwickState", "madgwick_init", "madgwick_step"]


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
    """Tilt from the first accelerometer sample, heading from the magnetometer (9-axis)."""
    mag = sample.mag if config.use_mag else None
    return MadgwickState(q=quat_from_acc_mag(sample.acc, mag).astype(sample.acc.dtype))


def _objective(q: Array, a_hat: Array, m_hat: Array | None, b_world: Array | None) -> Array:
    ez = jnp.zeros_like(a_hat).at[2].set(1.0)
    f = quat_rotate_inv(q, ez) - a_hat
    cost = 0.5 * jnp.sum(f * f)
    if m_hat is not None:
        fb = quat_rotate_inv(q, b_world) - m_hat
        cost = cost + 0.5 * jnp.sum(fb * fb)
    return cost


def madgwick_step(
    config: MadgwickConfig, state: MadgwickState, sample: ImuSample
) -> tuple[MadgwickState, FilterOut]:
    """One Madgwick update: ``q̇ = ½ q ⊗ (0, ω) − β ∇/|∇|``, integrated over ``dt``.

    A zero accelerometer (or magnetometer) sample skips that correction, as in the report.
    """
    q = state.q
    dtype = q.dtype
    acc, gyr, dt = sample.acc.astype(dtype), sample.gyr.astype(dtype), sample.dt.astype(dtype)
    beta = jnp.asarray(config.beta, dtype)
    omega = jnp.concatenate([jnp.zeros((1,), dtype), gyr])
    q_dot = 0.5 * quat_mul(q, omega)

    a_hat, a_ok = safe_unit(acc)
    m_hat = b_world = None
    if config.use_mag:
        m_hat, m_ok = safe_unit(sample.mag.astype(dtype))
        h = quat_rotate_fast(q, m_hat)
        b_world = jax.lax.stop_gradient(jnp.stack([jnp.zeros((), dtype), safe_norm(h[:2]), h[2]]))
        # a zero magnetometer sample: fall back to the 6-axis objective
        m_hat = jnp.where(m_ok, m_hat, 0.0)
        b_world = jnp.where(m_ok, b_world, 0.0)
    grad = jax.grad(_objective)(q, a_hat, m_hat, b_world)
    step_dir, g_ok = safe_unit(grad)
    q_dot = q_dot - jnp.where(a_ok & g_ok, beta, 0.0) * step_dir
    q_new = quat_normalize(q + q_dot * dt)
    out = FilterOut(
        q_world_sensor=quat_canonical(q_new),
        bias_rad_s=jnp.zeros((3,), dtype),
        rest=jnp.zeros((), bool),
        mag_disturbed=jnp.zeros((), bool),
    )
    return MadgwickState(q=q_new), out


register_filter(MadgwickConfig, madgwick_init, madgwick_step)
