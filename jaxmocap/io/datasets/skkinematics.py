"""scikit-kinematics sensor samples: Xsens thigh + shank walk and vendor files (BSD-3-Clause).

The test data of ``thomas-haslwanter/scikit-kinematics`` (commit ``14bed21``; BSD 3-clause,
Copyright (C) 2016 Thomas Haslwanter): Xsens MT Manager text exports (a synchronous thigh +
shank pair during walking at 120 Hz, and a hand-held test movement at 50 Hz with the Xsens
orientation), a YEI 3-Space log, an x-io x-IMU session and an x-io NGIMU session. The C3D file
of a Vicon Blue Trident on the left foot is read by :func:`read_c3d_imu`.

Readers: :func:`read_xsens` (any Xsens text export), :func:`read_walking` (the thigh + shank
pair as one trial), :func:`read_yei`, :func:`read_ximu`, :func:`read_ngimu_session`,
:func:`read_c3d_imu`. All convert to m/s² (specific force), rad/s and µT where the unit is
known, and keep each sensor's own axes. Vendor on-board orientations are attached as
``reference["<placement>_vendor_q"]`` = ``q_world_sensor`` (w, x, y, z): they are *not* an
independent reference.
"""

from __future__ import annotations

import os
import struct
from pathlib import Path
from typing import Any

import numpy as np

from ..._trial import Trial
from ._common import (
    DEG_TO_RAD,
    G_TO_M_S2,
    GAUSS_TO_UT,
    as_dir,
    as_file,
    check_finite,
    fill_gaps_by_counter,
    fill_gaps_by_time,
    make_trial,
    read_delimited,
    read_xsens_text,
    xsens_columns,
    xsens_columns_optional,
)
from .xio import read_ngimu_sensors

__all__ = [
    "read_c3d_imu",
    "read_ngimu_session",
    "read_walking",
    "read_xsens",
    "read_yei",
    "read_ximu",
]

_WHAT = "scikit-kinematics sample"
_LICENCE = "BSD-3-Clause (thomas-haslwanter/scikit-kinematics tests/data)"
_XSENS_MAG = "a.u. (Xsens normalised to the local field at calibration, norm ~1)"


def _xsens_arrays(path: Path, mag_field_ut: float | None) -> tuple[dict[str, Any], dict[str, Any]]:
    names, values, head = read_xsens_text(path, what=_WHAT)
    check_finite(values, names, what=_WHAT, path=path)
    rate = head["sampling_rate_hz"]
    if rate is None or rate <= 0:
        raise ValueError(f"{_WHAT}: {path}: no '// Sample rate: ... Hz' line before the header")
    counter = values[:, 0]
    if not np.all(counter == np.rint(counter)):
        raise ValueError(f"{_WHAT}: {path}: {names[0]} must hold whole numbers")
    # The Xsens sample counter is 16 bit: unwrap it before looking for dropped samples.
    c = counter.astype(np.int64)
    wraps = np.concatenate([[0], np.cumsum(np.diff(c) < -32768)])
    c = c + 65536 * wraps
    acc = xsens_columns(names, values, "Acc", what=_WHAT, path=path)
    gyr = xsens_columns(names, values, "Gyr", what=_WHAT, path=path)
    mag = xsens_columns_optional(names, values, "Mag")
    quat = None
    # MT Manager 4 names the quaternion Quat_w..z, later versions Quat_q0..q3 (same order).
    for quat_keys in ([f"Quat_{k}" for k in "wxyz"], [f"Quat_q{k}" for k in "0123"]):
        if all(k in names for k in quat_keys):
            quat = values[:, [names.index(k) for k in quat_keys]]
            break
    parts = [acc, gyr] + [x for x in (mag, quat) if x is not None]
    grid, mask, report = fill_gaps_by_counter(
        c, np.concatenate(parts, axis=1), int(c[0]), int(c[-1]) + 1, what=f"{_WHAT}: {path}"
    )
    out: dict[str, Any] = {"acc": grid[:, 0:3], "gyr": grid[:, 3:6], "mag": None, "quat": None}
    k = 6
    if mag is not None:
        out["mag"] = grid[:, k : k + 3] * (1.0 if mag_field_ut is None else float(mag_field_ut))
        k += 3
    if quat is not None:
        out["quat"] = grid[:, k : k + 4]
    out["counter"] = np.arange(int(c[0]), int(c[-1]) + 1)
    out["mask"] = mask
    info = {
        "sampling_rate_hz": rate,
        "header_comments": head["comments"],
        "first_counter": int(c[0]),
        "gaps": report,
    }
    return out, info


