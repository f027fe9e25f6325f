"""The support foot that anchors the leg chain, and the knee zero fitted from it.

:func:`support_contact` keeps the last foot found in zero-velocity stance on the ground until
the other one is found (the paper's support leg, for the chain methods (a) and (b) and
``support="stance"``). :func:`chain_support_knee_zero` sequences the chain's own support
(:func:`jaxmocap.displacement.chain_support`) with the knee zero fitted from the floor
(:func:`jaxmocap.displacement.fit_knee_zero`): a fit that contradicts the standing pose is
refused, an accepted one is applied to thigh and shank and the support found again.

``pad`` is the trial's padding to its length bucket (``jaxmocap.pipeline._Pad``:
``pad(x, fill)`` pads along time, ``pad.trim(x)`` cuts back to the trial, ``pad.valid`` is
the validity mask or ``None``): the causal support scan runs on the padded arrays with stance
padded ``False``, and the knee fit is masked.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import equinox as eqx
import jax
import numpy as np

from .._skeleton import Skeleton
from ._root import apply_knee_zero, chain_support, fit_knee_zero, support_side

__all__ = ["KNEE_ZERO_MAX_DEG", "ChainSupport", "chain_support_knee_zero", "support_contact"]

KNEE_ZERO_MAX_DEG = 10.0
"""Largest standing knee flexion (deg) a floor-fitted knee zero may give before it is refused."""

_support_side_jit = jax.jit(support_side)
_chain_support_jit = eqx.filter_jit(chain_support)
_fit_knee_jit = eqx.filter_jit(fit_knee_zero)
_apply_knee_jit = eqx.filter_jit(apply_knee_zero)


def support_contact(stance: np.ndarray) -> np.ndarray:
    """Ground contact for the anchored chain from zero-velocity stance ``(T, 2)``.

    Zero-velocity detectors (SHOE, the accelerometer norm) find the foot-flat part of stance;
    a walking foot is on the ground longer (heel strike before, push-off on the toe after).
    The last foot found still keeps support until the other foot is found still, so some foot
    always carries the body (no flight in walking), and the chain's heel/toe points roll.
    """
    st = np.asarray(stance, dtype=bool)
    side = np.asarray(_support_side_jit(st))
    onehot = np.stack([side == 0, side == 1], axis=-1)
    return st | onehot


class ChainSupport(NamedTuple):
    """The chain's support and knee zero of one trial (see :func:`chain_support_knee_zero`).

    Attributes:
        q_world_segment: ``(T, P, 4)`` segment orientations, the knee zero applied where one
            was accepted (else as given).
        support: ``(T, 2)`` the chain's support weights ``[left, right]``
            (:func:`jaxmocap.displacement.chain_support`).
        knee_zero_rad: the accepted standing knee flexion (rad, a scalar array), or ``None``.
    """

    q_world_segment: np.ndarray
    support: np.ndarray
    knee_zero_rad: Any | None


def chain_support_knee_zero(
    skeleton: Skeleton,
    q_world_segment: np.ndarray,
    stance: np.ndarray,
    sampling_rate_hz: float,
    knee_zero: str,
    warnings: list[str],
    pad: Any,
) -> ChainSupport:
    """The chain's support foot, with the knee zero from the floor where asked.

    Args:
        skeleton: the subject's segment lengths.
        q_world_segment: ``(T, 7, 4)`` the seven segments' orientations (placements order).
        stance: ``(T, 2)`` bool zero-velocity stance.
        sampling_rate_hz: sampling rate (Hz).
        knee_zero: ``"standing"`` (the aligned standing pose is the knees' zero: nothing
            fitted) or ``"floor"`` (:func:`jaxmocap.displacement.fit_knee_zero`; refused, with
            a warning, beyond :data:`KNEE_ZERO_MAX_DEG` or where not finite).
        warnings: where a refused fit is reported.
        pad: the trial's padding (module docstring).
    """
    q_wg = q_world_segment
    support = pad.trim(
        _chain_support_jit(skeleton, pad(q_wg), pad(stance, False), float(sampling_rate_hz))
    )
    kz = None
    if knee_zero == "floor":
        kz = _fit_knee_jit(skeleton, pad(q_wg), pad(support, 0.0), valid=pad.valid)
        kz_deg = float(np.rad2deg(float(kz)))
        if not np.isfinite(kz_deg):  # pragma: no cover - degenerate walk
            warnings.append("knee zero from the floor not found: standing pose kept")
            kz = None
        elif abs(kz_deg) > KNEE_ZERO_MAX_DEG:
            # healthy adults stand with the knees within a few degrees of straight: a
            # floor fit this far off contradicts the standing pose (on real walks it
            # absorbed foot-sensor pitch and leg-length errors: 10-50°)
            warnings.append(
                f"knee zero from the floor ({kz_deg:.1f}°) contradicts the standing pose "
                f"(|κ| > {KNEE_ZERO_MAX_DEG:g}°): refused, standing pose kept"
            )
            kz = None
        else:
            q_wg = pad.trim(_apply_knee_jit(skeleton, pad(q_wg), kz))
            support = pad.trim(
                _chain_support_jit(skeleton, pad(q_wg), pad(stance, False), float(sampling_rate_hz))
            )
    return ChainSupport(q_wg, support, kz)
