"""Limb-length calibration on simulated subjects: stature ratios vs fitted lengths.

For each subject (sampled anthropometrics: segment lengths a few per cent off the stature
ratios, ``jaxmocap.sim.sample_skeletons``) two walks are simulated with realistic,
uncalibrated MPU6050-like units (the ``mpu6050`` preset: noise, bias, scale and cross-axis
errors, iron, mounting errors, soft-tissue wobble):

- a calibration walk: the 20 m straight walk of clinical protocols (distance known);
- an evaluation walk: a different 30 m straight walk, on which the walked-distance error of
  the chain with stature lengths is compared with that of the fitted lengths.

Lengths are fitted (thigh and shank per side + the pelvis unit's lever arm) from three
sources of orientation/contact, with three likelihoods each:

- sources: ``reference`` (the simulator's segment orientations and contacts: isolates the
  calibration from the orientation pipeline), ``pipeline_sidecar`` (``jaxmocap.process``
  with the true mountings from the sidecar), ``pipeline`` (the default functional alignment);
- likelihoods: ``accel`` (stance no-slip through the pelvis accelerometer, no distance),
  ``distance`` (the known 20 m only), ``accel+distance``.

Reported: leg-length errors (mm) of the stature prior and of each fit; posterior
calibration (fraction of true lengths within 1/2/3 posterior sd: Laplace for every fit, emcee
for ``accel+distance``); the evaluation walk's distance error with each set of lengths.
There is no peer library for this task: the anchor is the stature-ratio default that every
tool uses (Drillis & Contini in Winter 2009).

Run: ``.venv/bin/python benchmarks/bench_limbs.py`` (``--subjects``, default 4; ``--steps``
emcee steps, default 600; the older ``JAXMOCAP_BENCH_LIMBS_N`` and ``JAXMOCAP_BENCH_LIMBS_STEPS``
still set the defaults). Device-agnostic.
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import _harness as harness  # noqa: E402
import numpy as np  # noqa: E402
import optimistix as optx  # noqa: E402

import jaxmocap as jm  # noqa: E402
import jaxmocap.calibrate as cal  # noqa: E402
import jaxmocap.sim as sim  # noqa: E402

SIDECAR_ALIGNMENT = jm.ProcessConfig(alignment=jm.AlignmentConfig(method="sidecar"))

quat_mul = jm.rotations.quat_mul

N = int(os.environ.get("JAXMOCAP_BENCH_LIMBS_N", "4"))  # the default of --subjects
STEPS = int(os.environ.get("JAXMOCAP_BENCH_LIMBS_STEPS", "600"))  # the default of --steps
CAL_M, EVAL_M = 20.0, 30.0
PLACEMENTS = ("pelvis", "thigh_l", "shank_l", "foot_l", "thigh_r", "shank_r", "foot_r")
LEGS = ("thigh_m[l]", "thigh_m[r]", "shank_m[l]", "shank_m[r]")


def reference_data(tr, distance_m=None):
    q = np.stack([np.asarray(tr.reference[f"{p}_q"]) for p in PLACEMENTS], 1)
    st = np.stack([np.asarray(tr.reference[f"contact_{s}"]) for s in "lr"], -1)
    q_ws = np.asarray(quat_mul(q[:, 0], np.asarray(tr.meta["sensor_to_segment"]["pelvis"])))
    return cal.limb_data(
        q,
        st,
        np.asarray(tr.sensors["pelvis"].acc),
        q_ws,
        tr.sampling_rate_hz,
        distance_m=distance_m,
    )


def truth_theta(sk, names):
    out = []
    for n in names:
        f, _, side = n.partition("[")
        v = np.asarray(getattr(sk, f)) if hasattr(sk, f) else None
        if v is None:
            out.append(np.nan)
        else:
            out.append(float(v[0 if side.startswith("l") else 1]) if side else float(v))
    return np.asarray(out)


def net_distance(tr):
    p = np.asarray(tr.reference["pelvis_m"])
    return float(np.linalg.norm(p[-1, :2] - p[0, :2]))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument(
        "--markdown-only",
        action="store_true",
        help="rewrite the .md from the results JSON in --out-dir (no run)",
    )
    ap.add_argument("--subjects", type=int, default=N, help=f"simulated subjects (default {N})")
    ap.add_argument("--steps", type=int, default=STEPS, help=f"emcee steps (default {STEPS})")
    args = harness.add_common_options(ap).parse_args(argv)
    n_subjects, steps = args.subjects, args.steps
    stem = "bench_limbs" + harness.results_suffix(args.suffix)
    if args.markdown_only:
        res, env = harness.read_results(args.out_dir / f"{stem}.json")
        harness.write_markdown(
            args.out_dir / f"{stem}.md", markdown(res["summary"], res["meta"]), env
        )
        return
    env = harness.environment(extra_modules=("optimistix", "emcee"))
    skeletons, heights = sim.sample_skeletons(n_subjects, seed=11)
    # the gait generator's per-subject cadence/stride/step-width sampler (not re-exported)
    from jaxmocap.sim import sample_gait_params

    gaits = sample_gait_params(n_subjects, seed=11)
    rows, timings = [], {"fit_first_s": [], "fit_steady_s": [], "emcee_s_per_step": []}
    for i in range(n_subjects):
        sk, h = skeletons[i], float(heights[i])
        prior = cal.stature_prior(h)
        subj = {"id": f"sim-{i}", "height_m": h}
        t0 = time.perf_counter()
        tr_cal = sim.simulate_walk(
            sk, gaits[i], sim.straight(CAL_M), "mpu6050", seed=100 + i, subject=subj
        )
        tr_eval = sim.simulate_walk(
            sk,
            gaits[(i + 1) % n_subjects],
            sim.straight(EVAL_M),
            "mpu6050",
            seed=200 + i,
            subject=subj,
        )
        res = {
            "pipeline": (jm.process(tr_cal), jm.process(tr_eval)),
            "pipeline_sidecar": (
                jm.process(tr_cal, SIDECAR_ALIGNMENT),
                jm.process(tr_eval, SIDECAR_ALIGNMENT),
            ),
        }
        d_cal = net_distance(tr_cal)
        d_eval = net_distance(tr_eval)
        print(
            f"subject {i}: h={h:.3f} m, simulated+processed in {time.perf_counter() - t0:.0f} s",
            flush=True,
        )
        for source in ("reference", "pipeline_sidecar", "pipeline"):
            for like in ("accel", "distance", "accel+distance"):
                dist = d_cal if "distance" in like else None
                if source == "reference":
                    data = reference_data(tr_cal, dist)
                    data_eval = reference_data(tr_eval)
                else:
                    rc, re_ = res[source]
                    data = cal.limb_data_from_result(tr_cal, rc, distance_m=dist)
                    data_eval = cal.limb_data_from_result(tr_eval, re_)
                model = cal.LimbModel(
                    use_acceleration=(like != "distance"), fit_offset=(like != "distance")
                )
                t1 = time.perf_counter()
                fit = cal.fit_limb_lengths(data, prior, model)
                jax.block_until_ready(fit.theta)
                t_first = time.perf_counter() - t1
                t1 = time.perf_counter()
                jax.block_until_ready(cal.fit_limb_lengths(data, prior, model).theta)
                t_steady = time.perf_counter() - t1
                timings["fit_first_s"].append(t_first)
                timings["fit_steady_s"].append(t_steady)
                names = fit.names
                legs = [names.index(n) for n in LEGS]
                truth = truth_theta(sk, names)[legs]
                est = np.asarray(fit.theta)[legs]
                sd = np.asarray(fit.sd)[legs]
                prior_theta = truth_theta(prior.mean, names)[legs]
                row = {
                    "subject": i,
                    "height_m": h,
                    "source": source,
                    "likelihood": like,
                    "converged": bool(fit.result == optx.RESULTS.successful),
                    "prior_err_mm": (1000 * (prior_theta - truth)).tolist(),
                    "fit_err_mm": (1000 * (est - truth)).tolist(),
                    "laplace_sd_mm": (1000 * sd).tolist(),
                    "acc_rms_m_s2": float(fit.acc_rms_m_s2),
                    "acc_corr_samples": float(np.asarray(fit.model.acc_corr_samples)),
                }
                if like == "accel+distance":
                    t1 = time.perf_counter()
                    post = cal.sample_limb_lengths(data, prior, fit=fit, n_steps=steps, seed=i)
                    timings["emcee_s_per_step"].append((time.perf_counter() - t1) / steps)
                    pm = np.array([post.mean[n] for n in LEGS])
                    ps = np.array([post.std[n] for n in LEGS])
                    row.update(
                        {
                            "emcee_err_mm": (1000 * (pm - truth)).tolist(),
                            "emcee_sd_mm": (1000 * ps).tolist(),
                            "emcee_acceptance": float(post.acceptance_fraction.mean()),
                            "emcee_tau_max": float(np.max(post.autocorr_time)),
                            "emcee_chain_too_short": post.chain_too_short,
                        }
                    )
                    samples = post.samples[:: max(1, len(post.samples) // 100)]
                else:
                    rng = np.random.default_rng(i)
                    samples = rng.multivariate_normal(
                        np.asarray(fit.theta), np.asarray(fit.cov), size=100
                    )
                # evaluation walk: distance with stature, fitted (posterior) and true lengths
                # lengths from the prior / the truth; the lever arm (if fitted) as fitted
                th_prior = truth_theta(prior.mean, names)
                th_true = truth_theta(sk, names)
                nan = np.isnan(th_prior)
                th_prior[nan] = np.asarray(fit.theta)[nan]
                th_true[nan] = np.asarray(fit.theta)[nan]
                pr = cal.propagate_lengths(samples, data_eval, prior, fit.model)
                pr_fixed = cal.propagate_lengths(
                    np.stack([th_prior, th_true]), data_eval, prior, fit.model
                )
                row.update(
                    {
                        "eval_true_distance_m": d_eval,
                        "eval_dist_err_prior_pct": 100 * (pr_fixed.distance_m[0] / d_eval - 1),
                        "eval_dist_err_true_lengths_pct": 100
                        * (pr_fixed.distance_m[1] / d_eval - 1),
                        "eval_dist_err_fit_pct": 100 * (pr.mean["distance_m"] / d_eval - 1),
                        "eval_dist_sd_fit_pct": 100 * pr.std["distance_m"] / d_eval,
                    }
                )
                rows.append(row)
                print(
                    f"  {source:17s} {like:15s} prior {np.round(row['prior_err_mm'], 1)} "
                    f"fit {np.round(row['fit_err_mm'], 1)} sd {np.round(row['laplace_sd_mm'], 1)}"
                    f" | eval dist prior {row['eval_dist_err_prior_pct']:+.2f}% fit "
                    f"{row['eval_dist_err_fit_pct']:+.2f}% true "
                    f"{row['eval_dist_err_true_lengths_pct']:+.2f}%",
                    flush=True,
                )
    summary = summarize(rows)
    meta = {
        "jaxmocap": jm.__file__,
        "jaxmocap_commit": os.environ.get("JAXMOCAP_COMMIT") or _git_head(),
        "n_subjects": n_subjects,
        "emcee_steps": steps,
        "calibration_walk_m": CAL_M,
        "evaluation_walk_m": EVAL_M,
        "sensor_preset": "mpu6050",
        "timing": {k: (float(np.min(v)) if v else None) for k, v in timings.items()},
        "timing_max": {k: (float(np.max(v)) if v else None) for k, v in timings.items()},
        "timing_note": "fit_first_s: first call of a fit (compiles unless an earlier fit had "
        "the same shapes and statics); fit_steady_s: a second call; min (timing) and max "
        "(timing_max) over fits; shared 2-core CPU",
    }
    harness.write_results(
        "bench_limbs",
        markdown=markdown(summary, meta),
        results={"meta": meta, "summary": summary, "rows": rows},
        env=env,
        argv=argv,
        stem=stem,
        out_dir=args.out_dir,
        echo=True,
    )


def _git_head():
    import subprocess

    try:
        out = subprocess.run(
            ["git", "rev-parse", "HEAD"],
            capture_output=True,
            text=True,
            cwd=Path(__file__).parent,
            check=True,
        )
        return out.stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return None


def summarize(rows):
    out = {}
    for source in ("reference", "pipeline_sidecar", "pipeline"):
        for like in ("accel", "distance", "accel+distance"):
            rs = [r for r in rows if r["source"] == source and r["likelihood"] == like]
            if not rs:
                continue
            pe = np.abs(np.array([r["prior_err_mm"] for r in rs]))
            fe = np.array([r["fit_err_mm"] for r in rs])
            sd = np.array([r["laplace_sd_mm"] for r in rs])
            z = np.abs(fe / sd)
            s = {
                "prior_mae_mm": float(pe.mean()),
                "fit_mae_mm": float(np.abs(fe).mean()),
                "fit_bias_mm": float(fe.mean()),
                "laplace_within_1sd": float(np.mean(z < 1)),
                "laplace_within_2sd": float(np.mean(z < 2)),
                "laplace_within_3sd": float(np.mean(z < 3)),
                "converged": int(sum(r["converged"] for r in rs)),
                "n": len(rs),
                "eval_abs_dist_err_prior_pct": float(
                    np.mean([abs(r["eval_dist_err_prior_pct"]) for r in rs])
                ),
                "eval_abs_dist_err_fit_pct": float(
                    np.mean([abs(r["eval_dist_err_fit_pct"]) for r in rs])
                ),
                "eval_abs_dist_err_true_lengths_pct": float(
                    np.mean([abs(r["eval_dist_err_true_lengths_pct"]) for r in rs])
                ),
            }
            if "emcee_err_mm" in rs[0]:
                ee = np.array([r["emcee_err_mm"] for r in rs])
                es = np.array([r["emcee_sd_mm"] for r in rs])
                ze = np.abs(ee / es)
                s.update(
                    {
                        "emcee_mae_mm": float(np.abs(ee).mean()),
                        "emcee_within_1sd": float(np.mean(ze < 1)),
                        "emcee_within_2sd": float(np.mean(ze < 2)),
                        "emcee_within_3sd": float(np.mean(ze < 3)),
                        "emcee_acceptance": float(np.mean([r["emcee_acceptance"] for r in rs])),
                        "emcee_tau_max": float(np.max([r["emcee_tau_max"] for r in rs])),
                        "emcee_chains_too_short": int(sum(r["emcee_chain_too_short"] for r in rs)),
                    }
                )
            out[f"{source}/{like}"] = s
    return out


def markdown(summary, meta):
    lines = [
        "# bench_limbs: limb-length calibration on simulated subjects",
        "",
        f"{meta['n_subjects']} subjects (sampled anthropometrics), uncalibrated `mpu6050` units; "
        f"calibration on a {meta['calibration_walk_m']:.0f} m straight walk, distance error on "
        f"a separate {meta['evaluation_walk_m']:.0f} m walk. Leg lengths: thigh and shank, "
        "left and right (4 per subject). MAE over subjects x 4 lengths; coverage = fraction of "
        "true lengths within k posterior sd.",
        "",
        "| source | likelihood | stature MAE mm | fit MAE mm | fit bias mm | within 1/2/3 sd "
        "(Laplace) | emcee MAE mm, within 1/2/3 sd | eval distance error: stature / fitted / "
        "true lengths |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for k, s in summary.items():
        src, like = k.split("/")
        em = (
            f"{s['emcee_mae_mm']:.1f}; {s['emcee_within_1sd']:.2f}/{s['emcee_within_2sd']:.2f}/"
            f"{s['emcee_within_3sd']:.2f}"
            if "emcee_mae_mm" in s
            else "–"
        )
        lines.append(
            f"| {src} | {like} | {s['prior_mae_mm']:.1f} | {s['fit_mae_mm']:.1f} | "
            f"{s['fit_bias_mm']:+.1f} | {s['laplace_within_1sd']:.2f}/"
            f"{s['laplace_within_2sd']:.2f}/{s['laplace_within_3sd']:.2f} | {em} | "
            f"{s['eval_abs_dist_err_prior_pct']:.2f} % / {s['eval_abs_dist_err_fit_pct']:.2f} % / "
            f"{s['eval_abs_dist_err_true_lengths_pct']:.2f} % |"
        )
    t = meta["timing"]
    tmax = meta.get("timing_max")
    first = (
        f"fit first call up to {tmax['fit_first_s']:.1f} s (compile)"
        if tmax
        else "first calls: not separable in this run (most hit the compile cache of an "
        "earlier fit with the same shapes)"
    )
    lines += [
        "",
        f"Timing: {first}; steady fit "
        f"{t['fit_steady_s']:.3f} s (min over fits, 20 m walk, 11 lengths + lever arm); emcee "
        f"{1000 * (t['emcee_s_per_step'] or float('nan')):.1f} ms per step of 32 walkers "
        "(one jitted, vmapped log posterior call).",
    ]
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    main()
