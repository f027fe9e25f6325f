"""The VQF-class filter with its corrections at block rate: ``VqfConfig(correction_every=K)``.

The gyroscope is integrated at every sample; everything else of :mod:`._vqf` (the
accelerometer low-pass in the almost-inertial frame, the inclination correction, the bias
Kalman filter, rest detection, the heading update and magnetic-disturbance handling) runs once
per block of ``K`` samples, on a summary of the block:

- ``ΔQ = C_K``, the rotation integrated from the raw gyroscope over the block
  (``C_j = ∏_{i≤j} Exp(ω_i dt_i)``), and ``J = Σ_j C_j dt_j``. With the bias ``b`` held over the
  block, the strapdown step is ``q_I_S ← q_I_S ⊗ Exp(−J b) ⊗ ΔQ``: moving each sample's
  ``Exp(−b dt_j)`` in front of the product rotates it by ``C_j`` (first order in ``b``; the
  neglected terms are of order ``|b| |ω| (K dt)²``, about 1e-4 ° for 2 °/s, 5 rad/s, 40 ms). This
  is the bias-Jacobian of IMU preintegration (Forster et al., IEEE T-RO 33(1) 2017,
  doi:10.1109/TRO.2016.2597321), here in quaternion form;
- the dt-weighted means of the accelerometer and magnetometer rotated into the block-start
  frame (``Σ w_j C_j a_j / Σ w_j``): rotated by ``q_I_S`` they are the block means of the
  specific force and field in ``I`` that the per-sample filter low-passes;
- the sensor-frame means and within-block variances of the gyroscope and accelerometer for
  the rest tests (a sample's squared deviation from the low-pass is replaced by its block
  mean, ``|mean − lp|² + var``);
- the block duration ``Σ dt_j``, which is the ``dt`` of the block-rate update.

Samples whose accelerometer (magnetometer) is all zero carry no weight, as in :mod:`._vqf`;
a block without a valid one skips that correction. Within a block the output is
``R_z(δ) ⊗ q_E6_I ⊗ q_I_S ⊗ Exp(−J_j b) ⊗ C_j`` with the state of the block's start; at the
block's last sample the corrected state. With ``K = 1`` the per-sample filter itself runs.

Why: the per-sample corrections are most of the filter's arithmetic (two hundred-odd
elementwise kernels per step in the cohort scan), while their low-pass time constants are
0.05-20 s, so updating them every 20-40 ms changes the estimate by far less than the sensor
errors do, and a cohort runs several times faster: the preintegration is one large vectorised
pass over ``(T/K, B)`` outside the sequential scan, which itself runs ``T/K`` steps.

Two equivalent forms: :func:`block_step` (one sample, the live path, also what :func:`run`
scans) and :func:`vqf_scan_blocks` (``run_batched``'s cohort scan); the tests check that they
agree to rounding.
"""

from __future__ import annotations

from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
from jax import lax

from .._custom_types import Array
from ._common import FilterOut, ImuSample
from ._vqf import VqfConfig, VqfState, _vqf_consts, vqf_init
from ._vqf_fast import (
    Vec,
    _bias_corrected,
    _dot,
    _flat_state,
    _matvec,
    _output,
    _pack,
    _pack_rows,
    _qexp,
    _qmat,
    _qmul,
    _qnormalize,
    _qrot,
    _qz,
    _small_exp,
    _state_from_flat,
    _unpack,
    _unpack_rows,
    _update,
    _where,
)

__all__ = ["block_step", "vqf_scan_blocks", "zero_summary"]


# ---------------------------------------------------------------------------------------------
# the running block summary (a dict of () or (B,)-shaped arrays and lists of them)
# ---------------------------------------------------------------------------------------------


def zero_summary(like: Array, use_mag: bool) -> dict[str, Any]:
    """An empty block summary shaped like ``like`` (``()`` for one sequence, ``(B,)``)."""
    z = jnp.zeros_like(like)
    o = jnp.ones_like(like)
    out = {
        "dq": [o, z, z, z],
        "jac": [z] * 9,
        "a_loc": [z] * 3,
        "a_shift": [z] * 3,
        "a_s1": [z] * 3,
        "a_s2": z,
        "w_a": z,
        "g_shift": [z] * 3,
        "g_s1": [z] * 3,
        "g_s2": z,
        "t": z,
        "n": z,
    }
    if use_mag:
        out["m_loc"] = [z] * 3
        out["w_m"] = z
    return out


