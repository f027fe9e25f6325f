"""Stance detection and ZUPT foot trajectories on the PyShoe VICON walks (34 trials, 200 Hz).

Data: ``shared/data/pyshoe-vicon`` (Wagstaff et al. 2020, arXiv:1910.00529), one IMU on the
right shoe, VICON foot position at every IMU sample, zero-velocity labels of five detectors
(each with its threshold optimised *per trial* on the VICON error).

Reference for stance F1: the dataset's own ground truth, ``contact_r`` = the labels of each
trial's best detector (what PyShoe itself treats as ground truth); agreement with each of the five
label sets is reported too (``zv_vicon`` is the only one not derived from the IMU).

Trajectory RMSE (horizontal, m) against VICON, two alignments of our ENU solution:

- ``start``: what a user gets — position offset at the first sample and the heading rotation that
  best maps the first two strides (up to the end of the second zero-velocity run after the first
  swing) onto the reference, nothing fitted after that;
- ``rigid``: the least-squares rigid 2-D transform of the whole trajectory.

Frame handedness: the VICON x-y plane of these files is a mirror image of the right-handed ENU
solution (one proper rotation leaves ~1.5 m RMSE, a reflection y → −y then a rotation ~5 cm, on
every trial). A reflection is an exact symmetry of inertial navigation, so the data cannot say
whether the VICON frame or the IMU axes are left-handed; the reference is mirrored once (fixed
``y → −y``, not fitted) before alignment; the per-trial proper-rotation RMSE is in the JSON.

Foot INS variants (same stance): the causal ZUPT ESKF with white noise (the previous parameter
set), the RTS smoother on it, the RTS smoother with the sampling noise at ``c = ½``
(``_foot_common.ZUPT_SMOOTH``), and the causal filter and the RTS smoother with the sampling-noise
factor calibrated per trial from its own ZUPT innovations (``_foot_common.calibrated``; the
headline, as in ``bench_gaitmap``).

Stride count: swing phases (stance → swing ≥ 0.2 s → stance) of our SHOE mask against the
dataset's manual count ``nGT``.

Run: ``.venv/bin/python benchmarks/bench_pyshoe.py [--max-trials N]`` (~12 min on 2 cores).
"""

from __future__ import annotations

import time

import _foot_common as fc
import _harness as harness
import numpy as np

from jaxmocap.displacement import FusedConfig
from jaxmocap.io.datasets import pyshoe

NAME = "bench_pyshoe"
# foot INS variants (same stance); "" = the headline (RTS smoother + sampling noise), keys of the
# per-trial rows are f"{detector}{suffix}_..."
# a config, or ("calibrated", fields): sampling-noise factor from the trial's own ZUPT
# innovations (fc.calibrated), for the stance the row uses
INS = {
    "": ("RTS smoother + calibrated sampling noise", ("calibrated", {"smoother": True})),
    "_causal_cal": ("causal ESKF + calibrated sampling noise", ("calibrated", {})),
    "_half_rts": ("RTS smoother + sampling noise c=1/2", fc.ZUPT_SMOOTH),
    "_white_rts": ("RTS smoother, white noise", fc.ZuptConfig(smoother=True)),
    "_white": ("causal ESKF, white noise (before)", fc.ZUPT_WHITE),
    # FusedConfig's own foot INS: accelerometer and gyroscope bias states (process() no longer
    # uses them: one ZUPT config, DisplacementConfig.zupt, chosen on the real walks)
    "_bias": ("causal ESKF, white noise + bias states (FusedConfig's)", FusedConfig().zupt),
}


def align_start(pos, gt, stance):
    """Offset at sample 0 and heading fitted on the first two strides only."""
    runs = fc.stance_runs(stance)
    end = runs[min(2, len(runs) - 1)][1] if len(runs) > 1 else len(pos)
    p0, g0 = pos[0, :2], gt[0, :2]
    src = pos[:end, :2] - p0
    dst = gt[:end, :2] - g0
    # rotation only about the start point: Kabsch with the start fixed
    h = src.T @ dst
    ang = np.arctan2(h[0, 1] - h[1, 0], h[0, 0] + h[1, 1])
    c, s = np.cos(ang), np.sin(ang)
    r = np.array([[c, -s], [s, c]])
    return fc.apply_2d(r, g0 - r @ p0, pos)


def rmse_2d(a, b):
    return float(np.sqrt(np.mean(np.sum((a[:, :2] - b[:, :2]) ** 2, axis=1))))


