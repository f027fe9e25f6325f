"""Interleaved per-sensor samples → one :class:`~jaxmocap.Trial` on a common time grid.

What is done, exactly (no value is interpolated or invented):

1. The sampling rate ``f`` is the configured one, else ``1 /`` the median over sensors of each
   sensor's mean sampling period (intervals counted in periods, so drops do not bias it).
2. The grid is ``time_s[k] = t0 + k / f``, ``t0`` the earliest accepted sample of any sensor.
3. Each sensor ``s`` gets a constant phase ``phi_s`` in ``[-0.5, 0.5)`` grid periods: the
   circular mean of its samples' fractional grid positions (a multiplexed unit samples its
   sensors one after another within a period). Sample ``i`` goes to slot
   ``round((t_i - t0) * f - phi_s)``. The offset ``phi_s / f`` (s) is recorded in the sidecar,
   so ``time_s + offset`` is the sensor's own sampling instant to within jitter.
4. A slot without a sample has ``mask[s] == False`` and holds the previous valid values (the
   first valid values before the first sample); a second sample landing in a taken slot
   (jitter above half a period) is not used and is counted in ``collisions``.
5. A sensor whose samples never carry a magnetometer reading gets ``mag=None``; samples
   without a valid reading among others hold the previous valid magnetometer values, and their
   slot ranges are listed in the sidecar under ``serial.mag_held``.

The sidecar's ``serial`` entry carries the stream counters, per-placement ``missing`` and
``collisions``, the offsets, the decoder configuration and ``warnings`` (a configured rate
that parts from the device clock by more than half a period over the recording, any
collisions).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from ..._conventions import PLACEMENTS
from ._types import FrameBatch

__all__ = ["align_batch", "placement_name"]


def placement_name(sensor: int, placements: Sequence[str] = PLACEMENTS) -> str:
    """Sensor id → placement name (``sensor<id>`` past the configured list)."""
    return placements[sensor] if 0 <= sensor < len(placements) else f"sensor{sensor}"


def _hold(values: np.ndarray, valid: np.ndarray) -> np.ndarray:
    idx = np.where(valid, np.arange(valid.shape[0]), -1)
    idx = np.maximum.accumulate(idx)
    first = int(np.argmax(valid)) if valid.any() else 0
    idx = np.where(idx < 0, first, idx)
    return values[idx]


def _runs(flags: np.ndarray) -> list[list[int]]:
    """``[[start, stop), ...]`` of the True runs of a bool vector."""
    d = np.diff(np.concatenate([[0], flags.astype(np.int8), [0]]))
    return [[int(a), int(b)] for a, b in zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1))]


def _mean_period(t: np.ndarray) -> float | None:
    """A sensor's mean sampling period from its timestamps, robust to drops and jitter: each
    interval counts as ``round(dt / median)`` periods, and the period is the time spanned over
    the periods counted. (The median interval alone, in whole µs, would drift: a unit at
    1000.4 µs on average reads 1000 µs most often, 0.4 ms per second off.)"""
    if t.size < 2:
        return None
    dt = np.diff(t)
    med = float(np.median(dt))
    if not med > 0:
        return None
    k = np.maximum(np.rint(dt / med), 1.0)
    return float(dt.sum() / k.sum())


def align_batch(
    batch: FrameBatch,
    *,
    placements: Sequence[str] = PLACEMENTS,
    sampling_rate_hz: float | None = None,
    meta: Mapping[str, Any] | None = None,
    max_slots_factor: float = 4.0,
):
    """Put accepted samples of all sensors onto one time grid and build a ``Trial``.

    Args:
        batch: accepted samples of a whole recording (:class:`FrameBatch`, any order).
        placements: sensor id → placement name.
        sampling_rate_hz: grid rate; estimated from the timestamps when ``None``.
        meta: extra sidecar metadata (merged; the ``serial`` key is extended).
        max_slots_factor: refuse a grid longer than this times the most samples of one sensor
            (+1000), which only a corrupt timestamp can cause.

    Returns:
        A :class:`jaxmocap.Trial` (float64 arrays where x64 is on).

    Raises:
        ValueError: no samples, fewer than two samples per sensor without ``sampling_rate_hz``, a
            non-positive rate, or a timestamp gap that would blow up the grid (naming it).
    """
    from ..._trial import Trial

    if len(batch) == 0:
        raise ValueError("no samples were received: nothing to put in a trial")
    sensors = sorted(set(batch.sensor.tolist()))
    t = batch.time_s
    per = {s: np.flatnonzero(batch.sensor == s) for s in sensors}
    for s in sensors:  # arrival order per sensor is time order (the tracker ensures it)
        per[s] = per[s][np.argsort(t[per[s]], kind="stable")]
    periods = [p for p in (_mean_period(t[i]) for i in per.values()) if p is not None]
    # drop the float noise of 1/period (99.99999999999991 Hz) beyond 12 significant digits
    estimate = float(f"{1.0 / np.median(periods):.12g}") if periods else None
    warnings: list[str] = []
    if sampling_rate_hz is None:
        if estimate is None:
            raise ValueError(
                "cannot estimate the sampling rate: need two samples of one sensor; "
                "pass sampling_rate_hz"
            )
        sampling_rate_hz = estimate
    sampling_rate_hz = float(sampling_rate_hz)
    if not sampling_rate_hz > 0:
        raise ValueError(f"sampling_rate_hz must be positive, got {sampling_rate_hz}")
    span_periods = float(t.max() - t.min()) * sampling_rate_hz
    drift = abs(sampling_rate_hz / estimate - 1.0) * span_periods if estimate is not None else 0.0
    # drift is 0 without an estimate, so the check below only narrows the type
    if estimate is not None and drift > 0.5:  # grid and device clock part by > half a slot
        warnings.append(
            f"sampling_rate_hz={sampling_rate_hz:g} but the device timestamps say "
            f"{estimate:.6g} Hz "
            f"({100 * (sampling_rate_hz / estimate - 1):+.3f} %, {drift:.1f} periods over the "
            "recording): samples drift across the grid, leaving phantom gaps or collisions; "
            "record without sampling_rate_hz to use the device's rate"
        )
    t0 = float(t.min())
    slots, phases = {}, {}
    for s, i in per.items():
        x = (t[i] - t0) * sampling_rate_hz
        frac = x - np.floor(x)
        phi = float(np.angle(np.mean(np.exp(2j * np.pi * frac))) / (2 * np.pi))
        if phi >= 0.5:
            phi -= 1.0
        phases[s] = phi
        slots[s] = np.maximum(np.rint(x - phi).astype(np.int64), 0)
    n_slots = int(max(v.max() for v in slots.values())) + 1
    limit = max_slots_factor * max(i.size for i in per.values()) + 1000
    if n_slots > limit:
        s_bad = max(slots, key=lambda s: slots[s].max())
        jumps = np.diff(t[per[s_bad]])
        j = int(np.argmax(jumps))
        raise ValueError(
            f"sensor {placement_name(s_bad, placements)!r}: device time jumps by "
            f"{jumps[j]:.3f} s after its sample {j} (t={t[per[s_bad]][j]:.6f} s); a grid of "
            f"{n_slots} slots for {len(batch)} samples is refused (corrupt timestamp?)"
        )
    time_s = t0 + np.arange(n_slots) / sampling_rate_hz
    out_sensors, masks = {}, {}
    missing, collisions, offsets, mag_held = {}, {}, {}, {}
    for s, i in per.items():
        name = placement_name(s, placements)
        sl = slots[s]
        _, first = np.unique(sl, return_index=True)
        use = i[np.sort(first)]
        sl_use = sl[np.sort(first)]
        collisions[name] = int(i.size - use.size)
        valid = np.zeros(n_slots, bool)
        valid[sl_use] = True
        fields = {}
        for key in ("acc", "gyr"):
            v = np.zeros((n_slots, 3))
            v[sl_use] = getattr(batch, key)[use]
            fields[key] = _hold(v, valid)
        mv = batch.mag_valid[use]
        if mv.any():
            v = np.zeros((n_slots, 3))
            mvalid = np.zeros(n_slots, bool)
            mvalid[sl_use[mv]] = True
            v[sl_use[mv]] = batch.mag[use[mv]]
            fields["mag"] = _hold(v, mvalid)
            held = valid & ~mvalid
            if held.any():
                mag_held[name] = _runs(held)
        else:
            fields["mag"] = None
        out_sensors[name] = fields
        masks[name] = valid
        missing[name] = int(n_slots - valid.sum())
        offsets[name] = phases[s] / sampling_rate_hz
    n_coll = sum(collisions.values())
    if n_coll:
        warnings.append(
            f"{n_coll} samples fell into a grid slot already taken (timing jitter above half a "
            "period) and are not in the trial; the journal still holds them"
        )
    md = dict(meta or {})
    serial = dict(md.get("serial", {}))
    serial.update(
        missing=missing,
        collisions=collisions,
        sensor_offset_s=offsets,
        mag_held=mag_held,
        sensor_ids={placement_name(s, placements): s for s in sensors},
        rate_from_timestamps_hz=estimate,
        warnings=list(serial.get("warnings", [])) + warnings,
    )
    md["serial"] = serial
    md["sampling_rate_hz"] = sampling_rate_hz
    return Trial.from_arrays(time_s, out_sensors, mask=masks, meta=md)
