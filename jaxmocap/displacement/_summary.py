"""The JSON summary of one processed trial: walked distance, strides, cadence, stride lengths.

:func:`summary` gathers what :func:`jaxmocap.process` reports beside its arrays: the pelvis'
walked distance (:func:`walked_distance`, free of the in-stride sway), final position and
gait speed, or each foot's distance for a trial with only foot sensors; strides, cadence,
stance and double-support fractions and stride lengths from the contacts; and the outcomes
gait labs report (:func:`jaxmocap.gait.gait_outcomes`). :func:`displacement_method_summary`
gives each compared displacement method's own distances.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from .. import gait as _gait
from ._foot import foot_strides

__all__ = ["displacement_method_summary", "summary", "walked_distance"]


def _stride_lengths(feet: np.ndarray | None, contact: np.ndarray | None, t: np.ndarray) -> dict:
    out: dict[str, list[float]] = {}
    if feet is None or contact is None:
        return out
    for i, s in enumerate("lr"):
        if not np.isfinite(feet[:, i]).all():
            continue
        st = _gait.strides(contact[:, i], t)
        # foot position at the middle of the stance that starts each stride
        lengths = []
        for a, b in zip(st.start, st.end):
            lengths.append(float(np.linalg.norm(feet[b, i, :2] - feet[a, i, :2])))
        out[s] = lengths
    return out


def walked_distance(t, pelvis, contact) -> tuple[float, float | None]:
    """Walked distance (m) and gait speed (m/s) of a pelvis path, free of its in-stride sway.

    The pelvis sways side to side once per stride and surges forward once per step, so the
    sample-to-sample path length of the point grows with the sway (seen on real walks: 13 m
    for 8 m walked). Gait labs count the distance the body progressed: here the path length
    of the pelvis averaged over one stride (a centred moving mean of the median stride
    duration, from the contacts, narrowed symmetrically at the ends so that the first and
    last positions are kept),
    which removes every component periodic in the stride. Gait speed is that distance over
    the time from the first to the last stride boundary of either foot.

    Args:
        t: ``(T,)`` s. pelvis: ``(T, >=2)`` world positions (m). contact: ``(T, 2)`` bool or
            None (then the raw path length and no speed).

    Returns:
        ``(distance_m, gait_speed_m_s or None)``.
    """
    t = np.asarray(t, float)
    p = np.asarray(pelvis, float)[:, :2]
    raw = float(np.sum(np.linalg.norm(np.diff(p, axis=0), axis=1)))
    if contact is None:
        return raw, None
    sl = _gait.strides(contact[:, 0], t)
    sr = _gait.strides(contact[:, 1], t)
    durs = np.concatenate([sl.duration_s, sr.duration_s])
    if durs.size == 0:
        return raw, None
    rate = (t.size - 1) / max(t[-1] - t[0], 1e-12)
    n = max(1, int(round(float(np.median(durs)) * rate)))
    # symmetric window, narrowed at the ends so that the first and last samples stay where
    # they are (a trial may start or stop mid-walk)
    i = np.arange(t.size)
    half = np.minimum(n // 2, np.minimum(i, t.size - 1 - i))
    cs = np.concatenate([np.zeros((1, 2)), np.cumsum(p, axis=0)])
    lo, hi = i - half, i + half + 1
    avg = (cs[hi] - cs[lo]) / (hi - lo)[:, None]
    walked = float(np.sum(np.linalg.norm(np.diff(avg, axis=0), axis=1)))
    starts = np.concatenate([sl.start, sr.start]).astype(int)
    ends = np.concatenate([sl.end, sr.end]).astype(int)
    a, b = int(starts.min()), int(ends.max())
    speed = None
    if b > a:
        seg = float(np.sum(np.linalg.norm(np.diff(avg[a : b + 1], axis=0), axis=1)))
        speed = seg / float(t[b] - t[a])
    return walked, speed


def summary(t, contact, pelvis, feet, warnings, zv=None, sides=("l", "r")) -> dict[str, Any]:
    """The JSON summary: distance, final position, strides, cadence, stride lengths, warnings.

    ``gait``: the outcomes gait labs report (:func:`jaxmocap.gait.gait_outcomes`: per-side
    stride/step time and length, stance/swing/double-support %, step width, symmetry indices,
    initial-contact and toe-off times; ``null`` where unknown).

    ``sides``: the feet whose contact is known (``"l"``, ``"r"``); with one foot only its
    strides, stride time, cadence (two steps per stride) and stance share are reported (no
    double support, nothing for the absent foot).

    ``distance_m`` is the walked distance of :func:`walked_distance` (the pelvis path averaged
    over a stride), ``path_length_m`` the raw path length of the pelvis point.

    Foot distances are sums of stride lengths between consecutive zero-velocity positions (the
    sensor's sample-to-sample path includes its loops in swing and is not a walked distance).
    """
    out: dict[str, Any] = {"duration_s": float(t[-1] - t[0]), "warnings": list(warnings)}
    if pelvis is not None:
        d = np.linalg.norm(np.diff(pelvis[:, :2], axis=0), axis=1)
        walked, speed = walked_distance(t, pelvis, contact)
        out["distance_m"] = walked
        out["path_length_m"] = float(np.sum(d))
        out["gait_speed_m_s"] = speed
        out["final_position_m"] = [float(x) for x in pelvis[-1] - pelvis[0]]
        out["net_displacement_m"] = float(np.linalg.norm(pelvis[-1, :2] - pelvis[0, :2]))
    elif feet is not None:
        for i, s in enumerate("lr"):
            if np.isfinite(feet[:, i]).all():
                st = zv[:, i] if zv is not None else contact[:, i]
                fs = foot_strides(feet[:, i], st, t)
                out[f"foot_{s}_distance_m"] = float(np.sum(fs.length_m))
                out[f"foot_{s}_final_position_m"] = [float(x) for x in feet[-1, i] - feet[0, i]]
    if contact is not None and sides:
        one = len(sides) == 1
        # one foot: its own strides twice (no double support without the other foot)
        c_l, c_r = (
            (contact[:, "lr".index(sides[0])],) * 2 if one else (contact[:, 0], contact[:, 1])
        )
        g = _gait.summarize(c_l, c_r, t)
        strides = (
            {f"strides_{sides[0]}": g.n_strides_l}
            if one
            else {
                "strides_l": g.n_strides_l,
                "strides_r": g.n_strides_r,
            }
        )
        out.update(strides)
        out["cadence_steps_min"] = _finite(g.cadence_steps_min)
        out["stride_time_s"] = _finite(g.stride_time_s)
        out["stance_fraction"] = _finite(g.stance_fraction)
        if not one:
            out["double_support_fraction"] = _finite(g.double_support_fraction)
        out["stance_to_swing"] = g.stance_to_swing
        out["stride_lengths_m"] = _stride_lengths(feet, zv if zv is not None else contact, t)
    if contact is not None and sides:
        # the spatiotemporal outcomes of gait labs, defined in jaxmocap.gait._outcomes
        out["gait"] = _gait.gait_outcomes(
            t, contact, feet_m=feet, foot_flat=zv, sides=tuple(sides)
        ).to_json()
    return out


def _finite(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None


def displacement_method_summary(
    t: np.ndarray, displacements: dict[str, np.ndarray], contact: np.ndarray | None
) -> dict[str, dict[str, float | None]]:
    """Each method's walked distance (:func:`walked_distance`) and net displacement (m),
    ``{method: {"walked_m": ..., "net_m": ...}}`` (``None`` where not finite), so that the
    methods computed side by side can be compared.

    Args:
        t: ``(T,)`` s. displacements: method name → ``(T, >=2)`` world positions (m).
        contact: ``(T, 2)`` bool or None.
    """
    return {
        m: {
            "walked_m": _finite(walked_distance(t, d, contact)[0]),
            "net_m": _finite(float(np.linalg.norm(d[-1, :2] - d[0, :2]))),
        }
        for m, d in displacements.items()
    }
