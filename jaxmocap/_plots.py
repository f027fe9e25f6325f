"""Plots of results (matplotlib, the ``plot`` extra): trajectory with its reference (cf. the
paper's Fig. 8), stance/swing timelines (cf. its Fig. 4) and joint angles over the gait cycle
(mean ± sd per side, as clinical gait reports show them). Imported only when plotting."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from ._conventions import JOINTS  # noqa: E402
from .gait import PHASE_NAMES, cycle_bounds, normalise_cycles  # noqa: E402

SIDE_NAMES = {"l": "left", "r": "right"}
SIDE_COLOURS = {"l": "tab:red", "r": "tab:blue"}  # the gait-lab habit: left red, right blue


def trajectory_references(result, reference: Mapping) -> dict[str, np.ndarray]:
    """The reference paths of a trial that match ``result``'s estimated ones.

    Args:
        result: :class:`jaxmocap.pipeline.Result`.
        reference: the trial's ``Trial.reference`` (``pelvis_m``, ``foot_l_m``, ``foot_r_m``:
            ``(T, 3)`` m, the ``ref_<name>_x_m ...`` columns of a trial file).

    Returns:
        ``{"pelvis" | "foot_l" | "foot_r": (T, 3)}`` for each estimated path that has a
        reference of the same length with at least two finite samples.
    """
    n = np.asarray(result.time_s).shape[0]
    have = {"pelvis": result.pelvis_m is not None}
    for i, s in enumerate("lr"):
        have[f"foot_{s}"] = result.feet_m is not None and bool(
            np.isfinite(result.feet_m[:, i]).all()
        )
    out = {}
    for name, ok in have.items():
        ref = reference.get(f"{name}_m") if ok else None
        if ref is None:
            continue
        ref = np.asarray(ref, float)
        if ref.shape == (n, 3) and np.isfinite(ref).all(1).sum() >= 2:
            out[name] = ref
    return out


def _aligned(est: np.ndarray, ref: np.ndarray) -> tuple[np.ndarray, float]:
    """``ref`` (x, y) put at ``est``'s start point and rotated about it onto ``est`` (least
    squares), as :func:`jaxmocap._evaluate.trajectory_errors` compares them: inertial motion
    capture knows no absolute position or initial heading. Returns ``(ref_xy, angle_deg)``."""
    ok = np.isfinite(ref[:, :2]).all(1) & np.isfinite(est[:, :2]).all(1)
    k = int(np.argmax(ok))
    a = ref[ok, :2] - ref[k, :2]
    b = est[ok, :2] - est[k, :2]
    th = float(np.arctan2(np.sum(a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]), np.sum(a * b)))
    c, s = np.cos(th), np.sin(th)
    xy = (ref[:, :2] - ref[k, :2]) @ np.array([[c, s], [-s, c]]) + est[k, :2]
    return xy, float(np.rad2deg(th))


def plot_trajectory(
    result,
    path,
    reference_m: np.ndarray | None = None,
    *,
    references: Mapping[str, np.ndarray] | None = None,
) -> Path:
    """Top view of the pelvis (and feet) trajectory, with reference paths overlaid.

    Args:
        result: :class:`jaxmocap.pipeline.Result`.
        path: the PNG to write.
        reference_m: ``(T, >=2)`` reference pelvis path (m), drawn as given (same frame).
        references: ``{"pelvis" | "foot_l" | "foot_r": (T, 3)}`` reference paths (m) in their
            own frame (:func:`trajectory_references`): each is drawn dashed, put at its
            estimate's start and rotated about it to fit (the angle is in the legend).
    """
    fig, ax = plt.subplots(figsize=(6.5, 5.5))
    if reference_m is not None:
        ax.plot(reference_m[:, 0], reference_m[:, 1], "k-", lw=1.5, label="reference")
    ests = {}
    if result.pelvis_m is not None:
        p = result.pelvis_m
        ests["pelvis"] = p
        ax.plot(p[:, 0], p[:, 1], "-", color="tab:purple", lw=1.2, label="pelvis (estimated)")
        ax.plot(p[0, 0], p[0, 1], "ko", ms=5, label="start")
        ax.plot(p[-1, 0], p[-1, 1], "ks", ms=5, mfc="none", label="end")
    if result.feet_m is not None:
        for i, s in enumerate("lr"):
            f = result.feet_m[:, i]
            if np.isfinite(f).all():
                ests[f"foot_{s}"] = f
                ax.plot(
                    f[:, 0],
                    f[:, 1],
                    "-",
                    color=SIDE_COLOURS[s],
                    lw=0.8,
                    alpha=0.9,
                    label=f"{SIDE_NAMES[s]} foot (estimated)",
                )
    for name, ref in (references or {}).items():
        if name not in ests:
            continue
        xy, deg = _aligned(ests[name], np.asarray(ref, float))
        colour = "k" if name == "pelvis" else SIDE_COLOURS[name[-1]]
        what = "pelvis" if name == "pelvis" else f"{SIDE_NAMES[name[-1]]} foot"
        ax.plot(
            xy[:, 0],
            xy[:, 1],
            "--",
            color=colour,
            lw=1.4,
            alpha=0.8,
            label=f"{what} reference (start-aligned, rotated {deg:+.1f}°)",
        )
    ax.set_xlabel("east (m)")
    ax.set_ylabel("north (m)")
    ax.set_title(
        "Trajectory, top view"
        + (" with reference" if references or reference_m is not None else "")
    )
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize=7)
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """``[(first, end_exclusive)]`` of the True runs of a ``(T,)`` mask."""
    d = np.diff(np.concatenate([[0], np.asarray(mask, np.int8), [0]]))
    return list(zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1)))


def _bars(ax, t: np.ndarray, mask: np.ndarray, y: float, colour, label=None) -> None:
    """Filled bars over the True runs of ``mask`` (from a sample to the next one's time)."""
    dt = float(np.median(np.diff(t))) if t.size > 1 else 0.0
    spans = [(t[a], (t[b - 1] + dt) - t[a]) for a, b in _runs(mask)]
    if spans:
        ax.broken_barh(spans, (y - 0.35, 0.7), facecolors=colour, label=label)


def plot_phases(result, path, acc_norm: np.ndarray | None = None) -> Path:
    """Stance/swing timeline of each foot with a sensor and, when both are known, the
    three-state phase (double support, left swing, right swing); time in seconds."""
    t = np.asarray(result.time_s, float)
    sides = getattr(result, "contact_sides", ("l", "r"))
    has_phase = result.phase is not None
    n_ax = 1 + has_phase + (acc_norm is not None)
    fig, axes = plt.subplots(n_ax, 1, figsize=(10, 1.2 + 1.6 * n_ax), sharex=True, squeeze=False)
    axes = axes[:, 0]
    ax = axes[0]
    rows = [(i, s) for i, s in enumerate("lr") if s in sides]  # a foot without a sensor: no row
    for y, (i, s) in enumerate(reversed(rows)):
        c = np.asarray(result.contact[:, i], bool)
        _bars(ax, t, c, y, SIDE_COLOURS[s], label=f"{SIDE_NAMES[s]} stance")
        _bars(ax, t, ~c, y, "0.88")
    ax.set_yticks(range(len(rows)), [f"{SIDE_NAMES[s]} foot" for _, s in reversed(rows)])
    ax.set_ylim(-0.6, len(rows) - 0.4)
    ax.set_title("Stance (filled) and swing (grey) of each foot")
    handles, labels = ax.get_legend_handles_labels()
    ax.legend(handles[::-1], labels[::-1], loc="upper right", fontsize=8)  # left first
    if has_phase:
        ax = axes[1]
        ph = np.asarray(result.phase)
        colours = ("tab:gray", SIDE_COLOURS["l"], SIDE_COLOURS["r"], "k")
        for k, name in enumerate(PHASE_NAMES):
            _bars(ax, t, ph == k, 0.0, colours[k % len(colours)], label=name.replace("_", " "))
        ax.set_yticks([])
        ax.set_ylim(-0.6, 0.6)
        ax.set_title("Gait phase")
        ax.legend(loc="upper right", fontsize=8, ncol=len(PHASE_NAMES))
    if acc_norm is not None:
        axes[-1].plot(t, acc_norm[:, 0], color=SIDE_COLOURS["l"], label="left foot |a|")
        axes[-1].plot(t, acc_norm[:, 1], color=SIDE_COLOURS["r"], label="right foot |a|")
        axes[-1].set_ylabel("|a| (m/s²)")
        axes[-1].set_title("Foot acceleration norm")
        axes[-1].legend(fontsize=8)
    axes[-1].set_xlabel("time (s)")
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


FLEXION_PANELS = (("hip", "Hip flexion"), ("knee", "Knee flexion"), ("ankle", "Ankle flexion"))
"""Joint and title of each gait-cycle panel: angle 0 of the clinical angles, the
``<joint>_<side>_flexion_deg`` columns of the results table."""


def gait_cycle_curves(result) -> dict[str, dict[str, object]]:
    """``{joint: {side: CycleCurves}}`` of the flexion angles over each foot's gait cycles
    (:func:`jaxmocap.gait.normalise_cycles`; cycles from :func:`jaxmocap.gait.cycle_bounds`).
    Empty without joint angles or contacts."""
    if result.joint_angles_deg is None or result.contact is None:
        return {}
    t = np.asarray(result.time_s, float)
    sides = tuple(getattr(result, "contact_sides", ("l", "r")))
    bounds = cycle_bounds(t, np.asarray(result.contact, bool), sides)
    out: dict[str, dict[str, object]] = {}
    for joint, _ in FLEXION_PANELS:
        out[joint] = {}
        for s, (a, b) in bounds.items():
            j = JOINTS.index(f"{joint}_{s}")
            out[joint][s] = normalise_cycles(t, result.joint_angles_deg[:, j, 0], a, b)
    return out


def plot_gait_cycles(result, path) -> Path:
    """Hip, knee and ankle flexion over the gait cycle (0-100 % from each foot's initial
    contact to its next), mean ± sd band per side, the number of cycles in the legend.

    A trial without joint angles or without a counted stride still gets a figure, saying so.
    """
    curves = gait_cycle_curves(result)
    fig, axes = plt.subplots(1, 3, figsize=(13, 4.2), sharex=True)
    for ax, (joint, title) in zip(axes, FLEXION_PANELS):
        drawn = False
        for s, cc in curves.get(joint, {}).items():
            n = cc.n_cycles
            if n == 0:
                continue
            c = SIDE_COLOURS[s]
            ax.plot(cc.percent, cc.mean, color=c, lw=1.6, label=f"{SIDE_NAMES[s]} (n = {n})")
            if n > 1:
                ax.fill_between(cc.percent, cc.mean - cc.sd, cc.mean + cc.sd, color=c, alpha=0.2)
            drawn = True
        if not drawn:
            why = "no joint angles" if result.joint_angles_deg is None else "no complete cycle"
            ax.text(0.5, 0.5, why, ha="center", va="center", transform=ax.transAxes)
        ax.set_title(title)
        ax.set_xlabel("gait cycle (%)")
        ax.set_ylabel("angle (deg)")
        ax.set_xlim(0, 100)
        ax.grid(True, alpha=0.3)
        if drawn:
            ax.legend(title="cycles", fontsize=8, title_fontsize=8, loc="best")
    fig.suptitle("Joint angles over the gait cycle (mean ± sd; from initial contact)")
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
