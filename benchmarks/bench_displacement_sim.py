"""Root displacement on simulated walks: the paper's Table 2 protocol, our methods beside it.

Three simulated testers (statures 1.62, 1.75, 1.88 m; each segment a few per cent off the
stature ratios, :func:`jaxmocap.sim.sample_skeletons`; different gait seeds and sensor-error
draws) each walk three 50 m straight routes and one circle. The pipeline is told only what a
lab knows: the subject's height. The simulator's segment lengths and its mountings
(``sensor_to_segment``, ``sensor_to_segment_nominal``, ``sensor_offset_m``) are removed from the
sidecar, so the segment lengths come from the stature ratios and the sensor-to-segment
alignment from the pipeline's own default (as ``sim_trials`` in ``bench_real_walks.py``).
Each trial goes through ``jaxmocap.pipeline.process`` with its defaults (``ProcessConfig()``:
standing alignment with a shared 9-axis heading, knee zero from the standing pose, adaptive
stance, ``zupt`` summary displacement) and the pelvis trajectory of every displacement method
is compared with the simulator's truth:

- (a) ``paper``: Gong & Ding Eq. 12-15 as printed; ``paper_abs``: its charitable reading;
- (b) ``signed``: signed sagittal angles of the support leg;
- (c) ``fk``: 3-D chain anchored on the stance foot (the default);
- (d) ``zupt``: the two foot INS alone (15-state ESKF, ZUPT), pelvis placed from them;
- (d)+(c) ``fused``: both foot INS fused with the chain (inter-foot vector, foot attitude).

Configurations: ``9D`` (uncalibrated units as the mpu6050 preset draws them),
``9D_calibrated`` (what a user does first: gyroscope bias from the standing second of each
trial, and magnetometer hard/soft iron fitted by ``jaxmocap.calibrate.fit_magnetometer`` to a
*simulated calibration sweep* of the same units — the whole body tumbled through all
orientations away from the floor's field, same seed so the same unit errors; the fitted, not
the true, calibration is applied), ``6D`` (no magnetometer), ``9D_full_calibration`` (every
unit calibrated as a careful user does before the walks, each part fitted, no truth used: a
simulated Ferraris session of each unit for accelerometer bias/scale/misalignment and
gyroscope scale/misalignment, the magnetometer ellipsoid on the tumble sweep and then its
alignment to the gyroscope axes, ``jaxmocap.calibrate.fit_mag_alignment``; the records applied
with ``apply_calibration``, so the pipeline's ``foot_heading="auto"`` takes each foot INS's
heading from its own magnetometer) and ``9D_full_calibration_filter_heading`` (the same
units, the fused foot INS held in heading by the orientation filter as in the other configs).
``oracle_exact_lengths`` (a diagnostic, not a result: the fully calibrated units with the
simulator's exact segment lengths, side means, in the sidecar) isolates what the stature
ratios cost.

A diagnosis table (one walk per tester, straight, fully calibrated units) isolates the error
sources with the truth: true vs estimated segment orientations, reference vs detected contacts,
the simulator's exact skeleton in the chain.

Circles are closed loops (the final error says little): their headline is the RMSE along the
path (the paper's measure, 1.3 m), raw, start-aligned and after the oracle rotation.

Errors are reported as estimated (world frame, heading errors count) and after the rotation
about the start that best fits the truth (``rot``), as trajectory plots usually align them.

    python benchmarks/bench_displacement_sim.py [--quick] [--noise mpu6050]

``--quick``: one tester, one 20 m straight walk and the circle.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import pickle
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import dataclasses  # noqa: E402

import _harness as harness  # noqa: E402
import numpy as np  # noqa: E402

import jaxmocap  # noqa: E402
from jaxmocap import DisplacementConfig, Trial, calibrate  # noqa: E402
from jaxmocap._progress import progress  # noqa: E402
from jaxmocap.conventions import PLACEMENTS  # noqa: E402
from jaxmocap.displacement import chain_support, fk_displacement  # noqa: E402
from jaxmocap.evaluate import trajectory_errors  # noqa: E402
from jaxmocap.orientation import VqfConfig  # noqa: E402
from jaxmocap.pipeline import ProcessConfig, _stance, process, support_contact  # noqa: E402
from jaxmocap.sim import (  # noqa: E402
    GaitParams,
    circle,
    sample_skeletons,
    sensor_model,
    simulate_calibration,
    simulate_motion,
    simulate_walk,
    straight,
    tumble_motion,
)

PAPER = {
    "straight": "Table 2: RMSE 0.5-0.9 m over 50 m routes, 'accuracy' 0.5-0.9 %",
    "circle": "abstract: RMSE 1.3 m on circular routes",
}
# Simulated trials and calibration sweeps are cached on disk (pickles), keyed by every
# parameter and by the source of jaxmocap.sim, so a re-run only repeats the processing.
CACHE = Path(os.environ.get("JAXMOCAP_BENCH_CACHE", "/tmp/jaxmocap_bench_cache"))
BUCKET = 1000  # trial lengths padded (longer final standing) to multiples: one compile each
START_M = 2.0  # "start-aligned": heading of the first START_M metres of the path
TESTERS = [(1.62, 11, 116.0), (1.75, 22, 110.0), (1.88, 33, 104.0)]  # height m, seed, cadence
# sidecar keys a lab does not have: the simulator's true and nominal mountings and lever arms
SIM_ONLY_META = ("sensor_to_segment", "sensor_to_segment_nominal", "sensor_offset_m")


def tester_skeleton(height: float, seed: int):
    """The tester's body: ``height`` exactly, each segment scattered about the stature ratios
    (:func:`jaxmocap.sim.sample_skeletons`: 3 % per segment, 0.5 % per side)."""
    sks, _ = sample_skeletons(1, seed=seed, height_mean_m=height, height_sd_m=0.0)
    return sks[0]


METHODS = ("paper", "paper_abs", "signed", "fk", "zupt", "fused")


def _sim_source_hash() -> str:
    h = hashlib.sha256()
    for f in sorted((Path(jaxmocap.__file__).parent / "sim").glob("*.py")):
        h.update(f.read_bytes())
    return h.hexdigest()[:16]


def _sk_key(sk) -> list:
    return [np.round(np.asarray(x, float), 9).tolist() for x in jax.tree_util.tree_leaves(sk)]


def cached(key: dict, fn, *args):
    """``fn(*args)`` cached in :data:`CACHE` under a hash of ``key`` and the simulator's source."""
    k = json.dumps({**key, "sim": _sim_source_hash()}, sort_keys=True, default=str)
    path = CACHE / (hashlib.sha256(k.encode()).hexdigest()[:24] + ".pkl")
    if path.exists():
        with path.open("rb") as f:
            return pickle.load(f)
    out = fn(*args)
    CACHE.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp")
    with tmp.open("wb") as f:
        pickle.dump(out, f)
    tmp.replace(path)
    return out


