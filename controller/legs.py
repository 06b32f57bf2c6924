"""A mission as planned: straight legs between the waypoints, joined by smooth turns.

:class:`LegPath` follows the :class:`controller.paths.Path` interface. Between two
corners the path *is* the operator's leg (a straight line, exactly); at each inner
waypoint (every waypoint of a loop) the two legs are joined by a turn whose curvature
κ(s) rises from 0 to 1/R, stays there along a circular arc, and falls back to 0:

    κ(s) = (1/R) r(s/L_t)            on the entry transition, 0 ≤ s ≤ L_t
    κ(s) = 1/R                        on the arc
    κ(s) = (1/R) r((L − s)/L_t)      on the exit transition

with r(t) = 6t⁵ − 15t⁴ + 10t³ (r, r′ and r″ vanish at t = 0 and r − 1, r′, r″ at t = 1),
so the curvature is C² along the whole path: a clothoid-like transition that is smoother
than a clothoid (whose curvature has a kink at each end). γ is exact arc length, so
|dp/dγ| = 1, the heading is the tangent ψ_d = ψ_leg + ∫κ, ψ_dᵞ = κ and ψ_dᵞᵞ = κ′ — all
continuous, which is what the law's γ-dynamics (21) and its α-derivative need (math page
§3: η_d, η_dᵞ, η_dᵞᵞ, hence the position's third derivative). The heading on a transition
is a polynomial (ψ = ψ₀ ± (L_t/R)(t⁶ − 3t⁵ + 5t⁴/2)), the position its integral by
Gauss-Legendre quadrature (12 nodes; the integrand is entire, the error is at round-off);
on the arc the position is closed-form.

A turn is symmetric, so it starts on the incoming leg and ends on the outgoing one at the
same distance T from the corner. Its radius is ``turn_radius_m`` and its transitions
``transition_m`` long (shortened to |Δψ| R where the heading change is small); where two
turns would overlap on a leg (T_a + T_b longer than the leg), both are scaled down
together (radius, transitions and T in proportion), and a turn that would then be
tighter than ``min_radius_m`` refuses the mission (:class:`PathError`). A reversal
(|Δψ| = 180°) cannot be turned within the legs and is refused.

An open path starts at the first waypoint and ends at the last one, and continues past
both as straight lines along the first and last legs (γ < 0, γ > length); a closed one is
periodic, γ = 0 at the middle of the turn at the first waypoint. ``waypoint_gamma`` is
γ of the path's point nearest each waypoint (the middle of its turn), ``straights`` the
γ-intervals on which the path is the planned leg. Pure maths, no I/O.
"""

from __future__ import annotations

import bisect
import math
from collections.abc import Sequence

import numpy as np

from .paths import PathPoint, _heading_point, sample_path


class PathError(ValueError):
    """A mission that cannot be turned into a path, phrased as one line."""


_GL_X, _GL_W = np.polynomial.legendre.leggauss(12)
_GL_T = [0.5 * (float(x) + 1.0) for x in _GL_X]
_GL_H = [0.5 * float(w) for w in _GL_W]


def _ramp(t: float) -> tuple[float, float, float]:
    """r(t), r′(t) and ∫₀ᵗ r on [0, 1] (r = 6t⁵ − 15t⁴ + 10t³)."""
    t2 = t * t
    return (t2 * t * (t * (6.0 * t - 15.0) + 10.0),
            30.0 * t2 * (t - 1.0) ** 2,
            t2 * t2 * (t * (t - 3.0) + 2.5))


