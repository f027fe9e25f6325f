"""The orientation stage of a length bucket: every sensor of every trial in one filter call.

A cohort's trials of one length bucket (:func:`jaxmocap.pipeline.bucket_length`) are padded at
the end to the bucket's ``T`` samples and their sensors stacked along the batch axis, so that a
causal orientation filter runs over all of them in one :func:`jaxmocap.orientation.run_batched`
call (the batch inside the scan carry): one long vectorised scan instead of one per trial.
On one device the VQF-class filter runs in time blocks of :data:`ORIENT_BLOCK` samples with
its state carried over (:func:`orient_blocks`), so it compiles once per batch width for every
bucket; other filters compile once per bucket and batch width. Where ``jax.devices()`` has
several devices the batch axis is sharded over them (``NamedSharding``,
``PartitionSpec(None, "b", None)``); the sequences never interact, so the split needs no
communication and gives the one-device result.

The orientations are handed to :func:`jaxmocap.pipeline.process` (its private
``_q_world_sensor``), which runs the remaining stages per trial exactly as without batching.
Padding repeats each trial's last sample (and takes its sampling intervals from the group's
longest trial, :func:`_shared_padding_dt`), which never changes a causal filter's earlier
outputs; the offline smoother is not causal and is left to ``process``.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

__all__ = ["ORIENT_BLOCK", "batch_width", "bucket_orientations", "orient_batched", "orient_blocks"]

ORIENT_BLOCK = 1024
"""Samples per call of the blocked orientation scan (:func:`orient_blocks`): the filter runs
block by block with its state carried over, so one compilation serves every trial length; a
trial's last block is padded (at most ``ORIENT_BLOCK - 1`` samples, 10 s at 100 Hz)."""


def _mesh_sharding(devices: Sequence[Any], ndim: int):
    from jax.sharding import Mesh, NamedSharding, PartitionSpec

    spec = PartitionSpec(None, "b", *([None] * (ndim - 2)))
    return NamedSharding(Mesh(np.array(list(devices)), ("b",)), spec)


def orient_batched(
    ocfg: Any,
    acc: np.ndarray,
    gyr: np.ndarray,
    mag: np.ndarray | None,
    dt: np.ndarray,
    *,
    devices: Sequence[Any] | None = None,
) -> np.ndarray:
    """``q_world_sensor`` ``(T, B, 4)`` of ``B`` sequences by one causal filter call.

    Args:
        ocfg: a causal filter config of :mod:`jaxmocap.orientation` (not the smoother).
        acc: ``(T, B, 3)`` specific force, m/s², sensor frames.
        gyr: ``(T, B, 3)`` angular rate, rad/s, sensor frames.
        mag: ``(T, B, 3)`` magnetic field (any unit) or ``None`` (6-axis).
        dt: ``(T, B)`` sampling intervals, s.
        devices: devices to shard the batch over (default ``jax.devices()``); with one, no
            sharding.

    ``B`` is padded with copies of the last sequence (dropped from the result) to
    :func:`batch_width` (at most 25 % more, four widths per doubling) and to a multiple of the
    number of devices, so that the chunks of a cohort's buckets share a few batch sizes
    (compilations) instead of one each.

    Returns:
        ``(T, B, 4)`` NumPy array, ``(w, x, y, z)``; equal to running each sequence alone.
    """
    import jax

    from .orientation._trial_orientation import run_batched_jit

    devices = list(jax.devices() if devices is None else devices)
    t, b = acc.shape[:2]
    if gyr.shape != (t, b, 3) or acc.shape != (t, b, 3) or dt.shape != (t, b):
        raise ValueError(
            f"orient_batched: acc, gyr (T, B, 3) and dt (T, B) expected; got {acc.shape}, "
            f"{gyr.shape}, {dt.shape}"
        )
    if mag is not None and mag.shape != (t, b, 3):
        raise ValueError(f"orient_batched: mag must be (T, B, 3) = {(t, b, 3)}, got {mag.shape}")
    n_dev = len(devices)
    width = batch_width(b)
    width += -width % max(n_dev, 1)
    extra = width - b

    def widen(x):
        if x is None or extra == 0:
            return x
        return np.concatenate([x, np.repeat(x[:, -1:], extra, axis=1)], axis=1)

    acc, gyr, mag, dt = (widen(x) for x in (acc, gyr, mag, dt))
    if n_dev <= 1:
        q = orient_blocks(ocfg, acc, gyr, mag, dt)
        if q is not None:
            return q[:, :b]
        return np.asarray(run_batched_jit(ocfg, acc, gyr, mag, dt))[:, :b]
    if np.all(dt == dt[:, :1]):
        dt_d = jax.device_put(dt[:, 0], _replicated(devices))  # one interval for all: (T,)
    else:
        dt_d = jax.device_put(dt, _mesh_sharding(devices, 2))
    sh = _mesh_sharding(devices, 3)
    args = [jax.device_put(x, sh) if x is not None else None for x in (acc, gyr, mag)]
    q = run_batched_jit(ocfg, args[0], args[1], args[2], dt_d)
    return np.asarray(q)[:, :b]


