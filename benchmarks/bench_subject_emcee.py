"""emcee wall time per 1000 steps: the subject posterior's jitted JAX log-probability against
the same model written in NumPy (issue 13, targets).

One simulated subject (the first of ``bench_subject_coverage``'s cohort: 10 m straight walk,
50 Hz, uncalibrated ``mpu6050`` units, height-only sidecar), ``jaxmocap.process`` outputs,
``fit_subject``, then the tables of ``subject_posterior``'s factorised form (the fk chain's
affine coefficients, the stance term on its grid, the prior). Both log-probabilities
evaluate exactly that model on all walkers at once (emcee ``vectorize=True``):

- ``jax``: ``_subject_posterior._fast_batch`` (``jit`` of a ``vmap`` over walkers), as
  ``subject_posterior`` samples it, with the NumPy ↔ JAX array conversion of every step;
- ``numpy``: the same formulas in NumPy broadcasting (written here, independently of the
  JAX code: the affine fk displacement, its norm, the fk residual's Gaussian or Student-t
  log density, the prior's quadratic form, ``np.interp`` on the stance grid, the truncation).

Same data, same starting walkers, same emcee seed, per fk error model (the stated Gaussian and
the Student-t of ``calibration/fk_distance_error.toml``) and walker count. Reported: wall time
per 1000 steps (median of ``REPEATS`` runs of ``N_STEPS`` steps), the largest difference of
the two log-probabilities over every walker position of a chain, and whether the two chains
are the same (they are when the log-probabilities agree to rounding: emcee's accept/reject
then takes the same decisions). The exact form (both foot INS per walker per step) is timed
over a few steps for scale.

Run: ``.venv/bin/python benchmarks/bench_subject_emcee.py`` (``--steps`` per run, default
2000 or ``JAXMOCAP_BENCH_EMCEE_STEPS``; ``--repeats`` runs per row, default 3;
``--markdown-only`` rewrites the tables from the results JSON). CPU numbers here are from a
shared 2-core host with other work running beside it. Smoke run: ``--steps 20 --repeats 1
--suffix _smoke``.
"""

from __future__ import annotations

import argparse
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

import emcee  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from jaxmocap.calibrate import _subject as subj  # noqa: E402
from jaxmocap.calibrate import _subject_posterior as sp  # noqa: E402
from jaxmocap.calibrate import read_fk_error_model  # noqa: E402
from jaxmocap.pipeline import ProcessConfig  # noqa: E402

sys.path.insert(0, str(Path(__file__).parent))
import _harness as harness  # noqa: E402
import bench_subject_coverage as cov  # noqa: E402

N_STEPS = int(os.environ.get("JAXMOCAP_BENCH_EMCEE_STEPS", "2000"))
"""Steps per timed run (``--steps``)."""
REPEATS = 3
"""Timed runs per row (``--repeats``)."""
WALKERS = (32, 256)
EXACT_STEPS = 5
FK_MODEL = Path(__file__).resolve().parents[1] / "calibration" / "fk_distance_error.toml"


def numpy_log_prob(x: np.ndarray, t: dict) -> np.ndarray:
    """The factorised subject log-posterior in NumPy (``x``: ``(n, 3)``)."""
    c = t["coef"]  # (W, 3, 2)
    v = c[None, :, 0] + x[:, None, 0:1] * c[None, :, 1] + x[:, None, 1:2] * c[None, :, 2]
    d = np.sqrt(np.sum(v * v, -1) + np.finfo(float).tiny)  # (n, W)
    z = (d / t["length"][None] - 1.0 - t["bias"]) / t["sd"]
    if t["df"] is None:
        ll = -0.5 * z * z
    else:
        nu = t["df"]
        ll = -0.5 * (nu + 1.0) * np.log1p(z * z / nu)
    z_len = (x[:, :2] - t["mean"][:2]) @ t["sqrt_info_len"].T
    z_st = t["sqrt_info_stance"] * (x[:, 2] - t["mean"][2])
    stance = np.interp(x[:, 2], t["grid"], t["grid_logl"])
    lp = ll.sum(1) - 0.5 * (np.sum(z_len * z_len, 1) + z_st * z_st) + stance
    inside = np.all((x > t["lo"]) & (x < t["hi"]), axis=1)
    return np.where(inside & np.isfinite(lp), lp, -np.inf)


