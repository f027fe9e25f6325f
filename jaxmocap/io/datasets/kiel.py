"""Kiel "Keep Control" validation walks: seven lower-body IMUs with optical markers (CC0).

Warmerdam et al., *Full-Body Mobility Data to Validate Inertial Measurement Unit Algorithms in
Healthy and Neurological Cohorts*, Data 2022, doi:10.3390/data7100136 (OpenNeuro ds005258,
CC0). Noraxon myoMOTION units at 200 Hz (16 on the body; the reader takes the seven of the lower
body) recorded together with Qualisys markers at 200 Hz; one straight pass of about 7 m at slow,
preferred or fast pace after standing still. The folder's ``SOURCE.md`` documents every file.

Conversions: accelerometer g → m/s² (specific force), gyroscope rad/s as stored (``SOURCE.md``
checked the unit against the marker clusters; the upstream metadata's "deg/s" is wrong),
magnetometer as stored (normalised, |m| ≈ 1; the unit is a.u., which the orientation filters
accept: they use directions and norms relative to the recording's own field). Sensors keep the
Noraxon axes: the sensor-to-segment mounting is not given.

References (IMU time base; the optical recording is shifted by the lag that best matches the
left shank's angular rate, 1–3 samples, and padded with NaN where it ends earlier):

- ``pelvis_m`` ``(T, 3)``: centroid of the two ASIS and two PSIS markers (m, lab frame, z up);
- ``contact_l``/``contact_r``: 1 from each initial contact to the next final contact of that
  foot (the dataset's marker-derived events), NaN before the first and after the last event;
- ``hip_<l|r>_flexion_deg`` and ``knee_<l|r>_flexion_deg``: sagittal angles from the markers
  (see :func:`marker_joint_angles`);
- ``heel_<l|r>_m``: heel markers (m), for step counts and lengths.

Gaps in a marker group (pelvis, each thigh and shank cluster) are filled by fitting the group's
own rigid template to the markers present (three or more); frames with fewer stay NaN.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np

from ..._trial import Trial
from ._common import G_TO_M_S2, as_dir, as_file, make_trial

__all__ = [
    "PACES",
    "list_trials",
    "marker_joint_angles",
    "read_trial",
    "read_events",
]

_WHAT = "kiel-keepcontrol"
_LICENCE = "CC0 (OpenNeuro ds005258, Warmerdam et al. 2022, doi:10.3390/data7100136)"
PACES = ("slow", "preferred", "fast")
_EVENT_FILE = {"slow": "Slow", "preferred": "Preferred", "fast": "Fast"}
_PLACEMENT = {
    "pelvis": "pelvis",
    "left_thigh": "thigh_l",
    "left_shank": "shank_l",
    "left_foot": "foot_l",
    "right_thigh": "thigh_r",
    "right_shank": "shank_r",
    "right_foot": "foot_r",
}
_PELVIS = ("l_asis", "r_asis", "l_psis", "r_psis")
_HEIGHT_M = {"pp002": 1.825}  # ds005258 participants.tsv


def list_trials(root: str | os.PathLike) -> list[tuple[str, str]]:
    """``(subject, pace)`` pairs with both an IMU and an optical file under ``root``."""
    d = as_dir(root, _WHAT)
    out = []
    for sub in sorted(p for p in d.iterdir() if p.is_dir() and p.name.startswith("pp")):
        for pace in PACES:
            if (sub / f"imu_walk_{pace}.mat").is_file() and (
                sub / f"omc_walk_{pace}.mat"
            ).is_file():
                out.append((sub.name, pace))
    return out


def _loadmat(path: Path) -> Any:
    import scipy.io

    try:
        return scipy.io.loadmat(path, squeeze_me=True, struct_as_record=False)["data"]
    except Exception as err:  # scipy raises several types for a corrupt file
        raise ValueError(f"{_WHAT}: cannot read {path}: {err}") from err


def _rigid_fill(markers: np.ndarray) -> np.ndarray:
    """Fill gaps of a rigid marker group ``(T, M, 3)`` from the markers present (≥ 3).

    The template is the group's shape in its own frame, the median over the frames where every
    marker is seen; each frame with three or more markers gets the template fitted to them
    (Kabsch) and its missing markers from the fit.
    """
    x = np.array(markers, float)
    seen = np.isfinite(x).all(-1)
    full = seen.all(-1)
    if full.sum() < 10:
        return x
    c = x[full] - x[full].mean(1, keepdims=True)
    # express every full frame in the first full frame's orientation, then take the median shape
    ref = c[0]
    aligned = []
    for f in c:
        u, _, vt = np.linalg.svd(f.T @ ref)
        r = u @ np.diag([1, 1, np.sign(np.linalg.det(u @ vt))]) @ vt
        aligned.append(f @ r)
    tmpl = np.median(np.asarray(aligned), 0)
    for t in np.flatnonzero(~full & (seen.sum(-1) >= 3)):
        s = seen[t]
        a, b = tmpl[s], x[t, s]
        ca, cb = a.mean(0), b.mean(0)
        u, _, vt = np.linalg.svd((a - ca).T @ (b - cb))
        r = u @ np.diag([1, 1, np.sign(np.linalg.det(u @ vt))]) @ vt
        x[t, ~s] = (tmpl[~s] - ca) @ r + cb
    return x


def _cluster_rotations(markers: np.ndarray) -> np.ndarray:
    """World rotation ``(T, 3, 3)`` of a marker cluster relative to its template (NaN if unseen)."""
    ok = np.isfinite(markers).all((-1, -2))
    out = np.full((markers.shape[0], 3, 3), np.nan)
    if ok.sum() < 2:
        return out
    ref = markers[ok][0] - markers[ok][0].mean(0)
    for t in np.flatnonzero(ok):
        b = markers[t] - markers[t].mean(0)
        u, _, vt = np.linalg.svd(ref.T @ b)
        r = u @ np.diag([1, 1, np.sign(np.linalg.det(u @ vt))]) @ vt
        out[t] = r.T  # b ≈ ref @ r  →  world = R @ template with R = r.T
    return out


def _angular_rate(rot: np.ndarray, sampling_rate_hz: float) -> np.ndarray:
    """``|ω|`` (rad/s) from successive rotations ``(T, 3, 3)`` (central differences)."""
    rel = np.einsum("tji,tjk->tik", rot[:-2], rot[2:])
    cos = np.clip((np.trace(rel, axis1=1, axis2=2) - 1) / 2, -1, 1)
    w = np.arccos(cos) * sampling_rate_hz / 2
    return np.concatenate([[np.nan], w, [np.nan]])


def _best_lag(imu_w: np.ndarray, omc_w: np.ndarray, max_lag: int = 10) -> int:
    """IMU lag (samples) that maximises the correlation of two angular-rate norms."""
    best, best_r = 0, -np.inf
    n = min(imu_w.size, omc_w.size)
    for lag in range(0, max_lag + 1):
        a = imu_w[lag:n]
        b = omc_w[: n - lag]
        ok = np.isfinite(a) & np.isfinite(b)
        if ok.sum() < 100:
            continue
        r = np.corrcoef(a[ok], b[ok])[0, 1]
        if r > best_r:
            best, best_r = lag, r
    return best


def _score_centre(ra: np.ndarray, pa: np.ndarray, rb: np.ndarray, pb: np.ndarray) -> np.ndarray:
    """Joint centre fixed in two moving frames (SCoRE, Ehrig et al. 2006), world ``(T, 3)``.

    Solves ``R_a c_a + p_a = R_b c_b + p_b`` in least squares over the frames where both are
    seen; returns the mean of the two world estimates per frame.
    """
    ok = np.isfinite(ra).all((1, 2)) & np.isfinite(rb).all((1, 2))
    ok &= np.isfinite(pa).all(1) & np.isfinite(pb).all(1)
    a = np.concatenate([ra[ok], -rb[ok]], axis=2).reshape(-1, 6)
    y = (pb[ok] - pa[ok]).reshape(-1)
    c, *_ = np.linalg.lstsq(a, y, rcond=None)
    wa = np.einsum("tij,j->ti", ra, c[:3]) + pa
    wb = np.einsum("tij,j->ti", rb, c[3:]) + pb
    return 0.5 * (wa + wb)


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def marker_joint_angles(markers: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """Hip and knee flexion (deg) of both sides from the Kiel marker set.

    Anatomical long axes through joint centres: the hip centre by the Harrington et al. (2007,
    doi:10.1016/j.jbiomech.2006.02.003) regression on pelvis width and depth; the knee centre
    functionally (SCoRE between the thigh and shank clusters, Ehrig et al. 2006,
    doi:10.1016/j.jbiomech.2005.10.002); the ankle centre at the lateral malleolus marker. The
    pelvis frame is the ASIS/PSIS plane (x anterior, y left, z up). Flexion angles:

    - knee: angle between the thigh axis (knee → hip) and the shank axis (ankle → knee), in the
      plane normal to the pelvis's medio-lateral axis, positive when the shank swings back;
    - hip: angle of the thigh axis (knee → hip) in the pelvis's sagittal plane from the pelvis
      z axis, positive when the knee is forward.

    Args:
        markers: name → ``(T, 3)`` positions (m), gap-filled groups, NaN where unseen.

    Returns:
        ``{"hip_l_flexion_deg", "hip_r_flexion_deg", "knee_l_flexion_deg",
        "knee_r_flexion_deg"}`` → ``(T,)`` arrays, NaN where a needed marker is unseen.
    """
    la, ra_, lp, rp = (markers[k] for k in _PELVIS)
    mid_asis = 0.5 * (la + ra_)
    mid_psis = 0.5 * (lp + rp)
    y = _unit(la - ra_)
    x = mid_asis - mid_psis
    x = _unit(x - np.sum(x * y, -1, keepdims=True) * y)
    z = np.cross(x, y)
    pw = np.nanmedian(np.linalg.norm(la - ra_, axis=-1))
    pd = np.nanmedian(np.linalg.norm(mid_asis - mid_psis, axis=-1))
    out: dict[str, np.ndarray] = {}
    for side, sgn in (("l", 1.0), ("r", -1.0)):
        # Harrington: origin mid-ASIS; posterior, inferior, lateral (mm in the paper)
        hx = -0.24 * pd - 0.0099
        hz = -0.30 * pw - 0.0109
        hy = sgn * (0.33 * pw + 0.0073)
        hjc = mid_asis + hx * x + hy * y + hz * z
        th = np.stack([markers[f"{side}_th{i}"] for i in range(1, 5)], 1)
        sk = np.stack([markers[f"{side}_sk{i}"] for i in range(1, 5)], 1)
        rth, rsk = _cluster_rotations(th), _cluster_rotations(sk)
        kjc = _score_centre(rth, th.mean(1), rsk, sk.mean(1))
        ajc = markers[f"{side}_ank"]
        thigh = _unit(hjc - kjc)
        shank = _unit(kjc - ajc)

        def sagittal(v, x=x, z=z):
            return np.arctan2(np.sum(v * x, -1), np.sum(v * z, -1))

        out[f"hip_{side}_flexion_deg"] = np.rad2deg(-sagittal(thigh))
        out[f"knee_{side}_flexion_deg"] = np.rad2deg(sagittal(shank) - sagittal(thigh))
    return out


def read_events(root: str | os.PathLike, subject: str, pace: str) -> list[tuple[int, str]]:
    """The dataset's gait events ``[(sample, type), ...]`` (optical time base, 200 Hz)."""
    path = as_file(Path(root) / subject / f"events_walk{_EVENT_FILE[pace]}.tsv", f"{_WHAT} events")
    rows = []
    for i, line in enumerate(path.read_text().splitlines()[1:], start=2):
        if not line.strip():
            continue
        parts = line.split("\t")
        try:
            rows.append((int(float(parts[0])), parts[2].strip()))
        except (IndexError, ValueError) as err:
            raise ValueError(f"{path}: line {i}: expected onset, duration, event_type") from err
    return rows


