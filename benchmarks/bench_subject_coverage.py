"""Coverage of the subject posterior's 90 % credible intervals over simulated subjects.

For each simulated subject (``jaxmocap.sim.sample_skeletons(seed=1313)``: height and
per-segment ratios scattered, left/right asymmetry), one straight walk of known length
(``ROUTE_M``, 50 Hz, realistic uncalibrated ``mpu6050`` units); the sidecar carries only the
measured height (none of the simulator's lengths or mountings: the default standing
alignment runs as on real walks). Everything the posterior sees is ``jaxmocap.process``'s
output (``prepare_walk``), never the reference columns. Per subject: ``fit_subject`` (the MAP),
``subject_posterior`` (emcee, 32 walkers × 3000 steps), and whether each 90 % interval
contains the truth:

- leg = thigh + shank, mean of the two sides (what one straight walk identifies), and
  per side;
- thigh and shank scales (the model's single scale per segment against the mean over sides
  of true / prior length; not identified by one walk: their intervals are mostly the prior's);
- for comparison, the fit's Laplace interval of the leg (MAP ± 1.645 Gauss–Newton sd).

Diagnostic of a miss: the fk distance at the *true* lengths against the route length (the
per-walk error the likelihood states as ``distance_sd_frac`` = 2 %).

Three settings, each subject fitted and sampled under all: ``stated`` (the documented
default: the fk residual zero-mean Gaussian, ``distance_sd_frac`` = 2 %); ``learned_t`` (the
fk distance error model of ``jaxmocap.calibrate.fit_fk_error_model``: a Student-t whose
location, scale and degrees of freedom are the maximum-likelihood fit to the fk error at the
true lengths of a *disjoint* calibration cohort of ``N_CAL`` simulated subjects,
``sample_skeletons(seed=2626)``, other walk seeds; never the subjects whose coverage is
reported; written to ``calibration/fk_distance_error.toml`` with its provenance); and
``learned_t_prior3``, the same likelihood with the prior's ``length_cv`` at the simulated
population's 3 % instead of the documented 4 % (a calibration check needs truths drawn from
the prior; with the 4 % prior the prior's own interval holds the truth for ~97 %).

Simulations are cached under ``~/.cache/jaxmocap-bench/subject_coverage``. Results are
written every few subjects, with the number that ran: a partial run reports itself as such.

Run: ``.venv/bin/python benchmarks/bench_subject_coverage.py`` (``--subjects``, default 100;
``--calibration-subjects``, default 30). In two phases, so that the sampling can use worker
processes: ``--prepare DIR`` (simulation, ``process``, ``prepare_walk``, the fk errors at the
true lengths, written to ``DIR/bundle.pkl.gz``), then ``--from DIR --workers 2`` (the error
models, every fit and posterior). The older environment variables still set the defaults
(``JAXMOCAP_BENCH_COVERAGE_N``, ``_NCAL``, ``_PREPARE``, ``_FROM``, ``_WORKERS``). The learned
error model goes to ``calibration/fk_distance_error.toml`` only from a run that writes the
committed results (default ``--out-dir`` and no ``--suffix``); any other run writes it beside
its results (``--fk-model-out`` chooses). Smoke run: ``--subjects 1 --calibration-subjects 10
--suffix _smoke``. Device-agnostic; the numbers committed are from a shared 2-core CPU.
"""

from __future__ import annotations

import argparse
import dataclasses
import gzip
import json
import os
import pickle
import re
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

import jaxmocap as jm  # noqa: E402
from jaxmocap.calibrate import _subject as subj  # noqa: E402
from jaxmocap.calibrate import _subject_posterior as sp  # noqa: E402
from jaxmocap.calibrate import fit_fk_error_model, write_fk_error_model  # noqa: E402
from jaxmocap.pipeline import ProcessConfig, process  # noqa: E402

sys.path.insert(0, str(Path(__file__).parent))
import _harness as harness  # noqa: E402

