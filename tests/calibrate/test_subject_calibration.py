"""Subject calibration on the pipeline's own outputs (jaxmocap.calibrate._subject).

One simulated 15 m straight walk (50 Hz, uncalibrated ``mpu6050`` units) of a subject whose
thigh and shank are 6 % longer than the height ratios say; the sidecar carries only the
height. Everything the fit sees comes from ``jaxmocap.process`` (no reference columns).
"""

from __future__ import annotations

import dataclasses
import hashlib

import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx
import pytest

pytest.importorskip("mujoco")

import jaxmocap as jm  # noqa: E402
import jaxmocap.calibrate as calib  # noqa: E402
from jaxmocap import cli  # noqa: E402
from jaxmocap.pipeline import ProcessConfig, bucket_length, process  # noqa: E402

HEIGHT, LONG, ROUTE_M = 1.75, 1.06, 15.0


@pytest.fixture(scope="module")
def walk():
    from jaxmocap.sim import simulate_walk, straight

    base = jm.default_skeleton(HEIGHT)
    true = dataclasses.replace(base, thigh_m=base.thigh_m * LONG, shank_m=base.shank_m * LONG)
    trial = simulate_walk(true, None, straight(ROUTE_M), "mpu6050", 50.0, 1)
    trial = trial.with_meta(subject={"id": "t13", "height_m": HEIGHT})
    res = process(trial, ProcessConfig())
    # padded to the length bucket, as the CLI does (one compilation per bucket)
    w = calib.prepare_walk(trial, ROUTE_M, result=res, pad_to=bucket_length(trial.n_samples))
    return trial, res, w, true


@pytest.fixture(scope="module")
def fitted(walk):
    cfg = calib.SubjectFitConfig()
    prior = calib.subject_prior(cfg, height_m=HEIGHT)
    return cfg, prior, calib.fit_subject([walk[2]], prior, cfg)


def _net(p):
    return float(np.linalg.norm(p[-1, :2] - p[0, :2]))


def test_prepared_walk_reproduces_process(walk):
    """At the prior (the height skeleton) the fk distance is process()'s fk distance."""
    trial, res, w, _ = walk
    cfg = calib.SubjectFitConfig()
    prior = calib.subject_prior(cfg, height_m=HEIGHT)
    d = np.asarray(calib.walk_distances(prior.mean, w, prior.skeleton, cfg))
    assert d[0] == pytest.approx(_net(res.displacements["fk"]), abs=1e-9)
    # soft ZUPT weights vs the hard stance of process: within 2 cm on 15 m
    assert d[1] == pytest.approx(_net(res.displacements["zupt"]), abs=0.02)


def test_fit_recovers_identified_combination(walk):
    """Route length = fk distance at known scales (1.05, 1.08): the fit recovers what a
    straight walk identifies (the top singular direction of the data Jacobian) and reports
    the thigh/shank split and the stance threshold as unidentified."""
    _, _, w, _ = walk
    cfg = calib.SubjectFitConfig(distance_sd_frac=1e-4)
    prior = calib.subject_prior(cfg, height_m=HEIGHT)
    y_true = jnp.array([1.05, 1.08, 0.5])
    d_true = calib.walk_distances(y_true, w, prior.skeleton, cfg)[0]
    w_known = dataclasses.replace(w, route_length_m=d_true)
    fit = calib.fit_subject([w_known], prior, cfg)
    assert fit.result == optx.RESULTS.successful
    assert float(np.asarray(fit.distances_fit_m)[0, 0]) == pytest.approx(float(d_true), abs=2e-3)
    v = np.asarray(fit.singular_vectors)[0]
    comb_fit = float(v @ np.asarray(fit.params))
    comb_true = float(v @ np.asarray(y_true))
    assert comb_fit == pytest.approx(comb_true, abs=1e-3)  # scale units: 0.07 %, ~0.6 mm
    sv = np.asarray(fit.singular_values)
    assert sv[1] < 1e-2 * sv[0]  # thigh - shank: (nearly) unseen
    assert sv[2] == 0.0  # the adaptive threshold is clipped on this clean simulator data
    assert bool(np.asarray(fit.thigh_plus_shank_identified))
    assert not bool(np.asarray(fit.identified)[2])
    assert float(np.asarray(fit.std_err)[2]) == pytest.approx(cfg.stance_sd())
    # the length combination the walk fixes, in metres: identified and recovered to 1 mm;
    # the shank weighs more than the thigh (it swings through the larger angle)
    assert bool(np.asarray(fit.leg_combination_identified))
    w = np.asarray(fit.leg_combination_weights)
    assert np.all(w[:, 1] > w[:, 0])
    base = np.stack([np.asarray(prior.skeleton.thigh_m), np.asarray(prior.skeleton.shank_m)], -1)
    comb_true = np.sum(w * base * np.asarray(y_true)[:2], -1)
    np.testing.assert_allclose(np.asarray(fit.leg_combination_m), comb_true, atol=1e-3)


