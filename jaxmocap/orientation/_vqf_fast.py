"""The cohort scan of the VQF-class filter on a batch-last state.

:func:`jaxmocap.orientation.run_batched` with a :class:`VqfConfig` runs this scan. It is the
update of :mod:`._vqf_step` (same operations in the same order, so float64 results agree to
rounding), laid out so that XLA:CPU vectorises it:

- every vector/quaternion/matrix component is its own contiguous ``(B,)`` row (a quaternion is
  four rows, the bias covariance nine) and the low-pass filters keep their channels as
  ``(N, B)`` arrays; nothing inside a step slices a minor axis or transposes;
- the samples of step ``t`` come from the scan carry, where step ``t − 1`` put them: a
  ``dynamic-slice`` of the input fused into the elementwise kernels reloads the loop index for
  every element, and LLVM then emits scalar code (seen in the optimised IR);
- the state travels as one ``(S, B)`` array (one copy per step instead of two per leaf);
- outputs are computed from the carried state, not inside the update (otherwise each of the
  four output components recomputes the heading and quaternion products);
- in float32, ``sin``/``cos``/``atan2``/``arcsin`` are polynomial approximations accurate to
  float32 rounding (:func:`._vqf_ops.sincos`, :func:`._vqf_ops.atan2`): XLA:CPU calls scalar
  libm for them. float64 keeps XLA's own functions.

The algebra (component lists) is :mod:`._vqf_ops`, shared with :mod:`._vqf_step` and
:mod:`._vqf_block`.

Measured (2-core CPU, jax 0.10.2, B = 2000, float32, loaded host): the ``vmap``-ed one-sample
update ran ~0.8 µs per sequence and step in ~170 mostly scalar kernels; this scan ~0.25-0.3 µs
in ~260 vectorised ones. What remains is XLA:CPU's lack of multi-output fusion: a value used by
several state rows is recomputed in each row's kernel.

Reference: D. Laidig, T. Seel, "VQF: Highly accurate IMU orientation estimation with bias
estimation and magnetic disturbance rejection", Information Fusion 91, 187-204, 2023,
doi:10.1016/j.inffus.2022.10.014.
"""

from __future__ import annotations

from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
from jax import lax

from .._custom_types import Array
from . import _vqf_ops as ops
from ._common import FilterOut, ImuSample, wrap_pi
from ._vqf_ops import Vec
from ._vqf_step import (
    _SCALE,
    LowPass,
    VqfConfig,
    VqfState,
    _mag_disturbance,
    _vqf_consts,
    vqf_init,
)

__all__ = ["vqf_block_init", "vqf_block_scan", "vqf_scan_batch_last"]


# ---------------------------------------------------------------------------------------------
# the second-order low-pass of _vqf_step._lp_step, per component
# ---------------------------------------------------------------------------------------------


def _lp_flat(lp) -> dict[str, Any]:
    """A batched :class:`._vqf_step.LowPass` (leaves ``(B, ...)``) with channels first: ``z0``,
    ``z1``, ``total`` ``(N, B)``; ``count``, ``elapsed``, ``ready`` ``(B,)``."""
    return {
        "z0": lp.z[:, 0].T,
        "z1": lp.z[:, 1].T,
        "total": lp.total.T,
        "count": lp.count,
        "elapsed": lp.elapsed,
        "ready": lp.ready,
    }


def _lp_step(lp: dict, x: Vec, coeffs, tau: Array, dt: Array) -> tuple[dict, Vec]:
    """:func:`._vqf_ops.lowpass_step` on the flat state, the ``N`` channels as one ``(N, B)``
    array (one kernel per state array instead of one per channel)."""
    z0, z1, total, count, elapsed, ready = (
        lp[k] for k in ("z0", "z1", "total", "count", "elapsed", "ready")
    )
    new, y = ops.lowpass_step(z0, z1, total, count, elapsed, ready, jnp.stack(x), coeffs, tau, dt)
    keys = ("z0", "z1", "total", "count", "elapsed", "ready")
    return dict(zip(keys, new)), [y[i] for i in range(len(x))]


# ---------------------------------------------------------------------------------------------
# state conversion and the update
# ---------------------------------------------------------------------------------------------


