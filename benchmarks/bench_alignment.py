"""Sensor-to-segment alignment and heading ties on simulated walks (truth from the simulator).

Draws: ``N_DRAWS`` simulated subjects (anthropometrics from :func:`jaxmocap.sim.sample_skeletons`,
gait from ``sample_gait_params``: cadence, stride, step width, toe-out and stride-to-stride
variability differ) each with its own uniformly random mounting rotation of all 7 units, a 2 s
standing start, a 15 m straight walk and 0.5 s standing at the end. Sensor models:

1. ``calibrated``: MPU6050 model without constant bias, scale/misalignment and hard/soft iron
   (units calibrated first), everything else on (noise, bias drift, quantisation, floor dipoles,
   extra mount misalignment, soft-tissue wobble);
2. ``noisy``: the simulator's pessimistic preset, every effect on (3x noise, 2x bias, 2x wobble,
   3x stronger floor dipoles), uncalibrated.

Alignment error: angle of ``q_est* ⊗ q_true`` per placement (truth: the sidecar's
``sensor_to_segment`` = ``q_segment_sensor``, inverted), split into the tilt part (angle
between estimated and true segment z axes in the sensor) and the rest. Configurations:

- ``before``: the previous method (principal rotation axes, pelvis from the principal
  acceleration direction signed by the 9-axis legs, no gyro-bias removal), standing z;
- ``after_*``: the current defaults (knee hinge fit, pelvis from step-frequency coherence,
  gyro bias from standing) with z from the standing pose, either with the simulated standing
  posture given (``posture_given``; the simulated quiet standing has the knees flexed a few
  degrees, so its segments are *not* vertical) or assumed upright (``upright``), or with thigh
  and shank z through the joint centres (``joint_centres``, no posture assumed).

Each on the 6-axis VQF orientations (what a user has) and on the simulator's true sensor
orientations (no filter error), so that the filter's share of the error is visible. Standing is
the protocol's period (``t < stand_start_s - 0.1``; :func:`detect_still` misses it on one noisy
walk whose gyro bias exceeds its threshold); walking is every non-still sample after it.

Effect ablation: the noisy preset with one effect switched off (``bias``,
``scale_misalignment``, ``wobble``) on the first ``N_ABLATION`` draws.

Heading drift between segments (first draw of each model): RMS over walking of the error of each
segment's heading relative to the pelvis (minus its standing value), for the 9-axis VQF (each
sensor's own magnetometer heading), the 6-axis VQF with common heading at standing, and each
after :func:`tie_headings`.

Run: ``.venv/bin/python benchmarks/bench_alignment.py`` (about 10-15 min on 2 loaded CPU cores;
device-agnostic, the same command runs on a GPU machine). Writes
``benchmarks/results/bench_alignment.json`` and ``.md``.
"""

from __future__ import annotations

import argparse
import os
import time

import jax

jax.config.update("jax_enable_x64", True)

import _harness as harness  # noqa: E402
import numpy as np  # noqa: E402
from scipy.spatial.transform import Rotation  # noqa: E402

from jaxmocap import orientation as ori  # noqa: E402
from jaxmocap import sim  # noqa: E402
from jaxmocap.conventions import PLACEMENTS  # noqa: E402
from jaxmocap.orientation import (  # noqa: E402
    align_segments,
    detect_still,
    heading_of,
    segment_orientations,
    tie_headings,
)
from jaxmocap.sim import sample_gait_params  # noqa: E402

RATE = 100.0
N_DRAWS = int(os.environ.get("BENCH_ALIGNMENT_DRAWS", "5"))
N_ABLATION = min(int(os.environ.get("BENCH_ALIGNMENT_ABLATION_DRAWS", "2")), N_DRAWS)
BEFORE = dict(
    pelvis_heading="acceleration", knee_hinge=False, remove_gyro_bias=False, long_axis="standing"
)


def _r(q):
    return Rotation.from_quat(np.asarray(q)[..., [1, 2, 3, 0]])


def _q(r):
    return r.as_quat()[..., [3, 0, 1, 2]]


def _models():
    return {
        "calibrated": sim.sensor_model("mpu6050").without("bias", "scale_misalignment", "iron"),
        "noisy": sim.sensor_model("noisy"),
        "noisy_without_bias": sim.sensor_model("noisy").without("bias"),
        "noisy_without_scale_misalignment": sim.sensor_model("noisy").without("scale_misalignment"),
        "noisy_without_wobble": sim.sensor_model("noisy").without("wobble"),
    }


