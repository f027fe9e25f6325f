"""Stance detection at any pace: fixed-threshold SHOE against the pace-adaptive detector.

Detectors, run in the same process on the same data (one parameter set each, nothing fitted per
dataset):

- ``shoe_default``: :func:`jaxmocap.gait.shoe_stance` with ``ShoeConfig()`` (threshold 50, no
  per-step minima), the default of ``jaxmocap.pipeline`` before this benchmark;
- ``shoe_step``: the same plus one forced update per 0.6 s window without stance
  (``ShoeConfig(step_window_s=0.6)``, the foot benchmarks' shared set, ``_foot_common.SHOE``);
- ``adaptive``: :func:`jaxmocap.gait.adaptive_stance` (stride period from the gyroscope
  autocorrelation, threshold from the recording's own ``log T`` distribution, one stance per
  stride at the per-stride minimum, pace-scaled durations).

Per dataset: stride (one foot's swing) count against the reference, stance F1 where labels
exist, and the ZUPT trajectory (causal ESKF, ``_foot_common.ZUPT``) from each detector's
stance: final position / loop-closure error, RMSE against VICON, stride length error against
mocap, walked distance. Plus a synthetic pace sweep (``jaxmocap.gait._synthetic.pace_foot``,
slow walk to running, 4 seeds each).

Run: ``.venv/bin/python benchmarks/bench_stance_pace.py`` (~15 min on 2 shared cores).
"""

from __future__ import annotations

import time

import _foot_common as fc
import _harness as harness
import equinox as eqx
import jax.numpy as jnp
import numpy as np

from jaxmocap import gait
from jaxmocap.displacement import foot_strides
from jaxmocap.gait._synthetic import pace_foot
from jaxmocap.io.datasets import gaitmap, ipol, pyshoe, skkinematics, xio

NAME = "bench_stance_pace"
DETECTORS = {
    "shoe_default": gait.ShoeConfig(),
    "shoe_step": fc.SHOE,
    "adaptive": gait.AdaptiveStanceConfig(),
}
_shoe_jit = eqx.filter_jit(gait.shoe_stance)
_adaptive_jit = eqx.filter_jit(gait.adaptive_stance)


def detect(name, acc, gyr, rate) -> np.ndarray:
    cfg = DETECTORS[name]
    acc, gyr = jnp.asarray(acc), jnp.asarray(gyr)
    if name == "adaptive":
        return np.asarray(_adaptive_jit(acc, gyr, float(rate), cfg))
    return np.asarray(_shoe_jit(acc, gyr, float(rate), cfg))


def swings_in(stance, rate, lo, hi, min_swing_s=0.2) -> int:
    """Swings (stance → swing ≥ ``min_swing_s`` → stance) that lie within samples ``[lo, hi]``."""
    runs = fc.stance_runs(stance)
    n = 0
    for (_, b0), (a1, _) in zip(runs[:-1], runs[1:]):
        if (a1 - b0) / rate >= min_swing_s and b0 >= lo and a1 <= hi:
            n += 1
    return n


def dt_of(t, rate):
    return np.diff(t, prepend=t[0] - 1.0 / rate)


def run_pyshoe():
    rows = []
    for f in pyshoe.list_trials(fc.DATA / "pyshoe-vicon"):
        tr = pyshoe.read_trial(f)
        s = tr.sensors["foot_r"]
        acc, gyr, rate = np.asarray(s.acc), np.asarray(s.gyr), tr.sampling_rate_hz
        t = np.asarray(tr.time_s)
        dt = dt_of(t, rate)
        gt = np.asarray(tr.reference["foot_r_m"]).copy()
        gt[:, 1] *= -1.0  # VICON frame mirrored (bench_pyshoe docstring)
        ref = np.asarray(tr.reference["contact_r"]) > 0
        row = {"trial": f.stem, "strides_ref": tr.meta.get("stride_count_manual")}
        for d in DETECTORS:
            st = detect(d, acc, gyr, rate)
            pos = fc.zupt(acc, gyr, st, dt)
            r, tt = fc.rigid_2d(pos[:, :2], gt[:, :2])
            al = fc.apply_2d(r, tt, pos)
            row[d] = {
                "strides": fc.n_swings(st, rate),
                "f1": fc.prf(st, ref)["f1"],
                "final_error_m": float(
                    np.linalg.norm((pos[-1] - pos[0])[:2] - (gt[-1] - gt[0])[:2])
                ),
                "rmse_rigid_m": float(np.sqrt(np.mean(np.sum((al - gt)[:, :2] ** 2, axis=1)))),
            }
        rows.append(row)
        fc.jax.clear_caches()
        print(
            "pyshoe",
            f.stem,
            row["strides_ref"],
            {d: (row[d]["strides"], round(row[d]["f1"], 3)) for d in DETECTORS},
            flush=True,
        )
    return rows


