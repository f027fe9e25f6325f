"""Benchmark: joint angles + forward kinematics for a cohort (trials × samples × 7 segments).

For each cohort size (default 64 and 256 trials × 6000 samples) and dtype (float32, float64),
one jitted call computes the clinical joint angles ``(B, T, 6, 3)`` and the forward kinematics
(hip, knee, ankle, toe, heel, each ``(B, T, 2, 3)``) with one skeleton per trial (``vmap``).
Compile time (lower + compile) is reported apart from the steady state (min of repeats, with
``block_until_ready``); throughput is samples (trial × time step, all 7 segments) per second.

Peers, in the same process on the same data (float64, a slice of the 64-trial cohort):

- ``numpy+scipy``: the same outputs from ``scipy.spatial.transform.Rotation`` (relative
  rotations, ``as_euler("YXZ")`` with the clinical signs, ``apply`` for the chain), vectorised;
- ``mujoco``: MuJoCo's C ``mj_kinematics`` on an MJCF of the skeleton, one call per frame from a
  Python loop with pre-computed ``qpos`` (positions only, no joint angles).

Both also serve as accuracy anchors: the largest difference from jaxmocap is reported.

Run: ``.venv/bin/python benchmarks/bench_kinematics.py [--trials 64 256] [--samples 6000]
[--repeats 5]``. Device-agnostic: it runs on whatever ``jax.devices()[0]`` is (CPU here; on a GPU
machine the same command uses the GPU; the peers always run on the CPU). Writes
``benchmarks/results/bench_kinematics.json`` and ``.md``.
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import time

import jax

jax.config.update("jax_enable_x64", True)

import _harness as harness  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
import scipy  # noqa: E402
from scipy.spatial.transform import Rotation  # noqa: E402

from jaxmocap import Skeleton, default_skeleton, forward_kinematics, joint_angles  # noqa: E402
from jaxmocap.conventions import JOINT_CHILD, JOINT_PARENT, JOINTS, SEGMENTS  # noqa: E402

POINTS = ("hip", "knee", "ankle", "toe", "heel")


def cohort(n_trials: int, n_samples: int, seed: int = 0):
    """Random plausible orientations ``(B, T, 7, 4)``, pelvis ``(B, T, 3)``, heights ``(B,)``."""
    rng = np.random.default_rng(seed)
    rv = rng.normal(scale=0.35, size=(n_trials, n_samples, 7, 3))
    a = np.linalg.norm(rv, axis=-1, keepdims=True)
    q = np.concatenate([np.cos(a / 2), np.sin(a / 2) * rv / np.maximum(a, 1e-300)], axis=-1)
    pelvis = rng.normal(size=(n_trials, n_samples, 3))
    heights = rng.uniform(1.5, 1.95, size=n_trials)
    return q, pelvis, heights


def stacked_skeleton(heights, dtype) -> Skeleton:
    sks = [default_skeleton(float(h), dtype=dtype) for h in heights]
    return jax.tree_util.tree_map(lambda *xs: jnp.stack(xs), *sks)


def skeleton_to_dict_m(sk: Skeleton) -> dict:
    return {f.name: np.asarray(getattr(sk, f.name)).tolist() for f in dataclasses.fields(sk)}


def _one_trial(sk, q, pelvis):
    return joint_angles(q), forward_kinematics(sk, q, pelvis)


cohort_fn = jax.jit(jax.vmap(_one_trial))


def best_of(fn, repeats):
    """(min wall s, wall times, min process CPU s): CPU time shows the cost on a shared host."""
    t = harness.best_time(fn, repeats=repeats, warmup=0)
    return t.best_s, list(t.times), t.best_cpu_s


# ---- peers ----------------------------------------------------------------------------------


def _rot(q):
    q = q.reshape(-1, 4)
    return Rotation.from_quat(np.concatenate([q[:, 1:], q[:, :1]], axis=-1))


_FLEX = {"hip": -1.0, "knee": 1.0, "ankle": -1.0}


def scipy_peer(sk: dict, q: np.ndarray, pelvis: np.ndarray):
    """Joint angles and FK for one trial ``(T, 7, 4)`` with SciPy Rotation (float64)."""
    T = q.shape[0]
    R = [_rot(q[:, i]) for i in range(7)]
    ang = np.empty((T, 6, 3))
    for j, joint in enumerate(JOINTS):
        rel = R[SEGMENTS.index(JOINT_PARENT[j])].inv() * R[SEGMENTS.index(JOINT_CHILD[j])]
        mirror = -1.0 if joint.endswith("_l") else 1.0
        ang[:, j] = rel.as_euler("YXZ") * np.array([_FLEX[joint[:-2]], mirror, mirror])
    out = {p: np.empty((T, 2, 3)) for p in POINTS}
    for i, s in enumerate("lr"):
        y = sk["hip_width_m"] / 2 * (1 if s == "l" else -1)
        hip = pelvis + R[0].apply([0.0, y, 0.0])
        knee = hip + R[SEGMENTS.index(f"thigh_{s}")].apply([0.0, 0.0, -sk["thigh_m"][i]])
        ankle = knee + R[SEGMENTS.index(f"shank_{s}")].apply([0.0, 0.0, -sk["shank_m"][i]])
        Rf = R[SEGMENTS.index(f"foot_{s}")]
        ah = sk["ankle_height_m"][i]
        out["hip"][:, i], out["knee"][:, i], out["ankle"][:, i] = hip, knee, ankle
        out["toe"][:, i] = ankle + Rf.apply([sk["foot_m"][i], 0.0, -ah])
        out["heel"][:, i] = ankle + Rf.apply([-sk["heel_m"][i], 0.0, -ah])
    return ang, out


def mjcf(sk: dict) -> str:
    inertial = '<inertial pos="0 0 0" mass="1" diaginertia="0.01 0.01 0.01"/>'
    legs = ""
    for i, s in enumerate("lr"):
        y = sk["hip_width_m"] / 2 * (1 if s == "l" else -1)
        t, sh, f = sk["thigh_m"][i], sk["shank_m"][i], sk["foot_m"][i]
        h, a = sk["heel_m"][i], sk["ankle_height_m"][i]
        legs += f"""