def start_aligned_errors(est, ref, start_m: float = START_M) -> dict:
    """Errors after rotating the estimate about its start so that the direction of its first
    ``start_m`` metres equals the reference's first ``start_m`` metres (what a user who
    knows only the direction of the first steps can do: no oracle fit to the whole path).
    Each path's own first sample ``start_m`` away from its start gives its direction."""
    e = np.asarray(est, float)[:, :2]
    r = np.asarray(ref, float)[:, :2]
    e0 = e - e[0]
    r0 = r - r[0]

    def direction(p):
        far = np.flatnonzero(np.linalg.norm(p, axis=1) >= start_m)
        v = p[far[0]] if far.size else p[-1]
        return np.arctan2(v[1], v[0])

    th = direction(r0) - direction(e0)
    c, s_ = np.cos(th), np.sin(th)
    er = np.stack([c * e0[:, 0] - s_ * e0[:, 1], s_ * e0[:, 0] + c * e0[:, 1]], 1)
    d = np.linalg.norm(er - r0, axis=1)
    dist = float(np.sum(np.linalg.norm(np.diff(r, axis=0), axis=1)))
    return {
        "final_error_start_m": float(d[-1]),
        "final_error_start_pct": float(100 * d[-1] / dist),
        "rmse_start_m": float(np.sqrt(np.mean(d**2))),
        "start_heading_correction_deg": float(np.rad2deg(np.angle(np.exp(1j * th)))),
    }


def errors(est, ref) -> dict:
    e = {**trajectory_errors(est, ref), **start_aligned_errors(est, ref)}
    e["rmse_pct"] = 100 * e["rmse_m"] / e["distance_m"]  # RMSE along the path, % of its length
    return e


