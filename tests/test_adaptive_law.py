"""The compiled law (controller/adaptive_law.py) against the law as it was written before,
with loops over the damping terms (``loop_law`` below, the method verbatim): every output
of ``evaluate`` and ``step`` bit for bit the same, on every structure (known and estimated
terms in each row, none of either, Fossen's C, the current observer, held), with the
projections, the saturation and NaN/±0/∞ inputs exercised. A reordered sum, a dropped
zero term or a lost ``0.0 +`` fails it."""

import math
import pickle
import random
import struct
from dataclasses import replace

import pytest

from controller.adaptive import (
    AdaptivePathFollower,
    ControllerState,
    Diagnostics,
    Evaluation,
    Measurement,
    _observer_next,
)
from controller.adaptive_law import compile_factory, law_function, render
from controller.model import CoriolisModel, DampingTerm, regressor_table

_PI, _TWO_PI = math.pi, 2.0 * math.pi
_new = tuple.__new__


def loop_law(self, gamma, gamma_dot, vcn, vce, phi, xi, chi, obs, meas, adapt, diagnostics,
         dt, state):
    """AdaptivePathFollower._law before issue 24's second round (the loops over the
    damping terms), verbatim, with issue 23's pole schedule: the oracle of the compiled law."""
    (M0, M1, M2, M3, M4, M5, M6, M7, M8, Mi0, Mi1, Mi2, Mi3, Mi4, Mi5, Mi6, Mi7, Mi8,
     K1a, K1b, K1c, K2a, K2b, K2c, lam, lam_beta, Sig_n, Sig_e, tm0, tm1, tm2,
     known, unknown, fossen, gd_max, vc_max, obs_k) = self._k
    xi_a, xi_b, xi_c = xi
    chi_a, chi_b, chi_c = chi
    xn, ye, psi = meas.eta
    u, v, r = meas.nu_r

    p = self.path.evaluate(gamma)
    px, py, ppsi, x_g, y_g, psi_g, x_gg, y_gg, psi_gg = p
    vd, vdg = self.speed.evaluate(gamma)
    c, s = math.cos(psi), math.sin(psi)
    ns = -s  # the −s of Jᵀ's second row, negated once

    # Position/heading error in the inertial frame, heading wrapped to [−π, π) as
    # paths.wrap_angle does, written out (math page §3).
    e0, e1, e2 = xn - px, ye - py, (psi - ppsi + _PI) % _TWO_PI - _PI
    # z1 = Jᵀ (η − η_d)
    z1a, z1b, z1c = c * e0 + s * e1, ns * e0 + c * e1, e2
    # ζ = γ̇ − v_d(γ)
    zeta = gamma_dot - vd
    # w = Jᵀ (v̂_c − η_dᵞ v_d); α = −w − K1 z1
    w0, w1, w2 = vcn - x_g * vd, vce - y_g * vd, -psi_g * vd
    wa, wb, wc = c * w0 + s * w1, ns * w0 + c * w1, w2
    al_a, al_b, al_c = -wa - K1a * z1a, -wb - K1b * z1b, -wc - K1c * z1c
    # z2 = ν_r − α
    z2a, z2b, z2c = u - al_a, v - al_b, r - al_c
    # compensated errors z̄1 = z1 − ξ, z̄2 = z2 − χ (= z1, z2 unless τ saturated)
    z1ba, z1bb, z1bc = z1a - xi_a, z1b - xi_b, z1c - xi_c
    zba, zbb, zbc = z2a - chi_a, z2b - chi_b, z2c - chi_c
    Mzb0 = M0 * zba + M1 * zbb + M2 * zbc
    Mzb1 = M3 * zba + M4 * zbb + M5 * zbc
    Mzb2 = M6 * zba + M7 * zbb + M8 * zbc
    # ρ = J (z̄1 + K1 M z̄2)
    qa, qb = z1ba + K1a * Mzb0, z1bb + K1b * Mzb1
    rho0, rho1 = c * qa - s * qb, s * qa + c * qb
    # (24a) dv̂_c/dt = Σ ρ, third entry zero (irrotational current), projected onto
    # the box |v̂_c,i| ≤ vc_hat_max (see the class docstring); with the current
    # observer instead dv̂_c/dt = b̂ + L2 e, e = η − η̂ (docs/varying-currents.md)
    if obs_k is not None:
        # the gains at the scheduled pole p̂ (constant p without a schedule)
        held, p_ss, inv_kappa = obs_k
        pole = obs[4]
        if held:
            L1 = L2 = L3 = 0.0
        else:
            L1, L2, L3 = 3.0 * pole, 3.0 * pole * pole, pole * pole * pole
        eo_n, eo_e = xn - obs[0], ye - obs[1]
    if adapt:
        if obs_k is None:
            dvcn, dvce = Sig_n * rho0, Sig_e * rho1
        else:
            dvcn, dvce = obs[2] + L2 * eo_n, obs[3] + L2 * eo_e
        if (vcn >= vc_max and dvcn > 0.0) or (vcn <= -vc_max and dvcn < 0.0):
            dvcn = 0.0
        if (vce >= vc_max and dvce > 0.0) or (vce <= -vc_max and dvce < 0.0):
            dvce = 0.0
    else:
        dvcn = dvce = 0.0
    # σ (12) with (24a) substituted:
    #   σ = −K1 (ν_r − r S z1 + Jᵀ v̂_c) + r S Jᵀ (v̂_c − η_dᵞ v_d) − Jᵀ dv̂_c/dt
    jvc_a, jvc_b = c * vcn + s * vce, ns * vcn + c * vce
    jdv_a, jdv_b = c * dvcn + s * dvce, ns * dvcn + c * dvce
    sig_a = -K1a * (u + r * z1b + jvc_a) - r * wb - jdv_a
    sig_b = -K1b * (v - r * z1a + jvc_b) + r * wa - jdv_b
    sig_c = -K1c * r
    # αᵞ (13) = K1 Jᵀ η_dᵞ + Jᵀ (η_dᵞᵞ v_d + η_dᵞ v_dᵞ)
    ja, jb = c * x_g + s * y_g, ns * x_g + c * y_g
    h0 = x_gg * vd + x_g * vdg
    h1 = y_gg * vd + y_g * vdg
    h2 = psi_gg * vd + psi_g * vdg
    ag_a = K1a * ja + c * h0 + s * h1
    ag_b = K1b * jb - s * h0 + c * h1
    ag_c = K1c * psi_g + h2
    # Control law (15): τ = −z1 − K2 z2 + C ν_r − Φ_k φ_k − Φ_u φ̂ + M (σ + αᵞ v_d)
    # C ν_r with p = M ν_r: (−p_v r, p_u r, p_v u − p_u v), third row 0 for "paper" —
    # VesselModel.coriolis_force written out here to save two calls per evaluation;
    # tests/test_adaptive.py checks τ against the matrix form for both models
    pu = M0 * u + M1 * v + M2 * r
    pv = M3 * u + M4 * v + M5 * r
    Cn2 = pv * u - pu * v if fossen else 0.0
    tab = regressor_table(u, v, r)
    D = [0.0, 0.0, 0.0]           # Φ_k φ_k + Φ_u φ̂
    for row, i, coef in known:
        D[row] += coef * tab[i]
    # Φ_u φ̂ and, in the same pass, (24b): dφ̂/dt = Γ π, π = Φ_uᵀ z̄2 (column j has
    # one entry, in row rows[j]), projected onto [low_j, high_j]
    zb = (zba, zbb, zbc)
    phi_rates = []
    # with the observer's pole schedule Γ rises as the pole decays: Γ p_ss / p̂
    # (non-decreasing, so ½ φ̃ᵀ Γ(t)⁻¹ φ̃ never grows by itself; docs/varying-currents.md)
    g_scale = p_ss / pole if obs_k is not None and pole > p_ss else 1.0
    for (i, row, gain, lo, hi), ph in zip(unknown, phi, strict=True):
        reg = tab[i]
        D[row] += reg * ph
        rate = (gain if g_scale == 1.0 else gain * g_scale) * reg * zb[row] if adapt \
            else 0.0
        if (ph >= hi and rate > 0.0) or (ph <= lo and rate < 0.0):
            rate = 0.0
        phi_rates.append(rate)
    m0, m1, m2 = sig_a + ag_a * vd, sig_b + ag_b * vd, sig_c + ag_c * vd
    t0 = -z1a - K2a * z2a - pv * r - D[0] + M0 * m0 + M1 * m1 + M2 * m2
    t1 = -z1b - K2b * z2b + pu * r - D[1] + M3 * m0 + M4 * m1 + M5 * m2
    t2 = -z1c - K2c * z2c + Cn2 - D[2] + M6 * m0 + M7 * m1 + M8 * m2
    # Anti-windup filter: ξ̇ = −r S ξ − K1 ξ + χ,  M χ̇ = −K2 χ − ξ + Δτ, Δτ = sat(τ) − τ,
    # sat(τ) = max(−τ_max, min(τ_max, τ)) written out (the same comparisons, NaN too)
    y = t0 if t0 < tm0 else tm0
    d0 = (y if y > -tm0 else -tm0) - t0
    y = t1 if t1 < tm1 else tm1
    d1 = (y if y > -tm1 else -tm1) - t1
    y = t2 if t2 < tm2 else tm2
    d2 = (y if y > -tm2 else -tm2) - t2
    f0 = d0 - K2a * chi_a - xi_a
    f1 = d1 - K2b * chi_b - xi_b
    f2 = d2 - K2c * chi_c - xi_c
    # μ = −(η_dᵞ)ᵀ J z̄1 − (αᵞ)ᵀ M z̄2, with J z̄1 = (η − η_d, wrapped) − J ξ
    jx0, jx1 = c * xi_a - s * xi_b, s * xi_a + c * xi_b
    mu = (-(x_g * (e0 - jx0) + y_g * (e1 - jx1) + psi_g * (e2 - xi_c))
          - (ag_a * Mzb0 + ag_b * Mzb1 + ag_c * Mzb2))
    # (21): γ̈ = −λ ζ − λ β μ + v_dᵞ γ̇
    gamma_ddot = -lam * zeta - lam_beta * mu + vdg * gamma_dot
    # projection of γ̇ onto [−γ̇_max, γ̇_max] (see the class docstring)
    if (gamma_dot >= gd_max and gamma_ddot > 0.0) or (gamma_dot <= -gd_max
                                                      and gamma_ddot < 0.0):
        gamma_ddot = 0.0
    # the anti-windup filter's rates: ξ̇ and χ̇ = M⁻¹ (−K2 χ − ξ + Δτ)
    rxa, rxb = r * xi_b - K1a * xi_a + chi_a, -r * xi_a - K1b * xi_b + chi_b
    rxc = -K1c * xi_c + chi_c
    rca = Mi0 * f0 + Mi1 * f1 + Mi2 * f2
    rcb = Mi3 * f0 + Mi4 * f1 + Mi5 * f2
    rcc = Mi6 * f0 + Mi7 * f1 + Mi8 * f2
    if obs_k is not None:
        # η̂̇ = J ν_r + v̂_c + L1 e (8a with the estimate), b̂̇ = L3 e (held unadapted),
        # the pole's schedule ṗ = −p̂²/κ down to p_ss (held unadapted or held)
        obs_rates = (c * u - s * v + vcn + L1 * eo_n, s * u + c * v + vce + L1 * eo_e,
                     L3 * eo_n if adapt else 0.0, L3 * eo_e if adapt else 0.0,
                     -pole * pole * inv_kappa if adapt and not held and pole > p_ss
                     else 0.0)
    else:
        obs_rates = ()
    tau = (t0, t1, t2)
    if dt is None:  # evaluate: the rates in the layout of ControllerState.as_tuple
        rates = [gamma_dot, gamma_ddot, dvcn, dvce, *phi_rates, rxa, rxb, rxc, rca, rcb,
                 rcc, *obs_rates]
        if not diagnostics:
            return _new(Evaluation, (tau, rates, None))
    if diagnostics:
        # Diagnostics and Evaluation built as the tuples they are (every field, in order)
        diag = _new(Diagnostics, (
            (z1a, z1b, z1c), (z2a, z2b, z2c), zeta, mu, (al_a, al_b, al_c),
            (sig_a, sig_b, sig_c), (ag_a, ag_b, ag_c), math.hypot(e0, e1), e2, p, vd,
            d0 != 0.0 or d1 != 0.0 or d2 != 0.0, (z1ba, z1bb, z1bc), zb))
    else:
        diag = None
    if dt is None:
        return _new(Evaluation, (tau, tuple(rates), diag))
    if dt == 0.0:
        return tau, state, diag
    # step: the rectangle rule x + dt ẋ on every state, then γ̇, v̂_c and φ̂ clamped
    # into their boxes, exactly as _advance does on the flat state
    y = gamma_dot + dt * gamma_ddot
    if not -gd_max <= y <= gd_max:
        y = min(gd_max, max(-gd_max, y))
    vn = vcn + dt * dvcn
    if not -vc_max <= vn <= vc_max:
        vn = min(vc_max, max(-vc_max, vn))
    ve = vce + dt * dvce
    if not -vc_max <= ve <= vc_max:
        ve = min(vc_max, max(-vc_max, ve))
    phi_next = []
    for (_, _, _, lo, hi), ph, rate in zip(unknown, phi, phi_rates, strict=True):
        q = ph + dt * rate
        if not lo <= q <= hi:
            q = min(hi, max(lo, q))
        phi_next.append(q)
    return tau, _new(ControllerState, (
        gamma + dt * gamma_dot, y, (vn, ve), tuple(phi_next),
        (xi_a + dt * rxa, xi_b + dt * rxb, xi_c + dt * rxc),
        (chi_a + dt * rca, chi_b + dt * rcb, chi_c + dt * rcc),
        _observer_next(obs, obs_rates, dt, obs_k))), diag


