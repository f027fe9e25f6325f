"""``process(trial, config) -> Result``: the stages of the data flow chained, nothing else.

load → (calibrate) → orient → align → kinematics → gait → displacement. Each stage is a pure
function of its own module; this file decides which ones run for the sensors a trial has:

- all seven placements: segment orientations, joint angles, stance from the feet, pelvis
  trajectory by the chosen method (default: the two foot INS placed through the chain),
  and each foot's trajectory from the chain;
- only foot sensors: stance and a zero-velocity-aided trajectory per foot (no pelvis);
- anything else: orientations only (and joint angles for the joints whose two segments exist).

Columns a trial's sensors cannot give are absent from the result, never filled with zeros.
"""

from __future__ import annotations

import dataclasses
import json
import math
import warnings
from pathlib import Path
from typing import Any, NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from . import gait as _gait
from ._conventions import JOINT_ANGLE_NAMES, JOINTS, PLACEMENTS
from ._kinematics import forward_kinematics, joint_angles
from ._notes import masked_samples_note, missing_outputs_note
from ._rotations import quat_canonical, quat_mul, quat_normalize
from ._skeleton import Skeleton, default_skeleton, skeleton_from_dict
from ._trial import Trial
from ._trial_record import TrialRecord, trial_record
from .displacement import (
    DISPLACEMENT_METHODS as DISPLACEMENT_METHODS,  # importable from here
)
from .displacement import (
    DisplacementConfig,
    FusedConfig,
    fk_displacement,
    fused_displacement,
    paper_displacement,
    signed_displacement,
    smooth_trial,
)
from .displacement._foot_ins import foot_ins_trajectories
from .displacement._fused import (
    FusedTrajectory,
    fused_block,
    fused_block_start,
    fused_mag_reference,
    fused_mag_stats,
)
from .displacement._root import chain_methods_block, chain_methods_start
from .displacement._stride_heading import stride_heading_offsets
from .displacement._summary import displacement_method_summary, summary
from .displacement._summary import walked_distance as walked_distance  # importable from here
from .displacement._support import KNEE_ZERO_MAX_DEG as KNEE_ZERO_MAX_DEG  # importable here
from .displacement._support import chain_support_knee_zero, support_contact, support_side_blocks
from .gait._contact import StanceConfig, contact_from_events, zero_velocity_stance
from .orientation import ORIENTATION_PRESETS, SmootherConfig, heading_of
from .orientation._segment_alignment import AlignmentConfig, align_trial
from .orientation._trial_orientation import orient_trial, orientation_config, orientation_inputs

__all__ = [
    "ProcessConfig",
    "Result",
    "process",
    "process_batch",
    "result_columns",
    "write_results",
    "summary",
]

# the flat keywords of ProcessConfig before its stage configs: keyword -> (stage, field)
_FLAT_KEYWORDS = {
    "shoe": ("stance", "shoe"),
    "paper": ("stance", "paper"),
    "adaptive": ("stance", "adaptive"),
    "all_displacements": ("displacement", "all_methods"),
    "support": ("displacement", "support"),
    "knee_zero": ("displacement", "knee_zero"),
    "flat_ground": ("displacement", "flat_ground"),
    "foot_heading": ("displacement", "foot_heading"),
    "zupt": ("displacement", "zupt"),
    "fused": ("displacement", "fused"),
    "tie_headings": ("alignment", "tie_headings"),
    "heading_reference": ("alignment", "heading_reference"),
    "long_axis": ("alignment", "long_axis"),
    "standing_s": ("alignment", "standing_s"),
}
_STAGES = {"alignment": AlignmentConfig, "stance": StanceConfig, "displacement": DisplacementConfig}


def _flat_reader(name: str, stage: str, field: str) -> property:
    def read(self):
        warnings.warn(
            f"ProcessConfig.{name} is deprecated: read ProcessConfig.{stage}.{field}",
            FutureWarning,
            stacklevel=3,  # past equinox's __getattribute__
        )
        return getattr(getattr(self, stage), field)

    return property(read, doc=f"Deprecated: ``{stage}.{field}``.")


class ProcessConfig(eqx.Module):
    """What :func:`process` runs: one config per stage. Choices are static; gains and
    thresholds are traced leaves.

    ``ProcessConfig(orientation="vqf", alignment=AlignmentConfig(method="functional"),
    stance=StanceConfig(method="shoe"), displacement=DisplacementConfig(knee_zero="floor"))``.
    The flat keywords of earlier versions (``ProcessConfig(stance="shoe", knee_zero="floor")``,
    a method name for ``alignment``, ``stance`` or ``displacement``, and ``shoe``, ``paper``,
    ``adaptive``, ``all_displacements``, ``support``, ``knee_zero``, ``flat_ground``,
    ``foot_heading``, ``zupt``, ``fused``, ``tie_headings``, ``heading_reference``,
    ``long_axis``, ``standing_s``) still build the same config, with a ``FutureWarning`` that
    gives the new spelling.

    Attributes:
        orientation: a filter config of :mod:`jaxmocap.orientation` with its gains (run
            causally over all sensors at once), a :class:`jaxmocap.orientation.SmootherConfig`
            (the offline smoother, run per sensor), a preset name of
            :data:`jaxmocap.orientation.ORIENTATION_PRESETS` (``"vqf"``, ``"vqf_tuned"``,
            ``"smoother"``), or ``"auto"`` (default): the smoother for a single-sensor trial
            (BROAD through ``process``: see ``benchmarks/results/bench_single_sensor.md``),
            ``VqfConfig()`` otherwise (the smoother's position prior assumes bounded motion,
            not a walk). The magnetometer is used where every sensor has one.
        use_mag: ``False`` makes whichever orientation config is chosen (a preset, ``"auto"``
            or one given) 6-axis; ``True`` (default) leaves it as configured.
        alignment: :class:`jaxmocap.orientation.AlignmentConfig`: sensor-to-segment alignment
            (method, heading reference, long axis, heading ties, standing period).
        stance: :class:`jaxmocap.gait.StanceConfig`: the zero-velocity stance detector and
            its parameters.
        displacement: :class:`jaxmocap.displacement.DisplacementConfig`: the pelvis
            trajectory method, the chain's support and knee zero, the foot INS parameters.
    """

    orientation: Any = "auto"
    use_mag: bool = eqx.field(static=True, default=True)
    alignment: AlignmentConfig = AlignmentConfig()
    stance: StanceConfig = StanceConfig()
    displacement: DisplacementConfig = DisplacementConfig()

    def __init__(
        self,
        orientation: Any = "auto",
        use_mag: bool = True,
        alignment: AlignmentConfig | str | None = None,
        stance: StanceConfig | str | None = None,
        displacement: DisplacementConfig | str | None = None,
        **flat: Any,
    ):
        unknown = sorted(set(flat) - set(_FLAT_KEYWORDS))
        if unknown:
            raise TypeError(f"ProcessConfig got unexpected keyword argument(s) {unknown}")
        given = {"alignment": alignment, "stance": stance, "displacement": displacement}
        moved: dict[str, dict[str, Any]] = {k: {} for k in _STAGES}
        for stage, value in given.items():
            if isinstance(value, str):  # the old flat spelling: a method name
                moved[stage]["method"] = value
            elif value is not None and not isinstance(value, _STAGES[stage]):
                raise TypeError(
                    f"ProcessConfig.{stage}: a {_STAGES[stage].__name__}, got "
                    f"{type(value).__name__}"
                )
        for name, value in flat.items():
            stage, field = _FLAT_KEYWORDS[name]
            moved[stage][field] = value
        self.orientation = orientation
        self.use_mag = use_mag
        for stage, cls in _STAGES.items():
            base = given[stage] if isinstance(given[stage], cls) else cls()
            if moved[stage]:  # built (and so checked) before the warning
                base = dataclasses.replace(base, **moved[stage])
            setattr(self, stage, base)
        if any(moved.values()):  # the caller's frame: past equinox's __call__
            warnings.warn(_new_spelling(given, moved), FutureWarning, stacklevel=4)

    def __check_init__(self):
        if isinstance(self.orientation, str) and self.orientation not in (
            "auto",
            *ORIENTATION_PRESETS,
        ):
            raise ValueError(
                f"ProcessConfig.orientation: a filter config, 'auto' or one of the presets "
                f"{', '.join(ORIENTATION_PRESETS)}; got {self.orientation!r}"
            )


