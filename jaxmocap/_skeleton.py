"""The 7-segment lower-body model and its parameters (segment lengths in metres).

Topology (fixed, from :mod:`jaxmocap._conventions`): a pelvis and, per side, thigh, shank and
foot; six joints (hip, knee, ankle per side). Segment frames in neutral standing: ``x``
forward, ``y`` left, ``z`` up (towards the proximal joint).

Geometry, in each segment's own frame (the forward-kinematics chain of
:func:`jaxmocap.forward_kinematics`):

- pelvis: origin at the **midpoint between the two hip joint centres**; the hip joint centres
  are at ``(0, +hip_width_m/2, 0)`` (left) and ``(0, -hip_width_m/2, 0)`` (right);
- thigh: origin at the hip joint centre, knee joint centre at ``(0, 0, -thigh_m)``;
- shank: origin at the knee joint centre, ankle joint centre at ``(0, 0, -shank_m)``;
- foot: origin at the ankle joint centre, toe tip at ``(foot_m, 0, -ankle_height_m)`` and heel
  at ``(-heel_m, 0, -ankle_height_m)`` (both on the sole).

Per-side arrays are ordered ``[left, right]``.
"""

from __future__ import annotations

import functools
import math
import tomllib
import warnings
from collections.abc import Mapping
from importlib import resources
from typing import Any

import equinox as eqx
import jax.numpy as jnp
import numpy as np

from ._custom_types import Array, Float

__all__ = [
    "Skeleton",
    "SKELETON_FIELDS",
    "default_skeleton",
    "validate_skeleton",
    "skeleton_from_dict",
    "skeleton_to_dict",
    "anthropometric_ratios",
    "plausible_ranges_m",
    "SegmentLengthsWarning",
]


class SegmentLengthsWarning(UserWarning):
    """Segment lengths filled in from anthropometric ratios (:func:`skeleton_from_dict`)."""


SKELETON_FIELDS: tuple[str, ...] = (
    "thigh_m",
    "shank_m",
    "foot_m",
    "heel_m",
    "ankle_height_m",
    "hip_width_m",
)
"""Names of the length leaves of :class:`Skeleton`, in a fixed order."""

_PER_SIDE = ("thigh_m", "shank_m", "foot_m", "heel_m", "ankle_height_m")
_SIDE_NAMES = ("left", "right")


class Skeleton(eqx.Module):
    """Segment lengths of the 7-segment lower-body model (all traced leaves, metres).

    The topology (7 segments, 6 joints, in ``jaxmocap.conventions.SEGMENTS`` / ``JOINTS``
    order) is fixed and not stored; only lengths are, so a ``Skeleton`` can be fitted,
    differentiated and ``vmap``-ed over subjects (add leading batch axes to every leaf).

    Attributes:
        thigh_m: ``(2,)`` ``[left, right]`` hip joint centre → knee joint centre.
        shank_m: ``(2,)`` knee joint centre → ankle joint centre.
        foot_m: ``(2,)`` ankle joint centre → toe tip, measured forward along the foot ``x`` axis.
        heel_m: ``(2,)`` ankle joint centre → heel, measured backward along the foot ``x`` axis.
        ankle_height_m: ``(2,)`` ankle joint centre above the sole (along the foot ``z`` axis).
        hip_width_m: ``()`` distance between the two hip joint centres. The pelvis segment
            origin is the midpoint between them.
    """

    thigh_m: Float[Array, "*batch 2"]
    shank_m: Float[Array, "*batch 2"]
    foot_m: Float[Array, "*batch 2"]
    heel_m: Float[Array, "*batch 2"]
    ankle_height_m: Float[Array, "*batch 2"]
    hip_width_m: Float[Array, "*batch"]

    @property
    def dtype(self):
        return jnp.result_type(self.thigh_m)

    @property
    def leg_length_m(self) -> Float[Array, "*batch 2"]:
        """Hip joint centre to the sole in neutral standing, ``thigh + shank + ankle_height``."""
        return self.thigh_m + self.shank_m + self.ankle_height_m

    @property
    def foot_length_m(self) -> Float[Array, "*batch 2"]:
        """Heel to toe tip, ``heel_m + foot_m``."""
        return self.heel_m + self.foot_m

    def astype(self, dtype) -> Skeleton:
        """The same skeleton with every leaf cast to ``dtype``."""
        return Skeleton(**{f: jnp.asarray(getattr(self, f), dtype=dtype) for f in SKELETON_FIELDS})


