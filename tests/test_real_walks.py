"""The seven-sensor chain on a real walk (Kiel Keep Control), its reader and the evaluation.

Analytic checks of the marker-derived references and the metrics run everywhere; the real-walk
checks skip where ``../shared/data`` is absent.
"""

from __future__ import annotations

import jax
import numpy as np
import pytest
from conftest import shared_data

from jaxmocap import AlignmentConfig
from jaxmocap.evaluate import angle_errors, path_errors_rigid, rigid_2d_fit
from jaxmocap.io.datasets import DatasetFileNotFoundError, kiel
from jaxmocap.pipeline import ProcessConfig, process, walked_distance


def _rot_y(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def _synthetic_leg_markers(knee_deg: np.ndarray, hip_deg: np.ndarray) -> dict[str, np.ndarray]:
    """Markers of a walker standing in place (x forward, y left, z up) with known sagittal
    hip and knee flexion: pelvis markers fixed, thigh and shank clusters rigid on their bones."""
    t = knee_deg.size
    pw, pd = 0.25, 0.16
    mk = {
        "l_asis": np.tile([0.0, pw / 2, 1.0], (t, 1)),
        "r_asis": np.tile([0.0, -pw / 2, 1.0], (t, 1)),
        "l_psis": np.tile([-pd, 0.05, 1.0], (t, 1)),
        "r_psis": np.tile([-pd, -0.05, 1.0], (t, 1)),
    }
    rng = np.random.default_rng(0)
    for side, sgn in (("l", 1.0), ("r", -1.0)):
        # the Harrington hip centre of these pelvis markers (so that the reference hip is exact)
        hjc = np.array([-0.24 * pd - 0.0099, sgn * (0.33 * pw + 0.0073), 1.0 - 0.30 * pw - 0.0109])
        lt, ls = 0.42, 0.40
        th_local = rng.normal(scale=0.04, size=(4, 3)) + [0.06, sgn * 0.05, -0.2]
        sk_local = rng.normal(scale=0.04, size=(4, 3)) + [0.06, sgn * 0.05, -0.2]
        ank = np.zeros((t, 3))
        ths = np.zeros((t, 4, 3))
        sks = np.zeros((t, 4, 3))
        for i in range(t):
            # hip flexion: knee forward = rotation about -y of the thigh (x forward, z up)
            r_th = _rot_y(-np.deg2rad(hip_deg[i]))
            r_sk = r_th @ _rot_y(np.deg2rad(knee_deg[i]))
            kjc = hjc + r_th @ [0, 0, -lt]
            ank[i] = kjc + r_sk @ [0, 0, -ls]
            ths[i] = hjc + th_local @ r_th.T
            sks[i] = kjc + (sk_local - [0, 0, -0.0]) @ r_sk.T
        mk[f"{side}_ank"] = ank
        for k in range(4):
            mk[f"{side}_th{k + 1}"] = ths[:, k]
            mk[f"{side}_sk{k + 1}"] = sks[:, k]
    return mk


def test_marker_joint_angles_recover_known_flexion():
    ph = np.linspace(0, 4 * np.pi, 400)
    knee = 30 + 30 * np.sin(ph)
    hip = 10 + 20 * np.cos(ph)
    ang = kiel.marker_joint_angles(_synthetic_leg_markers(knee, hip))
    for side in "lr":
        np.testing.assert_allclose(ang[f"knee_{side}_flexion_deg"], knee, atol=0.3)
        np.testing.assert_allclose(ang[f"hip_{side}_flexion_deg"], hip, atol=0.3)


def test_rigid_fill_restores_a_hidden_marker():
    rng = np.random.default_rng(1)
    tmpl = rng.normal(scale=0.05, size=(4, 3))
    t = 50
    x = np.zeros((t, 4, 3))
    for i in range(t):
        a = 0.02 * i
        r = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
        x[i] = tmpl @ r.T + [0.01 * i, 0, 1]
    hidden = x.copy()
    hidden[20:30, 2] = np.nan
    filled = kiel._rigid_fill(hidden)
    np.testing.assert_allclose(filled, x, atol=1e-9)


def test_rigid_2d_fit_and_path_errors():
    rng = np.random.default_rng(2)
    ref = np.cumsum(rng.normal(size=(200, 2)) * 0.05 + [0.05, 0], axis=0)
    th = 0.7
    rot = np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])
    est = ref @ rot.T + [3.0, -2.0]
    fit, ok = rigid_2d_fit(est, ref)
    assert ok.all()
    np.testing.assert_allclose(fit, ref, atol=1e-9)
    e = path_errors_rigid(est, ref)
    assert e["rmse_m"] < 1e-9 and e["path_m"] > 5
    with pytest.raises(ValueError, match="only 0 samples"):
        rigid_2d_fit(np.full((5, 2), np.nan), ref[:5])


