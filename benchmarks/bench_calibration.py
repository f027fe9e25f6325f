"""Sensor calibration on real data: Ferraris vs imucal's expected result, magnetometer fit.

1. Ferraris (``jaxmocap.calibrate.ferraris_calibrate``) on imucal's ``annotated_session.csv``
   with imucal's settings (g = 9.81, turns of −360°), compared element by element with the
   calibration imucal's own regression test stores (``reference_results/``); plus the fit
   residuals on the continuous ``example_ferraris_session.csv``.
2. Magnetometer hard/soft-iron fit (``fit_magnetometer``, optimistix LM, float64) on the
   ``full-sphere`` sweep of the sunsided MPU6050 + HMC5883L set (EUPL, read in place): spread
   of the field norm (std/|mean| and max−min) before and after, beside, in the same process on
   the same samples, (a) the common min/max per-axis offset-and-scale fix, (b) our algebraic
   start alone, (c) SciPy ``least_squares`` (TRF, ``soft_l1`` loss) on the same model and
   start, as an independent solver. Fit time: first call (compile + run) apart from steady
   state (min of repeats, ``block_until_ready``).
3. Gyroscope bias from a still start and the 2×360° turns of the rotate-* recordings
   (integrated angle about the turn axis after bias removal, vs 720° nominal).

Run: ``.venv/bin/python benchmarks/bench_calibration.py [--write-records]`` (≈ 1 min on 2 CPU
cores; device-agnostic: ``JAX_PLATFORMS=cuda`` runs it on a GPU). ``--write-records`` also
writes the example records ``calibration/sensors/imucal-*.toml`` (MIT-licensed source data).
Writes ``benchmarks/results/bench_calibration.json`` and ``.md``.
"""

from __future__ import annotations

import argparse
import math
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import _harness as harness  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
import optimistix  # noqa: E402
from scipy.optimize import least_squares  # noqa: E402

from jaxmocap import calibrate as cal  # noqa: E402
from jaxmocap.io.datasets import imucal, sunsided  # noqa: E402

HERE = Path(__file__).resolve().parent
REPO = HERE.parent
DATA = harness.DATA
FIELDS = ("K_a", "R_a", "b_a", "K_g", "R_g", "K_ga", "b_g")


def timed(fn, repeats=5):
    t = harness.best_time(fn, repeats=repeats, warmup=1)
    return t.value, t.first_s, t.best_s


