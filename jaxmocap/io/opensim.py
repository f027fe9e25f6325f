"""OpenSim files: OpenSense ``.sto`` orientation tables and ``.mot`` joint-angle tables.

Orientation tables (``.sto``, as OpenSense's ``IMUPlacer`` and ``IMUInverseKinematics`` read
them)::

    DataRate=100.000000
    DataType=Quaternion
    version=3
    OpenSimVersion=4.5
    endheader
    time<TAB>pelvis_imu<TAB>femur_r_imu ...
    0<TAB>w,x,y,z<TAB>w,x,y,z ...

Tab-separated, first column ``time`` in seconds, one column per IMU, each cell a scalar-first
unit quaternion ``w,x,y,z`` (comma-separated) giving the IMU frame's orientation in the
OpenSim ground frame. IMU columns are named after the OpenSim body the IMU sits on; for the
Rajagopal (2015) full-body model used in the OpenSense examples:

================  =================
jaxmocap          OpenSim IMU name
================  =================
``pelvis``        ``pelvis_imu``
``thigh_l/r``     ``femur_l/r_imu``
``shank_l/r``     ``tibia_l/r_imu``
``foot_l/r``      ``calcn_l/r_imu``
================  =================

(:data:`OPENSIM_IMU_NAMES`). Other names (``torso_imu``...) are read and written as given.

Frames. jaxmocap's world frame is ENU (``z`` up); OpenSim's ground frame is ``Y`` up. The
writer applies a world rotation ``q_opensim_world`` (``world_rotation``, wxyz) to every
orientation, ``q_opensim_sensor = q_opensim_world ⊗ q_world_sensor``, and the reader undoes it.
The default, :data:`Q_OPENSIM_FROM_ENU`, is a rotation of −90° about ``x``: east → OpenSim
``+X``, up → ``+Y``, north → ``−Z``. It is the same rotation as OpenSense's
``sensor_to_opensim_rotations = -1.5707963267948966 0 0`` (the setting of its Xsens example),
so files written with the default must be used with ``sensor_to_opensim_rotations`` set to
``0 0 0``; alternatively write with ``world_rotation=(1, 0, 0, 0)`` and keep OpenSense's
−π/2. Heading (rotation about the vertical) is left to OpenSense's ``base_imu_label`` /
``base_heading_axis``.

Motion tables (``.mot``) hold joint angles over time (``inDegrees=yes`` by default).

References: Al Borno et al. (2022), OpenSense: an open-source toolbox for inertial-
measurement-unit-based measurement of lower extremity kinematics, J NeuroEng Rehabil 19:22,
doi:10.1186/s12984-022-01001-x. Rajagopal et al. (2016), Full-body musculoskeletal model for
muscle-driven simulation of human gait, IEEE TBME 63(10), doi:10.1109/TBME.2016.2586891.
"""

from __future__ import annotations

import io
import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from .._rotations import _hamilton

__all__ = [
    "OPENSIM_IMU_NAMES",
    "OpenSimFormatError",
    "MotTable",
    "OrientationTable",
    "PLACEMENT_FROM_OPENSIM",
    "Q_OPENSIM_FROM_ENU",
    "RAJAGOPAL_COORDINATES",
    "read_mot",
    "read_sto",
    "write_mot",
    "write_sto",
]

OPENSIM_IMU_NAMES: dict[str, str] = {
    "pelvis": "pelvis_imu",
    "thigh_l": "femur_l_imu",
    "shank_l": "tibia_l_imu",
    "foot_l": "calcn_l_imu",
    "thigh_r": "femur_r_imu",
    "shank_r": "tibia_r_imu",
    "foot_r": "calcn_r_imu",
}
"""jaxmocap placement → OpenSim IMU frame name (Rajagopal model, OpenSense examples)."""

PLACEMENT_FROM_OPENSIM: dict[str, str] = {v: k for k, v in OPENSIM_IMU_NAMES.items()}
"""OpenSim IMU frame name → jaxmocap placement."""

_S = math.sqrt(0.5)
Q_OPENSIM_FROM_ENU: tuple[float, float, float, float] = (_S, -_S, 0.0, 0.0)
"""``q_opensim_world`` (wxyz): −90° about ``x``, taking ENU (z up) to OpenSim ground (Y up)."""

