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
    """Stance of each foot and the three-state phase over time."""
    t = result.time_s
    fig, axes = plt.subplots(2 if acc_norm is None else 3, 1, figsize=(9, 5), sharex=True)
    ax = axes[0]
    ax.step(t, result.contact[:, 0] + 1.2, where="post", label="left stance")
    ax.step(t, result.contact[:, 1], where="post", label="right stance")
    ax.set_yticks([0, 1, 1.2, 2.2], ["R swing", "R stance", "L swing", "L stance"])
    ax.legend(loc="upper right", fontsize=8)
    ax = axes[1]
    ax.step(t, result.phase, where="post", color="k")
    ax.set_yticks(range(len(PHASE_NAMES)), PHASE_NAMES)
    if acc_norm is not None:
        axes[2].plot(t, acc_norm[:, 0], label="left foot |a|")
        axes[2].plot(t, acc_norm[:, 1], label="right foot |a|")
        axes[2].set_ylabel("m/s²")
        axes[2].legend(fontsize=8)
    axes[-1].set_xlabel("time (s)")
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