def test_angle_errors_offset():
    ref = np.sin(np.linspace(0, 6, 100)) * 30
    e = angle_errors(ref + 5.0, ref)
    assert abs(e["rmse_deg"] - 5.0) < 1e-9 and e["rmse_no_offset_deg"] < 1e-9
    assert abs(e["offset_deg"] - 5.0) < 1e-9


def test_walked_distance_ignores_stride_sway():
    rate, stride_s, speed = 100.0, 1.1, 1.2
    t = np.arange(0, 12, 1 / rate)
    x = speed * t
    # side-to-side sway once per stride, forward surge twice (each step)
    y = 0.15 * np.sin(2 * np.pi * t / stride_s)  # an estimate that wobbles
    x = x + 0.05 * np.sin(4 * np.pi * t / stride_s)
    pelvis = np.stack([x, y, np.zeros_like(t)], 1)
    phase = (t / stride_s) % 1.0
    contact = np.stack([phase < 0.6, ((phase + 0.5) % 1.0) < 0.6], 1)
    walked, v = walked_distance(t, pelvis, contact)
    raw = float(np.sum(np.linalg.norm(np.diff(pelvis[:, :2], axis=0), axis=1)))
    true = speed * (t[-1] - t[0])
    assert raw > true * 1.08
    assert abs(walked - true) < 0.01 * true
    assert v is not None and abs(v - speed) < 0.02 * speed


def test_kiel_reader_bad_input(tmp_path):
    with pytest.raises(ValueError, match="pace must be one of"):
        kiel.read_trial(tmp_path, "pp002", "jog")
    with pytest.raises(DatasetFileNotFoundError, match="subject folder"):
        kiel.read_trial(tmp_path, "pp002", "slow")
    (tmp_path / "pp002").mkdir()
    (tmp_path / "pp002" / "imu_walk_slow.mat").write_bytes(b"not a mat file")
    (tmp_path / "pp002" / "omc_walk_slow.mat").write_bytes(b"not a mat file")
    with pytest.raises(ValueError, match="cannot read"):
        kiel.read_trial(tmp_path, "pp002", "slow")


@pytest.fixture(scope="module")
def kiel_fast():
    jax.config.update("jax_enable_x64", True)
    root = shared_data("kiel-keepcontrol")
    return kiel.read_trial(root, "pp002", "fast")


def test_kiel_reader(kiel_fast):
    tr = kiel_fast
    from jaxmocap.conventions import PLACEMENTS

    assert set(tr.sensors) == set(PLACEMENTS)
    assert tr.sampling_rate_hz == pytest.approx(200.0)
    acc = np.asarray(tr.sensors["shank_l"].acc)
    assert np.linalg.norm(acc[:100], axis=1).mean() == pytest.approx(9.8, abs=0.3)
    assert 0 <= tr.meta["source"]["optical_lag_samples"] <= 5
    ref = {k: np.asarray(v) for k, v in tr.reference.items()}
    knee = ref["knee_l_flexion_deg"]
    assert np.nanmax(knee) > 55 and np.nanmin(knee) > -10
    c = ref["contact_l"]
    assert set(np.unique(c[np.isfinite(c)])) == {0.0, 1.0}
    p = ref["pelvis_m"]
    ok = np.isfinite(p).all(1)
    assert np.linalg.norm(p[ok][-1, :2] - p[ok][0, :2]) > 6.0


def _knee_errors(trial, result):
    from jaxmocap.conventions import JOINTS

    out = {}
    for s in "lr":
        est = result.joint_angles_deg[:, JOINTS.index(f"knee_{s}"), 0]
        out[s] = angle_errors(est, np.asarray(trial.reference[f"knee_{s}_flexion_deg"]))
    return out