def simulate(model, draw: int):
    """One simulated walk of subject ``draw`` with its own random mounts (deterministic)."""
    sks, heights = sim.sample_skeletons(N_DRAWS, seed=100)
    gps = sample_gait_params(
        N_DRAWS, seed=100, base=sim.GaitParams(stand_start_s=2.0, stand_end_s=0.5)
    )
    sk, gp = sks[draw], gps[draw]
    rng = np.random.default_rng(1000 + draw)
    mounts = sim.default_mounts(sk, _q(Rotation.random(7, random_state=rng)))
    t0 = time.perf_counter()
    tr = sim.simulate_walk(sk, gp, sim.straight(15.0), model, RATE, seed=2000 + draw, mounts=mounts)
    t_sim = time.perf_counter() - t0
    acc, gyr, mag = (
        np.stack([np.asarray(getattr(tr.sensors[p], k)) for p in PLACEMENTS], 1)
        for k in ("acc", "gyr", "mag")
    )
    t = np.asarray(tr.time_s)
    still = np.asarray(detect_still(gyr, acc, RATE))
    standing = t < gp.stand_start_s - 0.1
    walking = ~still & (t > gp.stand_start_s)
    q_ss_true = _r(np.stack([tr.meta["sensor_to_segment"][p] for p in PLACEMENTS])).inv()
    q_seg = np.stack([np.asarray(tr.reference[f"{p}_q"]) for p in PLACEMENTS], 1)
    # the sensors' true orientations: q_world_segment ⊗ q_segment_sensor
    q_true = np.stack([_q(_r(q_seg[:, i]) * q_ss_true[i].inv()) for i in range(7)], 1)
    q6 = np.asarray(ori.run_batched(ori.VqfConfig(use_mag=False), acc, gyr, None, 1 / RATE))
    q9 = np.asarray(ori.run_batched(ori.VqfConfig(), acc, gyr, mag, 1 / RATE))
    # the simulated standing posture: the world vertical in each segment frame
    up = np.stack([_r(q_seg[standing, i]).inv().apply([0, 0, 1]).mean(0) for i in range(7)])
    return dict(
        acc=acc,
        gyr=gyr,
        t=t,
        standing=standing,
        walking=walking,
        still_found=bool(still[standing].any()),
        truth=q_ss_true,
        q_seg=q_seg,
        q_true=q_true,
        q6=q6,
        q9=q9,
        up=up,
        simulate_s=t_sim,
        standing_pitch_deg=np.rad2deg(np.arctan2(up[:, 0], up[:, 2])),
        cadence=gp.cadence_steps_min,
        height_m=float(heights[draw]),
    )


def errors(q_ss, truth):
    """Total, tilt (z axis) and remaining error per placement, degrees."""
    r = _r(np.asarray(q_ss))
    total = np.rad2deg((r.inv() * truth).magnitude())
    za, zb = r.apply([0, 0, 1]), truth.apply([0, 0, 1])
    tilt = np.rad2deg(np.arccos(np.clip(np.sum(za * zb, -1), -1, 1)))
    return total, tilt


def configs(w):
    return {
        "before_posture_given": dict(BEFORE, standing_up=w["up"], q_heading_reference=w["q9"]),
        "before_upright": dict(BEFORE, q_heading_reference=w["q9"]),
        "after_posture_given": dict(standing_up=w["up"], long_axis="standing"),
        "after_upright": dict(long_axis="standing"),
        "after_joint_centres": dict(long_axis="joint_centres", sampling_rate_hz=RATE),
    }


def evaluate(w, orientations=("vqf6", "true")):
    out = {}
    for oname in orientations:
        q = w["q6"] if oname == "vqf6" else w["q_true"]
        for cname, kw in configs(w).items():
            if oname == "true" and cname.startswith("before"):
                continue
            al = align_segments(q, w["acc"], w["gyr"], w["standing"], w["walking"], **kw)
            tot, tilt = errors(al.q_sensor_segment, w["truth"])
            out[f"{cname}|{oname}"] = dict(
                total=tot.tolist(), tilt=tilt.tolist(), ok=np.asarray(al.ok).tolist()
            )
    return out


