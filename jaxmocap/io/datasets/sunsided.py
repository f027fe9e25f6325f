"""Reader for the MPU6050 + HMC5883L logs of ``sunsided/sensor-fusion`` (set 2; EUPL-1.2).

Evaluation data only: read it where it lies (``../shared/data/mpu6050-hmc5883l-sunsided``),
never copy it into the project. Each recording folder holds MATLAB v7.3 (HDF5) files with one
``4 × N`` matrix ``[time_s; x; y; z]``: ``mpu6050_accelerometer.mat`` (``accelBuffer``, g),
``mpu6050_gyroscope.mat`` (``gyroBuffer``, deg/s), ``hmc5883l_compass.mat`` (``compassBuffer``,
gauss) and ``mpu6050_temperature.mat`` (``temperatureBuffer``, °C, ``2 × N``).

Scaling. The logged values are counts already divided by the configured sensitivities; the
quantisation steps in the files show the full-scale settings: accelerometer 1/4096 g (±8 g),
gyroscope 1/131 °/s (±250 °/s; it saturates at 32768/131 = 250.14 °/s in fast sweeps, which
the reader counts in ``meta["saturated"]``), magnetometer 1/1090 G (gain ±1.3 G). Converted:
g × 9.80665 → m/s², deg/s → rad/s, gauss × 100 → µT.

Axes. The frame is the set's reference frame (x forward, y left, z up, right-handed).
The accelerometer logs the *gravity direction* (−1 g on the axis pointing up), so it is
negated into specific force. The gyroscope is converted as ``(−x, −y, +z)``: the set's README
names only x as sign-flipped, but the kinematic check ``d f/dt = f × ω`` on the full-sphere
and roll/tilt recordings fits per-axis gains of about (−1.00, −0.91, +1.00) and
(−1.02, −1.02, +1.47) to the logged rates, i.e. y is flipped as well (tested in
``tests/calibrate/test_calibrate_data.py``). The magnetometer axes equal the accelerometer
axes (after an ellipsoid fit the angle between field and specific force varies least, 3.2°
std, for the identity mapping among all 48 signed permutations; mean dip 65.7°).

Time. Host timestamps are bursty (median step ≈ 2 ms, mean ≈ 10 ms) while the sensors sample
at a fixed rate, so by default samples are re-timed uniformly between the first and last
timestamp (``time_base="uniform"``); ``"timestamps"`` keeps the logged times. The magnetometer
(≈ 77 Hz) is linearly interpolated onto the IMU time base (held at the ends).
"""

from __future__ import annotations

from pathlib import Path

import jax.numpy as jnp
import numpy as np

from ..._conventions import GRAVITY_M_S2
from ..._trial import Trial

__all__ = ["RECORDINGS", "read_log", "read_magnetometer"]

RECORDINGS: tuple[str, ...] = (
    "full-sphere",
    "pan-along-x-pointing-forward",
    "pan-along-y-pointing-left",
    "pan-along-z-pointing-up",
    "roll-and-tilt-at-45-90",
    "rotate-ccw-around-x-pointing-forward",
    "rotate-ccw-around-x-pointing-up",
    "rotate-ccw-around-y-pointing-left",
    "rotate-ccw-around-z-pointing-up",
    "unmoved-with-x-pointing-forward",
    "unmoved-with-x-pointing-forward-10min",
    "unmoved-with-z-pointing-front-and-x-up",
    "unmoved-with-z-pointing-front-and-y-down",
)

GYR_SIGNS = (-1.0, -1.0, 1.0)
"""Signs taking the logged gyroscope axes into the set's right-handed frame (see module doc)."""

GYR_FULL_SCALE_DEG_S = 32768.0 / 131.0

_FILES = {
    "acc": ("mpu6050_accelerometer.mat", "accelBuffer", 4),
    "gyr": ("mpu6050_gyroscope.mat", "gyroBuffer", 4),
    "mag": ("hmc5883l_compass.mat", "compassBuffer", 4),
    "temp": ("mpu6050_temperature.mat", "temperatureBuffer", 2),
}


