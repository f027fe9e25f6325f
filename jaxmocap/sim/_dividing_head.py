"""The dividing-head experiment of the method of record (Gong & Ding, §4.2, Table 1), simulated.

In the paper, the femur and tibia units are fixed upright on the base of a W891E electric
dividing head ("the axis x of the sensor unit is perpendicular to the dividing head base, and
the axis z is straight up"), the root (pelvis) unit is fixed separately and stays still, and the
head is turned to 30°, 45° and 60° like a kick, each three times; the head's own angle is the
reference. Here:

- the pelvis is upright and still, facing ``+x`` (east);
- the left thigh, shank and foot turn rigidly together (knee and ankle angles stay 0) about the
  hip's medio-lateral axis (the spindle): hip flexion ``A(t)``, a straight leg kicking forward;
- the sensors are mounted as in the paper: sensor ``x`` along the spindle (segment ``+y``),
  sensor ``z`` up (segment ``+z``), i.e. ``sensor_to_segment = Rz(90°)``, on every segment (the
  pelvis unit too); the fixture's mounting error is ``mount_misalignment_deg`` (default 1°);
- the head's motion in one run: ``rest_s`` still, then ``n_kicks`` back-and-forth kicks
  ``0 → A → 0`` (each way a minimum-jerk profile of ``move_s``, ``hold_s`` at the top and at 0),
  then ``rest_s`` still. The W891E's speed is not given in the paper; 1 s per way
  (30–60 °/s mean) is assumed.

Everything else is the simulator's: MuJoCo playback, sensor errors (``"mpu6050"`` preset by
default; wobble does not occur: there are no heel strikes on a dividing head).
"""

from __future__ import annotations

import numpy as np

from .._conventions import PLACEMENTS
from ._model import Mounts, default_mounts
from ._sensors import SensorModel, sensor_model
from ._simulate import KinematicMotion, simulate_motion

__all__ = [
    "PAPER_TABLE1",
    "DIVIDING_HEAD_MOUNT",
    "dividing_head_motion",
    "dividing_head_mounts",
    "dividing_head_trials",
]

PAPER_TABLE1: dict[str, tuple[float, ...]] = {
    "30°-1": (1.8, 0.5, 1.6, 1.3, 0.6, 1.2),
    "30°-2": (1.7, 0.8, 1.3, 1.5, 0.7, 1.3),
    "30°-3": (1.7, 0.6, 1.4, 1.5, 0.8, 1.5),
    "45°-1": (1.6, 0.8, 1.6, 1.6, 1.0, 1.3),
    "45°-2": (1.1, 1.0, 1.0, 1.8, 1.2, 1.2),
    "45°-3": (1.5, 1.1, 1.2, 1.9, 0.9, 1.6),
    "60°-1": (2.0, 0.9, 1.8, 1.6, 0.8, 1.5),
    "60°-2": (2.3, 0.8, 1.3, 1.7, 0.6, 1.2),
    "60°-3": (2.2, 0.6, 1.7, 1.4, 0.5, 1.2),
}
"""Gong & Ding, Table 1: RMSE (°) of hip roll, pitch, yaw and knee roll, pitch, yaw per run."""

DIVIDING_HEAD_MOUNT = (np.sqrt(0.5), 0.0, 0.0, np.sqrt(0.5))
"""``q_segment_sensor`` of the paper's fixture: ``Rz(90°)`` (sensor x = segment y, z = z)."""


def _min_jerk(u: np.ndarray) -> np.ndarray:
    u = np.clip(u, 0.0, 1.0)
    return u**3 * (10.0 - 15.0 * u + 6.0 * u * u)


def dividing_head_motion(
    angle_deg: float,
    *,
    sampling_rate_hz: float = 400.0,
    n_kicks: int = 3,
    rest_s: float = 3.0,
    move_s: float = 1.0,
    hold_s: float = 0.5,
    pelvis_height_m: float = 0.93,
) -> KinematicMotion:
    """Kinematics of one dividing-head run: left leg kicks to ``angle_deg`` ``n_kicks`` times.

    Returns:
        A :class:`KinematicMotion` (no contact: nothing strikes the ground).
    """
    if not (0.0 < angle_deg < 120.0):
        raise ValueError(f"angle_deg must be in (0, 120), got {angle_deg}")
    cycle = 2 * move_s + 2 * hold_s
    dur = 2 * rest_s + n_kicks * cycle
    t = np.arange(int(round(dur * sampling_rate_hz)) + 1) / sampling_rate_hz
    a = np.zeros_like(t)
    for k in range(n_kicks):
        t0 = rest_s + k * cycle
        up = _min_jerk((t - t0) / move_s)
        down = _min_jerk((t - (t0 + move_s + hold_s)) / move_s)
        a += up - down
    a = np.deg2rad(angle_deg) * a
    # hip flexion moves the knee forward: a rotation about +y by -A (see _kinematics signs)
    q_leg = np.stack([np.cos(-a / 2), 0 * a, np.sin(-a / 2), 0 * a], axis=-1)
    q = np.zeros((t.size, len(PLACEMENTS), 4))
    q[..., 0] = 1.0
    for p in ("thigh_l", "shank_l", "foot_l"):
        q[:, PLACEMENTS.index(p)] = q_leg
    pos = np.zeros((t.size, 3))
    pos[:, 2] = pelvis_height_m
    return KinematicMotion(time_s=t, pelvis_pos_m=pos, q_world_segment=q, contact=None)


def dividing_head_mounts(skeleton) -> Mounts:
    """Default offsets; every unit mounted as on the paper's fixture (``Rz(90°)``)."""
    m = default_mounts(skeleton)
    return m.replace(sensor_to_segment=np.tile(np.asarray(DIVIDING_HEAD_MOUNT), (7, 1)))


def dividing_head_trials(
    skeleton,
    sensor_model_: SensorModel | str = "mpu6050",
    *,
    angles_deg=(30.0, 45.0, 60.0),
    repetitions: int = 3,
    sampling_rate_hz: float = 100.0,
    oversample: int = 4,
    seed: int = 0,
    mount_misalignment_deg: float = 1.0,
    backend: str = "mujoco",
    **motion_kw,
) -> dict[str, object]:
    """Simulated Trials of the dividing-head experiment, keyed like the paper's rows (``"30°-1"``).

    Each run is an independent recording (its own seed: sensor biases, noise, mounting error,
    magnetometer iron and floor dipoles differ between runs). ``mount_misalignment_deg``
    overrides the sensor model's (a fixture is more precise than a strap).
    """
    model = sensor_model(sensor_model_) if isinstance(sensor_model_, str) else sensor_model_
    model = model.replace(mount_misalignment_deg=float(mount_misalignment_deg))
    mounts = dividing_head_mounts(skeleton)
    out = {}
    for ai, ang in enumerate(angles_deg):
        mo = dividing_head_motion(
            float(ang), sampling_rate_hz=sampling_rate_hz * oversample, **motion_kw
        )
        for r in range(repetitions):
            name = f"{int(round(ang))}°-{r + 1}"
            run_seed = int(seed) * 10_007 + 100 * ai + r
            tr = simulate_motion(
                skeleton,
                mo,
                model,
                sampling_rate_hz,
                run_seed,
                mounts=mounts,
                backend=backend,
                route={"kind": "free", "length_m": 0.0},
            )
            out[name] = tr.with_meta(
                experiment={
                    "name": "dividing-head",
                    "run": name,
                    "angle_deg": float(ang),
                    "repetition": r + 1,
                    "rest_s": float(motion_kw.get("rest_s", 3.0)),
                }
            )
    return out
