"""The orientation stage of one trial as :func:`jaxmocap.process` runs it.

:func:`orientation_config` resolves the ``orientation`` choice of
:class:`jaxmocap.ProcessConfig` (a filter config, a preset name or ``"auto"``) for a trial's
number of sensors; :func:`orientation_inputs` stacks the trial's samples for it (6-axis where a
sensor has no magnetometer); :func:`orient_trial` runs it: a causal filter over all sensors at
once (:func:`run_batched_jit`, padded to a few lengths so that trials share compilations), the
offline smoother per sensor.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import equinox as eqx
import numpy as np

from .._notes import missing_mag_note
from .._trial import Trial
from ._presets import orientation_preset
from ._run import run_batched
from ._smoother import SmootherConfig, smooth

__all__ = ["orient_trial", "orientation_config", "orientation_inputs", "run_batched_jit"]


@eqx.filter_jit
def run_batched_jit(config, acc, gyr, mag, dt):
    """:func:`jaxmocap.orientation.run_batched`, jitted: ``(T, B, 4)`` ``q_world_sensor``
    from ``(T, B, 3)`` samples (the cohort's batched call shares it)."""
    return run_batched(config, acc, gyr, mag, dt)


def orientation_config(orientation: Any, use_mag: bool, n_placements: int) -> Any:
    """The orientation config that ``orientation`` names for a trial of ``n_placements``
    sensors (``"auto"``: the smoother for one sensor, else ``VqfConfig()``); 6-axis where
    ``use_mag`` is false."""
    o = orientation
    if isinstance(o, str):
        auto = "smoother" if n_placements == 1 else "vqf"
        o = orientation_preset(auto if o == "auto" else o)
    if not use_mag and getattr(o, "use_mag", False):
        o = dataclasses.replace(o, use_mag=False)
    return o


def orientation_inputs(
    trial: Trial,
    orientation: Any,
    use_mag: bool,
    placements: tuple[str, ...],
    warnings: list[str] | None = None,
) -> tuple[Any, np.ndarray, np.ndarray, np.ndarray | None]:
    """What the orientation stage runs on: ``(ocfg, acc (T, P, 3) m/s², gyr (T, P, 3) rad/s,
    mag (T, P, 3) | None)`` for ``placements`` (sensor frames).

    The magnetometer is used where the config asks for it and every sensor has one (else the
    config is made 6-axis, with a note in ``warnings``). The cohort runner's batched call
    (:func:`jaxmocap._bucket.bucket_orientations`) takes the same inputs from here.
    """
    acc = np.stack([np.asarray(trial.sensors[p].acc) for p in placements], axis=1)
    gyr = np.stack([np.asarray(trial.sensors[p].gyr) for p in placements], axis=1)
    has_mag = all(trial.sensors[p].mag is not None for p in placements)
    ocfg = orientation_config(orientation, use_mag, len(placements))
    if getattr(ocfg, "use_mag", False) and not has_mag:
        ocfg = dataclasses.replace(ocfg, use_mag=False)
        if warnings is not None:
            has = [trial.sensors[p].mag is not None for p in placements]
            warnings.append(missing_mag_note(placements, has, trial.meta))
    mag = (
        np.stack([np.asarray(trial.sensors[p].mag) for p in placements], axis=1)
        if getattr(ocfg, "use_mag", False)
        else None
    )
    return ocfg, acc, gyr, mag


def orient_trial(ocfg, acc, gyr, mag, dt, warnings: list[str]) -> np.ndarray:
    """``q_world_sensor`` ``(T, P, 4)`` from ``(T, P, 3)`` samples (``dt`` ``(T,)`` s).

    A causal filter runs over all sensors at once; the smoother runs per sensor. Each trial is
    padded at the end to a length bucket (at most a quarter longer; the last sample repeated,
    which never changes a causal filter's earlier outputs and has zero weight in the smoother)
    so that trials of similar length share one compilation. A smoother solve that did not
    converge is reported in ``warnings``.
    """
    n = acc.shape[0]
    step = 2 ** max(0, int(np.ceil(np.log2(n))) - 3)
    pad_to = int(-(-n // step) * step)
    if not isinstance(ocfg, SmootherConfig):

        def pad(x):
            return None if x is None else np.concatenate([x, np.repeat(x[-1:], pad_to - n, 0)])

        return np.asarray(run_batched_jit(ocfg, pad(acc), pad(gyr), pad(mag), pad(dt)))[:n]
    import optimistix as optx

    out = []
    for i in range(acc.shape[1]):
        r = smooth(
            ocfg, acc[:, i], gyr[:, i], None if mag is None else mag[:, i], dt, pad_to=pad_to
        )
        if not bool(np.asarray(r.result == optx.RESULTS.successful)):
            warnings.append(
                f"orientation smoother, sensor {i}: the last Gauss-Newton solve did not "
                "converge; its result is used as is"
            )
        out.append(np.asarray(r.q_world_sensor))
    return np.stack(out, axis=1)
