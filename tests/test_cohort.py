"""Cohorts: per-trial statuses, resuming, ``--out`` safety, length buckets, the command line."""

from __future__ import annotations

import json

import numpy as np
import pytest

pytest.importorskip("mujoco")

from jaxmocap import (  # noqa: E402
    DisplacementConfig,
    Trial,
    default_skeleton,
    process_cohort,
)
from jaxmocap._cohort_outputs import OutputClashError  # noqa: E402
from jaxmocap.cli import main  # noqa: E402
from jaxmocap.io import read_trial, write_trial  # noqa: E402
from jaxmocap.pipeline import ProcessConfig, bucket_length, process, result_columns  # noqa: E402

RESULT_ARRAYS = (
    "time_s",
    "q_world_sensor",
    "q_world_segment",
    "joint_angles_deg",
    "contact",
    "phase",
    "pelvis_m",
    "heading_rad",
    "feet_m",
)


@pytest.fixture(scope="module")
def walk():
    """A short simulated seven-sensor walk (50 Hz, ~6 s)."""
    from jaxmocap.sim import GaitParams, simulate_walk, straight

    return simulate_walk(default_skeleton(1.75), GaitParams(), straight(5.0), "mpu6050", 50.0, 3)


def _head(trial: Trial, n: int, drop: tuple[str, ...] = (), keep_reference: bool = True) -> Trial:
    """The first ``n`` samples of ``trial`` without the sensors ``drop``."""
    sensors = {
        p: {
            "acc": np.asarray(s.acc)[:n],
            "gyr": np.asarray(s.gyr)[:n],
            "mag": None if s.mag is None else np.asarray(s.mag)[:n],
        }
        for p, s in trial.sensors.items()
        if p not in drop
    }
    ref = {k: np.asarray(v)[:n] for k, v in trial.reference.items()} if keep_reference else {}
    return Trial.from_arrays(np.asarray(trial.time_s)[:n], sensors, reference=ref, meta=trial.meta)


def _assert_close(x, y, atol):
    """Nested summaries (dicts, lists, numbers, strings) equal, numbers to ``atol``."""
    if isinstance(x, dict):
        assert isinstance(y, dict) and x.keys() == y.keys()
        for k in x:
            _assert_close(x[k], y[k], atol)
    elif isinstance(x, list):
        assert isinstance(y, list) and len(x) == len(y)
        for u, v in zip(x, y):
            _assert_close(u, v, atol)
    elif isinstance(x, float):
        assert y == pytest.approx(x, abs=atol)
    else:
        assert x == y


def _assert_results_equal(a, b, atol=1e-9):
    for f in RESULT_ARRAYS:
        x, y = getattr(a, f), getattr(b, f)
        assert (x is None) == (y is None), f
        if x is not None:
            np.testing.assert_allclose(
                np.asarray(x, float), np.asarray(y, float), atol=atol, err_msg=f
            )
    assert a.displacements.keys() == b.displacements.keys()
    for k in a.displacements:
        np.testing.assert_allclose(a.displacements[k], b.displacements[k], atol=atol, err_msg=k)
    _assert_close(a.summary, b.summary, atol)
    assert a.warnings == b.warnings


@pytest.mark.parametrize("feet_only", [False, True], ids=["seven", "feet"])
def test_bucketed_equals_unbucketed(walk, feet_only):
    n = 400  # bucket 448: 48 padded samples
    drop = ("pelvis", "thigh_l", "shank_l", "thigh_r", "shank_r") if feet_only else ()
    trial = _head(walk, n, drop)
    assert bucket_length(n) > n
    plain = process(trial)
    padded = process(trial, bucket=True)
    _assert_results_equal(plain, padded)
    assert padded.time_s.shape == (n,)


def test_process_batch_equals_process_and_isolates_a_failure(walk):
    """The batch driver runs the trials' foot INS in one vmapped call: each result equals the
    trial's own :func:`process` (bucketed), and a trial that fails is its own exception."""
    from jaxmocap.pipeline import process_batch

    trials = [_head(walk, n) for n in (400, 380, 430)]  # one bucket (448 samples)
    assert len({bucket_length(t.n_samples) for t in trials}) == 1
    out = process_batch([trials[0], _head(walk, 5), trials[1], trials[2]], ProcessConfig())
    assert isinstance(out[1], ValueError) and "only 5 samples" in str(out[1])
    for trial, res in zip(trials, (out[0], out[2], out[3])):
        _assert_results_equal(process(trial, bucket=True), res, atol=1e-8)
    both = process_batch(
        trials, ProcessConfig(displacement=DisplacementConfig(method="fused", all_methods=True))
    )
    for trial, res in zip(trials, both):
        ref = process(
            trial,
            ProcessConfig(displacement=DisplacementConfig(method="fused", all_methods=True)),
            bucket=True,
        )
        _assert_results_equal(ref, res, atol=1e-8)


