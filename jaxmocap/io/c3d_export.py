"""C3D export of estimated segment poses and gait events (needs ``jaxmocap[c3d]``).

C3D is what gait-lab software (Vicon Nexus, Visual3D, Mokka, OpenSim's importers, ezc3d,
btk) reads. An inertial estimate has no markers, so the file carries **virtual markers** from
forward kinematics of the estimated orientations and pelvis path: the joint centres
(``PELVIS`` = hip-centre midpoint, ``L_HIP``, ``L_KNEE``, ``L_ANKLE``, ``L_HEEL``, ``L_TOE`` and
the ``R_`` ones) and, per segment, its origin's three axis tips (``<segment>_X``, ``_Y``,
``_Z``, :data:`AXIS_TIP_M` along the segment frame's x forward, y left, z up axes at neutral
standing), from which any reader rebuilds the segment's full pose. Coordinates are the
project's ENU world (z up, the C3D lab convention), in millimetres, float storage
(``POINT:SCALE`` < 0). Gait events go in the standard ``EVENT`` group (``LABELS`` ``Foot
Strike`` / ``Foot Off``, ``CONTEXTS`` ``Left`` / ``Right``, ``TIMES`` as ``[minutes,
seconds]`` from the first frame, ``ICON_IDS`` 1 / 2 as Vicon writes them).

Written and read through the pure-Python ``c3d`` package (py-c3d, MIT,
https://github.com/EmbodiedCognition/py-c3d), imported only here.
Format: C3D.ORG, *The C3D File Format User Guide* (Motion Lab Systems, 2008).
"""

from __future__ import annotations

import warnings
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

__all__ = ["AXIS_TIP_M", "C3dContent", "read_c3d", "virtual_markers", "write_c3d"]

AXIS_TIP_M = 0.1
"""Distance of the axis-tip markers from the segment origin (m)."""

_SIDES = (("l", "L"), ("r", "R"))
_JOINTS = ("hip", "knee", "ankle", "heel", "toe")
# the origin of each segment's frame: the proximal joint centre (pelvis: hip-centre midpoint)
_ORIGIN = {"thigh": "hip", "shank": "knee", "foot": "ankle"}


