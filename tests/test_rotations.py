"""Rotations against SciPy, under jit/vmap/grad, with property tests and edge cases."""

from __future__ import annotations

import hypothesis.extra.numpy as hnp
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import tol
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation, Slerp

import jaxmocap.rotations as jr

RNG = np.random.default_rng(1234)


def random_quats(n, seed=0):
    return np.asarray(jr.quat_from_xyzw(Rotation.random(n, random_state=seed).as_quat()))


def same_rotation(q1, q2, **kw):
    """Quaternions equal up to sign."""
    q1, q2 = np.asarray(q1), np.asarray(q2)
    s = np.sign(np.sum(q1 * q2, axis=-1, keepdims=True))
    s = np.where(s == 0, 1.0, s)
    np.testing.assert_allclose(q1, s * q2, **kw)


unit_quat = (
    hnp.arrays(np.float64, (4,), elements=st.floats(-1, 1, allow_nan=False, allow_subnormal=False))
    .filter(lambda q: np.linalg.norm(q) > 1e-3)
    .map(lambda q: q / np.linalg.norm(q))
)
rotvec = hnp.arrays(np.float64, (3,), elements=st.floats(-3.0, 3.0, allow_subnormal=False))


# ----------------------------------------------------------------------------- references


def test_matrix_and_rotate_match_scipy(dtype):
    r = Rotation.random(200, random_state=3)
    q = jnp.asarray(jr.quat_from_xyzw(r.as_quat()), dtype=dtype)
    v = RNG.normal(size=(200, 3))
    np.testing.assert_allclose(jr.quat_to_matrix(q), r.as_matrix(), **tol(dtype))
    np.testing.assert_allclose(
        jr.quat_rotate(q, jnp.asarray(v, dtype)),
        r.apply(v),
        **tol(dtype),
        err_msg="rotate",
    )
    assert jr.quat_to_matrix(q).dtype == dtype


def test_matrix_to_quat_matches_scipy_including_pi():
    r = Rotation.random(300, random_state=4)
    # rotations of exactly pi about each axis and about diagonals stress every pivot branch
    axes = np.array([[1, 0, 0], [0, 1, 0], [0, 0, 1], [1, 1, 0], [0, 1, -1], [1, 1, 1]], float)
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    r = Rotation.concatenate([r, Rotation.from_rotvec(np.pi * axes), Rotation.identity(2)])
    q = jr.matrix_to_quat(r.as_matrix())
    same_rotation(q, jr.quat_from_xyzw(r.as_quat()), atol=1e-12)
    assert np.all(np.asarray(q)[:, 0] >= 0)


def test_mul_conj_inv_match_scipy():
    a, b = Rotation.random(50, random_state=5), Rotation.random(50, random_state=6)
    qa, qb = jr.quat_from_xyzw(a.as_quat()), jr.quat_from_xyzw(b.as_quat())
    same_rotation(jr.quat_mul(qa, qb), jr.quat_from_xyzw((a * b).as_quat()), atol=1e-12)
    same_rotation(jr.quat_conj(qa), jr.quat_from_xyzw(a.inv().as_quat()), atol=1e-12)
    same_rotation(jr.quat_inv(2.0 * qa), 0.5 * jr.quat_conj(qa), atol=1e-12)


def test_exp_log_axis_angle_match_scipy(dtype):
    r = Rotation.random(100, random_state=7)
    rv = r.as_rotvec()  # angle in [0, pi]
    q = jr.quat_exp(jnp.asarray(rv, dtype))
    same_rotation(q, jr.quat_from_xyzw(r.as_quat()), **tol(dtype))
    np.testing.assert_allclose(jr.quat_log(jnp.asarray(q)), rv, **tol(dtype))
    axis, angle = jr.quat_to_axis_angle(q)
    np.testing.assert_allclose(np.asarray(axis) * np.asarray(angle)[:, None], rv, **tol(dtype))
    q2 = jr.quat_from_axis_angle(axis, angle)
    same_rotation(q2, q, **tol(dtype))
    np.testing.assert_allclose(jr.quat_angle(q), np.linalg.norm(rv, axis=1), **tol(dtype))


