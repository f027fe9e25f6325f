"""The displacement stage's configuration: which pelvis trajectory :func:`jaxmocap.process`
reports, how the chain is anchored, and the foot INS parameters (one place for all of them)."""

from __future__ import annotations

import equinox as eqx
import jax
import numpy as np

from ._fused import FusedConfig
from ._trial_smoother import TrialSmootherConfig
from ._zupt import ZuptConfig

__all__ = ["DISPLACEMENT_METHODS", "DisplacementConfig"]

DISPLACEMENT_METHODS = ("fk", "fused", "zupt", "signed", "paper", "paper_abs")


def _is_default_zupt(zupt: ZuptConfig) -> bool:
    """``zupt`` is :class:`FusedConfig`'s default (a traced config counts as default: the
    check is for configs a user writes, which are concrete)."""
    leaves, tree = jax.tree_util.tree_flatten(zupt)
    if any(isinstance(x, jax.core.Tracer) for x in leaves):
        return True
    ref_leaves, ref_tree = jax.tree_util.tree_flatten(FusedConfig().zupt)
    return tree == ref_tree and all(
        np.array_equal(np.asarray(a), np.asarray(b)) for a, b in zip(leaves, ref_leaves)
    )


class DisplacementConfig(eqx.Module):
    """The displacement stage of :func:`jaxmocap.process` (choices static, noise levels
    traced leaves).

    Attributes:
        method: ``"zupt"`` (default: the two foot INS alone, pelvis placed from them
            through the chain; chosen across datasets in ``benchmarks/bench_real_walks.py``,
            whose results file ``benchmarks/results/bench_real_walks.md`` has every method's
            path error on the real and the simulated walks: it wins on the real ones, the fused
            method on the simulated), ``"fk"`` (3-D chain from the stance foot),
            ``"fused"`` (both foot INS fused with the chain and the filter's attitude,
            :func:`jaxmocap.displacement.fused_displacement`; best on simulated calibrated
            units, worse where the magnetometers are not calibrated),
            ``"signed"``, ``"paper"`` (Eq. 12–15 as printed) or ``"paper_abs"``. The chain
            methods (``fk``, ``signed``, ``paper``, ``paper_abs``: milliseconds) are always
            reported in :attr:`jaxmocap.Result.displacements` for comparison; the foot-INS
            methods (``fused``, ``zupt``: a Kalman filter over every sample) only when chosen
            or with ``all_methods``. Seven-sensor trials; a foot-only trial always gets each
            foot's own ZUPT trajectory.
        all_methods: also run the foot-INS methods that were not chosen (for comparing
            methods; about doubles the time of the displacement stage).
        support: which foot anchors the chain (``"chain"``, default: the landing foot takes
            over at touch-down, when its contact point is still relative to the support point,
            :func:`jaxmocap.displacement.chain_support`; ``"stance"``: the last foot found in
            zero-velocity stance, which hands over after the trailing toe has lifted and so
            shortens the chain's distance). Methods (a) and (b) always use ``"stance"`` (the paper's
            support leg).
        knee_zero: ``"standing"`` (default: thigh and shank straight in the standing pose, as
            aligned; its knee angles against the markers of the real walks are in
            ``benchmarks/results/bench_real_walks.md``) or ``"floor"`` (the standing knee flexion
            fitted so that both feet's contact points are level in double support,
            :func:`jaxmocap.displacement.fit_knee_zero`, applied to thigh and shank; a fit
            beyond ``jaxmocap.pipeline.KNEE_ZERO_MAX_DEG`` contradicts the standing pose and is
            refused with a warning, as it was on the real walks of
            ``benchmarks/results/bench_real_walks.md``).
        flat_ground: level walking (the chain anchors on the floor plane).
        foot_heading: what holds the heading of the fused method's foot INS:
            ``"filter"`` (the orientation filter's foot attitude, the body heading of the
            alignment), ``"magnetometer"`` (each foot's magnetometer through the INS's own,
            ZUPT-held tilt: free of the heading error a complementary filter takes from the
            walker's acceleration, but only as good as the magnetometer's alignment to the
            inertial axes) or ``"auto"`` (default: ``"magnetometer"`` where the sidecar says
            both feet's magnetometers were calibrated with an alignment,
            ``calibration[foot]["mag_aligned"]``, as
            :func:`jaxmocap.calibrate.apply_calibration` records it; else ``"filter"``).
        zupt: the foot INS, one config for every path (:class:`ZuptConfig`: noise levels,
            the level floor, and ``smoother``, the offline Rauch-Tung-Striebel pass of a
            foot-only trial; the seven-sensor methods are causal). Default: white noise, no
            bias states. Chosen on real recordings, not the simulator: against the bias-estimating
            parameters (``acc_bias_std=0.1``, ``gyr_bias_std=0.02``, the seven-sensor default
            before) it halves PyShoe's 34 foot-only walks' error (rigid RMSE 0.114 against
            0.236 m) and lowers the Kiel walks' (zupt 0.83 against 0.89 % of the path, fused
            1.0 against 2.5 %, means of the three) and the simulated walks' (zupt 0.05 against
            0.74 %) of ``benchmarks/results/bench_real_walks.md``.
        fused: the chain, attitude and magnetometer measurements of the seven-sensor foot INS
            methods (:class:`FusedConfig`; its ``zupt`` is replaced by :attr:`zupt`, so a
            ``fused`` with its own ``zupt`` is refused): the ``"fused"`` method as given (its
            heading switches set from ``foot_heading``), the ``"zupt"`` method with the chain
            and attitude measurements off.
        smoother: ``None`` (default: the forward methods' trajectories) or a
            :class:`TrialSmootherConfig`: after the forward methods, the whole-trial smoother
            (:func:`jaxmocap.displacement.smooth_trial`) refines the chosen pelvis trajectory
            and both ankles over the whole recording (offline; seven-sensor trials; one
            compilation per trial length, so not for cohorts). The forward pelvis stays in
            ``Result.displacements["forward"]``; its errors against the forward methods are in
            ``benchmarks/results/bench_trial_smoother.md``.
    """

    method: str = eqx.field(static=True, default="zupt")
    all_methods: bool = eqx.field(static=True, default=False)
    support: str = eqx.field(static=True, default="chain")
    knee_zero: str = eqx.field(static=True, default="standing")
    flat_ground: bool = eqx.field(static=True, default=True)
    foot_heading: str = eqx.field(static=True, default="auto")
    zupt: ZuptConfig = ZuptConfig()
    fused: FusedConfig = FusedConfig()
    smoother: TrialSmootherConfig | None = None

    def __check_init__(self):
        if self.method not in DISPLACEMENT_METHODS:
            raise ValueError(
                f"DisplacementConfig.method: one of {DISPLACEMENT_METHODS}, got {self.method!r}"
            )
        if self.support not in ("chain", "stance"):
            raise ValueError(
                f"DisplacementConfig.support: 'chain' or 'stance', got {self.support!r}"
            )
        if self.knee_zero not in ("floor", "standing"):
            raise ValueError(
                f"DisplacementConfig.knee_zero: 'floor' or 'standing', got {self.knee_zero!r}"
            )
        if self.foot_heading not in ("auto", "filter", "magnetometer"):
            raise ValueError(
                "DisplacementConfig.foot_heading: 'auto', 'filter' or 'magnetometer', got "
                f"{self.foot_heading!r}"
            )
        if not _is_default_zupt(self.fused.zupt):
            raise ValueError(
                "DisplacementConfig.fused.zupt: the foot INS parameters of every displacement "
                "method are DisplacementConfig.zupt (one config); set those instead "
                "(--set displacement.zupt.FIELD=VALUE on the command line)"
            )