def _xsens_meta(
    path: Path, placement: str, info: dict, mag_field_ut: float | None
) -> dict[str, Any]:
    return {
        "source_file": path.name,
        "sampling_rate_hz": info["sampling_rate_hz"],
        "licence": _LICENCE,
        "units_in_file": {"acc": "m/s^2", "gyr": "rad/s", "mag": _XSENS_MAG},
        "mag_unit": "uT" if mag_field_ut is not None else _XSENS_MAG,
        "header_comments": info["header_comments"],
    }


def read_xsens(
    path: str | os.PathLike, *, placement: str = "imu", mag_field_ut: float | None = None
) -> Trial:
    """Read one Xsens MT Manager text export (``Counter``, ``Acc_*``, ``Gyr_*``, ``Mag_*`` ...).

    Args:
        path: e.g. ``data_xsens.txt`` (hand-held test movement, 50 Hz, with the Xsens
            orientation) or ``walking_xsens_upperLeg.txt`` (thigh during walking, 120 Hz).
        placement: the placement name for the unit (``"imu"`` by default: the files do not say
            where it was; use :func:`read_walking` for the thigh + shank pair).
        mag_field_ut: local field strength (µT) to scale the normalised magnetometer by; by
            default the Xsens arbitrary units (norm about 1) are kept (``meta["mag_unit"]``).

    Returns:
        A trial with one placement: ``acc`` ``(T, 3)`` m/s², ``gyr`` ``(T, 3)`` rad/s, ``mag``
        ``(T, 3)``, Xsens body axes; ``time_s = (counter - first counter) / rate`` with the
        rate of the ``// Sample rate`` line (dropped counters are filled, masked ``False``).
        If the export has ``Quat_w..z``: ``reference["<placement>_vendor_q"]`` ``(T, 4)``, the
        Xsens filter's ``q_world_sensor`` (checked: it rotates the resting specific force to
        +z; heading convention of the export, ENU or NWU, is not stated).
    """
    p = as_file(path, _WHAT)
    arr, info = _xsens_arrays(p, mag_field_ut)
    n = arr["counter"].shape[0]
    time_s = np.arange(n) / info["sampling_rate_hz"]
    meta = _xsens_meta(p, placement, info, mag_field_ut)
    meta.update(
        dataset="scikit-kinematics-sensor-samples",
        trial=p.stem,
        sensor={placement: "Xsens MT unit (placement not documented)"},
        axes={placement: "Xsens body axes (sensor frame)"},
        first_counter=info["first_counter"],
        gaps={placement: info["gaps"]},
    )
    reference = {}
    if arr["quat"] is not None:
        reference[f"{placement}_vendor_q"] = arr["quat"]
        meta["vendor_q"] = "Xsens on-board filter q_world_sensor (not an independent reference)"
    sensors = {placement: {"acc": arr["acc"], "gyr": arr["gyr"], "mag": arr["mag"]}}
    return make_trial(
        time_s, sensors, mask={placement: arr["mask"]}, reference=reference, meta=meta
    )


