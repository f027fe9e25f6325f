"""Sensor-to-segment alignment from a standing pose and walking, and heading ties between segments.

Convention (see :mod:`jaxmocap._conventions`): ``q_world_segment = q_world_sensor ⊗
q_sensor_segment``; segment frames in neutral standing have x forward, y left, z up. The columns
of ``R(q_sensor_segment)`` are the segment's axes written in sensor coordinates.

Method (every step orientation-free or drift-free, so 6-axis filters serve as well as 9-axis):

1. **Standing** (still, given as a mask or found by :func:`detect_still`): the mean specific
   force is each segment's vertical in its sensor (a long average); the mean angular rate is
   each gyroscope's bias, removed before the walking steps. With the default posture every
   segment's z axis is vertical; ``standing_up`` gives another (e.g. knees flexed).
2. **Knees as hinges**: thigh and shank share the knee's flexion axis, which is their y axis.
   It is fitted in both sensor frames from ``|ω_thigh × j_thigh| = |ω_shank × j_shank|``
   (Seel, Raisch & Schauer 2014, Sensors 14(4):6891, doi:10.3390/s140406891) by
   Levenberg–Marquardt (optimistix) with a Cauchy loss (soft-tissue transients), started from
   the principal rotation axis, the eigenvector of ``Σ ω ωᵀ`` (the start, and the foot's axis;
   Müller et al. 2017, IEEE JBHI 21(2), doi:10.1109/JBHI.2016.2639537). The principal axis
   alone is biased by the hip's rotation and adduction (1–4° on simulated walks).
   Sign: in swing all leg segments rotate fast about ``-y`` (thigh and shank swing forward,
   the foot turns from toe-down to toe-up), so ``y`` is chosen with ``E[(ω·y)³] < 0``.
3. **Long axes** (``long_axis="joint_centres"``): the thigh's z runs from the knee centre to
   the hip centre and the shank's from the ankle centre to the knee centre (the ISB long
   axes). The centres are fitted in each sensor frame from the constraint that the point two
   segments share has one acceleration, ``|a₁ + Γ₁ o₁| = |a₂ + Γ₂ o₂|`` (Seel et al. 2014),
   so no standing posture is assumed; z is made orthogonal to the hinge axis. Otherwise z is
   the standing vertical and y is made orthogonal to it.
4. **Pelvis**: x is the walking direction: the horizontal direction of the pelvis'
   acceleration (in the sensor's own horizontal frame, so heading drift does not enter) that is
   coherent with its vertical acceleration at step frequency; the stride frequency is the
   frequency at which the left and right legs' rates are in anti-phase. The sign: the pelvis
   moves forward in the first two strides (its integrated acceleration).

:func:`tie_headings` (6-axis mode, or a magnetometer disturbed): every segment's heading is tied
to the pelvis heading through the chain: the heading of a segment relative to the pelvis varies
within a gait cycle but its mean over cycles stays constant while walking, so its slow change
(a moving average over ``window_s``) is gyroscope drift or magnetic disturbance and is removed.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx

from .._conventions import GRAVITY_M_S2 as _GRAVITY
from .._conventions import PLACEMENTS
from .._custom_types import Array, ArrayLike, Bool, Float
from .._rotations import matrix_to_quat, quat_canonical, quat_mul, quat_normalize
from ._common import quat_rotate_fast, quat_z, safe_atan2, safe_norm, wrap_pi

__all__ = [
    "AlignmentOut",
    "detect_still",
    "align_segments",
    "segment_orientations",
    "heading_of",
    "tie_headings",
]

_PELVIS_HEADINGS = ("coherence", "acceleration", "legs")
_LEGS = ("thigh_l", "shank_l", "foot_l", "thigh_r", "shank_r", "foot_r")


class AlignmentOut(NamedTuple):
    """What :func:`align_segments` returns (placements in the order of ``placements``).

    Attributes:
        q_sensor_segment: ``(N, 4)`` mounting rotations, ``(w, x, y, z)``.
        heading_offset_rad: ``(N,)`` rotation about the world vertical applied to each sensor's
            world at standing so that all segments share the pelvis heading (0 for the pelvis):
            ``q_world_segment = R_z(offset) ⊗ q_world_sensor ⊗ q_sensor_segment``.
        axis_ratio: ``(N,)`` second over first eigenvalue of ``Σ ω ωᵀ`` while walking (legs;
            small = a clear hinge axis) or of the pelvis horizontal acceleration; ``nan`` where
            unused.
        ok: ``(N,)`` bool, the functional axis was well defined (``axis_ratio < 0.5``) and,
            for thighs and shanks, the knee-hinge fit converged.
        hinge_residual_rad_s: ``(N,)`` RMS over walking of ``|ω_thigh × j_thigh| −
            |ω_shank × j_shank|`` at the fitted knee axes (thighs and shanks; ``nan``
            elsewhere): how well the knee behaves as a hinge (soft tissue, noise).
    """

    q_sensor_segment: Float[Array, "N 4"]
    heading_offset_rad: Float[Array, " N"]
    axis_ratio: Float[Array, " N"]
    ok: Bool[Array, " N"]
    hinge_residual_rad_s: Float[Array, " N"] | None = None


def _moving_mean(x: Array, n: int) -> Array:
    """Centered moving mean over ``n`` samples along axis 0 (edges: shorter windows)."""
    c = jnp.cumsum(jnp.concatenate([jnp.zeros_like(x[:1]), x], axis=0), axis=0)
    t = x.shape[0]
    i = jnp.arange(t)
    lo = jnp.clip(i - n // 2, 0, t)
    hi = jnp.clip(i + n - n // 2, 0, t)
    cnt = (hi - lo).astype(x.dtype).reshape((t,) + (1,) * (x.ndim - 1))
    return (c[hi] - c[lo]) / cnt


def detect_still(
    gyr: Float[ArrayLike, "T N 3"],
    acc: Float[ArrayLike, "T N 3"],
    rate_hz: float,
    *,
    window_s: float = 0.5,
    gyr_th_rad_s: float = 0.1,
    acc_th_m_s2: float = 0.4,
) -> Bool[Array, " T"]:
    """Samples where every sensor is still: windowed ``|ω|`` and ``|a - mean a|`` below thresholds.

    Args:
        gyr: ``(T, N, 3)`` rad/s; acc: ``(T, N, 3)`` m/s² (sensor frames, N sensors).
        rate_hz: sampling rate.
        window_s: moving window, s. gyr_th_rad_s, acc_th_m_s2: thresholds on the window RMS.

    Returns:
        ``(T,)`` bool mask.
    """
    gyr = jnp.asarray(gyr)
    acc = jnp.asarray(acc, gyr.dtype)
    if gyr.ndim != 3 or gyr.shape[-1] != 3 or acc.shape != gyr.shape:
        raise ValueError(
            f"detect_still: gyr and acc must be (T, N, 3) alike, got {gyr.shape}, {acc.shape}"
        )
    n = max(int(round(window_s * rate_hz)), 1)
    g2 = _moving_mean(jnp.sum(gyr * gyr, axis=-1), n)
    am = _moving_mean(acc, n)
    a2 = _moving_mean(jnp.sum((acc - am) ** 2, axis=-1), n)
    still = (g2 < gyr_th_rad_s**2) & (a2 < acc_th_m_s2**2)
    return jnp.all(still, axis=1)


def heading_of(q_world_segment: Float[ArrayLike, "... 4"]) -> Float[Array, "..."]:
    """Heading (rad, counter-clockwise from world +x) of a segment's forward (x) axis."""
    q = jnp.asarray(q_world_segment)
    x = quat_rotate_fast(
        q, jnp.broadcast_to(jnp.asarray([1.0, 0.0, 0.0], q.dtype), q.shape[:-1] + (3,))
    )
    return safe_atan2(x[..., 1], x[..., 0])