def _load(folder: Path, which: str) -> np.ndarray:
    import h5py

    fname, key, rows = _FILES[which]
    p = folder / fname
    if not p.exists():
        raise ValueError(f"{p}: file not found (expected a sunsided set-2 recording folder)")
    with h5py.File(p, "r") as f:
        if key not in f:
            raise ValueError(f"{p}: no dataset {key!r} (found {list(f.keys())})")
        a = np.asarray(f[key], dtype=float)
    if a.ndim != 2 or a.shape[0] != rows or a.shape[1] < 2:
        raise ValueError(f"{p}: {key}: expected shape ({rows}, N), got {a.shape}")
    bad = ~np.all(np.isfinite(a), axis=0)
    if np.any(bad):
        raise ValueError(f"{p}: {key}: non-finite value at sample {int(np.flatnonzero(bad)[0])}")
    if np.any(np.diff(a[0]) < 0):
        i = int(np.flatnonzero(np.diff(a[0]) < 0)[0]) + 1
        raise ValueError(f"{p}: {key}: time decreases at sample {i}")
    return a


def _retime(t: np.ndarray, time_base: str) -> np.ndarray:
    if time_base == "uniform":
        return np.linspace(t[0], t[-1], t.size)
    if time_base == "timestamps":
        return t
    raise ValueError(f"time_base: expected 'uniform' or 'timestamps', got {time_base!r}")


def read_magnetometer(path: str | Path, *, time_base: str = "uniform"):
    """The magnetometer samples at their own times: ``(time_s (N,), mag_ut (N, 3))`` NumPy.

    Use these for a magnetometer fit (no interpolation).
    """
    m = _load(Path(path), "mag")
    return _retime(m[0], time_base), m[1:].T * 100.0


def read_log(
    path: str | Path,
    *,
    time_base: str = "uniform",
    sensor_id: str | None = None,
    placement: str = "imu",
) -> Trial:
    """Read one set-2 recording folder as a one-placement (``"imu"``) :class:`Trial`.

    Args:
        path: a recording folder, e.g. ``.../set-2/full-sphere``.
        time_base: ``"uniform"`` (default; see module doc) or ``"timestamps"``.
        sensor_id: sidecar id of the unit (default ``"sunsided-mpu6050-hmc5883l"``).
        placement: the sensor's name (default ``"imu"``); a lower-body name such as
            ``"pelvis"`` lets the trial go through :func:`jaxmocap.io.write_trial` and
            ``jaxmocap process`` (orientation only).

    Returns:
        Trial with ``acc`` (m/s², specific force), ``gyr`` (rad/s), ``mag`` (µT) on the IMU
        time base; ``reference["temperature_c"]`` (°C); sidecar ``sampling_rate_hz``,
        ``saturated = {"gyr": n}``, ``sensors``, ``source``, ``license``.

    Raises:
        ValueError: missing file or dataset, wrong shape, non-finite values, time going back,
            accelerometer/gyroscope time stamps that differ (names the file).
    """
    folder = Path(path)
    acc = _load(folder, "acc")
    gyr = _load(folder, "gyr")
    mag = _load(folder, "mag")
    temp = _load(folder, "temp")
    if acc.shape != gyr.shape or not np.array_equal(acc[0], gyr[0]):
        raise ValueError(f"{folder}: accelerometer and gyroscope time stamps differ")
    if temp.shape[1] != acc.shape[1]:
        raise ValueError(f"{folder}: temperature has {temp.shape[1]} samples, IMU {acc.shape[1]}")
    t = _retime(acc[0], time_base)
    tm = _retime(mag[0], time_base)
    mag_i = np.stack([np.interp(t, tm, mag[1 + i]) for i in range(3)], axis=1) * 100.0
    acc_si = -acc[1:].T * GRAVITY_M_S2
    sat = int(np.sum(np.any(np.abs(gyr[1:]) >= GYR_FULL_SCALE_DEG_S - 1e-6, axis=0)))
    gyr_si = np.radians(gyr[1:].T) * np.asarray(GYR_SIGNS)[None, :]
    rate = (t.size - 1) / (t[-1] - t[0])
    meta = {
        "sampling_rate_hz": float(rate) if time_base == "uniform" else None,
        "saturated": {"gyr": sat},
        "sensors": {placement: {"id": sensor_id or "sunsided-mpu6050-hmc5883l"}},
        "source": {
            "dataset": "mpu6050-hmc5883l-sunsided",
            "recording": folder.name,
            "mag_samples": int(mag.shape[1]),
        },
        "license": "EUPL-1.2 (sunsided/sensor-fusion); evaluation only",
    }
    return Trial.from_arrays(
        jnp.asarray(t - t[0]),
        {
            placement: {
                "acc": jnp.asarray(acc_si),
                "gyr": jnp.asarray(gyr_si),
                "mag": jnp.asarray(mag_i),
            }
        },
        reference={"temperature_c": jnp.asarray(temp[1])},
        meta=meta,
    )
