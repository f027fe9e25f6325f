"""The named foot configs behind the published foot-sensor numbers (``jaxmocap.presets``)."""

from __future__ import annotations

import dataclasses
import sys
from pathlib import Path

import equinox as eqx
import jax.numpy as jnp
import numpy as np

from jaxmocap import gait, presets
from jaxmocap.displacement import ZuptConfig, zupt_run


def _fields(cfg) -> dict:
    return {f.name: getattr(cfg, f.name) for f in dataclasses.fields(cfg)}


def test_presets_are_the_defaults_plus_the_documented_changes():
    want = _fields(gait.ShoeConfig()) | {"step_window_s": 0.6}
    assert _fields(presets.FOOT_STANCE) == want
    ins = _fields(ZuptConfig()) | {"acc_sampling_noise": 0.5, "gyr_sampling_noise": 0.5}
    assert _fields(presets.FOOT_INS) == ins
    assert _fields(presets.FOOT_INS_SMOOTH) == ins | {"smoother": True}


def test_the_foot_benchmarks_run_the_library_presets():
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
    import _foot_common as fc

    assert fc.SHOE is presets.FOOT_STANCE
    assert fc.ZUPT is presets.FOOT_INS and fc.ZUPT_SMOOTH is presets.FOOT_INS_SMOOTH


def _still_then_moving(rate=100.0, seconds=3.0):
    t = np.arange(int(rate * seconds)) / rate
    moving = (t % 1.0) > 0.4  # 0.4 s still, 0.6 s moving, each second
    acc = np.tile([0.0, 0.0, 9.81], (t.size, 1))
    gyr = np.zeros((t.size, 3))
    acc[moving, 0] = 3.0 * np.sin(2 * np.pi * 2.5 * t[moving])
    gyr[moving, 1] = 4.0 * np.sin(2 * np.pi * 2.5 * t[moving])
    rng = np.random.default_rng(0)
    return (
        acc + 0.01 * rng.standard_normal(acc.shape),
        gyr + 0.001 * rng.standard_normal(gyr.shape),
        moving,
        rate,
    )


def test_foot_stance_preset_finds_the_still_phases_under_jit():
    acc, gyr, moving, rate = _still_then_moving()
    eager = np.asarray(
        gait.shoe_stance(jnp.asarray(acc), jnp.asarray(gyr), rate, presets.FOOT_STANCE)
    )
    jitted = eqx.filter_jit(gait.shoe_stance)(
        jnp.asarray(acc), jnp.asarray(gyr), rate, presets.FOOT_STANCE
    )
    np.testing.assert_array_equal(eager, np.asarray(jitted))
    # the reference: the phases the signal was built with (SHOE's window blurs the edges)
    assert np.mean(eager[~moving]) > 0.8 and np.mean(eager[moving]) < 0.2


def test_foot_ins_presets_stay_put_when_the_foot_is_still():
    # an analytic case: a foot at rest (gravity only, always in stance) does not move
    n, rate = 200, 100.0
    acc = jnp.tile(jnp.array([0.0, 0.0, 9.80665]), (n, 1))
    gyr = jnp.zeros((n, 3))
    stance = jnp.ones(n)
    for cfg in (presets.FOOT_INS, presets.FOOT_INS_SMOOTH):
        pos = np.asarray(zupt_run(cfg, acc, gyr, stance, 1.0 / rate).pos)
        assert np.all(np.isfinite(pos)) and np.abs(pos).max() < 1e-6
