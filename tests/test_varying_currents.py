"""Currents that change (issue 23, docs/varying-currents.md): the law as published one key
away, the kinematic current observer (v̂_c and its rate) and what its proof says along the
continuous closed loop, and its state through the registry and the checkpoint."""

import math
from dataclasses import replace

import numpy as np
import pytest
from conftest import ROOT

from controller.adaptive import ControllerState, Measurement
from controller.registry import build
from sim.config import ConfigError, loads
from sim.runner import Mode, closed_loop_rhs, measurement_of, run

PAPER_TEXT = (ROOT / "configs" / "paper.toml").read_text()
TERMS = ("X_|u|u", "Y_|r|v", "Y_|v|v", "N_|r|r")
#: the five overrides that switched the projections off before [controller] form existed
FIVE = (*(f'controller.phi_hat_bounds."{n}"=[-1e300, 1e300]' for n in TERMS),
        "controller.gamma_dot_max_m_s=1e300")
OBSERVER = ("controller.current_observer_rad_s=0.15",)
RAMP = ("current.type=drift", "current.speed_rate_m_s_per_min=1.2")  # 0.02 m/s², fixed direction


def test_the_published_form_is_the_five_overrides_bit_for_bit():
    """form = "published" runs the paper's law with no projection: every row equals the
    run with the five overrides; the default (projected) run differs, as the sign bound
    on X_|u|u acts from about 53 s."""
    T = 60.0
    pub = run(loads(PAPER_TEXT, overrides=["controller.form=published"]).scenario,
              duration_s=T).rows
    five = run(loads(PAPER_TEXT, overrides=list(FIVE)).scenario, duration_s=T).rows
    default = run(loads(PAPER_TEXT).scenario, duration_s=T).rows
    assert pub == five
    assert max(r["phi_hat_X_|u|u"] for r in pub) > 0.0  # unprojected: crosses the sign
    assert max(r["phi_hat_X_|u|u"] for r in default) <= 0.0
    assert max(abs(a["x"] - b["x"]) for a, b in zip(pub, default, strict=True)) > 1e-4


def test_the_published_form_refuses_projection_bounds():
    for bad, key in ((['controller.phi_hat_bounds."N_|r|r"=[-2000.0, 0.0]'], "phi_hat_bounds"),
                     (["controller.gamma_dot_max_m_s=2.0"], "gamma_dot_max_m_s"),
                     (["controller.vc_hat_max_m_s=3.0"], "vc_hat_max_m_s")):
        with pytest.raises(ConfigError, match=rf"controller\.{key}: is a projection bound"):
            loads(PAPER_TEXT, overrides=["controller.form=published", *bad])
    with pytest.raises(ConfigError, match=r"controller\.form: must be one of"):
        loads(PAPER_TEXT, overrides=["controller.form=paper"])
    with pytest.raises(ConfigError, match=r"controller\.current_observer_rad_s: must not"):
        loads(PAPER_TEXT, overrides=["controller.current_observer_rad_s=-0.1"])


def _error_matrix(p):
    """The observer's error dynamics per axis, (e, ṽ, b̃)' = A (e, ṽ, b̃) for a current of
    constant rate: ė = ṽ − L1 e, ṽ̇ = b̃ − L2 e, b̃̇ = −L3 e; A's polynomial is (s + p)³."""
    L1, L2, L3 = 3 * p, 3 * p * p, p ** 3
    return np.array([[-L1, 1.0, 0.0], [-L2, 0.0, 1.0], [-L3, 0.0, 0.0]])


