"""The vessel's truth: dynamics (8a, 8b) with an ocean current, and RK4.

    η̇      = J(ψ) ν_r + v_c                                            (8a)
    M ν̇_r = τ − C(ν_r) ν_r + Φ_k φ_k + Φ_u φ_u                         (8b)

ψ is integrated unwrapped (it is continuous in time); sensors wrap it. On an axis the
vessel is not actuated in (``VesselModel.actuated``, ``[vessel] actuated``) τ is zero
whatever is commanded: the plant applies no force there.

The current is the constant ``current_ned`` (the paper's) unless a time-varying
``current`` model (``sim.current``) is given; the derivative then takes the time t and
evaluates v_c(t) at each RK4 stage. With no model, t is unused and the arithmetic is
exactly that of the constant-current plant.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from controller.model import VesselModel

from .current import CurrentModel

Vec3 = tuple[float, float, float]
# Plant state: (x [m], y [m], ψ [rad], u_r [m/s], v_r [m/s], r [rad/s]).
PlantState = tuple[float, float, float, float, float, float]


@dataclass(frozen=True)
class Plant:
    model: VesselModel
    current_ned: tuple[float, float]  # v_c = (north, east) [m/s], constant (or v_c(0))
    current: CurrentModel | None = None  # time-varying v_c(t); None: current_ned

    def current_at(self, t: float) -> tuple[float, float]:
        """v_c(t) [m/s] (north, east)."""
        return self.current_ned if self.current is None else self.current.at(t)

    def derivative(self, x: PlantState, tau: Vec3, t: float = 0.0) -> PlantState:
        """(8a) and (8b) solved for ν̇_r = M⁻¹ (τ − C ν_r + Φ φ), at time t [s]."""
        _, _, psi, u, v, r = x
        if len(self.model.actuated) != 3:
            tau = self.model.actuate(tau)
        vc = self.current_ned if self.current is None else self.current.at(t)
        c, s = math.cos(psi), math.sin(psi)
        Cn = self.model.coriolis_force(u, v, r)
        D = self.model.damping_total(u, v, r)
        f0 = tau[0] - Cn[0] + D[0]
        f1 = tau[1] - Cn[1] + D[1]
        f2 = tau[2] - Cn[2] + D[2]
        Mi = self.model.mass_matrix_inverse
        return (
            c * u - s * v + vc[0],
            s * u + c * v + vc[1],
            r,
            Mi[0][0] * f0 + Mi[0][1] * f1 + Mi[0][2] * f2,
            Mi[1][0] * f0 + Mi[1][1] * f1 + Mi[1][2] * f2,
            Mi[2][0] * f0 + Mi[2][1] * f1 + Mi[2][2] * f2,
        )

    def rk4_step(self, x: PlantState, tau: Vec3, dt: float, t: float = 0.0) -> PlantState:
        """One classical Runge–Kutta step with τ held over [t, t + dt]."""
        f = self.derivative
        k1 = f(x, tau, t)
        h = 0.5 * dt
        k2 = f(tuple(a + h * b for a, b in zip(x, k1, strict=False)), tau, t + h)
        k3 = f(tuple(a + h * b for a, b in zip(x, k2, strict=False)), tau, t + h)
        k4 = f(tuple(a + dt * b for a, b in zip(x, k3, strict=False)), tau, t + dt)
        d6 = dt / 6.0
        return tuple(a + d6 * (b1 + 2.0 * b2 + 2.0 * b3 + b4)
                     for a, b1, b2, b3, b4 in zip(x, k1, k2, k3, k4, strict=False))

    def ground_velocity_ned(self, x: PlantState, t: float = 0.0) -> tuple[float, float]:
        """Velocity over ground in NED [m/s] at time t (what a GNSS/EKF reports)."""
        _, _, psi, u, v, _ = x
        c, s = math.cos(psi), math.sin(psi)
        vc = self.current_at(t)
        return c * u - s * v + vc[0], s * u + c * v + vc[1]
