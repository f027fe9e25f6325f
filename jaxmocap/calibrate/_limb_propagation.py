"""Propagation of limb-length uncertainty to the walked distance and the stride lengths
(:func:`propagate_lengths`, :class:`LengthPropagation`)."""

from __future__ import annotations

import dataclasses

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._custom_types import ArrayLike, Float
from ..displacement import fk_displacement
from ._limbs import LimbData, LimbModel, LimbPrior, limb_parameter_names, theta_to_skeleton

__all__ = ["LengthPropagation", "propagate_lengths"]


@dataclasses.dataclass(frozen=True)
class LengthPropagation:
    """Walked distance and stride lengths implied by each parameter sample (NumPy).

    Attributes:
        distance_m: ``(N,)`` straight-line horizontal pelvis displacement, first → last sample.
        path_length_m: ``(N,)`` horizontal pelvis path length.
        stride_length_m: ``{"l": (N, S_l), "r": (N, S_r)}`` horizontal ankle displacement
            between the middles of consecutive stances of each foot.
        mean, std: ``{"distance_m", "path_length_m", "stride_length_m_l",
            "stride_length_m_r"}``; for strides, the mean over strides of each stride's
            posterior mean and standard deviation.
    """

    distance_m: np.ndarray
    path_length_m: np.ndarray
    stride_length_m: dict[str, np.ndarray]
    mean: dict[str, float]
    std: dict[str, float]


def _stance_mids(stance: np.ndarray) -> np.ndarray:
    s = np.concatenate([[False], stance > 0.5, [False]])
    d = np.diff(s.astype(int))
    starts = np.flatnonzero(d == 1)
    ends = np.flatnonzero(d == -1)
    return ((starts + ends - 1) // 2).astype(int)


@eqx.filter_jit
def _propagate(theta, data, prior, model, mids_l, mids_r):
    from .._kinematics import forward_kinematics

    def one(th):
        sk, _ = theta_to_skeleton(th, prior, model)
        q = data.q_world_segment.astype(th.dtype)
        pel = fk_displacement(
            sk, q, data.stance.astype(th.dtype), contact_softness_m=model.contact_softness_m
        ).pelvis_m
        d = pel[-1, :2] - pel[0, :2]
        path = jnp.sum(jnp.sqrt(jnp.sum(jnp.diff(pel[:, :2], axis=0) ** 2, axis=-1)))
        ankle = forward_kinematics(sk, q, pel).ankle  # (T, 2, 3)
        out = []
        for i, mids in enumerate((mids_l, mids_r)):
            a = ankle[mids, i, :2]
            out.append(jnp.sqrt(jnp.sum((a[1:] - a[:-1]) ** 2, axis=-1)))
        return jnp.sqrt(jnp.sum(d * d)), path, out[0], out[1]

    return jax.lax.map(one, theta)


def propagate_lengths(
    samples: Float[ArrayLike, "n p"],
    data: LimbData,
    prior: LimbPrior,
    model: LimbModel,
) -> LengthPropagation:
    """Push parameter samples (e.g. ``LimbPosterior.samples``) through the anchored chain
    (:func:`jaxmocap.displacement.fk_displacement`) to walked distance and stride lengths.

    Stances shorter than 0.2 s·rate are ignored for the stride midpoints; strides span the
    middles of consecutive stances of the same foot.
    """
    th = jnp.asarray(samples, data.q_world_segment.dtype)
    p = len(limb_parameter_names(model))
    if th.ndim != 2 or th.shape[1] != p:
        raise ValueError(f"propagate_lengths: samples must be (N, {p}), got {tuple(th.shape)}")
    st = np.asarray(data.stance)
    min_len = max(1, int(round(0.2 * data.sampling_rate_hz)))
    mids = []
    for i in range(2):
        s = st[:, i] > 0.5
        m = _stance_mids(s)
        # drop short flickers and the standing periods at both ends (not a stride's stance)
        s_pad = np.concatenate([[False], s, [False]])
        d = np.diff(s_pad.astype(int))
        lengths = np.flatnonzero(d == -1) - np.flatnonzero(d == 1)
        m = m[lengths >= min_len]
        mids.append(jnp.asarray(m, jnp.int32))
    dist, path, sl, sr = _propagate(th, data, prior, model, mids[0], mids[1])
    dist, path, sl, sr = (np.asarray(x) for x in (dist, path, sl, sr))
    ddof = 1 if dist.shape[0] > 1 else 0  # one sample: a spread of 0, not a NaN
    mean = {"distance_m": float(dist.mean()), "path_length_m": float(path.mean())}
    std = {"distance_m": float(dist.std(ddof=ddof)), "path_length_m": float(path.std(ddof=ddof))}
    for k, v in (("l", sl), ("r", sr)):
        if v.size:
            mean[f"stride_length_m_{k}"] = float(v.mean())
            std[f"stride_length_m_{k}"] = float(v.std(ddof=ddof, axis=0).mean())
    return LengthPropagation(dist, path, {"l": sl, "r": sr}, mean, std)
