"""Stride length per stride on the gaitmap example walk (2 x 20 m, both feet, 204.8 Hz, mocap).

Data: ``shared/data/gaitmap-example`` (MIT), recording ``healthy``; the reference is gaitmap's
own per-stride mocap heel position (``position_sample.csv``, each stride from mid-stance
``min_vel`` to the next, starting at 0): reference stride length = horizontal norm of its last
sample. Strides are the dataset's (``stride_events``: ``start``/``end`` = mocap mid-stances), so
segmentation does not enter the length error; our own segmentation (``foot_strides`` between
SHOE stance runs) is scored separately by matching each reference stride to ours by its end.

Pipeline (shared parameter set of ``_foot_common``): SHOE stance → ZUPT ESKF per foot (float64)
→ length = horizontal distance between the ZUPT positions at the stride's two mid-stance samples.

Peer: gaitmap is not installed here and was not run (see the report); the issue quotes ~4 cm per
stride for the best tuned open pipeline on comparable data, aim < 3 cm.

Run: ``.venv/bin/python benchmarks/bench_gaitmap.py`` (~30 s on 2 cores).
"""

from __future__ import annotations

import _foot_common as fc
import numpy as np

from jaxmocap.displacement._foot import foot_strides
from jaxmocap.io.datasets import gaitmap

NAME = "bench_gaitmap"


def main():
    folder = fc.DATA / "gaitmap-example"
    tr = gaitmap.read_example(folder, "healthy")
    ref = gaitmap.read_stride_reference(folder)
    events = tr.meta["stride_events"]
    t = np.asarray(tr.time_s)
    rate = tr.sampling_rate_hz
    dt = np.diff(t, prepend=t[0] - 1.0 / rate)
    per_stride, own = [], {}
    timing = {}
    for foot in ("foot_l", "foot_r"):
        s = tr.sensors[foot]
        acc, gyr = np.asarray(s.acc), np.asarray(s.gyr)
        st = fc.shoe(acc, gyr, rate)
        out, first, best = fc.timed(fc._zupt_jit, fc.ZUPT, acc, gyr, st.astype(float), dt)
        pos = np.asarray(out.pos)
        timing[foot] = {"compile_s": first - best, "steady_s": best, "samples": int(t.size)}
        refs = {r["s_id"]: r for r in ref[foot]}
        ours = foot_strides(pos, st, t)
        matched = 0
        for ev in events[foot]:
            r = refs.get(ev["s_id"])
            if r is None:
                continue
            ref_len = float(np.hypot(*r["pos_m"][-1, :2]))
            est = float(np.linalg.norm(pos[ev["end"], :2] - pos[ev["start"], :2]))
            # own segmentation: our stride whose end is nearest the reference end (within 0.3 s)
            k = np.argmin(np.abs(ours.end - ev["end"])) if ours.end.size else -1
            own_len = (
                float(ours.length_m[k])
                if k >= 0
                and abs(ours.end[k] - ev["end"]) < 0.3 * rate
                and abs(ours.start[k] - ev["start"]) < 0.3 * rate
                else float("nan")
            )
            matched += np.isfinite(own_len)
            per_stride.append(
                {
                    "foot": foot,
                    "s_id": int(ev["s_id"]),
                    "start": int(ev["start"]),
                    "end": int(ev["end"]),
                    "ref_length_m": ref_len,
                    "est_length_m": est,
                    "error_m": est - ref_len,
                    "own_segmentation_length_m": own_len,
                    "own_segmentation_error_m": own_len - ref_len,
                }
            )
        own[foot] = {
            "reference_strides": len(events[foot]),
            "own_strides": int(ours.start.size),
            "matched": int(matched),
        }
    err = np.array([p["error_m"] for p in per_stride])
    err_own = np.array([p["own_segmentation_error_m"] for p in per_stride])
    ref_len = np.array([p["ref_length_m"] for p in per_stride])
    straight = ref_len > 1.0  # turning strides (U-turn) are short
    agg = {
        "all": fc.summary_stats(err * 100),
        "straight_ref_gt_1m": fc.summary_stats(err[straight] * 100),
        "turns_ref_le_1m": fc.summary_stats(err[~straight] * 100),
        "own_segmentation_all": fc.summary_stats(err_own * 100),
        "relative_error_percent_all": fc.summary_stats(err / ref_len * 100),
    }
    result = {
        "benchmark": NAME,
        "data": "gaitmap-example 'healthy' (2 x 20 m), per-stride mocap heel position",
        "units": "cm for error statistics",
        "config": {"shoe": repr(fc.SHOE), "zupt": repr(fc.ZUPT)},
        "peer": "none run: gaitmap is not installed (see report)",
        "aggregate_cm": agg,
        "segmentation": own,
        "timing": timing,
        "per_stride": per_stride,
        "versions": fc.versions(),
    }
    md = [
        f"# {NAME}: stride length vs mocap, gaitmap example walk ({len(per_stride)} strides)",
        "",
        "Error = ours − mocap (cm); strides = the dataset's mocap mid-stance to mid-stance.",
        "",
        "| subset | n | MAE | bias | std | RMSE | median |",
        "|---|---|---|---|---|---|---|",
    ]
    for k, v in agg.items():
        if v.get("n", 0) == 0:
            continue
        unit = " (%)" if k.startswith("relative") else ""
        md.append(
            f"| {k}{unit} | {v['n']} | {v['mae']:.2f} | {v['mean']:.2f} | {v['std']:.2f} | "
            f"{v['rmse']:.2f} | {v['median']:.2f} |"
        )
    md += [
        "",
        "Own segmentation (SHOE stance runs): "
        + "; ".join(
            f"{f}: {o['own_strides']} strides found, {o['matched']} of {o['reference_strides']} "
            "reference strides matched"
            for f, o in own.items()
        ),
        "",
        "No peer run (gaitmap not installed). ZUPT steady "
        + ", ".join(f"{f} {v['steady_s']:.3f} s" for f, v in timing.items())
        + f" for {t.size} samples ({result['versions']['device']}).",
    ]
    fc.write(NAME, result, md)


if __name__ == "__main__":
    main()