RAJAGOPAL_COORDINATES: dict[str, str] = {
    f"{j}_{s}_{a}_deg": c.format(s=s)
    for s in ("l", "r")
    for j, a, c in (
        ("hip", "flexion", "hip_flexion_{s}"),
        ("hip", "adduction", "hip_adduction_{s}"),
        ("hip", "rotation", "hip_rotation_{s}"),
        ("knee", "flexion", "knee_angle_{s}"),
        ("ankle", "flexion", "ankle_angle_{s}"),
    )
}
"""jaxmocap joint-angle column → Rajagopal-model coordinate of the same motion, for
``write_mot(..., column_names=RAJAGOPAL_COORDINATES)``. Names only: the model's sign
conventions (e.g. ``ankle_angle`` positive in dorsiflexion) must be checked against the
kinematics module's before comparing numbers."""


class OpenSimFormatError(ValueError):
    """An ``.sto`` / ``.mot`` file that cannot be read; the message names file, column, row."""


class OrientationTable(NamedTuple):
    """An OpenSense orientation table.

    Attributes:
        time_s: ``(T,)`` seconds.
        q_world_sensor: name → ``(T, 4)`` unit quaternions ``(w, x, y, z)`` of each IMU frame
            in jaxmocap's ENU world (after undoing ``world_rotation``); keyed by placement
            where the OpenSim name is in :data:`PLACEMENT_FROM_OPENSIM`, else by the column name.
        header: the header's ``key=value`` lines (``DataRate``, ``DataType``, ``version``,
            ``OpenSimVersion``...), as strings.
    """

    time_s: np.ndarray
    q_world_sensor: dict[str, np.ndarray]
    header: dict[str, str]


class MotTable(NamedTuple):
    """An OpenSim motion table.

    Attributes:
        time_s: ``(T,)`` seconds.
        columns: name → ``(T,)`` values as stored (degrees if ``in_degrees`` for rotational
            coordinates; translations in metres either way).
        in_degrees: the header's ``inDegrees``.
        name: the first header line.
        header: the other ``key=value`` header lines.
    """

    time_s: np.ndarray
    columns: dict[str, np.ndarray]
    in_degrees: bool
    name: str
    header: dict[str, str]


