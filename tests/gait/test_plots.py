"""Pictures people would rather look at (issue 16 item 6): joint angles over the gait cycle
(normalisation tested on analytic signals), stance/swing timelines, the trajectory with its
reference; files written and non-trivial; ``jaxmocap process`` writes the gait-cycle plot."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import shared_data

from jaxmocap.gait import cycle_bounds, gait_outcomes, normalise_cycles

pytest.importorskip("matplotlib")

RATE = 100.0


def test_normalise_cycles_of_a_sine_is_the_sine():
    """A sine of period P cut at its zero crossings: every cycle is one period, so the mean is
    sin(2π u) at u = 0, 1, ..., 100 % and the sd is zero (to interpolation error)."""
    period, phase = 1.23, 0.37
    t = np.arange(0.0, 12.0, 1 / RATE)
    x = 20.0 * np.sin(2 * np.pi * (t - phase) / period) + 5.0
    start = phase + period * np.arange(8)
    cc = normalise_cycles(t, x, start, start + period)
    assert cc.n_cycles == 8 and cc.n_dropped == 0
    np.testing.assert_allclose(cc.percent, np.arange(101.0))
    want = 20.0 * np.sin(2 * np.pi * cc.percent / 100) + 5.0
    # linear interpolation of a sine sampled at 100 Hz: error below A (2π dt/P)² / 8
    tol = 20.0 * (2 * np.pi / (RATE * period)) ** 2 / 8
    np.testing.assert_allclose(cc.mean, want, atol=tol)
    assert np.all(cc.sd < tol)
    np.testing.assert_allclose(cc.start_s, start)


def test_normalise_cycles_trailing_axes_and_unequal_cycles():
    """Cycles of different lengths map onto the same 0-100 %; a signal (T, 2) keeps its axis;
    a cycle over a non-finite sample or beyond the recording is dropped; fewer than two cycles
    have an unknown (NaN) sd, not 0."""
    t = np.arange(0.0, 6.0, 1 / RATE)
    bounds = np.array([0.5, 1.5, 2.7, 4.0, 5.5])  # cycles of 1.0, 1.2, 1.3, 1.5 s
    u = np.interp(t, bounds, np.arange(bounds.size))  # cycle count: u mod 1 is the fraction
    x = np.stack([np.cos(2 * np.pi * u), 3 * (u % 1.0)], axis=1)
    cc = normalise_cycles(t, x, bounds[:-1], bounds[1:])
    assert cc.cycles.shape == (4, 101, 2) and cc.mean.shape == (101, 2)
    np.testing.assert_allclose(cc.mean[:, 0], np.cos(2 * np.pi * cc.percent / 100), atol=2e-3)
    np.testing.assert_allclose(cc.mean[:-1, 1], 3 * cc.percent[:-1] / 100, atol=1e-9)
    assert np.all(cc.sd[:, 0] < 2e-3)

    y = x[:, 0].copy()
    y[int(3.0 * RATE)] = np.nan  # inside the third cycle
    cc = normalise_cycles(t, y, [*bounds[:-1], 5.5], [*bounds[1:], 6.5])
    assert cc.n_cycles == 3 and cc.n_dropped == 2
    np.testing.assert_allclose(cc.start_s, [0.5, 1.5, 4.0])
    one = normalise_cycles(t, y, [0.5], [1.5])
    assert one.n_cycles == 1 and np.isnan(one.sd).all() and np.isfinite(one.mean).all()
    none = normalise_cycles(t, y, [], [])
    assert none.n_cycles == 0 and np.isnan(none.mean).all()
    with pytest.raises(ValueError, match="does not end after it starts"):
        normalise_cycles(t, y, [1.0], [1.0])
    with pytest.raises(ValueError, match="signal"):
        normalise_cycles(t, y[:-1], [1.0], [2.0])


def _walk(n_strides=5, period=1.0, stance=0.6, end_s=8.0):
    """Two feet alternating (left IC at k·period, right half a period later), then standing."""
    t = np.arange(0.0, end_s, 1 / RATE)
    stop = n_strides * period
    left = ((t % period) < stance * period) | (t >= stop)
    right = (((t - 0.5 * period) % period) < stance * period) | (t >= stop + 0.5 * period)
    return t, np.stack([left, right], axis=1)


def test_cycle_bounds_are_the_counted_strides():
    """Cycles are the strides gait_outcomes counts: the closing half stride is not one."""
    t, contact = _walk()
    b = cycle_bounds(t, contact)
    out = gait_outcomes(t, contact)
    np.testing.assert_allclose(b["l"][0], out.left.stride_start_s)
    np.testing.assert_allclose(b["r"][1], out.right.stride_end_s)
    last_ic_r = out.right.initial_contact_s[-1]
    assert last_ic_r == pytest.approx(5.5) and last_ic_r not in b["r"][1]
    assert set(cycle_bounds(t, contact, sides=("r",))) == {"r"}


def _fake_result(with_angles=True):
    import dataclasses

    from jaxmocap.pipeline import Result

    t, contact = _walk()
    n = t.size
    ic = np.floor(t)  # left cycle starts at whole seconds
    u = t - ic
    angles = np.zeros((n, 6, 3))
    for j, amp in enumerate((30.0, 60.0, 15.0)):
        angles[:, j, 0] = amp * np.sin(2 * np.pi * u)
        angles[:, 3 + j, 0] = amp * np.sin(2 * np.pi * (u - 0.5))
    pelvis = np.stack([1.2 * t, 0.05 * np.sin(np.pi * t), 0.9 + 0 * t], axis=1)
    feet = np.stack([pelvis + [0, 0.1, -0.9], pelvis + [0, -0.1, -0.9]], axis=1)
    phase = np.where(contact[:, 0] & contact[:, 1], 0, np.where(contact[:, 0], 2, 1))
    res = Result(
        time_s=t,
        placements=("pelvis",),
        q_world_sensor=np.tile([1.0, 0, 0, 0], (n, 1, 1)),
        q_world_segment=np.tile([1.0, 0, 0, 0], (n, 1, 1)),
        joint_angles_deg=angles if with_angles else None,
        contact=contact,
        phase=phase,
        pelvis_m=pelvis,
        heading_rad=np.zeros(n),
        feet_m=feet,
        displacements={},
        summary={},
        warnings=(),
    )
    return dataclasses.replace(res)


def _nontrivial_png(path, min_kb=15):
    from matplotlib.image import imread

    assert path.is_file() and path.stat().st_size > min_kb * 1024, path
    img = imread(path)
    assert img.shape[0] > 300 and img.shape[1] > 400
    assert np.ptp(img[..., :3]) > 0.5  # something drawn, not a blank canvas


def test_plots_are_written_and_not_blank(tmp_path):
    from jaxmocap._plots import (
        gait_cycle_curves,
        plot_gait_cycles,
        plot_phases,
        plot_trajectory,
        trajectory_references,
    )

    res = _fake_result()
    curves = gait_cycle_curves(res)
    assert set(curves) == {"hip", "knee", "ankle"}
    knee_l = curves["knee"]["l"]
    assert knee_l.n_cycles == 4  # left ICs at 1..5 s: four strides, all counted
    np.testing.assert_allclose(
        knee_l.mean, 60.0 * np.sin(2 * np.pi * knee_l.percent / 100), atol=0.2
    )
    _nontrivial_png(plot_gait_cycles(res, tmp_path / "cycles.png"))
    _nontrivial_png(plot_phases(res, tmp_path / "phases.png"))
    # the reference rotated by 30° and shifted: drawn start-aligned and rotated back
    th = np.deg2rad(30.0)
    rot = np.array([[np.cos(th), -np.sin(th), 0], [np.sin(th), np.cos(th), 0], [0, 0, 1]])
    ref = {"pelvis_m": res.pelvis_m @ rot.T + [3.0, -2.0, 0.0], "foot_l_m": res.feet_m[:, 0]}
    refs = trajectory_references(res, ref)
    assert set(refs) == {"pelvis", "foot_l"}
    assert trajectory_references(res, {"pelvis_m": res.pelvis_m[:10]}) == {}
    _nontrivial_png(plot_trajectory(res, tmp_path / "traj.png", references=refs))
    from jaxmocap._plots import _aligned

    xy, deg = _aligned(res.pelvis_m, refs["pelvis"])
    assert deg == pytest.approx(-30.0, abs=1e-9)
    np.testing.assert_allclose(xy, res.pelvis_m[:, :2], atol=1e-9)
    # without joint angles the figure says so instead of failing
    _nontrivial_png(plot_gait_cycles(_fake_result(False), tmp_path / "none.png"), min_kb=5)


def test_process_writes_gait_cycle_plot_and_reference_trajectory(tmp_path, capsys):
    """``jaxmocap process walk.csv --out dir/`` on a real seven-sensor walk (Kiel, cropped)
    writes the gait-cycle plot beside the trajectory (with the trial's reference) and phases."""
    import json

    from conftest import trial_excerpt as _excerpt

    from jaxmocap.cli import main
    from jaxmocap.io import write_trial
    from jaxmocap.io.datasets import kiel

    trial = kiel.read_trial(shared_data("kiel-keepcontrol"))
    ex = _excerpt(trial, 8.0, keep_reference=True)
    assert "pelvis_m" in ex.reference
    path = tmp_path / "walk.csv"
    write_trial(ex, path)
    out = tmp_path / "out"
    assert main(["process", str(path), "--out", f"{out}/"]) == 0
    written = json.loads(capsys.readouterr().out)["written"]
    assert {"trajectory_png", "phases_png", "gait_cycles_png"} <= set(written)
    for key in ("trajectory_png", "phases_png", "gait_cycles_png"):
        _nontrivial_png(out / written[key].split("/")[-1])