def test_the_current_observer_s_error_is_the_linear_one_whatever_the_controller_does():
    """Along the continuous closed loop in a ramp current, v̂_c(t) − v_c(t) is exactly
    the solution of the observer's linear error system from (e, ṽ, b̃)(0) = (0,
    v_c(0) − v̂_c(0), v̇_c): the controller does not enter it (the separation the proof
    rests on), and it vanishes for a current of constant rate."""
    from scipy.linalg import expm

    # published: no projection switching on and off (the integrator's steps stay long)
    sc = loads(PAPER_TEXT, overrides=[*RAMP, "controller.current_observer_rad_s=0.2",
                                      "controller.form=published"]).scenario
    res = run(sc, mode=Mode.CONTINUOUS, duration_s=45.0, sample_period_s=15.0, rtol=1e-9,
              atol=1e-9)
    A = _error_matrix(0.2)
    b = 0.02 / math.sqrt(2.0) * np.array([1.0, -1.0])  # v̇_c along v_c(0) = (1, −1)
    v0 = np.array(sc.current_ned) - np.array(sc.initial_controller_state.vc_hat)
    worst = 0.0
    for r in res.rows:
        err = [(expm(A * r["t"]) @ np.array([0.0, v0[i], b[i]]))[1] for i in range(2)]
        vc = sc.plant.current_at(r["t"])
        got = (vc[0] - r["vc_hat_n"], vc[1] - r["vc_hat_e"])
        worst = max(worst, abs(got[0] - err[0]), abs(got[1] - err[1]))
    assert worst < 1e-6
    last = res.rows[-1]
    vc = sc.plant.current_at(last["t"])
    assert math.hypot(vc[0] - last["vc_hat_n"], vc[1] - last["vc_hat_e"]) < 0.01 * math.hypot(*v0)


def _balance_along_the_loop(overrides, T, n, more=lambda sc, law, t, xc: ()):
    """The continuous closed loop in a ramp current with no projection and no saturation,
    integrated with ∫W (the dissipation of (25)), ∫ρᵀṽ_c (ρ = J (z1 + K1 M z2)) and the
    integrals of ``more`` alongside; returns (times, V(t_i) − V(0), V(0), the integrals
    at t_i as rows)."""
    from scipy.integrate import solve_ivp

    sc = loads(PAPER_TEXT, overrides=[*RAMP, *overrides, "controller.form=published",
                                      "vessel.tau_max_surge_N=1e6", "vessel.tau_max_sway_N=1e6",
                                      "vessel.tau_max_yaw_N_m=1e6"]).scenario
    ctrl = build("adaptive", sc)
    law = ctrl.law
    rhs = closed_loop_rhs(sc, ctrl)
    n_c = len(ctrl.state_fields)
    M, K1 = law.model.mass_matrix, law.gains.K1
    k = 1 + len(more(sc, law, 0.0, ctrl.flatten(ctrl.initial_state())))

    def full(t, y):
        xp, xc = y[:6], y[6:6 + n_c]
        d = law.evaluate(xc, measurement_of(xp)).diagnostics
        c, s = math.cos(xp[2]), math.sin(xp[2])
        z1, z2 = d.z1, d.z2
        Mz2 = [sum(M[i][j] * z2[j] for j in range(3)) for i in range(3)]
        qa, qb = z1[0] + K1[0] * Mz2[0], z1[1] + K1[1] * Mz2[1]
        vc = sc.plant.current_at(t)
        cross = (c * qa - s * qb) * (vc[0] - xc[2]) + (s * qa + c * qb) * (vc[1] - xc[3])
        return [*rhs(t, y[:-k]), cross, *more(sc, law, t, xc)]

    y0 = [*sc.initial_plant_state, *ctrl.flatten(ctrl.initial_state()), 0.0, *[0.0] * k]
    ts = np.linspace(0.0, T, n)
    sol = solve_ivp(full, (0.0, T), y0, method="DOP853", t_eval=ts, rtol=1e-10, atol=1e-10)
    assert sol.success

    def V(i):
        y = sol.y[:, i]
        return law.lyapunov_V4(y[6:6 + n_c], measurement_of(y[:6]),
                               sc.plant.current_at(sol.t[i]), sc.phi_u_true)

    V0 = V(0)
    return ts, [V(i) - V0 for i in range(n)], V0, sol.y[6 + n_c:].T


def test_the_lyapunov_balance_of_the_observer_law_holds_along_the_continuous_loop():
    """With the observer, V = V3 + ½ φ̃ᵀ Γ⁻¹ φ̃ obeys V̇ = −W + ρᵀ ṽ_c exactly (W the
    dissipation of (25), ρ = J (z1 + K1 M z2)), in a ramp current, no projection and no
    saturation: V(t) − V(0) = −∫W + ∫ρᵀṽ, integrated along with the loop; and once ṽ_c
    has decayed V decreases."""
    ts, dV, V0, ints = _balance_along_the_loop(OBSERVER, 60.0, 13)
    for i in range(len(ts)):
        diss, xterm = ints[i]
        assert dV[i] == pytest.approx(-diss + xterm, abs=1e-6 * V0)
    assert abs(ints[-1][1] - ints[-4][1]) < 1e-3 * ints[-1][0]  # ṽ gone: no input
    assert dV[-1] < dV[-4]


