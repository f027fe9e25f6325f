"""Dataset readers on the real files: units, axes, counts and rates as each SOURCE.md states
them, references, round trips through the trial file format, and loud errors on bad input.

Every test that reads real data goes through ``shared_data(...)``, so it skips where
``../shared/data`` is absent.
"""

from __future__ import annotations

import json
import shutil
import warnings

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import shared_data
from hypothesis import given, settings
from hypothesis import strategies as st

from jaxmocap.io.datasets import DatasetFileNotFoundError, gaitmap, ipol, pyshoe, skkinematics, xio
from jaxmocap.io.datasets._common import fill_gaps_by_counter, fill_gaps_by_time
from jaxmocap.rotations import quat_conj, quat_mul

G = 9.80665


def _acc_norm(trial, placement, rows=slice(0, 100)):
    a = np.asarray(trial.sensors[placement].acc)[rows]
    return float(np.linalg.norm(a, axis=1).mean())


def _duration(trial, from_zero=False):
    # On the host: indexing a device array compiles once per new trial length.
    t = np.asarray(trial.time_s)
    return float(t[-1] - (0.0 if from_zero else t[0]))


def _gyr_max(trial, placement):
    return float(np.abs(np.asarray(trial.sensors[placement].gyr)).max())


def _cut_mid_line(text: str, sep: str, keep_fields: int = 3) -> str:
    """The text cut inside a data line near its middle, after ``keep_fields`` fields: what a
    copy interrupted mid-write leaves (a cut inside the last number of a line cannot be told
    from a shorter number, so the tests cut where fields are missing)."""
    start = text.index("\n", len(text) // 2) + 1
    pos = start
    for _ in range(keep_fields):
        pos = text.index(sep, pos) + 1
    return text[:pos]


def _rotate(q, v):
    """v_world = q ⊗ v ⊗ q* for (N, 4) and (N, 3) arrays, with jaxmocap's own algebra."""
    qv = jnp.concatenate([jnp.zeros_like(v[:, :1]), v], axis=1)
    return np.asarray(quat_mul(quat_mul(q, qv), quat_conj(q))[:, 1:])


# ------------------------------------------------------------------------------------------
# Round trips through jaxmocap.io.write_trial / read_trial
# ------------------------------------------------------------------------------------------


def _assert_same_trial(a, b):
    np.testing.assert_array_equal(np.asarray(a.time_s), np.asarray(b.time_s))
    assert set(a.sensors) == set(b.sensors)
    for p in a.sensors:
        for k in ("acc", "gyr", "mag"):
            va, vb = getattr(a.sensors[p], k), getattr(b.sensors[p], k)
            assert (va is None) == (vb is None), (p, k)
            if va is not None:
                np.testing.assert_array_equal(np.asarray(va), np.asarray(vb), err_msg=f"{p} {k}")
        np.testing.assert_array_equal(np.asarray(a.mask[p]), np.asarray(b.mask[p]))
    assert set(a.reference) == set(b.reference)
    for k in a.reference:
        np.testing.assert_array_equal(
            np.asarray(a.reference[k], dtype=np.float64),
            np.asarray(b.reference[k], dtype=np.float64),
            err_msg=k,
        )
    assert a.meta == b.meta


def _round_trip(trial, tmp_path, name):
    io = pytest.importorskip("jaxmocap.io")
    from jaxmocap.conventions import PLACEMENTS

    strict = all(p in PLACEMENTS for p in trial.sensors)
    for suffix in (".parquet", ".csv"):
        path = io.write_trial(trial, tmp_path / f"{name}{suffix}")
        with warnings.catch_warnings():
            # The reader reports data issues (gaps, Xsens a.u. magnetometers) as warnings; the
            # round trip is about values, which must come back unchanged regardless.
            warnings.simplefilter("ignore")
            back = io.read_trial(path, strict=strict)
        _assert_same_trial(trial, back)


# ------------------------------------------------------------------------------------------
# gaitmap
# ------------------------------------------------------------------------------------------


def test_gaitmap_healthy_walk_against_source():
    folder = shared_data("gaitmap-example")
    t = gaitmap.read_trial(folder)
    meta = t.meta
    assert t.placements == ("foot_l", "foot_r")
    assert t.n_samples == 7928  # SOURCE: 7928 samples (38.7 s) at 204.8 Hz
    assert t.sampling_rate_hz == 204.8
    np.testing.assert_allclose(_duration(t, from_zero=True), 7927 / 204.8)
    for p in t.placements:
        # At rest in the foot sensor frame (z up) the specific force is +1 g on z.
        assert abs(_acc_norm(t, p) - G) < 0.2
        assert np.asarray(t.sensors[p].acc)[:100, 2].mean() > 9.0
        # deg/s converted: a foot in gait swings at up to ~15 rad/s, never hundreds.
        assert 5.0 < _gyr_max(t, p) < 20.0
        assert t.sensors[p].mag is None
    assert "foot sensor frame" in meta["axes"]["foot_l"]
    # Stride lists of SOURCE: borders 28 left + 30 right, mocap events 28 left + 29 right.
    assert [len(meta["stride_borders"][f]) for f in ("foot_l", "foot_r")] == [28, 30]
    assert [len(meta["stride_events"][f]) for f in ("foot_l", "foot_r")] == [28, 29]
    ev = meta["stride_events"]["foot_l"][0]
    assert set(ev) == {"s_id", "start", "end", "ic", "tc", "min_vel", "pre_ic"}
    assert ev["start"] < ev["tc"] < ev["ic"] <= ev["end"] < t.n_samples
    for key in ("foot_l_m", "foot_r_m", "foot_l_toe_m", "foot_r_fm5_m"):
        assert t.reference[key].shape == (7928, 3)
    assert t.reference["mocap_valid"].shape == (7928,)
    # Mocap in metres: heel marker on the floor at rest (SOURCE: mm in the file).
    z0 = float(np.asarray(t.reference["foot_l_m"])[0, 2])
    assert 0.0 < z0 < 0.15
    # Heel marker moves about 2 x 20 m in x/y over the walk.
    xy = np.asarray(t.reference["foot_r_m"])[:, :2]
    assert np.linalg.norm(np.diff(xy, axis=0), axis=1).sum() > 30.0


def test_gaitmap_heel_marker_matches_per_stride_position():
    """Independent check of synchronisation: the per-stride heel trajectory of
    ``position_sample.csv`` (100 Hz, starts at 0 at each stride start) equals the heel marker
    displacement of ``mocap_sample.csv`` from that stride start (both mocap, different files)."""
    folder = shared_data("gaitmap-example")
    t = gaitmap.read_trial(folder)
    ref = gaitmap.read_stride_reference(folder)
    assert [len(ref[f]) for f in ("foot_l", "foot_r")] == [28, 29]
    s = ref["foot_l"][3]
    q = s["q_wxyz"]
    np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-6)
    ev = {e["s_id"]: e for e in t.meta["stride_events"]["foot_l"]}[s["s_id"]]
    heel = np.asarray(t.reference["foot_l_m"])
    span = heel[int(ev["end"])] - heel[int(ev["start"])]
    # Position frame is the stance foot frame (rotated in the horizontal plane): compare lengths.
    assert abs(np.linalg.norm(span[:2]) - np.linalg.norm(s["pos_m"][-1, :2])) < 0.05
    assert 1.0 < np.linalg.norm(s["pos_m"][-1, :2]) < 1.8  # SOURCE: mean stride ~1.34 m


