"""Gait events and walked distance on the IPOL reference data (Voisard et al. 2023), 19 subjects.

Data: ``shared/data/ipol-gait-voisard2023`` (AGPL-3.0: read in place, nothing copied), Xsens
MTw Awinda on each foot at 100 Hz, protocol: stand, walk 10 m, U-turn, walk 10 m back, stop.
Reference events: each annotated footstep ``[foot-off, foot-strike]`` (manually checked).

Per subject and foot:

- events from :func:`jaxmocap.gait._events.detect_events` (sagittal angular rate, PCA axis) and,
  for comparison, from the edges of the SHOE zero-velocity mask (foot-flat: late IC, early TO);
  error = detected − annotated (ms) for every annotated event matched to the nearest detection
  within 250 ms; detection rate = matched share; extra detections inside the walking boundaries
  are counted as false positives;
- distance: sum of the ZUPT stride lengths (``foot_strides``, mid-stance to mid-stance) inside
  ``TrialBoundaries`` against the 20 m protocol (the U-turn itself adds a little); the largest
  distance from the start (≈ 10 m) and the end-to-start distance (≈ 0 m, loop closure) too.

Shared parameter set (``_foot_common``): SHOE stance → ZUPT ESKF, float64.

Run: ``.venv/bin/python benchmarks/bench_ipol.py`` (~2 min on 2 cores).
"""

from __future__ import annotations

import _foot_common as fc
import _harness as harness
import numpy as np

from jaxmocap.displacement import foot_strides
from jaxmocap.gait import detect_events
from jaxmocap.io.datasets import ipol

NAME = "bench_ipol"


def match(pred, ref, rate, tol_s=0.25):
    pred = np.asarray(pred)
    pred = np.sort(pred[pred >= 0])
    errs = []
    used = set()
    for r in np.asarray(ref):
        if not pred.size:
            break
        k = int(np.argmin(np.abs(pred - r)))
        if abs(pred[k] - r) <= tol_s * rate:
            errs.append((pred[k] - r) / rate * 1000.0)
            used.add(k)
    return np.asarray(errs), len(used)


def n_in(x, lo, hi) -> int:
    x = np.asarray(x)
    return int(np.sum((x >= lo) & (x <= hi)))


