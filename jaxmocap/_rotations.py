"""Quaternion, rotation-matrix and Euler-angle algebra in pure JAX.

Conventions (see :mod:`jaxmocap._conventions`): quaternions are ``(w, x, y, z)``, Hamilton
product, and ``q_a_b`` rotates vectors expressed in frame ``b`` into frame ``a``. Every function
is batched over leading axes (broadcasting explicitly, so it is safe under
``jax_numpy_rank_promotion="raise"``), follows the dtype of its input, and is differentiable
everywhere it is defined, including at zero rotation, at π and at gimbal lock: where a formula
divides by something that can vanish, the "double ``where``" trick keeps the unused branch finite
so that its (discarded) gradient is not ``nan`` (see JAX FAQ, "gradients contain NaN where using
``where``").

Euler angles follow the method of record (Gong & Ding, Eq. 1, 2 and 10): roll ``φ`` about ``x``,
pitch ``θ`` about ``y``, yaw ``ψ`` about ``z``, composed as ``R = Rz(ψ) Ry(θ) Rx(φ)`` (the
paper's ``R_0^g``, body to reference). Arrays of Euler angles are ordered ``(roll, pitch, yaw)``
on their last axis.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from ._custom_types import Array, ArrayLike, Float

__all__ = [
    "quat_identity",
    "quat_mul",
    "quat_conj",
    "quat_inv",
    "quat_normalize",
    "quat_rotate",
    "quat_to_matrix",
    "matrix_to_quat",
    "quat_from_axis_angle",
    "quat_to_axis_angle",
    "quat_exp",
    "quat_log",
    "quat_slerp",
    "quat_angle",
    "quat_angle_between",
    "quat_canonical",
    "quat_to_xyzw",
    "quat_from_xyzw",
    "quat_from_two_vectors",
    "euler_to_matrix",
    "paper_attitude_matrix",
    "matrix_to_euler",
    "quat_from_euler",
    "quat_to_euler",
    "rot_x",
    "rot_y",
    "rot_z",
    "validate_quaternions",
]


def _check_last(x: Array, n: int, fn: str, name: str) -> None:
    if x.ndim < 1 or x.shape[-1] != n:
        raise ValueError(f"{fn}: {name} must have shape (..., {n}), got {tuple(x.shape)}")


def _check_mat(x: Array, fn: str, name: str) -> None:
    if x.ndim < 2 or x.shape[-2:] != (3, 3):
        raise ValueError(f"{fn}: {name} must have shape (..., 3, 3), got {tuple(x.shape)}")


def _as_float(x: ArrayLike) -> Array:
    x = jnp.asarray(x)
    if not jnp.issubdtype(x.dtype, jnp.floating):
        x = x.astype(jnp.result_type(float))
    return x


def _eps(dtype) -> float:
    return float(np.finfo(np.dtype(dtype)).eps)


def _broadcast(*xs: Array, core: tuple[int, ...]) -> list[Array]:
    """Broadcast batch dims of ``xs`` (each with ``len(core[i])`` trailing core dims)."""
    batch = jnp.broadcast_shapes(*(x.shape[: x.ndim - c] for x, c in zip(xs, core)))
    return [jnp.broadcast_to(x, batch + x.shape[x.ndim - c :]) for x, c in zip(xs, core)]


def _safe_norm(x: Array, axis: int = -1, keepdims: bool = False) -> Array:
    # sqrt has an infinite derivative at 0; evaluate it on 1 there and select 0 afterwards.
    sq = jnp.sum(x * x, axis=axis, keepdims=keepdims)
    tiny = jnp.finfo(sq.dtype).tiny
    zero = sq <= tiny
    return jnp.where(zero, 0.0, jnp.sqrt(jnp.where(zero, 1.0, sq)))


def _safe_atan2(y: Array, x: Array) -> Array:
    # atan2's gradient is nan at (0, 0); substitute (0, 1) there (value 0, finite gradient).
    bad = (jnp.abs(y) <= jnp.finfo(y.dtype).tiny) & (jnp.abs(x) <= jnp.finfo(x.dtype).tiny)
    return jnp.where(bad, 0.0, jnp.arctan2(jnp.where(bad, 0.0, y), jnp.where(bad, 1.0, x)))


# --------------------------------------------------------------------------------------------
# Quaternions
# --------------------------------------------------------------------------------------------


def quat_identity(shape: tuple[int, ...] = (), dtype=None) -> Float[Array, "*shape 4"]:
    """Identity quaternions ``(1, 0, 0, 0)`` of batch ``shape`` and ``dtype`` (default float)."""
    dtype = jnp.result_type(float) if dtype is None else dtype
    q = jnp.zeros((*shape, 4), dtype=dtype)
    return q.at[..., 0].set(1.0)


def quat_mul(p: ArrayLike, q: ArrayLike) -> Float[Array, "*batch 4"]:
    """Hamilton product ``p ⊗ q`` (apply ``q`` first, then ``p``), batched and broadcast.

    Args:
        p, q: quaternions ``(..., 4)`` in ``(w, x, y, z)`` order.

    Returns:
        ``(..., 4)``: ``q_a_c = quat_mul(q_a_b, q_b_c)``.
    """
    p, q = _as_float(p), _as_float(q)
    _check_last(p, 4, "quat_mul", "p")
    _check_last(q, 4, "quat_mul", "q")
    p, q = _broadcast(p, q, core=(1, 1))
    return _hamilton(p, q, jnp)


def _hamilton(p, q, xp):
    """The Hamilton product's arithmetic on ``(..., 4)`` wxyz arrays of the array namespace
    ``xp`` (``jax.numpy``, or ``numpy`` for the host-side float64 code of the simulator and
    the OpenSim writer, which must not depend on ``jax_enable_x64``): one formula for both."""
    pw, px, py, pz = xp.moveaxis(p, -1, 0)
    qw, qx, qy, qz = xp.moveaxis(q, -1, 0)
    return xp.stack(
        [
            pw * qw - px * qx - py * qy - pz * qz,
            pw * qx + px * qw + py * qz - pz * qy,
            pw * qy - px * qz + py * qw + pz * qx,
            pw * qz + px * qy - py * qx + pz * qw,
        ],
        axis=-1,
    )


def quat_conj(q: ArrayLike) -> Float[Array, "*batch 4"]:
    """Conjugate ``(w, -x, -y, -z)``; the inverse rotation of a unit quaternion."""
    q = _as_float(q)
    _check_last(q, 4, "quat_conj", "q")
    return jnp.concatenate([q[..., :1], -q[..., 1:]], axis=-1)


def quat_inv(q: ArrayLike) -> Float[Array, "*batch 4"]:
    """Multiplicative inverse ``q* / |q|²`` (equals the conjugate for unit quaternions)."""
    q = _as_float(q)
    _check_last(q, 4, "quat_inv", "q")
    return quat_conj(q) / jnp.sum(q * q, axis=-1, keepdims=True)


def quat_normalize(q: ArrayLike) -> Float[Array, "*batch 4"]:
    """Scale to unit norm; a zero quaternion maps to the identity (never ``nan``)."""
    q = _as_float(q)
    _check_last(q, 4, "quat_normalize", "q")
    n = _safe_norm(q, keepdims=True)
    zero = n <= 0.0
    ident = jnp.zeros_like(q).at[..., 0].set(1.0)
    return jnp.where(zero, ident, q / jnp.where(zero, 1.0, n))


def quat_rotate(q: ArrayLike, v: ArrayLike) -> Float[Array, "*batch 3"]:
    """Rotate vectors: ``q ⊗ (0, v) ⊗ q*`` for unit ``q``.

    Args:
        q: ``(..., 4)`` unit quaternions ``q_a_b``.
        v: ``(..., 3)`` vectors in frame ``b``.

    Returns:
        ``(..., 3)`` the same vectors in frame ``a``.
    """
    q, v = _as_float(q), _as_float(v)
    _check_last(q, 4, "quat_rotate", "q")
    _check_last(v, 3, "quat_rotate", "v")
    q, v = _broadcast(q, v, core=(1, 1))
    w = q[..., :1]
    u = q[..., 1:]
    t = 2.0 * jnp.cross(u, v)
    return v + w * t + jnp.cross(u, t)


def quat_to_matrix(q: ArrayLike) -> Float[Array, "*batch 3 3"]:
    """Rotation matrix of a unit quaternion: ``R @ v == quat_rotate(q, v)``."""
    q = _as_float(q)
    _check_last(q, 4, "quat_to_matrix", "q")
    w, x, y, z = jnp.moveaxis(q, -1, 0)
    xx, yy, zz = x * x, y * y, z * z
    xy, xz, yz = x * y, x * z, y * z
    wx, wy, wz = w * x, w * y, w * z
    rows = [
        jnp.stack([1 - 2 * (yy + zz), 2 * (xy - wz), 2 * (xz + wy)], axis=-1),
        jnp.stack([2 * (xy + wz), 1 - 2 * (xx + zz), 2 * (yz - wx)], axis=-1),
        jnp.stack([2 * (xz - wy), 2 * (yz + wx), 1 - 2 * (xx + yy)], axis=-1),
    ]
    return jnp.stack(rows, axis=-2)


def matrix_to_quat(R: ArrayLike) -> Float[Array, "*batch 4"]:
    """Unit quaternion (``w >= 0``) of a rotation matrix, robust at every angle.

    Shepperd's method (J. Guidance & Control 1978, doi:10.2514/3.55767b): of the four
    algebraically equivalent formulas, use the one with the largest pivot, so no division is
    ever by a small number. The unused candidates are evaluated with a clamped pivot so that
    their discarded gradients stay finite.
    """
    R = _as_float(R)
    _check_mat(R, "matrix_to_quat", "R")
    return quat_canonical(quat_normalize(_shepperd(R, jnp)))


def _shepperd(R, xp):
    """Shepperd's quaternion of ``(..., 3, 3)`` matrices in the array namespace ``xp``, before
    normalisation and sign choice: the component of the largest pivot is positive."""
    r00, r01, r02 = R[..., 0, 0], R[..., 0, 1], R[..., 0, 2]
    r10, r11, r12 = R[..., 1, 0], R[..., 1, 1], R[..., 1, 2]
    r20, r21, r22 = R[..., 2, 0], R[..., 2, 1], R[..., 2, 2]
    pivots = xp.stack(
        [
            1.0 + r00 + r11 + r22,
            1.0 + r00 - r11 - r22,
            1.0 - r00 + r11 - r22,
            1.0 - r00 - r11 + r22,
        ],
        axis=-1,
    )
    floor = xp.finfo(R.dtype).eps
    s = 0.5 / xp.sqrt(xp.maximum(pivots, floor))  # (..., 4)
    t = xp.maximum(pivots, floor)
    c0 = xp.stack([t[..., 0], r21 - r12, r02 - r20, r10 - r01], axis=-1) * s[..., :1]
    c1 = xp.stack([r21 - r12, t[..., 1], r01 + r10, r02 + r20], axis=-1) * s[..., 1:2]
    c2 = xp.stack([r02 - r20, r01 + r10, t[..., 2], r12 + r21], axis=-1) * s[..., 2:3]
    c3 = xp.stack([r10 - r01, r02 + r20, r12 + r21, t[..., 3]], axis=-1) * s[..., 3:4]
    cands = xp.stack([c0, c1, c2, c3], axis=-2)  # (..., 4 candidates, 4)
    best = xp.argmax(pivots, axis=-1)
    return xp.take_along_axis(cands, best[..., None, None], axis=-2)[..., 0, :]


def quat_canonical(q: ArrayLike) -> Float[Array, "*batch 4"]:
    """The representative of ``±q`` with ``w >= 0`` (same rotation)."""
    q = _as_float(q)
    _check_last(q, 4, "quat_canonical", "q")
    return jnp.where(q[..., :1] < 0.0, -q, q)


def quat_exp(rotvec: ArrayLike) -> Float[Array, "*batch 4"]:
    """Unit quaternion of a rotation vector (axis × angle, rad): ``exp((0, v/2))``.

    Uses the Taylor series of ``sin(a/2)/a`` and ``cos(a/2)`` below ``a = eps**0.25`` so that
    values and gradients are exact to rounding at zero rotation.
    """
    v = _as_float(rotvec)
    _check_last(v, 3, "quat_exp", "rotvec")
    a2 = jnp.sum(v * v, axis=-1, keepdims=True)
    small = a2 < jnp.sqrt(_eps(v.dtype))
    a = jnp.sqrt(jnp.where(small, 1.0, a2))
    half_sinc = jnp.where(small, 0.5 - a2 / 48.0, jnp.sin(0.5 * a) / a)
    cos_half = jnp.where(small, 1.0 - a2 / 8.0 + a2 * a2 / 384.0, jnp.cos(0.5 * a))
    return jnp.concatenate([cos_half, half_sinc * v], axis=-1)


def quat_log(q: ArrayLike) -> Float[Array, "*batch 3"]:
    """Rotation vector (axis × angle, rad, angle in ``[0, π]``) of a unit quaternion.

    The inverse of :func:`quat_exp` for angles below π; ``q`` and ``-q`` give the same result.
    Near zero rotation ``2·atan2(n, w)/n`` is replaced by its series ``2/w·(1 - n²/(3w²))``.
    """
    q = quat_canonical(_as_float(q))
    w = q[..., :1]
    u = q[..., 1:]
    n2 = jnp.sum(u * u, axis=-1, keepdims=True)
    small = n2 < jnp.sqrt(_eps(q.dtype))
    n = jnp.sqrt(jnp.where(small, 1.0, n2))
    w_safe = jnp.where(small, w, 1.0)
    series = 2.0 / w_safe * (1.0 - n2 / (3.0 * w_safe * w_safe))
    factor = jnp.where(small, series, 2.0 * jnp.arctan2(n, w) / n)
    return factor * u


def quat_from_axis_angle(axis: ArrayLike, angle_rad: ArrayLike) -> Float[Array, "*batch 4"]:
    """Quaternion rotating by ``angle_rad`` about ``axis`` (normalised here; ``(..., 3)``)."""
    axis = _as_float(axis)
    _check_last(axis, 3, "quat_from_axis_angle", "axis")
    angle = jnp.asarray(angle_rad, dtype=axis.dtype)
    n = _safe_norm(axis, keepdims=True)
    unit = axis / jnp.where(n > 0.0, n, 1.0)
    unit, angle = _broadcast(unit, angle, core=(1, 0))
    half = 0.5 * angle[..., None]
    return jnp.concatenate([jnp.cos(half), jnp.sin(half) * unit], axis=-1)


def quat_to_axis_angle(q: ArrayLike) -> tuple[Float[Array, "*batch 3"], Float[Array, "*batch"]]:
    """Unit axis and angle in ``[0, π]`` rad; at zero rotation the axis is ``(1, 0, 0)``."""
    rv = quat_log(q)
    angle = _safe_norm(rv)
    zero = angle[..., None] <= 0.0
    default = jnp.zeros_like(rv).at[..., 0].set(1.0)
    axis = jnp.where(zero, default, rv / jnp.where(zero, 1.0, angle[..., None]))
    return axis, angle


def quat_angle(q: ArrayLike) -> Float[Array, "*batch"]:
    """Rotation angle of ``q`` in ``[0, π]`` rad, accurate for small angles (uses atan2)."""
    q = _as_float(q)
    _check_last(q, 4, "quat_angle", "q")
    n = _safe_norm(q[..., 1:])
    return 2.0 * _safe_atan2(n, jnp.abs(q[..., 0]))


def quat_angle_between(q0: ArrayLike, q1: ArrayLike) -> Float[Array, "*batch"]:
    """Angle in ``[0, π]`` rad of the rotation taking ``q0`` to ``q1`` (geodesic distance)."""
    return quat_angle(quat_mul(quat_conj(q0), q1))


def quat_slerp(q0: ArrayLike, q1: ArrayLike, t: ArrayLike) -> Float[Array, "*batch 4"]:
    """Spherical linear interpolation along the shorter arc, ``t ∈ [0, 1]`` (broadcast)."""
    q0, q1 = _as_float(q0), _as_float(q1)
    t = jnp.asarray(t, dtype=q0.dtype)
    d = quat_mul(quat_conj(q0), q1)
    d = quat_canonical(d)
    rv = quat_log(d)
    rv, t = _broadcast(rv, t, core=(1, 0))
    return quat_mul(q0, quat_exp(t[..., None] * rv))


def quat_to_xyzw(q: ArrayLike) -> Float[Array, "*batch 4"]:
    """Reorder ``(w, x, y, z)`` to scalar-last ``(x, y, z, w)`` (SciPy, ROS, Unity order)."""
    q = _as_float(q)
    _check_last(q, 4, "quat_to_xyzw", "q")
    return jnp.concatenate([q[..., 1:], q[..., :1]], axis=-1)


def quat_from_xyzw(q_xyzw: ArrayLike) -> Float[Array, "*batch 4"]:
    """Reorder scalar-last ``(x, y, z, w)`` into jaxmocap's ``(w, x, y, z)``."""
    q = _as_float(q_xyzw)
    _check_last(q, 4, "quat_from_xyzw", "q_xyzw")
    return jnp.concatenate([q[..., 3:], q[..., :3]], axis=-1)


