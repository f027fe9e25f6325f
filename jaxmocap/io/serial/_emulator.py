"""A device emulator: plays a trial (or a synthetic signal) out as a serial IMU unit on a pty.

For demos and tests without hardware. Every tick (``1 / sampling_rate_hz``) each sensor emits one
frame
(binary) or line (CSV); sensor ``i``'s timestamp is offset by ``stagger * i / n_sensors`` of a
period (a multiplexed unit samples its sensors one after another). Samples masked invalid in
the source trial are not sent (their sequence numbers are skipped: the recorder sees drops).
With ``corrupt_prob`` each frame has that probability of one byte being replaced by a random
different byte (a CRC error in binary mode; in CSV mode the line may or may not still parse,
which is why the binary mode exists).
"""

from __future__ import annotations

import dataclasses
import fcntl
import os
import struct
import termios
import time
import tty
from collections.abc import Callable, Sequence

import numpy as np

from ..._conventions import GRAVITY_M_S2, PLACEMENTS
from ._csvline import encode_csv_line
from ._frame import FRAME_9AXIS_BYTES, encode_frame, encode_frames
from ._scaling import Ranges

__all__ = ["EmulatorSource", "Emulator", "PtyPort", "synthetic_source", "trial_source"]

# A mid-latitude field in ENU, µT: 20 north, 45 down.
_FIELD_ENU_UT = np.array([0.0, 20.0, -45.0])


@dataclasses.dataclass(frozen=True)
class EmulatorSource:
    """Samples to play, in SI units on one time base.

    Attributes:
        sensor_ids: ``(S,)`` wire ids.
        acc, gyr: ``(S, T, 3)`` m/s², rad/s.  mag: ``(S, T, 3)`` µT or ``None``.
        valid: ``(S, T)`` bool; invalid samples are not sent.
        has_mag: ``(S,)`` which sensors have a magnetometer (``None``: all, if ``mag``).
    """

    sensor_ids: tuple[int, ...]
    acc: np.ndarray
    gyr: np.ndarray
    mag: np.ndarray | None
    valid: np.ndarray
    has_mag: tuple[bool, ...] | None = None

    def sensor_has_mag(self) -> np.ndarray:
        """``(S,)`` bool: which sensors send a magnetometer reading."""
        S = self.acc.shape[0]
        if self.mag is None:
            return np.zeros(S, bool)
        return np.ones(S, bool) if self.has_mag is None else np.asarray(self.has_mag, bool)

    @property
    def n_samples(self) -> int:
        return int(self.acc.shape[1])


