"""Shared helpers of the foot-sensor benchmarks (pyshoe, gaitmap, xio, ipol, stance_pace).

One parameter set for every dataset (:data:`SHOE`, :data:`PAPER`, :data:`ZUPT`); the only
per-recording input is the sampling rate (windows are in seconds, so they scale with it). The
sets themselves are the library's (:mod:`jaxmocap.presets`), so a user reproduces the published
numbers without this file. Everything here runs on concrete arrays; the numeric core
(detectors, foot INS) is jaxmocap's; environment, timing and the results files are
``_harness``'s.
"""

from __future__ import annotations

import dataclasses

import jax

jax.config.update("jax_enable_x64", True)

import _harness  # noqa: E402
import equinox as eqx  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from jaxmocap import gait, presets  # noqa: E402
from jaxmocap.displacement import ZuptConfig, calibrate_sampling_noise, zupt_run  # noqa: E402

DATA = _harness.DATA
PEERS = ("scipy", "imufusion")
"""Peers whose versions every foot benchmark records."""

# One parameter set for all datasets (not fitted per file), jaxmocap.presets: SHOE stance with
# one forced zero-velocity update per step (FOOT_STANCE); the foot INS with the sampling noise,
# c = 1/2 (FOOT_INS; stride results are flat for c in [1/4, 2], bench_gaitmap.md), and the same
# with the offline RTS smoother (FOOT_INS_SMOOTH). ZUPT_WHITE is the previous parameter set
# (white noise only). calibrated(...) replaces the fixed 1/2 by the factor that makes the
# recording's own ZUPT innovations consistent (median NIS at the stance onsets = chi2(3)
# median; IMU data only, no reference): the size of the landing error is a property of the
# sensor and its sampling.
SHOE = presets.FOOT_STANCE
PAPER = gait.PaperStanceConfig()
ZUPT_WHITE = ZuptConfig()
ZUPT = presets.FOOT_INS
ZUPT_SMOOTH = presets.FOOT_INS_SMOOTH


_zupt_jit = eqx.filter_jit(zupt_run)


def timed(fn, *args, repeats: int = 3, **kw):
    """(result, first-call seconds (compile + run), steady seconds (min of repeats))."""
    t = _harness.best_time(lambda: fn(*args, **kw), repeats=repeats, warmup=1)
    return t.value, t.first_s, t.best_s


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


def options(description: str, argv=None, add=None):
    """The foot benchmarks' options: ``--out-dir``, ``--suffix`` (:mod:`_harness`) and what
    ``add(parser)`` adds."""
    import argparse

    ap = argparse.ArgumentParser(description=description.splitlines()[0])
    if add is not None:
        add(ap)
    return _harness.add_common_options(ap).parse_args(argv)


def write(name: str, result: dict, md_lines: list[str], *, env: dict, args, argv=None) -> None:
    """``<out-dir>/<name><suffix>.json|md`` through :func:`_harness.write_results`."""
    _harness.write_results(
        name,
        markdown=md_lines,
        results=result,
        env=env,
        argv=argv,
        suffix=_harness.results_suffix(args.suffix),
        out_dir=args.out_dir,
        echo=True,
    )
