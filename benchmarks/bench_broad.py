"""Orientation accuracy on BROAD: jaxmocap's filters beside vqf, imufusion and ahrs, same run.

Error definition: BROAD's own (Laidig et al. 2021, doi:10.3390/data6070072, as in the authors'
``example_code/broad_utils.py``, re-implemented here): the reference ``opt_quat`` is already
aligned to the IMU sensor frame and to the ENU world, so *no* alignment is estimated; the error
quaternion in the world is ``q_e = q_est ⊗ q_ref*``; total error ``2·acos|w|``, heading error
``2·atan|z/w|``, inclination error ``2·acos√(w²+z²)``; RMSE over the ``movement`` samples
(``nan`` optical rows ignored). For 6-axis (magnetometer-free) estimates, whose heading is
arbitrary, the constant heading offset (circular mean of the signed heading error over the
movement samples) is removed first; that is stated beside those numbers.

Harness check: the authors' Madgwick C code (float32, with the reference-field factor-of-two
slip of dlaidig/broad#1) is emulated here and compared per trial with their published
``results_madgwick_average_rmse.json`` at β = 0.12.

Tuning: one parameter set for all trials, chosen on the mean total RMSE of the 10 trials (in
sample), and, to estimate the error on unseen recordings, leave-one-trial-out: for each trial
the grid point best on the other nine is scored on it.

Run: ``.venv/bin/python benchmarks/bench_broad.py`` (about 5-10 min on 2 CPU cores).
Writes ``benchmarks/results/bench_broad.json`` and ``.md``.
"""

from __future__ import annotations

import argparse
import itertools
import json
import time

import jax

jax.config.update("jax_enable_x64", True)

import _harness as harness  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from jaxmocap import orientation as ori  # noqa: E402
from jaxmocap.io.datasets import broad  # noqa: E402

DATA = harness.DATA / "broad"
PEERS = ("vqf", "imufusion", "ahrs")


# ---------------------------------------------------------------------------------------------
# BROAD's error definition (numpy, float64)
# ---------------------------------------------------------------------------------------------


def qmul(a, b):
    w0, x0, y0, z0 = np.moveaxis(a, -1, 0)
    w1, x1, y1, z1 = np.moveaxis(b, -1, 0)
    return np.stack(
        [
            w0 * w1 - x0 * x1 - y0 * y1 - z0 * z1,
            w0 * x1 + x0 * w1 + y0 * z1 - z0 * y1,
            w0 * y1 - x0 * z1 + y0 * w1 + z0 * x1,
            w0 * z1 + x0 * y1 - y0 * x1 + z0 * w1,
        ],
        axis=-1,
    )


def qconj(q):
    return q * np.array([1.0, -1.0, -1.0, -1.0])


def qz(angle):
    return np.array([np.cos(angle / 2), 0.0, 0.0, np.sin(angle / 2)])


def broad_errors(q_est, q_ref, movement, remove_heading=False):
    """Total/heading/inclination RMSE in degrees on the movement samples (BROAD's definition)."""
    q_est = q_est / np.linalg.norm(q_est, axis=1, keepdims=True)
    q_ref = q_ref / np.linalg.norm(q_ref, axis=1, keepdims=True)
    e = qmul(q_est, qconj(q_ref))
    if remove_heading:
        use = movement & np.isfinite(e).all(axis=1)
        h = 2.0 * np.arctan2(e[use, 3], e[use, 0])
        offset = np.arctan2(np.mean(np.sin(h)), np.mean(np.cos(h)))
        e = qmul(qz(-offset)[None], e)
    e = e / np.linalg.norm(e, axis=1, keepdims=True)
    total = 2.0 * np.arccos(np.clip(np.abs(e[:, 0]), 0.0, 1.0))
    heading = 2.0 * np.arctan(np.abs(e[:, 3] / e[:, 0]))
    incl = 2.0 * np.arccos(np.clip(np.sqrt(e[:, 0] ** 2 + e[:, 3] ** 2), 0.0, 1.0))

    def rmse(x):
        return float(np.rad2deg(np.sqrt(np.nanmean(x[movement] ** 2))))

    return {"total": rmse(total), "heading": rmse(heading), "inclination": rmse(incl)}


