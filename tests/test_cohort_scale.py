"""Cohorts at scale: padded alignment, compilations per bucket, Dask, sharding over devices."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

pytest.importorskip("mujoco")

from test_cohort import _assert_results_equal, _head  # noqa: E402

from jaxmocap import (  # noqa: E402
    AlignmentConfig,
    default_skeleton,
    process_cohort,
)
from jaxmocap.io import write_trial  # noqa: E402
from jaxmocap.pipeline import ProcessConfig, bucket_length, process  # noqa: E402


@pytest.fixture(scope="module")
def walk():
    """A short simulated seven-sensor walk (50 Hz, ~9 s) without a nominal mounting in its
    sidecar, so that the default alignment takes the body's forward from the walking direction
    (``orientation._segment_alignment.walking_heading``)."""
    from jaxmocap.sim import GaitParams, simulate_walk, straight

    w = simulate_walk(default_skeleton(1.75), GaitParams(), straight(5.0), "mpu6050", 50.0, 3)
    drop = ("sensor_to_segment", "sensor_to_segment_nominal")
    meta = {k: v for k, v in w.meta.items() if k not in drop}
    return dataclasses.replace(w, sidecar_json=json.dumps(meta, default=str))


@pytest.mark.parametrize("alignment", ["auto", "functional"])
def test_padded_alignment_equals_unpadded(walk, alignment, monkeypatch):
    """The walking-direction and functional alignments run on the bucket-padded arrays with a
    validity mask (their spectra over the trial's own samples) and give the unpadded result."""
    from jaxmocap.orientation import _segment_alignment

    calls = []
    inner = _segment_alignment.align_padded

    def spy(*args, **kwargs):
        calls.append(args[5] is not None)  # padded with a mask?
        return inner(*args, **kwargs)

    monkeypatch.setattr(_segment_alignment, "align_padded", spy)
    n = 400  # bucket 448
    trial = _head(walk, n)
    assert bucket_length(n) > n and not any(k.startswith("sensor_to") for k in trial.meta)
    cfg = ProcessConfig(alignment=AlignmentConfig(method=alignment))
    plain = process(trial, cfg)
    padded = process(trial, cfg, bucket=True)
    assert calls == [False, True]  # the alignment ran, once unpadded and once padded
    _assert_results_equal(plain, padded, atol=1e-9)
    # the alignment itself found its axes (its own warnings are absent)
    own = ("walking direction not found", "walking direction poorly", "functional alignment")
    assert not any(w.startswith(own) for w in padded.warnings), padded.warnings


def test_cohort_compiles_once_per_bucket(walk, tmp_path):
    """Six trial lengths in two buckets create the executables (compiled, or loaded from the
    persistent cache) of one trial per bucket, and no more: the other four trials of the two
    buckets add none. (Counted per cohort, from cleared caches: the cohort runner orients the
    next chunk and writes the last one while a chunk is computed, so compilations do not fall
    between one trial's row and the next.)"""
    import jax
    import jax.monitoring as mon

    lengths = (270, 290, 310, 380, 410, 440)
    assert sorted({bucket_length(n) for n in lengths}) == [320, 448]
    d_one, d_all = tmp_path / "one", tmp_path / "all"
    d_one.mkdir()
    d_all.mkdir()
    for n in lengths:
        write_trial(_head(walk, n), d_all / f"w{n}.parquet")
        if n in (270, 380):  # the first of each bucket
            write_trial(_head(walk, n), d_one / f"w{n}.parquet")
    events: list[str] = []

    def on_compile(event, duration, **kw):
        if event == "/jax/core/compile/backend_compile_duration":
            events.append(event)

    counts = {}
    mon.register_event_duration_secs_listener(on_compile)
    try:
        for name, d in (("one", d_one), ("all", d_all)):
            jax.clear_caches()
            events.clear()
            res = process_cohort([d], None, tmp_path / f"out_{name}", plots=False, report=False)
            assert res.ok, res.rows
            counts[name] = len(events)
    finally:
        mon.unregister_event_duration_listener(on_compile)
    assert res.buckets == {320: 3, 448: 3}
    assert counts["one"] > 0 and counts["all"] == counts["one"], counts


@pytest.mark.parametrize(("n", "t"), [(7, 7), (333, 448), (1001, 1280)])
def test_chirp_dft_is_the_fft_of_the_valid_samples(n, t):
    """The alignment's DFT of a traced length: the trial's own n-point spectrum, zero beyond."""
    from jaxmocap.orientation._walking_direction import _chirp_dft

    x = np.random.default_rng(n).normal(size=(t, 3))
    got = np.asarray(_chirp_dft(x, n))
    np.testing.assert_allclose(got[:n], np.fft.fft(x[:n], axis=0), rtol=0, atol=1e-12)
    assert not np.any(got[n:])
    back = np.asarray(_chirp_dft(np.fft.fft(x[:n], axis=0), n, inverse=True))
    np.testing.assert_allclose(back[:n], x[:n], rtol=0, atol=1e-12)


def _cohort_folder(walk, d, lengths=(290, 410, 440)):
    """Trial files of ``lengths`` samples (two buckets) and one corrupt file in ``d``."""
    d.mkdir()
    for n in lengths:
        write_trial(_head(walk, n), d / f"w{n}.parquet")
    (d / "corrupt.csv").write_text("time_s,pelvis_acc_x\n0.0,1.0\nnot,a number\n")
    return d


def _assert_same_cohort(a, b, atol=1e-9):
    """Two cohort output folders: equal tables (numbers to ``atol``) and per-trial tables."""
    import pyarrow.csv as pacsv
    import pyarrow.parquet as pq

    ra, rb = (pq.read_table(x / "cohort.parquet").to_pylist() for x in (a, b))
    assert len(ra) == len(rb)
    for x, y in zip(ra, rb):
        assert x.keys() == y.keys()
        for k in x:
            if isinstance(x[k], float):
                assert y[k] == pytest.approx(x[k], abs=atol, nan_ok=True), k
            else:
                assert x[k] == y[k], k
        if x["status"] == "ok":
            ta, tb = (pacsv.read_csv(z / x["results"]) for z in (a, b))
            assert ta.column_names == tb.column_names
            for c in ta.column_names:
                np.testing.assert_allclose(ta[c].to_numpy(), tb[c].to_numpy(), atol=atol)


def test_dask_cluster_gives_the_local_cohort_table(walk, tmp_path, capsys):
    """Buckets sent to a real two-process LocalCluster (from Python with a Client, and from
    the command line with --scheduler ADDRESS) give the cohort table of the local run."""
    distributed = pytest.importorskip("distributed")
    from jaxmocap.cli import main

    d = _cohort_folder(walk, tmp_path / "walks")
    local = process_cohort([d], None, tmp_path / "local", plots=False, report=False)
    assert local.n_failed == 1 and sum(r["status"] == "ok" for r in local.rows) == 3
    with (
        distributed.LocalCluster(
            n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None
        ) as cluster,
        distributed.Client(cluster) as client,
    ):
        on_dask = process_cohort(
            [d], None, tmp_path / "dask", plots=False, report=False, scheduler=client
        )
        rc = main(
            [
                "process",
                str(d),
                "--out",
                str(tmp_path / "cli"),
                "--no-plots",
                "--no-progress",
                "--scheduler",
                cluster.scheduler_address,
            ]
        )
        workers = client.run(lambda: __import__("jax").config.jax_enable_x64)
    info = json.loads(capsys.readouterr().out)
    assert rc == 1 and info["ok"] == 3 and info["failed"] == 1  # the corrupt file
    assert len(workers) == 2 and all(workers.values())  # float64 on every worker
    _assert_same_cohort(tmp_path / "local", tmp_path / "dask")
    _assert_same_cohort(tmp_path / "local", tmp_path / "cli")
    assert on_dask.buckets == local.buckets


_SHARDED = r"""
import json, sys
import jax
jax.config.update("jax_enable_x64", True)
jax.config.update("jax_compilation_cache_dir", sys.argv[3])
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
import numpy as np
import jaxmocap.orientation._trial_orientation as orientation_stage
import jaxmocap.pipeline as pipeline
from jaxmocap import process_cohort
from jaxmocap._bucket import bucket_orientations
from jaxmocap.io import read_trial

devices = jax.devices()
assert len(devices) == 2, devices
seen = []
inner = orientation_stage.run_batched_jit

def spy(*args):
    q = inner(*args)
    seen.append(len(q.sharding.device_set))
    return q

orientation_stage.run_batched_jit = spy
folder, out = sys.argv[1], sys.argv[2]
trials = [read_trial(f"{folder}/w{n}.parquet") for n in (410, 440)]
cfg = pipeline.ProcessConfig()
two = bucket_orientations(trials, cfg, 448)
one = bucket_orientations(trials, cfg, 448, devices=devices[:1])
diff = max(float(np.max(np.abs(a - b))) for a, b in zip(two, one))
res2 = process_cohort([folder], None, out + "/two", plots=False, report=False)
res1 = process_cohort(
    [folder], None, out + "/one", plots=False, report=False, devices=devices[:1]
)
print(json.dumps({"diff": diff, "shards": seen, "ok": [res2.ok, res1.ok]}))
"""


def test_sharded_bucket_orientation_equals_one_device(walk, tmp_path):
    """With two (forced) host devices the batched orientation of a bucket is sharded over
    both, and the orientations and the whole cohort output equal one device's."""
    import os
    import subprocess
    import sys

    import jax

    d = tmp_path / "walks"
    d.mkdir()
    for n in (410, 440):
        write_trial(_head(walk, n), d / f"w{n}.parquet")
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=2")
    env["JAX_PLATFORMS"] = "cpu"
    proc = subprocess.run(
        [
            sys.executable,
            "-c",
            _SHARDED,
            str(d),
            str(tmp_path),
            jax.config.jax_compilation_cache_dir,
        ],
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    assert out["ok"] == [True, True]
    # the sharded calls of the bucket_orientations pair and of the two-device cohort (one
    # device runs the filter in time blocks, _bucket.orient_blocks, not run_batched_jit)
    assert out["shards"] == [2, 2], out
    assert out["diff"] <= 1e-12
    _assert_same_cohort(tmp_path / "one", tmp_path / "two", atol=1e-12)


def test_batch_widths_waste_at_most_a_quarter_and_are_few():
    from jaxmocap._bucket import batch_width

    widths = [batch_width(b) for b in range(1, 2049)]
    assert all(w >= b for b, w in zip(range(1, 2049), widths))
    assert all(w <= max(8, 1.25 * b) for b, w in zip(range(1, 2049), widths))
    assert batch_width(35) == 40 and batch_width(64) == 64 and batch_width(65) == 80
    # four widths per doubling beyond 8: few compilations for a cohort of any size
    assert len(set(widths[8:])) <= 4 * 8
