"""Reading trial files in the ``jaxmocap-trial/1`` format (CSV or Parquet + JSON).

One row per sample, one column per channel (``jaxmocap/docs/pages/trial-format.md``):

- ``time_s`` — seconds, strictly increasing;
- ``<P>_acc_x .. _z`` (m/s², specific force), ``<P>_gyr_x .. _z`` (rad/s) and optionally
  ``<P>_mag_x .. _z`` (µT) for any subset of the placements ``pelvis, thigh_l, shank_l, foot_l,
  thigh_r, shank_r, foot_r`` (other names only with ``strict=False``);
- optionally ``<P>_valid`` (0/1): the sensor's mask, written only where some sample is invalid,
  so that masks survive a round trip (read and written here);
- reference columns ``ref_*`` grouped by the rule in :mod:`jaxmocap._trial`:
  ``ref_<n>_x_m, _y_m, _z_m`` → ``reference["<n>_m"]`` ``(T, 3)``; ``ref_<n>_qw .. _qz`` →
  ``reference["<n>_q"]`` ``(T, 4)``; any other ``ref_<n>`` → ``reference["<n>"]`` ``(T,)``.

The sidecar ``<stem>.json`` holds the metadata (``format: "jaxmocap-trial/1"``, rate, subject,
sensor-to-segment rotations, route); Parquet files also carry it in their schema metadata.

Reading is vectorised (``pyarrow.csv`` / ``pyarrow.parquet`` into float64 columns, NumPy
checks). Structural problems raise :class:`TrialFormatError` naming the file, column and row;
problems in the data (gaps, jitter, non-finite runs, implausible units) never raise by default:
they are listed in a :class:`TrialReport`, and :func:`read_trial` emits them as one
:class:`TrialWarning`. Rows are numbered from 0 over the data rows (the first row under the CSV
header is row 0, which is CSV line 2).

The format's pieces live beside this reader, one each: the column schema
(:mod:`._trial_schema`), table reading (:mod:`._trial_tables`), the sidecar
(:mod:`._trial_sidecar`), units (:mod:`._trial_units`), resampling (:mod:`._trial_resample`),
the findings (:mod:`._trial_issues`) and the writer (:mod:`._trial_writer`).
"""

from __future__ import annotations

import warnings
from collections.abc import Mapping
from pathlib import Path
from typing import Literal

import jax
import numpy as np

from .._trial import TRIAL_FORMAT, Trial
from ._trial_issues import (
    MAX_RUNS_LISTED,
    TrialFormatError,
    TrialIssue,
    TrialReport,
    TrialWarning,
    _run_issues,
    _runs,
)
from ._trial_resample import _bracket, _fill_nonfinite, _is_integer_like, _lerp, _nearest, _slerp
from ._trial_schema import _KINDS, _parse_schema, _Schema
from ._trial_sidecar import _read_sidecar
from ._trial_tables import _detect_format, _read_csv, _read_parquet, _stem_path
from ._trial_units import _check_units_arg, _detect_units, _unit_factor

__all__ = ["read_trial", "read_trial_with_report"]


GAP_FACTOR = 1.5


"""An interval longer than this many median sample periods is a gap."""


JITTER_TOL = 0.1


"""An interval deviating from the median period by more than this fraction is non-uniform."""


def _precision_issue(file: str, t: np.ndarray, med: float, x64: bool) -> TrialIssue | None:
    """With ``jax_enable_x64`` off the trial's arrays become float32: say so when the time
    base then loses more than 0.1 % of a sample period."""
    if x64 or not np.isfinite(med):
        return None
    res = float(np.spacing(np.float32(np.abs(t).max())))
    if res <= 1e-3 * med:
        return None
    return TrialIssue(
        "precision",
        file,
        "time_s",
        (0, t.size - 1),
        f"jax_enable_x64 is off, so time_s is held as float32: its resolution at "
        f"t={np.abs(t).max():.6g} s is {res:.3g} s, {res / med:.2%} of the sample period",
        "jax.config.update('jax_enable_x64', True) before reading",
    )


