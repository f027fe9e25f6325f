"""The algebra of the VQF-class filter, written component by component, and shared by its
implementations (:mod:`._vqf_step`, the one-sample reference update; :mod:`._vqf_fast`, the
batch-last cohort scan; :mod:`._vqf_block`, the block-rate corrections).

Layout: components first. A vector, quaternion ``(w, x, y, z)`` or row-major 3×3 matrix is
either a list of its components (each a ``(B,)`` row, the layout of the cohort scans, where
every component is its own contiguous array and nothing slices a minor axis), or one array
with the components on the leading axes (``(3, *B)``, ``(4, *B)``, ``(3, 3, *B)``, the layout
of the one-sample update). Every function returns the layout it is given (an array as soon as
one argument is an array), and does the same elementwise operations in the same order in both,
so the implementations agree to rounding. (On arrays, the whole-array form of the same
expression is used where there is one, e.g. ``v / |v|`` rather than a stack of components:
XLA fuses it into fewer kernels.) Nothing here is a dot/solve kernel: inside a scan
body XLA:CPU vectorises elementwise code, not small reductions. (:mod:`jaxmocap._rotations`
works on the last axis, ``(..., 4)``, for users; these are the filter's inner loop.)

Transcendentals: :func:`sincos`, :func:`atan2`, :func:`safe_atan2`, :func:`arcsin` are
polynomial in float32 (XLA:CPU calls scalar libm for ``sin``/``cos``/``atan2``/``arcsin``,
measured 6.6, 6.6, 22 and 14 ns per element) and XLA's own in float64. The cohort scans use
them; the one-sample update keeps XLA's functions (``sincos=`` arguments choose).

Reference: D. Laidig, T. Seel, "VQF: Highly accurate IMU orientation estimation with bias
estimation and magnetic disturbance rejection", Information Fusion 91, 187-204, 2023,
doi:10.1016/j.inffus.2022.10.014.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from .._custom_types import Array

# components first: a list of arrays (or one array with the components on axis 0)
Vec = Any

__all__ = [
    "Vec",
    "sincos",
    "atan2",
    "safe_atan2",
    "arcsin",
    "lead",
    "select",
    "dot",
    "cross",
    "norm",
    "unit",
    "qmul",
    "qnormalize",
    "qrot",
    "qexp",
    "qz",
    "qmat",
    "matvec",
    "matmul",
    "transpose",
    "inv_sym3",
    "inclination_correction",
    "canonical",
    "lowpass_step",
]


# ---------------------------------------------------------------------------------------------
# elementwise transcendentals: polynomial in float32 (vectorised), XLA's own in float64
# ---------------------------------------------------------------------------------------------


def xla_sincos(x: Array) -> tuple[Array, Array]:
    """``(jnp.sin x, jnp.cos x)``: the one-sample update's choice."""
    return jnp.sin(x), jnp.cos(x)


def sincos(x: Array) -> tuple[Array, Array]:
    """``(sin x, cos x)``. float32: Cody-Waite reduction by π/2 (three-part constant) and the
    minimax polynomials of Cephes' ``sinf``/``cosf`` on ``[-π/4, π/4]`` (max error ~1 ulp for
    ``|x| < 8192``); other dtypes: ``jnp.sin``, ``jnp.cos``."""
    if x.dtype != jnp.float32:
        return jnp.sin(x), jnp.cos(x)
    j = jnp.round(x * np.float32(2.0 / np.pi))
    # π/2 split so that j * part is exact in float32 for |j| < 2**12
    r = x - j * np.float32(1.5703125)
    r = r - j * np.float32(4.837512969970703125e-4)
    r = r - j * np.float32(7.549789948768648e-8)
    z = r * r
    s = ((-1.9515295891e-4 * z + 8.3321608736e-3) * z - 1.6666654611e-1) * z * r + r
    c = ((2.443315711809948e-5 * z - 1.388731625493765e-3) * z + 4.166664568298827e-2) * z * z
    c = c - 0.5 * z + 1.0
    n = j.astype(jnp.int32) & 3
    sin = jnp.where(n == 0, s, jnp.where(n == 1, c, jnp.where(n == 2, -s, -c)))
    cos = jnp.where(n == 0, c, jnp.where(n == 1, -s, jnp.where(n == 2, -c, s)))
    return sin, cos