def main(argv=None):
    args = fc.options(
        __doc__,
        argv,
        add=lambda ap: ap.add_argument("--max-trials", type=int, default=None),
    )
    env = harness.environment(fc.PEERS)
    files = pyshoe.list_trials(harness.require_data(fc.DATA / "pyshoe-vicon", NAME))[
        : args.max_trials
    ]
    rows = []
    compile_s, steady_s, samples = [], [], 0
    t_all = time.perf_counter()
    for f in files:
        tr = pyshoe.read_trial(f)
        s = tr.sensors["foot_r"]
        acc, gyr = np.asarray(s.acc), np.asarray(s.gyr)
        rate = tr.sampling_rate_hz
        t = np.asarray(tr.time_s)
        dt = np.diff(t, prepend=t[0] - 1.0 / rate)
        gt = np.asarray(tr.reference["foot_r_m"]).copy()
        gt[:, 1] *= -1.0  # mirror (see the module docstring)
        ref = np.asarray(tr.reference["contact_r"]) > 0
        st_shoe = fc.shoe(acc, gyr, rate)
        st_paper = fc.paper(acc, rate)
        row = {"trial": f.stem, "samples": int(t.size), "best_detector": tr.meta["best_detector"]}
        for name, st in (("shoe", st_shoe), ("paper", st_paper)):
            row[f"{name}_vs_ref"] = fc.prf(st, ref)
            row[f"{name}_vs"] = {
                d: fc.prf(st, np.asarray(tr.reference[f"zv_{d}"]) > 0) for d in pyshoe.DETECTORS
            }
        for det, st in (("shoe", st_shoe), ("paper", st_paper), ("ref_labels", ref)):
            for suffix, (_, zcfg) in INS.items():
                name = det + suffix
                if isinstance(zcfg, tuple):
                    zcfg, fit = fc.calibrated(acc, gyr, st, dt, **zcfg[1])
                    row[f"{det}_sampling_noise_c"] = float(fit.c)
                if det == "shoe" and suffix == "":
                    out, first, best = fc.timed(
                        fc._zupt_jit, zcfg, acc, gyr, st.astype(float), dt, repeats=2
                    )
                    pos = np.asarray(out.pos)
                    compile_s.append(first - best)
                    steady_s.append(best)
                    samples += t.size
                else:
                    pos = fc.zupt(acc, gyr, st, dt, config=zcfg)
                r, tt = fc.rigid_2d(pos[:, :2], gt[:, :2])
                gt_m = gt.copy()
                gt_m[:, 1] *= -1.0
                r2, t2 = fc.rigid_2d(pos[:, :2], gt_m[:, :2])
                row[f"{name}_rmse_start_m"] = rmse_2d(align_start(pos, gt, st), gt)
                row[f"{name}_rmse_rigid_m"] = rmse_2d(fc.apply_2d(r, tt, pos), gt)
                row[f"{name}_rmse_rigid_unmirrored_m"] = rmse_2d(fc.apply_2d(r2, t2, pos), gt_m)
                row[f"{name}_final_error_m"] = float(
                    np.linalg.norm((pos[-1] - pos[0])[:2] - (gt[-1] - gt[0])[:2])
                )
        row["strides_manual"] = tr.meta.get("stride_count_manual")
        row["strides_shoe"] = fc.n_swings(st_shoe, rate)
        row["strides_paper"] = fc.n_swings(st_paper, rate)
        row["strides_ref_labels"] = fc.n_swings(ref, rate)
        row["path_length_vicon_m"] = float(
            np.sum(np.linalg.norm(np.diff(gt[:, :2], axis=0), axis=1))
        )
        rows.append(row)
        # every trial length compiles its own executables (6 INS configurations): free them, a
        # full run otherwise ran the host out of memory in LLVM
        fc.jax.clear_caches()
        f1s, f1p = row["shoe_vs_ref"]["f1"], row["paper_vs_ref"]["f1"]
        rs, rr = row["shoe_rmse_start_m"], row["shoe_rmse_rigid_m"]
        print(
            f"{f.stem}: F1 shoe {f1s:.3f} paper {f1p:.3f}"
            f" | RMSE shoe start {rs:.3f} rigid {rr:.3f}"
            f" (ref labels {row['ref_labels_rmse_rigid_m']:.3f}) | strides {row['strides_shoe']}"
            f"/{row['strides_manual']}",
            flush=True,
        )

    def col(key, sub=None):
        return np.array([r[key][sub] if sub else r[key] for r in rows], float)

    agg = {}
    for det in ("shoe", "paper"):
        agg[det] = {
            "f1_vs_ref": fc.summary_stats(col(f"{det}_vs_ref", "f1")),
            "precision_vs_ref": fc.summary_stats(col(f"{det}_vs_ref", "precision")),
            "recall_vs_ref": fc.summary_stats(col(f"{det}_vs_ref", "recall")),
            "f1_vs": {
                d: float(np.nanmean([r[f"{det}_vs"][d]["f1"] for r in rows]))
                for d in pyshoe.DETECTORS
            },
        }
    for det in ("shoe", "paper", "ref_labels"):
        for suffix in INS:
            for k in ("rmse_start_m", "rmse_rigid_m", "rmse_rigid_unmirrored_m", "final_error_m"):
                agg.setdefault(det + suffix, {})[k] = fc.summary_stats(col(f"{det}{suffix}_{k}"))
        diff = col(f"strides_{det}") - col("strides_manual")
        agg[det]["stride_count_error"] = fc.summary_stats(diff)
        agg[det]["stride_count_exact_share"] = float(np.mean(diff == 0))
        agg[det]["stride_count_within1_share"] = float(np.mean(np.abs(diff) <= 1))
    result = {
        "data": "pyshoe-vicon (Wagstaff et al. 2020), foot_r, 200 Hz",
        "n_trials": len(rows),
        "config": {
            "shoe": repr(fc.SHOE),
            "paper": repr(fc.PAPER),
            "zupt": {suffix or "headline": [n, repr(c)] for suffix, (n, c) in INS.items()},
            "sampling_noise_c_shoe": fc.summary_stats(col("shoe_sampling_noise_c")),
            "sampling_noise_c_ref_labels": fc.summary_stats(col("ref_labels_sampling_noise_c")),
        },
        "reference_labels": (
            "contact_r = labels of each trial's best detector (PyShoe's ground truth)"
        ),
        "vicon_frame": "mirrored y -> -y before alignment (fixed, see docstring)",
        "timing": {
            "zupt_compile_s_median": float(np.median(compile_s)),
            "zupt_steady_s_total": float(np.sum(steady_s)),
            "zupt_samples_per_s": float(samples / np.sum(steady_s)),
            "wall_s": time.perf_counter() - t_all,
        },
        "aggregate": agg,
        "per_trial": rows,
    }
    A = agg
    md = [
        f"# {NAME}: PyShoe VICON, {len(rows)} walks (foot_r, 200 Hz)",
        "",
        "Stance vs the dataset's ground-truth labels (best detector per trial); RMSE horizontal vs "
        "VICON (mean over trials, median in brackets).",
        "",
        "| detector | foot INS | F1 | precision | recall | RMSE start-aligned (m) |"
        " RMSE rigid (m) | final err (m) | strides exact / ±1 |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for det in ("shoe", "paper", "ref_labels"):
        f1 = "-" if det == "ref_labels" else f"{A[det]['f1_vs_ref']['mean']:.3f}"
        pr = "-" if det == "ref_labels" else f"{A[det]['precision_vs_ref']['mean']:.3f}"
        rc = "-" if det == "ref_labels" else f"{A[det]['recall_vs_ref']['mean']:.3f}"
        for suffix, (ins_name, _) in reversed(INS.items()):
            a = A[det + suffix]
            md.append(
                f"| {det} | {ins_name} | {f1} | {pr} | {rc} | {a['rmse_start_m']['mean']:.3f} "
                f"({a['rmse_start_m']['median']:.3f}) | {a['rmse_rigid_m']['mean']:.3f} "
                f"({a['rmse_rigid_m']['median']:.3f}) | {a['final_error_m']['mean']:.3f} | "
                f"{A[det]['stride_count_exact_share']:.2f} / "
                f"{A[det]['stride_count_within1_share']:.2f} |"
            )
    md += [
        "",
        "Previous committed results (causal ESKF, white noise; reproduced by those rows): shoe "
        "start-aligned 0.225 (0.110), rigid 0.114 (0.084), final 0.223 m; paper 7.651 / 5.768 / "
        "6.269 m; ref_labels 0.188 / 0.080 / 0.102 m.",
        "",
        "Calibrated sampling-noise factor c over the trials (SHOE stance): median "
        f"{result['config']['sampling_noise_c_shoe']['median']:.3f}, IQR "
        f"{result['config']['sampling_noise_c_shoe']['iqr'][0]:.3f}-"
        f"{result['config']['sampling_noise_c_shoe']['iqr'][1]:.3f} (gaitmap: ~0.39).",
    ]
    md += [
        "",
        "Mean F1 against each label set: "
        + "; ".join(
            f"{det}: " + ", ".join(f"{d} {v:.3f}" for d, v in A[det]["f1_vs"].items())
            for det in ("shoe", "paper")
        ),
        "",
        f"ZUPT: compile {result['timing']['zupt_compile_s_median']:.2f} s (median per trial "
        f"length), steady {result['timing']['zupt_samples_per_s'] / 1e3:.0f} k samples/s "
        f"({env['device']['platform']}).",
        "",
        "Per trial (RMSE in m; foot INS = RTS smoother + sampling noise, the causal white-noise "
        "filter in brackets):",
        "",
        "| trial | best det | F1 shoe | F1 paper | RMSE shoe start | RMSE shoe rigid |"
        " RMSE ref-labels rigid | strides shoe / manual |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        md.append(
            f"| {r['trial']} | {r['best_detector']} | {r['shoe_vs_ref']['f1']:.3f} | "
            f"{r['paper_vs_ref']['f1']:.3f} | {r['shoe_rmse_start_m']:.3f} "
            f"({r['shoe_white_rmse_start_m']:.3f}) | {r['shoe_rmse_rigid_m']:.3f} "
            f"({r['shoe_white_rmse_rigid_m']:.3f}) | {r['ref_labels_rmse_rigid_m']:.3f} "
            f"({r['ref_labels_white_rmse_rigid_m']:.3f}) | "
            f"{r['strides_shoe']} / {r['strides_manual']} |"
        )
    fc.write(NAME, result, md, env=env, args=args, argv=argv)


if __name__ == "__main__":
    main()
