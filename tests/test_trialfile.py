"""Trial files (jaxmocap-trial/1): round trips, errors naming file/column/row, gaps,
non-finite runs, units, resampling."""

from __future__ import annotations

import json
import warnings

import jax
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from jaxmocap._conventions import PLACEMENTS
from jaxmocap._trial import Trial
from jaxmocap.io import (
    TrialWarning,
    read_trial,
    read_trial_with_report,
    trial_columns,
    write_trial,
)

FORMATS = ["csv", "parquet", "csv.gz"]


def _unit_quats(rng, n):
    q = rng.normal(size=(n, 4))
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def make_trial(
    n=120,
    rate=100.0,
    placements=("pelvis", "foot_l", "foot_r"),
    with_mag=True,
    with_refs=True,
    masked=True,
    seed=0,
):
    rng = np.random.default_rng(seed)
    t = np.arange(n) / rate + 0.25
    sensors = {}
    for i, p in enumerate(placements):
        sensors[p] = {
            "acc": rng.normal(size=(n, 3)) + [0.0, 0.0, 9.81],
            "gyr": rng.normal(size=(n, 3)),
            "mag": rng.normal(size=(n, 3)) * 30.0 if (with_mag and i % 2 == 0) else None,
        }
    mask = {}
    if masked:
        m = np.ones(n, bool)
        m[3:7] = False
        mask[placements[-1]] = m
    refs = {}
    if with_refs:
        refs = {
            "pelvis_m": rng.normal(size=(n, 3)),
            "foot_l_q": _unit_quats(rng, n),
            "contact_l": (rng.random(n) > 0.5).astype(np.float64),
            "contact_r": (rng.random(n) > 0.5).astype(np.float64),
            "knee_l_flexion_deg": rng.normal(size=n) * 30.0,
        }
    meta = {
        "sampling_rate_hz": rate,
        "subject": {"id": "S01", "height_m": 1.75, "segment_lengths_m": {"thigh": 0.45}},
        "sensor_to_segment": {"pelvis": [1.0, 0.0, 0.0, 0.0]},
        "route": {"kind": "straight", "length_m": 10.0},
    }
    return Trial.from_arrays(t, sensors, mask=mask, reference=refs, meta=meta)


def assert_trials_equal(a: Trial, b: Trial):
    assert a.placements == b.placements
    np.testing.assert_array_equal(np.asarray(a.time_s), np.asarray(b.time_s))
    for p in a.placements:
        for k in ("acc", "gyr", "mag"):
            va, vb = getattr(a.sensors[p], k), getattr(b.sensors[p], k)
            assert (va is None) == (vb is None), (p, k)
            if va is not None:
                np.testing.assert_array_equal(np.asarray(va), np.asarray(vb))
        np.testing.assert_array_equal(np.asarray(a.mask[p]), np.asarray(b.mask[p]))
    assert set(a.reference) == set(b.reference)
    for k in a.reference:
        np.testing.assert_array_equal(np.asarray(a.reference[k]), np.asarray(b.reference[k]))
    assert a.meta == b.meta


def write_csv_text(path, header, rows):
    lines = [",".join(header)] + [",".join(str(v) for v in r) for r in rows]
    path.write_text("\n".join(lines) + "\n")
    return path


def basic_columns(placement="pelvis"):
    return ["time_s"] + [f"{placement}_{k}_{a}" for k in ("acc", "gyr") for a in "xyz"]


def basic_rows(n=20, rate=100.0):
    return [[i / rate, 0.1, 0.2, 9.8, 0.01, 0.02, 0.03] for i in range(n)]


# ------------------------------------------------------------------------------------------
# Round trips
# ------------------------------------------------------------------------------------------


@pytest.mark.parametrize("fmt", FORMATS)
@pytest.mark.parametrize("with_mag", [True, False])
@pytest.mark.parametrize("with_refs", [True, False])
def test_round_trip_exact(tmp_path, fmt, with_mag, with_refs):
    trial = make_trial(with_mag=with_mag, with_refs=with_refs)
    path = write_trial(trial, tmp_path / f"trial.{fmt}")
    assert (tmp_path / "trial.json").exists()
    back, report = read_trial_with_report(path)
    assert report.warnings == ()
    assert report.ok and report.n_rows == report.n_samples == trial.n_samples
    assert_trials_equal(trial, back)


@pytest.mark.parametrize("fmt", ["csv", "parquet"])
def test_round_trip_extreme_doubles(tmp_path, fmt):
    n = 6
    vals = np.array([np.pi, 1e-300, 5e-324, 1.7976931348623157e308, -0.0, 0.1])
    sens = {"pelvis": {"acc": np.stack([vals] * 3, 1), "gyr": np.stack([vals[::-1]] * 3, 1)}}
    trial = Trial.from_arrays(np.arange(n) * 0.01 + 1e-9, sens)
    back = read_trial(write_trial(trial, tmp_path / f"x.{fmt}"))
    assert_trials_equal(trial, back)


