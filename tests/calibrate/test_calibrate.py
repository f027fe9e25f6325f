"""Calibration maths on synthetic sensors with known errors: still detection, gyro bias,
Ferraris, six-pose fallback, magnetometer ellipsoid; jit / vmap / grad."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx
import pytest
from conftest import tol
from hypothesis import given, settings
from hypothesis import strategies as st

from jaxmocap import calibrate as cal

G = 9.80665
RATE = 100.0


# ----------------------------------------------------------------------------- helpers
def _unit_rows(m):
    return m / np.linalg.norm(m, axis=1, keepdims=True)


def _truth(rng):
    return {
        "K_a": np.diag(rng.uniform(0.9, 1.1, 3) * 200.0),
        "R_a": _unit_rows(np.eye(3) + 0.02 * rng.standard_normal((3, 3))),
        "b_a": rng.uniform(-30, 30, 3),
        "K_g": np.diag(rng.uniform(0.9, 1.1, 3) * 900.0),
        "R_g": _unit_rows(np.eye(3) + 0.02 * rng.standard_normal((3, 3))),
        "K_ga": 0.05 * rng.standard_normal((3, 3)),
        "b_g": rng.uniform(-5, 5, 3),
    }


def _session(p, n_static=150, n_rot=200, noise=0.0, rng=None, angle=2 * math.pi):
    """A Ferraris session from known parameters: readings u = K R x + ... (paper model)."""
    rng = rng or np.random.default_rng(0)
    acc, gyr, lab = [], [], []
    for i in range(6):
        a = np.zeros(3)
        a[i // 2] = G if i % 2 == 0 else -G
        w = np.zeros(3)
        acc.append(np.tile(p["K_a"] @ p["R_a"] @ a + p["b_a"], (n_static, 1)))
        gyr.append(np.tile(p["K_g"] @ p["R_g"] @ w + p["K_ga"] @ a + p["b_g"], (n_static, 1)))
        lab.append(np.full(n_static, i))
    for j in range(3):
        a = np.zeros(3)
        a[j] = G
        # smooth rate profile whose rectangle sum / RATE is exactly the angle
        prof = np.sin(np.linspace(0, np.pi, n_rot)) ** 2
        rate = prof / prof.sum() * angle * RATE
        w = np.zeros((n_rot, 3))
        w[:, j] = rate
        acc.append(np.tile(p["K_a"] @ p["R_a"] @ a + p["b_a"], (n_rot, 1)))
        gyr.append(w @ (p["K_g"] @ p["R_g"]).T + p["K_ga"] @ a + p["b_g"])
        lab.append(np.full(n_rot, 6 + j))
    acc, gyr = np.concatenate(acc), np.concatenate(gyr)
    if noise:
        acc = acc + noise * rng.standard_normal(acc.shape)
        gyr = gyr + noise * rng.standard_normal(gyr.shape)
    return acc, gyr, np.concatenate(lab).astype(np.int32)


# ----------------------------------------------------------------------------- still
def _still_reference(gyr, acc, rate, window_s, g_thr, a_thr, min_s):
    """Loop-by-loop reference of the documented rule (independent of the convolution code)."""
    t = len(gyr)
    half = max(1, round(window_s * rate)) // 2
    raw = np.zeros(t, bool)
    for i in range(t):
        lo, hi = max(0, i - half), min(t, i + half + 1)
        vg = np.var(gyr[lo:hi], axis=0).sum()
        va = np.var(acc[lo:hi], axis=0).sum()
        raw[i] = vg < g_thr**2 and va < a_thr**2
    run = max(1, round(min_s * rate))
    out = np.zeros(t, bool)
    i = 0
    while i < t:
        if raw[i]:
            j = i
            while j < t and raw[j]:
                j += 1
            if j - i >= run:
                out[i:j] = True
            i = j
        else:
            i += 1
    return out


def _moving_signal(rng, t=1000):
    gyr = 0.002 * rng.standard_normal((t, 3)) + np.array([0.01, -0.02, 0.005])
    acc = 0.01 * rng.standard_normal((t, 3)) + np.array([0.0, 0.0, G])
    for a, b in [(300, 500), (550, 700)]:  # motion; the still gap 500-550 is shorter than 1 s
        tt = np.arange(b - a) / RATE
        gyr[a:b] += np.stack([np.sin(7 * tt), np.cos(5 * tt), np.sin(3 * tt)], 1)
        acc[a:b] += 2.0 * np.stack([np.sin(9 * tt), np.sin(4 * tt), np.cos(6 * tt)], 1)
    return gyr, acc


def test_detect_still_matches_loop_reference():
    rng = np.random.default_rng(1)
    gyr, acc = _moving_signal(rng)
    kw = dict(window_s=0.3, gyr_std_threshold_rad_s=0.05, acc_std_threshold_m_s2=0.2)
    got = np.asarray(cal.detect_still(gyr, acc, RATE, min_duration_s=1.0, **kw))
    ref = _still_reference(
        gyr, acc, RATE, 0.3, kw["gyr_std_threshold_rad_s"], kw["acc_std_threshold_m_s2"], 1.0
    )
    np.testing.assert_array_equal(got, ref)
    segs = cal.still_segments(got)
    assert len(segs) == 2  # the 0.5 s gap was dropped
    # edges move inwards by at most half a window (15 samples): the window sees the motion
    assert segs[0][0] == 0 and 300 - 16 <= segs[0][1] <= 300
    assert 700 <= segs[1][0] <= 700 + 16 and segs[1][1] == 1000


def test_detect_still_jit_vmap_thresholds_traced():
    rng = np.random.default_rng(2)
    gyr, acc = _moving_signal(rng)
    f = jax.jit(lambda g, a, thr: cal.detect_still(g, a, RATE, gyr_std_threshold_rad_s=thr))
    ref = cal.detect_still(gyr, acc, RATE, gyr_std_threshold_rad_s=0.03)
    np.testing.assert_array_equal(f(gyr, acc, 0.03), ref)
    # vmap over thresholds: a larger threshold never marks fewer samples still
    thr = jnp.array([1e-4, 0.03, 10.0])
    masks = jax.vmap(lambda t: f(gyr, acc, t))(thr)
    counts = np.asarray(masks.sum(axis=1))
    assert counts[0] == 0 and counts[0] <= counts[1] <= counts[2]
    # vmap over sensors
    mm = jax.vmap(lambda g, a: cal.detect_still(g, a, RATE))(
        jnp.stack([gyr, gyr]), jnp.stack([acc, acc])
    )
    np.testing.assert_array_equal(mm[1], ref)


def test_detect_still_errors():
    with pytest.raises(ValueError, match="gyr: expected shape"):
        cal.detect_still(np.zeros((10, 2)), np.zeros((10, 2)), RATE)
    with pytest.raises(ValueError, match="acc: expected shape"):
        cal.detect_still(np.zeros((10, 3)), np.zeros((9, 3)), RATE)
    with pytest.raises(ValueError, match="sampling_rate_hz"):
        cal.detect_still(np.zeros((10, 3)), np.zeros((10, 3)), -1.0)
    # longer minimum than the recording: nothing is still (no error, no wrap-around)
    assert not np.any(cal.detect_still(np.zeros((10, 3)), np.zeros((10, 3)), RATE))


def test_gyro_bias_known_answer_and_empty(dtype):
    rng = np.random.default_rng(3)
    gyr, acc = _moving_signal(rng)
    still = cal.detect_still(gyr, acc, RATE)
    est = cal.gyro_bias(jnp.asarray(gyr, dtype), still)
    assert est.bias.dtype == dtype
    np.testing.assert_allclose(est.bias, [0.01, -0.02, 0.005], atol=5e-4)
    m = np.asarray(still)
    np.testing.assert_allclose(est.bias, gyr[m].mean(0), **tol(dtype))
    empty = cal.gyro_bias(gyr, jnp.zeros(len(gyr), bool))
    assert int(empty.n_samples) == 0 and np.all(np.isfinite(empty.bias))


def test_gyro_bias_from_still_start():
    rng = np.random.default_rng(4)
    gyr, acc = _moving_signal(rng)
    g_cal, q = cal.gyro_bias_from_still_start(gyr, acc, RATE)
    np.testing.assert_allclose(g_cal.bias, [0.01, -0.02, 0.005], atol=5e-4)
    np.testing.assert_array_equal(g_cal.matrix, np.eye(3))
    assert q["protocol"] == "still_start" and q["still_start_s"] == 0.0
    assert 2.7 <= q["still_duration_s"] <= 3.0  # less at most half a 0.5 s window
    with pytest.raises(ValueError, match="no still period"):
        cal.gyro_bias_from_still_start(gyr[320:], acc[320:], RATE, start_within_s=0.5)


# ----------------------------------------------------------------------------- Ferraris
def test_ferraris_recovers_known_parameters_exactly():
    p = _truth(np.random.default_rng(5))
    acc, gyr, lab = _session(p)
    r = cal.ferraris_calibrate(acc, gyr, lab, RATE, gravity_m_s2=G)
    for k, v in p.items():
        np.testing.assert_allclose(getattr(r, k), v, rtol=1e-10, atol=1e-10, err_msg=k)
    np.testing.assert_array_equal(r.n_samples, [150] * 6 + [200] * 3)


def test_ferraris_with_noise_and_clockwise_turns():
    rng = np.random.default_rng(6)
    p = _truth(rng)
    acc, gyr, lab = _session(p, n_static=400, noise=0.5, rng=rng, angle=-2 * math.pi)
    r = cal.ferraris_calibrate(acc, gyr, lab, RATE, expected_angle_rad=-2 * math.pi)
    np.testing.assert_allclose(np.diag(r.K_a), np.diag(p["K_a"]), rtol=2e-3)
    np.testing.assert_allclose(r.R_a, p["R_a"], atol=3e-3)
    np.testing.assert_allclose(r.b_a, p["b_a"], atol=0.1)
    np.testing.assert_allclose(r.b_g, p["b_g"], atol=0.05)
    np.testing.assert_allclose(np.diag(r.K_g), np.diag(p["K_g"]), rtol=2e-3)
    np.testing.assert_allclose(r.R_g, p["R_g"], atol=3e-3)
    # the calibrated session: |a| = g in the statics, the turns integrate to -2 pi
    q = cal.ferraris_quality(r, acc, gyr, lab, RATE, expected_angle_rad=-2 * math.pi)
    assert q["gravity_norm_rms_m_s2"] < 0.01
    assert q["rotation_angle_error_deg"] < 0.5
    assert q["gravity_norm_raw_rel_std"] > 0.01  # the raw readings were really distorted
    assert q["g_sensitivity_max_abs_over_se"] > 3  # K_ga ~ 0.05 is resolved at this noise
    p0 = {**p, "K_ga": np.zeros((3, 3))}
    acc0, gyr0, _ = _session(p0, n_static=400, noise=0.5, rng=rng, angle=-2 * math.pi)
    r0 = cal.ferraris_calibrate(acc0, gyr0, lab, RATE, expected_angle_rad=-2 * math.pi)
    q0 = cal.ferraris_quality(r0, acc0, gyr0, lab, RATE, expected_angle_rad=-2 * math.pi)
    assert q0["g_sensitivity_max_abs_over_se"] < 5  # none there: not resolved


def test_ferraris_models_invert_the_sensor(dtype):
    p = _truth(np.random.default_rng(7))
    acc, gyr, lab = _session(p)
    r = cal.ferraris_calibrate(acc, gyr, lab, RATE, gravity_m_s2=G)
    a_cal = cal.apply_acc(r.acc_calibration(), jnp.asarray(acc, dtype))
    assert a_cal.dtype == dtype
    # pose x_p reads exactly +g on x after calibration
    np.testing.assert_allclose(a_cal[0], [G, 0, 0], **tol(dtype, "value") | {"atol": 1e-3})
    w = cal.apply_gyr(r.gyr_calibration(), jnp.asarray(gyr, dtype), a_cal)
    np.testing.assert_allclose(w[lab < 6], 0.0, atol=1e-3 if dtype == np.float32 else 1e-9)


def test_ferraris_missing_section_and_label_errors():
    p = _truth(np.random.default_rng(8))
    acc, gyr, lab = _session(p)
    lab2 = np.where(lab == 7, -1, lab).astype(np.int32)
    with pytest.raises(ValueError, match="y_rot"):
        cal.ferraris_calibrate(acc, gyr, lab2, RATE)
    with pytest.raises(ValueError, match="labels"):
        cal.ferraris_calibrate(acc, gyr, lab.astype(float), RATE)
    with pytest.raises(ValueError, match="gyr: expected shape"):
        cal.ferraris_calibrate(acc, gyr[:-1], lab, RATE)
    with pytest.raises(ValueError, match="unknown"):
        cal.section_labels(10, {"w_p": (0, 2)})
    with pytest.raises(ValueError, match="overlaps"):
        cal.section_labels(10, {"x_p": (0, 5), "x_a": {"start": 4, "end": 8}})
    with pytest.raises(ValueError, match="outside"):
        cal.section_labels(10, {"x_p": (5, 12)})


def test_ferraris_jit_vmap_over_sensors_and_grad():
    rng = np.random.default_rng(9)
    ps = [_truth(rng) for _ in range(3)]
    sess = [_session(p) for p in ps]
    lab = sess[0][2]
    accs = jnp.stack([s[0] for s in sess])
    gyrs = jnp.stack([s[1] for s in sess])
    f = jax.jit(jax.vmap(lambda a, g: cal.ferraris_calibrate(a, g, lab, RATE, gravity_m_s2=G)))
    out = f(accs, gyrs)
    for i, p in enumerate(ps):
        np.testing.assert_allclose(out.K_g[i], p["K_g"], rtol=1e-9)
        np.testing.assert_allclose(out.R_a[i], p["R_a"], atol=1e-10)
    # grad of a scalar of the solution w.r.t. the readings vs central finite differences
    acc, gyr = np.asarray(sess[0][0]), np.asarray(sess[0][1])

    def scalar(a):
        r = cal.ferraris_calibrate(a, gyr, lab, RATE)
        return jnp.sum(r.K_g) + jnp.sum(r.R_g[0]) + jnp.sum(r.b_a)

    g = jax.grad(scalar)(jnp.asarray(acc))
    idx = [(0, 0), (700, 2), (950, 1)]
    for i, j in idx:
        h = 1e-4
        e = np.zeros_like(acc)
        e[i, j] = h
        fd = (scalar(acc + e) - scalar(acc - e)) / (2 * h)
        np.testing.assert_allclose(g[i, j], fd, rtol=1e-5, atol=1e-8)


def test_acc_six_pose_and_auto_labels():
    rng = np.random.default_rng(10)
    p = _truth(rng)
    # six poses held 3 s, joined by 1 s of motion, raw counts (thresholds in counts)
    acc, gyr, lab = [], [], []
    for i in range(6):
        a = np.zeros(3)
        a[i // 2] = G if i % 2 == 0 else -G
        acc.append(np.tile(p["K_a"] @ p["R_a"] @ a + p["b_a"], (300, 1)))
        gyr.append(np.tile(p["b_g"], (300, 1)))
        lab.append(np.full(300, i))
        tt = np.arange(100) / RATE
        acc.append(p["b_a"] + 500 * np.stack([np.sin(9 * tt), np.cos(7 * tt), np.sin(5 * tt)], 1))
        gyr.append(p["b_g"] + 800 * np.stack([np.sin(3 * tt), np.cos(4 * tt), np.sin(6 * tt)], 1))
        lab.append(np.full(100, -1))
    acc = np.concatenate(acc) + 0.3 * rng.standard_normal((2400, 3))
    gyr = np.concatenate(gyr) + 0.3 * rng.standard_normal((2400, 3))
    truth_lab = np.concatenate(lab)
    auto = cal.six_pose_labels(
        gyr, acc, RATE, gyr_std_threshold_rad_s=5.0, acc_std_threshold_m_s2=5.0
    )
    for i in range(6):  # every auto label lies inside the true pose
        assert np.all(truth_lab[auto == i] == i) and np.sum(auto == i) >= 240
    a_cal = cal.acc_six_pose(acc, auto, gravity_m_s2=G, input_unit="a.u.")
    np.testing.assert_allclose(a_cal.matrix, np.linalg.inv(p["K_a"] @ p["R_a"]), rtol=2e-3)
    np.testing.assert_allclose(a_cal.bias, p["b_a"], atol=0.1)
    assert a_cal.input_unit == "a.u."
    with pytest.raises(ValueError, match="z_a"):
        cal.six_pose_labels(
            gyr[:2000], acc[:2000], RATE, gyr_std_threshold_rad_s=5.0, acc_std_threshold_m_s2=5.0
        )


# ----------------------------------------------------------------------------- magnetometer
def _spd(rng, scale=1.0):
    a = np.eye(3) + 0.15 * rng.standard_normal((3, 3))
    s = a @ a.T
    return s * scale / np.linalg.det(s) ** (1 / 3)


def _sweep(rng, n=400, field=48.0, noise=0.1, outliers=0):
    d = rng.standard_normal((n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    s = _spd(rng, 1.3)
    b = rng.uniform(-30, 30, 3)
    raw = (field * d) @ np.linalg.inv(s).T + b + noise * rng.standard_normal((n, 3))
    if outliers:
        idx = rng.choice(n, outliers, replace=False)
        raw[idx] += rng.choice([-1, 1], (outliers, 3)) * rng.uniform(15, 40, (outliers, 3))
    return raw, s, b


def test_mag_fit_known_field_recovers_soft_and_hard_iron():
    rng = np.random.default_rng(11)
    raw, s, b = _sweep(rng, outliers=12)
    fit = cal.fit_magnetometer(raw, field_ut=48.0)
    assert fit.result == optx.RESULTS.successful
    np.testing.assert_allclose(fit.calibration.hard_iron, b, atol=0.05)
    np.testing.assert_allclose(fit.calibration.soft_iron, s, atol=3e-3)
    assert np.allclose(fit.calibration.soft_iron, fit.calibration.soft_iron.T)
    assert int(np.sum(~np.asarray(fit.inliers))) >= 10  # the outliers were rejected
    m = np.asarray(cal.apply_mag(fit.calibration, raw))[np.asarray(fit.inliers)]
    before = cal.field_norm_spread(raw)
    after = cal.field_norm_spread(m)
    assert before["norm_rel_std"] > 0.05 and after["norm_rel_std"] < 0.004
    assert abs(after["norm_mean"] - 48.0) < 0.05


def test_mag_fit_free_field_unit_determinant():
    rng = np.random.default_rng(12)
    raw, s, b = _sweep(rng, field=50.0)
    fit = cal.fit_magnetometer(raw)
    assert fit.result == optx.RESULTS.successful
    k = np.linalg.det(s) ** (1 / 3)
    np.testing.assert_allclose(np.linalg.det(fit.calibration.soft_iron), 1.0, rtol=1e-9)
    np.testing.assert_allclose(fit.calibration.soft_iron, s / k, atol=3e-3)
    np.testing.assert_allclose(fit.calibration.field_ut, 50.0 / k, rtol=2e-3)
    np.testing.assert_allclose(fit.calibration.hard_iron, b, atol=0.05)


def test_mag_algebraic_start_exact_on_clean_ellipsoid():
    rng = np.random.default_rng(13)
    raw, s, b = _sweep(rng, noise=0.0)
    c, m = cal.ellipsoid_fit_algebraic(raw)
    np.testing.assert_allclose(c, b, atol=1e-8)
    np.testing.assert_allclose(m, s.T @ s / 48.0**2, rtol=1e-7)


def test_mag_residual_jacobian_vs_finite_differences():
    rng = np.random.default_rng(14)
    raw, _, _ = _sweep(rng, n=20)
    params = {"b": jnp.array([1.0, -2.0, 3.0]), "l": jnp.array([0.1, 0.05, -0.1, 0.02, 0.03, 0.2])}
    res = jax.jit(cal.mag_residuals)
    jac = jax.jacfwd(cal.mag_residuals)(params, raw, 48.0)
    jac_r = jax.jacrev(cal.mag_residuals)(params, raw, 48.0)
    for k in params:
        np.testing.assert_allclose(jac[k], jac_r[k], rtol=1e-12, atol=1e-12)
        for i in range(params[k].shape[0]):
            h = 1e-6
            e = jnp.zeros_like(params[k]).at[i].set(h)
            hi = res({**params, k: params[k] + e}, raw, 48.0)
            lo = res({**params, k: params[k] - e}, raw, 48.0)
            np.testing.assert_allclose(jac[k][:, i], (hi - lo) / (2 * h), rtol=1e-6, atol=1e-6)


def test_mag_fit_vmap_over_sensors_and_float32():
    rng = np.random.default_rng(15)
    sweeps = [_sweep(rng, n=150) for _ in range(2)]
    raws = jnp.stack([s[0] for s in sweeps])
    fits = jax.vmap(lambda r: cal.fit_magnetometer(r, field_ut=48.0))(raws)
    for i, (_, s, b) in enumerate(sweeps):
        np.testing.assert_allclose(fits.calibration.hard_iron[i], b, atol=0.1)
        np.testing.assert_allclose(fits.calibration.soft_iron[i], s, atol=5e-3)
    f32 = cal.fit_magnetometer(np.asarray(sweeps[0][0], np.float32), field_ut=48.0)
    assert f32.calibration.soft_iron.dtype == jnp.float32
    np.testing.assert_allclose(f32.calibration.hard_iron, sweeps[0][2], atol=0.2)


def test_mag_fit_input_errors():
    with pytest.raises(ValueError, match="mag: expected shape"):
        cal.fit_magnetometer(np.zeros((20, 2)))
    with pytest.raises(ValueError, match="at least 10"):
        cal.fit_magnetometer(np.ones((5, 3)))
    bad = np.ones((20, 3))
    bad[7, 1] = np.nan
    with pytest.raises(ValueError, match="sample 7"):
        cal.fit_magnetometer(bad)
    with pytest.raises(ValueError, match="field_ut"):
        cal.fit_magnetometer(np.random.default_rng(0).standard_normal((20, 3)), field_ut=-1.0)


# ----------------------------------------------------------------------------- models
@settings(max_examples=25, deadline=None)
@given(st.integers(0, 2**31 - 1))
def test_models_are_affine_inverse_of_sensor(seed):
    """Property: reading = M^-1 x + b  ⇒  apply(reading) = x, for any invertible M."""
    rng = np.random.default_rng(seed)
    m = np.eye(3) + 0.3 * rng.standard_normal((3, 3))
    if abs(np.linalg.det(m)) < 0.1:
        m += np.eye(3)
    b = rng.standard_normal(3)
    x = rng.standard_normal((5, 3))
    u = x @ np.linalg.inv(m).T + b
    a = cal.AccCalibration(bias=jnp.asarray(b), matrix=jnp.asarray(m))
    np.testing.assert_allclose(cal.apply_acc(a, u), x, rtol=1e-9, atol=1e-9)
    gk = rng.standard_normal((3, 3))
    g = cal.GyrCalibration(
        bias=jnp.asarray(b), matrix=jnp.asarray(m), g_sensitivity=jnp.asarray(gk)
    )
    np.testing.assert_allclose(cal.apply_gyr(g, u + x @ gk.T, x), x, rtol=1e-9, atol=1e-9)


def test_models_broadcast_and_grad():
    a = cal.AccCalibration(bias=jnp.ones(3), matrix=2.0 * jnp.eye(3))
    x = jnp.ones((2, 4, 3)) * 3.0
    np.testing.assert_allclose(cal.apply_acc(a, x), 4.0 * np.ones((2, 4, 3)))
    grad = jax.grad(lambda c: jnp.sum(cal.apply_acc(c, x)))(a)
    np.testing.assert_allclose(grad.bias, -2.0 * 8 * np.ones(3))
    np.testing.assert_allclose(grad.matrix, 2.0 * 8 * np.ones((3, 3)))
