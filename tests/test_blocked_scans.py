"""The causal scans that the cohort runs in fixed time blocks, their state carried from block
to block (issue 12): the orientation filter (``_bucket.orient_blocks``), the chain's support
scan (``_support.chain_support_blocks``), the support leg (``_support.support_contact``), the
chain methods (``pipeline._chain_methods``) and the foot INS (``pipeline._fused_trials``);
and the stance detectors, which look at the whole trial, padded to powers of two
(``pipeline.stance_length``) and masked.
Blocks equal the whole-array scan, padded stance the unpadded one, and trials of different
lengths (different length buckets) share one compilation of each stage."""

from __future__ import annotations

import logging
import re
from collections import Counter
from contextlib import contextmanager

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxmocap import default_skeleton
from jaxmocap._bucket import orient_blocks
from jaxmocap.displacement import (
    FusedConfig,
    _support,
    chain_support,
    fused_displacement,
    support_side,
)
from jaxmocap.gait import AdaptiveStanceConfig
from jaxmocap.gait import adaptive_stance as _adaptive_stance
from jaxmocap.orientation import VqfConfig, run_batched
from jaxmocap.orientation._vqf_fast import vqf_block_init, vqf_block_scan, vqf_scan_batch_last


@contextmanager
def _compiled():
    """Counts ``Compiling <name>`` log records (``jax_log_compiles``) by name while active."""
    names: Counter[str] = Counter()

    class _Handler(logging.Handler):
        def emit(self, record):
            m = re.search(r"Compiling (\S+)", record.getMessage())
            if m:
                names[m.group(1)] += 1

    handler, logger = _Handler(), logging.getLogger("jax")
    old_level, old_flag = logger.level, jax.config.jax_log_compiles
    logger.addHandler(handler)
    logger.setLevel(logging.WARNING)
    jax.config.update("jax_log_compiles", True)
    try:
        yield names
    finally:
        jax.config.update("jax_log_compiles", old_flag)
        logger.removeHandler(handler)
        logger.setLevel(old_level)


def _count(names: Counter, fn: str) -> int:
    return sum(v for k, v in names.items() if re.search(rf"\b{fn}\b", k))


def _imu(rng, t: int, b: int):
    acc = rng.normal(0, 1.0, (t, b, 3)) + np.array([0.0, 0.0, 9.81])
    gyr = rng.normal(0, 0.5, (t, b, 3))
    mag = rng.normal(0, 1.0, (t, b, 3)) + np.array([0.0, 20.0, -40.0])
    return acc, gyr, mag


def _quats(rng, t: int) -> np.ndarray:
    w = np.cumsum(rng.normal(0, 0.05, (t, 7, 3)), 0)
    a = np.linalg.norm(w, axis=-1, keepdims=True)
    return np.concatenate([np.cos(a / 2), np.sin(a / 2) * w / np.maximum(a, 1e-12)], -1)