def quat_from_two_vectors(a: ArrayLike, b: ArrayLike) -> Float[Array, "*batch 4"]:
    """Shortest-arc rotation taking the direction of ``a`` onto that of ``b`` (``(..., 3)``).

    For antiparallel inputs the rotation is π about an axis orthogonal to ``a``.
    """
    a, b = _as_float(a), _as_float(b)
    _check_last(a, 3, "quat_from_two_vectors", "a")
    _check_last(b, 3, "quat_from_two_vectors", "b")
    a, b = _broadcast(a, b, core=(1, 1))
    na = _safe_norm(a, keepdims=True)
    nb = _safe_norm(b, keepdims=True)
    a = a / jnp.where(na > 0, na, 1.0)
    b = b / jnp.where(nb > 0, nb, 1.0)
    d = jnp.sum(a * b, axis=-1, keepdims=True)
    c = jnp.cross(a, b)
    anti = d < -1.0 + 1e3 * _eps(a.dtype)
    # An axis orthogonal to a: cross with the basis vector least aligned with a.
    basis = jnp.eye(3, dtype=a.dtype)
    idx = jnp.argmin(jnp.abs(a), axis=-1)
    ortho = jnp.cross(a, basis[idx])
    q_anti = jnp.concatenate([jnp.zeros_like(d), ortho], axis=-1)
    q_gen = jnp.concatenate([1.0 + d, c], axis=-1)
    return quat_normalize(jnp.where(anti, q_anti, q_gen))


