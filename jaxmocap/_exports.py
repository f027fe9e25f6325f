"""Exchange files of one processed trial: OpenSim ``.mot`` and C3D (``jaxmocap process``).

``write_exchange_files(result, trial, out, mot=True, c3d=True)`` writes ``<out>.mot`` (the
joint angles under the Rajagopal model's own coordinate names, plus the pelvis translation in
OpenSim's Y-up ground) and ``<out>.c3d`` (virtual markers from forward kinematics and the gait
events, :mod:`jaxmocap.io.c3d_export`).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

__all__ = ["mot_columns", "write_exchange_files"]


def mot_columns(result) -> dict[str, np.ndarray]:
    """The ``.mot`` columns of a :class:`jaxmocap.pipeline.Result`, in degrees and metres.

    Joint angles the Rajagopal model has as coordinates (``hip_flexion_l``, ``hip_adduction_l``,
    ``hip_rotation_l``, ``knee_angle_l``, ``ankle_angle_l`` and the ``_r`` ones, names from
    :data:`jaxmocap.io.opensim.RAJAGOPAL_COORDINATES`; positive hip flexion, adduction and
    internal rotation, knee flexion and ankle dorsiflexion in both conventions), and
    ``pelvis_tx/ty/tz``: the pelvis path turned from ENU into OpenSim's Y-up ground by the
    same −90° about x as :func:`jaxmocap.io.opensim.write_sto` (tx = x, ty = z, tz = −y, m).
    The model's knee and ankle out-of-plane angles are not coordinates of the model and are
    left out. Empty when the result has no joint angles (fewer than seven sensors).
    """
    from ._kinematics import joint_angle_columns
    from .io.opensim import RAJAGOPAL_COORDINATES

    cols: dict[str, np.ndarray] = {}
    if result.joint_angles_deg is None:
        return cols
    flat = np.asarray(result.joint_angles_deg).reshape(len(result.time_s), -1)
    for i, name in enumerate(joint_angle_columns()):
        if name in RAJAGOPAL_COORDINATES:
            cols[RAJAGOPAL_COORDINATES[name]] = flat[:, i]
    if result.pelvis_m is not None:
        p = np.asarray(result.pelvis_m)
        cols.update(pelvis_tx=p[:, 0], pelvis_ty=p[:, 2], pelvis_tz=-p[:, 1])
    return cols


def write_exchange_files(
    result, trial, out: str | Path, *, mot: bool = False, c3d: bool = False
) -> dict[str, Path]:
    """Write ``<out>.mot`` and/or ``<out>.c3d`` beside the results table ``out``.

    Args:
        result: the trial's :class:`jaxmocap.pipeline.Result`.
        trial: the processed :class:`jaxmocap.Trial` (its sidecar gives the segment lengths).
        out: the results table path (``.csv`` / ``.parquet``); its suffix is replaced.
        mot, c3d: which files to write.

    Returns:
        ``{"mot": path, "c3d": path}`` for the files written.

    Raises:
        ValueError: the result has no joint angles or no pelvis path (fewer than the seven
            placements), naming what is missing.
    """
    out = Path(out)
    written: dict[str, Path] = {}
    if (mot or c3d) and (result.joint_angles_deg is None or result.pelvis_m is None):
        raise ValueError(
            f"--mot/--c3d need joint angles and a pelvis path, i.e. all seven placements; "
            f"this trial has {list(result.placements)}"
        )
    if mot:
        from .io.opensim import write_mot

        written["mot"] = write_mot(out.with_suffix(".mot"), result.time_s, mot_columns(result))
    if c3d:
        from .io.c3d_export import virtual_markers, write_c3d
        from .pipeline import _skeleton_for

        sk = _skeleton_for(trial, [])  # the skeleton the pipeline used
        markers = virtual_markers(sk, result.q_world_segment, result.pelvis_m, result.placements)
        gait = (result.summary or {}).get("gait") or {}
        events = {s: gait.get(s) or {} for s in ("l", "r")}  # per-foot IC / TO times
        written["c3d"] = write_c3d(out.with_suffix(".c3d"), result.time_s, markers, events=events)
    return written
