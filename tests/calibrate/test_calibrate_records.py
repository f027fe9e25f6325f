"""TOML calibration records: round trip, every validation error naming file and key, and
applying records to a trial by sensor id."""

from __future__ import annotations

import datetime as dt

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxmocap import Trial
from jaxmocap import calibrate as cal


def _record(sensor_id="unit-07", unit="m/s^2"):
    rng = np.random.default_rng(0)
    a = np.eye(3) + 0.01 * rng.standard_normal((3, 3))
    s = np.eye(3) + 0.02 * np.array([[1, 0.3, 0], [0.3, -1, 0.1], [0, 0.1, 0.5]])
    return cal.SensorRecord.create(
        sensor_id,
        date=dt.date(2026, 12, 13),
        model="MPU6050+HMC5883L",
        acc=cal.AccCalibration(
            bias=jnp.array([0.1, -0.2, 0.05]), matrix=jnp.asarray(a), input_unit=unit
        ),
        gyr=cal.GyrCalibration(
            bias=jnp.array([0.01, 0.02, -0.03]),
            matrix=jnp.asarray(np.eye(3) * 1.01),
            g_sensitivity=jnp.asarray(1e-4 * rng.standard_normal((3, 3))),
        ),
        mag=cal.MagCalibration(
            hard_iron=jnp.array([12.0, -3.0, 7.5]),
            soft_iron=jnp.asarray(s),
            field_ut=jnp.asarray(48.2),
        ),
        quality={
            "protocol": "ferraris+mag_sweep",
            "gravity_norm_rms_m_s2": 0.012,
            "mag": {"norm_rel_std_before": 0.136, "norm_rel_std_after": 0.0046},
        },
        notes="bench test",
    )


def test_round_trip_is_exact(tmp_path):
    rec = _record()
    p = cal.write_record(tmp_path / "unit-07.toml", rec)
    text = p.read_text()
    assert 'sensor_id = "unit-07"' in text and "date = 2026-12-13" in text
    back = cal.read_record(p)
    assert back.sensor_id == "unit-07" and back.date == "2026-12-13"
    assert back.model == rec.model and back.notes == rec.notes
    assert back.quality == rec.quality
    for part, fields in [
        ("acc", ("bias", "matrix")),
        ("gyr", ("bias", "matrix", "g_sensitivity")),
        ("mag", ("hard_iron", "soft_iron", "field_ut")),
    ]:
        for f in fields:
            np.testing.assert_array_equal(
                getattr(getattr(back, part), f),
                getattr(getattr(rec, part), f),
                err_msg=f"{part}.{f}",
            )
    recs = cal.read_records(tmp_path)
    assert list(recs) == ["unit-07"]


def test_optional_parts_and_defaults(tmp_path):
    p = tmp_path / "acc_only.toml"
    p.write_text('sensor_id = "a1"\n[acc]\nbias = [0, 0, 0]\nmatrix = [[1,0,0],[0,1,0],[0,0,1]]\n')
    r = cal.read_record(p)
    assert r.gyr is None and r.mag is None and r.acc.input_unit == "m/s^2"
    p.write_text('sensor_id = "g1"\n[gyr]\nbias = [0, 0, 0]\nmatrix = [[1,0,0],[0,1,0],[0,0,1]]\n')
    np.testing.assert_array_equal(cal.read_record(p).gyr.g_sensitivity, np.zeros((3, 3)))


GOOD_ACC = "[acc]\nbias = [0, 0, 0]\nmatrix = [[1,0,0],[0,1,0],[0,0,1]]\n"
GOOD_MAG_HEAD = "[mag]\nhard_iron = [0, 0, 0]\n"
ID = 'sensor_id = "s"\n'