def _time_column(
    file: str, block: np.ndarray, schema: _Schema, units: Mapping[str, str] | None
) -> tuple[np.ndarray, np.ndarray]:
    """``time_s`` in seconds and its intervals; raises on empty, non-finite, duplicated or
    decreasing time (naming the rows)."""
    if block.shape[0] == 0:
        raise TrialFormatError(f"{file}: no data rows")
    t = block[:, schema.time]
    if (f := _unit_factor(units, "", "time")) != 1.0:
        t = t * f
    bad_t = ~np.isfinite(t)
    if bad_t.any():
        r = np.flatnonzero(bad_t)
        raise TrialFormatError(
            f"{file}: column 'time_s', row {r[0]}: time is empty or not finite "
            f"({r.size} such rows{', e.g. ' + str(r[:5].tolist()) if r.size > 1 else ''})"
        )
    dt = np.diff(t)
    bad_dt = dt <= 0
    if bad_dt.any():
        r = np.flatnonzero(bad_dt)
        details = ", ".join(
            f"row {i}->{i + 1}: {t[i]!r} then {t[i + 1]!r}"
            f" ({'duplicated' if t[i + 1] == t[i] else 'decreasing'})"
            for i in r[:5]
        )
        raise TrialFormatError(
            f"{file}: column 'time_s' is not strictly increasing at {r.size} place(s): {details}"
            f"{' ...' if r.size > 5 else ''}"
        )

    return t, dt


def _sampling_issues(
    file: str,
    t: np.ndarray,
    dt: np.ndarray,
    units: Mapping[str, str] | None,
    meta: dict,
    on_gap: str,
) -> tuple[np.ndarray, float, float, list[TrialIssue]]:
    """The sample period (median interval), the rate, the gaps (``(T-1,)`` bool) and the
    findings about the time base: a period that looks like milliseconds, gaps, jitter, float32
    resolution, a sidecar rate that disagrees. Raises on a gap with ``on_gap="raise"``."""
    n_rows = t.shape[0]
    issues: list[TrialIssue] = []
    med = float(np.median(dt)) if dt.size else float("nan")
    rate = 1.0 / med if dt.size else float("nan")
    if dt.size and med > 0.5 and not (units and "time" in units):
        issues.append(
            TrialIssue(
                "units",
                file,
                "time_s",
                (0, n_rows - 1),
                f"median sample period is {med:.4g} s ({rate:.4g} Hz), slow for an IMU: "
                "time_s is probably in milliseconds; read as seconds",
                "units={'time': 'ms'}",
            )
        )
    gap = dt > GAP_FACTOR * med if dt.size else np.zeros(0, bool)
    for i in np.flatnonzero(gap)[:MAX_RUNS_LISTED]:
        missing = int(np.round(dt[i] / med)) - 1
        issues.append(
            TrialIssue(
                "gap",
                file,
                "time_s",
                (int(i), int(i) + 1),
                f"gap of {dt[i]:.6g} s between t={t[i]:.6g} and t={t[i + 1]:.6g} s "
                f"(about {missing} missing samples at {rate:.6g} Hz); kept as recorded: no "
                "samples inserted, the filters step across it",
                "on_gap='fill' or resample_hz=...",
            )
        )
    if gap.sum() > MAX_RUNS_LISTED:
        rest = np.flatnonzero(gap)[MAX_RUNS_LISTED:]
        issues.append(
            TrialIssue(
                "gap",
                file,
                "time_s",
                (int(rest[0]), int(rest[-1]) + 1),
                f"and {rest.size} more gaps",
            )
        )
    if on_gap == "raise" and gap.any():
        g = [w for w in issues if w.kind == "gap"]
        raise TrialFormatError("; ".join(str(w) for w in g[:5]))
    jitter = (np.abs(dt - med) > JITTER_TOL * med) & ~gap if dt.size else gap
    if jitter.any():
        r = np.flatnonzero(jitter)
        rel = np.abs(dt[~gap] - med) / med
        issues.append(
            TrialIssue(
                "non_uniform",
                file,
                "time_s",
                (int(r[0]), int(r[-1]) + 1),
                f"{r.size} sample intervals deviate more than {JITTER_TOL:.0%} from the median "
                f"period {med:.6g} s (worst {rel.max():.1%}, between rows {r[:5].tolist()}"
                f"{'...' if r.size > 5 else ''}); time stamps used as recorded",
                "resample_hz=...",
            )
        )
    if (w := _precision_issue(file, t, med, bool(jax.config.jax_enable_x64))) is not None:
        issues.append(w)
    side_rate = meta.get("sampling_rate_hz")
    if side_rate and np.isfinite(rate) and abs(float(side_rate) - rate) > 0.01 * rate:
        issues.append(
            TrialIssue(
                "sampling_rate",
                file,
                "time_s",
                (0, n_rows - 1),
                f"sidecar says sampling_rate_hz={side_rate}, time_s gives {rate:.6g} Hz; "
                "time_s used",
            )
        )

    return gap, med, rate, issues


