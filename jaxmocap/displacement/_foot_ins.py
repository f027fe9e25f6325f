"""Each foot's own trajectory from its zero-velocity-aided INS, where there is no leg chain.

For a trial with foot sensors but not all seven placements, :func:`jaxmocap.process` gives no
pelvis: each foot sensor's samples run through :func:`jaxmocap.displacement.zupt_run` on their
own, started at the heading of that foot's segment orientation.

``pad`` is the trial's padding to its length bucket (``jaxmocap.pipeline._Pad``:
``pad(x, fill)`` pads along time, ``pad.trim(x)`` cuts back to the trial): the filter is
causal, and stance is padded ``False`` (no zero-velocity update in the padding).
"""

from __future__ import annotations

from typing import Any

import equinox as eqx
import numpy as np

from .._trial import Trial
from ..orientation._heading_ties import heading_of
from ._zupt import ZuptConfig
from ._zupt_run import zupt_run

__all__ = ["foot_ins_trajectories"]

_zupt_jit = eqx.filter_jit(zupt_run)


def foot_ins_trajectories(
    config: ZuptConfig,
    trial: Trial,
    placements: tuple[str, ...],
    q_world_segment: np.ndarray,
    stance: np.ndarray,
    dt: np.ndarray,
    pad: Any,
) -> np.ndarray:
    """Foot trajectories ``(T, 2, 3)`` (m, world) ``[left, right]``; NaN for a foot without
    a sensor.

    Args:
        config: the foot INS parameters.
        trial: the trial (its ``foot_l``/``foot_r`` sensors).
        placements: the placements of ``q_world_segment``.
        q_world_segment: ``(T, P, 4)``; each foot's heading at the first sample starts its INS.
        stance: ``(T, 2)`` bool zero-velocity stance.
        dt: ``(T,)`` sample intervals (s).
        pad: the trial's padding (module docstring).
    """
    fl = []
    for i, f in enumerate(("foot_l", "foot_r")):
        if f not in trial.sensors:
            continue
        s = trial.sensors[f]
        k = placements.index(f)
        psi0 = float(np.asarray(heading_of(q_world_segment[0, k])))
        # causal (and with the smoother, prediction-only padding: no ZUPT where stance
        # is padded False); the heading is an array so that it is traced, not static
        out = _zupt_jit(
            config,
            pad(s.acc),
            pad(s.gyr),
            pad(stance[:, i], False),
            pad(dt),
            heading_rad=np.asarray(psi0),
        )
        fl.append((i, pad.trim(out.pos)))
    feet = np.full((np.shape(dt)[0], 2, 3), np.nan)
    for i, pos in fl:
        feet[:, i] = pos
    return feet