def _flat_state(s: VqfState) -> dict[str, Any]:
    """A batched :class:`VqfState` (leaves ``(B, ...)``) as a flat pytree of ``(B,)`` arrays."""
    cols = lambda x: [x[:, i] for i in range(x.shape[-1])]  # noqa: E731
    out: dict[str, Any] = {}
    for name, value in s._asdict().items():
        if name == "block":  # the block summary travels apart (see _vqf_block)
            continue
        if isinstance(value, tuple):  # a LowPass
            out[name] = _lp_flat(value)
        elif name == "bias_p":
            out[name] = [[value[:, i, j] for j in range(3)] for i in range(3)]
        elif value.ndim == 2:
            out[name] = cols(value)
        else:
            out[name] = value
    return out


def _state_from_flat(flat: dict[str, Any], block: Any = None) -> VqfState:
    """Inverse of :func:`_flat_state`: a batched :class:`VqfState` (leaves ``(B, ...)``)."""
    fields: dict[str, Any] = {}
    for name in VqfState._fields:
        if name == "block":
            continue
        v = flat[name]
        if isinstance(v, dict):  # a LowPass, channels first
            fields[name] = LowPass(
                z=jnp.stack([v["z0"].T, v["z1"].T], axis=1),
                total=v["total"].T,
                count=v["count"],
                elapsed=v["elapsed"],
                ready=v["ready"],
            )
        elif name == "bias_p":
            fields[name] = jnp.stack([jnp.stack(row, -1) for row in v], -2)
        elif isinstance(v, list):
            fields[name] = jnp.stack(v, -1)
        else:
            fields[name] = v
    return VqfState(**fields, block=block)


