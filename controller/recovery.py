"""Recovering the controller's state after divergence or a real jump of the vehicle.

Pure maths, no I/O. :func:`reseat` puts γ back at the path point nearest the vessel,
γ̇ = v_d(γ) (as at start, math page §4), zeroes the anti-windup filter (ξ, χ), and keeps
the current and damping estimates when they are finite and inside their boxes (they
describe the water and the hull, not the geometry of the error), replacing any
non-finite one by its fallback value; a current observer's η̂ goes to the vessel's
position, its rate estimate b̂ is kept. :func:`diverged` says why a state is unusable.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from .adaptive import AdaptivePathFollower, ControllerState
from .paths import nearest_gamma, period


def gamma_window(ctrl: AdaptivePathFollower, gamma: float, north_m: float,
                 east_m: float) -> tuple[float, float]:
    """Where to look for the nearest path point: one lap centred on γ for a closed
    path, else about the current point out to twice the vessel's distance from it."""
    centre = gamma if abs(gamma) <= 1e9 else 0.0  # NaN or absurd: search from 0
    lap = period(ctrl.path)
    if lap is not None:
        return centre - 0.5 * lap, centre + 0.5 * lap
    p = ctrl.path.evaluate(centre)
    half = 2.0 * math.hypot(north_m - p.x, east_m - p.y) + 100.0
    return centre - half, centre + half


def reseat(ctrl: AdaptivePathFollower, state: ControllerState, north_m: float, east_m: float,
           fallback: ControllerState) -> ControllerState:
    """γ at the path point nearest (north, east), γ̇ = v_d(γ), ξ = χ = 0; v̂_c and φ̂
    kept if finite (clamped into their boxes), else taken from ``fallback``; with a
    current observer η̂ = (north, east) and b̂ kept (from ``fallback`` if non-finite)."""
    g = nearest_gamma(ctrl.path, north_m, east_m, *gamma_window(ctrl, state.gamma, north_m,
                                                                 east_m))
    vc = state.vc_hat if all(math.isfinite(v) for v in state.vc_hat) else fallback.vc_hat
    phi = tuple(p if math.isfinite(p) else f
                for p, f in zip(state.phi_hat, fallback.phi_hat, strict=True))
    x = ctrl.clamp([g, ctrl.speed.evaluate(g)[0], vc[0], vc[1], *phi])
    obs = ()
    if state.obs:  # the current observer: η̂ at the vessel, b̂ kept if finite
        b = state.obs[2:] if all(math.isfinite(v) for v in state.obs[2:]) \
            else (fallback.obs[2:] if fallback.obs else (0.0, 0.0))
        obs = (float(north_m), float(east_m), *b)
    return ControllerState(x[0], x[1], (x[2], x[3]), tuple(x[4:]), obs=obs)


def diverged(ctrl: AdaptivePathFollower, x: Sequence[float],
             max_abs: float = 1e6) -> str | None:
    """"non_finite" or "absurd" (γ beyond ±1000·max_abs, γ̇, v̂_c, ξ or χ beyond
    ±max_abs, or |γ̇| beyond its bound by more than 10 %), else None."""
    if not all(map(math.isfinite, x)):
        return "non_finite"
    n_u = len(ctrl.gains.Gamma)  # φ̂ are bounded by their own box and scaled as they are
    # every entry finite here: the largest magnitude beyond max_abs is "any beyond it"
    if (abs(x[0]) > 1e3 * max_abs
            or max(map(abs, (x[1], x[2], x[3], *x[4 + n_u:]))) > max_abs
            or abs(x[1]) > 1.1 * ctrl.gamma_dot_max):
        return "absurd"
    return None