def _bits(x, out):
    """Every number of a nested output as its 8 bytes (so -0.0 != 0.0), NaN as one token:
    a NaN's sign and payload are not defined by IEEE 754 when both operands are NaN (the
    C compiler may swap a commutative product's operands, and CPython's specialised and
    generic float paths then differ: −p̂·p̂ with p̂ = NaN gave ±NaN by test order)."""
    if isinstance(x, float):
        out.append(b"nan" if x != x else struct.pack("<d", x))
    elif isinstance(x, (bool, int)) or x is None:
        out.append(repr(x).encode())
    elif isinstance(x, (tuple, list)):
        out.append(f"{type(x).__name__}{len(x)}".encode())
        for v in x:
            _bits(v, out)
    else:
        raise TypeError(type(x))
    return out


def _laws(paper):
    law = paper.controller
    m = law.model
    full_M = ((421.8, 0.0, 0.0), (0.0, 1008.1, 40.0), (0.0, 40.0, 690.5))
    fossen = replace(m, coriolis=CoriolisModel.FOSSEN, mass_matrix=full_M)
    terms = m.damping
    all_known = replace(m, damping=tuple(replace(t, known=True) for t in terms))
    one_unknown = replace(m, damping=(DampingTerm("N_|r|r", -1764.2, False),))
    mixed = replace(m, damping=(DampingTerm("Y_r", 3.0, True), DampingTerm("N_v", 2.0, False),
                                DampingTerm("X_v", -1.0, True), DampingTerm("X_|u|u", -0.5, False),
                                DampingTerm("X_u", -0.5, False), DampingTerm("Y_v*v", 0.7, True)),
                    tau_max=(50.0, 40.0, 5.0))
    g = law.gains

    def gains(n):
        return replace(g, Gamma=tuple(g.Gamma[0] * (j + 1) for j in range(n)))

    out = {
        "paper": law,
        "paper_saturating": replace(law, model=replace(m, tau_max=(20.0, 20.0, 1.0)),
                                    vc_hat_max_m_s=0.3, gamma_dot_max=0.6),
        "fossen_observer": AdaptivePathFollower(fossen, law.path, law.speed, law.gains,
                                                current_observer_rad_s=0.2),
        "scheduled_observer": AdaptivePathFollower(m, law.path, law.speed, law.gains,
                                                   current_observer_rad_s=0.2,
                                                   observer_start_rad_s=2.0,
                                                   observer_decay=9.0),
        "all_known": AdaptivePathFollower(all_known, law.path, law.speed, gains(0)),
        "one_unknown": AdaptivePathFollower(one_unknown, law.path, law.speed, gains(1),
                                            vc_hat_max_m_s=1.5),
        "mixed_rows": AdaptivePathFollower(mixed, law.path, law.speed, gains(3),
                                           phi_hat_bounds=((-1.0, 1.0), (-2.0, 0.0), (0.0, 3.0))),
    }
    out["observer_held"] = out["fossen_observer"].without_adaptation()
    out["unadapted"] = law.without_adaptation()
    return out


