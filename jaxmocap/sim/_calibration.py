"""Simulated calibration sessions: what a careful user records before the walks.

- :func:`ferraris_motion`: one unit taken off the body and turned on a table or cube, as the
  Ferraris procedure wants it (each of its axes up and down, held still, then one positive turn
  about each axis; :func:`jaxmocap.calibrate.ferraris_calibrate`);
- :func:`tumble_motion`: all units at once tumbled through all orientations away from iron
  (the magnetometer sweep of :func:`jaxmocap.calibrate.fit_magnetometer` and
  :func:`jaxmocap.calibrate.fit_mag_alignment`);
- :func:`simulate_calibration`: both sessions simulated for the seven units of a subject with
  a given sensor model and seed (the same seed as the walk gives the same unit errors), every
  part fitted by the calibration code, no truth used: one
  :class:`jaxmocap.calibrate.SensorRecord` per placement, to apply with
  :func:`jaxmocap.calibrate.apply_calibration`.
"""

from __future__ import annotations

from collections.abc import Mapping

import jax.numpy as jnp
import numpy as np

from .._conventions import PLACEMENTS
from .._rotations import quat_conj, quat_from_euler, quat_mul, quat_slerp
from ._sensors import SensorModel, sensor_model
from ._simulate import KinematicMotion, simulate_motion

__all__ = ["ferraris_motion", "tumble_motion", "simulate_calibration"]

_RATE = 400.0  # internal rate of the prescribed motions (Hz)


def _quat(axis: str, angle: float) -> np.ndarray:
    q = np.zeros(4)
    q[0] = np.cos(0.5 * angle)
    q["xyz".index(axis) + 1] = np.sin(0.5 * angle)
    return q


# q_world_sensor of each static pose: the named sensor axis up (p) or down (a)
_POSES = {
    "x_p": _quat("y", -np.pi / 2),
    "x_a": _quat("y", np.pi / 2),
    "y_p": _quat("x", np.pi / 2),
    "y_a": _quat("x", -np.pi / 2),
    "z_p": np.array([1.0, 0.0, 0.0, 0.0]),
    "z_a": _quat("x", np.pi),
}


def ferraris_motion(
    q_segment_sensor,
    *,
    hold_s: float = 3.0,
    move_s: float = 2.0,
    turn_s: float = 6.0,
    height_m: float = 1.5,
) -> tuple[KinematicMotion, dict[str, tuple[float, float]]]:
    """A Ferraris session for one unit mounted on a segment with ``q_segment_sensor``.

    The whole body is placed rigidly (all segments alike, pelvis ``height_m`` above the floor)
    so that this unit's *sensor* frame takes each pose: its +x, −x, +y, −y, +z, −z axis up for
    ``hold_s`` each (smooth ``move_s`` transitions), then one positive turn of 2π about each
    of its axes (held up) in ``turn_s``, still for 1 s before and after.

    Args:
        q_segment_sensor: ``(4,)`` the unit's mounting (wxyz), e.g. a simulated trial's
            ``meta["sensor_to_segment"][placement]``.

    Returns:
        ``(motion, sections)``: a :class:`KinematicMotion` at 400 Hz and the Ferraris sections
        (:data:`jaxmocap.calibrate.FERRARIS_SECTIONS` names) as ``(start_s, end_s)``; the
        static ones leave 0.5 s of margin at both ends, the turns include 0.5 s of stillness
        on each side. Convert with ``section_labels(n, {k: (ceil(a·f), int(b·f))})`` at the
        output rate ``f``.
    """
    q_ss = np.asarray(q_segment_sensor, float)
    if q_ss.shape != (4,):
        raise ValueError(f"ferraris_motion: q_segment_sensor must be (4,), got {q_ss.shape}")
    parts: list[np.ndarray] = []
    sections: dict[str, tuple[float, float]] = {}
    clock = [0.0]

    def add(qs: np.ndarray) -> None:
        parts.append(qs)
        clock[0] += qs.shape[0] / _RATE

    def hold(q: np.ndarray, dur: float) -> None:
        add(np.repeat(q[None], int(round(dur * _RATE)), 0))

    def move(q0: np.ndarray, q1: np.ndarray, dur: float) -> None:
        u = np.arange(int(round(dur * _RATE))) / (dur * _RATE)
        add(np.asarray(quat_slerp(q0, q1, 0.5 - 0.5 * np.cos(np.pi * u))))

    prev = _POSES["z_p"]
    for name, q in _POSES.items():
        move(prev, q, move_s)
        a = clock[0]
        hold(q, hold_s)
        sections[name] = (a + 0.5, clock[0] - 0.5)
        prev = q
    for axis, start in (("x", "x_p"), ("y", "y_p"), ("z", "z_p")):
        q = _POSES[start]
        move(prev, q, move_s)
        a = clock[0]
        hold(q, 1.0)
        u = np.arange(int(round(turn_s * _RATE))) / (turn_s * _RATE)
        phi = 2 * np.pi * u - np.sin(2 * np.pi * u)  # 0 -> 2π, at rest at both ends
        z = np.zeros_like(phi)
        turn = np.stack([np.cos(phi / 2), z, z, np.sin(phi / 2)], -1)  # about the world vertical
        add(np.asarray(quat_mul(turn, np.broadcast_to(q, turn.shape))))
        hold(q, 1.0)
        sections[f"{axis}_rot"] = (a + 0.5, clock[0] - 0.5)
        prev = q
    q_ws = np.concatenate(parts, 0)
    q_seg = np.asarray(quat_mul(q_ws, np.broadcast_to(quat_conj(q_ss), q_ws.shape)))
    t = np.arange(q_ws.shape[0]) / _RATE
    q7 = np.repeat(q_seg[:, None], len(PLACEMENTS), axis=1)
    pos = np.tile([0.0, 0.0, height_m], (t.size, 1))
    return KinematicMotion(t, pos, q7, None), sections