def test_bucket_lengths_are_geometric():
    b = [bucket_length(n) for n in range(1, 200_000, 97)]
    edges = sorted(set(b))
    assert edges[0] == 256 and all(e % 64 == 0 for e in edges)
    # ratio 1.25, rounded up to multiples of 64 samples (coarser only for the smallest buckets)
    assert all(1.0 < v / u <= 1.4 for u, v in zip(edges, edges[1:]))
    assert all(v / u <= 1.26 for u, v in zip(edges, edges[1:]) if u >= 4096)
    assert all(x >= n for x, n in zip(b, range(1, 200_000, 97)))


@pytest.fixture()
def cohort_dir(walk, tmp_path):
    d = tmp_path / "walks"
    d.mkdir()
    write_trial(_head(walk, 400), d / "good.parquet")
    write_trial(_head(walk, 60), d / "short.parquet")  # 1.2 s
    write_trial(_head(walk, 400, drop=("shank_l",)), d / "noshank.parquet")
    (d / "corrupt.csv").write_text("time_s,pelvis_acc_x\n0.0,1.0\nnot,a number\n\x00\x01")
    return d


def test_cohort_statuses_resume_and_force(cohort_dir, tmp_path):
    out = tmp_path / "out"
    res = process_cohort([cohort_dir], ProcessConfig(), out, plots=False)
    by = {r["trial"]: r for r in res.rows}
    assert [r["trial"] for r in res.rows] == ["corrupt", "good", "noshank", "short"]
    assert by["good"]["status"] == "ok" and by["good"]["reason"] == ""
    assert by["corrupt"]["status"] == "failed" and by["corrupt"]["reason"]
    assert by["short"]["status"] == "failed" and "too short" in by["short"]["reason"]
    assert by["noshank"]["status"] == "failed" and "shank_l" in by["noshank"]["reason"]
    assert not res.ok and res.n_failed == 3 and res.n_processed == 4
    # the good trial equals the one-trial path
    one = process(read_trial(cohort_dir / "good.parquet"), bucket=True)
    import pyarrow.csv as pacsv

    table = pacsv.read_csv(out / "trials" / "good.csv")
    for k, v in result_columns(one).items():
        np.testing.assert_allclose(table[k].to_numpy(), v, rtol=0, atol=1e-12, err_msg=k)
    summ = json.loads((out / "trials" / "good.json").read_text())
    assert summ["distance_m"] == pytest.approx(one.summary["distance_m"], abs=1e-12)
    assert by["good"]["distance_m"] == pytest.approx(one.summary["distance_m"], abs=1e-12)
    assert by["good"]["knee_flexion_range_l_deg"] > 20
    assert by["good"]["strides"] == one.summary["strides_l"] + one.summary["strides_r"]
    for f in ("cohort.csv", "cohort.parquet", "cohort_report.png", "cohort.json", "done.json"):
        assert (out / f).exists(), f
    files = sorted(p for p in out.rglob("*") if p.is_file())
    before = {p: p.read_bytes() for p in files}
    mtime = (out / "trials" / "good.csv").stat().st_mtime_ns

    again = process_cohort([cohort_dir], ProcessConfig(), out, plots=False)
    assert again.n_resumed == 1 and again.n_processed == 3  # failed trials are retried
    assert (out / "trials" / "good.csv").stat().st_mtime_ns == mtime
    assert {p: p.read_bytes() for p in files} == before
    assert again.rows == res.rows

    forced = process_cohort([cohort_dir], ProcessConfig(), out, plots=False, force=True)
    assert forced.n_resumed == 0 and forced.n_processed == 4
    assert (out / "trials" / "good.csv").stat().st_mtime_ns != mtime
    assert {p: p.read_bytes() for p in files} == before


def test_out_never_replaces_inputs(walk, tmp_path, capsys):
    d = tmp_path / "in"
    (d / "trials").mkdir(parents=True)
    trial_path = write_trial(_head(walk, 400), d / "walk.csv")
    inputs = {p: p.read_bytes() for p in d.rglob("*") if p.is_file()}
    # the input's stem, the input itself: refused before any work, naming both paths
    for out in (d / "walk", d / "walk.csv"):
        rc = main(["process", str(trial_path), "--no-plots", "--out", str(out)])
        err = capsys.readouterr().err
        assert rc == 2 and "refusing to write" in err and str(trial_path) in err
    # a cohort whose output folder is the inputs' folder with clashing names
    cohort_trial = write_trial(_head(walk, 400), d / "trials" / "good.csv")
    manifest = d / "manifest.csv"
    manifest.write_text("path,subject\ntrials/good.csv,S1\n")
    inputs = {p: p.read_bytes() for p in d.rglob("*") if p.is_file()}
    with pytest.raises(OutputClashError, match="good.csv"):
        process_cohort([manifest], None, d, plots=False)
    rc = main(["process", str(manifest), "--out", str(d), "--no-plots", "--no-progress"])
    assert rc == 2 and "refusing to write" in capsys.readouterr().err
    assert {p: p.read_bytes() for p in d.rglob("*") if p.is_file()} == inputs
    assert cohort_trial.exists()
    # an existing folder, or a name ending in /, writes inside it
    res_dir = tmp_path / "res"
    rc = main(["process", str(trial_path), "--no-plots", "--out", str(res_dir) + "/"])
    capsys.readouterr()
    assert rc == 0 and (res_dir / "walk_results.csv").exists()
    assert (res_dir / "walk_results.json").exists()
    assert {p: p.read_bytes() for p in d.rglob("*") if p.is_file()} == inputs