SPECIAL = (0.0, -0.0, math.inf, -math.inf, math.nan, 1e300)


def _draw(rng, law, special):
    n_u = len(law.model.unknown_terms)

    def f(a):
        if special and rng.random() < 0.08:
            return rng.choice(SPECIAL)
        return rng.uniform(-a, a)

    lo_hi = law.phi_hat_bounds
    # φ̂ often on a bound of its box, so the projection is taken both ways
    phi = tuple(rng.choice([lo, hi]) if rng.random() < 0.3 and math.isfinite(lo + hi)
                else f(3.0) for lo, hi in lo_hi) if n_u else ()
    # the pole at its end (p), above it (scheduled) or a special number
    p = law.current_observer_rad_s
    pole = rng.choice([p, p + abs(f(2.0)), p * (1.0 + 1e-12)])
    obs = (f(60.0), f(60.0), f(0.1), f(0.1), pole if not special or rng.random() > 0.08
           else rng.choice(SPECIAL)) if law.has_observer else ()
    vmax = law.vc_hat_max_m_s if math.isfinite(law.vc_hat_max_m_s) else 2.0
    st = ControllerState(f(200.0), rng.choice([law.gamma_dot_max, f(1.5)])
                         if math.isfinite(law.gamma_dot_max) else f(1.5),
                         (rng.choice([vmax, -vmax, f(2.0)]), f(2.0)), phi,
                         (f(2.0), f(2.0), f(0.1)), (f(0.5), f(0.5), f(0.05)), obs)
    meas = Measurement((f(60.0), f(60.0), f(10.0)), (f(2.0), f(2.0), f(0.5)))
    return st, meas


