"""Orientation estimation: filters as a public ``step`` scanned over time.

Every filter is a config ``eqx.Module`` plus ``init(config, sample) -> state`` and
``step(config, state, sample) -> (state, FilterOut)``; :func:`run` scans one sequence and
:func:`run_batched` scans a cohort with the batch inside the carry. Outputs are
``q_world_sensor`` in the ENU world, ``(w, x, y, z)``. See :mod:`._common` for the contract
and :mod:`._run` for the table of filters that these functions dispatch on.

Filters:

- :class:`MadgwickConfig` — gradient-descent filter (Madgwick et al. 2011), 6- or 9-axis.
- :class:`MahonyConfig` — explicit complementary filter with PI bias (Mahony et al. 2008).
- :class:`VqfConfig` — VQF-class filter (Laidig & Seel 2023): decoupled inclination/heading,
  Kalman gyroscope bias, rest detection, magnetic-disturbance rejection. The most accurate.
"""

from ._alignment import AlignmentOut as AlignmentOut
from ._alignment import align_segments as align_segments
from ._alignment import segment_orientations as segment_orientations
from ._common import FilterOut as FilterOut
from ._common import ImuSample as ImuSample
from ._common import quat_from_acc_mag as quat_from_acc_mag
from ._heading_ties import heading_of as heading_of
from ._heading_ties import tie_headings as tie_headings
from ._madgwick import MadgwickConfig as MadgwickConfig
from ._madgwick import MadgwickState as MadgwickState
from ._madgwick import madgwick_init as madgwick_init
from ._madgwick import madgwick_step as madgwick_step
from ._mahony import MahonyConfig as MahonyConfig
from ._mahony import MahonyState as MahonyState
from ._mahony import mahony_init as mahony_init
from ._mahony import mahony_step as mahony_step
from ._presets import ORIENTATION_PRESETS as ORIENTATION_PRESETS
from ._presets import orientation_preset as orientation_preset
from ._run import FILTERS as FILTERS
from ._run import init as init
from ._run import run as run
from ._run import run_batched as run_batched
from ._run import step as step
from ._segment_alignment import ALIGNMENT_METHODS as ALIGNMENT_METHODS
from ._segment_alignment import AlignmentConfig as AlignmentConfig
from ._smoother import BlockBandedNormal as BlockBandedNormal
from ._smoother import SmootherConfig as SmootherConfig
from ._smoother import SmootherOut as SmootherOut
from ._smoother import smooth as smooth
from ._standing import detect_still as detect_still
from ._vqf import VqfConfig as VqfConfig
from ._vqf import VqfState as VqfState
from ._vqf import vqf_init as vqf_init
from ._vqf import vqf_step as vqf_step

__all__ = [name for name in dir() if not name.startswith("_")]