# ---------------------------------------------------------------------------------------------
# data
# ---------------------------------------------------------------------------------------------


def load():
    trials = []
    for p in broad.list_trials(harness.require_data(DATA, "BROAD (bench_broad)")):
        t = broad.read_trial(p)
        s = t.sensors["imu"]
        trials.append(
            dict(
                name=t.meta["trial"],
                acc=np.asarray(s.acc, np.float64),
                gyr=np.asarray(s.gyr, np.float64),
                mag=np.asarray(s.mag, np.float64),
                q_ref=np.asarray(t.reference["imu_q"]),
                movement=np.asarray(t.reference["movement"]).astype(bool),
                rate=t.sampling_rate_hz,
            )
        )
    return trials


def padded(trials):
    """``(T_max, B, 3)`` arrays, each trial padded at the end with its last sample (causal
    filters: padding never changes earlier outputs)."""
    n = max(len(t["acc"]) for t in trials)

    def pad(x):
        return np.concatenate([x, np.repeat(x[-1:], n - len(x), axis=0)], axis=0)

    return tuple(np.stack([pad(t[k]) for t in trials], axis=1) for k in ("acc", "gyr", "mag"))


# ---------------------------------------------------------------------------------------------
# jaxmocap filters (the whole set of trials in one batched call)
# ---------------------------------------------------------------------------------------------


def run_ours(config, trials, batch, use_mag=True):
    acc, gyr, mag = batch
    q = ori.run_batched(config, acc, gyr, mag if use_mag else None, 1.0 / trials[0]["rate"])
    q = np.asarray(jax.block_until_ready(q))
    return [q[: len(t["acc"]), i] for i, t in enumerate(trials)]


def score(qs, trials, remove_heading=False):
    return [broad_errors(q, t["q_ref"], t["movement"], remove_heading) for q, t in zip(qs, trials)]


def mean_of(errs, key="total"):
    return float(np.mean([e[key] for e in errs]))


def grid_search(make, grid, trials, batch, use_mag=True, remove_heading=False):
    """Score every grid point on every trial; pick the joint best and the leave-one-out picks."""
    rows = []
    for values in itertools.product(*grid.values()):
        params = dict(zip(grid.keys(), values))
        errs = score(run_ours(make(**params), trials, batch, use_mag), trials, remove_heading)
        rows.append((params, errs))
    tot = np.array([[e["total"] for e in errs] for _, errs in rows])  # (G, trials)
    best = int(np.argmin(tot.mean(axis=1)))
    loo = []
    for i in range(tot.shape[1]):
        others = np.delete(tot, i, axis=1).mean(axis=1)
        loo.append(float(tot[int(np.argmin(others)), i]))
    return {
        "grid": {k: [float(v) for v in vals] for k, vals in grid.items()},
        "best_params": rows[best][0],
        "best_errors": rows[best][1],
        "loo_total_per_trial": loo,
        "loo_total_mean": float(np.mean(loo)),
        "grid_mean_total": [
            {"params": p, "mean_total": float(tot[j].mean())} for j, (p, _) in enumerate(rows)
        ],
    }


# ---------------------------------------------------------------------------------------------
# emulation of the authors' Madgwick C code (harness check)
# ---------------------------------------------------------------------------------------------


def _c_init(acc, mag):
    """The authors' initial state: world axes built from the first acc/mag sample, laid as the
    columns of a matrix that is then read as a quaternion (their ``quatFromAccMag``)."""
    z = acc
    x = np.cross(np.cross(z, -mag), z)
    y = np.cross(z, x)
    r = np.column_stack([x / np.linalg.norm(x), y / np.linalg.norm(y), z / np.linalg.norm(z)])
    w = np.sqrt(max(0.0, 1 + r[0, 0] + r[1, 1] + r[2, 2]) / 4)
    qx = np.copysign(np.sqrt(max(0.0, 1 + r[0, 0] - r[1, 1] - r[2, 2]) / 4), r[2, 1] - r[1, 2])
    qy = np.copysign(np.sqrt(max(0.0, 1 - r[0, 0] + r[1, 1] - r[2, 2]) / 4), r[0, 2] - r[2, 0])
    qz_ = np.copysign(np.sqrt(max(0.0, 1 - r[0, 0] - r[1, 1] + r[2, 2]) / 4), r[1, 0] - r[0, 1])
    return np.array([w, qx, qy, qz_])


