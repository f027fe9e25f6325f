"""Throughput of jaxmocap's orientation filters, single sequence and cohort, beside vqf.

For each filter: one sequence (``run``, ``(T, 4)`` output) and a cohort of ``B`` sequences
(``run_batched``, batch inside the scan carry, and ``jax.vmap(run)``), both returning only the
final output (``outputs="last"``); for the VQF-class filters also ``run_batched`` returning
every orientation ``(T, B, 4)`` (what ``vqf.VQF.updateBatch`` returns: the like-for-like row)
and every output (``outputs="all"``), and the best config with other block lengths
(``--extra-block-s``).
For the VQF-class filter also ``run_batched`` with the cohort sharded over the host's CPU
devices (``--host-devices``, default 2 here: ``XLA_FLAGS=--xla_force_host_platform_device_count``
is set before jax is imported; one device per core). Compile time (first call minus steady
time) is reported apart from the steady state (min of repeats, ``block_until_ready``), with the
process CPU time of the fastest repeat. Peers on the same data in the same process: ``vqf.VQF``'s
``updateBatch`` (C++, float64, one sequence at a time, the way it is used for a cohort), the
same split over a pool of ``--host-devices`` forked processes (its Python binding holds the
GIL: two threads measured 1.16x, so processes), and ``vqf.offlineVQF``.

Ratios reported (ours / vqf.VQF.updateBatch): one JAX device against one vqf process (by wall
time and by CPU time: XLA may run independent kernels of a step on a second thread), and the
sharded run against the process pool (both cores each side).

Device-agnostic: runs on whatever JAX device is default (CPU here; on a GPU machine the same
command uses the GPU, and the sharded run uses the GPUs if there are several; the vqf peers
always run on the host CPU).

Run: ``.venv/bin/python benchmarks/bench_filter_speed.py`` (defaults: B=1000, T=6000, float32)
or e.g. ``python benchmarks/bench_filter_speed.py --batch 10000 --steps 6000 --tag h100
--peer-batch 1000``. Writes ``benchmarks/results/bench_filter_speed[_<tag>].json`` and ``.md``.
"""

from __future__ import annotations

import argparse
import dataclasses
import multiprocessing
import os
import time

import _harness as harness
import numpy as np


def synthetic(batch, steps, rate, seed=0):
    """Smooth random rotations with noise: (T, B, 3) acc, gyr, mag (float64)."""
    rng = np.random.default_rng(seed)
    t = np.arange(steps) / rate
    freq = rng.uniform(0.1, 1.5, (1, batch, 3))
    phase = rng.uniform(0, 2 * np.pi, (1, batch, 3))
    gyr = 1.5 * np.sin(2 * np.pi * freq * t[:, None, None] + phase)
    # attitude by integrating the rate (first-order is enough for benchmark data)
    from scipy.spatial.transform import Rotation

    acc = np.empty((steps, batch, 3))
    mag = np.empty((steps, batch, 3))
    r = Rotation.identity(batch)
    g = np.array([0.0, 0.0, 9.81])
    m = np.array([0.0, 20.0, -40.0])
    for k in range(steps):
        r = r * Rotation.from_rotvec(gyr[k] / rate)
        acc[k] = r.inv().apply(g)
        mag[k] = r.inv().apply(m)
    acc += 0.05 * rng.standard_normal(acc.shape)
    gyr = gyr + 0.01 + 0.005 * rng.standard_normal(gyr.shape)
    mag += 0.5 * rng.standard_normal(mag.shape)
    return acc, gyr, mag


CPU_S = {}  # process CPU time of the fastest repeat, by the last timed() call


