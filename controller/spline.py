"""A mission's path: its waypoints and speeds in, (path, speed assignment) out.

:func:`waypoint_path` validates the waypoints and builds, by default, the operator's
straight legs joined by smooth turns (:class:`controller.legs.LegPath`), or, for a
mission meant as a curve (``shape = "spline"``), the quintic spline of this module.

:class:`WaypointPath` follows the :class:`controller.paths.Path` interface: ``evaluate(γ)``
returns the point, the tangent heading and their first and second γ-derivatives, all
analytic. Construction, in the horizontal NED plane:

1. a quintic interpolating spline through the waypoints, parameterised by chord length
   (periodic when the mission closes on its first point; otherwise with zero second and
   third derivatives at both ends, so the straight extensions past the ends join it C³);
2. re-parameterisation to arc length: each span between two waypoints is cut into pieces
   of at most ``resample_m`` of arc length (Gauss-Legendre quadrature of |dp/du|, inverted
   by Newton's method), and a second quintic spline in arc length is fitted through those
   points. It passes through every waypoint exactly, at γ = the arc length from the first,
   and |dp/dγ| stays within about 1e-3 of 1 (``WaypointPath.speed_range``, measured).

Quintic rather than cubic: the heading's second derivative ψ_dᵞᵞ involves the third
derivative of position, which a cubic spline has only piecewise constant (jumping at the
knots). A quintic is C⁴, so ψ_d is C³ and every signal the controller uses is continuous.

Past the ends of an open path (γ < 0 or γ > length) the path continues as a straight line
along the end tangent; :class:`MissionSpeed` makes v_d fall to zero at the end and turn
negative past it, so γ settles at the last waypoint: the vessel holds station there.
A closed path is periodic in γ with period ``length``.

Everything here is pure maths (numpy, scipy.interpolate for the fit); no I/O.
"""

from __future__ import annotations

import bisect
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from .legs import LegPath, PathError
from .paths import PathPoint, _heading_point, sample_path

__all__ = ["LegPath", "MissionSpeed", "PathError", "PathLimits", "Waypoint", "WaypointPath",
           "waypoint_path"]

SHAPES = ("legs", "spline")  # a mission's path: straight legs with turns, or the spline

_GL_X, _GL_W = np.polynomial.legendre.leggauss(8)


@dataclass(frozen=True)
class PathLimits:
    """Validation limits: ``min_spacing_m`` between consecutive waypoints (closer ones are
    duplicates), ``min_turn_radius_m`` for the spline's smallest radius of curvature,
    ``max_range_m`` of any waypoint from the origin, ``close_tol_m``: a last waypoint this
    close to the first closes the loop."""

    min_spacing_m: float = 0.5
    min_turn_radius_m: float = 5.0
    max_range_m: float = 2000.0
    close_tol_m: float = 0.5


def _fit(u: np.ndarray, pts: np.ndarray, closed: bool):
    from scipy.interpolate import make_interp_spline

    if closed:
        return [make_interp_spline(u, pts[:, j], k=5, bc_type="periodic") for j in (0, 1)]
    bc = ([(2, 0.0), (3, 0.0)], [(2, 0.0), (3, 0.0)])
    return [make_interp_spline(u, pts[:, j], k=5, bc_type=bc) for j in (0, 1)]


def _speed_at(spl, u):
    return np.hypot(spl[0](u, 1), spl[1](u, 1))


def _span_samples(spl, a: float, b: float, targets_frac, n: int = 64):
    """Arc length L of span [a, b] and the u at which arc length reaches L·targets_frac.

    Cumulative arc length on an n-interval grid by 8-point Gauss-Legendre, then Newton's
    method (vectorised) on each target, started by linear interpolation of the grid.
    """
    edges = np.linspace(a, b, n + 1)
    h = edges[1] - edges[0]
    nodes = edges[:-1, None] + 0.5 * h * (_GL_X[None, :] + 1.0)
    inc = 0.5 * h * (_speed_at(spl, nodes.ravel()).reshape(nodes.shape) @ _GL_W)
    cum = np.concatenate([[0.0], np.cumsum(inc)])
    L = float(cum[-1])
    tgt = L * np.asarray(targets_frac, dtype=float)
    u = np.interp(tgt, cum, edges)
    for _ in range(4):
        i = np.clip(np.searchsorted(edges, u, side="right") - 1, 0, n - 1)
        lo = edges[i]
        x = lo[:, None] + 0.5 * (u - lo)[:, None] * (_GL_X[None, :] + 1.0)
        part = 0.5 * (u - lo) * (_speed_at(spl, x.ravel()).reshape(x.shape) @ _GL_W)
        u = np.clip(u - (cum[i] + part - tgt) / _speed_at(spl, u), a, b)
    return L, u


