"""Stance and ground contact of a trial's two feet, as :func:`jaxmocap.process` finds them.

:func:`zero_velocity_stance` runs the chosen detector (adaptive SHOE, fixed SHOE, the method
of record's accelerometer norm, or the trial's reference columns) on each foot sensor: the
foot-flat part of stance, which drives zero-velocity updates and the support leg.
:func:`contact_from_events` widens it to ground contact, from initial contact to toe-off, with
the events of :func:`jaxmocap.gait.detect_events`.

``pad`` is the trial's padding to its length bucket (``jaxmocap.pipeline._Pad``: ``pad(x)``
pads along time, ``pad.trim(x)`` cuts back to the trial, ``pad.valid`` is the validity mask or
``None`` where nothing is padded): the detectors run on the padded streams, masked, so that
trials of one bucket share their compilation.
"""

from __future__ import annotations

import math
from typing import Any

import equinox as eqx
import numpy as np

from .._trial import Trial
from ._adaptive import AdaptiveStanceConfig, adaptive_stance
from ._events import detect_events
from ._stance import PaperStanceConfig, ShoeConfig, paper_stance, shoe_stance

__all__ = [
    "STANCE_METHODS",
    "StanceConfig",
    "adaptive_min_samples",
    "contact_from_events",
    "zero_velocity_stance",
]

FEET = ("foot_l", "foot_r")

STANCE_METHODS = ("adaptive", "shoe", "paper", "reference")


class StanceConfig(eqx.Module):
    """The stance stage of :func:`jaxmocap.process`: which zero-velocity detector runs on the
    foot sensors (static) and the parameters of each (traced leaves, fittable).

    Attributes:
        method: ``"adaptive"`` (default: SHOE with its stride period and threshold fitted to
            the recording, one stance per stride at any pace,
            :func:`jaxmocap.gait.adaptive_stance`; trials shorter than two of its longest
            strides fall back to ``"shoe"`` with a warning; chosen across datasets in
            ``benchmarks/bench_real_walks.py`` and ``bench_stance_pace.py``), ``"shoe"``
            (gyro + accelerometer likelihood ratio with a fixed threshold), ``"paper"`` (the
            method of record's accelerometer norm) or ``"reference"`` (the trial's
            ``ref_contact_l/r`` reference columns, for isolating other stages).
        shoe, paper, adaptive: the parameters of the SHOE, paper and pace-adaptive stance
            detectors (:class:`jaxmocap.gait.ShoeConfig`, :class:`~jaxmocap.gait.PaperStanceConfig`,
            :class:`~jaxmocap.gait.AdaptiveStanceConfig`); the chosen ``method`` reads its own
            (``"adaptive"`` also ``shoe`` where a trial is too short for it).
    """

    method: str = eqx.field(static=True, default="adaptive")
    shoe: ShoeConfig = ShoeConfig()
    paper: PaperStanceConfig = PaperStanceConfig()
    adaptive: AdaptiveStanceConfig = AdaptiveStanceConfig()

    def __check_init__(self):
        if self.method not in STANCE_METHODS:
            raise ValueError(
                "StanceConfig.method: 'shoe', 'adaptive', 'paper' or 'reference', got "
                f"{self.method!r}"
            )


_shoe_jit = eqx.filter_jit(shoe_stance)
_paper_stance_jit = eqx.filter_jit(paper_stance)
_adaptive_jit = eqx.filter_jit(adaptive_stance)


def adaptive_min_samples(adaptive: AdaptiveStanceConfig, sampling_rate_hz: float) -> int:
    """The fewest samples the adaptive detector takes: two of its longest strides."""
    return 2 * math.ceil(adaptive.max_period_s * sampling_rate_hz)


