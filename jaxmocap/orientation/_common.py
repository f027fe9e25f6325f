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

import functools
from collections.abc import Callable
from typing import Any, NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

from .._custom_types import Array, ArrayLike, Bool, Float
from .._rotations import _safe_atan2 as safe_atan2
from .._rotations import _safe_norm as safe_norm
from .._rotations import quat_canonical, quat_exp, quat_mul, quat_normalize

__all__ = [
    "ImuSample",
    "FilterOut",
    "quat_from_acc_mag",
    "register_filter",
    "init",
    "step",
    "run",
    "run_batched",
]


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
# the generic init / step / run, dispatching on the config type
# ---------------------------------------------------------------------------------------------

_REGISTRY: dict[type, tuple[Callable, Callable]] = {}
_BATCH_LAST: dict[type, tuple[Callable, Callable]] = {}
_BATCH_SCAN: dict[type, Callable] = {}
_SINGLE_SCAN: dict[type, Callable] = {}


def register_filter(
    config_type: type,
    init_fn: Callable,
    step_fn: Callable,
    *,
    batched: tuple[Callable, Callable] | None = None,
    batch_scan: Callable | None = None,
    single_scan: Callable | None = None,
) -> None:
    """Make :func:`init`, :func:`step`, :func:`run` and :func:`run_batched` accept a config type.

    ``batched = (prepare, update)``, if given, is what :func:`run_batched` uses instead of
    ``vmap(step_fn)``: ``prepare(config, dt, dtype)`` computes, before the scan and elementwise
    over ``dt`` (``(T,)`` when all sequences share the intervals, else ``(T, B)``), whatever
    depends only on the config and ``dt`` (filter coefficients, gains); ``update(config, pre,
    state, sample)`` is the step given one time step of that (``vmap``-ed over the batch). It
    must reproduce ``step_fn`` per sequence (the filter's tests check this).

    ``batch_scan(config, acc, gyr, mag, dt, outputs)``, if given, replaces the whole cohort scan
    of :func:`run_batched` (checked ``(T, B, 3)`` inputs, ``dt`` ``(T,)`` or ``(T, B)``, the
    same results as ``batched``); it takes precedence over ``batched``.

    ``single_scan(config, acc, gyr, mag, dt, outputs)``, if given, is tried first by
    :func:`run` (started from ``init``, final state not asked for) with ``(T, 3)`` inputs and
    ``(T,)`` intervals; it returns the result of ``run`` or ``None`` to fall back to the scan
    of ``step_fn`` (for a config whose steps it does not speed up).
    """
    _REGISTRY[config_type] = (init_fn, step_fn)
    if batched is not None:
        _BATCH_LAST[config_type] = batched
    else:
        _BATCH_LAST.pop(config_type, None)
    if batch_scan is not None:
        _BATCH_SCAN[config_type] = batch_scan
    else:
        _BATCH_SCAN.pop(config_type, None)
    if single_scan is not None:
        _SINGLE_SCAN[config_type] = single_scan
    else:
        _SINGLE_SCAN.pop(config_type, None)


def _lookup_batched(config) -> tuple[Callable, Callable] | None:
    for t in type(config).__mro__:
        if t in _REGISTRY:
            return _BATCH_LAST.get(t)
    return None


def _lookup_batch_scan(config) -> Callable | None:
    for t in type(config).__mro__:
        if t in _REGISTRY:
            return _BATCH_SCAN.get(t)
    return None


def _lookup_single_scan(config) -> Callable | None:
    for t in type(config).__mro__:
        if t in _REGISTRY:
            return _SINGLE_SCAN.get(t)
    return None


def _lookup(config) -> tuple[Callable, Callable]:
    for t in type(config).__mro__:
        if t in _REGISTRY:
            return _REGISTRY[t]
    raise ValueError(
        f"not an orientation filter config: {type(config).__name__} "
        f"(known: {', '.join(t.__name__ for t in _REGISTRY)})"
    )


def init(config, sample: ImuSample):
    """Filter state after the first sample (dispatch on ``type(config)``)."""
    return _lookup(config)[0](config, sample)


def step(config, state, sample: ImuSample):
    """One update ``(state, sample) -> (state, FilterOut)`` (dispatch on ``type(config)``)."""
    return _lookup(config)[1](config, state, sample)


def _float_dtype(*xs) -> Any:
    dts = [jnp.asarray(x).dtype for x in xs if x is not None]
    dt = jnp.result_type(*dts)
    return dt if jnp.issubdtype(dt, jnp.floating) else jnp.result_type(float)


