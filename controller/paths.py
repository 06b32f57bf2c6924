"""Desired paths η_d(γ) = (x_d, y_d, ψ_d) and speed assignments v_d(γ) (Sec. 3 of the paper).

Every path returns, at a value of the path parameter γ, the point and its first and
second derivatives with respect to γ, all analytic (math page §3). Positions are in
the NED plane (x north, y east, metres); the heading follows the tangent,
``ψ_d = atan2(y_dᵞ, x_dᵞ) + offset``, with

    ψ_dᵞ  = (x_dᵞ y_dᵞᵞ − y_dᵞ x_dᵞᵞ) / Q,            Q = x_dᵞ² + y_dᵞ²
    ψ_dᵞᵞ = (x_dᵞ y_dᵞᵞᵞ − y_dᵞ x_dᵞᵞᵞ) / Q − ψ_dᵞ Q' / Q,   Q' = 2 (x_dᵞ x_dᵞᵞ + y_dᵞ y_dᵞᵞ)

so each curve only supplies its position and three derivatives. ψ_d itself is
returned in (−π, π]; the controller only ever uses the wrapped difference ψ − ψ_d
(math page §3), so the branch of atan2 never shows in what it computes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple, Protocol

import numpy as np

_new = tuple.__new__  # a NamedTuple from all its fields, without a Python-level call


class PathPoint(NamedTuple):
    """η_d(γ), η_dᵞ and η_dᵞᵞ, flattened: x, y [m], ψ [rad] and their γ-derivatives."""

    x: float
    y: float
    psi: float
    x_g: float
    y_g: float
    psi_g: float
    x_gg: float
    y_gg: float
    psi_gg: float


class Path(Protocol):
    def evaluate(self, gamma: float) -> PathPoint: ...


def _heading_point(
    x: float, y: float,
    x1: float, y1: float, x2: float, y2: float, x3: float, y3: float,
    offset: float,
) -> PathPoint:
    """Tangent heading and its γ-derivatives from position derivatives (math page §3)."""
    q = x1 * x1 + y1 * y1
    if q <= 0.0:
        raise ValueError("path tangent vanishes: heading undefined")
    psi = math.atan2(y1, x1) + offset
    psi = math.atan2(math.sin(psi), math.cos(psi)) if offset else psi
    n = x1 * y2 - y1 * x2
    psi_g = n / q
    dq = 2.0 * (x1 * x2 + y1 * y2)
    psi_gg = (x1 * y3 - y1 * x3) / q - psi_g * dq / q
    return _new(PathPoint, (x, y, psi, x1, y1, psi_g, x2, y2, psi_gg))  # as PathPoint(...)


def _quotient_derivatives(N, Dd):
    """q = N/D and its first three derivatives, from those of N and D (Leibniz on N = qD)."""
    D, D1, D2, D3 = Dd
    q0 = N[0] / D
    q1 = (N[1] - q0 * D1) / D
    q2 = (N[2] - 2.0 * q1 * D1 - q0 * D2) / D
    q3 = (N[3] - 3.0 * q2 * D1 - 3.0 * q1 * D2 - q0 * D3) / D
    return q0, q1, q2, q3


@dataclass(frozen=True)
class LemniscateBernoulli:
    """Lemniscate of Bernoulli of half-width ``a`` [m], θ = γ/a (math page §3)::

        x_d = a cos θ / (1 + sin² θ),   y_d = a sin θ cos θ / (1 + sin² θ)

    It starts at (a, 0) heading π/2 and |dp/dγ| = 1/√(1 + sin² θ) ∈ [0.71, 1], so γ is
    close to arc length and v_d(γ) is close to the speed in m/s.
    """

    a_m: float
    center_north_m: float = 0.0
    center_east_m: float = 0.0
    heading_offset_rad: float = 0.0

    def __post_init__(self) -> None:
        # the products of a that every evaluation used, formed once (the same values:
        # each was a product of a and constants only)
        a = self.a_m
        object.__setattr__(self, "_a_products", (
            -a, 0.5 * a, -2.0 * a, -4.0 * a, 1.0 / a, 1.0 / (a * a), 1.0 / (a * a * a)))

    def evaluate(self, gamma: float) -> PathPoint:
        a = self.a_m
        na, ha, m2a, m4a, k1, k2, k3 = self._a_products
        th = gamma / a
        s, c = math.sin(th), math.cos(th)
        s2, c2 = 2.0 * s * c, c * c - s * s  # sin 2θ, cos 2θ
        # Denominator D = 1 + sin²θ and its θ-derivatives.
        D = 1.0 + s * s
        D1, D2, D3 = s2, 2.0 * c2, -4.0 * s2
        # q = N/D and its θ-derivatives for x (N = a cos θ) and y (N = ½ a sin 2θ), by
        # Leibniz on N = q D (_quotient_derivatives written out: the hot path of the
        # paper's scenario), then d/dγ = (1/a) d/dθ
        n0, n1, n2, n3 = a * c, na * s, na * c, a * s
        x0 = n0 / D
        x1 = (n1 - x0 * D1) / D
        x2 = (n2 - 2.0 * x1 * D1 - x0 * D2) / D
        x3 = (n3 - 3.0 * x2 * D1 - 3.0 * x1 * D2 - x0 * D3) / D
        n0, n1, n2, n3 = ha * s2, a * c2, m2a * s2, m4a * c2
        y0 = n0 / D
        y1 = (n1 - y0 * D1) / D
        y2 = (n2 - 2.0 * y1 * D1 - y0 * D2) / D
        y3 = (n3 - 3.0 * y2 * D1 - 3.0 * y1 * D2 - y0 * D3) / D
        x1, y1, x2, y2, x3, y3 = x1 * k1, y1 * k1, x2 * k2, y2 * k2, x3 * k3, y3 * k3
        # _heading_point(x0 + c_n, y0 + c_e, x1, y1, x2, y2, x3, y3, offset) written out
        q = x1 * x1 + y1 * y1
        if q <= 0.0:
            raise ValueError("path tangent vanishes: heading undefined")
        offset = self.heading_offset_rad
        psi = math.atan2(y1, x1) + offset
        psi = math.atan2(math.sin(psi), math.cos(psi)) if offset else psi
        psi_g = (x1 * y2 - y1 * x2) / q
        dq = 2.0 * (x1 * x2 + y1 * y2)
        psi_gg = (x1 * y3 - y1 * x3) / q - psi_g * dq / q
        return _new(PathPoint, (x0 + self.center_north_m, y0 + self.center_east_m, psi, x1,
                                y1, psi_g, x2, y2, psi_gg))


@dataclass(frozen=True)
class LemniscateGerono:
    """Lemniscate of Gerono of half-width ``a`` [m], θ = γ/a: x_d = a cos θ, y_d = a sin θ cos θ."""

    a_m: float
    center_north_m: float = 0.0
    center_east_m: float = 0.0
    heading_offset_rad: float = 0.0

    def evaluate(self, gamma: float) -> PathPoint:
        a = self.a_m
        th = gamma / a
        s, c = math.sin(th), math.cos(th)
        s2, c2 = 2.0 * s * c, c * c - s * s
        # θ-derivatives, then scaled to γ: x = a c, y = (a/2) sin 2θ.
        return _heading_point(
            a * c + self.center_north_m, 0.5 * a * s2 + self.center_east_m,
            -s, c2,
            -c / a, -2.0 * s2 / a,
            s / (a * a), -4.0 * c2 / (a * a),
            self.heading_offset_rad,
        )


@dataclass(frozen=True)
class Circle:
    """Circle of radius R [m] about a centre, γ = arc length, starting due north of the centre.

    ``x_d = c_n + R cos(γ/R)``, ``y_d = c_e + d R sin(γ/R)`` with d = +1 clockwise seen
    from above (north → east, the sense of positive ψ) and d = −1 anticlockwise.
    """

    radius_m: float
    center_north_m: float = 0.0
    center_east_m: float = 0.0
    clockwise: bool = True
    heading_offset_rad: float = 0.0

    def evaluate(self, gamma: float) -> PathPoint:
        R = self.radius_m
        d = 1.0 if self.clockwise else -1.0
        th = gamma / R
        s, c = math.sin(th), math.cos(th)
        return _heading_point(
            self.center_north_m + R * c, self.center_east_m + d * R * s,
            -s, d * c,
            -c / R, -d * s / R,
            s / (R * R), -d * c / (R * R),
            self.heading_offset_rad,
        )


@dataclass(frozen=True)
class StraightLine:
    """Straight line through a start point with course χ, γ = arc length."""

    start_north_m: float
    start_east_m: float
    course_rad: float
    heading_offset_rad: float = 0.0

    def evaluate(self, gamma: float) -> PathPoint:
        c, s = math.cos(self.course_rad), math.sin(self.course_rad)
        return _heading_point(
            self.start_north_m + gamma * c, self.start_east_m + gamma * s,
            c, s, 0.0, 0.0, 0.0, 0.0,
            self.heading_offset_rad,
        )


# ---- speed assignments v_d(γ) ------------------------------------------------------------


class SpeedAssignment(Protocol):
    def evaluate(self, gamma: float) -> tuple[float, float]:
        """(v_d(γ), v_dᵞ(γ))."""
        ...


@dataclass(frozen=True)
class ConstantSpeed:
    v0_m_s: float

    def evaluate(self, gamma: float) -> tuple[float, float]:
        return self.v0_m_s, 0.0


@dataclass(frozen=True)
class SinusoidalSpeed:
    """v_d(γ) = v0 + A sin(k γ); the paper's is 0.5 − 0.2 sin(2γ/a)."""

    v0_m_s: float
    amplitude_m_s: float
    k_rad_per_m: float

    def evaluate(self, gamma: float) -> tuple[float, float]:
        kg = self.k_rad_per_m * gamma
        return (
            self.v0_m_s + self.amplitude_m_s * math.sin(kg),
            self.amplitude_m_s * self.k_rad_per_m * math.cos(kg),
        )


