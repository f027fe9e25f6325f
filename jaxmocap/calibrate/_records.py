"""Per-sensor calibration records as TOML files, and applying them to a trial.

One file per sensor unit (schema and recording protocols: ``calibration/README.md``)::

    format = "jaxmocap-sensor-calibration/1"
    sensor_id = "unit-07"
    date = 2026-12-13
    model = "MPU6050+HMC5883L"
    [acc]   bias = [3], matrix = [[3]x3], input_unit = "m/s^2"
    [gyr]   bias = [3], matrix = [[3]x3], g_sensitivity = [[3]x3], input_unit = "rad/s"
    [mag]   hard_iron = [3], soft_iron = [[3]x3], field_ut = 48.1, input_unit = "uT"
    [quality]  protocol = "ferraris", ... (fit residuals: numbers, strings, booleans)

``acc``, ``gyr`` and ``mag`` are each optional. Reading validates every key and raises a
``ValueError`` naming the file and the key.
"""

from __future__ import annotations

import dataclasses
import datetime as _dt
import json
import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import equinox as eqx
import jax.numpy as jnp
import numpy as np

from ._models import (
    AccCalibration,
    GyrCalibration,
    MagCalibration,
    apply_acc,
    apply_gyr,
    apply_mag,
)
from ._toml import read_toml, write_toml

__all__ = [
    "RECORD_FORMAT",
    "SensorRecord",
    "apply_calibration",
    "apply_record",
    "read_record",
    "read_records",
    "write_record",
]

RECORD_FORMAT = "jaxmocap-sensor-calibration/1"

_TOP = {"format", "sensor_id", "date", "model", "acc", "gyr", "mag", "quality", "notes"}
_SECTION_KEYS = {
    "acc": {"bias", "matrix", "input_unit"},
    "gyr": {"bias", "matrix", "g_sensitivity", "input_unit"},
    "mag": {"hard_iron", "soft_iron", "field_ut", "input_unit", "alignment"},
}
_DEFAULT_UNIT = {"acc": "m/s^2", "gyr": "rad/s", "mag": "uT"}


class SensorRecord(eqx.Module):
    """One sensor unit's calibration (a pytree: the models are leaves, the metadata static).

    Attributes:
        sensor_id: the unit's id (matches ``trial.meta["sensors"][placement]["id"]``).
        date: ISO date of the calibration session.
        model: sensor model / hardware name.
        acc, gyr, mag: the models, each optional.
        quality_json: the ``quality`` table as canonical JSON (read it through
            :attr:`quality`).
        notes: free text.
    """

    sensor_id: str = eqx.field(static=True)
    date: str = eqx.field(static=True, default="")
    model: str = eqx.field(static=True, default="")
    acc: AccCalibration | None = None
    gyr: GyrCalibration | None = None
    mag: MagCalibration | None = None
    quality_json: str = eqx.field(static=True, default="{}")
    notes: str = eqx.field(static=True, default="")

    @property
    def quality(self) -> dict[str, Any]:
        return json.loads(self.quality_json)

    @staticmethod
    def create(
        sensor_id: str,
        *,
        date: str | _dt.date = "",
        model: str = "",
        acc: AccCalibration | None = None,
        gyr: GyrCalibration | None = None,
        mag: MagCalibration | None = None,
        quality: Mapping[str, Any] | None = None,
        notes: str = "",
    ) -> SensorRecord:
        """Build a record (validated like a file, with ``<record>`` as the file name)."""
        rec = SensorRecord(
            sensor_id=str(sensor_id),
            date=date.isoformat() if isinstance(date, _dt.date) else str(date),
            model=str(model),
            acc=acc,
            gyr=gyr,
            mag=mag,
            quality_json=json.dumps(_clean_quality(dict(quality or {})), sort_keys=True),
            notes=str(notes),
        )
        return _parse(_to_toml_dict(rec), "<record>")


def _clean_quality(q: dict) -> dict:
    out = {}
    for k, v in q.items():
        if isinstance(v, np.generic | np.ndarray) or hasattr(v, "shape"):
            v = np.asarray(v).tolist()
        if isinstance(v, Mapping):
            v = _clean_quality(dict(v))
        out[str(k)] = v
    return out


def _err(path, key, msg):
    return ValueError(f"{path}: key {key!r}: {msg}")


def _vector(v, path, key):
    try:
        a = np.asarray(v, dtype=float)
    except (TypeError, ValueError):
        raise _err(path, key, f"expected a list of 3 numbers, got {v!r}") from None
    if a.shape != (3,):
        raise _err(path, key, f"expected a list of 3 numbers, got shape {a.shape}")
    if not np.all(np.isfinite(a)):
        raise _err(path, key, f"non-finite value in {v!r}")
    return a


