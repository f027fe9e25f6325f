"""The walking generator's plans: footholds along the route with their timing
(:func:`_plan`), and the pelvis progression and step phase (:func:`_pelvis_plan`)."""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np
from scipy.interpolate import make_interp_spline

from ._gait_params import GaitParams
from ._routes import Route

_LEFT, _RIGHT = 0, 1
_SIDE_SIGN = (1.0, -1.0)  # +y is left in segment and route-normal frames
_HEIGHT_SMOOTH_S = 0.08  # half width of the pelvis-height smoothing (s)
# pelvis progression at mid double support, as a fraction of the step from the trailing foot
_PELVIS_AT_DS = 0.72
_PELVIS_AT_DS_FIRST = 0.62
_PELVIS_AT_DS_LAST = 0.68
# half width of the kernel smoothing the pelvis speed (s)
_PROGRESSION_SMOOTH_S = 0.25


@dataclasses.dataclass
class _Step:
    foot: int  # 0 left, 1 right
    a_m: float  # arc length of the foothold
    xy: np.ndarray  # ankle ground projection (2,)
    yaw: float
    t_hs: float
    t_to: float  # toe off of the *previous* foothold of this foot (start of this swing)
    heel_strike_rad: float
    toe_off_rad: float  # toe-off angle when this foothold is left
    clearance_m: float


@dataclasses.dataclass(frozen=True)
class _Legs:
    """The skeleton's lengths the gait generator needs, float64 NumPy, ``(2,)`` = (left,
    right) per side (m)."""

    thigh: np.ndarray
    shank: np.ndarray
    foot: np.ndarray
    heel: np.ndarray
    ankle_height: np.ndarray
    hip_width: float
    leg: float  # mean hip-to-ground length (thigh + shank + ankle height)


@dataclasses.dataclass(frozen=True)
class _Plan:
    """The footstep plan of a walk (:func:`_plan`)."""

    steps: list[_Step]  # every foothold in order (the standing start's feet excluded)
    a: np.ndarray  # arc length of each foothold along the route (m)
    lens: np.ndarray  # step lengths (m)
    n: int  # the number of walking steps
    lead: int  # the foot that steps first
    trail: int
    t0: float  # gait initiation (s)
    t_step0: float  # the nominal step period (s)
    tsteps: np.ndarray  # the period of each step (s)
    shape: np.ndarray  # (n + 2, 4) per-step factors: heel strike, toe off, clearance, sway
    stand_xy: dict[int, np.ndarray]  # standing start: each foot's ground point (2,)
    stand_yaw: dict[int, float]
    first_toe_off: dict[int, float]  # each foot's toe-off angle leaving the standing start


@dataclasses.dataclass(frozen=True)
class _PelvisPlan:
    """The pelvis progression and step phase of a walk (:func:`_pelvis_plan`)."""

    kt: np.ndarray  # progression knots: times (s)
    ks: np.ndarray  # and arc lengths (m)
    w: float  # width of the progression's smoothing kernel (s)
    ph_spl: Any  # quintic spline of the step phase over time
    ct: np.ndarray  # mid single-support times (s), the phase's integer knots
    v0: float  # phase rate at the first and last knot (1/s)
    v1: float


def _foothold(route: Route, a: float, side: int, half_width: float, toe_out: float):
    xy, psi = route.at(np.asarray(a))
    n = np.array([-math.sin(psi), math.cos(psi)])
    sgn = _SIDE_SIGN[side]
    return xy + sgn * half_width * n, float(psi + sgn * toe_out)


