"""The whole seven-sensor chain on real walks with an optical reference, and the defaults chosen
across datasets.

Datasets (each one judge among several; the simulator is never the only one):

- ``kiel``: the Kiel Keep Control walks (``../shared/data/kiel-keepcontrol``, Noraxon units at
  200 Hz, Qualisys markers; :mod:`jaxmocap.io.datasets.kiel`): raw units as recorded, no
  mounting given, the subject's height only;
- ``sim``: simulated straight walks (``jaxmocap.sim``, MPU6050/HMC5883L error model, units
  calibrated from simulated sessions as a careful user does), given to the pipeline as a lab
  would: the subject's height only (the pipeline's lengths are anthropometric, not the
  simulator's exact ones) and no mounting.

Per trial and candidate configuration: pelvis path RMSE after the best 2-D rigid fit (% of the
reference path), knee and hip flexion RMSE with and without the mean offset, the standing knee
against the reference, strides found against the reference contacts, walked distance against
the reference path. The choice rule for every default (:func:`_decide`): real recordings
judge — the option with the best worst-case absolute score over the real datasets (the targets
are absolute, e.g. path RMSE below 1 % of the path on every walk), options within 5 % of it
tying; the simulator breaks such ties and never decides alone ("a default that wins on the
simulator and loses on real walks is not a default"). Leave-one-dataset-out is reported beside
(for each held-out dataset, the option the others pick and its score there). Stance detectors
are also judged on the real foot datasets of ``bench_stance_pace.py``. Strides are counted
inside the reference's event window (the optical events cover only the capture volume).
Results: ``benchmarks/results/bench_real_walks.{md,json}``.

Run: ``.venv/bin/python benchmarks/bench_real_walks.py`` (about 10 min on 2 cores, most of it
the simulation; ``--sim-walks 0`` for the real walks alone).
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from pathlib import Path

import _harness as harness
import jax
import numpy as np

jax.config.update("jax_enable_x64", True)

from jaxmocap import AlignmentConfig, DisplacementConfig, StanceConfig, Trial  # noqa: E402
from jaxmocap._progress import progress  # noqa: E402
from jaxmocap.conventions import JOINTS  # noqa: E402
from jaxmocap.evaluate import angle_errors, path_errors_rigid  # noqa: E402
from jaxmocap.pipeline import ProcessConfig, process  # noqa: E402

HERE = Path(__file__).resolve().parent
DATA = harness.DATA
METHODS = ("fk", "fused", "zupt")

# candidate choices, one decision each (the others at the new defaults)
CANDIDATES = {
    "alignment": {
        "standing": ProcessConfig(alignment=AlignmentConfig(method="standing")),
        "functional": ProcessConfig(alignment=AlignmentConfig(method="functional")),
    },
    "knee_zero": {
        "standing": ProcessConfig(displacement=DisplacementConfig(knee_zero="standing")),
        "floor": ProcessConfig(displacement=DisplacementConfig(knee_zero="floor")),
    },
    "stance": {
        "shoe": ProcessConfig(stance=StanceConfig(method="shoe")),
        "adaptive": ProcessConfig(stance=StanceConfig(method="adaptive")),
    },
}


def kiel_trials():
    from jaxmocap.io.datasets import kiel

    root = DATA / "kiel-keepcontrol"
    if not root.exists():
        print(f"bench_real_walks: {root} not found: simulated walks only", file=sys.stderr)
        return {}
    return {f"{s}_{p}": kiel.read_trial(root, s, p) for s, p in kiel.list_trials(root)}


def sim_trials(n: int, length_m: float, seed0: int = 0, *, show_progress: bool = False):
    """Straight simulated walks with calibrated units, sidecar reduced to what a lab knows."""
    if n <= 0:
        return {}
    from jaxmocap.calibrate import apply_calibration
    from jaxmocap.sim import (
        GaitParams,
        sample_skeletons,
        simulate_calibration,
        simulate_walk,
        straight,
    )

    sks, heights = sample_skeletons(n, seed=seed0)
    out = {}
    bar = progress(n, "simulating", unit="walk", enabled=show_progress)
    for i, (sk, h) in enumerate(zip(sks, heights)):
        seed = seed0 + i
        tr = simulate_walk(sk, GaitParams(), straight(length_m), "mpu6050", 100.0, seed)
        recs, _ = simulate_calibration(sk, tr.meta["sensor_to_segment"], "mpu6050", 100.0, seed)
        tr = apply_calibration(tr, recs)
        meta = dict(tr.meta)
        for key in ("sensor_to_segment", "sensor_to_segment_nominal", "sensor_offset_m"):
            meta.pop(key, None)
        meta["subject"] = {"id": f"sim{i}", "height_m": float(h)}
        out[f"sim{i}"] = Trial.from_arrays(
            tr.time_s, tr.sensors, mask=tr.mask, reference=tr.reference, meta=meta
        )
        bar.update()
    bar.close()
    return out


def _ref_angle(trial, joint: str) -> np.ndarray | None:
    name, side = joint.rsplit("_", 1)
    for key in (f"{name}_{side}_flexion_deg", f"{joint}_flexion_deg"):
        if key in trial.reference:
            return np.asarray(trial.reference[key], float)
    return None


def _strides_in_window(contact: np.ndarray, window: np.ndarray) -> int:
    """Strides (initial contact to the next one) whose both contacts lie in ``window``."""
    on = np.asarray(contact, bool) & window
    ics = np.flatnonzero(on[1:] & ~on[:-1]) + 1
    return max(ics.size - 1, 0)


def _stride_counts(trial, result) -> tuple[int | None, int | None]:
    """Estimated and reference strides, both counted inside the reference's event window.

    The optical events cover only the capture volume (the IMUs also see the steps before and
    after it), so both counts use the span where the reference contact is defined."""
    if "contact_l" not in trial.reference or result.contact is None:
        return None, None
    n_est = n_ref = 0
    for i, s in enumerate("lr"):
        c = np.asarray(trial.reference[f"contact_{s}"], float)
        window = np.isfinite(c)
        n_ref += _strides_in_window(np.nan_to_num(c, nan=0.0) > 0.5, window)
        n_est += _strides_in_window(result.contact[:, i], window)
    return n_est, n_ref


def evaluate(trial, cfg: ProcessConfig) -> dict:
    t0 = time.perf_counter()
    every = dataclasses.replace(cfg.displacement, all_methods=True)  # every method
    r = process(trial, dataclasses.replace(cfg, displacement=every))
    out: dict = {"seconds": time.perf_counter() - t0, "warnings": list(r.warnings)}
    ref_p = np.asarray(trial.reference["pelvis_m"], float)
    for m in METHODS:
        e = path_errors_rigid(r.displacements[m], ref_p)
        out[f"path_{m}_pct"] = e["rmse_pct"]
        out[f"path_{m}_m"] = e["rmse_m"]
    out["path_ref_m"] = path_errors_rigid(r.displacements["fk"], ref_p)["path_m"]
    ok = np.isfinite(ref_p).all(1)
    idx = np.flatnonzero(ok)
    # walked distance over the reference's own span, against the reference path
    out["distance_m"] = r.summary.get("distance_m")
    out["ref_distance_m"] = float(np.linalg.norm(ref_p[idx[-1], :2] - ref_p[idx[0], :2]))
    ja = r.joint_angles_deg
    knee, hip = [], []
    for joint in JOINTS:
        ref = _ref_angle(trial, joint)
        if ref is None or joint.startswith("ankle"):
            continue
        est = ja[:, JOINTS.index(joint), 0]
        e = angle_errors(est, ref)
        n_st = int(round(cfg.alignment.standing_s * trial.sampling_rate_hz))
        st_ref = ref[:n_st]
        st = (
            float(np.nanmean(est[:n_st]) - np.nanmean(st_ref))
            if np.isfinite(st_ref).any()
            else float("nan")
        )
        out[f"{joint}_rmse_deg"] = e["rmse_deg"]
        out[f"{joint}_rmse_no_offset_deg"] = e["rmse_no_offset_deg"]
        out[f"{joint}_standing_error_deg"] = st
        (knee if joint.startswith("knee") else hip).append(e["rmse_deg"])
    out["knee_rmse_deg"] = float(np.nanmean(knee)) if knee else float("nan")
    out["hip_rmse_deg"] = float(np.nanmean(hip)) if hip else float("nan")
    out["strides"], out["ref_strides"] = _stride_counts(trial, r)
    return out


def score(row: dict, decision: str) -> float:
    """The number a decision is judged by (lower is better)."""
    if decision == "knee_zero":
        return row["knee_rmse_deg"]
    if decision == "stance":
        # the default method's path error (%) and the stride count error (% of the reference)
        if row["ref_strides"] is None:
            return row["path_zupt_pct"]
        miss = abs(row["strides"] - row["ref_strides"]) / max(row["ref_strides"], 1)
        return row["path_zupt_pct"] + 100 * miss / 10
    # alignment: knee RMSE (deg) and the best method's path error (%), equally weighted
    return row["knee_rmse_deg"] / 3.5 + min(row[f"path_{m}_pct"] for m in METHODS) / 1.0


REAL = ("kiel",)
"""Datasets recorded from people (the judges); the others (the simulator) break near-ties."""

NEAR_TIE = 1.05
"""Options whose worst real-dataset score is within this factor of the best one tie."""


def _decide(per: dict[str, dict[str, float]], options: list[str]) -> dict:
    """The rule: real recordings judge, the simulator breaks near-ties, never alone.

    1. each option's worst score over the real datasets; 2. the options within
    :data:`NEAR_TIE` of the best of those; 3. among them, the lexicographic minimax over every
    dataset (the worst dataset first, then the next). Leave-one-dataset-out is reported beside:
    for each held-out dataset, the option that the others would pick and its score there.
    """
    real = [d for d in per if d in REAL] or list(per)
    real_worst = {o: max(per[d][o] for d in real) for o in options}
    best = min(real_worst.values())
    tied = [o for o in options if real_worst[o] <= best * NEAR_TIE]

    def key(o):
        return sorted((per[d][o] for d in per), reverse=True)

    default = min(tied, key=key)
    lodo = {}
    for held in per:
        others = [d for d in per if d != held]
        if not others:
            continue
        pick = min(options, key=lambda o: np.mean([per[d][o] for d in others]))
        lodo[held] = {"chosen_on_others": pick, "score_on_held_out": per[held][pick]}
    worst = {o: max(per[d][o] for d in per) for o in options}
    return {
        "scores": per,
        "lodo": lodo,
        "worst": worst,
        "real_worst": real_worst,
        "tied_on_real": tied,
        "default": default,
    }


def choose(table: dict[str, dict[str, dict[str, dict]]], decision: str) -> dict:
    """The default of one decision from its per-trial rows (see :func:`_decide`)."""
    options = list(next(iter(table.values())).keys())
    per = {
        ds: {o: float(np.mean([score(r, decision) for r in rows[o].values()])) for o in options}
        for ds, rows in table.items()
    }
    return _decide(per, options)


def displacement_choice(rows: dict[str, dict[str, dict]]) -> dict:
    per = {
        ds: {m: float(np.mean([r[f"path_{m}_pct"] for r in trs.values()])) for m in METHODS}
        for ds, trs in rows.items()
    }
    return _decide(per, list(METHODS))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sim-walks", type=int, default=3)
    ap.add_argument("--sim-length-m", type=float, default=40.0)
    ap.add_argument(
        "--out",
        type=Path,
        default=None,
        help="old spelling: the results files' path without extension (instead of "
        "--out-dir and --suffix)",
    )
    ap.add_argument(
        "--markdown-only",
        action="store_true",
        help="rewrite the .md from the committed .json (no processing)",
    )
    harness.add_common_options(ap, progress=True)
    args = ap.parse_args(argv)
    if args.out is not None:
        out_dir, stem = args.out.parent, args.out.name
    else:
        out_dir, stem = args.out_dir, "bench_real_walks" + harness.results_suffix(args.suffix)
    if args.markdown_only:
        res, env = harness.read_results(out_dir / f"{stem}.json")
        harness.write_markdown(out_dir / f"{stem}.md", markdown(res), env)
        return 0
    env = harness.environment()
    t_start = time.perf_counter()
    show = not args.no_progress
    sims = sim_trials(args.sim_walks, args.sim_length_m, show_progress=show)
    datasets = {"kiel": kiel_trials(), "sim": sims}
    datasets = {k: v for k, v in datasets.items() if v}
    if not datasets:
        print("no dataset available", file=sys.stderr)
        return 1
    n_runs = sum(map(len, datasets.values())) * (1 + sum(map(len, CANDIDATES.values())))
    bar = progress(n_runs, "bench_real_walks", unit="run", enabled=show)

    def run(tr, cfg) -> dict:
        row = evaluate(tr, cfg)
        bar.update()
        return row

    default_rows = {
        ds: {name: run(tr, ProcessConfig()) for name, tr in trs.items()}
        for ds, trs in datasets.items()
    }
    decisions = {}
    for decision, opts in CANDIDATES.items():
        bar.stage(decision)
        table = {
            ds: {o: {n: run(tr, cfg) for n, tr in trs.items()} for o, cfg in opts.items()}
            for ds, trs in datasets.items()
        }
        decisions[decision] = {"choice": choose(table, decision), "rows": table}
    bar.close()
    decisions["displacement"] = {"choice": displacement_choice(default_rows)}
    result = {
        "wall_s": time.perf_counter() - t_start,
        "defaults": default_rows,
        "decisions": decisions,
    }
    harness.write_results(
        "bench_real_walks",
        markdown=markdown(result),
        results=result,
        env=env,
        argv=argv,
        stem=stem,
        out_dir=out_dir,
        echo=True,
    )
    return 0


def _f(x, nd=1):
    return "–" if x is None or (isinstance(x, float) and not np.isfinite(x)) else f"{x:.{nd}f}"


def markdown(res: dict) -> str:
    lines = [
        "# bench_real_walks: the seven-sensor chain on real walks, defaults across datasets",
        "",
        f"`python benchmarks/bench_real_walks.py` · {res['wall_s']:.0f} s",
        "",
        "## The defaults, per trial",
        "",
        "Pelvis path RMSE after a 2-D rigid fit, % of the reference path; flexion RMSE with the "
        "offset (without it in brackets); standing knee minus reference; walked distance "
        "(`summary['distance_m']`) beside the reference start-to-end distance.",
        "",
        "| trial | fk % | fused % | zupt % | knee L ° | knee R ° | hip L ° | hip R ° | "
        "stand knee L/R ° | strides (ref) | distance m (ref) |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for ds, rows in res["defaults"].items():
        for name, r in rows.items():

            def ang(j, r=r):
                return f"{_f(r.get(f'{j}_rmse_deg'))} ({_f(r.get(f'{j}_rmse_no_offset_deg'))})"

            st = (
                f"{_f(r.get('knee_l_standing_error_deg'))}/{_f(r.get('knee_r_standing_error_deg'))}"
            )
            lines.append(
                f"| {ds}/{name} | {_f(r['path_fk_pct'])} | {_f(r['path_fused_pct'])} | "
                f"{_f(r['path_zupt_pct'])} | {ang('knee_l')} | {ang('knee_r')} | "
                f"{ang('hip_l')} | {ang('hip_r')} | {st} | {r['strides']} "
                f"({r['ref_strides']}) | {_f(r['distance_m'], 2)} ({_f(r['ref_distance_m'], 2)}) |"
            )
    lines += [
        "",
        "## Decisions",
        "",
        "Rule (`_decide`): real recordings judge (the best worst-case score over the real "
        f"datasets `{', '.join(REAL)}`; options within {NEAR_TIE:g}x of it tie); the simulator "
        "only breaks ties (lexicographic minimax over every dataset), never alone. Leave one "
        "dataset out is shown beside: where it disagrees, the simulator would have picked "
        "against the real walks.",
        "",
    ]
    for decision, d in res["decisions"].items():
        c = d["choice"]
        lines.append(f"### {decision}: default `{c['default']}`")
        lines.append("")
        opts = list(next(iter(c["scores"].values())).keys())
        lines.append("| dataset | " + " | ".join(opts) + " |")
        lines.append("|---|" + "---|" * len(opts))
        for ds, sc in c["scores"].items():
            lines.append(f"| {ds} | " + " | ".join(_f(sc[o], 2) for o in opts) + " |")
        if "real_worst" in c:
            lines.append(
                "| worst real dataset | "
                + " | ".join(_f(c["real_worst"][o], 2) for o in opts)
                + " |"
            )
        lines.append("| worst dataset | " + " | ".join(_f(c["worst"][o], 2) for o in opts) + " |")
        for held, v in c["lodo"].items():
            lines.append(
                f"- held out `{held}`: chosen on the others `{v['chosen_on_others']}`, "
                f"score there {_f(v['score_on_held_out'], 2)}"
            )
        lines.append("")
    lines.append(
        "Scores: knee zero = mean knee flexion RMSE (°, with offset); alignment = knee RMSE / 3.5° "
        "+ best method's path RMSE / 1 %; stance = zupt path RMSE (%) + stride count error / 10 "
        "(% of the reference); displacement = path RMSE (%)."
    )
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    sys.exit(main())
