"""Joint rotations, joint angles, forward kinematics and vector plane angles of the 7-segment model.

The main input is the stack of world orientations of the seven segments,
``q_world_segment`` of shape ``(..., 7, 4)`` in ``jaxmocap.conventions.SEGMENTS`` order
(``pelvis, thigh_l, shank_l, foot_l, thigh_r, shank_r, foot_r``), ``(w, x, y, z)``, each rotating
segment-frame vectors into the ENU world. Every function is pure JAX, batched over any leading
axes (time, trials, ...), follows the input dtype, and is ``jit``/``vmap``/``grad``-able. Shapes
are checked at trace time (``ValueError`` naming the argument); values are checked outside
``jit`` by :func:`check_orientations` and :func:`jaxmocap.validate_skeleton`.

References:
    - Method of record: Gong & Ding, lower-body kinematic model (joint rotations Eq. 5-9, Euler
      angles Eq. 10, vector plane angles Eq. 12); see ``shared/seed``.
    - Joint coordinate system: E. S. Grood, W. J. Suntay, J. Biomech. Eng. 105 (1983) 136-144,
      doi:10.1115/1.3138397; G. Wu et al., J. Biomech. 35 (2002) 543-548,
      doi:10.1016/S0021-9290(01)00222-6.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ._conventions import JOINT_ANGLE_NAMES, JOINT_CHILD, JOINT_PARENT, JOINTS, SEGMENTS
from ._custom_types import Array, ArrayLike, Float
from ._rotations import (
    _safe_norm,
    matrix_to_euler,
    quat_conj,
    quat_mul,
    quat_to_matrix,
    validate_quaternions,
)
from ._skeleton import Skeleton

__all__ = [
    "JointCentres",
    "stack_segments",
    "unstack_segments",
    "check_orientations",
    "joint_rotations",
    "joint_rotation_matrices",
    "joint_angles",
    "joint_angle_columns",
    "cardan_yxz",
    "forward_kinematics",
    "pelvis_from_anchor",
    "vector_plane_angles",
    "vector_plane_angles_signed",
    "ANCHOR_POINTS",
]

_PARENT_IDX = tuple(SEGMENTS.index(s) for s in JOINT_PARENT)
_CHILD_IDX = tuple(SEGMENTS.index(s) for s in JOINT_CHILD)
# per side [left, right]: indices of thigh, shank, foot in SEGMENTS
_LEG = {
    side: tuple(SEGMENTS.index(f"{seg}_{side}") for seg in ("thigh", "shank", "foot"))
    for side in ("l", "r")
}


def _take(x: Array, idx: tuple[int, ...], axis: int) -> Array:
    """``x[..., idx, ...]`` for static ``idx`` by slices and one concatenate.

    XLA lowers fancy indexing to a gather, which on CPU cost more than the whole rotation
    algebra here (measured: 0.9 vs 3+ M joint rotations/s); contiguous runs become slices.
    """
    runs: list[tuple[int, int]] = []
    for i in idx:
        if runs and runs[-1][1] == i:
            runs[-1] = (runs[-1][0], i + 1)
        else:
            runs.append((i, i + 1))
    ax = axis % x.ndim
    parts = [jax.lax.slice_in_dim(x, a, b, axis=ax) for a, b in runs]
    return parts[0] if len(parts) == 1 else jnp.concatenate(parts, axis=ax)


# Maclaurin coefficients of (atan(u) - u) / u³ = sum_k (-1)^k z^(k-1) / (2k+1), z = u², k >= 1.
# After reducing |u| <= tan(π/8) (z <= 0.1716) eighteen terms leave a truncation error below
# 0.1716^18 / 39 ≈ 4e-16 in the series, i.e. < 3e-17 rad in the angle (float64 rounding).
_ATAN_COEFFS = tuple((-1.0) ** k / (2 * k + 1) for k in range(18, 0, -1))  # Horner order
_TAN_PI_8 = math.tan(math.pi / 8)


@jax.custom_jvp
def _atan2(y: Array, x: Array) -> Array:
    """``atan2(y, x)`` from elementwise arithmetic, with the exact derivative.

    XLA's CPU ``atan2`` is a scalar library call (measured ~65-70 ns per element on this
    machine, ~95% of the joint-angle time); this form is a handful of fused multiply-adds:
    octant reduction to ``t = min/max ∈ [0, 1]``, then ``atan t = π/4 + atan((t-1)/(t+1))`` for
    ``t > tan(π/8)``, then the Maclaurin series above. Agrees with ``numpy.arctan2`` to a few ulp
    (tested), including signed zeros of ``y``. ``atan2(0, 0)`` is 0 with a zero gradient (as
    ``_safe_atan2``), so it is safe inside double-``where`` branches.
    """
    ax, ay = jnp.abs(x), jnp.abs(y)
    mx, mn = jnp.maximum(ax, ay), jnp.minimum(ax, ay)
    zero = mx <= 0.0
    t = mn / jnp.where(zero, 1.0, mx)  # [0, 1]
    big = t > _TAN_PI_8
    u = jnp.where(big, (t - 1.0) / (t + 1.0), t)  # |u| <= tan(π/8)
    z = u * u
    poly = jnp.full_like(z, _ATAN_COEFFS[0])
    for c in _ATAN_COEFFS[1:]:
        poly = poly * z + c
    r = u + u * z * poly
    r = jnp.where(big, r + math.pi / 4, r)  # atan(t) ∈ [0, π/4]
    r = jnp.where(ay > ax, math.pi / 2 - r, r)  # angle of (|x|, |y|) ∈ [0, π/2]
    r = jnp.where(jnp.signbit(x), math.pi - r, r)  # signbit: atan2(±0, -0) = ±π like numpy
    return jnp.where(jnp.signbit(y), -r, r)


@_atan2.defjvp
def _atan2_jvp(primals, tangents):
    y, x = primals
    dy, dx = tangents
    d2 = x * x + y * y
    zero = d2 <= 0.0
    return _atan2(y, x), jnp.where(zero, 0.0, (x * dy - y * dx) / jnp.where(zero, 1.0, d2))


def _columns(q: Array) -> tuple[list[Array], list[Array], list[Array]]:
    """Columns of the rotation matrix of unit quaternions ``(..., 4)``, each a list of 3
    component arrays ``(...)``: ``R e_x``, ``R e_y``, ``R e_z`` (elementwise, no 3×3 products)."""
    w, x, y, z = (q[..., i] for i in range(4))
    xx, yy, zz = x * x, y * y, z * z
    xy, xz, yz = x * y, x * z, y * z
    wx, wy, wz = w * x, w * y, w * z
    c0 = [1.0 - 2.0 * (yy + zz), 2.0 * (xy + wz), 2.0 * (xz - wy)]
    c1 = [2.0 * (xy - wz), 1.0 - 2.0 * (xx + zz), 2.0 * (yz + wx)]
    c2 = [2.0 * (xz + wy), 2.0 * (yz - wx), 1.0 - 2.0 * (xx + yy)]
    return c0, c1, c2


ANCHOR_POINTS: tuple[str, ...] = ("hip", "knee", "ankle", "toe", "heel", "sole")
"""Points of a leg that :func:`pelvis_from_anchor` can hold fixed (``sole``: below the ankle)."""


class JointCentres(NamedTuple):
    """World positions (m, ENU) of the joint centres and foot points, each ``(..., 2, 3)``.

    Axis ``-2`` is the side ``[left, right]``. ``toe`` and ``heel`` are on the sole.
    """

    hip: Float[Array, "*batch 2 3"]
    knee: Float[Array, "*batch 2 3"]
    ankle: Float[Array, "*batch 2 3"]
    toe: Float[Array, "*batch 2 3"]
    heel: Float[Array, "*batch 2 3"]


# --------------------------------------------------------------------------------------------
# Input handling
# --------------------------------------------------------------------------------------------


def _as_float(x: ArrayLike) -> Array:
    x = jnp.asarray(x)
    if not jnp.issubdtype(x.dtype, jnp.floating):
        x = x.astype(jnp.result_type(float))
    return x


def _check_q(q: ArrayLike, fn: str, name: str = "q_world_segment") -> Array:
    q = _as_float(q)
    if q.ndim < 2 or q.shape[-2:] != (len(SEGMENTS), 4):
        raise ValueError(
            f"{fn}: {name} must have shape (..., {len(SEGMENTS)}, 4) (segments {SEGMENTS}, "
            f"w x y z), got {tuple(q.shape)}"
        )
    return q


def _check_skeleton(sk: Skeleton, fn: str) -> None:
    if not isinstance(sk, Skeleton):
        raise ValueError(f"{fn}: skeleton must be a jaxmocap.Skeleton, got {type(sk).__name__}")
    for f in ("thigh_m", "shank_m", "foot_m", "heel_m", "ankle_height_m"):
        s = jnp.shape(getattr(sk, f))
        if len(s) < 1 or s[-1] != 2:
            raise ValueError(f"{fn}: skeleton.{f} must have shape (..., 2) [left, right], got {s}")


def _lift(x: Array, batch: tuple[int, ...], core: int) -> Array:
    """Broadcast ``x`` of shape ``(*b, *core_dims)`` against ``batch`` explicitly (rank-safe)."""
    xb = x.shape[: x.ndim - core]
    if len(xb) > len(batch):
        raise ValueError(
            f"skeleton batch shape {xb} has more axes than the orientations' batch {batch}"
        )
    x = jnp.reshape(x, (1,) * (len(batch) - len(xb)) + x.shape)
    return jnp.broadcast_to(x, batch + x.shape[x.ndim - core :])


def stack_segments(
    q_by_segment: Mapping[str, ArrayLike], *, fill_identity: bool = False
) -> Float[Array, "*batch 7 4"]:
    """Stack ``{segment: (..., 4)}`` into ``(..., 7, 4)`` in ``SEGMENTS`` order.

    Args:
        q_by_segment: one quaternion array per segment name, all with the same batch shape.
        fill_identity: put the identity where a segment is missing instead of raising.

    Raises:
        ValueError: unknown names, missing segments (unless ``fill_identity``), shape mismatch.
    """
    unknown = sorted(set(q_by_segment) - set(SEGMENTS))
    if unknown:
        raise ValueError(f"stack_segments: unknown segment(s) {unknown}; known: {SEGMENTS}")
    missing = [s for s in SEGMENTS if s not in q_by_segment]
    if missing and not fill_identity:
        raise ValueError(
            f"stack_segments: missing segment(s) {missing} (pass fill_identity=True to use the "
            "identity for them)"
        )
    arrays = {s: _as_float(v) for s, v in q_by_segment.items()}
    if not arrays:
        raise ValueError("stack_segments: no segments given")
    shapes = {s: a.shape for s, a in arrays.items()}
    first = next(iter(shapes.values()))
    if any(sh != first for sh in shapes.values()) or first[-1:] != (4,):
        raise ValueError(f"stack_segments: every entry must have the same shape (..., 4); {shapes}")
    dtype = jnp.result_type(*arrays.values())
    ident = jnp.zeros(first, dtype).at[..., 0].set(1.0)
    return jnp.stack([arrays.get(s, ident).astype(dtype) for s in SEGMENTS], axis=-2)


def unstack_segments(q_world_segment: ArrayLike) -> dict[str, Float[Array, "*batch 4"]]:
    """Inverse of :func:`stack_segments`: ``(..., 7, 4)`` → ``{segment: (..., 4)}``."""
    q = _check_q(q_world_segment, "unstack_segments")
    return {s: q[..., i, :] for i, s in enumerate(SEGMENTS)}


def check_orientations(
    q_world_segment: ArrayLike, *, atol: float = 1e-3, name: str = "q_world_segment"
) -> np.ndarray:
    """Check concrete segment orientations outside ``jit``; raise naming the segment and sample.

    Flags a wrong shape, non-finite quaternions and quaternions whose norm differs from 1 by more
    than ``atol`` (via :func:`jaxmocap.rotations.validate_quaternions`), e.g.
    ``q_world_segment[shank_r]: non-finite quaternion at sample (41,) ...``.

    Returns:
        the input as a NumPy array, unchanged.
    """
    arr = np.asarray(q_world_segment)
    if arr.ndim < 2 or arr.shape[-2:] != (len(SEGMENTS), 4):
        raise ValueError(
            f"check_orientations: {name} must have shape (..., {len(SEGMENTS)}, 4), got {arr.shape}"
        )
    for i, s in enumerate(SEGMENTS):
        validate_quaternions(arr[..., i, :], name=f"{name}[{s}]", atol=atol)
    return arr


# --------------------------------------------------------------------------------------------
# Joint rotations and angles
# --------------------------------------------------------------------------------------------


def joint_rotations(q_world_segment: ArrayLike) -> Float[Array, "*batch 6 4"]:
    """Relative rotation of each joint's child in its parent: ``q_parent_child``.

    ``q_parent_child = q_world_parent⁻¹ ⊗ q_world_child`` — the quaternion form of the paper's
    Eq. 5-9, ``R_child^parent = (R_parent^world)ᵀ R_child^world``. Joints in
    ``conventions.JOINTS`` order (``hip_l, knee_l, ankle_l, hip_r, knee_r, ankle_r``).

    Args:
        q_world_segment: ``(..., 7, 4)`` unit quaternions, segment → world.

    Returns:
        ``(..., 6, 4)`` unit quaternions, child → parent frame.
    """
    q = _check_q(q_world_segment, "joint_rotations")
    return quat_mul(quat_conj(_take(q, _PARENT_IDX, -2)), _take(q, _CHILD_IDX, -2))


def joint_rotation_matrices(q_world_segment: ArrayLike) -> Float[Array, "*batch 6 3 3"]:
    """The paper's Eq. 8 literally: ``R_1^0 = (R_0^g)ᵀ R_1^g`` per joint, on matrices.

    Args:
        q_world_segment: ``(..., 7, 4)``.

    Returns:
        ``(..., 6, 3, 3)`` ``R_parent_child`` (child-frame vectors into the parent frame).
    """
    q = _check_q(q_world_segment, "joint_rotation_matrices")
    R = quat_to_matrix(q)
    Rp = _take(R, _PARENT_IDX, -3)
    Rc = _take(R, _CHILD_IDX, -3)
    return jnp.swapaxes(Rp, -1, -2) @ Rc


def cardan_yxz(R: ArrayLike) -> Float[Array, "*batch 3"]:
    """Angles ``(a, b, c)`` of ``R = Ry(a) Rx(b) Rz(c)`` (intrinsic y, then x', then z''), rad.

    ``a ∈ (−π, π]`` about the parent's ``y`` (medio-lateral) axis, ``b ∈ [−π/2, π/2]`` about the
    floating axis, ``c ∈ (−π, π]`` about the child's ``z`` (long) axis; SciPy's
    ``Rotation.from_matrix(R).as_euler("YXZ")``. Writing ``R`` out::

        R = [[ca cc + sa sb sc, sa sb cc − ca sc, sa cb],
             [cb sc,            cb cc,            −sb  ],
             [ca sb sc − sa cc, sa sc + ca sb cc, ca cb]]

    so ``b = atan2(−R12, hypot(R10, R11))``, ``a = atan2(R02, R22)``, ``c = atan2(R10, R11)``.
    At gimbal lock (``cos b < sqrt(eps)``, the floating axis undefined) ``c`` is set to 0 and
    ``a = atan2(−R20, R00)`` carries the combined rotation; the double-``where`` keeps the
    unused branch's gradient finite.
    """
    R = _as_float(R)
    if R.ndim < 2 or R.shape[-2:] != (3, 3):
        raise ValueError(f"cardan_yxz: R must have shape (..., 3, 3), got {tuple(R.shape)}")
    return _cardan_yxz_entries(
        R[..., 0, 0],
        R[..., 0, 2],
        R[..., 1, 0],
        R[..., 1, 1],
        R[..., 1, 2],
        R[..., 2, 0],
        R[..., 2, 2],
    )


def _cardan_yxz_entries(r00, r02, r10, r11, r12, r20, r22) -> Array:
    """:func:`cardan_yxz` from the seven matrix entries it needs (each ``(...)``)."""
    sq = r10 * r10 + r11 * r11
    # cos b = hypot(R10, R11); sqrt' is infinite at 0 (gimbal lock): evaluate on 1 there
    zero = sq <= jnp.finfo(sq.dtype).tiny
    cos_b = jnp.where(zero, 0.0, jnp.sqrt(jnp.where(zero, 1.0, sq)))
    lock = cos_b < jnp.sqrt(jnp.finfo(sq.dtype).eps)
    # (-R12, cos b) is a unit vector for a rotation: atan2 never sees (0, 0)
    b = _atan2(-r12, cos_b)
    # free: (R02, R22) = cos b (sin a, cos a); at lock (-R20, R00) is a unit vector: one atan2
    # whose arguments never both vanish
    a = _atan2(jnp.where(lock, -r20, r02), jnp.where(lock, r00, r22))
    # (R10, R11) = cos b (sin c, cos c) vanishes at lock: double where keeps the gradient finite
    c = jnp.where(lock, 0.0, _atan2(jnp.where(lock, 0.0, r10), jnp.where(lock, 1.0, r11)))
    return jnp.stack([a, b, c], axis=-1)


# Sign of each clinical angle relative to (a, b, c) of cardan_yxz, per joint in JOINTS order.
# Segment frames: x forward, y left, z up; the segment vector proximal->distal is -z.
#  flexion: Ry(a) with a > 0 moves -z backwards; hip flexion (knee forward) and ankle
#   dorsiflexion (toe up: Ry(a) with a > 0 moves +x down) are therefore -a; knee flexion
#   (ankle backward) is +a. Same on both sides (y points left on both legs).
#  adduction: Rx(b) with b > 0 moves -z towards +y (left) and lifts the left edge of the foot:
#   medial for the right leg (+b), lateral for the left (-b). At the ankle this is inversion.
#  rotation: Rz(c) with c > 0 turns +x towards +y (left): internal for the right leg (+c),
#   external for the left (-c).
_SIGNS = np.array(
    [
        [-1.0, -1.0, -1.0],  # hip_l
        [+1.0, -1.0, -1.0],  # knee_l
        [-1.0, -1.0, -1.0],  # ankle_l
        [-1.0, +1.0, +1.0],  # hip_r
        [+1.0, +1.0, +1.0],  # knee_r
        [-1.0, +1.0, +1.0],  # ankle_r
    ]
)


_CONVENTIONS = ("isb", "paper")


def joint_angles(
    q_world_segment: ArrayLike, *, convention: str = "isb", degrees: bool = False
) -> Float[Array, "*batch 6 3"]:
    """Three angles per joint of ``R_parent_child``, in one of two conventions.

    ``convention="isb"`` (the default): clinical angles ``(flexion, adduction, internal
    rotation)``, an ISB-style joint coordinate system (Grood & Suntay 1983,
    doi:10.1115/1.3138397; Wu et al. 2002, doi:10.1016/S0021-9290(01)00222-6) as a Cardan
    ``y-x'-z''`` sequence of ``R_parent_child`` (:func:`cardan_yxz`): first about the parent's
    medio-lateral ``y`` axis (flexion), then about the floating (antero-posterior) axis
    (adduction), then about the child's long ``z`` axis (rotation). Signs, on both sides (the
    left side is mirrored):

    - flexion > 0: hip flexion (knee ahead of the hip), knee flexion, ankle dorsiflexion;
    - adduction > 0: the distal segment moves towards the midline (at the knee: varus; at the
      ankle: inversion, the medial edge of the foot up);
    - rotation > 0: internal rotation (the child's forward axis turns towards the midline; at
      the ankle: toe-in / foot adduction).

    Neutral standing (all segment frames aligned) gives zeros. Gimbal lock is at adduction
    ±90°, far outside human range.

    ``convention="paper"``: the method paper's three Euler angles (Eq. 10, corrected)
    ``(roll φ, pitch θ, yaw ψ)`` of ``R_parent_child = Rz(ψ) Ry(θ) Rx(φ)`` by
    :func:`jaxmocap.rotations.matrix_to_euler` (the paper's ``θ3, θ1, θ2`` for the hip, and so
    on), the same signs on both sides. Pitch is in ``[-π/2, π/2]``; at gimbal lock (pitch ±90°,
    e.g. a hip flexed 90°: the segment ``y`` axis is the pitch axis) roll is set to 0, and
    values and gradients stay finite.

    ``convention`` and ``degrees`` are Python values that choose the computation: under
    ``jax.jit`` bind them first (``jax.jit(functools.partial(joint_angles, degrees=True))``) or
    name them in ``static_argnames``.

    Args:
        q_world_segment: ``(..., 7, 4)`` unit quaternions, segment → world.
        convention: ``"isb"`` (clinical) or ``"paper"`` (ZYX Euler), see above.
        degrees: return degrees instead of radians.

    Returns:
        ``(..., 6, 3)`` in ``JOINTS`` order; for ``"isb"`` in ``JOINT_ANGLE_NAMES`` order (see
        :func:`joint_angle_columns` for the flat column names).
    """
    if convention not in _CONVENTIONS:
        raise ValueError(
            f"joint_angles: convention must be one of {_CONVENTIONS}, got {convention!r}"
        )
    q = _check_q(q_world_segment, "joint_angles")
    ang = _isb_angles(q) if convention == "isb" else _paper_angles(q)
    return jnp.rad2deg(ang) if degrees else ang


def _paper_angles(q: Array) -> Array:
    """``joint_angles(q, convention="paper")`` in rad, ``q`` checked."""
    # R_parent_child from the relative quaternion: the same matrix as Eq. 8 (tested), without
    # batched 3x3 products, which XLA runs slowly on CPU
    rel = jax.lax.optimization_barrier(joint_rotations(q))
    return matrix_to_euler(quat_to_matrix(rel))


def _isb_angles(q: Array) -> Array:
    """``joint_angles(q, convention="isb")`` in rad, ``q`` checked."""
    # the entries of R_parent_child straight from the relative quaternion (elementwise; the
    # same matrix as Eq. 8, tested), not through batched 3x3 products
    # (the barriers stop XLA from fusing everything into the output loop, which recomputed the
    # relative quaternion and all three angles for every output element: 2.2x CPU time)
    rel = jax.lax.optimization_barrier(joint_rotations(q))
    (r00, r10, r20), (_, r11, _), (r02, r12, r22) = _columns(rel)
    abc = _cardan_yxz_entries(r00, r02, r10, r11, r12, r20, r22)
    abc = jnp.stack(jax.lax.optimization_barrier(tuple(abc[..., k] for k in range(3))), axis=-1)
    return abc * jnp.broadcast_to(jnp.asarray(_SIGNS, dtype=abc.dtype), abc.shape)


def _deprecated(old: str, new: str) -> None:
    import warnings

    warnings.warn(
        f"jaxmocap.{old}(q) is jaxmocap.{new} now; the old name will go",
        FutureWarning,
        stacklevel=3,
    )


def joint_angles_deg(q_world_segment: ArrayLike) -> Float[Array, "*batch 6 3"]:
    """Deprecated: ``joint_angles(q, degrees=True)``."""
    _deprecated("joint_angles_deg", "joint_angles(q, degrees=True)")
    return joint_angles(q_world_segment, degrees=True)


def joint_angles_paper(q_world_segment: ArrayLike) -> Float[Array, "*batch 6 3"]:
    """Deprecated: ``joint_angles(q, convention="paper")``."""
    _deprecated("joint_angles_paper", 'joint_angles(q, convention="paper")')
    return joint_angles(q_world_segment, convention="paper")


def joint_angle_columns() -> tuple[str, ...]:
    """The 18 column names ``<joint>_<l|r>_<flexion|adduction|rotation>_deg``.

    In the order of ``joint_angles(q, degrees=True).reshape(..., 18)`` (joint-major), e.g.
    ``hip_l_flexion_deg, hip_l_adduction_deg, hip_l_rotation_deg, knee_l_flexion_deg, ...``.
    """
    return tuple(f"{j}_{a}_deg" for j in JOINTS for a in JOINT_ANGLE_NAMES)


# --------------------------------------------------------------------------------------------
# Forward kinematics
# --------------------------------------------------------------------------------------------


def _side_length(x: ArrayLike, side: int, batch: tuple[int, ...], dtype) -> Array:
    """``x[..., side]`` of a ``(*b, 2)`` skeleton leaf, broadcast explicitly to ``batch``."""
    return _lift(jnp.asarray(x, dtype)[..., side], batch, 0)


def _chain(sk: Skeleton, q: Array, points: tuple[str, ...] = ANCHOR_POINTS) -> dict[str, Array]:
    """Positions relative to the pelvis origin, world frame, ``(..., 2, 3)`` each.

    Written on components: ``R (0, 0, -L) = -L R e_z`` etc., so every offset is a column of a
    rotation matrix times a length (elementwise arithmetic that XLA fuses; the quaternion-
    rotation form with cross products ran ~3x slower on CPU).
    """
    batch = q.shape[:-2]
    dt = q.dtype
    _, p1, _ = _columns(q[..., 0, :])
    half_w = _lift(jnp.asarray(sk.hip_width_m, dt), batch, 0) * 0.5
    out: dict[str, list[list[Array]]] = {k: [] for k in ANCHOR_POINTS}
    for i, side in enumerate(("l", "r")):
        it, ish, ift = _LEG[side]
        thigh = _side_length(sk.thigh_m, i, batch, dt)
        shank = _side_length(sk.shank_m, i, batch, dt)
        ah = _side_length(sk.ankle_height_m, i, batch, dt)
        y = half_w if side == "l" else -half_w  # left hip at +y, right at -y
        _, _, t2 = _columns(q[..., it, :])
        _, _, s2 = _columns(q[..., ish, :])
        f0, _, f2 = _columns(q[..., ift, :])
        hip = [y * p1[k] for k in range(3)]
        knee = [hip[k] - thigh * t2[k] for k in range(3)]
        ankle = [knee[k] - shank * s2[k] for k in range(3)]
        sole = [ankle[k] - ah * f2[k] for k in range(3)]
        out["hip"].append(hip)
        out["knee"].append(knee)
        out["ankle"].append(ankle)
        out["sole"].append(sole)
        if "toe" in points:
            foot = _side_length(sk.foot_m, i, batch, dt)
            out["toe"].append([sole[k] + foot * f0[k] for k in range(3)])
        if "heel" in points:
            heel = _side_length(sk.heel_m, i, batch, dt)
            out["heel"].append([sole[k] - heel * f0[k] for k in range(3)])
    return {k: jnp.stack([jnp.stack(v, axis=-1) for v in out[k]], axis=-2) for k in points}


def forward_kinematics(
    skeleton: Skeleton, q_world_segment: ArrayLike, pelvis_pos_m: ArrayLike
) -> JointCentres:
    """World positions of hip, knee, ankle, toe and heel of both legs.

    With ``R_s`` the rotation of segment ``s`` and ``w`` the hip width::

        hip   = pelvis + R_pelvis (0, ±w/2, 0)       (+ left, − right)
        knee  = hip    + R_thigh  (0, 0, −thigh)
        ankle = knee   + R_shank  (0, 0, −shank)
        toe   = ankle  + R_foot   (foot, 0, −ankle_height)
        heel  = ankle  + R_foot   (−heel, 0, −ankle_height)

    Args:
        skeleton: segment lengths; leaves may carry leading batch axes that broadcast by NumPy
            rules (done explicitly) against the orientations' batch, e.g. one skeleton per
            trial with ``q`` of shape ``(trials, T, 7, 4)`` needs leaves ``(trials, 1, 2)``;
            usually one ``vmap``s over trials instead.
        q_world_segment: ``(..., 7, 4)`` unit quaternions, segment → world (ENU). They are not
            renormalised (a norm of ``1 + e`` scales offsets by about ``1 + 2e``); check
            recorded data with :func:`check_orientations`.
        pelvis_pos_m: ``(..., 3)`` world position of the pelvis origin (midpoint of the hip
            joint centres), m; broadcast against the orientations' batch.

    Returns:
        :class:`JointCentres`, each field ``(..., 2, 3)`` ``[left, right]``, world metres.
    """
    q = _check_q(q_world_segment, "forward_kinematics")
    _check_skeleton(skeleton, "forward_kinematics")
    p = jnp.asarray(pelvis_pos_m, dtype=q.dtype)
    if p.ndim < 1 or p.shape[-1] != 3:
        raise ValueError(
            f"forward_kinematics: pelvis_pos_m must have shape (..., 3), got {tuple(p.shape)}"
        )
    batch = jnp.broadcast_shapes(q.shape[:-2], p.shape[:-1])
    q = jnp.broadcast_to(q, batch + q.shape[-2:])
    p = jnp.broadcast_to(p, batch + (3,))
    rel = _chain(skeleton, q, JointCentres._fields)
    p2 = jnp.broadcast_to(p[..., None, :], batch + (2, 3))
    return JointCentres(*(p2 + rel[k] for k in JointCentres._fields))


def pelvis_from_anchor(
    skeleton: Skeleton,
    q_world_segment: ArrayLike,
    anchor_pos_m: ArrayLike,
    side: str | int | ArrayLike,
    point: str = "sole",
) -> Float[Array, "*batch 3"]:
    """Pelvis position that puts a point of one leg at a world-fixed position (inverse chain).

    ``pelvis = anchor − (point − pelvis)`` with the chain of :func:`forward_kinematics`; the
    displacement code holds the stance foot fixed this way.

    Args:
        skeleton: segment lengths.
        q_world_segment: ``(..., 7, 4)``.
        anchor_pos_m: ``(..., 3)`` world position of the anchored point, m.
        side: ``"l"``/``"r"`` (or ``0``/``1``), static; or an integer array broadcastable to the
            batch (``0`` left, ``1`` right) to switch the anchored leg per sample under ``jit``.
        point: one of :data:`ANCHOR_POINTS` (static): ``hip``, ``knee``, ``ankle``, ``toe``,
            ``heel`` or ``sole`` (the point on the sole below the ankle, ``(0, 0, −ankle_height)``
            in the foot frame).

    Returns:
        ``(..., 3)`` world pelvis position, m.
    """
    q = _check_q(q_world_segment, "pelvis_from_anchor")
    _check_skeleton(skeleton, "pelvis_from_anchor")
    if point not in ANCHOR_POINTS:
        raise ValueError(f"pelvis_from_anchor: point must be one of {ANCHOR_POINTS}, got {point!r}")
    a = jnp.asarray(anchor_pos_m, dtype=q.dtype)
    if a.ndim < 1 or a.shape[-1] != 3:
        raise ValueError(
            f"pelvis_from_anchor: anchor_pos_m must have shape (..., 3), got {tuple(a.shape)}"
        )
    rel = _chain(skeleton, q, (point,))[point]  # (..., 2, 3)
    if isinstance(side, str):
        if side not in ("l", "r"):
            raise ValueError(f"pelvis_from_anchor: side must be 'l' or 'r', got {side!r}")
        off = rel[..., 0 if side == "l" else 1, :]
    elif isinstance(side, int | np.integer) and not isinstance(side, bool):
        if side not in (0, 1):
            raise ValueError(f"pelvis_from_anchor: side must be 0 (left) or 1 (right), got {side}")
        off = rel[..., int(side), :]
    else:
        s = jnp.asarray(side)
        if not jnp.issubdtype(s.dtype, jnp.integer) and s.dtype != jnp.bool_:
            raise ValueError(
                f"pelvis_from_anchor: a side array must be integer (0 left, 1 right), got {s.dtype}"
            )
        batch = jnp.broadcast_shapes(rel.shape[:-2], s.shape)
        s = jnp.broadcast_to(s, batch)
        rel = jnp.broadcast_to(rel, batch + (2, 3))
        off = jnp.where((s == 1)[..., None], rel[..., 1, :], rel[..., 0, :])
    batch = jnp.broadcast_shapes(off.shape[:-1], a.shape[:-1])
    return jnp.broadcast_to(a, batch + (3,)) - jnp.broadcast_to(off, batch + (3,))


# --------------------------------------------------------------------------------------------
# Vector plane angles (paper Eq. 12)
# --------------------------------------------------------------------------------------------


def _segment_axes(q: Array) -> Array:
    """World ``z`` axes (``R e_z``) of thigh and shank, ``(..., 2 sides, 2 [thigh, shank], 3)``.

    The segment vector proximal → distal is ``v = R (0, 0, -L) = -L R e_z``; with ``L > 0`` the
    angles below depend on its direction only, so the lengths drop out.
    """
    axes = []
    for side in ("l", "r"):
        it, ish, _ = _LEG[side]
        axes.append(
            jnp.stack([jnp.stack(_columns(q[..., i, :])[2], axis=-1) for i in (it, ish)], -2)
        )
    return jnp.stack(axes, axis=-3)


def vector_plane_angles(
    skeleton: Skeleton, q_world_segment: ArrayLike
) -> Float[Array, "*batch 2 2"]:
    """The paper's Eq. 12: angle δ between each thigh/shank vector and the downward vertical.

    The segment vector is ``v = Q ⊗ r0 ⊗ Q⁻¹`` with ``r0`` proximal → distal (``(0, 0, −L)`` in
    the segment frame). The paper writes ``δ = arccos(v_z / |r|)`` in a down-pointing frame; in
    ENU that is ``arccos(−v_z / |v|)``. It is computed here as
    ``δ = atan2(|v_horizontal|, −v_z) ∈ [0, π]``: arccos has an infinite derivative at 1, i.e.
    at δ = 0 (standing straight), whereas this form is accurate there, and with a safe norm its
    gradient at exactly δ = 0 is 0 (a subgradient of the cone ``|δ|``), never ``nan``. The
    lengths cancel (the skeleton only fixes the sign convention of ``r0``), so the result does
    not depend on them.

    Args:
        skeleton: segment lengths (not used numerically; kept so that all model functions take
            the same arguments).
        q_world_segment: ``(..., 7, 4)``.

    Returns:
        ``(..., 2, 2)``: axis ``-2`` side ``[left, right]``, axis ``-1`` ``[thigh, shank]``; rad.
    """
    q = _check_q(q_world_segment, "vector_plane_angles")
    _check_skeleton(skeleton, "vector_plane_angles")
    ez = _segment_axes(q)  # v = -L ez: horizontal |v_h| = L |ez_h|, -v_z = L ez_z
    horiz = _safe_norm(ez[..., :2])
    return _atan2(horiz, ez[..., 2])


def vector_plane_angles_signed(
    skeleton: Skeleton, q_world_segment: ArrayLike, heading_rad: ArrayLike
) -> Float[Array, "*batch 2 2"]:
    """Signed thigh/shank angles from the downward vertical in the walker's sagittal plane.

    ``δ_s = atan2(v · h, −v_z) ∈ (−π, π]`` with ``h = (cos ψ, sin ψ, 0)`` the heading direction:
    the angle of the segment vector projected onto the vertical plane containing the heading,
    positive when the distal end is ahead of the proximal end along the heading (a thigh swung
    forward, ``δ_s > 0``). It equals ``±`` :func:`vector_plane_angles` for motion in that plane
    and is smooth at δ = 0 (no norm involved).

    Args:
        skeleton: segment lengths (not used numerically, see :func:`vector_plane_angles`).
        q_world_segment: ``(..., 7, 4)``.
        heading_rad: ``(...)`` heading ψ, counter-clockwise from ``+x`` (east), broadcastable
            to the orientations' batch (e.g. the pelvis heading per sample).

    Returns:
        ``(..., 2, 2)``: ``[left, right]`` × ``[thigh, shank]``, rad.
    """
    q = _check_q(q_world_segment, "vector_plane_angles_signed")
    _check_skeleton(skeleton, "vector_plane_angles_signed")
    psi = jnp.asarray(heading_rad, dtype=q.dtype)
    batch = jnp.broadcast_shapes(q.shape[:-2], psi.shape)
    q = jnp.broadcast_to(q, batch + q.shape[-2:])
    psi = jnp.broadcast_to(psi, batch)
    ez = _segment_axes(q)  # (*batch, 2, 2, 3); v = -L ez
    c = jnp.broadcast_to(jnp.cos(psi)[..., None, None], ez.shape[:-1])
    s = jnp.broadcast_to(jnp.sin(psi)[..., None, None], ez.shape[:-1])
    along = -(ez[..., 0] * c + ez[..., 1] * s)  # v·h / L
    return _atan2(along, ez[..., 2])
