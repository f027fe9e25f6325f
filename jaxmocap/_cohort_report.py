"""The cohort report: one PNG a person would rather look at than the table (needs matplotlib)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

__all__ = ["plot_cohort"]


def _trajectory(table: Path) -> np.ndarray | None:
    """``(T, 2)`` horizontal pelvis path (or the mean of the feet) of a per-trial table."""
    import pyarrow.csv as pacsv
    import pyarrow.parquet as pq

    t = pq.read_table(table) if table.suffix == ".parquet" else pacsv.read_csv(table)
    names = set(t.column_names)
    for x, y in (("pelvis_x_m", "pelvis_y_m"), ("foot_l_x_m", "foot_l_y_m")):
        if x in names and y in names:
            return np.stack([t[x].to_numpy(), t[y].to_numpy()], -1)
    return None


def _hist(ax, values, color: str) -> None:
    """A histogram that also works for one value or values all (nearly) equal."""
    v = np.asarray(values, float)
    if v.size == 0:
        return
    lo, hi = float(v.min()), float(v.max())
    if hi - lo <= 1e-9 * max(1.0, abs(hi)):
        lo, hi = lo - 0.5 * max(abs(lo) * 0.01, 1e-3), hi + 0.5 * max(abs(hi) * 0.01, 1e-3)
    ax.hist(v, bins=max(5, min(30, v.size)), range=(lo, hi), color=color, alpha=0.8)


def plot_cohort(rows: Sequence[dict[str, Any]], out_dir: Path, path: Path) -> Path:
    """Stride length and cadence distributions, status counts, and every trial's trajectory
    overlaid (start at the origin), from the cohort rows and the per-trial tables.

    Args:
        rows: cohort rows (:data:`jaxmocap._cohort.COHORT_COLUMNS`).
        out_dir: folder the rows' ``results`` paths are relative to.
        path: PNG to write (atomically).

    Returns:
        ``path``.
    """
    from ._atomic import atomic_write_bytes as _atomic_write_bytes

    ok = [r for r in rows if r["status"] == "ok"]
    fig, axes = plt.subplots(2, 2, figsize=(11, 8.5))
    ax = axes[0, 0]
    sl = [r["stride_length_mean_m"] for r in ok if r["stride_length_mean_m"] is not None]
    _hist(ax, sl, "tab:blue")
    ax.set_xlabel("mean stride length per trial (m)")
    ax.set_ylabel("trials")
    ax.set_title(f"stride length ({len(sl)} trials)")
    ax = axes[0, 1]
    cad = [r["cadence_steps_min"] for r in ok if r["cadence_steps_min"] is not None]
    _hist(ax, cad, "tab:orange")
    ax.set_xlabel("cadence (steps/min)")
    ax.set_ylabel("trials")
    ax.set_title(f"cadence ({len(cad)} trials)")
    ax = axes[1, 0]
    for r in ok:
        if not r.get("results"):
            continue
        xy = _trajectory(Path(out_dir) / r["results"])
        if xy is None or not np.isfinite(xy).all():
            continue
        xy = xy - xy[:1]
        ax.plot(xy[:, 0], xy[:, 1], lw=0.8, alpha=0.7)
    ax.set_xlabel("east from start (m)")
    ax.set_ylabel("north from start (m)")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(True, alpha=0.3)
    ax.set_title("trajectories (pelvis, or left foot)")
    ax = axes[1, 1]
    status = ["ok", "failed", "skipped"]
    counts = [sum(r["status"] == s for r in rows) for s in status]
    ax.bar(status, counts, color=["tab:green", "tab:red", "tab:gray"])
    ax.set_ylabel("trials")
    ax.set_title(f"{len(rows)} trials")
    failed = [f"{r['trial']}: {r['reason']}"[:70] for r in rows if r["status"] == "failed"][:8]
    if failed:
        ax.text(0.02, 0.98, "\n".join(failed), transform=ax.transAxes, va="top", fontsize=7)
    fig.tight_layout()
    import io

    buf = io.BytesIO()
    # no software/date metadata: the same cohort gives the same bytes
    fig.savefig(buf, format="png", dpi=100, metadata={"Software": None})
    plt.close(fig)
    path = Path(path)
    _atomic_write_bytes(path, buf.getvalue())
    return path
