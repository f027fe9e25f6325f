"""Kinematic walking generator: footsteps along a route, non-sliding feet, legs by analytic IK.

The generator builds a walk the way a walker does, from the ground up:

1. **Footsteps.** Footholds are planned along the :class:`~jaxmocap.sim._routes.Route` (arc
   length from step lengths, lateral offset ``± step_width/2`` along the route normal, foot yaw
   from the route heading plus toe-out). The walk starts and ends standing with the feet under
   the hips; the first step is a step (half a stride) of the leading foot, the last one brings
   the trailing foot beside the other.
2. **Feet.** Each foot is a rigid body (ankle joint centre, toe tip and heel on the sole, from
   :class:`jaxmocap._skeleton.Skeleton`). In stance it pivots about the heel after heel strike
   (quintic pitch profile from the strike angle to flat, leaving the strike with a finite
   rate), lies flat, then pivots about the toe tip from heel rise to toe off: the point in
   contact does not move. In swing the ankle position and the pitch follow quintic splines
   through three via points (early swing: foot still pointing down, ankle lifted so the toe
   clears; mid swing: lowest sole point ``toe_clearance_m`` above the floor; terminal swing:
   toes up, slowing down), matching position, velocity and acceleration of the stance at toe
   off and heel strike; yaw turns with a quintic smooth step. Every curve is C2.
3. **Pelvis.** Its progression along the route is monotone and C3: the pelvis is a fixed
   fraction of the step ahead of the trailing foot in the middle of each double support
   (less in the first and last steps), at constant speed between those knots, smoothed by a
   C2 kernel, at rest at both ends. Lateral sway is one C2 bump toward each stance foot;
   obliquity, tilt and rotation are harmonics of a smooth step phase, faded in and out by a C3
   envelope. Its **height is not prescribed**: it is the highest smooth curve below the height
   at which either leg would straighten beyond ``min_knee_flexion_rad`` (minus
   ``stance_knee_margin_m``), computed from the planned feet by a running minimum and a
   compact C2 kernel no wider than it — so no leg ever over-extends, the pelvis vaults over
   the stance leg and drops in double support as in a real walk, and quiet standing follows
   the same rule (knees ~6 degrees flexed).
4. **Legs.** Hip joint centres from the pelvis pose, ankles from the feet, knees by two-link
   inverse kinematics (thigh and shank lengths) in the plane through hip and ankle that
   contains the leg's forward direction (mean of pelvis and foot yaw): the knee is a hinge.

Targets (Winter, *Biomechanics and Motor Control of Human Movement*, 4th ed., 2009,
doi:10.1002/9780470549148; Perry & Burnfield, *Gait Analysis*, 2nd ed., 2010): stance ~60 % of
the stride at normal speed (``stance_fraction``), double support ~10 % each, knee flexion peak
~60-65 degrees in early swing, hip flexion/extension range ~40-45 degrees, foot–floor angle
~20 degrees toes up at heel strike, plantarflexion at toe off; pelvis sway ~4 cm, obliquity
and rotation of a few degrees (Saunders, Inman & Eberhart 1953,
doi:10.2106/00004623-195335030-00003). The joint angles are *outputs* of the IK, not
prescribed curves; with the defaults (1.75 m default skeleton, 110 steps/min, 1.39 m stride)
a steady stride gives: knee 9 deg at heel strike, 17 deg loading-response peak, 67 deg swing
peak at 73 % of the cycle; hip +32 / -12 deg; ankle -11 deg at toe off, up to +20 deg
dorsiflexion late in stance (more than the ~10 deg of normative data: the rigid foot pivots
about the toe tip, not the metatarsal heads); pelvis vertical excursion ~1.2 cm (less than
the 2.5-5 cm measured in adults). The tests check these ranges.

The footstep and pelvis plans live in :mod:`._gait_plan`, the parameters in
:mod:`._gait_params`; this module turns the plans into feet, pelvis and legs.

Generation runs in NumPy (float64) once per trial at an internal rate (``internal_rate_hz``,
at least 1 kHz) and is decimated to ``sampling_rate_hz``. Velocities and accelerations in the
returned
:class:`Motion` (``pelvis_vel_m_s``, ``pelvis_acc_m_s2``, ``omega_world_rad_s``,
``alpha_world_rad_s2``) are **fourth-order central finite differences at the internal rate**
of the C2 trajectories, not analytic.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from typing import Any

import numpy as np
from scipy.interpolate import make_interp_spline
from scipy.ndimage import minimum_filter1d

from .._conventions import PLACEMENTS
from .._rotations import _elementary, _hamilton, _shepperd
from .._skeleton import Skeleton, validate_skeleton
from ._gait_params import GaitParams
from ._gait_plan import (
    _HEIGHT_SMOOTH_S,
    _LEFT,
    _RIGHT,
    _SIDE_SIGN,
    _Legs,
    _pelvis_plan,
    _Plan,
    _plan,
)
from ._routes import Route

__all__ = ["Motion", "generate_walk"]

# foot pitch rates at toe off and heel strike, in units of (angle / rocker duration): the foot
# leaves and meets the floor while rotating (no stop), with zero angular acceleration
_TOE_RATE = 1.0
# swing via points (at 1/4, 1/2, 3/4 of the swing time): fraction of the ankle's path covered;
# foot pitch early and at mid swing as fractions of the toe-off angle (the foot keeps pointing
# down after toe off, Winter 2009) and late as a fraction of the heel-strike angle; toe height
# early, and heel height late, in units of the mid-swing clearance (``toe_clearance_m``)
_SWING_VIA_X = (0.22, 0.58, 0.88)
_SWING_PITCH_TO = (0.85, 0.25)
_SWING_LATE_PITCH = 0.6
_SWING_EARLY_TOE = 0.8
_SWING_LATE_HEEL = 1.5
# longest allowed crouch of the pelvis below standing height, fraction of that height
_MAX_LOWERING = 0.12
_HEEL_RATE = 1.5


@dataclasses.dataclass(frozen=True, eq=False)
class Motion:
    """A generated walk (NumPy float64 arrays, ENU world frame, metres, radians, seconds).

    Attributes:
        time_s: ``(T,)`` sample times from 0 at ``sampling_rate_hz``.
        pelvis_pos_m: ``(T, 3)`` pelvis origin (midpoint of the hip joint centres), world.
        q_world_segment: ``(T, 7, 4)`` segment orientations ``(w, x, y, z)`` in ``PLACEMENTS``
            order; segment frames x forward, y left, z up (towards proximal); continuous in
            sign over time (not canonicalised).
        contact: ``(T, 2)`` bool ``[left, right]``, True when the foot is on the floor.
        events: ``heel_strike_l, heel_strike_r, toe_off_l, toe_off_r`` → ``(n,)`` times in s
            (the quiet-standing start is not a heel strike).
        joint_angles_rad: ``(T, 6, 3)`` clinical angles (flexion, adduction, rotation) in
            ``JOINTS`` order from :func:`jaxmocap._kinematics.joint_angles`.
        heading_rad: ``(T,)`` pelvis heading (route heading, without the pelvis rotation
            oscillation), CCW from east, unwrapped.
        foot_contact_point_m: ``(T, 2, 3)`` the sole point that carries the foot — the heel from
            heel strike to heel rise, the toe tip from heel rise to toe off (fixed in the world
            while in contact); in swing, the lower of heel and toe tip.
        joint_centres_m: ``hip, knee, ankle, toe, heel`` → ``(T, 2, 3)`` world positions.
        pelvis_vel_m_s, pelvis_acc_m_s2: ``(T, 3)`` pelvis origin velocity and acceleration.
        omega_world_rad_s, alpha_world_rad_s2: ``(T, 7, 3)`` segment angular velocity and
            acceleration in the world frame.
        sampling_rate_hz, internal_rate_hz: output and generation rates; derivatives are 4th-order
            central differences at ``internal_rate_hz``.
        stance_fraction: ``(2,)`` measured mean stance fraction of full strides per foot.
        meta: JSON-ready description (params, route, footholds count).
    """

    time_s: np.ndarray
    pelvis_pos_m: np.ndarray
    q_world_segment: np.ndarray
    contact: np.ndarray
    events: dict[str, np.ndarray]
    joint_angles_rad: np.ndarray
    heading_rad: np.ndarray
    foot_contact_point_m: np.ndarray
    joint_centres_m: dict[str, np.ndarray]
    pelvis_vel_m_s: np.ndarray
    pelvis_acc_m_s2: np.ndarray
    omega_world_rad_s: np.ndarray
    alpha_world_rad_s2: np.ndarray
    sampling_rate_hz: float
    internal_rate_hz: float
    stance_fraction: np.ndarray
    meta: dict[str, Any]

    @property
    def n_samples(self) -> int:
        return int(self.time_s.shape[0])

    def standing_mask(self) -> np.ndarray:
        """``(T,)`` True in the quiet standing at the start and end (pose constant)."""
        t = self.time_s
        return (t <= self.meta["walk_start_s"] + 1e-9) | (t >= self.meta["walk_end_s"] - 1e-9)


# --------------------------------------------------------------------------------------------
# small helpers
# --------------------------------------------------------------------------------------------


def _smooth7(x):
    """C3 step: 0 for x <= 0, 1 for x >= 1 (septic smootherstep)."""
    x = np.clip(x, 0.0, 1.0)
    return x**4 * (35.0 - 84.0 * x + 70.0 * x**2 - 20.0 * x**3)


def _rocker_out(u):
    """Toe rocker profile: 0 -> 1 on [0, 1], starting at rest, ending at rate _TOE_RATE."""
    h4 = -4 * u**3 + 7 * u**4 - 3 * u**5
    h5 = 10 * u**3 - 15 * u**4 + 6 * u**5
    return h5 + _TOE_RATE * h4


def _rocker_in(u):
    """Heel rocker profile: 0 -> 1 on [0, 1], starting at rate _HEEL_RATE, ending at rest."""
    h1 = u - 6 * u**3 + 8 * u**4 - 3 * u**5
    h5 = 10 * u**3 - 15 * u**4 + 6 * u**5
    return h5 + _HEEL_RATE * h1


def _smooth5(x):
    x = np.clip(x, 0.0, 1.0)
    return x**3 * (10.0 - 15.0 * x + 6.0 * x**2)


def _rot_x(angle):
    return _elementary(angle, 0, np)


def _rot_y(angle):
    return _elementary(angle, 1, np)


def _rot_z(angle):
    return _elementary(angle, 2, np)


def _quat_mul_np(p, q):
    return _hamilton(p, q, np)


def _pivot_state(pivot_w, psi, r_foot, th, dth, ddth):
    """Ankle position, velocity, acceleration for a foot pitching by th about a fixed pivot.

    ``ankle = pivot + Rz(psi) Ry(th) r_foot`` with ``r_foot`` the pivot→ankle vector in the foot
    frame; psi constant.
    """
    c, s = math.cos(th), math.sin(th)
    Rz = _rot_z(np.asarray(psi))
    r = np.asarray(r_foot)
    Ry = np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
    dRy = np.array([[-s, 0, c], [0, 0, 0], [-c, 0, -s]])
    ddRy = np.array([[-c, 0, -s], [0, 0, 0], [s, 0, -c]])
    p = pivot_w + Rz @ Ry @ r
    v = Rz @ (dRy @ r) * dth
    a = Rz @ (ddRy @ r) * dth**2 + Rz @ (dRy @ r) * ddth
    return p, v, a


def _central_diff(x, h, order):
    """4th-order central difference along axis 0 (edges: the signal is constant there)."""
    xp = np.concatenate([x[:1], x[:1], x, x[-1:], x[-1:]], axis=0)
    m2, m1, p1, p2 = xp[:-4], xp[1:-3], xp[3:-1], xp[4:]
    c = xp[2:-2]
    if order == 1:
        return (m2 - 8 * m1 + 8 * p1 - p2) / (12 * h)
    return (-m2 + 16 * m1 - 30 * c + 16 * p1 - p2) / (12 * h * h)


# --------------------------------------------------------------------------------------------
# plan
# --------------------------------------------------------------------------------------------


# --------------------------------------------------------------------------------------------
# feet
# --------------------------------------------------------------------------------------------


def _foot_track(t: np.ndarray, side: int, plan: _Plan, skel: _Legs, params: GaitParams):
    """Ankle position (T,3), pitch (T,), yaw (T,), contact (T,), contact point (T,3), events."""
    T = t.shape[0]
    h = skel.ankle_height[side]
    lf = skel.foot[side]
    lh = skel.heel[side]
    r_heel = np.array([lh, 0.0, h])  # heel -> ankle, foot frame
    r_toe = np.array([-lf, 0.0, h])  # toe -> ankle
    tstride = 2.0 * plan.t_step0
    t_hr = params.foot_flat_fraction * tstride
    t_roll = (params.stance_fraction - params.heel_rise_fraction) * tstride

    ankle = np.zeros((T, 3))
    pitch = np.zeros(T)
    yaw = np.zeros(T)
    contact = np.zeros(T, bool)
    cpoint = np.zeros((T, 3))
    mine = [s for s in plan.steps if s.foot == side]

    # stances: start/end times, foothold, yaw, heel-strike pitch (0: none), toe-off pitch (0: stays)
    stances = []
    xy0, yaw0 = plan.stand_xy[side], plan.stand_yaw[side]
    stances.append(
        dict(
            t0=-np.inf,
            t1=mine[0].t_to,
            xy=xy0,
            yaw=yaw0,
            th_hs=0.0,
            th_to=plan.first_toe_off[side],
        )
    )
    for i, s in enumerate(mine):
        t1 = mine[i + 1].t_to if i + 1 < len(mine) else np.inf
        th_to = s.toe_off_rad if i + 1 < len(mine) else 0.0
        stances.append(
            dict(t0=s.t_hs, t1=t1, xy=s.xy, yaw=s.yaw, th_hs=-s.heel_strike_rad, th_to=th_to)
        )

    def pose_pts(xy, yw):
        Rz = _rot_z(np.asarray(yw))
        heel = np.array([xy[0], xy[1], 0.0]) + Rz @ np.array([-lh, 0.0, 0.0])
        toe = np.array([xy[0], xy[1], 0.0]) + Rz @ np.array([lf, 0.0, 0.0])
        return heel, toe

    for st in stances:
        heel_w, toe_w = pose_pts(st["xy"], st["yaw"])
        st["heel_w"], st["toe_w"] = heel_w, toe_w
        m = (t >= st["t0"]) & (t < st["t1"])
        tt = t[m]
        th = np.zeros(tt.shape)
        piv = np.tile(heel_w, (tt.size, 1))
        rr = np.tile(r_heel, (tt.size, 1))
        if st["th_hs"] != 0.0 and np.isfinite(st["t0"]):
            u = np.clip((tt - st["t0"]) / t_hr, 0.0, 1.0)
            th = th + st["th_hs"] * (1.0 - _rocker_in(u))
        if st["th_to"] != 0.0 and np.isfinite(st["t1"]):
            t_hr_start = st["t1"] - t_roll
            u = np.clip((tt - t_hr_start) / t_roll, 0.0, 1.0)
            th = th + st["th_to"] * _rocker_out(u)
            on_toe = tt >= t_hr_start
            piv[on_toe] = toe_w
            rr[on_toe] = r_toe
        Rz = _rot_z(np.full(tt.shape, st["yaw"]))
        Ry = _rot_y(th)
        ankle[m] = piv + np.einsum("tij,tjk,tk->ti", Rz, Ry, rr)
        pitch[m] = th
        yaw[m] = st["yaw"]
        contact[m] = True
        cpoint[m] = piv

    # swings between consecutive stances
    events_hs, events_to = [], []
    for i in range(len(stances) - 1):
        a_st, b_st = stances[i], stances[i + 1]
        t_to, t_hs = a_st["t1"], b_st["t0"]
        events_to.append(t_to)
        events_hs.append(t_hs)
        w_to = _TOE_RATE * a_st["th_to"] / t_roll
        al_to = 0.0
        p0, v0, a0 = _pivot_state(a_st["toe_w"], a_st["yaw"], r_toe, a_st["th_to"], w_to, al_to)
        th1 = b_st["th_hs"]
        w_hs = -_HEEL_RATE * th1 / t_hr
        al_hs = 0.0
        p1, v1, a1 = _pivot_state(b_st["heel_w"], b_st["yaw"], r_heel, th1, w_hs, al_hs)
        m = (t >= t_to) & (t < t_hs)
        dur = t_hs - t_to
        u = (t[m] - t_to) / dur
        clear = mine[i].clearance_m if i < len(mine) else params.toe_clearance_m
        # via points at a quarter, half and three quarters of the swing (after the ankle paths
        # of normative walking, Winter 2009 ch. 1/4): early swing the ankle is lifted high
        # behind (knee flexing), at mid swing the foot is level with its sole ``clear`` above
        # the floor, in terminal swing it slows down, toes up. A quintic spline through them
        # with the stance's velocity and acceleration at both ends is C2 at toe off and heel
        # strike (and C4 in between).
        uk = np.array([0.0, 0.25, 0.5, 0.75, 1.0])
        frac = np.array([0.0, *_SWING_VIA_X, 1.0])
        pk = p0[None, :] + frac[:, None] * (p1 - p0)[None, :]
        th_to = a_st["th_to"]
        thk = np.array([th_to, *(f * th_to for f in _SWING_PITCH_TO), _SWING_LATE_PITCH * th1, th1])

        def sole_to_ankle(theta, point):  # height of the ankle above a sole point at pitch theta
            return h * math.cos(theta) + (lf if point == "toe" else -lh) * math.sin(theta)

        pk[1, 2] = max(_SWING_EARLY_TOE * clear + sole_to_ankle(thk[1], "toe"), p0[2])
        pk[2, 2] = clear + max(sole_to_ankle(thk[2], "toe"), sole_to_ankle(thk[2], "heel"))
        pk[3, 2] = _SWING_LATE_HEEL * clear + sole_to_ankle(thk[3], "heel")
        bc = (
            [(1, v0 * dur), (2, a0 * dur * dur)],
            [(1, v1 * dur), (2, a1 * dur * dur)],
        )
        pos = make_interp_spline(uk, pk, k=5, bc_type=bc)(u)
        bct = ([(1, w_to * dur), (2, al_to * dur * dur)], [(1, w_hs * dur), (2, al_hs * dur * dur)])
        th = make_interp_spline(uk, thk, k=5, bc_type=bct)(u)
        dyaw = math.remainder(b_st["yaw"] - a_st["yaw"], 2 * math.pi)
        ankle[m] = pos
        pitch[m] = th
        yaw[m] = a_st["yaw"] + dyaw * _smooth5(u)
        contact[m] = False
    # contact point in swing: the lower of heel and toe
    Rf = np.einsum("tij,tjk->tik", _rot_z(yaw), _rot_y(pitch))
    heel_pts = ankle + np.einsum("tij,j->ti", Rf, np.array([-lh, 0.0, -h]))
    toe_pts = ankle + np.einsum("tij,j->ti", Rf, np.array([lf, 0.0, -h]))
    sw = ~contact
    lower_heel = heel_pts[:, 2] <= toe_pts[:, 2]
    cpoint[sw & lower_heel] = heel_pts[sw & lower_heel]
    cpoint[sw & ~lower_heel] = toe_pts[sw & ~lower_heel]
    return dict(
        ankle=ankle,
        pitch=pitch,
        yaw=yaw,
        contact=contact,
        cpoint=cpoint,
        R=Rf,
        heel=heel_pts,
        toe=toe_pts,
        hs=np.asarray(events_hs),
        to=np.asarray(events_to),
        stances=stances,
    )


# --------------------------------------------------------------------------------------------
# pelvis and legs
# --------------------------------------------------------------------------------------------


def _progression(t, pp, length_m, sampling_rate_hz):
    """Arc length of the pelvis along the route at times ``t`` (grid at ``sampling_rate_hz``)."""
    kt, ks = pp.kt, pp.ks
    speed = np.diff(ks) / np.diff(kt)
    idx = np.searchsorted(kt, t, side="right") - 1
    inside = (idx >= 0) & (idx < speed.size)
    v = np.where(inside, speed[np.clip(idx, 0, speed.size - 1)], 0.0)
    w = max(1, int(round(pp.w * sampling_rate_hz)))
    ker = (1.0 - (np.arange(-w, w + 1) / (w + 1.0)) ** 2) ** 3
    v = np.convolve(v, ker / ker.sum(), mode="same")
    s = np.concatenate([[0.0], np.cumsum(0.5 * (v[1:] + v[:-1]))]) / sampling_rate_hz
    return s * (length_m / s[-1])


def _sway(t, ct, t_start, t_end, sgn0, gains):
    """Lateral sway in units of its amplitude: one C2 bump toward each stance foot.

    Bump ``k`` (sign of the foot of step ``k``, alternating from ``sgn0``) peaks at ``ct[k]``
    (mid single support) and falls to zero at the neighbouring centres (at ``t_start`` and
    ``t_end`` for the first and last), shaped ``1 - smoothstep5``: so the sway starts from the
    standing pose toward the first stance foot and never the wrong way.
    """
    out = np.zeros_like(t)
    edges = np.concatenate([[t_start], ct, [t_end]])
    for k in range(ct.size):
        left, c, right = edges[k], edges[k + 1], edges[k + 2]
        x = np.where(t < c, (c - t) / (c - left), (t - c) / (right - c))
        out += gains[k] * sgn0 * (-1.0) ** k * (1.0 - _smooth5(x))
    return out


def _phase(t, pp):
    ct, v0, v1 = pp.ct, pp.v0, pp.v1
    ph = pp.ph_spl(np.clip(t, ct[0], ct[-1]))
    ph = np.where(t < ct[0], (t - ct[0]) * v0, ph)
    ph = np.where(t > ct[-1], ct.size - 1 + (t - ct[-1]) * v1, ph)
    return ph


def _knee_ik(hip, ankle, fwd, l1, l2):
    """Knee position for a two-link leg in the plane of (ankle - hip) and ``fwd``."""
    d_vec = ankle - hip
    d = np.linalg.norm(d_vec, axis=-1)
    u = d_vec / d[:, None]
    a = (l1**2 - l2**2 + d**2) / (2.0 * d)
    b = np.sqrt(np.maximum(l1**2 - a**2, 0.0))
    v = fwd - np.sum(fwd * u, axis=-1, keepdims=True) * u
    v = v / np.linalg.norm(v, axis=-1, keepdims=True)
    return hip + a[:, None] * u + b[:, None] * v, d


def _frame_from_z_fwd(z_axis, fwd):
    """Rotation (T,3,3) with columns x, y, z: z given, x = fwd made orthogonal to z."""
    z = z_axis / np.linalg.norm(z_axis, axis=-1, keepdims=True)
    x = fwd - np.sum(fwd * z, axis=-1, keepdims=True) * z
    x = x / np.linalg.norm(x, axis=-1, keepdims=True)
    y = np.cross(z, x)
    return np.stack([x, y, z], axis=-1)


def _quat_continuous(R):
    q = _shepperd(R, np)  # Shepperd's method, the largest-pivot component positive
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    # make the sign continuous in time (the simulator differentiates it)
    d = np.sum(q[1:] * q[:-1], axis=-1)
    flips = np.cumprod(np.where(d < 0, -1.0, 1.0), axis=0)
    q[1:] = q[1:] * flips[..., None]
    return q


@functools.cache
def _joint_angles_jit():
    import jax

    from .._kinematics import joint_angles

    return jax.jit(joint_angles)


_ANGLE_CHUNK = 8192


def _joint_angles(q):
    """Clinical angles by :func:`jaxmocap._kinematics.joint_angles`, jitted once for a fixed
    chunk of samples and applied chunk by chunk, so that walks of any length share one compile
    (padding to the walk's own length recompiled for every new length of a cohort)."""
    n = q.shape[0]
    fn = _joint_angles_jit()
    out = []
    for i in range(0, n, _ANGLE_CHUNK):
        part = q[i : i + _ANGLE_CHUNK]
        m = part.shape[0]
        if m < _ANGLE_CHUNK:
            pad = np.broadcast_to(part[-1:], (_ANGLE_CHUNK - m,) + part.shape[1:])
            part = np.concatenate([part, pad], axis=0)
        out.append(np.asarray(fn(part), dtype=np.float64)[:m])
    return np.concatenate(out, axis=0)


def generate_walk(
    skeleton: Skeleton,
    params: GaitParams | None,
    route: Route,
    sampling_rate_hz: float = 100.0,
    *,
    internal_rate_hz: float = 1000.0,
) -> Motion:
    """Generate a walk of ``skeleton`` along ``route`` (kinematics, no dynamics).

    Args:
        skeleton: an unbatched :class:`jaxmocap._skeleton.Skeleton` (lengths in metres).
        params: :class:`GaitParams` (``None``: the defaults).
        route: :class:`jaxmocap.sim._routes.Route` (the pelvis path on the floor).
        sampling_rate_hz: output rate, Hz.
        internal_rate_hz: minimum generation rate (rounded up to a multiple of
            ``sampling_rate_hz``);
            derivatives are computed at this rate.

    Returns:
        :class:`Motion`. The walk starts at ``time_s = 0`` with ``params.stand_start_s`` of
        quiet standing at the route start (facing the route heading, feet under the hips) and
        ends with ``params.stand_end_s`` standing at the route end.

    Raises:
        ValueError: bad parameters, an unbatched-skeleton violation, a route too short for two
            steps, or a plan the legs cannot reach (naming the step and time).
    """
    params = GaitParams() if params is None else params
    if not isinstance(params, GaitParams):
        raise ValueError(f"generate_walk: params must be GaitParams, got {type(params).__name__}")
    params.validate()
    if not isinstance(route, Route):
        raise ValueError(f"generate_walk: route must be a Route, got {type(route).__name__}")
    validate_skeleton(skeleton)
    if np.ndim(skeleton.hip_width_m) != 0:
        raise ValueError("generate_walk: expected an unbatched skeleton")
    rate = float(sampling_rate_hz)
    if not math.isfinite(rate) or rate <= 0:
        raise ValueError(
            f"generate_walk: sampling_rate_hz must be positive, got {sampling_rate_hz!r}"
        )
    mult = max(1, int(math.ceil(float(internal_rate_hz) / rate - 1e-9)))
    fs = rate * mult
    thigh = np.asarray(skeleton.thigh_m, np.float64)
    shank = np.asarray(skeleton.shank_m, np.float64)
    ankle_height = np.asarray(skeleton.ankle_height_m, np.float64)
    skel = _Legs(
        thigh=thigh,
        shank=shank,
        foot=np.asarray(skeleton.foot_m, np.float64),
        heel=np.asarray(skeleton.heel_m, np.float64),
        ankle_height=ankle_height,
        hip_width=float(np.asarray(skeleton.hip_width_m)),
        leg=float(np.mean(thigh + shank + ankle_height)),
    )
    stride0 = params.resolved_stride_length_m(skel.leg)
    if route.length_m < 0.5 * stride0:
        raise ValueError(
            f"generate_walk: route of {route.length_m:.3f} m is shorter than one step "
            f"({0.5 * stride0:.3f} m)"
        )
    plan = _plan(skel, params, route)
    steps = plan.steps
    t_settle = 0.6 * plan.t_step0
    t_end_motion = steps[-1].t_hs + t_settle
    t_end_walk = t_end_motion + 2.0 * _HEIGHT_SMOOTH_S
    t_total = t_end_walk + float(params.stand_end_s)
    n_out = int(math.floor(t_total * rate + 1e-9)) + 1
    t = np.arange((n_out - 1) * mult + 1) / fs

    feet = [_foot_track(t, side, plan, skel, params) for side in (_LEFT, _RIGHT)]
    pp = _pelvis_plan(plan, params, t_end_motion)
    t0 = plan.t0
    s_p = _progression(t, pp, route.length_m, fs)
    if np.any(np.diff(s_p) < -1e-6):
        i = int(np.argmax(np.diff(s_p) < -1e-6))
        raise ValueError(f"generate_walk: pelvis progression goes backwards at t={t[i]:.3f} s")
    ph = _phase(t, pp)
    ct = pp.ct
    # envelope of the pelvis oscillations: it opens where the sway toward the first stance foot
    # starts (phase -1/2, so the pelvis never sways the wrong way first) and closes likewise
    t_a = max(t0, ct[0] - 0.5 / pp.v0)
    t_b = min(t_end_motion, ct[-1] + 0.5 / pp.v1)
    env = _smooth7((t - t_a) / (ct[0] - t_a)) * _smooth7((t_b - t) / (t_b - ct[-1]))
    sgn0 = _SIDE_SIGN[plan.trail]  # the stance side at phase 0
    # forward speed dips in mid single support and peaks in double support (inverted
    # pendulum): +-pelvis_speed_fluctuation of the mean, as a position oscillation
    step_len = plan.lens.mean()
    s_p = s_p - params.pelvis_speed_fluctuation * step_len / (2 * np.pi) * env * np.sin(
        2 * np.pi * ph
    )
    xy_r, heading = route.at(s_p)
    normal = np.stack([-np.sin(heading), np.cos(heading)], -1)
    lateral = params.pelvis_lateral_m * _sway(t, ct, t0, t_end_motion, sgn0, plan.shape[:, 3])
    pel_xy = xy_r + lateral[:, None] * normal
    roll = params.pelvis_obliquity_rad * env * sgn0 * np.cos(np.pi * (ph + 0.2))
    pitch = params.pelvis_tilt_rad * env * np.cos(2 * np.pi * (ph + 0.25))
    yaw = heading + params.pelvis_rotation_rad * env * sgn0 * np.sin(np.pi * ph)
    R_p = np.einsum("tij,tjk,tkl->til", _rot_z(yaw), _rot_y(pitch), _rot_x(roll))

    l1, l2 = skel.thigh, skel.shank

    def reach(kappa):
        return np.sqrt(l1**2 + l2**2 + 2 * l1 * l2 * np.cos(kappa))

    r_max = reach(params.min_knee_flexion_rad)
    hip_off = np.stack(
        [
            np.einsum("tij,j->ti", R_p, np.array([0.0, _SIDE_SIGN[s] * skel.hip_width / 2, 0.0]))
            for s in (0, 1)
        ],
        1,
    )  # (T,2,3)
    z_bound = np.full(t.shape, np.inf)
    for s in (0, 1):
        dh = np.linalg.norm(pel_xy + hip_off[:, s, :2] - feet[s]["ankle"][:, :2], axis=-1)
        if np.any(dh >= r_max[s]):
            i = int(np.argmax(dh >= r_max[s]))
            raise ValueError(
                f"generate_walk: the {'left' if s == 0 else 'right'} foot is out of reach of the "
                f"hip at t={t[i]:.3f} s (horizontal {dh[i]:.3f} m >= leg {r_max[s]:.3f} m); "
                "shorten the stride"
            )
        zb = feet[s]["ankle"][:, 2] - hip_off[:, s, 2] + np.sqrt(r_max[s] ** 2 - dh**2)
        z_bound = np.minimum(z_bound, zb)
    # walking height: the highest smooth curve below both legs' reach. Erosion (running minimum
    # over +-w) followed by a kernel of support w stays below the bound everywhere, because each
    # smoothed value averages minima that are each <= the bound at the centre sample.
    w = max(1, int(round(_HEIGHT_SMOOTH_S * fs)))
    z_er = minimum_filter1d(z_bound - params.stance_knee_margin_m, size=2 * w + 1, mode="nearest")
    ker = (1.0 - (np.arange(-w, w + 1) / (w + 1.0)) ** 2) ** 3
    ker /= ker.sum()
    z_walk = np.convolve(np.pad(z_er, w, mode="edge"), ker, mode="valid")
    # the same rule holds in quiet standing (legs at ``min_knee_flexion_rad`` + margin), so
    # standing, walking and the transitions are one C2 curve, with no blending to go wrong
    pel_z = z_walk
    z_stand = float(pel_z[0])
    lower = float(z_stand - np.min(pel_z))
    if lower > _MAX_LOWERING * z_stand:
        i = int(np.argmin(pel_z))
        raise ValueError(
            f"generate_walk: the stride ({stride0:.2f} m) is too long "
            f"for this skeleton: the pelvis would have to crouch {lower:.3f} m below standing "
            f"height at t={t[i]:.3f} s; shorten the stride or use a taller skeleton"
        )
    pelvis = np.column_stack([pel_xy, pel_z])

    # legs
    R_seg = np.zeros((t.size, 7, 3, 3))
    R_seg[:, 0] = R_p
    hips, knees = np.zeros((t.size, 2, 3)), np.zeros((t.size, 2, 3))
    for s in (0, 1):
        hip = pelvis + hip_off[:, s]
        ank = feet[s]["ankle"]
        f_yaw = 0.5 * (
            yaw
            + np.unwrap(feet[s]["yaw"])
            + 2 * np.pi * np.round((yaw - np.unwrap(feet[s]["yaw"])) / (2 * np.pi))
        )
        fwd = np.stack([np.cos(f_yaw), np.sin(f_yaw), np.zeros_like(f_yaw)], -1)
        knee, d = _knee_ik(hip, ank, fwd, l1[s], l2[s])
        R_th = _frame_from_z_fwd(hip - knee, fwd)
        R_sh = _frame_from_z_fwd(knee - ank, fwd)
        base = 1 + 3 * s
        R_seg[:, base] = R_th
        R_seg[:, base + 1] = R_sh
        R_seg[:, base + 2] = feet[s]["R"]
        hips[:, s], knees[:, s] = hip, knee
    q = _quat_continuous(R_seg)

    # derivatives at the internal rate
    h = 1.0 / fs
    vel = _central_diff(pelvis, h, 1)
    acc = _central_diff(pelvis, h, 2)
    dq = _central_diff(q, h, 1)
    ddq = _central_diff(q, h, 2)
    qc = q * np.array([1.0, -1.0, -1.0, -1.0])
    omega = 2.0 * _quat_mul_np(dq, qc)[..., 1:]
    # d/dt (2 dq q*) = 2 (ddq q* + dq dq*)
    alpha = (
        2.0
        * (_quat_mul_np(ddq, qc) + _quat_mul_np(dq, dq * np.array([1.0, -1.0, -1.0, -1.0])))[
            ..., 1:
        ]
    )

    sel = slice(None, None, mult)
    t_out = t[sel]
    q_out = q[sel]
    contact = np.stack([feet[0]["contact"], feet[1]["contact"]], -1)[sel]
    events = {
        "heel_strike_l": feet[0]["hs"],
        "heel_strike_r": feet[1]["hs"],
        "toe_off_l": feet[0]["to"],
        "toe_off_r": feet[1]["to"],
    }
    sfr = []
    for s in (0, 1):
        hs, to = feet[s]["hs"], feet[s]["to"]
        # full strides: heel strike k -> toe off k+1 -> heel strike k+1
        if hs.size >= 2:
            st = (to[1:] - hs[:-1]) / np.diff(hs)
            inner = st[1:-1] if st.size > 2 else st
            sfr.append(float(np.mean(inner)))
        else:
            sfr.append(float("nan"))
    joint_centres = {
        "hip": hips[sel],
        "knee": knees[sel],
        "ankle": np.stack([feet[0]["ankle"], feet[1]["ankle"]], 1)[sel],
        "toe": np.stack([feet[0]["toe"], feet[1]["toe"]], 1)[sel],
        "heel": np.stack([feet[0]["heel"], feet[1]["heel"]], 1)[sel],
    }
    meta = {
        "generator": "jaxmocap.sim.generate_walk",
        "params": dataclasses.asdict(params),
        "route": route.to_meta(),
        "n_steps": len(steps),
        "walk_start_s": float(params.stand_start_s),
        "walk_end_s": t_end_walk,
        "pelvis_lowering_m": lower,
        "standing_pelvis_height_m": z_stand,
        "placements": list(PLACEMENTS),
    }
    return Motion(
        time_s=t_out,
        pelvis_pos_m=pelvis[sel],
        q_world_segment=q_out,
        contact=contact,
        events=events,
        joint_angles_rad=_joint_angles(q_out),
        heading_rad=heading[sel],
        foot_contact_point_m=np.stack([feet[0]["cpoint"], feet[1]["cpoint"]], 1)[sel],
        joint_centres_m=joint_centres,
        pelvis_vel_m_s=vel[sel],
        pelvis_acc_m_s2=acc[sel],
        omega_world_rad_s=omega[sel],
        alpha_world_rad_s2=alpha[sel],
        sampling_rate_hz=rate,
        internal_rate_hz=fs,
        stance_fraction=np.asarray(sfr),
        meta=meta,
    )
