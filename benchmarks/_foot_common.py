"""Shared helpers of the foot-sensor benchmarks (pyshoe, gaitmap, xio, ipol).

One parameter set for every dataset (:data:`SHOE`, :data:`PAPER`, :data:`ZUPT`); the only
per-recording input is the sampling rate (windows are in seconds, so they scale with it).
Everything here runs on concrete arrays; the numeric core (detectors, foot INS) is jaxmocap's.
"""

from __future__ import annotations

import dataclasses
import json
import os
import platform
import sys
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import equinox as eqx  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from jaxmocap import gait  # noqa: E402
from jaxmocap.displacement import ZuptConfig, zupt_run  # noqa: E402
from jaxmocap.displacement._smooth import calibrate_sampling_noise  # noqa: E402

HERE = Path(__file__).resolve().parent
REPO = HERE.parent
DATA = Path(os.environ.get("JAXMOCAP_SHARED_DATA", REPO.parent / "shared" / "data"))
OUT = HERE / "results"

# One parameter set for all datasets (not fitted per file): jaxmocap's SHOE defaults (50 ms
# window, sigma_acc 0.4 m/s², sigma_gyr 0.1 rad/s, threshold 50) plus one forced zero-velocity
# update per step where the fixed threshold finds none within ±0.3 s (running, see
# ShoeConfig.step_window_s); windows are in seconds, so they scale with the sampling rate.
SHOE = gait.ShoeConfig(step_window_s=0.6)
PAPER = gait.PaperStanceConfig()
# Foot INS: the white-noise levels as before plus the sampling noise (ZuptConfig docs): each
# sample's accelerometer/gyroscope variance grows by c^2 |x_k - x_{k-1}|^2 with c = 1/2, the
# rectangle-rule integration error of a signal linear between samples (not fitted; stride results
# are flat for c in [1/4, 2], bench_gaitmap.md). ZUPT is the causal filter, ZUPT_SMOOTH the same
# with the offline RTS smoother. ZUPT_WHITE is the previous parameter set (white noise only).
# calibrated(...) replaces the fixed 1/2 by the factor that makes the recording's own ZUPT
# innovations consistent (median NIS at the stance onsets = chi2(3) median; IMU data only, no
# reference): the size of the landing error is a property of the sensor and its sampling.
ZUPT_WHITE = ZuptConfig()
ZUPT = ZuptConfig(acc_sampling_noise=0.5, gyr_sampling_noise=0.5)
ZUPT_SMOOTH = ZuptConfig(acc_sampling_noise=0.5, gyr_sampling_noise=0.5, smoother=True)


def versions() -> dict:
    import scipy

    out = {
        "python": sys.version.split()[0],
        "platform": platform.platform(),
        "jax": jax.__version__,
        "numpy": np.__version__,
        "scipy": scipy.__version__,
        "device": str(jax.devices()[0]),
        "x64": bool(jax.config.jax_enable_x64),
    }
    try:
        import imufusion

        out["imufusion"] = getattr(imufusion, "__version__", "1.3.3 (no __version__)")
    except ImportError:
        pass
    return out


_zupt_jit = eqx.filter_jit(zupt_run)


def timed(fn, *args, repeats: int = 3, **kw):
    """(result, first-call seconds (compile + run), steady seconds (min of repeats))."""
    t0 = time.perf_counter()
    out = jax.block_until_ready(fn(*args, **kw))
    first = time.perf_counter() - t0
    best = np.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(fn(*args, **kw))
        best = min(best, time.perf_counter() - t0)
    return out, first, best


_cal_jit = eqx.filter_jit(calibrate_sampling_noise)


def calibrated(acc, gyr, stance, dt, base=ZUPT_WHITE, **fields):
    """``(ZuptConfig, SamplingNoiseFit)``: ``base`` with the sampling-noise factor of this
    recording (:func:`calibrate_sampling_noise`) and any other ``fields`` (e.g. ``smoother``)."""
    fit = _cal_jit(base, jnp.asarray(acc), jnp.asarray(gyr), jnp.asarray(stance, float), dt)
    c = jnp.asarray(fit.c)  # traced: no recompile per value
    cfg = dataclasses.replace(base, acc_sampling_noise=c, gyr_sampling_noise=c, **fields)
    return cfg, fit


