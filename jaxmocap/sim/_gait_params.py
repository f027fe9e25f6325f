"""Gait parameters of the walking generator (:class:`GaitParams`) and their sampling for
simulated cohorts (:func:`sample_gait_params`)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np


@dataclasses.dataclass(frozen=True)
class GaitParams:
    """Walking parameters (plain numbers; one instance per trial).

    Speed is set by two of ``cadence_steps_min``, ``stride_length_m`` and ``speed_m_s``
    (``speed = stride_length * cadence / 120``): give the cadence and at most one of the others
    (default: a stride of 1.5 leg lengths, about 0.8 body height, at 110 steps/min).

    Attributes:
        cadence_steps_min: steps per minute (two steps per stride); 80–140 is walking.
        stride_length_m: stride length (one foot's heel strike to its next), metres; default
            ``1.5 ×`` the skeleton's leg length (1.39 m for a 1.75 m default skeleton).
        speed_m_s: walking speed, m/s; when given, the stride length is derived from it.
        stride_scale: factor on the default (leg-length based) stride, when neither
            ``stride_length_m`` nor ``speed_m_s`` is given (per-subject variation).
        step_width_m: lateral distance between left and right foot centres while walking.
        stance_fraction: fraction of the stride a foot is on the floor (0.55–0.7; ~0.6 at
            normal speed, Perry & Burnfield 2010); double support is ``stance_fraction - 0.5``
            of the stride on each side.
        stand_start_s, stand_end_s: quiet standing before the first and after the last step.
        first_foot: ``"right"`` or ``"left"`` — the foot of the first step.
        variability: stride-to-stride coefficient of variation of step length and step time
            (e.g. 0.02); curve-shape knobs (strike and toe-off angles, toe clearance, pelvis
            amplitudes) vary step to step with twice this CV. 0 = perfectly periodic.
        seed: seed of the variability (the walk is deterministic given it).
        toe_out_rad: foot progression angle while walking (outward, both feet; 0 in standing).
        heel_strike_rad: foot–floor angle at heel strike (toes up), radians, at the nominal
            stride (each step scales it by its stride / the nominal stride).
        toe_off_rad: foot–floor angle at toe off (heel up), radians, scaled likewise.
        foot_flat_fraction: end of the heel rocker (foot flat), stride fraction after heel strike.
        heel_rise_fraction: start of the toe rocker (heel off), stride fraction after heel strike.
        toe_clearance_m: height of the lowest sole point above the floor at mid swing, metres.
        pelvis_lateral_m: half amplitude of the pelvis sway toward the stance foot, metres (its
            vertical motion is not prescribed: it follows from the legs, see the module doc).
        pelvis_speed_fluctuation: forward speed oscillation within a step, fraction of the mean
            (slowest in mid single support; ~0.05-0.1 in adults, Perry & Burnfield 2010).
        pelvis_obliquity_rad, pelvis_tilt_rad, pelvis_rotation_rad: half amplitudes, radians.
        min_knee_flexion_rad: the legs never straighten beyond this knee flexion.
        turn_step_shortening: in bends steps shrink by ``1 / (1 + c |curvature| step)``
            (``c`` this value; 0 keeps the straight-walk step length; people shorten and slow
            their steps to turn, cadence is kept).
        stance_knee_margin_m: the pelvis stays this far below the height at which the
            stance leg would reach ``min_knee_flexion_rad`` (more margin, more stance knee
            flexion).
    """

    cadence_steps_min: float = 110.0
    stride_length_m: float | None = None
    speed_m_s: float | None = None
    stride_scale: float = 1.0
    step_width_m: float = 0.10
    stance_fraction: float = 0.60
    stand_start_s: float = 2.0
    stand_end_s: float = 2.0
    first_foot: str = "right"
    variability: float = 0.0
    seed: int = 0
    toe_out_rad: float = 0.10
    heel_strike_rad: float = 0.35
    toe_off_rad: float = 1.1
    foot_flat_fraction: float = 0.10
    heel_rise_fraction: float = 0.30
    toe_clearance_m: float = 0.02
    pelvis_lateral_m: float = 0.02
    pelvis_speed_fluctuation: float = 0.08
    pelvis_obliquity_rad: float = 0.06
    pelvis_tilt_rad: float = 0.02
    pelvis_rotation_rad: float = 0.07
    min_knee_flexion_rad: float = 0.05
    stance_knee_margin_m: float = 0.001
    turn_step_shortening: float = 0.5

    def resolved_stride_length_m(self, leg_length_m: float | None = None) -> float:
        """Stride length in metres: ``stride_length_m``, or from ``speed_m_s`` and the cadence.

        With neither given, ``1.5 * leg_length_m`` (hip joint centre to sole; ~0.8 body height,
        the usual stride at comfortable speed), or 1.4 m without a leg length.
        """
        if self.stride_length_m is not None and self.speed_m_s is not None:
            raise ValueError("GaitParams: give stride_length_m or speed_m_s, not both")
        if self.speed_m_s is not None:
            return float(self.speed_m_s) * 120.0 / float(self.cadence_steps_min)
        if self.stride_length_m is not None:
            return float(self.stride_length_m)
        base = 1.4 if leg_length_m is None else 1.5 * float(leg_length_m)
        return base * float(self.stride_scale)

    def speed_m_s_for(self, leg_length_m: float | None = None) -> float:
        """Nominal walking speed, m/s (stride length × cadence / 120)."""
        return self.resolved_stride_length_m(leg_length_m) * float(self.cadence_steps_min) / 120.0

    def validate(self) -> GaitParams:
        """Raise ``ValueError`` naming the parameter for values outside walking ranges."""
        checks = {
            "cadence_steps_min": (40.0, 180.0),
            "stride_scale": (0.3, 1.6),
            "step_width_m": (0.0, 0.4),
            "stance_fraction": (0.52, 0.75),
            "stand_start_s": (0.0, 600.0),
            "stand_end_s": (0.0, 600.0),
            "variability": (0.0, 0.15),
            "toe_out_rad": (-0.4, 0.5),
            "heel_strike_rad": (0.0, 0.6),
            "toe_off_rad": (0.0, 1.3),
            "foot_flat_fraction": (0.0, 0.25),
            "heel_rise_fraction": (0.1, 0.5),
            "toe_clearance_m": (0.0, 0.15),
            "pelvis_lateral_m": (0.0, 0.08),
            "pelvis_speed_fluctuation": (0.0, 0.3),
            "pelvis_obliquity_rad": (0.0, 0.25),
            "pelvis_tilt_rad": (0.0, 0.2),
            "pelvis_rotation_rad": (0.0, 0.3),
            "min_knee_flexion_rad": (0.0, 0.5),
            "stance_knee_margin_m": (0.0, 0.1),
            "turn_step_shortening": (0.0, 5.0),
        }
        for name, (lo, hi) in checks.items():
            v = getattr(self, name)
            try:
                fv = float(v)
            except (TypeError, ValueError) as e:
                raise ValueError(f"GaitParams.{name}: expected a number, got {v!r}") from e
            if not math.isfinite(fv) or not lo <= fv <= hi:
                raise ValueError(f"GaitParams.{name}={v!r} outside the walking range [{lo}, {hi}]")
        stride = self.resolved_stride_length_m()
        if not math.isfinite(stride) or not 0.2 <= stride <= 2.5:
            raise ValueError(f"GaitParams: stride length {stride!r} m outside [0.2, 2.5] m")
        if self.first_foot not in ("left", "right"):
            raise ValueError(
                f"GaitParams.first_foot must be 'left' or 'right', got {self.first_foot!r}"
            )
        if self.foot_flat_fraction >= self.heel_rise_fraction:
            raise ValueError("GaitParams: foot_flat_fraction must be below heel_rise_fraction")
        if self.heel_rise_fraction >= self.stance_fraction - 0.05:
            raise ValueError("GaitParams: heel_rise_fraction must end >= 0.05 before toe off")
        if int(self.seed) != self.seed:
            raise ValueError(f"GaitParams.seed must be an integer, got {self.seed!r}")
        return self


def sample_gait_params(
    n_subjects: int,
    seed: int = 0,
    base: GaitParams | None = None,
    *,
    cadence_sd_steps_min: float = 8.0,
    stride_scale_sd: float = 0.07,
    step_width_sd_m: float = 0.02,
    toe_out_sd_rad: float = 0.05,
    shape_sd: float = 0.1,
    variability: float = 0.02,
) -> list[GaitParams]:
    """Per-subject gait parameters: ``base`` with subject-to-subject spreads (a cohort).

    Each subject gets cadence ``~ N(base, cadence_sd)``, stride ``stride_scale ~ N(1, sd)`` of
    the leg-length default (unless ``base`` fixes a stride length or speed, which is kept),
    step width and toe-out ``~ N(base, sd)``, heel-strike and toe-off angles and toe clearance
    scaled by ``1 + shape_sd N(0, 1)``, its own seed for stride-to-stride variation of
    coefficient ``variability``. Values are clipped into the ranges :meth:`GaitParams.validate`
    accepts. The spreads are assumptions of the order seen in healthy adults (cadence SD ~8
    steps/min, stride ~7 %), not fitted to a dataset.

    Returns:
        ``n_subjects`` validated :class:`GaitParams`; deterministic given ``seed``.
    """
    if int(n_subjects) != n_subjects or n_subjects < 1:
        raise ValueError(
            f"sample_gait_params: n_subjects must be a positive integer, got {n_subjects!r}"
        )
    base = GaitParams() if base is None else base
    base.validate()
    rng = np.random.default_rng([int(seed), 0x6A17])
    out = []
    for i in range(int(n_subjects)):
        z = rng.standard_normal(7)
        shape = np.clip(1.0 + shape_sd * z[4:7], 0.6, 1.4)
        p = dataclasses.replace(
            base,
            cadence_steps_min=float(
                np.clip(base.cadence_steps_min + cadence_sd_steps_min * z[0], 80, 140)
            ),
            stride_scale=float(np.clip(base.stride_scale * (1 + stride_scale_sd * z[1]), 0.7, 1.3)),
            step_width_m=float(np.clip(base.step_width_m + step_width_sd_m * z[2], 0.02, 0.25)),
            toe_out_rad=float(np.clip(base.toe_out_rad + toe_out_sd_rad * z[3], -0.2, 0.4)),
            heel_strike_rad=float(np.clip(base.heel_strike_rad * shape[0], 0.05, 0.6)),
            toe_off_rad=float(np.clip(base.toe_off_rad * shape[1], 0.3, 1.3)),
            toe_clearance_m=float(np.clip(base.toe_clearance_m * shape[2], 0.005, 0.15)),
            variability=float(variability),
            seed=int(seed) * 100_003 + i,
        )
        out.append(p.validate())
    return out
