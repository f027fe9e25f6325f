"""Stride length per stride on the gaitmap example walk (2 x 20 m, both feet, 204.8 Hz, mocap).

Data: ``shared/data/gaitmap-example`` (MIT), recording ``healthy``; the reference is gaitmap's
own per-stride mocap heel position (``position_sample.csv``, each stride from mid-stance
``min_vel`` to the next, starting at 0): reference stride length = horizontal norm of its last
sample. Strides are the dataset's (``stride_events``: ``start``/``end`` = mocap mid-stances), so
segmentation does not enter the length error; our own segmentation (``foot_strides`` between
SHOE stance runs) is scored separately by matching each reference stride to ours by its end.

Pipeline (shared parameter set of ``_foot_common``): SHOE stance → foot INS per foot (float64)
→ length = horizontal distance between the INS positions at the stride's two mid-stance samples.
INS variants, same stance: the causal ZUPT ESKF with white noise only (the previous
parameter set), the same with the sampling noise (``acc/gyr_sampling_noise = ½``, directional),
both with the offline RTS smoother, and an ablation with the isotropic sampling noise (better
here, worse on PyShoe; see the report in ``bench_pyshoe.md``).

Diagnosis (printed and stored; mocap is used here only to *explain* errors, never to set a
parameter):

- (i)+(ii) velocity error the INS brings to each zero-velocity update: the INS velocity at the
  last sample before stance vs the mocap speed there, and its growth over the swing, measured
  against the mocap velocity of the IMU point (marker centroid plus a lever arm fitted by least
  squares in the sensor frame, yaw aligned per stride);
- the stride error against the forward component of that velocity innovation (slope, r);
- (iii) stance boundaries: MAE and bias against the SHOE threshold;
- (iv) the reference: heel vs toe vs 5th-metatarsal marker stride lengths, and
  ``position_sample.csv`` vs the continuous mocap heel marker;
- sensitivity: MAE against the sampling-noise factor ``c`` (filter and smoother).

Peer: gaitmap is not installed here and was not run; the issue quotes ~4 cm per stride for the
best tuned open pipeline on comparable data, aim < 3 cm.

Run: ``.venv/bin/python benchmarks/bench_gaitmap.py`` (~2 min on 2 cores).
"""

from __future__ import annotations

import _foot_common as fc
import _harness as harness
import jax.numpy as jnp
import numpy as np

from jaxmocap import gait
from jaxmocap.displacement import ZuptConfig, foot_strides
from jaxmocap.io.datasets import gaitmap
from jaxmocap.rotations import quat_to_matrix

NAME = "bench_gaitmap"
# a config, or ("calibrated", fields): the sampling-noise factor from the recording's own ZUPT
# innovations (fc.calibrated), per foot
VARIANTS = {
    "causal ESKF, white noise (before)": fc.ZUPT_WHITE,
    "RTS smoother, white noise": ZuptConfig(smoother=True),
    "causal ESKF + sampling noise c=1/2": fc.ZUPT,
    "RTS smoother + sampling noise c=1/2": fc.ZUPT_SMOOTH,
    "causal ESKF + calibrated sampling noise": ("calibrated", {}),
    "RTS smoother + calibrated sampling noise": ("calibrated", {"smoother": True}),
    "ablation: RTS smoother + isotropic sampling noise": ZuptConfig(
        acc_sampling_noise=0.5, gyr_sampling_noise=0.5, sampling_noise="isotropic", smoother=True
    ),
}
HEADLINE = "RTS smoother + calibrated sampling noise"


def _skew(w):
    z = np.zeros_like(w[:, 0])
    return np.stack(
        [
            np.stack([z, -w[:, 2], w[:, 1]], -1),
            np.stack([w[:, 2], z, -w[:, 0]], -1),
            np.stack([-w[:, 1], w[:, 0], z], -1),
        ],
        -2,
    )


def stride_errors(pos, events, refs):
    """Per reference stride: (ref length, est length) from positions at the mid-stances."""
    out = []
    for ev in events:
        r = refs.get(ev["s_id"])
        if r is None:
            continue
        ref_len = float(np.hypot(*r["pos_m"][-1, :2]))
        est = float(np.linalg.norm(pos[ev["end"], :2] - pos[ev["start"], :2]))
        out.append((ev, ref_len, est))
    return out


