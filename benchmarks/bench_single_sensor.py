"""Single-sensor trials through ``jaxmocap.process`` itself: every orientation preset on BROAD.

BROAD (Laidig et al. 2021, doi:10.3390/data6070072): one IMU with an optical reference per trial.
Each trial becomes a one-placement :class:`jaxmocap.Trial` and goes through
:func:`jaxmocap.pipeline.process` with each preset of
:data:`jaxmocap.orientation.ORIENTATION_PRESETS` (and the old default: ``VqfConfig()`` with the
standing alignment a lone sensor used to get); the reported ``q_world_segment`` is scored with
BROAD's error definition (``bench_broad.broad_errors``, imported, not copied), beside ``vqf``'s
online ``VQF`` and ``offlineVQF`` run in the same process on the same samples. 9D rows use the
magnetometer; 6D rows have none (trial without magnetometer columns) and are scored with the
constant heading offset removed, as ``bench_broad`` does.

Times are wall seconds for all trials through ``process`` (compilation included: ``process``
is what a user calls once per file; the smoother pads each trial to a length bucket so that
trials of similar length share one compilation).

Run: ``.venv/bin/python benchmarks/bench_single_sensor.py``. Writes
``benchmarks/results/bench_single_sensor.json`` and ``.md``.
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

from jaxmocap import Trial  # noqa: E402
from jaxmocap.orientation import ORIENTATION_PRESETS, AlignmentConfig  # noqa: E402
from jaxmocap.pipeline import ProcessConfig, process  # noqa: E402

PLACEMENT = "pelvis"  # any placement: a lone sensor keeps its own frame


def as_trial(t: dict, use_mag: bool) -> Trial:
    n = len(t["acc"])
    sensor = {"acc": t["acc"], "gyr": t["gyr"], "mag": t["mag"] if use_mag else None}
    return Trial.from_arrays(
        np.arange(n) / t["rate"], {PLACEMENT: sensor}, meta={"sampling_rate_hz": t["rate"]}
    )


def through_process(cfg: ProcessConfig, trials: list[dict], use_mag: bool):
    qs, warns = [], []
    t0 = time.perf_counter()
    for t in trials:
        r = process(as_trial(t, use_mag), cfg)
        qs.append(np.asarray(r.q_world_segment[:, 0]))
        warns.append(list(r.warnings))
    return qs, warns, time.perf_counter() - t0


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    args = harness.add_common_options(ap).parse_args(argv)
    env = harness.environment(extra_modules=("vqf",))
    harness.require_module("vqf", "bench_single_sensor's vqf rows")
    trials = bb.load()
    names = [t["name"] for t in trials]
    print(f"{len(trials)} BROAD trials", flush=True)
    methods: dict = {}

    def record(key, qs, label, kind, seconds, note="", extra=None):
        errs = bb.score(qs, trials, remove_heading=kind == "6D")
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
            f"{label:60s} total {m['total']:.3f}  heading {m['heading']:.3f}  "
            f"incl {m['inclination']:.3f}  ({seconds:.1f} s)",
            flush=True,
        )

    for mag in (True, False):
        kind = "9D" if mag else "6D"
        for key, fn, label in (
            ("vqf_online", bb.peer_vqf, "vqf 2.1.2 VQF (online)"),
            ("vqf_offline", bb.peer_offline_vqf, "vqf 2.1.2 offlineVQF (non-causal)"),
        ):
            qs, sec = bb.timed(lambda f=fn, m=mag: [f(t, mag=m) for t in trials])
            record(f"{key}_{kind}", qs, label + f" {kind}", kind, sec)
        qs, w, sec = through_process(
            ProcessConfig(orientation="vqf", alignment=AlignmentConfig(method="standing")),
            trials,
            mag,
        )
        record(
            f"process_vqf_standing_{kind}",
            qs,
            f"process, preset vqf, alignment standing (old default) {kind}",
            kind,
            sec,
        )
        for name in ORIENTATION_PRESETS:
            qs, w, sec = through_process(ProcessConfig(orientation=name), trials, mag)
            record(
                f"process_{name}_{kind}",
                qs,
                f"process, preset {name} {kind}",
                kind,
                sec,
                extra={"warnings": dict(zip(names, w))},
            )

    default = ProcessConfig()
    from jaxmocap.pipeline import _orientation_config

    picked = type(_orientation_config(default, 1)).__name__
    result = {
        "error_definition": "as bench_broad (BROAD, Laidig et al. 2021, doi:10.3390/data6070072)",
        "trials": names,
        "process_default_orientation_one_sensor": picked,
        "process_default_alignment": default.alignment,
        "methods": methods,
    }
    harness.write_results(
        "bench_single_sensor",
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
        "# Single-sensor trials through `process`: orientation presets on BROAD (RMSE, degrees)",
        "",
        f"{len(names)} BROAD trials as one-placement trials through `jaxmocap.pipeline.process` "
        "(alignment `auto` = `none` for one sensor: the reported orientation is "
        "`q_world_sensor`), BROAD's error definition as `bench_broad`; `vqf` run in the same "
        "process on the same samples. 6D rows: trial without magnetometer, constant heading "
        "offset removed. Times: all trials through `process`, compilation included. "
        f"`process` default for one sensor: `{r['process_default_orientation_one_sensor']}`.",
        "",
    ]
    lines += verdict(r["methods"], names)
    lines += [""] + bb.method_tables(r["methods"], names)
    return "\n".join(lines) + "\n"


def verdict(methods: dict, names: list[str]) -> list[str]:
    """Markdown lines: per kind, the best preset through ``process`` against ``vqf``, and the
    trials where it loses to ``offlineVQF``."""
    out = []
    for kind in ("9D", "6D"):
        ours = {k: m for k, m in methods.items() if k.startswith("process_") and m["kind"] == kind}
        ours.pop(f"process_vqf_standing_{kind}", None)
        if not ours:
            continue
        best = min(ours, key=lambda k: ours[k]["mean"]["total"])
        b = ours[best]
        on, off = methods[f"vqf_online_{kind}"], methods[f"vqf_offline_{kind}"]
        lost = [
            n.split("_")[0]
            for n in names
            if b["per_trial"][n]["total"] > off["per_trial"][n]["total"]
        ]
        out.append(
            f"- {kind}: best through `process` is {b['label'].split(', ')[-1]!s}, total "
            f"{b['mean']['total']:.2f}° against `vqf` online {on['mean']['total']:.2f}° and "
            f"offline {off['mean']['total']:.2f}°; worse than offlineVQF on trials "
            f"{', '.join(lost) or 'none'}."
        )
    return out


if __name__ == "__main__":
    main()
