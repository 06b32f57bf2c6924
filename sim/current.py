"""Ocean currents for the plant: constant (the paper's), drifting, tidal — one interface.

A current model maps simulated time t [s] to v_c(t) = (north, east) [m/s] in the NED
frame; the plant's derivative evaluates it at every RK4 stage. The paper's proof
assumes a constant current; the others are there to measure what happens without it.

* :class:`ConstantCurrent` — v_c fixed.
* :class:`DriftingCurrent` — speed and direction of the initial current change linearly
  (``speed_rate``, ``rotation_rate``) plus a first-order Gauss–Markov perturbation of
  each (ẋ = −x/T + w, stationary standard deviation σ), drawn on a 1 s grid from a seed
  and interpolated linearly, so v_c(t) is a deterministic continuous function of t.
* :class:`TidalCurrent` — the direction rotates once per ``period_s`` (a tidal ellipse
  seen as a rotating current of constant speed, optionally with a speed oscillation).
* :class:`StepCurrent` — v_c(0) until ``step_time_s``, then v_c(0) + Δv_c from then on
  (t ≥ ``step_time_s``): the step change of issue 23's table.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np


class CurrentModel(Protocol):
    def at(self, t: float) -> tuple[float, float]:
        """v_c(t) = (north, east) [m/s]."""
        ...


@dataclass(frozen=True)
class ConstantCurrent:
    north_m_s: float
    east_m_s: float

    def at(self, t: float) -> tuple[float, float]:
        return (self.north_m_s, self.east_m_s)


def _polar(north: float, east: float) -> tuple[float, float]:
    return math.hypot(north, east), math.atan2(east, north)


@dataclass(frozen=True)
class DriftingCurrent:
    north_m_s: float                   # v_c(0)
    east_m_s: float
    speed_rate_m_s2: float = 0.0       # d|v_c|/dt
    rotation_rate_rad_s: float = 0.0   # d(direction)/dt, clockwise seen from above
    gm_speed_std_m_s: float = 0.0      # Gauss–Markov perturbation of the speed …
    gm_direction_std_rad: float = 0.0  # … and of the direction (stationary std)
    gm_time_constant_s: float = 300.0
    seed: int = 1
    duration_s: float = 3600.0         # length of the drawn Gauss–Markov grid
    _grid: tuple = field(init=False, repr=False, compare=False)

    GRID_S = 1.0

    def __post_init__(self) -> None:
        for name in ("gm_speed_std_m_s", "gm_direction_std_rad"):
            if not getattr(self, name) >= 0.0:
                raise ValueError(f"{name} must not be negative")
        if not self.gm_time_constant_s > 0.0:
            raise ValueError("gm_time_constant_s must be positive")
        n = int(math.ceil(self.duration_s / self.GRID_S)) + 2
        ds = np.zeros(n)
        dd = np.zeros(n)
        if self.gm_speed_std_m_s > 0.0 or self.gm_direction_std_rad > 0.0:
            rng = np.random.default_rng(self.seed)
            a = math.exp(-self.GRID_S / self.gm_time_constant_s)
            b = math.sqrt(1.0 - a * a)
            w = rng.standard_normal((n, 2))
            for k in range(1, n):  # exact discretisation, starting at 0 (v_c(0) as given)
                ds[k] = a * ds[k - 1] + b * self.gm_speed_std_m_s * w[k, 0]
                dd[k] = a * dd[k - 1] + b * self.gm_direction_std_rad * w[k, 1]
        object.__setattr__(self, "_grid", (tuple(ds), tuple(dd)))

    def at(self, t: float) -> tuple[float, float]:
        speed0, dir0 = _polar(self.north_m_s, self.east_m_s)
        ds, dd = self._grid
        x = max(0.0, t) / self.GRID_S
        k = min(int(x), len(ds) - 2)
        f = min(1.0, x - k)
        gs = ds[k] + f * (ds[k + 1] - ds[k])
        gd = dd[k] + f * (dd[k + 1] - dd[k])
        speed = max(0.0, speed0 + self.speed_rate_m_s2 * t + gs)
        d = dir0 + self.rotation_rate_rad_s * t + gd
        return (speed * math.cos(d), speed * math.sin(d))


@dataclass(frozen=True)
class TidalCurrent:
    north_m_s: float                  # v_c(0)
    east_m_s: float
    period_s: float                   # one full rotation of the direction
    speed_amplitude_m_s: float = 0.0  # speed = |v_c(0)| + A sin(2π t / period)

    def __post_init__(self) -> None:
        if not self.period_s > 0.0:
            raise ValueError("period_s must be positive")

    def at(self, t: float) -> tuple[float, float]:
        speed0, dir0 = _polar(self.north_m_s, self.east_m_s)
        w = 2.0 * math.pi / self.period_s
        speed = max(0.0, speed0 + self.speed_amplitude_m_s * math.sin(w * t))
        d = dir0 + w * t
        return (speed * math.cos(d), speed * math.sin(d))


@dataclass(frozen=True)
class StepCurrent:
    north_m_s: float             # v_c before the step
    east_m_s: float
    step_time_s: float           # the jump happens at this time (v_c(t) for t >= it is after)
    step_north_m_s: float = 0.0  # Δv_c = (north, east) added at step_time_s
    step_east_m_s: float = 0.0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.step_time_s) and self.step_time_s >= 0.0):
            raise ValueError("step_time_s must be a non-negative number")

    def at(self, t: float) -> tuple[float, float]:
        if t >= self.step_time_s:
            return (self.north_m_s + self.step_north_m_s, self.east_m_s + self.step_east_m_s)
        return (self.north_m_s, self.east_m_s)
