"""BROAD reader: sample counts and rate per SOURCE.md, unit reference quaternions, HDF5 and
.mat agree in layout, loud errors, round trip through the trial format where it exists."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import shared_data

from jaxmocap.io.datasets import broad

# sample counts and movement-phase lengths measured from the files listed in SOURCE.md
EXPECTED = {
    "02_undisturbed_slow_rotation_B": (53240, 32280),
    "07_undisturbed_fast_rotation_B": (52518, 33617),
    "34_disturbed_attached_magnet_3cm": (48305, 25735),
}


@pytest.mark.parametrize("name", sorted(EXPECTED))
def test_hdf5_counts_rate_and_reference(name):
    path = shared_data("broad", "data_hdf5", f"{name}.hdf5")
    trial = broad.read_trial(path)
    n, n_move = EXPECTED[name]
    assert trial.n_samples == n
    assert trial.placements == ("imu",)
    assert trial.sampling_rate_hz == pytest.approx(285.714, abs=1e-3)
    np.testing.assert_allclose(np.diff(np.asarray(trial.time_s)), 1 / broad.SAMPLING_RATE_HZ)
    s = trial.sensors["imu"]
    for arr in (s.acc, s.gyr, s.mag):
        assert arr.shape == (n, 3) and np.isfinite(np.asarray(arr)).all()
    ref = trial.reference
    assert int(np.asarray(ref["movement"]).sum()) == n_move
    q = np.asarray(ref["imu_q"])
    valid = np.asarray(ref["imu_q_valid"])
    assert q.shape == (n, 4) and valid.shape == (n,)
    assert valid.mean() > 0.9 and np.isnan(q[~valid]).all()
    np.testing.assert_allclose(np.linalg.norm(q[valid], axis=1), 1.0, atol=1e-6)
    meta = trial.meta
    assert meta["trial"] == name and "all_trials" in meta["groups"]
    # at rest (first samples), the reference rotates the accelerometer onto +z (ENU, specific force)
    i = np.flatnonzero(valid)[:50]
    from jaxmocap.rotations import quat_rotate

    up = np.asarray(quat_rotate(q[i], np.asarray(s.acc)[i])).mean(axis=0)
    assert up[2] > 9.5 and np.hypot(up[0], up[1]) < 0.5


def test_mat_file_reads_like_hdf5():
    path = shared_data("broad", "data_mat", "21_undisturbed_fast_combined.mat")
    trial = broad.read_trial(path)
    assert trial.n_samples == 53612
    assert trial.sampling_rate_hz == pytest.approx(285.714, abs=1e-3)
    assert trial.reference["movement"].dtype == bool
    assert trial.meta["groups"] is not None and "combined" in trial.meta["groups"]
    assert "21_undisturbed_fast_combined" in trial.meta["info"]


def test_trial_paths_lists_all_ten():
    root = shared_data("broad")
    names = [p.stem for p in broad.list_trials(root)]
    assert len(names) == 10 and names[0].startswith("02_") and names[-1].startswith("34_")


def test_errors_are_loud(tmp_path):
    with pytest.raises(ValueError, match="not found"):
        broad.read_trial(tmp_path / "missing.hdf5")
    bad = tmp_path / "x.txt"
    bad.write_text("1 2 3")
    with pytest.raises(ValueError, match="expected a BROAD"):
        broad.read_trial(bad)
    import h5py

    p = tmp_path / "broken.hdf5"
    with h5py.File(p, "w") as f:
        f["imu_acc"] = np.zeros((5, 3))
    with pytest.raises(ValueError, match="missing datasets"):
        broad.read_trial(p)
    p = tmp_path / "nan.hdf5"
    with h5py.File(p, "w") as f:
        for k in ("imu_acc", "imu_gyr", "imu_mag", "opt_pos"):
            f[k] = np.ones((5, 3))
        f["imu_gyr"][3, 1] = np.nan
        f["opt_quat"] = np.tile([1.0, 0, 0, 0], (5, 1))
        f["movement"] = np.ones(5, bool)
        f.attrs["sampling_rate"] = 100.0
    with pytest.raises(ValueError, match="imu_gyr is not finite at sample 3, column 1"):
        broad.read_trial(p)


# the optical dropouts are kept as nan, and the trial reader says so
@pytest.mark.filterwarnings("ignore:(?s).*non-finite reference")
def test_round_trip_through_trial_format(tmp_path):
    io = pytest.importorskip("jaxmocap.io")
    if not hasattr(io, "write_trial"):
        pytest.skip("jaxmocap.io.write_trial not available")
    path = shared_data("broad", "data_hdf5", "02_undisturbed_slow_rotation_B.hdf5")
    trial = broad.read_trial(path)
    out = io.write_trial(trial, tmp_path / "broad02.parquet")
    back = io.read_trial(out, strict=False)  # "imu" is not one of the 7 body placements
    for k in ("acc", "gyr", "mag"):
        np.testing.assert_allclose(
            np.asarray(getattr(back.sensors["imu"], k)),
            np.asarray(getattr(trial.sensors["imu"], k)),
        )
    q0, q1 = np.asarray(trial.reference["imu_q"]), np.asarray(back.reference["imu_q"])
    ok = np.isfinite(q0).all(axis=1)
    np.testing.assert_allclose(q1[ok], q0[ok], atol=1e-12)
    np.testing.assert_array_equal(
        np.asarray(back.reference["movement"]).astype(bool), np.asarray(trial.reference["movement"])
    )