def _sensor_arrays(
    file: str,
    names: list[str],
    block: np.ndarray,
    schema: _Schema,
    units: Mapping[str, str] | None,
    t: np.ndarray,
    sampling_rate_hz: float,
) -> tuple[dict[str, dict[str, np.ndarray | None]], dict[str, np.ndarray], list[TrialIssue]]:
    """Each placement's ``acc``/``gyr``/``mag`` ``(T, 3)`` in SI units, its validity mask
    ``(T,)``, and the findings: non-finite runs (masked and interpolated; a magnetometer with
    no finite sample dropped), bad ``<P>_valid`` cells (raise), implausible units."""
    n_rows = t.shape[0]
    issues: list[TrialIssue] = []
    sensors: dict[str, dict[str, np.ndarray | None]] = {}
    masks: dict[str, np.ndarray] = {}
    for p, kinds in schema.sensors.items():
        mask = np.ones(n_rows, bool)
        arrays: dict[str, np.ndarray | None] = {}
        for k in _KINDS:
            if k not in kinds:
                arrays[k] = None
                continue
            x = block[:, kinds[k]]
            if (f := _unit_factor(units, p, k)) != 1.0:
                x *= f
            fin = np.isfinite(x)
            if fin.all():  # the common case: skip the per-axis work
                arrays[k] = x
                continue
            for a, ci in enumerate(kinds[k]):
                if not fin[:, a].all():
                    what = (
                        "empty or non-finite cells: sensor masked invalid there, values "
                        "interpolated in time"
                        if k != "mag"
                        else "empty or non-finite cells: values interpolated in time (mask "
                        "unchanged: magnetometers often run slower)"
                    )
                    issues += _run_issues(file, names[ci], _runs(~fin[:, a]), "nonfinite", what)
            if k == "mag" and not fin.any():
                arrays[k] = None
                issues.append(
                    TrialIssue(
                        "nonfinite",
                        file,
                        f"{p}_mag_*",
                        (0, n_rows - 1),
                        "magnetometer has no finite sample; read as a 6-axis sensor (mag=None)",
                    )
                )
                continue
            if k != "mag":
                mask &= fin[:, 0] & fin[:, 1] & fin[:, 2]
            arrays[k] = np.stack([_fill_nonfinite(t, x[:, a]) for a in range(3)], axis=1)
        if p in schema.valid:
            v = block[:, schema.valid[p]]
            bad = ~(np.isfinite(v) & ((v == 0) | (v == 1)))
            if bad.any():
                r = int(np.flatnonzero(bad)[0])
                raise TrialFormatError(
                    f"{file}: column '{p}_valid', row {r}: {v[r]!r} is not 0 or 1"
                )
            mask &= v == 1
        for k in _KINDS:
            if (xk := arrays[k]) is not None:
                given = bool(units) and (f"{p}_{k}" in units or k in units)
                issues += _detect_units(file, p, k, xk, mask, sampling_rate_hz, given)
        sensors[p] = arrays
        masks[p] = mask

    return sensors, masks, issues