def orient_blocks(
    ocfg: Any,
    acc: np.ndarray,
    gyr: np.ndarray,
    mag: np.ndarray | None,
    dt: np.ndarray,
    *,
    block: int | None = None,
) -> np.ndarray | None:
    """``q_world_sensor`` ``(T, B, 4)`` of :func:`jaxmocap.orientation.run_batched`, run in
    time blocks of ``block`` samples with the filter state carried from block to block.

    The VQF-class filter is causal and its cohort scan
    (:func:`jaxmocap.orientation._vqf_fast.vqf_block_scan`) starts from a given state, so the
    blocks give the whole-array scan's result (the same operations in the same order) while
    compiling once per batch width and config instead of once per length bucket. The last
    block is padded by repeating the last sample (and interval), which never reaches earlier
    outputs; the padding is trimmed.

    Args:
        ocfg, acc, gyr, mag, dt: as in :func:`orient_batched` (finite samples; ``dt`` ``(T, B)``).
        block: samples per call (default :data:`ORIENT_BLOCK`).

    Returns:
        ``(T, B, 4)`` NumPy array, or ``None`` for a config without a blocked scan (other
        filters, ``VqfConfig(correction_every > 1)``): the caller runs the whole array.
    """
    import jax

    from .orientation._run import _check_config, _check_mag_choice, _lookup
    from .orientation._vqf import VQF
    from .orientation._vqf_fast import vqf_block_init, vqf_block_scan

    if _lookup(ocfg) is not VQF or ocfg.correction_every != 1:
        return None
    block = ORIENT_BLOCK if block is None else int(block)
    _check_config(ocfg)
    _check_mag_choice(ocfg, mag)
    if not np.all(np.isfinite(dt)) or np.any(dt <= 0):
        raise ValueError("orient_blocks: dt must be finite and > 0 s")
    # the dtype run_batched computes in (without jnp.asarray, which compiles per shape)
    dtype = np.result_type(*(x.dtype for x in (acc, gyr, mag) if x is not None))
    dtype = jax.dtypes.canonicalize_dtype(dtype if np.issubdtype(dtype, np.floating) else float)
    n = acc.shape[0]
    if np.all(dt == dt[:, :1]):
        dt = dt[:, 0]  # the same interval for every sequence: (T,), as run_batched
    n_blocks = -(-n // block)

    def piece(x, t0):
        if x is None:
            return None
        x = x[t0 : t0 + block]
        if x.shape[0] < block:  # the last block: its last sample repeated
            x = np.concatenate([x, np.repeat(x[-1:], block - x.shape[0], axis=0)])
        return np.asarray(x, dtype=np.dtype(dtype))  # NumPy: jnp.asarray compiles per shape

    packed = vqf_block_init(ocfg, *(piece(x, 0) for x in (acc, gyr, mag, dt)))
    qs = []
    for k in range(n_blocks):
        packed, q = vqf_block_scan(
            ocfg, packed, *(piece(x, k * block) for x in (acc, gyr, mag, dt))
        )
        qs.append(q)
    return np.concatenate([np.asarray(q) for q in qs])[:n]


def batch_width(b: int) -> int:
    """The batch width ``>= b`` that ``b`` sequences are padded to: ``b`` itself up to 8, else
    the smallest of ``5/8, 6/8, 7/8, 1`` times the next power of two (padding at most 25 %:
    a power of two alone wasted up to half of a batch's filter work)."""
    if b <= 8:
        return max(1, b)
    p = 1 << (b - 1).bit_length()
    return next(w for w in (5 * p // 8, 6 * p // 8, 7 * p // 8, p) if w >= b)


def _replicated(devices: Sequence[Any]):
    from jax.sharding import Mesh, NamedSharding, PartitionSpec

    return NamedSharding(Mesh(np.array(list(devices)), ("b",)), PartitionSpec())


def _trial_arrays(
    trial, config
) -> tuple[Any, np.ndarray, np.ndarray, np.ndarray | None, np.ndarray]:
    """What :func:`jaxmocap.pipeline.process` gives its orientation filter for ``trial``:
    ``(ocfg, acc (T, P, 3), gyr (T, P, 3), mag (T, P, 3) | None, dt (T,))``."""
    from ._conventions import PLACEMENTS
    from .orientation._trial_orientation import orientation_inputs

    placements = tuple(p for p in PLACEMENTS if p in trial.sensors)
    t = np.asarray(trial.time_s, dtype=float)
    dt = np.diff(t, prepend=t[0] - 1.0 / trial.sampling_rate_hz)
    ocfg, acc, gyr, mag = orientation_inputs(trial, config.orientation, config.use_mag, placements)
    return ocfg, acc, gyr, mag, dt


def _shared_padding_dt(dts: Sequence[np.ndarray], n_pad: int) -> np.ndarray:
    """``(n_pad,)`` intervals for the padding of every trial of a group: the longest trial's
    own, then its last one repeated.

    What a causal filter is given after a trial's end never reaches the trial's outputs, so
    any positive interval will do there. Taking them from one trial (instead of repeating each
    trial's last interval) leaves the ``(T, B)`` intervals equal across the batch wherever the
    trials' own intervals agree (trials sampled on one clock), and
    :func:`jaxmocap.orientation.run_batched` then computes the filter constants once per step
    for all sequences (``dt`` ``(T,)``) instead of once per sequence and step (which costs a
    ``(K, T, B)`` constants array and a slower scan).
    """
    ref = max(dts, key=lambda d: d.shape[0])
    return np.concatenate([ref, np.repeat(ref[-1:], n_pad - ref.shape[0])])


def bucket_orientations(
    trials: Sequence[Any],
    config: Any,
    n_pad: int,
    *,
    devices: Sequence[Any] | None = None,
) -> list[np.ndarray | None]:
    """Orientations of the trials of one length bucket, all sensors in one batched call.

    Args:
        trials: :class:`~jaxmocap.Trial` s, each at most ``n_pad`` samples long.
        config: :class:`~jaxmocap.pipeline.ProcessConfig`.
        n_pad: the bucket's length (samples); every trial is padded at the end to it (last
            sample repeated).
        devices: see :func:`orient_batched`.

    Returns:
        Per trial, ``q_world_sensor`` ``(T_i, P_i, 4)`` (the trial's own samples and
        placements, in :data:`jaxmocap.PLACEMENTS` order), or ``None`` where the trial is left
        to :func:`jaxmocap.pipeline.process` (the offline smoother, non-finite samples, a
        trial longer than ``n_pad``). Trials whose filter configs differ (e.g. one without
        magnetometers) run in separate calls, one per config.
    """
    from .orientation import SmootherConfig

    out: list[np.ndarray | None] = [None] * len(trials)
    groups: dict[str, list[tuple[int, Any, tuple[np.ndarray, ...]]]] = {}
    for i, trial in enumerate(trials):
        ocfg, acc, gyr, mag, dt = _trial_arrays(trial, config)
        n = acc.shape[0]
        if isinstance(ocfg, SmootherConfig) or n > n_pad or n < 2:
            continue
        arrays = (acc, gyr) if mag is None else (acc, gyr, mag)
        if not all(np.isfinite(a).all() for a in arrays):
            continue  # process() reports it by name
        key = repr(ocfg)
        groups.setdefault(key, []).append((i, ocfg, (acc, gyr, mag, dt)))
    for members in groups.values():
        ocfg = members[0][1]
        dt_ref = _shared_padding_dt([arrs[3] for _, _, arrs in members], n_pad)

        def stack(k, members=members, dt_ref=dt_ref):
            if members[0][2][k] is None:
                return None
            t_all = sum(arrs[0].shape[1] for _, _, arrs in members)
            tail = (3,) if k < 3 else ()
            out = np.empty((n_pad, t_all, *tail), members[0][2][k].dtype)
            col = 0
            for _, _, arrs in members:
                x, p = arrs[k], arrs[0].shape[1]
                n = x.shape[0]
                if k < 3:
                    out[:n, col : col + p] = x
                    out[n:, col : col + p] = x[-1:]  # the last sample repeated
                else:
                    out[:n, col : col + p] = x[:, None]
                    out[n:, col : col + p] = dt_ref[n:, None]
                col += p
            return out

        acc, gyr, mag, dt = (stack(k) for k in range(4))
        q = orient_batched(ocfg, acc, gyr, mag, dt, devices=devices)
        col = 0
        for i, _, arrs in members:
            n, p = arrs[0].shape[:2]
            out[i] = q[:n, col : col + p]
            col += p
    return out
