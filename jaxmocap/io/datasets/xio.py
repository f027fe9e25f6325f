"""x-io Gait-Tracking sample walks: an NGIMU on the foot, walking closed loops (MIT licence).

Repository ``xioTechnologies/Gait-Tracking`` (commit ``ac0dbf6``; MIT, Copyright (c) 2022 x-io
Technologies). Two walks, ``short_walk.csv`` (~25 m, 41.6 s) and ``long_walk.csv`` (~60 m,
70.7 s), in which "the foot ends at the same location that it started"; x-io's own Fusion AHRS +
zero-velocity result ends 82 mm and 421 mm from the start.

The file logs ``Time (s)``, gyroscope (deg/s) and accelerometer (g) of an x-io NGIMU on the
subject's foot (which foot is not stated: placement ``foot`` by default), nominally at 400 Hz.
"""

from __future__ import annotations

import os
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
    fill_gaps_by_time,
    make_trial,
    read_delimited,
)

__all__ = ["WALKS", "list_trials", "list_walks", "read_ngimu", "read_ngimu_sensors", "read_trial"]

_WHAT = "x-io NGIMU"
_NOMINAL_HZ = 400.0
_GYR = ("Gyroscope X (deg/s)", "Gyroscope Y (deg/s)", "Gyroscope Z (deg/s)")
_ACC = ("Accelerometer X (g)", "Accelerometer Y (g)", "Accelerometer Z (g)")
_MAG_UT = ("Magnetometer X (uT)", "Magnetometer Y (uT)", "Magnetometer Z (uT)")
_MAG_G = ("Magnetometer X (G)", "Magnetometer Y (G)", "Magnetometer Z (G)")

WALKS: dict[str, dict[str, Any]] = {
    "short_walk": {"length_m": 25.0, "xio_final_error_m": 0.082},
    "long_walk": {"length_m": 60.0, "xio_final_error_m": 0.421},
}
"""The two walks: approximate path length (README) and x-io's published final foot displacement."""


def list_trials(folder: str | os.PathLike) -> list[Path]:
    """The walk files (``short_walk.csv``, ``long_walk.csv``) present in ``folder``."""
    d = as_dir(folder, _WHAT)
    return [d / f"{w}.csv" for w in WALKS if (d / f"{w}.csv").is_file()]


def read_ngimu_sensors(
    path: str | os.PathLike,
    *,
    fill_gaps: bool = True,
) -> tuple[np.ndarray, dict[str, np.ndarray | None], np.ndarray, dict[str, Any]]:
    """Parse an NGIMU sensors CSV (``Time (s)``, gyroscope deg/s, accelerometer g, [mag µT]).

    The columns are found by their names (extra ones such as ``Barometer (hPa)`` are ignored);
    rows that repeat the previous row exactly are dropped and timestamp gaps are filled with held
    samples masked ``False`` (see ``fill_gaps``).

    Returns:
        ``(time_s (T,), {"acc": (T, 3) m/s², "gyr": (T, 3) rad/s, "mag": (T, 3) µT | None},
        mask (T,), report)``.
    """
    p = as_file(path, _WHAT)
    names, values = read_delimited(
        p,
        what=_WHAT,
        header_line=0,
        delimiter=",",
        expect_columns=("Time (s)", *_GYR, *_ACC),
        min_rows=2,
    )
    check_finite(values, names, what=_WHAT, path=p)
    col = {n: i for i, n in enumerate(names)}
    t = values[:, col["Time (s)"]]
    gyr = values[:, [col[c] for c in _GYR]] * DEG_TO_RAD
    acc = values[:, [col[c] for c in _ACC]] * G_TO_M_S2
    mag = None
    if all(c in col for c in _MAG_UT):
        mag = values[:, [col[c] for c in _MAG_UT]]
    elif all(c in col for c in _MAG_G):
        mag = values[:, [col[c] for c in _MAG_G]] * GAUSS_TO_UT
    stacked = np.concatenate([acc, gyr] + ([mag] if mag is not None else []), axis=1)
    d = np.diff(t)
    dt = float(np.median(d[d > 0])) if (d > 0).any() else float("nan")
    if not np.isfinite(dt):
        raise ValueError(f"{_WHAT}: {p}: 'Time (s)' never increases")
    report: dict[str, Any] = {"measured_rate_hz": 1.0 / dt}
    if fill_gaps:
        t, stacked, mask, gaps = fill_gaps_by_time(t, stacked, dt, what=f"{_WHAT}: {p}")
        report.update(gaps)
    else:
        if (d <= 0).any():
            row = int(np.flatnonzero(d <= 0)[0]) + 1
            raise ValueError(
                f"{_WHAT}: {p}: 'Time (s)' not increasing at data row {row} (use fill_gaps=True)"
            )
        mask = np.ones(t.shape, dtype=bool)
    out = {
        "acc": stacked[:, 0:3],
        "gyr": stacked[:, 3:6],
        "mag": stacked[:, 6:9] if mag is not None else None,
    }
    return t, out, mask, report


