"""``jaxmocap simulate``: a generated walk played back through the MuJoCo IMU simulator."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from .._progress import add_progress_option, progress


def register(sub) -> None:
    p = sub.add_parser(
        "simulate",
        help="simulate the 7 IMUs of a walk (MuJoCo) and write a jaxmocap-trial/1 file",
        description=(
            "Generates a walk of a default-proportioned subject along a straight line or a "
            "circle, plays it back in a MuJoCo model of the lower body with one IMU per "
            "segment, applies a sensor error model and writes the trial (sensor columns, "
            "reference orientations, pelvis path, contacts and joint angles) plus its JSON "
            "sidecar."
        ),
    )
    p.add_argument("--route", choices=("straight", "circle"), default="straight")
    p.add_argument(
        "--length-m",
        type=float,
        default=None,
        help="route length (straight: default 50 m; circle: default one full turn)",
    )
    p.add_argument("--radius-m", type=float, default=5.0, help="circle radius (m)")
    p.add_argument("--height-m", type=float, default=1.75, help="subject height (m)")
    p.add_argument("--noise", choices=("ideal", "mpu6050", "noisy"), default="mpu6050")
    p.add_argument(
        "--sampling-rate-hz", "--rate-hz", type=float, default=100.0, help="output sampling rate"
    )
    p.add_argument("--oversample", type=int, default=4, help="internal rate / output rate")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--engine", choices=("mujoco", "mjx"), default="mujoco")
    p.add_argument("--out", type=Path, default=Path("walk.parquet"), help=".parquet or .csv")
    add_progress_option(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from .._skeleton import default_skeleton
    from ..io import write_trial
    from ..sim import generate_walk, simulate_motion
    from ..sim._routes import circle, straight
    from ..sim._simulate import _route_meta

    if args.route == "straight":
        route = straight(50.0 if args.length_m is None else args.length_m)
    elif args.length_m is None:
        route = circle(args.radius_m)
    else:
        route = circle(args.radius_m, None, length_m=args.length_m)
    if int(args.oversample) < 1:
        raise ValueError(f"--oversample must be a positive integer, got {args.oversample}")
    sk = default_skeleton(args.height_m)
    # jaxmocap.sim.simulate_walk's two steps, one bar stage each (the same calls, same result)
    with progress(3, "simulate", enabled=not args.no_progress) as bar:
        bar.stage("gait generator")
        motion = generate_walk(sk, None, route, float(args.sampling_rate_hz) * int(args.oversample))
        bar.update()
        bar.stage(f"{args.engine} playback, sensor model")
        trial = simulate_motion(
            sk,
            motion,
            args.noise,
            args.sampling_rate_hz,
            args.seed,
            backend=args.engine,
            subject={"id": "sim-0", "height_m": float(args.height_m)},
            route=_route_meta(motion, route),
        )
        bar.update()
        bar.stage("writing the trial")
        path = write_trial(trial, args.out)
        bar.update()
    summary = {
        "out": str(path),
        "samples": trial.n_samples,
        "duration_s": float(trial.time_s[-1] - trial.time_s[0]),
        "sampling_rate_hz": args.sampling_rate_hz,
        "route": trial.meta.get("route"),
        "noise": args.noise,
    }
    print(json.dumps(summary))
    return 0
