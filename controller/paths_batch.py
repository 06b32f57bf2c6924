"""The paths and speed assignments of :mod:`controller.paths`, vectorised over N of a kind.

:class:`BatchPath` evaluates N paths of one type (each with its own numbers) at N values
of γ at once, :class:`BatchSpeed` N speed assignments; every quantity is a numpy array of
shape (N,). Each operation is the scalar code's operation, in the same order, on float64,
so element i equals ``paths[i].evaluate(gamma[i])`` to round-off (the vectorised adaptive
law of :mod:`controller.adaptive_batch` is their one caller). :data:`PATHS` and
:data:`SPEEDS` are the types that have a vectorised form.
"""

from __future__ import annotations

import math

import numpy as np

from .paths import (
    Circle,
    ConstantSpeed,
    LemniscateBernoulli,
    LemniscateGerono,
    SinusoidalSpeed,
    StraightLine,
    _quotient_derivatives,  # elementwise: the same arithmetic on (N,) arrays
)

PATHS = (LemniscateBernoulli, LemniscateGerono, Circle, StraightLine)
SPEEDS = (ConstantSpeed, SinusoidalSpeed)
TWO_PI = 2.0 * math.pi


def column(values) -> np.ndarray:
    """``values`` as a float64 array of shape (N,)."""
    return np.array(values, dtype=float)


def wrap_angles(a):
    """:func:`controller.paths.wrap_angle` on an array: wrap to [−π, π)."""
    return np.remainder(a + math.pi, TWO_PI) - math.pi


def _heading_point(x, y, x1, y1, x2, y2, x3, y3, offset, has_offset):
    """controller.paths._heading_point: ψ_d, ψ_dᵞ, ψ_dᵞᵞ from the position's derivatives."""
    q = x1 * x1 + y1 * y1
    psi = np.arctan2(y1, x1) + offset
    if has_offset:
        psi = np.where(offset != 0.0, np.arctan2(np.sin(psi), np.cos(psi)), psi)
    n = x1 * y2 - y1 * x2
    psi_g = n / q
    dq = 2.0 * (x1 * x2 + y1 * y2)
    psi_gg = (x1 * y3 - y1 * x3) / q - psi_g * dq / q
    return x, y, psi, x1, y1, psi_g, x2, y2, psi_gg


class BatchPath:
    """N paths of one type of :data:`PATHS`; :meth:`evaluate` gives the fields of a
    :class:`~controller.paths.PathPoint` as a 9-tuple of (N,) arrays."""

    def __init__(self, paths):
        kind = type(paths[0])
        if kind not in PATHS or any(type(p) is not kind for p in paths):
            raise ValueError(f"a batch of paths is of one type of {[k.__name__ for k in PATHS]}")
        self.kind = kind
        if kind is LemniscateBernoulli or kind is LemniscateGerono:
            self.a = column([p.a_m for p in paths])
            self.cn = column([p.center_north_m for p in paths])
            self.ce = column([p.center_east_m for p in paths])
            self.k1, self.k2, self.k3 = 1.0 / self.a, 1.0 / (self.a * self.a), \
                1.0 / (self.a * self.a * self.a)
        elif kind is Circle:
            self.R = column([p.radius_m for p in paths])
            self.cn = column([p.center_north_m for p in paths])
            self.ce = column([p.center_east_m for p in paths])
            self.d = column([1.0 if p.clockwise else -1.0 for p in paths])
        else:
            course = [p.course_rad for p in paths]
            self.c = column([math.cos(a) for a in course])
            self.s = column([math.sin(a) for a in course])
            self.n0 = column([p.start_north_m for p in paths])
            self.e0 = column([p.start_east_m for p in paths])
        self.off = column([p.heading_offset_rad for p in paths])
        self.has_off = bool(np.any(self.off != 0.0))

    def evaluate(self, g):
        """η_d(γ), η_dᵞ, η_dᵞᵞ at γ = ``g`` (shape (N,)): x, y, ψ, x_g … ψ_gg."""
        kind, off, ho = self.kind, self.off, self.has_off
        if kind is LemniscateBernoulli:
            a = self.a
            th = g / a
            s, c = np.sin(th), np.cos(th)
            s2, c2 = 2.0 * s * c, c * c - s * s
            D = 1.0 + s * s
            Dd = (D, s2, 2.0 * c2, -4.0 * s2)
            Nx = (a * c, -a * s, -a * c, a * s)
            Ny = (0.5 * a * s2, a * c2, -2.0 * a * s2, -4.0 * a * c2)
            x0, x1, x2, x3 = _quotient_derivatives(Nx, Dd)
            y0, y1, y2, y3 = _quotient_derivatives(Ny, Dd)
            k1, k2, k3 = self.k1, self.k2, self.k3
            return _heading_point(x0 + self.cn, y0 + self.ce, x1 * k1, y1 * k1, x2 * k2,
                                  y2 * k2, x3 * k3, y3 * k3, off, ho)
        if kind is LemniscateGerono:
            a = self.a
            th = g / a
            s, c = np.sin(th), np.cos(th)
            s2, c2 = 2.0 * s * c, c * c - s * s
            aa = a * a
            return _heading_point(a * c + self.cn, 0.5 * a * s2 + self.ce, -s, c2,
                                  -c / a, -2.0 * s2 / a, s / aa, -4.0 * c2 / aa, off, ho)
        if kind is Circle:
            R, d = self.R, self.d
            th = g / R
            s, c = np.sin(th), np.cos(th)
            RR = R * R
            return _heading_point(self.cn + R * c, self.ce + d * R * s, -s, d * c,
                                  -c / R, -d * s / R, s / RR, -d * c / RR, off, ho)
        z = np.zeros_like(g)
        return _heading_point(self.n0 + g * self.c, self.e0 + g * self.s,
                              self.c + z, self.s + z, z, z, z, z, off, ho)


class BatchSpeed:
    """N speed assignments of one type of :data:`SPEEDS`; :meth:`evaluate` gives
    (v_d, v_dᵞ)."""

    def __init__(self, speeds):
        kind = type(speeds[0])
        if kind not in SPEEDS or any(type(s) is not kind for s in speeds):
            raise ValueError(f"a batch of speeds is of one type of "
                             f"{[k.__name__ for k in SPEEDS]}")
        self.kind = kind
        self.v0 = column([s.v0_m_s for s in speeds])
        if self.kind is SinusoidalSpeed:
            self.A = column([s.amplitude_m_s for s in speeds])
            self.k = column([s.k_rad_per_m for s in speeds])
            self.Ak = self.A * self.k

    def evaluate(self, g):
        """v_d(γ) and v_dᵞ(γ) at γ = ``g`` (v_dᵞ is the scalar 0.0 for a constant speed)."""
        if self.kind is ConstantSpeed:
            return self.v0, 0.0
        kg = self.k * g
        return self.v0 + self.A * np.sin(kg), self.Ak * np.cos(kg)
