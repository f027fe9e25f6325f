"""Sensor-to-segment alignment and heading ties on simulated walks (truth from the simulator).

Two walks of the same subject with random mounting rotations (one draw per walk, all 7 units),
a 2 s standing start and a straight route:

1. ``calibrated``: MPU6050 model without constant bias, scale/misalignment and hard/soft iron
   (units calibrated first), everything else on (noise, drift, quantisation, floor dipoles,
   extra mount misalignment, soft tissue);
2. ``noisy``: the simulator's pessimistic preset, every effect on with 3x stronger floor dipoles,
   uncalibrated.

Alignment error: angle of ``q_est ⊗ q_true*`` per placement (truth: the sidecar's
``sensor_to_segment``, which holds ``q_segment_sensor``; inverted here), with the calibration
posture given (the simulated standing has 3° hip and 6° knee flexion) and with the upright default.

Heading drift between segments: RMS over walking of the error of each segment's heading relative
to the pelvis (minus its standing value), for the 9-axis VQF (each sensor's own magnetometer
heading), the 6-axis VQF with common heading at standing, and each after ``tie_headings``.

Run: ``.venv/bin/python benchmarks/bench_alignment.py`` (about 3-5 min on 2 CPU cores;
device-agnostic). Writes ``benchmarks/results/bench_alignment.json`` and ``.md``.
"""

from __future__ import annotations

import json
import os
import platform
import sys
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402
from scipy.spatial.transform import Rotation  # noqa: E402

from jaxmocap import orientation as ori  # noqa: E402
from jaxmocap import sim  # noqa: E402
from jaxmocap._conventions import PLACEMENTS  # noqa: E402
from jaxmocap._skeleton import default_skeleton  # noqa: E402
from jaxmocap.orientation._alignment import (  # noqa: E402
    align_segments,
    detect_still,
    heading_of,
    segment_orientations,
    tie_headings,
)
from jaxmocap.sim import _routes as routes  # noqa: E402
from jaxmocap.sim._gait import GaitParams  # noqa: E402

OUT = Path(__file__).resolve().parent / "results"
RATE = 100.0


def _r(q):
    return Rotation.from_quat(np.asarray(q)[..., [1, 2, 3, 0]])


def one(name, model, seed):
    sk = default_skeleton(1.75)
    rng = np.random.default_rng(seed)
    mounts = sim.default_mounts(sk, Rotation.random(7, random_state=rng).as_quat()[:, [3, 0, 1, 2]])
    params = GaitParams(stand_start_s=2.0, stand_end_s=0.5)
    t0 = time.perf_counter()
    tr = sim.simulate_walk(sk, params, routes.straight(15.0), model, RATE, seed=seed, mounts=mounts)
    t_sim = time.perf_counter() - t0
    acc, gyr, mag = (
        np.stack([np.asarray(getattr(tr.sensors[p], k)) for p in PLACEMENTS], 1)
        for k in ("acc", "gyr", "mag")
    )
    q6 = np.asarray(ori.run_batched(ori.VqfConfig(use_mag=False), acc, gyr, None, 1 / RATE))
    q9 = np.asarray(ori.run_batched(ori.VqfConfig(), acc, gyr, mag, 1 / RATE))
    t = np.asarray(tr.time_s)
    still = np.asarray(detect_still(gyr, acc, RATE))
    standing = still & (t < params.stand_start_s)
    walking = ~still & (t > params.stand_start_s)
    truth = _r(np.stack([tr.meta["sensor_to_segment"][p] for p in PLACEMENTS])).inv()
    q_seg = np.stack([np.asarray(tr.reference[f"{p}_q"]) for p in PLACEMENTS], 1)
    up = np.stack([_r(q_seg[standing, i]).inv().apply([0, 0, 1]).mean(0) for i in range(7)])
    res = {"simulate_s": t_sim, "n_samples": len(t), "walking_s": float(walking.sum() / RATE)}
    for label, kw in (("posture_given", dict(standing_up=up)), ("upright_default", {})):
        t0 = time.perf_counter()
        al = align_segments(q6, acc, gyr, standing, walking, q_heading_reference=q9, **kw)
        jax.block_until_ready(al.q_sensor_segment)
        err = np.rad2deg((_r(np.asarray(al.q_sensor_segment)).inv() * truth).magnitude())
        res[f"alignment_error_deg_{label}"] = dict(zip(PLACEMENTS, err.round(3).tolist()))
        res[f"alignment_seconds_{label}"] = time.perf_counter() - t0
        print(f"{name} {label:16s} " + " ".join(f"{p} {e:.2f}" for p, e in zip(PLACEMENTS, err)))
    al = align_segments(q6, acc, gyr, standing, walking, q_heading_reference=q9, standing_up=up)
    ht = np.asarray(heading_of(q_seg))

    def drift(qq):
        h = np.asarray(heading_of(qq))
        e = np.unwrap(h - h[:, :1], axis=0) - np.unwrap(ht - ht[:, :1], axis=0)
        e = e - e[standing].mean(0)
        return np.rad2deg(np.sqrt(np.mean(e[walking] ** 2, axis=0)))[1:]

    rows = {}
    for qname, q, common in (("9D_own_heading", q9, False), ("6D_common_heading", q6, True)):
        qs = np.asarray(segment_orientations(q, al, common_heading=common))
        qt, _ = tie_headings(qs, walking, RATE, window_s=4.0)
        for tag, qq in (("", qs), ("+tie", np.asarray(qt))):
            d = drift(qq)
            rows[qname + tag] = dict(zip(PLACEMENTS[1:], d.round(3).tolist()))
            rows[qname + tag]["mean"] = float(d.mean())
            print(
                f"{name} heading drift {qname + tag:24s} mean {d.mean():.2f}°  max {d.max():.2f}°"
            )
    res["heading_drift_rms_deg"] = rows
    return res


