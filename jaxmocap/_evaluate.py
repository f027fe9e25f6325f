"""Trajectory error metrics against a reference path (NumPy; evaluation, not estimation)."""

from __future__ import annotations

import numpy as np

__all__ = ["trajectory_errors"]


def _rotation_about_start(est: np.ndarray, ref: np.ndarray) -> float:
    """Angle (rad) of the rotation about the start point that best maps est onto ref (2-D)."""
    a = est - est[0]
    b = ref - ref[0]
    num = np.sum(a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0])
    den = np.sum(a[:, 0] * b[:, 0] + a[:, 1] * b[:, 1])
    return float(np.arctan2(num, den))


def trajectory_errors(est, ref) -> dict[str, float]:
    """Horizontal errors of an estimated path against a reference path on the same samples.

    Both paths are first put at the same start point (inertial mocap knows no absolute
    position). Two sets of numbers:

    - ``*_m`` / ``*_pct``: as estimated, in the world frame (heading errors count);
    - ``*_rot_m``: after the rotation about the start that best fits the reference (what a
      comparison that aligns the initial heading, as trajectory plots usually do, shows).

    Args:
        est: ``(T, 2)`` or ``(T, 3)`` estimated positions (m).
        ref: ``(T, 2)`` or ``(T, 3)`` reference positions (m).

    Returns:
        ``distance_m`` (reference path length), ``final_error_m``, ``final_error_pct`` (of the
        path length), ``rmse_m``, ``final_error_rot_m``, ``rmse_rot_m``, ``heading_offset_deg``,
        ``distance_error_pct`` (estimated vs reference path length).
    """
    e = np.asarray(est, float)[:, :2]
    r = np.asarray(ref, float)[:, :2]
    if e.shape != r.shape:
        raise ValueError(
            f"est and ref must have the same number of samples: {e.shape} vs {r.shape}"
        )
    e0 = e - e[0] + r[0]
    dist = float(np.sum(np.linalg.norm(np.diff(r, axis=0), axis=1)))
    dist_est = float(np.sum(np.linalg.norm(np.diff(e, axis=0), axis=1)))
    d = np.linalg.norm(e0 - r, axis=1)
    th = _rotation_about_start(e0, r)
    c, s = np.cos(th), np.sin(th)
    a = e0 - r[0]
    er = np.stack([c * a[:, 0] - s * a[:, 1], s * a[:, 0] + c * a[:, 1]], 1) + r[0]
    dr = np.linalg.norm(er - r, axis=1)
    return {
        "distance_m": dist,
        "final_error_m": float(d[-1]),
        "final_error_pct": float(100 * d[-1] / dist) if dist > 0 else float("nan"),
        "rmse_m": float(np.sqrt(np.mean(d**2))),
        "final_error_rot_m": float(dr[-1]),
        "final_error_rot_pct": float(100 * dr[-1] / dist) if dist > 0 else float("nan"),
        "rmse_rot_m": float(np.sqrt(np.mean(dr**2))),
        "heading_offset_deg": float(np.rad2deg(th)),
        "distance_error_pct": float(100 * (dist_est - dist) / dist) if dist > 0 else float("nan"),
    }
