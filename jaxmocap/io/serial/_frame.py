"""The jaxmocap binary frame for MPU6050 + HMC5883L units, its encoder and incremental decoder.

Wire format (version 1), one frame per sample of one sensor, all fields little-endian::

    offset size type    field
    0      1    u8      sync 0: 0xA5
    1      1    u8      sync 1: 0x5A
    2      1    u8      N, payload length: 25 (9-axis: with magnetometer) or 19 (6-axis)
    3      2    u16     sequence number, per sensor, +1 per sample, wraps 65535 -> 0
    5      4    u32     device timestamp of the sample, µs, wraps 2**32 - 1 -> 0 (71.6 min)
    9      1    u8      sensor id (0..255; by default 0..6 = pelvis, thigh_l, shank_l, foot_l,
                        thigh_r, shank_r, foot_r)
    10     6    3 x i16 accelerometer x, y, z, raw MPU6050 counts
    16     6    3 x i16 gyroscope x, y, z, raw MPU6050 counts
    22     6    3 x i16 magnetometer x, y, z, raw HMC5883L counts (only when N == 25; note the
                        chip's register order is X, Z, Y: firmware sends x, y, z)
    3+N    2    u16     CRC-16/CCITT-FALSE of bytes 2 .. 2+N (the length byte and payload)

A 9-axis frame is 30 bytes, a 6-axis frame 24 bytes. CRC-16/CCITT-FALSE: polynomial 0x1021
(x^16 + x^12 + x^5 + 1), initial value 0xFFFF, no input/output reflection, no final XOR; check
value ``crc16_ccitt_false(b"123456789") == 0x29B1``.

Decoding (:class:`FrameParser`): bytes are scanned for the sync pair followed by a valid length;
a candidate whose CRC matches is a frame and decoding continues after it; a candidate whose CRC
does not match is counted in ``crc_errors`` and the scan resumes one byte after its first sync
byte (so a corrupted or torn frame costs that frame only, and the next intact frame is found
however the garbage looked). Bytes not in any accepted frame are counted in ``garbage_bytes``.
A frame cut at the end of a chunk is kept until the rest arrives. Accepted frames then pass the
sequence/time rules of :mod:`._tracker` (drops, duplicates, wrap-around) and are scaled to SI
by the configured :class:`~._scaling.Ranges` of their sensor. ``crc_errors`` counts candidate
headers, so random noise that happens to contain ``A5 5A 19|13`` also counts.

Scanning, CRC checks and field decoding are vectorised with NumPy over each fed chunk; only the
per-frame acceptance bookkeeping is a Python loop.
"""

from __future__ import annotations

import struct
from collections.abc import Mapping

import numpy as np

from ._scaling import HMC5883L_OVERFLOW, Ranges
from ._tracker import Tracker
from ._types import Frame, FrameBatch, StreamStats

__all__ = [
    "SYNC",
    "PAYLOAD_9AXIS",
    "PAYLOAD_6AXIS",
    "FRAME_9AXIS_BYTES",
    "FRAME_6AXIS_BYTES",
    "crc16_ccitt_false",
    "encode_frame",
    "encode_frames",
    "FrameParser",
]

SYNC = b"\xa5\x5a"
PAYLOAD_9AXIS = 25
PAYLOAD_6AXIS = 19
FRAME_9AXIS_BYTES = PAYLOAD_9AXIS + 5
FRAME_6AXIS_BYTES = PAYLOAD_6AXIS + 5
T_MODULUS_US = 1 << 32


def _crc_table() -> np.ndarray:
    table = np.zeros(256, np.uint16)
    for b in range(256):
        c = b << 8
        for _ in range(8):
            c = ((c << 1) ^ 0x1021) if c & 0x8000 else (c << 1)
        table[b] = c & 0xFFFF
    return table


_TABLE = _crc_table()
_TABLE_LIST = _TABLE.tolist()


def crc16_ccitt_false(data: bytes | bytearray | memoryview) -> int:
    """CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF, unreflected, xorout 0) of ``data``."""
    crc = 0xFFFF
    table = _TABLE_LIST
    for b in bytes(data):
        crc = ((crc << 8) & 0xFFFF) ^ table[(crc >> 8) ^ b]
    return crc


def _positional_tables(length: int) -> tuple[np.ndarray, int]:
    """The CRC is affine in the message over GF(2): for a fixed length ``L``,
    ``crc(msg) = c0 ^ T[0, msg[0]] ^ ... ^ T[L-1, msg[L-1]]`` with ``c0`` the CRC of ``L``
    zero bytes (init 0xFFFF) and ``T[j, b]`` the zero-init CRC of byte ``b`` followed by
    ``L-1-j`` zero bytes. Returns ``(T (L, 256) uint16, c0)``."""
    T = np.zeros((length, 256), np.uint16)
    c = _TABLE.copy()  # zero-init CRC of the single byte b
    for j in range(length - 1, -1, -1):
        T[j] = c
        c = (c << np.uint16(8)) ^ _TABLE[c >> np.uint16(8)]  # append one zero byte
    return T, crc16_ccitt_false(bytes(length))


