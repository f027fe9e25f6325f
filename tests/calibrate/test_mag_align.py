"""Magnetometer-to-inertial alignment (jaxmocap.calibrate.fit_mag_alignment)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from jaxmocap import calibrate

RATE = 100.0
FIELD = np.array([0.0, 21.1, -45.3])  # µT, ENU


def _sweep(seed: int = 0, n: int = 3000, noise_ut: float = 0.2, gyr_noise: float = 0.005):
    """A unit turned about all axes (smooth random rates) in a constant field: the ideal
    gyroscope, the field in the sensor frame (exact integration by SciPy), plus noise."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) / RATE
    w = np.stack(
        [
            sum(
                rng.uniform(0.5, 2.0)
                * np.sin(2 * np.pi * rng.uniform(0.05, 0.6) * t + rng.uniform(0, 6))
                for _ in range(3)
            )
            for _ in range(3)
        ],
        -1,
    )  # rad/s, body frame
    # attitude by exact composition of per-interval rotations at the interval's mean rate
    r = [Rotation.identity()]
    for k in range(n - 1):
        r.append(r[-1] * Rotation.from_rotvec(0.5 * (w[k] + w[k + 1]) / RATE))
    rots = Rotation.concatenate(r)
    m_body = rots.inv().apply(FIELD)
    gyr = w + gyr_noise * rng.standard_normal(w.shape)
    return gyr, m_body, rng


@pytest.fixture(scope="module")
def sweep():
    return _sweep()


def test_recovers_a_known_misalignment(sweep):
    gyr, m_body, rng = sweep
    q = Rotation.from_rotvec(np.deg2rad([0.8, -0.5, 1.2]))  # magnetometer axes vs inertial
    m_meas = q.inv().apply(m_body) + 0.2 * rng.standard_normal(m_body.shape)
    fit = calibrate.fit_mag_alignment(gyr, m_meas, RATE)
    got = Rotation.from_matrix(np.asarray(fit.rotation))
    err = np.rad2deg((got * q.inv()).magnitude())
    assert err < 0.05, err
    np.testing.assert_allclose(np.asarray(fit.rotvec_rad), q.as_rotvec(), atol=np.deg2rad(0.05))
    assert float(fit.rms_residual) < float(fit.rms_residual_identity)
    assert fit.n_windows == gyr.shape[0] - 25


def test_aligned_input_gives_identity(sweep):
    gyr, m_body, _ = sweep
    fit = calibrate.fit_mag_alignment(gyr, m_body, RATE)
    assert np.rad2deg(np.linalg.norm(np.asarray(fit.rotvec_rad))) < 0.01


def test_single_axis_turns_leave_it_underdetermined_but_do_not_break():
    """Turning about one axis only cannot fix the rotation about that axis: the fit still
    converges, with the other two components right."""
    n = 2000
    w = np.zeros((n, 3))
    w[:, 2] = 1.5
    rots = Rotation.from_rotvec(np.outer(np.arange(n) / RATE, [0.0, 0.0, 1.5]))
    m_body = rots.inv().apply(FIELD)
    q = Rotation.from_rotvec(np.deg2rad([0.7, -0.4, 0.0]))
    fit = calibrate.fit_mag_alignment(w, q.inv().apply(m_body), RATE)
    np.testing.assert_allclose(np.asarray(fit.rotvec_rad)[:2], q.as_rotvec()[:2], atol=1e-4)


def test_with_alignment_and_apply_mag(sweep):
    gyr, m_body, rng = sweep
    q = Rotation.from_rotvec(np.deg2rad([0.3, 0.9, -0.6]))
    raw = 1.03 * q.inv().apply(m_body) + np.array([4.0, -2.0, 1.0])
    fit = calibrate.fit_magnetometer(raw)
    m_cal = np.asarray(calibrate.apply_mag(fit.calibration, raw))
    al = calibrate.fit_mag_alignment(gyr, m_cal, RATE)
    full = calibrate.with_alignment(fit.calibration, al)
    assert full.alignment is not None
    out = np.asarray(calibrate.apply_mag(full, raw))
    # back in the inertial axes: the body-frame field up to the fitted scale
    scale = np.linalg.norm(out, axis=1).mean() / np.linalg.norm(FIELD)
    np.testing.assert_allclose(out / scale, m_body, atol=0.05)
    # a matrix works as well, and alignments compose
    twice = calibrate.with_alignment(full, np.eye(3))
    np.testing.assert_allclose(np.asarray(twice.alignment), np.asarray(full.alignment))