def test_sidecar_schema_and_format_key(tmp_path):
    trial = make_trial()
    write_trial(trial, tmp_path / "a.csv")
    side = json.loads((tmp_path / "a.json").read_text())
    assert side["format"] == "jaxmocap-trial/1"
    assert side["subject"]["id"] == "S01"
    assert side["sampling_rate_hz"] == 100.0


def test_parquet_embedded_sidecar_is_fallback(tmp_path):
    trial = make_trial()
    write_trial(trial, tmp_path / "a.parquet")
    (tmp_path / "a.json").unlink()
    back = read_trial(tmp_path / "a.parquet")
    assert back.meta == trial.meta


def test_no_sidecar_csv(tmp_path):
    path = write_csv_text(tmp_path / "s.csv", basic_columns(), basic_rows())
    trial = read_trial(path)
    assert trial.meta == {"format": "jaxmocap-trial/1"}
    assert trial.placements == ("pelvis",)
    assert trial.sensors["pelvis"].mag is None
    np.testing.assert_allclose(trial.sampling_rate_hz, 100.0)


def test_columns_written_in_schema_order():
    trial = make_trial(placements=("foot_r", "pelvis"), with_refs=False, masked=False)
    cols = trial_columns(trial)
    assert cols[0] == "time_s"
    assert cols[1:4] == ["foot_r_acc_x", "foot_r_acc_y", "foot_r_acc_z"]
    assert "pelvis_valid" not in cols


def test_read_keeps_file_order_of_placements(tmp_path):
    header = ["time_s"] + [
        f"{p}_{k}_{a}" for p in ("foot_r", "pelvis") for k in ("gyr", "acc") for a in "xyz"
    ]
    rows = [[i / 100] + [0.0] * 12 for i in range(5)]
    trial = read_trial(write_csv_text(tmp_path / "o.csv", header, rows))
    assert trial.placements == ("foot_r", "pelvis")


def test_float32_trial_reads_back_same_values(tmp_path):
    trial = make_trial(with_refs=False)
    t32 = jax.tree_util.tree_map(
        lambda x: x.astype(np.float32) if x.dtype == np.float64 else x, trial
    )
    back = read_trial(write_trial(t32, tmp_path / "f.parquet"))
    np.testing.assert_array_equal(
        np.asarray(back.sensors["pelvis"].acc), np.asarray(t32.sensors["pelvis"].acc, np.float64)
    )


def test_trial_usable_under_jit_and_vmap(tmp_path):
    trial = read_trial(write_trial(make_trial(), tmp_path / "j.parquet"))

    @jax.jit
    def mean_acc(tr):
        w = tr.mask["foot_r"][:, None].astype(tr.sensors["foot_r"].acc.dtype)
        return (tr.sensors["foot_r"].acc * w).sum(0) / w.sum()

    out = mean_acc(trial)
    m = np.asarray(trial.mask["foot_r"])
    np.testing.assert_allclose(out, np.asarray(trial.sensors["foot_r"].acc)[m].mean(0))
    stacked = jax.tree_util.tree_map(lambda x: np.stack([x, x]), trial)
    np.testing.assert_allclose(jax.vmap(mean_acc)(stacked)[1], out)


# ------------------------------------------------------------------------------------------
# Hypothesis: random valid trials round-trip
# ------------------------------------------------------------------------------------------

_floats = st.floats(allow_nan=False, allow_infinity=False, width=64)


@st.composite
def random_trials(draw):
    n = draw(st.integers(2, 12))
    placements = draw(st.lists(st.sampled_from(PLACEMENTS), min_size=1, max_size=3, unique=True))
    dts = draw(st.lists(st.floats(1e-3, 1.0), min_size=n - 1, max_size=n - 1))
    t0 = draw(st.floats(-100.0, 100.0))
    t = np.concatenate([[t0], t0 + np.cumsum(dts)])
    if not (np.diff(t) > 0).all():
        t = t0 + np.arange(n) * 0.01
    arr = lambda shape: np.array(
        draw(st.lists(_floats, min_size=int(np.prod(shape)), max_size=int(np.prod(shape))))
    ).reshape(shape)
    sensors, masks = {}, {}
    for p in placements:
        sensors[p] = {
            "acc": arr((n, 3)),
            "gyr": arr((n, 3)),
            "mag": arr((n, 3)) if draw(st.booleans()) else None,
        }
        masks[p] = np.array(draw(st.lists(st.booleans(), min_size=n, max_size=n)))
    refs = {}
    if draw(st.booleans()):
        refs["pelvis_m"] = arr((n, 3))
    if draw(st.booleans()):
        refs["contact_l"] = np.array(
            draw(st.lists(st.sampled_from([0.0, 1.0]), min_size=n, max_size=n))
        )
    meta = {"subject": {"id": draw(st.text(max_size=5))}}
    return Trial.from_arrays(t, sensors, mask=masks, reference=refs, meta=meta)


@settings(
    max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(trial=random_trials(), fmt=st.sampled_from(["csv", "parquet"]))
def test_hypothesis_round_trip(tmp_path, trial, fmt):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", TrialWarning)  # random data triggers unit/gap notes
        back = read_trial(write_trial(trial, tmp_path / f"h.{fmt}"))
    assert_trials_equal(trial, back)
