"""Named configs behind the published foot-sensor numbers, for a user to reproduce them.

The foot benchmarks (``benchmarks/bench_gaitmap.py``, ``bench_pyshoe.py``, ``bench_ipol.py``,
``bench_xio.py``, ``bench_stance_pace.py``) run one parameter set on every dataset, not fitted per
recording; windows are in seconds, so the only per-recording input is the sampling rate:

- :data:`FOOT_STANCE`: SHOE stance detection (:func:`jaxmocap.gait.shoe_stance`) with
  jaxmocap's defaults (50 ms window, ``sigma_acc`` 0.4 m/s², ``sigma_gyr`` 0.1 rad/s,
  threshold 50) plus one forced zero-velocity update per step where the fixed threshold finds
  none within ±0.3 s (running; :attr:`~jaxmocap.gait.ShoeConfig.step_window_s` = 0.6 s);
- :data:`FOOT_INS`: the causal zero-velocity foot INS (:func:`jaxmocap.displacement.zupt_run`)
  with the default white-noise levels plus the sampling noise: each sample's accelerometer and
  gyroscope variance grows by ``c² |x_k - x_{k-1}|²`` with ``c = 1/2``, the rectangle-rule
  integration error of a signal linear between samples (not fitted);
- :data:`FOOT_INS_SMOOTH`: the same with the offline RTS smoother (``smoother=True``).

Where a result says "calibrated sampling noise", the factor ``c`` comes from the recording's
own ZUPT innovations instead (:func:`jaxmocap.displacement.calibrate_sampling_noise` on a
:class:`~jaxmocap.displacement.ZuptConfig` with the default white noise).

The orientation stage's named configs are :func:`jaxmocap.orientation.orientation_preset`.
Configs are immutable; ``dataclasses.replace`` gives a variant.
"""

from __future__ import annotations

from .displacement import ZuptConfig
from .gait import ShoeConfig

__all__ = ["FOOT_INS", "FOOT_INS_SMOOTH", "FOOT_STANCE"]

FOOT_STANCE: ShoeConfig = ShoeConfig(step_window_s=0.6)
"""SHOE stance with one forced zero-velocity update per step (0.6 s window)."""

FOOT_INS: ZuptConfig = ZuptConfig(acc_sampling_noise=0.5, gyr_sampling_noise=0.5)
"""Causal foot INS with the sampling noise (factor 1/2) on top of the default white noise."""

FOOT_INS_SMOOTH: ZuptConfig = ZuptConfig(
    acc_sampling_noise=0.5, gyr_sampling_noise=0.5, smoother=True
)
""":data:`FOOT_INS` followed by the offline RTS smoother."""
