"""Time to simulate a cohort of five-minute walks: plain MuJoCo versus vmapped MJX.

Stages, each timed apart (``time.perf_counter``, ``block_until_ready`` through ``np.asarray``):

1. gait generation (``generate_walk``, NumPy, the same for both engines);
2. plain MuJoCo: :func:`jaxmocap.sim.simulate_motion` with ``backend="mujoco"``
   (``mj_differentiatePos`` + ``mj_inverse`` frame by frame, then the jitted sensor model);
3. MJX: :func:`jaxmocap.sim.simulate_cohort` (playback of a batch of subjects in one
   ``vmap``-ed, jit-compiled ``mjx.inverse`` call, then the vmapped sensor model) on the
   default JAX device — a GPU when present.

The first call of each engine includes compilation and is reported apart; steady state is the
min of repeats. With ``--measure`` subjects fewer than ``--subjects``, per-subject steady times
are extrapolated linearly to the cohort (stated in the output).

Run (CPU here): ``.venv/bin/python benchmarks/bench_sim.py``
GPU: ``python benchmarks/bench_sim.py --measure 100 --batch 25`` (needs jax with CUDA and
mujoco-mjx; nothing else changes). Writes ``benchmarks/results/bench_sim.{json,md}``.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import jax

jax.config.update("jax_enable_x64", True)

import _harness as harness  # noqa: E402
import numpy as np  # noqa: E402

from jaxmocap.sim import (  # noqa: E402
    GaitParams,
    generate_walk,
    sample_skeletons,
    simulate_cohort,
    simulate_motion,
    straight,
)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--subjects", type=int, default=100, help="cohort size to report")
    ap.add_argument("--measure", type=int, default=2, help="subjects actually simulated")
    ap.add_argument("--minutes", type=float, default=5.0)
    harness.add_rate_option(ap, 100.0)
    ap.add_argument("--oversample", type=int, default=4)
    ap.add_argument("--batch", type=int, default=2, help="MJX subjects per vmapped call")
    ap.add_argument("--preset", default="mpu6050")
    ap.add_argument("--skip-mujoco", action="store_true")
    ap.add_argument(
        "--workers",
        type=int,
        default=os.cpu_count() or 1,
        help="processes for the parallel gait-generation timing (simulate_cohort(workers=))",
    )
    harness.add_common_options(ap, suffix_aliases=("--tag",))
    args = ap.parse_args(argv)
    env = harness.environment(extra_modules=("mujoco",))
    fs = args.sampling_rate_hz * args.oversample
    params = GaitParams()
    # route length for the requested duration: steady speed from two probes (start and stop
    # steps are slower), then the probe's fixed overhead
    sk0 = sample_skeletons(1, 0)[0][0]
    dur = [float(generate_walk(sk0, params, straight(d), 50.0).time_s[-1]) for d in (10.0, 30.0)]
    speed = 20.0 / (dur[1] - dur[0])
    overhead = dur[0] - 10.0 / speed
    length = max(10.0, speed * (60.0 * args.minutes - overhead))
    route = straight(length)
    sks, _ = sample_skeletons(args.measure, 0)

    t0 = time.perf_counter()
    motions = [generate_walk(sk, params, route, fs) for sk in sks]
    gen_s = (time.perf_counter() - t0) / args.measure
    n_out = [int(np.ceil(m.time_s.size / args.oversample)) for m in motions]
    frames = sum(n_out)
    res = {"generate_s_per_subject": gen_s}
    print(f"route {length:.0f} m, {motions[0].time_s[-1]:.0f} s per walk, {fs:.0f} Hz internal")
    print(f"gait generation: {gen_s:.2f} s per subject")
    par_s = None
    if args.workers > 1:
        # what simulate_cohort(workers=N) does: spawned CPU-only processes, one walk each
        # (the pool start and the workers' first compile are included: a user pays them)
        from jaxmocap.sim._simulate import _generate_worker, generator_pool

        t0 = time.perf_counter()
        with generator_pool(args.workers) as pool:
            # start-up: spawn, import, and each worker's first compile (a short walk each)
            short = straight(2.0)
            n_w = args.workers
            list(
                pool.map(_generate_worker, sks[:1] * n_w, [params] * n_w, [short] * n_w, [fs] * n_w)
            )
            start_s = time.perf_counter() - t0
            t0 = time.perf_counter()
            got = list(
                pool.map(
                    _generate_worker, sks, [params] * len(sks), [route] * len(sks), [fs] * len(sks)
                )
            )
            par_wall = time.perf_counter() - t0
        same = all(
            np.array_equal(a.q_world_segment, b.q_world_segment) for a, b in zip(got, motions)
        )
        if not same:
            raise RuntimeError("parallel gait generation differs from the serial walks")
        waves = -(-args.subjects // args.workers)
        per_wave = par_wall / (-(-args.measure // args.workers))
        par_s = start_s + per_wave * waves
        res["generate_parallel"] = {
            "workers": args.workers,
            "pool_start_s": start_s,
            "wall_s_for_measured": par_wall,
            "cohort_s_estimate": par_s,
        }
        print(
            f"gait generation, {args.workers} processes: start {start_s:.1f} s, then "
            f"{par_wall:.1f} s for {args.measure} walks"
        )

    if not args.skip_mujoco:
        t0 = time.perf_counter()
        tr = simulate_motion(sks[0], motions[0], args.preset, args.sampling_rate_hz, 0)
        np.asarray(tr.sensors["foot_l"].acc)
        first = time.perf_counter() - t0
        steady = []  # per subject: min of 2 repeats (the machine may be shared)
        for i, (sk, mo) in enumerate(zip(sks, motions)):

            def play(sk=sk, mo=mo, i=i):
                tr = simulate_motion(sk, mo, args.preset, args.sampling_rate_hz, i)
                return np.asarray(tr.sensors["foot_l"].acc)

            steady.append(harness.best_time(play, repeats=2, warmup=0).best_s)
        per = float(np.mean(steady))
        res["mujoco"] = {
            "first_call_s": first,
            "steady_s_per_subject": per,
            "steady_min_s_per_subject": float(min(steady)),
            "frames_per_s": frames / sum(steady),
        }
        print(
            f"plain MuJoCo: first call {first:.1f} s, steady {per:.2f} s per subject "
            f"({n_out[0] / min(steady):,.0f} output frames/s incl. sensor model)"
        )

    def mf(sk, i, fs_):
        return motions[i]

    def cohort():
        out = simulate_cohort(
            args.measure,
            motion_fn=mf,
            skeletons=sks,
            sensor_model_=args.preset,
            sampling_rate_hz=args.sampling_rate_hz,
            oversample=args.oversample,
            seed=0,
            batch_size=args.batch,
        )
        np.asarray(out[-1].sensors["foot_l"].acc)
        return out

    timing = harness.best_time(cohort, repeats=2, warmup=1)
    first, reps = timing.first_s, timing.times
    per = min(reps) / args.measure
    res["mjx"] = {
        "first_call_s": first,
        "compile_s_estimate": first - min(reps),
        "steady_s_per_subject": per,
        "frames_per_s": frames / min(reps),
        "batch": args.batch,
    }
    print(
        f"MJX ({jax.devices()[0].platform}): first call {first:.1f} s "
        f"(compile ≈ {first - min(reps):.1f} s), steady {per:.2f} s per subject "
        f"({frames / min(reps):,.0f} output frames/s incl. sensor model)"
    )
    n = args.subjects
    ext = args.measure < n
    rows = [("gait generation", gen_s * n)]
    if par_s is not None:
        rows.append((f"gait generation ({args.workers} processes)", par_s))
    if "mujoco" in res:
        rows.append(("plain MuJoCo playback + sensors", res["mujoco"]["steady_s_per_subject"] * n))
    rows.append(("MJX playback + sensors", per * n))
    note = f"extrapolated linearly from {args.measure} measured subjects" if ext else "measured"
    md = [
        f"# Simulating {n} walks of {args.minutes:g} min ({args.sampling_rate_hz:g} Hz output, "
        f"{fs:g} Hz internal, '{args.preset}' sensors)",
        "",
        f"{note.capitalize()}. Compile time "
        "is not included in the totals. Steady times are minima of two repeats; on a shared "
        "host they still vary.",
        "",
        "| stage | total for the cohort (s) | per subject (s) | first call (s) |",
        "|---|---|---|---|",
        f"| gait generation (NumPy, one process) | {gen_s * n:.0f} | {gen_s:.2f} | – |",
    ]
    if par_s is not None:
        md.append(
            f"| gait generation ({args.workers} processes, incl. {start_s:.0f} s pool start) | "
            f"{par_s:.0f} | "
            f"{par_s / n:.2f} | – |"
        )
    if "mujoco" in res:
        r = res["mujoco"]
        md.append(
            f"| plain MuJoCo playback + sensors | {r['steady_s_per_subject'] * n:.0f} | "
            f"{r['steady_s_per_subject']:.2f} | {r['first_call_s']:.1f} |"
        )
    r = res["mjx"]
    md.append(
        f"| MJX playback + sensors (batch {args.batch}) | {per * n:.0f} | {per:.2f} | "
        f"{r['first_call_s']:.1f} |"
    )
    harness.write_results(
        "bench_sim",
        markdown=md,
        results={
            "args": vars(args),
            "route_length_m": length,
            "walk_duration_s": float(motions[0].time_s[-1]),
            "results": res,
            "totals_s": dict(rows),
            "extrapolated": ext,
        },
        env=env,
        argv=argv,
        suffix=harness.results_suffix(args.suffix),
        out_dir=args.out_dir,
        echo=True,
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