def run_gaitmap():
    import bench_gaitmap as bg

    folder = fc.DATA / "gaitmap-example"
    tr = gaitmap.read_trial(folder, "healthy")
    ref = gaitmap.read_stride_reference(folder)
    events = tr.meta["stride_events"]
    borders = tr.meta["stride_borders"]
    t = np.asarray(tr.time_s)
    rate = tr.sampling_rate_hz
    dt = dt_of(t, rate)
    rows = []
    for foot in ("foot_l", "foot_r"):
        refs = {r["s_id"]: r for r in ref[foot]}
        s = tr.sensors[foot]
        acc, gyr = np.asarray(s.acc), np.asarray(s.gyr)
        row = {"trial": f"healthy {foot}", "strides_ref": len(borders[foot])}
        for d in DETECTORS:
            st = detect(d, acc, gyr, rate)
            pos = fc.zupt(acc, gyr, st, dt)
            errs = [est - rl for _, rl, est in bg.stride_errors(pos, events[foot], refs)]
            row[d] = {
                "strides": fc.n_swings(st, rate),
                "stride_length_mae_cm": 100 * float(np.mean(np.abs(errs))),
                "stride_length_bias_cm": 100 * float(np.mean(errs)),
                "n_ref_strides": len(errs),
            }
        rows.append(row)
        print("gaitmap", foot, row, flush=True)
    return rows


def run_ipol():
    folder = fc.DATA / "ipol-gait-voisard2023"
    rows = []
    for tid in ipol.list_trials(folder):
        tr = ipol.read_trial(tid, folder=folder)
        rate = tr.sampling_rate_hz
        t = np.asarray(tr.time_s)
        dt = dt_of(t, rate)
        w0, w1 = tr.meta["trial_boundaries"]
        lo, hi = w0 - 0.5 * rate, w1 + 0.5 * rate
        for foot in ("foot_l", "foot_r"):
            s = tr.sensors[foot]
            acc, gyr = np.asarray(s.acc), np.asarray(s.gyr)
            row = {"trial": f"{tid} {foot}", "strides_ref": len(tr.meta["footsteps"][foot])}
            for d in DETECTORS:
                st = detect(d, acc, gyr, rate)
                pos = fc.zupt(acc, gyr, st, dt)
                fsd = foot_strides(pos, st, t)
                keep = (fsd.start >= w0 - rate) & (fsd.end <= w1 + rate)
                p0, p1 = pos[w0], pos[min(w1, len(pos) - 1)]
                row[d] = {
                    "strides": swings_in(st, rate, lo, hi),
                    "distance_m": float(np.sum(fsd.length_m[keep])),
                    "end_to_start_m": float(np.linalg.norm(p1[:2] - p0[:2])),
                }
            rows.append(row)
        fc.jax.clear_caches()
        print("ipol", tid, {r["trial"]: r["adaptive"]["strides"] for r in rows[-2:]}, flush=True)
    return rows


