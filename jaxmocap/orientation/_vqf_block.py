"""The VQF-class filter with its corrections at block rate: ``VqfConfig(correction_every=K)``.

The gyroscope is integrated at every sample; everything else of :mod:`._vqf_step` (the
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

Samples whose accelerometer (magnetometer) is all zero carry no weight, as in
:mod:`._vqf_step`; a block without a valid one skips that correction. Within a block the
output is ``R_z(δ) ⊗ q_E6_I ⊗ q_I_S ⊗ Exp(−J_j b) ⊗ C_j`` with the state of the block's start;
at the block's last sample the corrected state. With ``K = 1`` the per-sample filter itself runs.

Why: the per-sample corrections are most of the filter's arithmetic (two hundred-odd
elementwise kernels per step in the cohort scan), while their low-pass time constants are
0.05-20 s, so updating them every 20-40 ms changes the estimate by far less than the sensor
errors do, and a cohort runs several times faster: the preintegration is a vectorised pass
over ``(blocks, B)`` outside the sequential scan, which itself runs ``T/K`` steps. On CPU the
cohort scan works in chunks of whole blocks (a chunk's window, summaries and output rows stay
in cache and reuse one set of buffers: a fresh XLA:CPU buffer costs a page fault per 4 KiB).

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
from . import _vqf_ops as ops
from ._common import FilterOut, ImuSample
from ._vqf_fast import (
    _bias_corrected,
    _flat_state,
    _output,
    _pack,
    _pack_rows,
    _small_exp,
    _state_from_flat,
    _unpack,
    _unpack_rows,
    _update,
)
from ._vqf_ops import Vec
from ._vqf_step import VqfConfig, VqfState, _vqf_consts, vqf_init, zero_summary

__all__ = ["block_step", "vqf_scan_blocks", "accumulate", "summarise"]


# ---------------------------------------------------------------------------------------------
# the running block summary (a dict of () or (B,)-shaped arrays and lists of them; the empty
# one, _vqf_step.zero_summary, is where vqf_init starts)
# ---------------------------------------------------------------------------------------------


def _rotation_part(sm: dict[str, Any], gyr: Vec, dt: Array) -> tuple[Vec, Vec, list[Vec]]:
    """``C_j`` and ``J_j`` after one more sample (and ``R(C_j)``)."""
    dq = ops.qnormalize(ops.qmul(sm["dq"], ops.qexp([g * dt for g in gyr], ops.sincos)))
    r = ops.qmat(dq)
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
    ra = ops.matvec(r, acc)
    out["a_shift"] = a_shift
    out["a_s1"] = [s + wa * d for s, d in zip(sm["a_s1"], da)]
    out["a_s2"] = sm["a_s2"] + wa * ops.dot(da, da)
    out["a_loc"] = [s + wa * x for s, x in zip(sm["a_loc"], ra)]
    out["w_a"] = sm["w_a"] + wa
    g_shift = [jnp.where(first, g, s) for g, s in zip(gyr, sm["g_shift"])]
    dg = [g - s for g, s in zip(gyr, g_shift)]
    out["g_shift"] = g_shift
    out["g_s1"] = [s + dt * d for s, d in zip(sm["g_s1"], dg)]
    out["g_s2"] = sm["g_s2"] + dt * ops.dot(dg, dg)
    if mag is not None:
        mag_ok = (mag[0] != 0.0) | (mag[1] != 0.0) | (mag[2] != 0.0)
        wm = jnp.where(mag_ok, dt, 0.0)
        rm = ops.matvec(r, mag)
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
    a_var = jnp.maximum(sm["a_s2"] / wa - ops.dot(m1, m1), 0.0)
    t = sm["t"]
    tg = jnp.where(t > 0.0, t, 1.0)
    g1 = [s / tg for s in sm["g_s1"]]
    g_mean = [s + m for s, m in zip(sm["g_shift"], g1)]
    g_var = jnp.maximum(sm["g_s2"] / tg - ops.dot(g1, g1), 0.0)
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
    q_gyr = ops.qmul(s["q_gyr"], _bias_corrected(dq, jac, s["bias"]))
    return _output(c, dict(s, q_gyr=q_gyr))


# ---------------------------------------------------------------------------------------------
# one sample (the live path)
# ---------------------------------------------------------------------------------------------


def block_step(config: VqfConfig, s: VqfState, sample: ImuSample) -> tuple[VqfState, FilterOut]:
    """:func:`~jaxmocap.orientation.vqf_step` for ``correction_every = K > 1``: add the sample
    to the block summary; when it holds ``K`` samples, run the block-rate update and start a
    new block. One sample (``acc (3,)``; batch with ``vmap``)."""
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
    flat = ops.select(fire, upd, flat)
    sm = ops.select(fire, zero_summary(t, config.use_mag), sm)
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


# (blocks × sequences) per chunk of the CPU cohort scan: 32 blocks of 1000 sequences measured
# best (1000 × 6000 float32, K = 4; 16: same, 64: +5 %, 128: +10 % time, every orientation)
_CHUNK_ROWS = 32 * 1024


def _chunk_blocks(n_full: int, most: int) -> int:
    """Blocks per chunk: a divisor of ``n_full`` in ``(most/2, most]`` if there is one (no
    partial chunk to compile apart), else ``most``."""
    if n_full <= most:
        return max(n_full, 1)
    for c in range(most, most // 2, -1):
        if n_full % c == 0:
            return c
    return most


@eqx.filter_jit
def vqf_scan_blocks(
    config: VqfConfig,
    acc: Array,
    gyr: Array,
    mag: Array | None,
    dt: Array,
    outputs: str,
    chunk_blocks: int | None = None,
):
    """``run_batched`` for ``VqfConfig(correction_every=K > 1)``, in chunks of whole blocks:
    for each chunk, the block summaries of all its blocks and sequences in one vectorised
    pass, the block-rate updates in a ``lax.scan`` over its blocks (state batch-last, as in
    :mod:`._vqf_fast`), then its per-sample outputs, written into the ``(T, B, ...)`` output;
    the last ``T mod K`` samples (a partial block) from the final state.

    Why chunks: a fresh XLA:CPU buffer costs a page fault per 4 KiB at first touch (measured
    ~6 ns per 16 bytes, as much as writing them), and whole-run summaries (~76 bytes per
    sample) were faulted in at every call; a chunk's buffers are reused by the next chunk, and
    stay in cache.

    Args:
        config: the filter settings (one for the whole batch).
        acc, gyr, mag: ``(T, B, 3)`` checked samples; ``mag`` may be ``None`` without
            ``use_mag``.
        dt: ``(T,)`` intervals shared by all sequences, or ``(T, B)``, s.
        outputs: ``"q"``, ``"all"`` or ``"last"``, as in :func:`run_batched`.
        chunk_blocks: blocks per chunk (at most); default: on CPU about ``32768 / B`` (the
            window and the chunk's buffers stay in cache), on other backends the whole run.

    Returns:
        As :func:`._vqf_fast.vqf_scan_batch_last`; equal to scanning :func:`block_step`.
    """
    k_blk = config.correction_every
    dtype = acc.dtype
    n_t, n_b = acc.shape[:2]
    n_full, n_rem = divmod(n_t, k_blk)
    use_mag = config.use_mag
    shared = dt.ndim == 1
    keep = outputs != "last"

    first = ImuSample(
        acc[0], gyr[0], None if mag is None else mag[0], jnp.broadcast_to(dt[0], (n_b,))
    )
    state = _flat_state(jax.vmap(vqf_init, in_axes=(None, 0))(config, first))
    s_leaves, s_def = jax.tree.flatten(state)
    s_like = [jax.ShapeDtypeStruct(x.shape, x.dtype) for x in s_leaves]

    def prefix_of(s):
        """``R_z(δ) ⊗ q_E6_I ⊗ q_I_S`` of the state ``s`` before a block."""
        return ops.qmul(
            ops.qmul(ops.qz(s["delta"], ops.sincos), s["q_acc"]) if use_mag else s["q_acc"],
            s["q_gyr"],
        )

    def pre_q(prefix, bias, jb, dq, d):
        """The output of the sample with rotation ``dq`` = ``C_j`` (and interval ``d``) of a
        block whose pre-block product is ``prefix``: ``prefix ⊗ Exp(−J_j b) ⊗ C_j``, with
        ``J_j b = Σ_{i≤j} (C_i b) dt_i`` accumulated in ``jb``. Returns ``(jb, q)``."""
        jb = [a + x * d for a, x in zip(jb, ops.qrot(dq, bias))]
        q = ops.qmul(prefix, ops.qmul(_small_exp([-x for x in jb]), dq))
        neg = q[0] < 0.0
        return jb, [jnp.where(neg, -x, x) for x in q]

    def out_arrays(per: list[dict[str, Any]], axis: int) -> tuple[Array, ...]:
        """Per-sample outputs (a list of ``_output``-like dicts of ``(..., B)`` rows) stacked
        along ``axis``: ``(q,)`` or ``(q, bias, rest, mag_dist)``, components last."""
        q = jnp.stack([jnp.stack(o["q"], -1) for o in per], axis)
        if outputs == "q":
            return (q,)
        bias = jnp.stack([jnp.stack(o["bias"], -1) for o in per], axis)
        rest = jnp.stack([o["rest"] for o in per], axis)
        mag_dist = jnp.stack([o["mag_dist"] for o in per], axis)
        return q, bias, rest, mag_dist

    def chunk(sp, xt, d_k, n_blk):
        """``n_blk`` whole blocks from the packed state ``sp``, their samples as
        :func:`prepare` gives them. Returns the packed state after them and their outputs
        (:func:`out_arrays`, ``(n_blk·K, B, ...)``)."""
        rows = [xt[i] for i in range(xt.shape[0])]

        # a scan over the K samples of a block, each step vectorised over all blocks and
        # sequences (a Python loop would let XLA fuse the K-step chain of quaternion products
        # into every consumer and recompute it there)
        def add(sm, xd):
            xj, dj = xd
            m = xj[6:9] if use_mag else None
            sm = accumulate(sm, xj[0:3], xj[3:6], m, dj)
            return sm, (sm["dq"] if keep else None)

        sm = zero_summary(jnp.zeros((n_blk, n_b), dtype), use_mag)
        sm["t"] = sm["n"] = jnp.zeros(d_k.shape[1:], dtype)
        xs_k = ([r for r in rows], d_k)
        if keep:  # the block's last rotation is not needed (its output is post-update)
            sm, c_k = lax.scan(add, sm, jax.tree.map(lambda v: v[: k_blk - 1], xs_k))
            sm, _ = add(sm, jax.tree.map(lambda v: v[k_blk - 1], xs_k))
        else:
            sm, c_k = lax.scan(add, sm, xs_k)
        a_mean, g_mean, t_blk, blk = summarise(sm)
        t_blk = t_blk[:, 0] if shared else t_blk
        kc = _vqf_consts(config, t_blk, dtype)  # leaves (n_blk,) or (n_blk, B)

        blk_leaves, blk_def = jax.tree.flatten((a_mean, g_mean, blk))
        blk_bool = [v.dtype == jnp.bool_ for v in blk_leaves]
        k_leaves, k_def = jax.tree.flatten((t_blk, kc))
        k_bool = [v.dtype == jnp.bool_ for v in k_leaves]
        xs = (_pack(blk_leaves, dtype, 1), _pack(k_leaves, dtype, 1))

        def at(i):
            return tuple(lax.dynamic_index_in_dim(v, i, keepdims=False) for v in xs)

        # as in _vqf_fast: the inputs of block i come through the carry (prefetched)
        def body(carry, i):
            sp, (bp, kp) = carry
            s = _unpack_rows(sp, s_def, s_like)
            a_m, g_m, b = _unpack(bp, blk_def, blk_bool)
            dd, kk = _unpack(kp, k_def, k_bool)
            s_new = _update(config, kk, s, a_m, g_m, None, dd, b)
            rows = None
            if keep:
                # what the block's outputs need, row by row (each row its own vectorised
                # kernel; stacked here, every element of the stack would be computed apart)
                o = _output(config, s_new)
                rows = {"prefix": prefix_of(s), "bias": s["bias"], "post": o["q"]}
                if outputs == "all":
                    mag_dist = s["mag_dist"] if use_mag else jnp.zeros_like(s["rest"])
                    rows.update(rest=s["rest"], mag_dist=mag_dist, post_all=dict(o, q=None))
            nxt = at(jnp.minimum(i + 1, n_blk - 1))
            return (_pack_rows(jax.tree.leaves(s_new), dtype), nxt), rows

        (sp_end, _), rows = lax.scan(body, (sp, at(0)), jnp.arange(n_blk))
        if rows is None:
            return sp_end, None
        # block i's samples 0..K-2 from the state before block i, K-1 from the state after;
        # a scan again, so that its outputs are materialised rows
        assert c_k is not None

        def partial(jb, cd):
            return pre_q(rows["prefix"], rows["bias"], jb, *cd)

        jb0 = [jnp.zeros((n_blk, n_b), dtype)] * 3
        _, q_part = lax.scan(partial, jb0, (c_k, d_k[: k_blk - 1]))
        if outputs == "all":
            pre_o = {"bias": rows["bias"], "rest": rows["rest"], "mag_dist": rows["mag_dist"]}
            last = dict(rows["post_all"], q=rows["post"])
        else:
            pre_o, last = {}, {"q": rows["post"]}
        per = [dict(pre_o, q=[q[j] for q in q_part]) for j in range(k_blk - 1)]
        # lists of (n_blk, B) rows -> (n_blk, K, B, ...) -> (n_blk·K, B, ...)
        ys = out_arrays(per + [last], 1)
        return sp_end, tuple(y.reshape((n_blk * k_blk,) + y.shape[2:]) for y in ys)

    sensors = [v for v in (acc, gyr, mag if use_mag else None) if v is not None]

    def prepare(t0, n_blk):
        """Samples ``t0 .. t0 + n_blk·K - 1`` as ``(S, K, n_blk, B)`` component rows (acc,
        gyr, mag; sample-in-block second) and ``(K, n_blk, 1 or B)`` intervals: a copy of the
        window only (never of the whole input), made by one fusion where its result is carried
        (its consumers then take contiguous slices; fused into them, each of the S rows
        re-read the interleaved window: measured ~10 ns per sample)."""
        n = n_blk * k_blk
        x = jnp.concatenate([lax.dynamic_slice_in_dim(v, t0, n) for v in sensors], -1)
        xt = jnp.transpose(x.reshape(n_blk, k_blk, n_b, x.shape[-1]), (3, 1, 0, 2))
        d = lax.dynamic_slice_in_dim(dt, t0, n)
        d_k = jnp.swapaxes(d.reshape((n_blk, k_blk) + d.shape[1:]), 0, 1)
        return xt, (d_k[..., None] if shared else d_k)

    if chunk_blocks is None:  # on CPU by volume; elsewhere (kernel launches cost) one chunk
        cpu = jax.default_backend() == "cpu"
        chunk_blocks = max(8, _CHUNK_ROWS // n_b) if cpu else max(n_full, 1)
    c_blk = _chunk_blocks(n_full, chunk_blocks)
    n_ch, r_blk = divmod(n_full, c_blk)
    n_c = c_blk * k_blk
    sp = _pack_rows(s_leaves, dtype)
    out = None  # the outputs, written chunk by chunk in place
    if keep:
        out = [jnp.zeros((n_t, n_b, 4), dtype)]
        if outputs == "all":
            out += [jnp.zeros((n_t, n_b, 3), dtype)] + [jnp.zeros((n_t, n_b), bool)] * 2

    def put(out, ys, t0):
        return [lax.dynamic_update_slice_in_dim(o, y, t0, 0) for o, y in zip(out, ys)]

    if n_ch > 0:
        # as in the block scan: chunk ch's samples come through the carry, prepared by ch - 1
        def outer(carry, ch):
            sp, out, (xt, d_k) = carry
            sp, ys = chunk(sp, xt, d_k, c_blk)
            if out is not None:
                out = put(out, ys, ch * n_c)
            nxt = prepare(jnp.minimum(ch + 1, n_ch - 1) * n_c, c_blk)
            return (sp, out, nxt), None

        (sp, out, _), _ = lax.scan(outer, (sp, out, prepare(0, c_blk)), jnp.arange(n_ch))
    t0 = n_ch * n_c
    if r_blk > 0:  # a last, shorter chunk
        sp, ys = chunk(sp, *prepare(t0, r_blk), r_blk)
        if out is not None:
            out = put(out, ys, t0)
        t0 += r_blk * k_blk
    s_end = _unpack_rows(sp, s_def, s_like)

    # the last n_rem samples: part of a block, outputs from the state before it
    part = zero_summary(jnp.zeros((n_b,), dtype), False)
    c_j, d_j = [], []
    for j in range(n_rem):
        d = dt[t0 + j][None] if shared else dt[t0 + j]
        g = [gyr[t0 + j, :, i] for i in range(3)]
        part["dq"], part["jac"], _ = _rotation_part(part, g, d)
        c_j.append(part["dq"])
        d_j.append(d)
    if outputs == "last":
        if n_rem == 0:
            o = _output(config, s_end)
        else:
            o = _quat_out(config, s_end, part["dq"], part["jac"])
        return FilterOut(
            q_world_sensor=jnp.stack(o["q"], axis=-1),
            bias_rad_s=jnp.stack(o["bias"], axis=-1),
            rest=o["rest"],
            mag_disturbed=o["mag_dist"],
        )
    assert out is not None
    if n_rem > 0:
        prefix, jb, per = prefix_of(s_end), [jnp.zeros_like(s_end["delta"])] * 3, []
        mag_dist = s_end["mag_dist"] if use_mag else jnp.zeros_like(s_end["rest"])
        for dq, d in zip(c_j, d_j):
            jb, q = pre_q(prefix, s_end["bias"], jb, dq, d)
            per.append({"q": q, "bias": s_end["bias"], "rest": s_end["rest"], "mag_dist": mag_dist})
        out = put(out, out_arrays(per, 0), t0)
    if outputs == "q":
        return out[0]
    return FilterOut(*out)
