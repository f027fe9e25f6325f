"""Serial decoder throughput against what a 7-sensor unit at 1 kHz produces (7000 frames/s).

Run: ``.venv/bin/python benchmarks/bench_serial.py [--seconds 10] [--repeats 5]``.
Writes ``benchmarks/results/bench_serial.json`` and ``.md``.

Measured, on the same byte stream (7 sensors x 1 kHz, 9-axis frames, 30 B each):

- ``FrameParser.feed_batch`` (NumPy-vectorised scan/CRC/decode; arrays out) and
  ``FrameParser.feed`` (the same, plus one ``Frame`` tuple per sample), fed in chunks of 1 ms,
  10 ms, 100 ms of data and all at once, clean and with 1 % of frames corrupted;
- a plain pure-Python decoder in this file (``bytes.find`` for sync, table CRC per byte,
  ``struct.unpack``) as the baseline the vectorisation is judged against;
- ``CsvLineParser`` on the CSV rendering of the same samples;
- ``Recorder.ingest`` with the real journal (write + fsync per block of 64 and of 1000
  frames, the default) in a temp
  directory, and end-to-end through a pseudo-terminal (the writer as fast as the pty takes
  it; the reader runs the loop of ``record()``: read what is waiting, decode, journal);
- journal → trial conversion (``recover``: decode + align + Trial build).

There is no JIT compilation in this path (NumPy and Python only), so no compile time is
reported apart; every time is the minimum over repeats of a fresh parser on the same data.
"""

from __future__ import annotations

import argparse
import struct
import sys
import tempfile
import threading
import time
from pathlib import Path

import _harness as harness
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from jaxmocap.io.serial import (  # noqa: E402
    CsvLineParser,
    Emulator,
    FrameParser,
    PtyPort,
    Recorder,
    encode_csv_line,
    open_port,
    recover,
    synthetic_source,
)
from jaxmocap.io.serial._frame import _TABLE_LIST  # noqa: E402
from jaxmocap.io.serial._recorder import _read_chunk  # noqa: E402

TARGET_FPS = 7000.0


def naive_parse(data: bytes) -> list[tuple]:
    """A straightforward pure-Python decoder of the same frame (the baseline)."""
    out = []
    pos = 0
    n = len(data)
    table = _TABLE_LIST
    unpack = struct.Struct("<HIB9h").unpack_from
    while True:
        i = data.find(b"\xa5\x5a", pos)
        if i < 0 or i + 3 > n:
            break
        L = data[i + 2]
        if L != 25 or i + L + 5 > n:
            pos = i + 1
            continue
        crc = 0xFFFF
        for b in data[i + 2 : i + 3 + L]:
            crc = ((crc << 8) & 0xFFFF) ^ table[(crc >> 8) ^ b]
        if crc != data[i + 3 + L] | (data[i + 4 + L] << 8):
            pos = i + 1
            continue
        out.append(unpack(data, i + 3))
        pos = i + L + 5
    return out


def timeit(fn, repeats):
    t = harness.best_time(fn, repeats=repeats, warmup=0)
    return t.best_s, t.median_s


def feed_all(make, data, chunk):
    def run():
        p = make()
        n = 0
        for k in range(0, len(data), chunk):
            n += len(p.feed_batch(data[k : k + chunk]))
        return n

    return run


