"""Offline orientation smoother: whole-trial nonlinear least squares through optimistix.

A causal filter (by default the VQF-class :class:`~jaxmocap.orientation.VqfConfig`) gives an
initial ``q_world_sensor``; the smoother then estimates, from the whole trial at once,

- the orientation at *knots* every ``knot_every`` samples, as world-frame rotation-vector
  corrections ``d_k`` of the filter output: ``q_k = exp(d_k) ⊗ q_filter(t_k)``;
- one constant gyroscope bias ``b`` (rad/s, sensor frame).

Between knots the orientation is the bias-corrected gyroscope integrated from knot ``k``, with the
interval's disagreement with knot ``k+1`` spread linearly (so every sample is a smooth function
of the two knots around it and of ``b``):
``q(t_k + i) = q_k ⊗ exp((i/K)·ε_k) ⊗ F_k(i)``, ``F_k(i) = Π exp((ω - b)·dt)``,
``ε_k = log(q_k* ⊗ q_{k+1} ⊗ F_k(K)*)``.

Residuals per knot interval (six numbers, so the Jacobian is block-bidiagonal in the knots plus a
dense bias column):

- gyroscope: ``log(F_k(K)* ⊗ q_k* ⊗ q_{k+1}) / (σ_gyr·√(K·dt))`` (angle random walk);
- accelerometer: the horizontal part of the interval mean of the specific force rotated into the
  world, over its norm, ``/ σ_acc`` — motion acceleration averages out over the interval and
  along the gyroscope chain; Cauchy weights (iteratively reweighted) reject intervals of strong
  acceleration;
- magnetometer (heading only): the angle between the horizontal part of the interval mean of the
  world field and north, ``/ σ_mag``, gated per sample by the filter's disturbance flag and by the
  field norm's deviation from the trial median, with Cauchy weights for what the gate misses.

plus a weak prior ``d_k / σ_prior`` (fixes the heading gauge in 6-axis use) and ``b / σ_bias``.
Each reweighting round is one ``optx.least_squares`` with Gauss–Newton and
:class:`BlockBandedNormal`, a lineax solver that reads the Jacobian with 9 probing JVPs (knots
coloured even/odd) and solves the block-tridiagonal normal equations with a bordered block Thomas
recursion: O(T) memory and time, where a dense Jacobian of a BROAD trial (55 000 samples) would
not fit.

References: the preintegration of gyroscope increments between knots follows C. Forster et al.,
"On-Manifold Preintegration for Real-Time Visual-Inertial Odometry", IEEE T-RO 33(1), 2017,
doi:10.1109/TRO.2016.2597321; the filter it starts from is Laidig & Seel 2023,
doi:10.1016/j.inffus.2022.10.014.
"""

from __future__ import annotations

import dataclasses
from typing import Any, NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import lineax as lx
import numpy as np
import optimistix as optx
from jax import lax

from .._custom_types import Array, ArrayLike, Float
from .._rotations import quat_canonical, quat_conj, quat_exp, quat_log, quat_mul, quat_normalize
from ._common import quat_rotate_fast, safe_atan2, safe_norm
from ._run import _check_inputs, run
from ._vqf import VqfConfig

__all__ = ["SmootherConfig", "SmootherOut", "smooth", "BlockBandedNormal"]

_DEG = np.pi / 180.0


def _f(default):
    return eqx.field(default=default, converter=jnp.asarray)