def test_fit_on_true_route_moves_toward_truth(walk, fitted):
    """The real setting: the known 15 m, height prior. fk's own per-walk bias (about ±2 % at
    the true lengths on simulated 15 m walks) limits what is reachable: the fitted
    thigh+shank is closer to the truth than the height ratios, within 45 mm (of ~0.91 m)."""
    true = walk[3]
    cfg, prior, fit = fitted
    assert fit.result == optx.RESULTS.successful
    ts_true = float(np.mean(np.asarray(true.thigh_m + true.shank_m)))
    ts_prior = float(np.mean(np.asarray(prior.skeleton.thigh_m + prior.skeleton.shank_m)))
    ts_fit = float(np.mean(np.asarray(fit.thigh_plus_shank_m)))
    assert abs(ts_fit - ts_true) < abs(ts_prior - ts_true)
    assert abs(ts_fit - ts_true) < 0.045


def test_residual_jacobian_matches_finite_differences(walk):
    """d residuals / d params (what LM uses) against central differences, with the SHOE
    threshold where the zupt distance depends on it (threshold 200)."""
    _, _, w, _ = walk
    cfg = calib.SubjectFitConfig(stance="shoe")
    prior = calib.subject_prior(cfg, height_m=HEIGHT)
    walks = calib.stack_walks([w])
    y = jnp.array([1.02, 0.97, float(np.log(200.0))])
    f = jax.jit(lambda p: calib.subject_residuals(p, walks, prior, cfg))
    jac = np.asarray(jax.jit(jax.jacfwd(f))(y))
    h = 1e-5
    fd = np.stack(
        [(np.asarray(f(y + h * e)) - np.asarray(f(y - h * e))) / (2 * h) for e in np.eye(3)], -1
    )
    np.testing.assert_allclose(jac, fd, rtol=1e-4, atol=1e-4 * np.abs(fd).max())
    assert abs(jac[1, 2]) > 1.0  # the zupt residual sees the threshold


def test_record_round_trip_and_apply(walk, fitted, tmp_path):
    trial, res, _, _ = walk
    cfg, prior, fit = fitted
    rec = calib.subject_record(
        fit,
        cfg,
        prior,
        subject_id="t13",
        walks=[{"path": "walk.parquet", "sha256": "0" * 64}],
        height_m=HEIGHT,
    )
    path = calib.write_subject_record(tmp_path / "t13.toml", rec)
    back = calib.read_subject_record(path)
    assert back == rec
    note = rec.identifiability["note"]  # one walk at 2 %: the ridge, the unseen threshold
    assert "best-determined combination" in note and "+1.00*stance_threshold" in note
    assert rec.estimates["thigh_plus_shank_m"]["identified"] is False
    # the combination the walk fixes best is recorded with its weights and information
    # ratio, and called identified exactly where the data beat the prior on it
    lc = rec.estimates["leg_combination_m"]
    assert lc["identified"] is (lc["information_ratio"][0] > 1.0)
    assert all(w_s > w_t for w_t, w_s in lc["weights_thigh_shank"])
    np.testing.assert_allclose(
        np.asarray(lc["std_err"]),
        np.asarray(lc["prior_sd"]) / np.sqrt(1.0 + lc["information_ratio"][0]),
        rtol=1e-3,
    )
    assert "best-determined length combination" in note
    # applied: the trial's lengths and the config's threshold are the record's ...
    trial2, cfg2 = calib.apply_subject(trial, ProcessConfig(), back)
    assert trial2.meta["subject"]["segment_lengths_m"] == rec.segment_lengths_m
    assert trial2.meta["subject"]["height_m"] == HEIGHT
    assert float(cfg2.stance.adaptive.threshold_frac) == rec.stance["threshold_frac"]
    # ... and process' fk distance is the fitted one (the support foot is recomputed with the
    # new lengths: within 1 cm), changed from the height-based one by the fitted scale
    after = process(trial2, cfg2)
    d_fit = float(np.asarray(fit.distances_fit_m)[0, 0])
    d_prior = float(np.asarray(fit.distances_prior_m)[0, 0])
    assert _net(after.displacements["fk"]) == pytest.approx(d_fit, abs=0.01)
    assert abs(d_fit - d_prior) > 0.1
    # zupt does not depend on leg lengths (only the pelvis offset)
    assert _net(after.displacements["zupt"]) == pytest.approx(
        _net(res.displacements["zupt"]), abs=0.01
    )
    # the cohort manifest's subject_record reads the record's [subject] table
    from jaxmocap._cohort_inputs import _read_subject_record

    assert _read_subject_record(path)["segment_lengths_m"] == rec.segment_lengths_m