def _numpy_tables(tables, cfg) -> dict:
    sd = cfg.distance_sd_frac if cfg.fk_sd_frac is None else cfg.fk_sd_frac
    a = lambda x: np.asarray(x, float)  # noqa: E731
    return {
        "coef": a(tables.coef),
        "length": a(tables.length_m),
        "bias": float(cfg.fk_bias_frac),
        "sd": float(sd),
        "df": cfg.fk_df,
        "mean": a(tables.mean),
        "sqrt_info_len": a(tables.sqrt_info_len),
        "sqrt_info_stance": float(tables.sqrt_info_stance),
        "grid": a(tables.grid),
        "grid_logl": a(tables.grid_logl),
        "lo": a(tables.lo),
        "hi": a(tables.hi),
    }


def _run(log_prob, p0, n_steps, seed=0):
    s = emcee.EnsembleSampler(p0.shape[0], p0.shape[1], log_prob, vectorize=True)
    s.random_state = np.random.RandomState(seed).get_state()
    t0 = time.perf_counter()
    s.run_mcmc(p0, n_steps)
    return time.perf_counter() - t0, s.get_chain(), float(np.mean(s.acceptance_fraction))


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument(
        "--steps", type=int, default=N_STEPS, help=f"emcee steps per timed run (default {N_STEPS})"
    )
    ap.add_argument(
        "--markdown-only",
        action="store_true",
        help="rewrite the .md from the results JSON in --out-dir (no run)",
    )
    args = harness.add_common_options(ap, repeats=REPEATS).parse_args(argv)
    stem = "bench_subject_emcee" + harness.results_suffix(args.suffix)
    if args.markdown_only:
        res, env = harness.read_results(args.out_dir / f"{stem}.json")
        harness.write_markdown(args.out_dir / f"{stem}.md", markdown(res, env), env)
        return
    env = harness.environment(extra_modules=("emcee",))
    n_steps, repeats = args.steps, args.repeats
    pcfg = ProcessConfig()
    sks, hs = cov._cohort(1, cov.SEED, cov.POOL)
    tr = cov._walk(0, sks[0], float(hs[0]))
    w, _ = cov._prepared(tr, pcfg)
    walks = subj._strong_arrays(subj.stack_walks([w]))
    base = subj.SubjectFitConfig()
    models = {"stated (Gaussian 2 %)": base}
    if FK_MODEL.exists():
        m = read_fk_error_model(FK_MODEL)
        models[f"learned Student-t (ν {m.df:.2f})"] = m.config(base)
    rows = []
    exact = None
    for name, cfg in models.items():
        prior = subj._strong_arrays(subj.subject_prior(cfg, height_m=float(hs[0])))
        fit = subj.fit_subject(walks, prior, cfg)
        y_map = np.asarray(fit.params, float)
        se = np.asarray(fit.std_err, float)
        lo, hi = (np.asarray(b, float) for b in sp._bounds(prior, cfg, jnp.float64))
        tcfg = subj._traced(cfg)
        tables, *_ = sp._build_tables(walks, prior, tcfg, y_map, 129, lo, hi)
        tn = _numpy_tables(tables, cfg)

        def jax_lp(x, tables=tables):
            return np.asarray(sp._fast_batch(jnp.asarray(x), tables), float)

        def np_lp(x, tn=tn):
            return numpy_log_prob(x, tn)

        for n_walkers in WALKERS:
            rng = np.random.default_rng(1)
            p0 = sp._start_ball(y_map, se, lo, hi, n_walkers, 0.5, rng, jax_lp)
            jax_lp(p0)  # compile outside the timing
            times: dict[str, list] = {"jax": [], "numpy": []}
            for _ in range(repeats):
                for key, f in (("jax", jax_lp), ("numpy", np_lp)):
                    dt, chain, acc = _run(f, p0, n_steps)
                    times[key].append(dt)
                    if key == "jax":
                        chain_j, acc_j = chain, acc
                    else:
                        chain_n = chain
            flat = chain_j.reshape(-1, 3)
            diff = np.abs(jax_lp(flat) - np_lp(flat))
            diff = diff[np.isfinite(diff)]
            row = {
                "model": name,
                "n_walkers": n_walkers,
                "n_steps": n_steps,
                "repeats": repeats,
                **{
                    f"{k}_s_per_1000_steps": float(np.median(v) * 1000 / n_steps)
                    for k, v in times.items()
                },
                **{f"{k}_runs_s": v for k, v in times.items()},
                "max_abs_log_prob_diff": float(diff.max()) if diff.size else None,
                "chains_identical": bool(np.array_equal(chain_j, chain_n)),
                "chains_max_abs_diff": float(np.max(np.abs(chain_j - chain_n))),
                "acceptance_mean": acc_j,
            }
            row["jax_over_numpy"] = row["jax_s_per_1000_steps"] / row["numpy_s_per_1000_steps"]
            rows.append(row)
            print(json.dumps(row), flush=True)
        if exact is None:  # the exact form for scale (both foot INS per walker per step)
            rng = np.random.default_rng(1)
            p0 = sp._start_ball(y_map, se, lo, hi, 32, 0.5, rng, jax_lp)

            def ex_lp(x, prior=prior, tcfg=tcfg):
                return np.asarray(sp._exact_batch(jnp.asarray(x), walks, prior, tcfg), float)

            ex_lp(p0)
            dt, *_ = _run(ex_lp, p0, EXACT_STEPS)
            exact = {"n_walkers": 32, "n_steps": EXACT_STEPS, "s_per_1000_steps": dt * 200}
    results = {
        "rows": rows,
        "exact_jax": exact,
        "subject": "sample_skeletons(100, seed=1313)[0], 10 m straight walk, mpu6050, 50 Hz",
    }
    harness.write_results(
        "bench_subject_emcee",
        markdown=markdown(results, env),
        results=results,
        env=env,
        argv=argv,
        stem=stem,
        out_dir=args.out_dir,
        echo=True,
    )


