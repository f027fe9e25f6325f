"""Plots of results (matplotlib, the ``plot`` extra): trajectory (cf. the paper's Fig. 8) and
gait phases (cf. its Fig. 4). Imported only when plotting."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from .gait import PHASE_NAMES  # noqa: E402


def plot_trajectory(result, path, reference_m: np.ndarray | None = None) -> Path:
    """Top view of the pelvis (and feet) trajectory; the reference path in black if given."""
    fig, ax = plt.subplots(figsize=(6, 5))
    if reference_m is not None:
        ax.plot(reference_m[:, 0], reference_m[:, 1], "k-", lw=1.5, label="reference")
    if result.pelvis_m is not None:
        p = result.pelvis_m
        ax.plot(p[:, 0], p[:, 1], "b-", lw=1.2, label="pelvis (estimated)")
        ax.plot(p[0, 0], p[0, 1], "ro", label="start")
        ax.plot(p[-1, 0], p[-1, 1], "go", label="end")
    if result.feet_m is not None:
        for i, (s, c) in enumerate((("left", "tab:orange"), ("right", "tab:green"))):
            f = result.feet_m[:, i]
            if np.isfinite(f).all():
                ax.plot(f[:, 0], f[:, 1], "-", color=c, lw=0.6, alpha=0.8, label=f"{s} foot")
    ax.set_xlabel("east (m)")
    ax.set_ylabel("north (m)")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_phases(result, path, acc_norm: np.ndarray | None = None) -> Path:
    """Stance of each foot with a sensor and, when both are known, the three-state phase."""
    t = result.time_s
    sides = getattr(result, "contact_sides", ("l", "r"))
    has_phase = result.phase is not None
    n_ax = 1 + has_phase + (acc_norm is not None)
    fig, axes = plt.subplots(n_ax, 1, figsize=(9, 2.5 * n_ax), sharex=True, squeeze=False)
    axes = axes[:, 0]
    ax = axes[0]
    ticks, labels = [], []
    for i, (s, name, off) in enumerate((("l", "left", 1.2), ("r", "right", 0.0))):
        if s not in sides:
            continue  # a foot without a sensor: nothing to draw
        ax.step(t, result.contact[:, i] + off, where="post", label=f"{name} stance")
        ticks += [off, off + 1]
        labels += [f"{name[0].upper()} swing", f"{name[0].upper()} stance"]
    ax.set_yticks(ticks, labels)
    ax.legend(loc="upper right", fontsize=8)
    if has_phase:
        ax = axes[1]
        ax.step(t, result.phase, where="post", color="k")
        ax.set_yticks(range(len(PHASE_NAMES)), PHASE_NAMES)
    if acc_norm is not None:
        axes[-1].plot(t, acc_norm[:, 0], label="left foot |a|")
        axes[-1].plot(t, acc_norm[:, 1], label="right foot |a|")
        axes[-1].set_ylabel("m/s²")
        axes[-1].legend(fontsize=8)
    axes[-1].set_xlabel("time (s)")
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
