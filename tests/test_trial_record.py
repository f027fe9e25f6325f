"""The sidecar as one typed record (``jaxmocap._trial_record``): parsed and checked once."""

from __future__ import annotations

import numpy as np
import pytest

from jaxmocap import Trial
from jaxmocap._trial_record import trial_record


def _trial(meta):
    t = np.arange(200) / 100.0
    s = {"acc": np.tile([0.0, 0.0, 9.81], (200, 1)), "gyr": np.zeros((200, 3)), "mag": None}
    return Trial.from_arrays(t, {"foot_r": s}, meta={"trial_file": "walk.csv", **meta})


def test_record_reads_what_the_stages_use():
    rec = trial_record(
        _trial(
            {
                "subject": {
                    "id": 7,
                    "height_m": 1.8,
                    "segment_lengths_m": {"thigh": 0.45, "foot": [0.26, 0.27]},
                },
                "sensor_to_segment": {"foot_r": [2.0, 0.0, 0.0, 0.0]},
                "sensor_offset_m": {"foot_r": [0.1, 0.0, 0.02]},
                "calibration": {"foot_r": {"mag_aligned": True}, "foot_l": {}},
            }
        )
    )
    assert rec.source == "walk.csv" and rec.subject_id == "7" and rec.height_m == 1.8
    assert rec.segment_lengths_m == {"thigh": 0.45, "foot": [0.26, 0.27]}
    np.testing.assert_allclose(rec.sensor_to_segment["foot_r"], [1.0, 0.0, 0.0, 0.0])  # unit
    np.testing.assert_allclose(rec.sensor_offset_m["foot_r"], [0.1, 0.0, 0.02])
    assert rec.mag_aligned == {"foot_r": True, "foot_l": False}
    assert rec.mounting is rec.sensor_to_segment  # no nominal mounting: the true one
    empty = trial_record(_trial({}))
    assert empty.height_m is None and not empty.sensor_offset_m and not empty.mounting


@pytest.mark.parametrize(
    "meta, key",
    [
        ({"subject": {"height_m": -1.7}}, "subject.height_m"),
        ({"subject": {"height_m": "tall"}}, "subject.height_m"),
        ({"subject": {"segment_lengths_m": {"thigh": 0}}}, "subject.segment_lengths_m.thigh"),
        ({"subject": {"segment_lengths_m": {"foot": [1, 2, 3]}}}, "segment_lengths_m.foot"),
        ({"sensor_to_segment": {"foot_r": [1.0, 0.0, 0.0]}}, "sensor_to_segment.foot_r"),
        ({"sensor_to_segment": {"foot_r": [0.0, 0.0, 0.0, 0.0]}}, "not a rotation"),
        ({"sensor_offset_m": {"foot_r": [0.1, "x", 0.0]}}, "sensor_offset_m.foot_r"),
        ({"sensor_offset_m": [0.1, 0.0, 0.0]}, "sensor_offset_m must map"),
        ({"calibration": "yes"}, "calibration must be an object"),
    ],
)
def test_bad_sidecar_entries_name_the_file_and_key(meta, key):
    with pytest.raises(ValueError, match=key) as err:
        trial_record(_trial(meta))
    assert "walk.csv" in str(err.value)


def test_process_refuses_a_bad_sidecar_before_any_filter(monkeypatch):
    import jaxmocap.pipeline as pl

    def never(*a, **k):  # pragma: no cover - reached only if the check came too late
        raise AssertionError("the orientation filter ran")

    monkeypatch.setattr(pl, "orient_trial", never, raising=False)
    monkeypatch.setattr(pl, "orientation_inputs", never, raising=False)
    with pytest.raises(ValueError, match="walk.csv: sidecar sensor_offset_m.foot_r"):
        pl.process(_trial({"sensor_offset_m": {"foot_r": [1.0]}}))
