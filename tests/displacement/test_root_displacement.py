"""Root displacement: the paper's method (and its sign defect), the signed version, and the
stance-foot-anchored forward kinematics, on walks with known paths."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxmocap as jm
from jaxmocap import default_skeleton, forward_kinematics
from jaxmocap.displacement import (
    apply_knee_zero,
    chain_support,
    fit_knee_zero,
    fk_displacement,
    paper_displacement,
    signed_displacement,
    support_side,
)
from jaxmocap.orientation import heading_of


def compass_walk(n_steps=6, amp_deg=20.0, rate=100.0, step_s=0.6, heading=0.0, sk=None):
    """Stiff-legged walker, feet flat: the stance leg pivots from +amp (foot ahead) to -amp,
    the swing leg the reverse; at each handover both feet touch. Exact pelvis path."""
    sk = default_skeleton(1.75) if sk is None else sk
    n = int(round(n_steps * step_s * rate))
    t = np.arange(n) / rate
    k = np.minimum((t // step_s).astype(int), n_steps - 1)
    u = (t - k * step_s) / step_s
    a = np.deg2rad(amp_deg)
    theta_st = a * np.cos(np.pi * u)  # +a -> -a
    theta_sw = -theta_st
    left_stance = k % 2 == 0
    th_l = np.where(left_stance, theta_st, theta_sw)
    th_r = np.where(left_stance, theta_sw, theta_st)

    def leg_q(th):  # leg vector forward-down for th > 0, about the heading-rotated y axis
        q_pitch = np.stack([np.cos(-th / 2), 0 * th, np.sin(-th / 2), 0 * th], -1)
        return q_pitch

    qz = np.array([np.cos(heading / 2), 0, 0, np.sin(heading / 2)])
    ql, qr = leg_q(th_l), leg_q(th_r)
    ident = np.tile(np.array([1.0, 0, 0, 0]), (n, 1))
    segs = np.stack([ident, ql, ql, ident, qr, qr, ident], axis=1)  # feet flat
    q = np.asarray(jm.rotations.quat_mul(np.broadcast_to(qz, segs.shape), segs))
    leg = float(sk.thigh_m[0] + sk.shank_m[0])
    # pelvis travels 2 L sin(a) per step, horizontally L sin(a) - L sin(theta_st) in a step
    prog = k * 2 * leg * np.sin(a) + leg * (np.sin(a) - np.sin(theta_st))
    pelvis = np.stack(
        [
            prog * np.cos(heading),
            prog * np.sin(heading),
            leg * np.cos(theta_st) + float(sk.ankle_height_m[0]),
        ],
        -1,
    )
    stance = np.stack([left_stance, ~left_stance], -1)
    # at every handover sample both feet touch
    hand = np.flatnonzero(np.diff(k)) + 1
    stance[hand] = True
    return sk, q, stance, pelvis


def test_fk_anchoring_is_exact_on_noise_free_walk():
    sk, q, stance, pelvis = compass_walk(heading=0.7)
    out = fk_displacement(sk, q, stance, contact_softness_m=1e-4)
    p = np.asarray(out.pelvis_m)
    truth = pelvis - pelvis[0] + np.array([0, 0, pelvis[0, 2]])
    np.testing.assert_allclose(p, truth, atol=1e-6)
    # the stance foot does not move: FK from the estimated pelvis
    fk = forward_kinematics(sk, q, p)
    ankle_l = np.asarray(fk.ankle)[:, 0]
    st = stance[:, 0] & ~stance[:, 1]
    seg = np.flatnonzero(st)[:40]
    assert np.ptp(ankle_l[seg], axis=0).max() < 1e-9


def test_paper_printed_loses_the_sign_and_signed_method_does_not():
    sk, q, stance, pelvis = compass_walk(n_steps=6, heading=0.0)
    dist = pelvis[-1, 0] - pelvis[0, 0]
    printed = np.asarray(paper_displacement(sk, q, stance, mode="printed"))
    absval = np.asarray(paper_displacement(sk, q, stance, mode="abs"))
    signed = np.asarray(signed_displacement(sk, q, stance))
    # the leg passes the vertical every step: printed increments cancel almost completely
    assert abs(printed[-1, 0]) < 0.1 * dist
    np.testing.assert_allclose(signed[-1, 0], dist, rtol=1e-3)
    np.testing.assert_allclose(absval[-1, 0], dist, rtol=1e-3)
    np.testing.assert_allclose(signed[:, 0], pelvis[:, 0] - pelvis[0, 0], atol=2e-3)


def test_abs_reading_fails_when_walking_backwards():
    sk, q, stance, pelvis = compass_walk(n_steps=4, heading=0.0)
    # walking backwards = the same motion reversed in time, facing east
    q_b, st_b, p_b = q[::-1], stance[::-1], pelvis[::-1]
    absval = np.asarray(paper_displacement(sk, q_b, st_b, mode="abs"))
    signed = np.asarray(signed_displacement(sk, q_b, st_b))
    d = p_b[-1, 0] - p_b[0, 0]
    assert d < 0
    np.testing.assert_allclose(signed[-1, 0], d, rtol=2e-3)
    assert absval[-1, 0] > 0  # the charitable reading walks the wrong way


def test_heading_and_support_side():
    sk, q, stance, _ = compass_walk(heading=1.2)
    np.testing.assert_allclose(heading_of(q[:, 0]), 1.2, atol=1e-12)
    side = np.asarray(support_side(stance))
    assert set(np.unique(side)) == {0, 1}
    assert np.all(side[stance[:, 0] & ~stance[:, 1]] == 0)


def test_gradients_wrt_lengths_and_stance_temperature_match_fd():
    sk, q, stance, pelvis = compass_walk(n_steps=3, rate=50.0)
    # a soft stance from a logistic of a margin, with a temperature to differentiate
    margin = np.where(stance, 1.0, -1.0)

    def final_x(thigh, temp):
        s = jax.tree_util.tree_map(lambda x: x, sk)
        s = type(sk)(
            thigh_m=jnp.stack([thigh, thigh]),
            shank_m=s.shank_m,
            foot_m=s.foot_m,
            heel_m=s.heel_m,
            ankle_height_m=s.ankle_height_m,
            hip_width_m=s.hip_width_m,
        )
        p = jax.nn.sigmoid(jnp.asarray(margin) / temp)
        return fk_displacement(s, q, p).pelvis_m[-1, 0]

    th0 = float(sk.thigh_m[0])
    g = jax.grad(final_x, argnums=(0, 1))(th0, 0.3)
    assert all(np.isfinite(float(x)) for x in g)
    h = 1e-6
    fd0 = (final_x(th0 + h, 0.3) - final_x(th0 - h, 0.3)) / (2 * h)
    fd1 = (final_x(th0, 0.3 + h) - final_x(th0, 0.3 - h)) / (2 * h)
    np.testing.assert_allclose(g[0], fd0, rtol=1e-5, atol=1e-8)
    np.testing.assert_allclose(g[1], fd1, rtol=1e-5, atol=1e-8)
    # a longer thigh makes longer steps
    assert g[0] > 0


def test_jit_and_vmap_over_trials():
    sk, q, stance, _ = compass_walk(n_steps=2)
    f = jax.jit(lambda q, s: fk_displacement(sk, q, s).pelvis_m)
    batch = jax.vmap(f)(jnp.stack([q, q]), jnp.stack([stance, stance]))
    np.testing.assert_allclose(batch[1], f(q, stance), atol=1e-12)


def test_bad_shapes():
    sk, q, stance, _ = compass_walk(n_steps=2)
    with pytest.raises(ValueError, match=r"stance must have shape \(\d+, 2\)"):
        fk_displacement(sk, q, stance[:-1])
    with pytest.raises(ValueError, match=r"q_world_segment must have shape \(T, 7, 4\)"):
        paper_displacement(sk, q[:, :6], stance)
    with pytest.raises(ValueError, match="mode"):
        paper_displacement(sk, q, stance, mode="both")


# --- touch-down hand-over and knee zero on a simulated walk (the simulator is the truth) ------


@pytest.fixture(scope="module")
def sim_walk():
    pytest.importorskip("mujoco")
    from jaxmocap.conventions import PLACEMENTS
    from jaxmocap.pipeline import ProcessConfig, _stance
    from jaxmocap.sim import GaitParams, simulate_walk, straight

    sk = default_skeleton(1.70)
    gp = GaitParams(seed=4, variability=0.02, cadence_steps_min=112.0)
    trial = simulate_walk(sk, gp, straight(8.0), "ideal", 100.0, 4)
    q = np.stack([np.asarray(trial.reference[f"{p}_q"]) for p in PLACEMENTS], 1)
    zv = _stance(ProcessConfig(), trial, 100.0, [])  # detected (SHOE) zero-velocity stance
    return sk, q, zv, np.asarray(trial.reference["pelvis_m"])


def _path_length(p):
    return float(np.sum(np.linalg.norm(np.diff(np.asarray(p)[:, :2], axis=0), axis=1)))


def test_touch_down_hand_over_keeps_the_walked_distance(sim_walk):
    from jaxmocap.pipeline import support_contact

    sk, q, zv, ref = sim_walk
    true_len = _path_length(ref)
    sup = jax.jit(chain_support, static_argnums=3)(sk, q, zv, 100.0)
    p = np.asarray(fk_displacement(sk, q, sup).pelvis_m)
    # true orientations + detected stance: the hand-over alone decides the error
    assert abs(_path_length(p) / true_len - 1) < 0.002
    np.testing.assert_allclose(p[-1, :2] - p[0, :2], ref[-1, :2] - ref[0, :2], atol=0.01)
    # the zero-velocity hand-over (after the trailing toe lifted) loses ~2 %
    old = np.asarray(fk_displacement(sk, q, support_contact(zv)).pelvis_m)
    assert _path_length(old) / true_len - 1 < -0.01
    s = np.asarray(sup)
    assert np.all(s.sum(-1) >= 1)  # always some foot carries the body
    # one hand-over per step: both feet for one sample, then the other foot alone
    walk = slice(300, len(s) - 300)
    both = np.flatnonzero(s[walk].sum(-1) == 2)
    n_steps = int(np.sum(np.diff(np.argmax(s[walk], -1) * (s[walk].sum(-1) == 1)) != 0))
    assert n_steps > 6 and len(both) > 6


def test_chain_support_vmap_and_errors(sim_walk):
    sk, q, zv, _ = sim_walk
    f = jax.jit(lambda q, z: chain_support(sk, q, z, 100.0))
    batch = jax.vmap(f)(jnp.stack([q[:400], q[:400]]), jnp.stack([zv[:400], zv[:400]]))
    np.testing.assert_array_equal(batch[1], f(q[:400], zv[:400]))
    with pytest.raises(ValueError, match="stance must have shape"):
        chain_support(sk, q, zv[:-1], 100.0)
    with pytest.raises(ValueError, match="sampling_rate_hz > 0"):
        chain_support(sk, q, zv, 0.0)


def test_knee_zero_recovered_from_the_floor(sim_walk):
    sk, q, zv, ref = sim_walk
    kappa0 = np.deg2rad(5.0)
    q_off = np.asarray(apply_knee_zero(sk, q, kappa0))  # wrong knee zero, as a standing alignment
    sup = chain_support(sk, q_off, zv, 100.0)
    kappa = float(jax.jit(fit_knee_zero)(sk, q_off, sup))
    np.testing.assert_allclose(kappa, -kappa0, atol=np.deg2rad(0.2))
    fixed = np.asarray(apply_knee_zero(sk, q_off, kappa))
    p = np.asarray(fk_displacement(sk, fixed, chain_support(sk, fixed, zv, 100.0)).pelvis_m)
    p_off = np.asarray(fk_displacement(sk, q_off, sup).pelvis_m)
    err = abs(_path_length(p) / _path_length(ref) - 1)
    assert err < 0.003 < abs(_path_length(p_off) / _path_length(ref) - 1)


def test_apply_knee_zero_geometry_and_gradient():
    from jaxmocap import joint_angles

    sk = default_skeleton(1.75)
    q = np.tile(np.array([1.0, 0, 0, 0]), (3, 7, 1))  # neutral standing
    k = np.deg2rad(6.0)
    qk = apply_knee_zero(sk, q, k)
    fk = forward_kinematics(sk, qk, jnp.zeros((3, 3)))
    # the hip stays above the ankle (to third order in kappa) and the knee angle changes by k
    np.testing.assert_allclose(np.asarray(fk.ankle)[..., 0], 0.0, atol=1e-4)
    knee = np.asarray(joint_angles(qk))[:, [1, 4], 0]
    np.testing.assert_allclose(np.abs(knee), k, atol=1e-9)  # radians

    def ankle_x(kappa):
        return forward_kinematics(sk, apply_knee_zero(sk, q, kappa), jnp.zeros((3, 3))).knee[
            0, 0, 0
        ]

    g = jax.grad(ankle_x)(0.1)
    fd = (ankle_x(0.1 + 1e-6) - ankle_x(0.1 - 1e-6)) / 2e-6
    np.testing.assert_allclose(g, fd, rtol=1e-6)
