"""A conventional baseline: PID tracking of a moving path point, in body axes.

This is the dynamic-positioning-style controller a practitioner would try before the
adaptive law of the paper, kept deliberately plain so that the comparison means
something:

* the reference point moves along the same path with **open-loop timing**,
  γ̇ = v_d(γ), integrated by the controller itself (no path-parameter feedback, so
  ζ = γ̇ − v_d ≡ 0);
* the error is taken in body axes, heading wrapped to [−π, π)::

      e = Jᵀ(ψ) (η − η_d(γ)),       e_3 = wrap(ψ − ψ_d(γ))

* the reference velocity in body axes is ν_ref = Jᵀ(ψ) η̇_d = Jᵀ(ψ) η_dᵞ v_d, and::

      τ = −K_p e − K_i ∫e dt − K_d (ν_r − ν_ref) + M ν̇_ref         (feed-forward optional)

      ν̇_ref = −r S ν_ref + Jᵀ (η_dᵞᵞ v_d² + η_dᵞ v_dᵞ v_d)          (J̇ = r J S, γ̈ = v_dᵞ v_d)

  The derivative term acts on the water-relative velocity ν_r, the only velocity in a
  :class:`~controller.adaptive.Measurement`; the controller knows nothing of the current,
  which the integral term must absorb (it rotates in body axes as the vessel turns, so
  the integrator always lags it a little: this is the structural limitation the adaptive
  law removes). It knows M (for the feed-forward) but none of the damping.

* anti-windup by clamping, per axis: the integrator is held while the unsaturated τ on
  that axis lies beyond ``tau_max`` and integrating would push it further out
  (conditional integration), and its value is clamped to ``|K_i ∫e| ≤ tau_max`` (the
  integral action alone never asks for more than the actuator has).

Gains (:func:`tuned_gains`) are a per-axis second-order design on the vessel's inertia,
``K_p = m ω²``, ``K_d = 2 ζ_d m ω``, ``K_i = K_p ω / n_i``, with ω_xy for surge and sway and
ω_ψ for yaw. The numbers in :data:`TUNED` come from a short grid search on the paper's
scenario (``python -m benchmarks.tune_pid``: 600 s sampled runs, 100 Hz plant, 20 Hz
control, saturation at tau_max, scored by the RMS path error over the last 100 s):
ω_xy ∈ {0.3, 0.5, 0.8, 1.2, 1.6, 2.0} rad/s, ω_ψ ∈ {0.5, 1.0} rad/s,
ζ_d ∈ {0.2, 0.3, 0.5, 1.0}, n_i ∈ {2, 3, 5, 10}, keeping only designs with
2 ζ_d n_i ≥ 2 (half the Routh bound K_d K_p > m K_i of the undamped axis), 144 runs.
What it showed:

* a small ζ_d wins: K_d acts on ν_r − ν_ref, and ν_r differs from the reference by the
  current (1.4 m/s in the paper), so the D term pushes against it with K_d |v_c| and the
  P and I terms must cancel that; ζ_d = 0.2 is the lowest value the grid allows;
* the error keeps falling with ω_xy, slowly past 1.2 rad/s (RMS 0.130 m at 1.2,
  0.118 m at 1.6, 0.108 m at 2.0) while K_p grows as ω²; ω_xy = 1.2 rad/s is the lowest
  bandwidth within 25 % of the best (K_p = 1452 N/m in sway: 0.4 m of error already
  asks for the full 600 N);
* ω_ψ matters little (0.1300 vs 0.1299 m); n_i = 5 beats 10 (0.130 vs 0.169 m at
  ω_xy = 1.2). Chosen: ω_xy = 1.2 rad/s, ω_ψ = 1.0 rad/s, ζ_d = 0.2, n_i = 5, i.e. for
  the paper's vessel
  K_p = (607, 1452, 690.5), K_i = (146, 348, 138), K_d = (202, 484, 276) in SI units.

Same interface as :class:`controller.adaptive.AdaptivePathFollower` as far as a sampled
loop needs it: ``initial_state``, ``step(state, meas, dt) -> (τ, next_state,
diagnostics)``, with ``diagnostics.pos_err_m``, ``heading_err_rad``, ``zeta``, ``path``.
Scalar float algebra, no clock, no I/O.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

from .adaptive import Measurement
from .model import VesselModel
from .paths import Path, PathPoint, SpeedAssignment, wrap_angle

Vec3 = tuple[float, float, float]


def _vec3(name: str, vals, *, positive: bool) -> Vec3:
    if len(vals) != 3:
        raise ValueError(f"{name} must be three numbers")
    out = tuple(float(v) for v in vals)
    for v in out:
        if not math.isfinite(v) or (v <= 0.0 if positive else v < 0.0):
            raise ValueError(f"{name} must be three {'positive' if positive else 'non-negative'}"
                             " finite numbers")
    return out  # type: ignore[return-value]


@dataclass(frozen=True)
class PIDGains:
    """Diagonal gains per body axis (surge, sway, yaw).

    Units: K_p [N/m, N/m, N·m/rad], K_i [N/(m·s), …], K_d [N·s/m, N·s/m, N·m·s/rad].
    K_i = 0 on an axis turns its integrator off.
    """

    Kp: Vec3
    Ki: Vec3
    Kd: Vec3

    def __post_init__(self) -> None:
        object.__setattr__(self, "Kp", _vec3("Kp", self.Kp, positive=True))
        object.__setattr__(self, "Ki", _vec3("Ki", self.Ki, positive=False))
        object.__setattr__(self, "Kd", _vec3("Kd", self.Kd, positive=False))

    @classmethod
    def from_bandwidth(cls, inertia: Vec3, omega_rad_s: Vec3, damping_ratio: float = 1.0,
                       integral_ratio: float = 5.0) -> PIDGains:
        """Per-axis second-order design: K_p = m ω², K_d = 2 ζ_d m ω, K_i = K_p ω / n_i."""
        if not (damping_ratio >= 0.0 and integral_ratio > 0.0):
            raise ValueError("damping_ratio must be ≥ 0 and integral_ratio > 0")
        m = _vec3("inertia", inertia, positive=True)
        w = _vec3("omega_rad_s", omega_rad_s, positive=True)
        Kp = tuple(mi * wi * wi for mi, wi in zip(m, w, strict=True))
        Kd = tuple(2.0 * damping_ratio * mi * wi for mi, wi in zip(m, w, strict=True))
        Ki = tuple(kp * wi / integral_ratio for kp, wi in zip(Kp, w, strict=True))
        return cls(Kp, Ki, Kd)


class Bandwidth(NamedTuple):
    """The design parameters of :meth:`PIDGains.from_bandwidth`."""

    omega_xy_rad_s: float
    omega_psi_rad_s: float
    damping_ratio: float
    integral_ratio: float


#: The grid-search winner on the paper's scenario (see the module docstring).
TUNED = Bandwidth(omega_xy_rad_s=1.2, omega_psi_rad_s=1.0, damping_ratio=0.2,
                  integral_ratio=5.0)


def tuned_gains(model: VesselModel, design: Bandwidth = TUNED) -> PIDGains:
    """:data:`TUNED` applied to the diagonal of the model's mass matrix."""
    M = model.mass_matrix
    return PIDGains.from_bandwidth(
        (M[0][0], M[1][1], M[2][2]),
        (design.omega_xy_rad_s, design.omega_xy_rad_s, design.omega_psi_rad_s),
        design.damping_ratio, design.integral_ratio)


