"""Subject calibration records: ``calibration/subjects/<id>.toml``.

:func:`subject_record` turns a :class:`~jaxmocap.calibrate.SubjectFit` into a
:class:`SubjectRecord` (estimates, 90 % intervals, what the walks identified, provenance);
:func:`write_subject_record` and :func:`read_subject_record` keep it as TOML (validated both
ways); :func:`apply_subject` gives a trial and a process config with a record applied. The fit
itself is in ``_subject.py``.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence
from typing import Any

import equinox as eqx
import jax.numpy as jnp
import numpy as np

from .._skeleton import Skeleton, skeleton_from_dict
from ._subject import (
    PARAMETER_NAMES,
    SubjectFit,
    SubjectFitConfig,
    SubjectPrior,
    result_name,
    stance_config_values,
)
from ._toml import read_toml, write_toml

__all__ = [
    "SUBJECT_RECORD_FORMAT",
    "SubjectRecord",
    "apply_subject",
    "read_subject_record",
    "subject_record",
    "write_subject_record",
]

SUBJECT_RECORD_FORMAT = "jaxmocap-subject-calibration/1"
_Z90 = 1.6448536269514722  # two-sided 90 % normal quantile
_RECORD_KEYS = {
    "format",
    "date",
    "subject",
    "stance",
    "estimates",
    "identifiability",
    "fit",
    "walks",
    "provenance",
}


@dataclasses.dataclass(frozen=True)
class SubjectRecord:
    """A subject calibration record (TOML ``jaxmocap-subject-calibration/1``).

    The ``[subject]`` table (``id``, ``height_m`` if given, ``segment_lengths_m``) is what
    the cohort manifest's ``subject_record`` column reads (it replaces the sidecar's
    ``subject``), so a cohort gets the fitted lengths too; :func:`apply_subject` also sets the
    stance threshold.

    Attributes:
        subject_id: the subject's id.
        date: ISO date of the fit.
        height_m: the measured height used as prior, or ``None``.
        segment_lengths_m: the full skeleton in sidecar keys (``thigh``, ``shank``, ``foot``,
            ``heel``, ``ankle_height`` as ``[left, right]``, ``pelvis_width``), what
            :func:`apply_subject` puts into the trial's ``subject.segment_lengths_m``.
        stance: ``{"detector": "adaptive", "threshold_frac": x}`` or ``{"detector": "shoe",
            "threshold": x}``.
        estimates: per parameter ``{value, std_err, ci90, prior_mean, prior_sd, prior_z,
            identified}``, plus ``thigh_plus_shank_m`` and ``leg_combination_m`` (per side:
            the combination of thigh and shank the walks fix best, with its weights and the
            data/prior information ratio).
        identifiability: singular values and vectors of the whitened data Jacobian, the
            posterior correlation, and a sentence saying what the walks fixed.
        fit: solver, optimistix result, steps, weights.
        walks: one table per calibration walk: file, SHA-256, route, length, distances.
        provenance: code version, height given, command.
    """

    subject_id: str
    date: str
    height_m: float | None
    segment_lengths_m: dict[str, Any]
    stance: dict[str, Any]
    estimates: dict[str, Any]
    identifiability: dict[str, Any]
    fit: dict[str, Any]
    walks: tuple[dict[str, Any], ...]
    provenance: dict[str, Any]

    def skeleton(self) -> Skeleton:
        """The recorded segment lengths as a :class:`jaxmocap.Skeleton`."""
        return skeleton_from_dict(self.segment_lengths_m, notes=[])


def _identifiability_note(fit: SubjectFit, prior_mean) -> str:
    names = PARAMETER_NAMES
    ident = [n for n, i in zip(names, np.asarray(fit.identified)) if i]
    if bool(np.asarray(fit.thigh_plus_shank_identified)):
        ident.append("thigh+shank (their sum)")
    comb = _leg_combination_text(fit)
    if bool(np.asarray(fit.leg_combination_identified)):
        ident.append(comb)
    sv = np.asarray(fit.singular_values)
    vt = np.asarray(fit.singular_vectors)
    parts = []
    if ident:
        parts.append("identified by the walks: " + ", ".join(ident))
    else:
        parts.append("no single parameter identified by the walks")
    tol = 1e-6 * max(float(sv[0]), 1e-300)
    null = [v for s, v in zip(sv, vt) if s <= tol]
    for v in null:
        terms = " ".join(f"{c:+.2f}*{n}" for c, n in zip(v, names) if abs(c) > 0.05)
        parts.append(f"unseen direction (singular value ~0): {terms} (from the prior)")
    strong = vt[0]
    terms = " ".join(f"{c:+.2f}*{n}" for c, n in zip(strong, names) if abs(c) > 0.05)
    parts.append(f"best-determined combination: {terms} (singular value {sv[0]:.3g})")
    ratio = float(np.asarray(fit.leg_information_ratio)[0])
    parts.append(
        f"best-determined length combination: {comb} (data/prior information {ratio:.2f}; "
        "identified above 1)"
    )
    rho = float(np.asarray(fit.correlation)[0, 1])
    parts.append(f"posterior correlation thigh/shank {rho:+.2f}")
    z = _prior_z(fit, prior_mean)
    far = [f"{n} {v:+.1f}" for n, v in zip(names, z) if abs(v) > 3.0]
    if far:
        # seen on the real Kiel walks: the fk distance's pace-dependent bias (-3 % to -26 %)
        # went into the legs (thigh+shank +16 %); such lengths are not anatomical
        parts.append(
            "WARNING: the walks pull " + ", ".join(far) + " prior sd from the prior: the "
            "distance likely carries a bias the parameters absorb"
        )
    return "; ".join(parts)


def _leg_combination_text(fit: SubjectFit) -> str:
    """``"0.60*thigh + 1.40*shank"``: the weights of the best-determined length combination
    (mean of the sides)."""
    w = np.mean(np.asarray(fit.leg_combination_weights, float), 0)
    return f"{w[0]:.2f}*thigh + {w[1]:.2f}*shank"


def _prior_z(fit: SubjectFit, prior_mean) -> np.ndarray:
    """``(estimate − prior mean) / prior sd`` per parameter."""
    y = np.asarray(fit.params, float)
    return (y - np.asarray(prior_mean, float)) / np.asarray(fit.prior_sd, float)


def subject_record(
    fit: SubjectFit,
    config: SubjectFitConfig,
    prior: SubjectPrior,
    *,
    subject_id: str,
    walks: Sequence[Mapping[str, Any]] = (),
    height_m: float | None = None,
    command: str | None = None,
    date: str | None = None,
) -> SubjectRecord:
    """A :class:`SubjectRecord` from one subject's :class:`SubjectFit` (unbatched).

    ``walks``: per calibration walk, what to record of its input (``path``, ``sha256``,
    ``route``, ``length_m``); the fitted distances are added here.
    """
    import datetime as _dt

    from .._skeleton import skeleton_to_dict
    from .._version import __version__

    if np.ndim(np.asarray(fit.params)) != 1:
        raise ValueError("subject_record: one subject's fit (unbatched) expected")
    y = np.asarray(fit.params, float)
    se = np.asarray(fit.std_err, float)
    mean = np.asarray(prior.mean, float)
    psd = np.asarray(fit.prior_sd, float)
    ident = np.asarray(fit.identified)
    est: dict[str, Any] = {}
    for i, name in enumerate(PARAMETER_NAMES):
        est[name] = {
            "value": float(y[i]),
            "std_err": float(se[i]),
            "ci90": [float(y[i] - _Z90 * se[i]), float(y[i] + _Z90 * se[i])],
            "prior_mean": float(mean[i]),
            "prior_sd": float(psd[i]),
            "prior_z": float((y[i] - mean[i]) / psd[i]),
            "identified": bool(ident[i]),
        }
    ts = np.asarray(fit.thigh_plus_shank_m, float)
    ts_sd = np.asarray(fit.thigh_plus_shank_sd_m, float)
    est["thigh_plus_shank_m"] = {
        "value": ts.tolist(),
        "std_err": ts_sd.tolist(),
        "ci90": [[float(a - _Z90 * s), float(a + _Z90 * s)] for a, s in zip(ts, ts_sd)],
        "prior_sd": np.asarray(fit.thigh_plus_shank_prior_sd_m, float).tolist(),
        "identified": bool(np.asarray(fit.thigh_plus_shank_identified)),
    }
    lc = np.asarray(fit.leg_combination_m, float)
    lc_sd = np.asarray(fit.leg_combination_sd_m, float)
    est["leg_combination_m"] = {
        "weights_thigh_shank": np.asarray(fit.leg_combination_weights, float).tolist(),
        "value": lc.tolist(),
        "std_err": lc_sd.tolist(),
        "ci90": [[float(a - _Z90 * s), float(a + _Z90 * s)] for a, s in zip(lc, lc_sd)],
        "prior_sd": np.asarray(fit.leg_combination_prior_sd_m, float).tolist(),
        "information_ratio": np.asarray(fit.leg_information_ratio, float).tolist(),
        "identified": bool(np.asarray(fit.leg_combination_identified)),
    }
    d0 = np.asarray(fit.distances_prior_m, float)
    d1 = np.asarray(fit.distances_fit_m, float)
    lengths = np.asarray(fit.route_length_m, float)
    walk_tables = []
    for k in range(d0.shape[0]):
        w = dict(walks[k]) if k < len(walks) else {}
        w.setdefault("route", "straight")
        w.setdefault("length_m", float(lengths[k]))
        w["fk_distance_prior_m"] = float(d0[k, 0])
        w["fk_distance_fit_m"] = float(d1[k, 0])
        w["zupt_distance_prior_m"] = float(d0[k, 1])
        w["zupt_distance_fit_m"] = float(d1[k, 1])
        walk_tables.append(w)
    prov: dict[str, Any] = {"jaxmocap_version": __version__, "source": "pipeline outputs"}
    if height_m is not None:
        prov["height_m"] = float(height_m)
    if command:
        prov["command"] = command
    commit = _git_commit()
    if commit:
        prov["git_commit"] = commit
    return SubjectRecord(
        subject_id=str(subject_id),
        date=date or _dt.date.today().isoformat(),
        height_m=None if height_m is None else float(height_m),
        segment_lengths_m=skeleton_to_dict(fit.skeleton),
        stance=stance_config_values(y, config),
        estimates=est,
        identifiability={
            "parameter_names": list(PARAMETER_NAMES),
            "singular_values": np.asarray(fit.singular_values, float).tolist(),
            "singular_vectors": np.asarray(fit.singular_vectors, float).tolist(),
            "correlation": np.asarray(fit.correlation, float).tolist(),
            "note": _identifiability_note(fit, mean),
        },
        fit={
            "solver": "optimistix.LevenbergMarquardt",
            "result": result_name(fit.result),
            "successful": bool(np.asarray(fit.ok)),
            "steps": int(np.asarray(fit.steps)),
            "stance_detector": config.stance,
            "temperature": float(config.temperature),
            "distance_sd_frac": float(config.distance_sd_frac),
            "fk_bias_frac": float(config.fk_bias_frac),
            "fk_sd_frac": float(
                config.distance_sd_frac if config.fk_sd_frac is None else config.fk_sd_frac
            ),
            "fk_likelihood": "gaussian" if config.fk_df is None else f"student_t({config.fk_df:g})",
            "length_cv": float(config.length_cv),
        },
        walks=tuple(walk_tables),
        provenance=prov,
    )


def _git_commit() -> str | None:
    import subprocess
    from pathlib import Path

    try:
        out = subprocess.run(
            ["git", "rev-parse", "HEAD"],
            cwd=Path(__file__).resolve().parent,
            capture_output=True,
            text=True,
            timeout=5,
        )
    except (OSError, subprocess.SubprocessError):
        return None
    if out.returncode != 0:
        return None
    return out.stdout.strip() or None


def _record_to_toml(rec: SubjectRecord) -> dict[str, Any]:
    subject: dict[str, Any] = {"id": rec.subject_id}
    if rec.height_m is not None:
        subject["height_m"] = rec.height_m
    subject["segment_lengths_m"] = rec.segment_lengths_m
    return {
        "format": SUBJECT_RECORD_FORMAT,
        "date": rec.date,
        "subject": subject,
        "stance": rec.stance,
        "estimates": rec.estimates,
        "identifiability": rec.identifiability,
        "fit": rec.fit,
        "walks": list(rec.walks),
        "provenance": rec.provenance,
    }


def _parse_record(d: Mapping[str, Any], path) -> SubjectRecord:
    where = f"{path}: " if path else ""
    fmt = d.get("format", SUBJECT_RECORD_FORMAT)
    if fmt != SUBJECT_RECORD_FORMAT:
        raise ValueError(f"{where}format {fmt!r}, expected {SUBJECT_RECORD_FORMAT!r}")
    unknown = set(d) - _RECORD_KEYS
    if unknown:
        raise ValueError(f"{where}unknown keys {sorted(unknown)}")
    for key in ("subject", "stance"):
        if key not in d:
            raise ValueError(f"{where}missing key {key!r}")
    subj = dict(d["subject"])
    for key in ("id", "segment_lengths_m"):
        if key not in subj:
            raise ValueError(f"{where}missing key 'subject.{key}'")
    try:
        skeleton_from_dict(subj["segment_lengths_m"], notes=[])
    except ValueError as err:
        raise ValueError(f"{where}key 'subject.segment_lengths_m': {err}") from err
    h = subj.get("height_m")
    if h is not None and not (isinstance(h, int | float) and 0.5 <= h <= 2.6):
        raise ValueError(f"{where}key 'subject.height_m': 0.5..2.6 m, got {h!r}")
    st = dict(d["stance"])
    det = st.get("detector")
    need = {"adaptive": "threshold_frac", "shoe": "threshold"}
    if det not in need or need[det] not in st:
        raise ValueError(
            f"{where}key 'stance': detector 'adaptive' with threshold_frac or 'shoe' with "
            f"threshold, got {st}"
        )
    val = st[need[det]]
    if not (isinstance(val, int | float) and math.isfinite(val)):
        raise ValueError(f"{where}key 'stance.{need[det]}': a finite number, got {val!r}")
    if det == "shoe" and not val > 0:
        raise ValueError(f"{where}key 'stance.threshold': must be > 0, got {val!r}")
    return SubjectRecord(
        subject_id=str(subj["id"]),
        date=str(d.get("date", "")),
        height_m=None if h is None else float(h),
        segment_lengths_m=dict(subj["segment_lengths_m"]),
        stance=st,
        estimates=dict(d.get("estimates", {})),
        identifiability=dict(d.get("identifiability", {})),
        fit=dict(d.get("fit", {})),
        walks=tuple(dict(w) for w in d.get("walks", ())),
        provenance=dict(d.get("provenance", {})),
    )


def write_subject_record(path, record: SubjectRecord) -> Any:
    """Write ``record`` as TOML (floats in full precision); validated before writing."""
    from pathlib import Path

    path = Path(path)
    d = _record_to_toml(record)
    _parse_record(d, path)  # never write what could not be read back
    return write_toml(path, d)


def read_subject_record(path) -> SubjectRecord:
    """Read and validate a subject record; errors name the file and the key."""
    from pathlib import Path

    return _parse_record(read_toml(path), Path(path))


def apply_subject(trial, config, record: SubjectRecord):
    """A trial and process config with a subject record applied (outside ``process``).

    The record's segment lengths replace the trial's ``subject.segment_lengths_m`` (its
    ``height_m`` is kept); the fitted stance threshold goes into the config's detector
    (``config.stance.adaptive.threshold_frac`` or ``config.stance.shoe.threshold``), and the
    config's ``stance.method`` becomes the record's detector (a threshold fitted for one
    detector means nothing to another).

    Args:
        trial: :class:`jaxmocap.Trial`.
        config: :class:`jaxmocap.ProcessConfig`.
        record: :class:`SubjectRecord`.

    Returns:
        ``(trial, config)``, both new objects.
    """
    subject = dict(trial.meta.get("subject") or {})
    subject["segment_lengths_m"] = dict(record.segment_lengths_m)
    subject.setdefault("id", record.subject_id)
    subject["calibration_record"] = record.subject_id
    trial = trial.with_meta(subject=subject)
    st = record.stance
    if config.stance.method != st["detector"]:  # the threshold means something to its own
        stance = dataclasses.replace(config.stance, method=st["detector"])  # detector only
        config = dataclasses.replace(config, stance=stance)
    if st["detector"] == "adaptive":
        v = jnp.asarray(float(st["threshold_frac"]))
        config = eqx.tree_at(lambda c: c.stance.adaptive.threshold_frac, config, v)
    else:
        v = jnp.asarray(float(st["threshold"]))
        config = eqx.tree_at(lambda c: c.stance.shoe.threshold, config, v)
    return trial, config