_POS_TABLES: dict[int, tuple[np.ndarray, int]] = {}


def _crc16_rows(rows: np.ndarray) -> np.ndarray:
    """CRC of each row of an ``(m, L)`` uint8 array, vectorised over rows and bytes."""
    L = rows.shape[1]
    if L not in _POS_TABLES:
        _POS_TABLES[L] = _positional_tables(L)
    T, c0 = _POS_TABLES[L]
    return np.bitwise_xor.reduce(T[np.arange(L), rows], axis=1) ^ np.uint16(c0)


_HEAD = struct.Struct("<2sBHIB")


def encode_frame(
    sensor: int,
    seq: int,
    t_us: int,
    acc_raw,
    gyr_raw,
    mag_raw=None,
) -> bytes:
    """Encode one sample as a binary frame (for emulators and tests).

    Args:
        sensor: sensor id, 0..255.
        seq: sequence number; taken modulo 65536.
        t_us: device timestamp in µs; taken modulo 2**32.
        acc_raw, gyr_raw: 3 raw int16 counts each.
        mag_raw: 3 raw int16 counts, or ``None`` for a 6-axis frame.

    Raises:
        ValueError: on a sensor id outside 0..255 or counts outside int16.
    """
    if not 0 <= int(sensor) <= 255:
        raise ValueError(f"encode_frame: sensor id must be 0..255, got {sensor}")
    values = [*acc_raw, *gyr_raw, *(() if mag_raw is None else mag_raw)]
    if len(values) not in (6, 9):
        raise ValueError("encode_frame: acc_raw and gyr_raw (and mag_raw) need 3 values each")
    for v in values:
        if not -32768 <= int(v) <= 32767:
            raise ValueError(f"encode_frame: raw count {v} outside int16")
    n = PAYLOAD_9AXIS if mag_raw is not None else PAYLOAD_6AXIS
    body = _HEAD.pack(SYNC, n, int(seq) % 65536, int(t_us) % T_MODULUS_US, int(sensor))
    body += struct.pack(f"<{len(values)}h", *(int(v) for v in values))
    return body + struct.pack("<H", crc16_ccitt_false(body[2:]))


_REC9 = np.dtype([("seq", "<u2"), ("t", "<u4"), ("sid", "u1"), ("raw", "<i2", (9,))])
_REC6 = np.dtype([("seq", "<u2"), ("t", "<u4"), ("sid", "u1"), ("raw", "<i2", (6,))])


def encode_frames(sensor, seq, t_us, raw) -> bytes:
    """Vectorised :func:`encode_frame` for ``n`` 9-axis frames.

    Args:
        sensor, seq, t_us: ``(n,)`` integers (seq mod 65536, t_us mod 2**32).
        raw: ``(n, 9)`` int16 counts (acc, gyr, mag).
    """
    sensor = np.asarray(sensor)
    n = sensor.shape[0]
    raw = np.asarray(raw)
    if raw.shape != (n, 9):
        raise ValueError(f"encode_frames: raw must have shape ({n}, 9), got {raw.shape}")
    if raw.min(initial=0) < -32768 or raw.max(initial=0) > 32767:
        raise ValueError("encode_frames: raw counts outside int16")
    rec = np.zeros(n, _REC9)
    rec["seq"] = np.asarray(seq) % 65536
    rec["t"] = np.asarray(t_us, np.int64) % T_MODULUS_US
    rec["sid"] = sensor
    rec["raw"] = raw
    out = np.zeros((n, FRAME_9AXIS_BYTES), np.uint8)
    out[:, 0], out[:, 1], out[:, 2] = 0xA5, 0x5A, PAYLOAD_9AXIS
    out[:, 3 : 3 + PAYLOAD_9AXIS] = rec.view(np.uint8).reshape(n, PAYLOAD_9AXIS)
    crc = _crc16_rows(out[:, 2 : 3 + PAYLOAD_9AXIS])
    out[:, -2] = crc & 0xFF
    out[:, -1] = crc >> 8
    return out.tobytes()