def _matrix(v, path, key):
    try:
        a = np.asarray(v, dtype=float)
    except (TypeError, ValueError):
        raise _err(path, key, f"expected a 3x3 list of numbers, got {v!r}") from None
    if a.shape != (3, 3):
        raise _err(path, key, f"expected a 3x3 list of numbers, got shape {a.shape}")
    if not np.all(np.isfinite(a)):
        raise _err(path, key, "non-finite value")
    return a


def _invertible(a, path, key):
    c = np.linalg.cond(a)
    if not np.isfinite(c) or c > 1e8:
        raise _err(path, key, f"matrix is singular or ill-conditioned (cond = {c:.3g})")


def _unit(sec, name, path):
    u = sec.get("input_unit", _DEFAULT_UNIT[name])
    if not isinstance(u, str) or not u:
        raise _err(path, f"{name}.input_unit", f"expected a unit name string, got {u!r}")
    return u


def _table(d, name, path):
    sec = d[name]
    if not isinstance(sec, Mapping):
        raise _err(path, name, f"expected a table, got {type(sec).__name__}")
    extra = set(sec) - _SECTION_KEYS[name]
    if extra:
        raise _err(
            path,
            f"{name}.{sorted(extra)[0]}",
            f"unknown key (allowed: {sorted(_SECTION_KEYS[name])})",
        )
    return sec


def _need(sec, name, key, path):
    if key not in sec:
        raise _err(path, f"{name}.{key}", "missing")
    return sec[key]


def _parse(d: Mapping[str, Any], path) -> SensorRecord:
    if not isinstance(d, Mapping):
        raise ValueError(f"{path}: expected a TOML table at the top level")
    extra = set(d) - _TOP
    if extra:
        raise _err(path, sorted(extra)[0], f"unknown key (allowed: {sorted(_TOP)})")
    fmt = d.get("format", RECORD_FORMAT)
    if fmt != RECORD_FORMAT:
        raise _err(path, "format", f"expected {RECORD_FORMAT!r}, got {fmt!r}")
    sid = d.get("sensor_id")
    if not isinstance(sid, str) or not sid.strip():
        raise _err(path, "sensor_id", f"missing or not a non-empty string: {sid!r}")
    date = d.get("date", "")
    if isinstance(date, _dt.datetime):
        date = date.date()
    if isinstance(date, _dt.date):
        date = date.isoformat()
    elif not isinstance(date, str):
        raise _err(path, "date", f"expected a TOML date or ISO string, got {date!r}")
    elif date:
        try:
            _dt.date.fromisoformat(date)
        except ValueError:
            raise _err(path, "date", f"not an ISO date (YYYY-MM-DD): {date!r}") from None
    for k in ("model", "notes"):
        if k in d and not isinstance(d[k], str):
            raise _err(path, k, f"expected a string, got {d[k]!r}")
    acc = gyr = mag = None
    if "acc" in d:
        sec = _table(d, "acc", path)
        m = _matrix(_need(sec, "acc", "matrix", path), path, "acc.matrix")
        _invertible(m, path, "acc.matrix")
        acc = AccCalibration(
            bias=jnp.asarray(_vector(_need(sec, "acc", "bias", path), path, "acc.bias")),
            matrix=jnp.asarray(m),
            input_unit=_unit(sec, "acc", path),
        )
    if "gyr" in d:
        sec = _table(d, "gyr", path)
        m = _matrix(_need(sec, "gyr", "matrix", path), path, "gyr.matrix")
        _invertible(m, path, "gyr.matrix")
        gs = sec.get("g_sensitivity", np.zeros((3, 3)).tolist())
        gyr = GyrCalibration(
            bias=jnp.asarray(_vector(_need(sec, "gyr", "bias", path), path, "gyr.bias")),
            matrix=jnp.asarray(m),
            g_sensitivity=jnp.asarray(_matrix(gs, path, "gyr.g_sensitivity")),
            input_unit=_unit(sec, "gyr", path),
        )
    if "mag" in d:
        sec = _table(d, "mag", path)
        s = _matrix(_need(sec, "mag", "soft_iron", path), path, "mag.soft_iron")
        if not np.allclose(s, s.T, rtol=1e-9, atol=1e-12 * np.max(np.abs(s))):
            raise _err(path, "mag.soft_iron", "must be symmetric")
        if np.min(np.linalg.eigvalsh(s)) <= 0:
            raise _err(path, "mag.soft_iron", "must be positive definite")
        f = _need(sec, "mag", "field_ut", path)
        if isinstance(f, bool) or not isinstance(f, int | float) or not math.isfinite(f) or f <= 0:
            raise _err(path, "mag.field_ut", f"expected a positive number, got {f!r}")
        align = None
        if "alignment" in sec:
            align = _matrix(sec["alignment"], path, "mag.alignment")
            if not np.allclose(align @ align.T, np.eye(3), atol=1e-6) or np.linalg.det(align) <= 0:
                raise _err(path, "mag.alignment", "must be a rotation matrix")
        mag = MagCalibration(
            hard_iron=jnp.asarray(
                _vector(_need(sec, "mag", "hard_iron", path), path, "mag.hard_iron")
            ),
            soft_iron=jnp.asarray(s),
            field_ut=jnp.asarray(float(f)),
            input_unit=_unit(sec, "mag", path),
            alignment=None if align is None else jnp.asarray(align),
        )
    q = d.get("quality", {})
    if not isinstance(q, Mapping):
        raise _err(path, "quality", f"expected a table, got {type(q).__name__}")
    _check_quality(q, path, "quality")
    return SensorRecord(
        sensor_id=sid,
        date=date,
        model=str(d.get("model", "")),
        acc=acc,
        gyr=gyr,
        mag=mag,
        quality_json=json.dumps(dict(q), sort_keys=True, default=str),
        notes=str(d.get("notes", "")),
    )