def validate_quaternions(q, name: str = "q", atol: float = 1e-3) -> np.ndarray:
    """Check concrete quaternions outside ``jit``; raise ``ValueError`` naming the bad sample.

    Args:
        q: array-like ``(..., 4)``.
        name: what to call the array in messages (a column or placement name).
        atol: allowed deviation of ``|q|`` from 1.

    Returns:
        ``q`` as a NumPy array, unchanged.
    """
    arr = np.asarray(q)
    if arr.ndim < 1 or arr.shape[-1] != 4:
        raise ValueError(f"{name}: expected quaternions of shape (..., 4), got {arr.shape}")
    flat = arr.reshape(-1, 4)

    def where(i: int) -> str:
        idx = tuple(int(k) for k in np.unravel_index(i, arr.shape[:-1]))
        return str(idx[0]) if len(idx) == 1 else str(idx)

    bad = ~np.all(np.isfinite(flat), axis=-1)
    if bad.any():
        i = int(np.argmax(bad))
        raise ValueError(
            f"{name}: non-finite quaternion at sample {where(i)} "
            f"({flat[i].tolist()}); {int(bad.sum())} such samples"
        )
    dev = np.abs(np.linalg.norm(flat, axis=-1) - 1.0)
    if (dev > atol).any():
        i = int(np.argmax(dev))
        raise ValueError(
            f"{name}: quaternion at sample {where(i)} has norm "
            f"{np.linalg.norm(flat[i]):.6g}, not 1 (tolerance {atol}); normalise it or check "
            "the column order (jaxmocap uses w, x, y, z)"
        )
    return arr


