"""Test configuration: float64 by default, rank promotion raises, persistent compile cache.

Tests that run in both precisions take the ``dtype`` fixture and compare with ``tol(dtype)``
(the float32 tier, with its own named, looser tolerances).
"""

from __future__ import annotations

import os
from pathlib import Path

import jax
import numpy as np
import pytest

from jaxmocap import Trial

jax.config.update("jax_enable_x64", True)
jax.config.update("jax_numpy_rank_promotion", "raise")
_cache = Path(os.environ.get("JAXMOCAP_TEST_CACHE", Path.home() / ".cache" / "jaxmocap-tests"))
_cache.mkdir(parents=True, exist_ok=True)
jax.config.update("jax_compilation_cache_dir", str(_cache / "jax"))
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
jax.config.update("jax_persistent_cache_min_entry_size_bytes", -1)

REPO = Path(__file__).resolve().parents[1]
SHARED_DATA = Path(os.environ.get("JAXMOCAP_SHARED_DATA", REPO.parent / "shared" / "data"))

# Named tolerances per precision: (rtol, atol) for values, and for finite-difference gradients.
TOLERANCES = {
    np.dtype("float64"): {"value": (1e-10, 1e-10), "grad": (1e-5, 1e-6)},
    np.dtype("float32"): {"value": (1e-4, 1e-5), "grad": (5e-2, 5e-3)},
}


@pytest.fixture(params=["float64", "float32"], ids=["f64", "f32"])
def dtype(request):
    return np.dtype(request.param)


def tol(dtype, kind: str = "value") -> dict[str, float]:
    rtol, atol = TOLERANCES[np.dtype(dtype)][kind]
    return {"rtol": rtol, "atol": atol}


def shared_data(*parts: str) -> Path:
    """Path under ``../shared/data``; skip the test (with the reason) where it is absent."""
    path = SHARED_DATA.joinpath(*parts)
    if not path.exists():
        pytest.skip(f"shared dataset not available: {path} (only in the development checkout)")
    return path


@pytest.fixture(autouse=True, scope="module")
def _release_compiled_code():
    """Drop the in-memory compiled executables after each test module.

    XLA:CPU maps every compiled kernel into the process (one VQF cohort scan takes ~800 memory
    mappings), and a test worker that keeps every executable of the suite reaches the kernel's
    ``vm.max_map_count`` (65530) and dies with a segmentation fault late in the run. Later
    modules that need the same functions load them from the persistent compilation cache.
    """
    yield
    jax.clear_caches()


def trial_excerpt(trial: Trial, seconds: float, *, keep_reference: bool = False) -> Trial:
    """The first ``seconds`` of a trial (sensors, masks, meta; references dropped unless
    ``keep_reference``: then its per-sample ones are cut alike). Shared by the reader, plot
    and warning tests."""
    t = np.asarray(trial.time_s)
    n = int(np.searchsorted(t, t[0] + seconds))
    sensors = {
        p: {
            k: None if getattr(s, k) is None else np.asarray(getattr(s, k))[:n]
            for k in ("acc", "gyr", "mag")
        }
        for p, s in trial.sensors.items()
    }
    mask = {p: np.asarray(m)[:n] for p, m in trial.mask.items()}
    reference = None
    if keep_reference:
        reference = {
            k: np.asarray(v)[:n]
            for k, v in trial.reference.items()
            if np.ndim(v) >= 1 and np.shape(v)[0] == t.size
        }
    return Trial.from_arrays(t[:n], sensors, mask=mask, reference=reference, meta=dict(trial.meta))
