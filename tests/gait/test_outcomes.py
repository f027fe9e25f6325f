"""Spatiotemporal outcomes (jaxmocap.gait.gait_outcomes) on an analytic walk with known steps,
and on the gaitmap example walk against its mocap stride events."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from conftest import shared_data

from jaxmocap.gait import gait_outcomes, symmetry_index

RATE = 100.0  # Hz; the analytic walk is built in samples so that events are exact
STRIDE, STANCE, SWING = 110, 66, 44  # samples: 1.1 s stride, 60 % stance
STEP_M, HALF_WIDTH_M = 0.7, 0.1


def _walk():
    """Both feet standing side by side, five left and four right full strides' worth of
    contacts, and a closing right step that only joins the left foot (a half stride).

    Returns ``(t, contact (T, 2), feet (T, 2, 3), truth)``.
    """
    # per foot: list of (ic_sample, to_sample or None, x of the footprint)
    first_ic_l = 144  # left leaves the standing pose at 100 (TO) and lands 44 later
    left = [(0, 100, 0.0)]
    left += [
        (first_ic_l + k * STRIDE, first_ic_l + k * STRIDE + STANCE, STEP_M + 2 * STEP_M * k)
        for k in range(5)
    ]
    left[-1] = (left[-1][0], None, left[-1][2])  # the last left contact stays until the end
    first_ic_r = first_ic_l + STRIDE // 2
    right = [(0, first_ic_r - SWING, 0.0)]
    right += [
        (first_ic_r + k * STRIDE, first_ic_r + k * STRIDE + STANCE, 2 * STEP_M * (k + 1))
        for k in range(4)
    ]
    last_l_ic, last_l_x = left[-1][0], left[-1][2]
    right.append((right[-1][0] + STRIDE, None, last_l_x))  # closing step: beside the left foot
    n = last_l_ic + 2 * STRIDE
    t = np.arange(n) / RATE
    contact = np.zeros((n, 2), bool)
    feet = np.zeros((n, 2, 3))
    for i, (foot, y) in enumerate(((left, HALF_WIDTH_M), (right, -HALF_WIDTH_M))):
        for (ic, to, x), nxt in zip(foot, foot[1:] + [None]):
            end = n if to is None else to
            contact[ic:end, i] = True
            feet[ic:end, i, 0] = x
            if nxt is not None:  # swing: straight from this footprint to the next
                a, b = to, nxt[0]
                feet[a:b, i, 0] = np.linspace(x, nxt[2], b - a, endpoint=False)
        feet[:, i, 1] = y
    truth = {
        "ic_l": [s[0] / RATE for s in left[1:]],
        "to_l": [s[1] / RATE for s in left if s[1] is not None],
        "ic_r": [s[0] / RATE for s in right[1:]],
        "to_r": [s[1] / RATE for s in right if s[1] is not None],
    }
    return t, contact, feet, truth


def test_analytic_walk_known_steps():
    t, contact, feet, truth = _walk()
    out = gait_outcomes(t, contact, feet_m=feet)
    left, right = out.left, out.right
    # the closing right half stride (same duration, half the length) is not a stride
    assert left.n_strides == 4 and right.n_strides == 3
    for s in (left, right):
        np.testing.assert_allclose(s.stride_time_s, STRIDE / RATE, atol=1e-12)
        np.testing.assert_allclose(s.stride_length_m, 2 * STEP_M, atol=1e-12)
        np.testing.assert_allclose(s.stance_pct, 100.0 * STANCE / STRIDE, atol=1e-9)
        np.testing.assert_allclose(s.swing_pct, 100.0 * SWING / STRIDE, atol=1e-9)
        # two double supports of (stance - half stride) each
        np.testing.assert_allclose(
            s.double_support_pct, 100.0 * 2 * (STANCE - STRIDE // 2) / STRIDE, atol=1e-9
        )
        np.testing.assert_allclose(s.step_time_s, STRIDE / 2 / RATE, atol=1e-12)
        np.testing.assert_allclose(s.step_length_m, STEP_M, atol=1e-12)
        np.testing.assert_allclose(s.step_width_m, 2 * HALF_WIDTH_M, atol=1e-12)
        np.testing.assert_allclose(s.stride_velocity_m_s, 2 * STEP_M / (STRIDE / RATE))
    # the first left step starts from standing (no IC of the right foot): not a step; the
    # closing right step is not inside a stride
    assert left.n_steps == 4 and right.n_steps == 4
    np.testing.assert_allclose(left.initial_contact_s, truth["ic_l"], atol=1e-12)
    np.testing.assert_allclose(left.toe_off_s, truth["to_l"], atol=1e-12)
    np.testing.assert_allclose(right.initial_contact_s, truth["ic_r"], atol=1e-12)
    np.testing.assert_allclose(right.toe_off_s, truth["to_r"], atol=1e-12)
    assert out.cadence_steps_min == pytest.approx(60.0 / (STRIDE / 2 / RATE))
    assert out.gait_speed_m_s == pytest.approx(2 * STEP_M * RATE / STRIDE)
    assert out.step_width_m == pytest.approx(2 * HALF_WIDTH_M)
    assert out.double_support_pct == pytest.approx(100.0 * 22 / 110)
    assert all(v == pytest.approx(0.0, abs=1e-9) for v in out.symmetry_indices().values())
    js = json.loads(json.dumps(out.to_json()))  # plain JSON
    assert js["l"]["n_strides"] == 4 and js["r"]["n_strides"] == 3
    assert js["symmetry_index_pct"]["step_length_m"] == pytest.approx(0.0, abs=1e-9)
    assert "Hollman" in js["definitions"]


def test_analytic_walk_turned_heading():
    """Step length and width follow the line of progression, not the x axis."""
    t, contact, feet, _ = _walk()
    a = np.deg2rad(37.0)
    rot = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
    out = gait_outcomes(t, contact, feet_m=feet @ rot.T + np.array([3.0, -2.0, 0.0]))
    np.testing.assert_allclose(out.left.step_length_m, STEP_M, atol=1e-12)
    np.testing.assert_allclose(out.right.step_width_m, 2 * HALF_WIDTH_M, atol=1e-12)


def test_unknowns_are_null_not_zero():
    t, contact, feet, _ = _walk()
    # no positions: temporal outcomes only
    js = gait_outcomes(t, contact).to_json()
    assert js["l"]["stride_length_m"] is None and js["gait_speed_m_s"] is None
    assert js["step_width_m"] is None and js["l"]["step_time_s"] == pytest.approx(0.55)
    # one foot: no steps, no width, no double support, no asymmetry, no right side
    one = gait_outcomes(t, contact, feet_m=feet, sides=("l",))
    js = one.to_json()
    assert js["r"] is None and js["step_width_m"] is None and js["double_support_pct"] is None
    assert js["l"]["step_time_s"] is None and js["l"]["double_support_pct"] is None
    assert all(v is None for v in js["symmetry_index_pct"].values())
    # with one foot the last stride before the foot stays down is dropped: 3 of 4
    assert one.left.n_strides == 3
    assert one.cadence_steps_min == pytest.approx(120.0 / 1.1)
    # no contact at all
    js = gait_outcomes(t, np.zeros_like(contact)).to_json()
    assert js["cadence_steps_min"] is None and js["l"]["n_strides"] == 0
    assert js["l"]["stride_time_s"] is None


def test_symmetry_index_definition():
    assert symmetry_index(1.0, 1.2) == pytest.approx(100 * 0.2 / 1.1)
    assert symmetry_index(1.2, 1.0) == symmetry_index(1.0, 1.2)
    assert math.isnan(symmetry_index(1.0, math.nan)) and math.isnan(symmetry_index(0.0, 0.0))


def test_asymmetric_walk_symmetry_index():
    """A limp: right contacts 10 samples longer (later toe-off) -> stance-time SI known."""
    t, contact, feet, _ = _walk()
    c = contact.copy()
    to_r = np.flatnonzero(c[:-1, 1] & ~c[1:, 1]) + 1
    for k in to_r:
        c[k : k + 10, 1] = True
    out = gait_outcomes(t, c, feet_m=feet)
    l_st, r_st = out.left.mean("stance_time_s"), out.right.mean("stance_time_s")
    assert l_st == pytest.approx(0.66) and r_st == pytest.approx(0.76)
    assert out.symmetry_indices()["stance_time_s"] == pytest.approx(100 * 0.1 / 0.71)


def test_shapes_refused():
    with pytest.raises(ValueError, match="contact"):
        gait_outcomes(np.arange(10.0), np.zeros((10, 3), bool))
    with pytest.raises(ValueError, match="feet_m"):
        gait_outcomes(np.arange(10.0), np.zeros((10, 2), bool), feet_m=np.zeros((10, 3)))


def test_gaitmap_mocap_events():
    """gaitmap's healthy walk: contacts from its mocap IC/TC events and heel-marker footprints
    give stride times and lengths equal to the mocap stride list's own, and values in the
    normative range of young adults (Hollman et al. 2011 report older adults; cadence
    100-130 steps/min, stance 58-66 %)."""
    from jaxmocap.io.datasets import gaitmap

    folder = shared_data("gaitmap-example")
    trial = gaitmap.read_trial(folder, "healthy")
    ref = gaitmap.read_stride_reference(folder)
    rate = trial.sampling_rate_hz
    t = np.asarray(trial.time_s)
    ev = trial.meta["stride_events"]
    contact = np.zeros((t.size, 2), bool)
    feet = np.full((t.size, 2, 3), np.nan)
    ref_ic: dict[str, list[int]] = {}
    for i, foot in enumerate(("foot_l", "foot_r")):
        ics = sorted({int(s[k]) for s in ev[foot] for k in ("ic", "pre_ic")})
        tcs = sorted({int(s["tc"]) for s in ev[foot]})
        ref_ic[foot] = ics
        for tc in tcs:  # contact from the IC before each TC up to it
            before = [x for x in ics if x < tc]
            if before and tc - before[-1] < 2 * rate:
                contact[before[-1] : tc, i] = True
        for ic in ics:  # the last IC of a walk: contact until the next TC (or 0.6 s)
            if not contact[ic, i]:
                after = [x for x in tcs if x > ic]
                end = after[0] if after and after[0] - ic < 2 * rate else ic + int(0.6 * rate)
                contact[ic:end, i] = True
        heel = np.array(trial.reference[f"{foot}_m"], float)
        ok = np.isfinite(heel).all(axis=1)
        # fill the marker gaps by linear interpolation (footprints are medians over contacts)
        for k in range(3):
            heel[:, k] = np.interp(t, t[ok], heel[ok, k])
        feet[:, i] = heel
    out = gait_outcomes(t, contact, feet_m=feet)
    for side, foot in ((out.left, "foot_l"), (out.right, "foot_r")):
        assert side.n_strides >= 4
        # every counted stride is a pair of consecutive mocap ICs of that foot
        ics = np.asarray(ref_ic[foot]) / rate
        for a, b in zip(side.stride_start_s, side.stride_end_s):
            k = int(np.argmin(abs(ics - a)))
            assert ics[k] == pytest.approx(a, abs=1e-9) and ics[k + 1] == pytest.approx(b, abs=1e-9)
        # initial contacts equal the mocap ICs
        assert set(np.round(side.initial_contact_s * rate).astype(int)) <= set(ref_ic[foot])
        # stride lengths equal gaitmap's mocap stride reference (heel path of the stride
        # whose pre-IC and IC bound ours; the strides of the turn are short: 0.5-0.6 m)
        by_ics = {(int(s["pre_ic"]), int(s["ic"])): s["s_id"] for s in ev[foot]}
        ref_len = {
            r["s_id"]: float(np.linalg.norm(r["pos_m"][-1, :2] - r["pos_m"][0, :2]))
            for r in ref[foot]
        }
        matched = 0
        for a, b, length in zip(side.stride_start_s, side.stride_end_s, side.stride_length_m):
            sid = by_ics.get((round(a * rate), round(b * rate)))
            if sid is not None:
                assert length == pytest.approx(ref_len[sid], abs=0.03)
                matched += 1
        assert matched >= side.n_strides - 1
        assert 58 < side.mean("stance_pct") < 68
    assert 95 < out.cadence_steps_min < 135
    assert 0.02 < out.step_width_m < 0.3  # heel markers: a narrow base, 5 cm
    # in steady walking each stride has two double supports: DS = stance_l + stance_r - 100
    stance_sum = out.left.mean("stance_pct") + out.right.mean("stance_pct")
    assert out.double_support_pct == pytest.approx(stance_sum - 100, abs=3.0)
    si = out.symmetry_indices()
    assert si["step_time_s"] < 10 and si["stride_time_s"] < 6  # a healthy walker


def test_summary_and_cohort_row_carry_the_outcomes():
    """pipeline.summary() writes the ``gait`` block; the cohort row reads it (nulls stay
    null, existing keys keep their meaning)."""
    from types import SimpleNamespace

    from jaxmocap._cohort_inputs import TrialSpec
    from jaxmocap._cohort_outputs import COHORT_COLUMNS, cohort_row
    from jaxmocap.pipeline import summary

    t, contact, feet, _ = _walk()
    pelvis = feet.mean(axis=1)
    s = json.loads(json.dumps(summary(t, contact, pelvis, feet, ["w"], contact)))
    assert s["gait"]["l"]["n_strides"] == 4 and s["gait"]["r"]["n_strides"] == 3
    assert s["gait"]["step_width_m"] == pytest.approx(2 * HALF_WIDTH_M)
    assert {"distance_m", "path_length_m", "gait_speed_m_s", "strides_l", "strides_r"} <= set(s)
    res = SimpleNamespace(summary=s, joint_angles_deg=None)
    row = cohort_row(TrialSpec(path="x.csv", name="x"), res, t.size, t.size, "x.csv")
    assert set(row) == set(COHORT_COLUMNS)
    assert row["step_length_m"] == pytest.approx(STEP_M)
    assert row["stance_pct_l"] == pytest.approx(60.0) and row["si_step_time_pct"] == 0.0
    assert row["gait_speed_m_s"] == pytest.approx(s["gait_speed_m_s"])
    # one foot: the right-side and two-feet columns are null, not 0
    one = summary(t, contact, None, feet, [], contact, sides=("l",))
    row = cohort_row(
        TrialSpec(path="x.csv", name="x"),
        SimpleNamespace(summary=one, joint_angles_deg=None),
        t.size,
        t.size,
        "x.csv",
    )
    assert row["stance_pct_r"] is None and row["step_width_m"] is None
    assert row["si_step_time_pct"] is None and row["double_support_pct"] is None
    assert row["gait_speed_m_s"] == pytest.approx(2 * STEP_M * RATE / STRIDE)


def test_kiel_marker_events():
    """Kiel Keep Control pp002 (preferred pace): contacts from the dataset's marker events,
    footprints from the heel markers. The stride lengths add up to the pelvis markers'
    progression over the same strides, and the temporal values are those of a healthy
    walker."""
    from jaxmocap.io.datasets import kiel

    root = shared_data("kiel-keepcontrol")
    trial = kiel.read_trial(root, "pp002", "preferred")
    t = np.asarray(trial.time_s)
    events = kiel.read_events(root, "pp002", "preferred")
    contact = np.zeros((t.size, 2), bool)
    for i, s in enumerate(("left", "right")):
        c = np.array(trial.reference[f"contact_{s[0]}"], float)
        ok = np.flatnonzero(np.isfinite(c))
        c[: ok[0]] = 1.0  # standing before the first event
        kinds = [k for _, k in events if k.endswith(f"contact_{s}")]
        c[ok[-1] + 1 :] = 1.0 if kinds[-1].startswith("initial") else 0.0
        contact[:, i] = c > 0.5
    feet = np.stack([np.array(trial.reference[f"heel_{s}_m"], float) for s in "lr"], axis=1)
    for i in range(2):  # marker gaps: linear (footprints are medians over each contact)
        ok = np.isfinite(feet[:, i]).all(axis=1)
        for k in range(3):
            feet[:, i, k] = np.interp(t, t[ok], feet[ok, i, k])
    out = gait_outcomes(t, contact, feet_m=feet)
    pelvis = np.asarray(trial.reference["pelvis_m"], float)
    n_ic = {s: sum(k == f"initial_contact_{s}" for _, k in events) for s in ("left", "right")}
    for side, name in ((out.left, "left"), (out.right, "right")):
        assert side.initial_contact_s.size == n_ic[name]
        assert side.n_strides >= 3
        # the pelvis progresses by the stride lengths (strides are contiguous here)
        a, b = np.searchsorted(t, side.stride_start_s[0]), np.searchsorted(t, side.stride_end_s[-1])
        np.testing.assert_allclose(side.stride_start_s[1:], side.stride_end_s[:-1])
        prog = float(np.linalg.norm(pelvis[b, :2] - pelvis[a, :2]))
        assert float(np.sum(side.stride_length_m)) == pytest.approx(prog, abs=0.15)
        assert 58 < side.mean("stance_pct") < 68
    assert 95 < out.cadence_steps_min < 125
    assert 0.9 < out.gait_speed_m_s < 1.7
    assert 0.03 < out.step_width_m < 0.25
    stance_sum = out.left.mean("stance_pct") + out.right.mean("stance_pct")
    assert out.double_support_pct == pytest.approx(stance_sum - 100, abs=3.0)