for _name, (_stage, _field) in _FLAT_KEYWORDS.items():  # the flat names still read, warned
    setattr(ProcessConfig, _name, _flat_reader(_name, _stage, _field))
del _name, _stage, _field


def _new_spelling(given: dict[str, Any], moved: dict[str, dict[str, Any]]) -> str:
    """The deprecation message of flat :class:`ProcessConfig` keywords: the new spelling."""
    parts = []
    for stage, cls in _STAGES.items():
        if not moved[stage]:
            continue
        kw = ", ".join(f"{k}={v!r}" for k, v in moved[stage].items())
        base = "" if not isinstance(given[stage], cls) else " (on the one given)"
        parts.append(f"{stage}={cls.__name__}({kw}){base}")
    return (
        "ProcessConfig's flat keywords are deprecated and will go: write ProcessConfig("
        + ", ".join(parts)
        + ") (AlignmentConfig from jaxmocap.orientation, StanceConfig from jaxmocap.gait, "
        "DisplacementConfig from jaxmocap.displacement; all three also from jaxmocap)"
    )


@dataclasses.dataclass(frozen=True)
class Result:
    """Per-trial results (NumPy arrays; ``None`` where the trial's sensors cannot give it).

    Attributes:
        time_s: ``(T,)``.
        placements: placements with sensors, the order of the orientation arrays.
        q_world_sensor, q_world_segment: ``(T, P, 4)``.
        joint_angles_deg: ``(T, 6, 3)`` clinical angles (flexion, adduction, rotation) or None.
        contact: ``(T, 2)`` bool ``[left, right]`` or None.
        phase: ``(T,)`` int (see :data:`jaxmocap.gait.PHASE_NAMES`) or None.
        pelvis_m: ``(T, 3)`` world pelvis trajectory of the chosen method, or None.
        heading_rad: ``(T,)`` pelvis heading, or None.
        feet_m: ``(T, 2, 3)`` foot trajectories (ankle from the chain, or foot INS), or None.
        displacements: method name → ``(T, 2|3)`` trajectories, for comparison.
        summary: JSON-serialisable summary (distance, final position, strides, cadence, ...).
        warnings: human-readable warnings.
    """

    time_s: np.ndarray
    placements: tuple[str, ...]
    q_world_sensor: np.ndarray
    q_world_segment: np.ndarray
    joint_angles_deg: np.ndarray | None
    contact: np.ndarray | None
    phase: np.ndarray | None
    pelvis_m: np.ndarray | None
    heading_rad: np.ndarray | None
    feet_m: np.ndarray | None
    displacements: dict[str, np.ndarray]
    summary: dict[str, Any]
    warnings: tuple[str, ...]
    contact_sides: tuple[str, ...] = ("l", "r")


# --------------------------------------------------------------------------------------------
# stages
# --------------------------------------------------------------------------------------------


_phase_jit = jax.jit(_gait.gait_phase)
_joint_angles_jit = jax.jit(joint_angles)
_heading_jit = jax.jit(heading_of)


@eqx.filter_jit
def _chain_methods_jit(sk, q_world_segment, fk_support, support, flat_ground: bool):
    """The chain methods of the displacement stage in one compiled call over the whole trial:
    ``{"fk": (T, 3), "signed", "paper", "paper_abs": (T, 2)}`` pelvis trajectories; ``fk``
    anchored on ``fk_support``, the others on ``support`` (the reference of
    :func:`_chain_methods`, which the pipeline runs)."""
    fk = fk_displacement(sk, q_world_segment, fk_support, flat_ground=flat_ground)
    return {
        "fk": fk.pelvis_m,
        "signed": signed_displacement(sk, q_world_segment, support),
        "paper": paper_displacement(sk, q_world_segment, support, mode="printed"),
        "paper_abs": paper_displacement(sk, q_world_segment, support, mode="abs"),
    }


_chain_start_jit = eqx.filter_jit(chain_methods_start)
_chain_block_jit = eqx.filter_jit(chain_methods_block)