def test_reader_warnings_reach_stderr_and_summary(walk, tmp_path, capsys):
    tr = _head(walk, 400)
    keep = np.ones(400, bool)
    keep[200:205] = False  # a 0.12 s gap in the time base
    idx = np.flatnonzero(keep)
    gap = Trial.from_arrays(
        np.asarray(tr.time_s)[idx],
        {
            p: {
                "acc": np.asarray(s.acc)[idx],
                "gyr": np.asarray(s.gyr)[idx],
                "mag": np.asarray(s.mag)[idx],
            }
            for p, s in tr.sensors.items()
        },
        meta=tr.meta,
    )
    path = write_trial(gap, tmp_path / "gap.parquet")
    rc = main(["process", str(path), "--no-plots"])
    cap = capsys.readouterr()
    assert rc == 0
    assert "warning:" in cap.err and "gap" in cap.err
    out = json.loads(cap.out)
    assert any("gap" in w for w in out["warnings"])
    written = json.loads((tmp_path / "gap_results.json").read_text())
    assert any("gap" in w for w in written["warnings"])


def test_impossible_choice_refused_before_work(walk, tmp_path, capsys):
    path = write_trial(_head(walk, 400, keep_reference=False), tmp_path / "noref.parquet")
    rc = main(["process", str(path), "--stance", "reference", "--no-plots"])
    err = capsys.readouterr().err
    assert rc == 2 and "ref_contact" in err
    rc = main(["process", str(path), "--knee-zero", "sideways"])
    err = capsys.readouterr().err
    assert rc == 2 and "knee_zero" in err
    assert not (tmp_path / "noref_results.csv").exists()


def test_trials_read_once_when_they_fit_and_the_same_results_when_not(
    cohort_dir, tmp_path, monkeypatch
):
    import jaxmocap._cohort as co

    reads: list[str] = []
    real = co.read_spec

    def counting(spec):
        reads.append(spec.name)
        return real(spec)

    monkeypatch.setattr(co, "read_spec", counting)
    once = process_cohort([cohort_dir], ProcessConfig(), tmp_path / "a", plots=False)
    assert sorted(reads) == sorted(r["trial"] for r in once.rows)
    reads.clear()
    monkeypatch.setattr(co, "PRELOAD_BYTES", 0)  # nothing kept: the readable ones read again
    twice = process_cohort([cohort_dir], ProcessConfig(), tmp_path / "b", plots=False)
    ok = [r["trial"] for r in twice.rows if r["status"] == "ok"]
    assert sorted(reads) == sorted([r["trial"] for r in twice.rows] + ok)
    for a, b in zip(once.rows, twice.rows):
        _assert_close(
            {k: v for k, v in a.items() if k != "results"},
            {k: v for k, v in b.items() if k != "results"},
            1e-12,
        )
    assert (tmp_path / "a" / "trials" / "good.csv").read_bytes() == (
        tmp_path / "b" / "trials" / "good.csv"
    ).read_bytes()


def test_cli_on_folder_and_manifest(cohort_dir, tmp_path, capsys):
    out = tmp_path / "cli_out"
    rc = main(["process", str(cohort_dir), "--out", str(out), "--no-plots", "--no-progress"])
    cap = capsys.readouterr()
    assert rc == 1  # some trials failed
    assert "short failed: ValueError: too short" in cap.err
    info = json.loads(cap.out)
    assert info["trials"] == 4 and info["ok"] == 1 and info["failed"] == 3
    import pyarrow.parquet as pq

    t = pq.read_table(out / "cohort.parquet").to_pylist()
    assert [r["status"] for r in t] == ["failed", "ok", "failed", "failed"]
    manifest = tmp_path / "cohort.json"
    manifest.write_text(
        json.dumps({"trials": [{"path": str(cohort_dir / "good.parquet"), "subject": "S7"}]})
    )
    out2 = tmp_path / "cli_out2"
    argv = ["process", str(manifest), "--out", str(out2), "--no-plots", "--no-progress"]
    rc = main([*argv, "--chunk-trials", "1"])
    info = json.loads(capsys.readouterr().out)
    assert rc == 0 and info["ok"] == 1
    rows = pq.read_table(out2 / "cohort.parquet").to_pylist()
    assert rows[0]["subject"] == "S7" and rows[0]["status"] == "ok"
    summ = json.loads((out2 / "trials" / "good.json").read_text())
    assert summ["distance_m"] == pytest.approx(rows[0]["distance_m"])
