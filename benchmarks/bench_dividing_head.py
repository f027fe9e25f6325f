"""Table 1 of Gong & Ding (§4.2) on the simulated dividing head: hip and knee angle RMSE per run.

Nine runs (30°, 45°, 60° × 3) are simulated with the MPU6050/HMC5883L error model
(:func:`jaxmocap.sim.dividing_head_trials`). Each is processed like a recording:

1. sensor calibration, as a lab does it before the experiment and with the toolkit's own
   fits only (no simulator truth): each run's three units (same seed, hence the same unit
   errors, as the run) go through a simulated Ferraris session on the fixture
   (:func:`jaxmocap.sim.ferraris_motion`, fitted by :func:`jaxmocap.calibrate.ferraris_calibrate`)
   and a magnetometer tumble away from iron (:func:`jaxmocap.sim.tumble_motion`, fitted by
   :func:`jaxmocap.calibrate.fit_magnetometer` and :func:`jaxmocap.calibrate.fit_mag_alignment`),
   as :func:`jaxmocap.sim.simulate_calibration` does for the walks; the ``truth iron (oracle)``
   row removes the simulator's true hard/soft iron instead (a diagnostic, not a result);
2. gyroscope bias from the first ``2 s`` at rest (mean), subtracted;
3. orientation of every unit by a filter (ours: jaxmocap's VQF-class filter, 9-axis and 6-axis,
   and Madgwick 9-axis; peer: the reference ``vqf`` 2.1.2 package's ``offlineVQF``, 9-axis, on
   the same data in the same process);
4. sensor-to-segment from the initial rest: ``q_sensor_segment = q_world_sensor(rest)⁻¹ ⊗
   q_world_segment(rest)`` with the known rest pose (leg hanging, all segments facing ``+x``),
   the N-pose calibration a user performs (this also absorbs the fixture's mounting error and
   the filters' static heading offsets between units);
5. the paper's joint angles (Eq. 10, roll/pitch/yaw of ``R_parent_child``) for hip (pelvis →
   thigh) and knee (thigh → shank), RMSE against the reference over all samples of the run.

Run: ``.venv/bin/python benchmarks/bench_dividing_head.py`` (device-agnostic; CPU here).
Writes ``benchmarks/results/bench_dividing_head.{json,md}``.
"""

from __future__ import annotations

import argparse
import sys
import time

import jax

jax.config.update("jax_enable_x64", True)

import _harness as harness  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import jaxmocap.calibrate as calib  # noqa: E402
from jaxmocap import default_skeleton, joint_angles  # noqa: E402
from jaxmocap.conventions import PLACEMENTS  # noqa: E402
from jaxmocap.orientation import MadgwickConfig, VqfConfig, run  # noqa: E402
from jaxmocap.rotations import quat_conj, quat_mul  # noqa: E402
from jaxmocap.sim import (  # noqa: E402
    DIVIDING_HEAD_MOUNT,
    PAPER_TABLE1,
    dividing_head_mounts,
    dividing_head_trials,
    ferraris_motion,
    sensor_model,
    simulate_motion,
    tumble_motion,
)

REST_BIAS_S = 2.0  # gyro-bias window (s, from the start)
REST_CAL = (2.0, 2.8)  # N-pose calibration window (s): after the filters settled, before motion
UNITS = ("pelvis", "thigh_l", "shank_l")
HIP, KNEE = 0, 1  # in joint_angles(..., convention="paper") order: hip_l, knee_l
SEED = 0
MOUNT_MISALIGNMENT_DEG = 1.0  # dividing_head_trials' default: a fixture, not a strap


def _stack(trial, kind):
    return np.stack([np.asarray(getattr(trial.sensors[p], kind)) for p in UNITS], axis=1)


