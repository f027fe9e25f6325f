"""Reader for BROAD, the Berlin Robust Orientation Estimation Assessment Dataset.

Each BROAD trial is one IMU (myon aktos-t) rigidly fixed to a hand-held 3-D printed body with
optical markers, recorded at 285.714 Hz, with an optical (OptiTrack) reference orientation that
the authors already aligned to the IMU's sensor frame and to an ENU world. Files come as HDF5
(``data_hdf5/*.hdf5``) or MATLAB v5 (``data_mat/*.mat``) with identical content.

Conversion into a :class:`jaxmocap.Trial` (the placement is called ``"imu"``):

- ``sensors["imu"]``: ``imu_acc`` (m/s²), ``imu_gyr`` (rad/s), ``imu_mag`` (µT), unchanged —
  the dataset's units and axes are already jaxmocap's.
- ``reference["imu_q"]``: ``opt_quat``, ``q_world_sensor`` (w, x, y, z) in ENU. Rows where optical
  tracking dropped out are ``nan`` in the dataset and stay ``nan`` here (ground truth is
  missing there; nothing is invented); ``reference["imu_q_valid"]`` marks the finite rows.
- ``reference["imu_m"]``: ``opt_pos`` in m; ``reference["movement"]``: the boolean movement-phase
  mask on which BROAD's errors are evaluated.
- ``time_s = arange(N) / sampling_rate``; the sidecar holds ``sampling_rate_hz``, the trial name,
  the file's ``info`` text, the trial's groups from ``trials.json`` when it lies beside the file,
  and the citation.

Reference: D. Laidig, M. Caruso, A. Cereatti, T. Seel, "BROAD — A Benchmark for Robust Inertial
Orientation Estimation", Data 6(7):72, 2021, doi:10.3390/data6070072 (CC-BY-4.0).
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

from ..._trial import Trial

__all__ = ["list_trials", "read_trial", "trial_paths", "SAMPLING_RATE_HZ", "PLACEMENT"]

SAMPLING_RATE_HZ = 2000.0 / 7.0
"""BROAD's sampling rate, 285.714… Hz (every trial)."""

PLACEMENT = "imu"
"""Placement name of BROAD's single sensor in the returned trial."""

_IMU = ("imu_acc", "imu_gyr", "imu_mag")
_REQUIRED = (*_IMU, "opt_quat", "opt_pos", "movement")
DOI = "10.3390/data6070072"


def list_trials(root: str | os.PathLike) -> list[Path]:
    """All BROAD trial files under ``root`` (a ``data_hdf5``/``data_mat`` folder or the
    dataset's top folder), sorted by trial name; HDF5 preferred where both exist."""
    root = Path(root)
    if not root.is_dir():
        raise ValueError(f"BROAD: folder not found: {root}")
    found: dict[str, Path] = {}
    for suffix in (".mat", ".h5", ".hdf5"):  # later suffixes win
        for p in sorted(root.rglob(f"*{suffix}")):
            found[p.stem] = p
    return [found[k] for k in sorted(found)]


def _load(path: Path) -> tuple[dict[str, np.ndarray], float, str]:
    suffix = path.suffix.lower()
    if suffix in (".hdf5", ".h5"):
        import h5py

        with h5py.File(path, "r") as f:
            missing = [k for k in _REQUIRED if k not in f]
            if missing:
                raise ValueError(f"{path}: not a BROAD trial, missing datasets {missing}")
            data = {k: np.asarray(f[k]) for k in _REQUIRED}
            if "sampling_rate" not in f.attrs:
                raise ValueError(f"{path}: missing attribute 'sampling_rate'")
            rate = float(np.asarray(f.attrs["sampling_rate"]).squeeze())
            info = f.attrs.get("info", "")
            info = info.decode() if isinstance(info, bytes) else str(info)
    elif suffix == ".mat":
        import scipy.io

        m = scipy.io.loadmat(path)
        missing = [k for k in (*_REQUIRED, "sampling_rate") if k not in m]
        if missing:
            raise ValueError(f"{path}: not a BROAD trial, missing variables {missing}")
        data = {k: np.asarray(m[k]) for k in _REQUIRED}
        data["movement"] = data["movement"].reshape(-1)
        rate = float(np.asarray(m["sampling_rate"]).squeeze())
        info = m.get("info", "")
        info = str(np.asarray(info).reshape(-1)[0]) if np.size(info) else ""
    else:
        raise ValueError(f"{path}: expected a BROAD .hdf5, .h5 or .mat file, got {suffix!r}")
    return data, rate, info


