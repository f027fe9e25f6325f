"""The VQF-class orientation filter (Laidig & Seel 2023) as one filter: its public ``step``
and its :class:`~._common.FilterDef`, put together from implementations that import one way:

- :mod:`._vqf_ops`: the component-first algebra they all use (quaternions, 3×3 matrices, the
  float32 polynomial transcendentals of the cohort scans);
- :mod:`._vqf_step`: config, state, ``init`` and the one-sample update, the reference the others
  are tested against (``tests/orientation/test_orientation.py``, against the ``vqf`` package too);
- :mod:`._vqf_fast`: the same update on a batch-last state, :func:`run_batched`'s cohort scan
  (``tests/orientation/test_vqf_fast.py``, against ``vmap`` of the one-sample update);
- :mod:`._vqf_block`: corrections at block rate, ``VqfConfig(correction_every=K > 1)``, one
  sample at a time and as a cohort scan (``tests/orientation/test_vqf_block.py``).

Reference:
    D. Laidig, T. Seel, "VQF: Highly accurate IMU orientation estimation with bias estimation and
    magnetic disturbance rejection", Information Fusion 91, 187-204, 2023,
    doi:10.1016/j.inffus.2022.10.014.
"""

from __future__ import annotations

import jax

from ._common import FilterDef, FilterOut, ImuSample
from ._vqf_block import block_step, vqf_scan_blocks
from ._vqf_fast import vqf_scan_batch_last
from ._vqf_step import VqfConfig as VqfConfig
from ._vqf_step import VqfState as VqfState
from ._vqf_step import _vqf_consts, _vqf_update, sample_step
from ._vqf_step import vqf_init as vqf_init

__all__ = ["VqfConfig", "VqfState", "vqf_init", "vqf_step", "VQF"]


def vqf_step(config: VqfConfig, s: VqfState, sample: ImuSample) -> tuple[VqfState, FilterOut]:
    """One update: gyroscope prediction, inclination correction, bias update, heading update.

    One sample: ``acc (3,)``, state as from :func:`vqf_init` (batch with ``vmap``). With
    ``config.correction_every = K > 1`` the sample is added to the running block summary and
    the corrections run when the block is full (:func:`._vqf_block.block_step`).
    """
    if config.correction_every > 1:
        return block_step(config, s, sample)
    return sample_step(config, s, sample)


def _batch_scan(config: VqfConfig, acc, gyr, mag, dt, outputs):
    """``run_batched``'s VQF path: per-sample corrections, or block-rate ones (``K > 1``)."""
    if config.correction_every > 1:
        return vqf_scan_blocks(config, acc, gyr, mag, dt, outputs)
    return vqf_scan_batch_last(config, acc, gyr, mag, dt, outputs)


def _single_scan(config: VqfConfig, acc, gyr, mag, dt, outputs):
    """``run``'s VQF path for block-rate corrections: the cohort scan with ``B = 1`` (the
    scan of the one-sample ``block_step`` would run the block update at every sample)."""
    if config.correction_every == 1:
        return None
    m = None if mag is None else mag[:, None]
    ys = vqf_scan_blocks(config, acc[:, None], gyr[:, None], m, dt, outputs)
    if outputs == "last":
        return jax.tree.map(lambda x: x[0], ys)
    return jax.tree.map(lambda x: x[:, 0], ys)


VQF = FilterDef(
    VqfConfig,
    vqf_init,
    vqf_step,
    batched=(_vqf_consts, _vqf_update),
    batch_scan=_batch_scan,
    single_scan=_single_scan,
)
"""The VQF-class filter's contract (see :class:`~._common.FilterDef`)."""
