"""Whole-chain subject fit (``jaxmocap.calibrate.fit_chains``) against the fixed-orientation
fit (``jaxmocap.calibrate.fit_subjects``) on simulated subjects.

For each simulated subject (``jaxmocap.sim.sample_skeletons``: height and per-segment ratios
scattered, uncalibrated ``mpu6050`` units, 50 Hz) two straight walks: a calibration walk of
known length (``CAL_M``) and a held-out walk (another seed, ``EVAL_M``). The sidecar carries
only the measured height (the prior); none of the simulator's mounting truth.

Fits, each over the whole cohort in one compiled call (``lax.map`` over subjects):

- ``fixed``: :func:`jaxmocap.calibrate.fit_subjects`, thigh/shank scales and the adaptive
  threshold over the orientations ``process`` computed once;
- ``chain``: :func:`jaxmocap.calibrate.fit_chains` through filter, stance, kinematics and
  displacement, fitting the same thigh, shank and threshold, from the same known distance;
- ``chain+ref``: the same with the walk's reference pelvis path (the simulator's, as a
  marker system would give it) in the loss, and the heading bias fitted too.

Reported per subject and fit: thigh, shank and foot errors (mm), the held-out walk's fk and
zupt distance errors through ``jaxmocap.process`` with the fitted lengths and threshold, and
the fits' wall times (first call incl. compilation or the persistent cache's load; steady).

Run: ``.venv/bin/python benchmarks/bench_chain_fit.py`` (``--subjects N``, default 3).
Smoke run: ``--subjects 1 --suffix _smoke``. CPU numbers are from a shared 2-core host.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)
_cache = Path.home() / ".cache" / "jaxmocap-tests" / "jax"
jax.config.update("jax_compilation_cache_dir", str(_cache))
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)

import equinox as eqx  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
import optimistix as optx  # noqa: E402

import jaxmocap.calibrate as calib  # noqa: E402
import jaxmocap.sim as sim  # noqa: E402
from jaxmocap._skeleton import skeleton_to_dict  # noqa: E402
from jaxmocap.pipeline import ProcessConfig, bucket_length, process  # noqa: E402

sys.path.insert(0, str(Path(__file__).parent))
import _harness as harness  # noqa: E402
from bench_subject_fit import RATE, _net, _walk  # noqa: E402  (its 50 Hz walks and sidecar)

N = 3
CAL_M, EVAL_M = 8.0, 8.0
# the fixed fit's parameters: a like-for-like comparison (with foot and tau_acc added, the
# distance-only chain fit of one subject ran off to a 6 cm shank in a first run)
CHAIN_FIT = ("thigh_m", "shank_m", "stance_threshold")
CHAIN_REF_FIT = (*CHAIN_FIT, "heading_bias_rad")
NAMES = ("height", "fixed", "chain", "chain+ref")


def _pick(tree, i: int):
    """Subject ``i`` of a cohort pytree."""
    return jax.tree.map(lambda x: x[i], tree)


def _timed(fn):
    t0 = time.perf_counter()
    out = fn()
    jax.block_until_ready(jax.tree.leaves(eqx.filter(out, eqx.is_array)))
    first = time.perf_counter() - t0
    t0 = time.perf_counter()
    out = fn()
    jax.block_until_ready(jax.tree.leaves(eqx.filter(out, eqx.is_array)))
    return out, first, time.perf_counter() - t0


def _eval(trial, h, skeleton, threshold):
    """The held-out walk's (fk, zupt) distance error (%) through process, with ``skeleton``
    in the sidecar and ``threshold`` as the adaptive detector's threshold_frac."""
    cfg = ProcessConfig()
    cfg = eqx.tree_at(lambda c: c.stance.adaptive.threshold_frac, cfg, jnp.asarray(threshold))
    try:
        lengths = skeleton_to_dict(skeleton)
        tr = trial.with_meta(
            subject={"id": "eval", "height_m": float(h), "segment_lengths_m": lengths}
        )
        res = process(tr, cfg, bucket=True)
    except ValueError:  # an implausible fitted skeleton: process refuses it
        return [float("nan"), float("nan")]
    return [100 * (_net(res.displacements[k]) / EVAL_M - 1) for k in ("fk", "zupt")]


def _evaluated(rows: list, name: str) -> int:
    """Subjects whose held-out walk ran (process refuses an implausible fitted skeleton)."""
    return sum(np.isfinite(r["fits"][name]["eval_error_pct"]["fk"]) for r in rows)


