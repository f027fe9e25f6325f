"""Tests of the walking generator (jaxmocap.sim._gait) and routes (jaxmocap.sim._routes).

The references are independent of the generator's own bookkeeping: foot sliding and segment
lengths are checked through :func:`jaxmocap._kinematics.forward_kinematics` of the generated
orientations, circle geometry by a least-squares circle fit, event order from the contact mask.
"""

from __future__ import annotations

import dataclasses
import math

import jax
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import jaxmocap.sim as sim
from jaxmocap import default_skeleton, forward_kinematics
from jaxmocap.sim import GaitParams, Motion, generate_walk

RATE = 100.0
SK = default_skeleton(1.75)


@pytest.fixture(scope="module")
def straight_walk() -> tuple[Motion, float]:
    L = 6.0
    return generate_walk(
        SK, GaitParams(stand_start_s=1.0, stand_end_s=1.0), sim.straight(L), RATE
    ), L


@pytest.fixture(scope="module")
def circle_walk() -> tuple[Motion, float]:
    r = 1.5
    params = GaitParams(stand_start_s=0.5, stand_end_s=0.5, variability=0.02, seed=3)
    return generate_walk(SK, params, sim.circle(r, direction=-1, heading_rad=0.7), RATE), r


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """(start, stop) index pairs of the True runs of a 1-D mask."""
    d = np.diff(np.concatenate([[0], mask.astype(int), [0]]))
    return list(zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1)))


_FK = jax.jit(forward_kinematics)


