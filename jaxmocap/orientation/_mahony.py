"""Mahony's explicit complementary filter on SO(3) with proportional-integral bias estimation.

With ``q = q_world_sensor`` and the measured directions ``v_i`` (sensor frame) of known world
vectors, the correction rate is ``ω_mes = Σ_i k_i v_i × v̂_i`` with ``v̂_i = R(q)ᵀ v_i^world``;
then ``q̇ = ½ q ⊗ (0, ω_y − b̂ + k_P ω_mes)`` and ``b̂̇ = −k_I ω_mes`` (Mahony, Hamel, Pflimlin,
Eq. 32 and 47, "explicit complementary filter with bias correction"). The vectors used are the
world vertical (from the accelerometer, ``k = 1``) and, with ``use_mag``, the magnetic field
(``k = k_mag``) whose reference ``(0, |h_xy|, h_z)`` is rebuilt from the current estimate, so that
the field's inclination is never fitted. Discretisation: each sample first propagates with
``ω_y − b̂`` and then applies ``k_P ω_mes`` computed from that prediction and the same sample.
With ``mag_heading_only`` the magnetometer term is
further projected on the sensor's estimated vertical, so a disturbed field can turn the heading
but never tilt the estimate.

Reference:
    R. Mahony, T. Hamel, J.-M. Pflimlin, "Nonlinear complementary filters on the special
    orthogonal group", IEEE Trans. Automatic Control 53(5), 2008, doi:10.1109/TAC.2008.923738.
"""

from __future__ import annotations

from typing import NamedTuple

import equinox as eqx
import jax.numpy as jnp

from .._custom_types import Array, Float
from .._rotations import quat_canonical
from ._common import (
    FilterDef,
    FilterOut,
    ImuSample,
    back_rotate,
    integrate_gyro,
    quat_from_acc_mag,
    quat_rotate_fast,
    quat_rotate_inv,
    safe_norm,
    safe_unit,
)

__all__ = ["MahonyConfig", "MahonyState", "mahony_init", "mahony_step", "MAHONY"]


class MahonyConfig(eqx.Module):
    """Mahony filter settings (traced gains, static choices).

    Attributes:
        kp: proportional gain ``k_P`` in rad/s (the crossover of the complementary filter).
        ki: integral gain ``k_I`` in rad/s² (bias estimation; 0 disables it).
        k_mag: relative weight of the magnetometer direction (the accelerometer's is 1).
        bias_clip_rad_s: bound on each component of the bias estimate (anti wind-up).
        use_mag: use the magnetometer (static).
        mag_heading_only: let the magnetometer correct the heading only (static).
    """

    kp: Float[Array, ""] = eqx.field(default=1.0, converter=jnp.asarray)
    ki: Float[Array, ""] = eqx.field(default=0.01, converter=jnp.asarray)
    k_mag: Float[Array, ""] = eqx.field(default=1.0, converter=jnp.asarray)
    bias_clip_rad_s: Float[Array, ""] = eqx.field(default=0.1, converter=jnp.asarray)
    use_mag: bool = eqx.field(static=True, default=True)
    mag_heading_only: bool = eqx.field(static=True, default=True)


class MahonyState(NamedTuple):
    """``q``: ``(4,)`` ``q_world_sensor``; ``bias``: ``(3,)`` gyroscope bias estimate, rad/s."""

    q: Float[Array, "4"]
    bias: Float[Array, "3"]


def mahony_init(config: MahonyConfig, sample: ImuSample) -> MahonyState:
    """State just before ``sample``: tilt from it, heading from its magnetometer, zero bias,
    rotated back by ``gyr·dt`` so that ``step(sample)`` lands on that attitude."""
    mag = sample.mag if config.use_mag else None
    q = back_rotate(quat_from_acc_mag(sample.acc, mag), sample)
    return MahonyState(q=q, bias=jnp.zeros((3,), q.dtype))


def mahony_step(
    config: MahonyConfig, state: MahonyState, sample: ImuSample
) -> tuple[MahonyState, FilterOut]:
    """One update of the explicit complementary filter (Mahony et al. 2008, Eq. 47)."""
    q, bias = state
    dtype = q.dtype
    acc, gyr, dt = sample.acc.astype(dtype), sample.gyr.astype(dtype), sample.dt.astype(dtype)
    kp = jnp.asarray(config.kp, dtype)
    ki = jnp.asarray(config.ki, dtype)

    # predict with the bias-corrected gyroscope first, then correct with the measurements of
    # the same instant (correcting the previous estimate instead leaves a lag of one sample)
    q = integrate_gyro(q, gyr - bias, dt)
    a_hat, a_ok = safe_unit(acc)
    ez = jnp.zeros((3,), dtype).at[2].set(1.0)
    up_s = quat_rotate_inv(q, ez)  # estimated world vertical in sensor coordinates
    w_mes = jnp.where(a_ok, jnp.cross(a_hat, up_s), 0.0)
    if config.use_mag:
        assert sample.mag is not None  # checked by run/step: use_mag needs a magnetometer
        m_hat, m_ok = safe_unit(sample.mag.astype(dtype))
        h = quat_rotate_fast(q, m_hat)
        b_world = jnp.stack([jnp.zeros((), dtype), safe_norm(h[:2]), h[2]])
        e_m = jnp.cross(m_hat, quat_rotate_inv(q, b_world))
        if config.mag_heading_only:
            e_m = jnp.dot(e_m, up_s) * up_s
        w_mes = w_mes + jnp.where(m_ok, jnp.asarray(config.k_mag, dtype) * e_m, 0.0)
    clip = jnp.asarray(config.bias_clip_rad_s, dtype)
    bias = jnp.clip(bias - ki * w_mes * dt, -clip, clip)
    q_new = integrate_gyro(q, kp * w_mes, dt)
    out = FilterOut(
        q_world_sensor=quat_canonical(q_new),
        bias_rad_s=bias,
        rest=jnp.zeros((), bool),
        mag_disturbed=jnp.zeros((), bool),
    )
    return MahonyState(q=q_new, bias=bias), out


MAHONY = FilterDef(MahonyConfig, mahony_init, mahony_step)
"""The filter's contract (see :class:`~._common.FilterDef`)."""
