"""Kinematic playback: a prescribed motion → ``qpos, qvel, qacc`` → ideal IMU readings.

The motion (pelvis position and the world orientation of the 7 segments, plus optionally the
wobble of each IMU on its segment) is sampled at an internal rate ``1/h``. ``qpos`` follows
directly (all rest quaternions of the model are the identity). Velocities and accelerations
come from half-step tangent differences ``u_{t+½} = differentiatePos(q_t, q_{t+1}) / h`` (the
operation of MuJoCo's ``mj_differentiatePos``: world-frame linear velocity of the free joint,
child-frame angular velocity of free and ball joints), then::

    qvel_t = (u_{t-½} + u_{t+½}) / 2,    qacc_t = (u_{t+½} - u_{t-½}) / h

which are second-order accurate in ``h`` in the interior (the first and last sample use
one-sided values). Inverse dynamics (``mj_inverse`` / ``mjx.inverse``) then evaluates the
sensors on exactly those kinematics; forward dynamics would not (it derives ``qacc`` from forces;
see ``STACK.md``).

Two back-ends give the same numbers: plain MuJoCo (C, one frame at a time, float64) and MJX
(pure JAX: ``vmap`` over frames, jit, any device, differentiable).
"""

from __future__ import annotations

import contextlib
import functools
import io

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from .._conventions import PLACEMENTS
from .._rotations import quat_conj, quat_log, quat_mul, quat_normalize
from ._model import ModelLayout, model_layout

__all__ = [
    "motion_qpos",
    "differentiate_qpos",
    "playback_mujoco",
    "playback_mjx",
    "put_model",
    "mjx_module",
]


@functools.cache
def mjx_module():
    """``mujoco.mjx``, imported with stdout silenced (it prints warp import failures there)."""
    with contextlib.redirect_stdout(io.StringIO()):
        from mujoco import mjx
    return mjx


def put_model(m: mujoco.MjModel, dtype=None, device=None):
    """``mjx.put_model`` with the ``'jax'`` implementation, float leaves cast to ``dtype``.

    ``dtype`` defaults to JAX's default float (float64 under x64). Only the ``'jax'``
    implementation of MJX runs on CPU; it also runs on GPU/TPU.
    """
    mjx = mjx_module()
    mx = mjx.put_model(m, impl="jax", device=device)
    if dtype is None:
        return mx
    return _cast(mx, dtype)


def _cast(tree, dtype):
    dtype = jnp.dtype(dtype)

    def cast(x):
        if isinstance(x, jax.Array | np.ndarray) and jnp.issubdtype(x.dtype, jnp.floating):
            return jnp.asarray(x, dtype=dtype)
        return x

    return jax.tree.map(cast, tree)


def _check_motion(pelvis_pos_m, q_world_segment, q_wobble):
    n = len(PLACEMENTS)
    if pelvis_pos_m.ndim != 2 or pelvis_pos_m.shape[-1] != 3:
        raise ValueError(f"pelvis_pos_m: expected shape (T, 3), got {tuple(pelvis_pos_m.shape)}")
    t = pelvis_pos_m.shape[0]
    if q_world_segment.shape != (t, n, 4):
        raise ValueError(
            f"q_world_segment: expected shape ({t}, {n}, 4), got {tuple(q_world_segment.shape)}"
        )
    if q_wobble is not None and q_wobble.shape != (t, n, 4):
        raise ValueError(f"q_wobble: expected shape ({t}, {n}, 4), got {tuple(q_wobble.shape)}")
    if t < 3:
        raise ValueError(f"motion needs at least 3 samples to differentiate, got {t}")


_PARENT = (None, 0, 1, 2, 0, 4, 5)  # parent segment index of each placement (PLACEMENTS order)


