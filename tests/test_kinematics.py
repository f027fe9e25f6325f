"""Kinematics: joint rotations, paper Euler angles, clinical angles, FK, vector plane angles.

References: MuJoCo's own C forward kinematics (``mj_kinematics``) on an MJCF built from the
skeleton; SciPy ``Rotation`` for relative rotations and Euler/Cardan decompositions; analytic
poses; central finite differences (float64) for gradients.
"""

from __future__ import annotations

import dataclasses
import functools

import hypothesis.extra.numpy as hnp
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import tol
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

import jaxmocap as jm
from jaxmocap import (
    ANCHOR_POINTS,
    JointCentres,
    Skeleton,
    cardan_yxz,
    check_orientations,
    default_skeleton,
    forward_kinematics,
    joint_angle_columns,
    joint_angles,
    joint_rotation_matrices,
    joint_rotations,
    pelvis_from_anchor,
    stack_segments,
    unstack_segments,
    vector_plane_angles,
    vector_plane_angles_signed,
)
from jaxmocap.conventions import JOINTS, SEGMENTS
from jaxmocap.rotations import quat_exp, quat_from_axis_angle, quat_mul

mujoco = pytest.importorskip("mujoco")

PARENT = {"thigh_l": "pelvis", "shank_l": "thigh_l", "foot_l": "shank_l"}
PARENT.update({"thigh_r": "pelvis", "shank_r": "thigh_r", "foot_r": "shank_r"})
Y = np.array([0.0, 1.0, 0.0])
X = np.array([1.0, 0.0, 0.0])
Z = np.array([0.0, 0.0, 1.0])
DEG = np.pi / 180.0


def asym_skeleton(dtype=np.float64) -> Skeleton:
    """A left/right asymmetric skeleton, so that side mix-ups cannot cancel."""
    return Skeleton(
        thigh_m=jnp.asarray([0.41, 0.44], dtype),
        shank_m=jnp.asarray([0.39, 0.42], dtype),
        foot_m=jnp.asarray([0.20, 0.215], dtype),
        heel_m=jnp.asarray([0.05, 0.06], dtype),
        ankle_height_m=jnp.asarray([0.065, 0.07], dtype),
        hip_width_m=jnp.asarray(0.18, dtype),
    )


def random_q(rng, shape=()) -> np.ndarray:
    """Random unit quaternions ``(*shape, 7, 4)`` (wxyz, w >= 0 not enforced)."""
    n = int(np.prod(shape, dtype=int)) * 7
    xyzw = Rotation.random(n, random_state=rng).as_quat()
    q = np.concatenate([xyzw[:, 3:], xyzw[:, :3]], axis=-1)
    sign = rng.choice([-1.0, 1.0], size=(n, 1))  # both covers of SO(3)
    return (q * sign).reshape(*shape, 7, 4)


def plausible_q(rng, shape=(), spread=0.6) -> np.ndarray:
    """Segment orientations within ``spread`` rad of standing, with a random common heading."""
    n = int(np.prod(shape, dtype=int))
    yaw = Rotation.from_rotvec(np.outer(rng.uniform(-np.pi, np.pi, n), Z))
    out = np.empty((n, 7, 4))
    for i in range(7):
        r = yaw * Rotation.from_rotvec(rng.normal(scale=spread / 2, size=(n, 3)))
        xyzw = r.as_quat()
        out[:, i] = np.concatenate([xyzw[:, 3:], xyzw[:, :3]], axis=-1)
    return out.reshape(*shape, 7, 4)


def rot(q_wxyz) -> Rotation:
    q = np.asarray(q_wxyz, dtype=np.float64)
    return Rotation.from_quat(np.concatenate([q[..., 1:], q[..., :1]], axis=-1))


def pose(**segments) -> np.ndarray:
    """Stacked orientations from ``segment=(axis, angle_rad)`` (others identity)."""
    q = np.tile([1.0, 0.0, 0.0, 0.0], (7, 1))
    for name, (axis, angle) in segments.items():
        q[SEGMENTS.index(name)] = np.asarray(quat_from_axis_angle(jnp.asarray(axis), angle))
    return q


# --------------------------------------------------------------------------------------------
# MuJoCo reference
# --------------------------------------------------------------------------------------------


def skeleton_mjcf(sk: Skeleton) -> str:
    """MJCF: pelvis free joint, ball hips/knees/ankles, sites at joint centres, toe, heel."""
    t, s = np.asarray(sk.thigh_m).tolist(), np.asarray(sk.shank_m).tolist()
    f, h = np.asarray(sk.foot_m).tolist(), np.asarray(sk.heel_m).tolist()
    a = np.asarray(sk.ankle_height_m).tolist()
    w = float(sk.hip_width_m)
    inertial = '<inertial pos="0 0 0" mass="1" diaginertia="0.01 0.01 0.01"/>'
    legs = []
    for i, side in enumerate("lr"):
        y = w / 2 if side == "l" else -w / 2
        legs.append(
            f"""
      <body name="thigh_{side}" pos="0 {y!r} 0">
        <joint name="hip_{side}" type="ball"/>{inertial}
        <site name="hip_{side}" pos="0 0 0"/>
        <body name="shank_{side}" pos="0 0 {-t[i]!r}">
          <joint name="knee_{side}" type="ball"/>{inertial}
          <site name="knee_{side}" pos="0 0 0"/>
          <body name="foot_{side}" pos="0 0 {-s[i]!r}">
            <joint name="ankle_{side}" type="ball"/>{inertial}
            <site name="ankle_{side}" pos="0 0 0"/>
            <site name="toe_{side}" pos="{f[i]!r} 0 {-a[i]!r}"/>
            <site name="heel_{side}" pos="{-h[i]!r} 0 {-a[i]!r}"/>
          </body>
        </body>
      </body>"""
        )
    return f"""<mujoco model="jaxmocap-test">
  <worldbody>
    <body name="pelvis">
      <freejoint name="root"/>{inertial}{"".join(legs)}
    </body>
  </worldbody>
</mujoco>"""


