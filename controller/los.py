"""The field's standard baseline: line-of-sight guidance with current compensation.

What a marine engineer would build instead of the paper's adaptive backstepping: a
kinematic guidance law that says where the vessel should go (the line of sight to a
point a lookahead distance Δ ahead on the path), an integral or adaptive term that
removes the steady offset an ocean current causes, and inner velocity and heading
loops. Two compensations are implemented, selected by ``LosGains.compensation``:

* ``"integral"``, ILOS: Børhaug, Pavlov & Pettersen, "Integral LOS control for path
  following of underactuated marine surface vessels in the presence of constant ocean
  currents", IEEE CDC 2008 (also Fossen, *Handbook of Marine Craft Hydrodynamics and
  Motion Control*, 2nd ed., Wiley 2021, §12.4);
* ``"adaptive"``, ALOS: Fossen, "An adaptive line-of-sight (ALOS) guidance law for path
  following of aircraft and marine craft", IEEE Trans. Control Syst. Technol. 2023
  (Handbook §12.5).

Both were written for underactuated craft, where the crab angle (course minus heading)
is what the current forces on the vessel. This vessel is fully actuated and is asked to
hold the path's heading ψ_d(γ), so the crab is carried by sway instead: the LOS course
becomes a *velocity direction*, realised by a surge/sway velocity reference. Everything
below is in SI units; the full derivation is in ``docs/baselines.md``.

Path frame. At γ the path point is p(γ), its tangent angle π_h = atan2(y_dᵞ, x_dᵞ),
q = ‖p_γ‖, unit tangent t̂ = (cos π_h, sin π_h) and normal n̂ = (−sin π_h, cos π_h)
(starboard of the tangent in NED). With e = (x, y) − p(γ)::

    x_e = t̂ · e   (along-track),        y_e = n̂ · e   (cross-track)

Path parameter (Breivik & Fossen's update, with the desired speed instead of the
measured ground speed, which a :class:`~controller.adaptive.Measurement` lacks)::

    γ̇ = v_d(γ) + k_s x_e / q                                                (L1)

so the reference point waits for (or runs after) the vessel and x_e is driven to zero.

LOS course over ground, the guidance law proper, lookahead Δ > 0::

    χ_d = π_h − atan(y_e / Δ)        (|χ_d − π_h| < π/2 always)               (L2)

Desired ground velocity in path axes: the along-track speed U = v_d(γ) q (the speed
assignment as a ground speed) and a cross-track velocity along χ_d, U tan(χ_d − π_h) =
−U y_e/Δ. The vessel only commands its velocity through the water, w = (w_t, w_n) in path
axes, so the current c = (c_t, c_n) (path axes, unknown) must be compensated:

* ILOS (Børhaug et al.'s integral, its anti-windup factor included; y_int [m·s])::

      w_n = −U (y_e + k_i y_int) / Δ,
      ẏ_int = Δ² y_e / (Δ² + (y_e + k_i y_int)²)                            (L3i)

  At rest y_e = 0 and U k_i y_int / Δ = c_n: atan(k_i y_int / Δ) is the crab angle
  atan(c_n / U) the current needs. The ratio (y_e + k_i y_int)/Δ is clipped to
  ±tan θ_max, as the ALOS angle is.

* ALOS (Fossen's crab-angle estimate β̂ [rad])::

      w_n = −U tan(atan(y_e / Δ) + β̂),
      β̂̇ = k_β Δ y_e / √(Δ² + y_e²)                                          (L3a)

  At rest β̂ = atan(c_n / U). The angle atan(y_e/Δ) + β̂ is clipped to ±θ_max (and β̂
  to the same range) so that the tangent stays finite.

* Along-track, both variants: the speed the current adds along the path is estimated
  by the integral of the along-track error (it is invisible to the LOS angle)::

      w_t = U − ĉ_t,        ĉ̇_t = k_t x_e                                    (L4)

  With (L1), ẋ_e ≈ (c_t − ĉ_t) − k_s x_e: a second-order loop, k_s = 2 ω_x, k_t = ω_x².

Velocity and heading references in body axes (J(ψ) the rotation by the heading ψ)::

    ν_ref = Jᵀ(ψ) (w_t t̂ + w_n n̂),     ψ_ref = ψ_d(γ),    r_d = ψ_dᵞ γ̇      (L5)

Inner loops: feedback linearisation on the NOMINAL model (the mass matrix M, the
Coriolis term and damping coefficients the designer believes; for the uncertain terms
``phi_u_nominal``, by default the model's own), first order on the velocity, second
order on the heading::

    a_xy = ν̇_ff + ω_v (ν_ref − ν_r)
    a_r  = ṙ_d − 2 ω_ψ (r − r_d) − ω_ψ² wrap(ψ − ψ_d)
    τ    = M a + C(ν_r) ν_r − Φ(ν_r) φ_nominal                                  (L6)

ν̇_ff is the rate of ν_ref along the path (hull rotation −r S ν_ref, the tangent turning
at π̇_h = ψ_dᵞ γ̇, U changing with γ, and ĉ_t's drift), not of the LOS correction itself;
ṙ_d = ψ_dᵞᵞ γ̇² + ψ_dᵞ v_dᵞ γ̇. Model error in the inner loop shows as a velocity bias,
which the outer integrators absorb like current.

Underactuated form (``underactuated=True``, a vessel without sway force, ``[vessel]
actuated = ["surge", "yaw"]``): the same guidance (L1)–(L4) gives the water-relative
velocity (w_t, w_n); the vessel points along it and sails at its speed, so the LOS
compensation becomes the crab angle (heading for the crab, as Børhaug et al. and Fossen
wrote it)::

    ψ_ref = π_h + atan2(w_n, w_t),   u_ref = ‖(w_t, w_n)‖,   r_d = π_hᵞ γ̇,   τ_v = 0  (L7)

with the surge loop of (L6) on u_ref and its heading loop on ψ_ref, solved for (τ_u, τ_r)
with no sway force (controller.underactuated.surge_yaw_wrench). The sideslip the hull
takes in turns is not measured into ψ_ref: the crab estimate absorbs it, as in ALOS.

Anti-windup: the cross- and along-track integrators are held while the unsaturated τ is
beyond tau_max in surge or sway (conditional integration), and clamped (β̂ and
atan(k_i y_int/Δ) to ±θ_max, |ĉ_t| to ``current_max_m_s``).

Sampled step: γ and the integrators by the rectangle rule with this sample's rates
(the integrators as in the PID baseline). Not Heun's method for γ: with the position held
over the step, a second evaluation would see x_e at a γ the vessel has not reached yet, a
bias of k_s U dt / 2 in γ̇ (the vessel then sails 5 % slow at k_s = 2/s and 20 Hz, the
along-track estimate absorbing the difference). Same duck-typed interface as
:class:`controller.baselines.PIDPathTracker`. Scalar float algebra, no clock, no I/O.

Tuning (:data:`TUNED`): ``python -m benchmarks.tune_los`` on the paper's scenario only,
the same rule as the PID (600 s sampled runs, RMS path error over the last 100 s, no
saturation in the last 100 s, the lowest inner-loop bandwidth within 25 % of the best);
chosen: ALOS, Δ = 0.25 m, k_β = 30 rad/(m·s), ω_x = 4 rad/s (k_s = 8/s, k_t = 16/s²),
ω_v = 16 rad/s, ω_ψ = 1 rad/s, on the grid's edge where the 20 Hz sampled loop sets the
limit (ω_v·dt = 0.8). The grids and what they showed are in ``docs/baselines.md``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import NamedTuple

from .adaptive import Measurement
from .model import VesselModel, regressor_table
from .paths import Path, PathPoint, SpeedAssignment, wrap_angle

Vec3 = tuple[float, float, float]
COMPENSATIONS = ("integral", "adaptive")


def _nonneg(name: str, v: float) -> float:
    v = float(v)
    if not (math.isfinite(v) and v >= 0.0):
        raise ValueError(f"{name} must be a finite number ≥ 0, got {v!r}")
    return v


def _pos(name: str, v: float) -> float:
    v = float(v)
    if not (math.isfinite(v) and v > 0.0):
        raise ValueError(f"{name} must be a finite number > 0, got {v!r}")
    return v


@dataclass(frozen=True)
class LosGains:
    """Guidance and inner-loop parameters.

    ``compensation``: ``"integral"`` (ILOS) or ``"adaptive"`` (ALOS).
    ``lookahead_m`` Δ [m]; ``integral_gain``: k_i [1/s] for ILOS (L3i), k_β [rad/(m·s)]
    for ALOS (L3a); ``along_gain`` k_s [1/s] and ``along_integral`` k_t [1/s²] of (L1),
    (L4); ``omega_v_rad_s`` ω_v of the surge/sway loop; ``omega_psi_rad_s`` ω_ψ of the
    heading loop; ``theta_max_rad`` the clip of the LOS angle (0, π/2);
    ``current_max_m_s`` the clamp of ĉ_t.
    """

    compensation: str
    lookahead_m: float
    integral_gain: float
    along_gain: float
    along_integral: float
    omega_v_rad_s: float
    omega_psi_rad_s: float
    theta_max_rad: float = math.radians(85.0)
    current_max_m_s: float = 5.0

    def __post_init__(self) -> None:
        if self.compensation not in COMPENSATIONS:
            raise ValueError(f"compensation must be one of {', '.join(COMPENSATIONS)}, "
                             f"got {self.compensation!r}")
        for name in ("lookahead_m", "omega_v_rad_s", "omega_psi_rad_s", "current_max_m_s"):
            object.__setattr__(self, name, _pos(name, getattr(self, name)))
        for name in ("integral_gain", "along_gain", "along_integral"):
            object.__setattr__(self, name, _nonneg(name, getattr(self, name)))
        th = float(self.theta_max_rad)
        if not (0.0 < th < 0.5 * math.pi):
            raise ValueError(f"theta_max_rad must lie in (0, π/2), got {th!r}")
        object.__setattr__(self, "theta_max_rad", th)


class LosDesign(NamedTuple):
    """The tuned parameters (what :mod:`benchmarks.tune_los` searches)."""

    compensation: str
    lookahead_m: float
    integral_gain: float      # k_i [1/s] (ILOS) or k_β [rad/(m·s)] (ALOS)
    omega_along_rad_s: float  # ω_x: k_s = 2 ω_x, k_t = ω_x²
    omega_v_rad_s: float
    omega_psi_rad_s: float


#: The grid-search winner on the paper's scenario (docs/baselines.md).
TUNED = LosDesign(compensation="adaptive", lookahead_m=0.25, integral_gain=30.0,
                  omega_along_rad_s=4.0, omega_v_rad_s=16.0, omega_psi_rad_s=1.0)
#: The underactuated form's design (L7): ``python -m benchmarks.tune_los --underactuated``,
#: the same rule on configs/paper-underactuated.toml (docs/underactuated.md): ALOS,
#: Δ = 5 m, k_β = 0.1 rad/(m·s), ω_x = 1, ω_v = 1, ω_ψ = 2 rad/s, RMS 0.136 m
TUNED_UNDERACTUATED = LosDesign(compensation="adaptive", lookahead_m=5.0,
                                integral_gain=0.1, omega_along_rad_s=1.0,
                                omega_v_rad_s=1.0, omega_psi_rad_s=2.0)


def tuned_los(model: VesselModel | None = None, design: LosDesign = TUNED) -> LosGains:
    """The gains of ``design``. The LOS parameters are kinematic and the inner loops
    scale by M themselves, so the model is not needed (kept for symmetry with
    :func:`controller.baselines.tuned_gains`)."""
    wx = _nonneg("omega_along_rad_s", design.omega_along_rad_s)
    return LosGains(design.compensation, design.lookahead_m, design.integral_gain,
                    2.0 * wx, wx * wx, design.omega_v_rad_s, design.omega_psi_rad_s)


@dataclass(frozen=True)
class LosState:
    """γ [m], γ̇ [m/s] (the rate used over the last step; v_d(γ₀) at the start), the
    cross-track compensation (y_int [m·s] for ILOS, β̂ [rad] for ALOS) and the
    along-track current estimate ĉ_t [m/s]."""

    gamma: float
    gamma_dot: float
    cross: float = 0.0
    along: float = 0.0

    def as_tuple(self) -> tuple[float, ...]:
        """``(γ, γ̇, y_int or β̂, ĉ_t)``."""
        return (self.gamma, self.gamma_dot, self.cross, self.along)


class LosRates(NamedTuple):
    """Time derivatives of the free states with the measurement held."""

    gamma: float
    cross: float
    along: float


class LosDiagnostics(NamedTuple):
    pos_err_m: float          # ‖(x, y) − p(γ)‖
    heading_err_rad: float    # wrap(ψ − ψ_d(γ))
    zeta: float               # γ̇ − v_d(γ) = k_s x_e / q
    path: PathPoint
    v_d: float
    saturated: bool           # the unsaturated τ is beyond tau_max on some axis
    along_track_m: float      # x_e
    cross_track_m: float      # y_e
    path_course_rad: float    # π_h
    course_d_rad: float       # χ_d = π_h − atan(y_e/Δ), (L2)
    crab_rad: float           # the compensation as an angle: atan(k_i y_int/Δ) or β̂
    cross_comp: float         # the raw state: y_int [m·s] or β̂ [rad]
    along_current_m_s: float  # ĉ_t
    gamma_dot: float
    w_path: tuple[float, float]  # (w_t, w_n) water-relative velocity reference, path axes
    nu_ref: Vec3              # (u_ref, v_ref, r_d)
    tau_ff: Vec3              # M ν̇_ff + C ν_r − Φ φ_nominal
    integrating: bool         # whether the outer integrators ran this sample


@dataclass(frozen=True)
class LosPathFollower:
    """ILOS/ALOS path following for a fully-actuated vessel; see the module docstring.

    ``phi_u_nominal``: the uncertain damping coefficients the inner loop assumes, in the
    order of ``model.unknown_names`` (None: the model's own, i.e. the truth of a
    simulation). The known coefficients are always the model's.
    """

    model: VesselModel
    path: Path
    speed: SpeedAssignment
    gains: LosGains
    phi_u_nominal: Sequence[float] | None = None
    feedforward: bool = True
    anti_windup: bool = True
    underactuated: bool = False

    def __post_init__(self) -> None:
        if not isinstance(self.gains, LosGains):
            raise ValueError("gains must be a LosGains")
        n_u = len(self.model.unknown_terms)
        if self.phi_u_nominal is None:
            phi = self.model.phi_u
        else:
            phi = tuple(float(x) for x in self.phi_u_nominal)
            if len(phi) != n_u or not all(math.isfinite(x) for x in phi):
                raise ValueError(f"phi_u_nominal must be {n_u} finite numbers "
                                 f"({', '.join(self.model.unknown_names)})")
        object.__setattr__(self, "phi_u_nominal", phi)
        terms = tuple((t.row, t.index, t.coefficient) for t in self.model.known_terms)
        terms += tuple((t.row, t.index, c) for t, c in zip(self.model.unknown_terms, phi,
                                                             strict=True))
        object.__setattr__(self, "_terms", terms)

    # ---- pieces ------------------------------------------------------------------------
    def initial_state(self, gamma0: float = 0.0) -> LosState:
        g = float(gamma0)
        if not math.isfinite(g):
            raise ValueError(f"gamma0 must be finite, got {gamma0!r}")
        return LosState(g, self.speed.evaluate(g)[0], 0.0, 0.0)

    def nominal_damping(self, u: float, v: float, r: float) -> Vec3:
        """Φ(ν_r) φ_nominal [N, N, N·m]."""
        tab = regressor_table(u, v, r)
        f = [0.0, 0.0, 0.0]
        for row, i, coef in self._terms:
            f[row] += coef * tab[i]
        return (f[0], f[1], f[2])

    def _errors(self, gamma: float, xn: float, ye: float):
        p = self.path.evaluate(gamma)
        q = math.hypot(p.x_g, p.y_g)
        if not q > 0.0:
            raise ValueError("path tangent vanishes: LOS undefined")
        tc, ts = p.x_g / q, p.y_g / q
        dx, dy = xn - p.x, ye - p.y
        return p, q, tc, ts, tc * dx + ts * dy, -ts * dx + tc * dy

    def _cross(self, y_e: float, comp: float, U: float) -> tuple[float, float, float]:
        """(w_n, crab angle, rate of the cross-track state), (L3i) or (L3a)."""
        g = self.gains
        D = g.lookahead_m
        tmax = math.tan(g.theta_max_rad)
        if g.compensation == "integral":
            s = y_e + g.integral_gain * comp
            ratio = max(-tmax, min(tmax, s / D))
            rate = D * D * y_e / (D * D + s * s) if g.integral_gain > 0.0 else 0.0
            return -U * ratio, math.atan(g.integral_gain * comp / D), rate
        th = math.atan(y_e / D) + comp
        th = max(-g.theta_max_rad, min(g.theta_max_rad, th))
        rate = g.integral_gain * D * y_e / math.hypot(D, y_e)
        return -U * math.tan(th), comp, rate

    # ---- the law -----------------------------------------------------------------------
    def evaluate(self, state: LosState, meas: Measurement) -> tuple[Vec3, LosDiagnostics]:
        """τ of this sample (unsaturated) and the diagnostics."""
        g = self.gains
        xn, ye, psi = meas.eta
        u, v, r = meas.nu_r
        p, q, tc, ts, x_e, y_e = self._errors(state.gamma, xn, ye)
        vd, vdg = self.speed.evaluate(state.gamma)
        gdot = vd + g.along_gain * x_e / q                                   # (L1)
        U = vd * q
        pi_h = math.atan2(ts, tc)
        chi_d = pi_h - math.atan(y_e / g.lookahead_m)                        # (L2)
        w_n, crab, _ = self._cross(y_e, state.cross, U)                      # (L3)
        w_t = U - state.along                                                # (L4)
        # NED water-relative velocity reference and its body-axis form, (L5)
        vN = w_t * tc - w_n * ts
        vE = w_t * ts + w_n * tc
        c, s = math.cos(psi), math.sin(psi)
        if self.underactuated:
            return self._underactuated(state, meas, p, q, x_e, y_e, vd, vdg, gdot, U,
                                       pi_h, chi_d, crab, w_t, w_n, vN, vE)
        u_ref, v_ref = c * vN + s * vE, -s * vN + c * vE
        r_d = p.psi_g * gdot
        e_psi = wrap_angle(psi - p.psi)
        if self.feedforward:
            qg = (p.x_g * p.x_gg + p.y_g * p.y_gg) / q
            Udot = (vdg * q + vd * qg) * gdot
            pidot = p.psi_g * gdot
            wt_dot = Udot - g.along_integral * x_e
            wn_dot = w_n / U * Udot if U != 0.0 else 0.0
            aN = wt_dot * tc - wn_dot * ts + pidot * (-w_t * ts - w_n * tc)
            aE = wt_dot * ts + wn_dot * tc + pidot * (w_t * tc - w_n * ts)
            du_ff = r * v_ref + c * aN + s * aE
            dv_ff = -r * u_ref - s * aN + c * aE
            dr_ff = p.psi_gg * gdot * gdot + p.psi_g * vdg * gdot
        else:
            du_ff = dv_ff = dr_ff = 0.0
        wv, wp = g.omega_v_rad_s, g.omega_psi_rad_s
        a = (du_ff + wv * (u_ref - u), dv_ff + wv * (v_ref - v),
             dr_ff - 2.0 * wp * (r - r_d) - wp * wp * e_psi)
        Ma = self.model.mass_times(*a)
        C = self.model.coriolis_force(u, v, r)
        D = self.nominal_damping(u, v, r)
        tau = (Ma[0] + C[0] - D[0], Ma[1] + C[1] - D[1], Ma[2] + C[2] - D[2])   # (L6)
        Mff = self.model.mass_times(du_ff, dv_ff, dr_ff)
        tau_ff = (Mff[0] + C[0] - D[0], Mff[1] + C[1] - D[1], Mff[2] + C[2] - D[2])
        tm = self.model.tau_max
        over = tuple(abs(tau[i]) > tm[i] for i in range(3))
        integrating = not (self.anti_windup and (over[0] or over[1]))
        diag = LosDiagnostics(
            pos_err_m=math.hypot(xn - p.x, ye - p.y), heading_err_rad=e_psi,
            zeta=gdot - vd, path=p, v_d=vd, saturated=any(over), along_track_m=x_e,
            cross_track_m=y_e, path_course_rad=pi_h, course_d_rad=chi_d, crab_rad=crab,
            cross_comp=state.cross, along_current_m_s=state.along, gamma_dot=gdot,
            w_path=(w_t, w_n), nu_ref=(u_ref, v_ref, r_d), tau_ff=tau_ff,
            integrating=integrating)
        return tau, diag

    def _underactuated(self, state, meas, p, q, x_e, y_e, vd, vdg, gdot, U, pi_h, chi_d,
                       crab, w_t, w_n, vN, vE):
        """(L7): heading along the water-relative velocity reference, no sway force."""
        from .underactuated import surge_yaw_wrench

        g = self.gains
        xn, ye, psi = meas.eta
        u, v, r = meas.nu_r
        u_ref = math.hypot(w_t, w_n)
        psi_ref = math.atan2(vE, vN)
        r_d = p.psi_g * gdot
        e_psi = wrap_angle(psi - psi_ref)
        if self.feedforward:
            qg = (p.x_g * p.x_gg + p.y_g * p.y_gg) / q
            Udot = (vdg * q + vd * qg) * gdot
            wt_dot = Udot - g.along_integral * x_e
            wn_dot = w_n / U * Udot if U != 0.0 else 0.0
            du_ff = (w_t * wt_dot + w_n * wn_dot) / u_ref if u_ref > 0.0 else 0.0
            dr_ff = p.psi_gg * gdot * gdot + p.psi_g * vdg * gdot
        else:
            du_ff = dr_ff = 0.0
        wv, wp = g.omega_v_rad_s, g.omega_psi_rad_s
        a_u = du_ff + wv * (u_ref - u)
        a_r = dr_ff - 2.0 * wp * (r - r_d) - wp * wp * e_psi
        C = self.model.coriolis_force(u, v, r)
        D = self.nominal_damping(u, v, r)
        f = (D[0] - C[0], D[1] - C[1], D[2] - C[2])
        tau_u, tau_r = surge_yaw_wrench(self.model, a_u, a_r, f)
        ff_u, ff_r = surge_yaw_wrench(self.model, du_ff, dr_ff, f)
        tau = (tau_u, 0.0, tau_r)
        tm = self.model.tau_max
        over = (abs(tau_u) > tm[0], False, abs(tau_r) > tm[2])
        integrating = not (self.anti_windup and (over[0] or over[2]))
        diag = LosDiagnostics(
            pos_err_m=math.hypot(xn - p.x, ye - p.y), heading_err_rad=e_psi,
            zeta=gdot - vd, path=p, v_d=vd, saturated=any(over), along_track_m=x_e,
            cross_track_m=y_e, path_course_rad=pi_h, course_d_rad=chi_d, crab_rad=crab,
            cross_comp=state.cross, along_current_m_s=state.along, gamma_dot=gdot,
            w_path=(w_t, w_n), nu_ref=(u_ref, 0.0, r_d), tau_ff=(ff_u, 0.0, ff_r),
            integrating=integrating)
        return tau, diag

    def control(self, state: LosState, meas: Measurement) -> Vec3:
        return self.evaluate(state, meas)[0]

    def rates(self, state: LosState, meas: Measurement) -> LosRates:
        """(γ̇, rate of y_int or β̂, ĉ̇_t) with the measurement held, integrators running
        (the continuous-time right-hand side, anti-windup hold aside)."""
        xn, ye, _ = meas.eta
        _, q, _, _, x_e, y_e = self._errors(state.gamma, xn, ye)
        vd = self.speed.evaluate(state.gamma)[0]
        _, _, cross_dot = self._cross(y_e, state.cross, vd * q)
        return LosRates(vd + self.gains.along_gain * x_e / q, cross_dot,
                        self.gains.along_integral * x_e)

    def step(self, state: LosState, meas: Measurement, dt: float
             ) -> tuple[Vec3, LosState, LosDiagnostics]:
        """τ for this sample and the state ``dt`` seconds later with ``meas`` held."""
        if not (dt >= 0.0 and math.isfinite(dt)):
            raise ValueError(f"dt must be finite and non-negative, got {dt!r}")
        tau, d = self.evaluate(state, meas)
        if dt == 0.0:
            return tau, state, d
        g = self.gains
        g1 = state.gamma + dt * d.gamma_dot
        cross, along = state.cross, state.along
        if d.integrating:
            _, _, cross_dot = self._cross(d.cross_track_m, state.cross, d.v_d * math.hypot(
                d.path.x_g, d.path.y_g))
            cross = cross + dt * cross_dot
            along = along + dt * g.along_integral * d.along_track_m
            if g.compensation == "adaptive":
                cross = max(-g.theta_max_rad, min(g.theta_max_rad, cross))
            elif g.integral_gain > 0.0:
                lim = g.lookahead_m * math.tan(g.theta_max_rad) / g.integral_gain
                cross = max(-lim, min(lim, cross))
            along = max(-g.current_max_m_s, min(g.current_max_m_s, along))
        return tau, LosState(g1, d.gamma_dot, cross, along), d
