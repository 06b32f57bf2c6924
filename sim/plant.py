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
from dataclasses import dataclass, field

from controller.model import CoriolisModel, VesselModel, regressor_table

from .current import CurrentModel

Vec3 = tuple[float, float, float]
# Plant state: (x [m], y [m], ψ [rad], u_r [m/s], v_r [m/s], r [rad/s]).
PlantState = tuple[float, float, float, float, float, float]


@dataclass(frozen=True)
class Plant:
    model: VesselModel
    current_ned: tuple[float, float]  # v_c = (north, east) [m/s], constant (or v_c(0))
    current: CurrentModel | None = None  # time-varying v_c(t); None: current_ned
    #: the model's numbers the hot loop reads, looked up once: M and M⁻¹ row by row,
    #: Fossen's C, the damping terms (row, regressor_table index, coefficient), whether
    #: every axis is actuated
    _k: tuple = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        m = self.model
        object.__setattr__(self, "_k", (
            *(v for row in m.mass_matrix for v in row),
            *(v for row in m.mass_matrix_inverse for v in row),
            m.coriolis is CoriolisModel.FOSSEN, m.damping_table_terms,
            len(m.actuated) == 3))

    def current_at(self, t: float) -> tuple[float, float]:
        """v_c(t) [m/s] (north, east)."""
        return self.current_ned if self.current is None else self.current.at(t)

    def derivative(self, x: PlantState, tau: Vec3, t: float = 0.0) -> PlantState:
        """(8a) and (8b) solved for ν̇_r = M⁻¹ (τ − C ν_r + Φ φ), at time t [s]."""
        vc = self.current_ned if self.current is None else self.current.at(t)
        return self._rates(x[2], x[3], x[4], x[5], tau, vc)

    def _rates(self, psi: float, u: float, v: float, r: float, tau: Vec3,
               vc: tuple[float, float]) -> PlantState:
        """:meth:`derivative` from ψ, ν_r and v_c (x and y do not enter it), scalar:
        VesselModel.coriolis_force and damping_total written out, in their order of
        operations (tests/test_plant*.py check it against them)."""
        (M0, M1, M2, M3, M4, M5, _, _, _, Mi0, Mi1, Mi2, Mi3, Mi4, Mi5, Mi6, Mi7, Mi8,
         fossen, terms, full) = self._k
        if not full:
            tau = self.model.actuate(tau)
        c, s = math.cos(psi), math.sin(psi)
        # C(ν_r) ν_r with p = M ν_r: (−p_v r, p_u r, p_v u − p_u v), third row 0 for "paper"
        pu = M0 * u + M1 * v + M2 * r
        pv = M3 * u + M4 * v + M5 * r
        cn0, cn1, cn2 = -pv * r, pu * r, pv * u - pu * v if fossen else 0.0
        # Φ(ν_r) φ with the true coefficients
        tab = regressor_table(u, v, r)
        D = [0.0, 0.0, 0.0]
        for row, i, coef in terms:
            D[row] += coef * tab[i]
        f0 = tau[0] - cn0 + D[0]
        f1 = tau[1] - cn1 + D[1]
        f2 = tau[2] - cn2 + D[2]
        return (
            c * u - s * v + vc[0],
            s * u + c * v + vc[1],
            r,
            Mi0 * f0 + Mi1 * f1 + Mi2 * f2,
            Mi3 * f0 + Mi4 * f1 + Mi5 * f2,
            Mi6 * f0 + Mi7 * f1 + Mi8 * f2,
        )

    def rk4_step(self, x: PlantState, tau: Vec3, dt: float, t: float = 0.0) -> PlantState:
        """One classical Runge–Kutta step with τ held over [t, t + dt].

        Scalar, no per-stage tuples: a stage's x and y do not enter the derivative, so
        only ψ and ν_r are formed at the inner stages (the same numbers as the stage
        states a + h k would hold)."""
        f = self._rates
        cur = self.current
        x0, y0, psi, u, v, r = x
        h = 0.5 * dt
        vc = self.current_ned if cur is None else cur.at(t)
        a0, a1, a2, a3, a4, a5 = f(psi, u, v, r, tau, vc)
        if cur is not None:
            vc = cur.at(t + h)
        b0, b1, b2, b3, b4, b5 = f(psi + h * a2, u + h * a3, v + h * a4, r + h * a5, tau, vc)
        c0, c1, c2, c3, c4, c5 = f(psi + h * b2, u + h * b3, v + h * b4, r + h * b5, tau, vc)
        if cur is not None:
            vc = cur.at(t + dt)
        d0, d1, d2, d3, d4, d5 = f(psi + dt * c2, u + dt * c3, v + dt * c4, r + dt * c5,
                                   tau, vc)
        d6 = dt / 6.0
        return (x0 + d6 * (a0 + 2.0 * b0 + 2.0 * c0 + d0),
                y0 + d6 * (a1 + 2.0 * b1 + 2.0 * c1 + d1),
                psi + d6 * (a2 + 2.0 * b2 + 2.0 * c2 + d2),
                u + d6 * (a3 + 2.0 * b3 + 2.0 * c3 + d3),
                v + d6 * (a4 + 2.0 * b4 + 2.0 * c4 + d4),
                r + d6 * (a5 + 2.0 * b5 + 2.0 * c5 + d5))

    def ground_velocity_ned(self, x: PlantState, t: float = 0.0) -> tuple[float, float]:
        """Velocity over ground in NED [m/s] at time t (what a GNSS/EKF reports)."""
        _, _, psi, u, v, _ = x
        c, s = math.cos(psi), math.sin(psi)
        vc = self.current_at(t)
        return c * u - s * v + vc[0], s * u + c * v + vc[1]