def mujoco_fk(sk: Skeleton, q_world: np.ndarray, pelvis: np.ndarray):
    """Site positions ``{point: (N, 2, 3)}`` and body world quaternions ``(N, 7, 4)``."""
    model = mujoco.MjModel.from_xml_string(skeleton_mjcf(sk))
    data = mujoco.MjData(model)
    n = q_world.shape[0]
    sites = {p: np.empty((n, 2, 3)) for p in JointCentres._fields}
    xquat = np.empty((n, 7, 4))
    for k in range(n):
        qpos = np.zeros(model.nq)
        qpos[0:3] = pelvis[k]
        qpos[3:7] = q_world[k, 0]
        for seg, parent in PARENT.items():
            # relative rotation parent -> child, computed by SciPy, independent of jaxmocap
            r = rot(q_world[k, SEGMENTS.index(parent)]).inv() * rot(q_world[k, SEGMENTS.index(seg)])
            xyzw = r.as_quat()
            joint = {"thigh": "hip", "shank": "knee", "foot": "ankle"}[seg[:-2]] + seg[-2:]
            adr = model.jnt_qposadr[model.joint(joint).id]
            qpos[adr : adr + 4] = np.concatenate([xyzw[3:], xyzw[:3]])
        data.qpos[:] = qpos
        mujoco.mj_kinematics(model, data)
        for p in JointCentres._fields:
            for i, side in enumerate("lr"):
                sites[p][k, i] = data.site(f"{p}_{side}").xpos
        for i, seg in enumerate(SEGMENTS):
            xquat[k, i] = data.body(seg).xquat
    return sites, xquat


def same_rotation(qa, qb, atol):
    """Quaternions equal up to sign."""
    d = np.minimum(np.abs(qa - qb).max(-1), np.abs(qa + qb).max(-1))
    assert d.max() < atol, d.max()


@pytest.mark.parametrize("sk_name", ["default", "asymmetric"])
def test_forward_kinematics_matches_mujoco(sk_name):
    rng = np.random.default_rng(0)
    sk = default_skeleton(1.68) if sk_name == "default" else asym_skeleton()
    n = 24
    q = random_q(rng, (n,))
    q[0] = np.tile([1.0, 0, 0, 0], (7, 1))  # identity pose
    pelvis = rng.normal(size=(n, 3))
    sites, xquat = mujoco_fk(sk, q, pelvis)
    fk = jax.jit(forward_kinematics)(sk, jnp.asarray(q), jnp.asarray(pelvis))
    for p in JointCentres._fields:
        np.testing.assert_allclose(getattr(fk, p), sites[p], atol=1e-12, err_msg=p)
    same_rotation(xquat, q, atol=1e-12)


def test_joint_rotations_match_scipy_and_matrices():
    rng = np.random.default_rng(1)
    q = random_q(rng, (4, 3))
    qj = np.asarray(joint_rotations(q))
    Rj = np.asarray(joint_rotation_matrices(q))
    assert qj.shape == (4, 3, 6, 4) and Rj.shape == (4, 3, 6, 3, 3)
    for j, joint in enumerate(JOINTS):
        child = {"hip": "thigh", "knee": "shank", "ankle": "foot"}[joint[:-2]] + joint[-2:]
        parent = PARENT[child]
        ref = rot(q[..., SEGMENTS.index(parent), :]).inv() * rot(q[..., SEGMENTS.index(child), :])
        ref = ref.as_matrix().reshape(4, 3, 3, 3)
        np.testing.assert_allclose(Rj[..., j, :, :], ref, atol=1e-12)
        np.testing.assert_allclose(
            rot(qj[..., j, :]).as_matrix().reshape(4, 3, 3, 3), ref, atol=1e-12
        )
    np.testing.assert_allclose(np.linalg.norm(qj, axis=-1), 1.0, atol=1e-12)


def test_joint_angles_paper_match_scipy_zyx():
    rng = np.random.default_rng(2)
    q = random_q(rng, (50,))
    e = np.asarray(jax.jit(functools.partial(joint_angles, convention="paper"))(q))
    R = np.asarray(joint_rotation_matrices(q))
    ref = Rotation.from_matrix(R.reshape(-1, 3, 3)).as_euler("ZYX").reshape(50, 6, 3)
    # SciPy intrinsic ZYX = (yaw, pitch, roll) of R = Rz Ry Rx
    np.testing.assert_allclose(e, ref[..., ::-1], atol=1e-10)