class SmootherConfig(eqx.Module):
    """Weights and choices of :func:`smooth` (weights are traced leaves; differentiable).

    Attributes:
        sigma_gyr: rad/√s, angle random walk of the gyroscope model (includes bias drift, so
            larger than the datasheet density).
        gyr_scale_sigma: relative gyroscope scale uncertainty (adds ``σ·|Δθ|`` per interval).
        sigma_acc: m/s/√s, velocity random walk of the specific-force integration (noise,
            accelerometer bias and scale errors).
        sigma_pos: m/√s, position random walk (the trapezoidal position update's model error).
        sigma_mag: rad, heading noise of one interval's mean horizontal field.
        sigma_prior: rad, prior spread of the knot corrections around the filter output.
        sigma_vel_prior: m/s, prior spread of the velocity around 0 (bounded motion).
        sigma_pos_prior: m, prior spread of the position around the start (bounded motion: a
            hand-held sensor or a segment in a lab; make it large for long walks).
        sigma_bias: rad/s, prior spread of the gyroscope bias around the filter's estimate.
        cauchy_acc, cauchy_mag: Cauchy scale, in units of the residual's sigma.
        mag_norm_gate: relative deviation of ``|m|`` from the trial median at which the
            magnetometer weight has fallen to ``e^{-1}``.
        knot_every: static, samples per knot interval ``K``.
        irls_rounds: static, reweighting rounds (each one ``optx.least_squares``).
        max_steps: static, Gauss–Newton steps per round.
        use_mag: static, use the magnetometer (9-axis) or not (6-axis, heading from the filter).
        gate_with_filter: static, also drop samples the filter flags as magnetically
            disturbed (VQF flags everything until it has accepted a field reference, which a
            short recording may never reach: then only the norm gate is used).
        filter: the causal filter config used for the initial estimate.
    """

    sigma_gyr: Float[Array, ""] = _f(0.3 * _DEG)
    gyr_scale_sigma: Float[Array, ""] = _f(0.001)
    sigma_acc: Float[Array, ""] = _f(0.1)
    sigma_pos: Float[Array, ""] = _f(0.01)
    sigma_mag: Float[Array, ""] = _f(160.0 * _DEG)
    sigma_prior: Float[Array, ""] = _f(30.0 * _DEG)
    sigma_vel_prior: Float[Array, ""] = _f(1.0)
    sigma_pos_prior: Float[Array, ""] = _f(2.0)
    sigma_bias: Float[Array, ""] = _f(0.5 * _DEG)
    cauchy_acc: Float[Array, ""] = _f(3.0)
    cauchy_mag: Float[Array, ""] = _f(2.0)
    mag_norm_gate: Float[Array, ""] = _f(0.05)
    knot_every: int = eqx.field(static=True, default=20)
    irls_rounds: int = eqx.field(static=True, default=3)
    max_steps: int = eqx.field(static=True, default=8)
    use_mag: bool = eqx.field(static=True, default=True)
    gate_with_filter: bool = eqx.field(static=True, default=False)
    filter: Any = VqfConfig()


class SmootherOut(NamedTuple):
    """What :func:`smooth` returns.

    Attributes:
        q_world_sensor: ``(T, 4)`` smoothed orientation, ENU world, ``(w, x, y, z)``, ``w >= 0``.
        bias_rad_s: ``(3,)`` estimated constant gyroscope bias (sensor frame; subtract it).
        result: ``optx.RESULTS`` of the last reweighting round (``successful`` or why not).
        q_filter: ``(T, 4)`` the causal filter's output the smoother started from.
        steps: ``()`` Gauss–Newton steps of the last round.
    """

    q_world_sensor: Float[Array, "T 4"]
    bias_rad_s: Float[Array, "3"]
    result: Any
    q_filter: Float[Array, "T 4"]
    steps: Array


# ---------------------------------------------------------------------------------------------
# the structured linear solver
# ---------------------------------------------------------------------------------------------