def calibrate_trial(
    trial: Trial, sk, noise: str, seed: int, sampling_rate_hz: float
) -> tuple[Trial, dict]:
    """Gyroscope bias from the standing start, magnetometer iron from a simulated sweep."""
    model = sensor_model(noise).without("mag_disturbance")
    sweep = cached(
        {
            "what": "sweep",
            "noise": noise,
            "skeleton": _sk_key(sk),
            "seed": seed,
            "rate": sampling_rate_hz,
        },
        simulate_motion,
        sk,
        tumble_motion(),
        model,
        sampling_rate_hz,
        seed,
    )
    n_stand = int(0.8 * sampling_rate_hz)
    sensors, info = {}, {}
    for p in PLACEMENTS:
        s = trial.sensors[p]
        fit = calibrate.fit_magnetometer(np.asarray(sweep.sensors[p].mag))
        mag = np.asarray(calibrate.apply_mag(fit.calibration, np.asarray(s.mag)))
        gyr = np.asarray(s.gyr)
        bias = gyr[:n_stand].mean(axis=0)
        sensors[p] = {"acc": np.asarray(s.acc), "gyr": gyr - bias, "mag": mag}
        true_hi = np.asarray(trial.meta["simulator"]["sensor_errors"]["hard_iron_uT"][p])
        true_bg = np.asarray(trial.meta["simulator"]["sensor_errors"]["gyr_bias"][p])
        info[p] = {
            "hard_iron_error_uT": float(
                np.linalg.norm(np.asarray(fit.calibration.hard_iron) - true_hi)
            ),
            "gyr_bias_error_dps": float(np.rad2deg(np.linalg.norm(bias - true_bg))),
        }
    ref = {k: np.asarray(v) for k, v in trial.reference.items()}
    return Trial.from_arrays(
        np.asarray(trial.time_s), sensors, reference=ref, meta=trial.meta
    ), info


def full_calibrate_trial(trial: Trial, sk, noise: str, seed: int, sampling_rate_hz: float) -> tuple:
    """Every unit calibrated as a careful user does before the walks, each part fitted from
    simulated sessions with the walk's seed (:func:`jaxmocap.sim.simulate_calibration`: a
    Ferraris session per unit for accelerometer bias/scale/misalignment and gyroscope
    scale/misalignment, the magnetometer ellipsoid on the tumble sweep, then its alignment to
    the gyroscope axes on the same sweep); the records applied with ``apply_calibration``,
    then the gyroscope bias again from the walk's standing second (it changes between
    power-ups). The quality of each fit against the simulator's truth goes into ``info``."""
    records, _ = simulate_calibration(
        sk, trial.meta["sensor_to_segment"], noise, sampling_rate_hz, seed
    )
    truth = trial.meta["simulator"]["sensor_errors"]
    info = {}
    for p, rec in records.items():
        assert rec.acc is not None and rec.gyr is not None and rec.mag is not None
        align = np.asarray(rec.mag.alignment)
        info[p] = {
            "acc_matrix_error": float(
                np.max(
                    np.abs(
                        np.asarray(rec.acc.matrix) @ np.asarray(truth["acc_scale"][p]) - np.eye(3)
                    )
                )
            ),
            "acc_bias_error_m_s2": float(
                np.linalg.norm(np.asarray(rec.acc.bias) - np.asarray(truth["acc_bias"][p]))
            ),
            "gyr_matrix_error": float(
                np.max(
                    np.abs(
                        np.asarray(rec.gyr.matrix) @ np.asarray(truth["gyr_scale"][p]) - np.eye(3)
                    )
                )
            ),
            "mag_alignment_deg": float(
                np.rad2deg(np.arccos(np.clip((np.trace(align) - 1) / 2, -1.0, 1.0)))
            ),
        }
    # applied as a user applies them: the sidecar then says the magnetometers are aligned,
    # and the pipeline's foot heading follows
    done = calibrate.apply_calibration(trial, records)
    n_stand = int(0.8 * sampling_rate_hz)
    sensors = {}
    for p, s in done.sensors.items():
        gyr = np.asarray(s.gyr)
        sensors[p] = {
            "acc": np.asarray(s.acc),
            "gyr": gyr - gyr[:n_stand].mean(axis=0),
            "mag": np.asarray(s.mag),
        }
    ref = {k: np.asarray(v) for k, v in trial.reference.items()}
    return Trial.from_arrays(np.asarray(trial.time_s), sensors, reference=ref, meta=done.meta), info


