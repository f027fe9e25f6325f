"""Reader for the imucal example Ferraris calibration sessions (mad-lab-fau/imucal, MIT).

Two layouts (see the dataset's ``SOURCE.md``):

- ``example_ferraris_session.csv``: one continuous recording, columns ``n_samples, gyr_x..z``
  (deg/s), ``acc_x..z`` (m/s²), 102.4 Hz; its sections (``x_p .. z_rot``, sample ranges with
  the end exclusive) are in ``example_ferraris_session_list.json`` beside it.
- ``annotated_session.csv``: already cut into sections (columns ``part, samples, acc_x..z,
  gyr_x..z``), raw ADC counts, 204.8 Hz; rows are sorted back into recording order by
  ``samples``.

The trial has one placement, ``"imu"``; axes are the device axes. Converted units: gyroscope
deg/s → rad/s; raw counts stay counts and the sidecar says so (``units = {"acc": "a.u.",
"gyr": "a.u."}``), which is what a calibration record for that unit expects as input.
Sidecar: ``sampling_rate_hz``, ``sections`` (name → ``[start, end)``), ``units``,
``sensors = {"imu": {"id": ...}}``, ``source``.
"""

from __future__ import annotations

import csv
import json
import math
from collections.abc import Mapping
from pathlib import Path

import jax.numpy as jnp
import numpy as np

from ..._trial import Trial

__all__ = ["read_expected", "read_session"]

_SECTIONS = ("x_p", "x_a", "y_p", "y_a", "z_p", "z_a", "x_rot", "y_rot", "z_rot")
_FIELDS = ("K_a", "R_a", "b_a", "K_g", "R_g", "K_ga", "b_g")


def _float(path, row_i, col, v):
    try:
        x = float(v)
    except ValueError:
        raise ValueError(f"{path}: row {row_i}, column {col!r}: not a number: {v!r}") from None
    if not math.isfinite(x):
        raise ValueError(f"{path}: row {row_i}, column {col!r}: non-finite value {v!r}")
    return x


def _read_csv(path: Path):
    with path.open(newline="") as f:
        rows = list(csv.reader(f))
    if not rows:
        raise ValueError(f"{path}: empty file")
    return rows[0], rows[1:]


def _sections_from(sections, path: Path, n: int) -> dict[str, list[int]]:
    if sections is None:
        cand = path.with_name(path.stem + "_list.json")
        if not cand.exists():
            return {}
        sections = cand
    if isinstance(sections, str | Path):
        src = Path(sections)
        with src.open() as f:
            sections = json.load(f)
    else:
        src = "sections"
    out = {}
    for name, rng in dict(sections).items():
        if name not in _SECTIONS:
            raise ValueError(f"{src}: section {name!r}: unknown, expected one of {_SECTIONS}")
        if isinstance(rng, Mapping):
            if "start" not in rng or "end" not in rng:
                raise ValueError(f"{src}: section {name!r}: needs 'start' and 'end'")
            a, b = int(rng["start"]), int(rng["end"])
        else:
            a, b = (int(v) for v in rng)
        if not 0 <= a < b <= n:
            raise ValueError(f"{src}: section {name!r}: range [{a}, {b}) outside [0, {n}]")
        out[name] = [a, b]
    return out