def run_xio():
    rows = []
    for path in xio.list_trials(fc.DATA / "xio-gait-tracking-ngimu"):
        tr = xio.read_trial(path)
        foot = next(p for p in tr.sensors if p.startswith("foot"))
        s = tr.sensors[foot]
        acc, gyr, rate = np.asarray(s.acc), np.asarray(s.gyr), tr.sampling_rate_hz
        t = np.asarray(tr.time_s)
        dt = dt_of(t, rate)
        row = {"trial": path.stem, "strides_ref": None}
        for d in DETECTORS:
            st = detect(d, acc, gyr, rate)
            pos = fc.zupt(acc, gyr, st, dt, config=fc.ZuptConfig(level_floor=True))
            fsd = foot_strides(pos, st, t)
            row[d] = {
                "strides": fc.n_swings(st, rate),
                "loop_closure_m": float(np.linalg.norm(pos[-1] - pos[0])),
                "distance_m": float(np.sum(fsd.length_m)),
            }
        rows.append(row)
        fc.jax.clear_caches()
        print("xio", row, flush=True)
    return rows


def run_c3d():
    path = fc.DATA / "scikit-kinematics-sensor-samples" / "LeftFoot-marche01.c3d"
    if not path.exists():
        return []
    tr = skkinematics.read_c3d_imu(path)
    s = tr.sensors["foot_l"]
    acc, gyr, rate = np.asarray(s.acc), np.asarray(s.gyr), tr.sampling_rate_hz
    row = {"trial": "LeftFoot-marche01 (1200 Hz)", "strides_ref": None}
    for d in DETECTORS:
        row[d] = {"strides": fc.n_swings(detect(d, acc, gyr, rate), rate)}
    print("c3d", row, flush=True)
    return [row]


def run_sweep(paces=np.linspace(0.0, 1.0, 6), seeds=range(4)):
    rows = []
    for pace in paces:
        row = {"pace": float(pace), "strides_ref": 12}
        counts = {d: [] for d in DETECTORS}
        for seed in seeds:
            _, acc, gyr, _ = pace_foot(float(pace), seed=seed)
            for d in DETECTORS:
                counts[d].append(fc.n_swings(detect(d, acc, gyr, 200.0), 200.0))
        for d in DETECTORS:
            row[d] = {
                "strides": counts[d],
                "exact_share": float(np.mean(np.array(counts[d]) == 12)),
            }
        rows.append(row)
        print("sweep", row, flush=True)
    return rows


def count_stats(rows, d):
    pairs = [
        (c, r["strides_ref"])
        for r in rows
        if r["strides_ref"] is not None
        for c in np.atleast_1d(r[d]["strides"])  # the sweep has one count per seed
    ]
    if not pairs:
        return None
    e = np.array([a - b for a, b in pairs], float)
    return {
        "exact": float(np.mean(e == 0)),
        "within1": float(np.mean(np.abs(e) <= 1)),
        "mae": float(np.mean(np.abs(e))),
        "found": int(sum(a for a, _ in pairs)),
        "ref": int(sum(b for _, b in pairs)),
    }


def mean_of(rows, d, key):
    return float(np.nanmean([r[d][key] for r in rows]))