def synthetic_source(
    sampling_rate_hz: float, duration_s: float = 10.0, n_sensors: int = 7
) -> EmulatorSource:
    """Still for 2 s, then turning about the vertical at ±90 °/s (sign flips every 4 s).

    Every sensor lies flat (``+z`` up): acc reads ``(0, 0, +g)``, gyr ``(0, 0, yaw rate)``,
    mag the field ``(0, 20, -45)`` µT (ENU) rotated into the turning sensor frame. Sensor ``i``
    turns at ``(1 + 0.1 i)`` times the base rate, so the units are distinguishable.
    """
    n = max(int(round(duration_s * sampling_rate_hz)), 1)
    t = np.arange(n) / sampling_rate_hz
    base = np.where(t < 2.0, 0.0, np.where(((t - 2.0) // 4.0) % 2 == 0, 1.0, -1.0))
    base = base * np.deg2rad(90.0)
    acc = np.zeros((n_sensors, n, 3))
    acc[..., 2] = GRAVITY_M_S2
    gyr = np.zeros((n_sensors, n, 3))
    mag = np.zeros((n_sensors, n, 3))
    for i in range(n_sensors):
        w = base * (1.0 + 0.1 * i)
        gyr[i, :, 2] = w
        yaw = np.concatenate([[0.0], np.cumsum(w[:-1]) / sampling_rate_hz])
        c, s = np.cos(yaw), np.sin(yaw)
        # sensor-frame field = R_z(yaw)^T b_world
        mag[i, :, 0] = c * _FIELD_ENU_UT[0] + s * _FIELD_ENU_UT[1]
        mag[i, :, 1] = -s * _FIELD_ENU_UT[0] + c * _FIELD_ENU_UT[1]
        mag[i, :, 2] = _FIELD_ENU_UT[2]
    return EmulatorSource(tuple(range(n_sensors)), acc, gyr, mag, np.ones((n_sensors, n), bool))


def trial_source(trial, placements: Sequence[str] = PLACEMENTS) -> EmulatorSource:
    """The sensors of a :class:`~jaxmocap.Trial`; a placement's id is its index in
    ``placements`` (others get ids after those)."""
    names = list(trial.sensors)
    extra = [p for p in names if p not in placements]
    ids = [
        placements.index(p) if p in placements else len(placements) + extra.index(p) for p in names
    ]
    acc = np.stack([np.asarray(trial.sensors[p].acc, np.float64) for p in names])
    gyr = np.stack([np.asarray(trial.sensors[p].gyr, np.float64) for p in names])
    has_mag = tuple(trial.sensors[p].mag is not None for p in names)
    mag = None
    if any(has_mag):  # 6-axis sensors among 9-axis ones send 6-axis frames
        mag = np.stack(
            [
                np.asarray(trial.sensors[p].mag, np.float64) if h else np.zeros(acc.shape[1:])
                for p, h in zip(names, has_mag)
            ]
        )
    valid = np.stack([np.asarray(trial.mask[p], bool) for p in names])
    return EmulatorSource(tuple(ids), acc, gyr, mag, valid, None if all(has_mag) else has_mag)


class Emulator:
    """Turns an :class:`EmulatorSource` into timed byte chunks.

    Args:
        source: what to play.
        sampling_rate_hz: samples per second per sensor.
        mode: ``"binary"`` or ``"csv"``.
        ranges: full-scale ranges used to convert SI to raw counts (binary mode; values beyond
            the range are clipped to int16 and counted in ``clipped``).
        loop: restart at the end (device time and sequence numbers keep counting).
        corrupt_prob: per-frame probability of one corrupted byte.
        t0_us, seq0: the first device timestamp and sequence number (to exercise wrap-around).
        stagger: fraction of a period spread over the sensors' timestamps.
        seed: of the corruption generator.
    """

    def __init__(
        self,
        source: EmulatorSource,
        sampling_rate_hz: float,
        *,
        mode: str = "binary",
        ranges: Ranges | None = None,
        loop: bool = False,
        corrupt_prob: float = 0.0,
        t0_us: int = 0,
        seq0: int = 0,
        stagger: float = 0.0,
        seed: int = 0,
    ):
        if mode not in ("binary", "csv"):
            raise ValueError(f"mode must be 'binary' or 'csv', got {mode!r}")
        if not sampling_rate_hz > 0:
            raise ValueError(f"sampling_rate_hz must be positive, got {sampling_rate_hz}")
        if not 0.0 <= corrupt_prob <= 1.0:
            raise ValueError(f"corrupt_prob must be in [0, 1], got {corrupt_prob}")
        self.source = source
        self.sampling_rate_hz = float(sampling_rate_hz)
        self.mode = mode
        self.ranges = ranges or Ranges()
        self.loop = loop
        self.corrupt_prob = float(corrupt_prob)
        self.t0_us = int(t0_us)
        self.seq0 = int(seq0)
        self.stagger = float(stagger)
        self.rng = np.random.default_rng(seed)
        self.clipped = 0
        self.frames_sent = 0
        self.frames_corrupted = 0
        self.ticks_skipped = 0
        s = source
        S, T = s.acc.shape[:2]
        si = np.concatenate(
            [s.acc, s.gyr, s.mag if s.mag is not None else np.zeros((S, T, 3))], axis=-1
        )
        counts = np.rint(si / self.ranges.scale())
        self.clipped = int(np.sum(np.any((counts < -32768) | (counts > 32767), axis=-1)))
        self._raw = np.clip(counts, -32768, 32767).astype(np.int64)
        self._si = si

    def ticks(self, start: int, stop: int) -> bytes:
        """The bytes of ticks ``start .. stop-1`` (tick ``k`` plays sample ``k mod T``)."""
        s = self.source
        S, T = s.acc.shape[:2]
        k = np.arange(start, stop)
        idx = k % T if self.loop else k
        if not self.loop:
            idx = idx[idx < T]
            k = k[: idx.size]
        if not idx.size:
            return b""
        period_us = 1e6 / self.sampling_rate_hz
        sid = np.tile(np.asarray(s.sensor_ids), idx.size)
        kk = np.repeat(k, S)
        ii = np.repeat(idx, S)
        ss = np.tile(np.arange(S), idx.size)
        keep = s.valid[ss, ii]
        t_us = self.t0_us + np.rint((kk + self.stagger * ss / S) * period_us).astype(np.int64)
        seq = self.seq0 + kk
        sid, t_us, seq, ss, ii = sid[keep], t_us[keep], seq[keep], ss[keep], ii[keep]
        with_mag = s.sensor_has_mag()
        if self.mode == "binary" and with_mag.all():
            frames = encode_frames(sid, seq, t_us, self._raw[ss, ii])
            n = FRAME_9AXIS_BYTES
            chunks = [frames[j * n : (j + 1) * n] for j in range(sid.size)]
        elif self.mode == "binary":  # some or all sensors without a magnetometer
            raw = self._raw[ss, ii].tolist()
            hm = with_mag[ss].tolist()
            chunks = [
                encode_frame(a, b, c, r[:3], r[3:6], r[6:9] if h else None)
                for a, b, c, r, h in zip(sid.tolist(), seq.tolist(), t_us.tolist(), raw, hm)
            ]
        else:
            si = self._si[ss, ii].tolist()
            hm = with_mag[ss].tolist()
            chunks = [
                encode_csv_line(t / 1000.0, a, v[0:3], v[3:6], v[6:9] if h else None)
                for a, t, v, h in zip(sid.tolist(), t_us.tolist(), si, hm)
            ]
        self.frames_sent += len(chunks)
        if self.corrupt_prob > 0:
            hit = np.flatnonzero(self.rng.random(len(chunks)) < self.corrupt_prob)
            for j in hit.tolist():
                b = bytearray(chunks[j])
                pos = int(self.rng.integers(len(b)))
                b[pos] = (b[pos] + int(self.rng.integers(1, 256))) % 256
                chunks[j] = bytes(b)
            self.frames_corrupted += int(hit.size)
        return b"".join(chunks)

    def run(
        self,
        write: Callable[[bytes], object],
        *,
        duration_s: float | None = None,
        realtime: bool = True,
        block_s: float = 0.01,
        max_lag_s: float = 0.25,
        should_stop: Callable[[], bool] | None = None,
    ) -> int:
        """Write ticks through ``write`` until the source ends (without ``loop``),
        ``duration_s`` of ticks are played, or ``should_stop()``; returns the tick reached.

        With ``realtime`` ticks are paced by the wall clock, like a device: when a write
        blocked (nobody reading, the pty buffer full) for more than ``max_lag_s``, the ticks
        that fell due meanwhile are skipped, not sent in a burst (a device keeps sampling and
        cannot send the past); they are counted in :attr:`ticks_skipped` and the reader sees
        them as dropped. Without ``realtime`` every tick is written as fast as possible.
        """
        T = self.source.n_samples
        per_block = max(1, int(round(block_s * self.sampling_rate_hz)))
        total = None if self.loop else T
        if duration_s is not None:
            lim = int(round(duration_s * self.sampling_rate_hz))
            total = lim if total is None else min(total, lim)
        start = time.monotonic()
        k = 0
        while total is None or k < total:
            if should_stop is not None and should_stop():
                break
            if realtime:
                now = time.monotonic()
                due = int((now - start) * self.sampling_rate_hz)
                if due - k > max_lag_s * self.sampling_rate_hz:
                    due = due if total is None else min(due, total)
                    self.ticks_skipped += due - k
                    k = due
                    continue
                delay = start + k / self.sampling_rate_hz - now
                if delay > 0:
                    time.sleep(delay)
            stop = k + per_block if total is None else min(k + per_block, total)
            data = self.ticks(k, stop)
            if data:
                write(data)
            k = stop
        return k


class PtyPort:
    """A pseudo-terminal pair in raw mode: the emulator writes the master, a recorder opens
    :attr:`name` (the slave) with pyserial like a USB-serial device.

    Args:
        drop_when_full: behave like a device whose transmit FIFO overflows: when the pty
            buffer is full (nobody reading), bytes are dropped (counted in
            :attr:`bytes_dropped`; a frame may be cut) instead of blocking the writer.

    Closing the master (:meth:`unplug`) makes the reader's ``read`` raise
    ``SerialException``, like a pulled cable.
    """

    def __init__(self, drop_when_full: bool = False):
        self.master: int | None
        self._slave: int | None
        self.master, self._slave = os.openpty()
        tty.setraw(self._slave)  # no echo, no line discipline: bytes pass unchanged
        self.name = os.ttyname(self._slave)
        self.drop_when_full = drop_when_full
        self.bytes_dropped = 0
        if drop_when_full:
            os.set_blocking(self.master, False)

    def write(self, data: bytes) -> None:
        if self.master is None:
            raise ValueError(f"PtyPort {self.name}: unplugged, cannot write")
        view = memoryview(data)
        while view:
            try:
                n = os.write(self.master, view)
            except BlockingIOError:
                self.bytes_dropped += len(view)
                return
            view = view[n:]

    def pending(self) -> int:
        """Bytes written but not yet read by the other side (``TIOCINQ`` on the slave)."""
        if self._slave is None:
            raise ValueError(f"PtyPort {self.name}: closed")
        buf = fcntl.ioctl(self._slave, termios.TIOCINQ, struct.pack("I", 0))
        return int(struct.unpack("I", buf)[0])

    def drain(self, timeout_s: float = 5.0, settle_s: float = 0.05) -> bool:
        """Wait until the reader has taken everything written; ``False`` on timeout.

        Closing the master discards unread bytes (Linux), so call this before :meth:`unplug`
        when the reader should get everything. Bytes written to the master reach the slave's
        queue asynchronously, so the queue must stay empty for ``settle_s``.
        """
        end = time.monotonic() + timeout_s
        empty_since = None
        while True:
            now = time.monotonic()
            if self.pending():
                empty_since = None
            elif empty_since is None:
                empty_since = now
            elif now - empty_since >= settle_s:
                return True
            if now > end:
                return False
            time.sleep(0.005)

    def unplug(self) -> None:
        if self.master is not None:
            os.close(self.master)
            self.master = None

    def close(self) -> None:
        self.unplug()
        if self._slave is not None:
            os.close(self._slave)
            self._slave = None

    def __enter__(self) -> PtyPort:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