def test_gaitmap_stride_orientation_timing_matches_gyro():
    """Per-stride mocap orientation (100 Hz) against the IMU gyro on the trial time base: the
    rotation rate magnitudes agree once stride k is placed at stride_events start / 204.8 s."""
    folder = shared_data("gaitmap-example")
    t = gaitmap.read_trial(folder)
    ref = gaitmap.read_stride_reference(folder)
    ev = {e["s_id"]: e for e in t.meta["stride_events"]["foot_r"]}
    gyr = np.asarray(t.sensors["foot_r"].gyr)
    time = np.asarray(t.time_s)
    errors = []
    for s in ref["foot_r"][2:8]:
        q = jnp.asarray(s["q_wxyz"])
        dq = np.asarray(quat_mul(quat_conj(q[:-1]), q[1:]))
        rate = 2 * np.arctan2(np.linalg.norm(dq[:, 1:], axis=1), np.abs(dq[:, 0])) * 100.0
        tq = ev[s["s_id"]]["start"] / 204.8 + (np.arange(len(rate)) + 0.5) / 100.0
        g = np.linalg.norm(np.stack([np.interp(tq, time, gyr[:, k]) for k in range(3)], 1), axis=1)
        moving = g > 1.0
        errors.append(np.median(np.abs(rate[moving] - g[moving])))
        # Shifted by 0.1 s the agreement is much worse: the timing is what is tested.
        g_late = np.linalg.norm(
            np.stack([np.interp(tq + 0.1, time, gyr[:, k]) for k in range(3)], 1), axis=1
        )
        assert np.median(np.abs(rate[moving] - g_late[moving])) > 2 * errors[-1]
    assert np.median(errors) < 0.6  # measured: 0.2 (left) and 0.45 rad/s (right foot)


def test_gaitmap_other_recordings():
    folder = shared_data("gaitmap-example")
    assert gaitmap.list_trials(folder) == gaitmap.list_trials()
    raw = gaitmap.read_trial(folder, "not_rotated")
    aligned = gaitmap.read_trial(folder, "healthy")
    # The raw file is the same recording in other axes: same norms, different components.
    for p in ("foot_l", "foot_r"):
        a = np.asarray(aligned.sensors[p].acc)
        b = np.asarray(raw.sensors[p].acc)
        np.testing.assert_allclose(np.linalg.norm(a, axis=1), np.linalg.norm(b, axis=1), rtol=1e-9)
        assert np.abs(a - b).max() > 1.0
    ic = gaitmap.read_trial(folder, "ic_stride")
    assert ic.sampling_rate_hz == 102.4
    assert abs(ic.n_samples / 102.4 - 39.6) < 0.1  # SOURCE: 39.6 s
    assert sum(len(v) for v in ic.meta["stride_borders"].values()) == 14  # SOURCE: 14 strides
    for name in ("stair_up", "stair_down"):
        s = gaitmap.read_trial(folder, name)
        assert s.sampling_rate_hz == 204.8 and s.placements == ("foot_l", "foot_r")
        assert abs(_acc_norm(s, "foot_l", slice(0, 50)) - G) < 0.5
    for name, p in (("ms_left", "foot_l"), ("ms_right", "foot_r")):
        s = gaitmap.read_trial(folder, name)
        assert s.placements == (p,) and s.n_samples == 7000  # SOURCE: 7000 samples each
        assert s.meta["source_first_sample"] == 23000
        assert 5.0 < _gyr_max(s, p) < 25.0


def test_gaitmap_round_trip(tmp_path):
    t = gaitmap.read_trial(shared_data("gaitmap-example"))
    _round_trip(t, tmp_path, "gaitmap")