class BlockBandedNormal(lx.AbstractLinearSolver):
    """Least-squares solver for the smoother's Jacobian structure (not a general solver).

    The unknowns are ``{"x": (M+1, n), "b": (3,)}`` (``n`` numbers per knot, a 3-vector bias);
    the residuals ``{"k": (M, p), "x": (M+1, n), "b": (3,)}``, where row block ``k`` depends on
    knots ``k``, ``k+1`` and ``b`` only, ``"x"`` rows on their own entry only (a diagonal
    prior) and ``"b"`` rows on ``b`` only. ``init`` recovers the nonzero blocks with ``2n + 3``
    JVPs in one ``vmap`` (``n`` components × knots of even/odd index, and the 3 bias
    directions); ``compute`` solves the normal equations ``JᵀJ x = Jᵀv``, block tridiagonal
    with a 3-column border, by a block Thomas recursion (``lax.scan``) and an ``3×3`` Schur
    complement: O(M n³) time, O(M n²) memory.
    """

    def init(self, operator, options):
        del options
        y = operator.in_structure()
        n_knots, nb = y["x"].shape
        dtype = y["x"].dtype
        idx = jnp.arange(n_knots)
        col = jnp.stack([(idx % 2 == c).astype(dtype) for c in (0, 1)])  # (2, n_knots)
        eye = jnp.eye(nb, dtype=dtype)
        px = (col[:, None, :, None] * eye[None, :, None, :]).reshape(2 * nb, n_knots, nb)
        probe_x = jnp.concatenate([px, jnp.zeros((3, n_knots, nb), dtype)], axis=0)
        probe_b = jnp.concatenate([jnp.zeros((2 * nb, 3), dtype), jnp.eye(3, dtype=dtype)], 0)
        outs = jax.vmap(operator.mv)({"x": probe_x, "b": probe_b})
        rk = outs["k"]  # (2nb + 3, M, p)
        even = (jnp.arange(n_knots - 1) % 2 == 0)[:, None, None]
        r0 = jnp.moveaxis(rk[:nb], 0, -1)  # colour 0: (M, p, nb)
        r1 = jnp.moveaxis(rk[nb : 2 * nb], 0, -1)
        # A_k = dr_k/dx_k, B_k = dr_k/dx_{k+1}: colour c holds A_k where k%2==c, else B_k
        a = jnp.where(even, r0, r1)
        bb = jnp.where(even, r1, r0)
        cmat = jnp.moveaxis(rk[2 * nb :], 0, -1)  # (M, p, 3)
        rx = outs["x"]  # (2nb + 3, n_knots, nb)
        comp = jnp.arange(nb)
        dx0 = rx[comp, :, comp].T  # (n_knots, nb) colour 0 values
        dx1 = rx[nb + comp, :, comp].T
        dd = jnp.where((idx % 2 == 0)[:, None], dx0, dx1)
        pb = outs["b"][2 * nb :].T  # (3, 3): column j = d r_b / d b_j
        return a, bb, cmat, dd, pb

    def compute(self, state, vector, options):
        del options
        a, bb, cmat, dd, pb = state
        v = vector["k"]  # (M, p)
        vd = vector["x"]
        vb = vector["b"]
        n, nb = dd.shape
        dtype = dd.dtype
        ata = jnp.einsum("kpi,kpj->kij", a, a)
        btb = jnp.einsum("kpi,kpj->kij", bb, bb)
        diag = jnp.zeros((n, nb, nb), dtype).at[:-1].add(ata).at[1:].add(btb)
        diag = diag + jax.vmap(jnp.diag)(dd * dd)
        off = jnp.einsum("kpi,kpj->kij", a, bb)  # (M, nb, nb) block (k, k+1)
        g = jnp.zeros((n, nb, 3), dtype)
        g = g.at[:-1].add(jnp.einsum("kpi,kpj->kij", a, cmat))
        g = g.at[1:].add(jnp.einsum("kpi,kpj->kij", bb, cmat))
        hbb = jnp.einsum("kpi,kpj->ij", cmat, cmat) + pb.T @ pb
        rd = jnp.zeros((n, nb), dtype)
        rd = rd.at[:-1].add(jnp.einsum("kpi,kp->ki", a, v))
        rd = rd.at[1:].add(jnp.einsum("kpi,kp->ki", bb, v))
        rd = rd + dd * vd
        rb = jnp.einsum("kpi,kp->i", cmat, v) + pb.T @ vb
        rhs = jnp.concatenate([rd[:, :, None], g], axis=-1)  # (n, nb, 4)
        zero = jnp.zeros((1, nb, nb), dtype)
        upper = jnp.concatenate([off, zero], axis=0)  # block (k, k+1)
        lower = jnp.swapaxes(jnp.concatenate([zero, off], axis=0), -1, -2)  # block (k, k-1)

        def fwd(carry, x):
            c_prev, y_prev = carry
            dk, uk, lk, rk = x
            dprime = dk - lk @ c_prev
            ck = jnp.linalg.solve(dprime, uk)
            yk = jnp.linalg.solve(dprime, rk - lk @ y_prev)
            return (ck, yk), (ck, yk)

        init = (jnp.zeros((nb, nb), dtype), jnp.zeros((nb, 4), dtype))
        _, (cs, ys) = lax.scan(fwd, init, (diag, upper, lower, rhs))

        def bwd(x_next, x):
            ck, yk = x
            xk = yk - ck @ x_next
            return xk, xk

        _, xs = lax.scan(bwd, jnp.zeros((nb, 4), dtype), (cs, ys), reverse=True)
        td = xs[:, :, 0]
        tg = xs[:, :, 1:]
        schur = hbb - jnp.einsum("kia,kib->ab", g, tg)
        xb = jnp.linalg.solve(schur, rb - jnp.einsum("kia,ki->a", g, td))
        xd = td - jnp.einsum("kia,a->ki", tg, xb)
        ok = jnp.all(jnp.isfinite(xd)) & jnp.all(jnp.isfinite(xb))
        result = lx.RESULTS.where(ok, lx.RESULTS.successful, lx.RESULTS.singular)
        return {"x": xd, "b": xb}, result, {}

    def transpose(self, state, options):
        raise NotImplementedError("BlockBandedNormal is only used inside the smoother's solve")

    def conj(self, state, options):
        return state, options

    def assume_full_rank(self):
        return True

    def allow_dependent_columns(self, operator):
        return False

    def allow_dependent_rows(self, operator):
        return True


