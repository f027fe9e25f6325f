"""Stance detectors, phases, events and strides on synthetic foot signals with known contacts."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxmocap import gait
from jaxmocap.conventions import GRAVITY_M_S2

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


# --- gyro-based gait events (detect_events) and the per-step forced ZUPT (step_minima) ---------


def sagittal_walk(n_strides=6, stride_s=1.1, rate=RATE, mount=None, seed=0):
    """A foot whose sagittal rate has the textbook shape: a toes-down dip at push-off (toe-off
    at its minimum), a toes-up mid-swing bump, and heel strike at the zero crossing after it;
    the zero-velocity mask runs from 0.15 s after heel strike to 0.2 s before toe-off."""
    rng = np.random.default_rng(seed)
    t = np.arange(0.0, 1.0 + n_strides * stride_s + 1.0, 1.0 / rate)
    ws = np.zeros_like(t)
    stance = np.ones_like(t, dtype=bool)
    ics, tos = [], []
    for k in range(n_strides):
        to = 1.0 + k * stride_s + 0.6 * stride_s
        ic = to + 0.4 * stride_s
        # push-off dip: -cos bump centred on toe-off, from to-0.2 to to+0.05 (min at to)
        a = (t > to - 0.2) & (t <= to)
        ws[a] = -8.0 * np.sin(0.5 * np.pi * (t[a] - (to - 0.2)) / 0.2)
        b = (t > to) & (t < to + 0.05)
        ws[b] = -8.0 * np.cos(0.5 * np.pi * (t[b] - to) / 0.05)
        c = (t >= to + 0.05) & (t < ic)
        ws[c] = 6.0 * np.sin(np.pi * (t[c] - (to + 0.05)) / (ic - to - 0.05))
        d = (t >= ic) & (t < ic + 0.1)
        ws[d] = -3.0 * np.sin(np.pi * (t[d] - ic) / 0.1)
        stance[(t > to - 0.2) & (t < ic + 0.15)] = False
        ics.append(int(np.argmin(np.abs(t - ic))))
        tos.append(int(np.argmin(np.abs(t - to))))
    gyr = np.zeros((t.size, 3))
    gyr[:, 1] = ws
    gyr[:, 0] = 0.5 * np.gradient(ws)  # some off-axis motion
    gyr += rng.normal(scale=0.01, size=gyr.shape)
    if mount is not None:
        gyr = gyr @ mount.T
    return t, gyr, stance, np.asarray(ics), np.asarray(tos)


@pytest.mark.parametrize("seed", [0, 1])
def test_detect_events_finds_contact_and_toe_off_for_any_mounting(seed):
    from scipy.spatial.transform import Rotation

    mount = Rotation.random(random_state=seed).as_matrix()
    t, gyr, stance, ics, tos = sagittal_walk(mount=mount, seed=seed)
    ev = gait._events.detect_events(gyr, RATE, stance)
    assert len(ev.ic) == len(ics) and len(ev.to) == len(tos)
    assert np.max(np.abs(ev.ic - ics)) <= 2  # 10 ms at 200 Hz
    assert np.max(np.abs(ev.to - tos)) <= 2
    # the recovered axis is the mounted sensor-frame sagittal axis (y before mounting)
    assert abs(abs(ev.axis @ (mount @ np.array([0.0, 1.0, 0.0]))) - 1.0) < 0.05
    # the stance edges are late contacts / early toe-offs: the reason for the detector
    ic_e, to_e = (np.flatnonzero(np.asarray(x)) for x in gait.contact_events(stance))
    assert np.min(ic_e[: len(ics)] - ics) >= 0.1 * RATE
    assert np.min(tos - to_e[: len(tos)]) >= 0.15 * RATE


def test_detect_events_given_axis_and_errors():
    t, gyr, stance, ics, tos = sagittal_walk()
    ev = gait._events.detect_events(gyr, RATE, stance, axis=[0.0, -2.0, 0.0])
    np.testing.assert_allclose(ev.axis, [0.0, 1.0, 0.0])  # sign from the data
    assert np.max(np.abs(ev.ic - ics)) <= 2
    with pytest.raises(ValueError, match="gyr"):
        gait._events.detect_events(gyr[:, :2], RATE, stance)
    with pytest.raises(ValueError, match="stance"):
        gait._events.detect_events(gyr, RATE, np.ones(len(t), bool))
    bad = gyr.copy()
    bad[7, 1] = np.nan
    with pytest.raises(ValueError, match="sample 7"):
        gait._events.detect_events(bad, RATE, stance)
    with pytest.raises(ValueError, match="axis"):
        gait._events.detect_events(gyr, RATE, stance, axis=[0.0, 0.0, 0.0])


def test_step_minima_adds_one_stance_per_step_where_none_was_found():
    # statistic with a minimum every 0.7 s (running) that never goes below the threshold
    t = np.arange(0.0, 7.0, 1.0 / RATE)
    stat = 1000.0 + 900.0 * np.cos(2 * np.pi * t / 0.7)
    none = np.zeros_like(t, dtype=bool)
    out = np.asarray(gait._stance.step_minima(none, stat, int(0.6 * RATE) | 1, 5))
    runs = np.flatnonzero(np.diff(out.astype(int)) == 1)
    assert len(runs) == 10  # minima at 0.35 + 0.7 k inside (0, 7)
    centres = t[runs + 3]
    np.testing.assert_allclose(np.diff(centres), 0.7, atol=2 / RATE)
    # where a stance is already detected nearby nothing is added
    st = np.abs((t % 0.7) - 0.35) < 0.05
    assert np.array_equal(np.asarray(gait._stance.step_minima(st, stat, 121, 5)), st)
    # through shoe_stance: off by default, on with step_window_s; jit and vmap work
    tt, acc, gyr, truth = synthetic_foot(seed=3)
    cfg = gait.ShoeConfig(step_window_s=0.6)
    a = np.asarray(gait.shoe_stance(acc, gyr, RATE, cfg))
    assert f1(a, truth) > 0.9  # walking: the forced updates do not fire
    j = jax.jit(lambda x, y: gait.shoe_stance(x, y, RATE, cfg))(acc, gyr)
    assert np.array_equal(np.asarray(j), a)
    v = jax.vmap(lambda x, y: gait.shoe_stance(x, y, RATE, cfg))(
        jnp.stack([acc, acc]), jnp.stack([gyr, gyr])
    )
    assert np.array_equal(np.asarray(v[1]), a)