def _outcome(f, *args):
    """f's result as bytes, or the exception it raised (both forms must raise alike)."""
    try:
        return _bits(f(*args), [])
    except (ValueError, ZeroDivisionError, OverflowError) as e:
        return (type(e), str(e))


def _reference(law, x, st, meas, adapt, diagnostics, dt):
    k = 4 + len(law.model.unknown_terms)
    if dt is None:
        return loop_law(law, x[0], x[1], x[2], x[3], x[4:k], x[k:k + 3], x[k + 3:k + 6],
                        x[k + 6:], meas, adapt, diagnostics, None, None)
    if not (dt >= 0.0 and math.isfinite(dt)):
        raise ValueError(f"dt must be finite and non-negative, got {dt!r}")
    g, gd, vc, phi, xi, chi, obs = st
    return loop_law(law, g, gd, vc[0], vc[1], phi, xi, chi, obs, meas, adapt, True, dt, st)


@pytest.mark.parametrize("special", [False, True])
def test_compiled_law_is_bit_identical_to_the_loops(paper, special):
    rng = random.Random(24 + special)
    for name, law in _laws(paper).items():
        for n in range(400):
            st, meas = _draw(rng, law, special)
            x = law.seat_observer(st, meas).as_tuple()
            adapt = n % 5 != 0
            for diagnostics in (True, False):
                got = _outcome(law._law, *_args(law, x, meas, adapt, diagnostics))
                ref = _outcome(_reference, law, x, st, meas, adapt, diagnostics, None)
                assert got == ref, (name, n, "evaluate", diagnostics)
            for dt in (0.05, 0.0, 1e-3, -1.0, math.nan):
                got = _outcome(law.step, st, meas, dt, adapt)
                ref = _outcome(_reference, law, x, law.seat_observer(st, meas), meas, adapt,
                               True, dt)
                assert got == ref, (name, n, "step", dt)