class WaypointPath:
    """Quintic spline through ``points`` [(north, east) m], γ ≈ arc length [m].

    ``closed``: periodic (the caller has already dropped a last point equal to the first).
    ``waypoint_gamma`` holds γ of each waypoint (0 for the first); ``length`` the γ-length
    (one lap of a closed path). Build through :func:`waypoint_path`, which validates.
    """

    def __init__(self, points: Sequence[tuple[float, float]], closed: bool,
                 resample_m: float = 1.0, heading_offset_rad: float = 0.0):
        pts = np.asarray(points, dtype=float)
        if closed:
            pts = np.vstack([pts, pts[:1]])
        chord = np.hypot(*np.diff(pts, axis=0).T)
        u = np.concatenate([[0.0], np.cumsum(chord)])
        spl = _fit(u, pts, closed)
        # resample each span at equal arc length; the waypoints stay sample points
        s_nodes, p_nodes, wp_gamma = [0.0], [pts[0]], [0.0]
        s = 0.0
        for i in range(len(u) - 1):
            L, _ = _span_samples(spl, u[i], u[i + 1], [])
            m = max(2, math.ceil(L / resample_m))
            _, uj = _span_samples(spl, u[i], u[i + 1], np.arange(1, m) / m)
            s_nodes.extend(s + L * np.arange(1, m) / m)
            p_nodes.extend(np.column_stack([spl[0](uj), spl[1](uj)]))
            s += L
            s_nodes.append(s)
            p_nodes.append(pts[i + 1])
            wp_gamma.append(s)
        s_arr, p_arr = np.array(s_nodes), np.array(p_nodes)
        spl2 = _fit(s_arr, p_arr, closed)
        self.closed = closed
        self.length = float(s)
        self.waypoint_gamma = tuple(wp_gamma[:-1] if closed else wp_gamma)
        self.heading_offset_rad = heading_offset_rad
        self.points = tuple((float(a), float(b)) for a, b in (pts[:-1] if closed else pts))
        # Taylor coefficients per knot interval: c[k] = p^(k)(x_i)/k!, k = 0..5
        xb = s_arr[:-1]
        fact = (1.0, 1.0, 2.0, 6.0, 24.0, 120.0)
        cx = [spl2[0](xb, k) / fact[k] for k in range(6)]
        cy = [spl2[1](xb, k) / fact[k] for k in range(6)]
        self._breaks = [float(v) for v in s_arr]
        self._cx = [tuple(float(c[i]) for c in cx) for i in range(len(xb))]
        self._cy = [tuple(float(c[i]) for c in cy) for i in range(len(xb))]
        self._n = len(self._cx)
        end = self._raw(self.length - 1e-12)
        start = self._raw(0.0)
        self._start = start
        self._end = end

    def _raw(self, g: float):
        """Position and three derivatives on [0, length] (Horner on the knot interval)."""
        br = self._breaks
        i = bisect.bisect_right(br, g) - 1
        if i < 0:
            i = 0
        elif i >= self._n:
            i = self._n - 1
        t = g - br[i]
        a0, a1, a2, a3, a4, a5 = self._cx[i]
        b0, b1, b2, b3, b4, b5 = self._cy[i]
        return ((a0 + t * (a1 + t * (a2 + t * (a3 + t * (a4 + t * a5)))),
                 a1 + t * (2 * a2 + t * (3 * a3 + t * (4 * a4 + t * 5 * a5))),
                 2 * a2 + t * (6 * a3 + t * (12 * a4 + t * 20 * a5)),
                 6 * a3 + t * (24 * a4 + t * 60 * a5)),
                (b0 + t * (b1 + t * (b2 + t * (b3 + t * (b4 + t * b5)))),
                 b1 + t * (2 * b2 + t * (3 * b3 + t * (4 * b4 + t * 5 * b5))),
                 2 * b2 + t * (6 * b3 + t * (12 * b4 + t * 20 * b5)),
                 6 * b3 + t * (24 * b4 + t * 60 * b5)))

    def evaluate(self, gamma: float) -> PathPoint:
        L = self.length
        if self.closed:
            g = gamma % L
        elif gamma < 0.0 or gamma > L:
            # straight extension along the end tangent (the spline's 2nd and 3rd
            # derivatives vanish at the ends, so the join is C³)
            (x0, x1, _, _), (y0, y1, _, _) = self._start if gamma < 0.0 else self._end
            d = gamma if gamma < 0.0 else gamma - L
            return _heading_point(x0 + d * x1, y0 + d * y1, x1, y1, 0.0, 0.0, 0.0, 0.0,
                                  self.heading_offset_rad)
        else:
            g = gamma
        (x0, x1, x2, x3), (y0, y1, y2, y3) = self._raw(g)
        return _heading_point(x0, y0, x1, y1, x2, y2, x3, y3, self.heading_offset_rad)

    def sample(self, n: int = 4000) -> np.ndarray:
        """γ, |dp/dγ| and curvature at n + 1 points over [0, length]."""
        return sample_path(self, n)

    def speed_range(self, n: int = 4000) -> tuple[float, float]:
        """min and max of |dp/dγ| (1 would be exact arc length)."""
        s = self.sample(n)
        return float(s[:, 1].min()), float(s[:, 1].max())