def _groups(path: Path) -> list[str] | None:
    for folder in (path.parent, path.parent.parent / "data_hdf5", path.parent.parent / "data_mat"):
        table = folder / "trials.json"
        if table.is_file():
            with open(table) as f:
                info = json.load(f).get("trials", {}).get(path.stem)
            if info is not None:
                return list(info.get("groups", []))
    return None


def read_trial(path: str | os.PathLike, *, placement: str = PLACEMENT) -> Trial:
    """Read one BROAD trial (``.hdf5``/``.h5`` or ``.mat``) into a :class:`jaxmocap.Trial`.

    Args:
        path: the trial file, e.g. ``data_hdf5/02_undisturbed_slow_rotation_B.hdf5``.
        placement: the sensor's name (default ``"imu"``; the reference keys follow it). A
            lower-body name such as ``"pelvis"`` lets the trial be written with
            :func:`jaxmocap.io.write_trial` and run through ``jaxmocap process``, which gives
            its orientation (the hand-held body is no segment: nothing else).

    Returns:
        A trial with placement ``"imu"`` (``acc`` m/s², ``gyr`` rad/s, ``mag`` µT, each ``(N, 3)``),
        ``reference`` keys ``imu_q`` ``(N, 4)`` (``nan`` rows where optical tracking dropped out),
        ``imu_q_valid`` ``(N,)`` bool, ``imu_m`` ``(N, 3)`` m, ``movement`` ``(N,)`` bool, and
        sidecar keys ``sampling_rate_hz``, ``dataset``, ``trial``, ``groups``, ``info``, ``doi``.

    Raises:
        ValueError: a missing file or dataset, inconsistent sample counts, a non-finite IMU sample
            (named by dataset and sample index) or a non-positive sampling rate.
    """
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"BROAD: file not found: {path}")
    data, rate, info = _load(path)
    if not (np.isfinite(rate) and rate > 0):
        raise ValueError(f"{path}: sampling_rate must be > 0 Hz, got {rate}")
    n = data["imu_acc"].shape[0]
    for key, width in (*((k, 3) for k in _IMU), ("opt_quat", 4), ("opt_pos", 3)):
        arr = data[key]
        if arr.shape != (n, width):
            raise ValueError(f"{path}: {key} has shape {arr.shape}, expected ({n}, {width})")
    if data["movement"].shape != (n,):
        raise ValueError(f"{path}: movement has shape {data['movement'].shape}, expected ({n},)")
    for key in _IMU:
        bad = ~np.isfinite(data[key])
        if bad.any():
            i, j = np.argwhere(bad)[0]
            raise ValueError(f"{path}: {key} is not finite at sample {i}, column {j}")
    q = data["opt_quat"].astype(np.float64)
    valid = np.isfinite(q).all(axis=1)
    norms = np.linalg.norm(q[valid], axis=1)
    if norms.size and np.max(np.abs(norms - 1.0)) > 1e-3:
        i = np.flatnonzero(valid)[int(np.argmax(np.abs(norms - 1.0)))]
        raise ValueError(f"{path}: opt_quat is not a unit quaternion at sample {i}")
    q[~valid] = np.nan  # a row with any nan is missing as a whole
    meta = {
        "sampling_rate_hz": rate,
        "dataset": "BROAD",
        "trial": path.stem,
        "groups": _groups(path),
        "info": info,
        "doi": DOI,
        "reference_frame": "ENU; opt_quat already aligned to the IMU sensor frame",
    }
    return Trial.from_arrays(
        np.arange(n, dtype=np.float64) / rate,
        {placement: {k.removeprefix("imu_"): data[k].astype(np.float64) for k in _IMU}},
        reference={
            f"{placement}_q": q,
            f"{placement}_q_valid": valid,
            f"{placement}_m": data["opt_pos"].astype(np.float64),
            "movement": data["movement"].astype(bool),
        },
        meta=meta,
    )


# older names, kept so that existing scripts run (one name per concept: list_trials,
# read_trial)
trial_paths = list_trials