# --------------------------------------------------------------------------------------------
# Euler angles of the method of record
# --------------------------------------------------------------------------------------------


def _elementary(angle: Array, axis: int, xp=jnp) -> Array:
    """Rotation matrices ``(..., 3, 3)`` about coordinate ``axis`` (0, 1, 2), in the array
    namespace ``xp`` (``numpy`` for host-side float64 code)."""
    c, s = xp.cos(angle), xp.sin(angle)
    o, z = xp.ones_like(angle), xp.zeros_like(angle)
    if axis == 0:
        rows = [[o, z, z], [z, c, -s], [z, s, c]]
    elif axis == 1:
        rows = [[c, z, s], [z, o, z], [-s, z, c]]
    else:
        rows = [[c, -s, z], [s, c, z], [z, z, o]]
    return xp.stack([xp.stack(r, axis=-1) for r in rows], axis=-2)


def rot_x(angle_rad: ArrayLike) -> Float[Array, "*batch 3 3"]:
    """Active rotation matrix about ``x`` by ``angle_rad``."""
    return _elementary(_as_float(angle_rad), 0)


def rot_y(angle_rad: ArrayLike) -> Float[Array, "*batch 3 3"]:
    """Active rotation matrix about ``y`` by ``angle_rad``."""
    return _elementary(_as_float(angle_rad), 1)


