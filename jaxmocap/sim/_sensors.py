"""Error model of a low-cost IMU (MPU6050 accelerometer + gyroscope, HMC5883L magnetometer).

:class:`SensorModel` turns ideal readings (from kinematic playback) into what such a unit would
report. Every effect has its own switch (a static boolean) and its own magnitudes (array
leaves), and every random draw comes from its own stream folded out of one seed, so switching
one effect on or off never changes the draws of another.

Effects applied *before* playback (they change the motion of the unit, so that accelerometer,
gyroscope and magnetometer stay physically consistent):

- ``mount_misalignment``: the true ``sensor_to_segment`` is the nominal one times a random
  rotation (Gaussian rotation vector, ``mount_misalignment_deg`` per axis);
- ``wobble``: soft-tissue vibration after each heel strike, a damped oscillation of the unit
  about a pivot ``wobble_pivot_depth_m`` below the skin, about a fixed random axis per unit
  (soft-tissue vibrations of 10–50 Hz after heel strike: Wakeling & Nigg 2001,
  doi:10.1152/jappl.2001.90.2.412).

Effects applied to the readings at the output rate, in this order:

1. ``scale_misalignment``: ``(I + S) s`` with diagonal scale errors and off-diagonal
   cross-axis sensitivity (MPU6050: sensitivity tolerance ±3 %, cross-axis ±2 %);
2. ``mag_disturbance``: field of magnetic dipoles below the floor (``mag_dipoles`` of them,
   spread over the area the walk covers) added to the magnetometer, in the sensor frame;
3. ``iron``: magnetometer soft iron ``(I + W)`` and hard iron ``h`` (µT);
4. ``bias`` (constant, per unit and axis) and ``bias_drift`` (a random walk, per √s);
5. ``noise``: white noise of standard deviation ``density · √(rate/2)`` for accelerometer and
   gyroscope (MPU6050 datasheet PS-MPU-6000A-00 rev. 3.4: gyroscope rate-noise spectral
   density 0.005 °/s/√Hz, accelerometer 400 µg/√Hz), and ``mag_noise_std_uT`` per sample for
   the magnetometer (HMC5883L datasheet: noise floor 2 mG = 0.2 µT);
6. ``saturation`` at ``±full_scale`` and ``quantisation`` to the LSB of a signed
   ``bits``-bit converter, ``full_scale / 2**(bits - 1)`` (MPU6050: 16 bit, ±8 g and
   ±2000 °/s here; HMC5883L: 12 bit at gain 1090 LSB/G, i.e. ±2048/1090 G = ±187.9 µT).

Presets: :func:`sensor_model` ``("ideal" | "mpu6050" | "noisy")``.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._conventions import GRAVITY_M_S2, PLACEMENTS
from .._rotations import quat_conj, quat_exp, quat_mul, quat_rotate

__all__ = [
    "EFFECTS",
    "SensorModel",
    "sensor_model",
    "apply_sensor_errors",
    "perturb_mounts",
    "wobble_rotations",
    "dipole_field_uT",
    "sample_dipoles",
]

EFFECTS: tuple[str, ...] = (
    "noise",
    "bias",
    "bias_drift",
    "scale_misalignment",
    "quantisation",
    "saturation",
    "iron",
    "mag_disturbance",
    "mount_misalignment",
    "wobble",
)
"""Names of the switchable effects of :class:`SensorModel`."""

_DEG = np.pi / 180.0
_G = GRAVITY_M_S2
# Independent random streams, one per effect (fold_in constants; never reorder).
_STREAM = {name: i for i, name in enumerate(EFFECTS)}
# Segment kind of each placement, for per-kind wobble parameters: pelvis, thigh, shank, foot.
_KIND = np.array([0, 1, 2, 3, 1, 2, 3])


class SensorModel(eqx.Module):
    """Error model of one IMU type; one instance serves all 7 units (independent draws each).

    Switches are static (``True`` = effect on); magnitudes are array leaves (SI units, rad).
    Use :func:`sensor_model` for the presets and :meth:`only` / :meth:`without` to isolate
    effects.
    """

    name: str = eqx.field(static=True, default="custom")
    noise: bool = eqx.field(static=True, default=False)
    bias: bool = eqx.field(static=True, default=False)
    bias_drift: bool = eqx.field(static=True, default=False)
    scale_misalignment: bool = eqx.field(static=True, default=False)
    quantisation: bool = eqx.field(static=True, default=False)
    saturation: bool = eqx.field(static=True, default=False)
    iron: bool = eqx.field(static=True, default=False)
    mag_disturbance: bool = eqx.field(static=True, default=False)
    mount_misalignment: bool = eqx.field(static=True, default=False)
    wobble: bool = eqx.field(static=True, default=False)

    # white noise
    acc_noise_density: float = 400e-6 * _G  # m/s²/√Hz  (400 µg/√Hz)
    gyr_noise_density: float = 0.005 * _DEG  # rad/s/√Hz (0.005 °/s/√Hz)
    mag_noise_std_uT: float = 0.2  # µT per sample (2 mG)
    # constant bias (std per axis) and its random walk (std per √s)
    acc_bias_std: float = 0.015 * _G  # m/s²
    gyr_bias_std: float = 1.0 * _DEG  # rad/s
    acc_bias_rw: float = 2e-4  # m/s²/√s
    gyr_bias_rw: float = 1e-4  # rad/s/√s
    # scale and cross-axis errors (std, dimensionless)
    acc_scale_std: float = 0.01
    gyr_scale_std: float = 0.01
    mag_scale_std: float = 0.01
    cross_axis_std: float = 0.01
    # converter
    acc_full_scale: float = 8.0 * _G  # m/s²
    gyr_full_scale: float = 2000.0 * _DEG  # rad/s
    mag_full_scale_uT: float = 2048.0 / 1090.0 * 100.0
    acc_bits: int = eqx.field(static=True, default=16)
    gyr_bits: int = eqx.field(static=True, default=16)
    mag_bits: int = eqx.field(static=True, default=12)
    # magnetometer iron and environment
    hard_iron_std_uT: float = 5.0
    soft_iron_std: float = 0.02
    mag_dipoles: int = eqx.field(static=True, default=20)
    dipole_moment_Am2: float = 0.5
    dipole_depth_m: float = 0.1
    # mounting and soft tissue (per kind: pelvis, thigh, shank, foot)
    mount_misalignment_deg: float = 5.0
    wobble_amplitude_deg: tuple = (0.3, 1.0, 0.7, 0.3)
    wobble_frequency_hz: tuple = (10.0, 12.0, 15.0, 25.0)
    wobble_damping_ratio: float = 0.3
    wobble_pivot_depth_m: float = 0.03

    def only(self, *effects: str) -> SensorModel:
        """A copy with exactly ``effects`` switched on (magnitudes kept)."""
        _check_effects(effects)
        return dataclasses.replace(self, **{e: (e in effects) for e in EFFECTS})

    def without(self, *effects: str) -> SensorModel:
        """A copy with ``effects`` switched off."""
        _check_effects(effects)
        return dataclasses.replace(self, **{e: False for e in effects})

    def replace(self, **kw) -> SensorModel:
        return dataclasses.replace(self, **kw)

    @property
    def enabled(self) -> tuple[str, ...]:
        return tuple(e for e in EFFECTS if getattr(self, e))

    def describe(self) -> dict:
        """JSON-able description (for the trial sidecar)."""
        out = {"name": self.name, "effects": list(self.enabled)}
        for f in dataclasses.fields(self):
            if f.name in EFFECTS or f.name == "name":
                continue
            v = getattr(self, f.name)
            out[f.name] = np.asarray(v).tolist()
        return out


def _check_effects(effects):
    bad = [e for e in effects if e not in EFFECTS]
    if bad:
        raise ValueError(f"unknown sensor effect(s) {bad}; expected some of {EFFECTS}")


def sensor_model(preset: str = "mpu6050") -> SensorModel:
    """A preset :class:`SensorModel`.

    - ``"ideal"``: no error at all (the playback's exact readings);
    - ``"mpu6050"``: every effect on, magnitudes of an uncalibrated MPU6050 + HMC5883L unit
      (noise densities from the datasheets; bias and scale spreads inside the datasheet
      tolerances; drift, iron, wobble and floor dipoles are typical values, not datasheet
      figures);
    - ``"noisy"``: every effect on with 3× noise, 2× bias, drift, misalignment and wobble,
      and stronger floor dipoles: a pessimistic unit in a steel-reinforced building.
    """
    if preset == "ideal":
        return SensorModel(name="ideal")
    on: dict[str, Any] = {e: True for e in EFFECTS}
    if preset == "mpu6050":
        return SensorModel(name="mpu6050", **on)
    if preset == "noisy":
        base = SensorModel()
        return SensorModel(
            name="noisy",
            **on,
            acc_noise_density=3 * base.acc_noise_density,
            gyr_noise_density=3 * base.gyr_noise_density,
            mag_noise_std_uT=3 * base.mag_noise_std_uT,
            acc_bias_std=2 * base.acc_bias_std,
            gyr_bias_std=2 * base.gyr_bias_std,
            acc_bias_rw=3 * base.acc_bias_rw,
            gyr_bias_rw=3 * base.gyr_bias_rw,
            cross_axis_std=2 * base.cross_axis_std,
            hard_iron_std_uT=2 * base.hard_iron_std_uT,
            dipole_moment_Am2=3 * base.dipole_moment_Am2,
            mount_misalignment_deg=2 * base.mount_misalignment_deg,
            wobble_amplitude_deg=tuple(2 * a for a in base.wobble_amplitude_deg),
        )
    raise ValueError(f"unknown sensor-model preset {preset!r}; expected ideal, mpu6050 or noisy")


def _key(seed_or_key):
    if isinstance(seed_or_key, int | np.integer):
        return jax.random.key(int(seed_or_key))
    return seed_or_key


def _stream(key, effect: str, salt: int = 0):
    return jax.random.fold_in(jax.random.fold_in(key, _STREAM[effect]), salt)


# --------------------------------------------------------------------------------------------
# Before playback: mounting and soft-tissue wobble
# --------------------------------------------------------------------------------------------


def perturb_mounts(model: SensorModel, sensor_to_segment, key) -> jax.Array:
    """True mounting rotations ``(7, 4)``: nominal ``⊗ exp(δ)``, ``δ ~ N(0, σ²)`` per axis.

    Returns the nominal rotations unchanged when ``mount_misalignment`` is off.
    """
    q = jnp.asarray(sensor_to_segment)
    if not model.mount_misalignment:
        return q
    sig = jnp.asarray(model.mount_misalignment_deg, q.dtype) * _DEG
    d = sig * jax.random.normal(_stream(_key(key), "mount_misalignment"), q.shape[:-1] + (3,))
    return quat_mul(q, quat_exp(d.astype(q.dtype)))


def wobble_rotations(model: SensorModel, contact, sampling_rate_hz: float, key) -> jax.Array:
    """Soft-tissue wobble of each unit relative to its mount, ``(T, 7, 4)`` (wxyz).

    A heel strike (a ``0 → 1`` step of ``contact`` of that side) excites, in the thigh, shank
    and foot units of that leg and in the pelvis unit, a damped oscillation
    ``A·r^(n-1)·sin(ω_d·n·h)`` (``r = exp(-ζωh)``) about a fixed random axis per unit (sensor
    frame), with amplitude jittered ±25 % per strike. Implemented exactly as a second-order
    recursive filter of the heel-strike impulse train (``lax.scan``).

    Args:
        contact: ``(T, 2)`` left/right stance (1 = foot on the ground) at ``sampling_rate_hz``.
        sampling_rate_hz: sampling rate of ``contact`` (the playback's internal rate).
    """
    c = jnp.asarray(contact)
    if c.ndim != 2 or c.shape[1] != 2:
        raise ValueError(f"contact: expected shape (T, 2), got {tuple(c.shape)}")
    dtype = jnp.result_type(float)
    t = c.shape[0]
    n = len(PLACEMENTS)
    ident = jnp.zeros((t, n, 4), dtype).at[..., 0].set(1.0)
    if not model.wobble:
        return ident
    c = c.astype(dtype)
    strike = jnp.concatenate([jnp.zeros((1, 2), dtype), jnp.clip(c[1:] - c[:-1], 0.0, 1.0)], 0)
    side = np.array([2, 0, 0, 0, 1, 1, 1])  # 2 = both
    imp = jnp.where(
        jnp.asarray(side == 2)[None, :],
        strike[:, :1] + strike[:, 1:],
        strike[:, np.minimum(side, 1)],
    )  # (T, 7)
    k = _key(key)
    jitter = 1.0 + 0.25 * jax.random.uniform(_stream(k, "wobble", 1), (t, n), dtype, -1.0, 1.0)
    amp = jnp.asarray(model.wobble_amplitude_deg, dtype)[_KIND] * _DEG
    w = 2.0 * jnp.pi * jnp.asarray(model.wobble_frequency_hz, dtype)[_KIND]
    zeta = jnp.asarray(model.wobble_damping_ratio, dtype)
    h = 1.0 / sampling_rate_hz
    wd = w * jnp.sqrt(jnp.clip(1.0 - zeta * zeta, 1e-6, 1.0))
    r = jnp.exp(-zeta * w * h)
    a1 = 2.0 * r * jnp.cos(wd * h)
    a2 = -r * r
    b = amp * jnp.sin(wd * h)
    drive = imp * jitter * b[None, :]

    angle = _resonator(a1, a2, drive)  # (T, 7) rad
    axis = jax.random.normal(_stream(k, "wobble", 0), (n, 3), dtype)
    axis = axis / jnp.linalg.norm(axis, axis=-1, keepdims=True)
    return quat_exp(angle[..., None] * axis[None])


@jax.jit
def _resonator(a1, a2, drive):
    """``y[n] = a1 y[n-1] + a2 y[n-2] + drive[n-1]`` per column (a module-level jit, so that
    repeated simulations reuse one compiled scan)."""

    def step(carry, u):
        y1, y2, u1 = carry
        y = a1 * y1 + a2 * y2 + u1
        return (y, y1, u), y

    z = jnp.zeros(drive.shape[1:], drive.dtype)
    return jax.lax.scan(step, (z, z, z), drive)[1]


# --------------------------------------------------------------------------------------------
# Magnetic environment
# --------------------------------------------------------------------------------------------


def sample_dipoles(model: SensorModel, xy_min, xy_max, key) -> tuple[jax.Array, jax.Array]:
    """``model.mag_dipoles`` floor dipoles over a rectangle: positions ``(K, 3)`` (m, ENU,
    ``z = -dipole_depth_m``) and moments ``(K, 3)`` (A·m², random directions, magnitudes
    uniform in ``[0.5, 1.5] × dipole_moment_Am2``)."""
    k = _stream(_key(key), "mag_disturbance")
    k1, k2, k3 = jax.random.split(k, 3)
    kk = model.mag_dipoles
    lo = jnp.asarray(xy_min, dtype=jnp.result_type(float))
    hi = jnp.asarray(xy_max, dtype=lo.dtype)
    xy = lo[None, :] + (hi - lo)[None, :] * jax.random.uniform(k1, (kk, 2), lo.dtype)
    pos = jnp.concatenate(
        [xy, jnp.full((kk, 1), -jnp.asarray(model.dipole_depth_m, lo.dtype))], axis=-1
    )
    d = jax.random.normal(k2, (kk, 3), lo.dtype)
    d = d / jnp.linalg.norm(d, axis=-1, keepdims=True)
    mag = jnp.asarray(model.dipole_moment_Am2, lo.dtype) * jax.random.uniform(
        k3, (kk, 1), lo.dtype, 0.5, 1.5
    )
    return pos, d * mag


def dipole_field_uT(points_m, dipole_pos_m, dipole_moment_Am2) -> jax.Array:
    """Magnetic flux density (µT, world frame) of point dipoles at ``points_m`` ``(..., 3)``.

    ``B = μ0/(4π) · (3 r̂ (m·r̂) − m) / |r|³`` with ``μ0/(4π) = 1e-7 T·m/A = 0.1 µT·m/A``
    (Jackson, *Classical Electrodynamics*, 3rd ed., Eq. 5.56). Distances are floored at 5 cm.
    """
    p = jnp.asarray(points_m)
    r = p[..., None, :] - jnp.broadcast_to(dipole_pos_m, p.shape[:-1] + dipole_pos_m.shape)
    # (..., K, 3) offsets from every dipole
    d = jnp.maximum(jnp.linalg.norm(r, axis=-1, keepdims=True), 0.05)
    rh = r / d
    m = jnp.broadcast_to(dipole_moment_Am2, r.shape)
    mr = jnp.sum(m * rh, axis=-1, keepdims=True)
    b = 0.1 * (3.0 * rh * mr - m) / (d * d * d)
    return jnp.sum(b, axis=-2)


# --------------------------------------------------------------------------------------------
# After playback: readings
# --------------------------------------------------------------------------------------------


def _adc(x, full_scale, bits: int, saturate: bool, quantise: bool):
    lsb = full_scale / (2.0 ** (bits - 1))
    if quantise:
        counts = jnp.round(x / lsb)
        if saturate:
            counts = jnp.clip(counts, -(2.0 ** (bits - 1)), 2.0 ** (bits - 1) - 1.0)
        return counts * lsb
    if saturate:
        return jnp.clip(x, -full_scale, full_scale)
    return x


def _scale_matrix(key, shape, scale_std, cross_std, dtype):
    k1, k2 = jax.random.split(key)
    diag = scale_std * jax.random.normal(k1, shape + (3,), dtype)
    off = cross_std * jax.random.normal(k2, shape + (3, 3), dtype)
    eye = jnp.broadcast_to(jnp.eye(3, dtype=dtype), shape + (3, 3))
    return eye + off * (1.0 - eye) + diag[..., None] * eye


def apply_sensor_errors(
    model: SensorModel,
    acc,
    gyr,
    mag,
    sampling_rate_hz: float,
    key,
    *,
    q_world_sensor=None,
    imu_pos_m=None,
    dipoles=None,
) -> tuple[jax.Array, jax.Array, jax.Array, dict]:
    """Apply the output-side effects of ``model`` to ideal readings (pure JAX, jit-able).

    Args:
        acc, gyr, mag: ``(T, N, 3)`` ideal readings of ``N`` units (m/s², rad/s, µT; sensor
            frames) at ``sampling_rate_hz``.
        sampling_rate_hz: output sampling rate (Hz).
        key: a ``jax.random`` key or an int seed.
        q_world_sensor: ``(T, N, 4)``, needed for ``mag_disturbance``.
        imu_pos_m: ``(T, N, 3)`` unit positions (world, m), needed for ``mag_disturbance``.
        dipoles: ``(positions (K, 3), moments (K, 3))`` from :func:`sample_dipoles`, needed for
            ``mag_disturbance``.

    Returns:
        ``(acc, gyr, mag, truth)``, the readings in the input dtype and a dict of the realised
        error parameters (``acc_bias (N, 3)``, ``gyr_bias``, ``hard_iron_uT``, ``acc_scale
        (N, 3, 3)``, ``gyr_scale``, ``soft_iron (N, 3, 3)``; identities/zeros when off).
    """
    acc, gyr, mag = (jnp.asarray(x) for x in (acc, gyr, mag))
    for name, x in (("acc", acc), ("gyr", gyr), ("mag", mag)):
        if x.ndim != 3 or x.shape[-1] != 3 or x.shape != acc.shape:
            raise ValueError(f"{name}: expected shape (T, N, 3) like acc, got {tuple(x.shape)}")
    dtype = acc.dtype
    t, n, _ = acc.shape
    k = _key(key)
    eye = jnp.broadcast_to(jnp.eye(3, dtype=dtype), (n, 3, 3))
    zero = jnp.zeros((n, 3), dtype)
    truth = {
        "acc_scale": eye,
        "gyr_scale": eye,
        "soft_iron": eye,
        "acc_bias": zero,
        "gyr_bias": zero,
        "hard_iron_uT": zero,
    }

    def mv(m, x):
        return jnp.einsum("nij,tnj->tni", m, x)

    if model.scale_misalignment:
        ks = _stream(k, "scale_misalignment")
        k1, k2, k3 = jax.random.split(ks, 3)
        truth["acc_scale"] = _scale_matrix(
            k1, (n,), model.acc_scale_std, model.cross_axis_std, dtype
        )
        truth["gyr_scale"] = _scale_matrix(
            k2, (n,), model.gyr_scale_std, model.cross_axis_std, dtype
        )
        mag_scale = _scale_matrix(k3, (n,), model.mag_scale_std, model.cross_axis_std, dtype)
        acc, gyr, mag = mv(truth["acc_scale"], acc), mv(truth["gyr_scale"], gyr), mv(mag_scale, mag)
    if model.mag_disturbance:
        if q_world_sensor is None or imu_pos_m is None or dipoles is None:
            raise ValueError("mag_disturbance needs q_world_sensor, imu_pos_m and dipoles")
        b_world = dipole_field_uT(jnp.asarray(imu_pos_m, dtype), *dipoles)
        mag = mag + quat_rotate(quat_conj(jnp.asarray(q_world_sensor, dtype)), b_world).astype(
            dtype
        )
    if model.iron:
        k1, k2 = jax.random.split(_stream(k, "iron"))
        w = model.soft_iron_std * jax.random.normal(k1, (n, 3, 3), dtype)
        truth["soft_iron"] = eye + 0.5 * (w + jnp.swapaxes(w, -1, -2))  # symmetric
        truth["hard_iron_uT"] = model.hard_iron_std_uT * jax.random.normal(k2, (n, 3), dtype)
        mag = mv(truth["soft_iron"], mag) + truth["hard_iron_uT"][None]
    if model.bias:
        k1, k2 = jax.random.split(_stream(k, "bias"))
        truth["acc_bias"] = model.acc_bias_std * jax.random.normal(k1, (n, 3), dtype)
        truth["gyr_bias"] = model.gyr_bias_std * jax.random.normal(k2, (n, 3), dtype)
        acc = acc + truth["acc_bias"][None]
        gyr = gyr + truth["gyr_bias"][None]
    if model.bias_drift:
        k1, k2 = jax.random.split(_stream(k, "bias_drift"))
        sq = jnp.sqrt(jnp.asarray(1.0 / sampling_rate_hz, dtype))
        acc = acc + jnp.cumsum(model.acc_bias_rw * sq * jax.random.normal(k1, acc.shape, dtype), 0)
        gyr = gyr + jnp.cumsum(model.gyr_bias_rw * sq * jax.random.normal(k2, gyr.shape, dtype), 0)
    if model.noise:
        k1, k2, k3 = jax.random.split(_stream(k, "noise"), 3)
        bw = jnp.sqrt(jnp.asarray(sampling_rate_hz / 2.0, dtype))
        acc = acc + model.acc_noise_density * bw * jax.random.normal(k1, acc.shape, dtype)
        gyr = gyr + model.gyr_noise_density * bw * jax.random.normal(k2, gyr.shape, dtype)
        mag = mag + model.mag_noise_std_uT * jax.random.normal(k3, mag.shape, dtype)
    acc = _adc(acc, model.acc_full_scale, model.acc_bits, model.saturation, model.quantisation)
    gyr = _adc(gyr, model.gyr_full_scale, model.gyr_bits, model.saturation, model.quantisation)
    mag = _adc(mag, model.mag_full_scale_uT, model.mag_bits, model.saturation, model.quantisation)
    return acc.astype(dtype), gyr.astype(dtype), mag.astype(dtype), truth