def _oracle_mag(trial, mag):
    """Remove each unit's hard and soft iron with the simulator's truth (oracle diagnostic)."""
    errs = trial.meta["simulator"]["sensor_errors"]
    out = np.empty_like(mag)
    for i, p in enumerate(UNITS):
        w = np.asarray(errs["soft_iron"][p])
        h = np.asarray(errs["hard_iron_uT"][p])
        out[:, i] = np.linalg.solve(w, (mag[:, i] - h).T).T
    return out


def _own_calibration(skeleton, model, run_seed, sampling_rate_hz):
    """Per unit (acc, gyr, mag) calibrations fitted from simulated calibration sessions.

    The units of one run (``run_seed``: the same biases, scales and iron) on the dividing
    head's fixture are put through one Ferraris session (all three share the nominal mounting,
    so the session's poses hold for each to within the fixture's 1°) and one magnetometer
    tumble away from the floor's iron. Only the toolkit's fits see the data.
    """
    m = model.without("mag_disturbance") if model.mag_disturbance else model
    mounts = dividing_head_mounts(skeleton)
    motion, sections = ferraris_motion(np.asarray(DIVIDING_HEAD_MOUNT))
    sess = simulate_motion(skeleton, motion, m, sampling_rate_hz, run_seed, mounts=mounts)
    sweep = simulate_motion(skeleton, tumble_motion(), m, sampling_rate_hz, run_seed, mounts=mounts)
    labels = calib.section_labels(
        sess.n_samples,
        {
            k: (int(np.ceil(a * sampling_rate_hz)), int(b * sampling_rate_hz))
            for k, (a, b) in sections.items()
        },
    )
    out, check = {}, {}
    for p in UNITS:
        su = sess.sensors[p]
        fr = calib.ferraris_calibrate(
            np.asarray(su.acc), np.asarray(su.gyr), labels, sampling_rate_hz
        )
        acc_cal, gyr_cal = fr.acc_calibration(), fr.gyr_calibration()
        s = sweep.sensors[p]
        a = calib.apply_acc(acc_cal, np.asarray(s.acc))
        g = np.asarray(calib.apply_gyr(gyr_cal, np.asarray(s.gyr), a))
        fit = calib.fit_magnetometer(jnp.asarray(s.mag))
        mm = np.asarray(calib.apply_mag(fit.calibration, np.asarray(s.mag)))
        mag_cal = calib.with_alignment(
            fit.calibration, calib.fit_mag_alignment(g, mm, sampling_rate_hz)
        )
        out[p] = (acc_cal, gyr_cal, mag_cal)
        errs = sess.meta["simulator"]["sensor_errors"]
        check[p] = {
            "hard_iron_fit_uT": np.asarray(fit.calibration.hard_iron).tolist(),
            "hard_iron_true_uT": np.asarray(errs["hard_iron_uT"][p]).tolist(),
        }
    return out, check


def _apply_own(cals, acc, gyr, mag):
    """Apply the fitted calibrations to ``(T, 3 units, 3)`` arrays."""
    a_out, g_out, m_out = np.empty_like(acc), np.empty_like(gyr), np.empty_like(mag)
    for i, p in enumerate(UNITS):
        acc_cal, gyr_cal, mag_cal = cals[p]
        a_out[:, i] = np.asarray(calib.apply_acc(acc_cal, acc[:, i]))
        g_out[:, i] = np.asarray(calib.apply_gyr(gyr_cal, gyr[:, i], a_out[:, i]))
        m_out[:, i] = np.asarray(calib.apply_mag(mag_cal, mag[:, i]))
    return a_out, g_out, m_out


MAIN = "jaxmocap VQF 9D, own calibration"


