"""Decoded samples, batches of them, and the stream health counters shared by both wire modes."""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import numpy as np

__all__ = ["Frame", "FrameBatch", "SensorHealth", "StreamStats"]


class Frame(NamedTuple):
    """One decoded, accepted sample of one sensor.

    Attributes:
        sensor: sensor id on the wire (binary frame byte 9, or the CSV ``sensor`` column).
        seq: the frame's raw sequence number (0..65535), or ``None`` in CSV mode.
        t_us: the raw device timestamp as sent (µs, wrapping, binary mode; in CSV mode the
            ``t_ms`` column converted to integer µs).
        time_s: reconstructed device time in seconds since the first accepted frame of the
            stream (wrap-arounds undone), on the device's clock.
        acc: specific force ``(x, y, z)`` in m/s², sensor frame.
        gyr: angular rate ``(x, y, z)`` in rad/s, sensor frame.
        mag: magnetic field ``(x, y, z)`` in µT, or ``None`` (6-axis frame, or an HMC5883L axis
            overflow).
    """

    sensor: int
    seq: int | None
    t_us: int
    time_s: float
    acc: tuple[float, float, float]
    gyr: tuple[float, float, float]
    mag: tuple[float, float, float] | None


class FrameBatch(NamedTuple):
    """Accepted samples as arrays (``n`` frames, arrival order).

    Attributes:
        sensor: ``(n,)`` int64 sensor ids.
        seq: ``(n,)`` int64 raw sequence numbers, ``-1`` in CSV mode.
        t_us: ``(n,)`` int64 raw device timestamps (µs).
        time_s: ``(n,)`` float64 reconstructed device time (s).
        acc: ``(n, 3)`` m/s².  gyr: ``(n, 3)`` rad/s.  mag: ``(n, 3)`` µT (zeros where invalid).
        mag_valid: ``(n,)`` bool.
    """

    sensor: np.ndarray
    seq: np.ndarray
    t_us: np.ndarray
    time_s: np.ndarray
    acc: np.ndarray
    gyr: np.ndarray
    mag: np.ndarray
    mag_valid: np.ndarray

    def __len__(self) -> int:  # type: ignore[override]
        return int(self.sensor.shape[0])

    @staticmethod
    def empty() -> FrameBatch:
        z = np.zeros((0,), np.int64)
        v = np.zeros((0, 3))
        return FrameBatch(z, z, z, np.zeros((0,)), v, v, v, np.zeros((0,), bool))

    @staticmethod
    def concatenate(batches: list[FrameBatch]) -> FrameBatch:
        batches = [b for b in batches if len(b)]
        if not batches:
            return FrameBatch.empty()
        return FrameBatch(*(np.concatenate(cols) for cols in zip(*batches)))

    def frames(self) -> list[Frame]:
        """The batch as a list of :class:`Frame` (plain Python values)."""
        acc = self.acc.tolist()
        gyr = self.gyr.tolist()
        mag = self.mag.tolist()
        valid = self.mag_valid.tolist()
        seq = self.seq.tolist()
        return [
            Frame(
                s,
                None if q < 0 else q,
                t,
                ts,
                tuple(a),
                tuple(g),
                tuple(m) if v else None,
            )
            for s, q, t, ts, a, g, m, v in zip(
                self.sensor.tolist(),
                seq,
                self.t_us.tolist(),
                self.time_s.tolist(),
                acc,
                gyr,
                mag,
                valid,
            )
        ]


@dataclasses.dataclass
class SensorHealth:
    """Per-sensor counters.

    Attributes:
        frames: accepted samples.
        dropped: samples missing according to the sequence numbers (binary mode only).
        duplicates: repeated samples discarded (same sequence number, or same timestamp in CSV
            mode).
        stale: samples discarded because they were older than one already accepted (sequence
            number behind, or device time not advancing).
        saturated: accepted samples with an accelerometer or gyroscope axis at the int16 limit.
        mag_invalid: accepted samples without a valid magnetometer reading.
        last_time_s: device time of the last accepted sample.
        last_host_s: host monotonic clock when it arrived (``nan`` if never).
    """

    frames: int = 0
    dropped: int = 0
    duplicates: int = 0
    stale: int = 0
    saturated: int = 0
    mag_invalid: int = 0
    last_time_s: float = float("nan")
    last_host_s: float = float("nan")


@dataclasses.dataclass
class StreamStats:
    """Counters of one decoded stream (all wire-level trouble is counted, never raised).

    Attributes:
        bytes_in: bytes fed.
        frames: accepted frames (all sensors).
        crc_errors: binary mode: candidate frames (sync + valid length) whose CRC did not match.
        garbage_bytes: bytes skipped while looking for a frame (binary) or in bad lines (CSV).
        bad_lines: CSV mode: lines that were not a valid sample (wrong field count, not a
            number, not finite, unknown sensor, too long).
        header_lines: CSV mode: header lines skipped.
        sensors: sensor id → :class:`SensorHealth`.
    """

    bytes_in: int = 0
    frames: int = 0
    crc_errors: int = 0
    garbage_bytes: int = 0
    bad_lines: int = 0
    header_lines: int = 0
    sensors: dict[int, SensorHealth] = dataclasses.field(default_factory=dict)

    @property
    def dropped(self) -> int:
        return sum(h.dropped for h in self.sensors.values())

    @property
    def duplicates(self) -> int:
        return sum(h.duplicates for h in self.sensors.values())

    @property
    def stale(self) -> int:
        return sum(h.stale for h in self.sensors.values())

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["sensors"] = {
            str(k): {kk: vv for kk, vv in dataclasses.asdict(v).items() if kk != "last_host_s"}
            for k, v in self.sensors.items()
        }
        for v in d["sensors"].values():
            if v["last_time_s"] != v["last_time_s"]:  # nan is not JSON
                v["last_time_s"] = None
        d.update(dropped=self.dropped, duplicates=self.duplicates, stale=self.stale)
        return d
