"""The generic ``init``, ``step``, ``run`` and ``run_batched`` of the orientation filters, and
the one table they dispatch on.

:data:`FILTER_TABLE` maps each config type to its :class:`~._common.FilterDef` (the contract
of :mod:`._common`); it is written out here, once, and nothing adds to it at import time. A
config dispatches to the first type of its class's MRO in the table, so a subclass of a
filter's config runs that filter.
"""

from __future__ import annotations

import functools
from collections.abc import Mapping
from types import MappingProxyType
from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

from .._custom_types import ArrayLike, Float
from ._common import FilterDef, ImuSample
from ._madgwick import MADGWICK
from ._mahony import MAHONY
from ._vqf import VQF

__all__ = ["FILTER_TABLE", "FILTERS", "init", "step", "run", "run_batched"]

FILTER_TABLE: Mapping[type, FilterDef] = MappingProxyType(
    {fd.config_type: fd for fd in (MADGWICK, MAHONY, VQF)}
)
"""``{config type: FilterDef}`` of every filter :func:`run` knows (read-only)."""

FILTERS: tuple[type, ...] = tuple(FILTER_TABLE)
"""The filter config types shipped here (the contract test runs over all of them)."""


def _lookup(config) -> FilterDef:
    for t in type(config).__mro__:
        fd = FILTER_TABLE.get(t)
        if fd is not None:
            return fd
    raise ValueError(
        f"not an orientation filter config: {type(config).__name__} "
        f"(known: {', '.join(t.__name__ for t in FILTER_TABLE)})"
    )


def init(config, sample: ImuSample):
    """Filter state after the first sample (dispatch on ``type(config)``)."""
    return _lookup(config).init(config, sample)


def step(config, state, sample: ImuSample):
    """One update ``(state, sample) -> (state, FilterOut)`` (dispatch on ``type(config)``)."""
    return _lookup(config).step(config, state, sample)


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
    fd = _lookup(config)
    _check_config(config)
    acc, gyr, mag, dt = _check_inputs(acc, gyr, mag, dt, batch=False)
    _check_mag_choice(config, mag)
    if fd.single_scan is not None and state0 is None and not return_state:
        ys = fd.single_scan(config, acc, gyr, mag, dt, outputs)
        if ys is not None:
            return ys
    state, ys = _scan(fd.init, fd.step, config, acc, gyr, mag, dt, outputs, state0)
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
    fd = _lookup(config)
    _check_config(config)
    acc, gyr, mag, dt = _check_inputs(acc, gyr, mag, dt, batch=True)
    _check_mag_choice(config, mag)
    if fd.batched is not None or fd.batch_scan is not None:
        if not isinstance(dt, jax.core.Tracer) and bool(np.all((d := np.asarray(dt)) == d[:, :1])):
            dt = dt[:, 0]  # the same interval for every sequence: (T,)
        if fd.batch_scan is not None:
            return fd.batch_scan(config, acc, gyr, mag, dt, outputs)
        return _scan_prepared(fd.init, fd.batched, config, acc, gyr, mag, dt, outputs)
    vinit, vstep = _vmapped(fd.init, fd.step)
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
