"""Segment headings and their ties to the pelvis heading through the chain (6-axis mode, or a
disturbed magnetometer): the slow change of a segment's heading relative to the pelvis is
drift, and is removed."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from .._custom_types import Array, ArrayLike, Bool, Float
from .._rotations import quat_canonical, quat_mul, quat_rotate
from ._common import quat_z, safe_atan2, wrap_pi
from ._standing import _moving_mean

__all__ = ["heading_of", "tie_headings"]


def heading_of(q_world_segment: Float[ArrayLike, "... 4"]) -> Float[Array, "..."]:
    """Heading ψ (rad, counter-clockwise from world +x = east, in ``(-π, π]``) of a segment's
    forward (x) axis: the package's one heading, for the pelvis (walking direction, the
    displacement's frame) and every other segment. Batched over leading axes; its gradient is
    finite also where the forward axis is vertical (:func:`._common.safe_atan2`)."""
    q = jnp.asarray(q_world_segment)
    x = quat_rotate(q, jnp.broadcast_to(jnp.asarray([1.0, 0.0, 0.0], q.dtype), q.shape[:-1] + (3,)))
    return safe_atan2(x[..., 1], x[..., 0])


def tie_headings(
    q_world_segment: Float[ArrayLike, "T N 4"],
    walking: Bool[ArrayLike, " T"],
    sampling_rate_hz: float,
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
        sampling_rate_hz: sampling rate, Hz.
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
    n = max(int(round(window_s * sampling_rate_hz)), 1)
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
