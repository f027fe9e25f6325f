"""Pace-adaptive stance detection (jaxmocap.gait.adaptive_stance) and foot-only pipeline results.

Synthetic feet from :func:`jaxmocap.gait._synthetic.pace_foot`: slow walk (pace 0, stride
1.4 s, foot still in stance) to running (pace 1, stride 0.65 s, the foot never still).
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxmocap import gait
from jaxmocap.gait._synthetic import pace_foot

RATE = 200.0
_fit = eqx.filter_jit(gait.adaptive_stance_fit)


def n_swings(stance, rate=RATE, min_swing_s=0.2) -> int:
    s = np.asarray(stance, bool).astype(np.int8)
    d = np.diff(np.concatenate([[0], s, [0]]))
    on, off = np.flatnonzero(d == 1), np.flatnonzero(d == -1)
    return int(np.sum((on[1:] - off[:-1]) / rate >= min_swing_s))


@pytest.mark.parametrize("pace", [0.0, 0.25, 0.5, 0.75, 1.0])
def test_step_count_right_from_slow_walk_to_running(pace):
    _, acc, gyr, mids = pace_foot(pace, seed=3)
    fit = _fit(acc, gyr, RATE)
    st = np.asarray(fit.stance)
    assert n_swings(st) == 12
    # the period is one stride of this foot, every foot-flat centre is in stance (the first
    # stride's stance of the generator follows the standing start without a swing: it merges)
    stride = 1.4 + pace * (0.65 - 1.4)
    assert abs(float(fit.period_s) - stride) < 0.05 * stride
    assert st[mids[1:]].all()


def test_fixed_threshold_misses_the_running_steps_that_the_adaptive_detector_finds():
    _, acc, gyr, _ = pace_foot(1.0, seed=4)
    assert n_swings(gait.shoe_stance(acc, gyr, RATE)) < 6
    assert n_swings(_fit(acc, gyr, RATE).stance) == 12


def test_jit_and_vmap_agree_and_batch_shapes():
    pairs = [pace_foot(0.9, seed=s)[1:3] for s in (5, 6)]
    acc = jnp.stack([a for a, _ in pairs])
    gyr = jnp.stack([g for _, g in pairs])
    single = [np.asarray(_fit(acc[i], gyr[i], RATE).stance) for i in range(2)]
    batched = _fit(acc, gyr, RATE)  # (2, T, 3) directly
    vm = jax.vmap(lambda a, g: gait.adaptive_stance(a, g, RATE))(acc, gyr)
    for i in range(2):
        np.testing.assert_array_equal(np.asarray(batched.stance[i]), single[i])
        np.testing.assert_array_equal(np.asarray(vm[i]), single[i])
    assert batched.period_s.shape == (2,) and batched.threshold.shape == (2,)


def test_valid_mask_gives_the_unpadded_result():
    _, acc, gyr, _ = pace_foot(0.8, seed=7)
    n, pad = acc.shape[0], 150
    a = np.concatenate([acc, np.repeat(acc[-1:], pad, 0)])
    g = np.concatenate([gyr, np.repeat(gyr[-1:], pad, 0)])
    valid = np.arange(n + pad) < n
    ref = np.asarray(_fit(acc, gyr, RATE).stance)
    out = np.asarray(_fit(a, g, RATE, valid=valid).stance)
    assert not out[n:].any()
    assert np.mean(out[:n] == ref) > 0.995 and n_swings(out[:n]) == n_swings(ref)


def test_soft_probability_tracks_the_hard_mask_and_its_gradient_matches_finite_differences():
    _, acc, gyr, _ = pace_foot(1.0, seed=8)
    hard = np.asarray(_fit(acc, gyr, RATE).stance)
    p = np.asarray(jax.jit(gait.adaptive_stance_probability, static_argnums=2)(acc, gyr, RATE))
    assert np.mean((p > 0.5) == hard) > 0.9
    direction = np.random.default_rng(0).normal(size=acc.shape)

    def f(eps, tau):
        return jnp.mean(
            gait.adaptive_stance_probability(acc + eps * direction, gyr, RATE, temperature=tau)
        )

    f_jit = jax.jit(f)
    g_eps, g_tau = jax.jit(jax.grad(f, argnums=(0, 1)))(0.0, 0.5)
    h = 1e-6
    fd_eps = (f_jit(h, 0.5) - f_jit(-h, 0.5)) / (2 * h)
    fd_tau = (f_jit(0.0, 0.5 + h) - f_jit(0.0, 0.5 - h)) / (2 * h)
    np.testing.assert_allclose(g_eps, fd_eps, rtol=1e-4, atol=1e-8)
    np.testing.assert_allclose(g_tau, fd_tau, rtol=1e-4, atol=1e-8)
    assert np.isfinite(g_eps) and abs(float(g_tau)) > 0


def test_stride_period_and_otsu_split():
    _, _, gyr, _ = pace_foot(0.5, seed=9)
    period, strength = gait.stride_period(gyr, RATE)
    assert abs(float(period) - 1.025) < 0.05 and float(strength) > 0.3
    x = np.concatenate([np.zeros(30), np.full(70, 10.0)])
    split, lo, hi = np.asarray(gait._adaptive.otsu_split(jnp.asarray(x)))
    assert 0.0 < split < 10.0 and lo == 0.0 and hi == 10.0


def test_bad_input_raises_naming_the_parameter():
    _, acc, gyr, _ = pace_foot(0.5, n_strides=4, seed=1)
    with pytest.raises(ValueError, match="acc"):
        gait.adaptive_stance(acc[:, :2], gyr, RATE)
    with pytest.raises(ValueError, match="same shape"):
        gait.adaptive_stance(acc, gyr[:-1], RATE)
    with pytest.raises(ValueError, match="sampling_rate_hz"):
        gait.adaptive_stance(acc, gyr, 0.0)
    with pytest.raises(ValueError, match="sampling_rate_hz"):
        gait.adaptive_stance(acc, gyr, -200.0)
    with pytest.raises(ValueError, match="max_period_s"):
        gait.adaptive_stance(acc[:500], gyr[:500], RATE)
    with pytest.raises(ValueError, match="valid"):
        gait.adaptive_stance(acc, gyr, RATE, valid=np.ones(10, bool))
    with pytest.raises(ValueError, match="min_period_s"):
        gait.AdaptiveStanceConfig(min_period_s=3.0)


def test_foot_only_trial_has_no_column_for_the_absent_foot(tmp_path):
    from jaxmocap import Trial
    from jaxmocap.pipeline import ProcessConfig, process, result_columns, write_results

    t, acc, gyr, _ = pace_foot(0.6, n_strides=8, seed=2)
    tr = Trial.from_arrays(t, {"foot_r": {"acc": acc, "gyr": gyr}})
    r = process(tr, ProcessConfig(stance=gait.StanceConfig(method="adaptive")))
    cols = result_columns(r)
    assert "contact_r" in cols and "foot_r_x_m" in cols
    assert not any(k.startswith(("contact_l", "foot_l", "phase")) for k in cols)
    assert r.phase is None and r.contact_sides == ("r",)
    s = r.summary
    assert s["strides_r"] >= 7 and "strides_l" not in s and "double_support_fraction" not in s
    paths = write_results(r, tmp_path / "res.csv", plots=True)
    assert "phases_png" in paths and paths["phases_png"].exists()
