"""``jaxmocap demo``: simulate a 50 m straight walk and a circle, process them, print errors."""

from __future__ import annotations

import argparse
import json
import shlex
from pathlib import Path

from .._progress import add_progress_option, progress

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
    p.add_argument("--sampling-rate-hz", "--rate-hz", type=float, default=100.0)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument(
        "--calibration",
        choices=("full", "none"),
        default="full",
        help="full: every unit calibrated from simulated sessions before the walk (records "
        "applied as a user applies them); none: raw units",
    )
    p.add_argument(
        "--walks",
        nargs="+",
        choices=tuple(PAPER),
        default=list(PAPER),
        help="which walks to simulate (default both)",
    )
    p.add_argument("--out", type=Path, default=Path("jaxmocap-demo"), help="output folder")
    p.add_argument(
        "--compare",
        action="store_true",
        help="simulate nothing: recompute every row from the tables that the commands in "
        "OUT/commands.sh wrote and compare them with OUT/demo_errors.json",
    )
    add_progress_option(p)
    p.set_defaults(func=run)


def _row_table(rows: dict[str, dict[str, float]]) -> list[str]:
    lines = [f"  {'method':<10} {'final err':>10} {'% dist':>8} {'RMSE':>8} {'RMSE*':>8}"]
    for m, r in rows.items():
        lines.append(
            f"  {m:<10} {r['final_error_m']:>9.2f}m {r['final_error_pct']:>7.2f}% "
            f"{r['rmse_m']:>7.2f}m {r['rmse_rot_m']:>7.2f}m"
        )
    return lines


def reproduce_commands(out: Path, walks, methods, calibration: list[Path]) -> list[list[str]]:
    """The ``jaxmocap process`` argument lists that redo each row of the demo from its files.

    One command per walk and displacement method: the trial file the demo wrote, the
    calibration records it fitted (``--calibration``, none for ``--calibration none``), the
    method (``--displacement``) and the table ``OUT/reproduce/<walk>_<method>.csv``.
    """
    cmds = []
    for walk in walks:
        for m in methods:
            cmd = ["jaxmocap", "process", str(out / f"{walk}.parquet")]
            if calibration:
                cmd += ["--calibration", *map(str, calibration)]
            cmd += ["--displacement", m, "--no-plots"]
            cmd += ["--out", str(out / "reproduce" / f"{walk}_{m}.csv")]
            cmds.append(cmd)
    return cmds


def reproduced_errors(out: Path) -> dict[str, dict[str, dict[str, float]]]:
    """Each row of ``OUT/demo_errors.json`` recomputed from the reproduced tables.

    The horizontal pelvis path ``pelvis_{x,y}_m`` of ``OUT/reproduce/<walk>_<method>.csv``
    against the trial's own reference ``ref_pelvis_{x,y}_m`` (metres), by the same
    :func:`jaxmocap._evaluate.trajectory_errors` the demo prints.
    """
    import numpy as np
    import pyarrow.csv as pacsv

    from .._evaluate import trajectory_errors
    from ..io import read_trial

    printed = json.loads((out / "demo_errors.json").read_text())
    again: dict[str, dict[str, dict[str, float]]] = {}
    for walk, rows in printed.items():
        ref = np.asarray(read_trial(out / f"{walk}.parquet").reference["pelvis_m"])
        again[walk] = {}
        for m in rows:
            table = pacsv.read_csv(out / "reproduce" / f"{walk}_{m}.csv")
            est = np.stack([table[f"pelvis_{a}_m"].to_numpy() for a in "xy"], axis=1)
            again[walk][m] = trajectory_errors(est, ref)
    return again


def compare(out: Path, tol_m: float = 1e-6) -> int:
    """Print the demo's rows and the reproduced ones; 0 when every number agrees to ``tol_m``
    (metres; per cent values to ``tol_m`` too), else 1."""
    printed = json.loads((out / "demo_errors.json").read_text())
    again = reproduced_errors(out)
    worst = 0.0
    for walk, rows in printed.items():
        print(f"\n{walk}: printed by the demo")
        print("\n".join(_row_table(rows)))
        print(f"{walk}: from {out}/reproduce/ (the commands in {out}/commands.sh)")
        print("\n".join(_row_table(again[walk])))
        for m, r in rows.items():
            for k, v in r.items():
                worst = max(worst, abs(v - again[walk][m][k]))
    print(f"\nlargest difference {worst:.3g} (tolerance {tol_m:g})")
    return 0 if worst <= tol_m else 1