class FrameParser:
    """Incremental decoder of the binary frame: ``feed(chunk) -> list[Frame]``.

    Args:
        ranges: the default :class:`Ranges` of every sensor.
        sensor_ranges: sensor id → :class:`Ranges` overriding the default.

    Attributes:
        stats: the :class:`StreamStats` counters (updated by every ``feed``).

    Any byte sequence is accepted: nothing raises, nothing blocks; memory held between calls
    is at most one frame's worth of bytes.
    """

    mode = "binary"

    def __init__(
        self, ranges: Ranges | None = None, sensor_ranges: Mapping[int, Ranges] | None = None
    ):
        self.ranges = ranges or Ranges()
        self.sensor_ranges = dict(sensor_ranges or {})
        self.stats = StreamStats()
        self._tracker = Tracker(self.stats, T_MODULUS_US)
        self._buf = b""
        scale = np.tile(self.ranges.scale(), (256, 1))
        for sid, r in self.sensor_ranges.items():
            scale[int(sid)] = r.scale()
        self._scale = scale

    def feed(self, data: bytes | bytearray | memoryview) -> list[Frame]:
        """Decode what ``data`` completes; returns the accepted frames in arrival order."""
        return self.feed_batch(data).frames()

    def feed_batch(self, data: bytes | bytearray | memoryview) -> FrameBatch:
        """As :meth:`feed`, returning arrays (:class:`FrameBatch`), the fast path."""
        data = bytes(data)
        self.stats.bytes_in += len(data)
        buf = self._buf + data if self._buf else data
        arr = np.frombuffer(buf, np.uint8)
        n = arr.shape[0]
        if n < 3:
            self._buf = buf
            return FrameBatch.empty()
        lens = arr[2:]
        cand = np.flatnonzero(
            (arr[:-2] == 0xA5)
            & (arr[1:-1] == 0x5A)
            & ((lens == PAYLOAD_9AXIS) | (lens == PAYLOAD_6AXIS))
        )
        flen = arr[cand + 2].astype(np.int64) + 5
        complete = cand + flen <= n
        ok = np.zeros(cand.shape, bool)
        for plen in (PAYLOAD_9AXIS, PAYLOAD_6AXIS):
            sel = np.flatnonzero(complete & (flen == plen + 5))
            if sel.size:
                starts = cand[sel]
                rows = arr[starts[:, None] + np.arange(2, 3 + plen)]
                got = arr[starts + 3 + plen].astype(np.uint16) | (
                    arr[starts + 4 + plen].astype(np.uint16) << np.uint16(8)
                )
                ok[sel] = _crc16_rows(rows) == got
        # Greedy left-to-right selection: a candidate inside an accepted frame is payload.
        pos = 0
        accepted: list[int] = []
        garbage = 0
        crc_err = 0
        keep_from = max(n - 2, 0)
        for c, L, good, full in zip(cand.tolist(), flen.tolist(), ok.tolist(), complete.tolist()):
            if c < pos:
                continue
            if not full:
                keep_from = c
                break
            if good:
                garbage += c - pos
                accepted.append(c)
                pos = c + L
            else:
                crc_err += 1
        keep_from = max(keep_from, pos)
        garbage += keep_from - pos
        self.stats.garbage_bytes += garbage
        self.stats.crc_errors += crc_err
        self._buf = buf[keep_from:]
        if not accepted:
            return FrameBatch.empty()
        return self._decode(arr, np.asarray(accepted, np.int64))

    def _decode(self, arr: np.ndarray, starts: np.ndarray) -> FrameBatch:
        m = starts.shape[0]
        plen = arr[starts + 2]
        seq = np.zeros(m, np.int64)
        t = np.zeros(m, np.int64)
        sid = np.zeros(m, np.int64)
        raw = np.zeros((m, 9), np.int64)
        has_mag = plen == PAYLOAD_9AXIS
        for L, dt, mag in ((PAYLOAD_9AXIS, _REC9, True), (PAYLOAD_6AXIS, _REC6, False)):
            sel = np.flatnonzero(has_mag == mag)
            if not sel.size:
                continue
            rows = np.ascontiguousarray(arr[starts[sel, None] + np.arange(3, 3 + L)])
            rec = rows.view(dt).reshape(-1)
            seq[sel] = rec["seq"]
            t[sel] = rec["t"]
            sid[sel] = rec["sid"]
            raw[sel, : 9 if mag else 6] = rec["raw"]
        keep, time_us = self._tracker.accept(sid, seq, t)
        if not keep.all():
            seq, t, sid, raw, has_mag, time_us = (
                x[keep] for x in (seq, t, sid, raw, has_mag, time_us)
            )
        mag_valid = has_mag & ~np.any(raw[:, 6:] == HMC5883L_OVERFLOW, axis=1)
        si = raw * self._scale[sid]
        sat = np.any((raw[:, :6] == 32767) | (raw[:, :6] == -32768), axis=1)
        _count_health(self.stats, sid, sat, mag_valid)
        return FrameBatch(
            sensor=sid,
            seq=seq,
            t_us=t,
            time_s=time_us * 1e-6,
            acc=si[:, 0:3],
            gyr=si[:, 3:6],
            mag=np.where(mag_valid[:, None], si[:, 6:9], 0.0),
            mag_valid=mag_valid,
        )

    def config(self) -> dict:
        """JSON-serialisable configuration (to rebuild an identical parser)."""
        return {
            "mode": self.mode,
            "ranges": self.ranges.to_dict(),
            "sensor_ranges": {str(k): v.to_dict() for k, v in self.sensor_ranges.items()},
        }


def _count_health(stats: StreamStats, sid: np.ndarray, sat: np.ndarray, mag_valid: np.ndarray):
    if not (sat.any() or not mag_valid.all()):
        return
    for s, a, v in zip(sid.tolist(), sat.tolist(), mag_valid.tolist()):
        h = stats.sensors[s]
        h.saturated += a
        h.mag_invalid += not v