def _fk(m: Motion, sk=SK):
    """Joint centres by forward kinematics (jitted; padded so that walks share compiles)."""
    q, p = m.q_world_segment, m.pelvis_pos_m
    n = q.shape[0]
    pad = 2048 * -(-n // 2048) - n
    q = np.concatenate([q, np.broadcast_to(q[-1:], (pad, 7, 4))])
    p = np.concatenate([p, np.broadcast_to(p[-1:], (pad, 3))])
    jc = _FK(sk, q, p)
    return {k: np.asarray(getattr(jc, k))[:n] for k in jc._fields}


def _check_no_sliding(m: Motion, tol_m: float = 1e-3) -> float:
    """Max motion of the sole point in contact (from FK), over every stance piece."""
    fk = _fk(m)
    worst = 0.0
    for side in (0, 1):
        cp = m.foot_contact_point_m[:, side]
        for a, b in _runs(m.contact[:, side]):
            # pieces of constant contact point (heel, then toe after heel rise)
            jumps = np.flatnonzero(np.linalg.norm(np.diff(cp[a:b], axis=0), axis=1) > 1e-9)
            edges = [a, *(a + 1 + jumps), b]
            for p, q in zip(edges[:-1], edges[1:]):
                d_heel = np.linalg.norm(fk["heel"][p:q, side] - cp[p], axis=1)
                d_toe = np.linalg.norm(fk["toe"][p:q, side] - cp[p], axis=1)
                d = d_heel if d_heel[0] <= d_toe[0] else d_toe
                worst = max(worst, float(d.max()))
                assert abs(cp[p, 2]) < 1e-9, "contact point not on the floor"
    assert worst < tol_m, f"foot slides by {worst * 1e3:.3f} mm"
    return worst


# ------------------------------------------------------------------------------------------
# feet, contacts, events
# ------------------------------------------------------------------------------------------


def test_stance_foot_does_not_slide(straight_walk, circle_walk):
    for m, _ in (straight_walk, circle_walk):
        _check_no_sliding(m)


def test_sole_never_below_floor(straight_walk, circle_walk):
    for m, _ in (straight_walk, circle_walk):
        fk = _fk(m)
        assert fk["toe"][..., 2].min() > -1e-6
        assert fk["heel"][..., 2].min() > -1e-6


def test_contacts_and_events_alternate(straight_walk):
    m, _ = straight_walk
    c = m.contact
    assert c.any(axis=1).all(), "a flight phase in walking"
    for side, s in ((0, "l"), (1, "r")):
        hs, to = m.events[f"heel_strike_{s}"], m.events[f"toe_off_{s}"]
        assert hs.size == to.size >= 3
        # toe off k < heel strike k < toe off k+1
        seq = np.column_stack([to, hs]).ravel()
        assert np.all(np.diff(seq) > 0)
        # the mask agrees with the events
        t = m.time_s
        for a, b in _runs(~c[:, side]):
            assert np.min(np.abs(to - t[a])) <= 1.0 / RATE + 1e-9
            assert np.min(np.abs(hs - t[b - 1])) <= 1.0 / RATE + 1e-9
    # double support between a heel strike and the other foot's toe off; feet alternate
    ev = sorted(
        [(t, "hs", s) for s in "lr" for t in m.events[f"heel_strike_{s}"]]
        + [(t, "to", s) for s in "lr" for t in m.events[f"toe_off_{s}"]]
    )
    kinds = [(k, s) for _, k, s in ev]
    for (k1, s1), (k2, s2) in zip(kinds[:-1], kinds[1:]):
        assert k1 != k2, "two toe offs or two heel strikes in a row"
        if k1 == "to":
            assert s1 == s2  # a foot's swing ends with its own heel strike
        else:
            assert s1 != s2  # after a heel strike, the other foot lifts


def test_stance_fraction_normal_speed(straight_walk):
    m, _ = straight_walk
    # documented value: 0.60 at the default parameters (Perry & Burnfield: ~0.6)
    assert np.all(np.abs(m.stance_fraction - 0.60) < 0.01), m.stance_fraction
    p = GaitParams(stance_fraction=0.64, stand_start_s=0.2, stand_end_s=0.2)
    m2 = generate_walk(SK, p, sim.straight(4.0), RATE)
    assert np.all(np.abs(m2.stance_fraction - 0.64) < 0.01)
    # from the contact mask, per full gait cycle of the left foot
    t, c = m.time_s, m.contact[:, 0]
    hs = m.events["heel_strike_l"]
    for a, b in zip(hs[:-1], hs[1:]):
        sel = (t >= a) & (t < b)
        assert abs(c[sel].mean() - 0.60) < 0.03


# ------------------------------------------------------------------------------------------
# routes
# ------------------------------------------------------------------------------------------


def test_straight_walk_length(straight_walk):
    m, L = straight_walk
    stand = m.standing_mask()
    p0 = m.pelvis_pos_m[stand & (m.time_s < 1.0)].mean(0)
    p1 = m.pelvis_pos_m[stand & (m.time_s > 1.0)].mean(0)
    d = float(np.linalg.norm(p1[:2] - p0[:2]))
    assert abs(d - L) < 0.01 * L
    assert abs(p1[2] - p0[2]) < 1e-9


def test_circle_closes_with_radius(circle_walk):
    m, r = circle_walk
    p = m.pelvis_pos_m
    assert np.linalg.norm(p[-1, :2] - p[0, :2]) < 0.02
    dpsi = m.heading_rad[-1] - m.heading_rad[0]
    assert abs(dpsi + 2 * math.pi) < 1e-3  # clockwise
    # algebraic (Kasa) least-squares circle through the walking part of the pelvis path
    walk = ~m.standing_mask()
    x, y = p[walk, 0], p[walk, 1]
    A = np.column_stack([x, y, np.ones_like(x)])
    sol, *_ = np.linalg.lstsq(A, x**2 + y**2, rcond=None)
    cx, cy = sol[0] / 2, sol[1] / 2
    rr = math.sqrt(sol[2] + cx**2 + cy**2)
    assert abs(rr - r) < 0.02 * r
    # the walker turns right: the centre lies to the right of the start heading
    h0 = m.heading_rad[0]
    right = np.array([math.sin(h0), -math.cos(h0)])
    assert np.dot(np.array([cx, cy]) - p[0, :2], right) > 0.9 * r


def test_route_constructors():
    c = sim.circle(2.0, turns=2)
    assert abs(c.length_m - 4 * math.pi * 2) < 1e-9
    assert np.linalg.norm(c.xy_m[-1] - c.xy_m[0]) < 1e-6
    assert abs(c.total_turn_rad - 4 * math.pi) < 1e-9
    # position integration against the analytic circle
    s = c.s_m
    exact = np.column_stack([2 * np.sin(s / 2), 2 - 2 * np.cos(s / 2)])
    assert np.abs(c.xy_m - exact).max() < 1e-9
    sq = sim.waypoints([[0, 0], [4, 0], [4, 4], [0, 4], [0, 0]], corner_radius_m=0.6)
    assert abs(sq.total_turn_rad - 1.5 * math.pi) < 1e-6
    assert np.linalg.norm(sq.xy_m[-1]) < 0.05
    f1, f2 = sim.free(15.0, seed=5), sim.free(15.0, seed=5)
    np.testing.assert_array_equal(f1.xy_m, f2.xy_m)
    assert np.abs(f1.curvature_1_m).max() == pytest.approx(0.4)
    g = sim.free(5.0, lambda s: 0.2 * np.ones_like(s))
    assert g.total_turn_rad == pytest.approx(1.0)
    with pytest.raises(ValueError, match="radius_m"):
        sim.circle(-1.0)
    with pytest.raises(ValueError, match="0.3 m"):
        sim.circle(0.1)
    with pytest.raises(ValueError, match="points_m"):
        sim.waypoints([[0, 0]])


@pytest.mark.parametrize(
    "route",
    [
        sim.waypoints([[0, 0], [3, 0], [3, 3]], corner_radius_m=0.8),
        sim.free(6.0, seed=11, max_curvature_1_m=0.5),
    ],
    ids=["waypoints", "free"],
)
def test_other_routes_no_sliding(route):
    p = GaitParams(stand_start_s=0.3, stand_end_s=0.3, variability=0.03, seed=1)
    m = generate_walk(SK, p, route, RATE)
    _check_no_sliding(m)
    assert np.linalg.norm(m.pelvis_pos_m[-1, :2] - route.xy_m[-1]) < 0.01


# ------------------------------------------------------------------------------------------
# kinematic consistency and joint angles
# ------------------------------------------------------------------------------------------


def test_forward_kinematics_reproduces_feet(straight_walk, circle_walk):
    for m, _ in (straight_walk, circle_walk):
        fk = _fk(m)
        for k in ("hip", "knee", "ankle", "toe", "heel"):
            err = np.abs(fk[k] - m.joint_centres_m[k]).max()
            assert err < 1e-6, (k, err)
        q = m.q_world_segment
        np.testing.assert_allclose(np.linalg.norm(q, axis=-1), 1.0, atol=1e-12)
        thigh = np.linalg.norm(fk["knee"] - fk["hip"], axis=-1)
        np.testing.assert_allclose(
            thigh, np.broadcast_to(np.asarray(SK.thigh_m), thigh.shape), atol=1e-9
        )


def test_no_over_extension_and_normative_angles(straight_walk):
    m, _ = straight_walk
    ja = np.degrees(m.joint_angles_rad)
    walk = ~m.standing_mask()
    knee = ja[:, [1, 4], 0]
    assert knee.min() >= math.degrees(GaitParams().min_knee_flexion_rad) - 1e-6
    hs = m.events["heel_strike_l"]
    t = m.time_s
    # steady strides (skip initiation and termination)
    for a, b in zip(hs[1:-2], hs[2:-1]):
        sel = (t >= a) & (t < b)
        k = ja[sel, 1, 0]
        # Winter 2009 / Perry & Burnfield 2010: peak ~60-65 deg in early swing, near-straight
        # at heel strike, loading-response flexion ~15-20 deg
        assert 55.0 <= k.max() <= 70.0, k.max()
        assert not m.contact[sel, 0][np.argmax(k)], "knee peak not in swing"
        assert k[0] <= 15.0
        assert 12.0 <= k[: k.size // 5].max() <= 25.0
        h = ja[sel, 0, 0]
        assert 35.0 <= h.max() - h.min() <= 50.0, h.max() - h.min()
        # hip extension peaks late in stance, flexion in terminal swing
        assert m.contact[sel, 0][np.argmin(h)] and not m.contact[sel, 0][np.argmax(h)]
        an = ja[sel, 2, 0]
        assert -25.0 <= an.min() <= -5.0 and 5.0 <= an.max() <= 25.0, (an.min(), an.max())
        # plantarflexion peaks around toe off (within 10 % of the cycle)
        to = m.events["toe_off_l"]
        t_min = t[sel][np.argmin(an)]
        assert np.min(np.abs(to - t_min)) < 0.1 * (b - a)
        # frontal and transverse motion small
        assert np.abs(ja[sel, 0, 1]).max() < 12.0
        assert np.abs(ja[sel, 0, 2]).max() < 15.0
    assert np.abs(ja[walk][:, [1, 4], 1:]).max() < 1e-6  # the knee is a hinge


def test_standing_pose(straight_walk):
    m, _ = straight_walk
    stand = m.standing_mask()
    first = stand & (m.time_s < 0.9)
    last = stand & (m.time_s > 2.0)
    for sel in (first, last):
        q = m.q_world_segment[sel]
        assert np.abs(q - q[0]).max() < 1e-12
        p = m.pelvis_pos_m[sel]
        assert np.abs(p - p[0]).max() < 1e-12
        assert np.abs(m.pelvis_vel_m_s[sel]).max() < 1e-9
    # segments vertical within a few degrees, one shared heading
    from jaxmocap.rotations import quat_rotate

    q0 = m.q_world_segment[0]
    z = np.asarray(quat_rotate(q0, np.broadcast_to([0.0, 0.0, 1.0], (7, 3))))
    tilt = np.degrees(np.arccos(np.clip(z[:, 2], -1, 1)))
    assert tilt.max() < 5.0
    x = np.asarray(quat_rotate(q0, np.broadcast_to([1.0, 0.0, 0.0], (7, 3))))
    yaw = np.arctan2(x[:, 1], x[:, 0])
    assert np.ptp(yaw) < 1e-9


def test_derivatives_consistent():
    # at the internal rate itself (1 kHz), where central differences of the samples are accurate
    p = GaitParams(stand_start_s=0.2, stand_end_s=0.2)
    m = generate_walk(SK, p, sim.straight(3.0), sampling_rate_hz=1000.0)
    assert m.internal_rate_hz == 1000.0
    dt = 1.0 / 1000.0
    v_fd = np.gradient(m.pelvis_pos_m, dt, axis=0)
    assert np.abs(v_fd - m.pelvis_vel_m_s)[5:-5].max() < 2e-3
    a_fd = np.gradient(m.pelvis_vel_m_s, dt, axis=0)
    assert np.abs(a_fd - m.pelvis_acc_m_s2)[5:-5].max() < 0.1
    # angular velocity vs. the rotation between consecutive samples
    from scipy.spatial.transform import Rotation

    q = m.q_world_segment
    r0 = Rotation.from_quat(q[:-1].reshape(-1, 4), scalar_first=True)
    r1 = Rotation.from_quat(q[1:].reshape(-1, 4), scalar_first=True)
    w = (r1 * r0.inv()).as_rotvec().reshape(-1, 7, 3) / dt
    w_mid = 0.5 * (m.omega_world_rad_s[1:] + m.omega_world_rad_s[:-1])
    assert np.abs(w - w_mid).max() < 0.02  # O(dt^2) of the midpoint rule at |omega| ~ 10 rad/s
    # plausible magnitudes: C2 curves, no impacts modelled (pelvis ~0.5 g vertically)
    assert np.abs(m.pelvis_acc_m_s2).max() < 10.0
    assert np.abs(m.omega_world_rad_s).max() < 15.0


# ------------------------------------------------------------------------------------------
# determinism, variability, errors
# ------------------------------------------------------------------------------------------


def test_deterministic_and_variable():
    base = GaitParams(stand_start_s=0.2, stand_end_s=0.2, variability=0.04, seed=7)
    r = sim.straight(6.0)
    m1 = generate_walk(SK, base, r, RATE)
    m2 = generate_walk(SK, base, r, RATE)
    np.testing.assert_array_equal(m1.q_world_segment, m2.q_world_segment)
    np.testing.assert_array_equal(m1.pelvis_pos_m, m2.pelvis_pos_m)
    m3 = generate_walk(SK, dataclasses.replace(base, seed=8), r, RATE)
    assert np.abs(m3.pelvis_pos_m[:200] - m1.pelvis_pos_m[:200]).max() > 1e-3

    def stride_stats(m):
        fk = _fk(m)
        hs = m.events["heel_strike_l"]
        idx = np.searchsorted(m.time_s, hs + 0.1)
        x = fk["heel"][idx, 0, 0]
        return np.diff(x), np.diff(hs)

    dl, dt = stride_stats(m1)
    assert np.std(dl[1:-1]) > 0.01 and np.std(dt) > 0.005
    m0 = generate_walk(SK, dataclasses.replace(base, variability=0.0), r, RATE)
    dl0, dt0 = stride_stats(m0)
    assert np.std(dl0[1:-1]) < 1e-9 and np.std(dt0) < 1e-9


def test_speed_and_cadence_parameters():
    p = GaitParams(cadence_steps_min=100.0, speed_m_s=1.0, stand_start_s=0.2, stand_end_s=0.2)
    assert p.resolved_stride_length_m() == pytest.approx(1.2)
    m = generate_walk(SK, p, sim.straight(6.0), RATE)
    hs = m.events["heel_strike_r"]
    assert np.median(np.diff(hs)) == pytest.approx(1.2, rel=1e-6)  # stride time, s
    walk = (m.time_s > m.events["heel_strike_l"][1]) & (m.time_s < m.events["heel_strike_l"][-2])
    v = np.linalg.norm(m.pelvis_vel_m_s[walk, :2], axis=1).mean()
    assert v == pytest.approx(1.0, rel=0.05)


def test_bad_inputs():
    r = sim.straight(5.0)
    with pytest.raises(ValueError, match="cadence_steps_min"):
        generate_walk(SK, GaitParams(cadence_steps_min=-3.0), r)
    with pytest.raises(ValueError, match="stance_fraction"):
        generate_walk(SK, GaitParams(stance_fraction=0.4), r)
    with pytest.raises(ValueError, match="not both"):
        generate_walk(SK, GaitParams(stride_length_m=1.2, speed_m_s=1.0), r)
    with pytest.raises(ValueError, match="shorter than one step"):
        generate_walk(SK, GaitParams(), sim.straight(0.3))
    with pytest.raises(ValueError, match="sampling_rate_hz"):
        generate_walk(SK, GaitParams(), r, sampling_rate_hz=0.0)
    with pytest.raises(ValueError, match="Route"):
        generate_walk(SK, GaitParams(), [[0, 0], [1, 0]])
    with pytest.raises(ValueError, match="out of reach|shorten"):
        generate_walk(SK, GaitParams(stride_length_m=2.4), sim.straight(8.0))


@settings(max_examples=6, deadline=None, derandomize=True)
@given(
    height=st.floats(1.5, 2.0),
    cadence=st.floats(90.0, 125.0),
    stride_ratio=st.floats(1.1, 1.6),
    radius=st.one_of(st.none(), st.floats(1.0, 5.0)),
    seed=st.integers(0, 1000),
)
def test_property_random_walks(height, cadence, stride_ratio, radius, seed):
    """Any walkable request: no sliding, FK-consistent, no over-extension, ends where asked."""
    sk = default_skeleton(height)
    leg = float(np.mean(sk.thigh_m + sk.shank_m + sk.ankle_height_m))
    p = GaitParams(
        cadence_steps_min=cadence,
        stride_length_m=stride_ratio * leg,
        variability=0.03,
        seed=seed,
        stand_start_s=0.3,
        stand_end_s=0.3,
    )
    route = sim.straight(3.0) if radius is None else sim.circle(radius, length_m=3.0)
    m = generate_walk(sk, p, route, RATE)
    fk = _fk(m, sk)
    for k in ("ankle", "toe", "heel"):
        assert np.abs(fk[k] - m.joint_centres_m[k]).max() < 1e-6
    for side in (0, 1):
        cp = m.foot_contact_point_m[:, side]
        c = m.contact[:, side]
        near = np.minimum(
            np.linalg.norm(fk["heel"][:, side] - cp, axis=1),
            np.linalg.norm(fk["toe"][:, side] - cp, axis=1),
        )
        assert near[c].max() < 1e-6  # the reported contact point is a sole point ...
        moves = np.linalg.norm(np.diff(cp, axis=0), axis=1)[c[1:] & c[:-1]]
        assert np.all(
            (moves < 1e-3 / RATE * 100) | (moves > 0.05)
        )  # ... fixed, or a heel->toe switch
    assert np.degrees(m.joint_angles_rad[:, [1, 4], 0]).min() >= 2.8
    assert np.linalg.norm(m.pelvis_pos_m[-1, :2] - route.xy_m[-1]) < 1e-6


def test_initiation_shifts_weight_to_stance_foot(straight_walk):
    """Before the first toe off the pelvis moves only toward the foot that stays (no wrong way)."""
    m, _ = straight_walk
    first = GaitParams().first_foot  # "right" steps first: the weight goes onto the left foot
    to_first = m.events["toe_off_r" if first == "right" else "toe_off_l"][0]
    sel = m.time_s <= to_first
    lateral = m.pelvis_pos_m[sel, 1] - m.pelvis_pos_m[0, 1]  # route along +x: y is leftward
    sign = 1.0 if first == "right" else -1.0
    assert (sign * lateral).min() > -1e-9
    assert (sign * lateral).max() > 0.005


def test_steps_shorten_in_bends():
    p = GaitParams(stand_start_s=0.2, stand_end_s=0.2)
    r = sim.circle(0.8, length_m=4.0)
    n_turn = generate_walk(SK, p, r, RATE).meta["n_steps"]
    n_flat = generate_walk(SK, dataclasses.replace(p, turn_step_shortening=0.0), r, RATE).meta[
        "n_steps"
    ]
    step0 = (
        p.resolved_stride_length_m(float(np.mean(SK.thigh_m + SK.shank_m + SK.ankle_height_m))) / 2
    )
    assert n_flat == round(4.0 / step0) + 1  # + the closing step
    expected = 4.0 * (1 + 0.5 * step0 / 0.8) / step0
    assert abs((n_turn - 1) - expected) <= 0.5 + 1e-9


def test_pelvis_speed_fluctuates_like_a_pendulum(straight_walk):
    m, _ = straight_walk
    t, v = m.time_s, m.pelvis_vel_m_s[:, 0]
    hs = m.events["heel_strike_l"]
    for a, b in zip(hs[1:-2], hs[2:-1]):
        sel = (t >= a) & (t < b)
        vs, both = v[sel], m.contact[sel].all(axis=1)
        rel = (vs.max() - vs.min()) / (2 * vs.mean())
        assert 0.04 <= rel <= 0.15, rel
        assert both[np.argmax(vs)]  # fastest in double support
        assert not both[np.argmin(vs)]  # slowest in single support


def test_sample_gait_params_cohort():
    from jaxmocap.sim import sample_gait_params

    ps = sample_gait_params(4, seed=2)
    assert ps == sample_gait_params(4, seed=2)
    assert len({p.cadence_steps_min for p in ps}) == 4 and len({p.seed for p in ps}) == 4
    r = sim.straight(3.0)
    for p in ps:
        m = generate_walk(SK, dataclasses.replace(p, stand_start_s=0.2, stand_end_s=0.2), r, RATE)
        _check_no_sliding(m)
    with pytest.raises(ValueError, match="n_subjects"):
        sample_gait_params(0)