def shoe(acc, gyr, rate, config=SHOE) -> np.ndarray:
    return np.asarray(gait.shoe_stance(jnp.asarray(acc), jnp.asarray(gyr), float(rate), config))


def paper(acc, rate, config=PAPER) -> np.ndarray:
    return np.asarray(gait.paper_stance(jnp.asarray(acc), float(rate), config))


def zupt(acc, gyr, stance, dt, config=ZUPT, **kw):
    out = _zupt_jit(config, jnp.asarray(acc), jnp.asarray(gyr), jnp.asarray(stance), dt, **kw)
    return np.asarray(out.pos)


# ---------------------------------------------------------------------------------------------
# Scores
# ---------------------------------------------------------------------------------------------


def prf(pred, ref) -> dict:
    """Per-sample precision, recall, F1 and accuracy of boolean ``pred`` against ``ref``."""
    p = np.asarray(pred, bool)
    r = np.asarray(ref, bool)
    tp = float(np.sum(p & r))
    fp = float(np.sum(p & ~r))
    fn = float(np.sum(~p & r))
    prec = tp / (tp + fp) if tp + fp else float("nan")
    rec = tp / (tp + fn) if tp + fn else float("nan")
    f1 = 2 * prec * rec / (prec + rec) if prec + rec else float("nan")
    return {"precision": prec, "recall": rec, "f1": f1, "accuracy": float(np.mean(p == r))}


def rigid_2d(src, dst, weights=None):
    """Least-squares rotation about z and translation (x, y) mapping ``src`` onto ``dst``.

    ``src``, ``dst``: ``(N, 2)``. Returns ``(R (2, 2), t (2,))`` with ``dst ≈ src @ R.T + t``
    (2-D Kabsch / Umeyama without scale).
    """
    src = np.asarray(src, float)
    dst = np.asarray(dst, float)
    w = np.ones(len(src)) if weights is None else np.asarray(weights, float)
    w = w / w.sum()
    ms = w @ src
    md = w @ dst
    a = (src - ms) * w[:, None]
    h = a.T @ (dst - md)  # 2x2 cross-covariance
    ang = np.arctan2(h[0, 1] - h[1, 0], h[0, 0] + h[1, 1])
    c, s = np.cos(ang), np.sin(ang)
    r = np.array([[c, -s], [s, c]])
    return r, md - r @ ms


def apply_2d(r, t, p):
    p = np.asarray(p, float)
    out = p.copy()
    out[:, :2] = p[:, :2] @ r.T + t
    return out


def stance_runs(stance) -> list[tuple[int, int]]:
    """``[(start, end_exclusive), ...]`` of the True runs of a boolean ``(T,)`` mask."""
    s = np.asarray(stance, bool).astype(np.int8)
    d = np.diff(np.concatenate([[0], s, [0]]))
    return list(zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1)))


def n_swings(stance, rate, min_swing_s: float = 0.2) -> int:
    """Number of swing phases (stance → swing → stance) longer than ``min_swing_s``: one per
    stride of that foot."""
    runs = stance_runs(stance)
    gaps = [(b0, a1) for (_, b0), (a1, _) in zip(runs[:-1], runs[1:])]
    return int(sum((a1 - b0) / rate >= min_swing_s for b0, a1 in gaps))


def summary_stats(x) -> dict:
    x = np.asarray(x, float)
    x = x[np.isfinite(x)]
    if not x.size:
        return {"n": 0}
    q1, med, q3 = np.percentile(x, [25, 50, 75])
    return {
        "n": int(x.size),
        "mean": float(np.mean(x)),
        "std": float(np.std(x, ddof=1)) if x.size > 1 else 0.0,
        "median": float(med),
        "iqr": [float(q1), float(q3)],
        "mae": float(np.mean(np.abs(x))),
        "rmse": float(np.sqrt(np.mean(x * x))),
    }


def write(name: str, result: dict, md_lines: list[str]) -> None:
    OUT.mkdir(parents=True, exist_ok=True)
    (OUT / f"{name}.json").write_text(json.dumps(result, indent=1, default=float) + "\n")
    (OUT / f"{name}.md").write_text("\n".join(md_lines) + "\n")
    print("\n".join(md_lines))
    print(f"wrote {OUT / (name + '.json')} and .md")