def main(argv=None):
    args = fc.options(__doc__, argv)
    env = harness.environment(fc.PEERS)
    folder = harness.require_data(fc.DATA / "ipol-gait-voisard2023", NAME)
    rows = []
    for tid in ipol.list_trials(folder):
        tr = ipol.read_trial(tid, folder=folder)
        meta = tr.meta
        rate = tr.sampling_rate_hz
        t = np.asarray(tr.time_s)
        dt = np.diff(t, prepend=t[0] - 1.0 / rate)
        w0, w1 = meta["trial_boundaries"]
        row = {"trial": tid, "subject": meta["subject"], "feet": {}}
        for foot in ("foot_l", "foot_r"):
            s = tr.sensors[foot]
            acc, gyr = np.asarray(s.acc), np.asarray(s.gyr)
            st = fc.shoe(acc, gyr, rate)
            fs = np.asarray(meta["footsteps"][foot])
            ev = detect_events(gyr, rate, st)
            lo_w, hi_w = w0 - 0.5 * rate, w1 + 0.5 * rate
            on = np.flatnonzero(st[1:] & ~st[:-1]) + 1
            off = np.flatnonzero(~st[1:] & st[:-1]) + 1
            out = {"annotated_footsteps": int(len(fs))}
            for name, ic, to in (("events", ev.ic, ev.to), ("stance_edges", on, off)):
                e_ic, n_ic = match(ic, fs[:, 1], rate)
                e_to, n_to = match(to, fs[:, 0], rate)
                out[name] = {
                    "ic_error_ms": fc.summary_stats(e_ic),
                    "to_error_ms": fc.summary_stats(e_to),
                    "ic_detection_rate": len(e_ic) / len(fs),
                    "to_detection_rate": len(e_to) / len(fs),
                    "ic_false_positives": max(0, n_in(ic, lo_w, hi_w) - n_ic),
                    "to_false_positives": max(0, n_in(to, lo_w, hi_w) - n_to),
                    "ic_errors_ms": e_ic.tolist(),
                    "to_errors_ms": e_to.tolist(),
                }
            pos = fc.zupt(acc, gyr, st, dt)
            fsd = foot_strides(pos, st, t)
            keep = (fsd.start >= w0 - rate) & (fsd.end <= w1 + rate)
            p0, p1 = pos[w0], pos[min(w1, len(pos) - 1)]
            out["distance"] = {
                "stride_sum_m": float(np.sum(fsd.length_m[keep])),
                "strides": int(np.sum(keep)),
                "max_from_start_m": float(np.max(np.linalg.norm(pos[w0:w1, :2] - p0[:2], axis=1))),
                "end_to_start_m": float(np.linalg.norm(p1[:2] - p0[:2])),
            }
            row["feet"][foot] = out
        rows.append(row)
        f = row["feet"]
        print(
            tid,
            " ".join(
                f"{k}: IC {v['events']['ic_error_ms'].get('median', np.nan):.0f} ms "
                f"TO {v['events']['to_error_ms'].get('median', np.nan):.0f} ms "
                f"dist {v['distance']['stride_sum_m']:.2f} m"
                for k, v in f.items()
            ),
            flush=True,
        )

    def pooled(method, key):
        return np.concatenate(
            [np.asarray(r["feet"][f][method][key]) for r in rows for f in ("foot_l", "foot_r")]
        )

    agg = {}
    for method in ("events", "stance_edges"):
        agg[method] = {
            "ic_error_ms": fc.summary_stats(pooled(method, "ic_errors_ms")),
            "to_error_ms": fc.summary_stats(pooled(method, "to_errors_ms")),
            "ic_detection_rate": float(
                np.mean(
                    [r["feet"][f][method]["ic_detection_rate"] for r in rows for f in r["feet"]]
                )
            ),
            "to_detection_rate": float(
                np.mean(
                    [r["feet"][f][method]["to_detection_rate"] for r in rows for f in r["feet"]]
                )
            ),
            "ic_false_positives": int(
                sum(r["feet"][f][method]["ic_false_positives"] for r in rows for f in r["feet"])
            ),
            "to_false_positives": int(
                sum(r["feet"][f][method]["to_false_positives"] for r in rows for f in r["feet"])
            ),
        }
    dist = np.array([r["feet"][f]["distance"]["stride_sum_m"] for r in rows for f in r["feet"]])
    agg["distance_error_m_vs_20m"] = fc.summary_stats(dist - 20.0)
    agg["distance_error_percent_vs_20m"] = fc.summary_stats((dist - 20.0) / 20.0 * 100)
    agg["max_from_start_m"] = fc.summary_stats(
        [r["feet"][f]["distance"]["max_from_start_m"] for r in rows for f in r["feet"]]
    )
    agg["end_to_start_m"] = fc.summary_stats(
        [r["feet"][f]["distance"]["end_to_start_m"] for r in rows for f in r["feet"]]
    )
    result = {
        "data": "ipol-gait-voisard2023 (AGPL-3.0, read in place), 19 subjects, trial 1",
        "config": {"shoe": repr(fc.SHOE), "zupt": repr(fc.ZUPT)},
        "aggregate": agg,
        "per_trial": rows,
    }
    A = agg
    md = [
        f"# {NAME}: gait events and distance, IPOL (Voisard 2023), {len(rows)} subjects",
        "",
        "Event timing error = detected − annotated (ms), pooled over subjects and feet.",
        "",
        "| method | IC median [IQR] | IC detected | TO median [IQR] | TO detected |"
        " extra IC / TO |",
        "|---|---|---|---|---|---|",
    ]
    for m in ("events", "stance_edges"):
        a = A[m]
        md.append(
            f"| {m} | {a['ic_error_ms']['median']:.0f} [{a['ic_error_ms']['iqr'][0]:.0f}, "
            f"{a['ic_error_ms']['iqr'][1]:.0f}] | {a['ic_detection_rate']:.3f} | "
            f"{a['to_error_ms']['median']:.0f} [{a['to_error_ms']['iqr'][0]:.0f}, "
            f"{a['to_error_ms']['iqr'][1]:.0f}] | {a['to_detection_rate']:.3f} | "
            f"{a['ic_false_positives']} / {a['to_false_positives']} |"
        )
    d = A["distance_error_m_vs_20m"]
    md += [
        "",
        f"Distance (sum of ZUPT stride lengths) − 20 m: mean {d['mean']:.2f} m, median "
        f"{d['median']:.2f} m, MAE {d['mae']:.2f} m "
        f"({A['distance_error_percent_vs_20m']['mae']:.1f} %); max distance from start "
        f"median {A['max_from_start_m']['median']:.2f} m; end-to-start median "
        f"{A['end_to_start_m']['median']:.2f} m.",
        "",
        "| trial | IC median L / R (ms) | TO median L / R (ms) | detected IC L / R |"
        " distance L / R (m) | end-to-start L / R (m) |",
        "|---|---|---|---|---|---|",
    ]
    for r in rows:
        fl, fr = r["feet"]["foot_l"], r["feet"]["foot_r"]
        md.append(
            f"| {r['trial']} | {fl['events']['ic_error_ms'].get('median', np.nan):.0f} / "
            f"{fr['events']['ic_error_ms'].get('median', np.nan):.0f} | "
            f"{fl['events']['to_error_ms'].get('median', np.nan):.0f} / "
            f"{fr['events']['to_error_ms'].get('median', np.nan):.0f} | "
            f"{fl['events']['ic_detection_rate']:.2f} / {fr['events']['ic_detection_rate']:.2f} | "
            f"{fl['distance']['stride_sum_m']:.2f} / {fr['distance']['stride_sum_m']:.2f} | "
            f"{fl['distance']['end_to_start_m']:.2f} / {fr['distance']['end_to_start_m']:.2f} |"
        )
    fc.write(NAME, result, md, env=env, args=args, argv=argv)


if __name__ == "__main__":
    main()