def wrap_angle(a: float) -> float:
    """Wrap to [−π, π)."""
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def period(path) -> float | None:
    """The γ-length of one lap of a closed path (None for an open one, a line)."""
    if isinstance(path, (LemniscateBernoulli, LemniscateGerono)):
        return 2.0 * math.pi * path.a_m
    if isinstance(path, Circle):
        return 2.0 * math.pi * path.radius_m
    if getattr(path, "closed", False):  # controller.spline.WaypointPath, a loop
        return path.length
    return None


def nearest_gamma(path: Path, north_m: float, east_m: float, gamma_min: float,
                  gamma_max: float, samples: int = 2000) -> float:
    """γ of the path point nearest (north, east) on [γ_min, γ_max] (grid then golden refine).

    Used to choose γ₀ (math page §4) when the configuration does not fix it.
    """
    best_g, best_d = gamma_min, math.inf
    step = (gamma_max - gamma_min) / samples
    for i in range(samples + 1):
        g = gamma_min + i * step
        p = path.evaluate(g)
        d = (p.x - north_m) ** 2 + (p.y - east_m) ** 2
        if d < best_d:
            best_g, best_d = g, d
    lo, hi = best_g - step, best_g + step
    ratio = (math.sqrt(5.0) - 1.0) / 2.0
    for _ in range(60):
        m1 = hi - ratio * (hi - lo)
        m2 = lo + ratio * (hi - lo)
        p1, p2 = path.evaluate(m1), path.evaluate(m2)
        d1 = (p1.x - north_m) ** 2 + (p1.y - east_m) ** 2
        d2 = (p2.x - north_m) ** 2 + (p2.y - east_m) ** 2
        if d1 < d2:
            hi = m2
        else:
            lo = m1
    return 0.5 * (lo + hi)


def sample_path(path, n: int = 4000) -> np.ndarray:
    """γ, |dp/dγ| and curvature of ``path`` (anything with ``length`` and ``evaluate``) at
    n + 1 points over [0, length] (the waypoint paths' ``sample``)."""
    g = np.linspace(0.0, path.length, n + 1)
    out = np.empty((n + 1, 3))
    for k, gk in enumerate(g):
        p = path.evaluate(float(gk))
        q = math.hypot(p.x_g, p.y_g)
        out[k] = gk, q, abs(p.x_g * p.y_gg - p.y_g * p.x_gg) / q ** 3
    return out