def tumble_motion(duration_s: float = 30.0, height_m: float = 1.5) -> KinematicMotion:
    """The whole body (all joints neutral) tumbled through all orientations ``height_m`` above
    the floor, at 400 Hz: six turns of heading, nods through ±171° and rolls of ±90°."""
    t = np.arange(int(duration_s * _RATE)) / _RATE
    u = t / duration_s
    yaw = 2 * np.pi * 6 * u
    pitch = np.pi * np.sin(2 * np.pi * 1.5 * u) * 0.95
    roll = 0.5 * np.pi * np.sin(2 * np.pi * 0.7 * u)
    q = np.asarray(quat_from_euler(np.stack([roll, pitch, yaw], -1)))
    q = np.repeat(q[:, None], len(PLACEMENTS), axis=1)
    pos = np.tile([0.0, 0.0, height_m], (t.size, 1))
    return KinematicMotion(t, pos, q, None)


def simulate_calibration(
    skeleton,
    sensor_to_segment: Mapping[str, object],
    sensor_model_: SensorModel | str = "mpu6050",
    sampling_rate_hz: float = 100.0,
    seed: int = 0,
    *,
    magnetometer: bool = True,
    placements: tuple[str, ...] = PLACEMENTS,
) -> tuple[dict, dict]:
    """Simulate and fit the calibration of the seven units (see the module docstring).

    Args:
        skeleton: the subject's ``Skeleton`` (the body the units are on).
        sensor_to_segment: placement → ``q_segment_sensor`` (wxyz), the true mountings (a
            simulated trial's ``meta["sensor_to_segment"]``; with the same ``seed`` the
            simulator draws the same mountings and unit errors).
        sensor_model_: the units' error model (the floor's dipoles are switched off: a
            calibration is done away from iron).
        sampling_rate_hz: output rate (Hz).
        seed: the seed of the walk whose units these are.
        magnetometer: also fit the magnetometer (ellipsoid on the tumble, then its alignment
            to the gyroscope axes on the same tumble).
        placements: the units to calibrate (one Ferraris session each, ~8 s of simulation).

    Returns:
        ``(records, sessions)``: placement → :class:`jaxmocap.calibrate.SensorRecord` (id =
        placement), and the simulated sessions (``{"ferraris": {placement: Trial}, "sweep":
        Trial}``) for inspection.
    """
    from .. import calibrate

    model = sensor_model(sensor_model_) if isinstance(sensor_model_, str) else sensor_model_
    if model.mag_disturbance:
        model = model.without("mag_disturbance")
    unknown = [p for p in placements if p not in PLACEMENTS]
    if unknown:
        raise ValueError(f"simulate_calibration: unknown placements {unknown}")
    missing = [p for p in placements if p not in sensor_to_segment]
    if missing:
        raise ValueError(f"simulate_calibration: sensor_to_segment lacks {missing}")
    sweep = (
        simulate_motion(skeleton, tumble_motion(), model, sampling_rate_hz, seed)
        if magnetometer
        else None
    )
    records, sessions = {}, {}
    for p in placements:
        motion, sections = ferraris_motion(np.asarray(sensor_to_segment[p], float))
        sess = simulate_motion(skeleton, motion, model, sampling_rate_hz, seed)
        sessions[p] = sess
        su = sess.sensors[p]
        labels = calibrate.section_labels(
            sess.n_samples,
            {
                k: (int(np.ceil(a * sampling_rate_hz)), int(b * sampling_rate_hz))
                for k, (a, b) in sections.items()
            },
        )
        fr = calibrate.ferraris_calibrate(
            np.asarray(su.acc), np.asarray(su.gyr), labels, sampling_rate_hz
        )
        acc_cal, gyr_cal = fr.acc_calibration(), fr.gyr_calibration()
        mag_cal = None
        if sweep is not None:
            s = sweep.sensors[p]
            a = calibrate.apply_acc(acc_cal, np.asarray(s.acc))
            g = np.asarray(calibrate.apply_gyr(gyr_cal, np.asarray(s.gyr), a))
            fit = calibrate.fit_magnetometer(jnp.asarray(s.mag))
            m = np.asarray(calibrate.apply_mag(fit.calibration, np.asarray(s.mag)))
            mag_cal = calibrate.with_alignment(
                fit.calibration, calibrate.fit_mag_alignment(g, m, sampling_rate_hz)
            )
        records[p] = calibrate.SensorRecord.create(
            p, model=f"simulated {model.name}", acc=acc_cal, gyr=gyr_cal, mag=mag_cal
        )
    return records, {"ferraris": sessions, "sweep": sweep}
