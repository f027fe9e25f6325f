"""Frames, units and orderings used everywhere in jaxmocap (the one place they are defined).

World frame
    ENU: ``x`` east, ``y`` north, ``z`` up. Gravity points to ``-z``. Heading is the pelvis
    forward axis measured counter-clockwise from ``+x`` (so facing north is ``+pi/2``). The
    method of record (Gong & Ding) writes its formulas in a north-east-down geographic frame;
    they are carried over into ENU here, and each function that does so says how.

Quaternions
    ``(w, x, y, z)``, Hamilton product, unit norm. ``q_world_sensor`` rotates a vector expressed
    in the sensor frame into the world frame: ``v_world = q ⊗ v_sensor ⊗ q*``. Scalar-last
    ``(x, y, z, w)`` only appears at edges, through :func:`jaxmocap.rotations.quat_to_xyzw` and
    :func:`jaxmocap.rotations.quat_from_xyzw`.

Sensors
    Accelerometers read specific force in m/s² (a sensor at rest with ``+z`` up reads about
    ``+9.81`` on ``z``); gyroscopes read rad/s; magnetometers read µT (any consistent unit is
    accepted, only directions are used by the filters).

Segments
    Segment frames in neutral standing: ``x`` forward, ``y`` left, ``z`` up (towards the proximal
    joint). Joint angles are flexion, adduction and internal rotation, positive on both sides
    (the left side is mirrored), from an ISB-style Cardan sequence; the paper's ZYX Euler
    decomposition (its Eq. 10) is available too.

Units in names
    ``_s`` seconds, ``_hz`` hertz, ``_m`` metres, ``_rad`` radians, ``_deg`` degrees.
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
