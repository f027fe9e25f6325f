"""``jaxmocap emulate``: play a trial (or a synthetic signal) out as a serial device on a pty."""

from __future__ import annotations

import argparse
import sys


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "emulate",
        help="play a trial out as a serial IMU unit on a pseudo-terminal",
        description=(
            "Opens a pseudo-terminal, prints its name (the port to record from) on stdout and "
            "streams the trial's samples as jaxmocap binary frames (or CSV lines) in real "
            "time. --synthetic needs no file (still 2 s, then turning). When done it waits "
            "until the reader has taken everything, then closes the port (like an unplug)."
        ),
    )
    p.add_argument("trial", nargs="?", help="jaxmocap-trial/1 file to play")
    p.add_argument("--synthetic", action="store_true", help="play a synthetic still+turn signal")
    p.add_argument("--sensors", type=int, default=7, help="synthetic: number of sensors")
    p.add_argument("--duration-s", type=float, default=None, help="stop after this long")
    p.add_argument(
        "--sampling-rate-hz", "--rate-hz", type=float, default=None, help="samples/s per sensor"
    )
    p.add_argument("--loop", action="store_true", help="restart at the end (until Ctrl-C)")
    p.add_argument("--corrupt-prob", type=float, default=0.0, help="per-frame corruption")
    p.add_argument("--mode", choices=("binary", "csv"), default="binary")
    p.add_argument("--ranges", action="append", default=None, help="as for record")
    p.add_argument("--stagger", type=float, default=0.0, help="period fraction over sensors")
    p.add_argument("--t0-us", type=int, default=0, help="first device timestamp (µs)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--wait-s", type=float, default=0.0, help="wait before streaming")
    p.add_argument("--port-file", default=None, help="also write the port name to this file")
    p.add_argument(
        "--max-lag-s",
        type=float,
        default=0.25,
        help="when this far behind real time, skip the ticks due (a device cannot send the "
        "past; default 0.25); a large value never skips",
    )
    p.set_defaults(func=_run)


def _run(args: argparse.Namespace) -> int:
    import time

    from jaxmocap.io.serial import Emulator, PtyPort, parse_ranges, synthetic_source, trial_source

    if args.synthetic == bool(args.trial):
        raise ValueError("give a TRIAL file or --synthetic (one of them)")
    ranges, per = parse_ranges(args.ranges)
    if per:
        raise ValueError("emulate: per-sensor --ranges are not supported; give one default")
    if args.synthetic:
        rate = args.sampling_rate_hz or 100.0
        dur = args.duration_s if args.duration_s is not None else 10.0
        source = synthetic_source(rate, dur if not args.loop else max(dur, 10.0), args.sensors)
    else:
        from jaxmocap.io import read_trial

        trial = read_trial(args.trial)
        rate = args.sampling_rate_hz or trial.sampling_rate_hz
        source = trial_source(trial)
    emu = Emulator(
        source,
        rate,
        mode=args.mode,
        ranges=ranges,
        loop=args.loop,
        corrupt_prob=args.corrupt_prob,
        t0_us=args.t0_us,
        stagger=args.stagger,
        seed=args.seed,
    )
    if emu.clipped:
        print(
            f"jaxmocap emulate: {emu.clipped} samples exceed the --ranges and are clipped",
            file=sys.stderr,
        )
    import signal
    import threading

    if threading.current_thread() is threading.main_thread():

        def _term(signum, frame):
            raise KeyboardInterrupt

        signal.signal(signal.SIGTERM, _term)  # stop cleanly on kill, as on Ctrl-C
    with PtyPort(drop_when_full=True) as port:  # a device drops what it cannot send
        print(port.name, flush=True)
        if args.port_file:
            from pathlib import Path

            tmp = Path(args.port_file + ".tmp")
            tmp.write_text(port.name + "\n")
            tmp.replace(args.port_file)  # appears complete or not at all
        if args.wait_s:
            time.sleep(args.wait_s)
        try:
            ticks = emu.run(port.write, duration_s=args.duration_s, max_lag_s=args.max_lag_s)
            port.drain(timeout_s=10.0, settle_s=0.25)
        except KeyboardInterrupt:
            ticks = -1
        span = f"in {ticks} ticks" if ticks >= 0 else "until stopped"
        print(
            f"jaxmocap emulate: sent {emu.frames_sent} frames ({emu.frames_corrupted} corrupted)"
            f" at {rate:g} Hz {span}; {emu.ticks_skipped} ticks skipped behind real time, "
            f"{port.bytes_dropped} bytes dropped while the port was not read",
            file=sys.stderr,
        )
    return 0
