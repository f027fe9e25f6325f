"""Ferraris calibration of accelerometer and gyroscope from 6 static poses and 3 rotations.

Ferraris, Grimaldi & Parvis, "Procedure for effortless in-field calibration of three-axis rate
gyros and accelerometers", Sensors and Actuators A 1995, doi:10.1016/0924-4247(95)00929-R.

Sensor model (``u`` readings in the input unit, ``a`` specific force in m/s², ``w`` rate in rad/s,
both in the sensor's orthogonal frame)::

    u_a = K_a R_a a + b_a
    u_w = K_g R_g w + K_ga a + b_g

``K`` are diagonal scale matrices, ``R`` have unit-norm rows (misalignment), ``K_ga`` is the
g-sensitivity. Sections (the section names of the imucal package, which implements the same
procedure): ``x_p`` = the sensor's +x axis points up so the x accelerometer reads +g (in
jaxmocap's specific-force convention); ``x_a`` = +x points down (−g); likewise ``y``, ``z``; and
``x_rot, y_rot, z_rot`` = one rotation by a known angle about that axis (default +2π,
counter-clockwise seen from the axis tip; pass ``-2 * pi`` for clockwise turns).

The solve uses only per-section sums (the integrals of the paper's Eqs. 13-14 are sums of
bias- and g-sensitivity-corrected rates), so the core is a small, jittable, differentiable
function of the labelled samples.
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._conventions import GRAVITY_M_S2
from .._custom_types import Array, ArrayLike, Float, Int
from ._models import AccCalibration, GyrCalibration
from ._still import detect_still, still_segments

__all__ = [
    "FERRARIS_SECTIONS",
    "FerrarisResult",
    "acc_six_pose",
    "ferraris_calibrate",
    "ferraris_from_trial",
    "ferraris_quality",
    "section_labels",
    "six_pose_labels",
]

FERRARIS_SECTIONS: tuple[str, ...] = (
    "x_p",
    "x_a",
    "y_p",
    "y_a",
    "z_p",
    "z_a",
    "x_rot",
    "y_rot",
    "z_rot",
)
"""Section names, in label order (label ``i`` = ``FERRARIS_SECTIONS[i]``; ``-1`` = unused)."""


class FerrarisResult(eqx.Module):
    """The Ferraris parameters (paper notation) and the counts they came from.

    Attributes:
        K_a: ``(3, 3)`` diagonal, input acc unit per m/s².
        R_a: ``(3, 3)`` accelerometer misalignment (unit-norm rows).
        b_a: ``(3,)`` accelerometer bias, input unit.
        K_g: ``(3, 3)`` diagonal, input gyro unit per rad/s.
        R_g: ``(3, 3)`` gyroscope misalignment (unit-norm rows; a row is negated when the turns
            went the other way than ``expected_angle_rad`` says).
        K_ga: ``(3, 3)`` g-sensitivity, input gyro unit per m/s².
        b_g: ``(3,)`` gyroscope bias, input unit (mean over the six static sections).
        n_samples: ``(9,)`` samples per section, in :data:`FERRARIS_SECTIONS` order.
        acc_input_unit, gyr_input_unit: static unit names of the readings.
    """

    K_a: Float[Array, "3 3"]
    R_a: Float[Array, "3 3"]
    b_a: Float[Array, "3"]
    K_g: Float[Array, "3 3"]
    R_g: Float[Array, "3 3"]
    K_ga: Float[Array, "3 3"]
    b_g: Float[Array, "3"]
    n_samples: Int[Array, "9"]
    acc_input_unit: str = eqx.field(static=True, default="m/s^2")
    gyr_input_unit: str = eqx.field(static=True, default="rad/s")

    def acc_calibration(self) -> AccCalibration:
        """The accelerometer model ``a = (K_a R_a)^-1 (u - b_a)``."""
        return AccCalibration(
            bias=self.b_a,
            matrix=jnp.linalg.inv(self.K_a @ self.R_a),
            input_unit=self.acc_input_unit,
        )

    def gyr_calibration(self) -> GyrCalibration:
        """The gyroscope model ``w = (K_g R_g)^-1 (u - b_g - K_ga a)``."""
        return GyrCalibration(
            bias=self.b_g,
            matrix=jnp.linalg.inv(self.K_g @ self.R_g),
            g_sensitivity=self.K_ga,
            input_unit=self.gyr_input_unit,
        )


def section_labels(n_samples: int, sections: Mapping[str, object]) -> np.ndarray:
    """``(T,)`` int32 labels (index into :data:`FERRARIS_SECTIONS`, ``-1`` elsewhere).

    Args:
        n_samples: ``T``.
        sections: name → ``(start, end)`` sample range, end exclusive (a list, tuple, or a
            ``{"start": ..., "end": ...}`` mapping as in imucal's section-list JSON).

    Raises:
        ValueError: unknown name, range outside ``[0, T]``, empty or overlapping sections.
    """
    labels = np.full((int(n_samples),), -1, dtype=np.int32)
    for name, rng in sections.items():
        if name not in FERRARIS_SECTIONS:
            raise ValueError(f"section {name!r}: unknown, expected one of {FERRARIS_SECTIONS}")
        if isinstance(rng, Mapping):
            start, end = rng.get("start"), rng.get("end")
        else:
            start, end = rng  # type: ignore[misc]
        start, end = int(start), int(end)  # type: ignore[arg-type]
        if not 0 <= start < end <= n_samples:
            raise ValueError(
                f"section {name!r}: range ({start}, {end}) is empty or outside [0, {n_samples}]"
            )
        clash = labels[start:end] >= 0
        if np.any(clash):
            other = FERRARIS_SECTIONS[int(labels[start:end][clash][0])]
            raise ValueError(f"section {name!r} overlaps section {other!r}")
        labels[start:end] = FERRARIS_SECTIONS.index(name)
    return labels


def _section_sums(x, onehot):
    return onehot.T @ x  # (9, 3)


@eqx.filter_jit
def _ferraris_core(acc, gyr, labels, sampling_rate_hz, gravity, angle):
    dt = jnp.result_type(acc, gyr)
    acc = acc.astype(dt)
    gyr = gyr.astype(dt)
    onehot = (labels[:, None] == jnp.arange(9)[None, :]).astype(dt)
    n = jnp.sum(onehot, axis=0)
    safe_n = jnp.maximum(n, 1.0)
    sa = _section_sums(acc, onehot)
    sg = _section_sums(gyr, onehot)
    ma = sa / safe_n[:, None]
    mg = sg / safe_n[:, None]
    pos, neg = jnp.array([0, 2, 4]), jnp.array([1, 3, 5])
    # Columns = mean reading with axis j up (p) / down (a): paper Eqs. 19-23.
    u_p, u_n = ma[pos].T, ma[neg].T
    b_a = jnp.diagonal(0.5 * (u_p + u_n))
    u_d = u_p - u_n
    k_a = jnp.sqrt(jnp.sum(u_d * u_d, axis=1)) / (2.0 * gravity)
    r_a = u_d / (2.0 * gravity * k_a[:, None])
    k_a_m = jnp.diag(k_a)
    # Gyro bias: sample-weighted mean over all six static sections (Earth rate neglected).
    b_g = jnp.sum(sg[:6], axis=0) / jnp.maximum(jnp.sum(n[:6]), 1.0)
    # g-sensitivity from the rate offsets with each axis up vs down (paper Eq. 9).
    k_ga = (mg[pos].T - mg[neg].T) / (2.0 * gravity)
    a_mat = jnp.linalg.inv(k_a_m @ r_a)
    # Integrals over the rotations of the corrected rates (Eqs. 13-14), columns x, y, z:
    # sum(u_w - b_g - K_ga A (u_a - b_a)) is linear, so section sums suffice.
    rot = jnp.array([6, 7, 8])
    nr = n[rot]
    acc_cal_sum = (sa[rot] - nr[:, None] * b_a[None, :]) @ a_mat.T
    w_int = (sg[rot] - nr[:, None] * b_g[None, :] - acc_cal_sum @ k_ga.T) / sampling_rate_hz
    mult = w_int.T / angle[None, :]  # Eq. 15: W diag(theta)^-1
    k_g = jnp.sqrt(jnp.sum(mult * mult, axis=1))  # Eq. 12
    r_g = mult / k_g[:, None]
    return b_a, k_a_m, r_a, b_g, k_ga, jnp.diag(k_g), r_g, n.astype(jnp.int32)


def ferraris_calibrate(
    acc: Float[ArrayLike, "time 3"],
    gyr: Float[ArrayLike, "time 3"],
    labels: Int[ArrayLike, " time"],
    sampling_rate_hz: float | Float[Array, ""],
    *,
    gravity_m_s2: float | Float[Array, ""] = GRAVITY_M_S2,
    expected_angle_rad: float | Float[Array, "3"] = 2.0 * math.pi,
    acc_input_unit: str = "m/s^2",
    gyr_input_unit: str = "rad/s",
) -> FerrarisResult:
    """Ferraris accelerometer + gyroscope calibration from one labelled session.

    Args:
        acc: ``(T, 3)`` accelerometer readings, sensor axes, in ``acc_input_unit``.
        gyr: ``(T, 3)`` gyroscope readings, in ``gyr_input_unit``.
        labels: ``(T,)`` int section labels (:func:`section_labels`), ``-1`` = not used.
        sampling_rate_hz: sampling rate (the rotation integrals are sums times
            ``1 / sampling_rate_hz``).
        gravity_m_s2: local gravity magnitude (imucal uses 9.81).
        expected_angle_rad: the turn angle of each rotation (scalar or ``(3,)``), right-handed
            about the +axis; ``-2 pi`` for clockwise turns as in imucal's default of −360°.
        acc_input_unit, gyr_input_unit: recorded in the result and in records.

    Returns:
        :class:`FerrarisResult`; ``.acc_calibration()`` and ``.gyr_calibration()`` give the
        models. Pure and traceable (jit/vmap over sensors sharing ``labels``, grad w.r.t. the
        data). Outside ``jit`` a section with no sample raises ``ValueError`` naming it; under
        ``jit`` check ``n_samples`` (a missing section gives non-finite values).
    """
    acc = jnp.asarray(acc)
    gyr = jnp.asarray(gyr)
    if acc.ndim != 2 or acc.shape[-1] != 3:
        raise ValueError(f"acc: expected shape (T, 3), got {tuple(acc.shape)}")
    if gyr.shape != acc.shape:
        raise ValueError(f"gyr: expected shape {tuple(acc.shape)} like acc, got {tuple(gyr.shape)}")
    labels = jnp.asarray(labels)
    if labels.shape != acc.shape[:1] or not jnp.issubdtype(labels.dtype, jnp.integer):
        raise ValueError(
            f"labels: expected int array of shape ({acc.shape[0]},), got "
            f"{labels.dtype}{tuple(labels.shape)}"
        )
    if not isinstance(labels, jax.core.Tracer):
        counts = np.bincount(np.asarray(labels)[np.asarray(labels) >= 0], minlength=9)
        missing = [FERRARIS_SECTIONS[i] for i in range(9) if counts[i] == 0]
        if missing:
            raise ValueError(f"ferraris_calibrate: sections without samples: {missing}")
    dt = jnp.result_type(acc, gyr)
    angle = jnp.broadcast_to(jnp.asarray(expected_angle_rad, dt), (3,))
    out = _ferraris_core(
        acc, gyr, labels, jnp.asarray(sampling_rate_hz, dt), jnp.asarray(gravity_m_s2, dt), angle
    )
    b_a, k_a, r_a, b_g, k_ga, k_g, r_g, n = out
    return FerrarisResult(
        K_a=k_a,
        R_a=r_a,
        b_a=b_a,
        K_g=k_g,
        R_g=r_g,
        K_ga=k_ga,
        b_g=b_g,
        n_samples=n,
        acc_input_unit=acc_input_unit,
        gyr_input_unit=gyr_input_unit,
    )


def ferraris_from_trial(trial, placement: str | None = None, **kwargs) -> FerrarisResult:
    """:func:`ferraris_calibrate` on a :class:`jaxmocap.Trial` whose sidecar has ``sections``.

    ``trial.meta["sections"]`` maps section names to ``[start, end)`` sample ranges (the imucal
    reader fills it); ``trial.meta["units"]`` (``{"acc": ..., "gyr": ...}``) names the input
    units (default m/s², rad/s). ``placement`` defaults to the only one.
    """
    meta = trial.meta
    if placement is None:
        if len(trial.placements) != 1:
            raise ValueError(
                f"ferraris_from_trial: name the placement, trial has {trial.placements}"
            )
        placement = trial.placements[0]
    if placement not in trial.sensors:
        raise ValueError(f"ferraris_from_trial: no placement {placement!r} in {trial.placements}")
    if "sections" not in meta:
        raise ValueError("ferraris_from_trial: trial sidecar has no 'sections'")
    labels = section_labels(trial.n_samples, meta["sections"])
    units = meta.get("units", {})
    kwargs.setdefault("acc_input_unit", units.get("acc", "m/s^2"))
    kwargs.setdefault("gyr_input_unit", units.get("gyr", "rad/s"))
    s = trial.sensors[placement]
    return ferraris_calibrate(s.acc, s.gyr, labels, trial.sampling_rate_hz, **kwargs)


def ferraris_quality(
    result: FerrarisResult,
    acc,
    gyr,
    labels,
    sampling_rate_hz: float,
    *,
    gravity_m_s2: float = GRAVITY_M_S2,
    expected_angle_rad=2.0 * math.pi,
) -> dict[str, float]:
    """Fit residuals for a record's ``quality`` table (NumPy, outside jit).

    Returns ``gravity_norm_rms_m_s2`` (RMS over the six static sections of ``|a| - g``, per
    sample), ``gravity_norm_raw_rms`` (the same for ``|u_a|`` in input units relative to the
    mean raw norm, as a fraction), ``rotation_angle_error_deg`` (max over the three turns of
    the integrated calibrated rate about its axis minus the expected angle), and
    ``static_rate_rms_rad_s`` (RMS calibrated rate during the statics), and
    ``g_sensitivity_max_abs_over_se``: the largest ``|K_ga|`` element over its standard error
    from the static-section rate noise (white noise assumed; below ~3 the g-sensitivity is not
    resolved by the session and ``gyr.g_sensitivity`` may be set to zero).
    """
    from ._models import apply_acc, apply_gyr

    acc = np.asarray(acc, float)
    gyr = np.asarray(gyr, float)
    labels = np.asarray(labels)
    a = np.asarray(apply_acc(result.acc_calibration(), acc))
    w = np.asarray(apply_gyr(result.gyr_calibration(), gyr, a))
    static = (labels >= 0) & (labels < 6)
    g_err = np.linalg.norm(a[static], axis=1) - gravity_m_s2
    raw_n = np.linalg.norm(acc[static], axis=1)
    angle = np.broadcast_to(np.asarray(expected_angle_rad, float), (3,))
    errs = []
    for i in range(3):
        sel = labels == 6 + i
        errs.append(np.degrees(np.sum(w[sel, i]) / sampling_rate_hz - angle[i]))
    # Is the g-sensitivity resolved by the data? Standard error of K_ga = (mean_p - mean_a)/2g
    # from the rate noise of the static sections (white-noise assumption, so optimistic).
    se = np.zeros((3, 3))
    for j in range(3):
        for lab_i in (2 * j, 2 * j + 1):
            sel = labels == lab_i
            se[:, j] += np.var(gyr[sel], axis=0) / max(int(sel.sum()), 1)
    se = np.sqrt(se) / (2.0 * gravity_m_s2)
    k_ga = np.asarray(result.K_ga)
    return {
        "g_sensitivity_max_abs_over_se": float(np.max(np.abs(k_ga) / np.maximum(se, 1e-300))),
        "gravity_norm_rms_m_s2": float(np.sqrt(np.mean(g_err**2))),
        "gravity_norm_raw_rel_std": float(np.std(raw_n) / np.mean(raw_n)),
        "rotation_angle_error_deg": float(np.max(np.abs(errs))),
        "static_rate_rms_rad_s": float(np.sqrt(np.mean(np.sum(w[static] ** 2, axis=1)))),
    }


def acc_six_pose(
    acc: Float[ArrayLike, "time 3"],
    labels: Int[ArrayLike, " time"],
    *,
    gravity_m_s2: float | Float[Array, ""] = GRAVITY_M_S2,
    input_unit: str = "m/s^2",
) -> AccCalibration:
    """Accelerometer-only fallback: the Ferraris accelerometer part from six static poses.

    Args:
        acc: ``(T, 3)`` readings. labels: ``(T,)`` with labels 0..5 (``x_p .. z_a``; others
            ignored), e.g. from :func:`six_pose_labels`.
        gravity_m_s2: local gravity magnitude.

    Returns:
        :class:`AccCalibration` with ``matrix = (K_a R_a)^-1``, ``bias = b_a``.
    """
    acc = jnp.asarray(acc)
    labels = jnp.asarray(labels)
    lab6 = jnp.where(labels < 6, labels, -1)
    if not isinstance(lab6, jax.core.Tracer):
        counts = np.bincount(np.asarray(lab6)[np.asarray(lab6) >= 0], minlength=6)
        missing = [FERRARIS_SECTIONS[i] for i in range(6) if counts[i] == 0]
        if missing:
            raise ValueError(f"acc_six_pose: poses without samples: {missing}")
    # Reuse the core with fake rotation data: the accelerometer part does not depend on it.
    dt = acc.dtype
    b_a, k_a, r_a, *_ = _ferraris_core(
        acc,
        jnp.zeros_like(acc),
        lab6,
        jnp.asarray(1.0, dt),
        jnp.asarray(gravity_m_s2, dt),
        jnp.ones((3,), dt),
    )
    return AccCalibration(bias=b_a, matrix=jnp.linalg.inv(k_a @ r_a), input_unit=input_unit)


def six_pose_labels(
    gyr,
    acc,
    sampling_rate_hz: float,
    *,
    min_duration_s: float = 2.0,
    **still_kwargs,
) -> np.ndarray:
    """Label the six static poses of a recording automatically (NumPy, outside jit).

    Finds still periods (:func:`detect_still`; thresholds in the readings' units, pass
    ``gyr_std_threshold_rad_s`` / ``acc_std_threshold_m_s2`` for raw counts), takes each
    period's mean specific force, assigns it to the pose whose axis dominates (``x_p`` if +x
    reads most positive, ...), and keeps the longest period per pose.

    Raises:
        ValueError: a pose was never held still for ``min_duration_s``, or the dominant axis
            of a period is ambiguous (tilted more than 30° from every axis).
    """
    still = detect_still(
        jnp.asarray(gyr),
        jnp.asarray(acc),
        sampling_rate_hz,
        min_duration_s=min_duration_s,
        **still_kwargs,
    )
    acc = np.asarray(acc)
    best: dict[int, tuple[int, int]] = {}
    for a, b in still_segments(still):
        m = acc[a:b].mean(axis=0)
        ax = int(np.argmax(np.abs(m)))
        if abs(m[ax]) < np.cos(np.radians(30.0)) * np.linalg.norm(m):
            continue
        pose = 2 * ax + (0 if m[ax] > 0 else 1)
        if pose not in best or (b - a) > best[pose][1] - best[pose][0]:
            best[pose] = (a, b)
    missing = [FERRARIS_SECTIONS[i] for i in range(6) if i not in best]
    if missing:
        raise ValueError(
            f"six_pose_labels: no still period of >= {min_duration_s} s found for poses {missing}"
        )
    return section_labels(len(acc), {FERRARIS_SECTIONS[i]: best[i] for i in range(6)})