SIM_CACHE = Path.home() / ".cache" / "jaxmocap-bench" / "subject_coverage"
N = int(os.environ.get("JAXMOCAP_BENCH_COVERAGE_N", "100"))  # default of --subjects
ROUTE_M, RATE, PAD, SENSORS, SEED = 10.0, 50.0, 1024, "mpu6050", 1313
N_WALKERS, N_STEPS = 32, 3000
WRITE_EVERY = 5
# the default of --calibration-subjects, and the calibration cohort's seed
N_CAL, CAL_SEED = int(os.environ.get("JAXMOCAP_BENCH_COVERAGE_NCAL", "30")), 2626
SIM_RATIO_SD = 0.03  # sample_skeletons' default spread of the segment ratios
POOL, CAL_POOL = 100, 30  # cohorts are drawn at these sizes at least (see _cohort)
PREPARE = os.environ.get("JAXMOCAP_BENCH_COVERAGE_PREPARE")  # default of --prepare
FROM = os.environ.get("JAXMOCAP_BENCH_COVERAGE_FROM")  # default of --from
WORKERS = int(os.environ.get("JAXMOCAP_BENCH_COVERAGE_WORKERS", "1"))  # default of --workers
FK_MODEL_PATH = Path(__file__).resolve().parents[1] / "calibration" / "fk_distance_error.toml"
Z90 = 1.6448536269514722
SIM_ONLY_META = ("sensor_to_segment", "sensor_to_segment_nominal", "sensor_offset_m")


def _walk(i: int, sk, h: float, tag: int = SEED, walk_seed: int | None = None):
    """Subject ``i``'s walk, simulated once and cached (the simulator is deterministic in its
    arguments; the key names all of them)."""
    SIM_CACHE.mkdir(parents=True, exist_ok=True)
    ws = 100 + i if walk_seed is None else walk_seed
    key = SIM_CACHE / f"s{tag}_{i:04d}_{ROUTE_M:g}m_{RATE:g}hz_{SENSORS}_w{ws}.pkl"
    import jaxmocap.sim as sim  # the simulator (MuJoCo) only where walks are prepared
    from jaxmocap.sim import straight

    tr = None
    if key.exists():
        with key.open("rb") as f:
            tr = pickle.load(f)
        # the key names the subject's index, not its lengths: a walk simulated for another
        # draw of the cohort (sample_skeletons(n) differs between n) is simulated again
        lr = tr.meta.get("subject", {}).get("segment_lengths_lr_m", {})
        want = {k: np.asarray(getattr(sk, f"{k}_m"), float) for k in ("thigh", "shank")}
        if not all(np.allclose(lr.get(k, np.nan), v, rtol=0, atol=1e-9) for k, v in want.items()):
            tr = None
    if tr is None:
        tr = sim.simulate_walk(sk, None, straight(ROUTE_M), SENSORS, RATE, ws)
        with key.open("wb") as f:
            pickle.dump(tr, f)
    meta = tr.meta
    for k in SIM_ONLY_META:
        meta.pop(k, None)
    meta["subject"] = {"id": f"sim-{i}", "height_m": float(h)}
    return dataclasses.replace(tr, sidecar_json=json.dumps(meta, sort_keys=True))


_fk_at = eqx.filter_jit(sp._fk_vectors)


def _inside(lo_hi, x) -> bool:
    return bool(lo_hi[0] <= x <= lo_hi[1])


def _rate(rows, key) -> dict:
    hits = [r[key] for r in rows]
    n = len(hits)
    p = float(np.mean(hits)) if n else float("nan")
    # binomial standard error of the coverage estimate
    se = float(np.sqrt(p * (1 - p) / n)) if n else float("nan")
    return {"coverage": p, "se": se, "hits": int(np.sum(hits)), "n": n}