def _check_inputs(acc, gyr, mag, dt, batch: bool):
    """Shape, dtype and finiteness checks outside jit; ``dt`` comes back as ``(T, *B)``."""
    dtype = _float_dtype(acc, gyr, mag)
    acc = jnp.asarray(acc, dtype)
    gyr = jnp.asarray(gyr, dtype)
    nlead = acc.ndim - 1
    want = "(T, B, 3)" if batch else "(T, 3)"
    if acc.ndim != (3 if batch else 2) or acc.shape[-1] != 3:
        raise ValueError(f"acc: expected shape {want}, got {tuple(acc.shape)}")
    if gyr.shape != acc.shape:
        raise ValueError(f"gyr: expected shape {tuple(acc.shape)} like acc, got {tuple(gyr.shape)}")
    if mag is not None:
        mag = jnp.asarray(mag, dtype)
        if mag.shape != acc.shape:
            raise ValueError(
                f"mag: expected shape {tuple(acc.shape)} like acc, got {tuple(mag.shape)}"
            )
    if acc.shape[0] < 1:
        raise ValueError("acc: at least one sample is needed")
    lead = acc.shape[:nlead]
    dt = jnp.asarray(dt, dtype)
    if dt.ndim == 0:
        dt = jnp.broadcast_to(dt, lead)
    elif dt.shape == lead[:1] and batch:
        dt = jnp.broadcast_to(dt[:, None], lead)
    if dt.shape != lead:
        raise ValueError(f"dt: expected a scalar or shape {lead}, got {tuple(dt.shape)}")
    # Loud errors for concrete bad data (skipped when traced, e.g. inside a user's jit).
    for name, x in (("acc", acc), ("gyr", gyr), ("mag", mag), ("dt", dt)):
        if x is None or isinstance(x, jax.core.Tracer):
            continue
        xn = np.asarray(x)
        bad = ~np.isfinite(xn)
        if bad.any():
            idx = np.argwhere(bad)[0]
            raise ValueError(
                f"{name}: non-finite value at sample {int(idx[0])} (index {tuple(idx)})"
            )
        if name == "dt" and (xn <= 0).any():
            idx = np.argwhere(xn <= 0)[0]
            raise ValueError(f"dt: must be > 0 s, got {xn[tuple(idx)]} at sample {int(idx[0])}")
    return acc, gyr, mag, dt


_OUTPUTS = ("q", "all", "last")


@eqx.filter_jit
def _scan(init_fn, step_fn, config, acc, gyr, mag, dt, outputs, state0):
    first = ImuSample(acc[0], gyr[0], None if mag is None else mag[0], dt[0])
    state = init_fn(config, first) if state0 is None else state0
    xs = ImuSample(acc, gyr, mag, dt)

    if outputs == "last":
        # carry the latest output so that nothing per-sample is stored
        shape = jax.eval_shape(lambda s, x: step_fn(config, s, x)[1], state, first)
        out0 = jax.tree.map(lambda a: jnp.zeros(a.shape, a.dtype), shape)

        def body_last(carry, x):
            s, out = step_fn(config, carry[0], x)
            return (s, out), None

        (state, ys), _ = lax.scan(body_last, (state, out0), xs)
        return state, ys

    def body(s, x):
        s, out = step_fn(config, s, x)
        return s, (out.q_world_sensor if outputs == "q" else out)

    return lax.scan(body, state, xs)


def run(
    config,
    acc: Float[ArrayLike, "time 3"],
    gyr: Float[ArrayLike, "time 3"],
    mag: Float[ArrayLike, "time 3"] | None = None,
    dt: Float[ArrayLike, "*time"] = 0.01,
    *,
    outputs: str = "q",
    state0=None,
    return_state: bool = False,
):
    """Run a filter over one sequence: ``init`` on sample 0, then ``lax.scan`` of ``step``.

    Args:
        config: a filter config (``MadgwickConfig``, ``MahonyConfig``, ``VqfConfig``).
        acc: ``(T, 3)`` specific force, m/s², sensor frame.
        gyr: ``(T, 3)`` angular rate, rad/s, sensor frame.
        mag: ``(T, 3)`` magnetic field, sensor frame, or ``None`` (6-axis).
        dt: sample interval in s, a scalar or ``(T,)`` (variable intervals).
        outputs: ``"q"`` → ``(T, 4)`` ``q_world_sensor``; ``"all"`` → :class:`FilterOut` of
            ``(T, ...)`` arrays; ``"last"`` → the final :class:`FilterOut` only (cheap for cohorts).
        state0: start from this state instead of ``init`` (continuing a recording).
        return_state: also return the final state, as ``(result, state)``.

    Returns:
        As chosen by ``outputs``; dtype follows the inputs. Raises ``ValueError`` for bad shapes,
        non-finite samples or ``dt <= 0`` (naming the array and sample) when called eagerly.
    """
    if outputs not in _OUTPUTS:
        raise ValueError(f"outputs must be one of {_OUTPUTS}, got {outputs!r}")
    init_fn, step_fn = _lookup(config)
    _check_config(config)
    acc, gyr, mag, dt = _check_inputs(acc, gyr, mag, dt, batch=False)
    _check_mag_choice(config, mag)
    single = _lookup_single_scan(config)
    if single is not None and state0 is None and not return_state:
        ys = single(config, acc, gyr, mag, dt, outputs)
        if ys is not None:
            return ys
    state, ys = _scan(init_fn, step_fn, config, acc, gyr, mag, dt, outputs, state0)
    return (ys, state) if return_state else ys