def _reference_arrays(
    file: str, names: list[str], block: np.ndarray, schema: _Schema
) -> tuple[dict[str, np.ndarray], list[TrialIssue]]:
    """The reference columns grouped by the rule of :mod:`jaxmocap._trial`, non-finite cells
    kept as NaN and reported."""
    n_rows = block.shape[0]
    issues: list[TrialIssue] = []
    refs: dict[str, np.ndarray] = {}
    for key, cols in schema.triples.items():
        refs[key] = block[:, cols]
    for key, cols in schema.quats.items():
        refs[key] = block[:, cols]
    for key, ci in schema.scalars.items():
        refs[key] = block[:, ci]
    ref_cols = {
        **{k: [names[c] for c in v] for k, v in schema.triples.items()},
        **{k: [names[c] for c in v] for k, v in schema.quats.items()},
        **{k: [names[c]] for k, c in schema.scalars.items()},
    }
    for key, arr in refs.items():
        a2 = arr.reshape(n_rows, -1)
        fin = np.isfinite(a2)
        for j, cname in enumerate(ref_cols[key]):
            if not fin[:, j].all():
                issues += _run_issues(
                    file,
                    cname,
                    _runs(~fin[:, j]),
                    "nonfinite",
                    "empty or non-finite reference cells, kept as NaN (a reference is never "
                    "invented)",
                )

    return refs, issues


def _regrid(
    file: str,
    t: np.ndarray,
    dt: np.ndarray,
    gap: np.ndarray,
    med: float,
    sampling_rate_hz: float,
    sensors: dict[str, dict[str, np.ndarray | None]],
    masks: dict[str, np.ndarray],
    refs: dict[str, np.ndarray],
    schema: _Schema,
    resample_hz: float | None,
    on_gap: str,
    meta: dict,
) -> tuple[np.ndarray, list[TrialIssue]]:
    """Resampling onto ``resample_hz`` or filling gaps (``on_gap="fill"``), in place on
    ``sensors``, ``masks``, ``refs`` (and the sidecar's rate in ``meta``); returns the new time
    base and what was done. Without either, the time base is returned as recorded."""
    n_rows = t.shape[0]
    issues: list[TrialIssue] = []
    t_out = t
    if resample_hz is not None or (on_gap == "fill" and gap.any()):
        if resample_hz is not None:
            n_new = int(np.floor((t[-1] - t[0]) * resample_hz + 1e-9)) + 1
            t_out = t[0] + np.arange(n_new) / resample_hz
        else:
            inserts = []
            for i in np.flatnonzero(gap):
                m = int(np.round(dt[i] / med)) - 1
                if m > 0:
                    inserts.append(t[i] + (t[i + 1] - t[i]) * np.arange(1, m + 1) / (m + 1))
            t_out = np.sort(np.concatenate([t, *inserts]))
        idx, frac = _bracket(t, t_out)
        j = np.minimum(idx + 1, n_rows - 1)
        inside = (frac > 0.0) & (frac < 1.0)
        in_gap = inside & (gap[np.minimum(idx, max(gap.size - 1, 0))] if gap.size else False)
        for p in sensors:
            m = masks[p]
            m_new = np.where(frac <= 0.0, m[idx], np.where(frac >= 1.0, m[j], m[idx] & m[j]))
            masks[p] = m_new & ~in_gap
            for k, x in sensors[p].items():
                if x is not None:
                    sensors[p][k] = _lerp(x, idx, frac)
        for key, arr in refs.items():
            if key in schema.quats:
                refs[key] = _slerp(arr, idx, frac)
            elif arr.ndim == 1 and _is_integer_like(arr):
                refs[key] = _nearest(arr, idx, frac)
            else:
                refs[key] = _lerp(arr, idx, frac)
        if resample_hz is not None:
            meta["sampling_rate_hz"] = float(resample_hz)
            issues.append(
                TrialIssue(
                    "resampled",
                    file,
                    "time_s",
                    (0, n_rows - 1),
                    f"resampled from {sampling_rate_hz:.6g} Hz ({n_rows} rows) to "
                    f"{resample_hz:g} Hz "
                    f"({t_out.size} samples); {int(in_gap.sum())} samples inside gaps masked",
                )
            )
        else:
            issues.append(
                TrialIssue(
                    "filled",
                    file,
                    "time_s",
                    (0, n_rows - 1),
                    f"{t_out.size - n_rows} samples inserted in {int(gap.sum())} gap(s), masked "
                    "invalid",
                )
            )

    return t_out, issues