def _update(
    c: VqfConfig,
    kc: dict[str, Any],
    s: dict[str, Any],
    acc: Vec,
    gyr: Vec,
    mag,
    dt,
    blk: dict[str, Any] | None = None,
):
    """:func:`._vqf_step._vqf_update` on the flat state (same operations, same order).

    With ``blk`` (the block summary of :func:`._vqf_block.summarise`; ``acc``, ``gyr``,
    ``mag`` are then its means and ``dt`` the block's duration) it is the block-rate correction
    of ``VqfConfig(correction_every=K)``: the strapdown step is the block's preintegrated
    rotation with a first-order bias correction, the rest tests add the within-block variance,
    and the accelerometer and magnetometer enter as their block means rotated into the
    block-start frame."""
    bias_clip = kc["bias_clip"]
    use_rest = c.rest_bias or (c.use_mag and c.mag_rejection)
    tau_acc, tau_rest = kc["tau_acc"], kc["tau_rest"]
    co_acc, co_rest = kc["co_acc"], kc["co_rest"]
    new = dict(s)

    # --- rest detection, gyroscope part
    rest, rest_t = s["rest"], s["rest_t"]
    rest_gyr_mean = s["rest_gyr_mean"]
    if use_rest:
        new["rest_gyr_lp"], rest_gyr_mean = _lp_step(s["rest_gyr_lp"], gyr, co_rest, tau_rest, dt)
        dev = [g - m for g, m in zip(gyr, rest_gyr_mean)]
        g_abs = [jnp.abs(m) for m in rest_gyr_mean]
        dev2 = ops.dot(dev, dev) if blk is None else ops.dot(dev, dev) + blk["g_var"]
        moving = (dev2 >= kc["rest_th_gyr2"]) | (
            jnp.maximum(g_abs[0], jnp.maximum(g_abs[1], g_abs[2])) > bias_clip
        )
        rest_t = jnp.where(moving, 0.0, rest_t)
        rest = rest & ~moving

    # --- gyroscope strapdown integration in I
    bias = s["bias"]
    if blk is None:
        rv = [(g - b) * dt for g, b in zip(gyr, bias)]
        q_gyr = ops.qnormalize(ops.qmul(s["q_gyr"], ops.qexp(rv, ops.sincos)))
        acc_ok = (acc[0] != 0.0) | (acc[1] != 0.0) | (acc[2] != 0.0)
    else:
        q_gyr = ops.qnormalize(ops.qmul(s["q_gyr"], _bias_corrected(blk["dq"], blk["jac"], bias)))
        acc_ok = blk["acc_ok"]

    # --- inclination correction
    if c.rest_bias:
        rest_acc_lp_new, acc_mean = _lp_step(s["rest_acc_lp"], acc, co_rest, tau_rest, dt)
        dev = [a - m for a, m in zip(acc, acc_mean)]
        dev2 = ops.dot(dev, dev) if blk is None else ops.dot(dev, dev) + blk["a_var"]
        quiet = dev2 < kc["rest_th_acc2"]
        rest_t_new = jnp.where(quiet, rest_t + dt, 0.0)
        rest_new = jnp.where(quiet, rest | (rest_t_new >= kc["rest_min_t"]), False)
        new["rest_acc_lp"] = ops.select(acc_ok, rest_acc_lp_new, s["rest_acc_lp"])
        rest_t = jnp.where(acc_ok, rest_t_new, rest_t)
        rest = jnp.where(acc_ok, rest_new, rest)

    a_in = ops.qrot(q_gyr, acc) if blk is None else ops.qrot(s["q_gyr"], blk["a_loc"])
    acc_lp_new, a_i = _lp_step(s["acc_lp"], a_in, co_acc, tau_acc, dt)
    a_e = ops.unit(ops.qrot(s["q_acc"], a_i))
    q_acc_new = ops.qnormalize(ops.qmul(ops.inclination_correction(a_e), s["q_acc"]))
    q_acc = ops.select(acc_ok, q_acc_new, s["q_acc"])
    new["acc_lp"] = ops.select(acc_ok, acc_lp_new, s["acc_lp"])

    # --- gyroscope bias (Kalman filter)
    q6 = ops.qmul(q_acc, q_gyr)
    if c.motion_bias or c.rest_bias:
        rot = ops.qmat(q6)
        r_lp_new, r_f = _lp_step(s["r_lp"], [x for row in rot for x in row], co_acc, tau_acc, dt)
        rb_lp_new, rb_f = _lp_step(s["rb_lp"], ops.matvec(rot, bias)[:2], co_acc, tau_acc, dt)
        r_f = [r_f[0:3], r_f[3:6], r_f[6:9]]
        p0, v = kc["p0"], kc["v"]
        w_motion, w_vert, w_rest = kc["w_motion"], kc["w_vert"], kc["w_rest"]

        zero = jnp.zeros_like(a_e[0])
        corr = [-a_e[1] / dt + rb_f[0], a_e[0] / dt + rb_f[1], zero]
        rb = ops.matvec(r_f, bias)
        e_motion = [a - b for a, b in zip(corr, rb)]
        e_rest = [m - b for m, b in zip(rest_gyr_mean, bias)]
        at_rest = rest if c.rest_bias else jnp.zeros_like(rest)
        one, nil = jnp.ones_like(zero), jnp.zeros_like(zero)
        eye = [[one if i == j else nil for j in range(3)] for i in range(3)]
        h = ops.select(at_rest, eye, r_f)
        e = ops.select(at_rest, e_rest, e_motion)
        w_r = jnp.where(at_rest, w_rest, w_motion)
        w = [w_r, w_r, jnp.where(at_rest, w_rest, w_vert)]

        pp = s["bias_p"]
        p = [
            [pp[i][j] + jnp.where(pp[i][i] < p0, v, 0.0) if i == j else pp[i][j] for j in range(3)]
            for i in range(3)
        ]
        e = [jnp.clip(x, -bias_clip, bias_clip) * _SCALE for x in e]
        hp = ops.matmul(h, p)
        s_mat = ops.matmul(hp, ops.transpose(h))
        s_mat = [
            [s_mat[i][j] + w[i] if i == j else s_mat[i][j] for j in range(3)] for i in range(3)
        ]
        k = ops.transpose(ops.matmul(ops.inv_sym3(s_mat), hp))
        ke = ops.matvec(k, e)
        bias_upd = [jnp.clip(b + x / _SCALE, -bias_clip, bias_clip) for b, x in zip(bias, ke)]
        khp = ops.matmul(k, hp)
        p_upd = [[p[i][j] - khp[i][j] for j in range(3)] for i in range(3)]
        if c.motion_bias:  # update = at_rest | motion_bias is always true
            bias_new, p_new = bias_upd, p_upd
        else:
            bias_new = ops.select(at_rest, bias_upd, bias)
            p_new = ops.select(at_rest, p_upd, p)
        new["bias"] = bias = ops.select(acc_ok, bias_new, bias)
        new["bias_p"] = ops.select(acc_ok, p_new, pp)
        new["r_lp"] = ops.select(acc_ok, r_lp_new, s["r_lp"])
        new["rb_lp"] = ops.select(acc_ok, rb_lp_new, s["rb_lp"])

    # --- heading (magnetometer)
    if c.use_mag:
        delta, k_mag_init = s["delta"], s["k_mag_init"]
        if blk is None:
            mag_ok = (mag[0] != 0.0) | (mag[1] != 0.0) | (mag[2] != 0.0)
            m_e = ops.qrot(q6, mag)
        else:
            mag_ok = blk["mag_ok"]
            m_e = ops.qrot(ops.qmul(q_acc, s["q_gyr"]), blk["m_loc"])
        names = (
            "mag_dist",
            "mag_ref_norm",
            "mag_ref_dip",
            "mag_undisturbed_t",
            "mag_reject_t",
            "mag_cand_norm",
            "mag_cand_dip",
            "mag_cand_t",
            "mag_nd_lp",
        )
        old_mag = tuple(s[n] for n in names)
        new_mag = old_mag
        k = kc["k_mag"]
        if c.mag_rejection:
            new_mag, k = _mag_disturbance(
                kc,
                old_mag,
                m_e,
                rest_gyr_mean,
                k,
                dt,
                lp_step=_lp_step,
                arcsin=ops.arcsin,
                pack=list,
            )
        dis = wrap_pi(ops.safe_atan2(m_e[0], m_e[1]) - delta)
        k = jnp.where(k_mag_init != 0.0, jnp.maximum(k, k_mag_init), k)
        k_next = k_mag_init / (k_mag_init + 1.0)
        k_next = jnp.where(k_next * kc["tau_mag"] < dt, 0.0, k_next)
        new["k_mag_init"] = jnp.where(mag_ok & (k_mag_init != 0.0), k_next, k_mag_init)
        new["delta"] = delta = jnp.where(mag_ok, wrap_pi(delta + k * dis), delta)
        for n, a, b in zip(names, new_mag, old_mag):
            new[n] = ops.select(mag_ok, a, b)

    new.update(q_gyr=q_gyr, q_acc=q_acc, rest=rest, rest_t=rest_t, rest_gyr_mean=rest_gyr_mean)
    return new