def test_cardan_yxz_matches_scipy_and_composes_back():
    rng = np.random.default_rng(3)
    R = Rotation.random(200, random_state=rng).as_matrix()
    abc = np.asarray(jax.jit(cardan_yxz)(R))
    ref = Rotation.from_matrix(R).as_euler("YXZ")
    np.testing.assert_allclose(abc, ref, atol=1e-10)
    back = Rotation.from_euler("YXZ", abc).as_matrix()
    np.testing.assert_allclose(back, R, atol=1e-12)
    # gimbal lock: b = ±90°, the composed rotation is recovered with c = 0
    for b in (np.pi / 2, -np.pi / 2):
        Rl = Rotation.from_euler("YXZ", [0.3, b, 0.5]).as_matrix()
        a2, b2, c2 = np.asarray(cardan_yxz(Rl))
        assert c2 == 0.0 and abs(b2 - b) < 1e-7
        np.testing.assert_allclose(
            Rotation.from_euler("YXZ", [a2, b2, c2]).as_matrix(), Rl, atol=1e-7
        )
    # clinical angles at their gimbal lock (adduction ±90°): finite forward and reverse gradients
    for b in (np.pi / 2, -np.pi / 2):
        q = pose(thigh_r=(X, b))
        g = lambda e, q=q: joint_angles(_perturbed(jnp.asarray(q), e))
        for jac in (jax.jacfwd(g), jax.jacrev(g)):
            assert np.isfinite(np.asarray(jac(jnp.zeros((7, 3))))).all()


def test_joint_angles_match_scipy_with_documented_signs():
    rng = np.random.default_rng(4)
    q = random_q(rng, (30,))
    ang = np.asarray(joint_angles(q))
    R = np.asarray(joint_rotation_matrices(q)).reshape(-1, 3, 3)
    abc = Rotation.from_matrix(R).as_euler("YXZ").reshape(30, 6, 3)
    flex_sign = {"hip": -1, "knee": 1, "ankle": -1}
    for j, joint in enumerate(JOINTS):
        mirror = -1 if joint.endswith("_l") else 1
        sign = np.array([flex_sign[joint[:-2]], mirror, mirror])
        np.testing.assert_allclose(ang[:, j], abc[:, j] * sign, atol=1e-10, err_msg=joint)


# Analytic clinical cases: (segment rotations, joint, angle index, expected degrees)
_CASES = [
    # hip flexion: thigh swung forward 30° (knee ahead): rotate -30° about +y (left)
    ({"thigh_l": (Y, -30 * DEG)}, "hip_l", 0, 30.0),
    ({"thigh_r": (Y, -30 * DEG)}, "hip_r", 0, 30.0),
    # hip extension
    ({"thigh_r": (Y, 10 * DEG)}, "hip_r", 0, -10.0),
    # knee flexion 40°: shank swung back relative to a vertical thigh
    ({"shank_l": (Y, 40 * DEG)}, "knee_l", 0, 40.0),
    ({"shank_r": (Y, 40 * DEG)}, "knee_r", 0, 40.0),
    # ankle dorsiflexion 15°: toe up
    ({"foot_l": (Y, -15 * DEG)}, "ankle_l", 0, 15.0),
    ({"foot_r": (Y, -15 * DEG)}, "ankle_r", 0, 15.0),
    # hip adduction 10°: knee moves towards the midline (right leg: to +y, left leg: to -y)
    ({"thigh_r": (X, 10 * DEG)}, "hip_r", 1, 10.0),
    ({"thigh_l": (X, -10 * DEG)}, "hip_l", 1, 10.0),
    # hip abduction of the left leg (knee outwards, +y)
    ({"thigh_l": (X, 8 * DEG)}, "hip_l", 1, -8.0),
    # internal rotation 20°: thigh's forward axis turns towards the midline
    ({"thigh_r": (Z, 20 * DEG)}, "hip_r", 2, 20.0),
    ({"thigh_l": (Z, -20 * DEG)}, "hip_l", 2, 20.0),
    # foot toe-in (ankle internal rotation) and inversion (medial edge up)
    ({"foot_r": (Z, 12 * DEG)}, "ankle_r", 2, 12.0),
    ({"foot_l": (Z, -12 * DEG)}, "ankle_l", 2, 12.0),
    ({"foot_r": (X, 9 * DEG)}, "ankle_r", 1, 9.0),
    ({"foot_l": (X, -9 * DEG)}, "ankle_l", 1, 9.0),
    # knee flexion with the whole leg flexed at the hip: relative, not absolute
    ({"thigh_l": (Y, -50 * DEG), "shank_l": (Y, -10 * DEG)}, "knee_l", 0, 40.0),
    # the pelvis tilted forward 20° with a vertical thigh = hip flexion 20° (relative to pelvis)
    ({"pelvis": (Y, 20 * DEG)}, "hip_r", 0, 20.0),
]


@pytest.mark.parametrize(("segs", "joint", "k", "expected"), _CASES)
def test_clinical_angle_signs_analytic(segs, joint, k, expected):
    q = pose(**segs)
    deg = np.asarray(joint_angles(q, degrees=True))
    j = JOINTS.index(joint)
    assert deg[j, k] == pytest.approx(expected, abs=1e-9)
    # a rotation about one principal axis shows up in one angle only
    np.testing.assert_allclose(np.delete(deg[j], k), 0.0, atol=1e-9)
    assert np.isfinite(deg).all()


def test_clinical_flexion_agrees_with_fk_geometry():
    """Hip flexion > 0 ⇔ the knee is ahead of the hip (segment frames aligned with heading)."""
    sk = default_skeleton(1.75)
    for angle in (-20.0, 15.0, 60.0):
        q = pose(thigh_l=(Y, -angle * DEG), thigh_r=(Y, -angle * DEG))
        fk = forward_kinematics(sk, q, np.zeros(3))
        ahead = np.asarray(fk.knee[:, 0] - fk.hip[:, 0])
        deg = np.asarray(joint_angles(q, degrees=True))
        assert np.all(np.sign(ahead) == np.sign(angle))
        np.testing.assert_allclose(deg[[0, 3], 0], angle, atol=1e-9)


