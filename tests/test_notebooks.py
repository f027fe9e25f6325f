"""Execute the notebooks' code cells in order (no jupyter needed) and check their results.

Each notebook runs in a fresh namespace at its small default size (``JAXMOCAP_NB_SIZE`` unset
or ``small``); the checks are on the numbers the notebook prints, so a notebook that runs
but computes nonsense fails. Marked ``slow`` (about a minute each on two cores with a warm
compile cache): deselect with ``-m "not slow"``.
"""

from __future__ import annotations

import json
import math
import re
from pathlib import Path

import numpy as np
import pytest

NOTEBOOKS = Path(__file__).resolve().parents[1] / "notebooks"

pytest.importorskip("matplotlib")
pytest.importorskip("jaxmocap.sim")


def _run(name: str, monkeypatch) -> dict:
    monkeypatch.setenv("JAXMOCAP_NB_SIZE", "small")
    nb = json.loads((NOTEBOOKS / name).read_text())
    assert nb["nbformat"] == 4
    ns: dict = {"__name__": "__notebook__"}
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    try:
        for i, cell in enumerate(nb["cells"]):
            if cell["cell_type"] != "code":
                continue
            assert cell.get("outputs", []) == [], f"{name} cell {i} was saved with outputs"
            src = "".join(cell["source"])
            exec(compile(src, f"{name}[cell {i}]", "exec"), ns)
        ns["_n_figures"] = len(plt.get_fignums())
    finally:
        plt.close("all")
    return ns


def test_notebooks_are_plain_json_without_outputs():
    names = sorted(p.name for p in NOTEBOOKS.glob("*.ipynb"))
    assert names == [
        "01_quickstart.ipynb",
        "02_cohort.ipynb",
        "03_limb_lengths_uncertainty.ipynb",
        "04_stance_threshold.ipynb",
        "05_cohort_calibration.ipynb",
    ]
    for n in names:
        nb = json.loads((NOTEBOOKS / n).read_text())
        first = nb["cells"][0]
        assert first["cell_type"] == "markdown"
        text = "".join(first["source"])
        # the first cell says how long it takes and how to make it big
        assert "JAXMOCAP_NB_SIZE=full" in text and "minute" in text
        for c in nb["cells"]:
            if c["cell_type"] == "code":
                assert c["outputs"] == [] and c["execution_count"] is None
        # nbformat >= 4.5 requires a unique cell id per cell (1-64 of [A-Za-z0-9_-])
        assert (nb["nbformat"], nb["nbformat_minor"]) >= (4, 5)
        ids = [c.get("id") for c in nb["cells"]]
        assert all(isinstance(i, str) and re.fullmatch(r"[A-Za-z0-9_-]{1,64}", i) for i in ids)
        assert len(set(ids)) == len(ids)


@pytest.mark.slow
def test_quickstart(monkeypatch):
    ns = _run("01_quickstart.ipynb", monkeypatch)
    assert ns["LENGTH_M"] == 12.0
    # the anchored chain gets the walked distance within a few per cent on uncalibrated units
    assert abs(ns["dist_err_pct"]) < 5.0
    # the shape of the path (after the best rotation about the start); its direction depends
    # on the heading of uncalibrated magnetometers and is printed, not bounded here
    assert ns["final_err_rot_m"] < 0.05 * ns["true_net"]
    assert ns["rmse_rot_m"] < 0.05 * ns["true_net"]
    assert np.isfinite(ns["heading_err_deg"])
    assert ns["knee_flexion_rmse_deg"] < 10.0
    assert ns["hip_flexion_rmse_deg"] < 10.0
    assert ns["contact_agreement"] > 0.85
    assert ns["_n_figures"] >= 1


@pytest.mark.slow
def test_cohort(monkeypatch):
    ns = _run("02_cohort.ipynb", monkeypatch)
    rows = ns["rows"]
    assert len(rows) == 3
    assert ns["q_cohort"].shape[1] == 3 * 7
    for r in rows:
        assert math.isfinite(r["cadence_est"]) and math.isfinite(r["stride_est_m"])
    assert ns["cadence_mae"] < 5.0  # steps/min
    assert ns["stride_mae_pct"] < 10.0
    assert ns["_n_figures"] >= 1