def _summarise(rows) -> dict:
    keys = {
        "leg (thigh+shank, mean of sides)": "cov_leg",
        "leg left": "cov_leg_l",
        "leg right": "cov_leg_r",
        "thigh_scale": "cov_thigh",
        "shank_scale": "cov_shank",
        "leg, Laplace interval of the fit": "cov_leg_laplace",
    }
    n = len(rows)
    arr = lambda k: np.array([r[k] for r in rows], float)  # noqa: E731
    leg_err = 1e3 * (arr("leg_mean_m") - arr("true_leg_m"))
    leg_sd = 1e3 * arr("leg_sd_m")
    width = 1e3 * np.array([r["leg_ci90_m"][1] - r["leg_ci90_m"][0] for r in rows])
    prior_width = 1e3 * 2 * Z90 * arr("leg_prior_sd_m")
    prior_err = 1e3 * (arr("prior_leg_m") - arr("true_leg_m"))
    return {
        "distance_sd_frac": rows[0]["distance_sd_frac"] if rows else None,
        "fk_model": rows[0]["fk_model"] if rows else None,
        "leg_ci90_width_mm_mean": float(width.mean()) if n else None,
        "prior_leg_ci90_width_mm_mean": float(prior_width.mean()) if n else None,
        "leg_width_over_prior_median": float(np.median(width / prior_width)) if n else None,
        "prior_leg_mae_mm": float(np.mean(np.abs(prior_err))) if n else None,
        "coverage_90": {name: _rate(rows, k) for name, k in keys.items()},
        "leg_error_mm": {"mean": float(leg_err.mean()), "sd": float(leg_err.std(ddof=1))}
        if n > 1
        else None,
        "leg_mae_mm": float(np.mean(np.abs(leg_err))) if n else None,
        "leg_posterior_sd_mm_mean": float(leg_sd.mean()) if n else None,
        "leg_z_sd": float((leg_err / leg_sd).std(ddof=1)) if n > 1 else None,
        "chains_too_short": int(sum(r["chain_too_short"] for r in rows)),
        "fits_unsuccessful": int(sum(r["fit_result"] != "successful" for r in rows)),
        "methods": sorted({r["method"] for r in rows}),
        "acceptance_fraction_mean": float(arr("acceptance_fraction_mean").mean()) if n else None,
        "autocorr_time_max_median": float(np.median([max(r["autocorr_time"]) for r in rows]))
        if n
        else None,
        "stance_threshold_sd_over_prior_median": float(
            np.median([r["params_std"][2] / 0.25 for r in rows])
        )
        if n
        else None,
        "thigh_shank_correlation_median": float(np.median(arr("thigh_shank_correlation")))
        if n
        else None,
    }


