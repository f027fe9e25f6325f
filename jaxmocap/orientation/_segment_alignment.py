"""Sensor-to-segment alignment of one trial as :func:`jaxmocap.process` applies it.

:func:`align_trial` turns the ``method`` of :class:`AlignmentConfig` into
``q_sensor_segment`` per placement (``q_world_segment = q_world_sensor ⊗ q_sensor_segment``):

- ``"none"``: sensor = segment; ``"sidecar"``: the sidecar's ``sensor_to_segment``
  (``q_segment_sensor``) as is;
- ``"standing"``: each segment's z vertical in the standing pose, one heading shared by all
  segments: the walking direction of the pelvis (:func:`walking_heading`) where the sidecar
  gives no nominal pelvis mounting, else that mounting's (:func:`standing_alignment`);
- ``"functional"`` (seven sensors): the hinge and long axes of
  :func:`jaxmocap.orientation.align_segments`, a backwards hinge sign flipped where the
  magnetometers say so, and one body heading at standing (the pelvis', or the mean of the leg
  segments' own headings) that the caller applies to ``q_world_sensor`` as
  :attr:`SegmentAlignment.heading_offset_rad`; the standing alignment where it fails.

Arrays are NumPy ``(T, P, ...)`` over ``placements`` (time first). ``pad``, where given, is
the trial's padding to its length bucket (``jaxmocap.pipeline._Pad``: ``pad(x, fill)`` pads
along time, ``pad.n`` and ``pad.n_pad`` are the lengths): :func:`align_segments` then runs on
the padded arrays with a validity mask (one compilation per bucket, the unpadded result to
rounding).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, NamedTuple

import equinox as eqx
import jax.numpy as jnp
import numpy as np

from .._conventions import PLACEMENTS
from .._rotations import quat_conj, quat_from_two_vectors, quat_mul, quat_normalize, quat_rotate
from ._alignment import align_segments
from ._heading_ties import heading_of

__all__ = [
    "ALIGNMENT_METHODS",
    "AlignmentConfig",
    "SegmentAlignment",
    "align_padded",
    "align_trial",
    "functional_alignment",
    "standing_alignment",
    "walking_heading",
    "walking_masks",
]

ALIGNMENT_METHODS = ("auto", "functional", "standing", "sidecar", "none")


class AlignmentConfig(eqx.Module):
    """The alignment stage of :func:`jaxmocap.process`: sensor-to-segment rotations and the
    body's heading (every field a static choice).

    Attributes:
        method: ``"auto"`` (default): for seven-sensor trials ``"standing"`` when the
            filter uses magnetometers (every segment's heading shared through the field, the
            forward axis from the walking direction) and ``"functional"`` without them;
            ``"none"`` for fewer placements (a tilt-only standing alignment of a lone sensor is
            worse than its own frame; ``q_world_segment`` is then ``q_world_sensor``).
            ``"functional"``: segment z from gravity in the standing pose, thigh/shank/foot y
            from their walking rotation axis, pelvis forward from the walking direction —
            :func:`jaxmocap.orientation.align_segments`; falls back to ``"standing"`` with a
            warning when there is no walking), ``"standing"`` (tilt from the standing pose, one
            shared heading through each sensor's 9-axis heading: the sidecar's nominal pelvis
            ``sensor_to_segment`` where given, else the walking direction of the pelvis,
            :func:`jaxmocap.orientation.align_segments`), ``"sidecar"`` (the sidecar's
            ``sensor_to_segment`` = ``q_segment_sensor`` as is) or ``"none"`` (sensor =
            segment).
        heading_reference: the body's heading at standing with the functional alignment:
            ``"legs"`` (default: the circular mean of the six leg segments' own headings, each
            from its own magnetometer and hinge-axis mounting, given to every segment; unit
            heading errors of a few degrees, from the magnetometer's soft-iron rotation and
            cross-axis errors that an ellipsoid fit cannot see, average out) or ``"pelvis"``
            (the pelvis unit's heading and its forward axis from the walking direction: one
            unit's heading error, not averaged).
        long_axis: thigh and shank long axes with the functional alignment: ``"standing"``
            (default: vertical in the standing pose) or ``"joint_centres"`` (through the joint
            centres from the acceleration constraint, :func:`jaxmocap.orientation.align_segments`).
        tie_headings: remove slow heading drift of each segment relative to the pelvis while
            walking (:func:`jaxmocap.orientation.tie_headings`; it reduces strong magnetic
            drift between segments and adds a small error where there is none). Seven-sensor
            trials only.
        standing_s: length of the still standing period at the start (s), the pose the
            alignment reads.
    """

    method: str = eqx.field(static=True, default="auto")
    heading_reference: str = eqx.field(static=True, default="legs")
    long_axis: str = eqx.field(static=True, default="standing")
    tie_headings: bool = eqx.field(static=True, default=False)
    standing_s: float = eqx.field(static=True, default=1.0)

    def __check_init__(self):
        if self.method not in ALIGNMENT_METHODS:
            raise ValueError(
                "AlignmentConfig.method: 'auto', 'functional', 'standing', 'sidecar' or 'none', "
                f"got {self.method!r}"
            )
        if self.heading_reference not in ("pelvis", "legs"):
            raise ValueError(
                "AlignmentConfig.heading_reference: 'pelvis' or 'legs', got "
                f"{self.heading_reference!r}"
            )
        if self.long_axis not in ("standing", "joint_centres"):
            raise ValueError(
                f"AlignmentConfig.long_axis: 'standing' or 'joint_centres', got {self.long_axis!r}"
            )
        if not float(self.standing_s) >= 0:
            raise ValueError(f"AlignmentConfig.standing_s: >= 0 s, got {self.standing_s!r}")


class SegmentAlignment(NamedTuple):
    """The alignment of one trial (see :func:`align_trial`).

    Attributes:
        q_sensor_segment: ``(P, 4)`` per placement, ``(w, x, y, z)``.
        heading_offset_rad: ``(P,)`` heading (rad, about the world vertical) by which each
            sensor's ``q_world_sensor`` is to be turned (left-multiplied) before
            ``q_sensor_segment`` applies (the functional alignment's shared heading); ``None``
            where nothing is to be turned.
        forward_heading_rad: the walking direction (world rad) that the standing alignment
            gave every segment, or ``None``.
        warnings: human-readable notes, in the order they arose.
    """

    q_sensor_segment: np.ndarray
    heading_offset_rad: np.ndarray | None
    forward_heading_rad: float | None
    warnings: tuple[str, ...]


def standing_alignment(
    q_ws: np.ndarray,
    placements: tuple[str, ...],
    nominal: Mapping[str, Any],
    n_stand: int,
    forward_heading_rad: float | None = None,
) -> np.ndarray:
    """``q_sensor_segment`` per placement ``(P, 4)`` from a standing pose.

    Each segment's z axis is made vertical at standing (the accelerometer-based tilt of the
    filter), and every segment is given one shared heading: ``forward_heading_rad`` (the
    body's forward direction in the world, e.g. the walking direction) where given, else the
    pelvis heading of the nominal mounting (sidecar ``sensor_to_segment`` =
    ``q_segment_sensor``, identity if absent), which also gives the starting guess.

    Args:
        q_ws: ``(T, P, 4)`` ``q_world_sensor``; the first ``n_stand`` samples are the standing
            pose.
    """
    q_mean = np.mean(q_ws[:n_stand] * np.sign(q_ws[:n_stand, :, :1]), axis=0)
    q_gs = np.array([nominal.get(p, [1.0, 0.0, 0.0, 0.0]) for p in placements], dtype=float)
    pelvis = placements.index("pelvis") if "pelvis" in placements else None
    forward = None if forward_heading_rad is None else np.asarray(float(forward_heading_rad))
    return np.asarray(_standing_core_jit(q_mean, q_gs, pelvis, forward))


def _standing_core(q_mean, q_gs, pelvis: int | None, forward):
    """The rotations of :func:`standing_alignment` (one compiled call instead of a few dozen
    eager operations): ``q_sensor_segment (P, 4)`` from the mean standing attitude."""
    q_stand = quat_normalize(q_mean)
    up = jnp.broadcast_to(jnp.asarray([0.0, 0.0, 1.0], q_stand.dtype), q_stand.shape[:-1] + (3,))
    q_wg = quat_mul(q_stand, quat_conj(q_gs))
    q_wg = quat_mul(quat_from_two_vectors(quat_rotate(q_wg, up), up), q_wg)
    psi = heading_of(q_wg)
    ref = forward if forward is not None else (None if pelvis is None else psi[pelvis])
    if ref is not None:
        d = ref - psi
        z = jnp.zeros_like(d)
        q_wg = quat_mul(jnp.stack([jnp.cos(d / 2), z, z, jnp.sin(d / 2)], -1), q_wg)
    return quat_mul(quat_conj(q_stand), q_wg)


_standing_core_jit = eqx.filter_jit(_standing_core)


def walking_masks(gyr: np.ndarray, placements: tuple[str, ...], n_stand: int):
    """Standing (the first ``n_stand`` samples) and walking (the left thigh turning faster than
    0.5 rad/s after them) masks ``(T,)`` for the alignment; ``gyr`` ``(T, P, 3)`` rad/s."""
    standing = np.zeros(gyr.shape[0], dtype=bool)
    standing[:n_stand] = True
    moving = np.linalg.norm(gyr[:, placements.index("thigh_l")], axis=-1) > 0.5
    return standing, ~standing & moving


def align_padded(
    q_ws: np.ndarray,
    acc: np.ndarray,
    gyr: np.ndarray,
    placements: tuple[str, ...],
    n_stand: int,
    pad: Any | None,
    **kwargs: Any,
):
    """:func:`jaxmocap.orientation.align_segments` on ``(T, P, ...)`` arrays, run on the
    arrays padded by ``pad`` with its validity mask (one compilation per length bucket, the
    unpadded result to rounding) or, with ``pad=None``, on the arrays as they are."""
    standing, walking = walking_masks(gyr, placements, n_stand)
    if pad is None:
        return align_segments(q_ws, acc, gyr, standing, walking, placements, **kwargs)
    return align_segments(
        pad(q_ws),
        pad(acc),
        pad(gyr),
        pad(standing, False),
        pad(walking, False),
        placements,
        valid=np.arange(pad.n_pad) < pad.n,
        **kwargs,
    )


def walking_heading(
    q_ws: np.ndarray,
    acc: np.ndarray,
    gyr: np.ndarray,
    placements: tuple[str, ...],
    n_stand: int,
    sampling_rate_hz: float,
    warnings: list[str],
    pad: Any | None = None,
) -> float | None:
    """World heading (rad) of the walking direction at standing, from the pelvis, or None.

    The pelvis' forward axis of :func:`jaxmocap.orientation.align_segments` (its acceleration
    coherent with its vertical bounce at step frequency, signed by the first strides), taken
    into the world through the pelvis' standing orientation; ``None`` (with a warning) where
    the trial has no walking to find it from. ``pad``: run on the trial padded to its length
    bucket with a validity mask (same result; see :func:`align_padded`).
    """
    try:
        al = align_padded(
            q_ws,
            acc,
            gyr,
            placements,
            n_stand,
            pad,
            knee_hinge=False,
            long_axis="standing",
            sampling_rate_hz=float(sampling_rate_hz),
        )
    except ValueError as err:
        warnings.append(f"walking direction not found ({err}): pelvis sensor axes used")
        return None
    k = placements.index("pelvis")
    if not bool(np.asarray(al.ok)[k]):
        warnings.append(
            "walking direction poorly defined (pelvis acceleration not coherent with the step): "
            "the body's forward axis may be off"
        )
    q_k = q_ws[:n_stand, k]
    q_stand = np.asarray(quat_normalize(np.mean(q_k * np.sign(q_k[:, :1]), axis=0)))
    q_seg = np.asarray(quat_mul(q_stand, np.asarray(al.q_sensor_segment)[k]))
    return float(np.asarray(heading_of(q_seg)))


def functional_alignment(
    q_ws: np.ndarray,
    acc: np.ndarray,
    gyr: np.ndarray,
    placements: tuple[str, ...],
    n_stand: int,
    sampling_rate_hz: float,
    *,
    long_axis: str,
    heading_reference: str,
    has_mag: bool,
    warnings: list[str],
    pad: Any | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """The functional alignment of a seven-sensor trial: ``(q_sensor_segment (P, 4),
    heading_offset_rad (P,))``; raises ``ValueError`` where
    :func:`jaxmocap.orientation.align_segments` cannot find the axes.

    ``heading_offset_rad`` turns each sensor to one shared heading at standing, as the standing
    alignment does: the pelvis' (``heading_reference="pelvis"``) or the circular mean of the
    six leg segments' own standing headings (``"legs"``). With magnetometers (``has_mag``), a
    leg segment whose forward axis at standing points more than 90° from the body's has its
    hinge sign flipped (180° about its long axis).
    """
    al = align_padded(
        q_ws,
        acc,
        gyr,
        placements,
        n_stand,
        pad,
        long_axis=long_axis,
        sampling_rate_hz=float(sampling_rate_hz),
    )
    q_sg = np.asarray(al.q_sensor_segment)
    # one shared heading at standing, as the standing alignment does
    off = np.asarray(al.heading_offset_rad)
    if has_mag:
        # the hinge axis' sign comes from the skew of the swing rotation, which a
        # near-sinusoidal thigh or a foot's heel-rocker can invert (seen on real fast
        # walks); with magnetometers each segment's forward at standing must agree
        # with the body's to within 90° (feet and knees point forward): flip the
        # segments that point backwards (180° about their long axis)
        back = np.abs(off) > np.pi / 2
        back[placements.index("pelvis")] = False
        if back.any():
            flip = np.array([0.0, 0.0, 0.0, 1.0])
            q_sg = np.where(back[:, None], np.asarray(quat_mul(q_sg, flip)), q_sg)
            off = np.where(back, np.angle(np.exp(1j * (off + np.pi))), off)
    if heading_reference == "legs":
        # each segment's own standing heading (own magnetometer, own mounting): the
        # body's heading is their mean over the six leg segments instead of the
        # pelvis unit's alone (unit heading errors are independent: they average)
        own = np.asarray(
            heading_of(quat_mul(q_ws[:n_stand], np.broadcast_to(q_sg, q_ws[:n_stand].shape)))
        )  # (n_stand, P)
        psi = np.angle(np.mean(np.exp(1j * own), axis=0))
        legs = [i for i, p in enumerate(placements) if p != "pelvis"]
        d = float(np.angle(np.mean(np.exp(1j * psi[legs])) * np.exp(-1j * psi[0])))
        off = off + d
    if not np.all(np.asarray(al.ok)):
        bad = [p for p, ok in zip(placements, np.asarray(al.ok)) if not ok]
        warnings.append(f"functional alignment: axis poorly defined for {bad}")
    return q_sg, off


def align_trial(
    mode: str,
    q_ws: np.ndarray,
    acc: np.ndarray,
    gyr: np.ndarray,
    placements: tuple[str, ...],
    n_stand: int,
    sampling_rate_hz: float,
    *,
    nominal: Mapping[str, Any],
    sensor_to_segment: Mapping[str, Any] | None,
    has_mag: bool,
    long_axis: str = "standing",
    heading_reference: str = "legs",
    standing_s: float = 1.0,
    pad: Any | None = None,
) -> SegmentAlignment:
    """The sensor-to-segment alignment ``mode`` of one trial (see the module docstring).

    Args:
        mode: ``"none"``, ``"sidecar"``, ``"functional"`` or ``"standing"`` (the
            ``method`` of :class:`AlignmentConfig`, ``"auto"`` already resolved);
            ``"functional"`` with fewer than the seven placements is ``"standing"``.
        q_ws: ``(T, P, 4)`` ``q_world_sensor``; acc, gyr: ``(T, P, 3)`` m/s², rad/s (sensor
            frames); the first ``n_stand`` samples are the standing pose; ``sampling_rate_hz``
            in Hz.
        nominal: the sidecar's nominal ``sensor_to_segment`` (``q_segment_sensor`` per
            placement; may be empty). sensor_to_segment: the sidecar's, for ``"sidecar"``.
        has_mag: whether the orientations used magnetometers (then every sensor's heading is
            shared through the field).
        long_axis, heading_reference: as in :class:`AlignmentConfig`.
        standing_s: the standing period (s), named in a warning where it is not still.
        pad: ``None``, or the trial's padding to its length bucket (module docstring).

    Returns:
        :class:`SegmentAlignment`. Raises ``ValueError`` for ``"sidecar"`` without a
        ``sensor_to_segment``.
    """
    warnings: list[str] = []
    off = None
    forward: float | None = None  # the walking direction (standing alignment), world rad
    if mode == "none":
        q_sg = np.tile([1.0, 0.0, 0.0, 0.0], (len(placements), 1))
    elif mode == "sidecar":
        if not sensor_to_segment:
            raise ValueError(
                "AlignmentConfig.method='sidecar' (--alignment sidecar) but the sidecar has no "
                "sensor_to_segment"
            )
        q_sg = np.asarray(
            quat_conj(np.array([sensor_to_segment.get(p, [1, 0, 0, 0]) for p in placements], float))
        )
    elif mode == "functional" and placements == PLACEMENTS:
        try:
            q_sg, off = functional_alignment(
                q_ws,
                acc,
                gyr,
                placements,
                n_stand,
                sampling_rate_hz,
                long_axis=long_axis,
                heading_reference=heading_reference,
                has_mag=has_mag,
                warnings=warnings,
                pad=pad,
            )
        except ValueError as err:
            warnings.append(f"functional alignment not possible ({err}); standing alignment used")
            q_sg = standing_alignment(q_ws, placements, nominal, n_stand)
    else:
        still = np.max(np.linalg.norm(gyr[:n_stand], axis=-1)) if n_stand > 1 else 0.0
        if still > 0.5:
            warnings.append(
                f"the first {standing_s:g} s are not still (|gyr| up to {still:.2f} rad/s): "
                "the standing alignment may be off"
            )
        if "pelvis" not in nominal and placements == PLACEMENTS:
            # no nominal mounting: the body's forward is the walking direction
            forward = walking_heading(
                q_ws, acc, gyr, placements, n_stand, sampling_rate_hz, warnings, pad
            )
        q_sg = standing_alignment(q_ws, placements, nominal, n_stand, forward)
    return SegmentAlignment(q_sg, off, forward, tuple(warnings))