def atan2(y: Array, x: Array) -> Array:
    """``atan2(y, x)`` in ``(-π, π]``. float32: reduction of ``|y|/|x|`` (or its inverse) to
    ``[0, 1]``, then to ``[-(√2−1), √2−1]`` by ``atan t = π/4 + atan((t−1)/(t+1))``, and Cephes'
    ``atanf`` polynomial there (max error ~2 ulp); other dtypes: ``jnp.arctan2``. Callers keep
    ``(0, 0)`` away (see :func:`safe_atan2`)."""
    if y.dtype != jnp.float32:
        return jnp.arctan2(y, x)
    ax, ay = jnp.abs(x), jnp.abs(y)
    swap = ay > ax
    num = jnp.where(swap, ax, ay)
    den = jnp.where(swap, ay, ax)
    t = num / jnp.where(den > 0, den, 1.0)  # in [0, 1]
    big = t > np.float32(0.41421356237309503)
    u = jnp.where(big, (t - 1.0) / (t + 1.0), t)
    z = u * u
    p = (((8.05374449538e-2 * z - 1.38776856032e-1) * z + 1.99777106478e-1) * z) - 3.33329491539e-1
    a = p * z * u + u
    a = jnp.where(big, a + np.float32(np.pi / 4), a)
    a = jnp.where(swap, np.float32(np.pi / 2) - a, a)
    a = jnp.where(x < 0, np.float32(np.pi) - a, a)
    return jnp.where(y < 0, -a, a)


def safe_atan2(y: Array, x: Array) -> Array:
    """:func:`atan2` with a finite gradient at ``(0, 0)`` (value 0 there)."""
    # atan2's gradient is nan at (0, 0); substitute (0, 1) there (value 0, finite gradient).
    tiny = jnp.finfo(y.dtype).tiny
    bad = (jnp.abs(y) <= tiny) & (jnp.abs(x) <= tiny)
    return jnp.where(bad, 0.0, atan2(jnp.where(bad, 0.0, y), jnp.where(bad, 1.0, x)))


def arcsin(x: Array) -> Array:
    """``arcsin x`` for ``|x| < 1`` as ``atan2(x, √(1−x²))`` (exact identity; vectorised)."""
    if x.dtype != jnp.float32:
        return jnp.arcsin(x)
    return atan2(x, jnp.sqrt((1.0 - x) * (1.0 + x)))


# ---------------------------------------------------------------------------------------------
# layout
# ---------------------------------------------------------------------------------------------


def _is_array(*xs: Vec) -> bool:
    return any(not isinstance(x, (list, tuple)) for x in xs)


def _as(array: bool, comps: Sequence) -> Vec:
    """``comps`` (a list of components) in the caller's layout."""
    return jnp.stack(comps) if array else list(comps)


def _as_mat(array: bool, rows: Sequence[Sequence]) -> Vec:
    return jnp.stack([jnp.stack(r) for r in rows]) if array else [list(r) for r in rows]


def lead(x: Array, like: Array) -> Array:
    """``x`` of shape ``(*B)`` with leading unit axes to broadcast against ``like``
    (``(N, *B)`` components first)."""
    x = jnp.asarray(x)
    return x.reshape((1,) * (like.ndim - x.ndim) + x.shape)


def select(pred: Array, new: Any, old: Any) -> Any:
    """``new`` where ``pred`` else ``old``, leaf by leaf (pytrees of arrays components first;
    ``pred`` of shape ``()`` or ``(*B)``)."""
    return jax.tree.map(lambda a, b: jnp.where(lead(pred, a), a, b), new, old)


# ---------------------------------------------------------------------------------------------
# vectors, quaternions, matrices
# ---------------------------------------------------------------------------------------------


def dot(a: Vec, b: Vec) -> Array:
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def cross(a: Vec, b: Vec) -> Vec:
    c = [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]
    return _as(_is_array(a, b), c)


def norm(v: Vec) -> Array:
    # sqrt'(0) is infinite: evaluate on 1 where the squared norm vanishes
    sq = dot(v, v)
    zero = sq <= jnp.finfo(sq.dtype).tiny
    return jnp.where(zero, 0.0, jnp.sqrt(jnp.where(zero, 1.0, sq)))