def velocity_diagnosis(tr, foot, st, out, rate):
    """Velocity error of the forward filter over each swing against the mocap velocity of the
    IMU point (lever arm from the marker centroid fitted in the sensor frame)."""
    gyr = np.asarray(tr.sensors[foot].gyr)
    vel = np.asarray(out.vel)
    pos = np.asarray(out.pos)
    R = np.asarray(quat_to_matrix(out.q))
    markers = [tr.reference[k] for k in (f"{foot}_m", f"{foot}_toe_m", f"{foot}_fm5_m")]
    centroid = np.mean([np.asarray(m) for m in markers], axis=0)
    v_c = np.gradient(centroid, axis=0) * rate
    runs = fc.stance_runs(st)
    segs, A, b = [], [], []
    for (a0, b0), (a1, b1) in zip(runs[1:-2], runs[2:-1]):
        m0, m1 = (a0 + b0) // 2, (a1 + b1) // 2
        d_ins, d_m = pos[m1, :2] - pos[m0, :2], centroid[m1, :2] - centroid[m0, :2]
        if np.linalg.norm(d_m) < 1.0:
            continue  # turns: the per-stride yaw alignment needs a straight stride
        yaw = np.arctan2(d_ins[1], d_ins[0]) - np.arctan2(d_m[1], d_m[0])
        c, s = np.cos(yaw), np.sin(yaw)
        rz = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        idx = np.arange(b0, a1)
        M = np.einsum("tij,tjk->tik", R[idx], _skew(gyr[idx]))  # d/dt(R r) = R [w]x r
        segs.append((idx, v_c[idx] @ rz.T, M))
        A.append(M.reshape(-1, 3))
        b.append((vel[idx] - v_c[idx] @ rz.T).reshape(-1))
    lever = np.linalg.lstsq(np.concatenate(A), np.concatenate(b), rcond=None)[0]
    prof = np.zeros(10)
    end = []
    for idx, vm, M in segs:
        e = np.linalg.norm(vel[idx] - vm - M @ lever, axis=1)
        u = (np.arange(len(idx)) * 10) // len(idx)
        prof += np.array([e[u == j].mean() for j in range(10)])
        end.append(e[-1])
    speed = lambda p: np.linalg.norm(np.gradient(np.asarray(p), axis=0), axis=1) * rate  # noqa: E731
    onset = [a for a, _ in runs[1:]]
    return {
        "lever_arm_sensor_m": lever.tolist(),
        "swing_velocity_error_by_decile_m_s": (prof / len(segs)).tolist(),
        "velocity_error_at_zupt_onset_m_s_median": float(np.median(end)),
        "ins_speed_before_stance_m_s_median": float(
            np.median([np.linalg.norm(vel[a - 1]) for a in onset])
        ),
        "mocap_heel_speed_at_stance_onset_m_s_median": float(np.median(speed(markers[0])[onset])),
        "swings": len(segs),
    }


def innovation_regression(pos, vel, st, events, refs):
    """Stride error (cm) against the forward component of the velocity the filter carries into
    the zero-velocity update that closes the stride (straight strides)."""
    onsets = np.array([a for a, _ in fc.stance_runs(st)])
    x, y = [], []
    for ev, ref_len, est in stride_errors(pos, events, refs):
        if ref_len < 1.0:
            continue
        d = pos[ev["end"], :2] - pos[ev["start"], :2]
        k = onsets[onsets <= ev["end"]].max()
        x.append(vel[k - 1, :2] @ (d / np.linalg.norm(d)))
        y.append((est - ref_len) * 100)
    x, y = np.array(x), np.array(y)
    slope = float(np.polyfit(x, y, 1)[0])
    return x, y, slope