def test_joint_angle_columns():
    cols = joint_angle_columns()
    assert len(cols) == 18 and len(set(cols)) == 18
    assert cols[:3] == ("hip_l_flexion_deg", "hip_l_adduction_deg", "hip_l_rotation_deg")
    assert cols[-1] == "ankle_r_rotation_deg"
    q = pose(shank_r=(Y, 40 * DEG))
    flat = np.asarray(joint_angles(q, degrees=True)).reshape(18)
    assert flat[cols.index("knee_r_flexion_deg")] == pytest.approx(40.0)


def test_joint_angles_degrees_and_conventions_under_jit_and_vmap():
    rng = np.random.default_rng(14)
    q = random_q(rng, (4, 5))
    for convention in ("isb", "paper"):
        rad = np.asarray(joint_angles(q, convention=convention))
        f = functools.partial(joint_angles, convention=convention, degrees=True)
        np.testing.assert_allclose(np.asarray(f(q)), np.rad2deg(rad), atol=1e-12)
        np.testing.assert_allclose(np.asarray(jax.jit(f)(q)), np.rad2deg(rad), atol=1e-12)
        np.testing.assert_allclose(
            np.asarray(jax.vmap(jax.vmap(f))(q)), np.rad2deg(rad), atol=1e-12
        )
        s = jax.jit(joint_angles, static_argnames=("convention", "degrees"))
        np.testing.assert_allclose(np.asarray(s(q, convention=convention)), rad, atol=1e-13)
    # the two conventions are different decompositions of the same rotation
    assert not np.allclose(joint_angles(q), joint_angles(q, convention="paper"))
    with pytest.raises(ValueError, match=r"convention must be one of \('isb', 'paper'\).*'jcs'"):
        joint_angles(q, convention="jcs")


def test_deprecated_joint_angle_names_warn_and_equal_the_new_call():
    rng = np.random.default_rng(15)
    q = random_q(rng, (6,))
    cases = {
        "joint_angles_deg": (r"joint_angles\(q, degrees=True\)", {"degrees": True}),
        "joint_angles_paper": (r"joint_angles\(q, convention=\"paper\"\)", {"convention": "paper"}),
    }
    for old, (where, kwargs) in cases.items():
        assert old not in jm.__all__
        with pytest.warns(FutureWarning, match=rf"jaxmocap\.{old}\(q\) is jaxmocap\.{where}"):
            got = getattr(jm, old)(q)
        np.testing.assert_array_equal(np.asarray(got), np.asarray(joint_angles(q, **kwargs)))


# --------------------------------------------------------------------------------------------
# Vector plane angles
# --------------------------------------------------------------------------------------------


def test_vector_plane_angles_analytic_and_arccos_reference():
    sk = asym_skeleton()
    for axis in (X, Y, np.array([1.0, -2.0, 0.0])):
        for theta in (0.0, 0.2, 1.0, np.pi / 2, 2.5, np.pi):
            q = pose(thigh_l=(axis, theta), shank_r=(axis, -theta))
            d = np.asarray(vector_plane_angles(sk, q))
            assert d.shape == (2, 2)
            np.testing.assert_allclose(d, [[theta, 0.0], [0.0, theta]], atol=1e-12)
    rng = np.random.default_rng(5)
    q = random_q(rng, (40,))
    d = np.asarray(vector_plane_angles(sk, q))
    # paper form in ENU: arccos(-v_z / |v|) with v = R (0, 0, -L)
    for side, (thigh, shank) in enumerate([("thigh_l", "shank_l"), ("thigh_r", "shank_r")]):
        for k, seg in enumerate((thigh, shank)):
            v = rot(q[:, SEGMENTS.index(seg)]).apply([0.0, 0.0, -1.0])
            np.testing.assert_allclose(d[:, side, k], np.arccos(-v[:, 2]), atol=1e-7)


def test_vector_plane_angles_signed_heading():
    sk = default_skeleton(1.75)
    for psi in (0.0, 0.7, -2.0, np.pi):
        yaw = Rotation.from_rotvec(psi * Z)
        # thigh_l forward 25° (knee ahead), shank_r backward 30°, expressed in a walker facing psi
        local = pose(thigh_l=(Y, -25 * DEG), shank_r=(Y, 30 * DEG))
        q = np.stack([_apply_yaw(yaw, qi) for qi in local])
        s = np.asarray(vector_plane_angles_signed(sk, q, psi))
        np.testing.assert_allclose(s, [[25 * DEG, 0.0], [0.0, -30 * DEG]], atol=1e-12)
        u = np.asarray(vector_plane_angles(sk, q))
        np.testing.assert_allclose(np.abs(s), u, atol=1e-12)
    # heading broadcast per sample
    q = np.stack([pose(thigh_r=(Y, -0.3))] * 3)
    s = np.asarray(vector_plane_angles_signed(sk, q, jnp.asarray([0.0, np.pi / 2, np.pi])))
    np.testing.assert_allclose(s[:, 1, 0], [0.3, 0.0, -0.3], atol=1e-12)