def feed_frames(make, data, chunk):
    def run():
        p = make()
        for k in range(0, len(data), chunk):
            p.feed(data[k : k + chunk])

    return run


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=10.0, help="seconds of 7 x 1 kHz data")
    harness.add_common_options(ap, repeats=5)
    args = ap.parse_args(argv)
    env = harness.environment(extra_modules=("serial", "pyarrow"))

    rate = 1000.0
    src = synthetic_source(rate, args.seconds, 7)
    emu = Emulator(src, rate)
    clean = emu.ticks(0, src.n_samples)
    n_frames = 7 * src.n_samples
    frame_bytes = len(clean) // n_frames
    bad = Emulator(src, rate, corrupt_prob=0.01, seed=1)
    dirty = bad.ticks(0, src.n_samples)
    assert len(FrameParser().feed_batch(clean)) == n_frames
    assert len(naive_parse(clean)) == n_frames

    rows = []

    def add(name, fn, frames, chunk_desc):
        best, med = timeit(fn, args.repeats)
        fps = frames / best
        rows.append(
            {
                "case": name,
                "chunk": chunk_desc,
                "frames": frames,
                "best_s": best,
                "median_s": med,
                "frames_per_s": fps,
                "x_realtime_7x1kHz": fps / TARGET_FPS,
            }
        )
        print(f"{name:42s} {chunk_desc:>9s}  {fps:12,.0f} frames/s  {fps / TARGET_FPS:7.1f}x")

    per_ms = int(7 * frame_bytes)  # one 1 kHz tick of 7 sensors
    chunks = {"1 ms": per_ms, "10 ms": 10 * per_ms, "100 ms": 100 * per_ms, "all": len(clean)}
    for desc, c in chunks.items():
        add("binary feed_batch (NumPy, arrays)", feed_all(FrameParser, clean, c), n_frames, desc)
    for desc in ("10 ms", "all"):
        add(
            "binary feed (list[Frame])",
            feed_frames(FrameParser, clean, chunks[desc]),
            n_frames,
            desc,
        )
    for desc in ("10 ms", "all"):
        c = chunks[desc]
        add(
            "binary feed_batch, 1% frames corrupted",
            feed_all(FrameParser, dirty, c),
            n_frames,
            desc,
        )
    add("naive pure-Python decoder (baseline)", lambda: naive_parse(clean), n_frames, "all")

    t_us = np.rint(np.arange(src.n_samples) * 1e6 / rate).astype(np.int64)
    csv = b"".join(
        encode_csv_line(t / 1000.0, s, src.acc[s, k], src.gyr[s, k], src.mag[s, k])
        for k, t in enumerate(t_us.tolist())
        for s in range(7)
    )
    c10 = len(csv) // (src.n_samples // 10)
    add("csv CsvLineParser.feed_batch", feed_all(CsvLineParser, csv, c10), n_frames, "10 ms")

    with tempfile.TemporaryDirectory() as d:
        k = [0]

        def ingest(flush_frames):
            def run():
                k[0] += 1
                rec = Recorder(
                    Path(d) / f"r{k[0]}.journal",
                    FrameParser(),
                    sampling_rate_hz=rate,
                    flush_every_frames=flush_frames,
                )
                rec.open()
                for i in range(0, len(clean), chunks["10 ms"]):
                    rec.ingest(clean[i : i + chunks["10 ms"]])
                rec.close()

            return run

        for ff in (64, 1000):
            add(f"Recorder.ingest + journal (fsync/{ff} fr)", ingest(ff), n_frames, "10 ms")
        jpath = Path(d) / "r1.journal"
        best, med = timeit(lambda: recover(jpath, sampling_rate_hz=rate), args.repeats)
        rows.append(
            {
                "case": "recover: journal -> Trial (decode+align)",
                "chunk": "all",
                "frames": n_frames,
                "best_s": best,
                "median_s": med,
                "frames_per_s": n_frames / best,
                "x_realtime_7x1kHz": n_frames / best / TARGET_FPS,
            }
        )
        print(f"recover: journal -> Trial {best:.3f} s for {n_frames} frames")

        # end-to-end through a pty: the writer as fast as the pty takes it, the reader the
        # same loop as record() (read what is waiting, decode, journal with fsync)
        with PtyPort() as pty:
            ser = open_port(pty.name, read_timeout_s=0.05)
            rec = Recorder(Path(d) / "e2e.journal", FrameParser(), sampling_rate_hz=rate).open()
            box = {}

            def reader():
                while rec.stats.frames < n_frames:
                    rec.ingest(_read_chunk(ser))
                box["t_end"] = time.perf_counter()

            th = threading.Thread(target=reader, daemon=True)
            th.start()
            t = time.perf_counter()
            for i in range(0, len(clean), 4096):
                pty.write(clean[i : i + 4096])
            th.join(120)
            t_io = box["t_end"] - t
            rec.close()
            ser.close()
        got = rec.stats.frames
        rows.append(
            {
                "case": "pty end-to-end: read+decode+journal (record loop)",
                "chunk": "as read",
                "frames": got,
                "best_s": t_io,
                "median_s": t_io,
                "frames_per_s": got / t_io,
                "x_realtime_7x1kHz": got / t_io / TARGET_FPS,
                "frames_lost": n_frames - got,
            }
        )
        print(f"pty end-to-end: {got}/{n_frames} frames in {t_io:.3f} s = {got / t_io:,.0f} fr/s")

    result = {
        "target_frames_per_s": TARGET_FPS,
        "stream": {
            "sensors": 7,
            "sampling_rate_hz": rate,
            "seconds": args.seconds,
            "frames": n_frames,
            "frame_bytes": frame_bytes,
        },
        "repeats": args.repeats,
        "rows": rows,
        "compile_s": None,
        "note": "no JIT in this path: NumPy/Python only; times are min over repeats",
    }
    lines = [
        "# bench_serial: decoder throughput vs a 7-sensor unit at 1 kHz (7000 frames/s)",
        "",
        f"{n_frames} frames ({args.seconds:g} s x 7 sensors x 1 kHz, {frame_bytes} B each); "
        f"min of {args.repeats} repeats. No JIT in this path.",
        "",
        "On a shared 2-core machine (load as given) timings move by up to about 2x between runs;",
        "what matters is the margin over 7000 frames/s. `1 ms` chunks are the worst case of a",
        "live reader (it reads what is waiting, so a slower loop gets larger chunks).",
        "",
        "| case | chunk | frames/s | x real time |",
        "|---|---|---:|---:|",
    ]
    for r in rows:
        lines.append(
            f"| {r['case']} | {r['chunk']} | {r['frames_per_s']:,.0f} | "
            f"{r['x_realtime_7x1kHz']:.1f} |"
        )
    harness.write_results(
        "bench_serial",
        markdown=lines,
        results=result,
        env=env,
        argv=argv,
        suffix=harness.results_suffix(args.suffix),
        out_dir=args.out_dir,
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