def _args(law, x, meas, adapt, diagnostics):
    k = 4 + len(law.model.unknown_terms)
    return (x[0], x[1], x[2], x[3], x[4:k], x[k:k + 3], x[k + 3:k + 6], x[k + 6:], meas,
            adapt, diagnostics)


def test_the_oracle_can_fail(paper):
    """One reassociated sum in the generated source (Φ φ moved ahead of C ν_r in the
    surge row of τ) is seen by the comparison above on ordinary inputs."""
    law = paper.controller
    src = render(((0, 0), (1, 5)), ((1, 0), (4, 1), (3, 1), (6, 2)), False, False)
    assert src.count("- pv * r - D0 + M0 * m0") == 2  # evaluate's and step's
    bad, _ = law_function(law._k, law.path.evaluate, law.speed.evaluate, law.seat_observer,
                          Evaluation, Diagnostics, ControllerState, _new, make=compile_factory(
                              src.replace("- pv * r - D0 + M0 * m0", "- D0 - pv * r + M0 * m0")))
    rng = random.Random(7)
    differ = 0
    for _ in range(200):
        st, meas = _draw(rng, law, False)
        x = st.as_tuple()
        ref = _outcome(_reference, law, x, st, meas, True, True, None)
        differ += _outcome(bad, *_args(law, x, meas, True, True)) != ref
        assert _outcome(law._law, *_args(law, x, meas, True, True)) == ref
    assert differ > 20


