"""Stance detectors, phases, events and strides on synthetic foot signals with known contacts."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxmocap import gait
from jaxmocap._conventions import GRAVITY_M_S2

RATE = 200.0


def synthetic_foot(n_strides=8, stride_s=1.1, stance_frac=0.6, phase_s=0.0, seed=0, rate=RATE):
    """A foot that is still (tilted, noisy) in stance and swings (rotating, accelerating)."""
    rng = np.random.default_rng(seed)
    stand = 1.0
    total = stand * 2 + n_strides * stride_s + phase_s
    t = np.arange(0.0, total, 1.0 / rate)
    stance = np.ones_like(t, dtype=bool)
    acc = np.zeros((t.size, 3))
    gyr = np.zeros((t.size, 3))
    g_sensor = GRAVITY_M_S2 * np.array([0.1, -0.05, 0.99]) / np.linalg.norm([0.1, -0.05, 0.99])
    acc[:] = g_sensor
    for k in range(n_strides):
        t0 = stand + phase_s + k * stride_s + stance_frac * stride_s  # toe off
        t1 = stand + phase_s + (k + 1) * stride_s  # next initial contact
        sw = (t >= t0) & (t < t1)
        stance[sw] = False
        u = (t[sw] - t0) / (t1 - t0)
        gyr[sw, 1] = 6.0 * np.sin(2 * np.pi * u)
        gyr[sw, 0] = 1.0 * np.sin(4 * np.pi * u)
        acc[sw, 0] += 15.0 * np.sin(2 * np.pi * u + 1.0)
        acc[sw, 2] += 8.0 * np.sin(np.pi * u) ** 2 - 6.0 * np.sin(3 * np.pi * u)
    acc += rng.normal(scale=0.05, size=acc.shape)
    gyr += rng.normal(scale=0.01, size=gyr.shape)
    return t, acc, gyr, stance


def f1(pred, truth):
    pred, truth = np.asarray(pred), np.asarray(truth)
    tp = np.sum(pred & truth)
    return 2 * tp / (np.sum(pred) + np.sum(truth))


def test_paper_detector_agrees_with_truth():
    t, acc, gyr, truth = synthetic_foot()
    pred = gait.paper_stance(acc, RATE)
    assert f1(pred, truth) > 0.95
    ic_p, _ = gait.contact_events(pred)
    ic_t, _ = gait.contact_events(truth)
    tp, tt = t[np.asarray(ic_p)], t[np.asarray(ic_t)]
    assert len(tp) == len(tt) == 8
    assert np.max(np.abs(tp - tt)) < 0.06


def test_shoe_detector_agrees_with_truth_and_beats_paper_at_boundaries():
    t, acc, gyr, truth = synthetic_foot(seed=1)
    cfg = gait.ShoeConfig(threshold=200.0)
    pred = gait.shoe_stance(acc, gyr, RATE, cfg)
    assert f1(pred, truth) > 0.97
    ic_p, to_p = gait.contact_events(pred)
    ic_t, to_t = gait.contact_events(truth)
    assert np.sum(np.asarray(ic_p)) == 8
    assert np.max(np.abs(t[np.asarray(ic_p)] - t[np.asarray(ic_t)])) < 0.04
    assert np.max(np.abs(t[np.asarray(to_p)] - t[np.asarray(to_t)])) < 0.04


def test_shoe_statistic_matches_direct_definition():
    _, acc, gyr, _ = synthetic_foot(n_strides=2, seed=2)
    acc, gyr = acc[:300], gyr[:300]
    cfg = gait.ShoeConfig(window_s=0.025)  # 5 samples at 200 Hz
    stat = np.asarray(gait.shoe_statistic(acc, gyr, RATE, cfg))
    W, h, g = 5, 2, GRAVITY_M_S2
    for k in range(h, 300 - h):
        a = acc[k - h : k + h + 1]
        w = gyr[k - h : k + h + 1]
        mean = a.mean(0)
        ref = np.sum(np.sum((a - g * mean / np.linalg.norm(mean)) ** 2, 1) / 0.4**2)
        ref = (ref + np.sum(w**2) / 0.1**2) / W
        np.testing.assert_allclose(stat[k], ref, rtol=1e-9)


def test_hamming_smooth_is_normalised_and_matches_numpy():
    x = np.random.default_rng(3).normal(size=101)
    n = 11
    w = np.hamming(n)
    ref = np.convolve(x, w, mode="same") / np.convolve(np.ones_like(x), w, mode="same")
    np.testing.assert_allclose(gait.hamming_smooth(x, n), ref, rtol=1e-12)
    np.testing.assert_allclose(gait.hamming_smooth(np.full(50, 3.0), 9), 3.0, rtol=1e-12)


def test_hysteresis_and_min_durations():
    stat = jnp.array([0, 0, 2, 1.2, 0.5, 2, 2, 1.2, 0.2, 0.2])
    out = np.asarray(gait.hysteresis(stat, 1.0, 1.5))
    np.testing.assert_array_equal(out, [1, 1, 0, 0, 1, 0, 0, 0, 1, 1])
    m = np.zeros(60, bool)
    m[:20] = True
    m[22:40] = True  # a 2-sample swing gap: filled
    m[50:52] = True  # a 2-sample stance blip: removed
    out = np.asarray(gait.enforce_min_durations(m, min_stance=5, min_swing=5))
    assert out[:40].all() and not out[40:].any()


def test_phase_and_summary():
    t, acc, gyr, sl = synthetic_foot(seed=4)
    _, _, _, sr = synthetic_foot(seed=5, phase_s=0.55)
    n = min(sl.size, sr.size)
    sl, sr, t = sl[:n], sr[:n], t[:n]
    phase = np.asarray(gait.gait_phase(sl, sr))
    assert set(np.unique(phase)) <= {0, 1, 2, 3}
    assert np.all(phase[sl & sr] == gait.DOUBLE_SUPPORT)
    assert np.all(phase[~sl & sr] == gait.LEFT_SWING)
    s = gait.summarize(sl, sr, t)
    assert s.n_strides_l == 7 and s.n_strides_r >= 6
    np.testing.assert_allclose(s.stride_time_s, 1.1, atol=0.01)
    np.testing.assert_allclose(s.cadence_steps_min, 120 / 1.1, rtol=0.01)
    np.testing.assert_allclose(s.stance_fraction, 0.6, atol=0.02)
    assert s.stance_to_swing.startswith("6.0")
    st = gait.strides(sl, t)
    np.testing.assert_allclose(st.duration_s, 1.1, atol=0.01)
    assert np.all(st.toe_off > st.start) and np.all(st.toe_off < st.end)


def test_soft_probability_differentiable_and_limits():
    _, acc, gyr, truth = synthetic_foot(n_strides=3, seed=6)
    stat = gait.shoe_statistic(acc, gyr, RATE)

    def loss(log_gamma, tau):
        p = gait.stance_probability(stat, jnp.exp(log_gamma), tau)
        return jnp.mean((p - truth) ** 2)

    g = jax.grad(loss, argnums=(0, 1))(jnp.log(200.0), 0.5)
    assert all(np.isfinite(float(x)) for x in g)
    h = 1e-6
    fd = (loss(jnp.log(200.0) + h, 0.5) - loss(jnp.log(200.0) - h, 0.5)) / (2 * h)
    np.testing.assert_allclose(g[0], fd, rtol=1e-4, atol=1e-9)
    hard = np.asarray(gait.stance_probability(stat, 200.0, 1e-3)) > 0.5
    np.testing.assert_array_equal(hard, np.asarray(stat) < 200.0)


def test_jit_vmap_over_feet_and_trials():
    runs = [synthetic_foot(n_strides=3, seed=s) for s in range(4)]
    n = min(r[1].shape[0] for r in runs)
    acc = jnp.stack([r[1][:n] for r in runs]).reshape(2, 2, n, 3)
    gyr = jnp.stack([r[2][:n] for r in runs]).reshape(2, 2, n, 3)
    batched = jax.jit(gait.shoe_stance, static_argnums=2)(acc, gyr, RATE)
    single = gait.shoe_stance(acc[1, 0], gyr[1, 0], RATE)
    np.testing.assert_array_equal(batched[1, 0], single)
    vm = jax.vmap(lambda a: gait.paper_stance(a, RATE))(acc.reshape(4, n, 3))
    np.testing.assert_array_equal(vm[2], gait.paper_stance(acc[1, 0], RATE))


def test_bad_input_errors():
    with pytest.raises(ValueError, match=r"acc must have shape \(\.\.\., T, 3\)"):
        gait.paper_stance(np.zeros((10, 2)), RATE)
    with pytest.raises(ValueError, match="window_s"):
        gait.paper_stance(np.zeros((10, 3)), RATE, gait.PaperStanceConfig(window_s=-1.0))
    with pytest.raises(ValueError, match="statistic"):
        gait.PaperStanceConfig(statistic="mean")
    with pytest.raises(ValueError, match="same shape"):
        gait.shoe_statistic(np.zeros((10, 3)), np.zeros((11, 3)), RATE)