@dataclass(frozen=True)
class PIDState:
    """γ [m], γ̇ = v_d(γ) [m/s] (recorded, not a free state) and ∫e dt per body axis."""

    gamma: float
    gamma_dot: float
    integral: Vec3  # [m·s, m·s, rad·s]

    def as_tuple(self) -> tuple[float, ...]:
        """``(γ, γ̇, ∫e_u, ∫e_v, ∫e_ψ)``. Not the adaptive controller's layout (no v̂_c,
        no φ̂): rows name its numbers through ``controller.registry.TrackerController``
        (``integral_u`` …), and its v̂_c and φ̂ columns are empty."""
        return (self.gamma, self.gamma_dot, *self.integral)


class PIDDiagnostics(NamedTuple):
    e: Vec3                 # body-axis error (surge [m], sway [m], heading [rad])
    nu_ref: Vec3            # reference velocity in body axes
    pos_err_m: float
    heading_err_rad: float
    zeta: float             # γ̇ − v_d(γ): zero by construction (open-loop timing)
    path: PathPoint
    v_d: float
    tau_p: Vec3
    tau_i: Vec3
    tau_d: Vec3
    tau_ff: Vec3
    integrating: tuple[bool, bool, bool]  # whether each integrator ran this sample
    saturated: bool         # the unsaturated τ is beyond tau_max on some axis


