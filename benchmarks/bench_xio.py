"""Loop closure on x-io's Gait-Tracking walks (NGIMU on the foot, ~25 m and ~60 m closed loops).

Data: ``shared/data/xio-gait-tracking-ngimu`` (MIT). The subject returns to the start, so the
final foot position minus the initial one is the error. x-io publishes 82 mm (short) and 421 mm
(long) for their own pipeline.

- **jaxmocap**: SHOE stance (the shared parameter set of ``_foot_common``) → 9-state ZUPT ESKF
  (``zupt_run``), float64; distance = horizontal path length of the foot.
- **peer, same run**: x-io's own approach re-implemented with ``imufusion`` (the library their
  script uses): Fusion AHRS (NWU, gain 0.5, 2000 deg/s range, acceleration rejection 10°,
  5 s rejection timeout) with the ``Bias`` gyroscope-offset corrector, earth-frame acceleration,
  "moving" where it exceeds 3 m/s² with 0.1 s leading / 0.2 s trailing margins, velocity
  integrated while moving and zeroed otherwise, the linear velocity drift of each moving period
  removed, position integrated. Written from x-io's published description, not copied.

Variants of the foot INS (same stance): ``ins`` (classic 9 states, white noise plus the
sampling noise with its factor calibrated from the walk's own ZUPT innovations,
``_foot_common.calibrated``), ``ins+floor`` (plus the level-floor prior: the
foot's height at every zero-velocity sample equals its start height, 1 cm std — the loops are
walked on one floor; not for stairs), ``…, RTS`` (the offline smoother over them: the last
sample is the filter's, so loop closure is the causal filter's by construction; the distance
differs), ``ins+floor, c=1/2`` (the fixed factor), ``…, white noise (before)`` (the previous
parameter set, no sampling noise), and the
earlier bias experiments ``ins+bias`` (15 states: accelerometer and gyroscope bias, white
noise) and ``ins+bias+floor``.

Run: ``.venv/bin/python benchmarks/bench_xio.py`` (~1 min on 2 cores).
"""

from __future__ import annotations

import time

import _foot_common as fc
import _harness as harness
import numpy as np

from jaxmocap.io.datasets import xio

NAME = "bench_xio"
G = 9.80665
# a config, or ("calibrated", fields): the sampling-noise factor from the walk's own ZUPT
# innovations (fc.calibrated)
VARIANTS = {
    "ins, white noise (before)": fc.ZUPT_WHITE,
    "ins+floor, white noise (before)": fc.ZuptConfig(level_floor=True),
    "ins": ("calibrated", {}),
    "ins+floor": ("calibrated", {"level_floor": True}),
    "ins, RTS": ("calibrated", {"smoother": True}),
    "ins+floor, RTS": ("calibrated", {"level_floor": True, "smoother": True}),
    "ins+floor, c=1/2": fc.ZuptConfig(
        level_floor=True, acc_sampling_noise=0.5, gyr_sampling_noise=0.5
    ),
    "ins+bias": fc.ZuptConfig(
        acc_bias_std=0.1, acc_bias_rw=1e-3, gyr_bias_std=0.02, gyr_bias_rw=1e-4
    ),
    "ins+bias+floor": fc.ZuptConfig(
        acc_bias_std=0.1, acc_bias_rw=1e-3, gyr_bias_std=0.02, gyr_bias_rw=1e-4, level_floor=True
    ),
}


def xio_peer(t, acc, gyr):
    """x-io's Gait-Tracking method with imufusion; returns ``(T, 3)`` positions (m)."""
    imufusion = harness.require_module("imufusion", "bench_xio's x-io peer")
    rate = 1.0 / float(np.median(np.diff(t)))
    dt = np.diff(t, prepend=t[0] - 1.0 / rate)
    acc_g = acc / G
    gyr_dps = np.degrees(gyr)
    bias = imufusion.Bias()
    bias.set_settings(imufusion.BiasSettings(rate, 3.0, 3.0))
    ahrs = imufusion.Ahrs()
    ahrs.set_settings(
        imufusion.AhrsSettings(rate, imufusion.CONVENTION_NWU, 0.5, 2000.0, 10.0, 0.0, 5.0)
    )
    earth = np.empty_like(acc)
    for i in range(len(t)):
        g_corr = bias.update(np.ascontiguousarray(gyr_dps[i]))
        ahrs.set_sample_period(float(dt[i]))
        ahrs.update_no_magnetometer(np.asarray(g_corr, float), np.ascontiguousarray(acc_g[i]))
        earth[i] = np.asarray(ahrs.get_earth_acceleration()) * G
    moving = np.linalg.norm(earth, axis=1) > 3.0
    lead, trail = int(0.1 * rate), int(0.2 * rate)
    m = moving.copy()
    for i in range(len(m) - lead):
        m[i] = moving[i : i + lead].any() or moving[i]
    m2 = m.copy()
    for i in range(len(m) - 1, trail, -1):
        m2[i] = m[i - trail : i].any() or m[i]
    moving = m2
    vel = np.zeros_like(acc)
    for i in range(1, len(t)):
        vel[i] = vel[i - 1] + dt[i] * earth[i] if moving[i] else 0.0
    d = np.diff(np.concatenate([[0], moving.astype(int), [0]]))
    for a, b in zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1)):
        n = b - a
        rate_v = vel[b - 1] / n
        vel[a:b] -= np.arange(1, n + 1)[:, None] * rate_v[None]
    pos = np.cumsum(vel * dt[:, None], axis=0)
    return pos, moving


