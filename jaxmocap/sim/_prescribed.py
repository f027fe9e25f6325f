"""Simple prescribed motions (analytic, smooth) for tests, demos and sensor checks.

They are independent of the gait generator: sinusoidal joint motions on a drifting pelvis,
and a single segment rotating at constant rate (with everything else still).
"""

from __future__ import annotations

import numpy as np

from .._conventions import PLACEMENTS
from ._simulate import KinematicMotion

__all__ = ["sinusoidal_motion", "still_motion"]


def _exp(rv: np.ndarray) -> np.ndarray:
    a = np.linalg.norm(rv, axis=-1, keepdims=True)
    s = np.where(a > 1e-12, np.sin(0.5 * a) / np.where(a > 1e-12, a, 1.0), 0.5)
    return np.concatenate([np.cos(0.5 * a), s * rv], axis=-1)


def _mul(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    pw, pv = p[..., :1], p[..., 1:]
    qw, qv = q[..., :1], q[..., 1:]
    w = pw * qw - np.sum(pv * qv, axis=-1, keepdims=True)
    v = pw * qv + qw * pv + np.cross(pv, qv)
    return np.concatenate([w, v], axis=-1)


def sinusoidal_motion(
    duration_s: float = 2.0,
    sampling_rate_hz: float = 400.0,
    *,
    amplitude_rad: float = 0.4,
    speed_m_s: float = 0.8,
    seed: int = 0,
    stepping_hz: float = 1.0,
) -> KinematicMotion:
    """Every joint (and the pelvis) swinging sinusoidally about all three axes.

    Joint ``j`` rotates relative to its parent by ``exp(Σ_k a_jk sin(ω_jk t + φ_jk) e_k)``
    with random (seeded) frequencies in 0.5–2.5 Hz and phases; the pelvis translates forward
    at ``speed_m_s`` with a small vertical bob. ``contact`` alternates at ``stepping_hz``
    (left then right, half a period each), so that wobble has heel strikes to react to.
    """
    rng = np.random.default_rng(seed)
    t = np.arange(int(round(duration_s * sampling_rate_hz))) / sampling_rate_hz
    n = len(PLACEMENTS)
    freq = rng.uniform(0.5, 2.5, (n, 3))
    phase = rng.uniform(0, 2 * np.pi, (n, 3))
    amp = amplitude_rad * rng.uniform(0.3, 1.0, (n, 3))
    amp[0] *= 0.3
    rv = amp[None] * np.sin(2 * np.pi * freq[None] * t[:, None, None] + phase[None])
    rel = _exp(rv)
    parent = (None, 0, 1, 2, 0, 4, 5)
    q = np.empty_like(rel)
    for i in range(n):
        q[:, i] = rel[:, i] if parent[i] is None else _mul(q[:, parent[i]], rel[:, i])
    pos = np.stack(
        [speed_m_s * t, 0.05 * np.sin(2 * np.pi * 0.5 * t), 0.92 + 0.02 * np.sin(4 * np.pi * t)],
        axis=-1,
    )
    ph = (t * stepping_hz) % 1.0
    contact = np.stack([ph < 0.6, (ph >= 0.5) | (ph < 0.1)], axis=-1).astype(float)
    return KinematicMotion(time_s=t, pelvis_pos_m=pos, q_world_segment=q, contact=contact)


def still_motion(
    duration_s: float = 1.0, sampling_rate_hz: float = 400.0, *, pelvis_height_m: float = 0.93
) -> KinematicMotion:
    """Neutral standing, perfectly still (all segments aligned with the world, both feet down)."""
    t = np.arange(int(round(duration_s * sampling_rate_hz))) / sampling_rate_hz
    q = np.zeros((t.size, len(PLACEMENTS), 4))
    q[..., 0] = 1.0
    pos = np.zeros((t.size, 3))
    pos[:, 2] = pelvis_height_m
    return KinematicMotion(t, pos, q, np.ones((t.size, 2)))