# --------------------------------------------------------------------------------------------
# Anthropometric data (package copy of calibration/anthropometrics.toml)
# --------------------------------------------------------------------------------------------


@functools.lru_cache(maxsize=1)
def _anthropometrics_toml() -> dict[str, Any]:
    text = resources.files("jaxmocap").joinpath("data", "anthropometrics.toml").read_text("utf-8")
    data = tomllib.loads(text)
    if data.get("format") != "jaxmocap-anthropometrics/1":
        raise ValueError(
            "jaxmocap/data/anthropometrics.toml: expected format 'jaxmocap-anthropometrics/1', "
            f"got {data.get('format')!r}"
        )
    return data


def anthropometric_ratios() -> dict[str, float]:
    """Segment lengths as fractions of body height, as used by :func:`default_skeleton`.

    Read from the packaged ``jaxmocap/data/anthropometrics.toml`` (identical to
    ``calibration/anthropometrics.toml``): Drillis & Contini (1966) as tabulated in Winter,
    *Biomechanics and Motor Control of Human Movement*, 4th ed., 2009, Fig. 4.1
    (doi:10.1002/9780470549148), plus two stated assumptions (the heel fraction of the foot and
    the hip-joint-centre fraction of the hip width; see the file).

    Returns:
        ``{field: ratio}`` for every field of :class:`Skeleton` (``length_m = ratio * height_m``).
    """
    d = _anthropometrics_toml()
    h = d["landmark_height"]
    heel_frac = float(d["assumption"]["heel_fraction_of_foot_length"]["value"])
    hjc_frac = float(d["assumption"]["hip_joint_centre_fraction_of_hip_width"]["value"])
    foot_len = float(d["length"]["foot"])
    return {
        "thigh_m": float(h["greater_trochanter"]) - float(h["knee"]),
        "shank_m": float(h["knee"]) - float(h["ankle"]),
        "foot_m": (1.0 - heel_frac) * foot_len,
        "heel_m": heel_frac * foot_len,
        "ankle_height_m": float(h["ankle"]),
        "hip_width_m": hjc_frac * float(d["width"]["hip"]),
    }


def plausible_ranges_m() -> dict[str, tuple[float, float]]:
    """``{field: (low, high)}`` (m) outside which :func:`validate_skeleton` rejects a length."""
    r = _anthropometrics_toml()["plausible_range_m"]
    out = {f"{k}_m": (float(v[0]), float(v[1])) for k, v in r.items() if k != "height"}
    out["height_m"] = (float(r["height"][0]), float(r["height"][1]))
    return out


def default_skeleton(height_m: float, *, dtype=None) -> Skeleton:
    """A symmetric skeleton scaled from body height by published segment ratios.

    Lengths are ``ratio * height_m`` with the ratios of :func:`anthropometric_ratios`
    (Drillis & Contini 1966 in Winter 2009, Fig. 4.1): thigh 0.245 H (greater trochanter to
    knee), shank 0.246 H (knee to ankle), ankle height 0.039 H, foot length 0.152 H split 0.8/0.2
    into ankle→toe and ankle→heel (assumption), hip-joint-centre distance 0.52 × 0.191 H
    (assumption). For 1.75 m: thigh 0.429 m, shank 0.4305 m, foot 0.213 m, heel 0.053 m, ankle
    height 0.068 m, hip width 0.174 m.

    Args:
        height_m: standing body height in metres (a Python or concrete number, checked here;
            for a traced height use ``jnp`` arithmetic on :func:`anthropometric_ratios`).
        dtype: floating dtype of the leaves (default: JAX's default float).

    Raises:
        ValueError: for a non-finite height or one outside the plausible range.
    """
    try:
        h = float(height_m)
    except (TypeError, ValueError) as e:
        raise ValueError(
            f"default_skeleton: height_m must be a number in metres, got {height_m!r}"
        ) from e
    lo, hi = plausible_ranges_m()["height_m"]
    if not math.isfinite(h) or not (lo <= h <= hi):
        raise ValueError(
            f"default_skeleton: height_m={height_m!r} is not a plausible body height; expected "
            f"{lo}..{hi} m (is it in cm or mm?)"
        )
    dtype = jnp.result_type(float) if dtype is None else dtype
    ratios = anthropometric_ratios()
    leaves = {}
    for f in SKELETON_FIELDS:
        v = ratios[f] * h
        leaves[f] = jnp.full((2,), v, dtype=dtype) if f in _PER_SIDE else jnp.asarray(v, dtype)
    return Skeleton(**leaves)