<body name="thigh_{s}" pos="0 {y!r} 0"><joint name="hip_{s}" type="ball"/>{inertial}
 <site name="hip_{s}"/>
 <body name="shank_{s}" pos="0 0 {-t!r}"><joint name="knee_{s}" type="ball"/>{inertial}
  <site name="knee_{s}"/>
  <body name="foot_{s}" pos="0 0 {-sh!r}"><joint name="ankle_{s}" type="ball"/>{inertial}
   <site name="ankle_{s}"/><site name="toe_{s}" pos="{f!r} 0 {-a!r}"/>
   <site name="heel_{s}" pos="{-h!r} 0 {-a!r}"/>
  </body>
 </body>
</body>"""
    return (
        '<mujoco><worldbody><body name="pelvis"><freejoint/>'
        f"{inertial}{legs}</body></worldbody></mujoco>"
    )


def mujoco_peer(sk: dict, q: np.ndarray, pelvis: np.ndarray):
    """(seconds for the frame loop, site positions ``{point: (T, 2, 3)}``) for one trial."""
    import mujoco

    model = mujoco.MjModel.from_xml_string(mjcf(sk))
    data = mujoco.MjData(model)
    T = q.shape[0]
    qpos = np.zeros((T, model.nq))
    qpos[:, :3], qpos[:, 3:7] = pelvis, q[:, 0]
    R = [_rot(q[:, i]) for i in range(7)]
    for j, joint in enumerate(JOINTS):
        rel = (
            R[SEGMENTS.index(JOINT_PARENT[j])].inv() * R[SEGMENTS.index(JOINT_CHILD[j])]
        ).as_quat()
        adr = model.jnt_qposadr[model.joint(joint).id]
        qpos[:, adr : adr + 4] = np.concatenate([rel[:, 3:], rel[:, :3]], axis=-1)
    site_ids = np.array([[model.site(f"{p}_{s}").id for s in "lr"] for p in POINTS])
    out = np.empty((T, len(POINTS), 2, 3))
    t0, c0 = time.perf_counter(), time.process_time()
    for k in range(T):
        data.qpos[:] = qpos[k]
        mujoco.mj_kinematics(model, data)
        out[k] = data.site_xpos[site_ids]
    dt, cpu = time.perf_counter() - t0, time.process_time() - c0
    return dt, cpu, {p: out[:, i] for i, p in enumerate(POINTS)}, mujoco.__version__


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, nargs="+", default=[64, 256])
    ap.add_argument("--samples", type=int, default=6000)
    ap.add_argument("--dtypes", nargs="+", default=["float32", "float64"])
    ap.add_argument("--peer-trials", type=int, default=4, help="trials the peers process")
    harness.add_common_options(ap, repeats=5, out_dir_aliases=("--out",))
    args = ap.parse_args(argv)
    env = harness.environment(extra_modules=("scipy", "mujoco"))

    dev = jax.devices()[0]
    rows = []
    anchors = {}
    for n in args.trials:
        q64, p64, heights = cohort(n, args.samples)
        for dt_name in args.dtypes:
            dtype = np.dtype(dt_name)
            sk = jax.device_put(stacked_skeleton(heights, dtype), dev)
            q = jax.device_put(jnp.asarray(q64, dtype), dev)
            p = jax.device_put(jnp.asarray(p64, dtype), dev)
            t0 = time.perf_counter()
            compiled = cohort_fn.lower(sk, q, p).compile()
            compile_s = time.perf_counter() - t0
            t0 = time.perf_counter()
            out = jax.block_until_ready(compiled(sk, q, p))
            first_s = time.perf_counter() - t0
            steady, times, cpu_s = best_of(functools.partial(compiled, sk, q, p), args.repeats)
            samples = n * args.samples
            rows.append(
                {
                    "impl": "jaxmocap",
                    "trials": n,
                    "samples_per_trial": args.samples,
                    "dtype": dt_name,
                    "compile_s": compile_s,
                    "first_call_s": first_s,
                    "steady_s": steady,
                    "times_s": times,
                    "process_cpu_s": cpu_s,
                    "samples_per_s": samples / steady,
                    "output_mb": sum(x.nbytes for x in jax.tree_util.tree_leaves(out)) / 1e6,
                }
            )
            print(
                f"jaxmocap {n:4d} x {args.samples} {dt_name}: compile {compile_s:.2f} s, "
                f"steady {steady * 1e3:.1f} ms, {samples / steady / 1e6:.2f} M samples/s",
                flush=True,
            )
            if n == args.trials[0] and dt_name == "float64":
                fk_ref = out[1]
                anchors["ang"] = np.asarray(out[0][: args.peer_trials])
                anchors["fk"] = {
                    k: np.asarray(getattr(fk_ref, k)[: args.peer_trials]) for k in POINTS
                }
                anchors["q"], anchors["p"], anchors["h"] = q64, p64, heights
            del out, q, p

    peers = []
    if anchors:
        nt = args.peer_trials
        q64, p64, heights = anchors["q"], anchors["p"], anchors["h"]
        sks = [
            skeleton_to_dict_m(default_skeleton(float(h), dtype=np.float64)) for h in heights[:nt]
        ]
        # SciPy, vectorised per trial
        t0, c0 = time.perf_counter(), time.process_time()
        res = [scipy_peer(sks[i], q64[i], p64[i]) for i in range(nt)]
        sc_s, sc_cpu = time.perf_counter() - t0, time.process_time() - c0
        ang_err = max(np.abs(res[i][0] - anchors["ang"][i]).max() for i in range(nt))
        fk_err = max(
            np.abs(res[i][1][k] - anchors["fk"][k][i]).max() for i in range(nt) for k in POINTS
        )
        peers.append(
            {
                "impl": f"numpy+scipy {scipy.__version__} (Rotation, vectorised)",
                "trials": nt,
                "samples_per_trial": args.samples,
                "dtype": "float64",
                "steady_s": sc_s,
                "process_cpu_s": sc_cpu,
                "samples_per_s": nt * args.samples / sc_s,
                "max_abs_diff_angles_rad": float(ang_err),
                "max_abs_diff_fk_m": float(fk_err),
            }
        )
        print(
            f"scipy peer: {nt * args.samples / sc_s / 1e6:.3f} M samples/s, "
            f"max diff angles {ang_err:.2e} rad, FK {fk_err:.2e} m",
            flush=True,
        )
        try:
            mj_s, mj_cpu, mj_err, mj_ver = 0.0, 0.0, 0.0, None
            for i in range(nt):
                dt, cpu, pos, mj_ver = mujoco_peer(sks[i], q64[i], p64[i])
                mj_s += dt
                mj_cpu += cpu
                mj_err = max(
                    mj_err, max(np.abs(pos[k] - anchors["fk"][k][i]).max() for k in POINTS)
                )
            peers.append(
                {
                    "impl": f"mujoco {mj_ver} mj_kinematics (C, Python frame loop, FK only)",
                    "trials": nt,
                    "samples_per_trial": args.samples,
                    "dtype": "float64",
                    "steady_s": mj_s,
                    "process_cpu_s": mj_cpu,
                    "samples_per_s": nt * args.samples / mj_s,
                    "max_abs_diff_fk_m": float(mj_err),
                }
            )
            print(
                f"mujoco peer: {nt * args.samples / mj_s / 1e6:.3f} M samples/s, "
                f"max diff FK {mj_err:.2e} m",
                flush=True,
            )
        except ImportError:
            print("mujoco not installed: peer skipped", flush=True)

    lines = [
        f"# bench_kinematics — joint angles + forward kinematics, cohort, min of {args.repeats}",
        "",
        "A sample = one time step of one trial (7 segment orientations in; 18 angles and 10 "
        "points out). steady = min wall time of the repeats; CPU s = process CPU time of the "
        "best repeat (all threads; less sensitive to other users of a shared machine).",
        "",
        "| impl | trials × samples | dtype | compile s | steady s | M samples/s | CPU s | "
        "M samples per CPU-s |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['impl']} | {r['trials']} × {r['samples_per_trial']} | {r['dtype']} | "
            f"{r['compile_s']:.2f} | {r['steady_s']:.4f} | {r['samples_per_s'] / 1e6:.2f} | "
            f"{r['process_cpu_s']:.4f} | "
            f"{r['trials'] * r['samples_per_trial'] / r['process_cpu_s'] / 1e6:.2f} |"
        )
    for r in peers:
        lines.append(
            f"| {r['impl']} | {r['trials']} × {r['samples_per_trial']} | {r['dtype']} | - | "
            f"{r['steady_s']:.3f} | {r['samples_per_s'] / 1e6:.3f} | {r['process_cpu_s']:.3f} | "
            f"{r['trials'] * r['samples_per_trial'] / r['process_cpu_s'] / 1e6:.3f} |"
        )
    lines.append("")
    for r in peers:
        diffs = ", ".join(f"{k} {v:.1e}" for k, v in r.items() if k.startswith("max_abs"))
        lines.append(f"- {r['impl']}: agreement with jaxmocap (float64): {diffs}.")
    harness.write_results(
        "bench_kinematics",
        markdown=lines,
        results={"repeats": args.repeats, "jaxmocap": rows, "peers": peers},
        env=env,
        argv=argv,
        suffix=harness.results_suffix(args.suffix),
        out_dir=args.out_dir,
        echo=True,
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