# ---------------------------------------------------------------------------------------------
# the model
# ---------------------------------------------------------------------------------------------


class _Data(NamedTuple):
    acc: Array  # (M, K, 3) samples k*K .. k*K+K-1 (orientation q(t_k + i))
    gyr: Array  # (M, K, 3) rate moving sample k*K+i to k*K+i+1
    mag: Array  # (M, K, 3)
    dt: Array  # (M, K)
    w: Array  # (M, K) 1 for real samples, 0 for padding
    wmag: Array  # (M, K) magnetometer gate
    q0: Array  # (M+1, 4) filter output at the knots
    b0: Array  # (3,) filter bias
    g: Array  # () gravity, m/s² (median |acc| of the trial)


def _preintegrate(gyr, dt, b):
    """``F_k(i)`` for ``i = 0..K``: ``(M, K+1, 4)``."""
    inc = quat_exp((gyr - b[None, None]) * dt[..., None])  # (M, K, 4)

    def body(f, x):
        f = quat_mul(f, x)
        return f, f

    one = jnp.zeros(inc.shape[:1] + (4,), inc.dtype).at[:, 0].set(1.0)
    _, fs = lax.scan(body, one, jnp.swapaxes(inc, 0, 1))
    fs = jnp.swapaxes(fs, 0, 1)
    return jnp.concatenate([one[:, None], fs], axis=1)


def _samples(y, data: _Data):
    """Knot quaternions, per-sample quaternions ``(M, K, 4)`` and the gyro residual angle."""
    b = data.b0 + y["b"]
    qk = quat_normalize(quat_mul(quat_exp(y["x"][:, :3]), data.q0))  # (M+1, 4)
    f = _preintegrate(data.gyr, data.dt, b)  # (M, K+1, 4)
    fk = f[:, -1]
    rel = quat_mul(quat_conj(qk[:-1]), qk[1:])  # q_k* q_{k+1}
    eps = quat_log(quat_mul(rel, quat_conj(fk)))  # (M, 3) in knot-k frame
    k = data.gyr.shape[1]
    alpha = (jnp.arange(k, dtype=eps.dtype) / k)[None, :, None]
    corr = quat_exp(alpha * eps[:, None, :])  # (M, K, 4)
    qs = quat_mul(quat_mul(jnp.broadcast_to(qk[:-1, None], corr.shape), corr), f[:, :-1])
    gyr_res = quat_log(quat_mul(quat_conj(fk), rel))
    return qs, gyr_res


def _residuals(y, args):
    cfg, data, wacc, wm = args
    qs, gyr_res = _samples(y, data)
    k = data.gyr.shape[1]
    dtype = data.dt.dtype
    dt_k = jnp.sum(data.dt, axis=1)  # (M,)
    angle = safe_norm(jnp.sum(data.gyr * data.dt[..., None], axis=1))
    sg = jnp.sqrt(cfg.sigma_gyr**2 * dt_k + (cfg.gyr_scale_sigma * angle) ** 2)
    r_g = gyr_res / sg[:, None]
    # velocity and position chains: the specific force rotated into the world minus gravity
    # integrates to the velocity change of the interval
    v = y["x"][:, 3:6]
    p = y["x"][:, 6:9]
    f_w = quat_rotate_fast(qs, data.acc)  # (M, K, 3)
    ez = jnp.zeros(3, dtype).at[2].set(1.0)
    dv = jnp.sum((f_w - (data.g * ez)[None, None]) * (data.w * data.dt)[..., None], axis=1)
    sv = cfg.sigma_acc * jnp.sqrt(dt_k)
    r_v = (v[1:] - v[:-1] - dv) * (jnp.sqrt(wacc) / sv)[:, None]
    r_p = (p[1:] - p[:-1] - 0.5 * (v[1:] + v[:-1]) * dt_k[:, None]) / (
        cfg.sigma_pos * jnp.sqrt(dt_k)
    )[:, None]
    parts = [r_g, r_v, r_p]
    if cfg.use_mag:
        m_w = quat_rotate_fast(qs, data.mag)
        wmk = data.wmag * data.w
        msum = jnp.sum(wmk, axis=1)
        mbar = jnp.sum(m_w * wmk[..., None], axis=1) / jnp.maximum(msum, 1e-12)[:, None]
        ang = safe_atan2(mbar[:, 0], mbar[:, 1])  # 0 when the field points north
        gate = jnp.clip(msum / k, 0.0, 1.0)
        r_m = ang * jnp.sqrt(gate * wm) / cfg.sigma_mag
        parts.append(r_m[:, None])
    prior = jnp.concatenate(
        [
            jnp.broadcast_to(cfg.sigma_prior, (3,)),
            jnp.broadcast_to(cfg.sigma_vel_prior, (3,)),
            jnp.broadcast_to(cfg.sigma_pos_prior, (3,)),
        ]
    ).astype(dtype)
    return {
        "k": jnp.concatenate(parts, axis=-1),
        "x": y["x"] / prior[None],
        "b": y["b"] / cfg.sigma_bias,
    }


