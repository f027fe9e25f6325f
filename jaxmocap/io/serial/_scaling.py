"""Full-scale ranges of the MPU6050 (accelerometer, gyroscope) and HMC5883L (magnetometer).

Raw register values are signed 16-bit counts; the SI value is ``raw / sensitivity``, with the
sensitivities of the data sheets:

- MPU6050 accelerometer (InvenSense PS-MPU-6000A-00 rev. 3.4, §6.2): ``AFS_SEL`` 0..3 = ±2, ±4,
  ±8, ±16 g → 16384, 8192, 4096, 2048 LSB/g; converted to m/s² with standard gravity
  (9.80665 m/s², :data:`jaxmocap.conventions.GRAVITY_M_S2`).
- MPU6050 gyroscope (same, §6.1): ``FS_SEL`` 0..3 = ±250, ±500, ±1000, ±2000 °/s → 131, 65.5,
  32.8, 16.4 LSB/(°/s) (the data sheet's rounded values, used as is); converted to rad/s.
- HMC5883L magnetometer (Honeywell HMC5883L data sheet, Table 9): gain ``GN`` 0..7 = ±0.88, ±1.3,
  ±1.9, ±2.5, ±4.0, ±4.7, ±5.6, ±8.1 Ga → 1370, 1090, 820, 660, 440, 390, 330, 230 LSB/Ga;
  1 Ga = 100 µT. The chip reports -4096 on an axis that overflowed; such a sample's magnetometer
  reading is invalid (see :data:`HMC5883L_OVERFLOW`).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping

import numpy as np

from ..._conventions import GRAVITY_M_S2

__all__ = [
    "ACC_LSB_PER_G",
    "GYR_LSB_PER_DPS",
    "MAG_LSB_PER_GAUSS",
    "HMC5883L_OVERFLOW",
    "Ranges",
    "parse_ranges",
]

ACC_LSB_PER_G: dict[float, float] = {2: 16384.0, 4: 8192.0, 8: 4096.0, 16: 2048.0}
GYR_LSB_PER_DPS: dict[float, float] = {250: 131.0, 500: 65.5, 1000: 32.8, 2000: 16.4}
MAG_LSB_PER_GAUSS: dict[float, float] = {
    0.88: 1370.0,
    1.3: 1090.0,
    1.9: 820.0,
    2.5: 660.0,
    4.0: 440.0,
    4.7: 390.0,
    5.6: 330.0,
    8.1: 230.0,
}
HMC5883L_OVERFLOW = -4096
"""The HMC5883L's data-output value for an axis that overflowed (data sheet, 'Data Output X')."""

_UT_PER_GAUSS = 100.0


@dataclasses.dataclass(frozen=True)
class Ranges:
    """Configured full-scale ranges of one sensor unit (must match what the firmware set).

    Attributes:
        acc_g: MPU6050 accelerometer range, ±g: one of 2, 4, 8, 16.
        gyr_dps: MPU6050 gyroscope range, ±°/s: one of 250, 500, 1000, 2000.
        mag_gauss: HMC5883L gain setting, ±Ga: one of 0.88, 1.3, 1.9, 2.5, 4.0, 4.7, 5.6, 8.1.
    """

    acc_g: float = 16
    gyr_dps: float = 2000
    mag_gauss: float = 1.3

    def __post_init__(self):
        for name, table in (
            ("acc_g", ACC_LSB_PER_G),
            ("gyr_dps", GYR_LSB_PER_DPS),
            ("mag_gauss", MAG_LSB_PER_GAUSS),
        ):
            value = getattr(self, name)
            if _find(table, value) is None:
                raise ValueError(
                    f"Ranges.{name}={value!r} is not a setting of the chip; "
                    f"expected one of {sorted(table)}"
                )

    @property
    def acc_m_s2_per_lsb(self) -> float:
        return GRAVITY_M_S2 / _lookup(ACC_LSB_PER_G, self.acc_g)

    @property
    def gyr_rad_s_per_lsb(self) -> float:
        return math.radians(1.0) / _lookup(GYR_LSB_PER_DPS, self.gyr_dps)

    @property
    def mag_ut_per_lsb(self) -> float:
        return _UT_PER_GAUSS / _lookup(MAG_LSB_PER_GAUSS, self.mag_gauss)

    def scale(self) -> np.ndarray:
        """``(9,)`` SI units per count for ``acc x,y,z, gyr x,y,z, mag x,y,z``."""
        return np.repeat(
            np.array([self.acc_m_s2_per_lsb, self.gyr_rad_s_per_lsb, self.mag_ut_per_lsb]), 3
        )

    def to_dict(self) -> dict[str, float]:
        return dataclasses.asdict(self)


def _find(table: Mapping[float, float], value: float) -> float | None:
    for key, lsb in table.items():
        if math.isclose(float(value), float(key), rel_tol=0, abs_tol=1e-9):
            return lsb
    return None


def _lookup(table: Mapping[float, float], value: float) -> float:
    lsb = _find(table, value)
    if lsb is None:  # unreachable for a constructed Ranges (validated in __post_init__)
        raise ValueError(f"{value!r} is not a setting; expected one of {sorted(table)}")
    return lsb


def parse_ranges(specs: str | list[str] | None) -> tuple[Ranges, dict[int, Ranges]]:
    """Parse ``--ranges`` specifications into a default and per-sensor-id :class:`Ranges`.

    Each spec is ``[ID:]acc=G,gyr=DPS,mag=GAUSS`` (any subset of the keys); without ``ID`` it
    sets the default for all sensors, with ``ID`` (the frame's sensor id) it overrides the
    default for that sensor only. Example: ``["acc=8,gyr=1000", "3:acc=16"]``.

    Raises:
        ValueError: naming the offending spec and key.
    """
    if specs is None:
        specs = []
    if isinstance(specs, str):
        specs = [specs]
    default: dict[str, float] = {}
    per: dict[int, dict[str, float]] = {}
    keys = {"acc": "acc_g", "gyr": "gyr_dps", "mag": "mag_gauss"}
    for spec in specs:
        target = default
        body = spec.strip()
        if ":" in body:
            sid, body = body.split(":", 1)
            try:
                target = per.setdefault(int(sid), {})
            except ValueError:
                raise ValueError(
                    f"--ranges {spec!r}: sensor id {sid!r} is not an integer"
                ) from None
        for item in filter(None, (p.strip() for p in body.split(","))):
            if "=" not in item:
                raise ValueError(f"--ranges {spec!r}: expected key=value, got {item!r}")
            k, v = (s.strip() for s in item.split("=", 1))
            if k not in keys:
                raise ValueError(f"--ranges {spec!r}: unknown key {k!r}; expected acc, gyr or mag")
            try:
                target[keys[k]] = float(v.rstrip("gGadps"))
            except ValueError:
                raise ValueError(f"--ranges {spec!r}: {k}={v!r} is not a number") from None
    base = Ranges(**default)
    return base, {sid: dataclasses.replace(base, **kw) for sid, kw in per.items()}