def _contacts(events: list[tuple[int, str]], n: int, lag: int) -> dict[str, np.ndarray]:
    out = {}
    for side, name in (("l", "left"), ("r", "right")):
        ev = sorted((s + lag, k) for s, k in events if k.endswith(f"contact_{name}"))
        c = np.full(n, np.nan)
        for (s0, k0), (s1, _) in zip(ev[:-1], ev[1:]):
            c[max(s0, 0) : min(s1, n)] = 1.0 if k0.startswith("initial") else 0.0
        out[f"contact_{side}"] = c
    return out


def read_trial(root: str | os.PathLike, subject: str = "pp002", pace: str = "preferred") -> Trial:
    """One walk as a :class:`jaxmocap.Trial` with the optical references (see module docs).

    Args:
        root: the dataset folder (holding ``pp002/`` ...).
        subject: ``"pp002"`` (the CC0 subject; others where present).
        pace: ``"slow"``, ``"preferred"`` or ``"fast"``.
    """
    if pace not in PACES:
        raise ValueError(f"{_WHAT}: pace must be one of {PACES}, got {pace!r}")
    d = as_dir(Path(root) / subject, f"{_WHAT} subject folder")
    imu_path = as_file(d / f"imu_walk_{pace}.mat", f"{_WHAT} IMU file")
    omc_path = as_file(d / f"omc_walk_{pace}.mat", f"{_WHAT} optical file")
    imu, omc = _loadmat(imu_path), _loadmat(omc_path)
    loc = [str(s) for s in imu.imu_location]
    rate = float(imu.fs)
    n = int(imu.acc.shape[0])
    sensors = {}
    for name, placement in _PLACEMENT.items():
        if name not in loc:
            raise ValueError(f"{imu_path}: no IMU named {name!r} in imu_location {loc}")
        k = loc.index(name)
        acc, gyr, mag = (np.asarray(a[:, :, k], float) for a in (imu.acc, imu.gyro, imu.magn))
        for what, arr in (("acc", acc), ("gyro", gyr), ("magn", mag)):
            bad = ~np.isfinite(arr).all(1)
            if bad.any():
                raise ValueError(
                    f"{imu_path}: {what} of {name}: non-finite at sample {int(np.argmax(bad))}"
                )
        sensors[placement] = {"acc": acc * G_TO_M_S2, "gyr": gyr, "mag": mag}

    names = [str(s) for s in omc.marker_location]
    pos = np.asarray(omc.pos[:, :3, :], float) / 1000.0  # (N, 3, M) mm → m
    mk = {m: pos[:, :, i] for i, m in enumerate(names)}
    groups = [list(_PELVIS)] + [
        [f"{s}_{seg}{i}" for i in range(1, 5)] for s in "lr" for seg in ("th", "sk")
    ]
    for g in groups:
        filled = _rigid_fill(np.stack([mk[m] for m in g], 1))
        for i, m in enumerate(g):
            mk[m] = filled[:, i]
    omc_rate = float(omc.fs)
    if abs(omc_rate - rate) > 1e-6:
        raise ValueError(f"{omc_path}: optical rate {omc_rate} Hz differs from IMU {rate} Hz")
    sk = np.stack([mk[f"l_sk{i}"] for i in range(1, 5)], 1)
    omc_w = _angular_rate(_cluster_rotations(sk), rate)
    imu_w = np.linalg.norm(sensors["shank_l"]["gyr"], axis=1)
    lag = _best_lag(imu_w, omc_w)

    def to_imu(x: np.ndarray) -> np.ndarray:
        out = np.full((n,) + x.shape[1:], np.nan)
        m = min(n - lag, x.shape[0])
        out[lag : lag + m] = x[:m]
        return out

    angles = marker_joint_angles(mk)
    reference: dict[str, np.ndarray] = {
        "pelvis_m": to_imu(np.mean(np.stack([mk[m] for m in _PELVIS], 1), 1)),
        "heel_l_m": to_imu(mk["l_heel"]),
        "heel_r_m": to_imu(mk["r_heel"]),
    }
    reference.update({k: to_imu(v) for k, v in angles.items()})
    reference.update(_contacts(read_events(root, subject, pace), n, lag))
    time_s = np.arange(n) / rate
    meta = {
        "source": {
            "dataset": _WHAT,
            "files": [str(imu_path), str(omc_path)],
            "licence": _LICENCE,
            "optical_lag_samples": lag,
        },
        "sampling_rate_hz": rate,
        "units": {"acc": "m/s^2", "gyr": "rad/s", "mag": "a.u. (normalised, |m| ~ 1)"},
        "axes": "Noraxon sensor axes as mounted; sensor-to-segment mounting not given",
    }
    if subject in _HEIGHT_M:
        meta["subject"] = {"id": subject, "height_m": _HEIGHT_M[subject]}
    else:
        meta["subject"] = {"id": subject}
    return make_trial(time_s, sensors, reference=reference, meta=meta)