def _unit(v):
    return v / jnp.linalg.norm(v, axis=-1, keepdims=True)


def _principal(cov):
    w, v = jnp.linalg.eigh(cov)  # ascending
    return v[..., :, -1], w[..., -2] / w[..., -1]


def _frame(x_s, z_s):
    """Right-handed matrix with columns x, y = z × x, z, from z and an approximate x."""
    z = _unit(z_s)
    x = _unit(x_s - jnp.sum(x_s * z, -1, keepdims=True) * z)
    y = jnp.cross(z, x)
    return jnp.stack([x, y, z], axis=-1)


def _triad(u, v):
    """Orthonormal columns (u, v ⊥ u, u × v) from a primary and a secondary direction."""
    u = _unit(u)
    v = _unit(v - jnp.sum(v * u, -1, keepdims=True) * u)
    return jnp.stack([u, v, jnp.cross(u, v)], axis=-1)


def _two_vector(up_s, y_s, up_seg):
    """Rotation (segment → sensor coordinates) that maps ``up_seg`` to ``up_s`` exactly and
    the segment's y axis as close as possible to ``y_s``."""
    ey = jnp.broadcast_to(jnp.asarray([0.0, 1.0, 0.0], up_s.dtype), up_s.shape)
    return _triad(up_s, y_s) @ jnp.swapaxes(_triad(up_seg, ey), -1, -2)


# ---------------------------------------------------------------------------------------------
# hinge joint axes (Seel, Raisch & Schauer 2014)
# ---------------------------------------------------------------------------------------------


def _tangent(j):
    """Orthonormal ``(3, 2)`` basis of the plane orthogonal to the unit vector ``j``."""
    ex = jnp.asarray([1.0, 0.0, 0.0], j.dtype)
    ey = jnp.asarray([0.0, 1.0, 0.0], j.dtype)
    a = jnp.where(jnp.abs(j[0]) < 0.9, ex, ey)
    b1 = _unit(jnp.cross(j, a))
    return jnp.stack([b1, jnp.cross(j, b1)], axis=-1)


def _cauchy(r, c):
    """Residual ``r̃`` with ``r̃² = c² log(1 + (r/c)²)`` (Cauchy loss), smooth through 0.

    ``log1p(u)/u → 1`` as ``u → 0``; the series branch keeps value and gradient finite there
    (double ``where``).
    """
    u = (r / c) ** 2
    small = u < 1e-6
    us = jnp.where(small, 1.0, u)
    f = jnp.where(small, 1.0 - 0.5 * u, jnp.log1p(us) / us)
    return r * jnp.sqrt(f)


def _hinge_residuals(p, args):
    g1, g2, sw, j10, b1, j20, b2, c = args
    j1 = _unit(j10 + b1 @ p[:2])
    j2 = _unit(j20 + b2 @ p[2:])
    n1 = safe_norm(jnp.cross(g1, j1[None]), axis=-1)
    n2 = safe_norm(jnp.cross(g2, j2[None]), axis=-1)
    return sw * _cauchy(n1 - n2, c)


def _hinge_fit(g1, g2, w, j10, j20, c):
    """Axis of a hinge joint in both sensor frames from their angular rates.

    For a hinge the two segments' angular velocities differ only along the joint axis, so the
    norms of their components orthogonal to the axis agree at every sample:
    ``|ω₁ × j₁| = |ω₂ × j₂|`` (Seel, Raisch & Schauer 2014, doi:10.3390/s140406891, Eq. 3),
    whatever the segments' headings. Solved by Levenberg–Marquardt (optimistix) with a Cauchy
    loss of scale ``c`` (rad/s), so that soft-tissue transients after heel strikes weigh
    little, from ``j10``, ``j20`` (e.g. principal rotation axes), each axis varied in its
    tangent plane.

    Returns ``(j1, j2, rms, ok)``: the axes, the RMS of the plain residual ``|ω₁×j₁| − |ω₂×j₂|``
    over the weighted samples (rad/s), and whether the solver converged.
    """
    dtype = g1.dtype
    f64 = dtype == jnp.float64
    b1, b2 = _tangent(j10), _tangent(j20)
    args = (g1, g2, jnp.sqrt(w), j10, b1, j20, b2, c)
    solver = optx.LevenbergMarquardt(rtol=1e-10 if f64 else 1e-5, atol=1e-12 if f64 else 1e-6)
    sol = optx.least_squares(
        _hinge_residuals, solver, jnp.zeros(4, dtype), args, max_steps=64, throw=False
    )
    p = sol.value
    j1 = _unit(j10 + b1 @ p[:2])
    j2 = _unit(j20 + b2 @ p[2:])
    r = safe_norm(jnp.cross(g1, j1[None]), axis=-1) - safe_norm(jnp.cross(g2, j2[None]), axis=-1)
    rms = jnp.sqrt(jnp.sum(w * r * r))
    return j1, j2, rms, sol.result == optx.RESULTS.successful