class _Turn:
    """One turn in its own frame: start at (0, 0), heading ψ₀, signed direction σ."""

    def __init__(self, x0: float, y0: float, psi0: float, dpsi: float, radius: float,
                 transition: float):
        self.sigma = 1.0 if dpsi > 0 else -1.0
        self.k0 = 1.0 / radius
        self.lt = transition
        self.la = abs(dpsi) * radius - transition  # arc length at constant curvature
        self.length = 2.0 * self.lt + self.la
        self.psi0, self.dpsi = psi0, dpsi
        self.radius = radius
        self.q0 = (x0, y0)
        self.q1 = self._ramp_pos(self.lt, self.q0)
        self.q2 = self._arc_pos(self.lt + self.la)
        self.q3 = self._exit_end()

    # heading and curvature along the turn --------------------------------------------------
    def heading(self, s: float) -> tuple[float, float, float]:
        """ψ, κ (signed) and κ′ at arc length s from the turn's start."""
        sg, k0, lt = self.sigma, self.k0, self.lt
        if s < lt:
            r, dr, ir = _ramp(s / lt)
            return self.psi0 + sg * k0 * lt * ir, sg * k0 * r, sg * k0 * dr / lt
        if s <= lt + self.la:
            return self.psi0 + sg * k0 * (0.5 * lt + (s - lt)), sg * k0, 0.0
        r, dr, ir = _ramp((self.length - s) / lt)
        return self.psi0 + self.dpsi - sg * k0 * lt * ir, sg * k0 * r, -sg * k0 * dr / lt

    def _integral(self, a: float, b: float) -> tuple[float, float]:
        h = b - a
        sx = sy = 0.0
        for t, w in zip(_GL_T, _GL_H, strict=True):
            psi = self.heading(a + h * t)[0]
            sx += w * math.cos(psi)
            sy += w * math.sin(psi)
        return h * sx, h * sy

    def _ramp_pos(self, s: float, q0) -> tuple[float, float]:
        dx, dy = self._integral(0.0, s)
        return q0[0] + dx, q0[1] + dy

    def _arc_pos(self, s: float) -> tuple[float, float]:
        psi1 = self.psi0 + self.sigma * self.k0 * 0.5 * self.lt
        psi = self.heading(s)[0]
        ks = self.sigma * self.k0
        return (self.q1[0] + (math.sin(psi) - math.sin(psi1)) / ks,
                self.q1[1] - (math.cos(psi) - math.cos(psi1)) / ks)

    def _exit_end(self) -> tuple[float, float]:
        dx, dy = self._integral(self.lt + self.la, self.length)
        return self.q2[0] + dx, self.q2[1] + dy

    def position(self, s: float) -> tuple[float, float]:
        if s < self.lt:
            return self._ramp_pos(s, self.q0)
        if s <= self.lt + self.la:
            return self._arc_pos(s)
        dx, dy = self._integral(s, self.length)
        return self.q3[0] - dx, self.q3[1] - dy


def _turn_geometry(dpsi: float, radius: float, transition: float) -> tuple[float, float]:
    """(T, transition) of a turn by ``dpsi``: its start and end lie T from the corner."""
    lt = min(transition, abs(dpsi) * radius)
    t = _Turn(0.0, 0.0, 0.0, dpsi, radius, lt)
    chord = math.hypot(*t.q3)
    return chord / (2.0 * math.cos(0.5 * dpsi)), lt


