"""Skeleton: anthropometric defaults, validation, dict round trips, packaged data."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import REPO

from jaxmocap import (
    SegmentLengthsWarning,
    Skeleton,
    anthropometric_ratios,
    default_skeleton,
    skeleton_from_dict,
    skeleton_to_dict,
    validate_skeleton,
)
from jaxmocap._skeleton import SKELETON_FIELDS, plausible_ranges_m


def test_packaged_anthropometrics_identical_to_documented_source():
    doc = (REPO / "calibration" / "anthropometrics.toml").read_bytes()
    pkg = (REPO / "jaxmocap" / "data" / "anthropometrics.toml").read_bytes()
    assert doc == pkg, (
        "jaxmocap/data/anthropometrics.toml must equal calibration/anthropometrics.toml"
    )


def test_ratios_are_winter_fig_4_1():
    r = anthropometric_ratios()
    # Drillis & Contini in Winter (2009) Fig. 4.1: hip 0.530 H, knee 0.285 H, ankle 0.039 H,
    # foot length 0.152 H, hip width 0.191 H (the last two split by stated assumptions).
    assert r["thigh_m"] == pytest.approx(0.530 - 0.285)
    assert r["shank_m"] == pytest.approx(0.285 - 0.039)
    assert r["ankle_height_m"] == pytest.approx(0.039)
    assert r["foot_m"] + r["heel_m"] == pytest.approx(0.152)
    assert r["heel_m"] == pytest.approx(0.2 * 0.152)
    assert r["hip_width_m"] == pytest.approx(0.52 * 0.191)


def test_default_skeleton_values_and_dtype(dtype):
    sk = default_skeleton(1.75, dtype=dtype)
    for f in SKELETON_FIELDS:
        assert getattr(sk, f).dtype == dtype
    np.testing.assert_allclose(sk.thigh_m, [0.42875, 0.42875], rtol=1e-6)
    np.testing.assert_allclose(sk.shank_m, [0.4305, 0.4305], rtol=1e-6)
    np.testing.assert_allclose(sk.leg_length_m, [0.92750, 0.92750], rtol=1e-6)
    np.testing.assert_allclose(sk.foot_length_m, [0.266, 0.266], rtol=1e-6)
    assert sk.hip_width_m.shape == ()
    np.testing.assert_allclose(sk.hip_width_m, 0.52 * 0.191 * 1.75, rtol=1e-6)
    validate_skeleton(sk)
    # Leg length ≈ greater-trochanter height of Fig. 4.1 (0.530 H).
    np.testing.assert_allclose(sk.leg_length_m, 0.530 * 1.75, rtol=1e-6)


@pytest.mark.parametrize("h", [175.0, 0.0, -1.7, float("nan"), "tall"])
def test_default_skeleton_rejects_bad_height(h):
    with pytest.raises(ValueError, match="height_m"):
        default_skeleton(h)


def test_skeleton_is_a_pytree_that_vmaps_and_grads():
    sk = default_skeleton(1.7)
    leaves = jax.tree_util.tree_leaves(sk)
    assert len(leaves) == len(SKELETON_FIELDS)
    batched = jax.tree_util.tree_map(lambda x: jnp.stack([x, 1.1 * x]), sk)
    total = jax.vmap(lambda s: jnp.sum(s.thigh_m) + s.hip_width_m)(batched)
    np.testing.assert_allclose(total[1], 1.1 * total[0])
    g = jax.grad(lambda s: jnp.sum(s.leg_length_m))(sk)
    np.testing.assert_allclose(g.thigh_m, [1.0, 1.0])
    np.testing.assert_allclose(g.heel_m, [0.0, 0.0])
    validate_skeleton(batched, name="cohort")


def _good(**over):
    d = {
        "thigh": 0.43,
        "shank": [0.42, 0.43],
        "foot": 0.21,
        "heel": 0.05,
        "ankle_height": 0.07,
        "pelvis_width": 0.17,
    }
    d.update(over)
    return d


def test_dict_round_trip_and_scalars_both_sides():
    sk = skeleton_from_dict(_good())
    np.testing.assert_allclose(sk.thigh_m, [0.43, 0.43])
    np.testing.assert_allclose(sk.shank_m, [0.42, 0.43])
    d = skeleton_to_dict(sk)
    assert d["pelvis_width"] == pytest.approx(0.17)
    sk2 = skeleton_from_dict(d)
    for f in SKELETON_FIELDS:
        np.testing.assert_array_equal(getattr(sk, f), getattr(sk2, f))
    # field names are accepted too
    sk3 = skeleton_from_dict({f: np.asarray(getattr(sk, f)).tolist() for f in SKELETON_FIELDS})
    np.testing.assert_array_equal(sk3.shank_m, sk.shank_m)


def test_dict_sidecar_subset_filled_from_height_and_foot_length_split():
    sk = skeleton_from_dict({"thigh": 0.45, "foot_length": 0.27}, height_m=1.8, notes=[])
    np.testing.assert_allclose(sk.thigh_m, [0.45, 0.45])
    np.testing.assert_allclose(sk.foot_m + sk.heel_m, [0.27, 0.27])
    np.testing.assert_allclose(sk.heel_m, [0.054, 0.054])
    np.testing.assert_allclose(sk.shank_m, default_skeleton(1.8).shank_m)
    with pytest.raises(ValueError, match="no segment length given"):
        skeleton_from_dict({})
    with pytest.raises(ValueError, match="not both"):
        skeleton_from_dict(_good(foot_length=0.27))


@pytest.mark.parametrize(
    ("over", "match"),
    [
        ({"thigh": -0.4}, r"thigh_m \(left\).*positive"),
        ({"shank": [0.42, 0.0]}, r"shank_m \(right\).*positive"),
        ({"foot": 21.0}, r"foot_m \(left\).*cm or mm"),
        ({"heel": float("nan")}, r"heel_m \(left\): non-finite"),
        ({"ankle_height": float("inf")}, r"ankle_height_m.*non-finite"),
        ({"pelvis_width": 170.0}, r"hip_width_m.*plausible range"),
        ({"thigh": [0.4, 0.4, 0.4]}, r"thigh.*\[left, right\]"),
        ({"pelvis_width": [0.1, 0.2]}, r"pelvis_width.*scalar"),
        ({"tibia": 0.4}, r"unknown key"),
        ({"thigh": "long"}, r"thigh"),
    ],
)
def test_dict_bad_values_name_field_and_side(over, match):
    with pytest.raises(ValueError, match=match):
        skeleton_from_dict(_good(**over))


def test_validate_skeleton_shapes_and_types():
    sk = default_skeleton(1.75)
    with pytest.raises(ValueError, match="expected a jaxmocap.Skeleton"):
        validate_skeleton({"thigh_m": 0.4})
    bad = Skeleton(**{**{f: getattr(sk, f) for f in SKELETON_FIELDS}, "thigh_m": jnp.ones(3) * 0.4})
    with pytest.raises(ValueError, match=r"thigh_m: expected shape \(2,\)"):
        validate_skeleton(bad)
    bad = Skeleton(**{**{f: getattr(sk, f) for f in SKELETON_FIELDS}, "foot_m": None})
    with pytest.raises(ValueError, match="missing field"):
        validate_skeleton(bad)
    bad = Skeleton(**{**{f: getattr(sk, f) for f in SKELETON_FIELDS}, "heel_m": jnp.array([1, 1])})
    with pytest.raises(ValueError, match="floating"):
        validate_skeleton(bad)
    lo, hi = plausible_ranges_m()["thigh_m"]
    ok = Skeleton(
        **{**{f: getattr(sk, f) for f in SKELETON_FIELDS}, "thigh_m": jnp.array([lo, hi])}
    )
    validate_skeleton(ok)
    batched = jax.tree_util.tree_map(lambda x: jnp.stack([x, x]), sk)
    batched = Skeleton(
        **{
            **{f: getattr(batched, f) for f in SKELETON_FIELDS},
            "shank_m": batched.shank_m.at[1, 0].set(4.3),
        }
    )
    with pytest.raises(ValueError, match=r"shank_m \(left\).*batch index \(1,\)"):
        validate_skeleton(batched)


def test_to_dict_rejects_batched():
    batched = jax.tree_util.tree_map(lambda x: jnp.stack([x, x]), default_skeleton(1.7))
    with pytest.raises(ValueError, match="unbatched"):
        skeleton_to_dict(batched)


def test_dict_dtype_follows_request(dtype):
    sk = skeleton_from_dict({"thigh": 0.45}, height_m=1.8, dtype=dtype, notes=[])
    assert all(getattr(sk, f).dtype == dtype for f in SKELETON_FIELDS)
    np.testing.assert_allclose(sk.shank_m, default_skeleton(1.8).shank_m, rtol=1e-6)
    with pytest.raises(ValueError, match="height_m"):
        skeleton_from_dict({"thigh": 0.45}, height_m=180.0)


# --------------------------------------------------------------------------------------------
# any subset of segment lengths completes (sidecars as labs write them)
# --------------------------------------------------------------------------------------------

_SIDECAR_KEYS = ("thigh", "shank", "foot", "heel", "ankle_height", "pelvis_width")
_FIELD = dict(zip(_SIDECAR_KEYS, SKELETON_FIELDS))


def _subset_dict(keys, stature, scale, suffix):
    """Lengths of a ``stature`` skeleton, each scaled by ``scale[key]``, under sidecar keys
    (with ``_m`` when ``suffix``)."""
    r = anthropometric_ratios()
    return {k + ("_m" if suffix else ""): scale[k] * r[_FIELD[k]] * stature for k in keys}


@pytest.mark.parametrize("suffix", [False, True], ids=["plain", "_m"])
@pytest.mark.parametrize("with_height", [False, True], ids=["no_height", "height"])
@pytest.mark.parametrize("mask", range(1, 64))
def test_every_subset_of_segment_lengths_completes(mask, with_height, suffix):
    keys = [k for i, k in enumerate(_SIDECAR_KEYS) if mask >> i & 1]
    rng = np.random.default_rng(mask)
    scale = {k: float(rng.uniform(0.93, 1.07)) for k in _SIDECAR_KEYS}  # people differ
    stature = 1.68
    d = _subset_dict(keys, stature, scale, suffix)
    notes: list[str] = []
    sk = skeleton_from_dict(d, height_m=stature if with_height else None, notes=notes)
    validate_skeleton(sk)
    r = anthropometric_ratios()
    for k in keys:  # given values untouched
        np.testing.assert_array_equal(
            np.asarray(getattr(sk, _FIELD[k])),
            np.broadcast_to(d[k + "_m" * suffix], (2,))
            if _FIELD[k] != "hip_width_m"
            else d[k + "_m" * suffix],
        )
    filled = [f for f in SKELETON_FIELDS if f not in {_FIELD[k] for k in keys}]
    if not filled:
        assert notes == []
        return
    (note,) = notes
    assert note.startswith("segment_lengths_m: " + ", ".join(filled) + " filled from")
    # the filled ones: ratio * one stature (the given height, or the one the note states)
    h = np.asarray(getattr(sk, filled[0])).ravel()[0] / r[filled[0]]
    for f in filled:
        np.testing.assert_allclose(np.asarray(getattr(sk, f)), r[f] * h, rtol=1e-12)
    if with_height:
        assert h == pytest.approx(stature)
        assert "the given height_m 1.68 m" in note
    else:
        assert f"a stature of {h:.2f} m estimated from " in note
        assert note.endswith(", ".join(_FIELD[k] for k in keys))
        # within the spread of the given lengths' own predictions
        preds = [scale[k] * stature for k in keys]
        assert min(preds) - 1e-9 <= h <= max(preds) + 1e-9


def test_stature_estimate_weights_leg_segments():
    """Thigh and shank predict stature best: a hip width off by 30 % barely moves the
    estimate, a thigh off by 30 % moves it much more."""
    r = anthropometric_ratios()
    h = 1.80
    legs = {"thigh": r["thigh_m"] * h, "shank": r["shank_m"] * h}
    n1: list[str] = []
    skeleton_from_dict({**legs, "pelvis_width": 1.3 * r["hip_width_m"] * h}, notes=n1)
    n2: list[str] = []
    skeleton_from_dict(
        {"thigh": 1.3 * r["thigh_m"] * h, "shank": r["shank_m"] * h, "pelvis_width": 0.178},
        notes=n2,
    )

    def stature(note):
        return float(note.split("a stature of ")[1].split(" m")[0])

    assert abs(stature(n1[0]) - h) < 0.04
    assert stature(n2[0]) - h > 0.2


def test_lab_sidecar_example_and_warning_when_no_notes_list():
    lab = {"thigh_m": 0.45, "shank_m": 0.43, "pelvis_width_m": 0.25}
    with pytest.warns(SegmentLengthsWarning, match=r"foot_m, heel_m, ankle_height_m filled"):
        sk = skeleton_from_dict(lab)
    np.testing.assert_array_equal(sk.thigh_m, [0.45, 0.45])
    assert float(sk.hip_width_m) == 0.25
    notes: list[str] = []
    skeleton_from_dict(dict(_good()), notes=notes)  # complete: nothing to say
    assert notes == []


@pytest.mark.parametrize(
    ("d", "height", "match"),
    [
        ({"thigh": 45.0}, None, r"thigh_m \(left\).*cm or mm"),
        ({"thigh_m": 0.45, "shank_m": 4.3}, None, r"shank_m \(left\).*plausible"),
        ({"pelvis_width": 0.01}, None, r"hip_width_m.*too short"),
        ({"foot": 0.045}, None, r"the given foot_m imply a stature of 0.37 m"),
        ({"ankle_height": 0.021}, None, r"thigh_m.*filled: .*estimated from ankle_height_m"),
        ({"thigh": 0.45}, 18.0, r"height_m"),
        ({"thigh": 0.45, "thigh_m": 0.45}, None, r"given twice"),
    ],
)
def test_implausible_given_values_refused_by_name(d, height, match):
    with pytest.raises(ValueError, match=match):
        skeleton_from_dict(d, height_m=height, notes=[])