def _rotation_part(sm: dict[str, Any], gyr: Vec, dt: Array) -> tuple[Vec, Vec, list[Vec]]:
    """``C_j`` and ``J_j`` after one more sample (and ``R(C_j)``)."""
    dq = _qnormalize(_qmul(sm["dq"], _qexp([g * dt for g in gyr])))
    r = _qmat(dq)
    jac = [sm["jac"][3 * i + j] + r[i][j] * dt for i in range(3) for j in range(3)]
    return dq, jac, r


def accumulate(sm: dict[str, Any], acc: Vec, gyr: Vec, mag: Vec | None, dt: Array) -> dict:
    """Add one sample (sensor frame; m/s², rad/s, any field unit; ``dt`` in s) to a summary.

    Moments are taken about the block's first sample (``shift``), which keeps the variance of
    a still sensor free of cancellation in float32."""
    first = sm["n"] == 0
    dq, jac, r = _rotation_part(sm, gyr, dt)
    out = dict(sm, dq=dq, jac=jac, t=sm["t"] + dt, n=sm["n"] + 1.0)
    acc_ok = (acc[0] != 0.0) | (acc[1] != 0.0) | (acc[2] != 0.0)
    wa = jnp.where(acc_ok, dt, 0.0)
    a_shift = [jnp.where(first, a, s) for a, s in zip(acc, sm["a_shift"])]
    da = [a - s for a, s in zip(acc, a_shift)]
    ra = _matvec(r, acc)
    out["a_shift"] = a_shift
    out["a_s1"] = [s + wa * d for s, d in zip(sm["a_s1"], da)]
    out["a_s2"] = sm["a_s2"] + wa * _dot(da, da)
    out["a_loc"] = [s + wa * x for s, x in zip(sm["a_loc"], ra)]
    out["w_a"] = sm["w_a"] + wa
    g_shift = [jnp.where(first, g, s) for g, s in zip(gyr, sm["g_shift"])]
    dg = [g - s for g, s in zip(gyr, g_shift)]
    out["g_shift"] = g_shift
    out["g_s1"] = [s + dt * d for s, d in zip(sm["g_s1"], dg)]
    out["g_s2"] = sm["g_s2"] + dt * _dot(dg, dg)
    if mag is not None:
        mag_ok = (mag[0] != 0.0) | (mag[1] != 0.0) | (mag[2] != 0.0)
        wm = jnp.where(mag_ok, dt, 0.0)
        rm = _matvec(r, mag)
        out["m_loc"] = [s + wm * x for s, x in zip(sm["m_loc"], rm)]
        out["w_m"] = sm["w_m"] + wm
    return out


def summarise(sm: dict[str, Any]) -> tuple[Vec, Vec, Array, dict[str, Any]]:
    """``(acc mean, gyr mean, block duration, blk)``: the inputs of the block-rate update
    (``blk`` as :func:`._vqf_fast._update` takes it)."""
    w_a = sm["w_a"]
    acc_ok = w_a > 0.0
    wa = jnp.where(acc_ok, w_a, 1.0)
    m1 = [s / wa for s in sm["a_s1"]]
    a_mean = [s + m for s, m in zip(sm["a_shift"], m1)]
    a_var = jnp.maximum(sm["a_s2"] / wa - _dot(m1, m1), 0.0)
    t = sm["t"]
    tg = jnp.where(t > 0.0, t, 1.0)
    g1 = [s / tg for s in sm["g_s1"]]
    g_mean = [s + m for s, m in zip(sm["g_shift"], g1)]
    g_var = jnp.maximum(sm["g_s2"] / tg - _dot(g1, g1), 0.0)
    blk = {
        "dq": sm["dq"],
        "jac": sm["jac"],
        "a_loc": [s / wa for s in sm["a_loc"]],
        "a_var": a_var,
        "g_var": g_var,
        "acc_ok": acc_ok,
    }
    if "m_loc" in sm:
        mag_ok = sm["w_m"] > 0.0
        wm = jnp.where(mag_ok, sm["w_m"], 1.0)
        blk["m_loc"] = [s / wm for s in sm["m_loc"]]
        blk["mag_ok"] = mag_ok
    return a_mean, g_mean, t, blk