def _smootherstep(t: float) -> tuple[float, float]:
    """C² step 0 → 1 on [0, 1] (6t⁵ − 15t⁴ + 10t³) and its derivative."""
    if t <= 0.0:
        return 0.0, 0.0
    if t >= 1.0:
        return 1.0, 0.0
    return t * t * t * (t * (6.0 * t - 15.0) + 10.0), 30.0 * t * t * (t - 1.0) ** 2


@dataclass(frozen=True)
class MissionSpeed:
    """v_d(γ) from a mission's speed changes, blended smoothly; stops at an open path's end.

    ``changes``: (γ where the speed changes, new speed [m/s]), sorted; before the first
    change the speed is ``v0_m_s``. Each change blends in over ``blend_m`` of γ (C²).
    On a closed path (``period`` set) v_d is periodic: the speed in force at the end of the
    lap blends back to the lap's initial speed over the last ``blend_m`` before the closing
    point. On an open path (``stop_at`` set) v_d is multiplied by tanh((stop_at − γ)/d):
    zero at the last waypoint, negative past it, so γ settles there (hold at the end).
    """

    v0_m_s: float
    changes: tuple[tuple[float, float], ...] = ()
    blend_m: float = 5.0
    period: float | None = None
    stop_at: float | None = None
    stop_m: float = 2.0

    def _schedule(self, g: float) -> tuple[float, float]:
        v, dv, prev = self.v0_m_s, 0.0, self.v0_m_s
        for g0, v1 in self.changes:
            s, ds = _smootherstep((g - g0) / self.blend_m)
            v += (v1 - prev) * s
            dv += (v1 - prev) * ds / self.blend_m
            prev = v1
        if self.period is not None and prev != self.v0_m_s:
            s, ds = _smootherstep((g - (self.period - self.blend_m)) / self.blend_m)
            v += (self.v0_m_s - prev) * s
            dv += (self.v0_m_s - prev) * ds / self.blend_m
        return v, dv

    def evaluate(self, gamma: float) -> tuple[float, float]:
        if self.period is not None:
            return self._schedule(gamma % self.period)
        v, dv = self._schedule(gamma)
        if self.stop_at is None:
            return v, dv
        th = math.tanh((self.stop_at - gamma) / self.stop_m)
        return v * th, dv * th - v * (1.0 - th * th) / self.stop_m


@dataclass(frozen=True)
class Waypoint:
    """One usable waypoint: NED position [m] and the speed in force from it on (or None)."""

    north_m: float
    east_m: float
    speed_m_s: float | None = None
    label: str = ""


def _check_spline_radius(path: WaypointPath, body, limits: PathLimits) -> None:
    """PathError if the spline turns tighter than ``min_turn_radius_m`` (sampled every 5 cm)."""
    s = path.sample(max(2000, int(path.length / 0.05)))
    k = int(np.argmax(s[:, 2]))
    if s[k, 2] * limits.min_turn_radius_m > 1.0:
        g = s[k, 0]
        near = int(np.argmin([abs(g - wg) for wg in path.waypoint_gamma]))
        name = body[near].label or f"waypoint {near + 1}"
        raise PathError(f"turn near {name} has radius {1.0 / s[k, 2]:.1f} m, tighter than the "
                        f"minimum {limits.min_turn_radius_m:g} m")