def _quat_mul_np(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Hamilton product of ``(..., 4)`` wxyz float64 quaternions, on the host (the tables are
    written in float64 whatever ``jax_enable_x64`` says)."""
    return _hamilton(p, q, np)


def _world_rotation(world_rotation) -> np.ndarray:
    q = np.asarray(world_rotation, dtype=np.float64)
    if q.shape != (4,) or not np.isfinite(q).all() or abs(np.linalg.norm(q) - 1.0) > 1e-6:
        raise ValueError(
            f"world_rotation must be a unit quaternion (w, x, y, z), got {np.asarray(q).tolist()}"
        )
    return q / np.linalg.norm(q)


def _check_time(time_s, what: str) -> np.ndarray:
    t = np.asarray(time_s, dtype=np.float64)
    if t.ndim != 1 or t.size == 0:
        raise ValueError(f"{what}: time_s must have shape (T,) with T >= 1, got {t.shape}")
    if not np.isfinite(t).all():
        raise ValueError(
            f"{what}: time_s row {int(np.flatnonzero(~np.isfinite(t))[0])} is not finite"
        )
    if t.size > 1 and not (np.diff(t) > 0).all():
        r = int(np.flatnonzero(np.diff(t) <= 0)[0])
        raise ValueError(f"{what}: time_s is not strictly increasing at rows {r}->{r + 1}")
    return t


def _fmt(digits: int) -> str:
    return f"%.{digits}g"


def write_sto(
    path: str | Path,
    time_s,
    q_world_sensor: Mapping[str, Any],
    *,
    world_rotation=Q_OPENSIM_FROM_ENU,
    data_rate_hz: float | None = None,
    opensim_version: str = "4.5",
    digits: int = 17,
) -> Path:
    """Write IMU orientations as an OpenSense ``.sto`` quaternion table.

    Args:
        path: output file (``.sto``).
        time_s: ``(T,)`` seconds, strictly increasing.
        q_world_sensor: name → ``(T, 4)`` unit quaternions ``(w, x, y, z)``, each the IMU frame's
            orientation in jaxmocap's ENU world. Placement names are written under their OpenSim
            IMU names (:data:`OPENSIM_IMU_NAMES`); any other name is written as given.
        world_rotation: ``q_opensim_world`` (wxyz) applied to every orientation; the default
            :data:`Q_OPENSIM_FROM_ENU` takes ENU (z up) to OpenSim ground (Y up). Pass
            ``(1, 0, 0, 0)`` to write the world frame unchanged.
        data_rate_hz: the ``DataRate`` header; default ``1 / median(diff(time_s))`` (0 for a
            single-row table such as OpenSense's calibration pose: pass the recording's rate).
        opensim_version: the ``OpenSimVersion`` header.
        digits: significant digits per number (17 = exact float64 round trip).

    Returns:
        The path written.

    Raises:
        ValueError: bad shapes, non-finite or non-unit quaternions, bad time, duplicate names.
    """
    path = Path(path)
    t = _check_time(time_s, str(path))
    qw = _world_rotation(world_rotation)
    names, blocks = [], []
    for key, q in q_world_sensor.items():
        q = np.asarray(q, dtype=np.float64)
        if q.shape != (t.size, 4):
            raise ValueError(f"{path}: {key!r}: expected shape ({t.size}, 4), got {q.shape}")
        bad = ~np.isfinite(q).all(axis=1) | (np.abs(np.linalg.norm(q, axis=1) - 1.0) > 1e-3)
        if bad.any():
            r = int(np.flatnonzero(bad)[0])
            raise ValueError(
                f"{path}: {key!r} row {r}: {q[r].tolist()} is not a finite unit quaternion "
                "(OpenSense needs an orientation at every row)"
            )
        name = OPENSIM_IMU_NAMES.get(key, key)
        if "\t" in name or "," in name or not name:
            raise ValueError(f"{path}: column name {name!r} cannot hold tabs or commas")
        names.append(name)
        blocks.append(_quat_mul_np(np.broadcast_to(qw, q.shape), q))
    if len(set(names)) != len(names):
        raise ValueError(f"{path}: two columns would both be named {sorted(names)}")
    if data_rate_hz is None:
        data_rate_hz = float(1.0 / np.median(np.diff(t))) if t.size > 1 else 0.0
    data = np.concatenate([t[:, None], *blocks], axis=1)
    f = _fmt(digits)
    row_fmt = "\t".join([f] + [",".join([f] * 4)] * len(names))
    head = (
        f"DataRate={data_rate_hz:.6f}\nDataType=Quaternion\nversion=3\n"
        f"OpenSimVersion={opensim_version}\nendheader\n" + "\t".join(["time", *names]) + "\n"
    )
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w", encoding="utf-8", newline="\n") as fh:
        fh.write(head)
        np.savetxt(fh, data, fmt=row_fmt)
    return path


def _split_header(path: Path) -> tuple[list[str], list[str], int]:
    text = path.read_text(encoding="utf-8-sig")
    lines = text.splitlines()
    for i, line in enumerate(lines):
        if line.strip().lower() == "endheader":
            return lines[:i], lines[i + 1 :], i + 1
    raise OpenSimFormatError(f"{path}: no 'endheader' line")


def _header_dict(lines: list[str]) -> dict[str, str]:
    out = {}
    for line in lines:
        if "=" in line:
            k, v = line.split("=", 1)
            out[k.strip()] = v.strip()
    return out


def _parse_rows(
    path: Path, body: list[str], n_fields: int, names: list[str], header_lines: int
) -> np.ndarray:
    """``(T, n_fields)`` floats from tab/comma-separated ``body``; errors name line and column."""
    rows = [r for r in body if r.strip()]
    if not rows:
        return np.zeros((0, n_fields))
    flat = "\n".join(r.strip().replace("\t", ",") for r in rows)
    try:
        data = np.loadtxt(io.StringIO(flat), delimiter=",", ndmin=2, dtype=np.float64)
        if data.shape == (len(rows), n_fields):
            return data
    except ValueError:
        pass
    # Slow path, only on error: find the first bad row and cell.
    for r, line in enumerate(body):
        if not line.strip():
            continue
        cells = line.strip().split("\t")
        lineno = header_lines + 2 + r
        if len(cells) != len(names):
            raise OpenSimFormatError(
                f"{path}: row {r} (line {lineno}) has {len(cells)} tab-separated cells, the "
                f"column line has {len(names)}"
            )
        for name, cell in zip(names, cells):
            parts = cell.split(",")
            want = 1 if name == "time" else (n_fields - 1) // (len(names) - 1)
            if len(parts) != want:
                raise OpenSimFormatError(
                    f"{path}: column {name!r}, row {r} (line {lineno}): {cell!r} has "
                    f"{len(parts)} comma-separated numbers, expected {want}"
                )
            for part in parts:
                try:
                    float(part)
                except ValueError:
                    raise OpenSimFormatError(
                        f"{path}: column {name!r}, row {r} (line {lineno}): {part!r} is not a "
                        "number"
                    ) from None
    raise OpenSimFormatError(f"{path}: could not parse the data rows")


def read_sto(
    path: str | Path, *, world_rotation=Q_OPENSIM_FROM_ENU, placements: bool = True
) -> OrientationTable:
    """Read an OpenSense ``.sto`` quaternion table.

    Args:
        path: the ``.sto`` file (header, ``endheader``, a ``time`` column, ``w,x,y,z`` cells).
        world_rotation: the ``q_opensim_world`` the file was written with; its inverse is
            applied so that the result is in jaxmocap's ENU world. Pass ``(1, 0, 0, 0)`` to get
            the OpenSim ground frame.
        placements: key the result by jaxmocap placement where the IMU name is known.

    Returns:
        :class:`OrientationTable`; quaternions are normalised (files carry ~6 digits).

    Raises:
        OpenSimFormatError: no ``endheader``, ``DataType`` other than ``Quaternion``, first
            column not ``time``, ragged rows, cells without 4 numbers, non-increasing time;
            messages name file, column and row.
    """
    path = Path(path)
    head, body, n_head = _split_header(path)
    header = _header_dict(head)
    dtype = header.get("DataType", "Quaternion")
    if dtype != "Quaternion":
        raise OpenSimFormatError(
            f"{path}: DataType={dtype}; read_sto reads orientation tables (DataType=Quaternion)"
        )
    while body and not body[0].strip():
        body, n_head = body[1:], n_head + 1
    if not body:
        raise OpenSimFormatError(f"{path}: no column line after 'endheader'")
    names = [c.strip() for c in body[0].rstrip("\r\n").split("\t")]
    while names and not names[-1]:
        names.pop()
    if not names or names[0] != "time":
        raise OpenSimFormatError(
            f"{path}: first column is {names[0] if names else ''!r}, expected 'time' (line "
            f"{n_head + 1})"
        )
    if len(set(names)) != len(names):
        raise OpenSimFormatError(f"{path}: duplicated column names in {names}")
    data = _parse_rows(path, body[1:], 1 + 4 * (len(names) - 1), names, n_head)
    t = data[:, 0]
    if t.size > 1 and not (np.diff(t) > 0).all():
        r = int(np.flatnonzero(np.diff(t) <= 0)[0])
        raise OpenSimFormatError(
            f"{path}: column 'time' is not increasing at rows {r}->{r + 1} "
            f"({t[r]!r} then {t[r + 1]!r})"
        )
    qw_inv = _world_rotation(world_rotation) * np.array([1.0, -1.0, -1.0, -1.0])
    out = {}
    for j, name in enumerate(names[1:]):
        q = data[:, 1 + 4 * j : 5 + 4 * j]
        norm = np.linalg.norm(q, axis=1)
        bad = ~(np.isfinite(norm) & (norm > 0.5) & (norm < 1.5))
        if bad.any():
            r = int(np.flatnonzero(bad)[0])
            raise OpenSimFormatError(
                f"{path}: column {name!r}, row {r}: {q[r].tolist()} is not a unit quaternion"
            )
        # Renormalise the ~6-digit cells of real files; leave exact unit values (our own
        # 17-digit files) untouched so that a round trip is exact.
        q = np.where((np.abs(norm - 1.0) <= 4e-16)[:, None], q, q / norm[:, None])
        if not np.array_equal(qw_inv, [1.0, 0.0, 0.0, 0.0]):
            q = _quat_mul_np(np.broadcast_to(qw_inv, q.shape), q)
        key = PLACEMENT_FROM_OPENSIM.get(name, name) if placements else name
        out[key] = q
    return OrientationTable(time_s=t, q_world_sensor=out, header=header)


def write_mot(
    path: str | Path,
    time_s,
    angles_deg: Mapping[str, Any],
    *,
    in_degrees: bool = True,
    name: str | None = None,
    column_names: Mapping[str, str] | None = None,
    digits: int = 17,
) -> Path:
    """Write joint angles as an OpenSim ``.mot`` motion table.

    Header: ``<name>``, ``version=1``, ``nRows=T``, ``nColumns=1+N`` (``time`` included),
    ``inDegrees=yes|no``, ``endheader``; then a tab-separated ``time`` + angle table.

    Args:
        path: output file (``.mot``).
        time_s: ``(T,)`` seconds, strictly increasing.
        angles_deg: column name → ``(T,)`` angles in degrees (e.g. ``hip_l_flexion_deg``).
        in_degrees: write degrees (``inDegrees=yes``); ``False`` converts to radians and writes
            ``inDegrees=no``.
        name: first header line; default the file stem.
        column_names: optional renaming, e.g. :data:`RAJAGOPAL_COORDINATES`; names not in it
            are written as given.
        digits: significant digits (17 = exact float64 round trip).

    Returns:
        The path written.
    """
    path = Path(path)
    t = _check_time(time_s, str(path))
    names, cols = [], []
    for key, v in angles_deg.items():
        v = np.asarray(v, dtype=np.float64)
        if v.shape != t.shape:
            raise ValueError(f"{path}: {key!r}: expected shape {t.shape}, got {v.shape}")
        out_name = (column_names or {}).get(key, key)
        if not out_name or any(c in out_name for c in "\t\n\r"):
            raise ValueError(f"{path}: column name {out_name!r} is empty or holds tabs/newlines")
        names.append(out_name)
        cols.append(v if in_degrees else np.deg2rad(v))
    if len(set(names)) != len(names) or "time" in names:
        raise ValueError(f"{path}: column names must be unique and not 'time': {names}")
    data = np.column_stack([t, *cols]) if cols else t[:, None]
    head = (
        f"{name if name is not None else path.stem}\nversion=1\nnRows={t.size}\n"
        f"nColumns={1 + len(names)}\ninDegrees={'yes' if in_degrees else 'no'}\nendheader\n"
        + "\t".join(["time", *names])
        + "\n"
    )
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w", encoding="utf-8", newline="\n") as fh:
        fh.write(head)
        np.savetxt(fh, data, fmt=_fmt(digits), delimiter="\t")
    return path


def read_mot(path: str | Path) -> MotTable:
    """Read an OpenSim ``.mot`` (or plain ``.sto`` table of numbers).

    Returns:
        :class:`MotTable` with values as stored; check ``in_degrees``.

    Raises:
        OpenSimFormatError: no ``endheader``, first column not ``time``, ragged or non-numeric
            rows, ``nRows``/``nColumns`` that disagree with the table, non-increasing time.
    """
    path = Path(path)
    head, body, n_head = _split_header(path)
    header = _header_dict(head)
    title = head[0].strip() if head and "=" not in head[0] else ""
    while body and not body[0].strip():
        body, n_head = body[1:], n_head + 1
    if not body:
        raise OpenSimFormatError(f"{path}: no column line after 'endheader'")
    names = [c.strip() for c in body[0].rstrip("\r\n").split("\t")]
    while names and not names[-1]:
        names.pop()
    if not names or names[0] != "time":
        raise OpenSimFormatError(
            f"{path}: first column is {names[0] if names else ''!r}, expected 'time'"
        )
    data = _parse_rows(path, body[1:], len(names), names, n_head)
    for key, actual in (("nRows", data.shape[0]), ("nColumns", len(names))):
        if key in header and int(float(header[key])) != actual:
            raise OpenSimFormatError(f"{path}: header says {key}={header[key]}, table has {actual}")
    t = data[:, 0]
    if t.size > 1 and not (np.diff(t) > 0).all():
        r = int(np.flatnonzero(np.diff(t) <= 0)[0])
        raise OpenSimFormatError(f"{path}: column 'time' is not increasing at rows {r}->{r + 1}")
    in_deg = header.get("inDegrees", "no").strip().lower() in ("yes", "true", "1")
    columns = {n: data[:, i] for i, n in enumerate(names) if i > 0}
    return MotTable(time_s=t, columns=columns, in_degrees=in_deg, name=title, header=header)