def markdown(results: dict, env: dict | None) -> list[str]:
    """The report of a results JSON (this script's envelope, or a file written before it,
    which carried its own device, host, command and versions)."""
    rows, exact = results["rows"], results["exact_jax"]
    n_steps, repeats = rows[0]["n_steps"], rows[0]["repeats"]
    lines = [
        "# bench_subject_emcee: emcee with the JAX log-probability against the same model in NumPy",
        "",
        f"One simulated subject ({results['subject']}), `jaxmocap.process` outputs, "
        "`fit_subject`, then `subject_posterior`'s factorised model (affine fk chain, stance "
        "term on a 129-node grid, prior, truncation). emcee `vectorize=True`: one call per step "
        f"for all walkers. {repeats} runs of {n_steps} steps each, JAX and NumPy interleaved, "
        "same starting walkers and emcee seed for both; median and fastest run.",
        "",
        "| fk error model | walkers | JAX (jit, vmap) s / 1000 steps, median (fastest) | "
        "NumPy s / 1000 steps, median (fastest) | JAX / NumPy (medians) | "
        "max abs log-prob difference | chains identical |",
        "|---|---|---|---|---|---|---|",
    ]
    k = 1000 / n_steps
    for r in rows:
        lines.append(
            f"| {r['model']} | {r['n_walkers']} | {r['jax_s_per_1000_steps']:.2f} "
            f"({k * min(r['jax_runs_s']):.2f}) | {r['numpy_s_per_1000_steps']:.2f} "
            f"({k * min(r['numpy_runs_s']):.2f}) | {r['jax_over_numpy']:.2f} | "
            f"{r['max_abs_log_prob_diff']:.1e} | {'yes' if r['chains_identical'] else 'no'} |"
        )
    if exact:
        lines += [
            "",
            f"For scale: the exact form (`stance_grid=None`: both foot INS of every walker at "
            f"every step, JAX) took {exact['s_per_1000_steps']:.0f} s per 1000 steps "
            f"({exact['n_walkers']} walkers, {exact['n_steps']} steps timed after compilation).",
        ]
    if env is None:  # written before the envelope: device, command and versions in the file
        return lines + [
            "",
            f"Device: {results['device']}, {results['host']}, other work running beside it (the "
            "runs of one row spread by up to a factor 5: read the fastest runs for the cost, the "
            "medians for what a shared machine gives).",
            "",
            f"Command: `{results['command']}`",
            "",
            "Versions: " + ", ".join(f"{k} {v}" for k, v in results["versions"].items()) + ".",
        ]
    lines += [
        "",
        "Other work may run beside it on a shared machine (the runs of one row spread by up to "
        "a factor 5 there: read the fastest runs for the cost, the medians for what a shared "
        "machine gives).",
    ]
    return lines


if __name__ == "__main__":
    main()