def zero_velocity_stance(
    trial: Trial,
    method: str,
    sampling_rate_hz: float,
    warnings: list[str],
    pad: Any,
    *,
    shoe: ShoeConfig,
    paper: PaperStanceConfig,
    adaptive: AdaptiveStanceConfig,
) -> np.ndarray | None:
    """Zero-velocity (foot-flat) stance ``(T, 2)`` bool ``[left, right]``, or ``None`` where
    the trial has no foot sensor.

    Args:
        trial: the trial (its ``foot_l``/``foot_r`` sensors, or its reference contacts).
        method: ``"adaptive"`` (:func:`jaxmocap.gait.adaptive_stance`; a trial shorter than
            :func:`adaptive_min_samples` falls back to ``"shoe"`` with a warning), ``"shoe"``,
            ``"paper"`` or ``"reference"`` (the ``ref_contact_l/r`` columns; ``ValueError``
            where absent).
        sampling_rate_hz: sampling rate (Hz).
        warnings: where a missing foot or a fallback is reported (a foot without a sensor is
            never in stance).
        pad: the trial's padding (module docstring).
        shoe, paper, adaptive: the detectors' parameters.
    """
    if method == "reference":
        if all(f"contact_{s}" in trial.reference for s in "lr"):
            return np.stack([np.asarray(trial.reference[f"contact_{s}"]) > 0.5 for s in "lr"], -1)
        raise ValueError(
            "StanceConfig.method='reference' (--stance reference) but the trial has no "
            "ref_contact_l/r columns"
        )
    if not all(f in trial.sensors for f in FEET):
        present = [f for f in FEET if f in trial.sensors]
        if not present:
            return None
        warnings.append(f"only {present} has a foot sensor: contact of the other foot is unknown")
    out = []
    for f in FEET:
        if f not in trial.sensors:
            out.append(np.zeros(trial.n_samples, dtype=bool))
            continue
        s = trial.sensors[f]
        long_enough = trial.n_samples >= adaptive_min_samples(adaptive, sampling_rate_hz)
        if method == "adaptive" and not long_enough:
            warnings.append(
                f"{f}: too short for the adaptive stance detector (two strides of "
                f"{adaptive.max_period_s} s): fixed-threshold SHOE used"
            )
        if method == "adaptive" and long_enough:
            st = _adaptive_jit(pad(s.acc), pad(s.gyr), sampling_rate_hz, adaptive, valid=pad.valid)
            out.append(pad.trim(st))
        elif method in ("shoe", "adaptive"):
            st = _shoe_jit(pad(s.acc), pad(s.gyr), sampling_rate_hz, shoe, valid=pad.valid)
            out.append(pad.trim(st))
        else:
            out.append(pad.trim(_paper_stance_jit(pad(s.acc), sampling_rate_hz, paper, pad.valid)))
    return np.stack(out, -1)


def contact_from_events(
    trial: Trial, zv: np.ndarray, sampling_rate_hz: float, warnings: list[str]
) -> np.ndarray:
    """Ground contact ``(T, 2)``: every sample except the swings from toe-off to initial contact.

    Zero-velocity stance is foot-flat only; the events of :func:`jaxmocap.gait.detect_events`
    (the foot's sagittal angular rate) bound the real swing. Where a foot has no sensor or its
    events cannot be found, its zero-velocity stance is used (with a warning).

    Args:
        trial: the trial (its foot gyroscopes). zv: ``(T, 2)`` bool zero-velocity stance.
        sampling_rate_hz: sampling rate (Hz). warnings: where a foot without events is reported.
    """
    contact = zv.copy()
    for i, f in enumerate(FEET):
        if f not in trial.sensors or not zv[:, i].any() or zv[:, i].all():
            continue
        try:
            ev = detect_events(trial.sensors[f].gyr, sampling_rate_hz, zv[:, i])
        except ValueError as err:
            warnings.append(f"{f}: no gait events ({err}); contact = zero-velocity stance")
            continue
        c = zv[:, i].copy()
        for to, ic, mid in zip(ev.to, ev.ic, ev.mid_swing):
            if to < 0 or ic < 0 or not to < mid < ic:
                continue
            # the zero-velocity gap around this swing is on the ground outside [to, ic)
            lo = mid
            while lo > 0 and not zv[lo - 1, i]:
                lo -= 1
            hi = mid
            while hi < len(c) and not zv[hi, i]:
                hi += 1
            c[lo:hi] = True
            c[to:ic] = False
        contact[:, i] = c
    return contact
