"""The whole-trial smoother against the forward pipeline, on real and simulated walks.

For each walk: ``jaxmocap.process(trial, ProcessConfig())`` (the forward chain: VQF, standing
alignment, adaptive stance, the two foot INS placed through the chain), then
:func:`jaxmocap.displacement.smooth_trial` on its result, twice: positions and sensor offsets
only (the default, a linear problem) and with the pelvis and foot orientation corrections
(``correct_orientation=True``). Errors as ``benchmarks/bench_real_walks.py`` measures them (its
functions reused): pelvis path RMSE after the best 2-D rigid fit (% of the reference path),
walked distance (``summary['distance_m']``) against the reference start-to-end distance, knee
and hip flexion RMSE against the reference (with the offset).

Datasets: the Kiel Keep Control walks (``../shared/data/kiel-keepcontrol``, 7 Noraxon units at
200 Hz, Qualisys markers) and simulated straight walks (``jaxmocap.sim``, MPU6050 error model,
calibrated units, the subject's height only, as in ``bench_real_walks``).

Run: ``.venv/bin/python benchmarks/bench_trial_smoother.py`` (about 10 min on 2 cores;
``--sim-walks 0`` for the real walks alone). Results:
``benchmarks/results/bench_trial_smoother.{md,json}``.
"""

from __future__ import annotations

import argparse
import sys
import time

import _harness as harness
import jax
import numpy as np

jax.config.update("jax_enable_x64", True)

from bench_real_walks import _ref_angle, kiel_trials, sim_trials  # noqa: E402

from jaxmocap.conventions import JOINTS  # noqa: E402
from jaxmocap.displacement import TrialSmootherConfig, smooth_trial  # noqa: E402
from jaxmocap.evaluate import angle_errors, path_errors_rigid  # noqa: E402
from jaxmocap.pipeline import ProcessConfig, process  # noqa: E402

VARIANTS = {
    "positions": TrialSmootherConfig(),
    "full": TrialSmootherConfig(correct_orientation=True),
}
ANGLES = ("knee_l", "knee_r", "hip_l", "hip_r")


def _errors(trial, result) -> dict:
    ref_p = np.asarray(trial.reference["pelvis_m"], float)
    e = path_errors_rigid(result.pelvis_m, ref_p)
    out = {"path_pct": e["rmse_pct"], "path_m": e["rmse_m"], "distance_m": None}
    out["distance_m"] = result.summary.get("distance_m")
    for j in ANGLES:
        ref = _ref_angle(trial, j)
        est = result.joint_angles_deg[:, JOINTS.index(j), 0]
        out[f"{j}_rmse_deg"] = np.nan if ref is None else angle_errors(est, ref)["rmse_deg"]
    return out


def evaluate(trial) -> dict:
    t0 = time.perf_counter()
    r = process(trial, ProcessConfig())
    row: dict = {"process_s": time.perf_counter() - t0, "forward": _errors(trial, r)}
    ref_p = np.asarray(trial.reference["pelvis_m"], float)
    idx = np.flatnonzero(np.isfinite(ref_p).all(1))
    row["ref_distance_m"] = float(np.linalg.norm(ref_p[idx[-1], :2] - ref_p[idx[0], :2]))
    row["n_samples"] = int(trial.n_samples)
    for name, cfg in VARIANTS.items():
        t0 = time.perf_counter()
        r2, sol = smooth_trial(trial, r, cfg)
        row[name] = _errors(trial, r2)
        row[name].update(
            seconds=time.perf_counter() - t0,
            steps=int(sol.steps),
            result_code=int(sol.result),
            cost_initial=float(sol.cost_initial),
            cost_final=float(sol.cost_final),
            theta_max_deg=float(np.rad2deg(np.abs(np.asarray(sol.theta_rad)).max())),
        )
    return row


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sim-walks", type=int, default=3)
    ap.add_argument("--sim-length-m", type=float, default=20.0)
    ap.add_argument("--markdown-only", action="store_true", help="rewrite the .md from the .json")
    harness.add_common_options(ap)
    args = ap.parse_args(argv)
    stem = "bench_trial_smoother" + harness.results_suffix(args.suffix)
    if args.markdown_only:
        res, env = harness.read_results(args.out_dir / f"{stem}.json")
        harness.write_markdown(args.out_dir / f"{stem}.md", markdown(res), env)
        return 0
    env = harness.environment(["optimistix", "lineax"])
    t_start = time.perf_counter()
    datasets = {"kiel": kiel_trials(), "sim": sim_trials(args.sim_walks, args.sim_length_m)}
    datasets = {k: v for k, v in datasets.items() if v}
    rows = {}
    for ds, trs in datasets.items():
        for name, tr in trs.items():
            rows[f"{ds}/{name}"] = evaluate(tr)
            print(f"{ds}/{name}", {k: v for k, v in rows[f"{ds}/{name}"].items()}, flush=True)
    result = {"wall_s": time.perf_counter() - t_start, "rows": rows}
    harness.write_results(
        "bench_trial_smoother",
        markdown=markdown(result),
        results=result,
        env=env,
        argv=argv,
        stem=stem,
        out_dir=args.out_dir,
        echo=True,
    )
    return 0