def main():
    t_start = time.perf_counter()
    results = {
        "calibrated": one(
            "calibrated",
            sim.sensor_model("mpu6050").without("bias", "scale_misalignment", "iron"),
            21,
        ),
        "noisy": one("noisy", sim.sensor_model("noisy"), 22),
    }
    out = {
        "benchmark": "bench_alignment",
        "results": results,
        "versions": {
            "python": sys.version.split()[0],
            "jax": jax.__version__,
            "numpy": np.__version__,
        },
        "device": f"{jax.devices()[0].platform}; {platform.processor() or platform.machine()}, "
        f"{os.cpu_count()} cpus",
        "wall_seconds": time.perf_counter() - t_start,
    }
    OUT.mkdir(exist_ok=True)
    (OUT / "bench_alignment.json").write_text(json.dumps(out, indent=1))
    lines = [
        "# Alignment and heading ties on simulated walks",
        "",
        "Random mounting rotations, 2 s standing, 15 m straight walk. Errors in degrees.",
        "",
        "| walk | posture | " + " | ".join(PLACEMENTS) + " |",
        "|---|---|" + "---|" * len(PLACEMENTS),
    ]
    for w, r in results.items():
        for label in ("posture_given", "upright_default"):
            e = r[f"alignment_error_deg_{label}"]
            lines.append(
                f"| {w} | {label} | " + " | ".join(f"{e[p]:.2f}" for p in PLACEMENTS) + " |"
            )
    lines += [
        "",
        "## Heading drift relative to the pelvis (RMS over walking, deg)",
        "",
        "| walk | orientation | " + " | ".join(PLACEMENTS[1:]) + " | mean |",
        "|---|---|" + "---|" * 7,
    ]
    for w, r in results.items():
        for k, d in r["heading_drift_rms_deg"].items():
            lines.append(
                f"| {w} | {k} | "
                + " | ".join(f"{d[p]:.2f}" for p in PLACEMENTS[1:])
                + f" | {d['mean']:.2f} |"
            )
    (OUT / "bench_alignment.md").write_text("\n".join(lines) + "\n")
    print(f"wrote {OUT / 'bench_alignment.json'} ({out['wall_seconds']:.0f} s)")


if __name__ == "__main__":
    main()