def ferraris_part(write_records: bool):
    root = DATA / "imucal-ferraris-calibration"
    trial = imucal.read_session(root / "annotated_session.csv")
    exp = imucal.read_expected(
        root / "reference_results" / "example_cal_from_annotated_session.json"
    )
    kw = dict(gravity_m_s2=9.81, expected_angle_rad=-2 * math.pi)
    got, first, steady = timed(lambda: cal.ferraris_from_trial(trial, **kw))
    rows = {}
    for k in FIELDS:
        a, b = np.asarray(getattr(got, k)), np.asarray(getattr(exp, k))
        d = np.abs(a - b)
        rel = d / np.maximum(np.abs(b), 1e-300)
        rows[k] = {
            "max_abs_diff": float(d.max()),
            "max_rel_diff_nonzero": float(rel[np.abs(b) > 0].max()),
            "max_abs_value": float(np.abs(b).max()),
            "diff": d.tolist(),
        }
    labels = cal.section_labels(trial.n_samples, trial.meta["sections"])
    s = trial.sensors["imu"]
    q_ann = cal.ferraris_quality(
        got, s.acc, s.gyr, labels, 204.8, gravity_m_s2=9.81, expected_angle_rad=-2 * math.pi
    )
    # continuous session (already in m/s², deg/s -> rad/s by the reader)
    tr2 = imucal.read_session(root / "example_ferraris_session.csv")
    r2 = cal.ferraris_from_trial(tr2, expected_angle_rad=-2 * math.pi)
    lab2 = cal.section_labels(tr2.n_samples, tr2.meta["sections"])
    s2 = tr2.sensors["imu"]
    q2 = cal.ferraris_quality(r2, s2.acc, s2.gyr, lab2, 102.4, expected_angle_rad=-2 * math.pi)
    raw_g = np.linalg.norm(np.asarray(s2.acc)[(lab2 >= 0) & (lab2 < 6)], axis=1) - 9.80665
    q2["gravity_norm_rms_raw_m_s2"] = float(np.sqrt(np.mean(raw_g**2)))
    auto = cal.six_pose_labels(s2.gyr, s2.acc, 102.4, min_duration_s=2.0)
    a6 = cal.acc_six_pose(s2.acc, auto)
    d6 = float(np.max(np.abs(np.asarray(a6.matrix) - np.asarray(r2.acc_calibration().matrix))))
    # imucal's stored result assumes clockwise turns (-360 deg); in annotated_session.csv the
    # turns read positive, so that result has R_g ~ -I (a reflection: every rate sign flipped).
    # The record written for that unit uses +360 deg (R_g ~ +I); the example session's turns
    # really are clockwise (R_g ~ +I with -360 deg).
    ccw = cal.ferraris_from_trial(trial, gravity_m_s2=9.81, expected_angle_rad=2 * math.pi)
    q_ccw = cal.ferraris_quality(
        ccw, s.acc, s.gyr, labels, 204.8, gravity_m_s2=9.81, expected_angle_rad=2 * math.pi
    )
    if write_records:
        dest = REPO / "calibration" / "sensors"
        for sid, res, q, unit_note, ang in [
            ("imucal-annotated-session", ccw, q_ccw, "raw counts (a.u.)", 360.0),
            (
                "imucal-example-session",
                r2,
                q2,
                "m/s^2 and rad/s as the jaxmocap reader gives",
                -360.0,
            ),
        ]:
            quality = {"protocol": "ferraris", "expected_angle_deg": ang, **q}
            rec = cal.SensorRecord.create(
                sid,
                date="2026-12-13",
                model="unnamed IMU of the imucal examples (mad-lab-fau/imucal, MIT)",
                acc=res.acc_calibration(),
                gyr=res.gyr_calibration(),
                quality=quality,
                notes=f"Example record computed by benchmarks/bench_calibration.py from the imucal "
                f"example data; inputs in {unit_note}.",
            )
            cal.write_record(dest / f"{sid}.toml", rec)
    return {
        "compare_with_imucal_expected": rows,
        "ferraris_time_s": {"first_call": first, "steady": steady},
        "annotated_session_quality": q_ann,
        "annotated_session_R_g_diag_with_minus_360": np.diag(np.asarray(got.R_g)).tolist(),
        "example_session_quality": q2,
        "six_pose_fallback_vs_ferraris_acc_matrix_max_abs_diff": d6,
    }


def minmax_fix(m):
    lo, hi = m.min(0), m.max(0)
    b = (hi + lo) / 2
    half = (hi - lo) / 2
    return (m - b) * (half.mean() / half)


def scipy_peer(m, start):
    """Same model (b, S = L L^T with log-diagonal, det S = 1, field fitted), SciPy TRF."""
    tril = np.tril_indices(3)
    diag = [i for i, (r, c) in enumerate(zip(*tril)) if r == c]
    s0 = np.asarray(start.soft_iron)
    l0 = np.linalg.cholesky(s0)[tril]
    l0[diag] = np.log(l0[diag])
    x0 = np.concatenate([np.asarray(start.hard_iron), l0, [np.log(float(start.field_ut))]])

    def unpack(x):
        lv = x[3:9].copy()
        lv[diag] = np.exp(lv[diag])
        low = np.zeros((3, 3))
        low[tril] = lv
        s = low @ low.T
        return x[:3], s / np.linalg.det(s) ** (1 / 3), np.exp(x[9])

    def res(x):
        b, s, f = unpack(x)
        return np.linalg.norm((m - b) @ s.T, axis=1) - f

    sol = least_squares(
        res, x0, loss="soft_l1", f_scale=0.02 * float(start.field_ut), method="trf", x_scale="jac"
    )
    b, s, f = unpack(sol.x)
    return (b, s, f), sol


