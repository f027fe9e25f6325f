"""Cohorts at scale: padded alignment, compilations per bucket, Dask, sharding over devices."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

pytest.importorskip("mujoco")

from test_cohort import _assert_results_equal, _head  # noqa: E402

import jaxmocap.pipeline as pipeline  # noqa: E402
from jaxmocap import process_cohort  # noqa: E402
from jaxmocap._skeleton import default_skeleton  # noqa: E402
from jaxmocap.io import write_trial  # noqa: E402
from jaxmocap.pipeline import ProcessConfig, bucket_length, process  # noqa: E402


@pytest.fixture(scope="module")
def walk():
    """A short simulated seven-sensor walk (50 Hz, ~9 s) without a nominal mounting in its
    sidecar, so that the default alignment takes the body's forward from the walking direction
    (``_walking_heading``)."""
    from jaxmocap.sim import simulate_walk
    from jaxmocap.sim._gait import GaitParams
    from jaxmocap.sim._routes import straight

    w = simulate_walk(default_skeleton(1.75), GaitParams(), straight(5.0), "mpu6050", 50.0, 3)
    drop = ("sensor_to_segment", "sensor_to_segment_nominal")
    meta = {k: v for k, v in w.meta.items() if k not in drop}
    return dataclasses.replace(w, sidecar_json=json.dumps(meta, default=str))


@pytest.mark.parametrize("alignment", ["auto", "functional"])
def test_padded_alignment_equals_unpadded(walk, alignment, monkeypatch):
    """The walking-direction and functional alignments run on the bucket-padded arrays with a
    validity mask (their spectra over the trial's own samples) and give the unpadded result."""
    calls = []
    inner = pipeline._align_padded

    def spy(*args, **kwargs):
        calls.append(args[5] is not None)  # padded with a mask?
        return inner(*args, **kwargs)

    monkeypatch.setattr(pipeline, "_align_padded", spy)
    n = 400  # bucket 448
    trial = _head(walk, n)
    assert bucket_length(n) > n and not any(k.startswith("sensor_to") for k in trial.meta)
    cfg = ProcessConfig(alignment=alignment)
    plain = process(trial, cfg)
    padded = process(trial, cfg, bucket=True)
    assert calls == [False, True]  # the alignment ran, once unpadded and once padded
    _assert_results_equal(plain, padded, atol=1e-9)
    assert not any("alignment" in w or "walking direction" in w for w in padded.warnings)


def test_cohort_compiles_once_per_bucket(walk, tmp_path):
    """Six trial lengths in two buckets: only the first trial of each bucket creates
    executables (compiled, or loaded from the persistent cache); the other four none."""
    import jax.monitoring as mon

    lengths = (270, 290, 310, 380, 410, 440)
    assert sorted({bucket_length(n) for n in lengths}) == [320, 448]
    d = tmp_path / "walks"
    d.mkdir()
    for n in lengths:
        write_trial(_head(walk, n), d / f"w{n}.parquet")
    events: list[str] = []
    per_trial: dict[str, int] = {}

    def on_compile(event, duration, **kw):
        if event == "/jax/core/compile/backend_compile_duration":
            events.append(event)

    def on_trial(row):
        per_trial[row["trial"]] = len(events)
        events.clear()

    mon.register_event_duration_secs_listener(on_compile)
    try:
        res = process_cohort(
            [d], None, tmp_path / "out", plots=False, report=False, on_trial=on_trial
        )
    finally:
        mon.unregister_event_duration_listener(on_compile)
    assert res.ok and res.buckets == {320: 3, 448: 3}
    assert per_trial["w270"] > 0 and per_trial["w380"] > 0, per_trial
    assert {k: v for k, v in per_trial.items() if k not in ("w270", "w380")} == {
        "w290": 0,
        "w310": 0,
        "w410": 0,
        "w440": 0,
    }


@pytest.mark.parametrize(("n", "t"), [(7, 7), (333, 448), (1001, 1280)])
def test_chirp_dft_is_the_fft_of_the_valid_samples(n, t):
    """The alignment's DFT of a traced length: the trial's own n-point spectrum, zero beyond."""
    from jaxmocap.orientation._alignment import _chirp_dft

    x = np.random.default_rng(n).normal(size=(t, 3))
    got = np.asarray(_chirp_dft(x, n))
    np.testing.assert_allclose(got[:n], np.fft.fft(x[:n], axis=0), rtol=0, atol=1e-12)
    assert not np.any(got[n:])
    back = np.asarray(_chirp_dft(np.fft.fft(x[:n], axis=0), n, inverse=True))
    np.testing.assert_allclose(back[:n], x[:n], rtol=0, atol=1e-12)