@jax.jit
def _c_madgwick(q0, acc, gyr, mag, beta, dt, field_scale):
    """Madgwick MARG in float32 in the C code's north-west-up frame, reference field scaled by
    ``field_scale`` (0.5 reproduces the C code, 1.0 the report)."""
    f32 = jnp.float32

    def rot_t(q, v):  # R(q)^T v
        return ori._common.quat_rotate_inv(q, v)

    def cost(q, a, m, b):
        fg = rot_t(q, jnp.array([0.0, 0.0, 1.0], f32)) - a
        fb = rot_t(q, b) - m
        return 0.5 * (fg @ fg + fb @ fb)

    def body(q, x):
        a, g, m = x
        qdot = 0.5 * ori._common.quat_mul(q, jnp.concatenate([jnp.zeros(1, f32), g]))
        a = a / jnp.linalg.norm(a)
        m = m / jnp.linalg.norm(m)
        h = ori._common.quat_rotate_fast(q, m)
        b = field_scale * jnp.stack([jnp.sqrt(h[0] ** 2 + h[1] ** 2), jnp.zeros((), f32), h[2]])
        s = jax.grad(cost)(q, a, m, b)
        qdot = qdot - beta * s / jnp.linalg.norm(s)
        q = q + qdot * dt
        q = q / jnp.linalg.norm(q)
        return q, q

    _, qs = jax.lax.scan(body, q0.astype(f32), (acc.astype(f32), gyr.astype(f32), mag.astype(f32)))
    return qs


def c_madgwick(t, beta=0.12, field_scale=0.5):
    q0 = _c_init(t["acc"][0], t["mag"][0])
    q = np.asarray(
        _c_madgwick(
            jnp.asarray(q0),
            t["acc"],
            t["gyr"],
            t["mag"],
            np.float32(beta),
            np.float32(1.0 / t["rate"]),
            np.float32(field_scale),
        ),
        np.float64,
    )
    return qmul(qz(np.pi / 2)[None], q)  # NWU -> ENU, as the authors do


# ---------------------------------------------------------------------------------------------
# peers
# ---------------------------------------------------------------------------------------------


def peer_vqf(t, mag=True):
    import vqf

    r = vqf.VQF(1.0 / t["rate"]).updateBatch(
        np.ascontiguousarray(t["gyr"]),
        np.ascontiguousarray(t["acc"]),
        np.ascontiguousarray(t["mag"]) if mag else None,
    )
    return r["quat9D"] if mag else r["quat6D"]


def peer_offline_vqf(t, mag=True):
    import vqf

    r = vqf.offlineVQF(
        np.ascontiguousarray(t["gyr"]),
        np.ascontiguousarray(t["acc"]),
        np.ascontiguousarray(t["mag"]) if mag else None,
        1.0 / t["rate"],
    )
    return r["quat9D"] if mag else r["quat6D"]