def motion_qpos(
    layout: ModelLayout,
    pelvis_pos_m: jax.Array,
    q_world_segment: jax.Array,
    q_wobble: jax.Array | None = None,
) -> jax.Array:
    """``qpos`` ``(T, nq)`` of a motion (pure JAX).

    Args:
        layout: :func:`jaxmocap.sim.model_layout` of the model.
        pelvis_pos_m: ``(T, 3)`` pelvis origin (hip-centre midpoint), world ENU, m.
        q_world_segment: ``(T, 7, 4)`` segment orientations (wxyz) in ``PLACEMENTS`` order.
        q_wobble: ``(T, 7, 4)`` rotation of each IMU relative to its mount, or ``None``.
    """
    pelvis_pos_m = jnp.asarray(pelvis_pos_m)
    q = quat_normalize(jnp.asarray(q_world_segment, dtype=pelvis_pos_m.dtype))
    _check_motion(pelvis_pos_m, q, q_wobble)
    t = pelvis_pos_m.shape[0]
    qpos = jnp.zeros((t, layout.nq), dtype=pelvis_pos_m.dtype)
    a = layout.seg_qpos[0]
    qpos = qpos.at[:, a : a + 3].set(pelvis_pos_m).at[:, a + 3 : a + 7].set(q[:, 0])
    for i in range(1, len(PLACEMENTS)):
        rel = quat_mul(quat_conj(q[:, _PARENT[i]]), q[:, i])
        a = layout.seg_qpos[i]
        qpos = qpos.at[:, a : a + 4].set(rel)
    if q_wobble is None:
        wob = jnp.zeros((t, len(PLACEMENTS), 4), dtype=qpos.dtype).at[..., 0].set(1.0)
    else:
        wob = quat_normalize(jnp.asarray(q_wobble, dtype=qpos.dtype))
    for i in range(len(PLACEMENTS)):
        a = layout.imu_qpos[i]
        qpos = qpos.at[:, a : a + 4].set(wob[:, i])
    return qpos


def _tangent(layout: ModelLayout, q0: jax.Array, q1: jax.Array, h) -> jax.Array:
    """``mj_differentiatePos(q0 → q1) / h`` for this model's joints, batched over rows."""
    batch = q0.shape[:-1]
    u = jnp.zeros((*batch, layout.nv), dtype=q0.dtype)
    a, b = layout.seg_qpos[0], layout.seg_qvel[0]
    u = u.at[..., b : b + 3].set((q1[..., a : a + 3] - q0[..., a : a + 3]) / h)
    rel = quat_mul(quat_conj(q0[..., a + 3 : a + 7]), q1[..., a + 3 : a + 7])
    u = u.at[..., b + 3 : b + 6].set(quat_log(rel) / h)
    balls = list(zip(layout.seg_qpos[1:], layout.seg_qvel[1:])) + list(
        zip(layout.imu_qpos, layout.imu_qvel)
    )
    for a, b in balls:
        rel = quat_mul(quat_conj(q0[..., a : a + 4]), q1[..., a : a + 4])
        u = u.at[..., b : b + 3].set(quat_log(rel) / h)
    return u


def differentiate_qpos(
    layout: ModelLayout, qpos: jax.Array, dt_s: float
) -> tuple[jax.Array, jax.Array]:
    """``qvel`` and ``qacc`` ``(T, nv)`` of a uniformly sampled ``qpos`` ``(T, nq)`` (pure JAX).

    Second-order central differences in the joints' tangent spaces (see the module docstring);
    the first and last sample are extrapolated linearly.
    """
    qpos = jnp.asarray(qpos)
    if qpos.ndim != 2 or qpos.shape[1] != layout.nq or qpos.shape[0] < 3:
        raise ValueError(f"qpos: expected shape (T >= 3, {layout.nq}), got {tuple(qpos.shape)}")
    h = jnp.asarray(dt_s, dtype=qpos.dtype)
    u = _tangent(layout, qpos[:-1], qpos[1:], h)  # (T-1, nv) half-step velocities
    mid_v = 0.5 * (u[:-1] + u[1:])
    mid_a = (u[1:] - u[:-1]) / h
    v0 = 1.5 * u[:1] - 0.5 * u[1:2]
    v1 = 1.5 * u[-1:] - 0.5 * u[-2:-1]
    qvel = jnp.concatenate([v0, mid_v, v1], axis=0)
    qacc = jnp.concatenate([mid_a[:1], mid_a, mid_a[-1:]], axis=0)
    return qvel, qacc


