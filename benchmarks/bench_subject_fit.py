"""Subject calibration on the pipeline's own outputs (``jaxmocap.calibrate.fit_subject``).

For each simulated subject (``jaxmocap.sim.sample_skeletons``: height and per-segment ratios
scattered, realistic uncalibrated ``mpu6050`` units, 50 Hz) two straight walks:

- a calibration walk of known length (``CAL_M``); the subject's measured height is the
  prior (the sidecar carries only ``height_m``: neither the true lengths nor the simulator's
  mountings, ``sensor_to_segment*`` and ``sensor_offset_m``, as ``bench_real_walks`` does);
- an evaluation walk (another seed, ``EVAL_M``).

The fit (Levenberg–Marquardt, thigh/shank scales + the adaptive stance threshold fraction)
uses only ``jaxmocap.process`` outputs of the calibration walk. Reported per subject:
thigh+shank (mean of sides) of the height prior, of the fit and the truth; the standard
error and the identifiability (singular values of the data Jacobian, which parameters the
walk identified); the evaluation walk's fk and zupt distance error with height-based lengths
and with the record applied (``apply_subject``); fit times (first call incl. compilation,
steady call; the cohort in one ``lax.map`` call).

Run: ``.venv/bin/python benchmarks/bench_subject_fit.py`` (``--subjects N``, default 4);
``--kiel``: the real Kiel walks instead (leave-one-walk-out, ``bench_subject_fit_kiel.md``;
needs the shared data). The older ``JAXMOCAP_BENCH_SUBJECT_N`` and
``JAXMOCAP_BENCH_SUBJECT_KIEL=1`` still set the defaults. Smoke run: ``--subjects 1 --suffix
_smoke``. Device-agnostic; CPU numbers here are from a shared 2-core host.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)
_cache = Path.home() / ".cache" / "jaxmocap-tests" / "jax"
jax.config.update("jax_compilation_cache_dir", str(_cache))
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)

import numpy as np  # noqa: E402
import optimistix as optx  # noqa: E402

import jaxmocap.calibrate as calibrate  # noqa: E402
import jaxmocap.sim as sim  # noqa: E402
from jaxmocap.calibrate import _subject as subj  # noqa: E402
from jaxmocap.pipeline import ProcessConfig, process  # noqa: E402
from jaxmocap.sim import straight  # noqa: E402

sys.path.insert(0, str(Path(__file__).parent))
import _harness as harness  # noqa: E402

N = int(os.environ.get("JAXMOCAP_BENCH_SUBJECT_N", "4"))  # the default of --subjects
CAL_M, EVAL_M, RATE, PAD = 15.0, 15.0, 50.0, 1024


def _net(p: np.ndarray) -> float:
    return float(np.linalg.norm(p[-1, :2] - p[0, :2]))


SIM_ONLY_META = ("sensor_to_segment", "sensor_to_segment_nominal", "sensor_offset_m")


def _walk(sk, h, length, seed):
    tr = sim.simulate_walk(sk, None, straight(length), "mpu6050", RATE, seed)
    # the sidecar a lab writes: the measured height only (no true lengths, and none of the
    # simulator's mounting truth: the default standing alignment runs as on real walks)
    meta = tr.meta
    for key in SIM_ONLY_META:
        meta.pop(key, None)
    meta["subject"] = {"id": f"sim-{seed}", "height_m": float(h)}
    return dataclasses.replace(tr, sidecar_json=json.dumps(meta, sort_keys=True))


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--subjects", type=int, default=N, help=f"simulated subjects (default {N})")
    ap.add_argument(
        "--kiel",
        action="store_true",
        default=os.environ.get("JAXMOCAP_BENCH_SUBJECT_KIEL") == "1",
        help="the real Kiel walks instead (bench_subject_fit_kiel.*)",
    )
    args = harness.add_common_options(ap).parse_args(argv)
    suffix = harness.results_suffix(args.suffix)
    out = {"argv": argv, "out_dir": args.out_dir, "echo": True}
    if args.kiel:
        kiel(env=harness.environment(extra_modules=("optimistix",)), **out, suffix=suffix)
        return
    env = harness.environment(extra_modules=("optimistix",))
    n = args.subjects
    skeletons, heights = sim.sample_skeletons(n, seed=13)
    cfg = subj.SubjectFitConfig()
    pcfg = ProcessConfig()
    rows, walks, priors = [], [], []
    t_first = t_steady = None
    for i, (sk, h) in enumerate(zip(skeletons, heights)):
        cal = _walk(sk, h, CAL_M, 100 + i)
        ev = _walk(sk, h, EVAL_M, 200 + i)
        res = process(cal, pcfg, bucket=True)
        w = subj.prepare_walk(cal, CAL_M, pcfg, result=res, pad_to=max(PAD, cal.n_samples))
        prior = subj.subject_prior(cfg, height_m=float(h))
        t0 = time.perf_counter()
        fit = subj.fit_subject([w], prior, cfg)
        jax.block_until_ready(fit.params)
        dt = time.perf_counter() - t0
        if t_first is None:
            t_first = dt
            t0 = time.perf_counter()
            jax.block_until_ready(subj.fit_subject([w], prior, cfg).params)
            t_steady = time.perf_counter() - t0
        rec = calibrate.subject_record(fit, cfg, prior, subject_id=f"sim-{i}", height_m=float(h))
        before = process(ev, ProcessConfig(), bucket=True)
        ev2, pcfg2 = calibrate.apply_subject(ev, ProcessConfig(), rec)
        after = process(ev2, pcfg2, bucket=True)
        true_ts = float(np.mean(np.asarray(sk.thigh_m + sk.shank_m)))
        base = prior.skeleton
        lw = np.asarray(fit.leg_combination_weights)  # (sides, 2) on thigh, shank (m)

        def comb(s, lw=lw):
            return float(np.mean(np.sum(lw * np.stack([s.thigh_m, s.shank_m], -1), -1)))

        rows.append(
            {
                "subject": i,
                "height_m": float(h),
                "true_thigh_plus_shank_m": true_ts,
                "prior_thigh_plus_shank_m": float(np.mean(np.asarray(base.thigh_m + base.shank_m))),
                "fit_thigh_plus_shank_m": float(np.mean(np.asarray(fit.thigh_plus_shank_m))),
                "fit_thigh_plus_shank_sd_m": float(np.mean(np.asarray(fit.thigh_plus_shank_sd_m))),
                "true_thigh_m": float(np.mean(np.asarray(sk.thigh_m))),
                "fit_thigh_m": float(np.mean(np.asarray(fit.skeleton.thigh_m))),
                "true_shank_m": float(np.mean(np.asarray(sk.shank_m))),
                "fit_shank_m": float(np.mean(np.asarray(fit.skeleton.shank_m))),
                "params": np.asarray(fit.params).tolist(),
                "std_err": np.asarray(fit.std_err).tolist(),
                "identified": np.asarray(fit.identified).tolist(),
                "thigh_plus_shank_identified": bool(np.asarray(fit.thigh_plus_shank_identified)),
                "leg_combination_weights": np.mean(lw, 0).tolist(),
                "leg_information_ratio": np.asarray(fit.leg_information_ratio).tolist(),
                "leg_combination_identified": bool(np.asarray(fit.leg_combination_identified)),
                "true_leg_combination_m": comb(sk),
                "prior_leg_combination_m": comb(base),
                "fit_leg_combination_m": float(np.mean(np.asarray(fit.leg_combination_m))),
                "fit_leg_combination_sd_m": float(np.mean(np.asarray(fit.leg_combination_sd_m))),
                "singular_values": np.asarray(fit.singular_values).tolist(),
                "correlation_thigh_shank": float(np.asarray(fit.correlation)[0, 1]),
                "result": subj.result_name(fit.result),
                "steps": int(np.asarray(fit.steps)),
                "cal_fk_prior_m": float(np.asarray(fit.distances_prior_m)[0, 0]),
                "cal_fk_fit_m": float(np.asarray(fit.distances_fit_m)[0, 0]),
                "cal_zupt_m": float(np.asarray(fit.distances_fit_m)[0, 1]),
                "eval_fk_before_m": _net(before.displacements["fk"]),
                "eval_fk_after_m": _net(after.displacements["fk"]),
                "eval_zupt_before_m": _net(before.displacements["zupt"]),
                "eval_zupt_after_m": _net(after.displacements["zupt"]),
                "fit_s": dt,
            }
        )
        walks.append(w)
        priors.append(prior)
        print(json.dumps(rows[-1]), flush=True)

    # the cohort in one compiled call (lax.map over subjects)
    stack = lambda xs: jax.tree_util.tree_map(lambda *a: np.stack(a), *xs)  # noqa: E731
    cohort_w = stack([subj.stack_walks([w]) for w in walks])
    cohort_p = stack(priors)
    t0 = time.perf_counter()
    many = subj.fit_subjects(cohort_w, cohort_p, cfg)
    jax.block_until_ready(many.params)
    t_cohort_first = time.perf_counter() - t0
    t0 = time.perf_counter()
    jax.block_until_ready(subj.fit_subjects(cohort_w, cohort_p, cfg).params)
    t_cohort = time.perf_counter() - t0
    same = float(np.max(np.abs(np.asarray(many.params) - np.array([r["params"] for r in rows]))))
    n_ok = int(np.sum(np.asarray(many.result == optx.RESULTS.successful)))

    def pct(d, length):
        return 100.0 * (d - length) / length

    err_prior = [1e3 * (r["prior_thigh_plus_shank_m"] - r["true_thigh_plus_shank_m"]) for r in rows]
    err_fit = [1e3 * (r["fit_thigh_plus_shank_m"] - r["true_thigh_plus_shank_m"]) for r in rows]
    lc_prior = [1e3 * (r["prior_leg_combination_m"] - r["true_leg_combination_m"]) for r in rows]
    lc_fit = [1e3 * (r["fit_leg_combination_m"] - r["true_leg_combination_m"]) for r in rows]
    fk_b = [pct(r["eval_fk_before_m"], EVAL_M) for r in rows]
    fk_a = [pct(r["eval_fk_after_m"], EVAL_M) for r in rows]
    zu_b = [pct(r["eval_zupt_before_m"], EVAL_M) for r in rows]
    zu_a = [pct(r["eval_zupt_after_m"], EVAL_M) for r in rows]
    mae = lambda x: float(np.mean(np.abs(x)))  # noqa: E731
    summary = {
        "n_subjects": n,
        "cal_m": CAL_M,
        "eval_m": EVAL_M,
        "sampling_rate_hz": RATE,
        "thigh_plus_shank_mae_mm": {"prior": mae(err_prior), "fit": mae(err_fit)},
        "leg_combination_mae_mm": {"prior": mae(lc_prior), "fit": mae(lc_fit)},
        "leg_combination_identified": sum(r["leg_combination_identified"] for r in rows),
        "eval_fk_error_mae_pct": {"height_lengths": mae(fk_b), "fitted": mae(fk_a)},
        "eval_zupt_error_mae_pct": {"default": mae(zu_b), "fitted": mae(zu_a)},
        "fit_first_s": t_first,
        "fit_steady_s": t_steady,
        "cohort_first_s": t_cohort_first,
        "cohort_steady_s": t_cohort,
        "cohort_max_abs_diff_vs_single": same,
        "cohort_successful": n_ok,
    }
    lines = [
        "# bench_subject_fit: subject calibration on the pipeline's own outputs",
        "",
        f"{n} simulated subjects (`sample_skeletons(seed=13)`: height and segment ratios "
        f"scattered), uncalibrated `mpu6050` units at {RATE:g} Hz, default `ProcessConfig`. "
        f"Calibration: one {CAL_M:g} m straight walk, measured height as prior; evaluation: "
        f"another {EVAL_M:g} m walk (other seed). Fitted by `fit_subject` (LM, thigh/shank "
        "scales + the adaptive stance threshold fraction), applied by `apply_subject`.",
        "",
        "| subject | height m | thigh+shank true / prior / fit mm (sd) | identified (thigh, "
        "shank, stance; sum) | singular values | combination the walk fixes (data/prior "
        "information; identified) | its true / prior / fit mm (sd) | eval fk error: height / "
        "fitted | eval zupt error: default / fitted | LM |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r, fb, fa, zb, za in zip(rows, fk_b, fk_a, zu_b, zu_a):
        ident = ", ".join("y" if x else "n" for x in r["identified"])
        ident += "; " + ("y" if r["thigh_plus_shank_identified"] else "n")
        sv = ", ".join(f"{x:.3g}" for x in r["singular_values"])
        wt, ws = r["leg_combination_weights"]
        lc = (
            f"{wt:.2f} thigh + {ws:.2f} shank ({r['leg_information_ratio'][0]:.2f}; "
            f"{'y' if r['leg_combination_identified'] else 'n'})"
        )
        lc_val = (
            f"{1e3 * r['true_leg_combination_m']:.1f} / {1e3 * r['prior_leg_combination_m']:.1f}"
            f" / {1e3 * r['fit_leg_combination_m']:.1f} ({1e3 * r['fit_leg_combination_sd_m']:.1f})"
        )
        lines.append(
            f"| {r['subject']} | {r['height_m']:.3f} | {1e3 * r['true_thigh_plus_shank_m']:.1f}"
            f" / {1e3 * r['prior_thigh_plus_shank_m']:.1f} / "
            f"{1e3 * r['fit_thigh_plus_shank_m']:.1f} ({1e3 * r['fit_thigh_plus_shank_sd_m']:.1f})"
            f" | {ident} | {sv} | {lc} | {lc_val} | {fb:+.2f} % / {fa:+.2f} % | "
            f"{zb:+.2f} % / {za:+.2f} % | {r['result']}, {r['steps']} steps |"
        )
    s = summary
    lines += [
        "",
        f"Thigh+shank MAE: prior (height ratios) {s['thigh_plus_shank_mae_mm']['prior']:.1f} mm, "
        f"fit {s['thigh_plus_shank_mae_mm']['fit']:.1f} mm. The combination each walk fixes "
        f"best (weights above; identified for {s['leg_combination_identified']} of {n}): MAE "
        f"prior {s['leg_combination_mae_mm']['prior']:.1f} mm, fit "
        f"{s['leg_combination_mae_mm']['fit']:.1f} mm. Evaluation-walk fk distance MAE: "
        f"{s['eval_fk_error_mae_pct']['height_lengths']:.2f} % with height-based lengths, "
        f"{s['eval_fk_error_mae_pct']['fitted']:.2f} % fitted; zupt (the default method, "
        f"independent of leg lengths): {s['eval_zupt_error_mae_pct']['default']:.2f} % / "
        f"{s['eval_zupt_error_mae_pct']['fitted']:.2f} %.",
        "",
        "Timing: one subject first call "
        f"{s['fit_first_s']:.1f} s (compilation, or a load from the persistent cache), steady "
        f"{s['fit_steady_s']:.2f} s; the cohort of {n} in one `lax.map` call: first "
        f"{s['cohort_first_s']:.1f} s, steady {s['cohort_steady_s']:.2f} s, "
        f"{s['cohort_successful']}/{n} successful, max |cohort − single| "
        f"{s['cohort_max_abs_diff_vs_single']:.1e}.",
    ]
    harness.write_results(
        "bench_subject_fit",
        markdown=lines,
        results={"summary": summary, "rows": rows},
        env=env,
        suffix=suffix,
        **out,
    )


def _marker_window(trial) -> tuple[int, int, float]:
    """First and last sample the markers saw the pelvis, and its net displacement (m)."""
    p = np.asarray(trial.reference["pelvis_m"], float)
    idx = np.flatnonzero(np.isfinite(p).all(1))
    a, b = int(idx[0]), int(idx[-1])
    return a, b, float(np.linalg.norm(p[b, :2] - p[a, :2]))


def _net_window(p: np.ndarray, a: int, b: int) -> float:
    return float(np.linalg.norm(p[b, :2] - p[a, :2]))


def kiel(*, env: dict, suffix: str, **out) -> None:
    """Kiel Keep Control pp002 (one subject, 3 walks of ~7 m): calibrate on one walk (its
    marker displacement as the known length, the sidecar height as prior), evaluate the
    fk distance of the other two against their markers (``out``: the rest of
    :func:`harness.write_results`' options)."""
    from jaxmocap.io.datasets import kiel as kd
    from jaxmocap.pipeline import bucket_length

    root = harness.require_data(harness.DATA / "kiel-keepcontrol", "Kiel Keep Control")
    trials = {pace: kd.read_trial(root, s, pace) for s, pace in kd.list_trials(root)}
    cfg = subj.SubjectFitConfig()
    pcfg = ProcessConfig()
    pad = bucket_length(max(t.n_samples for t in trials.values()))
    res = {k: process(t, pcfg, bucket=True) for k, t in trials.items()}
    win = {k: _marker_window(t) for k, t in trials.items()}
    height = float(next(iter(trials.values())).meta["subject"]["height_m"])
    prior = subj.subject_prior(cfg, height_m=height)
    rows = []
    for cal_k, cal in trials.items():
        a, b, length = win[cal_k]
        w = subj.prepare_walk(cal, length, pcfg, result=res[cal_k], pad_to=pad, window=(a, b))
        t0 = time.perf_counter()
        fit = subj.fit_subject([w], prior, cfg)
        jax.block_until_ready(fit.params)
        dt = time.perf_counter() - t0
        rec = calibrate.subject_record(fit, cfg, prior, subject_id="pp002", height_m=height)
        for ev_k, ev in trials.items():
            if ev_k == cal_k:
                continue
            ea, eb, el = win[ev_k]
            ev2, pcfg2 = calibrate.apply_subject(ev, pcfg, rec)
            after = process(ev2, pcfg2, bucket=True)
            rows.append(
                {
                    "calibration": cal_k,
                    "evaluation": ev_k,
                    "cal_length_m": length,
                    "eval_length_m": el,
                    "thigh_plus_shank_prior_m": float(
                        np.mean(np.asarray(prior.skeleton.thigh_m + prior.skeleton.shank_m))
                    ),
                    "thigh_plus_shank_fit_m": float(np.mean(np.asarray(fit.thigh_plus_shank_m))),
                    "thigh_plus_shank_sd_m": float(np.mean(np.asarray(fit.thigh_plus_shank_sd_m))),
                    "params": np.asarray(fit.params).tolist(),
                    "singular_values": np.asarray(fit.singular_values).tolist(),
                    "identified": np.asarray(fit.identified).tolist(),
                    "leg_combination_weights": np.mean(
                        np.asarray(fit.leg_combination_weights), 0
                    ).tolist(),
                    "leg_information_ratio": np.asarray(fit.leg_information_ratio).tolist(),
                    "leg_combination_identified": bool(np.asarray(fit.leg_combination_identified)),
                    "result": subj.result_name(fit.result),
                    "cal_fk_prior_m": float(np.asarray(fit.distances_prior_m)[0, 0]),
                    "cal_fk_fit_m": float(np.asarray(fit.distances_fit_m)[0, 0]),
                    "cal_zupt_m": float(np.asarray(fit.distances_fit_m)[0, 1]),
                    "eval_fk_before_m": _net_window(res[ev_k].displacements["fk"], ea, eb),
                    "eval_fk_after_m": _net_window(after.displacements["fk"], ea, eb),
                    "eval_zupt_before_m": _net_window(res[ev_k].displacements["zupt"], ea, eb),
                    "eval_zupt_after_m": _net_window(after.displacements["zupt"], ea, eb),
                    "fit_s": dt,
                }
            )
            print(json.dumps(rows[-1]), flush=True)

    def pct(d, length):
        return 100.0 * (d - length) / length

    lines = [
        "# bench_subject_fit (Kiel): subject calibration on real walks",
        "",
        "Kiel Keep Control pp002 (Noraxon units, 200 Hz, Qualisys markers; one subject, three "
        "~7 m walks at slow / preferred / fast pace), default `ProcessConfig`. Calibration on "
        "one walk: its pelvis-marker displacement (first to last sample the markers saw) as "
        f"the known length, the sidecar height {height:g} m as prior; evaluation on the other "
        "two walks over their marker windows.",
        "",
        "| calibration | evaluation | thigh+shank prior / fit mm (sd) | combination the walk "
        "fixes (data/prior information; identified) | cal fk: prior / fit vs known m | eval fk "
        "error: height / fitted | eval zupt error | LM |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        wt, ws = r["leg_combination_weights"]
        lc = (
            f"{wt:.2f} thigh + {ws:.2f} shank ({r['leg_information_ratio'][0]:.2f}; "
            f"{'y' if r['leg_combination_identified'] else 'n'})"
        )
        lines.append(
            f"| {r['calibration']} | {r['evaluation']} | "
            f"{1e3 * r['thigh_plus_shank_prior_m']:.1f} / {1e3 * r['thigh_plus_shank_fit_m']:.1f}"
            f" ({1e3 * r['thigh_plus_shank_sd_m']:.1f}) | {lc} | {r['cal_fk_prior_m']:.2f} / "
            f"{r['cal_fk_fit_m']:.2f} vs {r['cal_length_m']:.2f} | "
            f"{pct(r['eval_fk_before_m'], r['eval_length_m']):+.2f} % / "
            f"{pct(r['eval_fk_after_m'], r['eval_length_m']):+.2f} % | "
            f"{pct(r['eval_zupt_before_m'], r['eval_length_m']):+.2f} % | {r['result']} |"
        )
    b = [abs(pct(r["eval_fk_before_m"], r["eval_length_m"])) for r in rows]
    a = [abs(pct(r["eval_fk_after_m"], r["eval_length_m"])) for r in rows]
    lines += [
        "",
        f"Evaluation fk distance MAE: {np.mean(b):.2f} % with height-based lengths, "
        f"{np.mean(a):.2f} % with the record of another walk applied ({len(rows)} pairs).",
    ]
    harness.write_results(
        "bench_subject_fit",
        markdown=lines,
        results={"rows": rows},
        env=env,
        stem=f"bench_subject_fit_kiel{suffix}",
        **out,
    )


if __name__ == "__main__":
    main()