def test_kiel_default_chain_holds_on_a_real_walk(kiel_fast):
    """Default chain on a real fast walk: knees within a few degrees of the markers including
    the offset, the standing knee straight, the ZUPT pelvis path within 2 % of the path, and
    the walked distance within 10 % of the marker distance (regression guards with margin
    above ``benchmarks/results/bench_real_walks.md``)."""
    r = process(kiel_fast, ProcessConfig())
    errs = _knee_errors(kiel_fast, r)
    for s in "lr":
        assert errs[s]["rmse_deg"] < 4.5, errs
    from jaxmocap.conventions import JOINTS

    stand = r.joint_angles_deg[:150, JOINTS.index("knee_l"), 0]
    assert abs(np.mean(stand)) < 2.0
    ref = np.asarray(kiel_fast.reference["pelvis_m"])
    assert path_errors_rigid(r.displacements["zupt"], ref)["rmse_pct"] < 2.0
    ok = np.isfinite(ref).all(1)
    d_ref = float(np.linalg.norm(ref[ok][-1, :2] - ref[ok][0, :2]))
    assert abs(r.summary["distance_m"] - d_ref) < 0.1 * d_ref + 0.5
    assert not any("poorly defined" in w for w in r.warnings)


def test_kiel_functional_alignment_signs(kiel_fast):
    """The functional hinge axes with magnetometers: no segment points backwards (the swing
    skew picked the wrong sign for the left thigh of this walk: knee RMSE 46°)."""
    r = process(kiel_fast, ProcessConfig(alignment=AlignmentConfig(method="functional")))
    errs = _knee_errors(kiel_fast, r)
    for s in "lr":
        assert errs[s]["rmse_no_offset_deg"] < 6.0, errs


def test_cli_refuses_seven_sensor_options_on_a_foot_only_trial(tmp_path, capsys):
    from jaxmocap import Trial
    from jaxmocap.cli import main
    from jaxmocap.io import write_trial

    n = 600
    rng = np.random.default_rng(3)
    acc = np.tile([0.0, 0.0, 9.81], (n, 1)) + rng.normal(scale=0.05, size=(n, 3))
    gyr = rng.normal(scale=0.01, size=(n, 3))
    tr = Trial.from_arrays(np.arange(n) / 100.0, {"foot_r": {"acc": acc, "gyr": gyr}})
    path = tmp_path / "foot.csv"
    write_trial(tr, path)
    before = path.read_bytes()
    rc = main(["process", str(path), "--displacement", "fused", "--knee-zero", "floor"])
    err = capsys.readouterr().err
    assert rc == 2
    assert "--displacement, --knee-zero need all seven placements" in err and "foot_r" in err
    assert path.read_bytes() == before
    assert not (tmp_path / "foot_results.csv").exists()


def test_stride_heading_offsets_turn_each_foot_to_the_body_heading():
    from jaxmocap.pipeline import stride_heading_offsets

    rate = 100.0
    t = np.arange(0, 20, 1 / rate)
    phase = (t / 1.1) % 1.0
    stance = np.stack([phase < 0.6, ((phase + 0.5) % 1.0) < 0.6], 1)
    stance[:150] = True  # standing
    # the body walks a circle (r = 5 m at 1.2 m/s, starting at heading 5°); each foot's INS
    # sees the same path turned by its own heading error (+25°, -10°)
    s_path = np.maximum(t - 1.5, 0) * 1.2
    body = np.deg2rad(5.0) + s_path / 5.0
    feet = np.zeros((t.size, 2, 3))
    for i, err in enumerate(np.deg2rad([25.0, -10.0])):
        x = 5.0 * np.sin(s_path / 5.0)
        y = 5.0 * (1 - np.cos(s_path / 5.0))
        c, s = np.cos(np.deg2rad(5.0) + err), np.sin(np.deg2rad(5.0) + err)
        feet[:, i, 0] = c * x - s * y
        feet[:, i, 1] = s * x + c * y
    warnings: list[str] = []
    d = stride_heading_offsets(feet, stance, body, warnings)
    # per stride, the chord of the arc and the mean heading over it agree to rounding
    np.testing.assert_allclose(np.rad2deg(d), [-25.0, 10.0], atol=0.2)
    assert not warnings
    d = stride_heading_offsets(feet, stance, body + np.pi / 2, warnings)
    assert len(warnings) == 2 and "body's heading" in warnings[0]
    # no stride long enough: no correction
    assert np.all(stride_heading_offsets(np.zeros_like(feet), stance, body) == 0.0)
    assert np.all(stride_heading_offsets(feet, np.ones_like(stance), body) == 0.0)