class LegPath:
    """Straight legs through ``points`` [(north, east) m] with smooth turns, γ = arc length.

    ``closed``: a loop (the caller has dropped a last point equal to the first).
    ``turn_radius_m``, ``transition_m``: each turn's radius and curvature transitions
    before scaling; ``min_radius_m``: the tightest a scaled turn may be. Raises
    :class:`PathError` (one line naming the waypoint) for a turn that does not fit.
    ``labels`` name the waypoints in messages. Attributes: ``length``, ``closed``,
    ``points``, ``waypoint_gamma``, ``straights`` (γ-intervals on the planned legs),
    ``turn_radii`` (the radius of each turn, per corner).
    """

    def __init__(self, points: Sequence[tuple[float, float]], closed: bool, *,
                 turn_radius_m: float = 10.0, transition_m: float = 5.0,
                 min_radius_m: float = 0.0, labels: Sequence[str] | None = None,
                 heading_offset_rad: float = 0.0):
        pts = [(float(a), float(b)) for a, b in points]
        n = len(pts)
        names = list(labels) if labels else [f"waypoint {k + 1}" for k in range(n)]
        nlegs = n if closed else n - 1
        legs = []
        for j in range(nlegs):
            a, b = pts[j], pts[(j + 1) % n]
            d = math.hypot(b[0] - a[0], b[1] - a[1])
            legs.append((d, math.atan2(b[1] - a[1], b[0] - a[0])))
        corners = list(range(n)) if closed else list(range(1, n - 1))
        # corner k joins leg k-1 (in) and leg k (out)
        dpsi, tdist, trans = {}, {}, {}
        for k in corners:
            d = math.remainder(legs[k % nlegs][1] - legs[k - 1][1], 2.0 * math.pi)
            if abs(d) > math.pi - 1e-6:
                raise PathError(f"{names[k]}: the mission reverses there (a 180° turn): "
                                f"add a waypoint beside the legs to turn around")
            dpsi[k] = d
            if abs(d) < 1e-9:
                tdist[k], trans[k] = 0.0, 0.0
            else:
                tdist[k], trans[k] = _turn_geometry(d, turn_radius_m, transition_m)
        # scale turns sharing a leg that is too short for both (both by the same factor)
        scale = {k: 1.0 for k in corners}
        for j in range(nlegs):
            a, b = j, (j + 1) % n  # the corners at the leg's start and end
            need = (tdist.get(a, 0.0) if a in scale else 0.0) + \
                (tdist.get(b, 0.0) if b in scale else 0.0)
            if need > legs[j][0]:
                f = legs[j][0] / need * (1.0 - 1e-12)
                for k in (a, b):
                    if k in scale:
                        scale[k] = min(scale[k], f)
        radii = {}
        for k in corners:
            radii[k] = turn_radius_m * scale[k]
            if tdist[k] > 0.0 and radii[k] < min_radius_m:
                raise PathError(f"turn at {names[k]} has radius {radii[k]:.1f} m, tighter than "
                                f"the minimum {min_radius_m:g} m: the legs beside it are too "
                                f"short for a turn of {abs(math.degrees(dpsi[k])):.0f}°")
        # the segments, in order along γ: a leg's straight part, then the turn at its end
        segs: list[tuple] = []   # ("line", g0, length, x0, y0, course) | ("turn", g0, _Turn)
        g = 0.0
        mid = {}
        first_turn_half = 0.0
        for j in range(nlegs):
            a, b = j, (j + 1) % n
            ta = tdist[a] * scale[a] if a in scale else 0.0
            tb = tdist[b] * scale[b] if b in scale else 0.0
            d, course = legs[j]
            c, s = math.cos(course), math.sin(course)
            x0, y0 = pts[a][0] + ta * c, pts[a][1] + ta * s
            straight = max(d - ta - tb, 0.0)
            segs.append(("line", g, straight, x0, y0, course))
            g += straight
            if b in scale and tdist[b] > 0.0:
                turn = _Turn(x0 + straight * c, y0 + straight * s, course, dpsi[b],
                             radii[b], trans[b] * scale[b])
                segs.append(("turn", g, turn))
                mid[b] = g + 0.5 * turn.length
                if b == 0:
                    first_turn_half = 0.5 * turn.length
                g += turn.length
            elif b in scale:
                mid[b] = g
        self.length = g
        self.closed = closed
        self.heading_offset_rad = heading_offset_rad
        self.points = tuple(pts)
        # γ = 0 at the first waypoint (open) or the middle of its turn (loop)
        self._shift = (self.length - first_turn_half) % self.length if closed else 0.0
        if closed:
            self.waypoint_gamma = tuple((mid[k] - self._shift) % self.length if k else 0.0
                                        for k in range(n))
        else:
            self.waypoint_gamma = (0.0, *(mid[k] for k in range(1, n - 1)), self.length)
        self.straights = tuple(
            ((seg[1] - self._shift) % self.length if closed else seg[1],
             ((seg[1] - self._shift) % self.length if closed else seg[1]) + seg[2])
            for seg in segs if seg[0] == "line" and seg[2] > 0.0)
        self.turn_radii = tuple(radii[k] for k in corners if tdist[k] > 0.0)
        self._segs = segs
        self._starts = [seg[1] for seg in segs]

    def evaluate(self, gamma: float) -> PathPoint:
        if self.closed:
            g = (gamma + self._shift) % self.length
        else:
            g = gamma
        i = bisect.bisect_right(self._starts, g) - 1
        i = min(max(i, 0), len(self._segs) - 1)
        seg = self._segs[i]
        if seg[0] == "line":  # an open path's first and last segments are lines, so
            _, g0, _, x0, y0, course = seg
            c, s = math.cos(course), math.sin(course)
            d = g - g0  # γ < 0 and γ > length continue along the first and last legs
            return _heading_point(x0 + d * c, y0 + d * s, c, s, 0.0, 0.0, 0.0, 0.0,
                                  self.heading_offset_rad)
        turn = seg[2]
        sl = g - seg[1]
        psi, k, dk = turn.heading(sl)
        x, y = turn.position(sl)
        c, s = math.cos(psi), math.sin(psi)
        return _heading_point(x, y, c, s, -k * s, k * c,
                              -dk * s - k * k * c, dk * c - k * k * s,
                              self.heading_offset_rad)

    def sample(self, n: int = 4000) -> np.ndarray:
        """γ, |dp/dγ| and curvature at n + 1 points over [0, length]."""
        return sample_path(self, n)

    def speed_range(self, n: int = 4000) -> tuple[float, float]:
        """min and max of |dp/dγ| (1: γ is arc length)."""
        s = self.sample(n)
        return float(s[:, 1].min()), float(s[:, 1].max())
