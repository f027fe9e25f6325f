"""Walking routes on the floor: planar paths parametrised by arc length.

A :class:`Route` is the path of the pelvis origin projected on the floor (ENU world, ``z = 0``),
described by its curvature profile ``kappa(s)`` (1/m, positive = turning left, i.e.
counter-clockwise seen from above) sampled on a fine arc-length grid, integrated once for the
heading (``heading' = kappa``, counter-clockwise from ``+x``, see
:mod:`jaxmocap._conventions`) and once more for the position. Every constructor builds one:

- :func:`straight` — a straight line of a given length;
- :func:`circle` — a circle of a given radius, walked ``turns`` times (or for ``length_m``),
  counter-clockwise (``direction=+1``) or clockwise (``-1``);
- :func:`waypoints` — straight legs between points, joined by circular fillets of a corner
  radius (the path passes near, not through, the inner waypoints);
- :func:`free` — a curvature profile given as a function of arc length, or a random smooth one
  drawn from a seed;
- :func:`from_curvature` — any sampled curvature profile.

Generation is done once per trial, in NumPy (float64); nothing here is traced.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Sequence

import numpy as np
from scipy.interpolate import CubicSpline

__all__ = ["Route", "straight", "circle", "waypoints", "free", "from_curvature"]

_DS_M = 0.005  # arc-length grid step (m); the integration below is exact for piecewise-linear kappa


@dataclasses.dataclass(frozen=True, eq=False)
class Route:
    """A planar route, sampled on an arc-length grid.

    Attributes:
        s_m: ``(N,)`` arc length from the start, metres, increasing, ``s_m[0] == 0``.
        xy_m: ``(N, 2)`` position on the floor, ENU world ``(x east, y north)``, metres.
        heading_rad: ``(N,)`` direction of travel, counter-clockwise from ``+x`` (unwrapped, so a
            full counter-clockwise circle ends at ``heading_rad[0] + 2 pi``).
        curvature_1_m: ``(N,)`` curvature, 1/m, positive turning left.
        kind: ``"straight" | "circle" | "waypoints" | "free"`` (for the trial sidecar).
    """

    s_m: np.ndarray
    xy_m: np.ndarray
    heading_rad: np.ndarray
    curvature_1_m: np.ndarray
    kind: str = "free"

    def __post_init__(self):
        s = np.asarray(self.s_m, dtype=np.float64)
        n = s.shape[0] if s.ndim == 1 else -1
        if n < 2 or np.any(np.diff(s) <= 0) or s[0] != 0.0:
            raise ValueError("Route.s_m must be (N >= 2,), increasing, starting at 0")
        for name, want in (("xy_m", (n, 2)), ("heading_rad", (n,)), ("curvature_1_m", (n,))):
            a = np.asarray(getattr(self, name), dtype=np.float64)
            if a.shape != want:
                raise ValueError(f"Route.{name}: expected shape {want}, got {a.shape}")
            if not np.all(np.isfinite(a)):
                raise ValueError(f"Route.{name}: non-finite values")
        object.__setattr__(self, "_spline", CubicSpline(s, self._stacked(), axis=0))

    def _stacked(self) -> np.ndarray:
        return np.column_stack([self.xy_m, self.heading_rad])

    @property
    def length_m(self) -> float:
        """Total arc length, metres."""
        return float(self.s_m[-1])

    @property
    def total_turn_rad(self) -> float:
        """Heading change from start to end, radians (``2 pi`` for one counter-clockwise circle)."""
        return float(self.heading_rad[-1] - self.heading_rad[0])

    def at(self, s_m, nu: int = 0) -> tuple[np.ndarray, np.ndarray]:
        """Position and heading (or their ``nu``-th derivative in ``s``) at arc lengths ``s_m``.

        Args:
            s_m: ``(...)`` arc lengths, metres; values outside ``[0, length_m]`` are clamped
                (the walker stands at the ends).
            nu: derivative order in ``s`` (0, 1 or 2), for ``nu > 0`` clamped samples get 0.

        Returns:
            ``xy (..., 2)`` metres and ``heading (...)`` radians (C2 cubic interpolation of the
            fine grid).
        """
        s = np.asarray(s_m, dtype=np.float64)
        sc = np.clip(s, 0.0, self.length_m)
        v = self._spline(sc, nu)
        if nu > 0:
            v = np.where(((s >= 0.0) & (s <= self.length_m))[..., None], v, 0.0)
        return v[..., :2], v[..., 2]

    def to_meta(self) -> dict:
        """The ``route`` entry of a trial sidecar (``jaxmocap-trial/1``)."""
        return {
            "kind": self.kind,
            "length_m": self.length_m,
            "total_turn_rad": self.total_turn_rad,
            "start_xy_m": [float(v) for v in self.xy_m[0]],
            "start_heading_rad": float(self.heading_rad[0]),
        }


def from_curvature(
    s_m,
    curvature_1_m,
    *,
    start_xy_m: Sequence[float] = (0.0, 0.0),
    start_heading_rad: float = 0.0,
    kind: str = "free",
) -> Route:
    """A route from a sampled curvature profile (linear between samples).

    Args:
        s_m: ``(M,)`` increasing arc lengths, metres, starting at 0.
        curvature_1_m: ``(M,)`` curvature at ``s_m``, 1/m (positive turns left).
        start_xy_m: ``(2,)`` start on the floor, ENU metres.
        start_heading_rad: initial heading, counter-clockwise from ``+x``.
        kind: label stored in :attr:`Route.kind`.

    Raises:
        ValueError: bad shapes, non-increasing ``s_m``, non-finite values, or a curvature whose
            radius (``1/|kappa|``) is below 0.3 m (a person cannot walk such a bend).
    """
    s_in = np.asarray(s_m, dtype=np.float64)
    k_in = np.asarray(curvature_1_m, dtype=np.float64)
    if s_in.ndim != 1 or s_in.shape != k_in.shape or s_in.size < 2:
        raise ValueError(
            f"from_curvature: s_m and curvature_1_m must be (M >= 2,) of one shape, got "
            f"{s_in.shape} and {k_in.shape}"
        )
    if not (np.all(np.isfinite(s_in)) and np.all(np.isfinite(k_in))):
        bad = int(np.argmax(~(np.isfinite(s_in) & np.isfinite(k_in))))
        raise ValueError(f"from_curvature: non-finite value at sample {bad}")
    if s_in[0] != 0.0 or np.any(np.diff(s_in) <= 0):
        raise ValueError("from_curvature: s_m must start at 0 and increase strictly")
    if np.max(np.abs(k_in)) > 1.0 / 0.3:
        i = int(np.argmax(np.abs(k_in)))
        raise ValueError(
            f"from_curvature: |curvature| {abs(k_in[i]):.3g} 1/m at s={s_in[i]:.3f} m is a "
            "turning radius below 0.3 m; not walkable"
        )
    length = float(s_in[-1])
    n = max(int(math.ceil(length / _DS_M)), 2) + 1
    s = np.union1d(np.linspace(0.0, length, n), s_in)
    k = np.interp(s, s_in, k_in)
    ds = np.diff(s)
    # heading: exact integral of the piecewise-linear curvature
    psi = start_heading_rad + np.concatenate([[0.0], np.cumsum(0.5 * (k[1:] + k[:-1]) * ds)])
    # position: Simpson's rule on each interval with the mid-interval heading (exact for the
    # quadratic heading of a linear-curvature piece up to O(ds^5))
    psi_mid = 0.5 * (psi[1:] + psi[:-1]) - (k[1:] - k[:-1]) * ds / 8.0
    dx = ds / 6.0 * (np.cos(psi[:-1]) + 4.0 * np.cos(psi_mid) + np.cos(psi[1:]))
    dy = ds / 6.0 * (np.sin(psi[:-1]) + 4.0 * np.sin(psi_mid) + np.sin(psi[1:]))
    x0, y0 = (float(v) for v in start_xy_m)
    xy = np.column_stack(
        [x0 + np.concatenate([[0.0], np.cumsum(dx)]), y0 + np.concatenate([[0.0], np.cumsum(dy)])]
    )
    return Route(s_m=s, xy_m=xy, heading_rad=psi, curvature_1_m=k, kind=kind)


def _check_positive(name: str, value) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError) as e:
        raise ValueError(f"{name} must be a number, got {value!r}") from e
    if not math.isfinite(v) or v <= 0:
        raise ValueError(f"{name} must be positive and finite, got {value!r}")
    return v


def straight(
    length_m: float, *, heading_rad: float = 0.0, start_xy_m: Sequence[float] = (0.0, 0.0)
) -> Route:
    """A straight walk of ``length_m`` metres in direction ``heading_rad`` (CCW from east)."""
    L = _check_positive("straight: length_m", length_m)
    return from_curvature(
        [0.0, L],
        [0.0, 0.0],
        start_xy_m=start_xy_m,
        start_heading_rad=heading_rad,
        kind="straight",
    )


def circle(
    radius_m: float,
    turns: float | None = 1.0,
    *,
    length_m: float | None = None,
    direction: int = 1,
    heading_rad: float = 0.0,
    start_xy_m: Sequence[float] = (0.0, 0.0),
) -> Route:
    """A circle of ``radius_m``, starting at ``start_xy_m`` heading ``heading_rad``.

    Args:
        radius_m: radius of the pelvis path, metres (>= 0.3).
        turns: number of full turns (default 1); ignored when ``length_m`` is given.
        length_m: walked arc length instead of ``turns``.
        direction: ``+1`` counter-clockwise (turning left), ``-1`` clockwise.
    """
    r = _check_positive("circle: radius_m", radius_m)
    if direction not in (1, -1):
        raise ValueError(f"circle: direction must be +1 or -1, got {direction!r}")
    if length_m is not None:
        L = _check_positive("circle: length_m", length_m)
    else:
        L = 2.0 * math.pi * r * _check_positive("circle: turns", turns)
    k = direction / r
    return from_curvature(
        [0.0, L], [k, k], start_xy_m=start_xy_m, start_heading_rad=heading_rad, kind="circle"
    )


def waypoints(points_m, *, corner_radius_m: float = 0.75) -> Route:
    """Straight legs through ``points_m``, corners rounded by circular arcs.

    The route starts at the first point heading to the second and ends on the last leg's line
    (the last point is reached exactly when the corners are symmetric; in general it ends within
    a few millimetres of it, since fillets shorten the legs). Each fillet's radius is
    ``corner_radius_m``, reduced where a leg is too short to hold it.

    Args:
        points_m: ``(P >= 2, 2)`` floor positions, ENU metres.
        corner_radius_m: fillet radius, metres (>= 0.3).
    """
    p = np.asarray(points_m, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 2 or p.shape[0] < 2:
        raise ValueError(f"waypoints: points_m must be (P >= 2, 2), got {p.shape}")
    if not np.all(np.isfinite(p)):
        raise ValueError(
            f"waypoints: non-finite point at row {int(np.argmax(~np.isfinite(p).all(1)))}"
        )
    rc = _check_positive("waypoints: corner_radius_m", corner_radius_m)
    seg = np.diff(p, axis=0)
    seg_len = np.linalg.norm(seg, axis=1)
    if np.any(seg_len < 1e-6):
        raise ValueError(f"waypoints: points {int(np.argmin(seg_len))} and next coincide")
    hd = np.arctan2(seg[:, 1], seg[:, 0])
    turn = np.angle(np.exp(1j * np.diff(hd)))  # signed corner angles in (-pi, pi]
    if np.any(np.abs(turn) > math.radians(170)):
        raise ValueError("waypoints: a corner turns by more than 170 degrees (walk back instead)")
    # tangent length of each fillet, shrunk so two fillets never overlap on a leg
    radius = np.full(turn.shape, rc)
    for i in range(turn.size):
        share_in = seg_len[i] * (0.5 if i > 0 else 1.0)
        share_out = seg_len[i + 1] * (0.5 if i + 1 < turn.size else 1.0)
        limit = min(share_in, share_out)
        t_half = math.tan(abs(turn[i]) / 2.0)
        if radius[i] * t_half > limit:
            radius[i] = max(limit / max(t_half, 1e-12), 0.3)
    tang = radius * np.tan(np.abs(turn) / 2.0)
    # arc-length intervals [a_i, b_i] of the fillets along the route
    a, b = [], []
    s = 0.0
    for i in range(seg_len.size):
        start_cut = tang[i - 1] if i > 0 else 0.0
        end_cut = tang[i] if i < turn.size else 0.0
        straight_len = seg_len[i] - start_cut - end_cut
        if straight_len < -1e-9:
            raise ValueError(f"waypoints: leg {i} is too short for its corners")
        s += max(straight_len, 0.0)
        if i < turn.size:
            a.append(s)
            s += radius[i] * abs(turn[i])
            b.append(s)
    total = s
    grid = np.linspace(0.0, total, max(int(math.ceil(total / _DS_M)), 2) + 1)
    k = np.zeros_like(grid)
    for i in range(turn.size):
        if abs(turn[i]) < 1e-12:
            continue
        # smooth (C2) curvature ramps of length e centred on the fillet ends: a person does not
        # switch turning rate instantly, and the ramps keep the pelvis yaw acceleration
        # continuous; being symmetric about a_i and b_i they keep the corner's turn angle exact
        gap_before = a[i] - (b[i - 1] if i > 0 else -np.inf)
        gap_after = (a[i + 1] if i + 1 < turn.size else np.inf) - b[i]
        e = min(0.5, b[i] - a[i], gap_before, gap_after)
        kk = math.copysign(1.0 / radius[i], turn[i])
        k += kk * (_smoothstep((grid - a[i]) / e + 0.5) - _smoothstep((grid - b[i]) / e + 0.5))
    return from_curvature(grid, k, start_xy_m=p[0], start_heading_rad=hd[0], kind="waypoints")


def _smoothstep(x: np.ndarray) -> np.ndarray:
    """Quintic smooth step, 0 for ``x <= 0``, 1 for ``x >= 1``, C2."""
    x = np.clip(x, 0.0, 1.0)
    return x**3 * (10.0 - 15.0 * x + 6.0 * x**2)


def free(
    length_m: float,
    curvature_fn: Callable[[np.ndarray], np.ndarray] | None = None,
    *,
    seed: int | None = None,
    max_curvature_1_m: float = 0.4,
    wavelength_m: tuple[float, float] = (3.0, 12.0),
    heading_rad: float = 0.0,
    start_xy_m: Sequence[float] = (0.0, 0.0),
) -> Route:
    """A free route: ``curvature_fn(s)`` (1/m) or a random smooth curvature from ``seed``.

    The random profile is a sum of four sinusoids in ``s`` with wavelengths drawn uniformly in
    ``wavelength_m`` and random phases, scaled so ``max |kappa| = max_curvature_1_m`` and
    tapered to zero over the first and last metre (the walker starts and stops on a straight).

    Args:
        length_m: arc length, metres.
        curvature_fn: vectorised function of arc length (metres) returning curvature (1/m).
        seed: random seed for the random profile (required when ``curvature_fn`` is None).
    """
    L = _check_positive("free: length_m", length_m)
    s = np.linspace(0.0, L, max(int(math.ceil(L / _DS_M)), 2) + 1)
    if curvature_fn is not None:
        k = np.asarray(curvature_fn(s), dtype=np.float64)
        if k.shape != s.shape:
            raise ValueError(f"free: curvature_fn returned shape {k.shape}, expected {s.shape}")
    else:
        if seed is None:
            raise ValueError("free: give curvature_fn or seed")
        rng = np.random.default_rng(seed)
        lam = rng.uniform(*wavelength_m, size=4)
        ph = rng.uniform(0, 2 * np.pi, size=4)
        amp = rng.uniform(0.5, 1.0, size=4)
        k = (amp[:, None] * np.sin(2 * np.pi * s[None, :] / lam[:, None] + ph[:, None])).sum(0)
        taper = np.clip(np.minimum(s, L - s) / min(1.0, L / 4), 0.0, 1.0)
        taper = taper**2 * (3 - 2 * taper)
        k = k * taper
        m = np.max(np.abs(k))
        k = k * (max_curvature_1_m / m if m > 0 else 0.0)
    return from_curvature(s, k, start_xy_m=start_xy_m, start_heading_rad=heading_rad, kind="free")