def test_small_angles_are_accurate():
    for a in [0.0, 1e-12, 1e-8, 1e-5, 1e-3]:
        rv = np.array([a, -0.5 * a, 0.25 * a])
        q = jr.quat_exp(rv)
        ref = jr.quat_from_xyzw(Rotation.from_rotvec(rv).as_quat())
        np.testing.assert_allclose(q, ref, rtol=1e-14, atol=1e-16)
        np.testing.assert_allclose(jr.quat_log(q), rv, rtol=1e-12, atol=1e-20)
        np.testing.assert_allclose(jr.quat_angle(q), np.linalg.norm(rv), rtol=1e-12, atol=1e-20)


def test_euler_matches_scipy_and_paper_eq1():
    r = Rotation.random(200, random_state=8)
    ypr = r.as_euler("ZYX")  # intrinsic z-y'-x'': yaw, pitch, roll -> R = Rz Ry Rx
    rpy = ypr[:, ::-1]
    np.testing.assert_allclose(jr.euler_to_matrix(rpy), r.as_matrix(), atol=1e-13)
    np.testing.assert_allclose(jr.matrix_to_euler(r.as_matrix()), rpy, atol=1e-12)
    np.testing.assert_allclose(jr.quat_to_euler(jr.quat_from_xyzw(r.as_quat())), rpy, atol=1e-12)
    same_rotation(jr.quat_from_euler(rpy), jr.quat_from_xyzw(r.as_quat()), atol=1e-13)
    # Eq. 1 is R_g^0, the transpose of the body-to-reference matrix
    np.testing.assert_allclose(
        jr.paper_attitude_matrix(rpy), np.swapaxes(r.as_matrix(), -1, -2), atol=1e-13
    )


def test_euler_quadrants_fixed_vs_printed_eq10():
    """Eq. 10 as printed (arctan of ratios) folds yaw = 135 deg onto -45 deg; ours does not."""
    rpy = np.deg2rad([170.0, 20.0, 135.0])
    R = np.asarray(jr.euler_to_matrix(rpy))
    printed_yaw = np.arctan(R[1, 0] / R[0, 0])
    assert abs(np.rad2deg(printed_yaw) - (-45.0)) < 1e-9
    np.testing.assert_allclose(jr.matrix_to_euler(R), rpy, atol=1e-12)


def test_gimbal_lock_rotation_is_reproduced():
    for pitch in (np.pi / 2, -np.pi / 2):
        for roll, yaw in [(0.3, -1.1), (0.0, 2.0), (-2.5, 0.7)]:
            R = jr.euler_to_matrix(np.array([roll, pitch, yaw]))
            e = jr.matrix_to_euler(R)
            assert e[0] == 0.0  # roll is folded into yaw
            np.testing.assert_allclose(jr.euler_to_matrix(e), R, atol=1e-12)
            # SciPy makes the same choice (third angle zero) at gimbal lock
            with pytest.warns(UserWarning):
                ref = Rotation.from_matrix(np.asarray(R)).as_euler("ZYX")
            np.testing.assert_allclose(jr.euler_to_matrix(ref[::-1]), R, atol=1e-9)


def test_slerp_matches_scipy():
    a, b = Rotation.random(1, random_state=9), Rotation.random(1, random_state=10)
    ts = np.linspace(0, 1, 11)
    ref = Slerp([0, 1], Rotation.concatenate([a, b]))(ts)
    q0, q1 = (
        jr.quat_from_xyzw(a.as_quat()[0]),
        jr.quat_from_xyzw(b.as_quat()[0]),
    )
    out = jr.quat_slerp(jnp.broadcast_to(q0, (11, 4)), jnp.broadcast_to(q1, (11, 4)), ts)
    same_rotation(out, jr.quat_from_xyzw(ref.as_quat()), atol=1e-12)
    # shortest arc: -q1 gives the same path
    out2 = jr.quat_slerp(jnp.broadcast_to(q0, (11, 4)), jnp.broadcast_to(-q1, (11, 4)), ts)
    same_rotation(out2, out, atol=1e-12)


