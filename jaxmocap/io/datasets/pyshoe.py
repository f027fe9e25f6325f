"""PyShoe / UofT foot-mounted inertial navigation dataset, VICON subset (34 walks).

Wagstaff, Peretroukhin, Kelly, "Robust Data-Driven Zero-Velocity Detection for Foot-Mounted
Inertial Navigation", IEEE Sensors J. 20(2), 2020, arXiv:1910.00529; data
doi:10.21227/v1z6-9z84. Files as redistributed (unchanged, MIT) by
``mtahakoroglu/gait-driven-inertial-navigation-dataset``; cite the paper when using them.

One LORD MicroStrain 3DM-GX3-25 IMU on top of the **right** shoe (placement ``foot_r``) at 200 Hz,
VICON position of the foot at each IMU sample, and zero-velocity (stance) labels from five
detectors (SHOE, ARED, AMVD, MBGTD, VICON), each with its threshold optimised per trial.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np

from ..._trial import Trial
from ._common import as_dir, as_file, check_finite, make_trial

__all__ = ["DETECTORS", "STRIDE_COUNTS", "list_trials", "read_trial", "read_vicon"]

_WHAT = "pyshoe VICON"

DETECTORS: tuple[str, ...] = ("shoe", "ared", "amvd", "mbgtd", "vicon")
"""Zero-velocity detectors of the dataset, in the order of its ``trial_error`` column."""

# Manual stride counts (``nGT``) and experiment numbers of the redistributing repository's
# ``vicon_data.py``, and whether the LLIO authors corrected the ZV annotation (SOURCE.md table).
STRIDE_COUNTS: dict[str, tuple[int, int, bool]] = {
    "2017-11-22-11-22-03": (1, 22, False),
    "2017-11-22-11-35-59": (11, 29, True),
    "2017-11-22-11-36-45": (12, 22, False),
    "2017-11-22-11-38-45": (14, 34, False),
    "2017-11-22-11-39-47": (15, 24, False),
    "2017-11-22-11-40-44": (16, 36, False),
    "2017-11-22-11-44-47": (17, 20, False),
    "2017-11-22-11-48-35": (18, 15, True),
    "2017-11-22-11-49-03": (19, 10, False),
    "2017-11-22-11-49-29": (20, 33, False),
    "2017-11-22-11-50-42": (21, 22, False),
    "2017-11-22-11-51-23": (22, 19, False),
    "2017-11-22-11-52-02": (23, 13, False),
    "2017-11-27-11-11-24": (24, 16, False),
    "2017-11-27-11-11-53": (25, 17, False),
    "2017-11-27-11-12-18": (26, 21, False),
    "2017-11-27-11-13-10": (28, 28, False),
    "2017-11-27-11-13-41": (29, 18, False),
    "2017-11-27-11-14-03": (30, 12, True),
    "2017-11-27-11-14-52": (31, 13, False),
    "2017-11-27-11-17-28": (32, 26, True),
    "2017-11-27-11-23-18": (36, 24, True),
    "2017-11-27-11-24-07": (37, 43, False),
    "2017-11-27-11-25-12": (38, 42, True),
    "2017-12-15-17-59-19": (39, 15, False),
    "2017-12-15-17-59-50": (40, 12, False),
    "2017-12-15-18-00-13": (41, 13, False),
    "2017-12-15-18-00-40": (42, 14, False),
    "2017-12-15-18-01-18": (43, 24, True),
    "2017-12-15-18-01-51": (44, 27, False),
    "2017-12-15-18-02-28": (45, 25, False),
    "2017-12-15-18-03-05": (46, 26, False),
    "2018-02-09-11-29-43": (51, 33, False),
    "2018-02-09-11-32-01": (52, 26, False),
}
"""Trial stem → ``(experiment number, manual stride count, ZV annotation corrected by LLIO)``."""

_AXES = (
    "LORD MicroStrain 3DM-GX3-25 body axes as mounted on top of the right shoe; at rest z points "
    "roughly down (trial 1 reads about (-2.85, 0.27, -9.38) m/s^2), a NED-like body frame"
)


def list_trials(folder: str | os.PathLike) -> list[Path]:
    """The ``.mat`` trial files under ``folder`` (the dataset root, ``vicon/`` or
    ``vicon/processed/``), sorted by name (= recording time)."""
    d = as_dir(folder, _WHAT)
    for sub in (d / "vicon" / "processed", d / "processed", d):
        files = sorted(sub.glob("*.mat"))
        if files:
            return files
    raise ValueError(f"{_WHAT}: no .mat trial files under {d} (expected vicon/processed/*.mat)")


def _field(data: dict, key: str, path: Path) -> np.ndarray:
    if key not in data:
        raise ValueError(
            f"{_WHAT}: {path}: variable {key!r} missing "
            f"(found {sorted(k for k in data if not k.startswith('__'))}); "
            "is this a PyShoe processed VICON file?"
        )
    return np.asarray(data[key])


def read_trial(path: str | os.PathLike) -> Trial:
    """Read one PyShoe processed VICON trial (``vicon/processed/<timestamp>.mat``).

    Args:
        path: the ``.mat`` file (MATLAB v5, as published).

    Returns:
        A trial with one placement ``foot_r`` (the right-shoe IMU): ``acc`` ``(T, 3)`` m/s²
        specific force and ``gyr`` ``(T, 3)`` rad/s in the IMU's own body axes (z roughly down at
        rest, see ``meta["axes"]``), no magnetometer; ``time_s`` ``(T,)`` the recorded
        timestamps (200 Hz nominal, jittered by a few ms, no gaps). Reference:

        - ``foot_r_m`` ``(T, 3)``: VICON foot position, metres, lab frame (z up);
        - ``zv_shoe``, ``zv_ared``, ``zv_amvd``, ``zv_mbgtd``, ``zv_vicon`` ``(T,)``: 1 where
          that detector (threshold optimised for this trial) says zero velocity;
        - ``contact_r`` ``(T,)``: the labels of the trial's best detector (PyShoe's ground
          truth), 1 = foot in stance.

        Sidecar: ``thresholds`` and ``trial_error_m`` per detector, ``best_detector``,
        ``best_error_m``, and from the SOURCE table ``experiment``, ``stride_count_manual``,
        ``zv_annotation_corrected_by_llio``.

    Raises:
        ValueError: a missing, unreadable or truncated file, or one without the PyShoe variables.
    """
    import scipy.io

    p = as_file(path, _WHAT)
    try:
        data = scipy.io.loadmat(p)
    except Exception as err:  # scipy raises several types for a damaged file
        raise ValueError(
            f"{_WHAT}: {p}: not a readable MATLAB file ({type(err).__name__}: {err})"
        ) from None
    imu = _field(data, "imu", p).astype(np.float64)
    ts = _field(data, "ts", p).astype(np.float64).ravel()
    gt = _field(data, "gt", p).astype(np.float64)
    n = ts.shape[0]
    if imu.shape != (n, 6):
        raise ValueError(
            f"{_WHAT}: {p}: 'imu' has shape {imu.shape}, expected ({n}, 6) to match 'ts'"
        )
    if gt.shape != (n, 3):
        raise ValueError(
            f"{_WHAT}: {p}: 'gt' has shape {gt.shape}, expected ({n}, 3) to match 'ts'"
        )
    check_finite(imu, ["acc_x", "acc_y", "acc_z", "gyr_x", "gyr_y", "gyr_z"], what=_WHAT, path=p)
    check_finite(gt, ["gt_x", "gt_y", "gt_z"], what=_WHAT, path=p)
    check_finite(ts[:, None], ["ts"], what=_WHAT, path=p)
    if (np.diff(ts) <= 0).any():
        row = int(np.flatnonzero(np.diff(ts) <= 0)[0]) + 1
        raise ValueError(f"{_WHAT}: {p}: 'ts' not increasing at sample {row}")
    reference: dict[str, np.ndarray] = {"foot_r_m": gt}
    thresholds, errors = {}, {}
    trial_error = _field(data, "trial_error", p).astype(np.float64).ravel()
    if trial_error.shape != (len(DETECTORS),):
        raise ValueError(f"{_WHAT}: {p}: 'trial_error' has {trial_error.size} values, expected 5")
    for i, det in enumerate(DETECTORS):
        zv = _field(data, f"zv_{det}_opt", p).ravel()
        if zv.shape != (n,) or not np.isin(zv, (0, 1)).all():
            raise ValueError(f"{_WHAT}: {p}: 'zv_{det}_opt' must be {n} labels of 0/1")
        reference[f"zv_{det}"] = zv.astype(np.int32)
        thresholds[det] = float(_field(data, f"G_{det}_opt", p).ravel()[0])
        errors[det] = float(trial_error[i])
    best = str(_field(data, "best_detector", p).ravel()[0]).strip().lower()
    if best not in DETECTORS:
        raise ValueError(f"{_WHAT}: {p}: unknown best_detector {best!r}")
    reference["contact_r"] = reference[f"zv_{best}"].copy()
    meta: dict[str, Any] = {
        "dataset": "pyshoe-vicon",
        "trial": p.stem,
        "source_file": p.name,
        "sampling_rate_hz": 200.0,
        "licence": "MIT (as redistributed by "
        "mtahakoroglu/gait-driven-inertial-navigation-dataset); "
        "cite Wagstaff et al. 2020 (arXiv:1910.00529), data doi:10.21227/v1z6-9z84",
        "sensor": {"foot_r": "LORD MicroStrain 3DM-GX3-25 on top of the right shoe"},
        "axes": {"foot_r": _AXES},
        "units_in_file": {"acc": "m/s^2", "gyr": "rad/s", "gt": "m"},
        "reference_frame": "VICON lab frame, z up, metres (foot height ~0.11 m at rest)",
        "thresholds": thresholds,
        "trial_error_m": errors,
        "best_detector": best,
        "best_error_m": float(_field(data, "best_error", p).ravel()[0]),
        "contact_r_from": f"zv_{best}",
    }
    if p.stem in STRIDE_COUNTS:
        exp, strides, corrected = STRIDE_COUNTS[p.stem]
        meta.update(
            experiment=exp, stride_count_manual=strides, zv_annotation_corrected_by_llio=corrected
        )
    return make_trial(
        ts,
        {"foot_r": {"acc": imu[:, 0:3], "gyr": imu[:, 3:6]}},
        reference=reference,
        meta=meta,
    )


# older names, kept so that existing scripts run (one name per concept: list_trials,
# read_trial)
read_vicon = read_trial