def _cut(trial: Trial, n: int) -> Trial:
    """The first ``n`` samples of a trial (all sensors, references and metadata)."""
    return Trial.from_arrays(
        np.asarray(trial.time_s)[:n],
        {
            p: {
                "acc": np.asarray(s.acc)[:n],
                "gyr": np.asarray(s.gyr)[:n],
                "mag": np.asarray(s.mag)[:n],
            }
            for p, s in trial.sensors.items()
        },
        reference={k: np.asarray(v)[:n] for k, v in trial.reference.items()},
        meta=trial.meta,
    )


def simulate_bucketed(sk, gp, route, noise, sampling_rate_hz, seed) -> Trial:
    """``simulate_walk`` with the final quiet standing lengthened so that the trial has a
    multiple of :data:`BUCKET` samples: walks of similar length then share one compile of
    every jitted stage (a new length recompiles the filters, the alignment fits and the
    fused filter, ~100 s on the loaded 2-core host). The walking part is the same walk."""
    from jaxmocap.sim import generate_walk

    dur = float(generate_walk(sk, gp, route, sampling_rate_hz).time_s[-1])
    n = int(np.ceil((dur * sampling_rate_hz + 1) / BUCKET) * BUCKET)
    extra = n / sampling_rate_hz - dur
    gp2 = dataclasses.replace(gp, stand_end_s=gp.stand_end_s + extra + 0.1)
    trial = simulate_walk(sk, gp2, route, noise, sampling_rate_hz, seed)
    if trial.n_samples < n:
        raise RuntimeError(f"bucketed walk too short: {trial.n_samples} < {n}")
    return _cut(trial, n)


def lab_view(trial: Trial, height_m: float, exact_lengths: bool = False) -> Trial:
    """The trial as a lab would have it: the subject's height, none of the simulator's
    mountings or lever arms (:data:`SIM_ONLY_META`); ``exact_lengths`` keeps the simulator's
    segment lengths too (the oracle diagnostic)."""
    meta = {k: v for k, v in trial.meta.items() if k not in SIM_ONLY_META}
    sim_subject = trial.meta["subject"]
    subject = {"id": sim_subject.get("id", "sim"), "height_m": float(height_m)}
    if exact_lengths:
        subject["segment_lengths_m"] = sim_subject["segment_lengths_m"]
    meta["subject"] = subject
    return Trial.from_arrays(
        np.asarray(trial.time_s),
        {
            p: {"acc": np.asarray(s.acc), "gyr": np.asarray(s.gyr), "mag": np.asarray(s.mag)}
            for p, s in trial.sensors.items()
        },
        reference={k: np.asarray(v) for k, v in trial.reference.items()},
        meta=meta,
    )


def _heading(q) -> np.ndarray:
    """Heading (rad) of each segment's forward (x) axis."""
    return np.asarray(jaxmocap.orientation.heading_of(np.asarray(q)))


def _with_heading(q, psi) -> np.ndarray:
    """``q`` turned about the vertical so that its forward axis has heading ``psi``."""
    d = psi - _heading(q)
    z = np.zeros_like(d)
    return np.asarray(
        jaxmocap.rotations.quat_mul(np.stack([np.cos(d / 2), z, z, np.sin(d / 2)], -1), q)
    )


