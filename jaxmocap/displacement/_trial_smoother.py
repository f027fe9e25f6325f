"""Whole-trial smoothing: pelvis and both ankles, jointly, through optimistix.

The forward methods (the chain, the foot INS, the fused filter) each see a sample only from
the past. Offline, the whole recording is known, and one least-squares problem over every
sample can weigh each piece of evidence against all the others (the batch view of an RTS
smoother: Rauch, Tung, Striebel, "Maximum likelihood estimates of linear dynamic systems",
AIAA J. 3(8), 1965, doi:10.2514/3.3166; for foot-mounted INS the offline smoother removes the
position jumps a forward filter makes at each zero-velocity update, Colomar, Nilsson, Händel,
"Smoothing for ZUPT-aided INSs", IPIN 2012, doi:10.1109/IPIN.2012.6418869).

Unknowns, all **corrections** to the forward estimate (zero = the pipeline's output):

- ``pelvis``: ``(K, 3)`` and ``ankle``: ``(K, 2, 3)`` knots of a uniform cubic B-spline
  (``knot_s`` apart) added to the forward pelvis and ankle trajectories, each first projected
  onto the same spline (least squares): the forward trajectories jitter from sample to sample
  (the chain places them from noisy orientations, and a millimetre at 200 Hz is tens of m/s² of
  second difference), while what is wrong with them is smooth on the scale of a step (drift
  between zero-velocity updates, the update's jump, the anchor hand-over); the knot grid also
  keeps the problem small;
- ``theta`` (with ``correct_orientation``): ``(Kθ, 3, 3)`` rotation vectors (world frame, rad)
  on a coarser linear grid (``orientation_knot_s``) correcting the orientation of the pelvis
  and of each foot (sensor and segment together): the tilt error of a filter is what a foot INS
  integrates into drift;
- ``offset``: ``(3, 3)`` position of the pelvis and the foot sensors on their segments (segment
  frame, m): the lever arm between the sensor and the point the chain predicts.

Residuals (each divided by its standard deviation in :class:`TrialSmootherConfig`):

1. **acceleration** of each sensor point (second difference of ``point + R o``) against its
   accelerometer turned into the world by the corrected orientation, minus gravity;
2. **zero velocity** of each foot sensor point while its foot is in stance;
3. **the chain**: ankle − pelvis equals the forward kinematics of the (corrected) orientations
   with the skeleton's lengths (the segment lengths are constant by construction);
4. weak **priors**: the corrections towards zero (the forward estimate), the offsets towards
   the sidecar's, and the orientation corrections smooth in time.

With the orientations fixed every residual is linear in the positions; the rotations make it
mildly nonlinear. It is solved by Gauss–Newton (:class:`optimistix.GaussNewton`) whose linear
steps are conjugate gradients on the normal equations (:class:`lineax.Normal` of
:class:`lineax.CG`), matrix-free: only Jacobian–vector products over the samples, never the
Jacobian. Every input that is an array (the trajectories, orientations, accelerations, stance
weights, the skeleton, the noise levels) is a traced leaf, and the solution is differentiable
through the implicit function theorem (:class:`optimistix.ImplicitAdjoint`).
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

from .._conventions import GRAVITY_M_S2
from .._custom_types import Array, ArrayLike, Float
from .._kinematics import forward_kinematics
from .._rotations import quat_exp, quat_mul, quat_rotate
from .._skeleton import Skeleton

__all__ = [
    "TrialSmootherConfig",
    "TrialSmootherSolution",
    "smooth_trajectories",
    "smooth_trial",
    "SMOOTHED_SEGMENTS",
]

SMOOTHED_SEGMENTS = (0, 3, 6)
"""Segments whose orientation and sensor the smoother uses: pelvis, foot_l, foot_r (indices
into ``jaxmocap.conventions.SEGMENTS``)."""


class TrialSmootherConfig(eqx.Module):
    """Parameters of :func:`smooth_trajectories` (noise levels traced; grids and solver static).

    Attributes:
        sigma_acc_m_s2: ``(3,)`` or scalar: std of a sensor point's acceleration against its
            accelerometer (pelvis, foot_l, foot_r; m/s² per sample and axis). It covers sensor
            noise, orientation error times gravity and soft-tissue motion; the feet's is
            larger (impacts, and their lever arm changes fastest).
        sigma_zv_m_s: std of a stance foot sensor's velocity (m/s per sample and axis).
        sigma_chain_m: std of ankle − pelvis against the forward kinematics (m per axis).
        chain_correlation_s: correlation time of the chain's errors (s): each sample counts as
            ``dt / τ`` of an independent measurement (segment orientation errors are slow).
        sigma_position_m: std of the prior of each position knot's correction (m): weak; it
            fixes what nothing else sees (the start position).
        sigma_offset_m: std of the prior of the sensor offsets around the initial ones (m).
        sigma_theta_rad: std of the prior of each orientation correction knot (rad).
        sigma_theta_step_rad: std of the change of the orientation correction from one knot to
            the next (rad).
        knot_s: spacing of the position correction knots (s).
        orientation_knot_s: spacing of the orientation correction knots (s).
        correct_orientation: also solve for the pelvis and foot orientation corrections
            (static; default off: positions and offsets only, a linear problem; on the real
            walks of ``benchmarks/bench_trial_smoother.py`` the corrections made the hip
            angles and the path worse, see its results file).
        fit_offset: solve for the sensor offsets (static).
        gravity_m_s2: gravity's magnitude.
        max_steps: Gauss–Newton steps.
        rtol, atol: Gauss–Newton termination tolerances.
        cg_max_steps: conjugate-gradient iterations per linear step.
        cg_rtol, cg_atol: conjugate-gradient tolerances.
        dense_adjoint: differentiate through a dense solve with the Hessian (it is formed:
            small problems only; default: conjugate gradients, which raise where they do not
            converge instead of returning a wrong gradient).
    """

    sigma_acc_m_s2: Float[Array, "*3"] | float | tuple = (0.3, 1.0, 1.0)
    sigma_zv_m_s: Float[Array, ""] | float = 0.02
    sigma_chain_m: Float[Array, ""] | float = 0.1
    chain_correlation_s: Float[Array, ""] | float = 0.2
    sigma_position_m: Float[Array, ""] | float = 1.0
    sigma_offset_m: Float[Array, ""] | float = 0.1
    sigma_theta_rad: Float[Array, ""] | float = 0.05
    sigma_theta_step_rad: Float[Array, ""] | float = 0.02
    knot_s: float = eqx.field(static=True, default=0.02)
    orientation_knot_s: float = eqx.field(static=True, default=0.5)
    correct_orientation: bool = eqx.field(static=True, default=False)
    fit_offset: bool = eqx.field(static=True, default=True)
    gravity_m_s2: Float[Array, ""] | float = GRAVITY_M_S2
    max_steps: int = eqx.field(static=True, default=8)
    rtol: float = eqx.field(static=True, default=1e-6)
    atol: float = eqx.field(static=True, default=1e-8)
    cg_max_steps: int = eqx.field(static=True, default=500)
    cg_rtol: float = eqx.field(static=True, default=1e-7)
    dense_adjoint: bool = eqx.field(static=True, default=False)
    cg_atol: float = eqx.field(static=True, default=1e-9)

    def __check_init__(self):
        if not (self.knot_s > 0 and self.orientation_knot_s > 0):
            raise ValueError(
                "TrialSmootherConfig: knot_s and orientation_knot_s must be > 0, got "
                f"{self.knot_s}, {self.orientation_knot_s}"
            )
        if self.max_steps < 1 or self.cg_max_steps < 1:
            raise ValueError(
                "TrialSmootherConfig: max_steps and cg_max_steps must be >= 1, got "
                f"{self.max_steps}, {self.cg_max_steps}"
            )


class TrialSmootherSolution(NamedTuple):
    """What :func:`smooth_trajectories` returns.

    Attributes:
        pelvis_m: ``(T, 3)`` smoothed pelvis origin (world, m).
        ankles_m: ``(T, 2, 3)`` smoothed ankle joint centres ``[left, right]`` (world, m).
        q_world_segment: ``(T, 7, 4)`` segment orientations with the corrections applied
            (pelvis and feet; the others as given).
        sensor_offset_m: ``(3, 3)`` sensor positions on pelvis, foot_l, foot_r (segment
            frame, m).
        theta_rad: ``(T, 3, 3)`` orientation corrections (world rotation vectors, rad).
        cost_initial, cost_final: ``½‖r‖²`` at the forward estimate and at the solution.
        steps: Gauss–Newton steps taken.
        result: the :class:`optimistix.RESULTS` code as an integer array (0 = successful).
    """

    pelvis_m: Float[Array, "time 3"]
    ankles_m: Float[Array, "time 2 3"]
    q_world_segment: Float[Array, "time 7 4"]
    sensor_offset_m: Float[Array, "3 3"]
    theta_rad: Float[Array, "time 3 3"]
    cost_initial: Float[Array, ""]
    cost_final: Float[Array, ""]
    steps: Array
    result: Array


# --------------------------------------------------------------------------------------------
# knot grids
# --------------------------------------------------------------------------------------------


def _cubic_grid(n: int, k: int) -> tuple[np.ndarray, np.ndarray, int]:
    """Uniform cubic B-spline over ``n`` samples, knots every ``k`` samples: per sample the
    first of its four knots ``(n,)``, the four weights ``(n, 4)`` and the knot count."""
    u = np.arange(n) / k
    i = np.floor(u).astype(np.int32)
    f = u - i
    w = np.stack(
        [
            (1 - f) ** 3 / 6,
            (3 * f**3 - 6 * f**2 + 4) / 6,
            (-3 * f**3 + 3 * f**2 + 3 * f + 1) / 6,
            f**3 / 6,
        ],
        -1,
    )
    return i, w, int(i[-1]) + 4


def _linear_grid(n: int, k: int) -> tuple[np.ndarray, np.ndarray, int]:
    """Linear interpolation over ``n`` samples between knots every ``k`` samples."""
    u = np.arange(n) / k
    i = np.minimum(np.floor(u).astype(np.int32), max((n - 1) // k, 0))
    f = u - i
    return i, np.stack([1 - f, f], -1), int(i[-1]) + 2


def _spline(c: Array, idx: np.ndarray, w: np.ndarray) -> Array:
    """Values ``(n, ...)`` of knots ``c`` ``(K, ...)`` at the samples of a grid."""
    m = w.shape[1]
    gathered = c[idx[:, None] + np.arange(m)[None, :]]  # (n, m, ...)
    wt = jnp.asarray(w, c.dtype).reshape(w.shape + (1,) * (c.ndim - 1))
    return jnp.sum(wt * gathered, axis=1)


def _fit_spline(x: Array, idx: np.ndarray, w: np.ndarray, n_knots: int) -> Array:
    """Knots ``(K, ...)`` of the least-squares fit of a grid's spline to samples ``x``
    ``(n, ...)``: the normal equations ``BᵀB c = Bᵀx`` by conjugate gradients (``BᵀB`` of a
    uniform cubic B-spline is banded and well conditioned; never formed)."""
    zero = jnp.zeros((n_knots,) + x.shape[1:], x.dtype)
    _, vjp = jax.vjp(lambda c: _spline(c, idx, w), zero)
    rhs = vjp(x)[0]
    op = lx.FunctionLinearOperator(
        lambda c: vjp(_spline(c, idx, w))[0],
        jax.eval_shape(lambda: zero),
        tags=lx.positive_semidefinite_tag,
    )
    # a ridge far below BᵀB's smallest eigenvalue keeps knots no sample touches at zero
    reg = lx.FunctionLinearOperator(
        lambda c: op.mv(c) + 1e-9 * c, op.in_structure(), tags=lx.positive_semidefinite_tag
    )
    sol = lx.linear_solve(reg, rhs, lx.CG(rtol=1e-10, atol=1e-12, max_steps=500), throw=False)
    return sol.value


def _samples(seconds: float, rate_hz: float) -> int:
    return max(1, int(round(seconds * rate_hz)))


# --------------------------------------------------------------------------------------------
# the problem
# --------------------------------------------------------------------------------------------


def _apply(y, data, grids):
    """Positions, orientations and sensor points of the unknowns ``y``."""
    (ci, cw), (li, lw) = grids
    dt = data["pelvis0"].dtype
    pelvis = data["pelvis0"] + _spline(y["pelvis"], ci, cw)
    ankles = data["ankles0"] + _spline(y["ankle"], ci, cw)
    if "theta" in y:
        theta = _spline(y["theta"], li, lw)  # (T, 3, 3)
    else:
        theta = jnp.zeros(data["q_sensor"].shape[:-1] + (3,), dt)
    dq = quat_exp(theta)  # (T, 3, 4)
    q_sensor = quat_mul(dq, data["q_sensor"])
    q_seg = data["q_world_segment"]
    sel = np.asarray(SMOOTHED_SEGMENTS)
    q_seg = q_seg.at[:, sel].set(quat_mul(dq, q_seg[:, sel]))
    offset = y["offset"] if "offset" in y else data["offset0"]
    bodies = jnp.concatenate([pelvis[:, None], ankles], axis=1)  # (T, 3, 3)
    points = bodies + quat_rotate(q_seg[:, sel], jnp.broadcast_to(offset, bodies.shape))
    return pelvis, ankles, q_sensor, q_seg, offset, theta, points


def _residuals(y, args):
    config, sk, data, grids, rate = args
    dtp = data["pelvis0"].dtype
    dt = 1.0 / rate
    pelvis, ankles, q_sensor, q_seg, offset, theta, points = _apply(y, data, grids)
    g = jnp.asarray(config.gravity_m_s2, dtp)
    acc_w = quat_rotate(q_sensor, data["acc"]) - jnp.stack([0 * g, 0 * g, g])[None, None, :]
    d2 = (points[2:] - 2 * points[1:-1] + points[:-2]) / dt**2
    sig_acc = jnp.broadcast_to(jnp.asarray(config.sigma_acc_m_s2, dtp), (3,))
    r_acc = (d2 - acc_w[1:-1]) / sig_acc[None, :, None]
    v = (points[1:, 1:] - points[:-1, 1:]) / dt  # feet sensor velocities (T-1, 2, 3)
    st = data["stance"]
    w_zv = st[1:] * st[:-1]
    r_zv = w_zv[..., None] * v / config.sigma_zv_m_s
    rel = forward_kinematics(sk, q_seg, jnp.zeros_like(pelvis)).ankle  # (T, 2, 3)
    w_chain = jnp.sqrt(dt / jnp.asarray(config.chain_correlation_s, dtp))
    r_chain = w_chain * (ankles - pelvis[:, None] - rel) / config.sigma_chain_m
    out = {
        "acc": r_acc,
        "zv": r_zv,
        "chain": r_chain,
        "prior_pelvis": y["pelvis"] / config.sigma_position_m,
        "prior_ankle": y["ankle"] / config.sigma_position_m,
    }
    if "offset" in y:
        out["prior_offset"] = (y["offset"] - data["offset0"]) / config.sigma_offset_m
    if "theta" in y:
        out["prior_theta"] = y["theta"] / config.sigma_theta_rad
        out["theta_step"] = (y["theta"][1:] - y["theta"][:-1]) / config.sigma_theta_step_rad
    return out


def _scaled_residuals(z, args):
    scale, inner = args
    return _residuals(jax.tree.map(lambda a, s: a * s, z, scale), inner)


def _block_scales(y0, args) -> dict[str, Array]:
    """One scale per block of unknowns, ``1 / sqrt(mean diag(JᵀJ))`` of that block at ``y0``
    (a Hutchinson estimate from one random ±1 probe): the blocks' units (m of a knot, rad,
    m of an offset) differ by orders of magnitude in how strongly the residuals see them, and
    conjugate gradients converge on the equalised problem (a diagonal preconditioner written
    as a change of variables)."""
    _, jvp = jax.linearize(lambda y: _residuals(y, args), y0)
    key = jax.random.PRNGKey(0)
    out = {}
    for i, name in enumerate(sorted(y0)):
        probe = {k: jnp.zeros_like(v) for k, v in y0.items()}
        z = jax.random.rademacher(jax.random.fold_in(key, i), y0[name].shape, y0[name].dtype)
        probe[name] = z
        r = jvp(probe)
        energy = sum(jnp.sum(x**2) for x in jax.tree.leaves(r)) / z.size
        out[name] = jax.lax.stop_gradient(1.0 / jnp.sqrt(jnp.maximum(energy, 1e-30)))
    return out


class _InexactNormalCG(lx.AbstractLinearSolver):
    """Conjugate gradients on the normal equations whose iteration cap is not a failure: a
    Gauss–Newton step from a truncated CG solve still lowers the quadratic model (each CG
    iterate does), the next Gauss–Newton step goes on from there (an inexact Newton method,
    Dembo, Eisenstat, Steihaug, SIAM J. Numer. Anal. 19(2), 1982, doi:10.1137/0719025)."""

    inner: lx.AbstractLinearSolver

    def init(self, operator, options):
        return self.inner.init(operator, options)

    def compute(self, state, vector, options):
        sol, result, stats = self.inner.compute(state, vector, options)
        capped = result == lx.RESULTS.max_steps_reached
        return sol, lx.RESULTS.where(capped, lx.RESULTS.successful, result), stats

    def transpose(self, state, options):
        return self.inner.transpose(state, options)

    def conj(self, state, options):
        return self.inner.conj(state, options)

    def assume_full_rank(self):
        return self.inner.assume_full_rank()


def smooth_trajectories(
    config: TrialSmootherConfig,
    skeleton: Skeleton,
    q_world_segment: ArrayLike,
    q_world_sensor: ArrayLike,
    acc_m_s2: ArrayLike,
    stance: ArrayLike,
    pelvis_m: ArrayLike,
    ankles_m: ArrayLike,
    sensor_offset_m: ArrayLike,
    sampling_rate_hz: float,
    *,
    throw: bool = False,
) -> TrialSmootherSolution:
    """Smooth the pelvis and both ankle trajectories of one trial jointly (module docstring).

    Args:
        config: :class:`TrialSmootherConfig`.
        skeleton: the segment lengths the chain residual uses.
        q_world_segment: ``(T, 7, 4)`` segment orientations (``SEGMENTS`` order, wxyz).
        q_world_sensor: ``(T, 3, 4)`` world orientation of the pelvis, foot_l and foot_r
            sensors (the frame their accelerometers read in).
        acc_m_s2: ``(T, 3, 3)`` their accelerometers (specific force, sensor frame, m/s²).
        stance: ``(T, 2)`` zero-velocity weight of each foot ``[left, right]`` in ``[0, 1]``
            (bool accepted).
        pelvis_m: ``(T, 3)`` forward pelvis trajectory (world, m): the initial value.
        ankles_m: ``(T, 2, 3)`` forward ankle trajectories (world, m): the initial value.
        sensor_offset_m: ``(3, 3)`` initial sensor positions on pelvis, foot_l, foot_r
            (segment frame, m).
        sampling_rate_hz: the uniform sampling rate (static: it sets the knot grids).
        throw: raise if the solve fails (default ``False``: read ``result``; see
            :class:`optimistix.RESULTS`).

    Returns:
        :class:`TrialSmootherSolution`.
    """
    q_seg = jnp.asarray(q_world_segment)
    dtp = q_seg.dtype if jnp.issubdtype(q_seg.dtype, jnp.floating) else jnp.float32
    T = q_seg.shape[0]
    shapes = {
        "q_world_segment": (q_world_segment, (T, 7, 4)),
        "q_world_sensor": (q_world_sensor, (T, 3, 4)),
        "acc_m_s2": (acc_m_s2, (T, 3, 3)),
        "stance": (stance, (T, 2)),
        "pelvis_m": (pelvis_m, (T, 3)),
        "ankles_m": (ankles_m, (T, 2, 3)),
        "sensor_offset_m": (sensor_offset_m, (3, 3)),
    }
    for name, (x, shape) in shapes.items():
        if tuple(jnp.shape(x)) != shape:
            raise ValueError(
                f"smooth_trajectories: {name} must have shape {shape}, got {tuple(jnp.shape(x))}"
            )
    if T < 4:
        raise ValueError(f"smooth_trajectories: at least 4 samples, got {T}")
    rate = float(sampling_rate_hz)
    data = {
        "q_world_segment": q_seg.astype(dtp),
        "q_sensor": jnp.asarray(q_world_sensor, dtp),
        "acc": jnp.asarray(acc_m_s2, dtp),
        "stance": jnp.asarray(stance, dtp),
        "pelvis0": jnp.asarray(pelvis_m, dtp),
        "ankles0": jnp.asarray(ankles_m, dtp),
        "offset0": jnp.asarray(sensor_offset_m, dtp),
    }
    ci, cw, k_pos = _cubic_grid(T, min(_samples(config.knot_s, rate), T - 1))
    li, lw, k_rot = _linear_grid(T, min(_samples(config.orientation_knot_s, rate), T - 1))
    grids = ((ci, cw), (li, lw))
    y0: dict[str, Array] = {
        "pelvis": jnp.zeros((k_pos, 3), dtp),
        "ankle": jnp.zeros((k_pos, 2, 3), dtp),
    }
    if config.fit_offset:
        y0["offset"] = data["offset0"]
    if config.correct_orientation:
        y0["theta"] = jnp.zeros((k_rot, 3, 3), dtp)
    # the forward trajectories carry sample-to-sample jitter (the chain places the pelvis from
    # noisy orientations: a millimetre at 200 Hz is 40 m/s² of second difference): start from
    # their least-squares projection onto the spline, whose accelerations are smooth
    data["pelvis0"] = _spline(_fit_spline(data["pelvis0"], ci, cw, k_pos), ci, cw)
    data["ankles0"] = _spline(_fit_spline(data["ankles0"], ci, cw, k_pos), ci, cw)
    args = (config, skeleton, data, grids, rate)
    scale = _block_scales(y0, args)
    z0 = {k: y0[k] / scale[k] for k in y0}
    cg = _InexactNormalCG(
        lx.Normal(lx.CG(rtol=config.cg_rtol, atol=config.cg_atol, max_steps=config.cg_max_steps))
    )
    solver = optx.GaussNewton(rtol=config.rtol, atol=config.atol, linear_solver=cg)
    # gradients: the implicit function theorem at the solution, a linear solve with the
    # Hessian of the cost; a truncated CG would give a wrong gradient silently, so this solve
    # either converges or raises (or, for small problems, is a dense solve)
    if config.dense_adjoint:
        adjoint_solver = lx.AutoLinearSolver(well_posed=None)
    else:
        adjoint_solver = lx.Normal(
            lx.CG(rtol=config.cg_rtol, atol=config.cg_atol, max_steps=10 * config.cg_max_steps)
        )
    sol = optx.least_squares(
        _scaled_residuals,
        solver,
        z0,
        (scale, args),
        max_steps=config.max_steps,
        throw=throw,
        adjoint=optx.ImplicitAdjoint(linear_solver=adjoint_solver),
    )
    y_sol = jax.tree.map(lambda z, s: z * s, sol.value, scale)

    def cost(y):
        r = _residuals(y, args)
        return 0.5 * sum(jnp.sum(x**2) for x in jax.tree.leaves(r))

    pelvis, ankles, _, q_out, offset, theta, _ = _apply(y_sol, data, grids)
    return TrialSmootherSolution(
        pelvis_m=pelvis,
        ankles_m=ankles,
        q_world_segment=q_out,
        sensor_offset_m=offset,
        theta_rad=theta,
        cost_initial=cost(y0),
        cost_final=cost(y_sol),
        steps=sol.stats["num_steps"],
        result=_result_code(sol.result),
    )


def _result_code(result) -> Array:
    """The integer code of an :class:`optimistix.RESULTS` (0 = successful)."""
    return jnp.asarray(result._value)


_smooth_jit = eqx.filter_jit(smooth_trajectories)


class _NoPad:
    """The identity padding of the stance detectors (a trial run at its own length)."""

    valid = None

    def __call__(self, x, fill=None):
        return x

    def trim(self, x):
        return None if x is None else np.asarray(x)


# --------------------------------------------------------------------------------------------
# on a process() result
# --------------------------------------------------------------------------------------------


def smooth_trial(
    trial,
    result,
    config: TrialSmootherConfig = TrialSmootherConfig(),
    *,
    stance_config: Any = None,
    stance: ArrayLike | None = None,
    skeleton: Skeleton | None = None,
):
    """The whole-trial smoother on a :func:`jaxmocap.process` result of a seven-sensor trial.

    The forward pelvis (``result.pelvis_m``, the chosen displacement method) and ankles
    (``result.feet_m``) start the solve; the trial's pelvis and foot accelerometers, the
    result's orientations, the zero-velocity stance of ``process_config`` (recomputed from the
    trial by the detector :func:`jaxmocap.process` runs) and the subject's skeleton (from the
    sidecar, as ``process`` reads it) are its data.

    Args:
        trial: the :class:`jaxmocap.Trial` that ``result`` came from.
        result: :class:`jaxmocap.pipeline.Result` with a pelvis trajectory (seven sensors).
        config: :class:`TrialSmootherConfig`.
        stance_config: the :class:`jaxmocap.gait.StanceConfig` ``result`` was made with
            (``ProcessConfig.stance``); default ``StanceConfig()``, that of
            ``ProcessConfig()``.
        stance: ``(T, 2)`` zero-velocity stance to use instead of recomputing it.
        skeleton: the segment lengths to use instead of the sidecar's.

    Returns:
        ``(result, solution)``: a copy of ``result`` with ``pelvis_m``, ``feet_m``,
        ``q_world_segment`` (pelvis and feet), ``joint_angles_deg`` and ``summary`` from the
        smoothed trajectories, the forward pelvis kept in ``displacements["forward"]`` and the
        smoothed one in ``displacements["smoothed"]``; and the
        :class:`TrialSmootherSolution`. A solve that does not succeed is said in the result's
        warnings.
    """
    from .._conventions import PLACEMENTS
    from .._kinematics import joint_angles
    from .._skeleton import default_skeleton, skeleton_from_dict
    from .._trial_record import trial_record
    from ..gait._contact import StanceConfig, zero_velocity_stance
    from ._summary import displacement_method_summary, summary

    if result.pelvis_m is None or result.feet_m is None or result.placements != PLACEMENTS:
        raise ValueError(
            "smooth_trial: needs a result of a seven-sensor trial with a pelvis trajectory "
            f"(placements {PLACEMENTS}); got placements {result.placements}"
        )
    warnings = list(result.warnings)
    rate = float(trial.sampling_rate_hz)
    record = trial_record(trial)
    if stance is None:
        sc = StanceConfig() if stance_config is None else stance_config
        stance = zero_velocity_stance(
            trial,
            sc.method,
            rate,
            [],
            _NoPad(),
            shoe=sc.shoe,
            paper=sc.paper,
            adaptive=sc.adaptive,
        )
    stance = np.asarray(stance, float)
    if skeleton is None:  # as process() reads it: measured lengths, else the height
        lengths = dict(record.segment_lengths_m)
        if lengths:
            skeleton = skeleton_from_dict(lengths, height_m=record.height_m, notes=[])
        else:
            skeleton = default_skeleton(float(record.height_m or 1.75))
    names = [PLACEMENTS[i] for i in SMOOTHED_SEGMENTS]
    idx = [result.placements.index(p) for p in names]
    acc = np.stack([np.asarray(trial.sensors[p].acc, float) for p in names], axis=1)
    offsets = record.sensor_offset_m
    off0 = np.array([np.asarray(offsets.get(p, np.zeros(3)), float) for p in names])
    sol = _smooth_jit(
        config,
        skeleton,
        np.asarray(result.q_world_segment, float),
        np.asarray(result.q_world_sensor, float)[:, idx],
        acc,
        stance,
        np.asarray(result.pelvis_m, float),
        np.asarray(result.feet_m, float),
        off0,
        rate,
    )
    code = int(sol.result)
    # the step cap is the usual end on real data (each Gauss-Newton step is a truncated CG
    # solve; the cost is reported in the summary); anything else is said
    capped = int(_result_code(optx.RESULTS.nonlinear_max_steps_reached))
    if code not in (0, capped) or not np.isfinite(float(sol.cost_final)):
        warnings.append(
            f"smooth_trial: the solve ended with optimistix result code {code} (not "
            "'successful'); the trajectories are its last iterate"
        )
    pelvis = np.asarray(sol.pelvis_m)
    feet = np.asarray(sol.ankles_m)
    q_wg = np.asarray(sol.q_world_segment)
    angles = np.rad2deg(np.asarray(jax.jit(joint_angles)(q_wg)))
    displacements = dict(result.displacements)
    displacements["forward"] = np.asarray(result.pelvis_m)
    displacements["smoothed"] = pelvis
    contact = result.contact
    summ = summary(
        result.time_s, contact, pelvis, feet, warnings, stance > 0.5, sides=result.contact_sides
    )
    summ["displacement_methods"] = displacement_method_summary(
        result.time_s, displacements, contact
    )
    summ["trial_smoother"] = {
        "cost_initial": float(sol.cost_initial),
        "cost_final": float(sol.cost_final),
        "steps": int(sol.steps),
        "result_code": code,
        "sensor_offset_m": np.asarray(sol.sensor_offset_m).tolist(),
    }
    for key in ("knee_zero_deg",):
        if key in result.summary:
            summ[key] = result.summary[key]
    out = dataclasses.replace(
        result,
        q_world_segment=q_wg,
        joint_angles_deg=angles,
        pelvis_m=pelvis,
        feet_m=feet,
        displacements=displacements,
        summary=summ,
        warnings=tuple(warnings),
    )
    return out, sol