def test_gaitmap_bad_input(tmp_path):
    folder = shared_data("gaitmap-example")
    with pytest.raises(ValueError, match="unknown recording"):
        gaitmap.read_trial(folder, "marathon")
    with pytest.raises(DatasetFileNotFoundError, match="folder not found"):
        gaitmap.read_trial(tmp_path / "nowhere")
    with pytest.raises(FileNotFoundError, match="imu_sample.csv"):
        gaitmap.read_trial(tmp_path)
    # A file of another dataset under the expected name.
    shutil.copy(
        shared_data("xio-gait-tracking-ngimu", "short_walk.csv"), tmp_path / "imu_sample.csv"
    )
    with pytest.raises(ValueError, match="imu_sample.csv"):
        gaitmap.read_trial(tmp_path, with_reference=False)
    # A truncated file: the last line is cut in the middle.
    text = (folder / "imu_sample.csv").read_text()
    (tmp_path / "imu_sample.csv").write_text(_cut_mid_line(text, ","))
    with pytest.raises(ValueError, match=r"imu_sample.csv: line \d+ has \d+ fields, expected 13"):
        gaitmap.read_trial(tmp_path, with_reference=False)


# ------------------------------------------------------------------------------------------
# PyShoe
# ------------------------------------------------------------------------------------------


def test_pyshoe_trials_against_source():
    folder = shared_data("pyshoe-vicon")
    files = pyshoe.list_trials(folder)
    assert len(files) == 34 and set(f.stem for f in files) == set(pyshoe.STRIDE_COUNTS)
    t = pyshoe.read_trial(files[0])  # exp 1: 6490 samples, 32.4 s, best shoe 0.032 m, 22 strides
    m = t.meta
    assert t.placements == ("foot_r",)
    assert t.n_samples == 6490
    assert abs(_duration(t) - 32.4) < 0.1
    assert abs(t.n_samples / _duration(t) - 200.0) < 1.0
    assert (m["best_detector"], m["best_error_m"]) == ("shoe", 0.032)
    assert (m["experiment"], m["stride_count_manual"]) == (1, 22)
    assert set(m["trial_error_m"]) == set(pyshoe.DETECTORS)
    acc = np.asarray(t.sensors["foot_r"].acc)
    # SOURCE: mean at rest about (-2.85, 0.27, -9.38) m/s², |a| = 9.80, z down.
    np.testing.assert_allclose(acc[:100].mean(axis=0), [-2.85, 0.27, -9.38], atol=0.1)
    assert abs(_acc_norm(t, "foot_r") - 9.80) < 0.05
    assert 3.0 < _gyr_max(t, "foot_r") < 30.0
    assert t.reference["foot_r_m"].shape == (6490, 3)
    assert 0.05 < float(np.asarray(t.reference["foot_r_m"])[0, 2]) < 0.2  # SOURCE: ~0.11 m at rest
    for d in pyshoe.DETECTORS:
        zv = np.asarray(t.reference[f"zv_{d}"])
        assert zv.shape == (6490,) and set(np.unique(zv)) <= {0, 1}
    np.testing.assert_array_equal(t.reference["contact_r"], t.reference["zv_shoe"])
    # Stance labels and VICON agree: the foot hardly moves while labelled stationary.
    gt = np.asarray(t.reference["foot_r_m"])
    speed = np.linalg.norm(np.diff(gt, axis=0), axis=1) * 200.0
    zv = np.asarray(t.reference["contact_r"])[1:] == 1
    assert np.median(speed[zv]) < 0.1 < np.median(speed[~zv])
    # Another trial, with a different best detector (exp 12: vicon, 5696 samples, 22 strides).
    t2 = pyshoe.read_trial(folder / "vicon" / "processed" / "2017-11-22-11-36-45.mat")
    assert (t2.n_samples, t2.meta["best_detector"], t2.meta["stride_count_manual"]) == (
        5696,
        "vicon",
        22,
    )


def _source_table(path):
    """Rows of the markdown table in a SOURCE.md whose first header cell is ``exp#``."""
    rows, on = [], False
    for line in path.read_text(encoding="utf-8").splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if cells and cells[0] == "exp#":
            on = True
            continue
        if on and line.startswith("|") and not set(cells[0]) <= set("-"):
            rows.append(cells)
        elif on and not line.startswith("|"):
            break
    return rows


def test_pyshoe_all_trials_against_source_table():
    """Every one of the 34 trials against the SOURCE.md table (read from the table itself,
    independently of the reader's own stride-count table)."""
    folder = shared_data("pyshoe-vicon")
    table = _source_table(folder / "SOURCE.md")
    assert len(table) == 34
    for exp, fname, dur, samples, best, rmse, strides, corrected in table:
        t = pyshoe.read_trial(folder / "vicon" / "processed" / fname)
        m = t.meta
        assert t.n_samples == int(samples), fname
        assert abs(_duration(t) - float(dur)) < 0.1, fname
        assert (m["best_detector"], m["best_error_m"]) == (best, float(rmse)), fname
        assert (m["experiment"], m["stride_count_manual"]) == (int(exp), int(strides)), fname
        assert m["zv_annotation_corrected_by_llio"] == (corrected == "yes"), fname
        assert abs(_acc_norm(t, "foot_r", slice(0, 50)) - 9.8) < 0.3, fname


def test_pyshoe_round_trip(tmp_path):
    files = pyshoe.list_trials(shared_data("pyshoe-vicon"))
    _round_trip(pyshoe.read_trial(files[-1]), tmp_path, "pyshoe")