def _apply_yaw(yaw: Rotation, q_wxyz: np.ndarray) -> np.ndarray:
    xyzw = (yaw * rot(q_wxyz)).as_quat()
    return np.concatenate([xyzw[..., 3:], xyzw[..., :3]], axis=-1)


# --------------------------------------------------------------------------------------------
# Anchors, dict helpers
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize("point", ANCHOR_POINTS)
def test_pelvis_from_anchor_inverts_fk(point):
    rng = np.random.default_rng(6)
    sk = asym_skeleton()
    q = plausible_q(rng, (10,))
    anchor = rng.normal(size=(10, 3))
    for side in ("l", "r", 0, 1):
        p = pelvis_from_anchor(sk, q, anchor, side, point)
        fk = forward_kinematics(sk, q, p)
        i = side if isinstance(side, int) else "lr".index(side)
        if point == "sole":
            got = np.asarray(fk.ankle[:, i]) + rot(q[:, SEGMENTS.index(f"foot_{'lr'[i]}")]).apply(
                np.stack(
                    [np.zeros(10), np.zeros(10), -np.full(10, float(sk.ankle_height_m[i]))], -1
                )
            )
        else:
            got = np.asarray(getattr(fk, point)[:, i])
        np.testing.assert_allclose(got, anchor, atol=1e-12)
    # traced side per sample (stance switching)
    side = jnp.asarray(rng.integers(0, 2, size=10))
    p = jax.jit(pelvis_from_anchor, static_argnums=4)(sk, q, anchor, side, point)
    for k in range(10):
        np.testing.assert_allclose(
            p[k], pelvis_from_anchor(sk, q[k], anchor[k], int(side[k]), point), atol=1e-12
        )


def test_pelvis_from_anchor_bad_args():
    sk = default_skeleton(1.7)
    q = pose()
    with pytest.raises(ValueError, match="point must be one of"):
        pelvis_from_anchor(sk, q, np.zeros(3), "l", "hand")
    with pytest.raises(ValueError, match="side must be 'l' or 'r'"):
        pelvis_from_anchor(sk, q, np.zeros(3), "left", "toe")
    with pytest.raises(ValueError, match="side must be 0"):
        pelvis_from_anchor(sk, q, np.zeros(3), 2, "toe")
    with pytest.raises(ValueError, match="integer"):
        pelvis_from_anchor(sk, q, np.zeros(3), jnp.asarray(0.5), "toe")
    with pytest.raises(ValueError, match="anchor_pos_m"):
        pelvis_from_anchor(sk, q, np.zeros(2), "l", "toe")


def test_stack_unstack_round_trip_and_errors():
    rng = np.random.default_rng(7)
    q = random_q(rng, (5,))
    d = unstack_segments(q)
    assert tuple(d) == SEGMENTS
    np.testing.assert_array_equal(stack_segments(d), q)
    partial = {"pelvis": q[:, 0], "foot_r": q[:, 6]}
    with pytest.raises(ValueError, match="missing segment"):
        stack_segments(partial)
    s = np.asarray(stack_segments(partial, fill_identity=True))
    np.testing.assert_array_equal(s[:, 1], np.tile([1.0, 0, 0, 0], (5, 1)))
    np.testing.assert_array_equal(s[:, 6], q[:, 6])
    with pytest.raises(ValueError, match="unknown segment"):
        stack_segments({**d, "arm": q[:, 0]})
    with pytest.raises(ValueError, match="same shape"):
        stack_segments({**d, "pelvis": q[:3, 0]})


# --------------------------------------------------------------------------------------------
# Bad inputs
# --------------------------------------------------------------------------------------------

_ALL = [
    ("joint_rotations", lambda q: joint_rotations(q)),
    ("joint_rotation_matrices", lambda q: joint_rotation_matrices(q)),
    ("joint_angles", lambda q: joint_angles(q, convention="paper")),
    ("joint_angles", lambda q: joint_angles(q)),
    ("joint_angles", lambda q: joint_angles(q, degrees=True)),
    ("forward_kinematics", lambda q: forward_kinematics(default_skeleton(1.7), q, np.zeros(3))),
    ("vector_plane_angles", lambda q: vector_plane_angles(default_skeleton(1.7), q)),
    (
        "vector_plane_angles_signed",
        lambda q: vector_plane_angles_signed(default_skeleton(1.7), q, 0.0),
    ),
    ("unstack_segments", lambda q: unstack_segments(q)),
]


@pytest.mark.parametrize(("name", "fn"), _ALL)
@pytest.mark.parametrize("shape", [(7,), (6, 4), (10, 7, 3), (4,)])
def test_wrong_shapes_raise_naming_argument(name, fn, shape):
    with pytest.raises(
        ValueError, match=rf"{name}: q_world_segment must have shape \(\.\.\., 7, 4\)"
    ):
        fn(np.ones(shape))
    with pytest.raises(ValueError, match=name):
        jax.jit(fn)(np.ones(shape))


def test_fk_bad_pelvis_and_skeleton():
    sk = default_skeleton(1.7)
    with pytest.raises(ValueError, match="pelvis_pos_m must have shape"):
        forward_kinematics(sk, pose(), np.zeros(2))
    with pytest.raises(ValueError, match="skeleton must be a jaxmocap.Skeleton"):
        forward_kinematics({"thigh_m": 0.4}, pose(), np.zeros(3))
    bad = dataclasses.replace(sk, thigh_m=jnp.asarray(0.4))
    with pytest.raises(ValueError, match=r"skeleton.thigh_m must have shape \(\.\.\., 2\)"):
        forward_kinematics(bad, pose(), np.zeros(3))