def _quat_out(c: VqfConfig, s: dict[str, Any], dq: Vec, jac: Vec) -> dict[str, Any]:
    """The output of state ``s`` part-way into a block (``C_j``, ``J_j`` so far)."""
    q_gyr = _qmul(s["q_gyr"], _bias_corrected(dq, jac, s["bias"]))
    return _output(c, dict(s, q_gyr=q_gyr))


# ---------------------------------------------------------------------------------------------
# one sample (the live path)
# ---------------------------------------------------------------------------------------------


def block_step(config: VqfConfig, s: VqfState, sample: ImuSample) -> tuple[VqfState, FilterOut]:
    """:func:`._vqf.vqf_step` for ``correction_every = K > 1``: add the sample to the block
    summary; when it holds ``K`` samples, run the block-rate update and start a new block.
    One sample (``acc (3,)``; batch with ``vmap``)."""
    if s.block is None:
        raise ValueError(
            "VqfConfig.correction_every > 1 needs a state from vqf_init with the same config"
        )
    dtype = s.q_gyr.dtype
    one = lambda x: x[None]  # noqa: E731  (the flat update works on (B,) rows: B = 1)
    flat = _flat_state(jax.tree.map(one, s._replace(block=None)))
    sm = jax.tree.map(one, s.block)

    def rows(v: Array) -> Vec:
        return [v.astype(dtype)[i][None] for i in range(3)]

    dt = sample.dt.astype(dtype)[None]
    m = rows(sample.mag) if config.use_mag and sample.mag is not None else None
    sm = accumulate(sm, rows(sample.acc), rows(sample.gyr), m, dt)
    a_mean, g_mean, t, blk = summarise(sm)
    kc = _vqf_consts(config, t, dtype)
    upd = _update(config, kc, flat, a_mean, g_mean, None, t, blk)
    fire = sm["n"] >= config.correction_every
    flat = _where(fire, upd, flat)
    sm = _where(fire, zero_summary(t, config.use_mag), sm)
    out = _quat_out(config, flat, sm["dq"], sm["jac"])
    squeeze = lambda x: x[0]  # noqa: E731
    new = jax.tree.map(squeeze, _state_from_flat(flat, block=sm))
    fo = FilterOut(
        q_world_sensor=jnp.stack(out["q"])[:, 0],
        bias_rad_s=jnp.stack(out["bias"])[:, 0],
        rest=out["rest"][0],
        mag_disturbed=out["mag_dist"][0],
    )
    return new, fo


# ---------------------------------------------------------------------------------------------
# the cohort scan
# ---------------------------------------------------------------------------------------------


def _out_rows(s: dict[str, Any], use_mag: bool) -> list[Array]:
    """The state rows an output needs, as a list of ``(B,)`` arrays."""
    rows = list(s["q_gyr"]) + list(s["q_acc"]) + [s["delta"]] + list(s["bias"]) + [s["rest"]]
    return rows + [s["mag_dist"] if use_mag else jnp.zeros_like(s["rest"])]


def _rows_state(r: Array) -> dict[str, Any]:
    """Inverse of :func:`_out_rows` on a stacked ``(14, ...)`` array."""
    return {
        "q_gyr": [r[i] for i in range(4)],
        "q_acc": [r[i] for i in range(4, 8)],
        "delta": r[8],
        "bias": [r[i] for i in range(9, 12)],
        "rest": r[12] != 0,
        "mag_dist": r[13] != 0,
    }