def test_pyshoe_bad_input(tmp_path):
    import scipy.io

    with pytest.raises(FileNotFoundError, match="missing.mat"):
        pyshoe.read_trial(tmp_path / "missing.mat")
    (tmp_path / "text.mat").write_text("not a mat file")
    with pytest.raises(ValueError, match="text.mat: not a readable MATLAB file"):
        pyshoe.read_trial(tmp_path / "text.mat")
    scipy.io.savemat(tmp_path / "other.mat", {"acc": np.zeros((3, 3))})
    with pytest.raises(ValueError, match="other.mat: variable 'imu' missing"):
        pyshoe.read_trial(tmp_path / "other.mat")
    src = pyshoe.list_trials(shared_data("pyshoe-vicon"))[0]
    data = scipy.io.loadmat(src)
    data = {k: v for k, v in data.items() if not k.startswith("__")}
    data["imu"] = data["imu"][:-10]  # a truncated IMU block
    scipy.io.savemat(tmp_path / "short.mat", data)
    with pytest.raises(ValueError, match=r"short.mat: 'imu' has shape \(6480, 6\), expected"):
        pyshoe.read_trial(tmp_path / "short.mat")
    raw = src.read_bytes()
    (tmp_path / "cut.mat").write_bytes(raw[: len(raw) // 3])
    with pytest.raises(ValueError, match="cut.mat"):
        pyshoe.read_trial(tmp_path / "cut.mat")
    with pytest.raises(ValueError, match="no .mat trial files"):
        pyshoe.list_trials(_empty(tmp_path))


def _empty(tmp_path):
    d = tmp_path / "empty"
    d.mkdir()
    return d


# ------------------------------------------------------------------------------------------
# IPOL (AGPL, read in place)
# ------------------------------------------------------------------------------------------


def test_ipol_trial_against_source():
    folder = shared_data("ipol-gait-voisard2023")
    ids = ipol.list_trials(folder)
    assert len(ids) == 19 and ids[0] == "1-1" and ids[-1] == "19-1"
    t = ipol.read_trial("1-1", folder=folder)
    m = t.meta
    assert t.placements == ("pelvis", "foot_l", "foot_r")
    assert m["sampling_rate_hz"] == 100.0
    np.testing.assert_allclose(np.diff(np.asarray(t.time_s)), 0.01, atol=1e-12)
    # 2913 rows per unit, counters 0..3044 with dropped packets (masked), none invented.
    assert t.n_samples == 3045
    for p in t.placements:
        assert int(np.asarray(t.mask[p]).sum()) == 2913 - m["gaps"][p]["repeated"]
    # SOURCE: at rest on the foot, acc ≈ (5.1, 0.4, 8.9) m/s² in trial 1-1.
    np.testing.assert_allclose(
        np.asarray(t.sensors["foot_l"].acc)[:50].mean(0), [5.1, 0.4, 8.9], atol=0.2
    )
    for p in t.placements:
        # Standing still: 9.87-10.27 m/s² (the units are not perfectly calibrated), not g.
        assert abs(_acc_norm(t, p, slice(0, 200)) - G) < 0.6
        assert 0.5 < _gyr_max(t, p) < 35.0  # MTw range ±2000 deg/s; deg/s data would be 1000s
        # Xsens-normalised magnetometer: norm about 1 (a.u.), kept as is by default.
        assert 0.3 < np.median(np.linalg.norm(np.asarray(t.sensors[p].mag), axis=1)) < 1.5
    assert m["subject"]["height_m"] == 1.75 and m["subject"]["sex"] == "F"
    assert m["route"]["length_m"] == 20.0
    assert m["trial_boundaries"] == [459, 2464] and m["uturn_boundaries"] == [1316, 1474]
    assert (len(m["footsteps"]["foot_l"]), len(m["footsteps"]["foot_r"])) == (17, 18)
    for side in "lr":
        c = np.asarray(t.reference[f"contact_{side}"])
        assert c.shape == (3045,)
        off, strike = m["footsteps"][f"foot_{side}"][2]
        assert c[off] == 0 and c[strike] == 1 and c[off - 1] == 1
    # Swing (contact 0) shows more foot rotation than stance.
    g = np.linalg.norm(np.asarray(t.sensors["foot_r"].gyr), axis=1)
    c = np.asarray(t.reference["contact_r"]) == 1
    assert np.median(g[~c]) > 3 * np.median(g[c])
    scaled = ipol.read_trial(folder / "GaitData" / "1-1.json", mag_field_ut=48.0)
    np.testing.assert_allclose(
        np.asarray(scaled.sensors["pelvis"].mag), 48.0 * np.asarray(t.sensors["pelvis"].mag)
    )
    assert scaled.meta["mag_unit"] == "uT"


def test_ipol_all_trials():
    """All 19 trials: 100 Hz, 14-23 footsteps per foot (SOURCE), events inside the recording
    and in time order, boundaries ordered, a valid sample wherever the unit recorded."""
    folder = shared_data("ipol-gait-voisard2023")
    for tid in ipol.list_trials(folder):
        t = ipol.read_trial(tid, folder=folder)
        m = t.meta
        assert m["sampling_rate_hz"] == 100.0
        a, u0, u1, b = m["trial_boundaries"][:1] + m["uturn_boundaries"] + m["trial_boundaries"][1:]
        assert 0 <= a < u0 < u1 < b < t.n_samples, tid
        for foot in ("foot_l", "foot_r"):
            ev = m["footsteps"][foot]
            assert 14 <= len(ev) <= 23, (tid, foot, len(ev))
            flat = np.asarray(ev).ravel()
            assert np.all(np.diff(flat) >= 0), (tid, foot)
            # The annotated swings are where the foot turns: |gyr| there is > 2x stance.
            g = np.linalg.norm(np.asarray(t.sensors[foot].gyr), axis=1)
            ok = np.asarray(t.mask[foot])
            swing = np.asarray(t.reference[f"contact_{foot[-1]}"]) == 0
            assert g[swing & ok].mean() > 2.0 * g[~swing & ok].mean(), (tid, foot)
        for p in t.placements:
            ok = np.asarray(t.mask[p])[:a]
            assert ok.sum() > 50, (tid, p)
            # Standing before the walk: about 1 g (9.8-10.5 m/s², the units are not perfectly
            # calibrated); a unit error would be off by a factor of ~10.
            still = np.linalg.norm(np.asarray(t.sensors[p].acc)[:a][ok], axis=1)
            assert abs(np.median(still) - G) < 0.8, (tid, p)


def test_ipol_counter_offsets_and_repeats():
    """Trial 16-1 (units start at counters 2, 1, 0) and 11-1 (a repeated counter)."""
    folder = shared_data("ipol-gait-voisard2023")
    t = ipol.read_trial(16, folder=folder)
    first = t.meta["first_packet_counter"]
    assert first == {"pelvis": 2, "foot_l": 1, "foot_r": 0}
    assert not bool(t.mask["pelvis"][0]) and bool(t.mask["foot_r"][0])
    # Published footsteps count from each unit's own first packet: shifted by it.
    raw = json.loads((folder / "GaitData" / "16-1.json").read_text())
    assert t.meta["footsteps"]["foot_l"][0] == [v + 1 for v in raw["LeftFootEvents"][0]]
    # The events index the packet-counter grid, not file rows: with 239 packets dropped on
    # the left foot, row indexing would put the swings in the wrong place.
    rows = np.loadtxt(folder / "GaitData" / "16-1_lf.txt", skiprows=2)
    g_rows = np.linalg.norm(rows[:, 4:7], axis=1)
    g = np.linalg.norm(np.asarray(t.sensors["foot_l"].gyr), axis=1)
    ok = np.asarray(t.mask["foot_l"])

    def ratio(gyr, events, valid):
        swing = np.zeros(gyr.shape, dtype=bool)
        for a, b in events:
            swing[a:b] = True
        return gyr[swing & valid].mean() / gyr[~swing & valid].mean()

    by_counter = ratio(g, t.meta["footsteps"]["foot_l"], ok)
    by_row = ratio(g_rows, raw["LeftFootEvents"], np.ones(g_rows.shape, dtype=bool))
    assert by_counter > 1.5 * by_row
    t11 = ipol.read_trial(folder / "GaitData" / "11-1_lb.txt")
    assert t11.meta["gaps"]["pelvis"]["repeated"] >= 1


def test_ipol_round_trip(tmp_path):
    t = ipol.read_trial("1-1", folder=shared_data("ipol-gait-voisard2023"))
    _round_trip(t, tmp_path, "ipol")


def test_ipol_bad_input(tmp_path):
    folder = shared_data("ipol-gait-voisard2023")
    with pytest.raises(ValueError, match="without folder"):
        ipol.read_trial("1-1")
    with pytest.raises(ValueError, match="not an IPOL trial name"):
        ipol.read_trial(tmp_path / "walk.csv")
    with pytest.raises(FileNotFoundError, match="99-1.json"):
        ipol.read_trial("99-1", folder=folder)
    for s in ("1-1.json", "1-1_lb.txt", "1-1_lf.txt"):
        shutil.copy(folder / "GaitData" / s, tmp_path / s)
    with pytest.raises(FileNotFoundError, match="1-1_rf.txt"):
        ipol.read_trial(tmp_path / "1-1.json")
    # A file of another dataset in the place of a sensor file.
    shutil.copy(shared_data("xio-gait-tracking-ngimu", "short_walk.csv"), tmp_path / "1-1_rf.txt")
    with pytest.raises(ValueError, match="1-1_rf.txt: no 'PacketCounter'"):
        ipol.read_trial(tmp_path / "1-1.json")
    text = (folder / "GaitData" / "1-1_rf.txt").read_text()
    (tmp_path / "1-1_rf.txt").write_text(_cut_mid_line(text, "\t"))
    with pytest.raises(ValueError, match=r"1-1_rf.txt: line \d+ has \d+ fields, expected 10"):
        ipol.read_trial(tmp_path / "1-1.json")
    shutil.copy(folder / "GaitData" / "1-1_rf.txt", tmp_path / "1-1_rf.txt")
    (tmp_path / "1-1.json").write_text('{"Subject": 1}')
    with pytest.raises(ValueError, match="1-1.json: expected keys"):
        ipol.read_trial(tmp_path / "1-1.json")


# ------------------------------------------------------------------------------------------
# x-io Gait-Tracking
# ------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("name", "rows", "seconds", "length_m"),
    [("short_walk", 16539, 41.6, 25.0), ("long_walk", 28132, 70.7, 60.0)],
)
def test_xio_walks_against_source(name, rows, seconds, length_m):
    path = shared_data("xio-gait-tracking-ngimu", f"{name}.csv")
    t = xio.read_trial(path, placement="foot_r")
    m = t.meta
    assert t.placements == ("foot_r",)
    assert m["nominal_sampling_rate_hz"] == 400.0
    assert abs(m["measured_rate_hz"] - 400.0) < 0.01 * 400.0  # median dt 2.51 ms
    # ~1 % of rows repeat the previous one (SOURCE): dropped, every other row kept, valid.
    assert 0.005 * rows < m["repeated_rows"] < 0.015 * rows
    assert int(np.asarray(t.mask["foot_r"]).sum()) == rows - m["repeated_rows"]
    assert t.n_samples == rows - m["repeated_rows"] + m["inserted"]
    assert np.all(np.diff(np.asarray(t.time_s)) > 0)
    assert abs(_duration(t, from_zero=True) - seconds) < 0.1
    # g → m/s²: |a| ≈ 1 g at rest; deg/s → rad/s.
    assert abs(_acc_norm(t, "foot_r", slice(0, 200)) - G) < 0.2
    assert 5.0 < _gyr_max(t, "foot_r") < 25.0
    assert m["route"]["length_m"] == length_m and m["route"]["closed_loop"]
    assert t.sensors["foot_r"].mag is None


def test_xio_round_trip_and_default_placement(tmp_path):
    t = xio.read_trial(shared_data("xio-gait-tracking-ngimu", "short_walk.csv"))
    assert t.placements == ("foot_r",)  # a lower-body name: processes as it is
    _round_trip(t, tmp_path, "xio")


def test_xio_bad_input(tmp_path):
    with pytest.raises(FileNotFoundError, match="walk.csv"):
        xio.read_trial(tmp_path / "walk.csv")
    shutil.copy(shared_data("gaitmap-example", "imu_sample.csv"), tmp_path / "walk.csv")
    with pytest.raises(ValueError, match=r"walk.csv: missing column\(s\) \['Time \(s\)'"):
        xio.read_trial(tmp_path / "walk.csv")
    text = shared_data("xio-gait-tracking-ngimu", "short_walk.csv").read_text()
    (tmp_path / "walk.csv").write_text(_cut_mid_line(text, ","))
    with pytest.raises(ValueError, match=r"walk.csv: line \d+ has \d+ fields, expected 7"):
        xio.read_trial(tmp_path / "walk.csv")
    with pytest.raises(ValueError, match="not increasing"):
        xio.read_trial(shared_data("xio-gait-tracking-ngimu", "short_walk.csv"), fill_gaps=False)


# ------------------------------------------------------------------------------------------
# scikit-kinematics samples
# ------------------------------------------------------------------------------------------


def test_skkinematics_walking_pair():
    folder = shared_data("scikit-kinematics-sensor-samples")
    t = skkinematics.read_walking(folder)
    assert t.placements == ("thigh_r", "shank_r")
    assert t.n_samples == 3511 and t.sampling_rate_hz == 120.0  # SOURCE: 3 511 samples (29 s)
    assert abs(_duration(t, from_zero=True) - 29.25) < 0.1
    assert t.meta["first_counter"] == 37328 and not t.meta["side_documented"]
    for p in t.placements:
        assert abs(_acc_norm(t, p, slice(0, 50)) - G) < 0.3
        assert 1.0 < _gyr_max(t, p) < 15.0
    # Shank swings faster than thigh in gait.
    assert _gyr_max(t, "shank_r") > _gyr_max(t, "thigh_r")
    upper = skkinematics.read_xsens(folder / "walking_xsens_upperLeg.txt", placement="thigh_l")
    np.testing.assert_array_equal(upper.sensors["thigh_l"].acc, t.sensors["thigh_r"].acc)
    left = skkinematics.read_walking(folder, side="l")
    assert left.placements == ("thigh_l", "shank_l")


def test_skkinematics_xsens_with_orientation():
    path = shared_data("scikit-kinematics-sensor-samples", "data_xsens.txt")
    t = skkinematics.read_xsens(path)
    assert t.n_samples == 953 and t.sampling_rate_hz == 50.0  # SOURCE: 953 samples, 50 Hz
    q = t.reference["imu_vendor_q"]
    assert q.shape == (953, 4)
    np.testing.assert_allclose(np.linalg.norm(np.asarray(q), axis=1), 1.0, atol=1e-4)
    # q_world_sensor: the resting specific force rotates to about +9.8 on world z.
    up = _rotate(q[:50], t.sensors["imu"].acc[:50]).mean(axis=0)
    assert up[2] > 9.5 and np.linalg.norm(up[:2]) < 0.6


def test_skkinematics_read_xsens_other_exports(tmp_path):
    """read_xsens reads any MT Manager text export: an IPOL file (PacketCounter, 'Acquisition
    frequency' line, dropped packets) and a renamed-quaternion export (Quat_q0..q3)."""
    lf = shared_data("ipol-gait-voisard2023", "GaitData", "1-1_lf.txt")
    t = skkinematics.read_xsens(lf, placement="foot_l")
    ipol_t = ipol.read_trial(lf)
    assert t.sampling_rate_hz == 100.0
    n = t.n_samples  # the unit's own counter range: 0..2998
    assert n == 2999
    np.testing.assert_array_equal(t.sensors["foot_l"].acc, ipol_t.sensors["foot_l"].acc[:n])
    np.testing.assert_array_equal(t.mask["foot_l"], ipol_t.mask["foot_l"][:n])
    src = shared_data("scikit-kinematics-sensor-samples", "data_xsens.txt").read_text()
    renamed = src.replace("Quat_w\tQuat_x\tQuat_y\tQuat_z", "Quat_q0\tQuat_q1\tQuat_q2\tQuat_q3")
    assert renamed != src
    (tmp_path / "new.txt").write_text(renamed)
    a = skkinematics.read_xsens(tmp_path / "new.txt")
    b = skkinematics.read_xsens(shared_data("scikit-kinematics-sensor-samples", "data_xsens.txt"))
    np.testing.assert_array_equal(a.reference["imu_vendor_q"], b.reference["imu_vendor_q"])


def _vendor_rate_error(trial, p):
    """Median |ω_from_quaternions - ω_gyro| in rad/s, with q = q_world_sensor (body rate is
    2·log(q_k* ⊗ q_k+1)/dt)."""
    q = np.asarray(trial.reference[f"{p}_vendor_q"])
    t = np.asarray(trial.time_s)
    change = np.flatnonzero(np.any(np.diff(q, axis=0) != 0, axis=1)) + 1
    change = change[change + 1 < len(t)]
    a, b = change[:-1], change[1:]
    dq = np.asarray(quat_mul(quat_conj(jnp.asarray(q[a])), jnp.asarray(q[b])))
    dq = dq * np.sign(dq[:, :1])
    ang = 2 * np.arctan2(np.linalg.norm(dq[:, 1:], axis=1), dq[:, 0])
    axis = dq[:, 1:] / np.maximum(np.linalg.norm(dq[:, 1:], axis=1, keepdims=True), 1e-12)
    rate = axis * (ang / (t[b] - t[a]))[:, None]
    gyr = np.asarray(trial.sensors[p].gyr)[a]
    moving = np.linalg.norm(gyr, axis=1) > 1.0
    return float(np.median(np.linalg.norm(rate[moving] - gyr[moving], axis=1)))


def test_skkinematics_vendor_files():
    folder = shared_data("scikit-kinematics-sensor-samples")
    yei = skkinematics.read_yei(folder / "data_yei.txt")
    assert yei.n_samples == 2715 and abs(yei.sampling_rate_hz - 110.0) < 1.0  # SOURCE
    assert abs(_acc_norm(yei, "imu", slice(0, 50)) - G) < 0.3
    assert 20.0 < np.median(np.linalg.norm(np.asarray(yei.sensors["imu"].mag), axis=1)) < 70.0
    xi = skkinematics.read_ximu(folder / "data_xio")
    assert xi.n_samples == 12626 and xi.sampling_rate_hz == 256.0  # SOURCE: flag 9 -> 256 Hz
    assert abs(_acc_norm(xi, "imu", slice(0, 50)) - G) < 0.5
    ng = skkinematics.read_ngimu_session(folder / "data_ngimu")
    assert ng.n_samples == 499 and ng.sampling_rate_hz == 50.0  # SOURCE: 499 samples, 50 Hz
    assert 20.0 < np.median(np.linalg.norm(np.asarray(ng.sensors["imu"].mag), axis=1)) < 70.0
    # The vendor quaternions are conjugated to q_world_sensor: their rate matches the gyro.
    for trial in (xi, ng):
        assert _vendor_rate_error(trial, "imu") < 0.6
    c3d = skkinematics.read_c3d_imu(folder / "LeftFoot-marche01.c3d")
    assert c3d.placements == ("foot_l",)
    assert c3d.n_samples == 16248 and c3d.sampling_rate_hz == 1200.0  # SOURCE: 16 248, 1200 Hz
    assert abs(_acc_norm(c3d, "foot_l", slice(0, 200)) - G) < 0.5
    assert 3.0 < _gyr_max(c3d, "foot_l") < 30.0
    assert 20.0 < np.median(np.linalg.norm(np.asarray(c3d.sensors["foot_l"].mag), axis=1)) < 120.0


def test_skkinematics_round_trips(tmp_path):
    folder = shared_data("scikit-kinematics-sensor-samples")
    _round_trip(skkinematics.read_walking(folder), tmp_path, "walk")
    _round_trip(
        skkinematics.read_xsens(folder / "data_xsens.txt", placement="pelvis"), tmp_path, "xs"
    )
    _round_trip(skkinematics.read_ngimu_session(folder / "data_ngimu"), tmp_path, "ng")


def test_skkinematics_bad_input(tmp_path):
    folder = shared_data("scikit-kinematics-sensor-samples")
    with pytest.raises(FileNotFoundError, match="nothing.txt"):
        skkinematics.read_xsens(tmp_path / "nothing.txt")
    with pytest.raises(ValueError, match="side must be"):
        skkinematics.read_walking(folder, side="x")
    with pytest.raises(ValueError, match="data_yei.txt: no 'PacketCounter'/'Counter' header"):
        skkinematics.read_xsens(folder / "data_yei.txt")
    with pytest.raises(ValueError, match="expected a YEI"):
        skkinematics.read_yei(folder / "data_xsens.txt")
    text = (folder / "data_xsens.txt").read_text()
    (tmp_path / "cut.txt").write_text(_cut_mid_line(text, "\t", keep_fields=5))
    with pytest.raises(ValueError, match=r"cut.txt: line \d+ has \d+ fields, expected 14"):
        skkinematics.read_xsens(tmp_path / "cut.txt")
    (tmp_path / "a.c3d").write_bytes(b"\x02\x00" + bytes(600))
    with pytest.raises(ValueError, match="a.c3d: not a C3D file"):
        skkinematics.read_c3d_imu(tmp_path / "a.c3d")
    raw = (folder / "LeftFoot-marche01.c3d").read_bytes()
    (tmp_path / "cut.c3d").write_bytes(raw[: len(raw) // 2])
    with pytest.raises(ValueError, match=r"cut.c3d: \d+ bytes, expected \d+ .*truncated"):
        skkinematics.read_c3d_imu(tmp_path / "cut.c3d")


# ------------------------------------------------------------------------------------------
# A reader's trial is a valid pytree for jit / vmap / grad downstream
# ------------------------------------------------------------------------------------------


def test_reader_trial_under_jit_vmap_grad():
    t = xio.read_trial(shared_data("xio-gait-tracking-ngimu", "short_walk.csv"))

    def mean_norm(trial, scale):
        a = trial.sensors["foot_r"].acc * scale
        w = trial.mask["foot_r"].astype(a.dtype)
        return jnp.sum(jnp.linalg.norm(a, axis=1) * w) / jnp.sum(w)

    ref = float(mean_norm(t, 1.0))
    assert abs(float(jax.jit(mean_norm)(t, 1.0)) - ref) < 1e-9
    batched = jax.vmap(mean_norm, in_axes=(None, 0))(t, jnp.array([1.0, 2.0]))
    np.testing.assert_allclose(np.asarray(batched), [ref, 2 * ref], rtol=1e-12)
    np.testing.assert_allclose(float(jax.grad(mean_norm, argnums=1)(t, 1.0)), ref, rtol=1e-9)


# ------------------------------------------------------------------------------------------
# Gap filling (the helpers every reader uses), against direct construction
# ------------------------------------------------------------------------------------------


@settings(max_examples=40, deadline=None)
@given(
    st.lists(st.integers(0, 40), min_size=1, max_size=30, unique=True),
    st.integers(0, 3),
    st.integers(0, 3),
)
def test_fill_gaps_by_counter_property(counters, pad_lo, pad_hi):
    c = np.sort(np.asarray(counters))
    v = np.stack([c * 1.5, -c * 1.0], axis=1)
    start, stop = int(c[0]) - pad_lo, int(c[-1]) + 1 + pad_hi
    grid, mask, report = fill_gaps_by_counter(c, v, start, stop)
    assert grid.shape == (stop - start, 2)
    np.testing.assert_array_equal(np.flatnonzero(mask), c - start)
    np.testing.assert_array_equal(grid[c - start], v)  # recorded samples where they belong
    for i in np.flatnonzero(~mask):  # held: the previous recorded value (first one before it)
        prev = c[c <= start + i]
        expect = v[0] if prev.size == 0 else v[np.searchsorted(c, prev[-1])]
        np.testing.assert_array_equal(grid[i], expect)
    assert report["dropped"] + report["padded_start"] + report["padded_end"] == (~mask).sum()


def test_fill_gaps_by_counter_repeats_and_errors():
    c = np.array([3, 4, 4, 6])
    v = np.array([[1.0], [2.0], [9.0], [4.0]])
    grid, mask, rep = fill_gaps_by_counter(c, v, 3, 7)
    np.testing.assert_array_equal(grid[:, 0], [1.0, 2.0, 2.0, 4.0])
    np.testing.assert_array_equal(mask, [True, True, False, True])
    assert rep == {"dropped": 1, "padded_start": 0, "padded_end": 0, "repeated": 1}
    with pytest.raises(ValueError, match="backwards at data row 2"):
        fill_gaps_by_counter(np.array([1, 3, 2]), np.zeros((3, 1)), 0, 5)


def test_fill_gaps_by_time():
    t = np.array([0.0, 0.01, 0.01, 0.02, 0.05, 0.06])
    v = np.arange(6.0)[:, None]
    v[2] = v[1]  # an exact repeat
    tt, vv, mask, rep = fill_gaps_by_time(t, v, 0.01)
    np.testing.assert_allclose(tt, [0.0, 0.01, 0.02, 0.03, 0.04, 0.05, 0.06])
    np.testing.assert_array_equal(vv[:, 0], [0, 1, 3, 3, 3, 4, 5])
    np.testing.assert_array_equal(mask, [1, 1, 1, 0, 0, 1, 1])
    assert (rep["repeated_rows"], rep["gaps"], rep["inserted"]) == (1, 1, 2)
    v[2] = 7.0
    with pytest.raises(ValueError, match="row 2 repeats the previous timestamp with other"):
        fill_gaps_by_time(t, v, 0.01)


# one name per concept (issue 14): every module of walks or trials lists them with list_trials
# and reads one with read_trial; the older names stay as the same objects
_TRIAL_DATASETS = {
    "broad": ("broad", lambda m, root, item: m.read_trial(item, placement="pelvis")),
    "gaitmap": ("gaitmap-example", lambda m, root, item: m.read_trial(root, item)),
    "ipol": ("ipol-gait-voisard2023", lambda m, root, item: m.read_trial(item, folder=root)),
    "kiel": ("kiel-keepcontrol", lambda m, root, item: m.read_trial(root, *item)),
    "pyshoe": ("pyshoe-vicon", lambda m, root, item: m.read_trial(item)),
    "xio": ("xio-gait-tracking-ngimu", lambda m, root, item: m.read_trial(item)),
}
_OLDER_NAMES = {
    "broad": {"trial_paths": "list_trials"},
    "gaitmap": {"list_recordings": "list_trials", "read_example": "read_trial"},
    "pyshoe": {"read_vicon": "read_trial"},
    "xio": {"list_walks": "list_trials", "read_ngimu": "read_trial"},
}


@pytest.mark.parametrize("name", sorted(_TRIAL_DATASETS))
def test_trial_datasets_share_list_trials_and_read_trial(name):
    import importlib

    m = importlib.import_module(f"jaxmocap.io.datasets.{name}")
    assert {"list_trials", "read_trial"} <= set(m.__all__)
    assert callable(m.list_trials) and callable(m.read_trial)
    for old, new in _OLDER_NAMES.get(name, {}).items():
        assert getattr(m, old) is getattr(m, new), old


@pytest.mark.parametrize("name", sorted(_TRIAL_DATASETS))
def test_first_listed_trial_reads(name):
    import importlib

    from jaxmocap import PLACEMENTS, Trial

    folder, read = _TRIAL_DATASETS[name]
    root = shared_data(folder)
    m = importlib.import_module(f"jaxmocap.io.datasets.{name}")
    items = m.list_trials(root)
    assert items, f"{name}: list_trials found nothing under {root}"
    trial = read(m, root, items[0])
    assert isinstance(trial, Trial) and trial.n_samples > 100
    assert set(trial.sensors) <= set(PLACEMENTS)