def main(argv=None):
    args = fc.options(__doc__, argv)
    env = harness.environment(fc.PEERS)
    folder = harness.require_data(fc.DATA / "xio-gait-tracking-ngimu", NAME)
    rows = []
    for path in xio.list_trials(folder):
        tr = xio.read_trial(path)
        s = tr.sensors["foot_r"]
        acc, gyr = np.asarray(s.acc), np.asarray(s.gyr)
        t = np.asarray(tr.time_s)
        rate = tr.sampling_rate_hz
        dt = np.diff(t, prepend=t[0] - 1.0 / rate)
        st = fc.shoe(acc, gyr, rate)
        variants = {}
        for vname, zcfg in VARIANTS.items():
            c = None
            if isinstance(zcfg, tuple):
                zcfg, fit = fc.calibrated(acc, gyr, st, dt, **zcfg[1])
                c = float(fit.c)
            out, first, best = fc.timed(fc._zupt_jit, zcfg, acc, gyr, st.astype(float), dt)
            pos = np.asarray(out.pos)
            variants[vname] = {
                "final_error_3d_m": float(np.linalg.norm(pos[-1] - pos[0])),
                "final_error_horizontal_m": float(np.linalg.norm((pos[-1] - pos[0])[:2])),
                "final_error_vertical_m": float(abs(pos[-1, 2] - pos[0, 2])),
                "distance_m": float(np.sum(np.linalg.norm(np.diff(pos[:, :2], axis=0), axis=1))),
                "compile_s": first - best,
                "steady_s": best,
                "sampling_noise_c": c,
            }
        t0 = time.perf_counter()
        ppos, moving = xio_peer(t, acc, gyr)
        peer_s = time.perf_counter() - t0
        walk = xio.WALKS[path.stem]
        row = {
            "walk": path.stem,
            "samples": int(t.size),
            "sampling_rate_hz": rate,
            "route_length_m": walk["length_m"],
            "xio_published_final_error_m": walk["xio_final_error_m"],
            "stance_share": float(np.mean(st)),
            "strides": fc.n_swings(st, rate),
            "jaxmocap": variants,
            "xio_method_imufusion": {
                "final_error_3d_m": float(np.linalg.norm(ppos[-1] - ppos[0])),
                "final_error_horizontal_m": float(np.linalg.norm((ppos[-1] - ppos[0])[:2])),
                "final_error_vertical_m": float(abs(ppos[-1, 2] - ppos[0, 2])),
                "distance_m": float(np.sum(np.linalg.norm(np.diff(ppos[:, :2], axis=0), axis=1))),
                "stationary_share": float(np.mean(~moving)),
                "steady_s": peer_s,
            },
        }
        rows.append(row)
        print(path.stem, row, flush=True)
    result = {
        "data": "xio-gait-tracking-ngimu (x-io Gait-Tracking, MIT)",
        "config": {"shoe": repr(fc.SHOE), "zupt": {k: repr(v) for k, v in VARIANTS.items()}},
        "walks": rows,
    }
    md = [
        f"# {NAME}: loop closure, x-io NGIMU foot walks",
        "",
        "| walk | ~length (m) | x-io published (m) | jaxmocap variant | 3-D (m) | horiz. (m) |"
        " vertical (m) | distance (m) | x-io method via imufusion 3-D (m) | its distance (m) |"
        " ZUPT steady (s) / compile (s) | sampling-noise c |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        p = r["xio_method_imufusion"]
        for vname, j in r["jaxmocap"].items():
            md.append(
                f"| {r['walk']} | {r['route_length_m']:.0f} | "
                f"{r['xio_published_final_error_m']:.3f} | {vname} | "
                f"{j['final_error_3d_m']:.3f} | {j['final_error_horizontal_m']:.3f} | "
                f"{j['final_error_vertical_m']:.3f} | {j['distance_m']:.1f} | "
                f"{p['final_error_3d_m']:.3f} | {p['distance_m']:.1f} | "
                f"{j['steady_s']:.3f} / {j['compile_s']:.2f} | "
                + ("-" if j["sampling_noise_c"] is None else f"{j['sampling_noise_c']:.3f}")
                + " |"
            )
    md += [
        "",
        "Previous committed results (white noise, the rows marked before): short 0.319 / 0.001 m "
        "(ins / ins+floor, 3-D), long 0.692 / 0.305 m. The RTS rows close the loop exactly as "
        "the causal filter (the smoother's last sample is the filter's); only the path differs.",
        "",
        "All in float64.",
    ]
    fc.write(NAME, result, md, env=env, args=args, argv=argv)


if __name__ == "__main__":
    main()
