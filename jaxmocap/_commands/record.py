"""``jaxmocap record``: record a serial IMU unit into a trial file, crash-safely."""

from __future__ import annotations

import argparse
import json
import sys


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "record",
        help="record a serial IMU unit into a jaxmocap-trial/1 file",
        description=(
            "Read jaxmocap binary frames (or CSV lines) from a serial port, journal them to "
            "<out>.journal in fsync'ed blocks, and convert to a trial file when stopped "
            "(Ctrl-C, --duration-s, --max-frames, or the device disconnecting). An orphaned "
            "journal from a crashed session is recovered first. A status line goes to stderr; "
            "a JSON summary to stdout."
        ),
    )
    p.add_argument("--port", help="device (/dev/ttyUSB0), pyserial URL (loop://), or 'auto'")
    p.add_argument("--out", help="trial file to write (.parquet, .csv or .csv.gz)")
    p.add_argument("--baud", type=int, default=921600, help="baud rate (default 921600)")
    p.add_argument("--mode", choices=("binary", "csv"), default="binary")
    p.add_argument(
        "--sampling-rate-hz", "--rate-hz", type=float, default=None, help="nominal rate per sensor"
    )
    p.add_argument(
        "--ranges",
        action="append",
        default=None,
        metavar="[ID:]acc=G,gyr=DPS,mag=GA",
        help="full-scale ranges (binary mode), default acc=16,gyr=2000,mag=1.3; repeatable, "
        "an ID: prefix sets one sensor",
    )
    p.add_argument(
        "--units",
        default=None,
        metavar="acc=m/s2|g,gyr=rad/s|dps,mag=uT|nT|gauss|mG",
        help="CSV-mode column units (default acc=m/s2,gyr=rad/s,mag=uT)",
    )
    p.add_argument(
        "--placements",
        default=None,
        help="comma-separated placement per sensor id (default pelvis,thigh_l,...,foot_r)",
    )
    p.add_argument("--duration-s", type=float, default=None)
    p.add_argument("--max-frames", type=int, default=None)
    p.add_argument(
        "--flush-frames", type=int, default=1000, help="flush after this many frames (default 1000)"
    )
    p.add_argument(
        "--flush-interval-s", type=float, default=0.2, help="or after this long (default 0.2)"
    )
    p.add_argument("--keep-journal", action="store_true", help="keep the journal afterwards")
    p.add_argument("--overwrite", action="store_true", help="replace an existing --out")
    p.add_argument("--quiet", action="store_true", help="no status line")
    p.add_argument("--list-ports", action="store_true", help="list serial ports and exit")
    p.set_defaults(func=_run)


def _status_writer(stream):
    tty = stream.isatty()

    def write(line: str) -> None:
        if tty:
            stream.write("\r\x1b[2K" + line)
        else:
            stream.write(line + "\n")
        stream.flush()

    return write


def _run(args: argparse.Namespace) -> int:
    from jaxmocap._conventions import PLACEMENTS
    from jaxmocap.io.serial import CsvUnits, find_ports, parse_ranges, record

    if args.list_ports:
        for name in find_ports():
            print(name)
        return 0
    if not args.port or not args.out:
        raise ValueError("--port and --out are required (or --list-ports)")
    if args.mode == "csv" and args.ranges:
        raise ValueError("--ranges applies to --mode binary (raw counts); CSV lines use --units")
    if args.mode == "binary" and args.units:
        raise ValueError("--units applies to --mode csv; binary frames use --ranges")
    ranges, per = parse_ranges(args.ranges)
    placements = (
        tuple(p.strip() for p in args.placements.split(",")) if args.placements else PLACEMENTS
    )
    status = None if args.quiet else _status_writer(sys.stderr)
    res = record(
        args.port,
        args.out,
        mode=args.mode,
        baud=args.baud,
        sampling_rate_hz=args.sampling_rate_hz,
        ranges=ranges,
        sensor_ranges=per,
        units=CsvUnits.parse(args.units),
        placements=placements,
        duration_s=args.duration_s,
        max_frames=args.max_frames,
        flush_every_frames=args.flush_frames,
        flush_interval_s=args.flush_interval_s,
        status=status,
        keep_journal=args.keep_journal,
        overwrite=args.overwrite,
    )
    if status is not None and sys.stderr.isatty():
        sys.stderr.write("\n")
    st = res.stats
    summary = {
        "out": None if res.path is None else str(res.path),
        "reason": res.reason,
        "samples": None if res.trial is None else res.trial.n_samples,
        "sensors": [] if res.trial is None else list(res.trial.placements),
        "frames": st.frames,
        "dropped": st.dropped,
        "duplicates": st.duplicates,
        "crc_errors": st.crc_errors,
        "bad_lines": st.bad_lines,
        "recovered": [str(p) for p in res.recovered],
    }
    if res.trial is not None:
        serial_meta = res.trial.meta.get("serial", {})
        summary["missing"] = serial_meta.get("missing")
        summary["collisions"] = serial_meta.get("collisions")
        summary["warnings"] = serial_meta.get("warnings")
        summary["sampling_rate_hz"] = res.trial.meta.get("sampling_rate_hz")
    print(json.dumps(summary))
    return 0 if res.path is not None else 1