def _stance(rng, t: int) -> np.ndarray:
    return np.repeat(rng.random((t // 30 + 1, 2)) < 0.5, 30, 0)[:t]


@pytest.mark.parametrize("use_mag", [True, False])
@pytest.mark.parametrize("shared_dt", [True, False])
def test_vqf_blocks_equal_the_whole_scan(use_mag, shared_dt):
    """Blocks of 64 samples (the last one padded and trimmed) give the whole-array scan's
    orientations to float64 rounding, with and without magnetometer, with one interval for
    all sequences and with each its own."""
    rng = np.random.default_rng(3)
    t, b = 333, 3
    acc, gyr, mag = _imu(rng, t, b)
    dt = np.full((t, b), 0.01) if shared_dt else rng.uniform(0.009, 0.011, (t, b))
    cfg = VqfConfig(use_mag=use_mag)
    m = mag if use_mag else None
    want = np.asarray(run_batched(cfg, acc, gyr, m, dt))
    got = orient_blocks(cfg, acc, gyr, m, dt, block=64)
    assert got.shape == want.shape == (t, b, 4)
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-13)


def test_vqf_blocks_leave_other_configs_to_the_whole_scan():
    """Block-rate corrections have no blocked scan: ``None``, the caller runs the whole array."""
    acc, gyr, mag = _imu(np.random.default_rng(0), 16, 1)
    assert (
        orient_blocks(VqfConfig(correction_every=4), acc, gyr, mag, np.full((16, 1), 0.01)) is None
    )


def test_vqf_block_scan_grad_equals_the_whole_scan():
    """The gradient through two blocks (state handed over) equals the whole scan's."""
    rng = np.random.default_rng(5)
    t, b = 80, 2
    acc, gyr, _ = _imu(rng, t, b)
    dt = jnp.full((t,), 0.01)
    cfg = VqfConfig(use_mag=False)
    w = jnp.asarray(rng.normal(size=(t, b, 4)))

    def whole(g):
        return jnp.sum(w * vqf_scan_batch_last(cfg, jnp.asarray(acc), g, None, dt, "q"))

    def blocks(g):
        a = jnp.asarray(acc)
        s = vqf_block_init(cfg, a[:40], g[:40], None, dt[:40])
        s, q1 = vqf_block_scan(cfg, s, a[:40], g[:40], None, dt[:40])
        _, q2 = vqf_block_scan(cfg, s, a[40:], g[40:], None, dt[40:])
        return jnp.sum(w * jnp.concatenate([q1, q2]))

    g0 = jnp.asarray(gyr)
    np.testing.assert_allclose(float(blocks(g0)), float(whole(g0)), rtol=1e-13)
    np.testing.assert_allclose(
        np.asarray(jax.grad(blocks)(g0)), np.asarray(jax.grad(whole)(g0)), rtol=1e-9, atol=1e-12
    )


@pytest.mark.parametrize("block", [50, 256, 4096])
def test_chain_support_blocks_equal_the_whole_scan(block):
    """The chain's support in blocks (look-ahead from the whole trial, the sample before each
    block for the contact velocity) equals :func:`chain_support` exactly."""
    rng = np.random.default_rng(block)
    t = 1000
    q, st = _quats(rng, t), _stance(rng, t)
    sk = default_skeleton(1.75)
    want = np.asarray(chain_support(sk, q, st, 100.0))
    got = _support.chain_support_blocks(sk, q, st, 100.0, block=block)
    assert got.dtype == want.dtype and got.shape == (t, 2)
    np.testing.assert_array_equal(got, want)


def test_support_contact_blocks_equal_the_whole_scan(monkeypatch):
    """The support leg in blocks of 70 samples (carried over) equals one scan."""
    rng = np.random.default_rng(7)
    st = _stance(rng, 500)
    side = np.asarray(jax.jit(support_side)(st))
    want = st | np.stack([side == 0, side == 1], axis=-1)
    monkeypatch.setattr(_support, "SCAN_BLOCK", 70)
    np.testing.assert_array_equal(_support.support_contact(st), want)


def test_blocked_stages_compile_once_for_trials_of_several_lengths(monkeypatch):
    """Trials of three lengths (three length buckets of the cohort) compile each blocked stage
    once: the orientation block scan, the chain's support block and the support leg."""
    from jaxmocap import pipeline
    from jaxmocap.pipeline import bucket_length

    lengths = (300, 650, 1000)
    assert len({bucket_length(n) for n in lengths}) == 3
    rng = np.random.default_rng(11)
    sk = default_skeleton(1.7)
    monkeypatch.setattr(_support, "SCAN_BLOCK", 136)
    monkeypatch.setattr(pipeline, "POINTWISE_BLOCK", 136)
    cfg = VqfConfig(use_mag=False)
    with _compiled() as names:
        for n in lengths:
            acc, gyr, _ = _imu(rng, n, 2)
            q = orient_blocks(cfg, acc, gyr, None, np.full((n, 2), 0.01), block=136)
            assert q.shape == (n, 2, 4) and np.isfinite(q).all()
            qs, st = _quats(rng, n), _stance(rng, n)
            assert _support.chain_support_blocks(sk, qs, st, 100.0, block=136).shape == (n, 2)
            assert _support.support_contact(st).shape == (n, 2)
            chain = pipeline._chain_methods(sk, qs, st.astype(float), st, True)
            assert chain["fk"].shape == (n, 3)
    assert _count(names, "vqf_block_scan") == 1, names
    assert _count(names, "chain_methods_block") == 1, names
    assert _count(names, "chain_support_block") == 1, names
    assert _count(names, "support_side") == 1, names


@pytest.mark.parametrize("flat_ground", [True, False])
@pytest.mark.parametrize("block", [100, 999, 4096])
def test_chain_methods_blocks_equal_the_whole_call(flat_ground, block, monkeypatch):
    """The chain methods in blocks (state carried over): the anchored chain bit for bit, the
    planar methods to the rounding of their running sums (restarted at every block)."""
    from jaxmocap import pipeline

    rng = np.random.default_rng(block)
    t = 1000
    q, st = _quats(rng, t), _stance(rng, t)
    fk_st = np.repeat(rng.random((t // 25 + 1, 2)) < 0.5, 25, 0)[:t].astype(float)
    sk = default_skeleton(1.75)
    want = pipeline._chain_methods_jit(sk, q, fk_st, st, flat_ground)
    monkeypatch.setattr(pipeline, "POINTWISE_BLOCK", block)
    got = pipeline._chain_methods(sk, q, fk_st, st, flat_ground)
    assert set(got) == set(want)
    np.testing.assert_array_equal(got["fk"], np.asarray(want["fk"]))
    for k in ("signed", "paper", "paper_abs"):
        assert got[k].shape == (t, 2)
        np.testing.assert_allclose(got[k], np.asarray(want[k]), rtol=0, atol=1e-13)


def test_chain_methods_block_grad_equals_the_whole_call():
    """Gradients with respect to the orientations through two blocks (state handed over)
    equal those of the whole-array methods."""
    from jaxmocap.displacement._root import chain_methods_block, chain_methods_start
    from jaxmocap.pipeline import _chain_methods_jit

    rng = np.random.default_rng(2)
    t, k = 60, 30
    q0, st = _quats(rng, t), _stance(rng, t)
    fk_st = np.repeat(rng.random((t // 10 + 1, 2)) < 0.5, 10, 0)[:t].astype(float)
    side = np.asarray(jax.jit(support_side)(st))
    sk = default_skeleton(1.75)
    w = {
        m: jnp.asarray(rng.normal(size=(t, 3 if m == "fk" else 2)))
        for m in ("fk", "signed", "paper")
    }

    def loss(out):
        return sum(jnp.sum(w[m] * out[m]) for m in w)

    def whole(q):
        return loss(_chain_methods_jit(sk, q, fk_st, st, True))

    def blocks(q):
        s = chain_methods_start(sk, q[:1], fk_st[:1])
        q_ext = jnp.concatenate([q, q[-1:]])
        side_ext = np.concatenate([side, side[-1:]])
        s, a = chain_methods_block(sk, s, q_ext[: k + 1], fk_st[:k], side_ext[: k + 1])
        _, b = chain_methods_block(sk, s, q_ext[k:], fk_st[k:], side_ext[k:])
        return loss({m: jnp.concatenate([a[m], b[m]]) for m in w})

    qj = jnp.asarray(q0)
    np.testing.assert_allclose(float(blocks(qj)), float(whole(qj)), rtol=1e-12)
    np.testing.assert_allclose(
        np.asarray(jax.jit(jax.grad(blocks))(qj)),
        np.asarray(jax.jit(jax.grad(whole))(qj)),
        rtol=1e-9,
        atol=1e-11,
    )


def _fused_inputs(rng, t: int):
    """A foot INS call's arrays for ``t`` samples: segment and foot sensor orientations,
    foot IMU samples, stance, intervals, magnetometers."""
    q = _quats(rng, t)
    acc = rng.normal(0, 1.0, (t, 2, 3)) + np.array([0.0, 0.0, 9.81])
    gyr = rng.normal(0, 0.5, (t, 2, 3))
    mag = rng.normal(0, 1.0, (t, 2, 3)) + np.array([0.0, 20.0, -40.0])
    q_sf = q[:, [3, 6]] + rng.normal(0, 0.01, (t, 2, 4))
    dt = rng.uniform(0.009, 0.011, t)
    return q, acc, gyr, _stance(rng, t).astype(float), dt, q_sf, mag


_FUSED_CONFIGS = {
    "chain": FusedConfig(),
    "zupt": FusedConfig(use_chain=False, use_attitude=False),
    "mag_start": FusedConfig(
        use_mag_heading=True, use_attitude=False, mag_heading_reference="start"
    ),
}


@pytest.mark.parametrize("which", sorted(_FUSED_CONFIGS))
def test_fused_blocks_equal_the_whole_call(which, monkeypatch):
    """The foot INS in blocks of 100 samples (state carried over, trials of three lengths
    vmapped in one call, and one alone) equals the whole-trial ``fused_displacement`` to
    float64 rounding: with the chain (30 states), without it (two 15-state filters) and with
    the magnetometer heading (its reference from the whole trial first)."""
    from jaxmocap import pipeline

    cfg = _FUSED_CONFIGS[which]
    rng = np.random.default_rng(17)
    sk = default_skeleton(1.75)
    monkeypatch.setattr(pipeline, "FUSED_BLOCK", 100)
    reqs, wants = [], []
    for t in (333, 250, 401):
        q, acc, gyr, st, dt, q_sf, mag = _fused_inputs(rng, t)
        kw = dict(
            config=cfg,
            q_world_sensor_feet=q_sf,
            sensor_offset_m=rng.normal(0, 0.05, (2, 3)),
            mag_feet=mag if cfg.use_mag_heading else None,
        )
        reqs.append(pipeline._Request(fused_displacement, (sk, q, acc, gyr, st, dt), kw))
        wants.append(eqx.filter_jit(fused_displacement)(sk, q, acc, gyr, st, dt, **kw))
    assert len({pipeline._request_key(r) for r in reqs}) == 1  # one group: any lengths
    for got, want in [
        *zip(pipeline._run_batched(reqs), wants),
        (pipeline._run_batched(reqs[:1])[0], wants[0]),
    ]:
        for g, w in zip(got, want):
            assert g.shape == w.shape
            np.testing.assert_allclose(g, np.asarray(w), rtol=0, atol=1e-12)


def _cut_walk(rng, t: int):
    """A foot's IMU samples of a walk-like series (stance and swing of ~1.1 s strides)."""
    k = np.arange(t)
    swing = (k % 110) > 60
    gyr = rng.normal(0, 0.02, (t, 3)) + swing[:, None] * np.array([0.0, 4.0, 0.0])
    acc = rng.normal(0, 0.05, (t, 3)) + np.array([0.0, 0.0, 9.81])
    acc += swing[:, None] * rng.normal(0, 3.0, (t, 3))
    return acc, gyr


@pytest.mark.parametrize("n", [700, 727])
def test_adaptive_stance_padded_equals_unpadded(n):
    """Padded at the end (by 0, 3 or many samples) and masked, the adaptive detector gives the
    unpadded series' stance on every sample: the padding counts as beyond the end. (The
    series of 727 samples ends 7 samples into a swing, which the short-swing filling closes
    in the unpadded series; before, that filling's erosion saw the padding as swing and the
    last samples depended on the padding.)"""
    adaptive_stance = eqx.filter_jit(_adaptive_stance)
    cfg = AdaptiveStanceConfig()
    acc, gyr = _cut_walk(np.random.default_rng(n), n)
    want = np.asarray(adaptive_stance(acc, gyr, 100.0, cfg))
    assert want.any() and not want.all()
    for m in (n, n + 3, 2048):
        pad = [(0, m - n), (0, 0)]
        got = np.asarray(
            adaptive_stance(
                np.pad(acc, pad, mode="edge"),
                np.pad(gyr, pad, mode="edge"),
                100.0,
                cfg,
                valid=np.arange(m) < n,
            )
        )
        np.testing.assert_array_equal(got[:n], want, err_msg=f"padded to {m}")
        assert not got[n:].any()


def test_stance_and_foot_ins_compile_once_for_trials_of_several_lengths(monkeypatch):
    """Trials of three lengths in three length buckets: the stance detector (padded to one
    power of two) and the blocked foot INS (one trial at a time, and two vmapped) compile
    once each."""
    from jaxmocap import pipeline
    from jaxmocap.pipeline import bucket_length, stance_length

    _adaptive_jit = eqx.filter_jit(_adaptive_stance)
    lengths = (520, 700, 1000)
    assert len({bucket_length(n) for n in lengths}) == 3
    assert len({stance_length(n) for n in lengths}) == 1
    monkeypatch.setattr(pipeline, "FUSED_BLOCK", 128)
    rng = np.random.default_rng(4)
    sk = default_skeleton(1.7)
    cfg = FusedConfig(use_chain=False, use_attitude=False)
    cfg_adapt = pipeline.ProcessConfig().stance.adaptive
    with _compiled() as names:
        reqs = []
        for n in lengths:
            acc, gyr = _cut_walk(rng, n)
            pad = pipeline._Pad(n, stance_length(n), masked=True)
            st = pad.trim(_adaptive_jit(pad(acc), pad(gyr), 100.0, cfg_adapt, valid=pad.valid))
            assert st.shape == (n,)
            q, acc2, gyr2, st2, dt, q_sf, _ = _fused_inputs(rng, n)
            kw = dict(config=cfg, q_world_sensor_feet=q_sf, sensor_offset_m=np.zeros((2, 3)))
            reqs.append(pipeline._Request(fused_displacement, (sk, q, acc2, gyr2, st2, dt), kw))
            (out,) = pipeline._run_batched(reqs[-1:])
            assert out.pelvis_m.shape == (n, 3)
        pipeline._run_batched(reqs[:2])
        pipeline._run_batched(reqs[1:])
    assert _count(names, "adaptive_stance") == 1, names
    # the first block and the later ones in one function: one trial at a time, and vmapped
    # over two trials
    assert _count(names, "_fused_step") == 2, names