def _chain_methods(sk, q_world_segment, fk_support, support, flat_ground: bool):
    """:func:`_chain_methods_jit` as NumPy, in time blocks of :data:`POINTWISE_BLOCK` samples
    with each method's state carried over (:func:`~.displacement._root.chain_methods_block`):
    one compilation for every trial length. The planar methods' support leg comes from the
    whole trial first (:func:`~.displacement._support.support_side_blocks`); the last block is
    padded by repeating the last sample and trimmed. Equal to the whole-array call, up to the
    rounding of the planar methods' running sums (restarted at each block)."""
    q = np.asarray(q_world_segment)
    fk_st = np.asarray(fk_support)
    n, blk = q.shape[0], POINTWISE_BLOCK
    side = support_side_blocks(np.asarray(support))

    def piece(x, a, m):
        part = x[a : a + m]
        if part.shape[0] < m:
            part = np.concatenate([part, np.repeat(part[-1:], m - part.shape[0], axis=0)])
        return part

    state = _chain_start_jit(sk, q[:1], fk_st[:1])
    outs = []
    for a in range(0, n, blk):
        m = min(blk, n - a)
        state, out = _chain_block_jit(
            sk,
            state,
            piece(q, a, blk + 1),
            piece(fk_st, a, blk),
            piece(side, a, blk + 1),
            flat_ground=flat_ground,
        )
        outs.append({k: np.asarray(v)[:m] for k, v in out.items()})
    return {k: np.concatenate([o[k] for o in outs]) for k in outs[0]}


_quat_mul_jit = jax.jit(quat_mul)


@jax.jit
def _canonical_mul_jit(q_a, q_b):
    return quat_canonical(quat_mul(q_a, q_b))


# the time-indexed argument first, for _pointwise
@jax.jit
def _left_mul_jit(q, q_left):
    return quat_mul(q_left, q)


@jax.jit
def _normalized_left_mul_jit(q, q_left):
    return quat_normalize(quat_mul(q_left, q))


@eqx.filter_jit
def _ankles_jit(q_world_segment, pelvis_m, sk):
    return forward_kinematics(sk, q_world_segment, pelvis_m).ankle


POINTWISE_BLOCK = 4096
"""Samples per call of the pointwise stages (:func:`_pointwise`)."""


def _pointwise(fn, timed: tuple, *const, **static):
    """``fn(*timed, *const, **static)`` of a function that is pointwise along time (axis 0 of
    every array of ``timed``; ``const`` and ``static`` are the same for every sample), as NumPy.

    The time axis runs in blocks of :data:`POINTWISE_BLOCK` samples (the last one padded by
    repeating its last sample and trimmed), so the jitted ``fn`` compiles once per static
    configuration and channel layout, not once per trial length or length bucket: a cohort's
    quaternion products, joint angles, headings and phases compile once in all. Each sample's
    value is that of the whole-array call (the same elementwise operations)."""
    arrs = [np.asarray(x) for x in timed]
    n = arrs[0].shape[0]
    blk = POINTWISE_BLOCK
    outs = []
    for a in range(0, n, blk):
        part = [x[a : a + blk] for x in arrs]
        m = part[0].shape[0]
        if m < blk:
            part = [np.concatenate([x, np.repeat(x[-1:], blk - m, axis=0)]) for x in part]
        outs.append(jax.tree.map(lambda y, m=m: np.asarray(y)[:m], fn(*part, *const, **static)))
    if len(outs) == 1:
        return outs[0]
    return jax.tree.map(lambda *ys: np.concatenate(ys, axis=0), *outs)


BUCKET_RATIO = 1.25
"""Ratio of consecutive length buckets (:func:`bucket_length`): padding costs at most 25 %."""
BUCKET_MIN = 256
"""The smallest bucket (samples)."""


STANCE_MIN = 1024
"""The shortest padded length of the stance detectors in a cohort (:func:`stance_length`)."""


def stance_length(n: int) -> int:
    """The length an ``n``-sample trial's stance detection runs at in a cohort: the smallest
    power of two ``>= max(n, STANCE_MIN)``.

    The detectors look at the whole trial (the adaptive one's stride period and threshold),
    so they cannot run in time blocks; padded (and masked) to powers of two they compile once
    per doubling of the trial length instead of once per length bucket, and the masked result
    does not depend on the padding (it equals the unpadded trial's). Their cost is small
    beside the filters', so the padding (up to twice the samples) costs little."""
    if n < 1:
        raise ValueError(f"stance_length: n >= 1 samples, got {n}")
    return 1 << (max(int(n), STANCE_MIN) - 1).bit_length()