# ---------------------------------------------------------------------------------------------
# joint centres (Seel, Raisch & Schauer 2014) for the segments' long axes
# ---------------------------------------------------------------------------------------------


def _point_acc(w, dw, o):
    """Acceleration of the point ``o`` (sensor frame, m) of a rigid body relative to its sensor:
    ``ω̇ × o + ω × (ω × o)`` for ``w, dw (T, 3)``."""
    ob = jnp.broadcast_to(o, w.shape)
    return jnp.cross(dw, ob) + jnp.cross(w, jnp.cross(w, ob))


def _centre_residuals(p, args):
    a1, w1, dw1, a2, w2, dw2, sw, c = args
    n1 = safe_norm(a1 + _point_acc(w1, dw1, p[:3]), axis=-1)
    n2 = safe_norm(a2 + _point_acc(w2, dw2, p[3:]), axis=-1)
    return sw * _cauchy(n1 - n2, c)


def _centre_fit(a1, w1, dw1, a2, w2, dw2, w, c):
    """Joint centre in both sensor frames: the point both segments share has one acceleration,
    so ``|a₁ + Γ₁ o₁| = |a₂ + Γ₂ o₂|`` at every sample (``Γ o = ω̇ × o + ω × (ω × o)``; Seel,
    Raisch & Schauer 2014, doi:10.3390/s140406891, Eq. 7, with ``o`` from sensor to joint).
    Levenberg–Marquardt with a Cauchy loss of scale ``c`` (m/s²) from ``o = 0``. Along a hinge
    axis the centre is not observable: the damping keeps that component near its start, and
    only the components orthogonal to the axis are used.

    Returns ``(o1, o2, ok)``, metres.
    """
    dtype = a1.dtype
    f64 = dtype == jnp.float64
    solver = optx.LevenbergMarquardt(rtol=1e-10 if f64 else 1e-5, atol=1e-12 if f64 else 1e-6)
    args = (a1, w1, dw1, a2, w2, dw2, jnp.sqrt(w), c)
    sol = optx.least_squares(
        _centre_residuals, solver, jnp.zeros(6, dtype), args, max_steps=200, throw=False
    )
    return sol.value[:3], sol.value[3:], sol.result == optx.RESULTS.successful


# ---------------------------------------------------------------------------------------------
# pelvis: walking direction
# ---------------------------------------------------------------------------------------------


def _chirp_dft(x, n, inverse=False):
    """Length-``n`` DFT along axis 0 of ``x (T, ...)`` for a traced ``n <= T`` (Bluestein).

    ``X[k] = Σ_{t<n} x[t] exp(∓2πi k t / n)`` for ``k < n`` (``-`` forward, ``+`` for
    ``inverse``, which also divides by ``n``), zero for ``k >= n``; samples ``t >= n`` are
    ignored. So a trial padded at the end to a length bucket has the spectrum of its own
    ``n`` samples, the bins of its unpadded :func:`jnp.fft.fft`, while the transform lengths
    (``T`` and a power of two ``>= 2T - 1``) stay static: one compilation per bucket.
    ``k t = (k² + t² − (k − t)²) / 2`` turns the DFT into a convolution with the chirp
    ``exp(iπ j²/n)`` (Bluestein 1970, doi:10.1109/TAU.1970.1162132), done by FFT. The chirp's
    phase uses ``j² mod 2n``, accumulated exactly in integers (``(j+1)² = j² + 2j + 1``), so
    that its argument stays below ``2π`` for any trial length and dtype.
    """
    t = x.shape[0]
    rdtype = jnp.real(x).dtype
    cdtype = jnp.result_type(rdtype, jnp.complex64)
    n = jnp.asarray(n, jnp.int32)
    m2 = 2 * n
    j = jnp.arange(t, dtype=jnp.int32)
    inc = jnp.mod(2 * j - 1, m2).at[0].set(0)  # j² − (j−1)² mod 2n
    r = jax.lax.associative_scan(lambda a, b: jnp.mod(a + b, m2), inc)  # j² mod 2n
    sign = 1.0 if inverse else -1.0
    phase = sign * jnp.pi * r.astype(rdtype) / n.astype(rdtype)
    w = (jnp.cos(phase) + 1j * jnp.sin(phase)).astype(cdtype)  # exp(∓iπ j²/n)
    valid = (j < n).reshape((t,) + (1,) * (x.ndim - 1))
    bshape = (t,) + (1,) * (x.ndim - 1)
    a = jnp.where(valid, x.astype(cdtype) * w.reshape(bshape), 0.0)
    size = 1 << int(2 * t - 2).bit_length()  # static power of two >= 2T - 1
    b = (
        jnp.zeros((size,), cdtype)
        .at[:t]
        .set(jnp.conj(w))
        .at[size - t + 1 :]
        .set(jnp.conj(w[1:][::-1]))
    )
    conv = jnp.fft.ifft(
        jnp.fft.fft(a, n=size, axis=0) * jnp.fft.fft(b).reshape((size,) + (1,) * (x.ndim - 1)),
        axis=0,
    )[:t]
    out = jnp.where(valid, conv * w.reshape(bshape), 0.0)
    return out / n.astype(rdtype) if inverse else out