def _plan(skel: _Legs, params: GaitParams, route: Route) -> _Plan:
    rng = np.random.default_rng(int(params.seed))
    cv = float(params.variability)
    D = route.length_m
    stride0 = params.resolved_stride_length_m(skel.leg)
    step0 = stride0 / 2.0
    # steps are counted in "step units": a nominal step is 1 on a straight and shrinks in
    # bends, by 1 / (1 + c |kappa| step0) (people shorten their steps to turn)
    sg = route.s_m
    dens = 1.0 + params.turn_step_shortening * np.abs(route.curvature_1_m) * step0
    units = np.concatenate([[0.0], np.cumsum(0.5 * (dens[1:] + dens[:-1]) * np.diff(sg))]) / step0
    n = max(2, int(round(units[-1])))
    inc = np.clip(1.0 + cv * rng.standard_normal(n), 0.3, 2.0)
    cum = np.concatenate([[0.0], np.cumsum(inc)]) * (units[-1] / inc.sum())
    a = np.interp(cum, units, sg)
    a[0], a[-1] = 0.0, D
    lens = np.diff(a)
    t_step0 = 60.0 / float(params.cadence_steps_min)
    tsteps = t_step0 * np.clip(1.0 + cv * rng.standard_normal(n + 1), 0.7, 1.3)
    # per-step shape factors: heel-strike angle, toe-off angle, clearance, sway amplitude
    shape = np.clip(1.0 + 2 * cv * rng.standard_normal((n + 2, 4)), 0.5, 1.5)

    sf = float(params.stance_fraction)
    lead = _RIGHT if params.first_foot == "right" else _LEFT
    trail = 1 - lead
    hw_stand = skel.hip_width / 2.0
    hw_walk = params.step_width_m / 2.0
    # the feet and pelvis start moving 2 w after the requested standing, because the height
    # smoothing (support 2 w) anticipates them: the pose is constant over [0, stand_start_s]
    t0 = float(params.stand_start_s) + 2.0 * _HEIGHT_SMOOTH_S

    # the foot of step k (k = 1..n lands at a[k]; k = n+1 brings the other foot to a[n])
    feet = [lead if k % 2 == 1 else trail for k in range(n + 2)]
    stand_xy, stand_yaw = {}, {}
    for side in (_LEFT, _RIGHT):
        stand_xy[side], stand_yaw[side] = _foothold(route, 0.0, side, hw_stand, 0.0)
    steps: list[_Step] = []
    stride_scale = []
    t_prev_hs = None
    t_roll = (sf - params.heel_rise_fraction) * 2 * t_step0
    for k in range(1, n + 2):
        ts = tsteps[k - 1]
        t_sw = (1.0 - sf) * 2.0 * ts
        if k == 1:
            t_to = t0 + t_roll + 0.15 * t_step0
        else:
            t_to = t_prev_hs + (2.0 * sf - 1.0) * ts
        t_hs = t_to + t_sw
        t_prev_hs = t_hs
        foot = feet[k]
        if k < n:
            xy, yaw = _foothold(route, a[k], foot, hw_walk, params.toe_out_rad)
            prev_a = a[k - 2] if k >= 2 else 0.0
            this_stride = a[k] - prev_a
        elif k == n:
            # the last full step already lands under its hip: the walk ends in quiet standing
            xy, yaw = _foothold(route, a[k], foot, hw_stand, 0.0)
            prev_a = a[k - 2] if k >= 2 else 0.0
            this_stride = a[k] - prev_a
        else:
            xy, yaw = _foothold(route, a[n], foot, hw_stand, 0.0)
            this_stride = a[n] - a[n - 1]
        stride_scale.append(np.clip(this_stride / stride0, 0.3, 1.5))
        steps.append(
            _Step(
                foot=foot,
                a_m=float(a[k] if k <= n else a[n]),
                xy=xy,
                yaw=yaw,
                t_hs=t_hs,
                t_to=t_to,
                heel_strike_rad=params.heel_strike_rad * stride_scale[-1] * shape[k, 0],
                toe_off_rad=0.0,  # filled below: the angle at which this foothold is left
                clearance_m=params.toe_clearance_m * shape[k, 2],
            )
        )
    # toe-off angle of a foothold is set by the stride of the step that leaves it
    for i, st in enumerate(steps):
        nxt = next((s for s in steps[i + 1 :] if s.foot == st.foot), None)
        if nxt is not None:
            idx = steps.index(nxt)
            st.toe_off_rad = params.toe_off_rad * stride_scale[idx] * shape[idx + 1, 1]
    first_toe_off = {}
    for side in (_LEFT, _RIGHT):
        first = next(s for s in steps if s.foot == side)
        idx = steps.index(first)
        first_toe_off[side] = params.toe_off_rad * stride_scale[idx] * shape[idx + 1, 1]
    return _Plan(
        steps=steps,
        a=a,
        lens=lens,
        n=n,
        lead=lead,
        trail=trail,
        t0=t0,
        t_step0=t_step0,
        tsteps=tsteps,
        shape=shape,
        stand_xy=stand_xy,
        stand_yaw=stand_yaw,
        first_toe_off=first_toe_off,
    )


def _pelvis_plan(plan: _Plan, params: GaitParams, t_end_walk: float) -> _PelvisPlan:
    steps = plan.steps
    n = plan.n
    a = plan.a
    t0 = plan.t0
    # progression knots: the pelvis a fraction _PELVIS_AT_DS of the step ahead of the trailing
    # foot in the middle of each double support, at rest at both ends. The speed is constant
    # between knots and then smoothed by a C2 kernel: the progression is monotone, C3, and
    # reaches the route end exactly (the kernel keeps the integral).
    kt, ks = [], []
    for k in range(1, n + 1):
        st = steps[k - 1]
        nxt = steps[k]
        kt.append(0.5 * (st.t_hs + nxt.t_to))
        # the first and last steps are slower (the walker accelerates / brakes): the pelvis
        # is further behind at their heel strike, as in gait initiation and termination
        frac = _PELVIS_AT_DS_FIRST if k == 1 else _PELVIS_AT_DS_LAST if k == n else _PELVIS_AT_DS
        ks.append(a[k - 1] + frac * (a[k] - a[k - 1]))
    w = min(_PROGRESSION_SMOOTH_S, 0.45 * (kt[0] - t0), 0.45 * (t_end_walk - kt[-1]))
    kt = np.asarray([t0 + w, *kt, t_end_walk - w])
    ks = np.asarray([0.0, *ks, a[n]])
    # step phase: integer k in the middle of single support on the foot of step k (k=0: trail)
    ct = []
    for k in range(0, n + 1):
        st = steps[k]  # the swing of step k+1 happens over [st.t_to, st.t_hs]
        ct.append(0.5 * (st.t_to + st.t_hs))
    ct = np.asarray(ct)
    kk = np.arange(ct.size, dtype=float)
    v0 = 1.0 / (ct[1] - ct[0])
    v1 = 1.0 / (ct[-1] - ct[-2])
    ph_spl = make_interp_spline(ct, kk, k=5, bc_type=([(1, v0), (2, 0.0)], [(1, v1), (2, 0.0)]))
    return _PelvisPlan(kt=kt, ks=ks, w=w, ph_spl=ph_spl, ct=ct, v0=v0, v1=v1)
