"""Orientation filters: one shared contract for every filter, plus per-filter references.

Synthetic IMU data comes from an analytic motion: a known body angular-velocity profile is
integrated with SciPy's ``Rotation`` (independent of jaxmocap's quaternion code); the
accelerometer reads ``Rᵀ(0, 0, g)`` (plus ``Rᵀ a_world`` for motion acceleration), the
magnetometer ``Rᵀ m_world``.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import shared_data
from scipy.spatial.transform import Rotation

from jaxmocap import orientation as ori

G = 9.80665
M_WORLD = np.array([0.0, 20.0, -40.0])  # µT, ENU: north and downward dip
RATE = 100.0
DT = 1.0 / RATE
N = 2000  # every run in this file has N samples, so each filter variant compiles once

# (id, config factory) — every filter of the package, 9-axis and 6-axis
FILTERS = {
    "madgwick9": lambda: ori.MadgwickConfig(beta=0.1),
    "mahony9": lambda: ori.MahonyConfig(kp=1.0, ki=0.02),
    "vqf9": lambda: ori.VqfConfig(),
    "vqf6": lambda: ori.VqfConfig(use_mag=False),
    # corrections once per 4-sample block (_vqf_block): the same contract
    "vqf9_block4": lambda: ori.VqfConfig(correction_every=4),
}
NINE = ("madgwick9", "mahony9", "vqf9", "vqf9_block4")
BIAS_ESTIMATORS = ("mahony9", "vqf9", "vqf6", "vqf9_block4")


def test_every_shipped_filter_is_in_the_contract():
    assert {type(f()) for f in FILTERS.values()} == set(ori.FILTERS)


def simulate(omega, n, r0=None, bias=(0.0, 0.0, 0.0), lin_acc=None, dt=DT):
    """Ground truth and IMU samples. ``omega(k) -> (3,)`` body rate of sample ``k`` (rad/s),
    applied over the interval ending at sample ``k`` (the filters' convention)."""
    r = Rotation.identity() if r0 is None else r0
    qs, accs, gyrs, mags = [], [], [], []
    dts = np.broadcast_to(np.asarray(dt, float), (n,))
    for k in range(n):
        w = np.asarray(omega(k), float)
        if k > 0:
            r = r * Rotation.from_rotvec(w * dts[k])
        f_world = np.array([0.0, 0.0, G]) + (0.0 if lin_acc is None else lin_acc(k))
        accs.append(r.inv().apply(f_world))
        mags.append(r.inv().apply(M_WORLD))
        gyrs.append(w + np.asarray(bias))
        q = r.as_quat()  # x, y, z, w
        qs.append([q[3], q[0], q[1], q[2]])
    return tuple(np.asarray(a) for a in (qs, accs, gyrs, mags))


def angle_err(q, q_true):
    d = np.abs(np.sum(np.asarray(q, float) * np.asarray(q_true, float), axis=-1))
    return 2.0 * np.arccos(np.clip(d, 0.0, 1.0))


def tilt_err(q, q_true):
    """Angle between the estimated and true world vertical seen from the sensor."""
    up = Rotation.from_quat(np.roll(np.asarray(q, float), -1, axis=-1)).inv().apply([0, 0, 1])
    upt = Rotation.from_quat(np.roll(np.asarray(q_true, float), -1, axis=-1)).inv().apply([0, 0, 1])
    return np.arccos(np.clip(np.sum(up * upt, axis=-1), -1.0, 1.0))


def relative_err(q, q_true):
    """Error of 6-axis output up to a constant heading (its circular mean is removed)."""
    rq = Rotation.from_quat(np.roll(np.asarray(q, float), -1, axis=-1))
    rt = Rotation.from_quat(np.roll(np.asarray(q_true, float), -1, axis=-1))
    e = (rq * rt.inv()).as_quat()  # world-frame error, x y z w
    h = 2.0 * np.arctan2(e[:, 2], e[:, 3])
    offset = np.arctan2(np.mean(np.sin(h)), np.mean(np.cos(h)))
    return ((Rotation.from_euler("z", -offset) * rq) * rt.inv()).magnitude()


def uses_mag(cfg):
    return cfg.use_mag


def pad(x, n=N):
    """Hold the last sample up to ``n`` samples (causal filters: earlier outputs unchanged)."""
    return np.concatenate([x, np.repeat(x[-1:], n - len(x), axis=0)]) if len(x) < n else x


def feed(cfg, acc, gyr, mag, dt=DT, state0=None):
    """One compiled form per filter variant and dtype: N samples, all outputs, explicit state."""
    n = len(acc)
    acc, gyr, mag = pad(acc), pad(gyr), pad(mag)
    dt = pad(np.broadcast_to(np.asarray(dt, acc.dtype), (n,)).astype(acc.dtype))
    m = mag if uses_mag(cfg) else None
    if state0 is None:
        state0 = ori.init(
            cfg,
            ori.ImuSample(
                jnp.asarray(acc[0]),
                jnp.asarray(gyr[0]),
                None if m is None else jnp.asarray(m[0]),
                jnp.asarray(dt[0]),
            ),
        )
    out = ori.run(cfg, acc, gyr, m, dt, outputs="all", state0=state0)
    return jax.tree.map(lambda x: x[:n], out)


def feed_q(*args, **kw):
    return np.asarray(feed(*args, **kw).q_world_sensor)


R_TILT = Rotation.from_euler("xyz", [20.0, -35.0, 60.0], degrees=True)


# ---------------------------------------------------------------------------------------------
# the shared contract
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("name", sorted(FILTERS))
def test_rest_stays_at_rest(name):
    cfg = FILTERS[name]()
    q_true, acc, gyr, mag = simulate(lambda k: np.zeros(3), 500, r0=R_TILT)
    q = feed_q(cfg, acc, gyr, mag)
    err = angle_err(q, q_true) if uses_mag(cfg) else tilt_err(q, q_true)
    # Madgwick's normalised gradient step makes a limit cycle of about β·dt at rest (0.06° here)
    limit = 2.0 * 0.1 * DT if name.startswith("madgwick") else np.deg2rad(0.01)
    assert np.max(err) < limit


@pytest.mark.parametrize("name", sorted(FILTERS))
def test_converges_to_true_tilt_from_wrong_start(name):
    cfg = FILTERS[name]()
    q_true, acc, gyr, mag = simulate(lambda k: np.zeros(3), N, r0=R_TILT)
    wrong = R_TILT * Rotation.from_euler("x", 40.0, degrees=True)
    fake = ori.ImuSample(
        jnp.asarray(wrong.inv().apply([0, 0, G])),
        jnp.zeros(3),
        jnp.asarray(wrong.inv().apply(M_WORLD)) if uses_mag(cfg) else None,
        jnp.asarray(DT),
    )
    state0 = ori.init(cfg, fake)
    q = feed_q(cfg, acc, gyr, mag, state0=state0)
    assert tilt_err(q[:1], wrong.as_quat()[None, [3, 0, 1, 2]])[0] < 0.02 or name.startswith("vqf")
    assert tilt_err(q[-1:], q_true[-1:])[0] < np.deg2rad(0.5)
    if uses_mag(cfg):
        assert angle_err(q[-1], q_true[-1]) < np.deg2rad(1.0)


@pytest.mark.parametrize("name", sorted(FILTERS))
def test_tracks_a_constant_rotation(name):
    cfg = FILTERS[name]()
    w = np.array([0.3, -0.5, 0.8])  # rad/s about a skew axis
    q_true, acc, gyr, mag = simulate(lambda k: w, 1500, r0=R_TILT)
    q = feed_q(cfg, acc, gyr, mag)
    err = angle_err(q, q_true) if uses_mag(cfg) else relative_err(q, q_true)
    # Madgwick corrects q(t-dt) with the sample at t: a steady lag of about β-sized steps
    assert np.max(err) < np.deg2rad(1.0 if name.startswith("madgwick") else 0.05)


@pytest.mark.parametrize("name", sorted(FILTERS))
def test_half_turn_is_not_folded(name):
    """A 180° turn about the vertical (2 s), then about a horizontal axis: never folded back."""
    cfg = FILTERS[name]()

    def omega(k):
        if 50 <= k < 250:
            return np.array([0.0, 0.0, np.pi / 2.0])
        if 350 <= k < 550:
            return np.array([np.pi / 2.0, 0.0, 0.0])
        return np.zeros(3)

    q_true, acc, gyr, mag = simulate(omega, 700)
    q = feed_q(cfg, acc, gyr, mag)
    err = angle_err(q, q_true) if uses_mag(cfg) else relative_err(q, q_true)
    assert np.max(err) < np.deg2rad(1.0)
    # after the first half turn the heading is π away from the start, not folded back to 0
    assert angle_err(q[300], q[0]) > np.deg2rad(179.0)


@pytest.mark.parametrize("name", BIAS_ESTIMATORS)
def test_gyroscope_bias_is_recovered(name):
    cfg = FILTERS[name]()
    if name.startswith("mahony"):
        cfg = ori.MahonyConfig(kp=1.0, ki=0.3)  # gains are traced: no recompilation
    b = np.array([0.01, -0.015, 0.008])  # rad/s (0.57, -0.86, 0.46 °/s)
    q_true, acc, gyr, mag = simulate(lambda k: np.zeros(3), N, r0=R_TILT, bias=b)
    out = feed(cfg, acc, gyr, mag)
    bias = np.asarray(out.bias_rad_s)
    assert np.max(np.abs(bias[-1] - b)) < np.deg2rad(0.05)
    err = (
        angle_err(out.q_world_sensor, q_true)
        if uses_mag(cfg)
        else tilt_err(out.q_world_sensor, q_true)
    )
    assert err[-1] < np.deg2rad(0.5)
    if name.startswith("vqf"):
        assert bool(out.rest[-1]) and not bool(out.rest[10])


@pytest.mark.parametrize("name", NINE)
def test_lengths_dtypes_and_outputs(name, dtype):
    cfg = FILTERS[name]()
    q_true, acc, gyr, mag = simulate(lambda k: np.array([0.2, 0.1, -0.3]), N, r0=R_TILT)
    acc, gyr, mag = (x.astype(dtype) for x in (acc, gyr, mag))
    out = feed(cfg, acc, gyr, mag)
    q = out.q_world_sensor
    assert q.shape == (N, 4) and q.dtype == dtype
    np.testing.assert_allclose(np.linalg.norm(np.asarray(q, float), axis=1), 1.0, atol=1e-5)
    assert np.all(np.asarray(q)[:, 0] >= 0)
    assert out.bias_rad_s.shape == (N, 3) and out.bias_rad_s.dtype == dtype
    assert out.rest.shape == (N,) and out.rest.dtype == bool
    assert out.mag_disturbed.shape == (N,) and out.mag_disturbed.dtype == bool
    err = angle_err(q, q_true)
    assert np.max(err) < np.deg2rad(0.5 if dtype == np.float64 else 1.0)


def test_output_modes_and_default_init():
    """``outputs="q"`` / ``"last"`` and ``init`` inside ``run`` give the same as ``"all"``."""
    cfg = FILTERS["mahony9"]()
    _, acc, gyr, mag = simulate(lambda k: np.array([0.2, 0.1, -0.3]), 300, r0=R_TILT)
    full = feed(cfg, acc, gyr, mag)
    q = ori.run(cfg, acc, gyr, mag, DT)
    assert q.shape == (300, 4)
    np.testing.assert_allclose(np.asarray(q), np.asarray(full.q_world_sensor), atol=1e-13)
    last = ori.run(cfg, acc, gyr, mag, DT, outputs="last")
    np.testing.assert_allclose(np.asarray(last.q_world_sensor), np.asarray(q[-1]), atol=1e-13)
    (_, state) = ori.run(cfg, acc, gyr, mag, DT, outputs="last", return_state=True)
    np.testing.assert_allclose(np.asarray(state.bias), np.asarray(full.bias_rad_s[-1]), atol=1e-13)


@pytest.mark.parametrize("name", NINE)
def test_jit_vmap_and_batched_agree(name):
    cfg = FILTERS[name]()
    seqs = [noisy_motion(300, seed=i)[1:] for i in range(3)]
    acc, gyr, mag = (np.stack([pad(s[j]) for s in seqs]) for j in range(3))  # (B, N, 3)
    single = np.stack([feed_q(cfg, a, g, m) for a, g, m in zip(acc, gyr, mag)])
    dts = np.full(N, DT)
    vm = jax.jit(jax.vmap(lambda a, g, m, s0: ori.run(cfg, a, g, m, dts, state0=s0)))
    states = jax.vmap(lambda a, g, m: ori.init(cfg, ori.ImuSample(a[0], g[0], m[0], dts[0])))(
        jnp.asarray(acc), jnp.asarray(gyr), jnp.asarray(mag)
    )
    np.testing.assert_allclose(np.asarray(vm(acc, gyr, mag, states)), single, atol=1e-12)
    tb = lambda x: np.swapaxes(x, 0, 1)  # noqa: E731
    last = ori.run_batched(cfg, tb(acc), tb(gyr), tb(mag), DT, outputs="last")
    assert last.q_world_sensor.shape == (3, 4) and last.bias_rad_s.shape == (3, 3)
    np.testing.assert_allclose(np.asarray(last.q_world_sensor), single[:, -1], atol=1e-12)


GAINS = {
    "madgwick9": ("beta", lambda v: ori.MadgwickConfig(beta=v)),
    "mahony9": ("ki", lambda v: ori.MahonyConfig(kp=1.0, ki=v)),
    # the smooth part of VQF: rest and disturbance flags switch discretely
    "vqf9": ("tau_acc", lambda v: ori.VqfConfig(tau_acc=v, rest_bias=False, mag_rejection=False)),
    "vqf9_block4": (
        "tau_acc",
        lambda v: ori.VqfConfig(
            tau_acc=v, rest_bias=False, mag_rejection=False, correction_every=4
        ),
    ),
}


@pytest.mark.parametrize("name", sorted(GAINS))
def test_gradient_wrt_gain_matches_finite_differences(name):
    _, make = GAINS[name]
    # tau_acc off the sample grid, so that ±h does not move the start of the low-pass
    value = {"beta": 0.2, "ki": 0.05, "tau_acc": 0.833}[GAINS[name][0]]
    rng = np.random.default_rng(0)

    def lin(k):  # a swaying motion acceleration, so the gains matter
        return np.array([2.0 * np.sin(0.3 * k), 1.5 * np.cos(0.21 * k), 1.0 * np.sin(0.17 * k)])

    q_true, acc, gyr, mag = simulate(
        lambda k: np.array([0.4 * np.sin(0.05 * k), 0.3, -0.2]),
        400,
        r0=R_TILT,
        bias=(0.02, -0.01, 0.01),
        lin_acc=lin,
    )
    gyr = gyr + 0.01 * rng.standard_normal(gyr.shape)
    wrong = R_TILT * Rotation.from_euler("y", 15.0, degrees=True)
    cfg0 = make(jnp.asarray(value))
    fake = ori.ImuSample(
        jnp.asarray(wrong.inv().apply([0, 0, G])),
        jnp.zeros(3),
        jnp.asarray(wrong.inv().apply(M_WORLD)) if uses_mag(cfg0) else None,
        jnp.asarray(DT),
    )
    qt = jnp.asarray(q_true[-1])

    def loss(v):
        cfg = make(v)
        state0 = ori.init(cfg, fake)
        q = ori.run(
            cfg, acc, gyr, mag if uses_mag(cfg) else None, DT, state0=state0, outputs="last"
        ).q_world_sensor
        return 1.0 - jnp.sum(q * qt) ** 2  # (1 - cos² of half the error angle)

    v = jnp.asarray(value)
    g = jax.grad(loss)(v)
    h = 1e-5 * max(value, 1.0)
    fd = (loss(v + h) - loss(v - h)) / (2 * h)
    assert np.isfinite(g) and abs(float(g)) > 1e-9
    np.testing.assert_allclose(float(g), float(fd), rtol=2e-4, atol=1e-9)


# ---------------------------------------------------------------------------------------------
# independent references
# ---------------------------------------------------------------------------------------------


def noisy_motion(n=N, seed=1):
    rng = np.random.default_rng(seed)

    def omega(k):
        t = k * DT
        return np.array([1.2 * np.sin(1.3 * t), 0.8 * np.cos(0.7 * t), 1.5 * np.sin(0.4 * t + 1)])

    def lin(k):
        return np.array([1.0 * np.sin(0.05 * k), 0.5 * np.cos(0.03 * k), 0.3 * np.sin(0.02 * k)])

    q_true, acc, gyr, mag = simulate(omega, n, r0=R_TILT, bias=(0.01, -0.005, 0.012), lin_acc=lin)
    acc = acc + 0.05 * rng.standard_normal(acc.shape)
    gyr = gyr + 0.005 * rng.standard_normal(gyr.shape)
    mag = mag + 0.5 * rng.standard_normal(mag.shape)
    return q_true, acc, gyr, mag


@pytest.mark.parametrize("use_mag", [True, False])
def test_vqf_matches_the_reference_implementation(use_mag):
    """Same algorithm as ``vqf`` 2.1.2 (C++, Laidig & Seel), including rest phases and a
    magnetic disturbance: the estimates agree to float64 rounding."""
    vqf = pytest.importorskip("vqf")
    q_true, acc, gyr, mag = noisy_motion(N)
    gyr[:400] = gyr[:400] * 0 + np.array([0.01, -0.005, 0.012])  # a rest phase with bias
    acc[:400] = acc[0]
    mag[1500:1700] += np.array([30.0, -10.0, 5.0])  # a magnet nearby
    ref = vqf.VQF(DT).updateBatch(gyr, acc, mag if use_mag else None)
    cfg = ori.VqfConfig(use_mag=use_mag)
    # the reference starts from the identity (no tilt/heading from the first sample)
    neutral = ori.ImuSample(
        jnp.array([0.0, 0.0, G]), jnp.zeros(3), jnp.array([0.0, 1.0, 0.0]), jnp.asarray(DT)
    )
    out = feed(cfg, acc, gyr, mag, state0=ori.init(cfg, neutral))
    q_ref = ref["quat9D"] if use_mag else ref["quat6D"]
    # agreement to rounding at first; rounding differences grow to ~1e-5 rad over 20 s
    assert np.max(angle_err(out.q_world_sensor[:200], q_ref[:200])) < 1e-7
    assert np.max(angle_err(out.q_world_sensor, q_ref)) < 1e-4
    np.testing.assert_allclose(np.asarray(out.bias_rad_s), ref["bias"], atol=1e-7)
    np.testing.assert_array_equal(np.asarray(out.rest), ref["restDetected"])
    if use_mag:
        np.testing.assert_array_equal(np.asarray(out.mag_disturbed), ref["magDistDetected"])
        assert ref["magDistDetected"].any() and not ref["magDistDetected"].all()
    assert ref["restDetected"][399] and not ref["restDetected"][1000]


@pytest.mark.parametrize("use_mag", [True, False])
def test_madgwick_matches_ahrs_package(use_mag):
    """Against ``ahrs`` (Mayitzin) stepped from the same initial state; its world is NWU."""
    madgwick = pytest.importorskip("ahrs.filters").Madgwick
    q_true, acc, gyr, mag = noisy_motion(N)
    cfg = ori.MadgwickConfig(beta=0.1, use_mag=use_mag)
    # start 5° off: at exact agreement Madgwick's normalised gradient is rounding noise
    r0 = Rotation.from_quat(np.asarray(ori.quat_from_acc_mag(acc[0], mag[0]))[[1, 2, 3, 0]])
    q0 = (Rotation.from_euler("y", 5.0, degrees=True) * r0).as_quat()[[3, 0, 1, 2]]
    q = feed_q(cfg, acc, gyr, mag, state0=ori.MadgwickState(q=jnp.asarray(q0)))
    to_nwu = np.array([np.cos(-np.pi / 4), 0, 0, np.sin(-np.pi / 4)])
    f = madgwick(frequency=RATE, gain=0.1)
    qa = np.empty_like(q)
    cur = (
        Rotation.from_quat(to_nwu[[1, 2, 3, 0]]) * Rotation.from_quat(q0[[1, 2, 3, 0]])
    ).as_quat()
    cur = cur[[3, 0, 1, 2]]
    back = Rotation.from_quat(to_nwu[[1, 2, 3, 0]]).inv()
    for k in range(len(q)):
        cur = (
            f.updateMARG(cur, gyr[k], acc[k], mag[k])
            if use_mag
            else f.updateIMU(cur, gyr[k], acc[k])
        )
        qa[k] = (back * Rotation.from_quat(cur[[1, 2, 3, 0]])).as_quat()[[3, 0, 1, 2]]
    assert np.max(angle_err(q, qa)) < 1e-6  # arccos resolves ~1e-8 near zero


def test_mahony_matches_matrix_form():
    """Eq. 47 of Mahony et al. written with rotation matrices and SciPy's exponential."""
    q_true, acc, gyr, mag = noisy_motion(N)
    kp, ki = 0.8, 0.05
    cfg = ori.MahonyConfig(kp=kp, ki=ki, mag_heading_only=False, bias_clip_rad_s=10.0)
    out = feed(cfg, acc, gyr, mag)
    q0 = np.asarray(ori.quat_from_acc_mag(acc[0], mag[0]))
    r = Rotation.from_quat(q0[[1, 2, 3, 0]]) * Rotation.from_rotvec(-gyr[0] * DT)  # as init
    b = np.zeros(3)
    for k in range(len(acc)):
        a = acc[k] / np.linalg.norm(acc[k])
        m = mag[k] / np.linalg.norm(mag[k])
        r = r * Rotation.from_rotvec((gyr[k] - b) * DT)  # predict ...
        rm = r.as_matrix()
        h = rm @ m
        bw = np.array([0.0, np.hypot(h[0], h[1]), h[2]])
        w_mes = np.cross(a, rm.T @ [0, 0, 1]) + np.cross(m, rm.T @ bw)  # ... then correct
        b = b - ki * w_mes * DT
        r = r * Rotation.from_rotvec(kp * w_mes * DT)
    assert angle_err(out.q_world_sensor[-1], r.as_quat()[[3, 0, 1, 2]]) < 1e-9
    np.testing.assert_allclose(np.asarray(out.bias_rad_s[-1]), b, atol=1e-12)


def test_quat_from_acc_mag_against_scipy():
    for r in (R_TILT, Rotation.from_euler("xyz", [170, 10, -100], degrees=True)):
        q = np.asarray(ori.quat_from_acc_mag(r.inv().apply([0, 0, G]), r.inv().apply(M_WORLD)))
        assert angle_err(q, r.as_quat()[[3, 0, 1, 2]]) < 1e-10


# ---------------------------------------------------------------------------------------------
# variable sampling, errors, live use
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("name", ["madgwick9", "mahony9", "vqf9"])
def test_variable_sample_intervals(name):
    cfg = FILTERS[name]()
    rng = np.random.default_rng(3)
    dts = rng.uniform(0.005, 0.02, N)
    q_true, acc, gyr, mag = simulate(lambda k: np.array([0.3, -0.5, 0.8]), N, r0=R_TILT, dt=dts)
    q = feed_q(cfg, acc, gyr, mag, dt=dts)
    # Madgwick corrects the previous estimate with the new sample: a lag of about |ω|·dt
    assert np.max(angle_err(q, q_true)) < np.deg2rad(2.0 if name.startswith("madgwick") else 0.05)


def test_bad_input_is_loud():
    cfg = ori.MadgwickConfig()
    acc = np.tile([0.0, 0.0, G], (10, 1))
    gyr = np.zeros((10, 3))
    with pytest.raises(ValueError, match=r"gyr: expected shape \(10, 3\)"):
        ori.run(cfg, acc, gyr[:5], acc, DT)
    bad = gyr.copy()
    bad[7, 2] = np.nan
    with pytest.raises(ValueError, match="gyr: non-finite value at sample 7"):
        ori.run(cfg, acc, bad, acc, DT)
    with pytest.raises(ValueError, match="dt: must be > 0"):
        ori.run(cfg, acc, gyr, acc, np.r_[np.full(9, DT), 0.0])
    with pytest.raises(ValueError, match="needs mag"):
        ori.run(cfg, acc, gyr, None, DT)
    with pytest.raises(ValueError, match="outputs must be"):
        ori.run(cfg, acc, gyr, acc, DT, outputs="everything")
    with pytest.raises(ValueError, match="not an orientation filter config"):
        ori.run(object(), acc, gyr, acc, DT)
    with pytest.raises(ValueError, match="beta: must be finite"):
        ori.run(ori.MadgwickConfig(beta=float("nan")), acc, gyr, acc, DT)


@pytest.mark.parametrize("name", ["madgwick9", "mahony9", "vqf9"])
def test_zero_samples_do_not_produce_nan(name):
    cfg = FILTERS[name]()
    q_true, acc, gyr, mag = simulate(lambda k: np.array([0.0, 0.0, 0.2]), 100, r0=R_TILT)
    acc[40:45] = 0.0
    mag[60:65] = 0.0
    q = feed_q(cfg, acc, gyr, mag)
    assert np.isfinite(q).all() and np.max(angle_err(q, q_true)) < np.deg2rad(0.5)


def test_live_step_equals_run():
    """The serial path: init + step one sample at a time gives what run gives."""
    cfg = ori.MahonyConfig()
    q_true, acc, gyr, mag = noisy_motion(50)
    step = jax.jit(ori.step)
    state = ori.init(
        cfg,
        ori.ImuSample(
            jnp.asarray(acc[0]), jnp.asarray(gyr[0]), jnp.asarray(mag[0]), jnp.asarray(DT)
        ),
    )
    live = []
    for k in range(50):
        sample = ori.ImuSample(
            jnp.asarray(acc[k]), jnp.asarray(gyr[k]), jnp.asarray(mag[k]), jnp.asarray(DT)
        )
        state, out = step(cfg, state, sample)
        live.append(np.asarray(out.q_world_sensor))
    np.testing.assert_allclose(
        np.array(live), np.asarray(ori.run(cfg, acc, gyr, mag, DT)), atol=1e-12
    )


def test_cohort_call_compiles_once():
    _, acc, gyr, mag = simulate(lambda k: np.array([0.1, 0.2, 0.3]), 40)
    f = jax.jit(jax.vmap(lambda c, a: ori.run(c, a, gyr, mag, DT), in_axes=(0, None)))
    n0 = f._cache_size()
    cfgs = ori.MahonyConfig(
        kp=jnp.array([0.5, 1.0]),
        ki=jnp.array([0.0, 0.01]),
        k_mag=jnp.ones(2),
        bias_clip_rad_s=jnp.full(2, 0.1),
    )
    f(cfgs, acc)
    cfgs2 = ori.MahonyConfig(
        kp=jnp.array([0.7, 2.0]),
        ki=jnp.array([0.1, 0.01]),
        k_mag=jnp.ones(2),
        bias_clip_rad_s=jnp.full(2, 0.1),
    )
    q = f(cfgs2, acc)
    assert f._cache_size() == n0 + 1 and q.shape == (2, 40, 4)


# ---------------------------------------------------------------------------------------------
# the cohort fast path (run_batched on the batch-last layout) equals run per sequence
# ---------------------------------------------------------------------------------------------

BROAD_DT = 1.0 / 285.714  # BROAD's sampling interval


def broad_like(n=N, seeds=(3, 4, 5)):
    """Three BROAD-rate sequences: plain motion, a rest phase with bias, a nearby magnet."""
    seqs = []
    for i, seed in enumerate(seeds):
        _, acc, gyr, mag = noisy_motion(n, seed=seed)
        if i == 1:
            gyr[:600] = np.array([0.01, -0.005, 0.012])
            acc[:600] = acc[0]
        if i == 2:
            mag[900:1300] += np.array([30.0, -10.0, 5.0])
        seqs.append((acc, gyr, mag))
    return [np.stack([s[j] for s in seqs], axis=1) for j in range(3)]  # (T, B, 3)


def _per_sequence(cfg, acc, gyr, mag, dt):
    dt = np.broadcast_to(np.asarray(dt, acc.dtype), acc.shape[:2])
    outs = [feed(cfg, acc[:, b], gyr[:, b], mag[:, b], dt=dt[:, b]) for b in range(acc.shape[1])]
    return jax.tree.map(lambda *x: np.stack([np.asarray(a) for a in x], axis=1), *outs)


def _qdist(a, b):
    """Largest component difference up to the sign of ``q`` (``w ≈ 0`` may flip it)."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    return np.minimum(np.abs(a - b).max(-1), np.abs(a + b).max(-1))


def _assert_same(fast, ref, dtype, what):
    """float64: equal to rounding. float32: equal to 1e-5 over the first 900 samples; later the
    float32 rounding of either path drifts apart (measured: run in float32 itself drifts ~1e-2
    from float64 on this data, the two float32 paths stay within ~3e-4 of each other)."""
    d = _qdist(fast.q_world_sensor, ref.q_world_sensor)
    if dtype == np.float32:
        early = d[:900] if d.ndim == 2 else np.zeros(1)  # (T, B), or the last sample only
        assert early.max() < 1e-5 and d.max() < 1e-3, (what, early.max(), d.max())
        # bias in rad/s: float32 rounding of the Kalman update, measured 2e-5 on BROAD 24
        assert np.abs(np.asarray(fast.bias_rad_s) - ref.bias_rad_s).max() < 1e-4, what
    else:
        assert d.max() < 1e-10, (what, d.max())
        np.testing.assert_allclose(np.asarray(fast.bias_rad_s), ref.bias_rad_s, atol=1e-10)
    for flag in ("rest", "mag_disturbed"):
        a, b = np.asarray(getattr(fast, flag)), getattr(ref, flag)
        # float32 rounding may move a threshold crossing by a sample, never more
        assert np.mean(a != b) <= (2e-3 if dtype == np.float32 else 0.0), (what, flag)


@pytest.mark.parametrize("dtype", [np.float64, np.float32])
@pytest.mark.parametrize("name", ["vqf9", "vqf6"])
def test_vqf_batched_fast_path_equals_run(name, dtype):
    cfg = FILTERS[name]()
    acc, gyr, mag = (x.astype(dtype) for x in broad_like())
    ref = _per_sequence(cfg, acc, gyr, mag, BROAD_DT)
    assert ref.rest[:, 1].any() and (not uses_mag(cfg) or ref.mag_disturbed[:, 2].any())
    m = mag if uses_mag(cfg) else None
    fast = ori.run_batched(cfg, acc, gyr, m, BROAD_DT, outputs="all")
    assert fast.q_world_sensor.shape == (N, 3, 4) and fast.q_world_sensor.dtype == dtype
    _assert_same(fast, ref, dtype, name)
    last = ori.run_batched(cfg, acc, gyr, m, BROAD_DT, outputs="last")
    _assert_same(last, jax.tree.map(lambda x: x[-1], ref), dtype, name + " last")
    q = ori.run_batched(cfg, acc, gyr, m, BROAD_DT)
    np.testing.assert_allclose(np.asarray(q), np.asarray(fast.q_world_sensor), atol=1e-6)


def test_vqf_batched_fast_path_with_own_intervals_per_sequence():
    cfg = FILTERS["vqf9"]()
    acc, gyr, mag = broad_like()
    rng = np.random.default_rng(7)
    dts = BROAD_DT * rng.uniform(0.8, 1.2, acc.shape[:2])  # (T, B), every sequence its own
    ref = _per_sequence(cfg, acc, gyr, mag, dts)
    fast = ori.run_batched(cfg, acc, gyr, mag, dts, outputs="all")
    _assert_same(fast, ref, np.float64, "own dt")


def test_vqf_batched_fast_path_on_a_real_broad_trial():
    from jaxmocap.io.datasets import broad

    trial = broad.read_trial(shared_data("broad", "data_hdf5", "24_disturbed_tapping_A.hdf5"))
    s = trial.sensors["imu"]
    starts = (0, 20000)  # the resting start, and a window of tapping motion
    acc, gyr, mag = (
        np.stack([np.asarray(x, np.float32)[k : k + N] for k in starts], axis=1)
        for x in (s.acc, s.gyr, s.mag)
    )
    dt = np.float32(1.0 / trial.sampling_rate_hz)
    cfg = FILTERS["vqf9"]()
    ref = _per_sequence(cfg, acc, gyr, mag, dt)
    fast = ori.run_batched(cfg, acc, gyr, mag, dt, outputs="all")
    _assert_same(fast, ref, np.float32, "BROAD 24")


def test_vqf_batched_fast_path_gradient():
    """d(final orientation)/d(tau_acc) through run_batched equals finite differences."""
    acc, gyr, mag = (x[:, :2] for x in broad_like())
    qt = jnp.asarray([0.3, 0.5, -0.2, 0.78])

    def loss(v):
        cfg = ori.VqfConfig(tau_acc=v, rest_bias=False, mag_rejection=False)
        q = ori.run_batched(cfg, acc, gyr, mag, BROAD_DT, outputs="last").q_world_sensor
        return jnp.sum(1.0 - jnp.sum(q * qt[None], axis=-1) ** 2)

    v = jnp.asarray(0.8345)  # 238.4 samples: ±h does not move the start of the low-pass
    g = jax.grad(loss)(v)
    h = 1e-5
    fd = (loss(v + h) - loss(v - h)) / (2 * h)
    assert np.isfinite(g) and abs(float(g)) > 1e-9
    np.testing.assert_allclose(float(g), float(fd), rtol=2e-4, atol=1e-9)