def bucket_length(n: int, ratio: float = BUCKET_RATIO, base: int = BUCKET_MIN) -> int:
    """The length bucket of an ``n``-sample trial: the smallest of ``base, ⌈base·ratio⌉₆₄, ...``
    (each the previous times ``ratio``, rounded up to a multiple of 64 samples) that is ``≥ n``.

    Trials of one bucket are padded to the same length, so each jitted stage compiles once per
    bucket (about ``log(T_max / T_min) / log(ratio)`` compilations for a cohort) instead of once
    per distinct trial length.
    """
    if n < 1:
        raise ValueError(f"bucket_length: n >= 1 samples, got {n}")
    b = int(base)
    while b < n:
        b = max(b + 64, int(-(-math.ceil(b * ratio) // 64) * 64))
    return b


@dataclasses.dataclass(frozen=True)
class _Pad:
    """Pad arrays at the end, along time (axis 0), from ``n`` to ``n_pad`` samples, and trim.

    Only the causal stages (the orientation filter, the foot INS and fused filters, the chain's
    support scan, the anchored chain) and pointwise ones run on padded arrays as they are:
    nothing before the end depends on what comes after it. Stages that look ahead or aggregate
    over the trial (stance windows, the knee-zero fit) take :attr:`valid`. Padding repeats the
    last sample (finite, still) and stance is padded ``False`` (no zero-velocity update there).
    """

    n: int
    n_pad: int
    masked: bool = False

    @property
    def valid(self) -> np.ndarray | None:
        """``(n_pad,)`` bool, ``True`` on the trial's samples; ``None`` when nothing is padded
        and not :attr:`masked` (the stages then run their unmasked code, exactly as without
        bucketing). ``masked``: the mask even where nothing is padded, so that every trial of
        one padded length runs the same (masked) compiled code."""
        if self.n_pad == self.n and not self.masked:
            return None
        return np.arange(self.n_pad) < self.n

    def __call__(self, x, fill: Any = None):
        """``x`` ``(n, ...)`` padded to ``(n_pad, ...)``: last sample repeated, or ``fill``."""
        if x is None or self.n_pad == self.n:
            return x
        x = np.asarray(x)
        widths = [(0, self.n_pad - self.n)] + [(0, 0)] * (x.ndim - 1)
        if fill is None:
            return np.pad(x, widths, mode="edge")
        return np.pad(x, widths, mode="constant", constant_values=fill)

    def trim(self, x):
        """The trial's ``n`` samples of a padded ``(n_pad, ...)`` result (NumPy)."""
        return None if x is None else np.asarray(x)[: self.n]


def _orientation_config(config: ProcessConfig, n_placements: int) -> Any:
    """The orientation config that ``config.orientation`` names for a trial of
    ``n_placements`` sensors (``"auto"``: the smoother for one sensor, else ``VqfConfig()``;
    :func:`jaxmocap.orientation._trial_orientation.orientation_config`)."""
    return orientation_config(config.orientation, config.use_mag, n_placements)


def _skeleton_for(trial: Trial, warnings: list[str], record: TrialRecord | None = None) -> Skeleton:
    """The skeleton of the trial's subject: its measured segment lengths (any subset), else
    its height through anthropometric ratios, else a 1.75 m default (with a warning)."""
    rec = trial_record(trial) if record is None else record
    lengths = dict(rec.segment_lengths_m)
    height = rec.height_m
    if lengths:
        # any subset: the rest from anthropometric ratios, said in the result's warnings
        return skeleton_from_dict(lengths, height_m=height, notes=warnings)
    if height:
        return default_skeleton(float(height))
    warnings.append(
        "no subject height or segment lengths in the sidecar: using a 1.75 m default skeleton "
        "(displacement scales with leg length; give subject.height_m)"
    )
    return default_skeleton(1.75)


def _stance(
    config: ProcessConfig,
    trial: Trial,
    sampling_rate_hz: float,
    warnings: list[str],
    pad: _Pad | None = None,
) -> np.ndarray | None:
    """Zero-velocity stance ``(T, 2)`` of ``config.stance`` (or ``None`` without foot sensors):
    :func:`jaxmocap.gait._contact.zero_velocity_stance` on the trial padded by ``pad``."""
    pad = _Pad(trial.n_samples, trial.n_samples) if pad is None else pad
    return zero_velocity_stance(
        trial,
        config.stance.method,
        sampling_rate_hz,
        warnings,
        pad,
        shoe=config.stance.shoe,
        paper=config.stance.paper,
        adaptive=config.stance.adaptive,
    )


class _Request(NamedTuple):
    """A heavy jitted call of one trial's chain, which a driver may batch across trials:
    ``fn(*args, **kwargs)`` (``fn`` un-jitted; :data:`_BLOCKED` holds its batched runner)."""

    fn: Any
    args: tuple
    kwargs: dict


FUSED_BLOCK = 1024
"""Samples per call of the blocked foot INS (:func:`_fused_trials`): one compilation per
static configuration and batch width serves every trial length."""


def _fused_step(sk, state, first, q, acc, gyr, stance, dt, start_kw, kw):
    """One block of the foot INS (:func:`~.displacement._fused.fused_block`), started afresh
    (:func:`~.displacement._fused.fused_block_start` from this block's first sample, with
    ``start_kw``) where ``first`` is true: the first block and the later ones share one
    compiled function."""
    fresh = fused_block_start(sk, q, stance, dt, **start_kw, **kw)
    state = jax.tree.map(lambda a, b: jnp.where(first, a, b), fresh, state)
    return fused_block(sk, state, q, acc, gyr, stance, dt, **kw)


_fused_step_jit = eqx.filter_jit(_fused_step)
_fused_step_vmap = eqx.filter_jit(eqx.filter_vmap(_fused_step))
_fused_mag_stats_jit = jax.jit(fused_mag_stats)

# fused_displacement's time-indexed arguments: positions 1-5 (q, acc, gyr, stance, dt) and
# these keywords; the rest (skeleton, sensor offset, config, floor, start) are per trial
_FUSED_TIMED_KW = ("q_world_sensor_feet", "mag_feet")


def _edge_pad(x: np.ndarray, n: int) -> np.ndarray:
    """``x`` along axis 0 to ``n`` samples, its last sample repeated."""
    if x.shape[0] == n:
        return x
    return np.concatenate([x, np.repeat(x[-1:], n - x.shape[0], axis=0)])


def _fused_trials(reqs: list[_Request]) -> list[FusedTrajectory]:
    """:func:`~jaxmocap.displacement.fused_displacement` of each request (one static
    configuration; trials of any lengths) in time blocks of :data:`FUSED_BLOCK` samples, the
    filter state carried from block to block (:func:`~.displacement._fused.fused_block`),
    vmapped over the requests where there are several (padded with copies of the last to one
    of a few batch widths, :func:`~jaxmocap._bucket.batch_width`: at most 25 % more).

    Every trial is padded at the end to the group's whole number of blocks by repeating its
    last sample: the filter is causal, so nothing before a trial's end sees its padding. With
    ``use_mag_heading`` the magnetometer reference (medians over the whole trial) is taken
    first (:func:`~.displacement._fused.fused_mag_reference`). Equal to the whole-trial call
    to float64 rounding (the same operations in the same order, compiled in blocks)."""
    n_req = len(reqs)
    blk = FUSED_BLOCK
    lengths = [int(np.shape(r.args[1])[0]) for r in reqs]
    n_all = -(-max(lengths) // blk) * blk
    items = []
    for r, n in zip(reqs, lengths):
        sk, *timed = r.args
        kw = dict(r.kwargs)
        cfg = kw.get("config", FusedConfig())
        timed = [np.asarray(x) for x in timed]
        timed[4] = np.broadcast_to(timed[4], (n,))  # dt: scalar or (T,)
        tkw = {k: kw.pop(k) for k in _FUSED_TIMED_KW if kw.get(k) is not None}
        tkw = {k: np.asarray(v) for k, v in tkw.items()}
        if cfg.use_mag_heading:
            q_sf = tkw.get("q_world_sensor_feet", timed[0][:, [3, 6]])
            stats = _pointwise(_fused_mag_stats_jit, (timed[1], tkw["mag_feet"], q_sf))
            ref, off = fused_mag_reference(*stats, timed[3], timed[4], cfg)
            start_kw = {"mag_ref": ref, "mag_offset": off}
        else:
            start_kw = {}
        timed = [_edge_pad(x, n_all) for x in timed]
        tkw = {k: _edge_pad(v, n_all) for k, v in tkw.items()}
        items.append((sk, timed, tkw, kw, start_kw))
    from ._bucket import batch_width

    width = batch_width(n_req)
    items += [items[-1]] * (width - n_req)

    def call(item, a):
        sk, timed, tkw, kw, start_kw = item
        seg = {k: v[a : a + blk] for k, v in tkw.items()}
        bkw = {k: v for k, v in kw.items() if k in ("config", "sensor_offset_m")}
        skw = {k: v for k, v in kw.items() if k in ("floor_z_m", "start_xy")}
        first = np.asarray(a == 0)
        return (sk, first, *(x[a : a + blk] for x in timed), {**skw, **start_kw}, {**bkw, **seg})

    def split(args):
        sk, first, *rest = args
        return sk, first, rest

    # the state before the first block: any values of the right shapes (replaced there)
    sk0, first0, rest0 = split(call(items[0], 0))
    shapes = eqx.filter_eval_shape(
        lambda *r: fused_block_start(sk0, r[0], r[3], r[4], **r[5], **r[6]), *rest0
    )
    state = jax.tree.map(lambda x: np.zeros(x.shape, x.dtype), shapes)
    if width > 1:
        state = jax.tree.map(lambda x: np.stack([x] * width), state)
    outs = []
    for a in range(0, n_all, blk):
        if width == 1:
            sk, first, rest = split(call(items[0], a))
            state, out = _fused_step_jit(sk, state, first, *rest)
        else:
            sk, first, rest = split(_stack_calls([((call(it, a)), {}) for it in items])[0])
            state, out = _fused_step_vmap(sk, state, first, *rest)
        outs.append(jax.tree.map(np.asarray, out))
    if width == 1:
        res = [FusedTrajectory(*(np.concatenate([o[k] for o in outs]) for k in range(5)))]
    else:
        cat = [np.concatenate([o[k] for o in outs], axis=1) for k in range(5)]
        res = [FusedTrajectory(*(c[i] for c in cat)) for i in range(n_req)]
    return [FusedTrajectory(*(x[:n] for x in r)) for r, n in zip(res, lengths)]


def _stack_calls(calls: list[tuple[tuple, dict]]) -> tuple[tuple, dict]:
    """The ``(args, kwargs)`` of several calls of one static structure as one call's, their
    array leaves stacked along a new leading axis (the other leaves are the first call's)."""
    leaves0, tree = jax.tree.flatten(calls[0])
    cols = [jax.tree.flatten(c)[0] for c in calls]
    stacked = [
        np.stack([np.asarray(c[k]) for c in cols])
        if isinstance(leaves0[k], (np.ndarray, jax.Array))
        else leaves0[k]
        for k in range(len(leaves0))
    ]
    return jax.tree.unflatten(tree, stacked)


_BLOCKED = {fused_displacement: _fused_trials}


def _request_key(req: _Request):
    """Requests with equal keys can run as one vmapped call: same function, same static
    configuration (tree structure, non-array leaves) and same array shapes and dtypes (for a
    function run in time blocks, :data:`_BLOCKED`, the shapes apart from the time axis)."""
    leaves, tree = jax.tree.flatten((req.args, req.kwargs))
    n_time = int(np.shape(req.args[1])[0]) if req.fn in _BLOCKED else None

    def shape(x):
        sh = np.shape(x)
        return ("T", *sh[1:]) if n_time is not None and sh[:1] == (n_time,) else sh

    sig = tuple(
        (shape(x), np.dtype(x.dtype).str)
        if isinstance(x, (np.ndarray, jax.Array))
        else ("value", type(x).__name__, repr(x))
        for x in leaves
    )
    return req.fn, tree, sig


def _run_batched(reqs: list[_Request]) -> list[Any]:
    """Results of requests that share a :func:`_request_key`, through the function's runner
    in time blocks (:data:`_BLOCKED`: one compilation per batch width, any trial lengths)."""
    fn = reqs[0].fn
    if fn not in _BLOCKED:
        raise TypeError(f"_run_batched: no batched runner for {getattr(fn, '__name__', fn)!r}")
    return _BLOCKED[fn](reqs)


def process(
    trial: Trial,
    config: ProcessConfig = ProcessConfig(),
    *,
    bucket: bool = False,
    _q_world_sensor: np.ndarray | None = None,
) -> Result:
    """Run the whole chain on one trial (see the module docstring for what runs when).

    Args:
        trial: a :class:`jaxmocap.Trial` (e.g. from :func:`jaxmocap.io.read_trial`).
        config: :class:`ProcessConfig`.
        bucket: pad the jitted stages' inputs at the end to :func:`bucket_length` samples
            (masked where a stage looks ahead or aggregates), so that trials of similar
            lengths share compiled code; the results are those of the unpadded trial (to
            rounding). For cohorts (:func:`jaxmocap.process_cohort` sets it).
        _q_world_sensor: private: ``(T, P, 4)`` orientations already computed by this
            trial's causal filter (the cohort runner's batched, sharded call over a bucket,
            :func:`jaxmocap._bucket.bucket_orientations`), used instead of running it here.

    Returns:
        :class:`Result`. Raises ``ValueError`` naming the problem for unusable input (no
        sensors, too few samples, non-finite samples outside the masks).
    """
    steps = _process_steps(trial, config, bucket=bucket, _q_world_sensor=_q_world_sensor)
    try:
        req = next(steps)
        while True:
            req = steps.send(_run_batched([req])[0])
    except StopIteration as done:
        return done.value


def process_batch(
    trials: list[Trial],
    config: ProcessConfig = ProcessConfig(),
    *,
    bucket: bool = True,
    q_world_sensors: list[np.ndarray | None] | None = None,
) -> list[Result | Exception]:
    """:func:`process` of several trials, their heavy stages (the foot INS) in one vmapped
    call per group of trials whose static choices agree (the foot INS runs in time blocks,
    :func:`_fused_trials`, so trials of any lengths share a call).

    Each trial's chain runs as in :func:`process` up to a heavy call; the calls of all trials
    are then grouped and run together, and every chain goes on with its result. The results
    equal :func:`process`'s to rounding.

    Returns:
        Per trial, its :class:`Result`, or the exception that stopped its chain (the other
        trials go on).
    """
    qs = q_world_sensors if q_world_sensors is not None else [None] * len(trials)
    out: list[Any] = [None] * len(trials)
    pending: dict[int, tuple[Any, _Request]] = {}

    def advance(i: int, gen, value=None, first=False) -> None:
        try:
            req = next(gen) if first else gen.send(value)
        except StopIteration as done:
            out[i] = done.value
        except Exception as err:  # noqa: BLE001 - one trial's failure is its own
            out[i] = err
        else:
            pending[i] = (gen, req)

    for i, (trial, q) in enumerate(zip(trials, qs)):
        advance(i, _process_steps(trial, config, bucket=bucket, _q_world_sensor=q), first=True)
    while pending:
        groups: dict[Any, list[int]] = {}
        for i, (_, req) in pending.items():
            groups.setdefault(_request_key(req), []).append(i)
        for members in groups.values():
            batch = {i: pending.pop(i) for i in members}
            try:
                results = _run_batched([req for _, req in batch.values()])
            except Exception:  # noqa: BLE001 - then each alone, errors by trial
                results = []
                for _, req in batch.values():
                    try:
                        results.append(_run_batched([req])[0])
                    except Exception as e:  # noqa: BLE001
                        results.append(e)
            for (i, (gen, _)), res in zip(batch.items(), results):
                if isinstance(res, Exception):
                    gen.close()
                    out[i] = res
                else:
                    advance(i, gen, res)
    return out


def _process_steps(
    trial: Trial,
    config: ProcessConfig = ProcessConfig(),
    *,
    bucket: bool = False,
    _q_world_sensor: np.ndarray | None = None,
):
    """The chain of :func:`process` as a generator: it yields each :class:`_Request` (a
    heavy call a driver may batch across trials), is sent its result, and returns the
    :class:`Result` (arguments as there).
    """
    warnings: list[str] = []
    placements = tuple(p for p in PLACEMENTS if p in trial.sensors)
    if not placements:
        raise ValueError(
            f"trial has no sensors of the lower-body placements {PLACEMENTS}; it has "
            f"{list(trial.sensors)} (rename them, e.g. with the dataset reader's placement=)"
        )
    t = np.asarray(trial.time_s, dtype=float)
    if t.size < 10:
        raise ValueError(f"trial has only {t.size} samples")
    record = trial_record(trial)  # the sidecar, parsed and checked once, before any filter
    pad = _Pad(t.size, bucket_length(t.size) if bucket else t.size)
    apad = pad if bucket else None  # the alignment's spectra take a validity mask
    rate = trial.sampling_rate_hz
    dt = np.diff(t, prepend=t[0] - 1.0 / rate)
    for p in placements:
        m = np.asarray(trial.mask[p])
        note = masked_samples_note(p, m, t, trial.meta, trial.sensors[p].mag is not None)
        if note is not None:  # says file, columns, samples and what was done
            warnings.append(note)
        for k in ("acc", "gyr"):
            arr = np.asarray(getattr(trial.sensors[p], k))
            bad = ~np.isfinite(arr).all(axis=1)
            if bad.any():
                raise ValueError(f"{p}_{k}: non-finite value at sample {int(np.argmax(bad))}")

    # --- orientation: one batched filter run over all sensors (batch inside the scan carry)
    ocfg, acc, gyr, mag = orientation_inputs(
        trial, config.orientation, config.use_mag, placements, warnings
    )
    if _q_world_sensor is not None:  # the cohort runner's batched call over the bucket
        q_ws = np.asarray(_q_world_sensor)
        if q_ws.shape != (t.size, len(placements), 4):
            raise ValueError(
                f"_q_world_sensor must be (T, P, 4) = {(t.size, len(placements), 4)}, got "
                f"{q_ws.shape}"
            )
    elif isinstance(ocfg, SmootherConfig):  # non-causal: pads to its own lengths
        q_ws = orient_trial(ocfg, acc, gyr, mag, dt, warnings)  # (T, P, 4)
    else:  # a causal filter: samples appended at the end change nothing before them
        q_ws = pad.trim(orient_trial(ocfg, pad(acc), pad(gyr), pad(mag), pad(dt), warnings))

    # --- alignment
    al_cfg = config.alignment
    if al_cfg.method == "auto":  # a lone sensor keeps its own frame (see AlignmentConfig)
        # seven sensors: with magnetometers every sensor's heading is shared through the
        # field, and the standing pose (tilt) plus the walking direction (forward) is the
        # alignment that held on real walks (benchmarks/results/bench_real_walks.md); without
        # them the headings are independent and only the functional hinge axes relate them
        if placements == PLACEMENTS:
            auto = "standing" if mag is not None else "functional"
        else:
            auto = "none"
        al_cfg = dataclasses.replace(al_cfg, method=auto)
    n_stand = max(1, min(t.size, int(round(al_cfg.standing_s * rate))))
    nominal = {p: q.tolist() for p, q in record.mounting.items()}
    al = align_trial(
        al_cfg.method,
        q_ws,
        acc,
        gyr,
        placements,
        n_stand,
        rate,
        nominal=nominal,
        sensor_to_segment={p: q.tolist() for p, q in record.sensor_to_segment.items()} or None,
        has_mag=mag is not None,
        long_axis=al_cfg.long_axis,
        heading_reference=al_cfg.heading_reference,
        standing_s=al_cfg.standing_s,
        pad=apad,
    )
    q_sg = al.q_sensor_segment
    if al.heading_offset_rad is not None:  # the functional alignment's one body heading
        off = al.heading_offset_rad
        q_off = np.stack([np.cos(off / 2), 0 * off, 0 * off, np.sin(off / 2)], -1)
        q_ws = _pointwise(_left_mul_jit, (q_ws,), q_off[None])
    warnings.extend(al.warnings)
    q_wg = _pointwise(_canonical_mul_jit, (q_ws,), q_sg[None])
    if al_cfg.tie_headings and placements == PLACEMENTS:
        from .orientation import tie_headings

        moving = np.linalg.norm(gyr[:, placements.index("thigh_l")], axis=-1) > 0.5
        q_wg = np.asarray(tie_headings(q_wg, moving, rate)[0])

    # --- gait: zero-velocity stance (foot-flat) drives ZUPT and the support leg; ground
    # contact (initial contact to toe-off, from the foot's sagittal angular rate) is reported
    # the detectors look at the whole trial: padded to a power of two (one compilation per
    # doubling of the length), masked
    spad = _Pad(t.size, stance_length(t.size), masked=True) if bucket else pad
    zv = _stance(config, trial, rate, warnings, spad)
    contact = None if zv is None else contact_from_events(trial, zv, rate, warnings)
    # a foot without a sensor has no contact column and there is no phase (it needs both feet)
    by_reference = config.stance.method == "reference"
    sides = tuple(s for s in "lr" if by_reference or f"foot_{s}" in trial.sensors)
    phase = (
        None
        if contact is None or len(sides) < 2
        else _pointwise(_phase_jit, (contact[:, 0], contact[:, 1]))
    )

    # --- support foot of the chain and the knees' zero from the floor (seven segments)
    dcfg = config.displacement
    full = placements == PLACEMENTS
    sk = _skeleton_for(trial, warnings, record) if full and zv is not None else None
    support_chain = None
    knee_zero = None
    if sk is not None and zv is not None:
        # stance is padded False: the chain's support scan is causal, its look-ahead gate
        # sees no stance in the padding, and the knee fit is masked
        q_wg, support_chain, knee_zero = chain_support_knee_zero(
            sk, q_wg, zv, rate, dcfg.knee_zero, warnings, pad
        )

    # --- kinematics (only with all seven segments)
    missing = missing_outputs_note(placements, PLACEMENTS, has_stance=zv is not None)
    if missing is not None:  # say why outputs are absent and what would give them
        warnings.append(missing)
    angles = None
    if full:
        angles = np.rad2deg(_pointwise(_joint_angles_jit, (q_wg,)))

    # --- displacement
    displacements: dict[str, np.ndarray] = {}
    pelvis = heading = feet = None
    if sk is not None and support_chain is not None and zv is not None:
        support = pad.trim(support_contact(pad(zv, False)))
        fk_support = support_chain if dcfg.support == "chain" else support
        chain = _chain_methods(
            sk, pad(q_wg), pad(fk_support, 0.0), pad(support, False), dcfg.flat_ground
        )
        displacements["fk"] = pad.trim(chain["fk"])
        ifeet = [placements.index("foot_l"), placements.index("foot_r")]
        q_gs_feet = np.asarray(q_sg[ifeet]) * np.array([1.0, -1.0, -1.0, -1.0])  # conjugate
        q_ws_feet = _pointwise(_quat_mul_jit, (q_wg[:, ifeet],), q_gs_feet[None])
        offsets = record.sensor_offset_m
        off = np.array([offsets.get(f, np.zeros(3)) for f in ("foot_l", "foot_r")], float)
        # the foot INS runs in time blocks (_fused_trials), any trial length: not padded
        fargs = (sk, q_wg, acc[:, ifeet], gyr[:, ifeet], zv.astype(float), dt)
        mag_feet = None if mag is None else mag[:, ifeet]
        fused_cfg = _foot_heading_config(config, trial, mag_feet is not None, warnings)
        zupt_cfg = dataclasses.replace(
            dcfg.fused, zupt=dcfg.zupt, use_chain=False, use_attitude=False, use_mag_heading=False
        )
        q_ws_zupt = q_ws_feet
        wanted = {m for m in ("fused", "zupt") if dcfg.all_methods or dcfg.method == m}
        if al_cfg.method == "standing" and "zupt" in wanted:
            # with the standing alignment each foot's q_sensor_segment absorbs its
            # magnetometer's heading error (the feet are nearest the floor's iron), so the foot
            # sensors' own headings disagree with the body's: each foot INS is turned so that
            # its strides go the way the pelvis faces while they are taken. An INS is
            # yaw-invariant (gravity, the level floor and the ZUPTs do not change under a turn
            # about the vertical), so turning its start turns its trajectory, nothing else.
            # (The fused method keeps the filter's foot attitudes: it measures them.)
            probe = yield _Request(
                fused_displacement,
                fargs,
                dict(
                    config=zupt_cfg,
                    q_world_sensor_feet=q_ws_feet,
                    sensor_offset_m=off,
                    mag_feet=None,
                ),
            )
            body = _pointwise(_heading_jit, (q_wg[:, placements.index("pelvis")],))
            dpsi = stride_heading_offsets(probe.feet_m, zv, body, warnings)
            q_yaw = np.stack([np.cos(dpsi / 2), 0 * dpsi, 0 * dpsi, np.sin(dpsi / 2)], -1)
            q_ws_zupt = _pointwise(_normalized_left_mul_jit, (q_ws_feet,), q_yaw[None])
        for name, fcfg, q_feet in (
            ("fused", fused_cfg, q_ws_feet),
            ("zupt", zupt_cfg, q_ws_zupt),
        ):
            if name not in wanted:
                continue
            fu = yield _Request(
                fused_displacement,
                fargs,
                dict(
                    config=fcfg,
                    q_world_sensor_feet=q_feet,
                    sensor_offset_m=off,
                    mag_feet=mag_feet if fcfg.use_mag_heading else None,
                ),
            )
            displacements[name] = fu.pelvis_m
        for name in ("signed", "paper", "paper_abs"):
            displacements[name] = pad.trim(chain[name])
        chosen = displacements[dcfg.method]
        if chosen.shape[1] == 2:  # planar methods: height from the chain
            chosen = np.concatenate([chosen, displacements["fk"][:, 2:]], axis=1)
        pelvis = chosen
        heading = _pointwise(_heading_jit, (q_wg[:, 0],))
        feet = _pointwise(_ankles_jit, (q_wg, pelvis), sk)
    elif zv is not None:  # foot sensors without the chain: each foot's own INS
        feet = foot_ins_trajectories(dcfg.zupt, trial, placements, q_wg, zv, dt, pad)
        displacements["zupt"] = feet
    summ = summary(t, contact, pelvis, feet, warnings, zv, sides=sides)
    if pelvis is not None:  # every method computed, side by side (its own walked distance)
        summ["displacement_methods"] = displacement_method_summary(t, displacements, contact)
    if knee_zero is not None:
        summ["knee_zero_deg"] = float(np.rad2deg(float(knee_zero)))
    if dcfg.smoother is not None and pelvis is None:
        warnings.append(
            "DisplacementConfig.smoother needs the seven-sensor chain (pelvis and ankle "
            "trajectories); this trial has none: not smoothed"
        )
    result = Result(
        time_s=t,
        placements=placements,
        q_world_sensor=q_ws,
        q_world_segment=q_wg,
        joint_angles_deg=angles,
        contact=contact,
        phase=phase,
        pelvis_m=pelvis,
        heading_rad=heading,
        feet_m=feet,
        displacements=displacements,
        summary=summ,
        warnings=tuple(warnings),
        contact_sides=sides,
    )
    if dcfg.smoother is not None and pelvis is not None:
        # offline, after the forward methods: it starts from them and looks at the whole trial
        result, _ = smooth_trial(trial, result, dcfg.smoother, stance=zv, skeleton=sk)
    return result


def _foot_heading_config(
    config: ProcessConfig, trial: Trial, has_mag: bool, warnings: list[str]
) -> FusedConfig:
    """The fused method's config: ``config.displacement.fused`` with the one foot INS config
    ``config.displacement.zupt`` and the heading switches from
    ``config.displacement.foot_heading`` (:class:`~jaxmocap.displacement.DisplacementConfig`)."""
    fused = dataclasses.replace(config.displacement.fused, zupt=config.displacement.zupt)
    aligned = all(trial_record(trial).mag_aligned.get(f, False) for f in ("foot_l", "foot_r"))
    mode = config.displacement.foot_heading
    if mode == "auto":
        mode = "magnetometer" if has_mag and aligned else "filter"
    if mode == "magnetometer" and not has_mag:
        warnings.append("foot_heading='magnetometer' without magnetometers: filter heading used")
        mode = "filter"
    if mode == "magnetometer":
        if not aligned:
            warnings.append(
                "foot_heading='magnetometer' with foot magnetometers not aligned to their "
                "inertial axes (no calibration record with an alignment applied): the heading "
                "carries each unit's magnetometer misalignment"
            )
        return dataclasses.replace(fused, use_mag_heading=True, use_attitude=False)
    return dataclasses.replace(fused, use_mag_heading=False)


# --------------------------------------------------------------------------------------------
# results out
# --------------------------------------------------------------------------------------------


def result_columns(result: Result) -> dict[str, np.ndarray]:
    """The result table as ``{column: (T,) array}`` (absent columns omitted); the columns are
    listed in ``jaxmocap/docs/pages/trial-format.md``, "What jaxmocap process writes"."""
    cols: dict[str, np.ndarray] = {"time_s": result.time_s}
    if result.pelvis_m is not None:
        for k, ax in enumerate("xyz"):
            cols[f"pelvis_{ax}_m"] = result.pelvis_m[:, k]
    if result.heading_rad is not None:
        cols["heading_rad"] = result.heading_rad
    if result.contact is not None:
        for i, s in enumerate("lr"):
            if s in result.contact_sides:  # no column for a foot without a sensor
                cols[f"contact_{s}"] = result.contact[:, i].astype(np.int8)
        if result.phase is not None:  # set by process() when both feet's contact is known
            cols["phase"] = result.phase.astype(np.int8)
    if result.joint_angles_deg is not None:
        for j, joint in enumerate(JOINTS):
            name, side = joint.rsplit("_", 1)
            for a, ang in enumerate(JOINT_ANGLE_NAMES):
                cols[f"{name}_{side}_{ang}_deg"] = result.joint_angles_deg[:, j, a]
    for k, p in enumerate(result.placements):
        for c, comp in enumerate("wxyz"):
            cols[f"{p}_q{comp}"] = result.q_world_segment[:, k, c]
    if result.feet_m is not None:
        for i, s in enumerate("lr"):
            if np.isfinite(result.feet_m[:, i]).all():
                for k, ax in enumerate("xyz"):
                    cols[f"foot_{s}_{ax}_m"] = result.feet_m[:, i, k]
    return cols


def write_results(result: Result, out: str | Path, *, plots: bool = True) -> dict[str, Path]:
    """Write ``<out>.csv`` (or ``.parquet``), ``<out>.json`` (summary) and PNG plots.

    Args:
        result: from :func:`process`.
        out: output path; its suffix picks the table format (``.csv`` default, ``.parquet``).
        plots: also write ``<stem>_trajectory.png``, ``<stem>_phases.png`` and, with joint
            angles, ``<stem>_gait_cycles.png`` (needs matplotlib, the ``plot`` extra; skipped
            with a warning if missing).

    Returns:
        ``{"table": path, "summary": path, ...}``.
    """
    import pyarrow as pa

    out = Path(out)
    if out.suffix not in (".csv", ".parquet"):
        out = out.with_suffix(".csv")
    out.parent.mkdir(parents=True, exist_ok=True)
    cols = result_columns(result)
    table = pa.table({k: np.asarray(v) for k, v in cols.items()})
    if out.suffix == ".parquet":
        import pyarrow.parquet as pq

        pq.write_table(table, out)
    else:
        import pyarrow.csv as pacsv

        pacsv.write_csv(table, out)
    paths = {"table": out}
    js = out.with_suffix(".json")
    js.write_text(json.dumps(result.summary, indent=2))
    paths["summary"] = js
    if plots:
        try:
            from ._plots import plot_gait_cycles, plot_phases, plot_trajectory
        except ImportError:  # pragma: no cover - matplotlib missing
            result.summary.setdefault("warnings", []).append("matplotlib missing: no plots")
        else:
            paths["trajectory_png"] = plot_trajectory(
                result, out.with_name(out.stem + "_trajectory.png")
            )
            if result.contact is not None:
                paths["phases_png"] = plot_phases(result, out.with_name(out.stem + "_phases.png"))
            if result.joint_angles_deg is not None and result.contact is not None:
                gc = out.with_name(out.stem + "_gait_cycles.png")
                paths["gait_cycles_png"] = plot_gait_cycles(result, gc)
    return paths