def read_walking(
    folder: str | os.PathLike, *, side: str = "r", mag_field_ut: float | None = None
) -> Trial:
    """The synchronous Xsens thigh + shank walk (``walking_xsens_upperLeg/lowerLeg.txt``, 120 Hz).

    Args:
        folder: the scikit-kinematics sample folder.
        side: ``"r"`` or ``"l"``: which leg to call it. The files do not say which leg (nor how
            the units were oriented on the segments); ``meta["side_documented"]`` is ``False``.
        mag_field_ut: as :func:`read_xsens`.

    Returns:
        A trial with ``thigh_<side>`` (upper-leg unit) and ``shank_<side>`` (lower-leg unit),
        3 511 samples at 120 Hz on the shared sample counter (``time_s = (counter - first) /
        120``), units as :func:`read_xsens`.
    """
    if side not in ("l", "r"):
        raise ValueError(f"side must be 'l' or 'r', got {side!r}")
    d = as_dir(folder, _WHAT)
    parts = {}
    for seg, fname in (
        ("thigh", "walking_xsens_upperLeg.txt"),
        ("shank", "walking_xsens_lowerLeg.txt"),
    ):
        p = as_file(d / fname, _WHAT)
        parts[f"{seg}_{side}"] = (p, *_xsens_arrays(p, mag_field_ut))
    (pa, a, ia), (pb, b, ib) = parts.values()
    if ia["sampling_rate_hz"] != ib["sampling_rate_hz"]:
        raise ValueError(f"{_WHAT}: {pa.name} and {pb.name} have different sampling rates")
    if not np.array_equal(a["counter"], b["counter"]):
        raise ValueError(
            f"{_WHAT}: {pa.name} counters {a['counter'][0]}..{a['counter'][-1]} and {pb.name} "
            f"{b['counter'][0]}..{b['counter'][-1]} differ: not one synchronous recording"
        )
    rate = ia["sampling_rate_hz"]
    n = a["counter"].shape[0]
    sensors, mask = {}, {}
    for name, (_, arr, _) in parts.items():
        sensors[name] = {"acc": arr["acc"], "gyr": arr["gyr"], "mag": arr["mag"]}
        mask[name] = arr["mask"]
    meta = _xsens_meta(pa, "", ia, mag_field_ut)
    meta.pop("source_file")
    meta.update(
        dataset="scikit-kinematics-sensor-samples",
        trial="walking_xsens",
        source_files=[pa.name, pb.name],
        sensor={
            f"thigh_{side}": "Xsens MT unit on the upper leg (walking_xsens_upperLeg.txt)",
            f"shank_{side}": "Xsens MT unit on the lower leg (walking_xsens_lowerLeg.txt)",
        },
        axes={k: "Xsens body axes; orientation on the segment not documented" for k in sensors},
        side_documented=False,
        first_counter=ia["first_counter"],
        gaps={k: v[2]["gaps"] for k, v in parts.items()},
    )
    return make_trial(np.arange(n) / rate, sensors, mask=mask, meta=meta)


def read_yei(path: str | os.PathLike, *, placement: str = "imu") -> Trial:
    """Read a YEI 3-Space sensor log (``data_yei.txt``, about 110 Hz).

    The file's comment line names the columns: ``ChipTimeUS, RawGyro X/Y/Z`` (rad/s),
    ``RawCompass X/Y/Z`` (gauss), ``RawAccel X/Y/Z`` (g).

    Returns:
        A trial with one placement: ``acc`` m/s² (×9.80665), ``gyr`` rad/s, ``mag`` µT (×100),
        YEI body axes; ``time_s`` from the chip clock (µs), starting at 0; timestamp gaps are
        filled with held samples masked ``False``.
    """
    p = as_file(path, _WHAT)
    with open(p, encoding="utf-8", errors="replace") as fh:
        first = fh.readline()
    expect = ("ChipTimeUS", "RawGyroX", "RawCompassX", "RawAccelX")
    if not first.lstrip().startswith("#") or not all(k in first for k in expect):
        raise ValueError(
            f"{_WHAT}: {p}: expected a YEI '# Data format: \"%int(ChipTimeUS),%float(RawGyroX)...' "
            "comment on line 1"
        )
    names = ["t_us", "gx", "gy", "gz", "mx", "my", "mz", "ax", "ay", "az"]
    # Column names come from the comment line; the numeric rows follow from line 2.
    _, values = read_delimited(p, what=_WHAT, header_line=0, delimiter=",", expect_columns=None)
    if values.shape[1] != len(names):
        raise ValueError(f"{_WHAT}: {p}: expected {len(names)} columns, got {values.shape[1]}")
    check_finite(values, names, what=_WHAT, path=p)
    t = (values[:, 0] - values[0, 0]) * 1e-6
    data = np.concatenate(
        [values[:, 7:10] * G_TO_M_S2, values[:, 1:4], values[:, 4:7] * GAUSS_TO_UT], axis=1
    )
    d = np.diff(t)
    dt = float(np.median(d))
    t, data, mask, report = fill_gaps_by_time(t, data, dt, what=f"{_WHAT}: {p}")
    meta = {
        "dataset": "scikit-kinematics-sensor-samples",
        "trial": p.stem,
        "source_file": p.name,
        "sampling_rate_hz": 1.0 / dt,
        "licence": _LICENCE,
        "sensor": {placement: "YEI 3-Space sensor (placement not documented)"},
        "axes": {placement: "YEI body axes (sensor frame)"},
        "units_in_file": {"acc": "g", "gyr": "rad/s", "mag": "gauss", "time": "us"},
        "gaps": {placement: report},
    }
    sensors = {placement: {"acc": data[:, 0:3], "gyr": data[:, 3:6], "mag": data[:, 6:9]}}
    return make_trial(t, sensors, mask={placement: mask}, meta=meta)