def _write(rows_by, fk_err, cal, timing, command, done: bool, *, n_planned, out) -> None:
    """The results files of the subjects so far (``out``: ``env``, ``argv``, ``stem``,
    ``out_dir`` for :func:`harness.write_results`)."""
    n = len(fk_err)
    settings = {k: _summarise(v) for k, v in rows_by.items()}
    fe = np.asarray(fk_err, float)
    diag = _diagnostics(rows_by[next(iter(rows_by))]) if n > 2 else None
    summary = {
        "n_subjects_run": n,
        "n_subjects_planned": n_planned,
        "complete": done and n == n_planned,
        "route_m": ROUTE_M,
        "sampling_rate_hz": RATE,
        "sensors": SENSORS,
        "n_walkers": N_WALKERS,
        "n_steps": N_STEPS,
        "settings": settings,
        "calibration_cohort": cal,
        "fk_error_indicators": diag,
        "fk_error_at_true_lengths_pct": {
            "mean": float(fe.mean()),
            "sd": float(fe.std(ddof=1)),
            "rms": float(np.sqrt(np.mean(fe**2))),
            "frac_beyond_4pct": float(np.mean(np.abs(fe) > 4.0)),
        }
        if n > 1
        else None,
        "timing": timing,
        "command": command,
    }
    s = summary
    status = f"**{n} of {n_planned} planned subjects ran**"
    status += "" if s["complete"] else " (partial run)"
    names = list(settings)
    sd_txt = "; ".join(f"`{k}`: {settings[k]['fk_model']}" for k in names)
    lines = [
        "# bench_subject_coverage: are the subject posterior's 90 % intervals calibrated?",
        "",
        f"{status}. Simulated subjects `sample_skeletons({n_planned}, seed={SEED})` (height, per-"
        "segment ratios ±3 %, sides ±0.5 %), one "
        f"{ROUTE_M:g} m straight walk each at {RATE:g} Hz with uncalibrated `{SENSORS}` "
        "units; the sidecar carries the height only. Everything comes from "
        "`jaxmocap.process` (`prepare_walk`), never the reference columns; `fit_subject` "
        f"(MAP), then `subject_posterior` ({N_WALKERS} walkers × {N_STEPS} steps, height "
        f"prior of `subject_prior`), under {len(names)} fk distance error models "
        f"({sd_txt}). Target: 85–95 %.",
        "",
        "| quantity | "
        + " | ".join(f"{k}: 90 % interval contains truth (se)" for k in names)
        + " |",
        "|---|" + "---|" * len(names),
    ]
    for q in settings[names[0]]["coverage_90"]:
        cells = []
        for k in names:
            c = settings[k]["coverage_90"][q]
            cells.append(
                f"{c['hits']}/{c['n']} = {100 * c['coverage']:.0f} % ({100 * c['se']:.0f} %)"
            )
        lines.append(f"| {q} | " + " | ".join(cells) + " |")
    if n > 1:
        f = s["fk_error_at_true_lengths_pct"]
        lines += ["", "| per setting | " + " | ".join(names) + " |", "|---|" + "---|" * len(names)]
        rows_txt = [
            (
                "leg error (posterior mean − truth), mean ± sd mm",
                lambda v: f"{v['leg_error_mm']['mean']:+.1f} ± {v['leg_error_mm']['sd']:.1f}",
            ),
            ("leg MAE mm", lambda v: f"{v['leg_mae_mm']:.1f}"),
            ("leg MAE of the height prior alone, mm", lambda v: f"{v['prior_leg_mae_mm']:.1f}"),
            ("leg posterior sd, mean mm", lambda v: f"{v['leg_posterior_sd_mm_mean']:.1f}"),
            (
                "leg 90 % interval width, mean mm (prior's)",
                lambda v: (
                    f"{v['leg_ci90_width_mm_mean']:.1f} ({v['prior_leg_ci90_width_mm_mean']:.1f})"
                ),
            ),
            (
                "leg interval width / prior's, median",
                lambda v: f"{v['leg_width_over_prior_median']:.2f}",
            ),
            ("sd of leg z-scores (1 if calibrated)", lambda v: f"{v['leg_z_sd']:.2f}"),
            (
                "thigh/shank posterior correlation, median",
                lambda v: f"{v['thigh_shank_correlation_median']:+.2f}",
            ),
            (
                "stance threshold posterior sd / prior sd, median",
                lambda v: f"{v['stance_threshold_sd_over_prior_median']:.2f}",
            ),
            ("emcee acceptance, mean", lambda v: f"{v['acceptance_fraction_mean']:.2f}"),
            ("max τ (steps), median", lambda v: f"{v['autocorr_time_max_median']:.0f}"),
            ("chains < 50 τ", lambda v: f"{v['chains_too_short']}/{n}"),
            ("fits not successful", lambda v: f"{v['fits_unsuccessful']}/{n}"),
            ("sampled form", lambda v: ", ".join(v["methods"])),
        ]
        for label, fn in rows_txt:
            lines.append(f"| {label} | " + " | ".join(fn(settings[k]) for k in names) + " |")
        lines += [
            "",
            f"Diagnostic: the fk distance at the *true* lengths is off the route by "
            f"{f['mean']:+.2f} ± {f['sd']:.2f} % (mean ± sd over these subjects; rms "
            f"{f['rms']:.2f} %; beyond ±4 % in {100 * f['frac_beyond_4pct']:.0f} % of walks), "
            "against the stated 2 %.",
        ]
        if cal:
            mt, mg = cal["student_t"], cal["gaussian"]
            lines.append(
                f"Calibration cohort (disjoint: the first {cal['n']} of "
                f"`sample_skeletons({cal['pool']}, seed={CAL_SEED})`, walk seeds "
                f"{cal['walk_seed0']}+): fk error at the true lengths "
                f"{cal['mean_pct']:+.2f} ± {cal['sd_pct']:.2f} %, rms {cal['rms_pct']:.2f} %. "
                f"Maximum-likelihood fits (`fit_fk_error_model`): Student-t location "
                f"{100 * mt['bias_frac']:+.2f} %, scale {100 * mt['sd_frac']:.2f} %, ν "
                f"{mt['df']:.2f} (`learned_t`, written to `calibration/fk_distance_error.toml`); "
                f"Gaussian mean {100 * mg['bias_frac']:+.2f} %, sd {100 * mg['sd_frac']:.2f} % "
                "(fitted for comparison, not sampled)."
            )
        if diag:
            lines.append(
                "Indicators of a short fk distance in the pipeline's own output (over these "
                f"subjects, Spearman ρ with the fk error at the true lengths): number of "
                f"`process` warnings {diag['spearman_n_warnings']:+.2f}, knee adduction "
                f"5–95 % range {diag['spearman_knee_adduction_range']:+.2f}; the "
                f"{diag['n_foot_reversed']} walks with a foot whose strides head > 150° off "
                f"the body's heading have fk errors {diag['foot_reversed_errors_pct']} %."
            )
    t = timing
    if t.get("fit_median_s") is not None:
        lines += [
            "",
            f"Timing ({t.get('workers', 1)} worker process(es) "
            "side by side, other work possibly beside them): "
            f"`fit_subject` first call {t['fit_first_s']:.1f} s "
            f"(compilation or persistent-cache load), then median "
            f"{t['fit_median_s']:.2f} s per subject; `subject_posterior` first call "
            f"{t['posterior_first_s']:.1f} s, then median {t['posterior_median_s']:.2f} s per "
            f"subject, of which emcee {t['emcee_per_1000_steps_median_s']:.2f} s per 1000 "
            f"steps ({N_WALKERS} walkers, one jitted vectorised log-posterior call per step) and "
            "the stance grid and predictive bands the rest.",
        ]
    lines += [
        "",
        f"Command: `{command}`",
        "",
        f"Per subject and setting: `{out['stem']}.json` (`rows`).",
    ]
    harness.write_results(
        "bench_subject_coverage",
        markdown=lines,
        results={"summary": summary, "rows": rows_by},
        **out,
    )


