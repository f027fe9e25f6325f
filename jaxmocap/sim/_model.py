"""MuJoCo model of the 7-segment lower body, generated from a skeleton, with one IMU per segment.

Bodies and frames follow :mod:`jaxmocap._conventions`: the pelvis origin is the midpoint of the
two hip centres, every segment frame is ``x`` forward, ``y`` left, ``z`` up (towards the proximal
joint) in neutral standing, so that a body's world orientation *is* ``q_world_segment``. All body
rest quaternions are the identity; a joint's ``qpos`` therefore is the orientation of the child
relative to the parent (ball joints) or of the pelvis in the world (free joint).

Each segment carries a small child body, its *IMU*: placed at ``offset_m`` (segment frame) with
rest rotation ``sensor_to_segment`` (``q_segment_sensor``, wxyz), attached by a ball joint whose
``qpos`` is the soft-tissue wobble of the unit relative to its mount (identity when there is
none). The IMU body holds one site, ``<P>_imu``, carrying MuJoCo's ``accelerometer``, ``gyro``,
``magnetometer`` and ``framequat`` sensors, so that

- ``framequat = q_world_segment ⊗ sensor_to_segment ⊗ q_wobble``;
- ``accelerometer`` = specific force (``a − g``) at the site, in the sensor frame (m/s²);
- ``gyro`` = angular velocity of the unit, sensor frame (rad/s);
- ``magnetometer`` = ``opt.magnetic`` (the local field, ENU, µT here) in the sensor frame.

Hips, knees and ankles are ball joints (no limits): any generated relative orientation is
representable, which kinematic playback needs. Geoms (capsules and boxes of the segment lengths,
soft-tissue-like widths) are for visual sanity and mass; collisions are off, since playback is
purely kinematic (``mj_inverse``).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence

import mujoco
import numpy as np

from .._conventions import GRAVITY_M_S2, PLACEMENTS

__all__ = [
    "DEFAULT_MAGNETIC_FIELD_UT",
    "Mounts",
    "ModelLayout",
    "SkeletonDims",
    "build_mjcf",
    "build_model",
    "default_mounts",
    "magnetic_field_enu",
    "model_layout",
    "skeleton_dims",
    "wobble_pivot",
]

SENSOR_KINDS: tuple[str, ...] = ("acc", "gyr", "mag", "quat")
_MJ_SENSOR = {"acc": "accelerometer", "gyr": "gyro", "mag": "magnetometer", "quat": "framequat"}
_SIDE_SIGN = {"l": 1.0, "r": -1.0}


def magnetic_field_enu(
    total_uT: float = 50.0, inclination_deg: float = 65.0, declination_deg: float = 0.0
) -> np.ndarray:
    """Local geomagnetic field in the ENU world frame (µT).

    Args:
        total_uT: field strength (µT); mid-latitudes have 45–55 µT.
        inclination_deg: dip below the horizontal, positive downwards (northern hemisphere).
        declination_deg: horizontal angle of magnetic north east of true north (+y).

    Returns:
        ``(3,)`` ``(east, north, up)`` components in µT.
    """
    inc, dec = np.deg2rad(inclination_deg), np.deg2rad(declination_deg)
    h = total_uT * np.cos(inc)
    return np.array([h * np.sin(dec), h * np.cos(dec), -total_uT * np.sin(inc)])


DEFAULT_MAGNETIC_FIELD_UT: tuple[float, float, float] = tuple(magnetic_field_enu().tolist())
"""A mid-latitude field: 50 µT, inclination 65°, declination 0 (ENU, µT)."""


@dataclasses.dataclass(frozen=True)
class SkeletonDims:
    """Plain-float segment dimensions read off a :class:`jaxmocap._skeleton.Skeleton` (m).

    Per-side values are ``(left, right)``.
    """

    thigh_m: tuple[float, float]
    shank_m: tuple[float, float]
    foot_m: tuple[float, float]
    heel_m: tuple[float, float]
    ankle_height_m: tuple[float, float]
    hip_width_m: float


def _pair(x, name: str) -> tuple[float, float]:
    a = np.asarray(x, dtype=float)
    if a.shape == ():
        a = np.array([a, a])
    if a.shape != (2,):
        raise ValueError(f"skeleton.{name}: expected shape (2,) (left, right), got {a.shape}")
    if not np.all(np.isfinite(a)) or np.any(a < 0.0):
        raise ValueError(f"skeleton.{name}: expected finite non-negative lengths, got {a}")
    return float(a[0]), float(a[1])


def skeleton_dims(skeleton) -> SkeletonDims:
    """Read and check the dimensions of a skeleton (any object with the ``Skeleton`` leaves).

    Raises:
        ValueError: naming the leaf that is missing, mis-shaped, non-finite or non-positive.
    """
    if isinstance(skeleton, SkeletonDims):
        return skeleton
    vals = {}
    for name in ("thigh_m", "shank_m", "foot_m", "heel_m", "ankle_height_m"):
        if not hasattr(skeleton, name):
            raise ValueError(f"skeleton has no leaf {name!r}")
        vals[name] = _pair(getattr(skeleton, name), name)
    for name in ("thigh_m", "shank_m", "foot_m", "ankle_height_m"):
        if min(vals[name]) <= 0.0:
            raise ValueError(f"skeleton.{name} must be positive, got {vals[name]}")
    if not hasattr(skeleton, "hip_width_m"):
        raise ValueError("skeleton has no leaf 'hip_width_m'")
    hw = np.asarray(skeleton.hip_width_m, dtype=float)
    if hw.shape != () or not np.isfinite(hw) or hw <= 0.0:
        raise ValueError(f"skeleton.hip_width_m: expected a positive scalar, got {hw}")
    return SkeletonDims(hip_width_m=float(hw), **vals)


@dataclasses.dataclass(frozen=True)
class Mounts:
    """Where each IMU sits on its segment.

    Attributes:
        sensor_to_segment: ``(7, 4)`` ``q_segment_sensor`` (wxyz) per placement in
            ``PLACEMENTS`` order: rotates sensor-frame vectors into the segment frame.
        offset_m: ``(7, 3)`` position of the unit's centre in the segment frame (m).
    """

    sensor_to_segment: np.ndarray
    offset_m: np.ndarray

    def __post_init__(self):
        q = np.asarray(self.sensor_to_segment, dtype=float)
        p = np.asarray(self.offset_m, dtype=float)
        n = len(PLACEMENTS)
        if q.shape != (n, 4):
            raise ValueError(f"Mounts.sensor_to_segment: expected shape ({n}, 4), got {q.shape}")
        if p.shape != (n, 3):
            raise ValueError(f"Mounts.offset_m: expected shape ({n}, 3), got {p.shape}")
        if not (np.all(np.isfinite(q)) and np.all(np.isfinite(p))):
            raise ValueError("Mounts: non-finite sensor_to_segment or offset_m")
        norms = np.linalg.norm(q, axis=-1)
        bad = np.flatnonzero(np.abs(norms - 1.0) > 1e-6)
        if bad.size:
            raise ValueError(
                f"Mounts.sensor_to_segment[{PLACEMENTS[bad[0]]}] is not a unit quaternion "
                f"(norm {norms[bad[0]]:.6g})"
            )
        object.__setattr__(self, "sensor_to_segment", q)
        object.__setattr__(self, "offset_m", p)

    def as_dict(self) -> dict[str, list[float]]:
        """``{placement: [w, x, y, z]}``, the sidecar's ``sensor_to_segment``."""
        return {p: self.sensor_to_segment[i].tolist() for i, p in enumerate(PLACEMENTS)}

    def replace(self, **kw) -> Mounts:
        return dataclasses.replace(self, **kw)