def _bias_corrected(dq: Vec, jac: Vec, bias: Vec) -> Vec:
    """``Exp(−J b) ⊗ ΔQ``: the rotation ``ΔQ`` integrated from the raw gyroscope over part of a
    block, corrected to first order for the bias ``b`` (rad/s, sensor frame), where
    ``J = Σ_j C_j dt_j`` (row-major, block-start frame) sums the rotations ``C_j`` from the
    block start to sample ``j``: moving each sample's ``Exp(−b dt_j)`` in front of the product
    rotates it by ``C_j``. The neglected terms are of order ``|b| |ω| (K dt)²``."""
    jb = [
        jac[3 * i] * bias[0] + jac[3 * i + 1] * bias[1] + jac[3 * i + 2] * bias[2] for i in range(3)
    ]
    return ops.qmul(_small_exp([-x for x in jb]), dq)


def _small_exp(rv: Vec) -> Vec:
    """``Exp(rv)`` for a rotation vector of a few mrad (a bias over one block): the normalised
    ``(1, rv/2)``, which errs by ``|rv|³/48`` rad (< 1e-10 rad for 2 °/s over 40 ms)."""
    return ops.qnormalize([jnp.ones_like(rv[0])] + [0.5 * x for x in rv])


def _output(c: VqfConfig, s: dict[str, Any]) -> dict[str, Any]:
    """What :func:`._vqf_step._vqf_update` reports, from the state it returns (the same operations:
    ``q6 = q_acc ⊗ q_gyr``, heading ``R_z(δ) ⊗ q6``, ``w >= 0``)."""
    q6 = ops.qmul(s["q_acc"], s["q_gyr"])
    q_out = ops.qmul(ops.qz(s["delta"], ops.sincos), q6) if c.use_mag else q6
    return {
        "q": ops.canonical(q_out),
        "bias": s["bias"],
        "rest": s["rest"],
        "mag_dist": s["mag_dist"] if c.use_mag else jnp.zeros_like(s["rest"]),
    }