# --------------------------------------------------------------------------------------------
# Validation and dict conversion (outside jit)
# --------------------------------------------------------------------------------------------


def validate_skeleton(sk: Any, *, name: str = "skeleton") -> Skeleton:
    """Check a concrete skeleton outside ``jit``; raise ``ValueError`` naming field and side.

    Checks: it is a :class:`Skeleton` with every field; per-side leaves have shape
    ``(*batch, 2)`` and ``hip_width_m`` has shape ``(*batch,)`` with one common batch shape;
    values are floating, finite, positive and inside :func:`plausible_ranges_m`.

    Returns:
        ``sk`` unchanged.
    """
    if not isinstance(sk, Skeleton):
        raise ValueError(f"{name}: expected a jaxmocap.Skeleton, got {type(sk).__name__}")
    missing = [f for f in SKELETON_FIELDS if getattr(sk, f, None) is None]
    if missing:
        raise ValueError(f"{name}: missing field(s) {missing}; every one of {SKELETON_FIELDS}")
    hw = np.asarray(sk.hip_width_m)
    batch = hw.shape
    ranges = plausible_ranges_m()
    for f in SKELETON_FIELDS:
        arr = np.asarray(getattr(sk, f))
        if not np.issubdtype(arr.dtype, np.floating):
            raise ValueError(f"{name}.{f}: expected a floating array, got dtype {arr.dtype}")
        want = batch + (2,) if f in _PER_SIDE else batch
        if arr.shape != want:
            what = "[left, right] per side" if f in _PER_SIDE else "a scalar per skeleton"
            raise ValueError(
                f"{name}.{f}: expected shape {want} ({what}; batch shape {batch} taken from "
                f"hip_width_m), got {arr.shape}"
            )
        lo, hi = ranges[f]
        sides = _SIDE_NAMES if f in _PER_SIDE else (None,)
        for s, side in enumerate(sides):
            vals = arr[..., s] if side is not None else arr
            where = f" ({side})" if side is not None else ""
            bad = ~np.isfinite(vals)
            if bad.any():
                idx = np.unravel_index(int(np.argmax(bad)), vals.shape) if vals.ndim else ()
                idx = tuple(int(i) for i in idx)
                raise ValueError(f"{name}.{f}{where}: non-finite value {vals[idx]!r} at {idx}")
            out = (vals < lo) | (vals > hi)
            if out.any():
                idx = np.unravel_index(int(np.argmax(out)), vals.shape) if vals.ndim else ()
                idx = tuple(int(i) for i in idx)
                v = float(vals[idx])
                if v <= 0:
                    hint = " (lengths must be positive)"
                else:
                    hint = " (is it in cm or mm?)" if v > hi else " (too short for a human)"
                at = f" at batch index {idx}" if idx else ""
                raise ValueError(
                    f"{name}.{f}{where}: {v!r} m{at} is outside the plausible range "
                    f"{lo}..{hi} m{hint}"
                )
    return sk


# sidecar / dict key -> Skeleton field
_DICT_KEYS = {
    "thigh": "thigh_m",
    "shank": "shank_m",
    "foot": "foot_m",
    "heel": "heel_m",
    "ankle_height": "ankle_height_m",
    "pelvis_width": "hip_width_m",
    "hip_width": "hip_width_m",
}


def _stature_cv() -> dict[str, float]:
    """``{key: relative spread}`` of stature predicted from one length (see the TOML)."""
    d = _anthropometrics_toml()["assumption"]["stature_prediction_cv"]
    return {k: float(v) for k, v in d.items() if k not in ("kind", "reason")}