def _prepared(tr, pcfg):
    res = process(tr, pcfg, bucket=True)
    w = subj.prepare_walk(tr, ROUTE_M, pcfg, result=res, pad_to=max(PAD, tr.n_samples))
    return w, _indicators(res)


def _indicators(res) -> dict:
    """What the pipeline's own output says about a walk (for the fk error's diagnosis)."""
    ja = np.asarray(res.joint_angles_deg)  # (T, 6 joints, 3): knees are joints 1 and 4
    rng = [float(np.percentile(ja[:, j, 1], 95) - np.percentile(ja[:, j, 1], 5)) for j in (1, 4)]
    heads = [float(x) for w in res.warnings for x in re.findall(r"strides head ([+-]\d+)°", w)]
    return {
        "n_warnings": len(res.warnings),
        "knee_adduction_range_deg": float(np.mean(rng)),
        "foot_stride_heading_deg": heads,
        "foot_reversed": bool(any(abs(h) > 150 for h in heads)),
    }


def _diagnostics(rows) -> dict:
    from scipy.stats import spearmanr

    e = np.array([r["fk_err_true_pct"] for r in rows])
    nw = np.array([r["indicators"]["n_warnings"] for r in rows], float)
    ka = np.array([r["indicators"]["knee_adduction_range_deg"] for r in rows])
    rev = np.array([r["indicators"]["foot_reversed"] for r in rows])
    return {
        "spearman_n_warnings": float(spearmanr(nw, e)[0]),
        "spearman_knee_adduction_range": float(spearmanr(ka, e)[0]),
        "n_foot_reversed": int(rev.sum()),
        "foot_reversed_errors_pct": [round(float(x), 1) for x in np.sort(e[rev])],
        "others_error_pct_mean_sd": [float(e[~rev].mean()), float(e[~rev].std(ddof=1))],
    }


def _truth(sk, base):
    t_th, t_sh = np.asarray(sk.thigh_m, float), np.asarray(sk.shank_m, float)
    b_th, b_sh = np.asarray(base.thigh_m, float), np.asarray(base.shank_m, float)
    return t_th + t_sh, np.array([np.mean(t_th / b_th), np.mean(t_sh / b_sh)])


def _fk_error_pct(w, base, true_scales) -> float:
    """The fk distance at the true lengths against the route (% of it)."""
    ws = subj.stack_walks([w])
    v = np.asarray(_fk_at(jnp.asarray(true_scales), ws, base))[0]
    return float(100 * (np.linalg.norm(v) - ROUTE_M) / ROUTE_M)


def _cohort(n: int, seed: int, pool: int):
    """The first ``n`` subjects of ``sample_skeletons(max(n, pool), seed)``: a smaller run
    is the start of the full one (``sample_skeletons`` draws differ between sizes)."""
    import jaxmocap.sim as sim

    skeletons, heights = sim.sample_skeletons(max(n, pool), seed=seed)
    return skeletons[:n], heights[:n]