def _f(x, nd=2):
    return "–" if x is None or (isinstance(x, float) and not np.isfinite(x)) else f"{x:.{nd}f}"


def markdown(res: dict) -> str:
    rows = res["rows"]
    lines = [
        "# bench_trial_smoother: the whole-trial smoother against the forward pipeline",
        "",
        f"`python benchmarks/bench_trial_smoother.py` · {res['wall_s']:.0f} s",
        "",
        "Forward: `process(trial, ProcessConfig())` (default `zupt` displacement). Positions: "
        "`smooth_trial` with the default `TrialSmootherConfig()` (pelvis and ankle trajectories "
        "and sensor offsets). Full: `correct_orientation=True` (also the pelvis and foot "
        "orientation corrections). Pelvis path RMSE after a 2-D rigid fit, % of the reference "
        "path; walked distance against the reference start-to-end distance; flexion RMSE with "
        "the offset (°, mean of left and right).",
        "",
        "## Path and distance",
        "",
        "| walk | samples | forward % | positions % | full % | distance m: forward / positions"
        " / full (ref) | smoother s (positions / full) | GN steps, code |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for name, r in rows.items():
        f, p, u = r["forward"], r["positions"], r["full"]
        lines.append(
            f"| {name} | {r['n_samples']} | {_f(f['path_pct'])} | {_f(p['path_pct'])} | "
            f"{_f(u['path_pct'])} | {_f(f['distance_m'])} / {_f(p['distance_m'])} / "
            f"{_f(u['distance_m'])} ({_f(r['ref_distance_m'])}) | {_f(p['seconds'], 0)} / "
            f"{_f(u['seconds'], 0)} | {p['steps']}, {p['result_code']} / {u['steps']}, "
            f"{u['result_code']} |"
        )
    lines += [
        "",
        "## Joint angles (flexion RMSE, °)",
        "",
        "| walk | knee: forward / full | hip: forward / full | largest orientation correction ° |",
        "|---|---|---|---|",
    ]
    for name, r in rows.items():

        def mean(d, j):
            return float(np.nanmean([d[f"{j}_l_rmse_deg"], d[f"{j}_r_rmse_deg"]]))

        f, u = r["forward"], r["full"]
        lines.append(
            f"| {name} | {_f(mean(f, 'knee'))} / {_f(mean(u, 'knee'))} | "
            f"{_f(mean(f, 'hip'))} / {_f(mean(u, 'hip'))} | {_f(u['theta_max_deg'], 1)} |"
        )
    lines += [
        "",
        "## Mean per dataset (path RMSE %)",
        "",
        "| dataset | forward | positions | full |",
    ]
    lines.append("|---|---|---|---|")
    for ds in sorted({n.split("/")[0] for n in rows}):
        sel = [r for n, r in rows.items() if n.startswith(ds + "/")]
        lines.append(
            f"| {ds} | "
            + " | ".join(
                _f(float(np.mean([r[v]["path_pct"] for r in sel])))
                for v in ("forward", "positions", "full")
            )
            + " |"
        )
    lines += [
        "",
        "GN code: the optimistix result code (0 successful; 7: the Gauss–Newton step cap "
        "reached, the last iterate used). Joint angles of the positions variant equal the "
        "forward ones (its orientations are not changed).",
    ]
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    sys.exit(main())