def default_mounts(
    skeleton, sensor_to_segment: Mapping[str, Sequence[float]] | np.ndarray | None = None
) -> Mounts:
    """Typical placements: sacrum, lateral mid-thigh, lateral mid-shank, instep.

    Args:
        skeleton: a ``Skeleton`` (or :class:`SkeletonDims`).
        sensor_to_segment: optional mounting rotations, ``(7, 4)`` or ``{placement: wxyz}``
            (others identity). Default: every unit aligned with its segment.
    """
    d = skeleton_dims(skeleton)
    off = np.zeros((len(PLACEMENTS), 3))
    off[0] = (-0.12, 0.0, 0.08)
    for side, k in (("l", 1), ("r", 4)):
        s = _SIDE_SIGN[side]
        i = 0 if side == "l" else 1
        off[k] = (0.0, s * 0.08, -0.5 * d.thigh_m[i])
        off[k + 1] = (0.0, s * 0.05, -0.45 * d.shank_m[i])
        off[k + 2] = (0.3 * d.foot_m[i], 0.0, -0.35 * d.ankle_height_m[i])
    q = np.tile(np.array([1.0, 0.0, 0.0, 0.0]), (len(PLACEMENTS), 1))
    if sensor_to_segment is not None:
        if isinstance(sensor_to_segment, Mapping):
            for name, qi in sensor_to_segment.items():
                if name not in PLACEMENTS:
                    raise ValueError(f"sensor_to_segment: unknown placement {name!r}")
                q[PLACEMENTS.index(name)] = np.asarray(qi, dtype=float)
        else:
            q = np.asarray(sensor_to_segment, dtype=float)
    return Mounts(sensor_to_segment=q, offset_m=off)