def skeleton_from_dict(
    d: Mapping[str, Any],
    *,
    height_m: float | None = None,
    dtype=None,
    name: str = "segment_lengths_m",
    notes: list[str] | None = None,
) -> Skeleton:
    """Build a skeleton from a dict such as a trial sidecar's ``subject.segment_lengths_m``.

    Keys (metres; each a scalar for both sides or ``[left, right]``): ``thigh``, ``shank``,
    ``foot`` (ankle → toe tip, as :attr:`Skeleton.foot_m`), ``heel``, ``ankle_height``,
    ``pelvis_width`` (= ``hip_width``, the distance between the hip joint centres). The field
    names themselves (``thigh_m``, ``pelvis_width_m`` ...) are accepted too. ``foot_length``
    (heel → toe tip, what one measures on a subject) may replace ``foot``/``heel``: it is split
    with the default heel fraction unless ``heel`` is given.

    Any subset may be given. Missing lengths are ``ratio * stature`` with the ratios of
    :func:`anthropometric_ratios`: the stature is ``height_m`` when given, otherwise it is
    estimated from the given lengths as the inverse-variance weighted mean of
    ``length / ratio`` (mean of both sides), with the relative spreads of
    ``[assumption.stature_prediction_cv]`` in ``anthropometrics.toml`` (thigh and shank
    weigh most: long bones predict stature best, Trotter & Gleser 1952,
    doi:10.1002/ajpa.1330100407). Given values are never changed. What was filled, and from
    what, is said in one message (``"segment_lengths_m: foot_m, heel_m, ankle_height_m filled
    from anthropometric ratios of a stature of 1.78 m estimated from thigh_m, shank_m"``):
    appended to ``notes`` when a list is given, else emitted as a
    :class:`SegmentLengthsWarning`.

    Args:
        d: the lengths, metres.
        height_m: standing body height in metres, or ``None``.
        dtype: floating dtype of the leaves (default: JAX's default float).
        name: what error messages and the note call ``d``.
        notes: a list to append the fill message to (instead of a Python warning).

    Raises:
        ValueError: unknown keys, wrong shapes, implausible given values (naming the key),
            an empty dict without ``height_m``, or a stature estimated from the given lengths
            that is not a plausible human height.
    """
    if not isinstance(d, Mapping):
        raise ValueError(f"{name}: expected a mapping of segment lengths, got {type(d).__name__}")
    vals: dict[str, np.ndarray] = {}
    unknown = []
    foot_length = None
    for k, v in d.items():
        if k in ("foot_length", "foot_length_m"):
            foot_length = (k, v)
            continue
        base = k[:-2] if k.endswith("_m") and k[:-2] in _DICT_KEYS else k
        field = _DICT_KEYS.get(base, k if k in SKELETON_FIELDS else None)
        if field is None:
            unknown.append(k)
            continue
        if field in vals:
            raise ValueError(f"{name}: {k!r} given twice (as {field})")
        try:
            arr = np.asarray(v, dtype=np.float64)
        except (TypeError, ValueError) as e:
            raise ValueError(f"{name}.{k}: expected a number or [left, right], got {v!r}") from e
        if field in _PER_SIDE:
            if arr.shape == ():
                arr = np.full((2,), float(arr))
            elif arr.shape != (2,):
                raise ValueError(f"{name}.{k}: expected a scalar or [left, right], got {v!r}")
        elif arr.shape != ():
            raise ValueError(f"{name}.{k}: expected a scalar, got {v!r}")
        vals[field] = arr
    if unknown:
        known = sorted(_DICT_KEYS) + ["foot_length", "<key>_m"]
        raise ValueError(f"{name}: unknown key(s) {unknown}; known: {known}")
    ratios = anthropometric_ratios()
    given = list(vals)  # fields given as such, in the dict's order
    filled_from_foot = []
    if foot_length is not None:
        k, v = foot_length
        try:
            arr = np.asarray(v, dtype=np.float64)
        except (TypeError, ValueError) as e:
            raise ValueError(f"{name}.{k}: expected a number or [left, right], got {v!r}") from e
        arr = np.full((2,), float(arr)) if arr.shape == () else arr
        if arr.shape != (2,):
            raise ValueError(f"{name}.{k}: expected a scalar or [left, right], got {v!r}")
        if "foot_m" in vals:
            raise ValueError(
                f"{name}: give either 'foot' (ankle to toe) or 'foot_length', not both"
            )
        if "heel_m" not in vals:
            vals["heel_m"] = arr * ratios["heel_m"] / (ratios["heel_m"] + ratios["foot_m"])
            filled_from_foot.append("heel_m")
        vals["foot_m"] = arr - vals["heel_m"]
        filled_from_foot.insert(0, "foot_m")
    # given values first, each by name (the missing ones are plausible placeholders here)
    dtype = jnp.result_type(float) if dtype is None else dtype
    _check_given(vals, default_skeleton(1.75), name)
    missing = [f for f in SKELETON_FIELDS if f not in vals]
    note = None
    if missing:
        if height_m is not None:
            default_skeleton(height_m)  # validates the height (raises with a clear message)
            stature = float(height_m)
            source = f"the given height_m {stature:.2f} m"
        else:
            cv = _stature_cv()
            preds = []  # (label, stature, weight)
            for f in given:
                preds.append((f, float(np.mean(vals[f])) / ratios[f], cv[f[:-2]] ** -2))
            if foot_length is not None:
                r_fl = ratios["foot_m"] + ratios["heel_m"]
                fl = float(np.mean(vals["foot_m"] + vals["heel_m"]))
                preds.append(("foot_length", fl / r_fl, cv["foot_length"] ** -2))
            if not preds:
                raise ValueError(
                    f"{name}: no segment length given and no height_m to scale a default "
                    "skeleton from"
                )
            w = np.array([p[2] for p in preds])
            stature = float(np.sum(w * np.array([p[1] for p in preds])) / np.sum(w))
            labels = ", ".join(p[0] for p in preds)
            lo, hi = plausible_ranges_m()["height_m"]
            if not lo <= stature <= hi:
                raise ValueError(
                    f"{name}: the given {labels} imply a stature of {stature:.2f} m, outside "
                    f"{lo}..{hi} m; check their units"
                )
            source = f"a stature of {stature:.2f} m estimated from {labels}"
        for f in missing:
            v = ratios[f] * stature
            vals[f] = np.full((2,), v) if f in _PER_SIDE else np.asarray(v)
        note = f"{name}: {', '.join(missing)} filled from anthropometric ratios of {source}"
    if filled_from_foot:
        split = (
            f"{name}: {', '.join(filled_from_foot)} from foot_length split by the heel "
            f"fraction {ratios['heel_m'] / (ratios['heel_m'] + ratios['foot_m']):.2f}"
        )
        note = split if note is None else f"{note}; {split.split(': ', 1)[1]}"
    sk = Skeleton(**{f: jnp.asarray(vals[f], dtype=dtype) for f in SKELETON_FIELDS})
    try:
        validate_skeleton(sk, name=name)
    except ValueError as err:  # only a filled length can fail here: say so
        raise ValueError(f"{err} (filled: {note})") from None
    if note is not None:
        if notes is not None:
            notes.append(note)
        else:
            warnings.warn(note, SegmentLengthsWarning, stacklevel=2)
    return sk