BAD = [
    ("", "sensor_id", "missing"),
    ('sensor_id = ""\n', "sensor_id", "non-empty"),
    (ID + "colour = 3\n", "colour", "unknown key"),
    (ID + 'format = "other/2"\n', "format", "expected"),
    (ID + 'date = "13.12.2026"\n', "date", "ISO"),
    (ID + "date = 5\n", "date", "date"),
    (ID + "model = 5\n", "model", "string"),
    (ID + "acc = 3\n", "acc", "table"),
    (ID + "[acc]\nbias = [0, 0, 0]\n", "acc.matrix", "missing"),
    (ID + "[acc]\nmatrix = [[1,0,0],[0,1,0],[0,0,1]]\n", "acc.bias", "missing"),
    (ID + "[acc]\nbias = [0, 0]\nmatrix = [[1,0,0],[0,1,0],[0,0,1]]\n", "acc.bias", "3 numbers"),
    (ID + '[acc]\nbias = [0, "x", 0]\nmatrix = [[1,0,0],[0,1,0],[0,0,1]]\n', "acc.bias", "3"),
    (
        ID + "[acc]\nbias = [0, nan, 0]\nmatrix = [[1,0,0],[0,1,0],[0,0,1]]\n",
        "acc.bias",
        "non-finite",
    ),
    (ID + "[acc]\nbias = [0, 0, 0]\nmatrix = [[1,0,0],[0,1,0]]\n", "acc.matrix", "3x3"),
    (
        ID + "[acc]\nbias = [0, 0, 0]\nmatrix = [[1,0,0],[0,1,0],[0,0,inf]]\n",
        "acc.matrix",
        "non-finite",
    ),
    (
        ID + "[acc]\nbias = [0, 0, 0]\nmatrix = [[1,0,0],[2,0,0],[0,0,1]]\n",
        "acc.matrix",
        "singular",
    ),
    (ID + GOOD_ACC.replace("[acc]\n", "[acc]\nscale = 1\n"), "acc.scale", "unknown key"),
    (ID + GOOD_ACC.replace("[acc]\n", "[acc]\ninput_unit = 3\n"), "acc.input_unit", "unit"),
    (
        ID
        + "[gyr]\nbias = [0, 0, 0]\nmatrix = [[1,0,0],[0,1,0],[0,0,1]]\ng_sensitivity = [1, 2]\n",
        "gyr.g_sensitivity",
        "3x3",
    ),
    (ID + "[gyr]\nmatrix = [[1,0,0],[0,1,0],[0,0,1]]\n", "gyr.bias", "missing"),
    (
        ID + GOOD_MAG_HEAD + "soft_iron = [[1,0.1,0],[0,1,0],[0,0,1]]\nfield_ut = 48.0\n",
        "mag.soft_iron",
        "symmetric",
    ),
    (
        ID + GOOD_MAG_HEAD + "soft_iron = [[1,0,0],[0,-1,0],[0,0,1]]\nfield_ut = 48.0\n",
        "mag.soft_iron",
        "positive definite",
    ),
    (
        ID + GOOD_MAG_HEAD + "soft_iron = [[1,0,0],[0,1,0],[0,0,1]]\nfield_ut = -2.0\n",
        "mag.field_ut",
        "positive",
    ),
    (
        ID + GOOD_MAG_HEAD + "soft_iron = [[1,0,0],[0,1,0],[0,0,1]]\nfield_ut = true\n",
        "mag.field_ut",
        "positive",
    ),
    (ID + GOOD_MAG_HEAD + "soft_iron = [[1,0,0],[0,1,0],[0,0,1]]\n", "mag.field_ut", "missing"),
    (
        ID + "[mag]\nsoft_iron = [[1,0,0],[0,1,0],[0,0,1]]\nfield_ut = 4\n",
        "mag.hard_iron",
        "missing",
    ),
    (ID + "quality = 3\n", "quality", "table"),
    (ID + "[quality]\nrms = nan\n", "quality.rms", "non-finite"),
    (ID + "[quality]\nruns = [{a = 1}]\n", "quality.runs", "list entries"),
]


@pytest.mark.parametrize("text,key,words", BAD, ids=[b[1] + ":" + b[2] for b in BAD])
def test_every_validation_error_names_file_and_key(tmp_path, text, key, words):
    p = tmp_path / "bad_record.toml"
    p.write_text(text)
    with pytest.raises(ValueError) as e:
        cal.read_record(p)
    msg = str(e.value)
    assert "bad_record.toml" in msg and f"'{key}'" in msg and words in msg, msg


def test_toml_syntax_error_and_duplicate_ids(tmp_path):
    p = tmp_path / "broken.toml"
    p.write_text('sensor_id = "x\n')
    with pytest.raises(ValueError, match="broken.toml: not valid TOML"):
        cal.read_record(p)
    p.unlink()
    cal.write_record(tmp_path / "a.toml", _record("same"))
    cal.write_record(tmp_path / "b.toml", _record("same"))
    with pytest.raises(ValueError, match="b.toml: key 'sensor_id'"):
        cal.read_records(tmp_path)


def test_create_validates_too():
    with pytest.raises(ValueError, match="<record>: key 'acc.matrix'"):
        cal.SensorRecord.create(
            "x", acc=cal.AccCalibration(bias=jnp.zeros(3), matrix=jnp.zeros((3, 3)))
        )