# ---------------------------------------------------------------------------------------------
# the scan
# ---------------------------------------------------------------------------------------------


def _pack(leaves: list[Array], dtype, axis: int) -> Array:
    """Arrays of one shape stacked along ``axis`` as ``dtype`` (booleans as 0/1)."""
    return jnp.stack(
        [jnp.where(x, 1.0, 0.0).astype(dtype) if x.dtype == jnp.bool_ else x for x in leaves],
        axis,
    )


def _unpack(packed: Array, treedef, is_bool: list[bool]):
    """Inverse of :func:`_pack` along axis 0."""
    leaves = [packed[i] != 0 if b else packed[i] for i, b in enumerate(is_bool)]
    return jax.tree.unflatten(treedef, leaves)


def _pack_rows(leaves: list[Array], dtype) -> Array:
    """``(B,)`` and ``(N, B)`` arrays as the rows of one ``(S, B)`` array (booleans as 0/1)."""
    rows = [jnp.where(x, 1.0, 0.0).astype(dtype) if x.dtype == jnp.bool_ else x for x in leaves]
    return jnp.concatenate([x.reshape((-1, x.shape[-1])) for x in rows], axis=0)


def _unpack_rows(packed: Array, treedef, like: list[Any]):
    """Inverse of :func:`_pack_rows`, given the leaves' shapes and dtypes (``like``)."""
    leaves, i = [], 0
    for x in like:
        n = 1 if x.ndim == 1 else x.shape[0]
        v = packed[i] if x.ndim == 1 else packed[i : i + n]
        leaves.append(v != 0 if x.dtype == jnp.bool_ else v)
        i += n
    return jax.tree.unflatten(treedef, leaves)


@eqx.filter_jit
def vqf_scan_batch_last(
    config: VqfConfig, acc: Array, gyr: Array, mag: Array | None, dt: Array, outputs: str
):
    """The VQF-class filter over ``B`` sequences, flat batch-last state (``run_batched``'s path).

    Args:
        config: the filter settings (one for the whole batch).
        acc, gyr, mag: ``(T, B, 3)`` checked samples (m/s², rad/s, any unit; sensor frame);
            ``mag`` may be ``None`` when ``config.use_mag`` is off.
        dt: ``(T,)`` intervals shared by all sequences, or ``(T, B)``, s.
        outputs: ``"q"``, ``"all"`` or ``"last"``, as in :func:`run_batched`.

    Returns:
        ``(T, B, 4)`` ``q_world_sensor`` (ENU, wxyz, ``w >= 0``), or a :class:`FilterOut` of
        ``(T, B, ...)`` or ``(B, ...)`` arrays.
    """
    state = _first_state(config, acc, gyr, mag, dt)
    return _scan_from(config, state, acc, gyr, mag, dt, outputs)[1]


def _first_state(config: VqfConfig, acc: Array, gyr: Array, mag: Array | None, dt: Array):
    """The flat state of :func:`vqf_init` on sample 0 of ``(T, B, 3)`` samples."""
    n_b = acc.shape[1]
    first = ImuSample(
        acc[0], gyr[0], None if mag is None else mag[0], jnp.broadcast_to(dt[0], (n_b,))
    )
    return _flat_state(jax.vmap(vqf_init, in_axes=(None, 0))(config, first))


@eqx.filter_jit
def vqf_block_init(config: VqfConfig, acc: Array, gyr: Array, mag: Array | None, dt: Array):
    """The packed ``(S, B)`` state that :func:`vqf_block_scan` starts from: :func:`vqf_init`
    on the first sample of ``(T, B, 3)`` samples (any ``T >= 1``; only sample 0 is read)."""
    state = _first_state(config, acc[:1], gyr[:1], None if mag is None else mag[:1], dt[:1])
    return _pack_rows(jax.tree.leaves(state), acc.dtype)


