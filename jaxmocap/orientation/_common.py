"""The shared contract of jaxmocap's orientation filters, and the helpers they share.

Every filter is a config ``eqx.Module`` (gains as traced array leaves, choices such as 6-axis
versus 9-axis as static fields) with three pure functions:

- ``init(config, sample) -> state``: the state just before the first sample (tilt from
  gravity, heading from the horizontal magnetic field when the filter uses the magnetometer,
  one gyroscope step back so that stepping that sample lands on the measured attitude);
- ``step(config, state, sample) -> (state, FilterOut)``: one sample, the same function that the
  live serial loop calls;
- ``run(config, acc, gyr, mag, dt)``: ``init`` on the first sample, then ``lax.scan`` of
  ``step`` over all samples (the first included, so output ``t`` has seen samples ``0..t``).

A filter states this in a :class:`FilterDef` (its ``init`` and ``step``, and optionally faster
whole-sequence scans), and :mod:`._run` holds the one table of them that :func:`run`,
:func:`run_batched`, :func:`init` and :func:`step` dispatch on.

``sample`` is an :class:`ImuSample` of ``acc (3,)`` m/s² (specific force, sensor frame),
``gyr (3,)`` rad/s, optional ``mag (3,)`` (any unit, only the direction and the norm relative to
its own reference are used) and ``dt ()`` s, the interval since the previous sample (variable
intervals are supported). Outputs are ``q_world_sensor`` in the ENU world of
:mod:`jaxmocap._conventions` (x east, y north, z up; magnetic north is taken as geographic
north), ``(w, x, y, z)``.

Batches: ``jax.vmap(run, ...)`` over sensors/trials at the call site, or :func:`run_batched` with
the batch inside the scan carry, layout ``(T, B, ...)``, which is faster on CPU.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any, NamedTuple

import jax.numpy as jnp

from .._custom_types import Array, ArrayLike, Bool, Float
from .._rotations import _safe_atan2 as safe_atan2
from .._rotations import _safe_norm as safe_norm
from .._rotations import quat_canonical, quat_exp, quat_mul, quat_normalize

__all__ = ["ImuSample", "FilterOut", "FilterDef", "quat_from_acc_mag"]


class ImuSample(NamedTuple):
    """One inertial sample (any leading batch shape in :func:`run_batched`).

    Attributes:
        acc: ``(3,)`` specific force, m/s², sensor frame.
        gyr: ``(3,)`` angular rate, rad/s, sensor frame.
        mag: ``(3,)`` magnetic field (µT or any unit), sensor frame, or ``None`` (6-axis use).
        dt: ``()`` seconds since the previous sample.
    """

    acc: Float[Array, "*b 3"]
    gyr: Float[Array, "*b 3"]
    mag: Float[Array, "*b 3"] | None
    dt: Float[Array, "*b"]


class FilterOut(NamedTuple):
    """What every filter reports per sample (filters without a feature report zeros/False).

    Attributes:
        q_world_sensor: ``(4,)`` orientation, ENU world, ``(w, x, y, z)``, ``w >= 0``.
        bias_rad_s: ``(3,)`` estimated gyroscope bias (rad/s, sensor frame; subtract it).
        rest: ``()`` bool, rest detected.
        mag_disturbed: ``()`` bool, magnetic disturbance detected (magnetometer not trusted).
    """

    q_world_sensor: Float[Array, "*b 4"]
    bias_rad_s: Float[Array, "*b 3"]
    rest: Bool[Array, "*b"]
    mag_disturbed: Bool[Array, "*b"]


# ---------------------------------------------------------------------------------------------
# small numerics shared by the filters (all finite under grad, see comments)
# ---------------------------------------------------------------------------------------------


def safe_unit(x: Array) -> tuple[Array, Array]:
    """``x/|x|`` and a flag ``|x| > 0`` (the unit vector is 0 where ``x`` is 0, never ``nan``)."""
    n = safe_norm(x, keepdims=True)
    ok = n > 0.0
    return jnp.where(ok, x / jnp.where(ok, n, 1.0), 0.0), ok[..., 0]


def unit(v: Array) -> Array:
    """``v`` scaled to unit length along its last axis (no guard: for vectors known nonzero)."""
    return v / jnp.linalg.norm(v, axis=-1, keepdims=True)


def wrap_pi(a: Array) -> Array:
    """Angle wrapped to ``(-π, π]``."""
    return a - 2.0 * jnp.pi * jnp.round(a / (2.0 * jnp.pi))


def quat_rotate_inv(q: Array, v: Array) -> Array:
    """``q* ⊗ v ⊗ q``: a world vector expressed in the sensor frame (``R(q)^T v``)."""
    w = q[..., :1]
    u = -q[..., 1:]
    t = 2.0 * jnp.cross(u, v)
    return v + w * t + jnp.cross(u, t)


def quat_rotate_fast(q: Array, v: Array) -> Array:
    """``q ⊗ v ⊗ q*`` without the shape checks of the public function (inner loops)."""
    w = q[..., :1]
    u = q[..., 1:]
    t = 2.0 * jnp.cross(u, v)
    return v + w * t + jnp.cross(u, t)


def quat_z(angle: Array) -> Array:
    """Rotation by ``angle`` (rad) about the world vertical, ``(..., 4)``."""
    h = 0.5 * angle
    z = jnp.zeros_like(h)
    return jnp.stack([jnp.cos(h), z, z, jnp.sin(h)], axis=-1)


def integrate_gyro(q: Array, gyr: Array, dt: Array) -> Array:
    """``q ⊗ exp(gyr·dt/2)``: exact integration of a constant body rate over ``dt``."""
    return quat_normalize(quat_mul(q, quat_exp(gyr * dt[..., None])))


def back_rotate(q: Array, sample: ImuSample) -> Array:
    """``q ⊗ exp(−gyr·dt)``: the attitude one gyroscope step before ``sample``.

    ``init(config, sample)`` returns the state *before* ``sample``, so that ``run`` can step
    through every sample, the first included, and its first output is the attitude measured at
    that first sample (and not one gyroscope step past it).
    """
    dtype = sample.acc.dtype
    q = jnp.asarray(q, dtype)
    return quat_normalize(
        quat_mul(q, quat_exp(-sample.gyr.astype(dtype) * sample.dt.astype(dtype)))
    )


def quat_from_acc_mag(acc: ArrayLike, mag: ArrayLike | None = None) -> Float[Array, "*b 4"]:
    """``q_world_sensor`` from one accelerometer (and magnetometer) sample, ENU world.

    Tilt makes the measured specific force point to world ``+z``; with ``mag``, the heading puts
    the horizontal part of the field on world ``+y`` (north). Without ``mag`` the heading is the
    smallest rotation from the sensor frame (no yaw about the vertical is added).

    Args:
        acc: ``(..., 3)`` specific force, m/s², sensor frame (any nonzero length).
        mag: ``(..., 3)`` magnetic field, sensor frame, or ``None``.

    Returns:
        ``(..., 4)`` unit quaternion, ``w >= 0``.
    """
    acc = jnp.asarray(acc)
    z_s, _ = safe_unit(acc)  # world up, in sensor coordinates
    ez = jnp.zeros_like(z_s).at[..., 2].set(1.0)
    # shortest arc taking z_s to e_z (tilt only): (1 + d, z_s × e_z), normalised
    d = z_s[..., 2:3]
    c = jnp.cross(z_s, ez)
    anti = d < -1.0 + 1e-6
    q_tilt = jnp.where(
        anti,
        jnp.concatenate([jnp.zeros_like(d), jnp.ones_like(d), jnp.zeros_like(c[..., :2])], -1),
        jnp.concatenate([1.0 + d, c], -1),
    )
    q = quat_normalize(q_tilt)
    if mag is not None:
        m_w = quat_rotate_fast(q, jnp.asarray(mag, dtype=acc.dtype))
        # heading correction: rotate the horizontal field onto +y (north)
        q = quat_mul(quat_z(safe_atan2(m_w[..., 0], m_w[..., 1])), q)
    return quat_canonical(quat_normalize(q))


# ---------------------------------------------------------------------------------------------
# the contract
# ---------------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class FilterDef:
    """What one orientation filter gives :func:`run` and :func:`run_batched`.

    Each filter module defines one (``_madgwick.MADGWICK``, ``_mahony.MAHONY``, ``_vqf.VQF``);
    the table of them is ``_run.FILTER_TABLE``, written out in one place.

    Attributes:
        config_type: the config ``eqx.Module`` (subclasses dispatch here too).
        init: ``init(config, sample) -> state``, the state just before ``sample``.
        step: ``step(config, state, sample) -> (state, FilterOut)``, one sample; the function
            the live loop calls.
        batched: ``(prepare, update)``, or ``None`` for ``vmap(step)``: what
            :func:`run_batched` scans instead of ``vmap(step)``. ``prepare(config, dt, dtype)``
            computes, before the scan and elementwise over ``dt`` (``(T,)`` when all sequences
            share the intervals, else ``(T, B)``), whatever depends only on the config and
            ``dt`` (filter coefficients, gains); ``update(config, pre, state, sample)`` is the
            step given one time step of that (``vmap``-ed over the batch). It must reproduce
            ``step`` per sequence (the filter's tests check this).
        batch_scan: ``batch_scan(config, acc, gyr, mag, dt, outputs)``, or ``None``: the whole
            cohort scan of :func:`run_batched` (checked ``(T, B, 3)`` inputs, ``dt`` ``(T,)``
            or ``(T, B)``, the same results as ``batched``); it takes precedence over
            ``batched``.
        single_scan: ``single_scan(config, acc, gyr, mag, dt, outputs)``, or ``None``: tried
            first by :func:`run` (started from ``init``, final state not asked for) with
            ``(T, 3)`` inputs and ``(T,)`` intervals; it returns the result of ``run``, or
            ``None`` to fall back to the scan of ``step`` (for a config whose steps it does
            not speed up).
    """

    config_type: type
    init: Callable[..., Any]
    step: Callable[..., tuple[Any, FilterOut]]
    batched: tuple[Callable[..., Any], Callable[..., Any]] | None = None
    batch_scan: Callable[..., Any] | None = None
    single_scan: Callable[..., Any] | None = None