def _check_quality(q, path, prefix):
    for k, v in q.items():
        key = f"{prefix}.{k}"
        if isinstance(v, Mapping):
            _check_quality(v, path, key)
        elif isinstance(v, list):
            for x in np.ravel(np.asarray(v, dtype=object)):
                if not isinstance(x, str | int | float | bool):
                    raise _err(path, key, f"list entries must be numbers or strings, got {x!r}")
        elif isinstance(v, float) and not math.isfinite(v):
            raise _err(path, key, f"non-finite value {v!r}")
        elif not isinstance(v, str | int | float | bool | _dt.date):
            raise _err(path, key, f"expected a number, string or boolean, got {v!r}")


def read_record(path: str | Path) -> SensorRecord:
    """Read and validate one TOML calibration record (stdlib ``tomllib``).

    Raises:
        ValueError: TOML syntax error, or a key that is missing, unknown or malformed; the
            message names the file and the key (``acc.matrix``, ``mag.soft_iron``, ...).
    """
    path = Path(path)
    return _parse(read_toml(path), path)


def read_records(folder: str | Path) -> dict[str, SensorRecord]:
    """All ``*.toml`` records of a folder, keyed by ``sensor_id`` (duplicates raise)."""
    out: dict[str, SensorRecord] = {}
    for p in sorted(Path(folder).glob("*.toml")):
        r = read_record(p)
        if r.sensor_id in out:
            raise ValueError(
                f"{p}: key 'sensor_id': {r.sensor_id!r} already defined in another file"
            )
        out[r.sensor_id] = r
    return out


def _to_toml_dict(rec: SensorRecord) -> dict[str, Any]:
    d: dict[str, Any] = {"format": RECORD_FORMAT, "sensor_id": rec.sensor_id}
    if rec.date:
        d["date"] = _dt.date.fromisoformat(rec.date) if _is_iso(rec.date) else rec.date
    if rec.model:
        d["model"] = rec.model
    if rec.notes:
        d["notes"] = rec.notes
    lst = lambda a: np.asarray(a, dtype=float).tolist()
    if rec.acc is not None:
        d["acc"] = {
            "bias": lst(rec.acc.bias),
            "matrix": lst(rec.acc.matrix),
            "input_unit": rec.acc.input_unit,
        }
    if rec.gyr is not None:
        d["gyr"] = {
            "bias": lst(rec.gyr.bias),
            "matrix": lst(rec.gyr.matrix),
            "g_sensitivity": lst(rec.gyr.g_sensitivity),
            "input_unit": rec.gyr.input_unit,
        }
    if rec.mag is not None:
        d["mag"] = {
            "hard_iron": lst(rec.mag.hard_iron),
            "soft_iron": lst(rec.mag.soft_iron),
            "field_ut": float(rec.mag.field_ut),
            "input_unit": rec.mag.input_unit,
        }
        if rec.mag.alignment is not None:
            d["mag"]["alignment"] = lst(rec.mag.alignment)
    q = rec.quality
    if q:
        d["quality"] = q
    return d