def _check_given(vals: Mapping[str, np.ndarray], placeholder: Skeleton, name: str) -> None:
    """:func:`validate_skeleton` on the given lengths alone (plausible placeholders elsewhere),
    so that an implausible given value is refused by name before anything is estimated."""
    leaves = {f: vals[f] if f in vals else np.asarray(getattr(placeholder, f)) for f in vals}
    for f in SKELETON_FIELDS:
        leaves.setdefault(f, np.asarray(getattr(placeholder, f)))
    validate_skeleton(Skeleton(**leaves), name=name)


def skeleton_to_dict(sk: Skeleton) -> dict[str, Any]:
    """Plain-Python dict (JSON-ready) of an unbatched skeleton, with sidecar key names.

    Keys: ``thigh``, ``shank``, ``foot``, ``heel``, ``ankle_height`` (``[left, right]`` lists)
    and ``pelvis_width`` (float), all metres; :func:`skeleton_from_dict` inverts it exactly.
    """
    validate_skeleton(sk)
    if np.ndim(sk.hip_width_m) != 0:
        raise ValueError(
            f"skeleton_to_dict: expected an unbatched skeleton, got batch shape "
            f"{np.shape(sk.hip_width_m)}"
        )
    out: dict[str, Any] = {}
    for key in ("thigh", "shank", "foot", "heel", "ankle_height"):
        out[key] = [float(x) for x in np.asarray(getattr(sk, _DICT_KEYS[key]))]
    out["pelvis_width"] = float(np.asarray(sk.hip_width_m))
    return out