def test_xyzw_round_trip_and_two_vectors():
    q = random_quats(20)
    np.testing.assert_array_equal(jr.quat_from_xyzw(jr.quat_to_xyzw(q)), q)
    np.testing.assert_array_equal(np.asarray(jr.quat_to_xyzw(q))[:, 3], q[:, 0])
    a = RNG.normal(size=(50, 3))
    b = RNG.normal(size=(50, 3))
    qab = jr.quat_from_two_vectors(a, b)
    ra = np.asarray(jr.quat_rotate(qab, a))
    np.testing.assert_allclose(
        ra / np.linalg.norm(ra, axis=1, keepdims=True),
        b / np.linalg.norm(b, axis=1, keepdims=True),
        atol=1e-12,
    )
    # minimal rotation: angle equals the angle between the vectors
    cosang = np.sum(a * b, 1) / np.linalg.norm(a, axis=1) / np.linalg.norm(b, axis=1)
    np.testing.assert_allclose(jr.quat_angle(qab), np.arccos(cosang), atol=1e-10)
    for v in ([1.0, 0, 0], [0, 0, 1.0], [0.3, -0.2, 0.9]):
        v = np.asarray(v)
        qa = jr.quat_from_two_vectors(v, -v)
        np.testing.assert_allclose(
            jr.quat_rotate(qa, v), -v, atol=1e-12, err_msg="antiparallel case"
        )


def test_elementary_rotations():
    a = 0.37
    for fn, axis in (
        (jr.rot_x, [1, 0, 0]),
        (jr.rot_y, [0, 1, 0]),
        (jr.rot_z, [0, 0, 1]),
    ):
        np.testing.assert_allclose(
            fn(a), Rotation.from_rotvec(a * np.asarray(axis, float)).as_matrix(), atol=1e-15
        )


# ----------------------------------------------------------------------------- transforms


FUNCS_Q = {
    "quat_to_matrix": jr.quat_to_matrix,
    "quat_log": jr.quat_log,
    "quat_angle": jr.quat_angle,
    "quat_to_euler": jr.quat_to_euler,
    "quat_normalize": jr.quat_normalize,
    "quat_canonical": jr.quat_canonical,
}


@pytest.mark.parametrize("name", sorted(FUNCS_Q))
def test_jit_and_vmap_over_batch_shapes(name):
    fn = FUNCS_Q[name]
    q = random_quats(2 * 3 * 5, seed=11).reshape(2, 3, 5, 4)
    ref = fn(q)
    np.testing.assert_allclose(jax.jit(fn)(q), ref, rtol=1e-14, atol=1e-14)
    np.testing.assert_allclose(jax.vmap(fn)(q), ref, rtol=1e-14, atol=1e-14)
    np.testing.assert_allclose(jax.vmap(jax.vmap(fn))(q), ref, rtol=1e-14, atol=1e-14)
    np.testing.assert_allclose(fn(q[0, 0, 0]), np.asarray(ref)[0, 0, 0], rtol=1e-14, atol=1e-14)


def test_binary_ops_broadcast_without_rank_promotion():
    q = random_quats(6, seed=12).reshape(2, 3, 4)
    p = random_quats(1, seed=13)[0]
    out = jr.quat_mul(p, q)
    assert out.shape == (2, 3, 4)
    np.testing.assert_allclose(out[1, 2], jr.quat_mul(p, q[1, 2]), atol=1e-15)
    v = RNG.normal(size=(5, 1, 3))
    assert jr.quat_rotate(q[0], v).shape == (5, 3, 3)
    np.testing.assert_allclose(jax.jit(jr.quat_mul)(p, q), out, atol=1e-15)


def _fd_grad(f, x, h=1e-6):
    x = np.asarray(x, float)
    g = np.zeros_like(x)
    for i in np.ndindex(x.shape):
        e = np.zeros_like(x)
        e[i] = h
        g[i] = (f(x + e) - f(x - e)) / (2 * h)
    return g