def _cauchy_weight(r, c):
    # IRLS weight of the Cauchy loss rho(r) = c²/2 log(1 + r²/c²): w = 1 / (1 + r²/c²)
    return 1.0 / (1.0 + (r / c) ** 2)


@eqx.filter_jit
def _solve(cfg: SmootherConfig, data: _Data):
    m = data.gyr.shape[0]
    dtype = data.q0.dtype
    y = {"x": jnp.zeros((m + 1, 9), dtype), "b": jnp.zeros(3, dtype)}
    wacc = jnp.ones(m, dtype)
    wm = jnp.ones(m, dtype)
    solver = optx.GaussNewton(
        rtol=1e-6, atol=1e-8, linear_solver=BlockBandedNormal(), norm=optx.max_norm
    )

    def round_(carry, _):
        y, wacc, wm = carry
        sol = optx.least_squares(
            _residuals,
            solver,
            y,
            args=(cfg, data, wacc, wm),
            max_steps=cfg.max_steps,
            throw=False,
        )
        y = sol.value
        # reweight from the unweighted residuals at the new estimate
        r = _residuals(y, (cfg, data, jnp.ones_like(wacc), jnp.ones_like(wm)))["k"]
        wacc = lax.stop_gradient(_cauchy_weight(safe_norm(r[:, 3:6]), cfg.cauchy_acc))
        if cfg.use_mag:
            wm = lax.stop_gradient(_cauchy_weight(r[:, 9], cfg.cauchy_mag))
        return (y, wacc, wm), (sol.result, sol.stats["num_steps"])

    (y, _, _), (codes, nsteps) = lax.scan(round_, (y, wacc, wm), None, length=cfg.irls_rounds)
    result = jax.tree.map(lambda x: x[-1], codes)
    steps = nsteps[-1]
    qs, _ = _samples(y, data)
    q_last = quat_normalize(quat_mul(quat_exp(y["x"][-1:, :3]), data.q0[-1:]))
    q = jnp.concatenate([qs.reshape(-1, 4), q_last], axis=0)
    return quat_canonical(quat_normalize(q)), data.b0 + y["b"], result, steps