@dataclass(frozen=True)
class PIDPathTracker:
    """PID tracking of the point η_d(γ(t)), γ̇ = v_d(γ); see the module docstring."""

    model: VesselModel
    path: Path
    speed: SpeedAssignment
    gains: PIDGains
    feedforward: bool = True
    anti_windup: bool = True

    def initial_state(self, gamma0: float = 0.0) -> PIDState:
        return PIDState(float(gamma0), self.speed.evaluate(gamma0)[0], (0.0, 0.0, 0.0))

    def integral_limit(self) -> Vec3:
        """|∫e| ≤ tau_max / K_i per axis (inf where K_i = 0 or anti-windup is off)."""
        if not self.anti_windup:
            return (math.inf, math.inf, math.inf)
        return tuple(tm / ki if ki > 0.0 else math.inf
                     for tm, ki in zip(self.model.tau_max, self.gains.Ki, strict=True))

    def evaluate(self, state: PIDState, meas: Measurement) -> tuple[Vec3, PIDDiagnostics]:
        """τ of this sample (unsaturated) and the diagnostics."""
        g = self.gains
        p = self.path.evaluate(state.gamma)
        vd, vdg = self.speed.evaluate(state.gamma)
        xn, ye, psi = meas.eta
        u, v, r = meas.nu_r
        c, s = math.cos(psi), math.sin(psi)
        e0, e1, e2 = xn - p.x, ye - p.y, wrap_angle(psi - p.psi)
        e = (c * e0 + s * e1, -s * e0 + c * e1, e2)
        # η̇_d = η_dᵞ v_d in the inertial frame, ν_ref = Jᵀ η̇_d
        dn, de, dpsi = p.x_g * vd, p.y_g * vd, p.psi_g * vd
        nu_ref = (c * dn + s * de, -s * dn + c * de, dpsi)
        tau_p = (-g.Kp[0] * e[0], -g.Kp[1] * e[1], -g.Kp[2] * e[2])
        I = state.integral
        tau_i = (-g.Ki[0] * I[0], -g.Ki[1] * I[1], -g.Ki[2] * I[2])
        tau_d = (-g.Kd[0] * (u - nu_ref[0]), -g.Kd[1] * (v - nu_ref[1]),
                 -g.Kd[2] * (r - nu_ref[2]))
        if self.feedforward:
            # ν̇_ref = −r S ν_ref + Jᵀ η̈_d, S z = (−z_b, z_a, 0), η̈_d = η_dᵞᵞ v_d² + η_dᵞ v_dᵞ v_d
            an = p.x_gg * vd * vd + p.x_g * vdg * vd
            ae = p.y_gg * vd * vd + p.y_g * vdg * vd
            apsi = p.psi_gg * vd * vd + p.psi_g * vdg * vd
            dnu = (r * nu_ref[1] + c * an + s * ae, -r * nu_ref[0] - s * an + c * ae, apsi)
            tau_ff = self.model.mass_times(*dnu)
        else:
            tau_ff = (0.0, 0.0, 0.0)
        tau = tuple(a + b + d + f for a, b, d, f in zip(tau_p, tau_i, tau_d, tau_ff,
                                                         strict=True))
        tm = self.model.tau_max
        over = tuple(abs(tau[i]) > tm[i] for i in range(3))
        # Integrating e_i changes τ_i at the rate −K_i e_i: hold it if that deepens saturation.
        integrating = tuple(
            g.Ki[i] > 0.0 and not (self.anti_windup and over[i] and tau[i] * e[i] < 0.0)
            for i in range(3))
        diag = PIDDiagnostics(
            e=e, nu_ref=nu_ref, pos_err_m=math.hypot(e0, e1), heading_err_rad=e2, zeta=0.0,
            path=p, v_d=vd, tau_p=tau_p, tau_i=tau_i, tau_d=tau_d, tau_ff=tau_ff,
            integrating=integrating, saturated=any(over))
        return tau, diag

    def control(self, state: PIDState, meas: Measurement) -> Vec3:
        return self.evaluate(state, meas)[0]

    def step(self, state: PIDState, meas: Measurement, dt: float
             ) -> tuple[Vec3, PIDState, PIDDiagnostics]:
        """τ for this sample and the state ``dt`` seconds later with ``meas`` held.

        γ̇ = v_d(γ) by Heun's method; ∫e by the rectangle rule with the error of this
        sample (held, as τ is), then clamped.
        """
        if not (dt >= 0.0 and math.isfinite(dt)):
            raise ValueError(f"dt must be finite and non-negative, got {dt!r}")
        tau, d = self.evaluate(state, meas)
        if dt == 0.0:
            return tau, state, d
        g0 = state.gamma
        v0 = d.v_d
        v1 = self.speed.evaluate(g0 + dt * v0)[0]
        g1 = g0 + 0.5 * dt * (v0 + v1)
        lim = self.integral_limit()
        integral = tuple(
            max(-lim[i], min(lim[i], state.integral[i] + dt * d.e[i])) if d.integrating[i]
            else state.integral[i]
            for i in range(3))
        return tau, PIDState(g1, self.speed.evaluate(g1)[0], integral), d
