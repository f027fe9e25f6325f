"""Frames, units and orderings used everywhere in jaxmocap.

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

from ._conventions import GRAVITY_M_S2 as GRAVITY_M_S2
from ._conventions import GRAVITY_WORLD as GRAVITY_WORLD
from ._conventions import JOINT_ANGLE_NAMES as JOINT_ANGLE_NAMES
from ._conventions import JOINT_CHILD as JOINT_CHILD
from ._conventions import JOINT_PARENT as JOINT_PARENT
from ._conventions import JOINTS as JOINTS
from ._conventions import PLACEMENTS as PLACEMENTS
from ._conventions import SEGMENTS as SEGMENTS
from ._conventions import SIDES as SIDES
from ._conventions import WORLD_UP as WORLD_UP

__all__ = [name for name in dir() if not name.startswith("_")]