def test_the_observer_state_goes_through_the_registry_fields_and_a_checkpoint(tmp_path):
    from bridge.daemon import checkpoint

    plain = build("adaptive", loads(PAPER_TEXT).scenario)
    sc = loads(PAPER_TEXT, overrides=list(OBSERVER)).scenario
    ctrl = build("adaptive", sc)
    names = [f.name for f in ctrl.state_fields]
    assert names == [f.name for f in plain.state_fields] + [
        "eta_hat_n", "eta_hat_e", "vc_rate_hat_n", "vc_rate_hat_e", "observer_pole"]
    x0 = ctrl.initial_state()
    # η̂ at the vessel's initial position, the pole at p (no schedule)
    assert x0.obs == (30.0, 0.0, 0.0, 0.0, sc.controller.current_observer_rad_s)
    _, x1, _ = ctrl.step(x0, measurement_of(sc.initial_plant_state), 0.05)
    x1 = x1._replace(obs=(x1.obs[0], x1.obs[1], 1e-4, -2e-4, x1.obs[4]))
    assert ctrl.unflatten(ctrl.flatten(x1)) == x1
    path = str(tmp_path / "ck.json")
    checkpoint.save(path, x1, sc.model.unknown_names, 1, controller=ctrl)
    back, _ = checkpoint.load(path, sc.model.unknown_names, ctrl)
    assert back.obs == x1.obs and back.vc_hat == x1.vc_hat
    # a checkpoint of the law without the observer is refused by one with it, in one line
    checkpoint.save(path, plain.initial_state(), sc.model.unknown_names, 1, controller=plain)
    with pytest.raises(checkpoint.CheckpointError, match="no current-observer state"):
        checkpoint.load(path, sc.model.unknown_names, ctrl)


def test_the_observer_is_re_seated_far_from_the_vessel_and_by_a_recovery():
    """At a first sample far from η̂ (a vessel not where the initial state says) η̂ jumps
    to the measured position and v̂_c is not kicked; a reseat puts η̂ at the vessel and
    keeps the rate estimate."""
    sc = loads(PAPER_TEXT, overrides=list(OBSERVER)).scenario
    law = sc.controller
    x0 = sc.initial_controller_state
    meas = Measurement((130.0, -40.0, 1.0), (0.2, 0.0, 0.0))
    _, x1, _ = law.step(x0, meas, 0.05)
    assert math.dist(x1.obs[:2], (130.0, -40.0)) < 0.05
    assert math.dist(x1.vc_hat, x0.vc_hat) < 1e-3
    kept = replace(law, observer_reset_m=1e6)  # no re-seat: the innovation kicks v̂_c
    _, x2, _ = kept.step(x0, meas, 0.05)
    assert math.dist(x2.vc_hat, x0.vc_hat) > 0.1
    from controller.recovery import reseat
    st = x1._replace(obs=(0.0, 0.0, 3e-4, 1e-4, 0.15))
    back = reseat(law, st, 12.0, 5.0, x0)
    assert back.obs == (12.0, 5.0, 3e-4, 1e-4, 0.15)
    assert isinstance(back, ControllerState)


def test_a_re_seat_of_the_observer_starts_its_pole_schedule_again():
    """η̂ re-seated (its model broken: a jump, a current that changed faster than it
    follows) sets p̂ back to the schedule's start, so the new current is learnt fast
    again; without a schedule p̂ stays the constant pole."""
    sc = loads(PAPER_TEXT, overrides=list(SCHEDULE)).scenario
    law = sc.controller
    late = sc.initial_controller_state._replace(obs=(30.0, 0.0, 0.0, 0.0, 0.05))
    near = Measurement((31.0, 0.0, 1.0), (0.2, 0.0, 0.0))
    far = Measurement((130.0, -40.0, 1.0), (0.2, 0.0, 0.0))
    assert law.seat_observer(late, near).obs[4] == 0.05
    assert law.seat_observer(late, far).obs == (130.0, -40.0, 0.0, 0.0, 1.0)
    plain = loads(PAPER_TEXT, overrides=list(OBSERVER)).scenario
    x = plain.initial_controller_state
    assert plain.controller.seat_observer(x, far).obs[4] == 0.15