def _filters():
    import vqf

    fs = {}
    vq = VqfConfig()
    # (kind, config, inputs): "own" = the toolkit's calibration of acc, gyr and mag; "oracle" =
    # raw acc/gyr, the simulator's true iron removed; "own_mag" = raw acc/gyr, the toolkit's
    # magnetometer fit (ellipsoid + alignment) only; "raw" = raw; "6d" = raw, no magnetometer
    fs[MAIN] = ("jax", vq, "own")
    fs["jaxmocap VQF 9D, own mag calibration only, raw acc/gyr"] = ("jax", vq, "own_mag")
    fs["jaxmocap VQF 9D, truth iron (oracle), raw acc/gyr"] = ("jax", vq, "oracle")
    fs["jaxmocap VQF 9D, raw mag"] = ("jax", vq, "raw")
    fs["jaxmocap VQF 6D, own calibration"] = ("jax", VqfConfig(use_mag=False), "own6d")
    fs["jaxmocap VQF 6D, raw"] = ("jax", VqfConfig(use_mag=False), "6d")
    fs["jaxmocap Madgwick 9D, own calibration"] = ("jax", MadgwickConfig(), "own")
    fs["jaxmocap Madgwick 9D, raw mag"] = ("jax", MadgwickConfig(), "raw")
    fs["vqf 2.1.2 offline 9D, own calibration (peer)"] = ("vqf", vqf, "own")
    fs["vqf 2.1.2 offline 9D, truth iron (oracle), raw acc/gyr (peer)"] = ("vqf", vqf, "oracle")
    return fs


def _orient(kind, cfg, use_mag, acc, gyr, mag, dt):
    """(T, 3, 4) q_world_sensor of the three units."""
    if kind == "jax":
        out = []
        for i in range(acc.shape[1]):
            out.append(run(cfg, acc[:, i], gyr[:, i], mag[:, i] if use_mag else None, dt))
        return np.stack([np.asarray(q) for q in out], axis=1)
    out = []
    for i in range(acc.shape[1]):
        res = cfg.offlineVQF(
            np.ascontiguousarray(gyr[:, i]),
            np.ascontiguousarray(acc[:, i]),
            np.ascontiguousarray(mag[:, i]),
            dt,
        )
        out.append(res["quat9D"])
    return np.stack(out, axis=1)


def _mean_quat(q):
    q = q * np.sign(np.sum(q * q[:1], axis=-1, keepdims=True))
    m = q.mean(0)
    return m / np.linalg.norm(m)