def differentiate_qpos_mujoco(m: mujoco.MjModel, qpos: np.ndarray, dt_s: float):
    """Same as :func:`differentiate_qpos` with MuJoCo's own ``mj_differentiatePos`` (NumPy)."""
    qpos = np.asarray(qpos, dtype=np.float64)
    t = qpos.shape[0]
    u = np.zeros((t - 1, m.nv))
    for k in range(t - 1):
        mujoco.mj_differentiatePos(m, u[k], dt_s, qpos[k], qpos[k + 1])
    qvel = np.concatenate([1.5 * u[:1] - 0.5 * u[1:2], 0.5 * (u[:-1] + u[1:])])
    qvel = np.concatenate([qvel, 1.5 * u[-1:] - 0.5 * u[-2:-1]])
    acc = (u[1:] - u[:-1]) / dt_s
    qacc = np.concatenate([acc[:1], acc, acc[-1:]])
    return qvel, qacc


def _split(layout: ModelLayout, sensordata, site_xpos) -> dict:
    def take(kind, n):
        idx = np.array([np.arange(a, a + n) for a in layout.adr(kind)])
        return sensordata[..., idx]

    return {
        "acc": take("acc", 3),
        "gyr": take("gyr", 3),
        "mag": take("mag", 3),
        "quat": take("quat", 4),
        "imu_pos_m": site_xpos[..., np.array(layout.imu_site), :],
        "ankle_pos_m": site_xpos[..., np.array(layout.ankle_site), :],
        "heel_pos_m": site_xpos[..., np.array(layout.heel_site), :],
        "toe_pos_m": site_xpos[..., np.array(layout.toe_site), :],
    }


def playback_mujoco(
    m: mujoco.MjModel, qpos: np.ndarray, qvel: np.ndarray, qacc: np.ndarray
) -> dict[str, np.ndarray]:
    """Ideal sensors of every frame with plain MuJoCo's ``mj_inverse`` (float64, NumPy).

    Returns:
        ``acc, gyr, mag`` ``(T, 7, 3)`` (m/s², rad/s, field unit of ``opt.magnetic``, sensor
        frames), ``quat`` ``(T, 7, 4)`` ``q_world_sensor``, ``imu_pos_m`` ``(T, 7, 3)``,
        ``ankle_pos_m``, ``heel_pos_m`` and ``toe_pos_m`` ``(T, 2, 3)`` (world, m).
    """
    layout = model_layout(m)
    qpos, qvel, qacc = (np.asarray(x, dtype=np.float64) for x in (qpos, qvel, qacc))
    t = qpos.shape[0]
    d = mujoco.MjData(m)
    sd = np.empty((t, m.nsensordata))
    xp = np.empty((t, m.nsite, 3))
    for k in range(t):
        d.qpos[:] = qpos[k]
        d.qvel[:] = qvel[k]
        d.qacc[:] = qacc[k]
        mujoco.mj_inverse(m, d)
        sd[k] = d.sensordata
        xp[k] = d.site_xpos
    return _split(layout, sd, xp)


def playback_mjx(mx, layout: ModelLayout, qpos, qvel, qacc, chunk: int = 2048) -> dict:
    """Ideal sensors of every frame with ``mjx.inverse`` (pure JAX; jit/vmap/grad-able).

    Frames are evaluated ``chunk`` at a time (``lax.map`` over ``vmap``-ed chunks) to bound the
    memory of MJX's per-frame data. Same outputs as :func:`playback_mujoco`, in the dtype of
    ``mx`` (see :func:`put_model`).
    """
    mjx = mjx_module()
    dtype = mx.body_pos.dtype
    # MJX relies on implicit rank promotion internally; allow it for its trace only (the
    # jaxmocap test-suite raises on it everywhere else).
    with jax.numpy_rank_promotion("allow"):
        d0 = _cast(mjx.make_data(mx), dtype)

        def one(x):
            qp, qv, qa = x
            d = d0.replace(qpos=qp, qvel=qv, qacc=qa)
            d = mjx.inverse(mx, d)
            return d.sensordata, d.site_xpos

        xs = tuple(jnp.asarray(x, dtype=dtype) for x in (qpos, qvel, qacc))
        t = xs[0].shape[0]
        if t <= chunk:
            sd, xp = jax.vmap(one)(xs)
        else:
            sd, xp = jax.lax.map(one, xs, batch_size=chunk)
    return _split(layout, sd, xp)
