"""The pelvis' walking direction in its sensor frame: the stride frequency (left and right legs
in anti-phase), the horizontal acceleration coherent with the vertical at step frequency, and
its sign; spectra are n-point DFTs by a Bluestein chirp-z of static length (bucket padding)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from .._conventions import GRAVITY_M_S2 as _GRAVITY
from ._common import quat_rotate_fast, safe_atan2, unit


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
    u_s = unit(jnp.eye(3, dtype=dtype)[k] - z_s[k] * z_s)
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