def _markdown(summary: dict, rows: list) -> list[str]:
    """The results file's markdown from its JSON's parts."""
    s = summary
    n = s["subjects"]
    names = NAMES
    lines = [
        "# Whole-chain subject fit vs the fixed-orientation fit",
        "",
        f"{n} simulated subjects (`sample_skeletons(seed=31)`, `mpu6050` units, {RATE:g} Hz), "
        f"a {CAL_M:g} m straight calibration walk and a held-out {EVAL_M:g} m walk each; the "
        "sidecar has the height only. `fixed`: `fit_subjects` (thigh/shank scales, threshold, "
        "over `process`'s orientations); `chain`: `fit_chains` through filter, stance, "
        f"kinematics and displacement, fitting {', '.join(CHAIN_FIT)}, from the known distance; "
        "`chain+ref`: the same plus the simulator's reference pelvis path in the loss (as a "
        "marker system would give) and the heading bias. `height`: the prior (height ratios), "
        "no fit. Held-out errors through `jaxmocap.process` with the fitted lengths and "
        "threshold.",
        "",
        "| fit | thigh+shank MAE mm | thigh / shank / foot MAE mm | held-out fk MAE % | "
        "held-out zupt MAE % | held-out evaluated | fit time first / steady s | successful |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for nm in names:
        t = s["time_s"].get(nm)
        tt = "–" if t is None else f"{t['first']:.1f} / {t['steady']:.2f}"
        ok = s["successful"].get(nm)
        lines.append(
            f"| {nm} | {s['thigh_plus_shank_mae_mm'][nm]:.1f} | {s['thigh_mae_mm'][nm]:.1f} / "
            f"{s['shank_mae_mm'][nm]:.1f} / {s['foot_mae_mm'][nm]:.1f} | "
            f"{s['eval_fk_mae_pct'][nm]:.2f} | {s['eval_zupt_mae_pct'][nm]:.2f} | "
            f"{_evaluated(rows, nm)}/{n} | {tt} | "
            f"{'–' if ok is None else f'{ok}/{n}'} |"
        )
    lines += [
        "",
        "Per subject (thigh+shank error mm; held-out fk / zupt error %):",
        "",
        "| subject | height m | " + " | ".join(names) + " |",
        "|---|---|" + "---|" * len(names),
    ]
    for r in rows:
        cells = [
            f"{r['fits'][nm]['thigh_plus_shank_error_mm']:+.1f}; "
            f"{r['fits'][nm]['eval_error_pct']['fk']:+.2f} / "
            f"{r['fits'][nm]['eval_error_pct']['zupt']:+.2f}"
            for nm in names
        ]
        lines.append(f"| {r['subject']} | {r['height_m']:.3f} | " + " | ".join(cells) + " |")
    lines += [
        "",
        "Held-out MAEs are over the subjects whose fitted skeleton `process` accepted "
        "(`held-out evaluated`; `nan` in the table below: a length outside the plausible "
        "range). `chain` equals `fixed`: with the gains at their defaults the chain's segments "
        "are `process`'s (the heading ties and knee zero are a fixed input), the chain's support "
        "is the same, and the threshold has a zero gradient on the simulator (its adaptive "
        "threshold sits at the clip floor), so both minimise the same residuals; its first call "
        "compiles the seven-sensor filter scan under the Jacobian. Both fits are worse than "
        "the height ratios alone on these 8 m walks (the fk distance's own error bounds them, "
        "as in `bench_subject_fit`). `chain+ref` **loses**: "
        "the reference path at 5 cm per sample outweighs the priors, and the chain's own path "
        "error at the true lengths goes into the legs (thigh+shank off by 0.14–0.27 m; two of "
        "three skeletons implausible). The path residual as written (the chain's pelvis against "
        "the reference pelvis, sample by sample) is not a usable calibration target on these "
        "data.",
        "",
        "Identifiability of subject 0 (`ChainFit.note()`):",
        "",
        f"- chain: {rows[0]['fits']['chain']['note']}",
        f"- chain+ref: {rows[0]['fits']['chain+ref']['note']}",
    ]
    return lines


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--subjects", type=int, default=N, help=f"simulated subjects (default {N})")
    ap.add_argument(
        "--markdown-only",
        action="store_true",
        help="rewrite only the markdown from the committed JSON",
    )
    args = harness.add_common_options(ap).parse_args(argv)
    suffix = harness.results_suffix(args.suffix)
    if args.markdown_only:
        out_dir = Path(args.out_dir) if args.out_dir else harness.RESULTS
        res, env0 = harness.read_results(out_dir / f"bench_chain_fit{suffix}.json")
        md = _markdown(res["summary"], res["rows"])
        harness.write_markdown(out_dir / f"bench_chain_fit{suffix}.md", md, env0)
        return
    env = harness.environment(extra_modules=("optimistix", "equinox"))
    n = args.subjects
    skeletons, heights = sim.sample_skeletons(n, seed=31)
    scfg = calib.SubjectFitConfig()
    pcfg = ProcessConfig()
    cal = [_walk(sk, h, CAL_M, 300 + i) for i, (sk, h) in enumerate(zip(skeletons, heights))]
    ev = [_walk(sk, h, EVAL_M, 400 + i) for i, (sk, h) in enumerate(zip(skeletons, heights))]
    pad = bucket_length(max(t.n_samples for t in cal))
    fixed_w, chain_w, ref_w, sp, cp = [], [], [], [], []
    for tr, h in zip(cal, heights):
        res = process(tr, pcfg, bucket=True)
        fixed_w.append(
            calib.stack_walks([calib.prepare_walk(tr, CAL_M, pcfg, result=res, pad_to=pad)])
        )
        chain_w.append(
            calib.prepare_chain_walk(tr, CAL_M, pcfg, result=res, pad_to=pad, reference=False)
        )
        ref_w.append(calib.prepare_chain_walk(tr, CAL_M, pcfg, result=res, pad_to=pad))
        sp.append(calib.subject_prior(scfg, height_m=float(h)))
        cp.append(calib.chain_prior(scfg, height_m=float(h)))
    stack = lambda xs: jax.tree.map(lambda *a: jnp.stack(a), *xs)  # noqa: E731
    ccfg = calib.ChainLossConfig()
    fixed, fixed_t0, fixed_t1 = _timed(lambda: calib.fit_subjects(stack(fixed_w), stack(sp), scfg))
    chain, chain_t0, chain_t1 = _timed(
        lambda: calib.fit_chains(calib.stack_chain_walks(chain_w), stack(cp), ccfg, fit=CHAIN_FIT)
    )
    cref, cref_t0, cref_t1 = _timed(
        lambda: calib.fit_chains(calib.stack_chain_walks(ref_w), stack(cp), ccfg, fit=CHAIN_REF_FIT)
    )
    rows = []
    for i, (sk, h) in enumerate(zip(skeletons, heights)):
        true = {
            "thigh": float(np.mean(np.asarray(sk.thigh_m))),
            "shank": float(np.mean(np.asarray(sk.shank_m))),
            "foot": float(np.mean(np.asarray(sk.foot_m))),
        }
        base = sp[i].skeleton
        y = np.asarray(fixed.params)[i]
        fits = {
            "height": (base, float(scfg.stance_default())),
            "fixed": (_pick(fixed.skeleton, i), float(y[2])),
        }
        for name, f in (("chain", chain), ("chain+ref", cref)):
            p = _pick(f.params, i)
            two = jnp.ones(2)
            skf = dataclasses.replace(
                base, thigh_m=p.thigh_m * two, shank_m=p.shank_m * two, foot_m=p.foot_m * two
            )
            fits[name] = (skf, float(p.stance_threshold))
        row = {"subject": i, "height_m": float(h), "true_m": true, "fits": {}}
        for name, (skf, thr) in fits.items():
            err = {
                k: 1e3 * (float(np.mean(np.asarray(getattr(skf, f"{k}_m")))) - true[k])
                for k in ("thigh", "shank", "foot")
            }
            row["fits"][name] = {
                "error_mm": err,
                "thigh_plus_shank_error_mm": err["thigh"] + err["shank"],
                "threshold_frac": thr,
                "eval_error_pct": dict(zip(("fk", "zupt"), _eval(ev[i], h, skf, thr))),
            }
        for name, f in (("fixed", fixed), ("chain", chain), ("chain+ref", cref)):
            one = _pick(f, i)
            row["fits"][name]["result"] = calib._subject.result_name(one.result)
            row["fits"][name]["steps"] = int(np.asarray(one.steps))
            row["fits"][name]["singular_values"] = np.asarray(one.singular_values).tolist()
            if name != "fixed":
                row["fits"][name]["note"] = one.note()
        rows.append(row)
        print(json.dumps(row, indent=None)[:400], flush=True)
    names = NAMES

    def mae(key, sub=None):
        out = {}
        for nm in names:
            v = [r["fits"][nm][key] if sub is None else r["fits"][nm][key][sub] for r in rows]
            out[nm] = float(np.nanmean(np.abs(v)))
        return out

    summary = {
        "subjects": n,
        "thigh_plus_shank_mae_mm": mae("thigh_plus_shank_error_mm"),
        "thigh_mae_mm": mae("error_mm", "thigh"),
        "shank_mae_mm": mae("error_mm", "shank"),
        "foot_mae_mm": mae("error_mm", "foot"),
        "eval_fk_mae_pct": mae("eval_error_pct", "fk"),
        "eval_zupt_mae_pct": mae("eval_error_pct", "zupt"),
        "time_s": {
            "fixed": {"first": fixed_t0, "steady": fixed_t1},
            "chain": {"first": chain_t0, "steady": chain_t1},
            "chain+ref": {"first": cref_t0, "steady": cref_t1},
        },
        "successful": {
            nm: int(np.sum(np.asarray(f.result == optx.RESULTS.successful)))
            for nm, f in (("fixed", fixed), ("chain", chain), ("chain+ref", cref))
        },
    }
    lines = _markdown(summary, rows)
    harness.write_results(
        "bench_chain_fit",
        markdown=lines,
        results={"summary": summary, "rows": rows},
        env=env,
        argv=argv,
        suffix=suffix,
        out_dir=args.out_dir,
        echo=True,
    )


if __name__ == "__main__":
    main()
