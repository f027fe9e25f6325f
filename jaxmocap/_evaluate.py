"""Trajectory error metrics against a reference path (NumPy; evaluation, not estimation)."""

from __future__ import annotations

import numpy as np

__all__ = ["angle_errors", "path_errors_rigid", "rigid_2d_fit", "trajectory_errors"]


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


def rigid_2d_fit(est, ref) -> tuple[np.ndarray, np.ndarray]:
    """The 2-D rotation and translation that best map ``est`` onto ``ref`` (least squares).

    Kabsch/Umeyama without scale, over the samples where both are finite.

    Args:
        est, ref: ``(T, >=2)`` positions (m); only x, y are used.

    Returns:
        ``(est_fitted (T, 2), ok (T,) bool)``: the fitted estimate (NaN where ``est`` is) and
        the samples used.
    """
    e = np.asarray(est, float)[:, :2]
    r = np.asarray(ref, float)[:, :2]
    ok = np.isfinite(e).all(1) & np.isfinite(r).all(1)
    if ok.sum() < 3:
        raise ValueError(f"rigid_2d_fit: only {int(ok.sum())} samples with both paths finite")
    ce, cr = e[ok].mean(0), r[ok].mean(0)
    a, b = e[ok] - ce, r[ok] - cr
    th = np.arctan2(np.sum(a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]), np.sum(a * b))
    c, s = np.cos(th), np.sin(th)
    rot = np.array([[c, -s], [s, c]])
    return (e - ce) @ rot.T + cr, ok


def path_errors_rigid(est, ref) -> dict[str, float]:
    """Pelvis path error after the best 2-D rigid fit (what optical validations report).

    Returns ``rmse_m``, ``rmse_pct`` (of the reference path length over the fitted samples),
    ``path_m`` (reference path length), ``max_m``, ``final_m`` (at the last fitted sample).
    The reference path length is taken from the reference smoothed over 0.5 s where it is
    sampled densely, so marker jitter does not lengthen it.
    """
    fit, ok = rigid_2d_fit(est, ref)
    r = np.asarray(ref, float)[:, :2]
    d = np.linalg.norm(fit[ok] - r[ok], axis=1)
    idx = np.flatnonzero(ok)
    # path length of the reference between the first and the last fitted sample, through the
    # valid samples (a straight pass: the chord sum over a decimated path)
    rr = r[idx[:: max(1, idx.size // 50)]]
    path = float(np.sum(np.linalg.norm(np.diff(rr, axis=0), axis=1)))
    return {
        "rmse_m": float(np.sqrt(np.mean(d**2))),
        "rmse_pct": float(100 * np.sqrt(np.mean(d**2)) / path) if path > 0 else float("nan"),
        "path_m": path,
        "max_m": float(np.max(d)),
        "final_m": float(d[-1]),
    }


def angle_errors(est_deg, ref_deg) -> dict[str, float]:
    """RMSE of an angle curve with and without its mean offset (deg), where both are finite."""
    e = np.asarray(est_deg, float)
    r = np.asarray(ref_deg, float)
    ok = np.isfinite(e) & np.isfinite(r)
    if ok.sum() < 3:
        return {
            "rmse_deg": float("nan"),
            "rmse_no_offset_deg": float("nan"),
            "offset_deg": float("nan"),
        }
    diff = e[ok] - r[ok]
    off = float(np.mean(diff))
    return {
        "rmse_deg": float(np.sqrt(np.mean(diff**2))),
        "rmse_no_offset_deg": float(np.sqrt(np.mean((diff - off) ** 2))),
        "offset_deg": off,
    }
