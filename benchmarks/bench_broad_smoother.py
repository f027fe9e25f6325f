"""The offline smoother on BROAD, beside the filter it starts from and vqf's offlineVQF.

Same data, same error definition and same process as ``bench_broad.py`` (its loader, error
function and peer wrappers are imported, not copied). One smoother parameter set for all trials
(``SmootherConfig()`` defaults; no per-trial tuning). Each trial is padded to one length so that
the solve compiles once; compile time is reported apart (first call), steady-state time is the
minimum of ``REPEATS`` further calls.

Run: ``.venv/bin/python benchmarks/bench_broad_smoother.py`` (device-agnostic; on a GPU machine
the same command runs on the default JAX device). Writes
``benchmarks/results/bench_broad_smoother.json`` and ``.md``.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)
_CACHE = Path(os.environ.get("JAXMOCAP_BENCH_CACHE", Path.home() / ".cache" / "jaxmocap-bench"))
jax.config.update("jax_compilation_cache_dir", str(_CACHE / "jax"))
jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)

import _harness as harness  # noqa: E402
import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
import bench_broad as bb  # noqa: E402

from jaxmocap.orientation import SmootherConfig, smooth  # noqa: E402

REPEATS = 2


def run_smoother(cfg, trials, pad_to, first_only_timing=True):
    qs, q_filter, codes, bias, secs = [], [], [], [], []
    compile_s = None
    for i, t in enumerate(trials):
        args = (cfg, t["acc"], t["gyr"], t["mag"] if cfg.use_mag else None, 1.0 / t["rate"])
        t0 = time.perf_counter()
        out = smooth(*args, pad_to=pad_to)
        jax.block_until_ready(out.q_world_sensor)
        first = time.perf_counter() - t0
        if i == 0:
            steady = harness.best_time(
                lambda args=args: smooth(*args, pad_to=pad_to).q_world_sensor,
                repeats=REPEATS,
                warmup=0,
            ).best_s
            compile_s = first - steady
            secs.append(steady)
        else:
            secs.append(first)
        qs.append(np.asarray(out.q_world_sensor))
        q_filter.append(np.asarray(out.q_filter))
        codes.append(str(out.result._value if hasattr(out.result, "_value") else out.result))
        bias.append(np.rad2deg(np.asarray(out.bias_rad_s)).tolist())
    return qs, q_filter, codes, bias, secs, compile_s


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    args = harness.add_common_options(ap).parse_args(argv)
    env = harness.environment(extra_modules=("vqf",))
    harness.require_module("vqf", "bench_broad_smoother's offlineVQF rows")
    trials = bb.load()
    names = [t["name"] for t in trials]
    pad_to = int(max(len(t["acc"]) for t in trials))
    print(f"{len(trials)} trials, padded to {pad_to} samples", flush=True)
    methods = {}

    def record(key, errs, label, kind, seconds=None, note="", extra=None):
        methods[key] = {
            "label": label,
            "kind": kind,
            "note": note,
            "per_trial": dict(zip(names, errs)),
            "mean": {k: float(np.mean([e[k] for e in errs])) for k in errs[0]},
            "seconds_all_trials": seconds,
            **(extra or {}),
        }
        m = methods[key]["mean"]
        print(
            f"{label:52s} total {m['total']:.3f}  heading {m['heading']:.3f}  "
            f"incl {m['inclination']:.3f}" + (f"  ({seconds:.2f} s)" if seconds else ""),
            flush=True,
        )

    for key, fn, label in (
        ("vqf_online", bb.peer_vqf, "vqf 2.1.2 VQF (online)"),
        ("vqf_offline", bb.peer_offline_vqf, "vqf 2.1.2 offlineVQF (non-causal)"),
    ):
        qs, sec = bb.timed(lambda f=fn: [f(t) for t in trials])
        record(key, bb.score(qs, trials), label, "9D", sec)
    qs, sec = bb.timed(lambda: [bb.peer_offline_vqf(t, mag=False) for t in trials])
    record(
        "vqf_offline_6d",
        bb.score(qs, trials, remove_heading=True),
        "vqf offlineVQF 6D (heading offset removed)",
        "6D",
        sec,
    )

    for key, cfg, label, use_mag in (
        ("ours_smoother", SmootherConfig(), "jaxmocap smooth (SmootherConfig defaults)", True),
        (
            "ours_smoother_6d",
            SmootherConfig(use_mag=False),
            "jaxmocap smooth 6D (heading offset removed)",
            False,
        ),
    ):
        qs, qf, codes, bias, secs, compile_s = run_smoother(cfg, trials, pad_to)
        record(
            key + "_filter",
            bb.score(qf, trials, remove_heading=not use_mag),
            "  its initial filter: jaxmocap VqfConfig() " + ("9D" if use_mag else "6D"),
            "9D" if use_mag else "6D",
        )
        record(
            key,
            bb.score(qs, trials, remove_heading=not use_mag),
            label,
            "9D" if use_mag else "6D",
            float(np.sum(secs)),
            note=f"compile {compile_s:.1f} s (first trial, apart)",
            extra={
                "result_codes": dict(zip(names, codes)),
                "bias_deg_s": dict(zip(names, bias)),
                "seconds_per_trial": dict(zip(names, secs)),
                "compile_seconds": compile_s,
                "config": {
                    k: (float(v) if hasattr(v, "dtype") else v)
                    for k, v in vars(cfg).items()
                    if k != "filter"
                },
            },
        )

    target = 0.9 * methods["vqf_offline"]["mean"]["total"]
    ours = methods["ours_smoother"]
    losses = {
        n: {
            "smoother_total": ours["per_trial"][n]["total"],
            "vqf_offline_total": methods["vqf_offline"]["per_trial"][n]["total"],
        }
        for n in names
        if ours["per_trial"][n]["total"] > methods["vqf_offline"]["per_trial"][n]["total"]
    }
    result = {
        "error_definition": "as bench_broad (BROAD, Laidig et al. 2021, doi:10.3390/data6070072)",
        "trials": names,
        "target_total_deg": target,
        "target_met": ours["mean"]["total"] <= target,
        "methods": methods,
        "smoother_losses_vs_vqf_offline": losses,
    }
    print(
        f"target (offlineVQF total -10 %): {target:.3f}°; smoother {ours['mean']['total']:.3f}°; "
        f"loses on {len(losses)} trials: {sorted(losses)}",
        flush=True,
    )
    harness.write_results(
        "bench_broad_smoother",
        markdown=markdown(result),
        results=result,
        env=env,
        argv=argv,
        suffix=harness.results_suffix(args.suffix),
        out_dir=args.out_dir,
    )


def markdown(r) -> str:
    names = r["trials"]
    lines = [
        "# BROAD: offline smoother (RMSE, degrees)",
        "",
        f"BROAD's error definition (as `bench_broad`), {len(names)} trials, one parameter set. "
        f"Target: 10 % below offlineVQF total = {r['target_total_deg']:.2f}°; met: "
        f"{r['target_met']}.",
        "",
    ]
    lines += bb.method_tables(r["methods"], names)
    lost = ", ".join(r["smoother_losses_vs_vqf_offline"]) or "none"
    lines += ["", f"Smoother loses to offlineVQF on: {lost}", ""]
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    main()