@pytest.mark.slow
def test_limb_lengths_uncertainty(monkeypatch):
    """Notebook 03: the subject posterior on the pipeline's own outputs of one and two walks."""
    ns = _run("03_limb_lengths_uncertainty.ipynb", monkeypatch)
    assert max(ns["affine_misfit_mm"]) < 1e-3  # the chain is affine in the two scales
    # the two walks see thigh and shank in different proportions: that breaks the ridge
    (t1, s1), (t2, s2) = ns["sens"].values()
    assert min(t1, s1, t2, s2) > 0 and abs(t1 / s1 - t2 / s2) > 0.3 * max(t1 / s1, t2 / s2)
    for case, p in ns["posts"].items():
        assert np.isfinite(p.samples).all() and 0.2 < p.acceptance_fraction.mean() < 0.9, case
        assert ns["leg_sd_ratio"][case] < 1.0, case  # the walk adds to the prior
        assert abs(ns["leg_err_mm"][case]) < 3 * 1000 * p.leg_summary["std"], case
    # the prior's shared stature factor without a height couples the scales positively
    assert ns["corr"]["one walk, no height"] > ns["corr"]["one walk, height prior"]
    # a second walk adds information: the leg's posterior narrows
    legs = {k: p.leg_summary["std"] for k, p in ns["posts"].items()}
    assert legs["two walks, height prior"] < legs["one walk, height prior"]
    band = ns["band"]
    assert np.isfinite(band).all() and np.all(np.diff(band, axis=1) >= -1e-12)
    assert 0 < ns["band_width_end_mm"] < 1000
    assert ns["_n_figures"] >= 3


@pytest.mark.slow
def test_stance_threshold(monkeypatch):
    """Notebook 04: the stance threshold's effect on the zupt distance, and its posterior."""
    ns = _run("04_stance_threshold.ipynb", monkeypatch)
    assert np.isfinite(ns["hard_err_pct"]).all() and np.isfinite(ns["soft_err_pct"]).all()
    # a higher threshold fraction never classifies fewer samples as stance (on simulated
    # walks the stance barely moves at all: two well separated levels of the statistic)
    assert np.all(np.diff(ns["stance_frac"]) >= -0.01)
    assert np.all((0.3 < ns["stance_frac"]) & (ns["stance_frac"] < 0.8))
    # the default threshold's distance is within a few per cent of the route
    mid = int(np.argmin(np.abs(ns["thresholds"] - 0.5)))
    assert abs(ns["hard_err_pct"][mid]) < 5.0
    post = ns["post"]
    assert np.isfinite(post.samples).all() and 0.2 < post.acceptance_fraction.mean() < 0.9
    assert 0.0 < ns["post_sd_ratio"] <= 1.2 and ns["zupt_band_mm"] >= 0.0
    assert ns["_n_figures"] >= 1


@pytest.mark.slow
def test_cohort_calibration(monkeypatch):
    """Notebook 05: a simulated cohort calibrated in one compiled call, errors before/after."""
    ns = _run("05_cohort_calibration.ipynb", monkeypatch)
    n = ns["N_SUBJECTS"]
    assert n == 3 and np.asarray(ns["fits"].params).shape == (n, 3)
    for k in ("leg_err_before_mm", "leg_err_after_mm", "dist_err_before_pct", "dist_err_after_pct"):
        assert ns[k].shape == (n,) and np.isfinite(ns[k]).all(), k
    # the fitted legs stay anatomical (within 10 % of the truth) and the fit reports its sd
    assert np.all(np.abs(ns["leg_err_after_mm"]) < 0.1 * 1000 * ns["true_leg"])
    assert np.all(ns["fit_leg_sd"] > 0)
    assert ns["_n_figures"] >= 1