def main(argv=None):
    args = fc.options(__doc__, argv)
    env = harness.environment(fc.PEERS)
    for sub in (
        "pyshoe-vicon",
        "gaitmap-example",
        "ipol-gait-voisard2023",
        "xio-gait-tracking-ngimu",
        "scikit-kinematics-sensor-samples",
    ):
        harness.require_data(fc.DATA / sub, NAME)
    t0 = time.perf_counter()
    data = {
        "sweep": run_sweep(),
        "pyshoe": run_pyshoe(),
        "gaitmap": run_gaitmap(),
        "ipol": run_ipol(),
        "xio": run_xio(),
        "c3d": run_c3d(),
    }
    agg = {ds: {d: count_stats(rows, d) for d in DETECTORS} for ds, rows in data.items() if rows}
    pyshoe_fast = [r for r in data["pyshoe"] if r["shoe_default"]["strides"] < r["strides_ref"] - 1]
    result = {
        "detectors": {d: repr(c) for d, c in DETECTORS.items()},
        "zupt": repr(fc.ZUPT),
        "aggregate_counts": agg,
        "pyshoe_fast_trials": [r["trial"] for r in pyshoe_fast],
        "wall_s": time.perf_counter() - t0,
        "data": data,
    }
    dets = list(DETECTORS)
    md = [
        f"# {NAME}: stance at any pace, fixed-threshold SHOE vs pace-adaptive",
        "",
        "Strides = one foot's swings (stance → swing ≥ 0.2 s → stance). Exact / ±1 = share of "
        "recordings (feet) with the stride count equal to / within one of the reference; "
        "found / ref = strides summed. Same data, same process, same ZUPT (causal ESKF, "
        "sampling noise c = 1/2).",
        "",
        "| dataset | detector | exact | ±1 | count MAE | found / ref | quality |",
        "|---|---|---|---|---|---|---|",
    ]

    def quality(ds, d):
        rows = data[ds]
        if ds == "pyshoe":
            return (
                f"F1 {mean_of(rows, d, 'f1'):.3f}, final err "
                f"{mean_of(rows, d, 'final_error_m'):.3f} m, RMSE rigid "
                f"{mean_of(rows, d, 'rmse_rigid_m'):.3f} m (means)"
            )
        if ds == "gaitmap":
            return (
                "stride length MAE "
                + " / ".join(f"{r[d]['stride_length_mae_cm']:.2f}" for r in rows)
                + " cm (L / R), bias "
                + " / ".join(f"{r[d]['stride_length_bias_cm']:.2f}" for r in rows)
                + " cm"
            )
        if ds == "ipol":
            dist = np.array([r[d]["distance_m"] for r in rows])
            e2s = np.array([r[d]["end_to_start_m"] for r in rows])
            return (
                f"distance − 20 m: MAE {np.mean(np.abs(dist - 20)):.2f} m, median "
                f"{np.median(dist) - 20:+.2f} m; end-to-start median {np.median(e2s):.2f} m"
            )
        if ds == "xio":
            return "; ".join(
                f"{r['trial']}: {r[d]['strides']} strides, loop {r[d]['loop_closure_m']:.3f} m, "
                f"{r[d]['distance_m']:.1f} m"
                for r in rows
            )
        if ds == "c3d":
            return f"{rows[0][d]['strides']} strides (no reference)"
        if ds == "sweep":
            return "synthetic, see below"
        return ""

    for ds in ("sweep", "pyshoe", "gaitmap", "ipol", "xio", "c3d"):
        if not data[ds]:
            continue
        for d in dets:
            a = agg[ds][d]
            cnt = (
                "- | - | - | -"
                if a is None
                else f"{a['exact']:.2f} | {a['within1']:.2f} | {a['mae']:.2f} | "
                f"{a['found']} / {a['ref']}"
            )
            md.append(f"| {ds} | {d} | {cnt} | {quality(ds, d)} |")
    md += [
        "",
        "Synthetic pace sweep (12 strides, 4 seeds per pace; pace 0 = slow walk, stride 1.4 s, "
        "1 = running, stride 0.65 s, 0.8 rad/s residual rotation at mid-stance): exact share",
        "",
        "| pace | " + " | ".join(dets) + " |",
        "|---|" + "---|" * len(dets),
    ]
    for r in data["sweep"]:
        md.append(
            f"| {r['pace']:.1f} | " + " | ".join(f"{r[d]['exact_share']:.1f}" for d in dets) + " |"
        )
    md += [
        "",
        f"PyShoe trials where the default finds fewer than ref − 1 strides (running / fast): "
        f"{len(pyshoe_fast)} of {len(data['pyshoe'])}; on those, strides found / ref: "
        + ", ".join(f"{d} {sum(r[d]['strides'] for r in pyshoe_fast)}" for d in dets)
        + f" / {sum(r['strides_ref'] for r in pyshoe_fast)}; mean final error (m): "
        + ", ".join(f"{d} {mean_of(pyshoe_fast, d, 'final_error_m'):.3f}" for d in dets)
        + "; mean RMSE rigid (m): "
        + ", ".join(f"{d} {mean_of(pyshoe_fast, d, 'rmse_rigid_m'):.3f}" for d in dets),
        "",
        f"Per-recording rows in the JSON. Wall {result['wall_s']:.0f} s.",
    ]
    fc.write(NAME, result, md, env=env, args=args, argv=argv)


if __name__ == "__main__":
    main()
