"""Adaptive path following for an underactuated surface vessel: τ = (τ_u, 0, τ_r).

The paper's further work (Almeida, Silvestre & Pascoal, IFAC 2007, Sec. 6): its model (8)
with no sway force. The law keeps the paper's two promises — it learns the constant
current at the kinematic level, as (21) does, and the uncertain damping by a Lyapunov
update, as (24) does — and follows the path with the speed assignment v_d(γ). The
derivation, what is proven and under which conditions, and what is only measured are in
``docs/underactuated.md``; the equation tags (U1)…(U9) below are that page's.

Lineage: Aguiar & Pascoal 2002 (underactuated vehicles in a constant unknown current, the
paper's ref.), Encarnação & Pascoal 2001 (the kinematic path-following error), integral
LOS (Børhaug, Pavlov & Pettersen 2008; Caharija et al. 2016: the crab angle the current
needs, and their condition surge speed > current) and command-filtered backstepping
(Farrell, Polycarpou, Sharma & Dong 2009) for the heading reference's derivatives.

Kinematics, NED, ε = p − p_d(γ) (position error), x_e its along-track part::

    γ̇   = v_d(γ) + k_s x_e / q,     q = ‖p_dᵞ‖                              (U1)
    g_d = p_dᵞ γ̇ − k_p ε / σ,       σ = √(1 + ‖ε‖²/Δ²)    desired ground velocity (U2)
    w_d = g_d − v̂_c                  desired velocity through the water          (U3)
    v̂̇_c = Σ ε   (projected onto ±vc_hat_max)                                   (U4)

so that, with z = J(ψ)(u_r, v_r) − w_d, V1 = ½‖ε‖² + ½ ṽ_cᵀ Σ⁻¹ ṽ_c has
V̇1 = −k_p ‖ε‖²/σ + εᵀ z (γ̇ drops out: g_d carries p_dᵞ γ̇).

Heading and surge references that realise w_d with the sway velocity v_r as it is
(measured, not commanded: the crab angle includes the sideslip)::

    U_d = ‖w_d‖,  u_d = √(max(U_d² − v_r², u_min²)),
    ψ_d = atan2(w_d) − atan2(v_r, u_d)      ⇒ J(ψ_d)(u_d, v_r) = w_d             (U5)

Command filter (the references' derivatives without differentiating v_r): ψ_f, r_f, u_f::

    ṙ_f = ω_f² wrap(ψ_d − ψ_f) + 2 ω_f (χ̇_d − r_f),   ψ̇_f = r_f,   |r_f| ≤ r_max,
    u̇_f = ω_u (u_d − u_f)                                                    (U6)

r_max below the hull's own turn rate: a reference the hull cannot follow would leave the
heading error beyond π, where wrap() turns it the other way (a vessel circling for ever).

χ̇_d the rate of atan2(w_d) with v̂_c in place of v_c (a feed-forward; any bounded value
keeps (U8)). Inner loop, e = wrap(ψ − ψ_f)::

    s_u = u_r − u_f,   s_r = (r − r_f) + λ e
    a_u = u̇_f − k_u s_u,   a_r = ṙ_f − λ (r − r_f) − k_r s_r                   (U7)
    (τ_u, τ_r) = A⁻¹ ((a_u, a_r) − P M⁻¹ f̂),   τ_v = 0,
    f̂ = −C(ν_r) ν_r + Φ_k φ_k + Φ_u φ̂,   A = P M⁻¹ Pᵀ,  P = rows (surge, yaw)
    φ̂̇ = Γ Bᵀ W s,   B = P M⁻¹ Φ_u,  W = diag(m_11, m_33)   (projected)          (U8)

and V_in = ½ sᵀ W s + ½ φ̃ᵀ Γ⁻¹ φ̃ has V̇_in = −W_u k_u s_u² − W_r k_r s_r² ≤ 0 (U9),
whatever the current, while τ is not saturated. Anti-windup: v̂_c and φ̂ are held while
the unsaturated τ_u or τ_r is beyond tau_max.

Sampled step: every state by the rectangle rule with this sample's rates (as the LOS
baseline: a second evaluation with the position held would see x_e at a γ the vessel
has not reached). Scalar float algebra; no clock, no I/O.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace
from functools import cached_property
from typing import Any, NamedTuple

from .adaptive import Evaluation, Measurement
from .interface import (
    CurrentAndDamping,
    Evaluated,
    Needs,
    OfALaw,
    StateField,
    flat_diverged,
)
from .model import AXES, VesselModel, regressor_table
from .paths import Path, PathPoint, SpeedAssignment, nearest_gamma, period, wrap_angle

Vec3 = tuple[float, float, float]
SWAY = AXES.index("sway")


@dataclass(frozen=True)
class UnderGains:
    """The law's parameters (SI). ``k_p`` [1/s] and ``lookahead_m`` Δ of (U2): the
    kinematic loop's gain and the distance beyond which its velocity saturates at
    k_p Δ; ``k_s`` [1/s] of (U1); ``sigma`` Σ [1/s] of (U4), north and east;
    ``omega_heading_rad_s`` ω_f and ``omega_surge_rad_s`` ω_u of the command filter (U6);
    ``k_u``, ``lam`` λ, ``k_r`` [1/s] of (U7); ``Gamma`` Γ per uncertain damping term
    (the model's order) of (U8); ``u_min_m_s`` the least surge speed asked for (U5);
    ``r_max_rad_s`` the filter's turn-rate limit (U6), below the hull's own (the rate at
    which its yaw damping takes the whole yaw moment: :func:`turn_rate_limit`)."""

    k_p: float = 0.5
    lookahead_m: float = 3.0
    k_s: float = 0.5
    sigma: tuple[float, float] = (0.02, 0.02)
    omega_heading_rad_s: float = 2.0
    omega_surge_rad_s: float = 2.0
    k_u: float = 1.0
    lam: float = 1.0
    k_r: float = 1.5
    Gamma: tuple[float, ...] = ()
    u_min_m_s: float = 0.1
    r_max_rad_s: float = math.inf

    def __post_init__(self) -> None:
        for n in ("k_p", "lookahead_m", "omega_heading_rad_s", "omega_surge_rad_s", "k_u",
                  "lam", "k_r", "u_min_m_s", "r_max_rad_s"):
            v = float(getattr(self, n))
            if not ((math.isfinite(v) or n == "r_max_rad_s") and v > 0.0):
                raise ValueError(f"{n} must be a finite number > 0, got {v!r}")
            object.__setattr__(self, n, v)
        for n in ("k_s",):
            v = float(getattr(self, n))
            if not (math.isfinite(v) and v >= 0.0):
                raise ValueError(f"{n} must be a finite number ≥ 0, got {v!r}")
            object.__setattr__(self, n, v)
        for n in ("sigma", "Gamma"):
            v = tuple(float(x) for x in getattr(self, n))
            if not all(math.isfinite(x) and x >= 0.0 for x in v):
                raise ValueError(f"{n} must be finite numbers ≥ 0, got {list(v)}")
            object.__setattr__(self, n, v)
        if len(self.sigma) != 2:
            raise ValueError("sigma must be two numbers (north, east)")


def default_gamma(model: VesselModel, gains: UnderGains, speed_m_s: float,
                  time_constant_s: float = 60.0) -> tuple[float, ...]:
    """Γ per uncertain term such that, with ṡ ≈ −k s + B φ̃, each estimate alone
    converges with about ``time_constant_s`` at a typical operating point (surge
    ``speed_m_s``, yaw rate 0.05 rad/s, sway 0.1 × the speed): Γ_j = W k / (T ρ_j²),
    ρ_j the regressor's value there (terms of the sway row: 0, not adapted unless M
    couples sway with surge or yaw)."""
    u = max(abs(speed_m_s), 0.1)
    tab = regressor_table(u, 0.1 * u, 0.05)
    out = []
    for t in model.unknown_terms:
        rho = abs(tab[t.index])
        if t.row == SWAY and _diagonal_sway(model):
            out.append(0.0)
            continue
        row = 2 if t.row == SWAY else t.row
        w, k = (model.mass_matrix[0][0], gains.k_u) if row == 0 else \
            (model.mass_matrix[2][2], gains.k_r)
        out.append(w * k / (time_constant_s * max(rho, 1e-6) ** 2))
    return tuple(out)


def turn_rate_limit(model: VesselModel, phi_u: Sequence[float], share: float = 0.7) -> float:
    """``share`` × the steady turn rate at which the yaw damping (the known coefficients
    and ``phi_u`` for the uncertain ones, surge and sway at rest) takes the whole yaw
    moment tau_max_yaw [rad/s]: a turn rate the hull can hold with a margin for
    accelerating and for the Coriolis term (the filter's limit, (U6))."""
    terms = [(t.row, t.index, t.coefficient) for t in model.known_terms]
    terms += [(t.row, t.index, c) for t, c in zip(model.unknown_terms, phi_u, strict=True)]

    def moment(r: float) -> float:
        tab = regressor_table(0.0, 0.0, r)
        return -sum(c * tab[i] for row, i, c in terms if row == 2)

    lo, hi, tm = 0.0, 1.0, model.tau_max[2]
    while moment(hi) < tm and hi < 64.0:
        hi *= 2.0
    if moment(hi) < tm:
        return math.inf  # no yaw damping to speak of: no limit from it
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if moment(mid) < tm else (lo, mid)
    return share * lo


def surge_yaw_wrench(model: VesselModel, a_u: float, a_r: float,
                     f: Sequence[float]) -> tuple[float, float]:
    """(τ_u, τ_r) giving the accelerations u̇_r = a_u and ṙ = a_r with τ_v = 0, when the
    rest of the wrench is ``f`` (−C(ν_r)ν_r + damping, as the designer believes it):
    (τ_u, τ_r) = A⁻¹ ((a_u, a_r) − P M⁻¹ f), A = P M⁻¹ Pᵀ, P the surge and yaw rows (U7).
    A is a principal block of M⁻¹, so positive definite: always solvable."""
    Mi = model.mass_matrix_inverse
    a, b, c, d = Mi[0][0], Mi[0][2], Mi[2][0], Mi[2][2]
    det = a * d - b * c
    bu = a_u - (Mi[0][0] * f[0] + Mi[0][1] * f[1] + Mi[0][2] * f[2])
    br = a_r - (Mi[2][0] * f[0] + Mi[2][1] * f[1] + Mi[2][2] * f[2])
    return (d * bu - b * br) / det, (a * br - c * bu) / det


def _diagonal_sway(model: VesselModel) -> bool:
    Mi = model.mass_matrix_inverse
    return Mi[0][1] == 0.0 and Mi[2][1] == 0.0


class UnderState(NamedTuple):
    """γ [m], γ̇ [m/s] (the rate of the last step), v̂_c [m/s] (north, east), φ̂ (the
    model's uncertain-term order), the command filter ψ_f [rad] (unwrapped), r_f
    [rad/s], u_f [m/s]."""

    gamma: float
    gamma_dot: float
    vc_hat: tuple[float, float]
    phi_hat: tuple[float, ...]
    psi_f: float
    r_f: float
    u_f: float

    def as_tuple(self) -> tuple[float, ...]:
        return (self.gamma, self.gamma_dot, *self.vc_hat, *self.phi_hat, self.psi_f,
                self.r_f, self.u_f)

    @classmethod
    def from_sequence(cls, x: Sequence[float], n_u: int) -> UnderState:
        x = [float(a) for a in x]
        if len(x) != 7 + n_u:
            raise ValueError(f"an underactuated-law state has {7 + n_u} numbers, got {len(x)}")
        return cls(x[0], x[1], (x[2], x[3]), tuple(x[4:4 + n_u]), x[4 + n_u], x[5 + n_u],
                   x[6 + n_u])


class UnderDiagnostics(NamedTuple):
    pos_err_m: float          # ‖ε‖
    heading_err_rad: float    # wrap(ψ − ψ_d), ψ_d of (U5)
    zeta: float               # γ̇ − v_d(γ) = k_s x_e / q
    path: PathPoint
    v_d: float
    saturated: bool           # the unsaturated τ_u or τ_r beyond tau_max
    along_track_m: float
    cross_track_m: float
    psi_d: float              # (U5)
    u_d: float                # (U5)
    w_d: tuple[float, float]  # (U3), NED
    s: tuple[float, float]    # (s_u, s_r) of (U7)
    e_psi: float              # wrap(ψ − ψ_f)
    z: tuple[float, float]    # J(ψ)(u_r, v_r) − w_d, NED
    dissipation: float        # −V̇_in of (U9)
    adapting: bool
    gamma_dot: float


@dataclass(frozen=True)
class UnderactuatedFollower:
    """The law of the module docstring on a vessel actuated in surge and yaw.

    ``phi_hat_bounds``: the projection box of each φ̂_j; ``vc_hat_max_m_s`` that of v̂_c.
    """

    model: VesselModel
    path: Path
    speed: SpeedAssignment
    gains: UnderGains
    vc_hat_max_m_s: float = 5.0
    phi_hat_bounds: tuple[tuple[float, float], ...] | None = None

    def __post_init__(self) -> None:
        n_u = len(self.model.unknown_terms)
        g = self.gains
        if len(g.Gamma) != n_u:
            raise ValueError(f"Gamma must be {n_u} numbers "
                             f"({', '.join(self.model.unknown_names)}), got {len(g.Gamma)}")
        if self.phi_hat_bounds is None:
            object.__setattr__(self, "phi_hat_bounds", ((-math.inf, math.inf),) * n_u)
        if len(self.phi_hat_bounds) != n_u:
            raise ValueError("phi_hat_bounds must give one (low, high) per uncertain term")

    # ---- constants -------------------------------------------------------------------
    @cached_property
    def _const(self):
        Mi = self.model.mass_matrix_inverse
        W = (self.model.mass_matrix[0][0], self.model.mass_matrix[2][2])
        # B_j = (Mi[0][row_j], Mi[2][row_j]) · regressor_j
        bcol = tuple((Mi[0][t.row], Mi[2][t.row], t.index) for t in self.model.unknown_terms)
        known = self.model.known_table_terms
        unknown = tuple((t.row, t.index) for t in self.model.unknown_terms)
        return Mi, W, bcol, known, unknown

    def initial_state(self, vc_hat0: Sequence[float], phi_hat0: Sequence[float],
                      gamma0: float, psi0: float = 0.0, u0: float = 0.0,
                      r0: float = 0.0) -> UnderState:
        """The state at t = 0: the estimates, γ₀ (γ̇ = v_d(γ₀)) and the command filter at
        the vessel's heading, surge speed and yaw rate (``psi0``, ``u0``, ``r0``)."""
        g = float(gamma0)
        if not math.isfinite(g):
            raise ValueError(f"gamma0 must be finite, got {gamma0!r}")
        return UnderState(g, self.speed.evaluate(g)[0], (float(vc_hat0[0]), float(vc_hat0[1])),
                          tuple(float(x) for x in phi_hat0), float(psi0), float(r0), float(u0))

    # ---- the law ---------------------------------------------------------------------
    def evaluate(self, st: UnderState, meas: Measurement, adapt: bool = True
                 ) -> tuple[Vec3, tuple[float, ...], UnderDiagnostics]:
        """τ (unsaturated), the state's time derivative (measurement held) and the
        diagnostics."""
        g = self.gains
        _, W, bcol, known, unknown = self._const
        xn, ye, psi = meas.eta
        u, v, r = meas.nu_r
        p = self.path.evaluate(st.gamma)
        q = math.hypot(p.x_g, p.y_g)
        if not q > 0.0:
            raise ValueError("path tangent vanishes: the law is undefined")
        tc, ts = p.x_g / q, p.y_g / q
        en, ee = xn - p.x, ye - p.y
        x_e, y_e = tc * en + ts * ee, -ts * en + tc * ee
        vd, vdg = self.speed.evaluate(st.gamma)
        gdot = vd + g.k_s * x_e / q                                            # (U1)
        D2 = g.lookahead_m * g.lookahead_m
        sig = math.sqrt(1.0 + (en * en + ee * ee) / D2)
        kp = g.k_p / sig
        vcn, vce = st.vc_hat
        gn, ge = p.x_g * gdot - kp * en, p.y_g * gdot - kp * ee                # (U2)
        wn, we = gn - vcn, ge - vce                                            # (U3)
        Ud2 = wn * wn + we * we
        u_d = math.sqrt(max(Ud2 - v * v, g.u_min_m_s ** 2))
        chi_d = math.atan2(we, wn)
        psi_d = chi_d - math.atan2(v, u_d)                                     # (U5)
        # ---- feed-forward χ̇_d, v_c replaced by v̂_c
        c, s = math.cos(psi), math.sin(psi)
        pdn, pde = c * u - s * v, s * u + c * v          # J(ψ)(u_r, v_r)
        edn, ede = pdn + vcn - p.x_g * gdot, pde + vce - p.y_g * gdot      # ε̇ estimated
        gddot = vdg * gdot + g.k_s * (tc * edn + ts * ede) / q
        ee_dot = (en * edn + ee * ede) / (D2 * sig * sig)
        sdn = p.x_gg * gdot * gdot + p.x_g * gddot - kp * (edn - en * ee_dot)
        sde = p.y_gg * gdot * gdot + p.y_g * gddot - kp * (ede - ee * ee_dot)
        if adapt:
            sdn -= g.sigma[0] * en
            sde -= g.sigma[1] * ee
        chi_dot = (wn * sde - we * sdn) / Ud2 if Ud2 > 1e-12 else 0.0
        # ---- command filter (U6)
        wf, wu = g.omega_heading_rad_s, g.omega_surge_rad_s
        rf_dot = wf * wf * wrap_angle(psi_d - st.psi_f) + 2.0 * wf * (chi_dot - st.r_f)
        rm = g.r_max_rad_s
        if (st.r_f >= rm and rf_dot > 0.0) or (st.r_f <= -rm and rf_dot < 0.0):
            rf_dot = 0.0  # the turn-rate limit: the hull could not follow a faster turn
        uf_dot = wu * (u_d - st.u_f)
        # ---- inner loop (U7)
        e = wrap_angle(psi - st.psi_f)
        edot = r - st.r_f
        s_u = u - st.u_f
        s_r = edot + g.lam * e
        a_u = uf_dot - g.k_u * s_u
        a_r = rf_dot - g.lam * edot - g.k_r * s_r
        Cn = self.model.coriolis_force(u, v, r)
        tab = regressor_table(u, v, r)
        f = [-Cn[0], -Cn[1], -Cn[2]]
        for row, i, coef in known:
            f[row] += coef * tab[i]
        for (row, i), ph in zip(unknown, st.phi_hat, strict=True):
            f[row] += ph * tab[i]
        tau_u, tau_r = surge_yaw_wrench(self.model, a_u, a_r, f)
        tm = self.model.tau_max
        sat = abs(tau_u) > tm[0] or abs(tau_r) > tm[2]
        adapting = adapt and not sat
        # ---- adaptation (U4), (U8), projected
        if adapting:
            b = self.vc_hat_max_m_s
            dvn = _project(vcn, g.sigma[0] * en, -b, b)
            dve = _project(vce, g.sigma[1] * ee, -b, b)
            wsu, wsr = W[0] * s_u, W[1] * s_r
            dphi = tuple(_project(ph, G * (m0 * wsu + m2 * wsr) * tab[i], lo, hi)
                         for ph, G, (m0, m2, i), (lo, hi)
                         in zip(st.phi_hat, g.Gamma, bcol, self.phi_hat_bounds, strict=True))
        else:
            dvn = dve = 0.0
            dphi = (0.0,) * len(st.phi_hat)
        x_dot = (gdot, 0.0, dvn, dve, *dphi, st.r_f, rf_dot, uf_dot)
        diss = W[0] * g.k_u * s_u * s_u + W[1] * g.k_r * s_r * s_r
        diag = UnderDiagnostics(
            pos_err_m=math.hypot(en, ee), heading_err_rad=wrap_angle(psi - psi_d),
            zeta=gdot - vd, path=p, v_d=vd, saturated=sat, along_track_m=x_e,
            cross_track_m=y_e, psi_d=psi_d, u_d=u_d, w_d=(wn, we), s=(s_u, s_r), e_psi=e,
            z=(pdn - wn, pde - we), dissipation=diss, adapting=adapting, gamma_dot=gdot)
        return (tau_u, 0.0, tau_r), x_dot, diag

    def step(self, st: UnderState, meas: Measurement, dt: float, adapt: bool = True):
        """τ for this sample and the state ``dt`` later with ``meas`` held (rectangle
        rule); γ̇ of the state becomes the rate used."""
        if not (dt >= 0.0 and math.isfinite(dt)):
            raise ValueError(f"dt must be finite and non-negative, got {dt!r}")
        tau, xd, d = self.evaluate(st, meas, adapt)
        if dt == 0.0:
            return tau, st, d
        x = st.as_tuple()
        nxt = [a + dt * b for a, b in zip(x, xd, strict=True)]
        nxt[1] = d.gamma_dot
        # the projection's boxes hold after the step too (a step may cross a bound)
        b = self.vc_hat_max_m_s
        nxt[2], nxt[3] = min(b, max(-b, nxt[2])), min(b, max(-b, nxt[3]))
        for j, (lo, hi) in enumerate(self.phi_hat_bounds):
            nxt[4 + j] = min(hi, max(lo, nxt[4 + j]))
        rm, j = self.gains.r_max_rad_s, 5 + len(st.phi_hat)
        nxt[j] = min(rm, max(-rm, nxt[j]))
        return tau, UnderState.from_sequence(nxt, len(st.phi_hat)), d

    def lyapunov(self, st: UnderState, meas: Measurement, phi_u_true) -> float:
        """V_in of (U9): ½ sᵀ W s + ½ Σ_j φ̃_j² / Γ_j over the adapted terms (Γ_j > 0)."""
        _, _, d = self.evaluate(st, meas, adapt=False)
        W = self._const[1]
        s_u, s_r = d.s
        v = 0.5 * (W[0] * s_u * s_u + W[1] * s_r * s_r)
        for ph, tr, G in zip(st.phi_hat, phi_u_true, self.gains.Gamma, strict=True):
            if G > 0.0:
                v += 0.5 * (tr - ph) ** 2 / G
        return v

    def kinematic_lyapunov(self, st: UnderState, meas: Measurement, vc_true) -> float:
        """V1 = ½‖ε‖² + ½ ṽ_cᵀ Σ⁻¹ ṽ_c (the axes with Σ > 0)."""
        p = self.path.evaluate(st.gamma)
        en, ee = meas.eta[0] - p.x, meas.eta[1] - p.y
        v = 0.5 * (en * en + ee * ee)
        for tr, h, S in zip(vc_true, st.vc_hat, self.gains.sigma, strict=True):
            if S > 0.0:
                v += 0.5 * (tr - h) ** 2 / S
        return v


def _project(value: float, rate: float, lo: float, hi: float) -> float:
    """The rate of a bounded estimate: stopped at a bound it would leave."""
    if (value >= hi and rate > 0.0) or (value <= lo and rate < 0.0):
        return 0.0
    return rate


def under_fields(unknown_names: Sequence[str]) -> tuple[StateField, ...]:
    return (StateField("gamma", "m"), StateField("gamma_dot", "m/s"),
            StateField("vc_hat_n", "m/s"), StateField("vc_hat_e", "m/s"),
            *(StateField(f"phi_hat_{n}", "SI (coefficient)") for n in unknown_names),
            StateField("psi_f", "rad"), StateField("r_f", "rad/s"), StateField("u_f", "m/s"))


@dataclass(frozen=True)
class UnderactuatedController(CurrentAndDamping, OfALaw):
    """:class:`UnderactuatedFollower` (``law``) as a :class:`controller.interface.Controller`.

    ``reference``: the configured adaptive law (only a ground station's VG_* gains read
    it; they do not act on this controller)."""

    law: UnderactuatedFollower
    initial: UnderState
    name: str = "under"
    reference: Any = None
    needs: Needs = Needs()
    has_derivative: bool = True

    @property
    def gains(self):
        return self.law.gains

    @cached_property
    def state_fields(self) -> tuple[StateField, ...]:
        return under_fields(self.law.model.unknown_names)

    def _n(self) -> int:
        return len(self.law.model.unknown_terms)

    def initial_state(self) -> UnderState:
        return self.initial

    def evaluate(self, state, meas, adapt=True) -> Evaluated:
        tau, xd, d = self.law.evaluate(state, meas, adapt)
        return Evaluated(tau, d, xd)

    def advance(self, state, meas, dt, adapt=True, aux=None):
        return self.law.step(state, meas, dt, adapt)[1]

    def step(self, state, meas, dt, adapt=True):
        return self.law.step(state, meas, dt, adapt)

    def derivative(self, x, meas):
        tau, xd, d = self.law.evaluate(UnderState.from_sequence(x, self._n()), meas)
        xd = list(xd)
        xd[1] = 0.0  # γ̇ is the rate of the last sampled step; constant in continuous time
        return Evaluation(tau, tuple(xd), d)

    def dissipation(self, diag) -> float | None:
        return diag.dissipation

    def flatten(self, state) -> tuple[float, ...]:
        return state.as_tuple()

    def unflatten(self, x):
        return UnderState.from_sequence(x, self._n())

    def diverged(self, state, max_abs: float = 1e6) -> str | None:
        return flat_diverged(self.flatten(state), max_abs)

    def reseat(self, state, north_m, east_m, fallback):
        """γ at the nearest path point, γ̇ = v_d(γ); other numbers kept if finite, else
        taken from ``fallback``."""
        lap = period(self.path)
        centre = state.gamma if abs(state.gamma) <= 1e9 else 0.0
        if lap is not None:
            lo, hi = centre - 0.5 * lap, centre + 0.5 * lap
        else:
            p = self.path.evaluate(centre)
            half = 2.0 * math.hypot(north_m - p.x, east_m - p.y) + 100.0
            lo, hi = centre - half, centre + half
        g = nearest_gamma(self.path, north_m, east_m, lo, hi)
        x = [v if math.isfinite(v) else f
             for v, f in zip(self.flatten(state), self.flatten(fallback), strict=True)]
        x[0], x[1] = g, self.speed.evaluate(g)[0]
        return self.unflatten(x)

    def at_path_point(self, state, gamma: float, gamma_dot: float):
        return state._replace(gamma=float(gamma), gamma_dot=float(gamma_dot))

    def lyapunov(self, x, meas, vc_true, phi_u_true) -> float | None:
        """V_in (U9) on the flat state ``x`` (the V4 column of a run of this law)."""
        return self.law.lyapunov(UnderState.from_sequence(x, self._n()), meas, phi_u_true)

    def with_law(self, **changes) -> UnderactuatedController:
        return replace(self, law=replace(self.law, **changes))