def run_batched(
    config,
    acc: Float[ArrayLike, "time batch 3"],
    gyr: Float[ArrayLike, "time batch 3"],
    mag: Float[ArrayLike, "time batch 3"] | None = None,
    dt: Float[ArrayLike, "..."] = 0.01,
    *,
    outputs: str = "q",
):
    """Run one filter config over ``B`` sequences at once, the batch inside the scan carry.

    Layout ``(T, B, 3)`` (time first): each scan step updates all ``B`` states together, which
    vectorises better on CPU than ``vmap(run)`` (layout ``(B, T, 3)``). ``dt`` is a scalar,
    ``(T,)`` or ``(T, B)``. To give each sequence its own gains, ``vmap`` :func:`run` instead.

    Returns:
        ``outputs="q"``: ``(T, B, 4)``; ``"all"``: :class:`FilterOut` of ``(T, B, ...)``;
        ``"last"``: :class:`FilterOut` of ``(B, ...)``.
    """
    if outputs not in _OUTPUTS:
        raise ValueError(f"outputs must be one of {_OUTPUTS}, got {outputs!r}")
    init_fn, step_fn = _lookup(config)
    _check_config(config)
    acc, gyr, mag, dt = _check_inputs(acc, gyr, mag, dt, batch=True)
    _check_mag_choice(config, mag)
    batched = _lookup_batched(config)
    batch_scan = _lookup_batch_scan(config)
    if batched is not None or batch_scan is not None:
        if not isinstance(dt, jax.core.Tracer) and bool(np.all((d := np.asarray(dt)) == d[:, :1])):
            dt = dt[:, 0]  # the same interval for every sequence: (T,)
        if batch_scan is not None:
            return batch_scan(config, acc, gyr, mag, dt, outputs)
        return _scan_prepared(init_fn, batched, config, acc, gyr, mag, dt, outputs)
    vinit, vstep = _vmapped(init_fn, step_fn)
    _, ys = _scan(vinit, vstep, config, acc, gyr, mag, dt, outputs, None)
    return ys


@eqx.filter_jit
def _scan_prepared(init_fn, batched, config, acc, gyr, mag, dt, outputs):
    """:func:`run_batched` with the per-step constants computed before the scan: layout
    ``(T, B, ...)``, ``vmap`` of ``update`` over ``B`` inside the scan body. ``dt`` is ``(T,)``
    when shared by all sequences (constants once per step, not per sequence), else ``(T, B)``."""
    prepare, update = batched
    shared = dt.ndim == 1
    dt0 = jnp.broadcast_to(dt[0], acc.shape[1:2])
    first = ImuSample(acc[0], gyr[0], None if mag is None else mag[0], dt0)
    state = jax.vmap(init_fn, in_axes=(None, 0))(config, first)
    xs = (ImuSample(acc, gyr, mag, dt), prepare(config, dt, acc.dtype))
    ax = None if shared else 0
    sample_axes: Any = ImuSample._make([0, 0, 0, ax])  # an in_axes spec, not a sample
    vupdate = jax.vmap(update, in_axes=(None, ax, 0, sample_axes))

    if outputs == "last":
        # carry the latest output so that nothing per-sample is stored
        x0 = jax.tree.map(lambda a: a[0], xs)
        shape = jax.eval_shape(lambda s, x: vupdate(config, x[1], s, x[0])[1], state, x0)
        out0 = jax.tree.map(lambda a: jnp.zeros(a.shape, a.dtype), shape)

        def body_last(carry, x):
            return vupdate(config, x[1], carry[0], x[0]), None

        (_, ys), _ = lax.scan(body_last, (state, out0), xs)
        return ys

    def body(s, x):
        s, out = vupdate(config, x[1], s, x[0])
        return s, (out.q_world_sensor if outputs == "q" else out)

    return lax.scan(body, state, xs)[1]


@functools.cache
def _vmapped(init_fn, step_fn):
    # cached so that the jitted scan sees the same (hashable) functions on every call
    return jax.vmap(init_fn, in_axes=(None, 0)), jax.vmap(step_fn, in_axes=(None, 0, 0))


def _check_mag_choice(config, mag) -> None:
    if getattr(config, "use_mag", False) and mag is None:
        raise ValueError(
            f"{type(config).__name__}(use_mag=True) needs mag samples; pass mag or use_mag=False"
        )


def _check_config(config) -> None:
    """Gains must be finite (concrete configs only; traced configs are the caller's business)."""
    for name, value in vars(config).items():
        if isinstance(value, jax.core.Tracer) or not hasattr(value, "dtype"):
            continue
        v = np.asarray(value)
        if not np.all(np.isfinite(v)):
            raise ValueError(f"{type(config).__name__}.{name}: must be finite, got {v}")
