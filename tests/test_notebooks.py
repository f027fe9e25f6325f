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
    ns = _run("03_limb_lengths_uncertainty.ipynb", monkeypatch)
    prior_err = np.abs(ns["prior_err_mm"])
    fit_err = np.abs(ns["fit_err_mm"])
    assert prior_err.max() > 20.0  # this subject's legs are off the stature ratios
    assert fit_err.max() < 6.0 and fit_err.mean() < 0.3 * prior_err.mean()
    assert np.all(np.abs(ns["z"]) < 3.0)  # the posterior covers the truth
    assert 0.15 < ns["post"].acceptance_fraction.mean() < 0.7
    assert abs(ns["dist_err_fit_pct"]) < abs(ns["dist_err_prior_pct"])
    assert 0 < ns["dist_sd_pct"] < 1.0
    assert ns["_n_figures"] >= 2
