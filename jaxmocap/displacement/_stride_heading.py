"""Heading corrections that turn each foot INS to the body's heading, from its strides.

A foot INS is yaw-invariant (gravity, the level floor and the zero-velocity updates do not
change under a turn about the vertical), so a foot sensor whose heading disagrees with the
body's (with the standing alignment each foot's ``q_sensor_segment`` absorbs its
magnetometer's heading error) is turned at its start by the offset that makes its strides go
the way the pelvis faces while they are taken.
"""

from __future__ import annotations

import numpy as np

__all__ = ["stride_heading_offsets"]


def stride_heading_offsets(
    feet_m: np.ndarray,
    stance: np.ndarray,
    body_heading_rad: np.ndarray,
    warnings: list[str] | None = None,
    min_stride_m: float = 0.3,
) -> np.ndarray:
    """Heading corrections ``(2,)`` (rad) that turn each foot's strides to the body's heading.

    For every stride of a foot (the horizontal displacement between the middles of two
    consecutive zero-velocity stances, at least ``min_stride_m`` long) the offset is the
    body's mean heading over that stride minus the stride's direction; the foot's correction
    is the median over its strides (walking turns with the body, so curves and turns count
    like straight strides; a sidestep is outvoted). A foot with no such stride gets 0.

    Args:
        feet_m: ``(T, 2, 3)`` foot trajectories (m, world) of two foot INS.
        stance: ``(T, 2)`` bool zero-velocity stance.
        body_heading_rad: ``(T,)`` the body's heading (world, rad), e.g. the pelvis segment's,
            or one heading for the whole walk.
        warnings: where a correction beyond 30° is reported.
    """
    h = np.asarray(body_heading_rad, float)
    if h.ndim == 0:  # one heading for the whole walk (a straight walk's direction)
        h = np.full(np.shape(feet_m)[0], float(h))
    out = np.zeros(2)
    for i in range(2):
        st = np.asarray(stance[:, i], bool)
        edges = np.flatnonzero(np.diff(st.astype(np.int8)) != 0) + 1
        runs = [r for r in np.split(np.arange(st.size), edges) if r.size and st[r[0]]]
        mids = [int(r[r.size // 2]) for r in runs]
        offs = []
        for a, b in zip(mids[:-1], mids[1:]):
            d = np.asarray(feet_m[b, i, :2] - feet_m[a, i, :2], float)
            if not np.isfinite(d).all() or np.hypot(*d) < min_stride_m:
                continue
            body = np.angle(np.mean(np.exp(1j * h[a : b + 1])))
            offs.append(np.angle(np.exp(1j * (body - np.arctan2(d[1], d[0])))))
        if not offs:
            continue
        out[i] = float(np.median(offs))
        if warnings is not None and abs(out[i]) > np.deg2rad(30.0):
            warnings.append(
                f"foot {'lr'[i]}: its strides head {np.rad2deg(-out[i]):+.0f}° off the body's "
                "heading (from the pelvis); its INS was turned to the body's"
            )
    return out