EDGE_ROTVECS = {
    "zero": np.zeros(3),
    "tiny": np.array([1e-9, -2e-9, 0.5e-9]),
    "pi_x": np.array([np.pi - 1e-7, 0.0, 0.0]),
    "generic": np.array([0.3, -1.2, 0.8]),
}


@pytest.mark.parametrize("where", sorted(EDGE_ROTVECS))
def test_grad_exp_log_finite_and_match_fd(where):
    v0 = EDGE_ROTVECS[where]
    w = np.array([0.3, -0.7, 0.2, 0.5])

    def f(v):
        return jnp.sum(w * jr.quat_exp(v))

    g = np.asarray(jax.grad(f)(jnp.asarray(v0)))
    assert np.all(np.isfinite(g))
    np.testing.assert_allclose(g, _fd_grad(lambda x: float(f(jnp.asarray(x))), v0), atol=1e-6)
    jf = np.asarray(jax.jacfwd(f)(jnp.asarray(v0)))
    np.testing.assert_allclose(jf, g, atol=1e-12)

    q0 = np.asarray(jr.quat_exp(v0))

    def h(q):
        return jnp.sum(jnp.array([0.2, -0.4, 0.9]) * jr.quat_log(q))

    gq = np.asarray(jax.grad(h)(jnp.asarray(q0)))
    assert np.all(np.isfinite(gq))
    if where != "pi_x":  # log is discontinuous at pi (axis sign flips), FD meaningless there
        np.testing.assert_allclose(gq, _fd_grad(lambda x: float(h(jnp.asarray(x))), q0), atol=2e-5)


@pytest.mark.parametrize(
    "rpy",
    [
        np.zeros(3),
        np.array([0.2, np.pi / 2, -0.4]),  # gimbal lock
        np.array([0.2, -np.pi / 2, 0.4]),
        np.array([np.pi, 0.0, 0.0]),  # roll of pi
        np.array([0.3, 0.4, 1.0]),
    ],
    ids=["zero", "lock+", "lock-", "pi", "generic"],
)
def test_grad_euler_finite_everywhere(rpy):
    w = jnp.arange(1.0, 10.0).reshape(3, 3)

    def via_matrix(e):
        return jnp.sum(w * jr.euler_to_matrix(jr.matrix_to_euler(jr.euler_to_matrix(e))))

    g = np.asarray(jax.grad(via_matrix)(jnp.asarray(rpy)))
    assert np.all(np.isfinite(g))
    # the round trip is the identity map on matrices: compare with the direct derivative
    direct = np.asarray(jax.grad(lambda e: jnp.sum(w * jr.euler_to_matrix(e)))(jnp.asarray(rpy)))
    if abs(abs(rpy[1]) - np.pi / 2) > 1e-6:
        np.testing.assert_allclose(g, direct, atol=1e-8)
    g2 = jax.grad(lambda q: jnp.sum(jr.quat_to_euler(q)))(jr.quat_from_euler(jnp.asarray(rpy)))
    assert np.all(np.isfinite(np.asarray(g2)))


def test_grad_matrix_to_quat_at_pi_and_identity_matches_fd():
    for rv in (np.zeros(3), np.array([np.pi, 0, 0]), np.array([0.1, 2.0, -0.3])):
        R0 = Rotation.from_rotvec(rv).as_matrix()
        w = np.array([0.0, 0.4, -0.3, 0.2]) if np.allclose(rv, 0) else np.array([0.5, 0, 0, 0])

        def f(d, R0=R0, w=w):
            R = jr.quat_to_matrix(jr.quat_exp(d)) @ jnp.asarray(R0)
            q = jr.matrix_to_quat(R)
            return jnp.sum(w * q) ** 2  # squared: insensitive to the sign choice

        g = np.asarray(jax.grad(f)(jnp.zeros(3)))
        assert np.all(np.isfinite(g))
        np.testing.assert_allclose(
            g, _fd_grad(lambda x: float(f(jnp.asarray(x))), np.zeros(3)), atol=1e-6
        )