def unit(v: Vec) -> Vec:
    """``v/|v|`` (0 where ``v`` is 0)."""
    n = norm(v)
    d = jnp.where(n > 0, n, 1.0)
    if _is_array(v):
        return v / lead(d, v)
    return [v[i] / d for i in range(3)]


def qmul(p: Vec, q: Vec) -> Vec:
    """Hamilton product ``p ⊗ q``."""
    pw, px, py, pz = p[0], p[1], p[2], p[3]
    qw, qx, qy, qz = q[0], q[1], q[2], q[3]
    r = [
        pw * qw - px * qx - py * qy - pz * qz,
        pw * qx + px * qw + py * qz - pz * qy,
        pw * qy - px * qz + py * qw + pz * qx,
        pw * qz + px * qy - py * qx + pz * qw,
    ]
    return _as(_is_array(p, q), r)


def qnormalize(q: Vec) -> Vec:
    n = jnp.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    d = jnp.where(n > 0, n, 1.0)
    if _is_array(q):
        return q / lead(d, q)
    return [q[i] / d for i in range(4)]


def qrot(q: Vec, v: Vec) -> Vec:
    """``q ⊗ v ⊗ q*``."""
    if _is_array(q) and _is_array(v):
        u = q[1:]
        t = 2.0 * cross(u, v)
        return v + lead(q[0], v) * t + cross(u, t)
    u = [q[1], q[2], q[3]]
    c = cross(u, v)
    t = [2.0 * c[i] for i in range(3)]
    ut = cross(u, t)
    return _as(_is_array(q, v), [v[i] + q[0] * t[i] + ut[i] for i in range(3)])


def qexp(rv: Vec, sincos: Callable[[Array], tuple[Array, Array]] = xla_sincos) -> Vec:
    """Quaternion of the rotation vector ``rv``; Taylor series near 0 keeps grads exact."""
    a2 = dot(rv, rv)
    small = a2 < jnp.sqrt(jnp.finfo(a2.dtype).eps)
    a = jnp.sqrt(jnp.where(small, 1.0, a2))
    s, c = sincos(0.5 * a)
    half_sinc = jnp.where(small, 0.5 - a2 / 48.0, s / a)
    cos_half = jnp.where(small, 1.0 - a2 / 8.0 + a2 * a2 / 384.0, c)
    if _is_array(rv):
        return jnp.concatenate([cos_half[None], lead(half_sinc, rv) * rv])
    return [cos_half] + [half_sinc * rv[i] for i in range(3)]


def qz(angle: Array, sincos: Callable[[Array], tuple[Array, Array]] = xla_sincos) -> list:
    """Rotation by ``angle`` (rad) about ``+z``, as a list of components."""
    s, c = sincos(0.5 * angle)
    z = jnp.zeros_like(angle)
    return [c, z, z, s]


def qmat(q: Vec) -> Vec:
    """The rotation matrix of a unit quaternion (rows first)."""
    w, x, y, z = q[0], q[1], q[2], q[3]
    rows = [
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ]
    return _as_mat(_is_array(q), rows)


def matvec(m: Vec, v: Vec) -> Vec:
    if _is_array(m) and _is_array(v):
        return m[:, 0] * v[0][None] + m[:, 1] * v[1][None] + m[:, 2] * v[2][None]
    r = [m[i][0] * v[0] + m[i][1] * v[1] + m[i][2] * v[2] for i in range(3)]
    return _as(_is_array(m, v), r)


def matmul(a: Vec, b: Vec) -> Vec:
    if _is_array(a) and _is_array(b):
        return (
            a[:, 0][:, None] * b[0][None]
            + a[:, 1][:, None] * b[1][None]
            + a[:, 2][:, None] * b[2][None]
        )
    rows = [
        [a[i][0] * b[0][j] + a[i][1] * b[1][j] + a[i][2] * b[2][j] for j in range(3)]
        for i in range(3)
    ]
    return _as_mat(_is_array(a, b), rows)


def transpose(m: Vec) -> Vec:
    if _is_array(m):
        return jnp.swapaxes(m, 0, 1)
    return [[m[j][i] for j in range(3)] for i in range(3)]