def _rmse_table(trial, q_ws):
    t = np.asarray(trial.time_s)
    ref_seg = np.stack([np.asarray(trial.reference[f"{p}_q"]) for p in UNITS], axis=1)
    cal = (t >= REST_CAL[0]) & (t < REST_CAL[1])
    # The filters' world heading is their own (6D: the initial sensor heading; 9D: magnetic
    # north as each unit sees it). The N-pose gives the segments' pose up to that heading: the
    # pelvis heading in the filter world follows from the known fixture mounting.
    mount = quat_conj(jnp.asarray(DIVIDING_HEAD_MOUNT))  # q_sensor_segment of the fixture
    q_pel = np.asarray(quat_mul(jnp.asarray(_mean_quat(q_ws[cal, 0])), mount))
    psi = np.arctan2(
        2 * (q_pel[0] * q_pel[3] + q_pel[1] * q_pel[2]), 1 - 2 * (q_pel[2] ** 2 + q_pel[3] ** 2)
    )
    rz = jnp.asarray([np.cos(psi / 2), 0.0, 0.0, np.sin(psi / 2)])
    # q_sensor_segment per unit from the rest pose (mean over the window, sign-aligned)
    q_ss = []
    for i in range(len(UNITS)):
        ref_i = quat_mul(jnp.broadcast_to(rz, ref_seg[cal, i].shape), ref_seg[cal, i])
        rel = np.asarray(quat_mul(quat_conj(jnp.asarray(q_ws[cal, i])), ref_i))
        rel = rel * np.sign(rel[:, :1] + 1e-12)
        m = rel.mean(0)
        q_ss.append(m / np.linalg.norm(m))
    q_ss = jnp.asarray(np.stack(q_ss))
    q_seg = np.asarray(quat_mul(jnp.asarray(q_ws), jnp.broadcast_to(q_ss, q_ws.shape)))
    full = np.zeros(q_seg.shape[:1] + (7, 4))
    full[..., 0] = 1.0
    ref_full = full.copy()
    for i, p in enumerate(UNITS):
        full[:, PLACEMENTS.index(p)] = q_seg[:, i]
        ref_full[:, PLACEMENTS.index(p)] = ref_seg[:, i]
    est = np.asarray(joint_angles(jnp.asarray(full), convention="paper", degrees=True))
    ref = np.asarray(joint_angles(jnp.asarray(ref_full), convention="paper", degrees=True))
    err = (est - ref + 180.0) % 360.0 - 180.0
    rmse = np.sqrt(np.mean(err**2, axis=0))  # (6 joints, 3)
    return [float(x) for x in np.concatenate([rmse[HIP], rmse[KNEE]])]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    args = harness.add_common_options(ap).parse_args(argv)
    env = harness.environment(extra_modules=("mujoco", "vqf"))
    harness.require_module("vqf", "bench_dividing_head's offlineVQF rows")
    sk = default_skeleton(1.75)
    model = sensor_model("mpu6050").replace(mount_misalignment_deg=MOUNT_MISALIGNMENT_DEG)
    t0 = time.perf_counter()
    trials = dividing_head_trials(
        sk, model, seed=SEED, mount_misalignment_deg=MOUNT_MISALIGNMENT_DEG
    )
    sim_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    own, iron_check = {}, {}
    for run_name, tr in trials.items():
        run_seed = int(tr.meta["simulator"]["seed"])
        own[run_name], iron_check[run_name] = _own_calibration(
            sk, model, run_seed, tr.sampling_rate_hz
        )
        errs = tr.meta["simulator"]["sensor_errors"]["hard_iron_uT"]
        for p in UNITS:  # the sessions' units must be the run's units
            if not np.allclose(errs[p], iron_check[run_name][p]["hard_iron_true_uT"]):
                raise RuntimeError(f"{run_name} {p}: calibration session has other units")
    cal_s = time.perf_counter() - t0
    print(f"simulated 9 runs in {sim_s:.0f} s, their calibrations in {cal_s:.0f} s", flush=True)
    filters = _filters()
    results = {name: {} for name in filters}
    timing = {}
    for name, (kind, cfg, inputs) in filters.items():
        compile_s, steady = None, []
        use_mag = inputs not in ("6d", "own6d")
        for run_name, tr in trials.items():
            acc, gyr, mag = _stack(tr, "acc"), _stack(tr, "gyr"), _stack(tr, "mag")
            if inputs == "own_mag":
                mag = _apply_own(own[run_name], acc, gyr, mag)[2]
            elif inputs.startswith("own"):
                acc, gyr, mag = _apply_own(own[run_name], acc, gyr, mag)
            elif inputs == "oracle":
                mag = _oracle_mag(tr, mag)
            dt = 1.0 / tr.sampling_rate_hz
            # a run-start bias as every lab takes it (also after a Ferraris calibration: the
            # bias of a real unit moves between power-ups)
            rest = np.asarray(tr.time_s) < REST_BIAS_S
            gyr = gyr - gyr[rest].mean(axis=0, keepdims=True)
            s = time.perf_counter()
            q = _orient(kind, cfg, use_mag, acc, gyr, mag, dt)
            el = time.perf_counter() - s
            if compile_s is None:
                compile_s = el
                s = time.perf_counter()
                q = _orient(kind, cfg, use_mag, acc, gyr, mag, dt)
                el = time.perf_counter() - s
            steady.append(el)
            results[name][run_name] = _rmse_table(tr, q)
        n = trials["30°-1"].n_samples * len(UNITS)
        timing[name] = {
            "first_call_s": compile_s,
            "steady_min_s_per_run": min(steady),
            "samples_per_run": n,
        }
    cols = ("hip roll", "hip pitch", "hip yaw", "knee roll", "knee pitch", "knee yaw")
    md = [
        "# Dividing head (Gong & Ding Table 1), simulated MPU6050/HMC5883L units",
        "",
        "RMSE in degrees, per run; `paper` is Table 1 of the paper, `ours` is jaxmocap's "
        "VQF-class filter (9D) on units calibrated by the toolkit's own fits (a simulated "
        "Ferraris session and magnetometer tumble of the run's units: ellipsoid, alignment to "
        "the gyroscope, Ferraris acc/gyr; no simulator truth) + N-pose calibration + the "
        "paper's Eq. 10 angles. Simulated data, not the paper's recordings: the comparison is "
        "of magnitude, not a replication. Rows marked `oracle` remove the simulator's true "
        "iron from the magnetometer (accelerometer and gyroscope raw, as this benchmark did "
        "before): a diagnostic, not a result. `own mag calibration only` is its fair "
        "counterpart (the toolkit's ellipsoid + alignment, accelerometer and gyroscope raw).",
        "",
        "| run | | " + " | ".join(cols) + " |",
        "|---|---|" + "---|" * len(cols),
    ]
    main_name = MAIN
    for run_name in trials:
        p = PAPER_TABLE1[run_name]
        o = results[main_name][run_name]
        md.append(f"| {run_name} | paper | " + " | ".join(f"{x:.1f}" for x in p) + " |")
        md.append("| | ours | " + " | ".join(f"{x:.2f}" for x in o) + " |")
    md += ["", "Mean RMSE over the nine runs, every filter:", ""]
    md.append("| filter | " + " | ".join(cols) + " |")
    md.append("|---|" + "---|" * len(cols))
    paper_mean = np.mean(np.array(list(PAPER_TABLE1.values())), axis=0)
    md.append("| paper (Table 1) | " + " | ".join(f"{x:.2f}" for x in paper_mean) + " |")
    for name in filters:
        m = np.mean(np.array(list(results[name].values())), axis=0)
        md.append(f"| {name} | " + " | ".join(f"{x:.2f}" for x in m) + " |")
    md += ["", "Timing (3 units × one run; first call includes JAX compilation):", ""]
    md.append("| filter | first call (s) | steady min (s) | samples/s |")
    md.append("|---|---|---|---|")
    for name, tm in timing.items():
        rate = tm["samples_per_run"] / tm["steady_min_s_per_run"]
        md.append(
            f"| {name} | {tm['first_call_s']:.2f} | {tm['steady_min_s_per_run']:.4f} | "
            f"{rate:,.0f} |"
        )
    md.append("")
    hard = [
        np.linalg.norm(np.subtract(c["hard_iron_fit_uT"], c["hard_iron_true_uT"]))
        for chk in iron_check.values()
        for c in chk.values()
    ]
    md.append(
        f"Own calibration: hard iron off the truth by {np.median(hard):.2f} µT median, "
        f"{np.max(hard):.2f} µT max over the 27 units."
    )
    md.append("")
    md.append(
        f"Simulating the nine runs (plain MuJoCo + sensor model) took {sim_s:.1f} s, their "
        f"calibration sessions and fits {cal_s:.1f} s."
    )
    results = {
        "columns": cols,
        "paper_table1": PAPER_TABLE1,
        "rmse_deg": results,
        "timing": timing,
        "simulate_s": sim_s,
        "calibration_s": cal_s,
        "own_calibration_hard_iron_check": iron_check,
        "settings": {
            "sensor_model": "mpu6050 (mount_misalignment_deg=1)",
            "calibration": "own: simulated Ferraris session + magnetometer tumble per "
            "run (seed of the run), fitted by jaxmocap.calibrate; oracle rows: true iron",
            "sampling_rate_hz": 100.0,
            "gyro_bias_window_s": REST_BIAS_S,
            "calibration_window_s": REST_CAL,
            "motion": "3 s rest, 3 kicks (1 s up, 0.5 s hold, 1 s down, 0.5 s hold), 3 s",
        },
    }
    harness.write_results(
        "bench_dividing_head",
        markdown=md,
        results=results,
        env=env,
        argv=argv,
        suffix=harness.results_suffix(args.suffix),
        out_dir=args.out_dir,
        echo=True,
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