def waypoint_path(waypoints: Sequence[Waypoint], default_speed_m_s: float,
                  limits: PathLimits = PathLimits(), resample_m: float = 1.0,
                  blend_m: float = 5.0, *, shape: str = "legs",
                  turn_radius_m: float | None = None, transition_m: float | None = None,
                  ) -> tuple[WaypointPath | LegPath, MissionSpeed]:
    """Validate waypoints and build (path, speed assignment); PathError (one line) if bad.

    ``shape``: ``"legs"`` (the default) follows the operator's straight legs, joined at
    each inner waypoint by a turn of radius ``turn_radius_m`` (default twice
    ``min_turn_radius_m``) with curvature transitions ``transition_m`` long (default half
    the radius), :class:`controller.legs.LegPath`; ``"spline"`` the quintic spline
    through the waypoints (:class:`WaypointPath`), for a mission meant as a curve.

    Refused: fewer than two usable points (three for a loop), two consecutive points
    closer than ``min_spacing_m`` (duplicates), a point farther than ``max_range_m`` from
    the origin, a turn tighter than ``min_turn_radius_m`` (of the spline; or of a leg
    turn shrunk to fit between short legs), a reversal on legs, a non-positive or
    non-finite speed.
    """
    if shape not in SHAPES:
        raise PathError(f"path shape must be one of {', '.join(SHAPES)}, got {shape!r}")
    if not math.isfinite(default_speed_m_s) or default_speed_m_s <= 0.0:
        raise PathError(f"default speed must be positive, got {default_speed_m_s:g} m/s")
    wps = list(waypoints)
    for k, w in enumerate(wps):
        name = w.label or f"waypoint {k + 1}"
        if not (math.isfinite(w.north_m) and math.isfinite(w.east_m)):
            raise PathError(f"{name}: position is not finite")
        r = math.hypot(w.north_m, w.east_m)
        if r > limits.max_range_m:
            raise PathError(f"{name}: {r:.0f} m from the origin, beyond the range limit "
                            f"{limits.max_range_m:g} m")
        if w.speed_m_s is not None and not (math.isfinite(w.speed_m_s) and w.speed_m_s > 0):
            raise PathError(f"{name}: speed must be positive, got {w.speed_m_s:g} m/s")
    if len(wps) < 2:
        raise PathError(f"a mission needs at least two usable waypoints, got {len(wps)}")
    closed = len(wps) >= 3 and math.hypot(wps[-1].north_m - wps[0].north_m,
                                          wps[-1].east_m - wps[0].east_m) <= limits.close_tol_m
    body = wps[:-1] if closed else wps
    for k in range(1, len(body) + (1 if closed else 0)):
        a, b = body[k - 1], body[k % len(body)]
        d = math.hypot(b.north_m - a.north_m, b.east_m - a.east_m)
        if d < limits.min_spacing_m:
            name = b.label or f"waypoint {k % len(body) + 1}"
            raise PathError(f"{name}: duplicate of the previous waypoint ({d:.2f} m apart, "
                            f"minimum {limits.min_spacing_m:g} m)")
    if closed and len(body) < 3:
        raise PathError("a closed mission needs at least three distinct waypoints")
    if shape == "legs":
        radius = 2.0 * limits.min_turn_radius_m if turn_radius_m is None else turn_radius_m
        if radius < limits.min_turn_radius_m:
            raise PathError(f"turn radius {radius:g} m is below the minimum "
                            f"{limits.min_turn_radius_m:g} m")
        path = LegPath([(w.north_m, w.east_m) for w in body], closed,
                       turn_radius_m=radius,
                       transition_m=0.5 * radius if transition_m is None else transition_m,
                       min_radius_m=limits.min_turn_radius_m,
                       labels=[w.label or f"waypoint {k + 1}" for k, w in enumerate(body)])
    else:
        path = WaypointPath([(w.north_m, w.east_m) for w in body], closed, resample_m)
        _check_spline_radius(path, body, limits)
    changes = []
    current = default_speed_m_s
    for w, g in zip(body, path.waypoint_gamma, strict=False):
        if w.speed_m_s is not None and w.speed_m_s != current:
            changes.append((g, w.speed_m_s))
            current = w.speed_m_s
    v0 = default_speed_m_s
    if changes and changes[0][0] == 0.0:
        v0 = changes.pop(0)[1]
    speed = MissionSpeed(v0, tuple(changes), blend_m,
                         period=path.length if closed else None,
                         stop_at=None if closed else path.length)
    return path, speed
