"""Cohort throughput: simulated walks through the whole pipeline (``process_cohort``), beside vqf.

Cohorts of ``--sizes`` five-minute (``--minutes``), seven-sensor, 100 Hz simulated walks of
varied lengths (each cut to 85-100 % of the nominal duration, so nearly every trial has its own
length) go through :func:`jaxmocap.process_cohort` with the defaults (length buckets, the
orientation of each bucket chunk in one batched call, sharded over the devices where there are
several). The walks are simulated once (plain MuJoCo, ``--workers`` processes, one walk each)
and cached as trial files under ``--cache``; reruns read them.

Each cohort size runs in its own process with an empty persistent compilation cache: a cold run
(compilations included) and then a warm run of the same cohort in the same process (executables
in memory; ``force=True``). Reported: walk-minutes and sensor-samples (samples × sensors) per
second of the warm run, compile time apart (the cold run's XLA compile seconds, and cold minus
warm wall time), the number of compilations, peak resident memory (``ru_maxrss``), and the
orientation stage alone (``bucket_orientations``, warm). In the same run, on the same data:
``vqf.VQF(dt).updateBatch`` (C++, float64, one sensor sequence at a time; the orientation stage
only) in this process.

    python benchmarks/bench_cohort.py --sizes 1,10 --workers 2

writes ``benchmarks/results/bench_cohort.md|json`` (``bench_cohort_gpu.*`` on a GPU; ``--suffix``
and ``--out-dir`` choose). Smoke run: ``--sizes 1 --minutes 0.5 --no-progress --suffix _smoke``.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import _harness as harness  # noqa: E402

H100_BYTES_S = 3.35e12  # H100 SXM HBM3 bandwidth
BYTES_PER_SAMPLE = 40.0  # one sensor sample in (acc, gyr, mag: 9 x float32) and q out, roughly


def _walk_file(cache: Path, i: int) -> Path:
    return cache / f"walk_{i:04d}.parquet"


def _simulate_one(job: tuple[int, str, float, float, float]) -> str:
    """One simulated walk, cut to its own length, written as a trial file (worker process)."""
    i, cache, minutes, rate, length_m = job
    import jax

    jax.config.update("jax_enable_x64", True)
    from jaxmocap.io import write_trial
    from jaxmocap.sim import GaitParams, sample_skeletons, simulate_walk, straight

    sks, heights = sample_skeletons(1, 10_000 + i)
    subject = {"id": f"sim-{i:04d}", "height_m": float(np.asarray(heights)[0])}
    tr = simulate_walk(
        sks[0], GaitParams(), straight(length_m), "mpu6050", rate, seed=i, subject=subject
    )
    frac = np.random.default_rng(i).uniform(0.85, 1.0)
    n = min(tr.n_samples, int(round(frac * minutes * 60.0 * rate)))
    from jaxmocap import Trial

    sensors = {
        p: {
            "acc": np.asarray(s.acc)[:n],
            "gyr": np.asarray(s.gyr)[:n],
            "mag": np.asarray(s.mag)[:n],
        }
        for p, s in tr.sensors.items()
    }
    ref = {k: np.asarray(v)[:n] for k, v in tr.reference.items()}
    cut = Trial.from_arrays(np.asarray(tr.time_s)[:n], sensors, reference=ref, meta=tr.meta)
    path = _walk_file(Path(cache), i)
    tmp = path.with_name(path.stem + ".tmp.parquet")
    write_trial(cut, tmp)
    os.replace(tmp, path)
    return str(path)


def _cpu_pool_map(fn, jobs, workers: int):
    """``fn`` over ``jobs`` in ``workers`` spawned processes that leave the GPU alone
    (``JAX_PLATFORMS=cpu`` while they start); yields results as they finish."""
    import multiprocessing as mp

    old = os.environ.get("JAX_PLATFORMS")
    os.environ["JAX_PLATFORMS"] = "cpu"
    try:
        with mp.get_context("spawn").Pool(workers) as pool:
            yield from pool.imap_unordered(fn, jobs)
    finally:
        if old is None:
            os.environ.pop("JAX_PLATFORMS", None)
        else:
            os.environ["JAX_PLATFORMS"] = old


def ensure_walks(
    n: int, cache: Path, minutes: float, rate: float, workers: int, show_progress: bool = False
) -> list[Path]:
    """The first ``n`` cached walks, simulating the missing ones (``workers`` processes; a
    progress bar over walks when ``show_progress`` and stderr is a terminal)."""
    from jaxmocap._progress import progress

    cache.mkdir(parents=True, exist_ok=True)
    missing = [i for i in range(n) if not _walk_file(cache, i).exists()]
    if missing:
        from jaxmocap.sim import GaitParams, generate_walk, sample_skeletons, straight

        # route length for the duration: steady speed from two probes (as bench_sim does)
        sk0 = sample_skeletons(1, 0)[0][0]
        dur = [
            float(generate_walk(sk0, GaitParams(), straight(d), 50.0).time_s[-1])
            for d in (10.0, 30.0)
        ]
        speed = 20.0 / (dur[1] - dur[0])
        length = max(10.0, speed * (60.0 * minutes - (dur[0] - 10.0 / speed)))
        jobs = [(i, str(cache), minutes, rate, length) for i in missing]
        t0 = time.perf_counter()
        print(f"simulating {len(jobs)} walks ({length:.0f} m) in {workers} processes", flush=True)
        bar = progress(len(jobs), "simulating", unit="walk", enabled=show_progress)
        if workers > 1:
            for k, _ in enumerate(_cpu_pool_map(_simulate_one, jobs, workers)):
                bar.update()
                if (k + 1) % 10 == 0 and not bar.shown:  # the log's progress
                    print(f"  {k + 1} walks, {time.perf_counter() - t0:.0f} s", flush=True)
        else:
            for job in jobs:
                _simulate_one(job)
                bar.update()
        bar.close()
        print(f"simulated in {time.perf_counter() - t0:.0f} s", flush=True)
    return [_walk_file(cache, i) for i in range(n)]


def _cut_some(job: tuple[str, list[int], str]) -> int:
    """Cut the trials ``indices`` from one source walk (a worker process: read once)."""
    from jaxmocap import Trial
    from jaxmocap.io import read_trial, write_trial

    source, indices, cache = job
    tr = read_trial(source)
    for i in indices:
        path = Path(cache) / f"cut_{i:04d}.parquet"
        m = int(round(np.random.default_rng(100_000 + i).uniform(0.85, 1.0) * tr.n_samples))
        sensors = {
            p: {
                "acc": np.asarray(s.acc)[:m],
                "gyr": np.asarray(s.gyr)[:m],
                "mag": None if s.mag is None else np.asarray(s.mag)[:m],
            }
            for p, s in tr.sensors.items()
        }
        ref = {key: np.asarray(v)[:m] for key, v in tr.reference.items()}
        meta = dict(tr.meta)
        meta["subject"] = {**(meta.get("subject") or {}), "id": f"cut-{i:04d}"}
        cut = Trial.from_arrays(np.asarray(tr.time_s)[:m], sensors, reference=ref, meta=meta)
        tmp = path.with_name(path.stem + ".tmp.parquet")
        write_trial(cut, tmp)
        os.replace(tmp, path)  # (the sidecar is written as cut_i.json directly)
    return len(indices)


def derived_walks(sources: list[Path], n: int, cache: Path, workers: int = 1) -> list[Path]:
    """``n`` trials cut from the simulated ``sources``: trial ``i`` is source ``i mod K`` cut
    at the end to its own 85-100 % (seeded by ``i``), so that a large cohort of distinct
    lengths needs only ``K`` simulations. Each keeps its source's standing start. The missing
    cuts are written by ``workers`` processes, in jobs of at most 25 cuts of one source."""
    cache.mkdir(parents=True, exist_ok=True)
    out = [cache / f"cut_{i:04d}.parquet" for i in range(n)]
    by_source: dict[int, list[int]] = {}
    for i, path in enumerate(out):
        if not path.exists():
            by_source.setdefault(i % len(sources), []).append(i)
    jobs = [
        (str(sources[k]), idx[j : j + 25], str(cache))
        for k, idx in sorted(by_source.items())
        for j in range(0, len(idx), 25)
    ]
    if not jobs:
        return out
    t0 = time.perf_counter()
    print(f"cutting {sum(len(j[1]) for j in jobs)} trials in {workers} processes", flush=True)
    if workers > 1:
        for _ in _cpu_pool_map(_cut_some, jobs, workers):
            pass
    else:
        for job in jobs:
            _cut_some(job)
    print(f"cut in {time.perf_counter() - t0:.0f} s", flush=True)
    return out


_STAGES = (
    ("read", "jaxmocap._cohort", "read_spec"),
    ("orientation", "jaxmocap._bucket", "bucket_orientations"),
    ("per-trial chain", "jaxmocap.pipeline", "process_batch"),
    ("per-trial chain", "jaxmocap.pipeline", "process"),
    ("foot INS", "jaxmocap.pipeline", "_run_batched"),
    ("write", "jaxmocap._cohort", "write_results_safe"),
)
"""Stage name, module and function whose calls :func:`_stage_seconds` times."""


@contextlib.contextmanager
def _stage_seconds(acc: dict[str, float]):
    """Seconds spent in each of :data:`_STAGES` while active, summed over threads (the cohort
    runner orients the next chunk and writes the last one beside the other stages), into
    ``acc``; ``per-trial chain`` excludes the foot INS calls made inside it."""
    import importlib
    import threading

    lock = threading.Lock()
    saved = []
    for name, mod_name, fn_name in _STAGES:
        mod = importlib.import_module(mod_name)
        fn = getattr(mod, fn_name)
        saved.append((mod, fn_name, fn))

        def timed(*a, _fn=fn, _name=name, **k):
            t0 = time.perf_counter()
            try:
                return _fn(*a, **k)
            finally:
                with lock:
                    acc[_name] = acc.get(_name, 0.0) + time.perf_counter() - t0

        setattr(mod, fn_name, timed)
    try:
        yield acc
    finally:
        for mod, fn_name, fn in saved:
            setattr(mod, fn_name, fn)
        acc["per-trial chain"] = acc.get("per-trial chain", 0.0) - acc.get("foot INS", 0.0)


def _one_size(paths: list[str], out: str, chunk: int, warm_trials: int | None) -> dict:
    """In a fresh process: the cohort cold and warm (the first ``warm_trials`` walks, or
    all), and the orientation stage alone (warm, the same walks)."""
    import jax

    jax.config.update("jax_enable_x64", True)
    cache = tempfile.mkdtemp(prefix="jaxmocap-bench-cache-")
    jax.config.update("jax_compilation_cache_dir", cache)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    from jaxmocap import process_cohort
    from jaxmocap._bucket import bucket_orientations
    from jaxmocap.io import read_trial
    from jaxmocap.pipeline import ProcessConfig, bucket_length

    t_cold = time.perf_counter()

    def progress(row, count=[0]):  # noqa: B006 - a counter shared by the calls
        count[0] += 1
        if count[0] % 10 == 0:
            dt = time.perf_counter() - t_cold
            print(f"  {count[0]} trials, {dt:.0f} s", file=sys.stderr, flush=True)

    kw = dict(plots=False, report=False, force=True, chunk_trials=chunk, on_trial=progress)
    cold = process_cohort(paths, ProcessConfig(), out, **kw)
    cold_ok = [r for r in cold.rows if r["status"] == "ok"]
    wpaths = paths if warm_trials is None else paths[:warm_trials]
    stages: dict[str, float] = {}
    with _stage_seconds(stages):
        warm = process_cohort(wpaths, ProcessConfig(), out, **kw)
    ok = [r for r in warm.rows if r["status"] == "ok"]
    n_samples = sum(int(r["n_samples"]) for r in ok)
    minutes = sum(float(r["duration_s"]) for r in ok) / 60.0
    # the orientation stage alone, warm, grouped as the cohort runner groups it
    trials = sorted((read_trial(p) for p in wpaths), key=lambda t: t.n_samples)
    groups: dict[int, list] = {}
    for t in trials:
        groups.setdefault(bucket_length(t.n_samples), []).append(t)
    chunks = [(b, g[k : k + chunk]) for b, g in groups.items() for k in range(0, len(g), chunk)]
    for b, g in chunks:  # compile (or load) once per shape
        bucket_orientations(g, ProcessConfig(), b)
    t0 = time.perf_counter()
    for b, g in chunks:
        bucket_orientations(g, ProcessConfig(), b)
    orient_s = time.perf_counter() - t0
    cold_samples = sum(int(r["n_samples"]) for r in cold_ok)
    return {
        "trials": len(paths),
        "ok": len(cold_ok),
        "warm_trials": len(wpaths),
        "failed": [r["reason"] for r in cold.rows if r["status"] != "ok"],
        "cold_sensor_samples": 7 * cold_samples,
        "cold_walk_minutes": sum(float(r["duration_s"]) for r in cold_ok) / 60.0,
        "samples": n_samples,
        "sensor_samples": 7 * n_samples,
        "walk_minutes": minutes,
        "distinct_lengths": len({int(r["n_samples"]) for r in cold_ok}),
        "buckets": {str(k): v for k, v in sorted(cold.buckets.items())},
        "cold_wall_s": cold.wall_s,
        "warm_wall_s": warm.wall_s,
        "compile_s": cold.compile_s,
        "compilations": cold.compilations,
        "cache_hits_cold": cold.cache_hits,
        "compilations_warm": warm.compilations + warm.cache_hits,
        "orientation_only_s": orient_s,
        "warm_stage_s": stages,
        "peak_rss_gib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20,
        "devices": [str(d) for d in jax.devices()],
    }


def _vqf_rate(paths: list[Path], repeats: int = 2) -> dict | None:
    """``vqf.VQF(dt).updateBatch`` over every sensor sequence of the cohort (same data)."""
    try:
        import vqf
    except ImportError:
        return None
    from jaxmocap.io import read_trial

    seqs = []
    for p in paths:
        t = read_trial(p)
        dt = 1.0 / t.sampling_rate_hz
        for s in t.sensors.values():
            seqs.append(
                (
                    dt,
                    *(
                        np.ascontiguousarray(np.asarray(x, np.float64))
                        for x in (s.gyr, s.acc, s.mag)
                    ),
                )
            )
    best = np.inf
    for _ in range(max(1, repeats)):
        t0 = time.perf_counter()
        for dt, g, a, m in seqs:
            vqf.VQF(dt).updateBatch(g, a, m)
        best = min(best, time.perf_counter() - t0)
    n = sum(g.shape[0] for _, g, _, _ in seqs)
    return {
        "sensor_samples": n,
        "s": best,
        "samples_per_s": n / best,
        "version": vqf.__version__ if hasattr(vqf, "__version__") else "?",
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="1,10", help="cohort sizes, comma-separated")
    ap.add_argument("--minutes", type=float, default=5.0, help="nominal walk duration (min)")
    harness.add_rate_option(ap, 100.0)
    ap.add_argument("--workers", type=int, default=max(1, (os.cpu_count() or 2) - 1))
    ap.add_argument("--chunk", type=int, default=32, help="process_cohort(chunk_trials=)")
    ap.add_argument(
        "--cache",
        type=Path,
        default=Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache"))
        / "jaxmocap-bench"
        / "cohort",
    )
    ap.add_argument(
        "--warm-trials",
        type=int,
        default=None,
        help="warm run over the first K walks of each cohort (default: all)",
    )
    ap.add_argument(
        "--from-walks",
        type=int,
        default=None,
        help="simulate only K walks and cut the cohort's trials from them, each to its own "
        "length (default: one simulation per trial)",
    )
    # one cohort size in this process; its trial paths and output folder as JSON on stdin
    ap.add_argument("--_one", action="store_true", help=argparse.SUPPRESS)
    # --repeats: the vqf timing's (its older spelling --vqf-repeats kept)
    harness.add_common_options(ap, repeats=2, repeats_aliases=("--vqf-repeats",), progress=True)
    args = ap.parse_args(argv)
    if args._one:
        spec = json.loads(sys.stdin.read())
        r = _one_size(spec["paths"], spec["out"], args.chunk, args.warm_trials)
        print("RESULT " + json.dumps(r))
        return 0

    import jax

    jax.config.update("jax_enable_x64", True)  # as the command line; the peer reads float64
    env = harness.environment(extra_modules=("vqf",))
    sizes = [int(s) for s in args.sizes.split(",") if s]
    cache = args.cache / f"{args.minutes:g}min_{args.sampling_rate_hz:g}hz"
    n_sim = max(sizes) if args.from_walks is None else min(max(sizes), args.from_walks)
    paths = ensure_walks(
        n_sim, cache, args.minutes, args.sampling_rate_hz, args.workers, not args.no_progress
    )
    if len(paths) < max(sizes):
        paths = derived_walks(paths, max(sizes), cache / f"cut_from_{len(paths)}", args.workers)
    suffix = harness.results_suffix(args.suffix)

    def write(rows):
        """The results files of the rows so far (rewritten after each size)."""
        roofline = H100_BYTES_S / BYTES_PER_SAMPLE
        out = {
            "minutes": args.minutes,
            "sampling_rate_hz": args.sampling_rate_hz,
            "chunk_trials": args.chunk,
            "sizes": sizes,
            "simulated_walks": n_sim,
            "rows": rows,
            "h100_memory_roofline_samples_per_s": roofline,
        }
        lines = [
            f"# Cohort throughput: {args.minutes:g}-min, 7-sensor, "
            f"{args.sampling_rate_hz:g} Hz simulated "
            "walks through `process_cohort`",
            "",
            f"Walks: {n_sim} simulations"
            + (
                "; the cohorts' trials are cut from them, each to its own 85-100 % length."
                if n_sim < max(sizes)
                else ", one per trial."
            ),
            "",
            "Warm = a second run of the same cohort (or of its first `warm trials`) in the same "
            "process (executables in memory); rates are the warm run's; "
            "compile = the cold run's XLA compile seconds; sensor-samples = samples x 7 sensors. "
            "Orientation alone: the batched bucket call of the cohort runner, warm. vqf: "
            "`vqf.VQF(dt).updateBatch` per sensor sequence, same data, this process (orientation "
            "stage only).",
            "",
            "| walks | warm trials | distinct lengths | buckets | compilations (cold / warm) "
            "| compile s | cold wall s | warm wall s | walk-min/s | sensor-samples/s "
            "| orientation alone samples/s | vqf samples/s | pipeline / vqf | peak RSS GiB |",
            "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
        ]
        for r in rows:
            v = r["vqf"]
            lines.append(
                f"| {r['ok']}/{r['trials']} | {r['warm_trials']} | {r['distinct_lengths']} | "
                f"{len(r['buckets'])} | "
                f"{r['compilations']} / {r['compilations_warm']} | {r['compile_s']:.0f} | "
                f"{r['cold_wall_s']:.0f} | {r['warm_wall_s']:.1f} | "
                f"{r['walk_minutes_per_s']:.2f} | "
                f"{r['sensor_samples_per_s'] / 1e6:.2f} M | "
                f"{r['orientation_only_samples_per_s'] / 1e6:.1f} M | "
                f"{(v['samples_per_s'] / 1e6) if v else float('nan'):.2f} M | "
                f"{r['pipeline_over_vqf'] if r['pipeline_over_vqf'] else float('nan'):.2f}x | "
                f"{r['peak_rss_gib']:.1f} |"
            )
        names = list(dict.fromkeys(n for n, _, _ in _STAGES))
        lines += [
            "",
            "Where the warm run's time went: seconds inside each stage, summed over threads "
            "(the orientation of the next chunk and the writing of the last one run beside the "
            "other stages, so a row can sum to more than the wall time); per-trial chain = "
            "alignment, stance, contact, support, kinematics, chain methods and summaries, "
            "foot INS = the batched zero-velocity-aided foot INS calls.",
            "",
            "| walks | warm wall s | " + " | ".join(f"{n} s" for n in names) + " |",
            "|---|---|" + "---|" * len(names),
        ]
        for r in rows:
            st = r.get("warm_stage_s", {})
            lines.append(
                f"| {r['ok']}/{r['trials']} | {r['warm_wall_s']:.1f} | "
                + " | ".join(f"{st.get(n, 0.0):.1f}" for n in names)
                + " |"
            )
        lines += [
            "",
            f"Memory roofline of one H100 (~{H100_BYTES_S / 1e12:.2f} TB/s, ~{BYTES_PER_SAMPLE:g} "
            f"bytes per sensor-sample in and out): ~{roofline:.1e} sensor-samples/s.",
            "",
        ]
        harness.write_results(
            "bench_cohort",
            markdown=lines,
            results=out,
            env=env,
            argv=argv,
            suffix=suffix,
            out_dir=args.out_dir,
            echo=True,
        )

    rows = []
    for n in sizes:
        with tempfile.TemporaryDirectory() as tmp:
            spec = json.dumps({"paths": [str(p) for p in paths[:n]], "out": tmp + "/out"})
            t0 = time.perf_counter()
            proc = subprocess.run(
                [sys.executable, __file__, "--_one", "--chunk", str(args.chunk)]
                + ([] if args.warm_trials is None else ["--warm-trials", str(args.warm_trials)]),
                input=spec,
                stdout=subprocess.PIPE,
                text=True,
            )
            if proc.returncode != 0:
                raise SystemExit(f"cohort of {n} failed (its stderr is above)")
            line = [x for x in proc.stdout.splitlines() if x.startswith("RESULT ")][-1]
            r = json.loads(line[7:])
            r["process_wall_s"] = time.perf_counter() - t0
        r["vqf"] = _vqf_rate(paths[: r["warm_trials"]], args.repeats)
        w = r["warm_wall_s"]
        r["walk_minutes_per_s"] = r["walk_minutes"] / w
        r["sensor_samples_per_s"] = r["sensor_samples"] / w
        r["orientation_only_samples_per_s"] = r["sensor_samples"] / r["orientation_only_s"]
        r["pipeline_over_vqf"] = (
            r["sensor_samples_per_s"] / r["vqf"]["samples_per_s"] if r["vqf"] else None
        )
        rows.append(r)
        print(json.dumps({k: v for k, v in r.items() if k != "failed"}, default=str), flush=True)
        write(rows)

    return 0


if __name__ == "__main__":
    sys.exit(main())
