"""Named orientation configs for :func:`jaxmocap.pipeline.process` (and the CLI's choice).

Each preset is a config the orientation stage understands: a causal filter config run by
:func:`jaxmocap.orientation.run_batched`, or a :class:`~jaxmocap.orientation.SmootherConfig`
run per sensor by :func:`jaxmocap.orientation.smooth` (offline, non-causal). Their accuracy on
real single-sensor data (BROAD, Laidig et al. 2021, doi:10.3390/data6070072) through ``process``
itself is measured in ``benchmarks/bench_single_sensor.py``.
"""

from __future__ import annotations

from typing import Any

from ._smoother import SmootherConfig
from ._vqf import VqfConfig

__all__ = ["ORIENTATION_PRESETS", "orientation_preset"]

ORIENTATION_PRESETS: tuple[str, ...] = ("vqf", "vqf_tuned", "smoother")
"""Names accepted by :func:`orientation_preset`:

- ``"vqf"``: the VQF-class filter with the paper's defaults, ``VqfConfig()`` (causal, online;
  Laidig & Seel 2023, doi:10.1016/j.inffus.2022.10.014);
- ``"vqf_tuned"``: the best causal config measured on BROAD,
  ``VqfConfig(tau_mag=25, correction_every=4)`` (slower heading correction; corrections once
  per block of four samples, the fastest throughput; ``benchmarks/results/bench_broad.md``);
- ``"smoother"``: the offline whole-trial smoother, ``SmootherConfig()`` (non-causal, starts
  from ``VqfConfig()``; ``benchmarks/results/bench_broad_smoother.md``). Its position prior
  assumes bounded motion (a sensor handled in a lab, ``sigma_pos_prior`` = 2 m).
"""


def orientation_preset(name: str) -> Any:
    """The orientation config of a preset name (see :data:`ORIENTATION_PRESETS`).

    Args:
        name: one of :data:`ORIENTATION_PRESETS`.

    Returns:
        A :class:`VqfConfig` or a :class:`SmootherConfig` (immutable; fresh each call).

    Raises:
        ValueError: for an unknown name, naming the valid ones.
    """
    if name == "vqf":
        return VqfConfig()
    if name == "vqf_tuned":
        return VqfConfig(tau_mag=25.0, correction_every=4)
    if name == "smoother":
        return SmootherConfig()
    raise ValueError(
        f"orientation preset {name!r} is unknown; valid presets: {', '.join(ORIENTATION_PRESETS)}"
    )