def rot_z(angle_rad: ArrayLike) -> Float[Array, "*batch 3 3"]:
    """Active rotation matrix about ``z`` by ``angle_rad``."""
    return _elementary(_as_float(angle_rad), 2)


def euler_to_matrix(rpy_rad: ArrayLike) -> Float[Array, "*batch 3 3"]:
    """Body-to-reference attitude matrix ``R = Rz(ψ) Ry(θ) Rx(φ)`` — the paper's ``R_0^g`` (Eq. 2).

    Args:
        rpy_rad: ``(..., 3)`` roll φ, pitch θ, yaw ψ in rad.

    Returns:
        ``(..., 3, 3)`` rotating body-frame vectors into the reference frame. Its transpose is
        the paper's Eq. 1 (:func:`paper_attitude_matrix`).
    """
    e = _as_float(rpy_rad)
    _check_last(e, 3, "euler_to_matrix", "rpy_rad")
    return rot_z(e[..., 2]) @ rot_y(e[..., 1]) @ rot_x(e[..., 0])


def paper_attitude_matrix(rpy_rad: ArrayLike) -> Float[Array, "*batch 3 3"]:
    """The paper's Eq. 1, ``R_g^0`` from (roll φ, pitch θ, yaw ψ), written out element by element.

    ``R_g^0`` maps reference-frame (geographic) vectors into the body frame; it equals
    ``euler_to_matrix(rpy).T``. Kept literal so that it can be checked against the paper.
    """
    e = _as_float(rpy_rad)
    _check_last(e, 3, "paper_attitude_matrix", "rpy_rad")
    cf, sf = jnp.cos(e[..., 0]), jnp.sin(e[..., 0])
    ct, st = jnp.cos(e[..., 1]), jnp.sin(e[..., 1])
    cp, sp = jnp.cos(e[..., 2]), jnp.sin(e[..., 2])
    rows = [
        [cp * ct, ct * sp, -st],
        [-cf * sp + cp * st * sf, cp * cf + sp * st * sf, ct * sf],
        [sp * sf + cp * cf * st, -cp * sf + cf * sp * st, ct * cf],
    ]
    return jnp.stack([jnp.stack(r, axis=-1) for r in rows], axis=-2)


