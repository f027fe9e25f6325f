"""The offline smoother: beats its filter on data with known truth, result codes, jit, gradients
through optimistix's implicit differentiation, the structured linear solver against a dense one,
and a BROAD smoke test."""

from __future__ import annotations

import dataclasses

import equinox as eqx
import jax
import jax.numpy as jnp
import lineax as lx
import numpy as np
import optimistix as optx
import pytest
from conftest import shared_data
from scipy.spatial.transform import Rotation

from jaxmocap.orientation import BlockBandedNormal, SmootherConfig, VqfConfig, smooth

RATE = 100.0
T = 1201  # 12 s
K = 10


def _angle_deg(q, q_ref):
    r = (
        Rotation.from_quat(np.asarray(q)[:, [1, 2, 3, 0]])
        * Rotation.from_quat(np.asarray(q_ref)[:, [1, 2, 3, 0]]).inv()
    )
    return np.rad2deg(r.magnitude())


@pytest.fixture(scope="module")
def motion():
    """A hand-held-like motion with truth: smooth random rates, motion acceleration, gyro
    bias, noise, and a magnetic disturbance in the middle third."""
    rng = np.random.default_rng(7)
    t = np.arange(T) / RATE
    w = np.zeros((T, 3))
    for j in range(3):
        for f, a in ((0.3, 1.5), (0.9, 1.0), (1.7, 0.5)):
            w[:, j] += a * np.sin(2 * np.pi * f * t + rng.uniform(0, 2 * np.pi))
    rot = [Rotation.identity()]
    for i in range(1, T):
        rot.append(rot[-1] * Rotation.from_rotvec(w[i] / RATE))
    r = Rotation.concatenate(rot)
    q_true = r.as_quat()[:, [3, 0, 1, 2]]
    lin = np.stack([2.0 * np.sin(2 * np.pi * 1.1 * t), 1.5 * np.cos(2 * np.pi * 0.7 * t), 0 * t], 1)
    f_world = lin + [0.0, 0.0, 9.81]
    acc = r.inv().apply(f_world) + rng.normal(0, 0.05, (T, 3))
    bias = np.deg2rad([0.8, -0.5, 0.6])
    gyr = w + bias + rng.normal(0, np.deg2rad(0.1), (T, 3))
    m_world = np.tile([0.0, 20.0, -40.0], (T, 1))
    m_world[T // 3 : 2 * T // 3] += [10.0, 0.0, -20.0]  # a magnet nearby: heading and norm off
    mag = r.inv().apply(m_world) + rng.normal(0, 0.3, (T, 3))
    return dict(acc=acc, gyr=gyr, mag=mag, q=q_true, bias=bias)


# a 12 s recording: the magnetometer must count more than over a BROAD trial (minutes)
CFG = SmootherConfig(knot_every=K, irls_rounds=2, max_steps=6, sigma_mag=np.deg2rad(20.0))


@pytest.fixture(scope="module")
def smoothed(motion):
    return smooth(CFG, motion["acc"], motion["gyr"], motion["mag"], 1.0 / RATE)


def test_smoother_beats_its_filter_on_known_truth(motion, smoothed):
    e_s = _angle_deg(smoothed.q_world_sensor, motion["q"])
    e_f = _angle_deg(smoothed.q_filter, motion["q"])
    rms_s, rms_f = np.sqrt(np.mean(e_s**2)), np.sqrt(np.mean(e_f**2))
    assert smoothed.q_world_sensor.shape == (T, 4)
    assert np.all(np.isfinite(np.asarray(smoothed.q_world_sensor)))
    assert rms_s < 0.8 * rms_f, (rms_s, rms_f)
    # the constant bias is recovered to a fraction of its size (12 s: weakly observable)
    err_b = np.linalg.norm(np.asarray(smoothed.bias_rad_s) - motion["bias"])
    assert err_b < 0.5 * np.linalg.norm(motion["bias"]), np.rad2deg(err_b)


def test_result_code_is_reported(motion, smoothed):
    assert smoothed.result == optx.RESULTS.successful
    assert int(smoothed.steps) >= 1
    # one Gauss-Newton step cannot meet the tolerance: a code, not an exception
    cfg = dataclasses.replace(CFG, max_steps=1)
    out = smooth(cfg, motion["acc"], motion["gyr"], motion["mag"], 1.0 / RATE)
    assert out.result == optx.RESULTS.nonlinear_max_steps_reached
    assert np.all(np.isfinite(np.asarray(out.q_world_sensor)))


def test_jit_of_the_whole_call_agrees(motion, smoothed):
    f = eqx.filter_jit(lambda c, a, g, m: smooth(c, a, g, m, 1.0 / RATE).q_world_sensor)
    q = f(CFG, jnp.asarray(motion["acc"]), jnp.asarray(motion["gyr"]), jnp.asarray(motion["mag"]))
    np.testing.assert_allclose(np.asarray(q), np.asarray(smoothed.q_world_sensor), atol=1e-9)


def test_block_banded_solver_matches_dense_least_squares():
    """The structured solver against lineax's dense QR on a random problem of its structure."""
    rng = np.random.default_rng(0)
    m, p, nb = 9, 10, 5
    a, bb = (jnp.asarray(rng.normal(size=(m, p, nb))) for _ in range(2))
    cm = jnp.asarray(rng.normal(size=(m, p, 3)))
    dd = jnp.asarray(rng.uniform(0.5, 2.0, (m + 1, nb)))
    pb = jnp.asarray(rng.normal(size=(3, 3)))

    def fn(y):
        d, b = y["x"], y["b"]
        k = (
            jnp.einsum("kpi,ki->kp", a, d[:-1])
            + jnp.einsum("kpi,ki->kp", bb, d[1:])
            + jnp.einsum("kpi,i->kp", cm, b)
        )
        return {"k": k, "x": dd * d, "b": pb @ b}

    y0 = {"x": jnp.zeros((m + 1, nb)), "b": jnp.zeros(3)}
    op = lx.FunctionLinearOperator(fn, jax.eval_shape(lambda: y0))
    v = {
        "k": jnp.asarray(rng.normal(size=(m, p))),
        "x": jnp.asarray(rng.normal(size=(m + 1, nb))),
        "b": jnp.asarray(rng.normal(size=3)),
    }
    ours = lx.linear_solve(op, v, BlockBandedNormal()).value
    ref = lx.linear_solve(op, v, lx.QR()).value
    np.testing.assert_allclose(np.asarray(ours["x"]), np.asarray(ref["x"]), atol=1e-10)
    np.testing.assert_allclose(np.asarray(ours["b"]), np.asarray(ref["b"]), atol=1e-10)


def test_gradient_wrt_a_weight_is_finite_and_matches_differences(motion):
    """d(mean smoothed angle)/d(sigma_mag) through optimistix's implicit adjoint."""
    n = 121
    a, g, mg = (jnp.asarray(motion[k][:n]) for k in ("acc", "gyr", "mag"))
    base = SmootherConfig(knot_every=K, irls_rounds=1, max_steps=10)

    def loss(s):
        cfg = eqx.tree_at(lambda c: c.sigma_mag, base, s)
        q = smooth(cfg, a, g, mg, 1.0 / RATE).q_world_sensor
        return jnp.mean(q[:, 3] ** 2)

    s0 = jnp.asarray(np.deg2rad(6.0))
    gr = jax.grad(loss)(s0)
    assert np.isfinite(float(gr))
    h = 1e-4
    fd = (loss(s0 + h) - loss(s0 - h)) / (2 * h)
    np.testing.assert_allclose(float(gr), float(fd), rtol=0.05, atol=1e-7)


def test_bad_input_is_loud(motion):
    with pytest.raises(ValueError, match="mag"):
        smooth(CFG, motion["acc"], motion["gyr"], None, 1.0 / RATE)
    with pytest.raises(ValueError, match="at least"):
        smooth(CFG, motion["acc"][:15], motion["gyr"][:15], motion["mag"][:15], 1.0 / RATE)
    bad = np.array(motion["gyr"])
    bad[17, 1] = np.nan
    with pytest.raises(ValueError, match="sample 17"):
        smooth(CFG, motion["acc"], bad, motion["mag"], 1.0 / RATE)
    with pytest.raises(ValueError, match="pad_to"):
        smooth(CFG, motion["acc"], motion["gyr"], motion["mag"], 1.0 / RATE, pad_to=10)


def test_broad_trial_smoke():
    """First 20 s of one BROAD trial: finite, successful, not worse than its filter."""
    import sys
    from pathlib import Path

    root = shared_data("broad")
    sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "benchmarks"))
    from bench_broad import broad_errors

    from jaxmocap.io.datasets import broad

    p = [x for x in broad.list_trials(root) if x.stem.startswith("02_")][0]
    tr = broad.read_trial(p)
    s = tr.sensors["imu"]
    n = int(20 * tr.sampling_rate_hz)
    cfg = SmootherConfig(filter=VqfConfig())
    out = smooth(cfg, s.acc[:n], s.gyr[:n], s.mag[:n], 1.0 / tr.sampling_rate_hz)
    assert out.result == optx.RESULTS.successful
    q_ref = np.asarray(tr.reference["imu_q"])[:n]
    mov = np.isfinite(q_ref).all(axis=1)  # every tracked sample (movement starts later)
    e_s = broad_errors(np.asarray(out.q_world_sensor), q_ref, mov)["total"]
    e_f = broad_errors(np.asarray(out.q_filter), q_ref, mov)["total"]
    assert np.isfinite(e_s) and e_s <= e_f + 0.1, (e_s, e_f)