def read_trial(
    path: str | os.PathLike, *, placement: str | None = None, fill_gaps: bool = True
) -> Trial:
    """Read one x-io Gait-Tracking walk (``short_walk.csv`` or ``long_walk.csv``).

    Args:
        path: the CSV file.
        placement: the placement name to use. The README says only "the subject's foot"; the
            default (``None``) gives ``"foot_r"``, a lower-body placement, so that the trial
            processes as it is (``jaxmocap process`` refuses names outside the seven); the
            sidecar's ``placement_assumed`` says the side was assumed. Pass ``"foot_l"`` if
            you know it.
        fill_gaps: drop the ~1 % of rows that repeat the previous row exactly and fill timestamp
            gaps (dropped samples, up to 17 ms) with held samples masked ``False``. With
            ``False`` the recorded rows are kept as they are (repeats make ``time_s`` not
            strictly increasing, which raises).

    Returns:
        A trial with one placement: ``acc`` ``(T, 3)`` m/s² specific force (the file's g times
        9.80665), ``gyr`` ``(T, 3)`` rad/s (from deg/s), in the NGIMU's body axes, no
        magnetometer; ``time_s`` the device timestamps (the clock runs at about 398.3 Hz, not
        exactly the nominal 400 Hz; ``meta["measured_rate_hz"]``). No per-sample reference: the
        sidecar has the loop-closure protocol (``route``: closed loop, approximate length) and
        x-io's published final error, for comparison.
    """
    p = as_file(path, _WHAT)
    t, s, mask, report = read_ngimu_sensors(p, fill_gaps=fill_gaps)
    assumed = placement is None
    placement = "foot_r" if placement is None else placement
    walk = WALKS.get(p.stem, {})
    meta: dict[str, Any] = {
        "dataset": "xio-gait-tracking-ngimu",
        "trial": p.stem,
        "source_file": p.name,
        "sampling_rate_hz": report["measured_rate_hz"],
        "nominal_sampling_rate_hz": _NOMINAL_HZ,
        "licence": "MIT (xioTechnologies/Gait-Tracking)",
        "sensor": {placement: "x-io NGIMU attached to the subject's foot (side not stated)"},
        "axes": {placement: "NGIMU body axes as mounted (not documented further)"},
        "units_in_file": {"acc": "g", "gyr": "deg/s"},
        "placement_assumed": assumed,
        "g_to_m_s2": G_TO_M_S2,
        **report,
    }
    if walk:
        meta["route"] = {
            "kind": "free",
            "closed_loop": True,
            "length_m": walk["length_m"],
            "length_is_approximate": True,
        }
        meta["xio_reference_final_error_m"] = walk["xio_final_error_m"]
    sensors = {placement: {"acc": s["acc"], "gyr": s["gyr"], "mag": s["mag"]}}
    return make_trial(t, sensors, mask={placement: mask}, meta=meta)


# older names, kept so that existing scripts run (one name per concept: list_trials,
# read_trial)
list_walks = list_trials
read_ngimu = read_trial