def test_record_round_trip_keeps_the_alignment(tmp_path, sweep):
    r = Rotation.from_rotvec([0.01, -0.02, 0.015]).as_matrix()
    mag = calibrate.MagCalibration(
        hard_iron=jnp.zeros(3), soft_iron=jnp.eye(3), field_ut=jnp.asarray(50.0), alignment=r
    )
    rec = calibrate.SensorRecord.create("u1", mag=mag)
    path = calibrate.write_record(tmp_path / "u1.toml", rec)
    back = calibrate.read_record(path)
    assert back.mag is not None and back.mag.alignment is not None
    np.testing.assert_allclose(np.asarray(back.mag.alignment), r, atol=1e-12)
    # not a rotation: refused, naming the file and the key
    lines = path.read_text().splitlines()
    i = next(k for k, ln in enumerate(lines) if ln.startswith("alignment"))
    j = next(k for k in range(i, len(lines)) if lines[k].rstrip().endswith("]]") or lines[k] == "]")
    lines[i : j + 1] = ["alignment = [[2.0, 0, 0], [0, 1, 0], [0, 0, 1]]"]
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(ValueError, match=r"u1\.toml.*mag\.alignment.*rotation"):
        calibrate.read_record(path)


def test_jit_vmap_grad(sweep):
    gyr, m_body, _ = sweep
    g, m = jnp.asarray(gyr[:800]), jnp.asarray(m_body[:800])

    def angle_z(theta):
        """The fitted z component for a field turned by ``theta`` about the sensor z axis:
        the fit undoes the turn, so d(rotvec_z)/d(theta) = -1."""
        c, s = jnp.cos(theta), jnp.sin(theta)
        rz = jnp.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        return calibrate.fit_mag_alignment(g, m @ rz.T, RATE).rotvec_rad[2]

    v0 = float(angle_z(0.01)) - float(angle_z(0.0))  # the turn, less the gyro noise's offset
    assert abs(v0 + 0.01) < 1e-5
    d = jax.grad(angle_z)(0.01)
    np.testing.assert_allclose(d, -1.0, atol=1e-3)
    fd = (angle_z(0.01 + 1e-6) - angle_z(0.01 - 1e-6)) / 2e-6
    np.testing.assert_allclose(d, fd, rtol=1e-5)
    # jit of the whole fit, and vmap over two units
    jf = jax.jit(lambda g, m: calibrate.fit_mag_alignment(g, m, RATE).rotvec_rad)
    np.testing.assert_allclose(jf(g, m), calibrate.fit_mag_alignment(g, m, RATE).rotvec_rad)
    rz = Rotation.from_rotvec([0.0, 0.0, 0.02]).as_matrix()
    both = jax.vmap(jf)(jnp.stack([g, g]), jnp.stack([m, m @ rz.T]))
    np.testing.assert_allclose(both[0], jf(g, m), atol=1e-9)
    np.testing.assert_allclose(both[1], jf(g, m @ rz.T), atol=1e-9)


def test_bad_input(sweep):
    gyr, m_body, _ = sweep
    with pytest.raises(ValueError, match=r"gyr must have shape \(T, 3\)"):
        calibrate.fit_mag_alignment(gyr[:, :2], m_body, RATE)
    with pytest.raises(ValueError, match="differ"):
        calibrate.fit_mag_alignment(gyr[:100], m_body[:99], RATE)
    bad = m_body.copy()
    bad[17, 1] = np.nan
    with pytest.raises(ValueError, match="mag sample 17 is not finite"):
        calibrate.fit_mag_alignment(gyr, bad, RATE)
    with pytest.raises(ValueError, match="two windows"):
        calibrate.fit_mag_alignment(gyr[:30], m_body[:30], RATE)
    with pytest.raises(ValueError, match="sampling_rate_hz"):
        calibrate.fit_mag_alignment(gyr, m_body, 0.0)
    with pytest.raises(ValueError, match="must be"):
        calibrate.with_alignment(
            calibrate.MagCalibration(jnp.zeros(3), jnp.eye(3), jnp.asarray(1.0)), np.eye(2)
        )