def _rotate(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """``q ⊗ v ⊗ q*`` for ``q`` ``(..., 4)`` wxyz and ``v`` ``(3,)``: ``(..., 3)``."""
    w, xyz = q[..., :1], q[..., 1:]
    t = 2.0 * np.cross(xyz, np.broadcast_to(v, xyz.shape))
    return v + w * t + np.cross(xyz, t)


def virtual_markers(
    skeleton, q_world_segment, pelvis_m, placements: Sequence[str]
) -> dict[str, np.ndarray]:
    """Virtual marker positions from forward kinematics.

    Args:
        skeleton: the subject's :class:`jaxmocap.Skeleton` (segment lengths, m).
        q_world_segment: ``(T, 7, 4)`` wxyz world orientations of the seven segments, in
            ``placements`` order.
        pelvis_m: ``(T, 3)`` pelvis (hip-centre midpoint) path, m, ENU.
        placements: the segment order of ``q_world_segment``.

    Returns:
        label → ``(T, 3)`` positions in metres, ENU: joint centres, then each segment's
        ``_X``, ``_Y``, ``_Z`` axis tips.
    """
    from .._kinematics import forward_kinematics

    q = np.asarray(q_world_segment, np.float64)
    pelvis = np.asarray(pelvis_m, np.float64)
    if q.ndim != 3 or q.shape[1:] != (7, 4) or pelvis.shape != (q.shape[0], 3):
        raise ValueError(
            f"virtual_markers: expected q_world_segment (T, 7, 4) and pelvis_m (T, 3), got "
            f"{q.shape} and {pelvis.shape}"
        )
    fk = forward_kinematics(skeleton, q, pelvis)
    out: dict[str, np.ndarray] = {"PELVIS": pelvis}
    for i, (_, side) in enumerate(_SIDES):
        for j in _JOINTS:
            out[f"{side}_{j.upper()}"] = np.asarray(getattr(fk, j))[:, i]
    for k, seg in enumerate(placements):
        if seg == "pelvis":
            origin = pelvis
        else:
            name, s = seg.split("_")
            origin = out[f"{s.upper()}_{_ORIGIN[name].upper()}"]
        for a, axis in enumerate("XYZ"):
            e = np.zeros(3)
            e[a] = AXIS_TIP_M
            out[f"{seg}_{axis}"] = origin + _rotate(q[:, k], e)
    return out


def write_c3d(
    path: str | Path,
    time_s,
    markers_m: Mapping[str, Any],
    *,
    events: Mapping[str, Mapping[str, Sequence[float]]] | None = None,
) -> Path:
    """Write virtual markers and gait events as a C3D file.

    Args:
        path: output ``.c3d`` file.
        time_s: ``(T,)`` uniformly sampled times (s); the point rate is their mean rate.
        markers_m: label (≤ 30 characters) → ``(T, 3)`` positions in metres (written in mm);
            non-finite samples are written as invalid (residual −1).
        events: ``{"l": {"initial_contact_s": [...], "toe_off_s": [...]}, "r": {...}}``
            (times in s, as in ``summary["gait"]``); ``None`` writes no ``EVENT`` group.

    Returns:
        The path written.
    """
    import c3d

    path = Path(path)
    t = np.asarray(time_s, np.float64)
    if t.ndim != 1 or t.size < 2 or not np.all(np.diff(t) > 0):
        raise ValueError(f"{path}: time_s must be (T,) increasing with T >= 2, got {t.shape}")
    rate = float((t.size - 1) / (t[-1] - t[0]))
    labels = list(markers_m)
    if not labels or any(not 0 < len(n) <= 30 for n in labels):
        raise ValueError(f"{path}: marker labels must be 1-30 characters, got {labels}")
    xyz = np.stack([np.asarray(markers_m[n], np.float64) for n in labels], axis=1) * 1000.0
    if xyz.shape != (t.size, len(labels), 3):
        raise ValueError(f"{path}: markers must be (T, 3) with T={t.size}, got {xyz.shape}")
    w = c3d.Writer(point_rate=rate, point_scale=-1.0, point_units="mm  ")
    w.set_point_labels(labels)
    ok = np.all(np.isfinite(xyz), axis=2)
    frames = []
    for k in range(t.size):
        pts = np.zeros((len(labels), 5), np.float32)
        pts[:, :3] = np.where(ok[k, :, None], xyz[k], 0.0)
        pts[:, 3] = np.where(ok[k], 0.0, -1.0)  # residual: -1 marks an invalid sample
        frames.append((pts, np.zeros((0, 0), np.float32)))
    w.add_frames(frames)
    if events:
        _add_events(w, events, t0=float(t[0]))
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("wb") as f:
        w.write(f)
    return path


def _add_events(w, events, t0: float) -> None:
    rows = []  # (context, label, icon id, time from the first frame in s)
    for side, context in (("l", "Left"), ("r", "Right")):
        ev = events.get(side) or {}
        for key, label, icon in (
            ("initial_contact_s", "Foot Strike", 1),
            ("toe_off_s", "Foot Off", 2),
        ):
            rows += [(context, label, icon, float(x) - t0) for x in ev.get(key) or ()]
    if not rows:
        return
    rows.sort(key=lambda r: r[3])
    g = w.add_group(11, "EVENT", "gait events")
    g.add("USED", "number of events", 2, "<h", len(rows))
    ctx, ctx_len = w.pack_labels([r[0] for r in rows])
    g.add_str("CONTEXTS", "event sides", ctx, ctx_len, len(rows))
    lab, lab_len = w.pack_labels([r[1] for r in rows])
    g.add_str("LABELS", "event names", lab, lab_len, len(rows))
    times = np.array([[s // 60.0, s % 60.0] for *_, s in rows], np.float32)  # (N, 2) min, s
    # C3D dimensions list the fastest index first: TIMES is (2, N), i.e. (N, 2) in C order
    g.add_param(
        "TIMES",
        desc="[minutes, seconds] from the first frame",
        bytes_per_element=4,
        bytes=times.tobytes(),
        dimensions=[2, len(rows)],
    )
    g.add_array("ICON_IDS", "1 foot strike, 2 foot off", np.array([r[2] for r in rows], np.int16))
    g.add_array("GENERIC_FLAGS", "", np.zeros(len(rows), np.int16))


class C3dContent(NamedTuple):
    """What :func:`read_c3d` returns.

    Attributes:
        time_s: ``(T,)`` from 0 at the first frame (s).
        markers_m: label → ``(T, 3)`` metres (NaN where invalid).
        events: ``(context, label, time_s)`` per event, time from the first frame (s).
    """

    time_s: np.ndarray
    markers_m: dict[str, np.ndarray]
    events: list[tuple[str, str, float]]


def read_c3d(path: str | Path) -> C3dContent:
    """Read the points and ``EVENT`` group of a C3D file (metres, times in s)."""
    import c3d

    path = Path(path)
    with path.open("rb") as f, warnings.catch_warnings():
        warnings.filterwarnings("ignore", "No analog data found")  # points only, as written
        r = c3d.Reader(f)
        labels = [s.strip() for s in r.point_labels]
        scale = {"mm": 1e-3, "cm": 1e-2, "m": 1.0}[r.get_string("POINT:UNITS").strip() or "mm"]
        frames = [pts for _, pts, _ in r.read_frames()]
        rate = float(r.point_rate)
        events: list[tuple[str, str, float]] = []
        if r.get("EVENT") is not None and r.get("EVENT:USED") is not None:
            n = int(r.get_int16("EVENT:USED"))
            ctx = [s.strip() for s in r.get("EVENT:CONTEXTS").string_array]
            lab = [s.strip() for s in r.get("EVENT:LABELS").string_array]
            tm = np.frombuffer(r.get("EVENT:TIMES").bytes, "<f4").astype(float).reshape(-1, 2)
            events = [(ctx[i], lab[i], float(tm[i, 0] * 60.0 + tm[i, 1])) for i in range(n)]
    pts = np.asarray(frames, np.float64)  # (T, N, 5)
    xyz = np.where(pts[:, :, 3:4] < 0, np.nan, pts[:, :, :3] * scale)
    t = np.arange(len(frames)) / rate
    return C3dContent(t, {n: xyz[:, i] for i, n in enumerate(labels)}, events)