def test_grad_of_rotate_and_angle_between_finite_at_identity():
    q = jnp.array([1.0, 0.0, 0.0, 0.0])
    g = jax.grad(lambda q: jr.quat_angle_between(q, jnp.array([1.0, 0, 0, 0])))(q)
    assert np.all(np.isfinite(np.asarray(g)))
    g = jax.grad(lambda q: jnp.sum(jr.quat_rotate(jr.quat_normalize(q), jnp.ones(3))))(q)
    assert np.all(np.isfinite(np.asarray(g)))


# ----------------------------------------------------------------------------- properties


@settings(max_examples=60, deadline=None)
@given(unit_quat)
def test_prop_q_times_inverse_is_identity(q):
    np.testing.assert_allclose(jr.quat_mul(q, jr.quat_inv(q)), [1, 0, 0, 0], atol=1e-12)
    np.testing.assert_allclose(jr.quat_mul(jr.quat_conj(q), q), [1, 0, 0, 0], atol=1e-12)


@settings(max_examples=60, deadline=None)
@given(rotvec)
def test_prop_exp_log_round_trip(v):
    angle = np.linalg.norm(v)
    out = np.asarray(jr.quat_log(jr.quat_exp(v)))
    if angle < np.pi - 1e-6:
        np.testing.assert_allclose(out, v, atol=1e-10)
    else:  # beyond pi the log returns the equivalent shorter rotation
        same_rotation(jr.quat_exp(out), jr.quat_exp(v), atol=1e-10)


@settings(max_examples=40, deadline=None)
@given(unit_quat, unit_quat, unit_quat)
def test_prop_product_associative_and_matrix_homomorphic(a, b, c):
    np.testing.assert_allclose(
        jr.quat_mul(jr.quat_mul(a, b), c),
        jr.quat_mul(a, jr.quat_mul(b, c)),
        atol=1e-12,
    )
    np.testing.assert_allclose(
        jr.quat_to_matrix(jr.quat_mul(a, b)),
        jr.quat_to_matrix(a) @ jr.quat_to_matrix(b),
        atol=1e-12,
    )


@settings(max_examples=40, deadline=None)
@given(unit_quat, hnp.arrays(np.float64, (3,), elements=st.floats(-10, 10)))
def test_prop_rotation_preserves_norm_and_matrix_round_trip(q, v):
    np.testing.assert_allclose(
        np.linalg.norm(jr.quat_rotate(q, v)), np.linalg.norm(v), rtol=1e-12, atol=1e-12
    )
    R = jr.quat_to_matrix(q)
    np.testing.assert_allclose(R @ np.swapaxes(R, -1, -2), np.eye(3), atol=1e-12)
    same_rotation(jr.matrix_to_quat(R), q, atol=1e-12)


@settings(max_examples=40, deadline=None)
@given(unit_quat, unit_quat, st.floats(0, 1))
def test_prop_slerp_endpoints_and_constant_speed(a, b, t):
    same_rotation(jr.quat_slerp(a, b, 0.0), a, atol=1e-10)
    same_rotation(jr.quat_slerp(a, b, 1.0), b, atol=1e-10)
    total = float(jr.quat_angle_between(a, b))
    part = float(jr.quat_angle_between(a, jr.quat_slerp(a, b, t)))
    np.testing.assert_allclose(part, t * total, atol=1e-7)


# ----------------------------------------------------------------------------- bad input


def test_wrong_shapes_raise_clear_errors():
    with pytest.raises(ValueError, match=r"quat_mul: q must have shape \(\.\.\., 4\)"):
        jr.quat_mul(jnp.ones(4), jnp.ones(3))
    with pytest.raises(ValueError, match=r"quat_rotate: v"):
        jr.quat_rotate(jnp.ones(4), jnp.ones(4))
    with pytest.raises(ValueError, match=r"\(\.\.\., 3, 3\)"):
        jr.matrix_to_euler(jnp.ones((3, 4)))
    with pytest.raises(ValueError, match="rpy_rad"):
        jr.euler_to_matrix(jnp.ones(2))