def peer_imufusion(t, mag=True):
    """x-io Fusion AHRS at the dataset rate with its documented example settings (gain 0.5,
    rejection 10°, recovery 5 s); inputs in °/s and g. Run in its NWU convention and rotated to
    ENU: its ``CONVENTION_ENU`` output was found about 90° off in heading on BROAD (-91.3° on
    trial 02, -97.1° on 07), its NWU output is consistent with the reference."""
    import imufusion

    rate = t["rate"]
    ahrs = imufusion.Ahrs()
    ahrs.set_settings(
        imufusion.AhrsSettings(
            sample_rate=rate,
            convention=imufusion.CONVENTION_NWU,
            gain=0.5,
            gyroscope_range=2000.0,
            acceleration_rejection=10.0,
            magnetic_rejection=10.0 if mag else 0.0,
            rejection_timeout=int(5 * rate),
        )
    )
    ahrs.set_sample_period(1.0 / rate)
    g = np.rad2deg(t["gyr"])
    a = t["acc"] / 9.80665
    m = t["mag"]
    out = np.empty((len(g), 4))
    for i in range(len(g)):
        if mag:
            ahrs.update(g[i], a[i], m[i])
        else:
            ahrs.update_no_magnetometer(g[i], a[i])
        out[i] = ahrs.get_quaternion()
    return qmul(qz(np.pi / 2)[None], out)


def peer_ahrs_madgwick(t, mag=True, beta=0.12):
    """``ahrs`` (Mayitzin) Madgwick, β = 0.12; its frame is north-west-up (reference field
    ``(b_x, 0, b_z)``, gravity ``+z``), rotated to ENU like the authors' C code output."""
    from ahrs.filters import Madgwick

    kw = dict(frequency=t["rate"], gain=beta)
    f = Madgwick(gyr=t["gyr"], acc=t["acc"], mag=t["mag"] if mag else None, **kw)
    return qmul(qz(np.pi / 2)[None], f.Q)


def timed(fn, *args, **kw):
    t0 = time.perf_counter()
    r = fn(*args, **kw)
    return r, time.perf_counter() - t0