def test_record_refuses_bad_values(tmp_path):
    p = tmp_path / "bad.toml"
    p.write_text(
        'format = "jaxmocap-subject-calibration/1"\n[subject]\nid = "x"\n'
        "[subject.segment_lengths_m]\nthigh = 4.5\n[stance]\ndetector = 'adaptive'\n"
        "threshold_frac = 0.5\n"
    )
    with pytest.raises(ValueError, match="segment_lengths_m"):
        calib.read_subject_record(p)


def test_cli_writes_record_and_never_overwrites_input(walk, tmp_path, capsys):
    trial, _, _, _ = walk
    src = jm.io.write_trial(trial, tmp_path / "walk.parquet")
    # the record may not replace an input
    assert cli.main(["calibrate", "subject", str(src), "--length-m", "15", "--id", "x",
                     "--out", str(src)]) == 2  # fmt: skip
    out = tmp_path / "subjects" / "x.toml"
    rc = cli.main(
        ["calibrate", "subject", str(src), "--length-m", "15", "--height-m", "1.75"]
        + ["--id", "x", "--out", str(out), "--no-cache", "--knee-zero", "standing"]
    )
    assert rc == 0
    rec = calib.read_subject_record(out)
    assert "--knee-zero standing" in rec.provenance["command"]  # how the walks were processed
    assert rec.walks[0]["sha256"] == hashlib.sha256(src.read_bytes()).hexdigest()
    assert rec.provenance["height_m"] == 1.75
    assert rec.fit["result"] == "successful"
    assert rec.walks[0]["length_m"] == 15.0


def test_cli_fits_with_an_fk_error_model_and_records_it(walk, tmp_path, capsys):
    """``--fk-error-model`` swaps the fk distance's likelihood for the model's Student-t (the
    shipped one, learned on simulated subjects) and the record says which model, by hash."""
    from conftest import REPO

    trial, _, _, _ = walk
    src = jm.io.write_trial(trial, tmp_path / "walk.parquet")
    model = REPO / "calibration" / "fk_distance_error.toml"
    fk = jm.calibrate.read_fk_error_model(model)
    out = tmp_path / "x.toml"
    base = ["calibrate", "subject", str(src), "--length-m", "15", "--height-m", "1.75"]
    base += ["--id", "x", "--no-cache"]
    # a missing model is refused before any work, naming the file
    assert cli.main(base + ["--out", str(out), "--fk-error-model", str(tmp_path / "no.toml")]) == 2
    assert "no.toml" in capsys.readouterr().err
    assert not out.exists()
    assert cli.main(base + ["--out", str(out), "--fk-error-model", str(model)]) == 0
    rec = calib.read_subject_record(out)
    got = rec.provenance["fk_error_model"]
    assert got["sha256"] == hashlib.sha256(model.read_bytes()).hexdigest()
    assert (got["bias_frac"], got["sd_frac"], got.get("df")) == (fk.bias_frac, fk.sd_frac, fk.df)
    assert rec.fit["result"] == "successful"
    # the Gaussian default gives another fit of the same walk
    plain = tmp_path / "plain.toml"
    assert cli.main(base + ["--out", str(plain)]) == 0
    a = calib.read_subject_record(plain).estimates["thigh_plus_shank_m"]["value"]
    b = rec.estimates["thigh_plus_shank_m"]["value"]
    assert a != b


def test_cli_takes_the_process_options_and_refuses_bad_ones_before_any_work(tmp_path, capsys):
    """The walks are processed with ``jaxmocap process``'s options (the ones the fit reads);
    a combination that cannot work is refused before a walk is read."""
    from jaxmocap._commands.process import build_config

    missing = tmp_path / "nowalk.parquet"
    base = ["calibrate", "subject", str(missing), "--length-m", "15", "--id", "x"]
    base += ["--out", str(tmp_path / "x.toml"), "--no-cache"]
    assert cli.main(base + ["--alignment", "standing", "--long-axis", "joint_centres"]) == 2
    err = capsys.readouterr().err
    assert "--long-axis applies to the functional alignment" in err and "nowalk" not in err
    assert cli.main(base + ["--orientation", "vqf", "--gain", "nope=1"]) == 2
    assert "VqfConfig has no field 'nope'" in capsys.readouterr().err
    with pytest.raises(SystemExit):  # the fit reads its own distances: no --displacement
        cli.main(base + ["--displacement", "fk"])
    import argparse

    sub = argparse.ArgumentParser().add_subparsers()
    from jaxmocap._commands import calibrate as calibrate_cmd

    calibrate_cmd.register(sub)
    args = sub.choices["calibrate"].parse_args(
        ["subject", "w.parquet", "--length-m", "15", "--id", "x", "--stance", "shoe"]
        + ["--knee-zero", "floor", "--orientation", "vqf_tuned", "--no-mag"]
    )
    cfg = build_config(args)
    assert cfg.stance.method == "shoe" and cfg.displacement.knee_zero == "floor"
    assert cfg.orientation == "vqf_tuned" and cfg.use_mag is False