def test_check_orientations_names_segment_and_sample():
    rng = np.random.default_rng(8)
    q = random_q(rng, (20,))
    check_orientations(q)
    bad = q.copy()
    bad[13, SEGMENTS.index("shank_r"), 2] = np.nan
    with pytest.raises(ValueError, match=r"q_world_segment\[shank_r\]: non-finite.*sample \(?13\b"):
        check_orientations(bad)
    bad = q.copy()
    bad[4, SEGMENTS.index("foot_l")] *= 1.1
    with pytest.raises(ValueError, match=r"\[foot_l\].*sample \(?4\b.*norm 1\.1"):
        check_orientations(bad)
    with pytest.raises(ValueError, match=r"shape \(\.\.\., 7, 4\)"):
        check_orientations(q[..., :3])


def test_nan_input_propagates_not_hidden():
    """Inside jit, a NaN quaternion gives NaN outputs for the affected joints only."""
    q = pose()
    q[SEGMENTS.index("foot_r")] = np.nan
    ang = np.asarray(jax.jit(joint_angles)(q))
    assert np.isnan(ang[JOINTS.index("ankle_r")]).all()
    assert np.isfinite(np.delete(ang, JOINTS.index("ankle_r"), axis=0)).all()


# --------------------------------------------------------------------------------------------
# jit / vmap / dtype
# --------------------------------------------------------------------------------------------


def _all_outputs(sk, q, p):
    fk = forward_kinematics(sk, q, p)
    return (
        joint_rotations(q),
        joint_angles(q, convention="paper"),
        joint_angles(q),
        vector_plane_angles(sk, q),
        vector_plane_angles_signed(sk, q, 0.3),
        *fk,
    )


@pytest.mark.parametrize("shape", [(), (3,), (2, 5)])
def test_jit_and_vmap_equal_eager_loop(shape):
    rng = np.random.default_rng(9)
    sk = asym_skeleton()
    q = random_q(rng, shape)
    p = rng.normal(size=(*shape, 3))
    eager = _all_outputs(sk, q, p)
    jitted = jax.jit(_all_outputs)(sk, q, p)
    for a, b in zip(eager, jitted):
        assert a.shape[: len(shape)] == shape
        np.testing.assert_allclose(a, b, atol=1e-13)
    if shape:
        f = functools.partial(_all_outputs, sk)
        for _ in shape:
            f = jax.vmap(f)
        vm = f(q, p)
        for a, b in zip(eager, vm):
            np.testing.assert_allclose(a, b, atol=1e-13)
        flat_q, flat_p = q.reshape(-1, 7, 4), p.reshape(-1, 3)
        one = jax.jit(_all_outputs)
        for k in range(flat_q.shape[0]):
            single = one(sk, flat_q[k], flat_p[k])
            for a, b in zip(eager, single):
                np.testing.assert_allclose(a.reshape(-1, *b.shape)[k], b, atol=1e-13)


def test_vmap_over_skeletons_and_batched_skeleton_leaves():
    rng = np.random.default_rng(10)
    sks = jax.tree_util.tree_map(
        lambda a, b: jnp.stack([a, b]), asym_skeleton(), default_skeleton(1.6)
    )
    q = random_q(rng, (2, 4))
    p = rng.normal(size=(2, 4, 3))
    vm = jax.vmap(forward_kinematics)(sks, q, p)
    # leaves with explicit batch axes (2, 1, ...) broadcast over time
    sk_b = jax.tree_util.tree_map(lambda x: x[:, None], sks)
    direct = forward_kinematics(sk_b, q, p)
    for a, b in zip(vm, direct):
        np.testing.assert_allclose(a, b, atol=1e-13)
    single = forward_kinematics(asym_skeleton(), q[0], p[0])
    np.testing.assert_allclose(vm.toe[0], single.toe, atol=1e-13)


def test_float32_tier(dtype):
    rng = np.random.default_rng(11)
    q64 = plausible_q(rng, (16,))
    p64 = rng.normal(size=(16, 3))
    ref = _all_outputs(asym_skeleton(np.float64), q64, p64)
    got = jax.jit(_all_outputs)(asym_skeleton(dtype), q64.astype(dtype), p64.astype(dtype))
    for a, b in zip(ref, got):
        assert b.dtype == dtype
        np.testing.assert_allclose(b, a, **tol(dtype))


# --------------------------------------------------------------------------------------------
# Gradients vs central finite differences (float64)
# --------------------------------------------------------------------------------------------


def _perturbed(q, eps):
    """``q ⊗ exp(eps)`` per segment: a body-frame rotation-vector perturbation ``(7, 3)``."""
    return quat_mul(q, quat_exp(eps))


def _fd_jac(f, x, h=1e-6, wrap=False, batched=False):
    """Central differences of ``f`` at ``x``; all 2·n evaluations in one vmapped call
    (``batched``: ``f`` already maps over a leading axis)."""
    x = np.asarray(x, dtype=np.float64)
    steps = np.eye(x.size).reshape(x.size, *x.shape) * h
    fb = f if batched else jax.jit(jax.vmap(f))
    out = np.asarray(fb(jnp.asarray(np.concatenate([x + steps, x - steps]))))
    d = out[: x.size] - out[x.size :]
    if wrap:  # angles: a jump across ±π is not a derivative
        d = np.angle(np.exp(1j * d))
    return np.moveaxis(d / (2 * h), 0, -1)