def smooth(
    config: SmootherConfig,
    acc: Float[ArrayLike, "T 3"],
    gyr: Float[ArrayLike, "T 3"],
    mag: Float[ArrayLike, "T 3"] | None = None,
    dt: float | Float[ArrayLike, " T"] = 0.01,
    *,
    pad_to: int | None = None,
) -> SmootherOut:
    """Smooth one sensor's orientation over a whole trial (non-causal).

    Args:
        config: a :class:`SmootherConfig`.
        acc: ``(T, 3)`` specific force, m/s², sensor frame.
        gyr: ``(T, 3)`` angular rate, rad/s, sensor frame.
        mag: ``(T, 3)`` magnetic field (any unit), sensor frame; required when
            ``config.use_mag``; ignored otherwise.
        dt: sample interval in s, a scalar or ``(T,)``.
        pad_to: pad the trial (last sample repeated, zero weight) to this many samples before
            the filter and the solve, so that trials of different lengths share one
            compilation (compiling the solve takes about a minute on 2 CPU cores).

    Returns:
        A :class:`SmootherOut`; ``q_world_sensor`` in the ENU world (north = the horizontal
        field direction), dtype of the inputs. ``result`` is ``optx.RESULTS`` (a result code,
        never an exception inside jit). Raises ``ValueError`` for bad shapes, non-finite samples,
        ``dt <= 0`` or fewer than two knot intervals of samples.
    """
    if config.use_mag and mag is None:
        raise ValueError("smooth: config.use_mag=True needs mag samples (or use_mag=False)")
    if not config.use_mag:
        mag = None
    acc, gyr, mag, dt = _check_inputs(acc, gyr, mag, dt, batch=False)
    if getattr(config.filter, "use_mag", False) != config.use_mag:
        config = eqx.tree_at(
            lambda c: c.filter, config, _with_use_mag(config.filter, config.use_mag)
        )
    k = int(config.knot_every)
    t = acc.shape[0]
    if k < 2:
        raise ValueError(f"SmootherConfig.knot_every: must be >= 2, got {k}")
    if t < 2 * k + 1:
        raise ValueError(f"smooth: needs at least {2 * k + 1} samples (2 knot intervals), got {t}")
    length = t if pad_to is None else int(pad_to)
    if length < t:
        raise ValueError(f"smooth: pad_to={pad_to} is shorter than the trial ({t} samples)")

    def extend(x):
        return None if x is None else jnp.concatenate([x, jnp.repeat(x[-1:], length - t, 0)], 0)

    acc_p, gyr_p, mag_p, dt_p = extend(acc), extend(gyr), extend(mag), extend(dt)
    assert acc_p is not None and gyr_p is not None and dt_p is not None
    # causal filter: padding at the end never changes the earlier outputs
    out = run(config.filter, acc_p, gyr_p, mag_p, dt_p, outputs="all")
    data = _prepare(config, acc_p, gyr_p, mag_p, dt_p, out, jnp.asarray(t))
    q, b, result, steps = _solve(config, data)
    return SmootherOut(q[:t], b, result, out.q_world_sensor[:t], steps)


def _with_use_mag(filt, use_mag):
    try:
        return dataclasses.replace(filt, use_mag=use_mag)
    except Exception as e:  # static field of an unknown filter type
        raise ValueError(f"smooth: cannot set use_mag={use_mag} on {type(filt).__name__}") from e


@eqx.filter_jit
def _prepare(config, acc, gyr, mag, dt, out, n_valid) -> _Data:
    """Knot-interval blocks of the (already padded, length ``L``) trial; ``n_valid`` real
    samples (traced, so that trials padded to one length share one compilation)."""
    k = int(config.knot_every)
    length = acc.shape[0]
    m = -(-(length - 1) // k)  # intervals so that M*K >= L-1
    n = m * k + 1
    pad = n - length
    dtype = acc.dtype

    def extend(x):
        return jnp.concatenate([x, jnp.repeat(x[-1:], pad, axis=0)], axis=0)

    idx = jnp.arange(n)
    valid = idx < n_valid
    w = valid.astype(dtype)
    acc_e = extend(acc)
    dt_e = extend(dt)
    # the rate of sample s+1 moves sample s to s+1
    gyr_next = jnp.concatenate([extend(gyr)[1:], jnp.zeros((1, 3), dtype)], axis=0)
    dt_next = jnp.concatenate([dt_e[1:], dt_e[-1:]], axis=0)
    vb = (jnp.arange(length) >= n_valid // 2) & (jnp.arange(length) < n_valid)
    b0 = jnp.sum(jnp.where(vb[:, None], out.bias_rad_s, 0.0), axis=0) / jnp.sum(vb)
    # padding: a rate equal to the bias, so that (gyr - b) keeps the padded tail (nearly) still
    gyr_next = jnp.where((idx >= n_valid - 1)[:, None], b0[None], gyr_next)
    q_e = extend(out.q_world_sensor)
    if mag is not None:
        mag_e = extend(mag)
        norm = safe_norm(mag)
        med = jnp.nanmedian(jnp.where(jnp.arange(length) < n_valid, norm, jnp.nan))
        rel = (norm - med) / med
        gate = jnp.exp(-((rel / config.mag_norm_gate) ** 2))
        if config.gate_with_filter:
            gate = gate * jnp.where(out.mag_disturbed, 0.0, 1.0)
        wmag = extend(gate) * w
    else:
        mag_e = jnp.zeros_like(acc_e)
        wmag = jnp.zeros(n, dtype)

    def blocks(x):
        return x[: m * k].reshape((m, k) + x.shape[1:])

    return _Data(
        acc=blocks(acc_e),
        gyr=blocks(gyr_next),
        mag=blocks(mag_e),
        dt=blocks(dt_next),
        w=blocks(w),
        wmag=blocks(wmag),
        q0=q_e[::k],
        b0=b0,
        g=jnp.nanmedian(jnp.where(jnp.arange(length) < n_valid, safe_norm(acc), jnp.nan)),
    )
