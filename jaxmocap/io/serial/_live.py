"""Decoded frames → per-placement filter samples, for a live orientation filter.

``for name, sample in live_samples(stream(port)): state[name], out = step(cfg, state[name],
sample)`` runs the very same ``step`` as the offline ``jaxmocap.orientation.run``.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator, Sequence
from typing import TYPE_CHECKING, Any, cast

import numpy as np

from ..._conventions import PLACEMENTS
from ._align import placement_name
from ._types import Frame

if TYPE_CHECKING:
    from jaxtyping import Array


def _host(x: Any, dtype: Any) -> Array:
    """``np.asarray(x, dtype)``, typed as the ``Array`` that ``ImuSample`` declares.

    The live path keeps samples on the host as NumPy arrays (one ``step`` per sample is
    cheaper without a device transfer); the filters' ``step`` accepts them as array-likes.
    """
    return cast("Array", np.asarray(x, dtype))


__all__ = ["live_samples"]


def live_samples(
    frames: Iterable[Frame],
    *,
    sampling_rate_hz: float | None = None,
    placements: Sequence[str] = PLACEMENTS,
    dtype=np.float64,
) -> Iterator[tuple[str, object]]:
    """Yield ``(placement, ImuSample)`` for each frame, ``dt`` from the device timestamps.

    Args:
        frames: decoded frames, e.g. :func:`stream` (``time_s`` strictly increasing per
            sensor, as the decoders guarantee).
        sampling_rate_hz: ``dt`` of each sensor's first sample is ``1 / sampling_rate_hz``
            (``0`` when
            ``None``); later ``dt`` is the device-time difference to the previous sample of
            that sensor (so a dropped sample gives a longer ``dt``, not a wrong one).
        placements: sensor id → placement name.
        dtype: float dtype of the arrays.

    Yields:
        ``(name, jaxmocap.orientation.ImuSample)`` with ``acc (3,)`` m/s², ``gyr (3,)`` rad/s,
        ``mag (3,)`` µT or ``None``, ``dt ()`` s, as NumPy arrays.
    """
    from ...orientation import ImuSample

    last: dict[int, float] = {}
    dt0 = 0.0 if sampling_rate_hz is None else 1.0 / float(sampling_rate_hz)
    for f in frames:
        prev = last.get(f.sensor)
        dt = dt0 if prev is None else f.time_s - prev
        last[f.sensor] = f.time_s
        yield (
            placement_name(f.sensor, placements),
            ImuSample(
                acc=_host(f.acc, dtype),
                gyr=_host(f.gyr, dtype),
                mag=None if f.mag is None else _host(f.mag, dtype),
                dt=_host(dt, dtype),
            ),
        )