def _stride_frequency(rates, w, lr, n_valid=None):
    """Stride frequency in cycles per sample (rate-free) from the legs' angular rates about
    their medio-lateral axes, ``rates (T, N)``, over the walking samples (weights ``w``).
    ``n_valid`` (traced int, or ``None`` for all ``T``): the trial's samples are the first
    ``n_valid``; the spectrum is theirs (:func:`_chirp_dft`), so padding changes nothing.

    With left and right segments of one kind (static ``lr = ((i_left, i_right), ...)``) it is
    the most negative bin of the real cross-spectrum of left and right: the legs alternate, so
    at the stride frequency (and its odd harmonics) they are in anti-phase, while at its even
    harmonics — the step frequency, which in shank and foot rates may carry more power — they
    are in phase. Without pairs: the peak of the summed power spectrum. The bin is refined by
    parabolic interpolation.
    """
    x = (rates - jnp.sum(w[:, None] * rates, 0)[None] / jnp.sum(w)) * w[:, None]
    t = x.shape[0]
    if n_valid is None:
        spec = jnp.fft.rfft(x, axis=0)
        t_half = t // 2
    else:
        t = n_valid
        t_half = n_valid // 2
        spec = _chirp_dft(x, n_valid)[: x.shape[0] // 2 + 1]
    if lr:
        il = np.array([p[0] for p in lr])
        ir = np.array([p[1] for p in lr])
        score = -jnp.sum(jnp.real(spec[:, il] * jnp.conj(spec[:, ir])), axis=1)
    else:
        score = jnp.sum(jnp.abs(spec) ** 2, axis=1)
    score = score.at[0].set(-jnp.inf)
    if n_valid is not None:  # the bins of an n-sample real spectrum: 0 .. n // 2
        score = jnp.where(jnp.arange(score.shape[0]) <= t_half, score, -jnp.inf)
    k = jnp.argmax(score)
    # parabolic interpolation of the peak between its neighbours (sub-bin resolution)
    pm, p0, pp = score[jnp.maximum(k - 1, 1)], score[k], score[jnp.minimum(k + 1, t_half)]
    den = pm - 2.0 * p0 + pp
    ok = jnp.isfinite(den) & (den != 0)
    shift = jnp.where(ok, 0.5 * (pm - pp) / jnp.where(ok, den, 1.0), 0.0)
    return (k + jnp.clip(shift, -0.5, 0.5)) / t


def _forward_sign(q_p, acc_p, w, sw, f_stride, axis_w, n_valid=None):
    """``±1``: the sign that makes the horizontal world axis ``axis_w (2,)`` point the way the
    pelvis moves in the first two strides of walking (it starts from rest; its velocity, the
    integral of its acceleration from the first walking sample, is forward). The horizontal
    acceleration the filter reports while standing (``sw``: normalised standing weights) is
    zero in truth and is removed first (a tilt error of a degree gives 0.17 m/s²). Two strides
    keep the drift of the integral small; the count is in strides, so no sampling rate is
    needed. ``n_valid``: the trial's samples are the first ``n_valid`` (``None``: all).
    """
    dtype = acc_p.dtype
    a_w = quat_rotate_fast(q_p, acc_p)[:, :2]
    a_w = a_w - jnp.einsum("t,ti->i", sw, a_w)[None]
    idx = jnp.arange(acc_p.shape[0])
    first = jnp.argmax(w > 0)
    m = (idx >= first) & (idx < first + 2.0 / f_stride)
    if n_valid is not None:  # two strides may reach past the trial's end: not into padding
        m = m & (idx < n_valid)
    m = m.astype(dtype)
    v = jnp.cumsum(a_w * m[:, None], axis=0)
    return jnp.where(jnp.sum(m * (v @ axis_w)) < 0, -1.0, 1.0).astype(dtype)


def _step_band(x, w, f_step, lo=0.7, hi=1.3, n_valid=None):
    """In-phase and quadrature parts of ``x (T,)`` (weighted, mean-free) in a Hann band
    ``[lo, hi]·f_step`` (cycles per sample), by FFT: the step-frequency component of the
    vertical acceleration, without the stride-frequency sway, the gait start and stop, or
    soft-tissue vibration (10–50 Hz, Wakeling & Nigg 2001, doi:10.1152/jappl.2001.90.2.412).
    ``n_valid`` (traced int, or ``None`` for all ``T``): the transforms are those of the first
    ``n_valid`` samples (:func:`_chirp_dft`: the circular filter has the trial's own period);
    both outputs are zero after them.
    """
    xm = (x - jnp.sum(w * x) / jnp.sum(w)) * w
    t = x.shape[0]
    if n_valid is None:
        f = jnp.fft.fftfreq(t).astype(x.dtype)
        fft, ifft = jnp.fft.fft, jnp.fft.ifft
    else:
        j = jnp.arange(t)
        nv = jnp.asarray(n_valid)
        # numpy's fftfreq(n): j/n up to (n-1)//2, then (j-n)/n; bins past n unused
        jj = jnp.where(j <= (nv - 1) // 2, j, j - nv)
        f = jnp.where(j < nv, jj / nv, 0.0).astype(x.dtype)

        def fft(v):
            return _chirp_dft(v, nv)

        def ifft(v):
            return _chirp_dft(v, nv, inverse=True)

    r = jnp.abs(f) / f_step
    band = jnp.where(
        (r > lo) & (r < hi), 0.5 - 0.5 * jnp.cos(2 * jnp.pi * (r - lo) / (hi - lo)), 0.0
    )
    spec = fft(xm) * band
    in_phase = jnp.real(ifft(spec)).astype(x.dtype)
    quad = jnp.real(ifft(spec * (-1j * jnp.sign(f)))).astype(x.dtype)
    return in_phase, quad


def _walking_direction(q_p, acc_p, z_s, w, f_step, n_valid=None):
    """Forward axis (line, sign undetermined) of the pelvis, in its sensor frame.

    The pelvis' horizontal acceleration, written per sample in the sensor's own horizontal
    frame (so that heading drift of a 6-axis filter does not enter), has an antero-posterior
    part coherent with the vertical acceleration at step frequency (the body rises and falls
    once per step and slows down and speeds up with it) and a medio-lateral part at stride
    frequency (sway toward each stance foot), which is not. The forward axis is the principal
    left singular vector of the cross-covariance of the horizontal acceleration with the
    step-frequency vertical acceleration and its quadrature, so it does not depend on the phase
    between the two.

    Returns ``(x_s (3,), ratio)``: ratio = second over first singular value (small = clear).
    ``n_valid``: the trial's samples are the first ``n_valid`` (``None``: all).
    """
    dtype = acc_p.dtype
    g = jnp.asarray([0.0, 0.0, _GRAVITY], dtype)
    a_w = quat_rotate_fast(q_p, acc_p) - g[None]
    # a horizontal reference axis fixed in the sensor: the sensor axis most orthogonal to z
    k = jnp.argmin(jnp.abs(z_s))
    u_s = _unit(jnp.eye(3, dtype=dtype)[k] - z_s[k] * z_s)
    v_s = jnp.cross(z_s, u_s)
    u_w = quat_rotate_fast(q_p, jnp.broadcast_to(u_s, acc_p.shape))
    psi = safe_atan2(u_w[:, 1], u_w[:, 0])
    c, s = jnp.cos(psi), jnp.sin(psi)
    a_rel = jnp.stack([c * a_w[:, 0] + s * a_w[:, 1], -s * a_w[:, 0] + c * a_w[:, 1]], -1)
    a_rel = a_rel - jnp.sum(w[:, None] * a_rel, 0)[None] / jnp.sum(w)
    b_in, b_q = _step_band(a_w[:, 2], w, f_step, n_valid=n_valid)
    cross = jnp.einsum("t,ti,tj->ij", w, a_rel, jnp.stack([b_in, b_q], -1))
    uu, sv, _ = jnp.linalg.svd(cross)
    d = uu[:, 0]
    return d[0] * u_s + d[1] * v_s, sv[1] / sv[0]


@functools.partial(
    jax.jit, static_argnames=("pelvis_idx", "pairs", "options", "joints", "long_axes", "lr_pairs")
)
def _align(
    q_ws,
    acc,
    gyr,
    stand_w,
    walk_w,
    is_leg,
    up_seg,
    q_ref,
    hinge_scale,
    centre_scale,
    dt,
    n_valid=None,
    *,
    pelvis_idx,
    pairs,
    options,
    joints=(),
    long_axes=(),
    lr_pairs=(),
):
    """Core of :func:`align_segments` (masks as weights; shapes (T, N, ...)).

    ``pairs``: static ``((i_thigh, i_shank), ...)`` knee pairs fitted as hinges; ``options``:
    static ``(pelvis_heading, remove_gyro_bias)``; ``joints``: static ``((i_proximal,
    i_distal), ...)`` whose centres are fitted; ``long_axes``: static ``((i_segment, k_top,
    k_bottom), ...)``: the segment's z runs from the centre of ``joints[k_bottom]`` (where it
    is proximal) to that of ``joints[k_top]`` (where it is distal). ``n_valid``: traced int,
    the trial's samples are the first ``n_valid`` of ``T`` (padding has zero weight in the
    masks; the spectra and the angular accelerations' last sample are those of the trial);
    ``None``: all ``T``.
    """
    pelvis_heading, remove_bias = options
    dtype = acc.dtype
    sw = stand_w / jnp.sum(stand_w)
    ww = walk_w / jnp.sum(walk_w)
    if remove_bias:
        # still standing: the gyroscopes read their bias (long average, weighted by stillness)
        gyr = gyr - jnp.einsum("t,tni->ni", sw, gyr)[None]
    # 1. z from standing: long average of the specific force
    z_s = _unit(jnp.einsum("t,tni->ni", sw, acc))  # (N, 3)
    # 2. y from the principal rotation axis while walking (start, and the foot's axis)
    cov = jnp.einsum("t,tni,tnj->nij", ww, gyr, gyr)
    y_pca, ratio_g = _principal(cov)
    y_s = y_pca
    n = acc.shape[1]
    hinge_rms = jnp.full((n,), jnp.nan, dtype)
    hinge_ok = jnp.ones((n,), bool)
    # knees: hinge axes common to thigh and shank (Seel et al. 2014) refine both y axes
    if pairs:
        # one solver vmapped over the knees (compiles once)
        i1 = np.array([p[0] for p in pairs])
        i2 = np.array([p[1] for p in pairs])
        j1, j2, rms, ok = jax.vmap(_hinge_fit, in_axes=(1, 1, None, 0, 0, None))(
            gyr[:, i1], gyr[:, i2], ww, y_pca[i1], y_pca[i2], hinge_scale
        )
        y_s = y_s.at[i1].set(j1).at[i2].set(j2)
        hinge_rms = hinge_rms.at[i1].set(rms).at[i2].set(rms)
        hinge_ok = hinge_ok.at[i1].set(ok).at[i2].set(ok)
    # sign: in swing all leg segments turn fast about -y (y points left)
    proj = jnp.einsum("tni,ni->tn", gyr, y_s)
    skew = jnp.einsum("t,tn->n", ww, proj**3)
    y_s = jnp.where((skew > 0)[:, None], -y_s, y_s)
    proj = jnp.where((skew > 0)[None], -proj, proj)
    r_leg = _two_vector(z_s, y_s, up_seg)  # (N, 3, 3)
    jc_ok = jnp.ones((n,), bool)
    if long_axes:
        # long axes through the joint centres: y (hinge) kept, z from the centres made ⊥ y
        dw = jnp.gradient(gyr, axis=0) / dt
        if n_valid is not None:  # the trial's last sample: one-sided, as without padding
            last = (gyr[n_valid - 1] - gyr[n_valid - 2]) / dt
            at_end = (jnp.arange(gyr.shape[0]) == n_valid - 1)[:, None, None]
            dw = jnp.where(at_end, last[None], dw)
        i1 = np.array([j[0] for j in joints])
        i2 = np.array([j[1] for j in joints])
        o1, o2, c_ok = jax.vmap(_centre_fit, in_axes=(1, 1, 1, 1, 1, 1, None, None))(
            acc[:, i1], gyr[:, i1], dw[:, i1], acc[:, i2], gyr[:, i2], dw[:, i2], ww, centre_scale
        )
        for i, k_top, k_bot in long_axes:
            v = o2[k_top] - o1[k_bot]
            r_i = _triad(y_s[i], v)  # columns y, z, y × z = x
            r_leg = r_leg.at[i].set(jnp.stack([r_i[:, 2], r_i[:, 0], r_i[:, 1]], axis=-1))
            jc_ok = jc_ok.at[i].set(c_ok[k_top] & c_ok[k_bot])
    q_stand = quat_normalize(jnp.einsum("t,tnq->nq", sw, q_ws))
    # 3. pelvis forward axis from walking
    qp = q_ws[:, pelvis_idx]
    if pelvis_heading == "coherence":
        # spectra and the start-from-rest integral need contiguous samples: the span from
        # the first to the last walking sample (a mask from a rate threshold has holes at
        # each reversal of the legs; the direction is taken in the sensor's own horizontal
        # frame, so turns inside the span do not matter)
        on = walk_w > 0
        span = (
            jax.lax.cummax(on.astype(jnp.int32), axis=0)
            * jax.lax.cummax(on[::-1].astype(jnp.int32), axis=0)[::-1]
        ).astype(dtype)
        f_stride = _stride_frequency(
            jnp.where(is_leg[None], proj, 0.0), span, lr_pairs, n_valid=n_valid
        )
        x_ps, ratio_p = _walking_direction(
            qp, acc[:, pelvis_idx], z_s[pelvis_idx], span, 2.0 * f_stride, n_valid=n_valid
        )
        x_pw = quat_rotate_fast(q_stand[pelvis_idx], x_ps)
        ap = _unit(x_pw[:2])
        ap = ap * _forward_sign(qp, acc[:, pelvis_idx], span, sw, f_stride, ap, n_valid)
    else:
        # principal horizontal direction of its world acceleration
        a_w = quat_rotate_fast(qp, acc[:, pelvis_idx])
        a_h = a_w[:, :2] - jnp.einsum("t,ti->i", ww, a_w[:, :2])[None]
        cov_p = jnp.einsum("t,ti,tj->ij", ww, a_h, a_h)
        ap, ratio_p = _principal(cov_p)
    # its sign: the legs' forward axes in a world whose heading all sensors share (9-axis),
    # carried into the pelvis' world through the pelvis' own two orientations at standing
    q_ref_stand = quat_normalize(jnp.einsum("t,tnq->nq", sw, q_ref))
    x_ref = quat_rotate_fast(q_ref_stand, r_leg[..., 0])
    d_heading = heading_of(q_stand[pelvis_idx]) - heading_of(q_ref_stand[pelvis_idx])
    x_ref = quat_rotate_fast(jnp.broadcast_to(quat_z(d_heading), q_ref_stand.shape), x_ref)
    legs_fwd = jnp.sum(jnp.where(is_leg[:, None], _unit(x_ref[:, :2]), 0.0), axis=0)
    if pelvis_heading != "coherence":
        ap = jnp.where(jnp.dot(ap, legs_fwd) < 0, -ap, ap)
    if pelvis_heading == "legs":
        ap = _unit(legs_fwd)
    x_pw = jnp.concatenate([ap, jnp.zeros(1, dtype)])
    x_ps = quat_rotate_fast(q_stand[pelvis_idx] * jnp.asarray([1.0, -1.0, -1.0, -1.0], dtype), x_pw)
    up_p = up_seg[pelvis_idx]
    r_pel = _frame(x_ps, z_s[pelvis_idx]) @ _frame(jnp.asarray([1.0, 0.0, 0.0], dtype), up_p).T
    r = jnp.where(is_leg[:, None, None], r_leg, r_pel[None])
    q_ss = quat_canonical(matrix_to_quat(r))
    # heading offsets: each segment's heading at standing made equal to the pelvis'
    q_seg = quat_mul(q_stand, q_ss)
    h = heading_of(q_seg)
    offset = wrap_pi(h[pelvis_idx] - h)
    ratio = jnp.where(is_leg, ratio_g, ratio_p)
    return q_ss, offset, ratio, hinge_rms, hinge_ok & jc_ok


def align_segments(
    q_world_sensor: Float[ArrayLike, "T N 4"],
    acc: Float[ArrayLike, "T N 3"],
    gyr: Float[ArrayLike, "T N 3"],
    standing: Bool[ArrayLike, " T"],
    walking: Bool[ArrayLike, " T"],
    placements: tuple[str, ...] = PLACEMENTS,
    *,
    standing_up: Float[ArrayLike, "N 3"] | None = None,
    pelvis_heading: str = "coherence",
    q_heading_reference: Float[ArrayLike, "T N 4"] | None = None,
    knee_hinge: bool = True,
    hinge_loss_scale_rad_s: float = 0.5,
    remove_gyro_bias: bool = True,
    long_axis: str = "auto",
    rate_hz: float | None = None,
    centre_loss_scale_m_s2: float = 0.5,
    valid: Bool[ArrayLike, " T"] | None = None,
) -> AlignmentOut:
    """Sensor-to-segment rotations from a standing period and a walking period.

    Args:
        q_world_sensor: ``(T, N, 4)`` each sensor's orientation from a filter or the smoother
            (any heading per sensor; only used for the pelvis' walking direction and the
            heading offsets).
        acc: ``(T, N, 3)`` specific force, m/s², sensor frames.
        gyr: ``(T, N, 3)`` rad/s, sensor frames (bias-corrected if possible).
        standing: ``(T,)`` bool, still upright standing (e.g. from :func:`detect_still`).
        walking: ``(T,)`` bool, walking (at least a few strides).
        placements: names of the N sensors; must include ``"pelvis"`` and at least one leg
            segment.
        standing_up: ``(N, 3)`` the world vertical in each segment's frame during the standing
            period, for a calibration posture that is not neutral (e.g. knees slightly
            flexed: ``(sin θ, 0, cos θ)`` for a forward pitch θ of the segment's z axis);
            default ``(0, 0, 1)`` for all (every segment upright).
        pelvis_heading: ``"coherence"`` (default: the horizontal direction of the pelvis'
            acceleration coherent with its vertical acceleration at step frequency, signed by
            its velocity in the first two strides; see the module docstring),
            ``"acceleration"`` (the former default: principal horizontal direction of the
            pelvis' world acceleration, signed by the legs in ``q_heading_reference``; biased
            by gait start and sway) or ``"legs"`` (the mean forward axis of the leg segments in
            the world; needs the sensors' headings to agree, i.e. 9-axis).
        q_heading_reference: ``(T, N, 4)`` orientations whose headings agree across sensors
            (a 9-axis filter), used only by ``pelvis_heading="acceleration"`` (its 180° sign)
            and ``"legs"``; default ``q_world_sensor``.
        knee_hinge: fit the knee axis as a hinge common to thigh and shank (default; else the
            principal rotation axis of each segment, the former behaviour).
        hinge_loss_scale_rad_s: scale of the Cauchy loss of the hinge fit, rad/s (residuals
            well above it, such as soft-tissue transients, are down-weighted).
        remove_gyro_bias: subtract each gyroscope's mean over the standing period (its bias)
            before the walking steps (default).
        long_axis: ``"joint_centres"`` (thigh and shank z through the fitted hip, knee and ankle
            centres; needs ``rate_hz``, the pelvis for the hip and the feet for the ankles;
            no standing posture is assumed for those segments), ``"standing"`` (z is the
            standing vertical, through ``standing_up``) or ``"auto"`` (default: joint centres
            when ``rate_hz`` is given and ``standing_up`` is not, else standing).
        rate_hz: sampling rate, Hz (for the angular accelerations of the joint-centre fit).
        centre_loss_scale_m_s2: scale of the Cauchy loss of the joint-centre fit, m/s².
        valid: ``(T,)`` bool, ``True`` on the trial's samples, which must come first (a trial
            padded at the end to a length bucket); ``standing`` and ``walking`` are taken
            only there, and the spectra (stride frequency, step band) and angular
            accelerations are those of the trial's own samples, so the result equals the
            unpadded trial's (to rounding) while every trial of a bucket shares one
            compilation. ``None`` (default): every sample is the trial's.
    Returns:
        :class:`AlignmentOut`. Raises ``ValueError`` if there is no standing sample, fewer than
        1 s of walking-like rotation (no hinge axis: "standing only"), or bad shapes.
    """
    q = jnp.asarray(q_world_sensor)
    acc = jnp.asarray(acc, q.dtype)
    gyr = jnp.asarray(gyr, q.dtype)
    t, n = acc.shape[:2]
    if q.shape != (t, n, 4) or gyr.shape != (t, n, 3) or acc.shape != (t, n, 3):
        raise ValueError(
            f"align_segments: expected q (T, N, 4), acc and gyr (T, N, 3); got {q.shape}, "
            f"{acc.shape}, {gyr.shape}"
        )
    if len(placements) != n:
        raise ValueError(f"align_segments: {len(placements)} placements for {n} sensors")
    if "pelvis" not in placements or not any(p in _LEGS for p in placements):
        raise ValueError("align_segments: needs 'pelvis' and at least one leg placement")
    unknown = [p for p in placements if p not in PLACEMENTS]
    if unknown:
        raise ValueError(f"align_segments: unknown placements {unknown}")
    standing = np.asarray(standing, bool)
    walking = np.asarray(walking, bool)
    if standing.shape != (t,) or walking.shape != (t,):
        raise ValueError(f"align_segments: standing and walking must be ({t},) masks")
    n_valid = None
    if valid is not None:
        valid = np.asarray(valid, bool)
        n_valid = int(valid.sum())
        if valid.shape != (t,) or not valid[:n_valid].all():
            raise ValueError(
                f"align_segments: valid must be a ({t},) mask True on a leading run of samples "
                "(the trial before its end padding)"
            )
        if n_valid < 2:
            raise ValueError(f"align_segments: {n_valid} valid samples; needs at least 2")
        standing = standing & valid
        walking = walking & valid
    if not standing.any():
        raise ValueError("align_segments: no standing sample (standing mask is empty)")
    if not walking.any():
        raise ValueError("align_segments: no walking sample (walking mask is empty)")
    is_leg = np.array([p in _LEGS for p in placements])
    # a walk turns every leg segment well over 30 °/s RMS about its hinge axis
    g = np.asarray(gyr)[walking][:, is_leg]
    rms = np.sqrt(np.mean(np.sum(g * g, axis=-1), axis=0))
    if (rms < np.deg2rad(30.0)).any():
        bad = [p for p, r in zip(np.array(placements)[is_leg], rms) if r < np.deg2rad(30.0)]
        raise ValueError(
            "align_segments: no walking in the walking period (angular rate RMS below 30 °/s "
            f"for {bad}); the medio-lateral axes cannot be found from standing alone"
        )
    dtype = acc.dtype
    if pelvis_heading not in _PELVIS_HEADINGS:
        raise ValueError(
            f"align_segments: pelvis_heading must be one of {_PELVIS_HEADINGS}, got "
            f"{pelvis_heading!r}"
        )
    if not (np.isfinite(hinge_loss_scale_rad_s) and hinge_loss_scale_rad_s > 0):
        raise ValueError(
            f"align_segments: hinge_loss_scale_rad_s must be > 0, got {hinge_loss_scale_rad_s}"
        )
    if standing_up is None:
        up = jnp.zeros((n, 3), dtype).at[:, 2].set(1.0)
    else:
        up = jnp.asarray(standing_up, dtype)
        if up.shape != (n, 3) or not np.all(np.isfinite(np.asarray(up))):
            raise ValueError(f"align_segments: standing_up must be finite ({n}, 3)")
    pairs = ()
    if knee_hinge:
        pairs = tuple(
            (placements.index(f"thigh_{s}"), placements.index(f"shank_{s}"))
            for s in "lr"
            if f"thigh_{s}" in placements and f"shank_{s}" in placements
        )
    joints: tuple[tuple[int, int], ...] = ()
    long_axes: tuple[tuple[int, int, int], ...] = ()
    if long_axis not in ("auto", "standing", "joint_centres"):
        raise ValueError(
            "align_segments: long_axis must be 'auto', 'standing' or 'joint_centres', got "
            f"{long_axis!r}"
        )
    if long_axis == "auto":
        long_axis = "joint_centres" if rate_hz is not None and standing_up is None else "standing"
    if long_axis == "joint_centres":
        if rate_hz is None or not (np.isfinite(rate_hz) and rate_hz > 0):
            raise ValueError(
                f"align_segments: long_axis='joint_centres' needs rate_hz > 0, got {rate_hz!r}"
            )
        if not (np.isfinite(centre_loss_scale_m_s2) and centre_loss_scale_m_s2 > 0):
            raise ValueError(
                f"align_segments: centre_loss_scale_m_s2 must be > 0, got {centre_loss_scale_m_s2}"
            )
        chain = {"hip": ("pelvis", "thigh"), "knee": ("thigh", "shank"), "ankle": ("shank", "foot")}
        jl: list[tuple[int, int]] = []
        la: list[tuple[int, int, int]] = []

        def joint(name, s):
            a, b = chain[name]
            a = a if a == "pelvis" else f"{a}_{s}"
            b = f"{b}_{s}"
            if a not in placements or b not in placements:
                return None
            key = (placements.index(a), placements.index(b))
            if key not in jl:
                jl.append(key)
            return jl.index(key)

        for s in "lr":
            for seg, top, bot in (("thigh", "hip", "knee"), ("shank", "knee", "ankle")):
                if f"{seg}_{s}" not in placements:
                    continue
                k_top, k_bot = joint(top, s), joint(bot, s)
                if k_top is not None and k_bot is not None:
                    la.append((placements.index(f"{seg}_{s}"), k_top, k_bot))
        joints, long_axes = tuple(jl), tuple(la)
    q_ss, offset, ratio, hinge_rms, hinge_ok = _align(
        q,
        acc,
        gyr,
        jnp.asarray(standing, dtype),
        jnp.asarray(walking, dtype),
        jnp.asarray(is_leg),
        up,
        q if q_heading_reference is None else jnp.asarray(q_heading_reference, dtype),
        jnp.asarray(hinge_loss_scale_rad_s, dtype),
        jnp.asarray(centre_loss_scale_m_s2, dtype),
        jnp.asarray(1.0 / (rate_hz or 1.0), dtype),
        None if n_valid is None else jnp.asarray(n_valid, jnp.int32),
        pelvis_idx=placements.index("pelvis"),
        pairs=pairs,
        options=(pelvis_heading, bool(remove_gyro_bias)),
        joints=joints,
        long_axes=long_axes,
        lr_pairs=tuple(
            (placements.index(f"{k}_l"), placements.index(f"{k}_r"))
            for k in ("thigh", "shank", "foot")
            if f"{k}_l" in placements and f"{k}_r" in placements
        ),
    )
    return AlignmentOut(q_ss, offset, ratio, (ratio < 0.5) & hinge_ok, hinge_rms)


def segment_orientations(
    q_world_sensor: Float[ArrayLike, "T N 4"],
    alignment: AlignmentOut,
    *,
    common_heading: bool = True,
) -> Float[Array, "T N 4"]:
    """``q_world_segment = R_z(offset) ⊗ q_world_sensor ⊗ q_sensor_segment`` for all sensors.

    ``common_heading=False`` keeps each sensor's own world heading (trust the magnetometers).
    """
    q = jnp.asarray(q_world_sensor)
    off = (
        alignment.heading_offset_rad
        if common_heading
        else jnp.zeros_like(alignment.heading_offset_rad)
    )
    qz = quat_z(off.astype(q.dtype))[None]
    return quat_canonical(
        quat_mul(quat_mul(jnp.broadcast_to(qz, q.shape), q), alignment.q_sensor_segment[None])
    )


def tie_headings(
    q_world_segment: Float[ArrayLike, "T N 4"],
    walking: Bool[ArrayLike, " T"],
    rate_hz: float,
    *,
    pelvis_index: int = 0,
    window_s: float = 4.0,
) -> tuple[Float[Array, "T N 4"], Float[Array, "T N"]]:
    """Remove slow heading drift of every segment relative to the pelvis (the kinematic chain).

    While walking, the heading of segment ``i`` relative to the pelvis, ``ψ_i(t)``, oscillates
    within each gait cycle about a constant mean (toe-out, hip rotation); the change of its
    moving mean (``window_s``, a few strides) since the start of walking is taken as drift and
    removed: ``ψ_i ← ψ_i − (MA[ψ_i](t) − MA[ψ_i](t_0))``, ``t_0`` half a window into walking
    (so that gait initiation is not the reference). Outside walking the last correction
    is held (before the first walking sample: none).

    Args:
        q_world_segment: ``(T, N, 4)`` segment orientations with a common heading at standing
            (e.g. from :func:`segment_orientations`).
        walking: ``(T,)`` bool walking mask.
        rate_hz: sampling rate, Hz.
        pelvis_index: index of the pelvis in N.
        window_s: moving-mean window, s (several strides).

    Returns:
        ``(q_world_segment_tied (T, N, 4), correction_rad (T, N))``.
    """
    q = jnp.asarray(q_world_segment)
    walking = np.asarray(walking, bool)
    if q.ndim != 3 or q.shape[-1] != 4 or walking.shape != q.shape[:1]:
        raise ValueError(f"tie_headings: expected q (T, N, 4) and walking (T,); got {q.shape}")
    if not walking.any():
        raise ValueError("tie_headings: walking mask is empty")
    n = max(int(round(window_s * rate_hz)), 1)
    return _tie(q, jnp.asarray(walking), pelvis_index, n)


def _tie(q, walking, pelvis_index, n):
    h = heading_of(q)  # (T, N)
    rel = wrap_pi(h - h[:, pelvis_index : pelvis_index + 1])
    # unwrap over time so that the moving mean does not average across ±π
    rel = jnp.asarray(np.unwrap(np.asarray(rel), axis=0))
    w = walking.astype(q.dtype)[:, None]
    # moving mean over walking samples only
    num = _moving_mean(rel * w, n)
    den = _moving_mean(jnp.broadcast_to(w, rel.shape), n)
    ma = num / jnp.maximum(den, 1e-12)
    # reference: the first full window inside walking (the gait-initiation steps at the very
    # start are not representative of the walking mean)
    w_np = np.asarray(walking)
    first = int(np.argmax(w_np))
    first = int(np.nonzero(w_np)[0][min(n // 2, int(w_np.sum()) - 1)])
    # hold the last walking value outside walking; none before walking starts
    idx = jnp.arange(q.shape[0])
    last_walk = jax.lax.cummax(jnp.where(walking, idx, -1), axis=0)
    held = jnp.where((last_walk >= 0)[:, None], ma[jnp.maximum(last_walk, 0)], ma[first][None])
    corr = held - ma[first][None]
    corr = corr.at[:, pelvis_index].set(0.0)
    qz = quat_z(-corr)
    return quat_canonical(quat_mul(qz, q)), corr