def timing(w):
    """Compile and steady-state time of the default alignment (joint centres) on one walk."""
    args = (w["q6"], w["acc"], w["gyr"], w["standing"], w["walking"])
    kw = dict(sampling_rate_hz=RATE)
    t = harness.best_time(lambda: align_segments(*args, **kw).q_sensor_segment, repeats=5, warmup=1)
    return {"first_call_s": t.first_s, "steady_s_min_of_5": t.best_s, "n_samples": len(w["t"])}


def heading_drift(w):
    al = align_segments(
        w["q6"], w["acc"], w["gyr"], w["standing"], w["walking"], sampling_rate_hz=RATE
    )
    ht = np.asarray(heading_of(w["q_seg"]))
    standing, walking = w["standing"], w["walking"]

    def drift(qq):
        h = np.asarray(heading_of(qq))
        e = np.unwrap(h - h[:, :1], axis=0) - np.unwrap(ht - ht[:, :1], axis=0)
        e = e - e[standing].mean(0)
        return np.rad2deg(np.sqrt(np.mean(e[walking] ** 2, axis=0)))[1:]

    rows = {}
    for qname, q, common in (
        ("9D_own_heading", w["q9"], False),
        ("6D_common_heading", w["q6"], True),
    ):
        qs = np.asarray(segment_orientations(q, al, common_heading=common))
        qt, _ = tie_headings(qs, walking, RATE, window_s=4.0)
        for tag, qq in (("", qs), ("+tie", np.asarray(qt))):
            d = drift(qq)
            rows[qname + tag] = dict(zip(PLACEMENTS[1:], d.round(3).tolist()))
            rows[qname + tag]["mean"] = float(d.mean())
    return rows


def _stats(per_draw, key, part="total"):
    a = np.array([d[key][part] for d in per_draw])
    return a.mean(0), a.max(0)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    args = harness.add_common_options(ap).parse_args(argv)
    env = harness.environment(extra_modules=("optimistix", "scipy"))
    models = _models()
    results: dict = {"draws": N_DRAWS, "models": {}, "ablation": {}, "heading_drift": {}}
    for mname in ("calibrated", "noisy"):
        per_draw, meta = [], []
        for i in range(N_DRAWS):
            w = simulate(models[mname], i)
            ev = evaluate(w)
            per_draw.append(ev)
            meta.append(
                dict(
                    draw=i,
                    simulate_s=w["simulate_s"],
                    cadence_steps_min=w["cadence"],
                    height_m=w["height_m"],
                    standing_pitch_deg=dict(zip(PLACEMENTS, w["standing_pitch_deg"].round(2))),
                    detect_still_found_standing=w["still_found"],
                )
            )
            e = ev["after_joint_centres|vqf6"]["total"]
            print(f"{mname} draw {i}: joint_centres " + " ".join(f"{x:.2f}" for x in e), flush=True)
            if i == 0:
                results["heading_drift"][mname] = heading_drift(w)
                if mname == "calibrated":
                    results["timing"] = timing(w)
        results["models"][mname] = {"per_draw": per_draw, "meta": meta}
    for mname in ("noisy_without_bias", "noisy_without_scale_misalignment", "noisy_without_wobble"):
        per_draw = []
        for i in range(N_ABLATION):
            w = simulate(models[mname], i)
            per_draw.append(evaluate(w, orientations=("vqf6",)))
            print(f"{mname} draw {i} done", flush=True)
        results["ablation"][mname] = per_draw
    # the same draws of the full noisy preset, for the ablation table
    results["ablation"]["noisy"] = results["models"]["noisy"]["per_draw"][:N_ABLATION]

    d = env["device"]
    out = {"results": results, "device": f"{d['platform']}: {d['kind']}"}
    harness.write_results(
        "bench_alignment",
        markdown=markdown(out),
        results=results,
        env=env,
        argv=argv,
        suffix=harness.results_suffix(args.suffix),
        out_dir=args.out_dir,
        echo=True,
    )


