"""Root displacement on simulated walks: the paper's Table 2 protocol, our methods beside it.

Three simulated testers (different heights, gait seeds and sensor-error draws) each walk three
50 m straight routes and one circle. Each trial goes through the whole pipeline
(``jaxmocap.pipeline.process``: VQF-class orientation, standing alignment, SHOE stance) and the
pelvis trajectory of every displacement method is compared with the simulator's truth:

- (a) ``paper``: Gong & Ding Eq. 12-15 as printed; ``paper_abs``: its charitable reading;
- (b) ``signed``: signed sagittal angles of the support leg;
- (c) ``fk``: 3-D chain anchored on the stance foot (the default).

Errors are reported as estimated (world frame, heading errors count) and after the rotation
about the start that best fits the truth (``rot``), as trajectory plots usually align them.

    python benchmarks/bench_displacement_sim.py [--quick] [--noise mpu6050]
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import dataclasses  # noqa: E402

import numpy as np  # noqa: E402

import jaxmocap  # noqa: E402
from jaxmocap._evaluate import trajectory_errors  # noqa: E402
from jaxmocap._skeleton import default_skeleton  # noqa: E402
from jaxmocap.orientation import VqfConfig  # noqa: E402
from jaxmocap.pipeline import ProcessConfig, process  # noqa: E402
from jaxmocap.sim import simulate_walk  # noqa: E402
from jaxmocap.sim._gait import GaitParams  # noqa: E402
from jaxmocap.sim._routes import circle, straight  # noqa: E402

OUT = Path(__file__).parent / "results"
PAPER = {
    "straight": "Table 2: RMSE 0.5-0.9 m over 50 m routes, 'accuracy' 0.5-0.9 %",
    "circle": "abstract: RMSE 1.3 m on circular routes",
}
TESTERS = [(1.62, 11, 116.0), (1.75, 22, 110.0), (1.88, 33, 104.0)]  # height m, seed, cadence


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true", help="one tester, 20 m, for a smoke run")
    ap.add_argument("--noise", default="mpu6050", choices=("ideal", "mpu6050", "noisy"))
    ap.add_argument("--rate-hz", type=float, default=100.0)
    args = ap.parse_args()
    length = 20.0 if args.quick else 50.0
    testers = TESTERS[:1] if args.quick else TESTERS
    routes = [("straight", i, straight(length)) for i in range(1 if args.quick else 3)]
    routes.append(("circle", 0, circle(5.0)))
    configs = {
        "9D": ProcessConfig(),
        "9D_standing_align": ProcessConfig(alignment="standing"),
        "6D": ProcessConfig(orientation=dataclasses.replace(VqfConfig(), use_mag=False)),
        "9D_ref_contact": ProcessConfig(stance="reference"),
    }
    rows = []
    for ti, (height, seed, cadence) in enumerate(testers):
        sk = default_skeleton(height)
        for kind, rep, route in routes:
            t0 = time.perf_counter()
            gp = GaitParams(seed=seed + rep, variability=0.02, cadence_steps_min=cadence)
            trial = simulate_walk(sk, gp, route, args.noise, args.rate_hz, seed + 100 * rep)
            t_sim = time.perf_counter() - t0
            ref = np.asarray(trial.reference["pelvis_m"])
            for cname, cfg in configs.items():
                t0 = time.perf_counter()
                res = process(trial, cfg)
                t_proc = time.perf_counter() - t0
                for method, est in res.displacements.items():
                    e = trajectory_errors(est, ref)
                    rows.append(
                        {
                            "tester": ti + 1,
                            "height_m": height,
                            "route": kind,
                            "rep": rep + 1,
                            "config": cname,
                            "method": method,
                            "sim_s": t_sim,
                            "process_s": t_proc,
                            **e,
                        }
                    )
                print(
                    f"tester {ti + 1} {kind} {rep + 1} {cname}: fk final "
                    f"{[r for r in rows if r['method'] == 'fk'][-1]['final_error_pct']:.2f} %",
                    flush=True,
                )
    summary = {}
    for kind in ("straight", "circle"):
        for cname in configs:
            for method in ("paper", "paper_abs", "signed", "fk"):
                sel = [
                    r
                    for r in rows
                    if r["route"] == kind and r["config"] == cname and r["method"] == method
                ]
                if not sel:
                    continue
                agg = {
                    k: float(np.mean([r[k] for r in sel]))
                    for k in (
                        "final_error_m",
                        "final_error_pct",
                        "rmse_m",
                        "final_error_rot_pct",
                        "rmse_rot_m",
                        "distance_error_pct",
                    )
                }
                agg["max_final_error_pct"] = float(np.max([r["final_error_pct"] for r in sel]))
                agg["max_final_error_rot_pct"] = float(
                    np.max([r["final_error_rot_pct"] for r in sel])
                )
                agg["n"] = len(sel)
                summary[f"{kind}/{cname}/{method}"] = agg
    meta = {
        "jaxmocap": jaxmocap.__version__,
        "jax": jax.__version__,
        "device": str(jax.devices()[0]),
        "machine": platform.machine(),
        "noise": args.noise,
        "rate_hz": args.rate_hz,
        "length_m": length,
        "paper": PAPER,
    }
    name = (
        "bench_displacement_sim"
        + ("_quick" if args.quick else "")
        + ("" if args.noise == "mpu6050" else f"_{args.noise}")
    )
    OUT.mkdir(exist_ok=True)
    (OUT / f"{name}.json").write_text(
        json.dumps({"meta": meta, "summary": summary, "rows": rows}, indent=1)
    )
    lines = [
        f"# Root displacement on simulated walks ({args.noise} sensors, {args.rate_hz:g} Hz)",
        "",
        f"{len(testers)} testers x {len([r for r in routes if r[0] == 'straight'])} straight "
        f"{length:g} m routes + 1 circle (r = 5 m) each. Paper: {PAPER['straight']}; "
        f"{PAPER['circle']}.",
        "",
        "Mean over trials; 'rot' = after the best rotation about the start.",
        "",
        "| route | config | method | final err (m) | final err (%) | max (%) | RMSE (m) | "
        "final rot (%) | RMSE rot (m) | path length err (%) |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for key, a in summary.items():
        kind, cname, method = key.split("/")
        lines.append(
            f"| {kind} | {cname} | {method} | {a['final_error_m']:.2f} | "
            f"{a['final_error_pct']:.2f} | {a['max_final_error_pct']:.2f} | {a['rmse_m']:.2f} | "
            f"{a['final_error_rot_pct']:.2f} | {a['rmse_rot_m']:.2f} | "
            f"{a['distance_error_pct']:+.2f} |"
        )
    (OUT / f"{name}.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