def _calibration_cohort(cfg, pcfg, n_cal: int) -> dict:
    skeletons, heights = _cohort(n_cal, CAL_SEED, CAL_POOL)
    errs = []
    for j, (sk, h) in enumerate(zip(skeletons, heights)):
        tr = _walk(j, sk, float(h), tag=CAL_SEED, walk_seed=5000 + j)
        w, _ = _prepared(tr, pcfg)
        base = subj.subject_prior(cfg, height_m=float(h)).skeleton
        errs.append(_fk_error_pct(w, base, _truth(sk, base)[1]))
        print(json.dumps({"calibration_subject": j, "fk_err_true_pct": errs[-1]}), flush=True)
    e = np.asarray(errs)
    prov = {
        "source": "fk distance at the true thigh/shank lengths on jaxmocap.process outputs",
        "cohort": f"first {n_cal} of sample_skeletons({max(n_cal, CAL_POOL)}, seed={CAL_SEED})",
        "walks": f"{ROUTE_M:g} m straight, {RATE:g} Hz, {SENSORS}, walk seeds 5000+, height-only "
        "sidecar, ProcessConfig()",
        "script": "benchmarks/bench_subject_coverage.py",
        "jaxmocap_version": jm.__version__,
    }
    return {
        "n": n_cal,
        "pool": max(n_cal, CAL_POOL),
        "walk_seed0": 5000,
        "provenance": prov,
        "mean_pct": float(e.mean()),
        "sd_pct": float(e.std(ddof=1)),
        "rms_pct": float(np.sqrt(np.mean(e**2))),
        "errors_pct": e.tolist(),
    }


def _describe(cfg) -> str:
    sd = cfg.distance_sd_frac if cfg.fk_sd_frac is None else cfg.fk_sd_frac
    kind = "Gaussian" if cfg.fk_df is None else f"Student-t ν {cfg.fk_df:.2f}"
    return (
        f"{kind}, bias {100 * float(cfg.fk_bias_frac):+.2f} %, scale {100 * float(sd):.2f} %, "
        f"prior length_cv {100 * cfg.length_cv:g} %"
    )


def _one(w, prior, cfg, fit_cfg_name, i, true_leg_sides, true_scales, timing_lists):
    t0 = time.perf_counter()
    fit = subj.fit_subject([w], prior, cfg)
    jax.block_until_ready(fit.params)
    dt_fit = time.perf_counter() - t0
    t0 = time.perf_counter()
    post = sp.subject_posterior(
        [w], prior, cfg, fit=fit, n_walkers=N_WALKERS, n_steps=N_STEPS, seed=i
    )
    dt_post = time.perf_counter() - t0
    timing_lists.append((dt_fit, dt_post, 1000 * post.sampler_s / N_STEPS))
    true_leg = float(true_leg_sides.mean())
    ts = post.thigh_plus_shank_m  # (N, 2 sides)
    ci_l = np.quantile(ts[:, 0], [0.05, 0.95])
    ci_r = np.quantile(ts[:, 1], [0.05, 0.95])
    leg = post.leg_summary
    laplace_mean = float(np.mean(np.asarray(fit.thigh_plus_shank_m)))
    laplace_sd = float(np.mean(np.asarray(fit.thigh_plus_shank_sd_m)))
    return {
        "subject": i,
        "setting": fit_cfg_name,
        "true_leg_m": true_leg,
        "true_leg_sides_m": true_leg_sides.tolist(),
        "true_scales": true_scales.tolist(),
        "prior_leg_m": leg["prior_mean"],
        "leg_map_m": leg["map"],
        "leg_mean_m": leg["mean"],
        "leg_sd_m": leg["std"],
        "leg_ci90_m": leg["ci90"],
        "leg_prior_sd_m": leg["prior_sd"],
        "leg_identified": leg["identified"],
        "cov_leg": _inside(leg["ci90"], true_leg),
        "cov_leg_l": _inside(ci_l, true_leg_sides[0]),
        "cov_leg_r": _inside(ci_r, true_leg_sides[1]),
        "cov_thigh": _inside(post.ci90[0], true_scales[0]),
        "cov_shank": _inside(post.ci90[1], true_scales[1]),
        "cov_leg_laplace": _inside(
            (laplace_mean - Z90 * laplace_sd, laplace_mean + Z90 * laplace_sd), true_leg
        ),
        "params_map": post.map.tolist(),
        "params_mean": post.mean.tolist(),
        "params_std": post.std.tolist(),
        "params_ci90": post.ci90.tolist(),
        "identified": post.identified.tolist(),
        "thigh_shank_correlation": float(post.correlation[0, 1]),
        "autocorr_time": post.autocorr_time.tolist(),
        "effective_samples": post.effective_samples.tolist(),
        "acceptance_fraction_mean": float(post.acceptance_fraction.mean()),
        "chain_too_short": post.chain_too_short,
        "message": post.message,
        "method": post.method,
        "fit_result": subj.result_name(fit.result),
        "distance_sd_frac": post.distance_sd_frac,
        "fk_model": _describe(cfg),
        "distance_fk_m": post.distance_fk_m.tolist(),
        "distance_fk_predictive_m": post.distance_fk_predictive_m.tolist(),
        "distance_zupt_m": None if post.distance_zupt_m is None else post.distance_zupt_m.tolist(),
        "stride_length_m_median": {k: v[:, 1].tolist() for k, v in post.stride_length_m.items()},
        "fit_s": dt_fit,
        "posterior_s": dt_post,
        "emcee_s": post.sampler_s,
    }