_FUNCS = {
    "joint_angles": (lambda sk, q: joint_angles(q), True),
    "joint_angles[paper]": (lambda sk, q: joint_angles(q, convention="paper"), True),
    "joint_rotations": (lambda sk, q: joint_rotations(q), False),
    "fk": (lambda sk, q: jnp.stack(forward_kinematics(sk, q, jnp.zeros(3))), False),
    "vpa": (lambda sk, q: vector_plane_angles(sk, q), True),
    "vpa_signed": (lambda sk, q: vector_plane_angles_signed(sk, q, 0.4), True),
}


def _poses():
    rng = np.random.default_rng(12)
    return {
        "random": plausible_q(rng),
        "identity": pose(),
        # hip flexed 90°: paper pitch = -90° at the hip (gimbal lock of ZYX)
        "gimbal": pose(thigh_l=(Y, -np.pi / 2), thigh_r=(Y, -np.pi / 2)),
        # a joint rotated by π (foot turned round about its long axis; thigh about x)
        "pi": pose(foot_l=(Z, np.pi), thigh_r=(X, np.pi)),
    }


@functools.cache
def _grad_fns(fname):
    """Jitted Jacobians of one output w.r.t. body-frame perturbations, the pose an argument
    (so that one compilation serves every pose)."""
    f, _ = _FUNCS[fname]
    sk = asym_skeleton()
    g = lambda q, eps: f(sk, _perturbed(q, eps))
    fd_eval = jax.jit(jax.vmap(g, in_axes=(None, 0)))
    return jax.jit(jax.jacfwd(g, argnums=1)), jax.jit(jax.jacrev(g, argnums=1)), fd_eval


@pytest.mark.parametrize("fname", list(_FUNCS))
def test_grad_wrt_orientations_finite_and_matches_fd(fname):
    _, is_angle = _FUNCS[fname]
    jac_fwd, jac_rev, fd_eval = _grad_fns(fname)
    eps0 = jnp.zeros((7, 3))
    for pname, q in _poses().items():
        q = jnp.asarray(q)
        jf, jr = jac_fwd(q, eps0), jac_rev(q, eps0)
        assert np.isfinite(jf).all() and np.isfinite(jr).all(), pname
        np.testing.assert_allclose(jf, jr, atol=1e-10, err_msg=pname)
        singular = (pname == "gimbal" and fname == "joint_angles[paper]") or (
            pname == "pi" and fname == "vpa"
        )
        if singular:
            # At gimbal lock the decomposition itself is discontinuous (roll/yaw split), and
            # δ = π is the apex of a cone: no derivative exists; finiteness is what is required.
            continue
        fd = _fd_jac(functools.partial(fd_eval, q), np.zeros((7, 3)), wrap=is_angle, batched=True)
        np.testing.assert_allclose(
            np.asarray(jf).reshape(fd.shape), fd, **tol(np.float64, "grad"), err_msg=pname
        )


def test_vpa_gradient_at_standing_is_zero_subgradient():
    """δ = 0 standing straight: the cone's central difference is 0, and so is our gradient."""
    sk = default_skeleton(1.75)
    g = jax.grad(lambda e: vector_plane_angles(sk, _perturbed(jnp.asarray(pose()), e)).sum())
    np.testing.assert_array_equal(g(jnp.zeros((7, 3))), 0.0)
    # the signed version is smooth there: d δ_s / d(pitch of thigh_l) = -1 (rotation about +y)
    gs = jax.grad(
        lambda e: vector_plane_angles_signed(sk, _perturbed(jnp.asarray(pose()), e), 0.0)[0, 0]
    )(jnp.zeros((7, 3)))
    assert gs[SEGMENTS.index("thigh_l"), 1] == pytest.approx(-1.0)


def test_grad_wrt_skeleton_lengths_matches_fd():
    rng = np.random.default_rng(13)
    q = jnp.asarray(plausible_q(rng, (3,)))
    p = jnp.asarray(rng.normal(size=(3, 3)))
    sk = asym_skeleton()
    leaves, treedef = jax.tree_util.tree_flatten(sk)
    sizes = [int(np.size(x)) for x in leaves]
    shapes = [np.shape(x) for x in leaves]

    def from_flat(v):
        parts, i = [], 0
        for n, s in zip(sizes, shapes):
            parts.append(jnp.reshape(v[i : i + n], s))
            i += n
        return jax.tree_util.tree_unflatten(treedef, parts)

    flat0 = jnp.concatenate([jnp.ravel(x) for x in leaves])
    h = lambda v: jnp.stack(forward_kinematics(from_flat(v), q, p))
    jf = jax.jit(jax.jacfwd(h))(flat0)
    fd = _fd_jac(h, np.asarray(flat0))
    np.testing.assert_allclose(np.asarray(jf), fd, **tol(np.float64, "grad"))
    # the pelvis-from-anchor chain is differentiable in the lengths too (displacement fitting)
    k = lambda v: pelvis_from_anchor(from_flat(v), q, jnp.zeros(3), "r", "sole")
    np.testing.assert_allclose(
        np.asarray(jax.jit(jax.jacfwd(k))(flat0)),
        _fd_jac(k, np.asarray(flat0)),
        **tol(np.float64, "grad"),
    )


# --------------------------------------------------------------------------------------------
# Hypothesis properties
# --------------------------------------------------------------------------------------------