def test_the_shipped_varying_current_configs_run_the_observer_and_paper_does_not():
    from sim.config import load

    assert not load(ROOT / "configs" / "paper.toml").scenario.controller.has_observer
    for name in ("paper-drift", "paper-tidal", "paper-step"):
        sc = load(ROOT / "configs" / f"{name}.toml").scenario
        assert sc.controller.has_observer, name
    step = load(ROOT / "configs" / "paper-step.toml").scenario.current_model
    before, after = step.at(299.9), step.at(300.0)
    assert math.dist(before, after) == pytest.approx(0.5)


# ---- the observer's pole schedule (issue 23, third round) --------------------------------
SCHEDULE = ("controller.current_observer_rad_s=0.05", "controller.current_observer_start_rad_s=1.0",
            "controller.current_observer_decay=8.0")


def test_the_pole_schedule_s_error_is_the_scaled_linear_one():
    """With ṗ = −p̂²/κ the observer's error in the scaled coordinates (e, ṽ/p̂, b̃/p̂²) is
    x(s) = expm((A0 + diag(0, 1, 2)/κ) s) x(0) in the time s = κ ln(1 + p0 t/κ), whatever
    the controller does (docs/varying-currents.md, § The pole schedule): checked along the
    continuous closed loop in a ramp current, with p̂(t) = p0 / (1 + p0 t/κ)."""
    from scipy.linalg import expm

    sc = loads(PAPER_TEXT, overrides=[*RAMP, *SCHEDULE, "controller.form=published"]).scenario
    p0, kappa = 1.0, 8.0
    res = run(sc, mode=Mode.CONTINUOUS, duration_s=45.0, sample_period_s=15.0, rtol=1e-10,
              atol=1e-10)
    A = np.array([[-3.0, 1.0, 0.0], [-3.0, 1.0 / kappa, 1.0], [-1.0, 0.0, 2.0 / kappa]])
    b = 0.02 / math.sqrt(2.0) * np.array([1.0, -1.0])
    v0 = np.array(sc.current_ned) - np.array(sc.initial_controller_state.vc_hat)
    worst = 0.0
    for r in res.rows:
        t = r["t"]
        pole = p0 / (1.0 + p0 * t / kappa)
        s = kappa * math.log1p(p0 * t / kappa)
        vc = sc.plant.current_at(t)
        for i, vhat in enumerate((r["vc_hat_n"], r["vc_hat_e"])):
            x = expm(A * s) @ np.array([0.0, v0[i] / p0, b[i] / p0 ** 2])
            worst = max(worst, abs((vc[i] - vhat) - pole * x[1]))
    assert worst < 1e-6
    # and faster than the steady pole alone: at 45 s the constant p = 0.05 observer has
    # removed little of the 30 % error, the schedule almost all of it
    last = res.rows[-1]
    vc = sc.plant.current_at(last["t"])
    assert math.hypot(vc[0] - last["vc_hat_n"], vc[1] - last["vc_hat_e"]) < 0.02 * math.hypot(*v0)


def test_the_lyapunov_balance_with_the_scheduled_gamma_holds_along_the_continuous_loop():
    """With the schedule Γ(t) = Γ p / p̂ rises, so V = V3 + ½ φ̃ᵀ Γ(t)⁻¹ φ̃ obeys
    V̇ = −W + ρᵀ ṽ_c − ½ φ̃ᵀ Γ⁻¹ φ̃ p̂² / (κ p): the balance of the constant-Γ law plus a
    term that is never positive. Integrated along the loop to 1e-6 of V(0), and that term
    is strictly negative here (it is what lets Γ rise without breaking the proof)."""

    def gamma_term(sc, law, t, xc):
        p_ss, kappa, gam = law.current_observer_rad_s, law.observer_decay, law.gains.Gamma
        truth = sc.phi_u_true
        pole = xc[-1]
        tilde = sum((truth[j] - xc[4 + j]) ** 2 / gam[j] for j in range(len(gam)))
        return (-0.5 * tilde * pole * pole / (kappa * p_ss) if pole > p_ss else 0.0,)

    ts, dV, V0, ints = _balance_along_the_loop(SCHEDULE, 40.0, 9, gamma_term)
    for i in range(len(ts)):
        diss, xterm, gterm = ints[i]
        assert dV[i] == pytest.approx(-diss + xterm + gterm, abs=1e-6 * V0)
    assert ints[-1][2] < -1e-3 * V0


