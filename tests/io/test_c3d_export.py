"""C3D export (virtual markers, gait events); `jaxmocap process --mot --c3d` (issue 16, 7)."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("c3d")


def test_c3d_round_trip_markers_invalid_samples_and_events(tmp_path):
    from jaxmocap.io.c3d_export import read_c3d, write_c3d

    t = 10.0 + np.arange(120) / 60.0
    markers = {"PELVIS": np.stack([t - 10, 0.2 * t, np.full_like(t, 0.95)], axis=1)}
    markers["L_TOE"] = np.full((120, 3), 0.05)
    markers["L_TOE"][7] = np.nan
    events = {"l": {"initial_contact_s": [10.5, 11.5], "toe_off_s": [11.1]}, "r": {}}
    path = write_c3d(tmp_path / "x.c3d", t, markers, events=events)
    back = read_c3d(path)
    assert list(back.markers_m) == ["PELVIS", "L_TOE"]
    np.testing.assert_allclose(back.time_s, t - t[0], atol=1e-9)
    # float32 storage in mm: 0.1 mm of 10 m is far below any inertial estimate's error
    np.testing.assert_allclose(back.markers_m["PELVIS"], markers["PELVIS"], atol=1e-6)
    assert (
        np.isnan(back.markers_m["L_TOE"][7]).all() and np.isfinite(back.markers_m["L_TOE"][8]).all()
    )
    assert [(c, lab) for c, lab, _ in back.events] == [
        ("Left", "Foot Strike"),
        ("Left", "Foot Off"),
        ("Left", "Foot Strike"),
    ]
    np.testing.assert_allclose([s for *_, s in back.events], [0.5, 1.1, 1.5], atol=1e-5)


def test_virtual_markers_are_the_chain(tmp_path):
    import jaxmocap as jm
    from jaxmocap.io.c3d_export import AXIS_TIP_M, virtual_markers

    sk = jm.default_skeleton(1.75)
    q = np.tile([1.0, 0.0, 0.0, 0.0], (3, 7, 1))
    pelvis = np.array([[0.0, 0.0, 0.9]] * 3)
    m = virtual_markers(sk, q, pelvis, jm.PLACEMENTS)
    # standing straight: knee straight below the hip by the thigh length, axis tips along ENU
    np.testing.assert_allclose(m["L_HIP"][:, 2] - m["L_KNEE"][:, 2], float(sk.thigh_m[0]))
    np.testing.assert_allclose(m["thigh_l_Z"] - m["L_HIP"], [[0, 0, AXIS_TIP_M]] * 3, atol=1e-12)
    np.testing.assert_allclose(m["pelvis_X"] - pelvis, [[AXIS_TIP_M, 0, 0]] * 3, atol=1e-12)


@pytest.mark.slow
def test_process_writes_mot_and_c3d(tmp_path):
    pytest.importorskip("jaxmocap.sim")
    import jaxmocap as jm
    from jaxmocap.cli import main
    from jaxmocap.io import write_trial
    from jaxmocap.io.c3d_export import read_c3d
    from jaxmocap.io.opensim import read_mot
    from jaxmocap.sim import GaitParams, simulate_walk, straight

    trial = simulate_walk(jm.default_skeleton(1.75), GaitParams(), straight(5.0), "ideal", 50.0)
    write_trial(trial, tmp_path / "walk.parquet")
    out = tmp_path / "res.csv"
    argv = ["process", str(tmp_path / "walk.parquet"), "--no-plots", "--mot", "--c3d"]
    assert main([*argv, "--out", str(out)]) == 0
    import json

    summary = json.loads(out.with_suffix(".json").read_text())
    mot = read_mot(out.with_suffix(".mot"))
    assert {"hip_flexion_l", "knee_angle_r", "ankle_angle_l", "pelvis_tx"} <= set(mot.columns)
    ref = np.asarray(trial.reference["knee_r_flexion_deg"])
    # the column is the right knee's flexion (its offset from the standing zero aside)
    assert np.corrcoef(mot.columns["knee_angle_r"], ref)[0, 1] > 0.95
    c = read_c3d(out.with_suffix(".c3d"))
    assert {"PELVIS", "L_KNEE", "R_TOE", "foot_r_X"} <= set(c.markers_m)
    n_ic = len(summary["gait"]["l"]["initial_contact_s"]) + len(
        summary["gait"]["r"]["initial_contact_s"]
    )
    assert sum(lab == "Foot Strike" for _, lab, _ in c.events) == n_ic > 0