def _is_iso(s: str) -> bool:
    try:
        _dt.date.fromisoformat(s)
        return True
    except ValueError:
        return False


def write_record(path: str | Path, record: SensorRecord) -> Path:
    """Write a record as TOML (``tomli_w``); floats are written with full precision (repr)."""
    path = Path(path)
    d = _to_toml_dict(record)
    _parse(d, path)  # never write a file we could not read back
    return write_toml(path, d)


def apply_record(record: SensorRecord, sensor):
    """Calibrate one :class:`jaxmocap.SensorData` with a record (pure JAX per sample).

    Missing parts of the record leave that stream unchanged; the gyroscope's g-sensitivity
    uses the calibrated accelerometer.
    """
    acc = sensor.acc if record.acc is None else apply_acc(record.acc, sensor.acc)
    gyr = sensor.gyr if record.gyr is None else apply_gyr(record.gyr, sensor.gyr, acc)
    mag = sensor.mag
    if record.mag is not None and mag is not None:
        mag = apply_mag(record.mag, mag)
    return dataclasses.replace(sensor, acc=acc, gyr=gyr, mag=mag)


def apply_calibration(trial, records: Mapping[str, SensorRecord], *, strict: bool = False):
    """Apply calibration records to a :class:`jaxmocap.Trial`; returns a new trial.

    Each placement's record is found by the sensor id in the sidecar,
    ``trial.meta["sensors"][placement]["id"]``, else by the placement name itself. Placements
    without a record are left unchanged (``strict=True`` raises instead). The sidecar gains
    ``calibration = {placement: {"sensor_id", "date", "parts"[, "mag_aligned"]}}``
    (``mag_aligned``: the record's magnetometer has an alignment). Input units are read from
    the sidecar ``units`` (``{"acc": "a.u.", ...}`` for all placements, or
    ``{placement: {"acc": ...}}``; default m/s², rad/s, µT) and must equal each record part's
    ``input_unit``; where the sidecar has ``units``, the calibrated placement's entry becomes SI.

    Raises:
        ValueError: a placement was calibrated already (sidecar ``calibration``), a record's
            ``input_unit`` disagrees with the trial's ``units``, or (``strict``) no record.
    """
    meta = trial.meta
    sensors_meta = meta.get("sensors", {}) or {}
    done = meta.get("calibration", {}) or {}
    units = dict(meta.get("units", {}) or {})
    new_sensors = dict(trial.sensors)
    applied = dict(done)
    for placement, sensor in trial.sensors.items():
        sid = (sensors_meta.get(placement) or {}).get("id")
        rec = records.get(sid) if sid is not None else None
        if rec is None:
            rec = records.get(placement)
        if rec is None:
            if strict:
                raise ValueError(
                    f"apply_calibration: no record for placement {placement!r} (sensor id {sid!r})"
                )
            continue
        if placement in done:
            raise ValueError(
                f"apply_calibration: placement {placement!r} is already calibrated "
                f"(record {done[placement].get('sensor_id')!r})"
            )
        held = _placement_units(units, placement)
        parts = []
        for part in ("acc", "gyr", "mag"):
            model = getattr(rec, part)
            if model is None or (part == "mag" and sensor.mag is None):
                continue
            if model.input_unit != held[part]:
                raise ValueError(
                    f"apply_calibration: record {rec.sensor_id!r} {part}.input_unit is "
                    f"{model.input_unit!r} but trial placement {placement!r} holds {part} in "
                    f"{held[part]!r} (sidecar 'units')"
                )
            parts.append(part)
        new_sensors[placement] = apply_record(rec, sensor)
        applied[placement] = {"sensor_id": rec.sensor_id, "date": rec.date, "parts": parts}
        if "mag" in parts:  # the magnetometer's axes turned onto the inertial ones, or not
            applied[placement]["mag_aligned"] = (
                rec.mag is not None and rec.mag.alignment is not None
            )
        if units:
            held.update({part: _DEFAULT_UNIT[part] for part in parts})
            units[placement] = held
    out = dataclasses.replace(trial, sensors=new_sensors)
    return out.with_meta(calibration=applied, **({"units": units} if units else {}))


def _placement_units(units: Mapping[str, Any], placement: str) -> dict[str, str]:
    """Units a placement holds: ``units[placement][part]``, else ``units[part]``, else SI."""
    own = units.get(placement)
    own = own if isinstance(own, Mapping) else {}
    top = {k: v for k, v in units.items() if isinstance(v, str)}
    return {k: str(own.get(k, top.get(k, d))) for k, d in _DEFAULT_UNIT.items()}