@eqx.filter_jit
def vqf_scan_blocks(
    config: VqfConfig, acc: Array, gyr: Array, mag: Array | None, dt: Array, outputs: str
):
    """``run_batched`` for ``VqfConfig(correction_every=K > 1)``: block summaries of all
    sequences in one vectorised pass, the block-rate updates in a ``lax.scan`` over ``T/K``
    blocks (state batch-last, as in :mod:`._vqf_fast`), then the per-sample outputs.

    Args:
        config: the filter settings (one for the whole batch).
        acc, gyr, mag: ``(T, B, 3)`` checked samples; ``mag`` may be ``None`` without
            ``use_mag``.
        dt: ``(T,)`` intervals shared by all sequences, or ``(T, B)``, s.
        outputs: ``"q"``, ``"all"`` or ``"last"``, as in :func:`run_batched`.

    Returns:
        As :func:`._vqf_fast.vqf_scan_batch_last`; equal to scanning :func:`block_step`.
    """
    k_blk = config.correction_every
    dtype = acc.dtype
    n_t, n_b = acc.shape[:2]
    n_blk = -(-n_t // k_blk)
    pad = n_blk * k_blk - n_t
    use_mag = config.use_mag

    first = ImuSample(
        acc[0], gyr[0], None if mag is None else mag[0], jnp.broadcast_to(dt[0], (n_b,))
    )
    state = _flat_state(jax.vmap(vqf_init, in_axes=(None, 0))(config, first))

    # samples as component rows (3, n_blk, K, B); padding: zero samples with dt = 0 (no weight)
    def blocks(x):
        x = jnp.pad(x, ((0, pad), (0, 0), (0, 0)))
        x = jnp.moveaxis(x, -1, 0).reshape(3, n_blk, k_blk, n_b)
        return [x[i] for i in range(3)]

    a_r, g_r = blocks(acc), blocks(gyr)
    m_r = blocks(mag) if use_mag else None
    shared = dt.ndim == 1
    dtp = jnp.pad(dt, ((0, pad),) + ((0, 0),) * (dt.ndim - 1))
    d_r = dtp.reshape(n_blk, k_blk, 1) if shared else dtp.reshape(n_blk, k_blk, n_b)

    # the K samples of every block, sample-in-block first: (K, n_blk, B) rows
    k_first = lambda rows: [jnp.moveaxis(x, 1, 0) for x in rows]  # noqa: E731
    xs_k = (k_first(a_r), k_first(g_r), None if m_r is None else k_first(m_r))
    d_k = jnp.moveaxis(d_r, 1, 0)

    # a scan over the K samples of a block, each step vectorised over all blocks and sequences
    # (a Python loop would let XLA fuse the K-step chain of quaternion products into every
    # consumer and recompute it there)
    keep = outputs != "last"  # the per-sample outputs reuse the rotations C_j

    def add(sm, x):
        (a, g, m), d = x
        sm = accumulate(sm, a, g, m, d)
        return sm, (sm["dq"] if keep else None)

    sm0 = zero_summary(jnp.zeros((n_blk, n_b), dtype), use_mag)
    sm0["t"] = sm0["n"] = jnp.zeros((n_blk, 1) if shared else (n_blk, n_b), dtype)
    sm, c_k = lax.scan(add, sm0, (xs_k, d_k))
    a_mean, g_mean, t_blk, blk = summarise(sm)
    t_blk = t_blk[:, 0] if shared else t_blk
    kc = _vqf_consts(config, t_blk, dtype)  # leaves (n_blk,) or (n_blk, B)

    blk_leaves, blk_def = jax.tree.flatten((a_mean, g_mean, blk))
    blk_bool = [x.dtype == jnp.bool_ for x in blk_leaves]
    k_leaves, k_def = jax.tree.flatten((t_blk, kc))
    k_bool = [x.dtype == jnp.bool_ for x in k_leaves]
    xs = (_pack(blk_leaves, dtype, 1), _pack(k_leaves, dtype, 1))
    s_leaves, s_def = jax.tree.flatten(state)
    s_like = [jax.ShapeDtypeStruct(x.shape, x.dtype) for x in s_leaves]

    def at(i):
        return tuple(lax.dynamic_index_in_dim(v, i, keepdims=False) for v in xs)

    n_scan = n_blk if outputs != "last" else n_blk - 1

    # as in _vqf_fast: the inputs of block i come through the carry (prefetched by block i-1)
    def body(carry, i):
        sp, (bp, kp) = carry
        s = _unpack_rows(sp, s_def, s_like)
        a_m, g_m, b = _unpack(bp, blk_def, blk_bool)
        d, kk = _unpack(kp, k_def, k_bool)
        pre = None if outputs == "last" else jnp.stack(_out_rows(s, use_mag)).astype(dtype)
        s = _update(config, kk, s, a_m, g_m, None, d, b)
        nxt = at(jnp.minimum(i + 1, n_blk - 1))
        return (_pack_rows(jax.tree.leaves(s), dtype), nxt), pre

    carry0 = (_pack_rows(s_leaves, dtype), at(0))
    (s_end, nxt), pres = lax.scan(body, carry0, jnp.arange(n_scan))
    s_end = _unpack_rows(s_end, s_def, s_like)

    def pack(out, axis):
        return FilterOut(
            q_world_sensor=jnp.stack(out["q"], axis=axis),
            bias_rad_s=jnp.stack(out["bias"], axis=axis),
            rest=out["rest"],
            mag_disturbed=out["mag_dist"],
        )

    if outputs == "last":
        # the last real sample is sample p of the last block
        p = (n_t - 1) % k_blk
        if p == k_blk - 1:
            a_m, g_m, b = _unpack(nxt[0], blk_def, blk_bool)
            d, kk = _unpack(nxt[1], k_def, k_bool)
            return pack(_output(config, _update(config, kk, s_end, a_m, g_m, None, d, b)), -1)
        part = zero_summary(jnp.zeros((n_b,), dtype), False)
        for k in range(p + 1):
            g = [x[-1, k] for x in g_r]
            part["dq"], part["jac"], _ = _rotation_part(part, g, d_r[-1, k])
        return pack(_quat_out(config, s_end, part["dq"], part["jac"]), -1)

    # per-sample outputs: block i's samples 0..K-2 from the state before block i (with the
    # preintegration so far), sample K-1 from the state after it
    # the scans stack the pre-block rows and the rotations C_j unless outputs == "last"
    assert pres is not None and c_k is not None
    pre = _rows_state(jnp.moveaxis(pres, 1, 0))  # rows (n_blk, B)
    post_rows = jnp.concatenate([pres[1:], jnp.stack(_out_rows(s_end, use_mag))[None]], 0)
    post = _rows_state(jnp.moveaxis(post_rows.astype(dtype), 1, 0))

    # the pre-block product R_z(δ) ⊗ q_E6_I ⊗ q_I_S once per block; then per sample only
    # Exp(−J_j b) ⊗ C_j, with J_j b = Σ_i (C_i b) dt_i accumulated as a vector
    prefix = _qmul(
        _qmul(_qz(pre["delta"]), pre["q_acc"]) if use_mag else pre["q_acc"], pre["q_gyr"]
    )

    def partial(jb, x):
        dq, d = x
        jb = [j + x * d for j, x in zip(jb, _qrot(dq, pre["bias"]))]
        q = _qmul(prefix, _qmul(_small_exp([-x for x in jb]), dq))
        neg = q[0] < 0.0
        return jb, [jnp.where(neg, -x, x) for x in q]

    sl = slice(0, k_blk - 1)
    jb0 = [jnp.zeros((n_blk, n_b), dtype)] * 3
    _, q_part = lax.scan(partial, jb0, ([x[sl] for x in c_k], d_k[sl]))
    shape = q_part[0].shape  # (K-1, n_blk, B)
    mag_dist = pre["mag_dist"] if use_mag else jnp.zeros_like(pre["rest"])
    outs = {
        "q": q_part,
        "bias": [jnp.broadcast_to(b, shape) for b in pre["bias"]],
        "rest": jnp.broadcast_to(pre["rest"], shape),
        "mag_dist": jnp.broadcast_to(mag_dist, shape),
    }
    last = _output(config, post)
    # leaves (K-1, n_blk, B) and (n_blk, B) -> (n_blk, K, B) -> (T, B)
    out = jax.tree.map(
        lambda y, e: jnp.concatenate([jnp.moveaxis(y, 0, 1), e[:, None]], 1).reshape(
            (n_blk * k_blk, n_b)
        )[:n_t],
        outs,
        last,
    )
    if outputs == "q":
        return jnp.stack(out["q"], axis=-1)
    return pack(out, -1)