def inv_sym3(m: Vec) -> Vec:
    """Inverse of symmetric positive-definite 3×3 matrices by the adjugate."""
    a, b, c = m[0][0], m[0][1], m[0][2]
    d, e, f = m[1][1], m[1][2], m[2][2]
    c00 = d * f - e * e
    c01 = c * e - b * f
    c02 = b * e - c * d
    c11 = a * f - c * c
    c12 = b * c - a * e
    c22 = a * d - b * b
    det = a * c00 + b * c01 + c * c02
    if _is_array(m):
        adj = jnp.stack(
            [jnp.stack([c00, c01, c02]), jnp.stack([c01, c11, c12]), jnp.stack([c02, c12, c22])]
        )
        return adj / lead(det, adj)
    rows = [
        [c00 / det, c01 / det, c02 / det],
        [c01 / det, c11 / det, c12 / det],
        [c02 / det, c12 / det, c22 / det],
    ]
    return _as_mat(_is_array(m), rows)


def inclination_correction(a_e: Vec) -> Vec:
    """Smallest rotation (no vertical component) taking unit ``a_e`` to ``+z``."""
    w2 = 0.5 * (a_e[2] + 1.0)
    ok = w2 > 1e-12
    w = jnp.sqrt(jnp.where(ok, w2, 1.0))
    zero = jnp.zeros_like(w)
    one = jnp.ones_like(w)
    q = [w, 0.5 * a_e[1] / w, -0.5 * a_e[0] / w, zero]
    flip = [zero, one, zero, zero]  # 180° about x: exactly downward
    if _is_array(a_e):
        return select(ok, jnp.stack(q), jnp.stack(flip))
    return [jnp.where(ok, a, b) for a, b in zip(q, flip)]


def canonical(q: Vec) -> Vec:
    """``q`` or ``-q``, whichever has ``w >= 0``."""
    neg = q[0] < 0.0
    if _is_array(q):
        return select(neg, -q, q)
    return [jnp.where(neg, -q[i], q[i]) for i in range(4)]


# ---------------------------------------------------------------------------------------------
# the second-order Butterworth low-pass with mean initialisation (coefficients: _vqf_step._butter)
# ---------------------------------------------------------------------------------------------


def lowpass_step(
    z0: Array,
    z1: Array,
    total: Array,
    count: Array,
    elapsed: Array,
    ready: Array,
    x: Array,
    coeffs: Sequence[Array],
    tau: Array,
    dt: Array,
) -> tuple[tuple[Array, ...], Array]:
    """One sample of a vector low-pass, channels first: ``x``, ``z0``, ``z1`` (the
    direct-form-II-transposed state) and ``total`` are ``(N, *B)``; ``count``, ``elapsed``,
    ``ready`` and ``tau``, ``dt`` and the coefficients ``b0, b1, b2, a1, a2`` broadcast against
    ``(*B)``. Until ``tau`` has elapsed the output is the running mean, then the filter starts
    in steady state at that mean.

    Returns:
        ``((z0, z1, total, count, elapsed, ready), y)``, the new state and the output
        ``(N, *B)``.
    """
    b0, b1, b2, a1, a2 = (lead(k, x) for k in coeffs)
    r = lead(ready, x)
    # regular filtering
    y_reg = b0 * x + z0
    z0_reg = b1 * x - a1 * y_reg + z1
    z1_reg = b2 * x - a2 * y_reg
    # start-up: output the running mean for tau seconds, then start the filter in steady state
    total_new = total + x
    count_new = count + 1.0
    elapsed_new = elapsed + dt
    y_mean = total_new / lead(count_new, x)
    start = elapsed_new >= tau
    z0_init = jnp.where(lead(start, x), y_mean * (1.0 - b0), z0)
    z1_init = jnp.where(lead(start, x), y_mean * (b2 - a2), z1)
    y = jnp.where(r, y_reg, y_mean)
    new = (
        jnp.where(r, z0_reg, z0_init),
        jnp.where(r, z1_reg, z1_init),
        jnp.where(r, total, total_new),
        jnp.where(ready, count, count_new),
        jnp.where(ready, elapsed, elapsed_new),
        ready | start,
    )
    return new, y
