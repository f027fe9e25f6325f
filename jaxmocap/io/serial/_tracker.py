"""Per-sensor sequence and time bookkeeping: drops, duplicates, wrap-around, device time.

Rules, applied to each decoded sample in arrival order (per sensor ``s``):

1. The device timestamp is unwrapped against the last accepted timestamp of ``s`` (or, for the
   first sample of ``s``, against the last accepted timestamp of any sensor: all sensors of a
   unit share one clock), taking the signed difference modulo the wrap period in
   ``(-period/2, period/2]``. So wraps are undone as long as consecutive samples of one sensor
   are less than half a period apart (35.8 min for a u32 µs counter).
2. With sequence numbers (binary mode), ``gap = (seq - last_seq) mod 65536``:
   ``gap == 0`` → duplicate, discarded; ``gap >= 32768`` (sequence behind) → stale, discarded;
   otherwise, if the device time did not advance → stale, discarded; else accepted and
   ``gap - 1`` samples are counted as dropped.
3. Without sequence numbers (CSV mode): time equal to the last → duplicate, earlier → stale,
   both discarded; later → accepted.
4. Reconstructed time is ``(t_unwrapped - t_first) * 1e-6`` s, ``t_first`` being the unwrapped
   timestamp of the first accepted sample of the stream.

The result depends only on the byte stream, so re-decoding a journal gives exactly the samples
accepted live.
"""

from __future__ import annotations

import time

import numpy as np

from ._types import SensorHealth, StreamStats

SEQ_MODULUS = 1 << 16


class Tracker:
    """Stateful acceptance filter; ``t_modulus_us`` is the timestamp wrap period in µs."""

    def __init__(self, stats: StreamStats, t_modulus_us: int, clock=time.monotonic):
        self.stats = stats
        self.t_mod = int(t_modulus_us)
        self.t_half = self.t_mod // 2
        self.clock = clock
        self._last_t: dict[int, int] = {}  # unwrapped µs of the last accepted sample per sensor
        self._last_seq: dict[int, int] = {}
        self._latest: int | None = None  # last accepted unwrapped µs, any sensor
        self._epoch: int | None = None

    def accept(
        self, sensor: np.ndarray, seq: np.ndarray | None, t_raw: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Decide per sample; returns ``(keep (n,) bool, time_us (n,) int64 since epoch)``."""
        n = int(sensor.shape[0])
        keep = np.zeros((n,), bool)
        tout = np.zeros((n,), np.int64)
        if n == 0:
            return keep, tout
        mod, half = self.t_mod, self.t_half
        last_t, last_seq, sensors = self._last_t, self._last_seq, self.stats.sensors
        seqs = None if seq is None else seq.tolist()
        now = self.clock()
        for i, (s, t) in enumerate(zip(sensor.tolist(), t_raw.tolist())):
            h = sensors.get(s)
            if h is None:
                h = sensors[s] = SensorHealth()
            ref = last_t.get(s)
            first = ref is None
            if first:
                ref = self._latest if self._latest is not None else t
            d = (t - ref) % mod
            if d > half:
                d -= mod
            tu = ref + d
            if not first:
                if seqs is not None:
                    gap = (seqs[i] - last_seq[s]) % SEQ_MODULUS
                    if gap == 0:
                        h.duplicates += 1
                        continue
                    if gap >= SEQ_MODULUS // 2 or d <= 0:
                        h.stale += 1
                        continue
                    h.dropped += gap - 1
                elif d == 0:
                    h.duplicates += 1
                    continue
                elif d < 0:
                    h.stale += 1
                    continue
            if self._epoch is None:
                self._epoch = tu
            last_t[s] = tu
            if seqs is not None:
                last_seq[s] = seqs[i]
            if self._latest is None or tu > self._latest:
                self._latest = tu
            keep[i] = True
            tout[i] = tu - self._epoch
            h.frames += 1
            h.last_time_s = (tu - self._epoch) * 1e-6
            h.last_host_s = now
        self.stats.frames += int(keep.sum())
        return keep, tout