def run(args: argparse.Namespace) -> int:
    import numpy as np

    from .._evaluate import trajectory_errors
    from .._skeleton import default_skeleton
    from ..calibrate import apply_calibration, write_record
    from ..displacement import DisplacementConfig
    from ..io import write_trial
    from ..pipeline import ProcessConfig, process, write_results
    from ..sim import GaitParams, simulate_calibration, simulate_walk
    from ..sim._routes import circle, straight

    if args.compare:
        return compare(args.out)
    args.out.mkdir(parents=True, exist_ok=True)
    sk = default_skeleton(1.75)
    routes = {"straight": straight(args.length_m), "circle": circle(args.radius_m)}
    routes = {k: v for k, v in routes.items() if k in args.walks}
    report = {}
    records: dict[str, dict] = {}
    record_files: list[Path] = []
    calibrating = args.calibration == "full" and args.noise != "ideal"
    # stages: simulate, process, write per walk; calibrate once
    bar = progress(3 * len(routes) + calibrating, "demo", enabled=not args.no_progress)
    for name, route in routes.items():
        bar.write(f"simulating {name} walk ...")
        bar.stage(f"simulating the {name} walk")
        trial = simulate_walk(sk, GaitParams(), route, args.noise, args.sampling_rate_hz, args.seed)
        write_trial(trial, args.out / f"{name}.parquet")
        bar.update()
        if calibrating:
            # the same seed draws the same units (errors and mountings) for both walks
            mounts = json.dumps(trial.meta["sensor_to_segment"], sort_keys=True)
            if mounts not in records:
                bar.write("  calibrating the units (simulated Ferraris sessions, tumble) ...")
                bar.stage("calibrating the units")
                records[mounts], _ = simulate_calibration(
                    sk,
                    trial.meta["sensor_to_segment"],
                    args.noise,
                    args.sampling_rate_hz,
                    args.seed,
                )
                if record_files:  # another seed's units would need their own records
                    raise ValueError("demo: the walks' units differ; one record set expected")
                # the records as a lab keeps them (id = placement, which the trial's sidecar
                # matches), so that `jaxmocap process --calibration` applies the same fit
                for placement, rec in records[mounts].items():
                    path = args.out / "calibration" / f"{placement}.toml"
                    record_files.append(write_record(path, rec))
                bar.update()
            trial = apply_calibration(trial, records[mounts])
        bar.stage(f"processing the {name} walk")
        every = ProcessConfig(displacement=DisplacementConfig(all_methods=True))
        result = process(trial, every)  # every displacement method, to compare
        bar.update()
        ref = np.asarray(trial.reference["pelvis_m"])
        bar.stage(f"writing the {name} results")
        write_results(result, args.out / f"{name}_results.csv")
        bar.update()
        rows = {m: trajectory_errors(v, ref) for m, v in result.displacements.items()}
        report[name] = rows
        bar.write(f"\n{name}: {rows['fk']['distance_m']:.1f} m walked   (paper: {PAPER[name]})")
        bar.write("\n".join(_row_table(rows)))
    bar.close()
    print("\n(* after the rotation about the start that best fits the reference)")
    (args.out / "demo_errors.json").write_text(json.dumps(report, indent=2))
    methods = list(next(iter(report.values()))) if report else []
    cmds = reproduce_commands(args.out, list(routes), methods, record_files)
    lines = [shlex.join(c) for c in cmds] + [
        shlex.join(["jaxmocap", "demo", "--compare", "--out", str(args.out)])
    ]
    script = args.out / "commands.sh"
    script.write_text(
        "#!/bin/sh\n# every row the demo printed, from the files it wrote\nset -e\n"
        + "\n".join(lines)
        + "\n"
    )
    script.chmod(0o755)
    (args.out / "REPRODUCE.md").write_text(
        _REPRODUCE.format(
            out=args.out,
            n=len(cmds),
            commands="\n".join(lines),
            calibration="the calibration records it fitted (`calibration/*.toml`), "
            if record_files
            else "",
        )
    )
    print(f"\nto reproduce every row from these files ({script}):")
    print("\n".join(lines))
    print(f"results in {args.out}/")
    return 0


_REPRODUCE = """# Reproducing the demo

The demo wrote the simulated trials (`*.parquet` + sidecar), {calibration}and the errors it
printed (`demo_errors.json`). Each row it printed is one displacement method on one walk;
these {n} commands redo them from those files with `jaxmocap process`, and the last one
recomputes every row from the tables they wrote and compares it with `demo_errors.json`
(`sh {out}/commands.sh` runs them all):

```sh
{commands}
```

Rows agree to rounding (the command pads each trial to a length bucket; results equal the
unpadded ones to about 1e-9 m).
"""