def main(argv=None):
    args = fc.options(__doc__, argv)
    env = harness.environment(fc.PEERS)
    folder = harness.require_data(fc.DATA / "gaitmap-example", NAME)
    tr = gaitmap.read_trial(folder, "healthy")
    ref = gaitmap.read_stride_reference(folder)
    events = tr.meta["stride_events"]
    t = np.asarray(tr.time_s)
    rate = tr.sampling_rate_hz
    dt = np.diff(t, prepend=t[0] - 1.0 / rate)
    feet = ("foot_l", "foot_r")
    refs = {f: {r["s_id"]: r for r in ref[f]} for f in feet}
    data = {}
    for foot in feet:
        s = tr.sensors[foot]
        acc, gyr = np.asarray(s.acc), np.asarray(s.gyr)
        data[foot] = (acc, gyr, fc.shoe(acc, gyr, rate))

    def run(cfg, foot, st=None):
        acc, gyr, st0 = data[foot]
        st = st0 if st is None else st
        return fc._zupt_jit(cfg, jnp.asarray(acc), jnp.asarray(gyr), jnp.asarray(st, float), dt)

    def score(cfg, stances=None):
        e = []
        for foot in feet:
            st = None if stances is None else stances[foot]
            pos = np.asarray(run(cfg, foot, st).pos)
            e += [est - rl for _, rl, est in stride_errors(pos, events[foot], refs[foot])]
        e = np.asarray(e) * 100
        return {"mae": float(np.mean(np.abs(e))), "bias": float(np.mean(e)), "n": int(e.size)}

    variants, timing, per_stride, factors = {}, {}, [], {}
    for vname, spec in VARIANTS.items():
        errs, errs_own, ref_lens = [], [], []
        own = {}
        for foot in feet:
            acc, gyr, st = data[foot]
            cfg = spec
            if isinstance(spec, tuple):
                cfg, fit = fc.calibrated(acc, gyr, st, dt, **spec[1])
                factors[foot] = {
                    "c": float(fit.c),
                    "grid": np.asarray(fit.grid).tolist(),
                    "median_onset_nis": np.asarray(fit.median_nis).tolist(),
                    "onsets": int(fit.onsets),
                }
            out, first, best = fc.timed(fc._zupt_jit, cfg, acc, gyr, st.astype(float), dt)
            timing.setdefault(vname, {})[foot] = {
                "compile_s": first - best,
                "steady_s": best,
                "samples": int(t.size),
            }
            pos = np.asarray(out.pos)
            ours = foot_strides(pos, st, t)
            matched = 0
            for ev, ref_len, est in stride_errors(pos, events[foot], refs[foot]):
                k = int(np.argmin(np.abs(ours.end - ev["end"]))) if ours.end.size else -1
                ok = (
                    k >= 0
                    and abs(ours.end[k] - ev["end"]) < 0.3 * rate
                    and abs(ours.start[k] - ev["start"]) < 0.3 * rate
                )
                own_len = float(ours.length_m[k]) if ok else float("nan")
                matched += ok
                errs.append(est - ref_len)
                errs_own.append(own_len - ref_len)
                ref_lens.append(ref_len)
                if vname == HEADLINE:
                    per_stride.append(
                        {
                            "foot": foot,
                            "s_id": int(ev["s_id"]),
                            "start": int(ev["start"]),
                            "end": int(ev["end"]),
                            "duration_s": (ev["end"] - ev["start"]) / rate,
                            "ref_length_m": ref_len,
                            "est_length_m": est,
                            "error_m": est - ref_len,
                            "own_segmentation_error_m": own_len - ref_len,
                        }
                    )
            own[foot] = {
                "reference_strides": len(events[foot]),
                "own_strides": int(ours.start.size),
                "matched": int(matched),
            }
        err, err_own, rl = np.array(errs), np.array(errs_own), np.array(ref_lens)
        straight = rl > 1.0  # the two turning strides (U-turn) are short
        variants[vname] = {
            "config": repr(spec),
            "aggregate_cm": {
                "all": fc.summary_stats(err * 100),
                "straight_ref_gt_1m": fc.summary_stats(err[straight] * 100),
                "turns_ref_le_1m": fc.summary_stats(err[~straight] * 100),
                "own_segmentation_all": fc.summary_stats(err_own * 100),
                "relative_error_percent_all": fc.summary_stats(err / rl * 100),
            },
            "segmentation": own,
        }
        print(vname, variants[vname]["aggregate_cm"]["all"], flush=True)

    # ---- diagnosis ----------------------------------------------------------------------------
    diag: dict = {}
    for label, cfg in (("white", fc.ZUPT_WHITE), ("sampling", fc.ZUPT)):
        diag[f"velocity_{label}"] = {}
        xs, ys = [], []
        for foot in feet:
            out = run(cfg, foot)
            diag[f"velocity_{label}"][foot] = velocity_diagnosis(tr, foot, data[foot][2], out, rate)
            x, y, _ = innovation_regression(
                np.asarray(out.pos), np.asarray(out.vel), data[foot][2], events[foot], refs[foot]
            )
            xs.append(x)
            ys.append(y)
        x, y = np.concatenate(xs), np.concatenate(ys)
        diag[f"innovation_regression_{label}"] = {
            "slope_cm_per_m_s": float(np.polyfit(x, y, 1)[0]),
            "r": float(np.corrcoef(x, y)[0, 1]),
            "forward_innovation_std_m_s": float(np.std(x)),
            "n": int(x.size),
        }
    thr_rows = []
    for thr in (20.0, 50.0, 100.0, 200.0, 500.0):
        cfg_s = gait.ShoeConfig(step_window_s=0.6, threshold=thr)
        stances = {f: fc.shoe(data[f][0], data[f][1], rate, cfg_s) for f in feet}
        row = {"threshold": thr, "stance_share": float(np.mean(stances["foot_l"]))}
        for label, cfg in (("white", fc.ZUPT_WHITE), ("smoother", fc.ZUPT_SMOOTH)):
            row[label] = score(cfg, stances)
        thr_rows.append(row)
    diag["shoe_threshold"] = thr_rows
    c_rows = []
    for c in (0.0, 0.125, 0.25, 0.5, 1.0, 2.0):
        cj = jnp.asarray(c)  # traced: one compile for the sweep
        row = {"c": c}
        for label, smooth, shape in (
            ("filter", False, "directional"),
            ("smoother", True, "directional"),
            ("filter_isotropic", False, "isotropic"),
            ("smoother_isotropic", True, "isotropic"),
        ):
            cfg = ZuptConfig(
                acc_sampling_noise=cj, gyr_sampling_noise=cj, smoother=smooth, sampling_noise=shape
            )
            row[label] = score(cfg)
        c_rows.append(row)
    diag["sampling_noise_c"] = c_rows
    marker_rows = {}
    for foot in feet:
        for ev, ref_len, _ in stride_errors(np.zeros((t.size, 3)), events[foot], refs[foot]):
            for key, name in ((f"{foot}_m", "heel"), (f"{foot}_toe_m", "toe"),
                              (f"{foot}_fm5_m", "fm5")):  # fmt: skip
                p = np.asarray(tr.reference[key])
                d = float(np.linalg.norm(p[ev["end"], :2] - p[ev["start"], :2])) - ref_len
                marker_rows.setdefault(name, {"all": [], "straight": []})
                marker_rows[name]["all"].append(d * 100)
                if ref_len > 1.0:
                    marker_rows[name]["straight"].append(d * 100)
    diag["reference_markers_minus_position_sample_cm"] = {
        n: {k: fc.summary_stats(v) for k, v in d.items()} for n, d in marker_rows.items()
    }

    result = {
        "data": "gaitmap-example 'healthy' (2 x 20 m), per-stride mocap heel position",
        "units": "cm for error statistics",
        "config": {"shoe": repr(fc.SHOE)},
        "headline": HEADLINE,
        "peer": "none run: gaitmap is not installed (see report)",
        "variants": variants,
        "calibrated_sampling_noise": factors,
        "diagnosis": diag,
        "timing": timing,
        "per_stride": per_stride,
    }
    md = [
        f"# {NAME}: stride length vs mocap, gaitmap example walk ({len(per_stride)} strides)",
        "",
        "Error = ours − mocap (cm); strides = the dataset's mocap mid-stance to mid-stance. "
        "Same SHOE stance for every row; one parameter set (`benchmarks/_foot_common.py`).",
        "",
        "| foot INS | subset | n | MAE | bias | std | RMSE | median |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for vname, v in variants.items():
        for k, a in v["aggregate_cm"].items():
            if a.get("n", 0) == 0:
                continue
            unit = " (%)" if k.startswith("relative") else ""
            md.append(
                f"| {vname} | {k}{unit} | {a['n']} | {a['mae']:.2f} | {a['mean']:.2f} | "
                f"{a['std']:.2f} | {a['rmse']:.2f} | {a['median']:.2f} |"
            )
    H = variants[HEADLINE]
    md += [
        "",
        "Previous committed result (causal ESKF, white noise): MAE 4.62, bias −1.87, std 5.34, "
        "RMSE 5.61 cm (57 strides); reproduced by the first row.",
        "",
        "Calibrated sampling-noise factor (median NIS at the stance onsets = χ²(3) median, IMU "
        "data only): "
        + ", ".join(f"{f} c = {v['c']:.3f} ({v['onsets']} onsets)" for f, v in factors.items())
        + ".",
        "",
        f"Own segmentation ({HEADLINE}, SHOE stance runs): "
        + "; ".join(
            f"{f}: {o['own_strides']} strides found, {o['matched']} of {o['reference_strides']} "
            "reference strides matched"
            for f, o in H["segmentation"].items()
        ),
        "",
        "## Where the error came from",
        "",
        "| quantity | white noise | + sampling noise c=1/2 |",
        "|---|---|---|",
    ]
    vw, vs = diag["velocity_white"], diag["velocity_sampling"]
    for f in feet:
        md.append(
            f"| {f}: INS speed just before stance, median (m/s) | "
            f"{vw[f]['ins_speed_before_stance_m_s_median']:.3f} | "
            f"{vs[f]['ins_speed_before_stance_m_s_median']:.3f} |"
        )
        md.append(
            f"| {f}: mocap heel speed at stance onset, median (m/s) | "
            f"{vw[f]['mocap_heel_speed_at_stance_onset_m_s_median']:.3f} | same |"
        )
    rw, rs = diag["innovation_regression_white"], diag["innovation_regression_sampling"]
    md.append(
        f"| stride error vs forward velocity innovation: slope (cm per m/s), r | "
        f"{rw['slope_cm_per_m_s']:.1f}, {rw['r']:.2f} | {rs['slope_cm_per_m_s']:.1f}, "
        f"{rs['r']:.2f} |"
    )
    md += [
        "",
        "Velocity error of the causal filter over the swing against the mocap velocity of the IMU "
        "point (m/s, mean norm per tenth of the swing; lever arm from the marker centroid "
        + ", ".join(f"{f} {np.round(vw[f]['lever_arm_sensor_m'], 3).tolist()} m" for f in feet)
        + ", sensor frame):",
        "",
        "| decile | " + " | ".join(str(i + 1) for i in range(10)) + " |",
        "|---|" + "---|" * 10,
    ]
    for f in feet:
        p = vw[f]["swing_velocity_error_by_decile_m_s"]
        md.append(f"| {f} | " + " | ".join(f"{x:.3f}" for x in p) + " |")
    md += [
        "",
        "Stance boundaries (iii): MAE / bias (cm) against the SHOE threshold (default 50):",
        "",
        "| threshold | stance share (foot_l) | white noise, causal | sampling noise c=1/2, RTS |",
        "|---|---|---|---|",
    ]
    for r in thr_rows:
        md.append(
            f"| {r['threshold']:.0f} | {r['stance_share']:.2f} | {r['white']['mae']:.2f} / "
            f"{r['white']['bias']:.2f} | {r['smoother']['mae']:.2f} / {r['smoother']['bias']:.2f} |"
        )
    md += [
        "",
        "Reference (iv): marker stride length minus `position_sample` length "
        "(cm, straight strides):",
        "",
        "| marker | mean | std | max abs |",
        "|---|---|---|---|",
    ]
    for n, d in diag["reference_markers_minus_position_sample_cm"].items():
        a = d["straight"]
        mx = max(abs(x) for x in marker_rows[n]["straight"])
        md.append(f"| {n} | {a['mean']:.2f} | {a['std']:.2f} | {mx:.2f} |")
    md += [
        "",
        "Sensitivity to the sampling-noise factor c (`acc_sampling_noise = gyr_sampling_noise`; "
        "½ is the linear-signal bound, not fitted): MAE / bias (cm)",
        "",
        "| c | causal filter | RTS smoother | causal, isotropic | RTS, isotropic |",
        "|---|---|---|---|---|",
    ]
    for r in c_rows:
        md.append(
            f"| {r['c']:g} | "
            + " | ".join(
                f"{r[k]['mae']:.2f} / {r[k]['bias']:.2f}"
                for k in ("filter", "smoother", "filter_isotropic", "smoother_isotropic")
            )
            + " |"
        )
    md += [
        "",
        "Timing (steady, min of 3; compile apart), "
        + f"{t.size} samples, {env['device']['platform']}: "
        + "; ".join(
            f"{v}: "
            + ", ".join(
                f"{f} {x['steady_s']:.3f} s (compile {x['compile_s']:.1f} s)"
                for f, x in timing[v].items()
            )  # fmt: skip
            for v in ("causal ESKF + sampling noise c=1/2", HEADLINE)
        )
        + ". No peer run (gaitmap not installed).",
    ]
    fc.write(NAME, result, md, env=env, args=args, argv=argv)


if __name__ == "__main__":
    main()