def read_trial_with_report(
    path: str | Path,
    *,
    resample_hz: float | None = None,
    units: Mapping[str, str] | None = None,
    on_gap: Literal["report", "raise", "fill"] = "report",
    strict: bool = True,
    format: str | None = None,
) -> tuple[Trial, TrialReport]:
    """Read a ``jaxmocap-trial/1`` file into a :class:`~jaxmocap.Trial`, with a report.

    Args:
        path: ``.csv``, ``.csv.gz`` or ``.parquet`` file; its sidecar ``<stem>.json`` is read
            when present (for Parquet, the copy embedded in the file is the fallback).
        resample_hz: if given, resample everything onto the uniform grid
            ``t0 + k / resample_hz`` spanning the recording: linear interpolation for acc, gyr,
            mag and reference positions/angles; slerp for reference quaternions; nearest sample
            for contacts and other integer-valued reference columns. Grid samples that fall
            inside a gap, or next to an invalid sample, are masked invalid. The sidecar's
            ``sampling_rate_hz`` becomes ``resample_hz``.
        units: units of the file's columns when they are not m/s², rad/s, µT and s, e.g.
            ``{"gyr": "deg/s", "acc": "g", "mag": "gauss", "time": "ms"}``; a key
            ``"<placement>_<kind>"`` applies to one sensor only. Converted on read.
            Known: acc ``m/s^2, g, mg``; gyr ``rad/s, deg/s``; mag ``uT, gauss, mgauss, nT, T``;
            time ``s, ms, us, ns``.
        on_gap: what to do with gaps (intervals over 1.5 median periods): ``"report"`` lists
            them and keeps the time base as recorded; ``"raise"`` raises
            :class:`TrialFormatError`; ``"fill"`` inserts samples at the median period inside
            each gap, masked invalid, values interpolated (ignored with ``resample_hz``).
        strict: when ``True`` (default), placement names outside
            ``jaxmocap.conventions.PLACEMENTS``, unknown columns and files without any sensor
            are errors; when ``False`` other placements are read as sensors and unknown columns
            are reported and skipped.
        format: ``"csv"`` or ``"parquet"`` to override the suffix.

    Returns:
        ``(trial, report)``. ``trial.time_s`` is ``(T,)`` seconds; sensors are ``(T, 3)`` in
        m/s², rad/s, µT (sensor frame); masks are ``(T,)`` bool; references follow the grouping
        rule of :mod:`jaxmocap._trial`. All float64 (JAX may narrow them to float32 when x64 is
        off). Non-finite acc/gyr samples are masked invalid and interpolated in time (held at
        the ends); non-finite magnetometer samples are interpolated without touching the mask
        (magnetometers often run slower than acc/gyr); an all-non-finite magnetometer is dropped
        (``mag=None``). Reference columns keep their non-finite values (a reference is never
        invented); every such run is reported.

    Raises:
        TrialFormatError: missing, misspelt, duplicated or incomplete columns, non-numeric
            cells, non-finite, duplicated or decreasing ``time_s``, a bad sidecar, and gaps with
            ``on_gap="raise"``; the message names file, column and row.
        FileNotFoundError: no such file.
    """
    path = Path(path)
    file = str(path)
    if not path.exists():
        raise FileNotFoundError(f"no such trial file: {path}")
    if on_gap not in ("report", "raise", "fill"):
        raise ValueError(f"on_gap must be 'report', 'raise' or 'fill', got {on_gap!r}")
    if resample_hz is not None and not (np.isfinite(resample_hz) and resample_hz > 0):
        raise ValueError(f"resample_hz must be a positive number, got {resample_hz!r}")
    fmt = _detect_format(path, format)
    embedded = None
    if fmt == "csv":
        names, block = _read_csv(path)
    else:
        names, block, embedded = _read_parquet(path)
    schema = _parse_schema(names, file, strict)
    _check_units_arg(units, list(schema.sensors))
    side_notes: list[str] = []
    side = _read_sidecar(path, side_notes)
    meta = dict(side if side is not None else (embedded or {}))
    meta.setdefault("format", TRIAL_FORMAT)
    issues: list[TrialIssue] = [
        TrialIssue("ignored_column", file, names[i], None, "not a trial column; not read")
        for i in schema.ignored
    ]
    sidecar_file = str(_stem_path(path).with_suffix(".json"))
    issues += [
        TrialIssue(
            "segment_lengths",
            sidecar_file,
            "subject.segment_lengths_m",
            None,
            m.removeprefix("subject.segment_lengths_m: "),
        )
        for m in side_notes
    ]

    n_rows = block.shape[0]
    t, dt = _time_column(file, block, schema, units)
    gap, med, rate, found = _sampling_issues(file, t, dt, units, meta, on_gap)
    issues += found
    sensors, masks, found = _sensor_arrays(file, names, block, schema, units, t, rate)
    issues += found
    refs, found = _reference_arrays(file, names, block, schema)
    issues += found
    t_out, found = _regrid(
        file, t, dt, gap, med, rate, sensors, masks, refs, schema, resample_hz, on_gap, meta
    )
    issues += found

    # One batched device_put of the whole tree: ~3x faster than jnp.asarray per array for
    # large arrays, and one call instead of ~30 for small trials (same dtype rules).
    # Pytree flattening sorts dict keys: restore the file's order afterwards.
    t_dev, sens_dev, mask_dev, ref_dev = jax.device_put((t_out, sensors, masks, refs))
    trial = Trial.from_arrays(
        t_dev,
        {p: sens_dev[p] for p in sensors},
        mask={p: mask_dev[p] for p in masks},
        reference={k: ref_dev[k] for k in refs},
        meta=meta,
    )
    report = TrialReport(
        file=file, n_rows=n_rows, n_samples=int(t_out.size), warnings=tuple(issues)
    )
    return trial, report


def read_trial(
    path: str | Path,
    *,
    resample_hz: float | None = None,
    units: Mapping[str, str] | None = None,
    on_gap: Literal["report", "raise", "fill"] = "report",
    strict: bool = True,
    format: str | None = None,
) -> Trial:
    """Read a ``jaxmocap-trial/1`` file; problems in the data are emitted as one
    :class:`TrialWarning` (use :func:`read_trial_with_report` to get them as data).

    Arguments, returns and errors as :func:`read_trial_with_report`.
    """
    trial, report = read_trial_with_report(
        path, resample_hz=resample_hz, units=units, on_gap=on_gap, strict=strict, format=format
    )
    if not report.ok:
        warnings.warn(str(report), TrialWarning, stacklevel=2)
    return trial