def test_validate_quaternions_names_the_sample():
    q = random_quats(10)
    jr.validate_quaternions(q)
    bad = q.copy()
    bad[7] *= 1.5
    with pytest.raises(ValueError, match=r"foot_l_q: quaternion at sample 7 has norm 1\.5"):
        jr.validate_quaternions(bad, name="foot_l_q")
    bad = q.copy()
    bad[3, 2] = np.nan
    with pytest.raises(ValueError, match=r"non-finite quaternion at sample 3 "):
        jr.validate_quaternions(bad)
    with pytest.raises(ValueError, match="shape"):
        jr.validate_quaternions(np.ones((3, 3)))


def test_normalize_zero_is_identity_not_nan():
    np.testing.assert_array_equal(jr.quat_normalize(jnp.zeros(4)), [1, 0, 0, 0])
    g = jax.grad(lambda q: jnp.sum(jr.quat_normalize(q)))(jnp.zeros(4))
    assert np.all(np.isfinite(np.asarray(g)))


def test_dtype_follows_input():
    q32 = jnp.asarray(random_quats(4), jnp.float32)
    for fn in FUNCS_Q.values():
        assert fn(q32).dtype == jnp.float32
    assert jr.quat_exp(jnp.zeros(3, jnp.float32)).dtype == jnp.float32
    assert jr.quat_identity((2,), jnp.float32).dtype == jnp.float32


def test_host_side_kernels_are_the_jax_formulas_in_numpy():
    """The simulator and the OpenSim writer compute in NumPy float64 on the host (whatever
    ``jax_enable_x64`` says) through the very kernels of the JAX functions, with ``xp=numpy``:
    same values as the JAX functions and as SciPy, and NumPy arrays out (no device trip)."""
    from jaxmocap._rotations import _elementary, _hamilton, _shepperd

    p, q = random_quats(64, 1), random_quats(64, 2)
    prod = _hamilton(p, q, np)
    assert isinstance(prod, np.ndarray) and prod.dtype == np.float64
    np.testing.assert_allclose(prod, np.asarray(jr.quat_mul(p, q)), **tol(jnp.result_type(float)))
    sp = (Rotation.from_quat(p[:, [1, 2, 3, 0]]) * Rotation.from_quat(q[:, [1, 2, 3, 0]])).as_quat()
    same_rotation(prod, sp[:, [3, 0, 1, 2]], atol=1e-12)
    # Shepperd's quaternion, every pivot branch (angles near pi included): the chosen component
    # is positive; normalised and made w >= 0 it is matrix_to_quat's and SciPy's rotation
    R = Rotation.from_quat(
        np.concatenate([p, [[0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]])[:, [1, 2, 3, 0]]
    ).as_matrix()
    raw = _shepperd(R, np)
    assert isinstance(raw, np.ndarray)
    assert (np.take_along_axis(raw, np.abs(raw).argmax(-1)[:, None], -1) > 0).all()
    unit = raw / np.linalg.norm(raw, axis=-1, keepdims=True)
    np.testing.assert_allclose(
        np.where(unit[:, :1] < 0, -unit, unit),
        np.asarray(jr.matrix_to_quat(R)),
        **tol(jnp.result_type(float)),
    )
    same_rotation(unit, Rotation.from_matrix(R).as_quat()[:, [3, 0, 1, 2]], atol=1e-12)
    a = np.linspace(-3.0, 3.0, 7)
    for axis, fn, name in (
        (0, jr.rot_x, "x"),
        (1, jr.rot_y, "y"),
        (2, jr.rot_z, "z"),
    ):
        host = _elementary(a, axis, np)
        assert isinstance(host, np.ndarray)
        np.testing.assert_allclose(host, np.asarray(fn(a)), **tol(jnp.result_type(float)))
        np.testing.assert_allclose(
            host, Rotation.from_euler(name, a[:, None]).as_matrix(), atol=1e-12
        )