def test_the_law_at_the_end_of_its_schedule_is_the_unscheduled_law_bit_for_bit():
    """Once p̂ has reached the pole p the scheduled law is the constant-pole law: the same
    τ and the same next state, to the bit; before it, Γ is scaled by p / p̂ < 1."""
    plain = loads(PAPER_TEXT, overrides=["controller.current_observer_rad_s=0.05"]).scenario
    sched = loads(PAPER_TEXT, overrides=list(SCHEDULE)).scenario
    x_plain = plain.initial_controller_state
    x_sched = sched.initial_controller_state
    assert x_sched.obs[4] == 1.0 and x_plain.obs[4] == 0.05
    meas = Measurement((31.0, 0.5, 1.4), (0.8, 0.2, 0.05))  # moving: the regressors act
    at_end = x_sched._replace(obs=(*x_sched.obs[:4], 0.05))
    assert plain.controller.step(x_plain, meas, 0.05)[:2] == \
        sched.controller.step(at_end, meas, 0.05)[:2]
    # during the schedule: a slower φ̂ (Γ p / p̂ = Γ / 20 here) and a decaying pole
    _, nxt, _ = sched.controller.step(x_sched, meas, 0.05)
    _, ref, _ = plain.controller.step(x_plain, meas, 0.05)
    dphi = [a - b for a, b in zip(nxt.phi_hat, x_sched.phi_hat, strict=True)]
    dref = [a - b for a, b in zip(ref.phi_hat, x_plain.phi_hat, strict=True)]
    assert any(d != 0.0 for d in dref)
    for d, r in zip(dphi, dref, strict=True):
        assert d == pytest.approx(r / 20.0, rel=1e-9, abs=1e-15)
    assert nxt.obs[4] == pytest.approx(1.0 - 0.05 * 1.0 / 8.0)
    # and it never goes below the pole
    x = x_sched._replace(obs=(*x_sched.obs[:4], 0.05 + 1e-6))  # one step would pass it
    assert sched.controller.step(x, meas, 0.05)[1].obs[4] == 0.05


def test_the_pole_schedule_s_settings_are_checked():
    with pytest.raises(ConfigError, match=r"current_observer_decay\) must exceed 4\.7321"):
        loads(PAPER_TEXT, overrides=[*SCHEDULE[:2], "controller.current_observer_decay=4.5"])
    with pytest.raises(ConfigError, match=r"needs a current observer"):
        loads(PAPER_TEXT, overrides=["controller.current_observer_start_rad_s=1.0"])
    with pytest.raises(ConfigError, match=r"controller\.current_observer_start_rad_s: must not"):
        loads(PAPER_TEXT, overrides=["controller.current_observer_start_rad_s=-1.0"])


def test_a_checkpoint_from_before_the_schedule_loads_at_the_steady_pole(tmp_path):
    """A checkpoint written before the pole existed (η̂ and b̂ only) resumes the law at its
    constant pole p, not refused."""
    import json

    from bridge.daemon import checkpoint

    sc = loads(PAPER_TEXT, overrides=list(SCHEDULE)).scenario
    ctrl = build("adaptive", sc)
    path = tmp_path / "ck.json"
    checkpoint.save(str(path), ctrl.initial_state(), sc.model.unknown_names, 1, controller=ctrl)
    d = json.loads(path.read_text())
    assert d["state"].pop("observer_pole") == 1.0
    path.write_text(json.dumps(d))
    back, _ = checkpoint.load(str(path), sc.model.unknown_names, ctrl)
    assert back.obs[4] == 0.05 and back.obs[:4] == ctrl.initial_state().obs[:4]