def matrix_to_euler(R: ArrayLike) -> Float[Array, "*batch 3"]:
    """Roll, pitch, yaw (rad) of ``R = Rz(ψ) Ry(θ) Rx(φ)``: the paper's Eq. 10, corrected.

    Eq. 10 as printed names ``θ2`` twice and uses ``arctan`` of a ratio, which loses the
    quadrant (a yaw of 135° comes back as −45°). Here, with ``A = R``::

        pitch θ = atan2(−A31, sqrt(A32² + A33²))    ∈ [−π/2, π/2]
        yaw   ψ = atan2(A21, A11)                   ∈ (−π, π]
        roll  φ = atan2(A32, A33)                   ∈ (−π, π]

    At gimbal lock (``cos θ`` below ``sqrt(eps)``) roll and yaw are not separable; roll is set
    to 0 and yaw carries the whole rotation about the vertical, ``ψ = atan2(−A12, A22)`` (the
    same choice as SciPy). Values and gradients stay finite there.

    Returns:
        ``(..., 3)`` ``(roll, pitch, yaw)``.
    """
    R = _as_float(R)
    _check_mat(R, "matrix_to_euler", "R")
    r11, r12 = R[..., 0, 0], R[..., 0, 1]
    r21, r22 = R[..., 1, 0], R[..., 1, 1]
    r31, r32, r33 = R[..., 2, 0], R[..., 2, 1], R[..., 2, 2]
    cos_pitch = _safe_norm(jnp.stack([r32, r33], axis=-1))
    lock = cos_pitch < jnp.sqrt(_eps(R.dtype))
    pitch = _safe_atan2(-r31, cos_pitch)
    roll = jnp.where(lock, 0.0, _safe_atan2(jnp.where(lock, 0.0, r32), jnp.where(lock, 1.0, r33)))
    yaw_free = _safe_atan2(jnp.where(lock, 0.0, r21), jnp.where(lock, 1.0, r11))
    yaw_lock = _safe_atan2(jnp.where(lock, -r12, 0.0), jnp.where(lock, r22, 1.0))
    yaw = jnp.where(lock, yaw_lock, yaw_free)
    return jnp.stack([roll, pitch, yaw], axis=-1)


def quat_from_euler(rpy_rad: ArrayLike) -> Float[Array, "*batch 4"]:
    """Quaternion of ``Rz(ψ) Ry(θ) Rx(φ)`` from ``(..., 3)`` roll, pitch, yaw in rad."""
    e = _as_float(rpy_rad)
    _check_last(e, 3, "quat_from_euler", "rpy_rad")
    o = jnp.zeros_like(e[..., 0])
    half = 0.5 * e
    qx = jnp.stack([jnp.cos(half[..., 0]), jnp.sin(half[..., 0]), o, o], axis=-1)
    qy = jnp.stack([jnp.cos(half[..., 1]), o, jnp.sin(half[..., 1]), o], axis=-1)
    qz = jnp.stack([jnp.cos(half[..., 2]), o, o, jnp.sin(half[..., 2])], axis=-1)
    return quat_mul(qz, quat_mul(qy, qx))


def quat_to_euler(q: ArrayLike) -> Float[Array, "*batch 3"]:
    """Roll, pitch, yaw (rad) of a unit quaternion; see :func:`matrix_to_euler`."""
    return matrix_to_euler(quat_to_matrix(q))