def timed(fn, repeats):
    """(compile s, steady wall s); the least CPU time (all threads, ``time.process_time``) of
    the repeats goes to ``CPU_S["last"]`` (the machine is shared: wall time includes waiting
    for a core, CPU time does not)."""
    t = harness.best_time(fn, repeats=repeats, warmup=1)
    CPU_S["last"] = t.best_cpu_s
    return t.compile_s, t.best_s


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--batch", type=int, default=1000)
    ap.add_argument("--steps", type=int, default=6000)
    harness.add_rate_option(ap, 100.0)
    ap.add_argument("--dtype", choices=["float32", "float64"], default="float32")
    ap.add_argument(
        "--peer-batch",
        type=int,
        default=None,
        help="sequences given to the vqf peers (default: all; their rate is per sample)",
    )
    ap.add_argument("--peer-repeats", type=int, default=2, help="repeats of the vqf peers")
    ap.add_argument("--tag", default="", help="old spelling of --suffix _<tag> (e.g. --tag h100)")
    ap.add_argument(
        "--host-devices",
        type=int,
        default=min(os.cpu_count() or 1, 2),
        help="CPU devices for the sharded run (and processes for the vqf pool)",
    )
    ap.add_argument("--only-vqf", action="store_true", help="skip Madgwick and Mahony")
    ap.add_argument("--no-sharded", action="store_true", help="skip the sharded cohort runs")
    ap.add_argument(
        "--block-s",
        type=float,
        default=0.04,
        help="correction block of the best causal config, s (correction_every = round(rate·s))",
    )
    ap.add_argument(
        "--extra-block-s",
        default="0.05,0.06",
        help="other correction blocks of the best config to time (run_batched only; '' = none)",
    )
    harness.add_common_options(ap, repeats=3)
    args = ap.parse_args(argv)
    suffix = args.suffix if args.suffix is not None else (f"_{args.tag}" if args.tag else None)
    B, T, dt = args.batch, args.steps, 1.0 / args.sampling_rate_hz
    acc64, gyr64, mag64 = synthetic(B, T, args.sampling_rate_hz)
    try:
        import vqf
    except ImportError:  # e.g. a GPU machine without the peer installed: ours only
        vqf = None
        print("vqf not installed: peers skipped", flush=True)

    nb = B if args.peer_batch is None else min(args.peer_batch, B)
    peer_in = [
        tuple(np.ascontiguousarray(x[:, b]) for x in (gyr64, acc64, mag64)) for b in range(nb)
    ]

    def vqf_online():
        for g, a, m in peer_in:
            vqf.VQF(dt).updateBatch(g, a, m)

    n_proc = args.host_devices
    pool = None
    if vqf is not None and n_proc > 1 and "fork" in multiprocessing.get_all_start_methods():
        # forked before jax starts its threads; the workers inherit peer_in (no pickling)
        _PEER["data"], _PEER["dt"] = peer_in, dt
        pool = multiprocessing.get_context("fork").Pool(n_proc)
        pool.map(_peer_chunk, [(k, n_proc) for k in range(n_proc)])  # start the workers

    if args.host_devices > 1:  # must precede the first import of jax
        os.environ["XLA_FLAGS"] = (
            os.environ.get("XLA_FLAGS", "")
            + f" --xla_force_host_platform_device_count={args.host_devices}"
        )
    import jax

    if args.dtype == "float64":
        jax.config.update("jax_enable_x64", True)
    import jax.numpy as jnp

    from jaxmocap import orientation as ori

    env = harness.environment(extra_modules=("scipy", "vqf"))

    print(f"device {jax.devices()[0]}, B={B}, T={T}, {args.dtype}", flush=True)
    dtype = np.dtype(args.dtype)
    acc, gyr, mag = (jnp.asarray(x.astype(dtype)) for x in (acc64, gyr64, mag64))
    acc_b, gyr_b, mag_b = (jnp.swapaxes(x, 0, 1) for x in (acc, gyr, mag))  # (B, T, 3) for vmap
    results = []

    def record(name, mode, n_samples, compile_s, steady_s, note="", cpu_s=None):
        sps = n_samples / steady_s
        cpu_s = CPU_S.pop("last") if cpu_s is None else cpu_s
        results.append(
            dict(
                filter=name,
                mode=mode,
                samples=n_samples,
                compile_s=compile_s,
                steady_s=steady_s,
                cpu_s=cpu_s,
                samples_per_s=sps,
                samples_per_cpu_s=n_samples / cpu_s,
                note=note,
            )
        )
        print(
            f"{name:10s} {mode:28s} compile {compile_s:6.2f} s  steady {steady_s:8.4f} s  "
            f"cpu {cpu_s:8.4f} s  {sps / 1e6:8.2f} M samples/s  "
            f"{n_samples / cpu_s / 1e6:8.2f} M samples/cpu-s",
            flush=True,
        )

    k_blk = max(1, round(args.sampling_rate_hz * args.block_s))
    configs = {
        "madgwick": ori.MadgwickConfig(beta=0.1),
        "mahony": ori.MahonyConfig(),
        "vqf": ori.VqfConfig(),
        # the best causal filter on BROAD (bench_broad.md): the library's "vqf_tuned" preset
        # (tau_mag = 25 s, corrections per block) with this rate's block
        "vqf_best": dataclasses.replace(
            ori.orientation_preset("vqf_tuned"), correction_every=k_blk
        ),
    }
    if args.only_vqf:
        configs = {k: v for k, v in configs.items() if k.startswith("vqf")}
    extra = set()  # other block lengths of vqf_best: the cohort rows only
    for b_s in [float(x) for x in args.extra_block_s.split(",") if x.strip()]:
        k = max(1, round(args.sampling_rate_hz * b_s))
        if k != k_blk:
            extra.add(f"vqf_best_K{k}")
            configs[f"vqf_best_K{k}"] = dataclasses.replace(configs["vqf_best"], correction_every=k)
    for name, cfg in configs.items():
        if name in extra:
            rows = (
                (f"run_batched B={B} (carry)", "last"),
                (f"run_batched B={B}, (T,B,4) out", "q"),
            )
            for mode, out in rows:
                c, s = timed(
                    lambda cfg=cfg, out=out: ori.run_batched(cfg, acc, gyr, mag, dt, outputs=out),
                    args.repeats,
                )
                record(name, mode, B * T, c, s)
            continue
        c, s = timed(
            lambda cfg=cfg: ori.run(cfg, acc[:, 0], gyr[:, 0], mag[:, 0], dt), args.repeats
        )
        record(name, "single sequence, (T,4) out", T, c, s)
        c, s = timed(
            lambda cfg=cfg: ori.run_batched(cfg, acc, gyr, mag, dt, outputs="last").q_world_sensor,
            args.repeats,
        )
        record(name, f"run_batched B={B} (carry)", B * T, c, s)
        if name.startswith("vqf"):
            c, s = timed(lambda cfg=cfg: ori.run_batched(cfg, acc, gyr, mag, dt), args.repeats)
            record(name, f"run_batched B={B}, (T,B,4) out", B * T, c, s)
            c, s = timed(
                lambda cfg=cfg: ori.run_batched(cfg, acc, gyr, mag, dt, outputs="all"),
                args.repeats,
            )
            record(name, f"run_batched B={B}, all outputs (T,B,...)", B * T, c, s)
        vm = jax.jit(
            jax.vmap(
                lambda a, g, m, cfg=cfg: ori.run(cfg, a, g, m, dt, outputs="last").q_world_sensor
            )
        )
        c, s = timed(lambda vm=vm: vm(acc_b, gyr_b, mag_b), args.repeats)
        record(name, f"jit(vmap(run)) B={B}", B * T, c, s)

    # the VQF cohort sharded over the devices (the host's CPU devices here, the GPUs there)
    devices = jax.devices()
    n_dev = len(devices)
    if n_dev > 1 and B % n_dev == 0 and not args.no_sharded:
        from jax.sharding import Mesh, NamedSharding, PartitionSpec

        sh = NamedSharding(Mesh(np.array(devices), ("b",)), PartitionSpec(None, "b", None))
        acc_s, gyr_s, mag_s = (jax.device_put(x, sh) for x in (acc, gyr, mag))
        for name in [k for k in configs if k.startswith("vqf") and k not in extra]:
            cfg = configs[name]
            c, s = timed(
                lambda cfg=cfg: (
                    ori.run_batched(cfg, acc_s, gyr_s, mag_s, dt, outputs="last").q_world_sensor
                ),
                args.repeats,
            )
            record(name, f"run_batched B={B} sharded over {n_dev} devices", B * T, c, s)
            # every orientation, like the process pool's updateBatch (both cores each side)
            c, s = timed(
                lambda cfg=cfg: ori.run_batched(cfg, acc_s, gyr_s, mag_s, dt, outputs="q"),
                args.repeats,
            )
            record(
                name, f"run_batched B={B} sharded over {n_dev} devices, (T,B,4) out", B * T, c, s
            )

    def vqf_online_pool():
        assert pool is not None
        return sum(pool.map(_peer_chunk, [(k, n_proc) for k in range(n_proc)]))

    def vqf_offline():
        for g, a, m in peer_in:
            vqf.offlineVQF(g, a, m, dt)

    peers = [
        ("vqf.VQF.updateBatch", vqf_online, f"loop over {nb} sequences (C++, float64)"),
        ("vqf.offlineVQF", vqf_offline, f"loop over {nb} sequences (C++, float64)"),
    ]
    if pool is not None:
        peers.insert(
            1,
            (
                "vqf.VQF.updateBatch",
                vqf_online_pool,
                f"{n_proc} processes over {nb} sequences (C++, float64)",
            ),
        )
    for name, fn, mode in peers:
        if vqf is None:
            break
        ts = []
        for _ in range(args.peer_repeats):
            t0, c0 = time.perf_counter(), time.process_time()
            worker_cpu = fn() or 0.0  # the pool reports its workers' CPU seconds
            ts.append((time.perf_counter() - t0, time.process_time() - c0 + worker_cpu))
        s, cpu = min(ts)
        record(name, mode, nb * T, 0.0, s, cpu_s=cpu)
    if pool is not None:
        pool.close()
        pool.join()

    def find(filt, mode_part):
        return next((r for r in results if r["filter"] == filt and mode_part in r["mode"]), None)

    peer_1 = find("vqf.VQF.updateBatch", "loop over")
    peer_n = find("vqf.VQF.updateBatch", "processes over")

    def ratio(a, b, key):
        return None if a is None or b is None else a[key] / b[key]

    ratios = {}
    for name in [k for k in configs if k.startswith("vqf")]:
        ours_1 = find(name, f"run_batched B={B} (carry)")
        ours_q = find(name, f"run_batched B={B}, (T,B,4) out")
        ours_n = find(name, "sharded over")
        ours_nq = find(name, "devices, (T,B,4) out")
        ratios[name] = {
            "one_device_over_one_process_wall": ratio(ours_1, peer_1, "samples_per_s"),
            "one_device_over_one_process_cpu": ratio(ours_1, peer_1, "samples_per_cpu_s"),
            "all_outputs_one_device_over_one_process_wall": ratio(ours_q, peer_1, "samples_per_s"),
            "all_outputs_one_device_over_one_process_cpu": ratio(
                ours_q, peer_1, "samples_per_cpu_s"
            ),
            "sharded_over_process_pool_wall": ratio(ours_n, peer_n, "samples_per_s"),
            "sharded_over_one_process_wall": ratio(ours_n, peer_1, "samples_per_s"),
            "sharded_every_orientation_over_process_pool_wall": ratio(
                ours_nq, peer_n, "samples_per_s"
            ),
        }
    summary = {
        "batch": B,
        "steps": T,
        "dtype": args.dtype,
        "host_devices": args.host_devices,
        "configs": {k: repr(v) for k, v in configs.items()},
        "correction_every_of_vqf_best": k_blk,
        "results": results,
        "ratios_ours_vqf_over_vqf_updateBatch": ratios,
    }
    d, h = env["device"], env["host"]

    def fmt(x):
        return "n/a" if x is None else f"{x:.2f}×"

    lines = [
        f"# Orientation filter throughput ({d['platform']}: {d['kind']}; "
        f"{h['processor']}, {h['cpu_count']} cpus)",
        "",
        f"B={B} sequences × T={T} steps, {args.dtype}; compile time apart; steady = min of "
        f"{args.repeats} repeats; CPU = process CPU time of that repeat (all threads, and the "
        "pool's worker processes).",
        "",
        "Filters: `vqf` = `VqfConfig()` (paper defaults, corrections every sample); "
        f"`vqf_best` = `VqfConfig(tau_mag=25, correction_every={k_blk})` (the best causal "
        "filter on BROAD, corrections once per "
        f"{k_blk / args.sampling_rate_hz * 1e3:.0f} ms block). "
        "Peer: `vqf.VQF.updateBatch` (C++, float64, all outputs per sample).",
        "",
    ]
    if extra:
        lines += [
            "`vqf_best_K<k>`: the same config with `correction_every=k` (other block lengths, "
            "cohort rows only; not the default).",
            "",
        ]
    for name, r in ratios.items():
        lines += [
            f"Ours `{name}` (`run_batched`) / `vqf.VQF.updateBatch`:",
            "",
            f"- final state only, one JAX device vs one vqf process: "
            f"{fmt(r['one_device_over_one_process_wall'])} by wall time, "
            f"{fmt(r['one_device_over_one_process_cpu'])} by CPU time",
            f"- every orientation `(T, B, 4)` returned, one device vs one process: "
            f"{fmt(r['all_outputs_one_device_over_one_process_wall'])} by wall time, "
            f"{fmt(r['all_outputs_one_device_over_one_process_cpu'])} by CPU time",
        ]
        if r["sharded_over_one_process_wall"] is not None:
            lines += [
                f"- sharded over {n_dev} devices vs {n_proc} vqf processes: final state only "
                f"{fmt(r['sharded_over_process_pool_wall'])} by wall time (vs one vqf process: "
                f"{fmt(r['sharded_over_one_process_wall'])}); every orientation returned "
                f"{fmt(r['sharded_every_orientation_over_process_pool_wall'])}",
            ]
        lines += [""]
    lines += [
        "| filter | mode | compile (s) | steady (s) | CPU (s) | M samples/s | M samples/CPU-s |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in results:
        lines.append(
            f"| {r['filter']} | {r['mode']} | {r['compile_s']:.2f} | {r['steady_s']:.4f} "
            f"| {r['cpu_s']:.4f} | {r['samples_per_s'] / 1e6:.2f} "
            f"| {r['samples_per_cpu_s'] / 1e6:.2f} |"
        )
    harness.write_results(
        "bench_filter_speed",
        markdown=lines,
        results=summary,
        env=env,
        argv=argv,
        suffix=harness.results_suffix(suffix),
        out_dir=args.out_dir,
    )


_PEER: dict = {}  # the vqf peers' data, inherited by the forked pool workers


def _peer_chunk(job):
    """Worker of the vqf process pool: sequences ``k, k + n, ...`` of the inherited data."""
    import vqf

    k, n = job
    c0 = time.process_time()
    for g, a, m in _PEER["data"][k::n]:
        vqf.VQF(_PEER["dt"]).updateBatch(g, a, m)
    return time.process_time() - c0  # the worker's CPU seconds


if __name__ == "__main__":
    main()