# ---------------------------------------------------------------------------------------------


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    args = harness.add_common_options(ap).parse_args(argv)
    env = harness.environment(extra_modules=PEERS)
    for m in PEERS:  # fail now, not after the first half of the run
        harness.require_module(m, "bench_broad's peer rows")
    trials = load()
    names = [t["name"] for t in trials]
    n_samples = int(sum(len(t["acc"]) for t in trials))
    batch = padded(trials)
    published = json.loads(
        (DATA / "example_code" / "out" / "results_madgwick_average_rmse.json").read_text()
    )
    print(f"{len(trials)} trials, {n_samples} samples", flush=True)

    methods: dict[str, dict] = {}

    def record(key, errs, label, kind, seconds=None, note=""):
        methods[key] = {
            "label": label,
            "kind": kind,
            "note": note,
            "per_trial": dict(zip(names, errs)),
            "mean": {k: float(np.mean([e[k] for e in errs])) for k in errs[0]},
            "seconds_all_trials": seconds,
        }
        m = methods[key]["mean"]
        print(
            f"{label:48s} total {m['total']:.3f}  heading {m['heading']:.3f}  "
            f"incl {m['inclination']:.3f}" + (f"  ({seconds:.2f} s)" if seconds else ""),
            flush=True,
        )

    # --- harness check: the authors' Madgwick --------------------------------------------
    c_errs = [broad_errors(c_madgwick(t), t["q_ref"], t["movement"]) for t in trials]
    pub = [published["trials"][n]["tagp_parameters"] for n in names]
    check = {
        n: {
            "ours_total": e["total"],
            "published_total": p["total_rmse_deg"],
            "ours_heading": e["heading"],
            "published_heading": p["heading_rmse_deg"],
            "ours_inclination": e["inclination"],
            "published_inclination": p["inclination_rmse_deg"],
        }
        for n, e, p in zip(names, c_errs, pub)
    }
    max_dev = max(
        abs(c[f"ours_{k}"] - c[f"published_{k}"])
        for c in check.values()
        for k in ("total", "heading", "inclination")
    )
    record("c_madgwick_emulated", c_errs, "authors' Madgwick C code (emulated) β=0.12", "9D")
    print(f"   harness check: max |ours - published| per trial = {max_dev:.4f}°", flush=True)
    fixed = [
        broad_errors(c_madgwick(t, field_scale=1.0), t["q_ref"], t["movement"]) for t in trials
    ]
    record("c_madgwick_fixed", fixed, "same, reference field fixed (#1)", "9D")

    # --- peers (same process, same data) --------------------------------------------------
    for key, fn, label in (
        ("vqf_online", peer_vqf, "vqf 2.1.2 VQF (online)"),
        ("vqf_offline", peer_offline_vqf, "vqf 2.1.2 offlineVQF (non-causal)"),
        ("imufusion", peer_imufusion, "imufusion 1.3.3 Ahrs (gain 0.5)"),
        ("ahrs_madgwick", peer_ahrs_madgwick, "ahrs 0.4.0 Madgwick β=0.12"),
    ):
        qs, sec = timed(lambda f=fn: [f(t) for t in trials])
        record(key, score(qs, trials), label, "9D", sec)
    for key, fn, label in (
        ("vqf_online_6d", peer_vqf, "vqf VQF 6D (heading offset removed)"),
        ("vqf_offline_6d", peer_offline_vqf, "vqf offlineVQF 6D (heading offset removed)"),
    ):
        qs, sec = timed(lambda f=fn: [f(t, mag=False) for t in trials])
        record(key, score(qs, trials, remove_heading=True), label, "6D", sec)

    # --- ours, untuned (published defaults) -------------------------------------------------
    def ours(key, config, label, use_mag=True, note=""):
        run_ours(config, trials, batch, use_mag)  # compile
        qs, sec = timed(run_ours, config, trials, batch, use_mag)
        record(
            key,
            score(qs, trials, remove_heading=not use_mag),
            label,
            "9D" if use_mag else "6D",
            sec,
            note,
        )

    ours("ours_madgwick_0.12", ori.MadgwickConfig(beta=0.12), "jaxmocap Madgwick β=0.12")
    ours("ours_mahony_default", ori.MahonyConfig(), "jaxmocap Mahony kp=1 ki=0.01 (defaults)")
    ours("ours_vqf_default", ori.VqfConfig(), "jaxmocap VqfConfig (paper defaults)")
    ours(
        "ours_vqf_default_6d",
        ori.VqfConfig(use_mag=False),
        "jaxmocap VqfConfig 6D (heading offset removed)",
        use_mag=False,
    )

    # --- ours, tuned jointly (one set for all trials) ---------------------------------------
    tuning = {}
    tuning["madgwick"] = grid_search(
        lambda beta: ori.MadgwickConfig(beta=beta),
        {"beta": np.round(np.arange(0.01, 0.3001, 0.01), 4)},
        trials,
        batch,
    )
    tuning["mahony"] = grid_search(
        lambda kp, ki: ori.MahonyConfig(kp=kp, ki=ki),
        {"kp": [0.1, 0.2, 0.35, 0.5, 0.75, 1.0, 1.5], "ki": [0.0, 0.001, 0.003, 0.01, 0.03]},
        trials,
        batch,
    )
    tuning["vqf"] = grid_search(
        lambda tau_acc, tau_mag: ori.VqfConfig(tau_acc=tau_acc, tau_mag=tau_mag),
        {"tau_acc": [1.5, 2.0, 3.0, 4.0, 5.0], "tau_mag": [5.0, 9.0, 15.0, 25.0, 40.0]},
        trials,
        batch,
    )
    for name, res in tuning.items():
        bp = res["best_params"]
        label = f"jaxmocap {name} tuned " + " ".join(f"{k}={v:g}" for k, v in bp.items())
        make = {"madgwick": ori.MadgwickConfig, "mahony": ori.MahonyConfig, "vqf": ori.VqfConfig}[
            name
        ]
        ours(
            f"ours_{name}_tuned",
            make(**bp),
            label,
            note=f"in-sample; leave-one-trial-out mean total {res['loo_total_mean']:.3f}°",
        )
        print(f"   leave-one-trial-out mean total: {res['loo_total_mean']:.3f}°", flush=True)

    # --- the same filters with their corrections at block rate (VqfConfig.correction_every):
    # the configuration that makes a cohort several times faster (bench_filter_speed.md);
    # blocks of about 15, 30 and 55 ms, not tuned here
    rate = trials[0]["rate"]
    bp = tuning["vqf"]["best_params"]
    for block_s in (0.015, 0.03, 0.055):
        k = max(2, round(rate * block_s))
        ms = f"{k} samples = {k / rate * 1e3:.0f} ms"
        ours(
            f"ours_vqf_tuned_block{k}",
            ori.VqfConfig(**bp, correction_every=k),
            "jaxmocap vqf tuned " + " ".join(f"{a}={v:g}" for a, v in bp.items()) + f", K={k}",
            note=f"corrections once per block of {ms}",
        )
    k = max(2, round(rate * 0.03))
    ours(
        f"ours_vqf_default_block{k}",
        ori.VqfConfig(correction_every=k),
        f"jaxmocap VqfConfig (paper defaults), K={k}",
        note=f"corrections once per block of {k} samples = {k / rate * 1e3:.0f} ms",
    )

    # --- where our best causal filter loses against VQF online, per trial ----------------
    best = "ours_vqf_tuned"
    losses = {
        n: {
            "ours_total": methods[best]["per_trial"][n]["total"],
            "vqf_online_total": methods["vqf_online"]["per_trial"][n]["total"],
        }
        for n in names
        if methods[best]["per_trial"][n]["total"] > methods["vqf_online"]["per_trial"][n]["total"]
    }

    result = {
        "error_definition": "BROAD (Laidig et al. 2021): q_est ⊗ q_ref*, no alignment estimated; "
        "RMSE over movement samples; 6D rows: constant heading offset removed",
        "trials": names,
        "n_samples": n_samples,
        "harness_check": {"max_abs_dev_deg": max_dev, "per_trial": check},
        "methods": methods,
        "tuning": tuning,
        "best_causal_losses_vs_vqf_online": losses,
    }
    harness.write_results(
        "bench_broad",
        markdown=markdown(result),
        results=result,
        env=env,
        argv=argv,
        suffix=harness.results_suffix(args.suffix),
        out_dir=args.out_dir,
    )