def _f(*xs: float) -> str:
    return " ".join(f"{x:.9g}" for x in xs)


def _quat_rotate_np(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    w, u = q[0], q[1:]
    return v + 2.0 * np.cross(u, np.cross(u, v) + w * v)


def wobble_pivot(placement: str, offset_m: np.ndarray, depth_m: float) -> np.ndarray:
    """Pivot of a unit's soft-tissue wobble, segment frame (m): ``depth_m`` from the unit
    towards the bone (horizontally towards the segment's long axis; down for the foot)."""
    p = np.asarray(offset_m, dtype=float)
    if placement.startswith("foot"):
        n = np.array([0.0, 0.0, -1.0])
    else:
        n = np.array([-p[0], -p[1], 0.0])
        norm = np.linalg.norm(n)
        n = n / norm if norm > 1e-3 else np.array([0.0, 0.0, -1.0])
    return p + depth_m * n


def _imu_body(placement: str, mounts: Mounts, depth_m: float) -> tuple[str, str]:
    i = PLACEMENTS.index(placement)
    q = mounts.sensor_to_segment[i]
    p = mounts.offset_m[i]
    qc = q * np.array([1.0, -1.0, -1.0, -1.0])
    pivot = _quat_rotate_np(qc, wobble_pivot(placement, p, depth_m) - p)  # in the unit's frame
    site = f"{placement}_imu"
    sensors = (
        "".join(
            f'    <{_MJ_SENSOR[k]} name="{placement}_{k}" site="{site}"/>\n'
            for k in ("acc", "gyr", "mag")
        )
        + f'    <framequat name="{placement}_quat" objtype="site" objname="{site}"/>\n'
    )
    body = (
        f'<body name="{site}" pos="{_f(*p)}" quat="{_f(*q)}">'
        f'<joint name="{placement}_wobble" type="ball" pos="{_f(*pivot)}"/>'
        f'<geom class="imu" type="box" size="0.02 0.015 0.0075"/>'
        f'<site name="{site}" size="0.005"/></body>'
    )
    return body, sensors


def build_mjcf(
    skeleton,
    mounts: Mounts | None = None,
    magnetic_field_uT: Sequence[float] = DEFAULT_MAGNETIC_FIELD_UT,
    timestep_s: float = 0.002,
    wobble_pivot_depth_m: float = 0.03,
) -> str:
    """The MJCF (XML) of the lower body of ``skeleton`` with IMUs at ``mounts``.

    Args:
        skeleton: a ``Skeleton`` (leaves ``thigh_m, shank_m, foot_m, heel_m, ankle_height_m``
            ``(2,)`` and ``hip_width_m`` ``()``, metres) or :class:`SkeletonDims`.
        mounts: IMU placements; default :func:`default_mounts`.
        magnetic_field_uT: ``(3,)`` local field, ENU, µT (``opt.magnetic``).
        timestep_s: ``opt.timestep`` (only used by forward simulation, not by playback).
        wobble_pivot_depth_m: depth below the skin of the pivot of each unit's wobble joint
            (see :func:`wobble_pivot`).

    Returns:
        The XML string (pelvis free joint; ``hip_/knee_/ankle_<l|r>`` ball joints; one IMU
        body, site and four sensors per placement).
    """
    d = skeleton_dims(skeleton)
    mounts = default_mounts(d) if mounts is None else mounts
    field = np.asarray(magnetic_field_uT, dtype=float)
    if field.shape != (3,) or not np.all(np.isfinite(field)):
        raise ValueError(f"magnetic_field_uT: expected 3 finite values, got {field}")
    hw = d.hip_width_m
    standing_z = max(d.thigh_m) + max(d.shank_m) + max(d.ankle_height_m)
    sensors = []
    imu = {}
    for p in PLACEMENTS:
        imu[p], s = _imu_body(p, mounts, wobble_pivot_depth_m)
        sensors.append(s)
    legs = []
    for side, i in (("l", 0), ("r", 1)):
        s = _SIDE_SIGN[side]
        th, sh = d.thigh_m[i], d.shank_m[i]
        ft, he, ah = d.foot_m[i], d.heel_m[i], d.ankle_height_m[i]
        legs.append(
            f"""
      <body name="thigh_{side}" pos="0 {s * 0.5 * hw:.9g} 0">
        <joint name="hip_{side}" type="ball"/>
        <geom type="capsule" fromto="0 0 -0.02 0 0 {-th + 0.02:.9g}" size="0.065"/>
        {imu[f"thigh_{side}"]}
        <body name="shank_{side}" pos="0 0 {-th:.9g}">
          <joint name="knee_{side}" type="ball"/>
          <geom type="capsule" fromto="0 0 -0.02 0 0 {-sh + 0.02:.9g}" size="0.045"/>
          {imu[f"shank_{side}"]}
          <body name="foot_{side}" pos="0 0 {-sh:.9g}">
            <joint name="ankle_{side}" type="ball"/>
            <geom type="box" pos="{_f(0.5 * (ft - he), 0.0, -0.5 * ah)}"
                  size="{_f(0.5 * (ft + he), 0.045, 0.5 * ah)}"/>
            <site name="ankle_{side}" pos="0 0 0" size="0.005"/>
            <site name="heel_{side}" pos="{_f(-he, 0.0, -ah)}" size="0.005"/>
            <site name="toe_{side}" pos="{_f(ft, 0.0, -ah)}" size="0.005"/>
            {imu[f"foot_{side}"]}
          </body>
        </body>
      </body>"""
        )
    return f"""<mujoco model="jaxmocap_lower_body">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="{timestep_s:.9g}" gravity="0 0 {-GRAVITY_M_S2:.9g}"
          magnetic="{_f(*field)}"/>
  <default>
    <geom contype="0" conaffinity="0" density="1000" rgba="0.75 0.6 0.5 1"/>
    <default class="imu"><geom density="700" rgba="0.1 0.3 0.9 1"/></default>
  </default>
  <worldbody>
    <geom name="floor" type="plane" size="100 100 0.1" rgba="0.85 0.85 0.85 1"/>
    <body name="pelvis" pos="0 0 {standing_z:.9g}">
      <freejoint name="root"/>
      <geom type="capsule" fromto="{_f(0.0, -0.5 * hw, 0.04, 0.0, 0.5 * hw, 0.04)}"
            size="0.09"/>
      {imu["pelvis"]}{"".join(legs)}
    </body>
  </worldbody>
  <sensor>
{"".join(sensors)}  </sensor>
</mujoco>
"""


def build_model(
    skeleton,
    mounts: Mounts | None = None,
    magnetic_field_uT: Sequence[float] = DEFAULT_MAGNETIC_FIELD_UT,
    timestep_s: float = 0.002,
    wobble_pivot_depth_m: float = 0.03,
) -> mujoco.MjModel:
    """Compile :func:`build_mjcf` into a ``mujoco.MjModel`` (same arguments)."""
    return mujoco.MjModel.from_xml_string(
        build_mjcf(skeleton, mounts, magnetic_field_uT, timestep_s, wobble_pivot_depth_m)
    )


@dataclasses.dataclass(frozen=True)
class ModelLayout:
    """Static addresses into ``qpos``/``qvel``/``sensordata`` of a :func:`build_model` model.

    Index arrays are in ``PLACEMENTS`` order. ``seg_qpos[0]`` is the free joint (7 entries from
    there: position then quaternion), the others the ball joints that move segment ``i``
    relative to its parent; ``imu_qpos`` the wobble ball joints.
    """

    nq: int
    nv: int
    seg_qpos: tuple[int, ...]
    seg_qvel: tuple[int, ...]
    imu_qpos: tuple[int, ...]
    imu_qvel: tuple[int, ...]
    sensor_adr: tuple[tuple[str, tuple[int, ...]], ...]  # (kind, 7 addresses) pairs
    imu_site: tuple[int, ...]
    ankle_site: tuple[int, int]
    heel_site: tuple[int, int]
    toe_site: tuple[int, int]
    segment_body: tuple[int, ...]

    def adr(self, kind: str) -> tuple[int, ...]:
        """Start addresses in ``sensordata`` of sensor ``kind`` (acc, gyr, mag, quat)."""
        return dict(self.sensor_adr)[kind]


def model_layout(m: mujoco.MjModel) -> ModelLayout:
    """Read the :class:`ModelLayout` of a model built by :func:`build_model` (checks it)."""

    def jid(name):
        j = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, name)
        if j < 0:
            raise ValueError(f"model has no joint {name!r}: not built by jaxmocap.sim.build_model")
        return j

    seg_j = ["root"] + [
        f"{'hip' if p.startswith('thigh') else 'knee' if p.startswith('shank') else 'ankle'}"
        f"_{p[-1]}"
        for p in PLACEMENTS[1:]
    ]
    seg = [jid(n) for n in seg_j]
    imu = [jid(f"{p}_wobble") for p in PLACEMENTS]
    adr = []
    for k in SENSOR_KINDS:
        ids = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SENSOR, f"{p}_{k}") for p in PLACEMENTS]
        adr.append((k, tuple(int(m.sensor_adr[i]) for i in ids)))

    def sid(n):
        return int(mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, n))

    return ModelLayout(
        nq=int(m.nq),
        nv=int(m.nv),
        seg_qpos=tuple(int(m.jnt_qposadr[j]) for j in seg),
        seg_qvel=tuple(int(m.jnt_dofadr[j]) for j in seg),
        imu_qpos=tuple(int(m.jnt_qposadr[j]) for j in imu),
        imu_qvel=tuple(int(m.jnt_dofadr[j]) for j in imu),
        sensor_adr=tuple(adr),
        imu_site=tuple(sid(f"{p}_imu") for p in PLACEMENTS),
        ankle_site=(sid("ankle_l"), sid("ankle_r")),
        heel_site=(sid("heel_l"), sid("heel_r")),
        toe_site=(sid("toe_l"), sid("toe_r")),
        segment_body=tuple(
            int(mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, p)) for p in PLACEMENTS
        ),
    )