def test_the_generated_source_compiles_for_every_structure_and_pickles(paper):
    for law in _laws(paper).values():
        back = pickle.loads(pickle.dumps(law))
        assert back == law
        st = law.initial_state((0.1, -0.1), law.model.phi_u)
        meas = Measurement((30.0, 1.0, 0.5), (0.4, 0.0, 0.01))
        assert _bits(back.step(st, meas, 0.05), []) == _bits(law.step(st, meas, 0.05), [])


def test_regressor_source_is_regressor_table():
    """model.REGRESSOR_SOURCE (what the compiled law computes) against regressor_table,
    bit for bit, signed zeros, infinities and NaN included."""
    from controller.model import REGRESSOR_SOURCE, REGRESSORS

    assert len(REGRESSOR_SOURCE) == len(REGRESSORS)
    fns = [eval(f"lambda u, v, r: {e}") for e in REGRESSOR_SOURCE]  # noqa: S307  constants
    rng = random.Random(3)
    for _ in range(3000):
        u, v, r = (rng.choice(SPECIAL) if rng.random() < 0.2 else rng.uniform(-3, 3)
                   for _ in range(3))
        assert _bits(tuple(f(u, v, r) for f in fns), []) == _bits(regressor_table(u, v, r), [])


def loop_advance(self, state, x0, meas, dt, state_dot):
    """AdaptivePathFollower._advance before issue 24's second round, on the flat state
    (the rates given), verbatim (with issue 23's pole clamp): the oracle of the advance
    from the state's parts."""
    if not (dt >= 0.0 and math.isfinite(dt)):
        raise ValueError(f"dt must be finite and non-negative, got {dt!r}")
    if dt == 0.0:
        return state
    xn = [a + dt * b for a, b in zip(x0, state_dot, strict=True)]
    k = self._k
    g, b = k.gamma_dot_max, k.vc_max
    y = xn[1]
    if not -g <= y <= g:
        xn[1] = min(g, max(-g, y))
    y = xn[2]
    if not -b <= y <= b:
        xn[2] = min(b, max(-b, y))
    y = xn[3]
    if not -b <= y <= b:
        xn[3] = min(b, max(-b, y))
    j = 4
    for _, _, _, lo, hi in k.unknown:
        y = xn[j]
        if not lo <= y <= hi:
            xn[j] = min(hi, max(lo, y))
        j += 1
    if k.obs is not None and xn[-1] < k.obs[1]:  # issue 23: the scheduled pole stops at p
        xn[-1] = k.obs[1]
    return _new(ControllerState, (
        xn[0], xn[1], (xn[2], xn[3]), tuple(xn[4:j]), (xn[j], xn[j + 1], xn[j + 2]),
        (xn[j + 3], xn[j + 4], xn[j + 5]), tuple(xn[j + 6:])))


@pytest.mark.parametrize("special", [False, True])
def test_advance_and_evaluate_state_are_bit_identical_to_the_flat_forms(paper, special):
    """advance from the state's parts (and with the rates left to it) against the flat
    form; evaluate_state against evaluate on as_tuple(); the registry's evaluate too."""
    from controller.registry import AdaptiveController

    rng = random.Random(240 + special)
    for name, law in _laws(paper).items():
        ctrl = AdaptiveController(law, law.initial_state((0.0, 0.0), law.model.phi_u))
        for n in range(300):
            st, meas = _draw(rng, law, special)
            st = law.seat_observer(st, meas)
            x = st.as_tuple()
            adapt = n % 4 != 0
            ref = _outcome(law.evaluate, x, meas, adapt)
            assert _outcome(law.evaluate_state, st, meas, adapt) == ref, (name, n)
            got = _outcome(lambda c, s_, m, a: tuple(c.evaluate(s_, m, a)), ctrl, st, meas,
                           adapt)
            want = _outcome(lambda f, x_, m, a: (lambda e: (e.tau, e.diagnostics, e.state_dot))(
                f.evaluate(x_, m, a)), law, x, meas, adapt)
            assert got == want, (name, n)
            try:
                rates = law.evaluate(x, meas, adapt, diagnostics=False).state_dot
            except ValueError:
                continue
            for dt in (0.05, 0.0, 1e-3, -1.0):
                want = _outcome(loop_advance, law, st, x, meas, dt, rates)
                assert _outcome(law.advance, st, meas, dt, adapt, rates) == want, (name, n, dt)
                assert _outcome(law.advance, st, meas, dt, adapt) == want, (name, n, dt)