def _configs(cfg, cal) -> dict:
    configs = {"stated": cfg}
    if cal:
        models = cal["models"]
        configs["learned_t"] = models["student_t"].config(cfg)
        # the same likelihood under a prior as wide as the simulated population (its segment
        # ratios scatter by SIM_RATIO_SD): with the documented 4 % prior, whose own interval
        # already holds the truth for ~97 %, no likelihood that adds little can reach 90 %
        configs["learned_t_prior3"] = dataclasses.replace(
            configs["learned_t"], length_cv=SIM_RATIO_SD
        )
    return configs


def _prepare(cfg, pcfg, n: int, n_cal: int) -> dict:
    """Phase 1 (needs the simulator and ``process``): the calibration cohort's fk errors and,
    per subject, the prepared walk (NumPy leaves), its truth and the pipeline's indicators."""
    cal = _calibration_cohort(cfg, pcfg, n_cal) if n_cal > 1 else None
    skeletons, heights = _cohort(n, SEED, POOL)
    subjects = []
    for i, (sk, h) in enumerate(zip(skeletons, heights)):
        tr = _walk(i, sk, float(h))
        w, ind = _prepared(tr, pcfg)
        prior = subj.subject_prior(cfg, height_m=float(h))
        sides, scales = _truth(sk, prior.skeleton)
        subjects.append(
            {
                "i": i,
                "height_m": float(h),
                "walk": jax.tree_util.tree_map(np.asarray, w),
                "indicators": ind,
                "sides": sides,
                "scales": scales,
                "fk_err_true_pct": _fk_error_pct(w, prior.skeleton, scales),
                "n_samples": int(tr.n_samples),
            }
        )
        print(json.dumps({"prepared": i, "fk_err_true_pct": subjects[-1]["fk_err_true_pct"]}))
    return {"cal": cal, "subjects": subjects}


def _sample(job) -> list[dict]:
    """Phase 2 (JAX and emcee only): every setting's fit and posterior of one subject."""
    sub, configs, first = job
    cfg0 = configs["stated"]
    w = jax.tree_util.tree_map(jnp.asarray, sub["walk"])
    h = sub["height_m"]
    rows, times = [], []
    for name, c in configs.items():
        prior = subj.subject_prior(c if c.length_cv != cfg0.length_cv else cfg0, height_m=h)
        row = _one(w, prior, c, name, sub["i"], sub["sides"], sub["scales"], times)
        row.update(
            fk_err_true_pct=sub["fk_err_true_pct"],
            height_m=h,
            n_samples=sub["n_samples"],
            indicators=sub["indicators"],
            first_in_process=first,
        )
        rows.append(row)
    print(json.dumps({"subject": sub["i"], **{r["setting"]: r["leg_ci90_m"] for r in rows}}))
    return rows


def _worker_init():
    jax.config.update("jax_platforms", "cpu")