@eqx.filter_jit
def vqf_block_scan(
    config: VqfConfig, packed: Array, acc: Array, gyr: Array, mag: Array | None, dt: Array
):
    """One time block of :func:`vqf_scan_batch_last` (``outputs="q"``): ``(packed, q)``.

    A long recording run as consecutive blocks, each starting from the state the one before
    returned (the first from :func:`vqf_block_init`), gives the whole-array scan's
    ``q_world_sensor`` (the same operations in the same order); with blocks of one length it
    compiles once for any number of samples.

    Args:
        config: as in :func:`vqf_scan_batch_last`.
        packed: the ``(S, B)`` state before the block's first sample (one array: its leaves'
            rows, booleans as 0/1, as the scan carries it).
        acc, gyr, mag, dt: the block's samples, as in :func:`vqf_scan_batch_last`.

    Returns:
        The packed state after the block's last sample and the block's ``(T, B, 4)``
        ``q_world_sensor``.
    """
    like = jax.eval_shape(lambda: _first_state(config, acc, gyr, mag, dt))
    leaves, treedef = jax.tree.flatten(like)
    state = _unpack_rows(packed, treedef, leaves)
    state, q = _scan_from(config, state, acc, gyr, mag, dt, "q")
    return _pack_rows(jax.tree.leaves(state), acc.dtype), q


def _scan_from(config: VqfConfig, state: Any, acc, gyr, mag, dt, outputs: str):
    """The scan of :func:`vqf_scan_batch_last` from the flat ``state``: ``(state, result)``."""
    dtype = acc.dtype
    kc = _vqf_consts(config, dt, dtype)  # leaves (T,) or (T, B)
    n_t = acc.shape[0]
    # the whole state as one (S, B) array and each step's inputs as one (9, B) and one (K, *B)
    # array: XLA copies loop-carried buffers, one copy per leaf and step (measured ~330 copies
    # per step for the flat pytree); a single array is copied once, if at all.
    s_leaves, s_def = jax.tree.flatten(state)
    s_like = [jax.ShapeDtypeStruct(x.shape, x.dtype) for x in s_leaves]
    k_leaves, k_def = jax.tree.flatten((dt, kc))
    k_bool = [leaf.dtype == jnp.bool_ for leaf in k_leaves]
    sensors = [x for x in (acc, gyr, mag if config.use_mag else None) if x is not None]
    xs = (jnp.moveaxis(jnp.concatenate(sensors, axis=-1), -1, 1), _pack(k_leaves, dtype, 1))

    def at(t):
        return tuple(lax.dynamic_index_in_dim(v, t, keepdims=False) for v in xs)

    # The samples of step t are read from the carry, where step t-1 put them: a dynamic-slice
    # of xs fused into the elementwise kernels reloads the loop index per element and keeps
    # LLVM from vectorising them (measured: scalar code, ~3 ns per element and kernel).
    # Outputs are computed from the carried state (the output of sample t-1 at the start of
    # step t), not inside the update: XLA would otherwise fuse the heading and quaternion
    # products into each of the four output components, recomputing them four times.
    def step(carry, t):
        sp, (x, kp) = carry
        s = _unpack_rows(sp, s_def, s_like)
        d, k = _unpack(kp, k_def, k_bool)
        rows = [x[i] for i in range(x.shape[0])]
        m = rows[6:9] if config.use_mag else None
        out: Any = None
        if outputs != "last":
            out = _output(config, s)
            out = out["q"] if outputs == "q" else out
        s = _update(config, k, s, rows[0:3], rows[3:6], m, d)
        return (_pack_rows(jax.tree.leaves(s), dtype), at(jnp.minimum(t + 1, n_t - 1))), out

    carry0 = (_pack_rows(s_leaves, dtype), at(0))
    (s_end, _), ys = lax.scan(step, carry0, jnp.arange(n_t))
    state_end = _unpack_rows(s_end, s_def, s_like)
    last = _output(config, state_end)

    def pack(out):
        return FilterOut(
            q_world_sensor=jnp.stack(out["q"], axis=-1),
            bias_rad_s=jnp.stack(out["bias"], axis=-1),
            rest=out["rest"],
            mag_disturbed=out["mag_dist"],
        )

    if outputs == "last":
        return state_end, pack(last)
    # ys[t] is the output before sample t: drop the initial state's, append the last
    shifted = jax.tree.map(
        lambda y, z: jnp.concatenate([y[1:], z[None]]), ys, last["q"] if outputs == "q" else last
    )
    if outputs == "q":
        return state_end, jnp.stack(shifted, axis=-1)  # four (T, B) -> (T, B, 4)
    return state_end, pack(shifted)  # lists of (T, B) -> (T, B, 4), (T, B, 3)
