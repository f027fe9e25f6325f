"""The constants behind :mod:`jaxmocap.conventions` (the one place they are defined).

The frames, units and orderings they name are described in :mod:`jaxmocap.conventions`.
"""

from __future__ import annotations

GRAVITY_M_S2: float = 9.80665
"""Standard gravity; specific force at rest has this magnitude, pointing up (``+z``)."""

GRAVITY_WORLD = (0.0, 0.0, -GRAVITY_M_S2)
"""Gravity vector in the ENU world frame (m/s²)."""

WORLD_UP = (0.0, 0.0, 1.0)

PLACEMENTS: tuple[str, ...] = (
    "pelvis",
    "thigh_l",
    "shank_l",
    "foot_l",
    "thigh_r",
    "shank_r",
    "foot_r",
)
"""The seven sensor placements / segments, in the canonical order used for stacked arrays."""

SEGMENTS: tuple[str, ...] = PLACEMENTS
"""Segments of the lower-body model (one sensor per segment), same order as ``PLACEMENTS``."""

JOINTS: tuple[str, ...] = ("hip_l", "knee_l", "ankle_l", "hip_r", "knee_r", "ankle_r")
"""The six joints in canonical order; joint ``i`` connects ``JOINT_PARENT[i]`` to
``JOINT_CHILD[i]``."""

JOINT_PARENT: tuple[str, ...] = ("pelvis", "thigh_l", "shank_l", "pelvis", "thigh_r", "shank_r")
JOINT_CHILD: tuple[str, ...] = ("thigh_l", "shank_l", "foot_l", "thigh_r", "shank_r", "foot_r")

JOINT_ANGLE_NAMES: tuple[str, ...] = ("flexion", "adduction", "rotation")
"""Clinical angle names, in the order returned by the joint-angle functions."""

SIDES: tuple[str, ...] = ("l", "r")
