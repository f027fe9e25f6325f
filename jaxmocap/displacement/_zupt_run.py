"""The foot INS over a whole recording: the causal filter of :mod:`._zupt` scanned, or, with
``config.smoother``, the offline smoother of :mod:`._smoother` built on it.

Kept apart from both so that the imports run one way (``_zupt`` <- ``_smoother`` <- here).
"""

from __future__ import annotations

import jax

from .._custom_types import ArrayLike
from ._smoother import zupt_smooth
from ._zupt import ZuptConfig, ZuptOutput, check_inputs, zupt_init, zupt_step

__all__ = ["zupt_run"]


def zupt_run(
    config: ZuptConfig,
    acc: ArrayLike,
    gyr: ArrayLike,
    stance: ArrayLike,
    dt: ArrayLike,
    *,
    heading_rad: ArrayLike = 0.0,
    pos0: ArrayLike | None = None,
) -> ZuptOutput:
    """Run the foot INS over a whole recording (``lax.scan`` of :func:`zupt_step`).

    Args:
        config: noise parameters.
        acc: ``(T, 3)`` specific force (m/s², sensor frame).
        gyr: ``(T, 3)`` angular rate (rad/s, sensor frame).
        stance: ``(T,)`` bool mask or weights in ``[0, 1]`` (1 = foot still).
        dt: scalar sample interval (s) or ``(T,)`` intervals (variable sampling).
        heading_rad: initial yaw (rad) about world ``z``.
        pos0: initial position (m, world).

    Returns:
        :class:`ZuptOutput` with ``(T, ·)`` arrays. Differentiable with respect to the
        config's noise levels, soft stance weights and the inputs.
    """
    if config.smoother:
        return zupt_smooth(config, acc, gyr, stance, dt, heading_rad=heading_rad, pos0=pos0)
    acc, gyr, w, dt = check_inputs(acc, gyr, stance, dt)
    state = zupt_init(config, acc, heading_rad, pos0, gyr)

    def body(s, x):
        return zupt_step(config, s, *x)

    _, (pos, vel, q, std, ba) = jax.lax.scan(body, state, (acc, gyr, dt, w))
    return ZuptOutput(pos, vel, q, std, ba)