_XIMU_RATES = {k: float(2 ** (k - 1)) for k in range(1, 11)}  # register flag -> Hz (1..512)


def read_ximu(path: str | os.PathLike, *, placement: str = "imu") -> Trial:
    """Read an x-io x-IMU session (``<n>_CalInertialAndMag.csv``, ``_Quaternion``, ``_Registers``).

    Args:
        path: the session folder (with exactly one session) or any of its three files.

    Returns:
        A trial with one placement: ``acc`` m/s² (from g), ``gyr`` rad/s (from deg/s), ``mag``
        µT (from gauss), x-IMU body axes, at the ``InertialAndMagneticDataRate`` of the
        registers (256 Hz here): ``time_s = i / rate``, since the packet numbers count every
        packet type and are not a clock. ``reference["<placement>_vendor_q"]``: the on-board
        AHRS quaternion (128 Hz), held onto the inertial samples by packet number, and
        **conjugated**: the exported ``Element 1..4`` is ``(w, x, y, z)`` of the earth frame
        relative to the sensor (checked here: consecutive conjugated quaternions reproduce the
        gyroscope, the unconjugated ones do not).
    """
    p = Path(path)
    if p.is_dir():
        sessions = sorted(
            f.name.removesuffix("_CalInertialAndMag.csv") for f in p.glob("*_CalInertialAndMag.csv")
        )
        if len(sessions) != 1:
            raise ValueError(
                f"{_WHAT}: {p}: expected one *_CalInertialAndMag.csv, found {len(sessions)}"
            )
        stem = p / sessions[0]
    else:
        p = as_file(p, _WHAT)
        for suffix in ("_CalInertialAndMag", "_Quaternion", "_Registers"):
            if p.stem.endswith(suffix):
                stem = p.parent / p.stem.removesuffix(suffix)
                break
        else:
            raise ValueError(
                f"{_WHAT}: {p}: not an x-IMU session file (*_CalInertialAndMag.csv ...)"
            )
    ipath = as_file(f"{stem}_CalInertialAndMag.csv", _WHAT)
    cols = (
        "Packet number",
        "Gyroscope X (deg/s)", "Gyroscope Y (deg/s)", "Gyroscope Z (deg/s)",
        "Accelerometer X (g)", "Accelerometer Y (g)", "Accelerometer Z (g)",
        "Magnetometer X (G)", "Magnetometer Y (G)", "Magnetometer Z (G)",
    )  # fmt: skip
    names, v = read_delimited(ipath, what=_WHAT, header_line=0, delimiter=",", expect_columns=cols)
    check_finite(v, names, what=_WHAT, path=ipath)
    v = v[:, [names.index(c) for c in cols]]
    rate = None
    rpath = Path(f"{stem}_Registers.csv")
    if rpath.is_file():
        with open(rpath, encoding="utf-8") as fh:
            for line in fh:
                f = line.strip().split(",")
                if len(f) >= 5 and f[4] == "InertialAndMagneticDataRate":
                    rate = _XIMU_RATES.get(int(float(f[2])))
    if rate is None:
        raise ValueError(
            f"{_WHAT}: {rpath}: no InertialAndMagneticDataRate register (needed for the rate)"
        )
    if (np.diff(v[:, 0]) <= 0).any():
        raise ValueError(f"{_WHAT}: {ipath}: packet numbers not increasing")
    n = v.shape[0]
    sensors = {
        placement: {
            "acc": v[:, 4:7] * G_TO_M_S2,
            "gyr": v[:, 1:4] * DEG_TO_RAD,
            "mag": v[:, 7:10] * GAUSS_TO_UT,
        }
    }
    reference = {}
    qpath = Path(f"{stem}_Quaternion.csv")
    if qpath.is_file():
        qn, q = read_delimited(
            qpath, what=_WHAT, header_line=0, delimiter=",", expect_columns=("Packet number",)
        )
        if q.shape[1] != 5:
            raise ValueError(f"{_WHAT}: {qpath}: expected Packet number + 4 elements")
        check_finite(q, qn, what=_WHAT, path=qpath)
        pos = np.clip(np.searchsorted(q[:, 0], v[:, 0], side="right") - 1, 0, len(q) - 1)
        qq = q[pos, 1:5]
        reference[f"{placement}_vendor_q"] = qq * np.array([1.0, -1.0, -1.0, -1.0])
    meta = {
        "dataset": "scikit-kinematics-sensor-samples",
        "trial": stem.name,
        "source_files": [ipath.name, rpath.name] + ([qpath.name] if reference else []),
        "sampling_rate_hz": rate,
        "licence": _LICENCE,
        "sensor": {placement: "x-io x-IMU (placement not documented)"},
        "axes": {placement: "x-IMU body axes (sensor frame)"},
        "units_in_file": {"acc": "g", "gyr": "deg/s", "mag": "gauss"},
        "packet_number_first": int(v[0, 0]),
        "dropped_samples": "not detectable (packet numbers count all packet types)",
    }
    if reference:
        meta["vendor_q"] = (
            "x-IMU AHRS quaternion, conjugated to q_world_sensor, held per packet (not independent)"
        )
    return make_trial(np.arange(n) / rate, sensors, reference=reference, meta=meta)


