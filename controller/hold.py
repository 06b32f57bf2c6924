"""Holding station without a position: steer the water-relative velocity that cancels the
estimated current, on the model alone.

When the vehicle's position cannot be trusted (GNSS lost and the EKF without one,
bridge/core/navigation.py) the path-following law has nothing to steer on, but the
heading and yaw rate (the attitude estimate needs no GNSS), the wrench applied, and what
the controller has learnt (the current v̂_c, the damping φ̂, with the known M and C) still
hold. Zero thrust lets the vessel drift with the whole current. :class:`CurrentHold`
instead steers the body velocity relative to the water towards

    ν* = −R(ψ)ᵀ v̂_c   (r = 0)     — the velocity whose ground velocity is zero,

predicting ν from the model (8), M ν̇ = τ − C(ν) ν + Φ(ν) φ̂, from the last measured ν
with the yaw rate measured, and commanding (feedback linearisation, per axis gain k_ν)

    τ_u,v = (C(ν̂) ν̂ − Φ(ν̂) φ̂)_u,v + M (k_ν (ν* − ν̂))_u,v
    τ_r   = (C(ν̂) ν̂ − Φ(ν̂) φ̂)_r − k_ψ wrap(ψ − ψ_hold) − k_r r,

k_ψ = I_r ω², k_r = 2 I_r ω (critically damped at ω). The prediction integrates the
wrench actually sent (after saturation). A dead-reckoning hold: it is as good as v̂_c, φ̂
and the model; nothing here is covered by the paper's proof. Pure: no I/O, no clock.
"""

from __future__ import annotations

import math

from controller.paths import wrap_angle

#: the heading hold's natural frequency [rad/s], the velocity loop's gain [1/s]
HOLD_OMEGA_RAD_S = 0.3
HOLD_K_NU = 0.2


def target_velocity(vc_hat, psi: float) -> tuple[float, float]:
    """ν* = −R(ψ)ᵀ v̂_c: the body velocity through the water that stays still over ground."""
    c, s = math.cos(psi), math.sin(psi)
    return -(c * vc_hat[0] + s * vc_hat[1]), -(-s * vc_hat[0] + c * vc_hat[1])


class CurrentHold:
    """The hold's state: the predicted (u, v) relative to the water, the heading held and
    the vehicle time of the last step. ``start`` it from the last measured ν and heading;
    ``wrench`` at each attitude; ``applied`` the wrench sent (saturated)."""

    def __init__(self, model, omega: float = HOLD_OMEGA_RAD_S, k_nu: float = HOLD_K_NU):
        self.model = model
        self.omega, self.k_nu = omega, k_nu
        self.nu = (0.0, 0.0)
        self.psi_hold = 0.0
        self.t_us: int | None = None
        self._tau = (0.0, 0.0, 0.0)
        self._r = 0.0

    def start(self, nu, psi: float, t_us: int, tau=(0.0, 0.0, 0.0)) -> None:
        """From the measured ``nu`` (u, v, r) and heading ``psi`` at ``t_us``, the wrench
        ``tau`` applied since."""
        self.nu = (nu[0], nu[1])
        self.psi_hold = psi
        self.t_us = t_us
        self._tau = tuple(tau)
        self._r = nu[2]

    def _predict(self, t_us: int, phi_hat) -> None:
        """ν̂ forward to ``t_us`` under the last wrench applied (Euler, 10 ms sub-steps)."""
        if self.t_us is None or t_us <= self.t_us:
            self.t_us = t_us if self.t_us is None else self.t_us
            return
        dt_total = (t_us - self.t_us) / 1e6
        n = max(1, math.ceil(dt_total / 0.01))
        h = dt_total / n
        m = self.model
        mi = m.mass_matrix_inverse
        u, v = self.nu
        r = self._r
        for _ in range(n):
            cn = m.coriolis_force(u, v, r)
            d = m.damping_with(u, v, r, phi_hat)
            f = [self._tau[k] - cn[k] + d[k] for k in range(3)]
            du = mi[0][0] * f[0] + mi[0][1] * f[1] + mi[0][2] * f[2]
            dv = mi[1][0] * f[0] + mi[1][1] * f[1] + mi[1][2] * f[2]
            u, v = u + h * du, v + h * dv
        self.nu = (u, v)
        self.t_us = t_us

    def wrench(self, t_us: int, psi: float, r: float, vc_hat, phi_hat
               ) -> tuple[float, float, float]:
        """τ [N, N, N·m] at vehicle time ``t_us`` with heading ``psi`` and yaw rate ``r``
        measured, against the current ``vc_hat`` (north, east) with damping ``phi_hat``."""
        self._predict(t_us, phi_hat)
        self._r = r
        m = self.model
        u, v = self.nu
        us, vs = target_velocity(vc_hat, psi)
        cn = m.coriolis_force(u, v, r)
        d = m.damping_with(u, v, r, phi_hat)
        au, av = self.k_nu * (us - u), self.k_nu * (vs - v)
        acc = m.mass_times(au, av, 0.0)
        i_r = m.mass_matrix[2][2]
        yaw = -i_r * self.omega ** 2 * wrap_angle(psi - self.psi_hold) - 2.0 * i_r * self.omega * r
        return (cn[0] - d[0] + acc[0], cn[1] - d[1] + acc[1], cn[2] - d[2] + yaw)

    def applied(self, tau) -> None:
        """The wrench actually sent (after saturation): what the prediction integrates."""
        self._tau = (tau[0], tau[1], tau[2])
