"""The benchmarks' shared harness (``benchmarks/_harness.py``): one results envelope, atomic
writes, timing, the device line and the common options."""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

BENCH = Path(__file__).resolve().parents[1] / "benchmarks"
sys.path.insert(0, str(BENCH))

import _harness as h  # noqa: E402


def test_environment_names_versions_device_and_host():
    env = h.environment(extra_modules=("scipy", "surely_not_installed_pkg"))
    v = env["versions"]
    assert v["jax"] == jax.__version__ and v["numpy"] == np.__version__
    assert v["python"] == ".".join(map(str, sys.version_info[:3]))
    assert v["jaxlib"] and v["jaxmocap"] and v["scipy"]
    assert v["surely_not_installed_pkg"] is None
    dev = jax.devices()[0]
    want = {"platform": dev.platform, "kind": dev.device_kind, "count": len(jax.devices())}
    assert env["device"] == want
    assert env["host"]["cpu_count"] >= 1
    assert len(env["host"]["load_average_at_start"]) == 3
    json.dumps({k: x for k, x in env.items() if not k.startswith("_")})  # JSON-ready


def test_device_line_names_the_device_and_what_docs_page_looks_for():
    env = h.environment()
    line = h.device_line(env)
    dev = jax.devices()[0]
    assert line.startswith(f"Device: {dev.platform} ({dev.device_kind} ×")
    assert f"{env['host']['cpu_count']} CPU cores" in line
    assert f"jax {jax.__version__}" in line and "\n" not in line
    # the benchmarks page takes it as the file's device sentence
    sys.path.insert(0, str(BENCH))
    import docs_page

    assert docs_page.device_line("# t", ["", line, ""]) == line


def test_results_suffix():
    assert h.results_suffix("_h100") == "_h100"
    assert h.results_suffix("") == ""
    want = "" if jax.devices()[0].platform == "cpu" else f"_{jax.devices()[0].platform}"
    assert h.results_suffix() == want


def test_best_time_counts_calls_and_measures_a_known_sleep():
    calls = []

    def fn():
        calls.append(1)
        time.sleep(0.02)
        return jnp.ones(3) * len(calls)

    t = h.best_time(fn, repeats=3, warmup=2)
    assert len(calls) == 5 and len(t.times) == 3 and len(t.cpu_times) == 3
    assert 0.02 <= t.best_s < 0.5 and t.first_s >= 0.02
    assert t.best_s <= t.median_s <= max(t.times)
    assert t.best_cpu_s < 0.015  # sleeping is not CPU work
    assert t.compile_s >= 0.0 and t.cpu_of_best_s in t.cpu_times
    np.testing.assert_array_equal(t.value, np.full(3, 5.0))
    t0 = h.best_time(fn, repeats=1, warmup=0)
    assert t0.first_s is None and t0.compile_s is None and len(calls) == 6
    with pytest.raises(ValueError, match="repeats"):
        h.best_time(fn, repeats=0)
    with pytest.raises(ValueError, match="warmup"):
        h.best_time(fn, repeats=1, warmup=-1)


def test_best_time_waits_for_the_device():
    f = jax.jit(lambda x: (x @ x.T).sum())
    x = jnp.ones((64, 64))
    t = h.best_time(lambda: f(x), repeats=2)
    assert float(t.value) == 64.0**3
    assert t.first_s >= t.best_s * 0.5  # the first call compiles


def test_write_results_envelope_and_markdown(tmp_path):
    env = h.environment(extra_modules=("scipy",))
    md = ["# bench_x: a title", "", "| a | b |", "|---|---|", "| 1 | 2 |"]
    js, mdp = h.write_results(
        "bench_x",
        markdown=md,
        results={"a": np.float32(1.5), "rows": np.arange(3), "p": Path("x/y")},
        env=env,
        argv=["--repeats", "2", "--out-dir", "/tmp/some dir"],
        suffix="_gpu",
        out_dir=tmp_path,
    )
    assert js == tmp_path / "bench_x_gpu.json" and mdp == tmp_path / "bench_x_gpu.md"
    doc = json.loads(js.read_text())
    assert list(doc) == ["benchmark", "command", "environment", "results"]
    assert doc["benchmark"] == "bench_x"
    assert doc["command"] == "python benchmarks/bench_x.py --repeats 2 --out-dir '/tmp/some dir'"
    assert doc["results"] == {"a": 1.5, "rows": [0, 1, 2], "p": "x/y"}
    e = doc["environment"]
    assert e["versions"]["scipy"] and e["wall_s"] >= 0 and len(e["load_average_at_end"]) == 3
    assert not any(k.startswith("_") for k in e)
    lines = mdp.read_text().splitlines()
    assert lines[0] == md[0] and lines[1] == "" and lines[2] == h.device_line(e)
    assert lines[3:] == md[1:]
    # a given stem and script name
    js2, _ = h.write_results(
        "bench_x", markdown="# t\ntext", results={}, env=env, argv=[], stem="r", out_dir=tmp_path
    )
    assert js2.name == "r.json" and json.loads(js2.read_text())["command"].endswith("bench_x.py")