def read_ngimu_session(folder: str | os.PathLike, *, placement: str = "imu") -> Trial:
    """Read an x-io NGIMU SD-card session (``sensors.csv``, ``quaternion.csv``, ``Settings.txt``).

    Returns:
        A trial with one placement: ``acc`` m/s² (from g), ``gyr`` rad/s (from deg/s), ``mag``
        µT, NGIMU body axes, on the ``sensors.csv`` timestamps (50 Hz here; gaps filled and
        masked). ``reference["<placement>_vendor_q"]``: the on-board AHRS quaternion at the
        nearest-earlier timestamp, conjugated to ``q_world_sensor`` (the exported ``W,X,Y,Z``
        is the earth relative to the sensor; checked against the gyroscope as in
        :func:`read_ximu`). The barometer column is not kept.
    """
    d = as_dir(folder, _WHAT)
    spath = as_file(d / "sensors.csv", _WHAT)
    t, s, mask, report = read_ngimu_sensors(spath)
    rate = report["measured_rate_hz"]
    spath_settings = d / "Settings.txt"
    if spath_settings.is_file():
        for line in spath_settings.read_text(encoding="utf-8", errors="replace").splitlines():
            if line.startswith("/rate/sensors,"):
                rate = float(line.split(",", 1)[1].strip().rstrip("f"))
    reference = {}
    qpath = d / "quaternion.csv"
    if qpath.is_file():
        _, q = read_delimited(
            qpath,
            what=_WHAT,
            header_line=0,
            delimiter=",",
            expect_columns=("Time (s)", "W", "X", "Y", "Z"),
        )
        check_finite(q, ["Time (s)", "W", "X", "Y", "Z"], what=_WHAT, path=qpath)
        pos = np.clip(np.searchsorted(q[:, 0], t, side="right") - 1, 0, len(q) - 1)
        reference[f"{placement}_vendor_q"] = q[pos, 1:5] * np.array([1.0, -1.0, -1.0, -1.0])
    meta = {
        "dataset": "scikit-kinematics-sensor-samples",
        "trial": "data_ngimu",
        "source_files": [spath.name] + ([qpath.name] if reference else []),
        "sampling_rate_hz": rate,
        "licence": _LICENCE,
        "sensor": {placement: "x-io NGIMU (placement not documented)"},
        "axes": {placement: "NGIMU body axes (sensor frame)"},
        "units_in_file": {"acc": "g", "gyr": "deg/s", "mag": "uT"},
        "gaps": {placement: report},
    }
    if reference:
        meta["vendor_q"] = "NGIMU AHRS quaternion, conjugated to q_world_sensor (not independent)"
    sensors = {placement: {"acc": s["acc"], "gyr": s["gyr"], "mag": s["mag"]}}
    return make_trial(t, sensors, mask={placement: mask}, reference=reference, meta=meta)