def diagnose(trial: Trial, sk, res, res_pelvis, cfg) -> dict:
    """FK error with truth substituted for one input at a time (straight walk).

    ``res``: the default pipeline; ``res_pelvis``: with ``heading_reference="pelvis"``. ``sk``
    is the simulator's exact skeleton (the pipeline's own FK uses stature-ratio lengths).
    Supports: the simulator's contacts, the zero-velocity stance hand-over
    (:func:`support_contact`) and the touch-down hand-over (:func:`chain_support`)."""
    ref = np.asarray(trial.reference["pelvis_m"])
    rate = trial.sampling_rate_hz
    q_true = np.stack([np.asarray(trial.reference[f"{p}_q"]) for p in PLACEMENTS], 1)
    c_ref = np.stack([np.asarray(trial.reference[f"contact_{s}"]) > 0.5 for s in "lr"], -1)
    zv = _stance(cfg, trial, rate, [])
    q_est = res.q_world_segment
    qs = {
        "true_q": q_true,
        "est_q": q_est,
        "est_q_pelvis_heading": res_pelvis.q_world_segment,
        "est_q_true_heading": _with_heading(q_est, _heading(q_true)),
    }
    n_stand = int(1.0 * rate)
    dpsi = np.angle(np.exp(1j * (_heading(q_est) - _heading(q_true))))  # (T, 7)
    walking = np.linalg.norm(np.asarray(trial.sensors["thigh_l"].gyr), axis=-1) > 0.5
    extra = {
        "heading_err_standing_deg": float(np.rad2deg(np.mean(dpsi[:n_stand]))),
        "pelvis_heading_err_standing_deg": float(np.rad2deg(np.mean(dpsi[:n_stand, 0]))),
        "heading_err_walking_deg": float(np.rad2deg(np.mean(dpsi[walking]))),
        "pelvis_heading_err_walking_deg": float(np.rad2deg(np.mean(dpsi[walking, 0]))),
        "knee_zero_deg": res.summary.get("knee_zero_deg", float("nan")),
    }
    out = {}
    for qn, q in qs.items():
        sups = {"chain_support": chain_support(sk, q, zv, rate)}
        if qn in ("true_q", "est_q"):
            sups["ref_contact"] = c_ref
            sups["stance_support"] = support_contact(zv)
        for cn, c in sups.items():
            e = errors(np.asarray(fk_displacement(sk, q, c).pelvis_m), ref)
            out[f"{qn}+{cn}"] = {**e, **extra}
    return out


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="one tester, one 20 m walk and the circle")
    ap.add_argument("--noise", default="mpu6050", choices=("ideal", "mpu6050", "noisy"))
    harness.add_rate_option(ap, 100.0)
    ap.add_argument(
        "--routes", "--reps", dest="reps", type=int, default=3, help="straight routes per tester"
    )
    harness.add_common_options(ap, progress=True)
    args = ap.parse_args(argv)
    env = harness.environment()
    t_start = time.perf_counter()
    length = 20.0 if args.quick else 50.0
    testers = TESTERS[:1] if args.quick else TESTERS
    routes = [("straight", i, straight(length)) for i in range(1 if args.quick else args.reps)]
    routes.append(("circle", 0, circle(5.0)))
    configs = {
        "9D": ProcessConfig(),
        "9D_calibrated": ProcessConfig(),
        "6D": ProcessConfig(orientation=dataclasses.replace(VqfConfig(), use_mag=False)),
        "9D_full_calibration": ProcessConfig(),
        "9D_full_calibration_filter_heading": ProcessConfig(
            displacement=DisplacementConfig(foot_heading="filter")
        ),
        "oracle_exact_lengths": ProcessConfig(),
    }
    # every displacement method, not only the chosen one (process runs the foot-INS methods
    # only when asked since c347f41): the tables compare them all
    configs = {
        k: dataclasses.replace(
            c, displacement=dataclasses.replace(c.displacement, all_methods=True)
        )
        for k, c in configs.items()
    }
    rows = []
    diag_rows = []
    cal_info = []
    n_runs = len(testers) * len(routes) * len(configs)
    bar = progress(n_runs, "bench_displacement_sim", unit="run", enabled=not args.no_progress)
    for ti, (height, seed, cadence) in enumerate(testers):
        sk = tester_skeleton(height, seed)
        for kind, rep, route in routes:
            bar.stage(f"tester {ti + 1} {kind} {rep + 1}: simulating, calibrating")
            t0 = time.perf_counter()
            gp = GaitParams(seed=seed + rep, variability=0.02, cadence_steps_min=cadence)
            key = {
                "what": "walk",
                "skeleton": _sk_key(sk),
                "gait": repr(gp),
                "route": [kind, rep, length],
                "noise": args.noise,
                "rate": args.sampling_rate_hz,
                "seed": seed + 100 * rep,
                "bucket": BUCKET,
            }
            trial = cached(
                key,
                simulate_bucketed,
                *(sk, gp, route, args.noise, args.sampling_rate_hz, seed + 100 * rep),
            )
            t_sim = time.perf_counter() - t0
            ref = np.asarray(trial.reference["pelvis_m"])
            cal, info = cached(
                {**key, "what": "calibrated walk"},
                calibrate_trial,
                *(trial, sk, args.noise, seed + 100 * rep, args.sampling_rate_hz),
            )
            full, full_info = cached(
                {**key, "what": "fully calibrated walk", "v": 2},
                full_calibrate_trial,
                *(trial, sk, args.noise, seed + 100 * rep, args.sampling_rate_hz),
            )
            cal_info.append({"calibrated": info, "full_calibration": full_info})
            inputs = {
                "9D": lab_view(trial, height),
                "9D_calibrated": lab_view(cal, height),
                "6D": lab_view(trial, height),
                "9D_full_calibration": lab_view(full, height),
                "9D_full_calibration_filter_heading": lab_view(full, height),
                "oracle_exact_lengths": lab_view(full, height, exact_lengths=True),
            }
            for cname, cfg in configs.items():
                bar.stage(f"tester {ti + 1} {kind} {rep + 1}: {cname}")
                t0 = time.perf_counter()
                res = process(inputs[cname], cfg)
                t_proc = time.perf_counter() - t0
                if kind == "straight" and rep == 0 and cname == "9D_full_calibration":
                    pelvis_heading = dataclasses.replace(cfg.alignment, heading_reference="pelvis")
                    res_pv = process(
                        inputs[cname], dataclasses.replace(cfg, alignment=pelvis_heading)
                    )
                    for k, e in diagnose(inputs[cname], sk, res, res_pv, cfg).items():
                        diag_rows.append({"tester": ti + 1, "config": cname, "case": k, **e})
                for method, est in res.displacements.items():
                    e = errors(est, ref)
                    rows.append(
                        {
                            "tester": ti + 1,
                            "height_m": height,
                            "route": kind,
                            "rep": rep + 1,
                            "config": cname,
                            "method": method,
                            "sim_s": t_sim,
                            "process_s": t_proc,
                            **e,
                        }
                    )
                bar.write(
                    f"tester {ti + 1} {kind} {rep + 1} {cname}: fk final "
                    f"{[r for r in rows if r['method'] == 'fk'][-1]['final_error_pct']:.2f} %, "
                    "fused "
                    f"{[r for r in rows if r['method'] == 'fused'][-1]['final_error_pct']:.2f} % "
                    f"(fk start-aligned "
                    f"{[r for r in rows if r['method'] == 'fk'][-1]['final_error_start_pct']:.2f} "
                    f"%, path length "
                    f"{[r for r in rows if r['method'] == 'fk'][-1]['distance_error_pct']:+.2f} %)",
                )
                bar.update()
    bar.close()
    summary = {}
    for kind in ("straight", "circle"):
        for cname in configs:
            for method in METHODS:
                sel = [
                    r
                    for r in rows
                    if r["route"] == kind and r["config"] == cname and r["method"] == method
                ]
                if not sel:
                    continue
                agg = {
                    k: float(np.mean([r[k] for r in sel]))
                    for k in (
                        "final_error_m",
                        "final_error_pct",
                        "rmse_m",
                        "final_error_rot_pct",
                        "rmse_rot_m",
                        "rmse_pct",
                        "final_error_start_pct",
                        "rmse_start_m",
                        "distance_error_pct",
                        "heading_offset_deg",
                    )
                }
                agg["max_final_error_pct"] = float(np.max([r["final_error_pct"] for r in sel]))
                agg["max_final_error_start_pct"] = float(
                    np.max([r["final_error_start_pct"] for r in sel])
                )
                agg["max_final_error_rot_pct"] = float(
                    np.max([r["final_error_rot_pct"] for r in sel])
                )
                agg["n"] = len(sel)
                summary[f"{kind}/{cname}/{method}"] = agg
    meta = {
        "noise": args.noise,
        "sampling_rate_hz": args.sampling_rate_hz,
        "length_m": length,
        "straight_reps": len(routes) - 1,
        "code": os.environ.get("JAXMOCAP_CODE_REF", "working tree (unrecorded)"),
        "trial_length_bucket_samples": BUCKET,
        "start_aligned_m": START_M,
        "wall_s": time.perf_counter() - t_start,
        "paper": PAPER,
    }
    name = (
        "bench_displacement_sim"
        + ("_quick" if args.quick else "")
        + ("" if args.noise == "mpu6050" else f"_{args.noise}")
    )
    results = {
        "meta": meta,
        "summary": summary,
        "rows": rows,
        "diagnosis": diag_rows,
        "calibration": cal_info,
    }
    lines = [
        f"# Root displacement on simulated walks ({args.noise} sensors, "
        f"{args.sampling_rate_hz:g} Hz)",
        "",
        f"{len(testers)} tester(s) x {len([r for r in routes if r[0] == 'straight'])} straight "
        f"{length:g} m route(s) + 1 circle (r = 5 m) each"
        + (" (`--quick`)" if args.quick else "")
        + f". Paper: {PAPER['straight']}; {PAPER['circle']}. Subjects with anthropometric "
        "scatter (`sample_skeletons`: segments 3 % about the stature ratios); the pipeline "
        "gets only the height (stature-ratio lengths, its own sensor-to-segment alignment, "
        "`ProcessConfig()` defaults). `oracle_exact_lengths` = fully calibrated units with "
        "the simulator's exact segment lengths in the sidecar: a diagnostic, not a result. "
        f"Code: {meta['code']}. Wall time {meta['wall_s']:.0f} s (simulations cached).",
        "",
        "## Headline (mean over walks; max in brackets)",
        "",
        "Straight: final error (% of the walked distance), raw and start-aligned, and RMSE "
        "along the path. Circle (closed loop): RMSE along the path (the paper's measure), raw, "
        "start-aligned and after the oracle rotation, and as % of the path length.",
        "",
        "| config | method | straight final raw (%) | straight final start (%) | straight "
        "RMSE raw (m) | circle RMSE raw (m) | circle RMSE start (m) | circle RMSE rot (m) | "
        "circle RMSE raw (% of path) | circle path length err (%) |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for cname in configs:
        for method in ("fk", "zupt", "fused"):
            st = summary.get(f"straight/{cname}/{method}")
            ci = summary.get(f"circle/{cname}/{method}")
            if st is None or ci is None:
                continue
            lines.append(
                f"| {cname} | {method} | {st['final_error_pct']:.2f} "
                f"({st['max_final_error_pct']:.2f}) | {st['final_error_start_pct']:.2f} "
                f"({st['max_final_error_start_pct']:.2f}) | {st['rmse_m']:.2f} | "
                f"{ci['rmse_m']:.2f} | {ci['rmse_start_m']:.2f} | {ci['rmse_rot_m']:.2f} | "
                f"{ci['rmse_pct']:.2f} | {ci['distance_error_pct']:+.2f} |"
            )
    lines += [
        "",
        "## Every configuration and method",
        "",
        "Mean over trials. Final error as a % of the walked distance: **raw** = as estimated "
        "(world frame, magnetometer heading); **start** = start-aligned, the estimate turned "
        f"about its start so that its first {START_M:g} m point the way the true first "
        f"{START_M:g} m do (no other truth used); **rot** = after the rotation about the "
        "start that best fits the whole true path (oracle). Path length error: estimated vs "
        "true pelvis path length.",
        "",
        "The zupt method's raw heading is the body's, not the foot sensors' own: with the "
        "standing alignment each foot INS is turned so that its strides go the way the pelvis "
        "segment faces over them (the median over the foot's strides, "
        "`stride_heading_offsets`; e4edde0, 09b5a17), because a foot unit's own heading "
        "carries the field of the iron below the floor (the simulator's `mag_disturbance`), "
        "calibrated or not. Its raw error therefore carries the pelvis segment's heading "
        "error while walking (the diagnosis below) and the scatter of the stride median; its "
        "start-aligned and rot columns measure the path itself.",
        "",
        "| route | config | method | final raw (%) | max raw (%) | final start (%) | "
        "max start (%) | final rot (%) | RMSE raw (m) | RMSE start (m) | heading (deg) | "
        "path length err (%) |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for key, a in summary.items():
        kind, cname, method = key.split("/")
        lines.append(
            f"| {kind} | {cname} | {method} | {a['final_error_pct']:.2f} | "
            f"{a['max_final_error_pct']:.2f} | {a['final_error_start_pct']:.2f} | "
            f"{a['max_final_error_start_pct']:.2f} | {a['final_error_rot_pct']:.2f} | "
            f"{a['rmse_m']:.2f} | {a['rmse_start_m']:.2f} | {a['heading_offset_deg']:+.2f} | "
            f"{a['distance_error_pct']:+.2f} |"
        )
    lines += [
        "",
        "## Diagnosis: FK (c) with truth substituted (straight walk 1 of each tester, fully "
        "calibrated units; mean)",
        "",
        "Every case runs the chain with the simulator's exact skeleton (the pipeline's own FK "
        "row above uses stature-ratio lengths). `true_q` = the simulator's segment "
        "orientations; `est_q` = the pipeline's (defaults); `est_q_pelvis_heading` = body "
        "heading from the pelvis unit; `est_q_true_heading` = estimated tilt, true heading. "
        "`ref_contact` = the simulator's contacts; `stance_support` = zero-velocity stance "
        "hand-over; `chain_support` = touch-down hand-over. Heading columns: estimated minus "
        "true segment heading (mean of the seven segments) in the standing second and while "
        "walking, the pelvis alone in standing and while walking, and the floor-fitted knee "
        "zero (nan: the default standing zero fits none).",
        "",
        "| config | case | final raw (%) | final start (%) | final rot (%) | path heading (deg) "
        "| path length err (%) | seg heading standing (deg) | pelvis heading standing (deg) "
        "| seg heading walking (deg) | pelvis heading walking (deg) | knee zero (deg) |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for cname in ("9D_full_calibration",):
        for case in sorted({r["case"] for r in diag_rows}):
            sel = [r for r in diag_rows if r["config"] == cname and r["case"] == case]
            if sel:
                m = {
                    k: float(np.mean([r[k] for r in sel]))
                    for k in (
                        "final_error_pct",
                        "final_error_start_pct",
                        "final_error_rot_pct",
                        "heading_offset_deg",
                        "distance_error_pct",
                        "heading_err_standing_deg",
                        "pelvis_heading_err_standing_deg",
                        "heading_err_walking_deg",
                        "pelvis_heading_err_walking_deg",
                        "knee_zero_deg",
                    )
                }
                lines.append(
                    f"| {cname} | {case} | {m['final_error_pct']:.2f} | "
                    f"{m['final_error_start_pct']:.2f} | {m['final_error_rot_pct']:.2f} | "
                    f"{m['heading_offset_deg']:+.2f} | {m['distance_error_pct']:+.2f} | "
                    f"{m['heading_err_standing_deg']:+.2f} | "
                    f"{m['pelvis_heading_err_standing_deg']:+.2f} | "
                    f"{m['heading_err_walking_deg']:+.2f} | "
                    f"{m['pelvis_heading_err_walking_deg']:+.2f} | {m['knee_zero_deg']:+.2f} |"
                )
    hi = [v["hard_iron_error_uT"] for c in cal_info for v in c["calibrated"].values()]
    bg = [v["gyr_bias_error_dps"] for c in cal_info for v in c["calibrated"].values()]
    fc = [v for c in cal_info for v in c["full_calibration"].values()]
    am = [v["acc_matrix_error"] for v in fc]
    gm = [v["gyr_matrix_error"] for v in fc]
    ab = [v["acc_bias_error_m_s2"] for v in fc]
    ma = [v["mag_alignment_deg"] for v in fc]
    lines += [
        "",
        f"Calibration quality over all units and trials: hard-iron error after the fit "
        f"median {np.median(hi):.2f} µT (max {np.max(hi):.2f}); gyroscope bias error after the "
        f"standing estimate median {np.median(bg):.3f} °/s (max {np.max(bg):.3f}). Full "
        f"calibration (Ferraris, fitted vs true): accelerometer matrix error max|A S - I| "
        f"median {np.median(am):.1e} (max {np.max(am):.1e}), bias error median "
        f"{np.median(ab) * 1000:.1f} mm/s² (max {np.max(ab) * 1000:.1f}); gyroscope matrix "
        f"error median {np.median(gm):.1e} (max {np.max(gm):.1e}); magnetometer alignment "
        f"found {np.median(ma):.2f}° median (max {np.max(ma):.2f}°), the rotation an "
        "ellipsoid fit leaves.",
    ]
    harness.write_results(
        "bench_displacement_sim",
        markdown=lines,
        results=results,
        env=env,
        argv=argv,
        stem=name + harness.results_suffix(args.suffix),
        out_dir=args.out_dir,
        echo=True,
    )


if __name__ == "__main__":
    main()
