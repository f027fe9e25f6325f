"""Plain-text CSV-line mode for hobby boards: one sample per line.

Line format (ASCII, ``\\n`` or ``\\r\\n`` terminated; a header line is optional)::

    t_ms,sensor,ax,ay,az,gx,gy,gz,mx,my,mz
    12.000,0,0.01,-0.02,9.81,0.001,0.0,-0.002,21.5,3.2,-40.1

- ``t_ms``: device time in milliseconds (integer or decimal; an Arduino ``millis()`` counter
  that wraps at 2**32 ms is unwrapped by the rules of :mod:`._tracker`).
- ``sensor``: an integer sensor id, or a placement name (``pelvis`` ...) mapped through the
  configured placements.
- acc, gyr, mag in the configured :class:`CsvUnits`; the three magnetometer columns may be
  absent (an 8-field line is a 6-axis sample).

A line that is not a sample (wrong number of fields, a field that is not a finite number, an
unknown sensor name, longer than ``max_line_bytes``) is counted in ``bad_lines`` and skipped; a
line whose first field is the text ``t_ms`` is a header (``header_lines``). A final line without
its newline is held until the newline arrives, so a torn line is never decoded half.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence

import numpy as np

from ..._conventions import GRAVITY_M_S2, PLACEMENTS
from ._tracker import Tracker
from ._types import Frame, FrameBatch, StreamStats

__all__ = ["CsvUnits", "CsvLineParser", "encode_csv_line"]

_ACC = {"m/s2": 1.0, "g": GRAVITY_M_S2}
_GYR = {"rad/s": 1.0, "dps": math.pi / 180.0}
_MAG = {"uT": 1.0, "nT": 1e-3, "gauss": 100.0, "mG": 0.1}
T_MODULUS_US = (1 << 32) * 1000


@dataclasses.dataclass(frozen=True)
class CsvUnits:
    """Units of the CSV columns: ``acc`` in ``m/s2|g``, ``gyr`` in ``rad/s|dps``, ``mag`` in
    ``uT|nT|gauss|mG``."""

    acc: str = "m/s2"
    gyr: str = "rad/s"
    mag: str = "uT"

    def __post_init__(self):
        for name, table in (("acc", _ACC), ("gyr", _GYR), ("mag", _MAG)):
            if getattr(self, name) not in table:
                raise ValueError(
                    f"CsvUnits.{name}={getattr(self, name)!r}; expected one of {sorted(table)}"
                )

    def scale(self) -> np.ndarray:
        return np.repeat([_ACC[self.acc], _GYR[self.gyr], _MAG[self.mag]], 3)

    @staticmethod
    def parse(spec: str | None) -> CsvUnits:
        """``"acc=g,gyr=dps,mag=uT"`` (any subset) → :class:`CsvUnits`."""
        kw = {}
        for item in filter(None, (s.strip() for s in (spec or "").split(","))):
            k, _, v = item.partition("=")
            if k not in ("acc", "gyr", "mag") or not v:
                raise ValueError(f"--units {spec!r}: expected acc=..,gyr=..,mag=.., got {item!r}")
            kw[k] = v
        return CsvUnits(**kw)


class CsvLineParser:
    """Incremental decoder of CSV lines, same interface as :class:`FrameParser`.

    Args:
        units: :class:`CsvUnits` of the value columns.
        placements: names accepted in the ``sensor`` column, mapped to their index.
        max_line_bytes: longer lines are bad (bounds memory on a stream without newlines).
    """

    mode = "csv"

    def __init__(
        self,
        units: CsvUnits | None = None,
        placements: Sequence[str] = PLACEMENTS,
        max_line_bytes: int = 256,
    ):
        self.units = units or CsvUnits()
        self.placements = tuple(placements)
        self.max_line_bytes = int(max_line_bytes)
        self.stats = StreamStats()
        self._tracker = Tracker(self.stats, T_MODULUS_US)
        self._buf = b""
        self._names = {p.encode(): i for i, p in enumerate(self.placements)}
        self._scale = self.units.scale()

    def feed(self, data: bytes | bytearray | memoryview) -> list[Frame]:
        return self.feed_batch(data).frames()

    def feed_batch(self, data: bytes | bytearray | memoryview) -> FrameBatch:
        data = bytes(data)
        self.stats.bytes_in += len(data)
        buf = self._buf + data if self._buf else data
        lines = buf.split(b"\n")
        tail = lines.pop()
        if len(tail) > self.max_line_bytes:
            self.stats.bad_lines += 1
            self.stats.garbage_bytes += len(tail)
            tail = b""
        self._buf = tail
        sid, tms, vals, nvals = [], [], [], []
        for line in lines:
            line = line.strip()
            if not line:
                continue
            parsed = self._parse(line)
            if parsed is None:
                self.stats.bad_lines += 1
                self.stats.garbage_bytes += len(line) + 1
                continue
            if parsed is True:
                self.stats.header_lines += 1
                continue
            s, t, v = parsed
            sid.append(s)
            tms.append(t)
            nvals.append(len(v))
            vals.append(v + [0.0] * (9 - len(v)))
        if not sid:
            return FrameBatch.empty()
        sid_a = np.asarray(sid, np.int64)
        t_us = np.asarray(tms, np.int64)
        keep, time_us = self._tracker.accept(sid_a, None, t_us)
        v = np.asarray(vals, np.float64).reshape(-1, 9) * self._scale
        mag_valid = np.asarray(nvals) == 9
        sel = keep
        mag_valid = mag_valid[sel]
        for s, mv in zip(sid_a[sel].tolist(), mag_valid.tolist()):
            if not mv:
                self.stats.sensors[s].mag_invalid += 1
        v = v[sel]
        return FrameBatch(
            sensor=sid_a[sel],
            seq=np.full(int(sel.sum()), -1, np.int64),
            t_us=t_us[sel],
            time_s=time_us[sel] * 1e-6,
            acc=v[:, 0:3],
            gyr=v[:, 3:6],
            mag=np.where(mag_valid[:, None], v[:, 6:9], 0.0),
            mag_valid=mag_valid,
        )

    def _parse(self, line: bytes):
        if len(line) > self.max_line_bytes:
            return None
        fields = line.split(b",")
        if fields[0].strip().lower() == b"t_ms":
            return True
        if len(fields) not in (8, 11):
            return None
        try:
            t_ms = float(fields[0])
            head = fields[1].strip()
            if head in self._names:
                s = self._names[head]
            else:
                s = int(head)
                if not 0 <= s <= 255:
                    return None
            v = [float(f) for f in fields[2:]]
        except ValueError:
            return None
        if not (math.isfinite(t_ms) and t_ms >= 0 and all(math.isfinite(x) for x in v)):
            return None
        return s, round(t_ms * 1000.0), v

    def config(self) -> dict:
        return {
            "mode": self.mode,
            "units": dataclasses.asdict(self.units),
            "placements": list(self.placements),
            "max_line_bytes": self.max_line_bytes,
        }


def encode_csv_line(t_ms: float, sensor: int | str, acc, gyr, mag=None) -> bytes:
    """One CSV sample line (for emulators and tests), values as given (no unit conversion)."""
    vals = [*acc, *gyr, *(() if mag is None else mag)]
    return (f"{t_ms:.3f},{sensor}," + ",".join(f"{x:.6g}" for x in vals) + "\n").encode()
