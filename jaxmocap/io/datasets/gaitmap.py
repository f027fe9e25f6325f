"""gaitmap example data: foot-mounted IMUs with a motion-capture reference (MIT licence).

The example folder of ``mad-lab-fau/gaitmap`` (commit ``05ad971``; MIT, Copyright (c) 2020
MaD-Lab Erlangen) holds excerpts of the MaD-Lab / Fraunhofer sensor-position-comparison data:
one foot IMU on each shoe. See the folder's ``SOURCE.md`` for the provenance of every file.

Recordings (``list_trials``):

========================= ================================ ========== ======================
name                      file                             rate       reference
========================= ================================ ========== ======================
``healthy``               ``imu_sample.csv``               204.8 Hz   mocap markers, strides
``not_rotated``           ``imu_sample_not_rotated.csv``   204.8 Hz   as ``healthy``
``ic_stride``             ``imu_sample_ic_stride.csv``     102.4 Hz   stride borders
``stair_up``/``_down``    ``imu_sample_healthy_stair_*``   204.8 Hz   none
``ms_left``/``ms_right``  ``imu_sample_ms_*.csv``          102.4 Hz   none (feet not synced)
========================= ================================ ========== ======================

Conversions: acc stays m/s² (specific force), gyr deg/s → rad/s, mocap mm → m. The sensors keep
their own axes: in ``healthy`` these are gaitmap's *foot sensor frame* (x to the toe tip, y
left, z up; right-handed), in ``not_rotated`` the raw axes of the units as mounted; SOURCE.md says
nothing about the axes of the ``ic_stride``, stair and MS files (at rest the ``ic_stride`` and
stair units read about (-6.4, 0, 7.2) m/s², so they are not in the foot sensor frame).
``left_sensor`` → ``foot_l``,
``right_sensor`` → ``foot_r``.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np

from ..._trial import Trial
from ._common import DEG_TO_RAD, as_dir, as_file, check_finite, make_trial, read_delimited

__all__ = [
    "list_recordings",
    "list_trials",
    "read_example",
    "read_stride_reference",
    "read_trial",
]

_WHAT = "gaitmap example"
_SIDES = {"left_sensor": "foot_l", "right_sensor": "foot_r"}
_FOOT = {"left": "foot_l", "right": "foot_r", "left_sensor": "foot_l", "right_sensor": "foot_r"}
_AXES_FSF = (
    "gaitmap foot sensor frame (aligned by gaitmap): x towards the toe tip (anterior), y left, "
    "z up; right-handed"
)
_AXES_RAW = "raw sensor axes as mounted on the shoe (not aligned; see gaitmap's coordinate docs)"
_AXES_UNKNOWN = "sensor axes as exported; SOURCE.md does not document their orientation"

# name -> (files by side, rate, index kind, axes, stride border file, with mocap+events)
_RECORDINGS: dict[str, dict[str, Any]] = {
    "healthy": {
        "file": "imu_sample.csv",
        "rate": 204.8,
        "index": "sample",
        "axes": _AXES_FSF,
        "borders": "stride_borders_sample.csv",
        "mocap": True,
        "what": "healthy subject, 2 x 20 m walk",
    },
    "not_rotated": {
        "file": "imu_sample_not_rotated.csv",
        "rate": 204.8,
        "index": "sample",
        "axes": _AXES_RAW,
        "borders": "stride_borders_sample.csv",
        "mocap": True,
        "what": "healthy subject, 2 x 20 m walk, raw sensor orientation",
    },
    "ic_stride": {
        "file": "imu_sample_ic_stride.csv",
        "rate": 102.4,
        "index": "sample",
        "axes": _AXES_UNKNOWN,
        "borders": "stride_borders_sample_ic_stride.csv",
        "mocap": False,
        "what": "healthy subject, 4 x 10 m test, strides from mocap starting at initial contact",
    },
    "stair_up": {
        "file": "imu_sample_healthy_stair_up.csv",
        "rate": 204.8,
        "index": "seconds",
        "axes": _AXES_UNKNOWN,
        "borders": None,
        "mocap": False,
        "what": "subject 11 of the MaD stair-ambulation dataset, one staircase up",
    },
    "stair_down": {
        "file": "imu_sample_healthy_stair_down.csv",
        "rate": 204.8,
        "index": "seconds",
        "axes": _AXES_UNKNOWN,
        "borders": None,
        "mocap": False,
        "what": "subject 11 of the MaD stair-ambulation dataset, one staircase down",
    },
    "ms_left": {
        "file": "imu_sample_ms_left.csv",
        "rate": 102.4,
        "index": "single",
        "side": "foot_l",
        "axes": _AXES_UNKNOWN,
        "borders": None,
        "mocap": False,
        "what": "multiple-sclerosis patient, long walk, left foot (not synchronised with right)",
    },
    "ms_right": {
        "file": "imu_sample_ms_right.csv",
        "rate": 102.4,
        "index": "single",
        "side": "foot_r",
        "axes": _AXES_UNKNOWN,
        "borders": None,
        "mocap": False,
        "what": "multiple-sclerosis patient, long walk, right foot (not synchronised with left)",
    },
}

_MARKERS = {"TOE": "toe", "FCC": "heel", "FM5": "fm5"}


def list_trials(folder: str | os.PathLike | None = None) -> list[str]:
    """Names of the recordings :func:`read_trial` reads; with ``folder``, only those present."""
    names = list(_RECORDINGS)
    if folder is None:
        return names
    d = as_dir(folder, _WHAT)
    return [n for n in names if (d / _RECORDINGS[n]["file"]).is_file()]


def _read_two_row_header(path: Path, n_cols: int = 13) -> tuple[list[tuple[str, str]], np.ndarray]:
    """A gaitmap multi-index CSV: row 1 sensor names, row 2 axis names, then numbers."""
    with open(path, encoding="utf-8") as fh:
        first = fh.readline().rstrip("\r\n").split(",")
    names, values = read_delimited(path, what=_WHAT, header_line=1, delimiter=",", min_rows=2)
    if len(first) != len(names) or len(names) != n_cols:
        raise ValueError(
            f"{_WHAT}: {path}: expected a two-row header (sensor, axis) with {n_cols} columns, "
            f"got {len(first)} and {len(names)} (is this a gaitmap IMU file?)"
        )
    return list(zip(first, names, strict=True)), values


def _sensor_block(cols, values, sensor: str, path: Path) -> dict[str, np.ndarray]:
    out = {}
    for kind, scale in (("acc", 1.0), ("gyr", DEG_TO_RAD)):
        idx = []
        for ax in "xyz":
            key = (sensor, f"{kind}_{ax}")
            if key not in cols:
                raise ValueError(f"{_WHAT}: {path}: missing column {sensor}/{kind}_{ax}")
            idx.append(cols.index(key))
        out[kind] = values[:, idx] * scale
    return out


def _sample_index(index: np.ndarray, sampling_rate_hz: float, kind: str, path: Path) -> np.ndarray:
    """Row index column → integer sample numbers; gaps or disorder raise (they never occur here)."""
    samples = (
        np.rint(index * sampling_rate_hz).astype(np.int64) if kind == "seconds" else np.rint(index)
    )
    samples = samples.astype(np.int64)
    d = np.diff(samples)
    if (d != 1).any():
        row = int(np.flatnonzero(d != 1)[0]) + 1
        raise ValueError(
            f"{_WHAT}: {path}: sample index not contiguous at data row {row} "
            f"({samples[row - 1]} -> {samples[row]}); expected one sample every "
            f"{1 / sampling_rate_hz:.6g} s"
        )
    return samples


def _read_strides(path: Path, columns: tuple[str, ...]) -> dict[str, list[dict[str, Any]]]:
    """A stride list CSV (``s_id, foot, start, end, ...``) → ``{foot_l: [...], foot_r: [...]}``."""
    with open(path, encoding="utf-8") as fh:
        lines = [ln.strip() for ln in fh if ln.strip()]
    header = lines[0].split(",")
    if tuple(header) != columns:
        raise ValueError(f"{_WHAT}: {path}: expected columns {list(columns)}, got {header}")
    out: dict[str, list[dict[str, Any]]] = {"foot_l": [], "foot_r": []}
    for i, line in enumerate(lines[1:], start=2):
        parts = line.split(",")
        if len(parts) != len(columns):
            raise ValueError(f"{_WHAT}: {path}: line {i}: expected {len(columns)} fields")
        rec: dict[str, Any] = {}
        foot = ""
        for name, s in zip(columns, parts, strict=True):
            if name == "foot":
                if s not in _FOOT:
                    raise ValueError(f"{_WHAT}: {path}: line {i}: unknown foot {s!r}")
                foot = _FOOT[s]
            else:
                v = float(s)
                rec[name] = int(v) if v.is_integer() else v
        out[foot].append(rec)
    return out


def _read_mocap(path: Path, t_imu: np.ndarray) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """Foot markers (mm, 100 Hz) → metres, linearly interpolated onto the IMU time base."""
    cols, values = _read_two_row_header(path, n_cols=19)
    check_finite(values, [f"{a}/{b}" for a, b in cols], what=_WHAT, path=path)
    frames = _sample_index(values[:, 0], 100.0, "sample", path)
    t_mocap = frames / 100.0
    ref: dict[str, np.ndarray] = {}
    for side, foot in (("L", "foot_l"), ("R", "foot_r")):
        for marker, label in _MARKERS.items():
            name = f"{side}_{marker}"
            idx = [cols.index((name, ax)) for ax in "xyz" if (name, ax) in cols]
            if len(idx) != 3:
                raise ValueError(f"{_WHAT}: {path}: missing marker columns {name} x/y/z")
            xyz = values[:, idx] / 1000.0
            key = f"{foot}_m" if label == "heel" else f"{foot}_{label}_m"
            ref[key] = np.stack([np.interp(t_imu, t_mocap, xyz[:, k]) for k in range(3)], axis=1)
    valid = (t_imu >= t_mocap[0]) & (t_imu <= t_mocap[-1])
    ref["mocap_valid"] = valid.astype(np.float64)
    info = {
        "file": path.name,
        "sampling_rate_hz": 100.0,
        "n_frames": int(frames.shape[0]),
        "unit_in_file": "mm",
        "frame": "motion-capture lab frame (z up, floor at z ~ 0); axes otherwise undocumented",
        "resampled": "linear interpolation onto the IMU time base; mocap_valid = 0 outside the "
        "mocap recording (values held there)",
        "markers": {
            "foot_<s>_m": "FCC (calcaneus / heel) marker: the position gaitmap uses per stride",
            "foot_<s>_toe_m": "TOE marker",
            "foot_<s>_fm5_m": "FM5 (5th metatarsal head) marker",
        },
    }
    return ref, info


def read_trial(
    folder: str | os.PathLike, recording: str = "healthy", *, with_reference: bool = True
) -> Trial:
    """Read one gaitmap example recording as a :class:`jaxmocap.Trial`.

    Args:
        folder: the gaitmap ``example_data`` folder (``.../shared/data/gaitmap-example``).
        recording: one of :func:`list_trials` (default ``"healthy"``: the 2 x 20 m walk).
        with_reference: attach the mocap markers (``healthy``, ``not_rotated``) and stride lists.

    Returns:
        A trial with placements ``foot_l`` and/or ``foot_r`` (one foot-mounted IMU per shoe;
        ``ms_left``/``ms_right`` hold one foot each), ``acc`` ``(T, 3)`` m/s² specific force and
        ``gyr`` ``(T, 3)`` rad/s in each sensor's own axes (see ``meta["axes"]``), no
        magnetometer; ``time_s = sample / rate``. For ``healthy`` and ``not_rotated``
        (T = 7928 at 204.8 Hz) the reference holds the mocap markers of each foot in metres on
        the IMU time base: ``foot_l_m``/``foot_r_m`` (heel marker), ``foot_*_toe_m``,
        ``foot_*_fm5_m`` (each ``(T, 3)``) and ``mocap_valid`` ``(T,)``. The sidecar holds
        ``stride_borders`` (hand-labelled, at the gyr_ml minimum before toe-off) and
        ``stride_events`` (mocap ``ic``, ``tc``, ``min_vel``, ``pre_ic``, ``start``, ``end``) per
        foot as sample indices of this trial.

    Raises:
        ValueError: unknown recording, missing/short/truncated file or a file of another
            layout (naming the file and what was expected).
    """
    if recording not in _RECORDINGS:
        raise ValueError(
            f"{_WHAT}: unknown recording {recording!r}; expected one of {list(_RECORDINGS)}"
        )
    spec = _RECORDINGS[recording]
    d = as_dir(folder, _WHAT)
    path = as_file(d / spec["file"], _WHAT)
    rate = spec["rate"]
    sensors: dict[str, dict[str, np.ndarray]] = {}
    if spec["index"] == "single":
        names, values = read_delimited(
            path,
            what=_WHAT,
            header_line=0,
            delimiter=",",
            expect_columns=["index", "acc_x", "acc_y", "acc_z", "gyr_x", "gyr_y", "gyr_z"],
            min_rows=2,
        )
        check_finite(values, names, what=_WHAT, path=path)
        samples = _sample_index(values[:, 0], rate, "sample", path)
        src = _sample_index(values[:, names.index("index")], rate, "sample", path)
        cols = [("s", n) for n in names]
        blk = _sensor_block(cols, values, "s", path)
        sensors[spec["side"]] = blk
        extra = {"source_first_sample": int(src[0])}
    else:
        cols, values = _read_two_row_header(path)
        check_finite(values, [f"{a}/{b}" for a, b in cols], what=_WHAT, path=path)
        samples = _sample_index(values[:, 0], rate, spec["index"], path)
        for sensor, placement in _SIDES.items():
            sensors[placement] = _sensor_block(cols, values, sensor, path)
        extra = {}
    samples = samples - samples[0]
    time_s = samples / rate
    meta: dict[str, Any] = {
        "dataset": "gaitmap-example",
        "recording": recording,
        "description": spec["what"],
        "source_file": path.name,
        "sampling_rate_hz": rate,
        "licence": "MIT (mad-lab-fau/gaitmap example_data)",
        "axes": {p: spec["axes"] for p in sensors},
        "sensor": {
            p: f"foot-mounted IMU on the {k.split('_')[0]} shoe ({k}; model not stated in SOURCE)"
            for k, p in _SIDES.items()
            if p in sensors
        },
        "units_in_file": {"acc": "m/s^2", "gyr": "deg/s"},
        **extra,
    }
    reference: dict[str, np.ndarray] = {}
    if with_reference:
        if spec["borders"] is not None:
            bpath = as_file(d / spec["borders"], _WHAT)
            meta["stride_borders"] = _read_strides(
                bpath, ("s_id", "foot", "start", "end", "gsd_id")
            )
            meta["stride_borders_file"] = bpath.name
        if spec["mocap"]:
            epath = as_file(d / "stride_events_sample.csv", _WHAT)
            meta["stride_events"] = _read_strides(
                epath, ("s_id", "foot", "start", "end", "ic", "tc", "min_vel", "pre_ic")
            )
            meta["stride_events_file"] = epath.name
            reference, meta["mocap"] = _read_mocap(as_file(d / "mocap_sample.csv", _WHAT), time_s)
        meta["event_index_unit"] = "sample index of this trial (time_s = index / sampling_rate_hz)"
    return make_trial(time_s, sensors, reference=reference, meta=meta)


def read_stride_reference(folder: str | os.PathLike) -> dict[str, list[dict[str, Any]]]:
    """The per-stride mocap foot orientation and heel position of the ``healthy`` walk.

    Each stride's reference is in its own frame (axes of the foot sensor frame during stance,
    reset at each stride start, position starting at 0), sampled at 100 Hz: it is not one
    continuous trajectory, hence not a :attr:`Trial.reference` array. Sample ``k`` of stride
    ``s_id`` is at ``stride_events[s_id]["start"] / 204.8 + k / 100`` seconds of the trial.

    The orientation is that of the mocap foot body, not exactly of the IMU: measured here, the
    angular-rate magnitude from consecutive quaternions matches ``|gyr|`` (median difference
    0.2-0.5 rad/s while the foot moves) but the components do not, so a fixed
    sensor-to-mocap rotation must be estimated before comparing orientations component-wise.

    Returns:
        ``{"foot_l": [...], "foot_r": [...]}``, each a list of ``{"s_id": int,
        "q_wxyz": (n, 4) ndarray (scalar first; the file stores scalar last), "pos_m": (n, 3)
        ndarray, "sampling_rate_hz": 100.0}`` in ``s_id`` order; ``s_id`` matches
        ``meta["stride_events"]`` of :func:`read_trial`.
    """
    d = as_dir(folder, _WHAT)
    parts = {}
    for name, cols in (
        ("orientation", ("q_x", "q_y", "q_z", "q_w")),
        ("position", ("pos_x", "pos_y", "pos_z")),
    ):
        path = as_file(d / f"{name}_sample.csv", _WHAT)
        with open(path, encoding="utf-8") as fh:
            lines = [ln.strip() for ln in fh if ln.strip()]
        header = lines[0].split(",")
        if header[1:3] != ["s_id", "sample"] or any(c not in header for c in cols):
            raise ValueError(
                f"{_WHAT}: {path}: expected columns ,s_id,sample,{','.join(cols)}; got {header}"
            )
        idx = [header.index(c) for c in cols]
        rows: dict[tuple[str, int], list[list[float]]] = {}
        for i, line in enumerate(lines[1:], start=2):
            f = line.split(",")
            if len(f) != len(header) or f[0] not in _FOOT:
                raise ValueError(
                    f"{_WHAT}: {path}: line {i}: expected {len(header)} fields and a sensor name"
                )
            rows.setdefault((_FOOT[f[0]], int(f[1])), []).append([float(f[k]) for k in idx])
        parts[name] = rows
    out: dict[str, list[dict[str, Any]]] = {"foot_l": [], "foot_r": []}
    for key in sorted(parts["orientation"], key=lambda k: (k[0], k[1])):
        q = np.asarray(parts["orientation"][key])
        pos = np.asarray(parts["position"].get(key, []))
        if pos.shape != (q.shape[0], 3):
            raise ValueError(f"{_WHAT}: stride {key}: orientation and position lengths differ")
        out[key[0]].append(
            {"s_id": key[1], "q_wxyz": q[:, [3, 0, 1, 2]], "pos_m": pos, "sampling_rate_hz": 100.0}
        )
    return out


# older names, kept so that existing scripts run (one name per concept: list_trials,
# read_trial)
list_recordings = list_trials
read_example = read_trial