def _c3d_parameters(buf: bytes, path: Path) -> tuple[dict[tuple[str, str], Any], str]:
    """Parse the parameter section of a C3D file (Intel or DEC-free little-endian floats only).

    Returns ``({(GROUP, NAME): value}, processor)``; values are ``str``/``list[str]`` for
    character parameters and NumPy arrays (Fortran order, as C3D stores them) otherwise.
    """
    if len(buf) < 512 or buf[1] != 0x50:
        raise ValueError(f"{_WHAT}: {path}: not a C3D file (byte 2 of the header must be 0x50)")
    start = (buf[0] - 1) * 512
    if start < 512 or len(buf) < start + 4:
        raise ValueError(f"{_WHAT}: {path}: C3D parameter section outside the file (truncated?)")
    proc = {84: "intel", 85: "dec", 86: "mips"}.get(buf[start + 3], "unknown")
    if proc != "intel":
        raise ValueError(
            f"{_WHAT}: {path}: C3D processor type {proc!r}; only Intel files are supported"
        )
    groups: dict[int, str] = {}
    params: dict[tuple[int, str], Any] = {}
    i = start + 4
    end = start + 512 * buf[start + 2]
    while i + 2 <= min(end, len(buf)):
        nchar = abs(struct.unpack_from("<b", buf, i)[0])
        gid = struct.unpack_from("<b", buf, i + 1)[0]
        if nchar == 0:
            break
        name = buf[i + 2 : i + 2 + nchar].decode("ascii", "replace").upper()
        j = i + 2 + nchar
        (offset,) = struct.unpack_from("<h", buf, j)
        nxt = j + offset
        j += 2
        if gid < 0:
            groups[-gid] = name
        else:
            (typ,) = struct.unpack_from("<b", buf, j)
            nd = buf[j + 1]
            dims = list(buf[j + 2 : j + 2 + nd])
            j += 2 + nd
            count = int(np.prod(dims)) if dims else 1
            size = abs(typ)
            raw = buf[j : j + count * size]
            if len(raw) < count * size:
                raise ValueError(f"{_WHAT}: {path}: C3D parameter {name} truncated")
            if typ == -1:
                if nd <= 1:
                    value: Any = raw.decode("latin-1").rstrip()
                else:
                    w = dims[0]
                    value = [
                        raw[k * w : (k + 1) * w].decode("latin-1").strip()
                        for k in range(count // w)
                    ]
            else:
                dt = {1: "<u1", 2: "<i2", 4: "<f4"}.get(typ)
                if dt is None:
                    raise ValueError(
                        f"{_WHAT}: {path}: C3D parameter {name} has unknown type {typ}"
                    )
                value = np.frombuffer(raw, dtype=dt).reshape(dims[::-1] if dims else ()).copy()
            params[(gid, name)] = value
        if offset == 0:
            break
        i = nxt
    return {(groups.get(g, str(g)), n): v for (g, n), v in params.items()}, proc


def read_c3d_imu(path: str | os.PathLike, *, placement: str = "foot_l") -> Trial:
    """Read the analog IMU channels of a Vicon Blue Trident C3D (``LeftFoot-marche01.c3d``).

    A small pure-NumPy C3D reader (Intel byte order, float or integer data, analog channels
    only; 3-D points, if any, are skipped): C3D specification, https://www.c3d.org/. Analog
    value = (stored - ``ANALOG:OFFSET``) × ``ANALOG:SCALE`` × ``ANALOG:GEN_SCALE``.

    Channel units: ``accel.*`` is labelled mm/s² in the file but reads about 9.9 at rest, so it
    is m/s² (kept as is, ``meta["units_in_file"]`` says so); ``gyro.*`` rad/s; ``mag.*`` tesla →
    µT (×1e6). ``HighG.*`` (the high-range accelerometer) and ``Global Angle.*`` (all zero) are
    not kept.

    Returns:
        A trial with one placement (``foot_l`` by default: the file's name says left foot),
        ``acc``/``gyr``/``mag`` ``(T, 3)`` in the Blue Trident's axes, at the analog rate
        (1200 Hz here, 24 samples per 50 Hz frame); ``time_s = i / rate``.
    """
    p = as_file(path, _WHAT)
    buf = p.read_bytes()
    if len(buf) < 512:
        raise ValueError(
            f"{_WHAT}: {p}: {len(buf)} bytes, a C3D file has at least a 512-byte header"
        )
    params, _ = _c3d_parameters(buf, p)
    h = struct.unpack_from("<10h", buf, 0)
    n_points, n_analog_per_frame, first, last = h[1], h[2], h[3], h[4]
    (scale3d,) = struct.unpack_from("<f", buf, 12)
    data_block = struct.unpack_from("<h", buf, 16)[0]
    (frame_rate,) = struct.unpack_from("<f", buf, 20)
    n_frames = last - first + 1
    used = int(np.asarray(params.get(("ANALOG", "USED"), 0)).ravel()[0])
    labels = params.get(("ANALOG", "LABELS"), [])
    if isinstance(labels, str):
        labels = [labels]
    if used <= 0 or n_analog_per_frame % used:
        raise ValueError(
            f"{_WHAT}: {p}: {used} analog channels do not divide "
            f"{n_analog_per_frame} values per frame"
        )
    per_frame = n_analog_per_frame // used
    is_float = scale3d < 0
    word = 4 if is_float else 2
    frame_words = 4 * n_points + n_analog_per_frame
    need = (data_block - 1) * 512 + n_frames * frame_words * word
    if len(buf) < need:
        raise ValueError(
            f"{_WHAT}: {p}: {len(buf)} bytes, expected {need} for {n_frames} frames of "
            f"{n_points} points and {n_analog_per_frame} analog values (truncated file)"
        )
    raw = np.frombuffer(
        buf,
        dtype="<f4" if is_float else "<i2",
        count=n_frames * frame_words,
        offset=(data_block - 1) * 512,
    )
    raw = raw.reshape(n_frames, frame_words)[:, 4 * n_points :].astype(np.float64)
    analog = raw.reshape(n_frames * per_frame, used)

    def vec(key: str, default: float) -> np.ndarray:
        v = params.get(("ANALOG", key))
        return (
            np.full((used,), default)
            if v is None
            else np.asarray(v, dtype=np.float64).ravel()[:used]
        )

    gen = float(np.asarray(params.get(("ANALOG", "GEN_SCALE"), 1.0)).ravel()[0])
    analog = (analog - vec("OFFSET", 0.0)[None, :]) * vec("SCALE", 1.0)[None, :] * gen
    units = params.get(("ANALOG", "UNITS"), [])
    units = [units] if isinstance(units, str) else list(units)
    rate = float(np.asarray(params.get(("ANALOG", "RATE"), frame_rate * per_frame)).ravel()[0])

    def channels(prefix: str) -> np.ndarray:
        idx = []
        for ax in "xyz":
            name = f"{prefix}.{ax}"
            hits = [k for k, lab in enumerate(labels[:used]) if lab.lower() == name.lower()]
            if not hits:
                raise ValueError(
                    f"{_WHAT}: {p}: no analog channel {name!r}; channels are {labels[:used]}"
                )
            idx.append(hits[0])
        return analog[:, idx]

    acc = channels("accel")
    gyr = channels("gyro")
    mag = channels("mag") * 1e6
    check_finite(
        np.concatenate([acc, gyr, mag], axis=1),
        [f"{k}.{a}" for k in ("accel", "gyro", "mag") for a in "xyz"],
        what=_WHAT,
        path=p,
    )
    unit_of = {lab: (units[k] if k < len(units) else "") for k, lab in enumerate(labels[:used])}
    meta = {
        "dataset": "scikit-kinematics-sensor-samples",
        "trial": p.stem,
        "source_file": p.name,
        "sampling_rate_hz": rate,
        "c3d_frame_rate_hz": float(frame_rate),
        "licence": _LICENCE,
        "sensor": {placement: "Vicon Blue Trident IMU on the left foot (Vicon Nexus 2.12 export)"},
        "axes": {placement: "Blue Trident body axes (sensor frame)"},
        "units_in_file": {
            "acc": f"{unit_of.get('accel.x', '')} as labelled; values are m/s^2",
            "gyr": unit_of.get("gyro.x", ""),
            "mag": unit_of.get("mag.x", ""),
        },
        "analog_channels": labels[:used],
    }
    return make_trial(
        np.arange(acc.shape[0]) / rate, {placement: {"acc": acc, "gyr": gyr, "mag": mag}}, meta=meta
    )
