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
from ._root import (
    apply_knee_zero,
    chain_support_block,
    chain_support_first_side,
    chain_support_gate,
    fit_knee_zero,
    support_side,
)

__all__ = [
    "KNEE_ZERO_MAX_DEG",
    "ChainSupport",
    "chain_support_blocks",
    "chain_support_knee_zero",
    "support_contact",
    "support_side_blocks",
]

KNEE_ZERO_MAX_DEG = 10.0
"""Largest standing knee flexion (deg) a floor-fitted knee zero may give before it is refused."""

SCAN_BLOCK = 4096
"""Samples per call of the blocked support scans (:func:`support_contact`,
:func:`chain_support_blocks`): the scan state is carried from block to block, so each
compiles once for every trial length (the last block padded, the padding trimmed)."""

_support_side_jit = jax.jit(support_side)
_chain_support_block_jit = eqx.filter_jit(chain_support_block)
_first_side_jit = eqx.filter_jit(chain_support_first_side)


def _blocks(x: np.ndarray, block: int, fill: Any = None):
    """``x`` ``(T, ...)`` cut into ``(block, ...)`` pieces along time, the last padded by
    repeating its last sample (or with ``fill``): yields ``(start, piece)``."""
    for a in range(0, x.shape[0], block):
        part = x[a : a + block]
        m = part.shape[0]
        if m < block:
            widths = [(0, block - m)] + [(0, 0)] * (x.ndim - 1)
            part = (
                np.pad(part, widths, mode="edge")
                if fill is None
                else np.pad(part, widths, constant_values=fill)
            )
        yield a, part


def chain_support_blocks(
    skeleton: Skeleton,
    q_world_segment: np.ndarray,
    stance: np.ndarray,
    sampling_rate_hz: float,
    *,
    block: int | None = None,
) -> np.ndarray:
    """:func:`jaxmocap.displacement.chain_support` (default ``lead_s``, ``still_mps``) run in
    time blocks of ``block`` samples, as NumPy ``(T, 2)``.

    The hand-over scan is causal; its look-ahead (stance within ``lead_s``) is computed on the
    whole trial first (:func:`~._root.chain_support_gate`, integers) and each block gets the
    sample before it for the contact points' velocity, so consecutive blocks give the
    whole-array result while one compilation serves every trial length.
    """
    q = np.asarray(q_world_segment)
    st = np.asarray(stance) > 0.5
    t = q.shape[0]
    if q.ndim != 3 or q.shape[1:] != (7, 4) or st.shape != (t, 2):
        raise ValueError(
            f"chain_support: q_world_segment (T, 7, 4) and stance (T, 2) expected, got "
            f"{q.shape}, {st.shape}"
        )
    if not sampling_rate_hz > 0:
        raise ValueError(f"chain_support: sampling_rate_hz > 0 needed, got {sampling_rate_hz}")
    rate = float(sampling_rate_hz)
    block = SCAN_BLOCK if block is None else int(block)
    gate = chain_support_gate(st, rate)
    side = _first_side_jit(skeleton, q[:1])
    last = np.int32(-1)
    q_prev = q[:1]
    out = []
    gates = dict(_blocks(gate, block, False))
    stances = dict(_blocks(st, block, False))
    for a, q_blk in _blocks(q, block):
        q_ext = np.concatenate([q_prev, q_blk])
        sides, sup = _chain_support_block_jit(
            skeleton, q_ext, stances[a], gates[a], side, last, rate
        )
        m = min(block, t - a)
        sides = np.asarray(sides)
        side = last = sides[m - 1]
        q_prev = q_blk[m - 1 : m]
        out.append(np.asarray(sup)[:m])
    return np.concatenate(out)


_fit_knee_jit = eqx.filter_jit(fit_knee_zero)
_apply_knee_jit = eqx.filter_jit(apply_knee_zero)


def support_side_blocks(stance: np.ndarray) -> np.ndarray:
    """:func:`jaxmocap.displacement.support_side` of ``(T, 2)`` stance as NumPy ``(T,)``
    int32, in blocks of :data:`SCAN_BLOCK` samples with the support leg carried over (one
    compilation for every trial length; integers, so equal to one scan)."""
    st = np.asarray(stance) > 0.5
    sides, prev = [], np.int32(0)
    for a, part in _blocks(st, SCAN_BLOCK, False):
        m = min(SCAN_BLOCK, st.shape[0] - a)
        side_blk = np.asarray(_support_side_jit(part, prev))[:m]
        prev = side_blk[-1]
        sides.append(side_blk)
    return np.concatenate(sides)


def support_contact(stance: np.ndarray) -> np.ndarray:
    """Ground contact for the anchored chain from zero-velocity stance ``(T, 2)``.

    Zero-velocity detectors (SHOE, the accelerometer norm) find the foot-flat part of stance;
    a walking foot is on the ground longer (heel strike before, push-off on the toe after).
    The last foot found still keeps support until the other foot is found still, so some foot
    always carries the body (no flight in walking), and the chain's heel/toe points roll.
    """
    st = np.asarray(stance, dtype=bool)
    side = support_side_blocks(st)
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
        chain_support_blocks(skeleton, pad(q_wg), pad(stance, False), float(sampling_rate_hz))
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
                chain_support_blocks(
                    skeleton, pad(q_wg), pad(stance, False), float(sampling_rate_hz)
                )
            )
    return ChainSupport(q_wg, support, kz)
