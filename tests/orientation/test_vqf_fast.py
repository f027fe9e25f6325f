"""The VQF cohort scan of ``run_batched`` (``_vqf_fast``): its vectorised float32
transcendentals (``_vqf_ops``) against NumPy (float64), and the scan against the ``vmap``-ed
one-sample update it replaces (``_run._scan_prepared`` over ``_vqf_step._vqf_update``), for
every feature switch and output mode, under ``jit`` and ``grad``.
(``tests/orientation/test_orientation.py`` checks ``run_batched`` against ``run`` per sequence, on
synthetic data and a BROAD trial.)
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from jaxmocap import orientation as ori
from jaxmocap.orientation import _run, _vqf_ops

F32_EPS = float(np.finfo(np.float32).eps)


def _f32(x):
    return jnp.asarray(np.asarray(x, np.float32))


# ---------------------------------------------------------------------------------------------
# float32 transcendentals
# ---------------------------------------------------------------------------------------------


def test_sincos_float32_within_rounding_of_float64():
    x = np.concatenate(
        [
            np.linspace(-40.0, 40.0, 200_001),
            np.pi / 4 * np.arange(-40, 41),  # octant boundaries
            [0.0, -0.0, 1e-30, -1e-30, 1e-8],
        ]
    ).astype(np.float32)
    s, c = jax.jit(_vqf_ops.sincos)(jnp.asarray(x))
    x64 = x.astype(np.float64)  # the float32 input, exactly
    # 2 ulp of the result, plus the rounding of the reduced argument (|x| ulp-sized)
    bound = 2 * F32_EPS * 1.0 + 1e-7 * np.abs(x64) * F32_EPS
    assert np.all(np.abs(np.asarray(s, np.float64) - np.sin(x64)) <= bound)
    assert np.all(np.abs(np.asarray(c, np.float64) - np.cos(x64)) <= bound)
    assert np.asarray(s).dtype == np.float32


def test_atan2_float32_within_rounding_of_float64():
    rng = np.random.default_rng(0)
    y = rng.standard_normal(200_000) * 10.0 ** rng.uniform(-6, 6, 200_000)
    x = rng.standard_normal(200_000) * 10.0 ** rng.uniform(-6, 6, 200_000)
    special = np.array([0.0, 1.0, -1.0, 1.0, -1.0, 0.0, 0.0, 3.0, -3.0, 1e-30, -2.0])
    special_x = np.array([1.0, 0.0, 0.0, 1.0, -1.0, -1.0, 1e-30, 3.0, -3.0, -1.0, -2.0])
    y32 = np.concatenate([y, special]).astype(np.float32)
    x32 = np.concatenate([x, special_x]).astype(np.float32)
    a = np.asarray(jax.jit(_vqf_ops.atan2)(jnp.asarray(y32), jnp.asarray(x32)), np.float64)
    ref = np.arctan2(y32.astype(np.float64), x32.astype(np.float64))
    err = np.abs(a - ref)
    assert err.max() <= 3 * F32_EPS * np.pi, err.max()
    pi32 = float(np.float32(np.pi))  # the float32 nearest π, as jnp.arctan2 returns
    assert np.all(np.abs(a) <= pi32)


@settings(max_examples=60, deadline=None)
@given(st.floats(-0.9990000128746033, 0.9990000128746033, width=32))
def test_arcsin_float32_matches_numpy(v):
    got = float(_vqf_ops.arcsin(jnp.float32(v)))
    assert abs(got - np.arcsin(np.float64(np.float32(v)))) <= 4 * F32_EPS


@settings(max_examples=60, deadline=None)
@given(
    st.floats(-1000.0, 1000.0, width=32).filter(lambda v: abs(v) > 1e-3),
    st.floats(-1000.0, 1000.0, width=32).filter(lambda v: abs(v) > 1e-3),
)
def test_atan2_gradient_float32_is_the_analytic_one(y, x):
    gy, gx = jax.grad(_vqf_ops.atan2, argnums=(0, 1))(jnp.float32(y), jnp.float32(x))
    r2 = float(np.float32(x)) ** 2 + float(np.float32(y)) ** 2
    np.testing.assert_allclose(float(gy), x / r2, rtol=2e-5, atol=1e-12)
    np.testing.assert_allclose(float(gx), -y / r2, rtol=2e-5, atol=1e-12)


def test_sincos_gradient_and_vmap_float32():
    x = jnp.linspace(-7.0, 7.0, 101, dtype=jnp.float32)
    ds = jax.vmap(jax.grad(lambda v: _vqf_ops.sincos(v)[0]))(x)
    dc = jax.vmap(jax.grad(lambda v: _vqf_ops.sincos(v)[1]))(x)
    np.testing.assert_allclose(np.asarray(ds), np.cos(np.asarray(x, np.float64)), atol=3e-7)
    np.testing.assert_allclose(np.asarray(dc), -np.sin(np.asarray(x, np.float64)), atol=3e-7)


def test_float64_uses_xla_transcendentals_exactly():
    x = jnp.linspace(-9.0, 9.0, 1001)
    assert x.dtype == jnp.float64
    s, c = _vqf_ops.sincos(x)
    np.testing.assert_array_equal(np.asarray(s), np.asarray(jnp.sin(x)))
    np.testing.assert_array_equal(np.asarray(c), np.asarray(jnp.cos(x)))
    np.testing.assert_array_equal(
        np.asarray(_vqf_ops.atan2(x, x[::-1])), np.asarray(jnp.arctan2(x, x[::-1]))
    )


# ---------------------------------------------------------------------------------------------
# the scan against the vmapped update
# ---------------------------------------------------------------------------------------------

DT = 0.01


def cohort(n=500, b=3, seed=0):
    """``(T, B, 3)`` acc, gyr, mag: turning motion with noise, a rest phase in sequence 1 and a
    magnetic disturbance in sequence 2 (SciPy integrates the attitude)."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) * DT
    accs, gyrs, mags = [], [], []
    for k in range(b):
        w = np.stack(
            [1.1 * np.sin(1.3 * t + k), 0.7 * np.cos(0.6 * t), 1.4 * np.sin(0.5 * t + 2 * k)], -1
        )
        if k == 1:
            w[:250] = 0.0
        r = Rotation.from_rotvec(np.cumsum(w * DT, axis=0))  # first-order: fine for a test
        acc = r.inv().apply([0.0, 0.0, 9.81]) + 0.05 * rng.standard_normal((n, 3))
        mag = r.inv().apply([0.0, 20.0, -40.0]) + 0.3 * rng.standard_normal((n, 3))
        if k == 2:
            mag[200:400] += [25.0, -10.0, 5.0]
        accs.append(acc)
        gyrs.append(w + [0.01, -0.02, 0.005] + 0.003 * rng.standard_normal((n, 3)))
        mags.append(mag)
    return [np.stack(x, axis=1) for x in (accs, gyrs, mags)]