def test_write_results_is_atomic_and_leaves_no_temporary_file(tmp_path, monkeypatch):
    env = h.environment()
    h.write_results("bench_y", markdown="# y", results={"v": 1}, env=env, argv=[], out_dir=tmp_path)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bench_y.json", "bench_y.md"]
    before = (tmp_path / "bench_y.json").read_text()

    def boom(*a, **k):
        raise OSError("disk full")

    monkeypatch.setattr(h.os, "replace", boom)
    with pytest.raises(OSError, match="disk full"):
        h.write_results(
            "bench_y", markdown="# y", results={"v": 2}, env=env, argv=[], out_dir=tmp_path
        )
    # the old file is whole and no temporary file is left behind
    assert (tmp_path / "bench_y.json").read_text() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bench_y.json", "bench_y.md"]


def test_write_results_needs_a_title(tmp_path):
    with pytest.raises(ValueError, match="bench_z.*title"):
        h.write_results(
            "bench_z", markdown="no title", results={}, env=h.environment(), out_dir=tmp_path
        )
    assert not list(tmp_path.iterdir())


def test_common_options_and_old_spellings():
    ap = h.add_common_options(
        argparse.ArgumentParser(),
        repeats=3,
        repeats_aliases=("--reps",),
        progress=True,
        out_dir_aliases=("--out",),
    )
    a = ap.parse_args([])
    assert a.repeats == 3 and a.out_dir == h.RESULTS and a.suffix is None and not a.no_progress
    a = ap.parse_args(["--reps", "7", "--out", "/tmp/x", "--suffix", "_h100", "--no-progress"])
    assert a.repeats == 7 and a.out_dir == Path("/tmp/x") and a.suffix == "_h100" and a.no_progress
    bare = h.add_common_options(argparse.ArgumentParser())
    assert not hasattr(bare.parse_args([]), "repeats")


def test_rate_option_and_its_older_spellings():
    ap = h.add_rate_option(argparse.ArgumentParser(), 100.0)
    assert ap.parse_args([]).sampling_rate_hz == 100.0
    for flag in ("--sampling-rate-hz", "--rate-hz", "--rate"):
        assert ap.parse_args([flag, "50"]).sampling_rate_hz == 50.0
    bare = h.add_rate_option(argparse.ArgumentParser(), None)
    assert bare.parse_args([]).sampling_rate_hz is None


def test_benchmarks_spell_the_rate_one_way():
    """A script with a rate option takes it from :func:`add_rate_option` (so every one accepts
    ``--sampling-rate-hz``, ``--rate-hz`` and ``--rate``), never its own spelling."""
    for p in sorted(BENCH.glob("bench_*.py")):
        src = p.read_text(encoding="utf-8")
        assert '"--rate' not in src and '"--sampling-rate-hz"' not in src, p.name


def test_missing_data_and_peers_fail_with_a_clear_message(tmp_path):
    with pytest.raises(SystemExit, match="BROAD.*not found.*JAXMOCAP_SHARED_DATA"):
        h.require_data(tmp_path / "nope", "BROAD")
    assert h.require_data(tmp_path, "x") == tmp_path
    with pytest.raises(SystemExit, match="needs the optional package 'surely_not_a_pkg'"):
        h.require_module("surely_not_a_pkg", "the peer row")


def test_markdown_only_reads_the_envelope_and_older_files(tmp_path):
    env = h.environment()
    js, _ = h.write_results(
        "bench_m", markdown="# m\n\nold", results={"n": 3}, env=env, argv=[], out_dir=tmp_path
    )
    res, e = h.read_results(js)
    assert res == {"n": 3} and e["device"] == env["device"]
    md = h.write_markdown(tmp_path / "bench_m.md", ["# m", "", f"n = {res['n']}"], e)
    assert md.read_text().splitlines() == ["# m", "", h.device_line(e), "", "n = 3"]
    # a file from before the envelope: all of it is the results, no device line to add
    (tmp_path / "old.json").write_text(json.dumps({"meta": {"device": "cpu:0"}, "rows": []}))
    res, e = h.read_results(tmp_path / "old.json")
    assert e is None and res["meta"] == {"device": "cpu:0"}
    h.write_markdown(tmp_path / "old.md", "# old\nrows: 0", e)
    assert (tmp_path / "old.md").read_text() == "# old\n\nrows: 0\n"
    with pytest.raises(ValueError, match="title"):
        h.write_markdown(tmp_path / "x.md", "no title", None)


def test_every_benchmark_writes_through_the_harness():
    """Read from the source (nothing imported, so it stays fast): each script's results go
    through ``write_results`` (directly or via ``_foot_common.write``), its options through
    ``add_common_options`` (or ``_foot_common.options``), and none writes files itself."""
    scripts = sorted(BENCH.glob("bench_*.py"))
    assert len(scripts) >= 23
    for p in scripts:
        src = p.read_text(encoding="utf-8")
        assert "harness.write_results(" in src or "fc.write(" in src, p.name
        assert "harness.add_common_options(" in src or "fc.options(" in src, p.name
        assert ".write_text(" not in src and "json.dump(" not in src, p.name
        assert "platform.platform()" not in src and "os.getloadavg" not in src, p.name
