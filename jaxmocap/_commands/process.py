"""``jaxmocap process TRIAL``: the whole chain on one trial file, results written beside it."""

from __future__ import annotations

import argparse
import json
from pathlib import Path


def register(sub) -> None:
    from ..pipeline import DISPLACEMENT_METHODS

    p = sub.add_parser(
        "process",
        help="orientations, joint angles, stance, trajectory of one trial file",
        description=(
            "Run load -> calibrate -> orient -> align -> kinematics -> gait -> displacement on a "
            "jaxmocap-trial/1 file (CSV or Parquet with its JSON sidecar) and write the results "
            "table, a JSON summary and PNG plots."
        ),
    )
    p.add_argument("trial", type=Path, help="trial file (.csv/.parquet, sidecar .json beside it)")
    p.add_argument(
        "--out", type=Path, default=None, help="results table (default TRIAL_results.csv)"
    )
    p.add_argument("--stance", choices=("shoe", "paper", "reference"), default="shoe")
    p.add_argument("--displacement", choices=DISPLACEMENT_METHODS, default="fk")
    p.add_argument(
        "--alignment", choices=("functional", "standing", "sidecar", "none"), default="functional"
    )
    p.add_argument("--standing-s", type=float, default=1.0, help="still standing at the start (s)")
    p.add_argument(
        "--no-mag", action="store_true", help="6-axis orientation (ignore magnetometers)"
    )
    p.add_argument("--calibration", type=Path, nargs="*", default=(), help="sensor TOML records")
    p.add_argument("--no-plots", action="store_true")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import dataclasses

    from ..io import read_trial_with_report
    from ..orientation import VqfConfig
    from ..pipeline import ProcessConfig, process, write_results

    trial, report = read_trial_with_report(args.trial)
    for issue in getattr(report, "issues", ()):
        print(f"warning: {issue}")
    if args.calibration:
        from ..calibrate import apply_calibration, read_record

        records = {}
        for path in args.calibration:
            rec = read_record(path)
            records[rec.sensor_id if hasattr(rec, "sensor_id") else path.stem] = rec
        trial = apply_calibration(trial, records)
    ocfg = VqfConfig()
    if args.no_mag:
        ocfg = dataclasses.replace(ocfg, use_mag=False)
    cfg = ProcessConfig(
        orientation=ocfg,
        stance=args.stance,
        displacement=args.displacement,
        alignment=args.alignment,
        standing_s=args.standing_s,
    )
    result = process(trial, cfg)
    out = args.out or args.trial.with_name(args.trial.stem + "_results.csv")
    paths = write_results(result, out, plots=not args.no_plots)
    print(
        json.dumps({"written": {k: str(v) for k, v in paths.items()}, **result.summary}, indent=2)
    )
    return 0