def vmapped(cfg, acc, gyr, mag, dt, outputs):
    acc, gyr, mag, dt = _run._check_inputs(acc, gyr, mag, dt, batch=True)
    if np.all(np.asarray(dt) == np.asarray(dt)[:, :1]):
        dt = dt[:, 0]
    fd = _run.FILTER_TABLE[type(cfg)]
    return _run._scan_prepared(fd.init, fd.batched, cfg, acc, gyr, mag, dt, outputs)


CONFIGS = {  # with the output-mode test below, every static switch is off at least once
    "defaults": {},
    "6axis_no_motion_bias": dict(use_mag=False, motion_bias=False),
}


@pytest.mark.parametrize("name", sorted(CONFIGS))
def test_scan_equals_vmapped_update_float64(name):
    cfg = ori.VqfConfig(**CONFIGS[name])
    acc, gyr, mag = cohort()
    m = mag if cfg.use_mag else None
    ref = vmapped(cfg, acc, gyr, m, DT, "all")
    fast = ori.run_batched(cfg, acc, gyr, m, DT, outputs="all")
    for field in ref._fields:
        a, b = np.asarray(getattr(fast, field)), np.asarray(getattr(ref, field))
        assert a.shape == b.shape and a.dtype == b.dtype, field
        np.testing.assert_allclose(a, b, atol=1e-12, err_msg=field)
    assert np.asarray(ref.rest)[:, 1].any()
    if cfg.use_mag:
        assert np.asarray(ref.mag_disturbed)[:, 2].any()


def test_scan_output_modes_and_own_intervals():
    cfg = ori.VqfConfig(rest_bias=False, mag_rejection=False)
    acc, gyr, mag = cohort()
    dts = DT * np.random.default_rng(3).uniform(0.7, 1.3, acc.shape[:2])  # (T, B)
    ref = vmapped(cfg, acc, gyr, mag, dts, "all")
    q = ori.run_batched(cfg, acc, gyr, mag, dts)
    last = ori.run_batched(cfg, acc, gyr, mag, dts, outputs="last")
    np.testing.assert_allclose(np.asarray(q), np.asarray(ref.q_world_sensor), atol=1e-12)
    for field in ref._fields:
        np.testing.assert_allclose(
            np.asarray(getattr(last, field)), np.asarray(getattr(ref, field))[-1], atol=1e-12
        )


def test_scan_float32_under_jit_close_to_vmapped_and_as_accurate():
    """float32, traced inputs: the polynomial transcendentals are within rounding, so both
    float32 paths are equally far from float64 (their difference is float32 rounding noise)."""
    cfg = ori.VqfConfig()
    acc, gyr, mag = cohort()
    q64 = np.asarray(ori.run_batched(cfg, acc, gyr, mag, DT))
    a32, g32, m32 = (x.astype(np.float32) for x in (acc, gyr, mag))
    jitted = jax.jit(lambda a, g, m: ori.run_batched(cfg, a, g, m, np.float32(DT)))
    fast = np.asarray(jitted(a32, g32, m32), np.float64)
    ref = np.asarray(vmapped(cfg, a32, g32, m32, np.float32(DT), "q"), np.float64)

    def dist(p, q):  # largest component difference up to sign (~ half the angle, in rad)
        return np.minimum(np.abs(p - q).max(-1), np.abs(p + q).max(-1))

    assert dist(fast, ref)[:200].max() < 1e-5
    e_fast, e_ref = dist(fast, q64), dist(ref, q64)
    assert e_fast.mean() < 1.5 * e_ref.mean() + 1e-7 and e_fast.max() < 1e-3
