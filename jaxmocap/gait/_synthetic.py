"""Analytic foot-sensor signals at a chosen pace (tests and benchmarks of the stance detectors).

Not a physical simulation (see :mod:`jaxmocap.sim` for that): a foot whose angular rate and
specific force follow the shape of a gait cycle, with the features that matter to stance
detection at speed. Cadence, stance share and the foot-flat residual rotation are interpolated
between slow walking and running from the literature's typical values (stride time ~1.4 s to
~0.65 s, stance share ~62 % to ~35 %; in running the foot is never still: the angular rate at
mid-stance stays at a few tenths of a rad/s and the foot-flat phase lasts ~50-100 ms).
"""

from __future__ import annotations

import numpy as np

from .._conventions import GRAVITY_M_S2

__all__ = ["pace_foot"]


def pace_foot(
    pace: float,
    n_strides: int = 12,
    sampling_rate_hz: float = 200.0,
    stand_s: float = 1.5,
    seed: int = 0,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """One foot's ``(acc, gyr)`` over ``n_strides`` strides at ``pace`` in ``[0, 1]``.

    Args:
        pace: 0 = slow walk (stride 1.4 s, foot still in stance), 1 = running (stride 0.65 s,
            residual rotation 0.8 rad/s at mid-stance, stance share 35 %).
        n_strides: strides of this foot, between a still start and end of ``stand_s`` each.
        sampling_rate_hz: sampling rate (Hz).
        seed: noise seed (white noise 0.05 m/s², 0.01 rad/s; the stride time varies ±3 %).

    Returns:
        ``(t (T,) s, acc (T, 3) m/s², gyr (T, 3) rad/s, mid_stance (n_strides + 1,) sample
        indices of the foot-flat centres)``.
    """
    if not 0.0 <= pace <= 1.0:
        raise ValueError(f"pace must be in [0, 1], got {pace}")
    rng = np.random.default_rng(seed)
    stride = 1.4 + pace * (0.65 - 1.4)
    stance_frac = 0.62 + pace * (0.35 - 0.62)
    residual = 0.8 * pace**1.5  # rad/s at mid-stance
    swing_peak = 6.0 + 6.0 * pace  # rad/s
    durations = stride * (1.0 + 0.03 * rng.uniform(-1, 1, n_strides))
    # the length depends on the pace only (not the seed): one compiled shape per pace
    total = 2 * stand_s + n_strides * stride * 1.03
    t = np.arange(0.0, total, 1.0 / sampling_rate_hz)
    g_sensor = GRAVITY_M_S2 * np.array([0.1, -0.05, 0.99]) / np.linalg.norm([0.1, -0.05, 0.99])
    acc = np.tile(g_sensor, (t.size, 1))
    gyr = np.zeros((t.size, 3))
    starts = stand_s + np.concatenate([[0.0], np.cumsum(durations)])  # initial contacts
    mids = []
    for k in range(n_strides):
        t_ic, d = starts[k], durations[k]
        t_to = t_ic + stance_frac * d
        st = (t >= t_ic) & (t < t_to)
        u = (t[st] - t_ic) / (t_to - t_ic)
        # stance: roll from heel to toe, angular rate |.| lowest at mid-stance
        gyr[st, 1] = residual + (2.0 + 2.0 * pace) * (2.0 * u - 1.0) ** 4
        acc[st, 0] += (1.0 + 10.0 * pace) * (2.0 * u - 1.0) ** 3
        sw = (t >= t_to) & (t < t_ic + d)
        v = (t[sw] - t_to) / (t_ic + d - t_to)
        gyr[sw, 1] = swing_peak * np.sin(2 * np.pi * v)
        gyr[sw, 0] = 1.0 * np.sin(4 * np.pi * v)
        acc[sw, 0] += (15.0 + 15.0 * pace) * np.sin(2 * np.pi * v + 1.0)
        acc[sw, 2] += (8.0 + 8.0 * pace) * np.sin(np.pi * v) ** 2 - 6.0 * np.sin(3 * np.pi * v)
        mids.append(int(round((t_ic + 0.5 * (t_to - t_ic)) * sampling_rate_hz)))
    mids.append(int(round((starts[-1] + 0.5 * stand_s) * sampling_rate_hz)))  # the final standing
    acc += rng.normal(scale=0.05, size=acc.shape)
    gyr += rng.normal(scale=0.01, size=gyr.shape)
    return t, acc, gyr, np.asarray(mids)
