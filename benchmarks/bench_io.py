"""Benchmark: write and load a 30-minute, 7-sensor (acc+gyr+mag), 100 Hz trial.

180 000 rows x 64 columns (``time_s`` + 7 x 9 channels), in CSV and Parquet, with two kinds of
values: ``full`` (random float64, 17 significant digits per cell: the worst case for CSV) and
``sensor`` (rounded to 4 decimals, like a real IMU export). For each: :func:`write_trial` and
:func:`read_trial` (parse + all validation + building the ``Trial``), min of repeats, next to
the bare ``pyarrow`` read of the same file (the floor) and ``numpy.loadtxt`` (a common peer,
one run, on the ``sensor`` CSV only: it is slow).
The first read in a process (imports, pyarrow thread pool start) is reported apart.

Run: ``.venv/bin/python benchmarks/bench_io.py [--repeats 5] [--minutes 30]``. Writes
``benchmarks/results/bench_io.json`` and ``.md``. Device-agnostic (I/O is CPU work; JAX only
holds the final arrays).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from functools import partial
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import _harness as harness  # noqa: E402
import numpy as np  # noqa: E402
import pyarrow.csv as pacsv  # noqa: E402
import pyarrow.parquet as pq  # noqa: E402

from jaxmocap import Trial  # noqa: E402
from jaxmocap.conventions import PLACEMENTS  # noqa: E402
from jaxmocap.io import read_trial, write_trial  # noqa: E402


def synthetic_trial(
    minutes: float, sampling_rate_hz: float, decimals: int | None, seed: int = 0
) -> Trial:
    n = int(round(minutes * 60 * sampling_rate_hz))
    rng = np.random.default_rng(seed)
    t = np.arange(n) / sampling_rate_hz
    sensors = {}
    for p in PLACEMENTS:
        acc = rng.normal(size=(n, 3)) + [0.0, 0.0, 9.81]
        gyr = rng.normal(size=(n, 3))
        mag = rng.normal(size=(n, 3)) + [20.0, 5.0, -43.0]
        if decimals is not None:
            acc, gyr, mag = (np.round(x, decimals) for x in (acc, gyr, mag))
        sensors[p] = {"acc": acc, "gyr": gyr, "mag": mag}
    return Trial.from_arrays(t, sensors, meta={"sampling_rate_hz": sampling_rate_hz})


CPU_S: dict[int, float] = {}


def best_of(fn, repeats: int) -> tuple[float, list[float]]:
    """Min wall time of ``repeats`` calls (and the min process CPU time, all threads, in
    ``CPU_S[id(fn)]``: on a shared machine it says how much work a call is, whatever the load).
    """
    t = harness.best_time(fn, repeats=repeats, warmup=0)
    CPU_S[id(fn)] = t.best_cpu_s
    return t.best_s, list(t.times)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    harness.add_common_options(ap, repeats=5)
    ap.add_argument("--minutes", type=float, default=30.0)
    harness.add_rate_option(ap, 100.0)
    ap.add_argument("--no-loadtxt", action="store_true", help="skip the slow numpy.loadtxt peer")
    args = ap.parse_args(argv)

    env = harness.environment(extra_modules=("pyarrow",))
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        # One-time costs (pyarrow.csv/parquet imports, thread pools): the first read of a
        # tiny trial in this process against the next one.
        tiny = synthetic_trial(10 / 6000, args.sampling_rate_hz, 4)
        tiny_path = write_trial(tiny, Path(tmp) / "tiny.csv")
        t0 = time.perf_counter()
        jax.block_until_ready(read_trial(tiny_path))
        first_read_s = time.perf_counter() - t0
        warm_tiny_s, _ = best_of(partial(read_trial, tiny_path), args.repeats)
        for values, decimals in (("full", None), ("sensor", 4)):
            trial = synthetic_trial(args.minutes, args.sampling_rate_hz, decimals)
            n_rows, n_cols = trial.n_samples, 1 + 9 * len(PLACEMENTS)
            for fmt in ("csv", "parquet"):
                path = Path(tmp) / f"trial_{values}.{fmt}"
                writer = partial(write_trial, trial, path)
                w_best, w_all = best_of(writer, args.repeats)
                size_mb = path.stat().st_size / 1e6
                reader = partial(read_trial, path)
                r_best, r_all = best_of(reader, args.repeats)
                back = read_trial(path)
                exact = bool(
                    np.array_equal(
                        np.asarray(back.sensors["foot_r"].mag),
                        np.asarray(trial.sensors["foot_r"].mag),
                    )
                    and np.array_equal(np.asarray(back.time_s), np.asarray(trial.time_s))
                )
                if fmt == "csv":
                    floor = partial(pacsv.read_csv, path)
                else:
                    floor = partial(pq.read_table, path)
                f_best, _ = best_of(floor, args.repeats)
                row = {
                    "values": values,
                    "format": fmt,
                    "rows": n_rows,
                    "columns": n_cols,
                    "file_mb": round(size_mb, 2),
                    "write_s": w_best,
                    "read_trial_s": r_best,
                    "pyarrow_bare_read_s": f_best,
                    "round_trip_exact": exact,
                    "write_cpu_s": CPU_S[id(writer)],
                    "read_trial_cpu_s": CPU_S[id(reader)],
                    "pyarrow_bare_read_cpu_s": CPU_S[id(floor)],
                    "write_all_s": w_all,
                    "read_all_s": r_all,
                }
                if fmt == "csv" and values == "sensor" and not args.no_loadtxt:
                    t0 = time.perf_counter()
                    np.loadtxt(path, delimiter=",", skiprows=1)
                    row["numpy_loadtxt_s"] = time.perf_counter() - t0  # one run: it is slow
                rows.append(row)
                print(
                    f"{values:6s} {fmt:7s} {size_mb:7.1f} MB  write {w_best:6.3f} s  "
                    f"read_trial {r_best:6.3f} s  bare pyarrow {f_best:6.3f} s"
                    + (
                        f"  loadtxt {row['numpy_loadtxt_s']:6.2f} s"
                        if "numpy_loadtxt_s" in row
                        else ""
                    )
                    + f"  exact={exact}",
                    flush=True,
                )

    result = {
        "trial": f"{args.minutes:g} min, {len(PLACEMENTS)} sensors (acc+gyr+mag), "
        f"{args.sampling_rate_hz:g} Hz",
        "repeats": args.repeats,
        "first_read_in_process_s": first_read_s,
        "warm_read_10_row_trial_s": warm_tiny_s,
        "rows": rows,
    }
    md = [
        f"# bench_io — {result['trial']}, min of {args.repeats}",
        "",
        f"One-time cost: first read of a 10-row trial in the process {first_read_s:.3f} s, "
        f"then {warm_tiny_s * 1e3:.1f} ms (the device line gives the load average at the start; "
        "the JSON's environment the one at the end: a shared machine).",
        "",
        "| values | format | MB | write_trial s | read_trial s (CPU s) | bare pyarrow read s "
        "(CPU s) | numpy.loadtxt s | exact |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lt = f"{r['numpy_loadtxt_s']:.2f}" if "numpy_loadtxt_s" in r else "-"
        md.append(
            f"| {r['values']} | {r['format']} | {r['file_mb']:.1f} | {r['write_s']:.3f} | "
            f"{r['read_trial_s']:.3f} ({r['read_trial_cpu_s']:.3f}) | "
            f"{r['pyarrow_bare_read_s']:.3f} ({r['pyarrow_bare_read_cpu_s']:.3f}) | {lt} | "
            f"{r['round_trip_exact']} |"
        )
    md += [
        "",
        "`full`: random float64 written with 17 significant digits (CSV worst case); `sensor`: "
        "values rounded to 4 decimals as in a device export. `read_trial` includes all "
        "validation (schema, time, gaps, non-finite runs, unit checks) and building the Trial. "
        "Wall times are the min over repeats; CPU s is process CPU time summed over threads "
        "(pyarrow parses on 2 threads), less sensitive to other users of a shared machine.",
    ]
    harness.write_results(
        "bench_io",
        markdown=md,
        results=result,
        env=env,
        argv=argv,
        suffix=harness.results_suffix(args.suffix),
        out_dir=args.out_dir,
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
