"""Sensor error models (accelerometer, gyroscope, magnetometer) and their pure application.

Each model maps the values a trial holds for a sensor (its *input unit*: nominal m/s², rad/s,
µT, or raw counts ``"a.u."``) to calibrated SI values in the sensor frame:

- accelerometer: ``a = A (u_a - b_a)``; ``A`` (3×3) folds scale and misalignment,
- gyroscope: ``w = G (u_w - b_w - K_ga a)``; ``K_ga`` (3×3) is the g-sensitivity (input gyro
  units per m/s² of calibrated specific force),
- magnetometer: ``m = S (u_m - b_m)``; ``b_m`` the hard iron, ``S`` (3×3, symmetric positive
  definite) the soft iron, ``field_ut`` the local field magnitude the sweep was fitted to.

This is the Ferraris model (Ferraris et al., Sens. Actuators A 1995,
doi:10.1016/0924-4247(95)00929-R) written with the inverses folded: ``A = R_a^-1 K_a^-1``,
``G = R_g^-1 K_g^-1``. All functions broadcast over leading axes and follow the input dtype.
"""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp

from .._custom_types import Array, ArrayLike, Float

__all__ = [
    "AccCalibration",
    "GyrCalibration",
    "MagCalibration",
    "apply_acc",
    "apply_gyr",
    "apply_mag",
]


class AccCalibration(eqx.Module):
    """Accelerometer model ``a = matrix @ (u - bias)``.

    Attributes:
        bias: ``(3,)`` in the input unit.
        matrix: ``(3, 3)`` input unit → m/s².
        input_unit: unit of the values it applies to (static), e.g. ``"m/s^2"`` or ``"a.u."``.
    """

    bias: Float[Array, "3"]
    matrix: Float[Array, "3 3"]
    input_unit: str = eqx.field(static=True, default="m/s^2")


class GyrCalibration(eqx.Module):
    """Gyroscope model ``w = matrix @ (u - bias - g_sensitivity @ a_calibrated)``.

    Attributes:
        bias: ``(3,)`` in the input unit.
        matrix: ``(3, 3)`` input unit → rad/s.
        g_sensitivity: ``(3, 3)`` input unit per m/s² of calibrated specific force.
        input_unit: static, e.g. ``"rad/s"`` or ``"a.u."``.
    """

    bias: Float[Array, "3"]
    matrix: Float[Array, "3 3"]
    g_sensitivity: Float[Array, "3 3"]
    input_unit: str = eqx.field(static=True, default="rad/s")


class MagCalibration(eqx.Module):
    """Magnetometer model ``m = alignment @ soft_iron @ (u - hard_iron)``.

    Attributes:
        hard_iron: ``(3,)`` in the input unit.
        soft_iron: ``(3, 3)`` symmetric positive definite, input unit → µT.
        field_ut: ``()`` local field magnitude (µT) that ``|m|`` was fitted to.
        input_unit: static, e.g. ``"uT"`` or ``"a.u."``.
        alignment: ``(3, 3)`` rotation from the magnetometer's calibrated axes to the
            accelerometer/gyroscope axes (:func:`~jaxmocap.calibrate.fit_mag_alignment`), or
            ``None`` (identity: what an ellipsoid fit alone gives).
    """

    hard_iron: Float[Array, "3"]
    soft_iron: Float[Array, "3 3"]
    field_ut: Float[Array, ""]
    input_unit: str = eqx.field(static=True, default="uT")
    alignment: Float[Array, "3 3"] | None = None


def _mv(m: Float[Array, "3 3"], v: Float[Array, "*b 3"]) -> Float[Array, "*b 3"]:
    return jnp.einsum("ij,...j->...i", m, v)


def _lead(v: Float[Array, "3"], x: Float[Array, "*b 3"]) -> Float[Array, "*b 3"]:
    # explicit broadcast (the test-suite raises on implicit rank promotion)
    return jnp.broadcast_to(v, x.shape)


def apply_acc(cal: AccCalibration, acc: Float[ArrayLike, "*b 3"]) -> Float[Array, "*b 3"]:
    """Calibrated specific force (m/s², sensor frame) from ``(..., 3)`` readings."""
    acc = jnp.asarray(acc)
    dt = acc.dtype
    return _mv(cal.matrix.astype(dt), acc - _lead(cal.bias.astype(dt), acc))


def apply_gyr(
    cal: GyrCalibration, gyr: Float[ArrayLike, "*b 3"], acc_calibrated: Float[ArrayLike, "*b 3"]
) -> Float[Array, "*b 3"]:
    """Calibrated angular rate (rad/s, sensor frame) from ``(..., 3)`` readings.

    ``acc_calibrated`` (m/s², same shape) feeds the g-sensitivity term; pass zeros if unknown.
    """
    gyr = jnp.asarray(gyr)
    dt = gyr.dtype
    a = jnp.asarray(acc_calibrated, dt)
    u = gyr - _lead(cal.bias.astype(dt), gyr) - _mv(cal.g_sensitivity.astype(dt), a)
    return _mv(cal.matrix.astype(dt), u)


def apply_mag(cal: MagCalibration, mag: Float[ArrayLike, "*b 3"]) -> Float[Array, "*b 3"]:
    """Calibrated magnetic field (µT, sensor frame) from ``(..., 3)`` readings."""
    mag = jnp.asarray(mag)
    dt = mag.dtype
    m = _mv(cal.soft_iron.astype(dt), mag - _lead(cal.hard_iron.astype(dt), mag))
    return m if cal.alignment is None else _mv(cal.alignment.astype(dt), m)