def method_tables(methods: dict, names: list[str]) -> list[str]:
    """Markdown lines: the mean-RMSE table of every method, then total RMSE per trial."""
    short = [n.split("_")[0] for n in names]
    lines = [
        "| method | kind | total | heading | inclination | time all trials (s) | note |",
        "|---|---|---|---|---|---|---|",
    ]
    for m in methods.values():
        s = m["seconds_all_trials"]
        lines.append(
            f"| {m['label']} | {m['kind']} | {m['mean']['total']:.2f} | {m['mean']['heading']:.2f} "
            f"| {m['mean']['inclination']:.2f} | {'' if s is None else f'{s:.2f}'} | {m['note']} |"
        )
    lines += ["", "## Total RMSE per trial", ""]
    lines.append("| method | " + " | ".join(short) + " |")
    lines.append("|---|" + "---|" * len(short))
    for m in methods.values():
        lines.append(
            f"| {m['label']} | "
            + " | ".join(f"{m['per_trial'][n]['total']:.2f}" for n in names)
            + " |"
        )
    return lines


def markdown(r) -> str:
    names = r["trials"]
    short = [n.split("_")[0] for n in names]
    lines = [
        "# BROAD orientation accuracy (RMSE, degrees)",
        "",
        f"{len(names)} trials ({', '.join(short)}), BROAD's error definition (no alignment "
        "estimated; movement samples). 6D rows: constant heading offset removed. "
        f"Harness check vs the authors' published Madgwick numbers: max per-trial deviation "
        f"{r['harness_check']['max_abs_dev_deg']:.3f}°.",
        "",
    ]
    lines += method_tables(r["methods"], names)
    lines += ["", "## Harness check (authors' Madgwick, β = 0.12): ours / published total", ""]
    lines.append("| trial | ours | published |")
    lines.append("|---|---|---|")
    for n, c in r["harness_check"]["per_trial"].items():
        lines.append(f"| {n} | {c['ours_total']:.3f} | {c['published_total']:.3f} |")
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    main()