def mag_part():
    path = DATA / "mpu6050-hmc5883l-sunsided" / "set-2" / "full-sphere"
    _, mag = sunsided.read_magnetometer(path)
    fit, first, steady = timed(lambda: cal.fit_magnetometer(mag))
    fit_known, _, steady_known = timed(lambda: cal.fit_magnetometer(mag, field_ut=48.0))
    after = np.asarray(cal.apply_mag(fit.calibration, mag))
    start = np.asarray(cal.apply_mag(fit.start, mag))
    t0 = time.perf_counter()
    (pb, ps, _), sol = scipy_peer(mag, fit.start)
    peer = (mag - pb) @ ps.T
    t_peer = time.perf_counter() - t0
    # the same sweep with 2 % gross outliers injected (fixed seed): robustness
    rng = np.random.default_rng(0)
    bad = mag.copy()
    idx = rng.choice(len(bad), len(bad) // 50, replace=False)
    bad[idx] += rng.choice([-1.0, 1.0], (len(idx), 3)) * rng.uniform(10, 30, (len(idx), 3))
    fit_bad = cal.fit_magnetometer(bad)
    (bb, bs, _), _ = scipy_peer(bad, fit_bad.start)
    clean_idx = np.setdiff1d(np.arange(len(bad)), idx)

    def on_clean(cal_model):
        return cal.field_norm_spread(np.asarray(cal.apply_mag(cal_model, mag))[clean_idx])

    outliers = {
        "n_outliers": int(len(idx)),
        "spread_on_clean_samples": {
            "raw": cal.field_norm_spread(mag[clean_idx]),
            "algebraic_start": on_clean(fit_bad.start),
            "jaxmocap_lm": on_clean(fit_bad.calibration),
            "scipy_trf_soft_l1": cal.field_norm_spread((mag[clean_idx] - bb) @ bs.T),
        },
        "flagged_outliers_found": int(np.sum(~np.asarray(fit_bad.inliers)[idx])),
        "clean_samples_rejected": int(np.sum(~np.asarray(fit_bad.inliers)[clean_idx])),
    }
    # dip-angle consistency with the accelerometer (axes check)
    trial = sunsided.read_log(path)
    mc = np.asarray(cal.apply_mag(fit.calibration, trial.sensors["imu"].mag))
    f = np.asarray(trial.sensors["imu"].acc)
    ang = np.degrees(
        np.arccos(
            np.clip(
                np.sum(mc * f, 1) / np.linalg.norm(mc, axis=1) / np.linalg.norm(f, axis=1), -1, 1
            )
        )
    )
    return {
        "n_samples": int(mag.shape[0]),
        "spread": {
            "raw": cal.field_norm_spread(mag),
            "minmax_offset_scale": cal.field_norm_spread(minmax_fix(mag)),
            "algebraic_start": cal.field_norm_spread(start),
            "jaxmocap_lm": cal.field_norm_spread(after),
            "jaxmocap_lm_inliers": cal.field_norm_spread(after[np.asarray(fit.inliers)]),
            "scipy_trf_soft_l1": cal.field_norm_spread(peer),
        },
        "jaxmocap": {
            "result": str(fit.result == optimistix.RESULTS.successful and "successful" or "failed"),
            "n_steps": int(fit.n_steps),
            "n_inliers": int(np.sum(np.asarray(fit.inliers))),
            "field_fitted_ut": float(fit.calibration.field_ut),
            "hard_iron_ut": np.asarray(fit.calibration.hard_iron).tolist(),
            "soft_iron": np.asarray(fit.calibration.soft_iron).tolist(),
            "time_first_call_s": first,
            "time_steady_s": steady,
            "time_steady_known_field_s": steady_known,
            "known_field_48ut_rel_std": cal.field_norm_spread(
                np.asarray(cal.apply_mag(fit_known.calibration, mag))
            )["norm_rel_std"],
        },
        "with_injected_outliers": outliers,
        "scipy": {"time_s": t_peer, "nfev": int(sol.nfev), "status": int(sol.status)},
        "dip_vs_specific_force_deg": {"mean": float(ang.mean()), "std": float(ang.std())},
    }


def gyro_part():
    base = DATA / "mpu6050-hmc5883l-sunsided" / "set-2"
    out = {}
    tr = sunsided.read_log(base / "unmoved-with-x-pointing-forward-10min")
    s = tr.sensors["imu"]
    g, q = cal.gyro_bias_from_still_start(s.gyr, s.acc, tr.sampling_rate_hz)
    out["still_start_10min"] = {
        "bias_deg_s": np.degrees(np.asarray(g.bias)).tolist(),
        "still_duration_s": q["still_duration_s"],
        "bias_std_deg_s": np.degrees(q["bias_std"]).tolist(),
    }
    turns = {}
    bias10 = np.asarray(g.bias)  # the unit's bias from the 10-min still log
    for rec, axis in [
        ("rotate-ccw-around-x-pointing-forward", 0),
        ("rotate-ccw-around-y-pointing-left", 1),
        ("rotate-ccw-around-z-pointing-up", 2),
    ]:
        tr = sunsided.read_log(base / rec)
        s = tr.sensors["imu"]
        w = np.asarray(s.gyr)
        dt = np.diff(np.asarray(tr.time_s), prepend=np.asarray(tr.time_s)[0])
        raw = float(np.degrees(np.sum(w[:, axis] * dt)))
        cor = float(np.degrees(np.sum((w[:, axis] - bias10[axis]) * dt)))
        turns[rec] = {"raw_deg": raw, "bias_removed_deg": cor, "nominal_abs_deg": 720.0}
    out["turns"] = turns
    return out


def to_md(res):
    lines = [
        "# bench_calibration",
        "",
        "Float64. Shared machine: times vary several-fold between runs when other jobs run; "
        "compare within one run only.",
        "",
        "## Ferraris vs imucal expected result (annotated_session.csv)",
        "",
        "| parameter | max abs diff | max rel diff | max abs value |",
        "|---|---|---|---|",
    ]
    for k, v in res["ferraris"]["compare_with_imucal_expected"].items():
        lines.append(
            f"| {k} | {v['max_abs_diff']:.3g} | {v['max_rel_diff_nonzero']:.3g} | "
            f"{v['max_abs_value']:.4g} |"
        )
    f = res["ferraris"]
    lines += [
        "",
        f"Ferraris solve: first call {f['ferraris_time_s']['first_call'] * 1e3:.1f} ms, "
        f"steady {f['ferraris_time_s']['steady'] * 1e3:.2f} ms.",
        "",
        "| session | gravity-norm RMS after (m/s²) | turn-angle error (°) "
        "| static rate RMS (rad/s) | max abs K_ga / s.e. |",
        "|---|---|---|---|---|",
    ]
    for name, q in [
        ("annotated (raw counts)", f["annotated_session_quality"]),
        ("example (SI)", f["example_session_quality"]),
    ]:
        lines.append(
            f"| {name} | {q['gravity_norm_rms_m_s2']:.4f} | "
            f"{q['rotation_angle_error_deg']:.2e} | {q['static_rate_rms_rad_s']:.4f} | "
            f"{q['g_sensitivity_max_abs_over_se']:.1f} |"
        )
    lines += [
        "",
        f"Example session raw gravity-norm RMS: "
        f"{f['example_session_quality']['gravity_norm_rms_raw_m_s2']:.4f} m/s². "
        f"Six-pose fallback (auto-labelled) vs Ferraris acc matrix: max abs diff "
        f"{f['six_pose_fallback_vs_ferraris_acc_matrix_max_abs_diff']:.2e}.",
        "",
        f"## Magnetometer, sunsided full-sphere ({res['mag']['n_samples']} samples, µT)",
        "",
        "| method | mean norm (µT) | std / mean | max - min (µT) |",
        "|---|---|---|---|",
    ]
    for k, v in res["mag"]["spread"].items():
        lines.append(
            f"| {k} | {v['norm_mean']:.2f} | {v['norm_rel_std']:.4f} | {v['norm_range']:.2f} |"
        )
    j = res["mag"]["jaxmocap"]
    lines += [
        "",
        f"jaxmocap LM: {j['result']}, {j['n_steps']} steps, {j['n_inliers']} inliers, "
        f"first call {j['time_first_call_s']:.2f} s (compile), "
        f"steady {j['time_steady_s'] * 1e3:.1f} ms "
        f"(known field: {j['time_steady_known_field_s'] * 1e3:.1f} ms); SciPy TRF "
        f"{res['mag']['scipy']['time_s'] * 1e3:.0f} ms "
        f"({res['mag']['scipy']['nfev']} evaluations).",
        f"Angle between calibrated field and specific force: "
        f"{res['mag']['dip_vs_specific_force_deg']['mean']:.1f} ± "
        f"{res['mag']['dip_vs_specific_force_deg']['std']:.1f}°.",
        "",
        f"With {res['mag']['with_injected_outliers']['n_outliers']} gross outliers injected "
        "(10-30 µT per axis, seed 0), spread on the clean samples:",
        "",
        "| method | std / mean | max - min (µT) |",
        "|---|---|---|",
        *[
            f"| {k} | {v['norm_rel_std']:.4f} | {v['norm_range']:.2f} |"
            for k, v in res["mag"]["with_injected_outliers"]["spread_on_clean_samples"].items()
        ],
        "",
        f"Outliers rejected: {res['mag']['with_injected_outliers']['flagged_outliers_found']}"
        f" of {res['mag']['with_injected_outliers']['n_outliers']}; clean samples rejected: "
        f"{res['mag']['with_injected_outliers']['clean_samples_rejected']}.",
        "",
        "## Gyroscope (sunsided)",
        "",
        "Still-start bias (10-min log, used for the turns below): "
        f"{np.round(res['gyro']['still_start_10min']['bias_deg_s'], 3).tolist()} °/s.",
        "",
        "| turns | raw (°) | bias removed (°) | nominal |",
        "|---|---|---|---|",
    ]
    for k, v in res["gyro"]["turns"].items():
        lines.append(f"| {k} | {v['raw_deg']:.1f} | {v['bias_removed_deg']:.1f} | ±720 |")
    return "\n".join(lines) + "\n"


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument(
        "--write-records",
        action="store_true",
        help="also write the example records calibration/sensors/imucal-*.toml",
    )
    args = harness.add_common_options(ap).parse_args(argv)
    env = harness.environment(extra_modules=("optimistix", "scipy"))
    for sub in ("imucal-ferraris-calibration", "mpu6050-hmc5883l-sunsided"):
        harness.require_data(DATA / sub, "bench_calibration")
    res = {}
    res["ferraris"] = ferraris_part(args.write_records)
    res["mag"] = mag_part()
    res["gyro"] = gyro_part()
    harness.write_results(
        "bench_calibration",
        markdown=to_md(res),
        results=res,
        env=env,
        argv=argv,
        suffix=harness.results_suffix(args.suffix),
        out_dir=args.out_dir,
        echo=True,
    )


if __name__ == "__main__":
    _ = jnp  # jax.numpy is imported for users extending the script on a device
    main()
