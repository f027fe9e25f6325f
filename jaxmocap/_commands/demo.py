"""``jaxmocap demo``: simulate a 50 m straight walk and a circle, process them, print errors."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

PAPER = {"straight": "0.5-0.9 m RMSE over 50 m (Table 2)", "circle": "1.3 m RMSE (abstract)"}


def register(sub) -> None:
    p = sub.add_parser(
        "demo",
        help="simulate a straight walk and a circle, process them, print the errors",
        description=(
            "Simulates a 50 m straight walk and a walk once around a circle with the MuJoCo "
            "simulator (MPU6050-like sensor errors), calibrates the units from simulated "
            "calibration sessions (Ferraris poses and turns, magnetometer tumble; "
            "--calibration none skips it), runs the whole pipeline on each and prints "
            "trajectory errors of every displacement method beside the paper's numbers."
        ),
    )
    p.add_argument("--length-m", type=float, default=50.0)
    p.add_argument("--radius-m", type=float, default=5.0)
    p.add_argument("--noise", choices=("ideal", "mpu6050", "noisy"), default="mpu6050")
    p.add_argument("--rate-hz", type=float, default=100.0)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument(
        "--calibration",
        choices=("full", "none"),
        default="full",
        help="full: every unit calibrated from simulated sessions before the walk (records "
        "applied as a user applies them); none: raw units",
    )
    p.add_argument("--out", type=Path, default=Path("jaxmocap-demo"), help="output folder")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import numpy as np

    from .._evaluate import trajectory_errors
    from .._skeleton import default_skeleton
    from ..calibrate import apply_calibration
    from ..io import write_trial
    from ..pipeline import ProcessConfig, process, write_results
    from ..sim import simulate_calibration, simulate_walk
    from ..sim._gait import GaitParams
    from ..sim._routes import circle, straight

    args.out.mkdir(parents=True, exist_ok=True)
    sk = default_skeleton(1.75)
    routes = {"straight": straight(args.length_m), "circle": circle(args.radius_m)}
    report = {}
    records: dict[str, dict] = {}
    for name, route in routes.items():
        print(f"simulating {name} walk ...", flush=True)
        trial = simulate_walk(sk, GaitParams(), route, args.noise, args.rate_hz, args.seed)
        write_trial(trial, args.out / f"{name}.parquet")
        if args.calibration == "full" and args.noise != "ideal":
            # the same seed draws the same units (errors and mountings) for both walks
            mounts = json.dumps(trial.meta["sensor_to_segment"], sort_keys=True)
            if mounts not in records:
                print("  calibrating the units (simulated Ferraris sessions, tumble) ...")
                records[mounts], _ = simulate_calibration(
                    sk, trial.meta["sensor_to_segment"], args.noise, args.rate_hz, args.seed
                )
            trial = apply_calibration(trial, records[mounts])
        result = process(trial, ProcessConfig())
        ref = np.asarray(trial.reference["pelvis_m"])
        write_results(result, args.out / f"{name}_results.csv")
        rows = {m: trajectory_errors(v, ref) for m, v in result.displacements.items()}
        report[name] = rows
        print(f"\n{name}: {rows['fk']['distance_m']:.1f} m walked   (paper: {PAPER[name]})")
        print(f"  {'method':<10} {'final err':>10} {'% dist':>8} {'RMSE':>8} {'RMSE*':>8}")
        for m, r in rows.items():
            print(
                f"  {m:<10} {r['final_error_m']:>9.2f}m {r['final_error_pct']:>7.2f}% "
                f"{r['rmse_m']:>7.2f}m {r['rmse_rot_m']:>7.2f}m"
            )
    print("\n(* after the rotation about the start that best fits the reference)")
    (args.out / "demo_errors.json").write_text(json.dumps(report, indent=2))
    print(f"results in {args.out}/")
    return 0