def read_session(
    path: str | Path,
    *,
    sections: str | Path | Mapping | None = None,
    sampling_rate_hz: float | None = None,
    sensor_id: str | None = None,
    placement: str = "imu",
) -> Trial:
    """Read an imucal Ferraris session as a one-placement (``"imu"``) :class:`Trial`.

    Args:
        path: ``example_ferraris_session.csv``-style (continuous, converted units) or
            ``annotated_session.csv``-style (``part`` column, raw counts).
        sections: for the continuous layout, a section-list JSON path or a mapping
            ``name -> {"start", "end"}`` / ``[start, end]``; default the ``<stem>_list.json``
            beside the file. Ignored for the annotated layout (its ``part`` column is used).
        sampling_rate_hz: default 102.4 (continuous) / 204.8 (annotated), the rates imucal's
            own example and test use.
        sensor_id: id put in the sidecar ``sensors`` entry (default ``"imucal:<stem>"``).
        placement: the sensor's name (default ``"imu"``); a lower-body name such as
            ``"pelvis"`` lets the trial go through :func:`jaxmocap.io.write_trial` and
            ``jaxmocap process`` (orientation only: a calibration session is no walk).

    Raises:
        ValueError: unknown layout, non-numeric cell (names row and column), bad sections.
    """
    path = Path(path)
    header, rows = _read_csv(path)
    sid = sensor_id or f"imucal:{path.stem}"
    if header[:1] == ["part"]:
        need = ["part", "samples", "acc_x", "acc_y", "acc_z", "gyr_x", "gyr_y", "gyr_z"]
        if header != need:
            raise ValueError(f"{path}: expected columns {need}, got {header}")
        part = [r[0] for r in rows]
        for i, p in enumerate(part):
            if p not in _SECTIONS:
                raise ValueError(f"{path}: row {i + 2}, column 'part': unknown section {p!r}")
        idx = np.array([int(_float(path, i + 2, "samples", r[1])) for i, r in enumerate(rows)])
        data = np.array(
            [
                [_float(path, i + 2, header[j], r[j]) for j in range(2, 8)]
                for i, r in enumerate(rows)
            ]
        )
        order = np.argsort(idx, kind="stable")
        idx, data = idx[order], data[order]
        part = [part[i] for i in order]
        if np.any(np.diff(idx) <= 0):
            raise ValueError(f"{path}: column 'samples': duplicate sample numbers")
        rate = 204.8 if sampling_rate_hz is None else float(sampling_rate_hz)
        secs: dict[str, list[int]] = {}
        for i, p in enumerate(part):
            if p in secs and secs[p][1] != i:
                raise ValueError(f"{path}: section {p!r} is not contiguous in recording order")
            secs[p] = [secs[p][0] if p in secs else i, i + 1]
        acc, gyr = data[:, 0:3], data[:, 3:6]
        units = {"acc": "a.u.", "gyr": "a.u."}
        time_s = idx / rate
    else:
        need = ["n_samples", "gyr_x", "gyr_y", "gyr_z", "acc_x", "acc_y", "acc_z"]
        if header != need:
            raise ValueError(
                f"{path}: expected columns {need} or an annotated session, got {header}"
            )
        data = np.array(
            [[_float(path, i + 2, header[j], r[j]) for j in range(7)] for i, r in enumerate(rows)]
        )
        idx = data[:, 0].astype(np.int64)
        if np.any(np.diff(idx) <= 0):
            raise ValueError(f"{path}: column 'n_samples': not strictly increasing")
        rate = 102.4 if sampling_rate_hz is None else float(sampling_rate_hz)
        gyr = np.radians(data[:, 1:4])
        acc = data[:, 4:7]
        units = {"acc": "m/s^2", "gyr": "rad/s"}
        secs = _sections_from(sections, path, len(idx))
        time_s = (idx - idx[0]) / rate
    meta = {
        "sampling_rate_hz": rate,
        "sections": secs,
        "units": units,
        "sensors": {placement: {"id": sid}},
        "source": {"dataset": "imucal-ferraris-calibration", "file": path.name},
    }
    return Trial.from_arrays(
        jnp.asarray(time_s),
        {placement: {"acc": jnp.asarray(acc), "gyr": jnp.asarray(gyr)}},
        meta=meta,
    )


def read_expected(path: str | Path):
    """Read an imucal calibration JSON (format 2.0 or the legacy one) as a ``FerrarisResult``.

    imucal writes ``K_g`` for gyroscope output in deg/s; it is converted to jaxmocap's rad/s
    (``K_g * 180 / pi``: input units per rad/s). ``R_a, R_g, K_ga, b_a, b_g, K_a`` are unit-free
    with respect to that choice and kept as written. The input units come from
    ``from_acc_unit`` / ``from_gyr_unit`` (``"a.u."`` for raw counts; the legacy format has none
    and is taken as ``"a.u."``).

    Raises:
        ValueError: not a Ferraris calibration, a missing field, or a wrong shape (named).
    """
    from ...calibrate._ferraris import FerrarisResult

    path = Path(path)
    with path.open() as f:
        d = json.load(f)
    if d.get("cal_type", "Ferraris") not in ("Ferraris", "Turntable"):
        raise ValueError(f"{path}: key 'cal_type': expected 'Ferraris', got {d.get('cal_type')!r}")
    gyr_unit = d.get("gyr_unit", d.get("gyro_unit", "deg/s"))
    if gyr_unit not in ("deg/s", "rad/s"):
        raise ValueError(f"{path}: key 'gyr_unit': unsupported {gyr_unit!r}")
    vals = {}
    for k in _FIELDS:
        if k not in d:
            raise ValueError(f"{path}: key {k!r}: missing")
        a = np.asarray(d[k], dtype=float)
        want = (3,) if k.startswith("b_") else (3, 3)
        if a.shape != want:
            raise ValueError(f"{path}: key {k!r}: expected shape {want}, got {a.shape}")
        vals[k] = jnp.asarray(a)
    if gyr_unit == "deg/s":
        vals["K_g"] = vals["K_g"] * (180.0 / math.pi)
    return FerrarisResult(
        **vals,
        n_samples=jnp.zeros((9,), jnp.int32),
        acc_input_unit=_unit(d.get("from_acc_unit")),
        gyr_input_unit=_unit(d.get("from_gyr_unit")),
    )


def _unit(u):
    return {None: "a.u.", "m/s^2": "m/s^2", "deg/s": "deg/s", "rad/s": "rad/s"}.get(u, str(u))