def _away_from_zero(a):
    # quaternions of tiny norm are not rotations; shift them (keeps shrinking effective)
    small = np.linalg.norm(a, axis=-1, keepdims=True) < 0.2
    return a + small * np.eye(1, a.shape[-1])[0] * 2.0


_unit = hnp.arrays(
    np.float64, (7, 4), elements=st.floats(-1.0, 1.0, allow_nan=False, allow_subnormal=False)
).map(_away_from_zero)
_quat = hnp.arrays(
    np.float64, 4, elements=st.floats(-1.0, 1.0, allow_nan=False, allow_subnormal=False)
).map(_away_from_zero)
_settings = settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])


@functools.cache
def _jitted():
    return (
        jax.jit(forward_kinematics),
        jax.jit(joint_rotations),
        jax.jit(joint_angles),
    )


def _normalise(a):
    return a / np.linalg.norm(a, axis=-1, keepdims=True)


@_settings
@given(
    q=_unit, yaw=st.floats(-np.pi, np.pi), p=hnp.arrays(np.float64, 3, elements=st.floats(-5, 5))
)
def test_property_fk_common_yaw_invariance(q, yaw, p):
    fk, jr, _ = _jitted()
    q = _normalise(q)
    sk = asym_skeleton()
    qz = np.asarray(quat_from_axis_angle(jnp.asarray(Z), yaw))
    q_rot = np.asarray(quat_mul(jnp.asarray(qz), jnp.asarray(q)))
    Rz = Rotation.from_rotvec(yaw * Z)
    a = fk(sk, q, p)
    b = fk(sk, q_rot, Rz.apply(p))
    for u, v in zip(a, b):
        np.testing.assert_allclose(
            Rz.apply(np.array(u).reshape(-1, 3)).reshape(2, 3), v, atol=1e-11
        )
    # a common heading change leaves every joint rotation unchanged (up to the quaternion sign)
    same_rotation(np.asarray(jr(q)), np.asarray(jr(q_rot)), atol=1e-12)


@_settings
@given(q=_unit, p=hnp.arrays(np.float64, 3, elements=st.floats(-5, 5)))
def test_property_segment_lengths_preserved(q, p):
    fk, _, _ = _jitted()
    sk = asym_skeleton()
    c = fk(sk, _normalise(q), p)
    np.testing.assert_allclose(np.linalg.norm(c.knee - c.hip, axis=-1), sk.thigh_m, atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(c.ankle - c.knee, axis=-1), sk.shank_m, atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(c.hip[0] - c.hip[1]), sk.hip_width_m, atol=1e-12)
    np.testing.assert_allclose(
        np.linalg.norm(c.toe - c.heel, axis=-1), sk.foot_m + sk.heel_m, atol=1e-12
    )
    np.testing.assert_allclose(
        np.linalg.norm(c.toe - c.ankle, axis=-1), np.hypot(sk.foot_m, sk.ankle_height_m), atol=1e-12
    )
    np.testing.assert_allclose(0.5 * (c.hip[0] + c.hip[1]), p, atol=1e-12)


@_settings
@given(q=_quat)
def test_property_identical_orientations_give_identity(q):
    _, jr, ja = _jitted()
    qs = np.tile(_normalise(q), (7, 1))
    rel = np.asarray(jr(qs))
    np.testing.assert_allclose(np.abs(rel[:, 0]), 1.0, atol=1e-12)
    np.testing.assert_allclose(rel[:, 1:], 0.0, atol=1e-12)
    np.testing.assert_allclose(ja(qs), 0.0, atol=1e-7)


def test_fast_atan2_matches_numpy_and_has_exact_derivative(dtype):
    from jaxmocap._kinematics import _atan2

    rng = np.random.default_rng(14)
    n = 20000
    y = (rng.normal(size=n) * np.exp(rng.uniform(-20, 20, n))).astype(dtype)
    x = (rng.normal(size=n) * np.exp(rng.uniform(-20, 20, n))).astype(dtype)
    special = np.array([0.0, -0.0, 1.0, -1.0, np.inf, -np.inf], dtype)
    y = np.concatenate([y, np.repeat(special, 6)])
    x = np.concatenate([x, np.tile(special, 6)])
    got = np.asarray(jax.jit(_atan2)(jnp.asarray(y), jnp.asarray(x)))
    ref = np.arctan2(y, x)
    assert got.dtype == dtype
    ulp = np.spacing(np.abs(ref).astype(dtype))
    both_inf = np.isinf(x) & np.isinf(y)  # (±inf, ±inf) is nan here, ±π/4, ±3π/4 in numpy
    np.testing.assert_array_less(np.abs(got - ref)[~both_inf], 4 * ulp[~both_inf] + 1e-30)
    np.testing.assert_array_equal(np.signbit(got[~both_inf]), np.signbit(ref[~both_inf]))
    g = jax.vmap(jax.grad(_atan2, argnums=(0, 1)))(jnp.asarray(y[:100]), jnp.asarray(x[:100]))
    d2 = x[:100].astype(np.float64) ** 2 + y[:100].astype(np.float64) ** 2
    np.testing.assert_allclose(g[0], x[:100] / d2, rtol=1e-5)
    np.testing.assert_allclose(g[1], -y[:100] / d2, rtol=1e-5)
    g0 = jax.grad(_atan2, argnums=(0, 1))(jnp.zeros((), dtype), jnp.zeros((), dtype))
    assert np.all(np.asarray(g0) == 0.0)