def _trial(n=50, mag=True, meta=None):
    rng = np.random.default_rng(1)
    s = {}
    for p in ("thigh_l", "foot_l"):
        s[p] = {
            "acc": rng.standard_normal((n, 3)),
            "gyr": rng.standard_normal((n, 3)),
            "mag": rng.standard_normal((n, 3)) * 40 if mag else None,
        }
    return Trial.from_arrays(np.arange(n) / 100.0, s, meta=meta or {})


def test_apply_calibration_by_sensor_id_and_by_placement():
    rec = _record("unit-07")
    tr = _trial(meta={"sensors": {"thigh_l": {"id": "unit-07"}}})
    out = cal.apply_calibration(tr, {"unit-07": rec})
    s = tr.sensors["thigh_l"]
    a = (np.asarray(s.acc) - np.asarray(rec.acc.bias)) @ np.asarray(rec.acc.matrix).T
    w = (
        np.asarray(s.gyr) - np.asarray(rec.gyr.bias) - a @ np.asarray(rec.gyr.g_sensitivity).T
    ) @ np.asarray(rec.gyr.matrix).T
    m = (np.asarray(s.mag) - np.asarray(rec.mag.hard_iron)) @ np.asarray(rec.mag.soft_iron).T
    np.testing.assert_allclose(out.sensors["thigh_l"].acc, a, rtol=1e-12)
    np.testing.assert_allclose(out.sensors["thigh_l"].gyr, w, rtol=1e-12)
    np.testing.assert_allclose(out.sensors["thigh_l"].mag, m, rtol=1e-12)
    # the other placement had no record: untouched
    np.testing.assert_array_equal(out.sensors["foot_l"].acc, tr.sensors["foot_l"].acc)
    assert out.meta["calibration"] == {
        "thigh_l": {
            "sensor_id": "unit-07",
            "date": "2026-12-13",
            "parts": ["acc", "gyr", "mag"],
            "mag_aligned": False,
        }
    }
    with pytest.raises(ValueError, match="already calibrated"):
        cal.apply_calibration(out, {"unit-07": rec})
    with pytest.raises(ValueError, match="no record for placement 'foot_l'"):
        cal.apply_calibration(tr, {"unit-07": rec}, strict=True)
    # keyed by placement name (no sidecar ids)
    out2 = cal.apply_calibration(_trial(), {"foot_l": rec})
    assert list(out2.meta["calibration"]) == ["foot_l"]
    # a 6-axis trial: the record's magnetometer part is skipped
    out3 = cal.apply_calibration(_trial(mag=False), {"foot_l": rec})
    assert out3.meta["calibration"]["foot_l"]["parts"] == ["acc", "gyr"]
    assert out3.sensors["foot_l"].mag is None


def test_apply_calibration_units_checked_and_updated():
    raw = _record("u", unit="a.u.")
    tr = _trial(meta={"units": {"acc": "a.u.", "gyr": "rad/s"}})
    out = cal.apply_calibration(tr, {"thigh_l": raw})
    assert out.meta["units"]["thigh_l"]["acc"] == "m/s^2"
    # foot_l still holds counts: a record expecting m/s^2 is refused
    with pytest.raises(
        ValueError, match=r"acc.input_unit is 'm/s\^2' but trial placement 'foot_l'"
    ):
        cal.apply_calibration(out, {"foot_l": _record("v")})
    with pytest.raises(ValueError, match="'a.u.'"):
        cal.apply_calibration(_trial(), {"thigh_l": raw})


def test_apply_record_is_jittable_and_vmaps_over_sensors():
    rec = _record()
    tr = _trial()
    s = tr.sensors["thigh_l"]
    f = jax.jit(cal.apply_record)
    out = f(rec, s)
    np.testing.assert_allclose(out.acc, cal.apply_record(rec, s).acc, rtol=1e-13)
    stacked = jax.tree_util.tree_map(
        lambda a, b: jnp.stack([a, b]), tr.sensors["thigh_l"], tr.sensors["foot_l"]
    )
    recs = jax.tree_util.tree_map(lambda a: jnp.stack([a, a]), rec)
    both = jax.vmap(cal.apply_record)(recs, stacked)
    np.testing.assert_allclose(
        both.gyr[1], cal.apply_record(rec, tr.sensors["foot_l"]).gyr, rtol=1e-12
    )
