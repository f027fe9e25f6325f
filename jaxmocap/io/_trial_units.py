"""Units of a trial's columns: the conversions a reader accepts (``units=``) and the
detection of data that look like deg/s, g or milliseconds when the file claims SI units."""

from __future__ import annotations

import math
from collections.abc import Mapping

import numpy as np

from .._conventions import GRAVITY_M_S2
from ._trial_issues import TrialIssue, _runs

GYR_DEG_S_THRESHOLD_RAD_S = 35.0


"""Sustained angular rates above this are not human segment motion in rad/s (deg/s data)."""


# Unit name -> factor to the canonical unit (m/s², rad/s, µT, s).
_UNITS: dict[str, dict[str, float]] = {
    "acc": {"m/s^2": 1.0, "m/s2": 1.0, "m/s²": 1.0, "g": GRAVITY_M_S2, "mg": GRAVITY_M_S2 / 1e3},
    "gyr": {"rad/s": 1.0, "deg/s": math.pi / 180.0, "dps": math.pi / 180.0},
    "mag": {
        "ut": 1.0,
        "µt": 1.0,
        "μt": 1.0,
        "gauss": 100.0,
        "g": 100.0,
        "mgauss": 0.1,
        "mg": 0.1,
        "nt": 1e-3,
        "t": 1e6,
    },
    "time": {"s": 1.0, "ms": 1e-3, "us": 1e-6, "µs": 1e-6, "ns": 1e-9},
}


def _unit_factor(units: Mapping[str, str] | None, placement: str, kind: str) -> float:
    if not units:
        return 1.0
    name = units.get(f"{placement}_{kind}", units.get(kind))
    if name is None:
        return 1.0
    table = _UNITS[kind]
    key = str(name).strip().lower().replace("μ", "µ")
    if key not in table:
        raise ValueError(
            f"units[{kind!r}] = {name!r} is not known; choose one of {sorted(set(table))}"
        )
    return table[key]


def _check_units_arg(units: Mapping[str, str] | None, placements: list[str]) -> None:
    for key in units or {}:
        kind = key.rsplit("_", 1)[-1]
        if key in _UNITS:
            continue
        if kind in ("acc", "gyr", "mag") and key[: -len(kind) - 1] in placements:
            continue
        raise ValueError(
            f"units: unknown key {key!r}; use 'acc', 'gyr', 'mag', 'time' or '<placement>_<kind>'"
            f" for a placement in the file ({', '.join(placements)})"
        )


def _detect_units(
    file: str,
    p: str,
    kind: str,
    x: np.ndarray,
    ok: np.ndarray,
    sampling_rate_hz: float,
    given: bool,
) -> list[TrialIssue]:
    all_ok = bool(ok.all())
    if not all_ok and ok.sum() < 10 or ok.size < 10:
        return []
    col = f"{p}_{kind}_*"
    whole = (0, ok.size - 1)  # a median over the whole recording
    hint = " (after the units you passed)" if given else ""
    if kind == "gyr":
        # A sample over the threshold has a component over threshold/sqrt(3): two cheap
        # reductions rule out the usual case before any norm is computed.
        if max(x.max(), -x.min()) <= GYR_DEG_S_THRESHOLD_RAD_S / math.sqrt(3.0):
            return []
        with np.errstate(over="ignore"):  # absurd values give inf, which is flagged
            sq = x[:, 0] ** 2 + x[:, 1] ** 2 + x[:, 2] ** 2
        hot = sq > GYR_DEG_S_THRESHOLD_RAD_S**2
        if not hot.any():
            return []
        if not all_ok:
            hot &= ok
        runs = _runs(hot)
        if not len(runs):
            return []
        length = runs[:, 1] - runs[:, 0] + 1
        need = max(3, int(round(0.05 * sampling_rate_hz))) if np.isfinite(sampling_rate_hz) else 3
        k = int(np.argmax(length))
        if length[k] < need:
            return []
        a, b = int(runs[k, 0]), int(runs[k, 1])
        return [
            TrialIssue(
                "units",
                file,
                col,
                (a, b),
                f"|angular rate| stays above {GYR_DEG_S_THRESHOLD_RAD_S:g} rad/s for "
                f"{length[k]} samples (max {np.sqrt(sq[a : b + 1].max()):.4g}){hint}; no human "
                "segment turns that fast, the gyroscope is probably in deg/s; values kept as "
                "read (not converted)",
                None if given else "units={'gyr': 'deg/s'}",
            )
        ]
    # A strided subsample is plenty for a median that only has to tell g from m/s² etc.
    step = max(1, ok.size // 20000)
    sub = x[::step] if all_ok else x[np.flatnonzero(ok)[::step]]
    with np.errstate(over="ignore"):
        med = float(np.median(np.sqrt(np.einsum("ij,ij->i", sub, sub))))
    if kind == "acc":
        if 0.5 < med < 2.0:
            msg, fix = "probably in g", "units={'acc': 'g'}"
        elif 500.0 < med < 20000.0:
            msg, fix = "probably in milli-g", "units={'acc': 'mg'}"
        elif not 5.0 < med < 20.0:
            msg, fix = "not near 9.81 m/s²: unknown unit or a broken sensor", None
        else:
            return []
        return [
            TrialIssue(
                "units",
                file,
                col,
                whole,
                f"median |specific force| is {med:.4g}{hint}, expected about 9.81 m/s²: {msg}; "
                "values kept as read (not converted)",
                None if given else fix,
            )
        ]
    if 0.2 < med < 0.8:
        msg, fix = "probably in gauss", "units={'mag': 'gauss'}"
    elif 200.0 < med < 800.0:
        msg, fix = "probably in milligauss", "units={'mag': 'mgauss'}"
    elif 20000.0 < med < 80000.0:
        msg, fix = "probably in nT", "units={'mag': 'nT'}"
    else:
        return []
    return [
        TrialIssue(
            "units",
            file,
            col,
            whole,
            f"median |magnetic field| is {med:.4g}{hint}, Earth's field is 25-65 µT: {msg}; "
            "values kept as read (not converted)",
            None if given else fix,
        )
    ]
