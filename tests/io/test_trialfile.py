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
from scipy.spatial.transform import Rotation, Slerp

from jaxmocap import Trial
from jaxmocap.conventions import PLACEMENTS
from jaxmocap.io import (
    TrialFormatError,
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
    # the sidecar gives the thigh only: the reader says which lengths it completed (the
    # sidecar itself is kept as written), and nothing else
    kinds = [w.kind for w in report.warnings]
    assert kinds == ["segment_lengths"], report.warnings
    assert "filled from anthropometric ratios" in report.warnings[0].message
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


# ------------------------------------------------------------------------------------------
# Errors name file, column and row
# ------------------------------------------------------------------------------------------


def _raises(path, *needles, **kw):
    with pytest.raises(TrialFormatError) as info:
        read_trial(path, **kw)
    msg = str(info.value)
    assert str(path) in msg, msg
    for n in needles:
        assert n in msg, (n, msg)
    return msg


def test_error_missing_time_suggests(tmp_path):
    cols = basic_columns()
    cols[0] = "time"
    p = write_csv_text(tmp_path / "e.csv", cols, basic_rows())
    _raises(p, "'time_s'", "did you mean 'time'")


@pytest.mark.parametrize(
    "bad,suggest",
    [("pelvis_acc_X", "pelvis_acc_x"), ("pelvs_gyr_y", "pelvis_gyr_y"), ("pelvis_acx_z", None)],
)
def test_error_misspelt_column_suggests_closest(tmp_path, bad, suggest):
    cols = basic_columns()
    idx = {"pelvis_acc_X": 1, "pelvs_gyr_y": 5, "pelvis_acx_z": 3}[bad]
    cols[idx] = bad
    p = write_csv_text(tmp_path / "e.csv", cols, basic_rows())
    msg = _raises(p, repr(bad))
    if suggest:
        assert f"did you mean {suggest!r}" in msg


def test_error_unknown_placement_and_strict_false(tmp_path):
    cols = basic_columns("wrist")
    p = write_csv_text(tmp_path / "e.csv", cols, basic_rows())
    _raises(p, "'wrist_acc_x'", "unknown placement 'wrist'", "strict=False")
    trial = read_trial(p, strict=False)
    assert trial.placements == ("wrist",)


def test_unknown_column_ignored_only_when_not_strict(tmp_path):
    cols = basic_columns() + ["battery_v"]
    rows = [r + [3.7] for r in basic_rows()]
    p = write_csv_text(tmp_path / "e.csv", cols, rows)
    _raises(p, "'battery_v'")
    trial, rep = read_trial_with_report(p, strict=False)
    (w,) = rep.of_kind("ignored_column")
    assert w.column == "battery_v"
    assert trial.placements == ("pelvis",)


def test_error_partial_placement(tmp_path):
    cols = basic_columns()[:-1]  # no pelvis_gyr_z
    rows = [r[:-1] for r in basic_rows()]
    p = write_csv_text(tmp_path / "e.csv", cols, rows)
    _raises(p, "'pelvis'", "pelvis_gyr_z")


def test_error_partial_mag(tmp_path):
    cols = basic_columns() + ["pelvis_mag_x", "pelvis_mag_y"]
    rows = [r + [20.0, 30.0] for r in basic_rows()]
    p = write_csv_text(tmp_path / "e.csv", cols, rows)
    _raises(p, "pelvis_mag_z")


@pytest.mark.parametrize("kind", ["q", "m"])
def test_error_partial_reference_group(tmp_path, kind):
    extra = (
        ["ref_foot_l_qw", "ref_foot_l_qx", "ref_foot_l_qy"]
        if kind == "q"
        else ["ref_pelvis_x_m", "ref_pelvis_z_m"]
    )
    cols = basic_columns() + extra
    rows = [r + [0.5] * len(extra) for r in basic_rows()]
    p = write_csv_text(tmp_path / "e.csv", cols, rows)
    _raises(p, "ref_foot_l_qz" if kind == "q" else "ref_pelvis_y_m")


def test_error_duplicated_column(tmp_path):
    cols = basic_columns() + ["pelvis_acc_x"]
    rows = [r + [1.0] for r in basic_rows()]
    p = write_csv_text(tmp_path / "e.csv", cols, rows)
    _raises(p, "'pelvis_acc_x'", "twice")


@pytest.mark.parametrize("fmt", ["csv", "parquet"])
def test_error_non_numeric_cell(tmp_path, fmt):
    rows = basic_rows()
    rows[7][4] = "0.0l"
    p = write_csv_text(tmp_path / "e.csv", basic_columns(), rows)
    if fmt == "parquet":
        import pyarrow as pa
        import pyarrow.parquet as pq

        cols = basic_columns()
        table = pa.table({c: [str(r[i]) for r in rows] for i, c in enumerate(cols)})
        p = tmp_path / "e.parquet"
        pq.write_table(table, p)
    msg = _raises(p, "'pelvis_gyr_x'", "row 7", "'0.0l'")
    if fmt == "csv":
        assert "line 9" in msg


def test_error_ragged_row(tmp_path):
    p = write_csv_text(tmp_path / "e.csv", basic_columns(), basic_rows())
    lines = p.read_text().splitlines()
    lines[5] = lines[5].rsplit(",", 1)[0]
    p.write_text("\n".join(lines) + "\n")
    _raises(p, "row 4", "line 6", "6 fields")


@pytest.mark.parametrize("case", ["duplicated", "decreasing", "nan"])
def test_error_bad_time(tmp_path, case):
    rows = basic_rows()
    if case == "duplicated":
        rows[10][0] = rows[9][0]
        needles = ("'time_s'", "row 9->10", "duplicated")
    elif case == "decreasing":
        rows[10][0] = rows[8][0]
        needles = ("'time_s'", "row 9->10", "decreasing")
    else:
        rows[4][0] = "nan"
        needles = ("'time_s'", "row 4")
    p = write_csv_text(tmp_path / "e.csv", basic_columns(), rows)
    _raises(p, *needles)


def test_error_bad_sidecar(tmp_path):
    p = write_csv_text(tmp_path / "e.csv", basic_columns(), basic_rows())
    (tmp_path / "e.json").write_text('{"format": "jaxmocap-trial/1",}')
    with pytest.raises(TrialFormatError, match=r"e\.json.*line 1"):
        read_trial(p)
    (tmp_path / "e.json").write_text('{"format": "other/2"}')
    with pytest.raises(TrialFormatError, match=r"e\.json.*'format'"):
        read_trial(p)


def test_error_bad_valid_column(tmp_path):
    cols = basic_columns() + ["pelvis_valid"]
    rows = [r + [1] for r in basic_rows()]
    rows[3][-1] = 2
    p = write_csv_text(tmp_path / "e.csv", cols, rows)
    _raises(p, "'pelvis_valid'", "row 3")


def test_error_empty_and_missing(tmp_path):
    p = write_csv_text(tmp_path / "e.csv", basic_columns(), [])
    _raises(p, "no data rows")
    with pytest.raises(FileNotFoundError):
        read_trial(tmp_path / "nope.csv")
    with pytest.raises(ValueError, match="suffix"):
        read_trial(p.rename(tmp_path / "e.txt"))


def test_writer_rejects_unrepresentable(tmp_path):
    t = np.arange(4) * 0.01
    s = {"pelvis": {"acc": np.zeros((4, 3)), "gyr": np.zeros((4, 3))}}
    with pytest.raises(ValueError, match="'pos'"):
        write_trial(
            Trial.from_arrays(t, s, reference={"pos": np.zeros((4, 3))}), tmp_path / "w.csv"
        )
    with pytest.raises(ValueError, match="'foot_x_m'"):
        write_trial(
            Trial.from_arrays(t, s, reference={"foot_x_m": np.zeros(4)}), tmp_path / "w.csv"
        )
    with pytest.raises(ValueError, match="rows 1->2"):
        write_trial(Trial.from_arrays(np.array([0, 1, 1, 2.0]), s), tmp_path / "w.csv")


# ------------------------------------------------------------------------------------------
# Data problems: reported, masked, never NaN, never dropped
# ------------------------------------------------------------------------------------------


def test_nonfinite_runs_masked_interpolated_reported(tmp_path):
    rows = basic_rows(30)
    for r in range(5, 9):
        rows[r][2] = ""  # pelvis_acc_y empty
    rows[20][6] = "inf"  # pelvis_gyr_z
    rows[0][1] = "nan"  # first row: held from the next finite sample
    for r in rows:
        r[2] = r[2] if r[2] == "" else 0.2 + r[0]
    p = write_csv_text(tmp_path / "n.csv", basic_columns(), rows)
    with pytest.warns(TrialWarning, match="pelvis_acc_y"):
        trial = read_trial(p)
    _, rep = read_trial_with_report(p)
    runs = {(w.column, w.rows) for w in rep.of_kind("nonfinite")}
    assert runs == {("pelvis_acc_y", (5, 8)), ("pelvis_gyr_z", (20, 20)), ("pelvis_acc_x", (0, 0))}
    acc = np.asarray(trial.sensors["pelvis"].acc)
    assert np.isfinite(acc).all() and np.isfinite(np.asarray(trial.sensors["pelvis"].gyr)).all()
    np.testing.assert_allclose(acc[5:9, 1], 0.2 + np.arange(5, 9) / 100.0, rtol=1e-12)
    assert acc[0, 0] == 0.1
    mask = np.asarray(trial.mask["pelvis"])
    expect = np.ones(30, bool)
    expect[[0, 5, 6, 7, 8, 20]] = False
    np.testing.assert_array_equal(mask, expect)
    assert trial.n_samples == 30  # nothing dropped


def test_nonfinite_mag_interpolated_mask_kept_and_all_nan_mag_dropped(tmp_path):
    cols = basic_columns("pelvis") + ["pelvis_mag_x", "pelvis_mag_y", "pelvis_mag_z"]
    cols += basic_columns("foot_l")[1:] + ["foot_l_mag_x", "foot_l_mag_y", "foot_l_mag_z"]
    rows = []
    for i in range(20):
        mag = [20.0 + i, 5.0, -40.0] if i % 4 == 0 else ["", "", ""]
        rows.append(basic_rows(20)[i] + mag + basic_rows(20)[i][1:] + ["", "", ""])
    p = write_csv_text(tmp_path / "m.csv", cols, rows)
    trial, rep = read_trial_with_report(p)
    np.testing.assert_allclose(
        np.asarray(trial.sensors["pelvis"].mag)[:17, 0], 20.0 + np.arange(17)
    )
    assert np.asarray(trial.mask["pelvis"]).all()
    assert trial.sensors["foot_l"].mag is None
    assert any(w.column == "foot_l_mag_*" for w in rep.of_kind("nonfinite"))


def test_reference_nan_kept_and_reported(tmp_path):
    cols = basic_columns() + ["ref_contact_l"]
    rows = [r + [1] for r in basic_rows()]
    rows[4][-1] = ""
    p = write_csv_text(tmp_path / "r.csv", cols, rows)
    trial, rep = read_trial_with_report(p)
    c = np.asarray(trial.reference["contact_l"])
    assert np.isnan(c[4]) and np.isfinite(np.delete(c, 4)).all()
    (w,) = rep.of_kind("nonfinite")
    assert w.column == "ref_contact_l" and w.rows == (4, 4)


def _gap_file(tmp_path, n=40, gap_at=20, missing=5):
    t = np.arange(n + missing) / 100.0
    keep = np.ones(n + missing, bool)
    keep[gap_at : gap_at + missing] = False
    t = t[keep]
    rows = [[ti, 0.1 + ti, 0.0, 9.8, 0.0, 0.0, 1.0] for ti in t]
    return write_csv_text(tmp_path / "g.csv", basic_columns(), rows), t


def test_gap_reported_raise_and_fill(tmp_path):
    p, t = _gap_file(tmp_path)
    trial, rep = read_trial_with_report(p)
    (g,) = rep.of_kind("gap")
    assert g.rows == (19, 20) and g.column == "time_s" and "5 missing" in g.message
    assert trial.n_samples == t.size
    with pytest.raises(TrialFormatError, match=r"rows 19-20"):
        read_trial(p, on_gap="raise")
    filled, rep = read_trial_with_report(p, on_gap="fill")
    assert filled.n_samples == t.size + 5
    np.testing.assert_allclose(np.diff(np.asarray(filled.time_s)), 0.01, rtol=1e-9)
    m = np.asarray(filled.mask["pelvis"])
    assert (~m).sum() == 5 and not m[20:25].any()
    acc = np.asarray(filled.sensors["pelvis"].acc)
    np.testing.assert_allclose(acc[:, 0], 0.1 + np.asarray(filled.time_s), rtol=1e-12)
    assert rep.of_kind("filled")


def test_non_uniform_sampling_reported(tmp_path):
    t = np.arange(50) / 100.0
    t[10] += 0.003  # 30 % jitter at one sample
    rows = [[ti, 0.1, 0.2, 9.8, 0.0, 0.0, 0.0] for ti in t]
    p = write_csv_text(tmp_path / "j.csv", basic_columns(), rows)
    _, rep = read_trial_with_report(p)
    (w,) = rep.of_kind("non_uniform")
    assert w.rows == (9, 11) and "2 sample intervals" in w.message
    assert not rep.of_kind("gap")


def test_sidecar_rate_mismatch_reported(tmp_path):
    p = write_csv_text(tmp_path / "s.csv", basic_columns(), basic_rows())
    (tmp_path / "s.json").write_text('{"sampling_rate_hz": 200}')
    _, rep = read_trial_with_report(p)
    assert rep.of_kind("sampling_rate")


# ------------------------------------------------------------------------------------------
# Units: detected on synthetic data, converted on request
# ------------------------------------------------------------------------------------------


def _walk_like(n=400, rate=100.0, seed=1):
    """Rough walking-like signals in SI units: |acc| near g, |gyr| up to ~6 rad/s, |mag| ~48 uT."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) / rate
    acc = np.stack([2 * np.sin(2 * np.pi * t), np.cos(3 * t), 9.81 + 3 * np.sin(2 * np.pi * t)], 1)
    gyr = np.stack([6 * np.sin(2 * np.pi * t), 0.5 * np.cos(t), 0.3 * np.sin(5 * t)], 1)
    mag = np.stack([20 + 0 * t, 5 + 0 * t, -43 + 0 * t], 1) + rng.normal(size=(n, 3))
    return t, acc, gyr, mag


def _units_file(tmp_path, acc_f=1.0, gyr_f=1.0, mag_f=1.0, time_f=1.0):
    t, acc, gyr, mag = _walk_like()
    tr = Trial.from_arrays(
        t * time_f, {"shank_l": {"acc": acc * acc_f, "gyr": gyr * gyr_f, "mag": mag * mag_f}}
    )
    return write_trial(tr, tmp_path / "u.parquet"), (t, acc, gyr, mag)


def test_units_clean_data_no_warning(tmp_path):
    p, _ = _units_file(tmp_path)
    _, rep = read_trial_with_report(p)
    assert rep.warnings == ()


@pytest.mark.parametrize(
    "kind,factor,unit",
    [
        ("gyr", 180 / np.pi, "deg/s"),
        ("acc", 1 / 9.80665, "g"),
        ("mag", 0.01, "gauss"),
        ("mag", 1000.0, "nT"),
        ("time", 1000.0, "ms"),
    ],
)
def test_units_detected_and_fixed(tmp_path, kind, factor, unit):
    p, (t, acc, gyr, mag) = _units_file(tmp_path, **{f"{kind}_f": factor})
    _, rep = read_trial_with_report(p)
    (w,) = rep.of_kind("units")
    assert w.fix == f"units={{{kind!r}: {unit!r}}}", w
    assert w.file == str(p) and (kind in w.column or kind == "time")
    with pytest.warns(TrialWarning, match=unit):
        read_trial(p)
    fixed, rep = read_trial_with_report(p, units={kind: unit})
    assert not rep.of_kind("units")
    got = {
        "acc": fixed.sensors["shank_l"].acc,
        "gyr": fixed.sensors["shank_l"].gyr,
        "mag": fixed.sensors["shank_l"].mag,
        "time": fixed.time_s,
    }[kind]
    want = {"acc": acc, "gyr": gyr, "mag": mag, "time": t}[kind]
    np.testing.assert_allclose(np.asarray(got), want, rtol=1e-12, atol=1e-12)


def test_units_per_placement_and_bad_names(tmp_path):
    p, (_, _, gyr, _) = _units_file(tmp_path, gyr_f=180 / np.pi)
    fixed = read_trial(p, units={"shank_l_gyr": "deg/s"})
    np.testing.assert_allclose(np.asarray(fixed.sensors["shank_l"].gyr), gyr, rtol=1e-12)
    with pytest.raises(ValueError, match="furlong"):
        read_trial(p, units={"gyr": "furlong/s"})
    with pytest.raises(ValueError, match="'gyro'"):
        read_trial(p, units={"gyro": "deg/s"})


def test_gyro_spike_is_not_a_unit_problem(tmp_path):
    t, acc, gyr, mag = _walk_like()
    gyr = gyr.copy()
    gyr[100] = [80.0, 0.0, 0.0]  # one glitch sample, not sustained
    tr = Trial.from_arrays(t, {"shank_l": {"acc": acc, "gyr": gyr}})
    _, rep = read_trial_with_report(write_trial(tr, tmp_path / "s.csv"))
    assert not rep.of_kind("units")


# ------------------------------------------------------------------------------------------
# Resampling against analytic signals and SciPy's Slerp
# ------------------------------------------------------------------------------------------


def test_resample_linear_signals_exact_and_quaternions_match_scipy(tmp_path):
    rng = np.random.default_rng(3)
    n = 60
    t = np.cumsum(rng.uniform(0.006, 0.014, n))  # jittery ~100 Hz clock
    lin = np.stack([1.0 + 2.0 * t, -3.0 * t, 0.5 + 0 * t], 1)
    key_rots = Rotation.from_rotvec(np.cumsum(rng.normal(scale=0.3, size=(n, 3)), 0))
    q_wxyz = key_rots.as_quat(scalar_first=True)
    q_wxyz[::3] *= -1  # sign flips must not matter
    contact = (np.sin(7 * t) > 0).astype(float)
    tr = Trial.from_arrays(
        t,
        {"foot_r": {"acc": lin, "gyr": 2 * lin, "mag": -lin}},
        reference={"foot_r_q": q_wxyz, "contact_r": contact, "pelvis_m": lin},
    )
    p = write_trial(tr, tmp_path / "r.parquet")
    with pytest.warns(TrialWarning):  # the jittery clock is reported
        read_trial(p)
    out, rep = read_trial_with_report(p, resample_hz=50.0)
    assert rep.of_kind("resampled")
    tn = np.asarray(out.time_s)
    np.testing.assert_allclose(np.diff(tn), 0.02, rtol=1e-9)
    assert tn[0] == t[0] and tn[-1] <= t[-1]
    want = np.stack([1.0 + 2.0 * tn, -3.0 * tn, 0.5 + 0 * tn], 1)
    np.testing.assert_allclose(np.asarray(out.sensors["foot_r"].acc), want, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(np.asarray(out.reference["pelvis_m"]), want, atol=1e-12)
    ref = Slerp(t, key_rots)(tn).as_quat(scalar_first=True)
    got = np.asarray(out.reference["foot_r_q"])
    dots = np.abs(np.sum(ref * got, 1))
    np.testing.assert_allclose(dots, 1.0, atol=1e-12)
    # contacts: nearest original sample, still 0/1
    c = np.asarray(out.reference["contact_r"])
    nearest = contact[np.abs(t[None, :] - tn[:, None]).argmin(1)]
    np.testing.assert_array_equal(c, nearest)
    assert out.meta["sampling_rate_hz"] == 50.0
    assert np.asarray(out.mask["foot_r"]).all()


def test_resample_masks_gaps_and_invalid_neighbours(tmp_path):
    p, t = _gap_file(tmp_path)
    out, rep = read_trial_with_report(p, resample_hz=200.0)
    tn = np.asarray(out.time_s)
    m = np.asarray(out.mask["pelvis"])
    in_gap = (tn > t[19] + 1e-12) & (tn < t[20] - 1e-12)
    np.testing.assert_array_equal(m, ~in_gap)
    np.testing.assert_allclose(np.asarray(out.sensors["pelvis"].acc)[:, 0], 0.1 + tn, rtol=1e-12)
    # an invalid original sample invalidates the grid points next to it
    with pytest.warns(TrialWarning, match="gap"):
        tr = read_trial(p)
    mask = np.ones(tr.n_samples, bool)
    mask[5] = False
    tr2 = Trial.from_arrays(tr.time_s, tr.sensors, mask={"pelvis": mask})
    out2, _ = read_trial_with_report(write_trial(tr2, tmp_path / "m.parquet"), resample_hz=200.0)
    tn2 = np.asarray(out2.time_s)
    m2 = np.asarray(out2.mask["pelvis"])
    near = (tn2 > t[4] + 1e-12) & (tn2 < t[6] - 1e-12)
    assert not m2[near].any()
    assert m2[~near & ~in_gap].all()


def test_resample_rejects_bad_rate(tmp_path):
    p = write_csv_text(tmp_path / "s.csv", basic_columns(), basic_rows())
    with pytest.raises(ValueError, match="resample_hz"):
        read_trial(p, resample_hz=0)


def test_crlf_quoted_header_and_int_time(tmp_path):
    import pyarrow as pa
    import pyarrow.parquet as pq

    cols = basic_columns()
    body = "\r\n".join(",".join(str(v) for v in r) for r in basic_rows(10))
    p = tmp_path / "w.csv"
    p.write_bytes(('"' + '","'.join(cols) + '"\r\n' + body + "\r\n").encode())
    trial = read_trial(p)
    assert trial.n_samples == 10 and trial.placements == ("pelvis",)
    table = pa.table({c: ([i for i in range(10)] if c == "time_s" else [5.66] * 10) for c in cols})
    pq.write_table(table, tmp_path / "i.parquet")
    with pytest.warns(TrialWarning, match="ms"):  # 1-second period: probably milliseconds
        tr = read_trial(tmp_path / "i.parquet")
    np.testing.assert_array_equal(np.asarray(tr.time_s), np.arange(10.0))
    tr = read_trial(tmp_path / "i.parquet", units={"time": "ms"})
    np.testing.assert_allclose(np.asarray(tr.time_s), np.arange(10) / 1000.0)


def test_resample_at_own_rate_is_identity(tmp_path):
    trial = make_trial(n=80, masked=False)
    p = write_trial(trial, tmp_path / "u.parquet")
    out = read_trial(p, resample_hz=100.0)
    assert out.n_samples == trial.n_samples
    for k in ("acc", "gyr", "mag"):
        a, b = trial.sensors["pelvis"], out.sensors["pelvis"]
        np.testing.assert_allclose(np.asarray(getattr(b, k)), np.asarray(getattr(a, k)), atol=1e-9)
    np.testing.assert_array_equal(
        np.asarray(out.reference["contact_l"]), np.asarray(trial.reference["contact_l"])
    )
    np.testing.assert_allclose(
        np.abs(
            np.sum(
                np.asarray(out.reference["foot_l_q"]) * np.asarray(trial.reference["foot_l_q"]), 1
            )
        ),
        1.0,
        atol=1e-12,
    )


def test_read_trial_warning_lists_every_issue(tmp_path):
    rows = basic_rows(40)
    rows[3][1] = ""
    del rows[20:25]
    p = write_csv_text(tmp_path / "w.csv", basic_columns(), rows)
    with pytest.warns(TrialWarning) as rec:
        read_trial(p)
    assert len(rec) == 1
    text = str(rec[0].message)
    assert "'pelvis_acc_x', row 3" in text and "gap" in text and "rows 19-20" in text


@settings(max_examples=30, deadline=None)
@given(
    dts=st.lists(st.floats(0.005, 0.02), min_size=3, max_size=40),
    slope=st.floats(-50, 50),
    offset=st.floats(-100, 100),
    rate=st.floats(20.0, 300.0),
)
def test_hypothesis_resampling_reproduces_linear_signals(dts, slope, offset, rate):
    import tempfile
    from pathlib import Path

    t = np.concatenate([[0.0], np.cumsum(dts)])
    x = offset + slope * t
    tr = Trial.from_arrays(
        t, {"pelvis": {"acc": np.stack([x, -x, 2 * x], 1), "gyr": np.zeros((t.size, 3))}}
    )
    with tempfile.TemporaryDirectory() as d:
        out, _ = read_trial_with_report(
            write_trial(tr, Path(d) / "h.parquet"), resample_hz=rate, strict=True
        )
    tn = np.asarray(out.time_s)
    assert (
        tn[0] == t[0]
        and tn[-1] <= t[-1] + 1e-12
        and tn.size == int(np.floor(t[-1] * rate + 1e-9)) + 1
    )
    np.testing.assert_allclose(
        np.asarray(out.sensors["pelvis"].acc)[:, 0], offset + slope * tn, rtol=1e-9, atol=1e-9
    )


def test_error_parquet_column_of_wrong_type(tmp_path):
    import pyarrow as pa
    import pyarrow.parquet as pq

    cols = basic_columns()
    data = {c: pa.array([0.5] * 5) for c in cols}
    data["time_s"] = pa.array(np.arange(5).astype("datetime64[s]"))
    pq.write_table(pa.table(data), tmp_path / "ts.parquet")
    _raises(tmp_path / "ts.parquet", "'time_s'", "timestamp")


def test_error_misspelt_reference_prefix_suggests(tmp_path):
    cols = basic_columns() + ["red_contact_l"]
    rows = [r + [1] for r in basic_rows()]
    p = write_csv_text(tmp_path / "e.csv", cols, rows)
    _raises(p, "'red_contact_l'", "did you mean 'ref_contact_l'")


@pytest.mark.parametrize(
    "side,key",
    [
        ({"sampling_rate_hz": -5}, "sampling_rate_hz"),
        ({"subject": {"height_m": "tall"}}, "subject.height_m"),
        ({"subject": {"segment_lengths_m": {"thigh": 45}}}, "subject.segment_lengths_m.thigh"),
        ({"sensor_to_segment": {"pelvis": [1, 0, 0]}}, "sensor_to_segment.pelvis"),
        ({"sensor_to_segment": {"pelvis": [2, 0, 0, 0]}}, "sensor_to_segment.pelvis"),
        ({"route": {"kind": 3}}, "route.kind"),
        ({"route": {"length_m": -1}}, "route.length_m"),
    ],
)
def test_error_sidecar_values_name_the_key(tmp_path, side, key):
    p = write_csv_text(tmp_path / "s.csv", basic_columns(), basic_rows())
    (tmp_path / "s.json").write_text(json.dumps(side))
    with pytest.raises(TrialFormatError, match=rf"s\.json: key '{key}'"):
        read_trial(p)


def test_sidecar_unknown_keys_pass_through(tmp_path):
    p = write_csv_text(tmp_path / "s.csv", basic_columns(), basic_rows())
    (tmp_path / "s.json").write_text(json.dumps({"device": {"model": "X"}, "axes": "ENU"}))
    assert read_trial(p).meta["device"] == {"model": "X"}


def test_write_is_atomic_and_validates_meta(tmp_path):
    trial = make_trial()
    write_trial(trial, tmp_path / "a.csv")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.csv", "a.json"]
    bad = trial.with_meta(subject={"height_m": 175})
    with pytest.raises(TrialFormatError, match="subject.height_m"):
        write_trial(bad, tmp_path / "b.csv")
    assert not (tmp_path / "b.csv").exists()
    before = (tmp_path / "a.csv").read_bytes()
    with pytest.raises(ValueError):
        write_trial(Trial.from_arrays(np.array([0.0, 0.0]), {}), tmp_path / "a.csv")
    assert (tmp_path / "a.csv").read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.csv", "a.json"]


def test_report_as_dicts_is_json_ready(tmp_path):
    rows = basic_rows(30)
    rows[3][1] = ""
    p = write_csv_text(tmp_path / "r.csv", basic_columns(), rows)
    _, rep = read_trial_with_report(p)
    d = json.loads(json.dumps(rep.as_dicts()))
    assert d[0]["column"] == "pelvis_acc_x" and d[0]["rows"] == [3, 3]


def test_precision_issue_when_x64_off():
    from jaxmocap.io._trialfile import _precision_issue

    t = np.arange(180_000) / 100.0  # 30 min at 100 Hz
    w = _precision_issue("f.csv", t, 0.01, x64=False)
    assert (
        w is not None and w.kind == "precision" and w.column == "time_s" and "float32" in w.message
    )
    assert _precision_issue("f.csv", t, 0.01, x64=True) is None
    assert _precision_issue("f.csv", t[:1000], 0.01, x64=False) is None  # 10 s: fine in float32


@settings(max_examples=25, deadline=None)
@given(
    row=st.integers(0, 14),
    col=st.integers(0, 6),
    junk=st.sampled_from(["abc", "1.2.3", "--1", "0x", "1e", "one"]),
)
def test_hypothesis_any_non_numeric_cell_is_located(row, col, junk):
    import tempfile
    from pathlib import Path

    rows = basic_rows(15)
    rows[row][col] = junk
    with tempfile.TemporaryDirectory() as d:
        p = write_csv_text(Path(d) / "c.csv", basic_columns(), rows)
        with pytest.raises(TrialFormatError) as info:
            read_trial(p)
    msg = str(info.value)
    assert f"column {basic_columns()[col]!r}, row {row} (line {row + 2})" in msg, msg
    assert repr(junk) in msg


@pytest.mark.parametrize("sep,label", [(";", "semicolon"), ("\t", "tab")])
def test_error_wrong_delimiter(tmp_path, sep, label):
    p = tmp_path / "d.csv"
    lines = [sep.join(basic_columns())] + [sep.join(map(str, r)) for r in basic_rows(3)]
    p.write_text("\n".join(lines) + "\n")
    _raises(p, "line 1", f"{label}-separated")


def test_utf8_bom_header(tmp_path):
    p = tmp_path / "b.csv"
    lines = [",".join(basic_columns())] + [",".join(map(str, r)) for r in basic_rows(3)]
    p.write_text("\n".join(lines) + "\n", encoding="utf-8-sig")
    assert read_trial(p).placements == ("pelvis",)