def _timing(rows_by, workers: int) -> dict:
    rows = [r for v in rows_by.values() for r in v]
    first = [r for r in rows if r["first_in_process"]]
    steady = [r for r in rows if not r["first_in_process"]]
    t: dict = {"workers": workers}
    if first:
        t["fit_first_s"] = float(np.median([r["fit_s"] for r in first]))
        t["posterior_first_s"] = float(np.median([r["posterior_s"] for r in first]))
    if steady:
        t["fit_median_s"] = float(np.median([r["fit_s"] for r in steady]))
        t["posterior_median_s"] = float(np.median([r["posterior_s"] for r in steady]))
        t["emcee_per_1000_steps_median_s"] = float(
            np.median([1000 * r["emcee_s"] / N_STEPS for r in steady])
        )
    return t


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--subjects", type=int, default=N, help=f"subjects (default {N})")
    ap.add_argument(
        "--calibration-subjects",
        type=int,
        default=N_CAL,
        help=f"subjects of the disjoint cohort the fk error model is fitted on (default {N_CAL}; "
        "below 2: no learned model)",
    )
    ap.add_argument("--workers", type=int, default=WORKERS, help="sampling worker processes")
    ap.add_argument("--prepare", type=Path, default=PREPARE, help="phase 1 only: bundle to DIR")
    ap.add_argument(
        "--from", dest="from_dir", type=Path, default=FROM, help="phase 2 only: DIR's bundle"
    )
    ap.add_argument(
        "--fk-model-out",
        type=Path,
        default=None,
        help="where the learned fk error model is written (default calibration/"
        "fk_distance_error.toml for the committed results, else beside the results files)",
    )
    args = harness.add_common_options(ap).parse_args(argv)
    stem = "bench_subject_coverage" + harness.results_suffix(args.suffix)
    committed = args.out_dir.resolve() == harness.RESULTS and stem == "bench_subject_coverage"
    fk_model_out = args.fk_model_out or (
        FK_MODEL_PATH if committed else args.out_dir / f"{stem}_fk_distance_error.toml"
    )
    env = harness.environment(extra_modules=("emcee", "scipy"))
    workers = args.workers
    command = harness.command_line(Path(__file__).name, sys.argv[1:] if argv is None else argv)
    cfg = subj.SubjectFitConfig()
    if args.from_dir:  # phase 2 only, from a bundle written by phase 1
        with gzip.open(args.from_dir / "bundle.pkl.gz", "rb") as f:
            data = pickle.load(f)
        command = data["command"] + f" (sampled from the bundle, {workers} worker processes)"
    else:
        data = _prepare(cfg, ProcessConfig(), args.subjects, args.calibration_subjects)
        data["command"] = command
        if args.prepare:  # phase 1 only
            args.prepare.mkdir(parents=True, exist_ok=True)
            with gzip.open(args.prepare / "bundle.pkl.gz", "wb", compresslevel=6) as f:
                pickle.dump(data, f)
            return
    cal = data["cal"]
    n_planned = len(data["subjects"])
    if cal:
        e = np.asarray(cal["errors_pct"]) / 100
        cal["models"] = {
            lik: fit_fk_error_model(e, likelihood=lik, provenance=cal["provenance"])
            for lik in ("student_t", "gaussian")
        }
        cal.update({k: dataclasses.asdict(m) for k, m in cal["models"].items()})
        write_fk_error_model(fk_model_out, cal["models"]["student_t"])
        cal["written_to"] = str(fk_model_out)
    configs = _configs(cfg, cal)
    if cal:
        cal.pop("models")
    subjects = data["subjects"]
    rows_by: dict[str, list] = {k: [] for k in configs}
    fk_err: list[float] = []
    jobs = [(sub, configs, k < max(workers, 1)) for k, sub in enumerate(subjects)]
    results: list = []
    out = {"env": env, "argv": argv, "stem": stem, "out_dir": args.out_dir}

    def write(done: bool) -> None:
        _collect(results, rows_by, fk_err)
        _write(
            rows_by,
            fk_err,
            cal,
            _timing(rows_by, workers),
            command,
            done,
            n_planned=n_planned,
            out=out,
        )

    def _done(rows) -> None:
        results.append(rows)
        if len(results) % WRITE_EVERY == 0:  # a partial run reports itself as such
            write(False)

    if workers > 1:
        import multiprocessing as mp

        with mp.get_context("spawn").Pool(workers, initializer=_worker_init) as pool:
            for rows in pool.imap(_sample, jobs, chunksize=1):
                _done(rows)
    else:
        for job in jobs:
            _done(_sample(job))
    write(True)
    print((args.out_dir / f"{stem}.md").read_text(encoding="utf-8"))


def _collect(results, rows_by, fk_err) -> None:
    for v in rows_by.values():
        v.clear()
    fk_err.clear()
    for rows in results:
        fk_err.append(rows[0]["fk_err_true_pct"])
        for r in rows:
            rows_by[r["setting"]].append(r)


if __name__ == "__main__":
    main()