def markdown(out) -> str:
    res = out["results"]
    n = res["draws"]
    hdr = "| walk | configuration | orientations | " + " | ".join(PLACEMENTS) + " |"
    sep = "|---|---|---|" + "---|" * len(PLACEMENTS)
    lines = [
        "# Sensor-to-segment alignment on simulated walks",
        "",
        f"{n} simulated subjects (own anthropometrics, gait and uniformly random mounting "
        "rotations each), 2 s standing, 15 m straight walk. Error of `q_sensor_segment`, "
        "degrees, **mean (max)** over the draws. `before`: the previous method; `after`: the "
        "current one (knee hinge fit, pelvis from step-frequency coherence, gyro bias from "
        "standing). `posture_given`: z from standing with the simulated standing posture "
        "given; `upright`: standing assumed upright; `joint_centres`: thigh/shank z through "
        "the fitted joint centres, no posture assumed (the default when `sampling_rate_hz` is "
        "given). "
        "`vqf6`: 6-axis VQF orientations; `true`: the simulator's sensor orientations.",
        "",
        hdr,
        sep,
    ]
    for mname in ("calibrated", "noisy"):
        per = res["models"][mname]["per_draw"]
        for key in per[0]:
            mean, mx = _stats(per, key)
            cname, oname = key.split("|")
            lines.append(
                f"| {mname} | {cname} | {oname} | "
                + " | ".join(f"{a:.2f} ({b:.2f})" for a, b in zip(mean, mx))
                + " |"
            )
    lines += [
        "",
        "## Tilt part of the error (angle between estimated and true segment z axes), mean (max)",
        "",
        hdr,
        sep,
    ]
    for mname in ("calibrated", "noisy"):
        per = res["models"][mname]["per_draw"]
        for key in per[0]:
            if "before" in key:
                continue
            mean, mx = _stats(per, key, "tilt")
            cname, oname = key.split("|")
            lines.append(
                f"| {mname} | {cname} | {oname} | "
                + " | ".join(f"{a:.2f} ({b:.2f})" for a, b in zip(mean, mx))
                + " |"
            )
    pitch = np.array(
        [
            [m["standing_pitch_deg"][p] for p in PLACEMENTS]
            for m in res["models"]["calibrated"]["meta"]
        ]
    )
    lines += [
        "",
        "## The simulated standing posture is not upright",
        "",
        "Pitch of each segment's z axis from the vertical in the simulated quiet standing "
        "(deg, mean (min..max) over draws; knees flexed a few degrees, as the gait generator "
        "keeps `min_knee_flexion_rad` plus margin). This is the error the `upright` assumption "
        "makes on thigh and shank; `joint_centres` does not need the assumption.",
        "",
        "| " + " | ".join(PLACEMENTS) + " |",
        "|" + "---|" * len(PLACEMENTS),
        "| "
        + " | ".join(
            f"{m:.2f} ({lo:.2f}..{hi:.2f})"
            for m, lo, hi in zip(pitch.mean(0), pitch.min(0), pitch.max(0))
        )
        + " |",
        "",
        f"## Noisy preset, one effect off (first {len(res['ablation']['noisy'])} draws, vqf6, "
        "mean (max))",
        "",
        "| sensor model | configuration | " + " | ".join(PLACEMENTS) + " |",
        "|---|---|" + "---|" * len(PLACEMENTS),
    ]
    for mname, per in res["ablation"].items():
        for key in ("after_posture_given|vqf6", "after_joint_centres|vqf6"):
            mean, mx = _stats(per, key)
            lines.append(
                f"| {mname} | {key.split('|')[0]} | "
                + " | ".join(f"{a:.2f} ({b:.2f})" for a, b in zip(mean, mx))
                + " |"
            )
    if "timing" in res:
        tm = res["timing"]
        lines += [
            "",
            f"Timing (default joint-centre alignment, one walk of {tm['n_samples']} samples x 7 "
            f"sensors, {out['device']}): first call {tm['first_call_s']:.1f} s (compile), "
            f"steady state {1e3 * tm['steady_s_min_of_5']:.0f} ms (min of 5).",
        ]
    lines += [
        "",
        "## Heading drift relative to the pelvis (first draw, RMS over walking, deg)",
        "",
        "| walk | orientation | " + " | ".join(PLACEMENTS[1:]) + " | mean |",
        "|---|---|" + "---|" * 7,
    ]
    for w, rows in res["heading_drift"].items():
        for k, d in rows.items():
            lines.append(
                f"| {w} | {k} | "
                + " | ".join(f"{d[p]:.2f}" for p in PLACEMENTS[1:])
                + f" | {d['mean']:.2f} |"
            )
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    main()
