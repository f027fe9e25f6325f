"""``VqfConfig(correction_every=K)``: corrections at block rate (``_vqf_block``).

The two forms (the one-sample ``block_step`` that ``run`` scans and the live path uses, and
the cohort scan of ``run_batched``) agree to float64 rounding in every output mode, with
intervals of their own per sequence, a length that is not a multiple of ``K`` and invalid
(all-zero) samples; the first-order bias correction of the preintegrated rotation is checked
against exact integration; and the block-rate filter stays within a small angle of the
per-sample one. The shared filter contract (rest, tracking, half turn, bias, jit/vmap/grad)
runs on the block form in ``tests/orientation/test_orientation.py``.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.spatial.transform import Rotation
from test_vqf_fast import DT, cohort

from jaxmocap import orientation as ori
from jaxmocap.orientation import _vqf_fast


def per_sequence(cfg, acc, gyr, mag, dt):
    """The scan of the one-sample ``block_step`` (``run`` given its initial state: without
    one it takes the cohort scan with ``B = 1``), sequence by sequence, as ``(T, B, ...)``."""
    outs = []
    for b in range(acc.shape[1]):
        d = np.broadcast_to(dt, acc.shape[:1]) if np.ndim(dt) == 0 else dt[:, b]
        m = None if mag is None else mag[:, b]
        s0 = ori.init(cfg, ori.ImuSample(acc[0, b], gyr[0, b], None if m is None else m[0], d[0]))
        outs.append(ori.run(cfg, acc[:, b], gyr[:, b], m, d, outputs="all", state0=s0))
    return jax.tree.map(lambda *x: np.stack([np.asarray(v) for v in x], 1), *outs)


@pytest.mark.parametrize("k", [3, 4])
def test_cohort_scan_equals_step_form_float64(k):
    cfg = ori.VqfConfig(correction_every=k)
    acc, gyr, mag = (x[:499] for x in cohort())  # 499 samples: not a multiple of 3 or 4
    acc[100:107, 0] = 0.0  # invalid accelerometer samples (a whole block among them)
    mag[300:340, 1] = 0.0  # invalid magnetometer samples
    dts = DT * np.random.default_rng(3).uniform(0.7, 1.3, acc.shape[:2])  # (T, B)
    ref = per_sequence(cfg, acc, gyr, mag, dts)
    fast = ori.run_batched(cfg, acc, gyr, mag, dts, outputs="all")
    for field in ref._fields:
        a, b = np.asarray(getattr(fast, field)), getattr(ref, field)
        assert a.shape == b.shape and a.dtype == b.dtype, field
        np.testing.assert_allclose(a, b, atol=1e-12, err_msg=field)
    assert ref.mag_disturbed[:, 2].any()
    q = ori.run_batched(cfg, acc, gyr, mag, dts)
    np.testing.assert_allclose(np.asarray(q), ref.q_world_sensor, atol=1e-12)
    last = ori.run_batched(cfg, acc, gyr, mag, dts, outputs="last")
    for field in ref._fields:
        np.testing.assert_allclose(
            np.asarray(getattr(last, field)), getattr(ref, field)[-1], atol=1e-12
        )


def test_chunks_of_the_cohort_scan_change_nothing():
    """The cohort scan runs in chunks of whole blocks: 166 blocks in chunks of at most 7 (no
    divisor: 23 chunks and a shorter last one), then a partial block, equal to one chunk, with
    intervals of their own per sequence. ("q" is "all" without the other outputs.)"""
    from jaxmocap.orientation._vqf_block import vqf_scan_blocks

    cfg = ori.VqfConfig(correction_every=3)
    acc, gyr, mag = (jnp.asarray(x[:499]) for x in cohort())
    dts = jnp.asarray(DT * np.random.default_rng(4).uniform(0.7, 1.3, acc.shape[:2]))
    for mode in ("all", "last"):
        one = vqf_scan_blocks(cfg, acc, gyr, mag, dts, mode, 1000)
        got = vqf_scan_blocks(cfg, acc, gyr, mag, dts, mode, 7)
        for a, b in zip(jax.tree.leaves(got), jax.tree.leaves(one)):
            assert a.shape == b.shape and a.dtype == b.dtype, mode
            np.testing.assert_allclose(np.asarray(a), np.asarray(b), atol=1e-12, err_msg=mode)


def test_cohort_scan_six_axis_shared_interval_and_exact_blocks():
    cfg = ori.VqfConfig(correction_every=5, use_mag=False, motion_bias=False)
    acc, gyr, _ = cohort()  # 500 samples: exactly 100 blocks
    ref = per_sequence(cfg, acc, gyr, None, DT)
    fast = ori.run_batched(cfg, acc, gyr, None, DT, outputs="all")
    np.testing.assert_allclose(np.asarray(fast.q_world_sensor), ref.q_world_sensor, atol=1e-12)
    np.testing.assert_allclose(np.asarray(fast.bias_rad_s), ref.bias_rad_s, atol=1e-12)
    np.testing.assert_array_equal(np.asarray(fast.rest), ref.rest)
    assert ref.rest[:, 1].any() and not ref.rest[:, 0].any()
    last = ori.run_batched(cfg, acc, gyr, None, DT, outputs="last")
    np.testing.assert_allclose(np.asarray(last.q_world_sensor), ref.q_world_sensor[-1], atol=1e-12)


def test_run_of_one_sequence_is_the_cohort_scan():
    cfg = ori.VqfConfig(correction_every=4)
    acc, gyr, mag = (x[:203] for x in cohort())
    ref = per_sequence(cfg, acc, gyr, mag, DT)
    for b in range(acc.shape[1]):
        q = ori.run(cfg, acc[:, b], gyr[:, b], mag[:, b], DT)
        np.testing.assert_allclose(np.asarray(q), ref.q_world_sensor[:, b], atol=1e-12)
    last = ori.run(cfg, acc[:, 0], gyr[:, 0], mag[:, 0], DT, outputs="last")
    np.testing.assert_allclose(np.asarray(last.bias_rad_s), ref.bias_rad_s[-1, 0], atol=1e-12)


def test_one_sample_blocks_are_the_per_sample_filter():
    acc, gyr, mag = cohort(n=300)
    a = ori.run_batched(ori.VqfConfig(correction_every=1), acc, gyr, mag, DT)
    b = ori.run_batched(ori.VqfConfig(), acc, gyr, mag, DT)
    np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_block_rate_is_as_accurate_as_the_per_sample_filter():
    """Corrections every 40 ms instead of every 10 ms, on a noisy rotating, accelerating,
    gyro-biased motion with a known attitude: after convergence the error against the truth
    is the same to a small fraction of a degree (the low-pass time constants are seconds)."""
    from test_orientation import angle_err, noisy_motion

    q_true, acc, gyr, mag = noisy_motion()
    err = {}
    for k in (1, 4):
        q = ori.run(ori.VqfConfig(correction_every=k), acc, gyr, mag, DT)
        err[k] = np.degrees(angle_err(q, q_true))[500:]  # after 5 s
    assert abs(err[4].mean() - err[1].mean()) < 0.05, (err[1].mean(), err[4].mean())
    assert err[4].max() < err[1].max() + 0.2


def test_bias_correction_of_the_preintegrated_rotation_is_first_order():
    """``Exp(−J b) ⊗ ∏ Exp(ω dt)`` against ``∏ Exp((ω − b) dt)`` (SciPy): the error falls
    with the square of the block length, and is below 1e-4 ° for a 40 ms block."""
    rng = np.random.default_rng(0)
    b = np.array([0.03, -0.02, 0.025])  # rad/s (~1.7 °/s)
    errs = []
    for k in (4, 8, 16):
        w = rng.normal(0.0, 3.0, (k, 3))  # rad/s
        exact = Rotation.identity()
        for wi in w:
            exact = exact * Rotation.from_rotvec((wi - b) * DT)
        sm = {"dq": [jnp.ones(()), jnp.zeros(()), jnp.zeros(()), jnp.zeros(())]}
        sm["jac"] = [jnp.zeros(())] * 9
        from jaxmocap.orientation._vqf_block import _rotation_part

        for wi in w:
            sm["dq"], sm["jac"], _ = _rotation_part(sm, [jnp.asarray(x) for x in wi], DT)
        q = np.asarray(_vqf_fast._bias_corrected(sm["dq"], sm["jac"], list(jnp.asarray(b))))
        got = Rotation.from_quat(np.roll(q, -1))
        errs.append(np.degrees((got.inv() * exact).magnitude()))
    assert errs[0] < 1e-4, errs
    # quadrupling the block: the error grows by about 16 (not 4: second order)
    assert errs[2] > 4 * errs[0]


def test_float32_under_jit_as_close_to_float64_as_the_per_sample_filter():
    """float32 rounding changes the block-rate filter no more than it changes the per-sample
    one. (``tau_acc`` off the block grid: with 3 s = 75 blocks exactly, float32 and float64
    disagree on which block starts the low-pass, a tie of the data, not an error.)"""
    acc, gyr, mag = cohort()
    a32, g32, m32 = (x.astype(np.float32) for x in (acc, gyr, mag))
    err = {}
    for k in (1, 4):
        cfg = ori.VqfConfig(correction_every=k, tau_acc=3.013)
        q64 = np.asarray(ori.run_batched(cfg, acc, gyr, mag, DT))
        f = jax.jit(lambda a, g, m, cfg=cfg: ori.run_batched(cfg, a, g, m, np.float32(DT)))
        q32 = f(a32, g32, m32)
        assert q32.dtype == jnp.float32
        q32 = np.asarray(q32, np.float64)
        err[k] = np.minimum(np.abs(q32 - q64).max(-1), np.abs(q32 + q64).max(-1))
    assert np.median(err[4]) < 1e-5
    assert err[4].mean() < 2.0 * err[1].mean() + 1e-6, (err[1].mean(), err[4].mean())
    assert err[4].max() < 1e-2


def test_gradient_through_the_cohort_scan_matches_finite_differences():
    acc, gyr, mag = (x[:400, :2] for x in cohort())
    qt = jnp.asarray([0.3, 0.5, -0.2, 0.78])

    def loss(v):
        cfg = ori.VqfConfig(tau_acc=v, rest_bias=False, mag_rejection=False, correction_every=4)
        q = ori.run_batched(cfg, acc, gyr, mag, DT, outputs="last").q_world_sensor
        return jnp.sum(1.0 - jnp.sum(q * qt[None], axis=-1) ** 2)

    v = jnp.asarray(0.6234)  # off the block grid: ±h does not move the start of the low-pass
    g = jax.grad(loss)(v)
    h = 1e-5
    fd = (loss(v + h) - loss(v - h)) / (2 * h)
    assert np.isfinite(g) and abs(float(g)) > 1e-9
    np.testing.assert_allclose(float(g), float(fd), rtol=2e-4, atol=1e-9)


def test_vmap_of_the_cohort_scan_over_groups():
    cfg = ori.VqfConfig(correction_every=4)
    acc, gyr, mag = cohort(n=200, b=4)
    whole = np.asarray(ori.run_batched(cfg, acc, gyr, mag, DT))
    groups = lambda x: jnp.stack([x[:, :2], x[:, 2:]])  # noqa: E731  (2 groups of 2)
    vm = jax.vmap(lambda a, g, m: ori.run_batched(cfg, a, g, m, DT))
    got = np.asarray(vm(groups(acc), groups(gyr), groups(mag)))
    np.testing.assert_allclose(np.concatenate([got[0], got[1]], 1), whole, atol=1e-12)


@pytest.mark.parametrize("bad", [0, -2, 2.5, True])
def test_bad_block_length_is_loud(bad):
    with pytest.raises(ValueError, match="correction_every"):
        ori.VqfConfig(correction_every=bad)


def test_state_of_another_block_length_is_loud():
    acc, gyr, mag = cohort(n=5, b=1)
    sample = ori.ImuSample(*(jnp.asarray(x[0, 0]) for x in (acc, gyr, mag)), jnp.asarray(DT))
    blocked = ori.init(ori.VqfConfig(correction_every=4), sample)
    plain = ori.init(ori.VqfConfig(), sample)
    with pytest.raises(ValueError, match="block summary"):
        ori.step(ori.VqfConfig(), blocked, sample)
    with pytest.raises(ValueError, match="correction_every > 1 needs a state"):
        ori.step(ori.VqfConfig(correction_every=4), plain, sample)
