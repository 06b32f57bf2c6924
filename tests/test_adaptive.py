"""The controller of Sec. 4 against an independent matrix implementation, and its own identities."""

import math
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from reference import J, S, reference
from scipy.integrate import solve_ivp

from controller.adaptive import AdaptivePathFollower, ControllerState, Gains, Measurement
from controller.model import CoriolisModel, VesselModel
from sim.runner import closed_loop_rhs, measurement_of

f = st.floats


def _states():
    return st.tuples(
        f(-200, 200), f(-1, 1.5),                       # γ, γ̇
        f(-2, 2), f(-2, 2),                             # v̂_c
        f(-1, 0), f(-500, 0), f(-200, 0), f(-3000, 0),  # φ̂
        f(-2, 2), f(-2, 2), f(-0.1, 0.1),               # ξ
        f(-0.5, 0.5), f(-0.5, 0.5), f(-0.05, 0.05),     # χ
    )


def _meas():
    return st.tuples(f(-60, 60), f(-60, 60), f(-10, 10), f(-2, 2), f(-2, 2), f(-0.5, 0.5))


def _variants(paper):
    ctrl = paper.controller
    m = ctrl.model
    full_M = ((421.8, 0.0, 0.0), (0.0, 1008.1, 40.0), (0.0, 40.0, 690.5))
    fossen = replace(m, coriolis=CoriolisModel.FOSSEN, mass_matrix=full_M)
    g = replace(ctrl.gains, K1=(0.04, 0.07, 0.1), K2=(150.0, 220.0, 90.0))
    free = ((-math.inf, math.inf),) * len(ctrl.gains.Gamma)  # the reference has no projection
    return {
        "paper": replace(ctrl, phi_hat_bounds=free, gamma_dot_max=math.inf),
        "fossen_full_M_unequal_gains": AdaptivePathFollower(fossen, ctrl.path, ctrl.speed, g,
                                                            phi_hat_bounds=free),
    }


@pytest.mark.parametrize("variant", ["paper", "fossen_full_M_unequal_gains"])
@given(x=_states(), y=_meas())
@settings(max_examples=150, deadline=None)
def test_scalar_controller_equals_matrix_reference(paper, variant, x, y):
    ctrl = _variants(paper)[variant]
    meas = Measurement(y[:3], y[3:])
    ev = ctrl.evaluate(x, meas)
    ref = reference(ctrl, x, y[:3], y[3:])
    d = ev.diagnostics
    tol = dict(rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(ev.tau, ref["tau"], **tol)
    np.testing.assert_allclose(d.z1, ref["z1"], **tol)
    np.testing.assert_allclose(d.z2, ref["z2"], **tol)
    np.testing.assert_allclose(d.sigma, ref["sigma"], **tol)
    np.testing.assert_allclose(d.alpha_gamma, ref["alpha_gamma"], **tol)
    np.testing.assert_allclose([d.zeta, d.mu], [ref["zeta"], ref["mu"]], **tol)
    np.testing.assert_allclose(ev.state_dot[0], x[1], **tol)
    np.testing.assert_allclose(ev.state_dot[1], ref["gamma_ddot"], **tol)
    np.testing.assert_allclose(ev.state_dot[2:4], ref["dvc"], **tol)
    np.testing.assert_allclose(ev.state_dot[4:8], ref["dphi"], rtol=1e-9, atol=1e-6)
    np.testing.assert_allclose(ev.state_dot[8:11], ref["dxi"], rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(ev.state_dot[11:], ref["dchi"], rtol=1e-9, atol=1e-9)


def _trajectory(paper, T=80.0):
    rhs = closed_loop_rhs(paper, paper.controller)
    y0 = [*paper.initial_plant_state, *paper.initial_controller_state.as_tuple(), 0.0]
    return solve_ivp(rhs, (0.0, T), y0, method="DOP853", rtol=1e-11, atol=1e-11,
                     dense_output=True)


def test_derived_dynamics_hold_along_a_trajectory(paper):
    """ż1 from (10) and α̇ = σ + αᵞ γ̇ − K1 Jᵀ ṽ_c against central differences in time."""
    ctrl = paper.controller
    sol = _trajectory(paper)
    K1 = np.diag(ctrl.gains.K1)
    vc = np.array([*paper.current_ned, 0.0])
    h = 1e-4

    def at(t):
        y = sol.sol(t)
        xp, xc = y[:6], y[6:20]
        return xp, xc, ctrl.evaluate(xc, measurement_of(xp)).diagnostics

    for t in np.linspace(1.0, 79.0, 23):
        xp, xc, d = at(t)
        _, _, dp = at(t + h)
        _, _, dm = at(t - h)
        z1_dot_fd = (np.array(dp.z1) - np.array(dm.z1)) / (2 * h)
        alpha_dot_fd = (np.array(dp.alpha) - np.array(dm.alpha)) / (2 * h)
        Jm = J(xp[2])
        nu = xp[3:]
        vc_hat = np.array([xc[2], xc[3], 0.0])
        p = d.path
        eta_dg = np.array([p.x_g, p.y_g, p.psi_g])
        z1 = np.array(d.z1)
        z1_dot = (-nu[2] * S @ z1 + nu + Jm.T @ (vc_hat - eta_dg * d.v_d)
                  + Jm.T @ ((vc - vc_hat) - eta_dg * d.zeta))                       # (10)
        alpha_dot = (np.array(d.sigma) + np.array(d.alpha_gamma) * xc[1]
                     - K1 @ Jm.T @ (vc - vc_hat))
        np.testing.assert_allclose(z1_dot, z1_dot_fd, rtol=1e-5, atol=1e-7)
        np.testing.assert_allclose(alpha_dot, alpha_dot_fd, rtol=1e-5, atol=1e-7)


def test_without_adaptation_and_exact_estimates_it_is_plain_backstepping(paper):
    """Σ = 0, Γ = 0, v̂_c = v_c, φ̂ = φ_u: the control law (15) of the truth, and V3 decays."""
    ctrl = paper.controller.without_adaptation()
    assert ctrl.gains.Sigma1 == (0.0, 0.0) and set(ctrl.gains.Gamma) == {0.0}
    exact = ctrl.initial_state(paper.current_ned, paper.phi_u_true)
    rng = np.random.default_rng(1)
    for _ in range(50):
        x = [rng.uniform(-100, 100), rng.uniform(0, 1), *exact.as_tuple()[2:]]
        eta = rng.uniform(-50, 50, 3)
        nu = rng.uniform(-1.5, 1.5, 3)
        ev = ctrl.evaluate(x, Measurement(tuple(eta), tuple(nu)))
        ref = reference(ctrl, x, eta, nu, vc_true=paper.current_ned,
                        phi_u_true=paper.phi_u_true)
        np.testing.assert_allclose(ev.tau, ref["tau"], rtol=1e-10, atol=1e-9)
        assert ev.state_dot[2:8] == (0.0,) * 6  # estimates held (χ may move if saturated)

    sc = replace(paper, controller=ctrl, initial_controller_state=exact)
    rhs = closed_loop_rhs(sc, ctrl)
    y0 = [*sc.initial_plant_state, *exact.as_tuple(), 0.0]
    t = np.arange(0.0, 301.0, 1.0)
    sol = solve_ivp(rhs, (0, 300), y0, method="DOP853", rtol=1e-10, atol=1e-10, t_eval=t)
    V3 = np.array([ctrl.lyapunov_V3(sol.y[6:20, i], measurement_of(sol.y[:6, i]))
                   for i in range(len(t))])
    assert np.all(np.diff(V3) <= 1e-8 * V3[0])
    assert V3[-1] < 1e-3 * V3[0]
    # and (17)-(20) with exact estimates: V3(0) − V3(T) = ∫ dissipation
    assert V3[0] - V3[-1] == pytest.approx(sol.y[-1, -1], rel=1e-3)


@pytest.mark.slow
@pytest.mark.parametrize("rate_hz", [10.0, 20.0, 50.0])
def test_step_is_the_rectangle_rule_of_the_held_measurement_ode(paper, rate_hz):
    """The sampled step pairs the controller's state with this sample's measurement only
    (issue 23: a second Heun stage paired γ(t + dt) with the position of t, a bias of
    γ̇ dt/2 along the path): the state after dt is x0 + dt·f(x0, meas), and its local
    error against a fine integration of the held-measurement ODE is O(dt²)."""
    unlimited = replace(paper.model, tau_max=(math.inf,) * 3)  # the smooth laws (24), (21)
    free = ((-math.inf, math.inf),) * 4  # random states: a box would act (projection, not ODE)
    ctrl = replace(paper.controller, model=unlimited, phi_hat_bounds=free)
    dt = 1.0 / rate_hz
    rng = np.random.default_rng(7)

    def fine(x, meas, T, n=400):
        h = T / n
        def fx(x, meas=meas):
            return np.array(ctrl.derivative(x, meas))

        for _ in range(n):
            k1 = fx(x); k2 = fx(x + h / 2 * k1); k3 = fx(x + h / 2 * k2); k4 = fx(x + h * k3)  # noqa: E702
            x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        return x

    ratios = []
    for _ in range(10):
        state = ControllerState(rng.uniform(0, 250), rng.uniform(0.2, 0.8),
                                (rng.uniform(0.5, 1.2), rng.uniform(-1.2, -0.5)),
                                tuple(np.array(paper.phi_u_true) * rng.uniform(0.5, 1.5, 4)))
        meas = Measurement(tuple(rng.uniform(-40, 40, 2)) + (rng.uniform(-3, 3),),
                           tuple(rng.uniform(-1, 1, 2)) + (rng.uniform(-0.2, 0.2),))
        x0 = np.array(state.as_tuple())
        _, nxt, _ = ctrl.step(state, meas, dt)
        assert np.array(nxt.as_tuple()) == pytest.approx(
            x0 + dt * np.array(ctrl.derivative(x0, meas)), rel=1e-12, abs=1e-12)
        errs = [float(np.linalg.norm(np.array(ctrl.step(state, meas, h)[1].as_tuple())
                                     - fine(x0, meas, h))) for h in (dt, dt / 2)]
        ratios.append(errs[0] / errs[1])
    # local error O(dt²): halving the step quarters it (3–5 allows the O(dt³) term)
    assert 3.0 < float(np.median(ratios)) < 5.0


def test_step_returns_tau_of_the_sample_and_freezes_estimates_on_request(paper):
    ctrl = paper.controller
    s0 = paper.initial_controller_state
    meas = Measurement(paper.initial_plant_state[:3], (0.5, 0.2, 0.05))  # moving: Φ_u ≠ 0
    tau, s1, d = ctrl.step(s0, meas, 0.05)
    assert tau == ctrl.control(s0, meas)
    assert s1.vc_hat != s0.vc_hat and s1.phi_hat != s0.phi_hat and s1.gamma > s0.gamma
    _, s2, _ = ctrl.step(s0, meas, 0.05, adapt=False)
    assert s2.vc_hat == s0.vc_hat and s2.phi_hat == s0.phi_hat
    assert s2.gamma == pytest.approx(s1.gamma, rel=1e-12)
    _, s3, _ = ctrl.step(s0, meas, 0.0)
    assert s3 == s0
    for bad in (-0.01, math.nan, math.inf):
        with pytest.raises(ValueError, match="dt"):
            ctrl.step(s0, meas, bad)


def test_initial_gamma_dot_is_the_speed_assignment(paper):
    s = paper.initial_controller_state
    assert s.gamma == 0.0 and s.gamma_dot == pytest.approx(0.5)


@pytest.mark.parametrize("field, value, msg", [
    ("K1", (0.04, 0.0, 0.04), "K1"), ("K2", (200.0, -1.0, 200.0), "K2"),
    ("lam", 0.0, "lam"), ("beta", -0.01, "beta"), ("Sigma1", (-1e-3, 1e-3), "Sigma1"),
    ("Gamma", (10.0, -1.0, 1.0, 1.0), "Gamma"),
])
def test_gains_must_be_positive(paper, field, value, msg):
    with pytest.raises(ValueError, match=msg):
        replace(paper.controller.gains, **{field: value})


def test_gamma_must_match_the_uncertain_terms(paper):
    g = Gains((1, 1, 1), (1, 1, 1), 1.0, 1.0, (1.0, 1.0), (1.0, 2.0))
    with pytest.raises(ValueError, match="4 uncertain terms"):
        AdaptivePathFollower(paper.model, paper.controller.path, paper.controller.speed, g)


def test_vessel_model_unchanged_by_controller_use(paper):
    assert isinstance(paper.model, VesselModel)
    before = paper.model.phi_u
    paper.controller.evaluate(paper.initial_controller_state.as_tuple(),
                              measurement_of(paper.initial_plant_state))
    assert paper.model.phi_u == before


def test_saturation_feeds_the_anti_windup_filter_not_the_adaptation(paper):
    """Below tau_max: χ stays 0 and the laws are (24) exactly. Beyond: Δτ drives χ, and the
    adaptation sees z̄2 = z2 − χ; (15) itself is unchanged."""
    ctrl = paper.controller
    x = list(paper.initial_controller_state.as_tuple())
    near = Measurement((30.0, 0.0, math.pi / 2), (0.3, 0.1, 0.02))
    far = Measurement((30.0, 300.0, math.pi / 2), (0.3, 0.1, 0.02))  # 300 m off the path
    ev_near, ev_far = ctrl.evaluate(x, near), ctrl.evaluate(x, far)
    assert not ev_near.diagnostics.saturated and ev_far.diagnostics.saturated
    assert ev_near.state_dot[8:] == (0.0,) * 6
    tm = paper.model.tau_max
    dtau = [max(-m, min(m, t)) - t for t, m in zip(ev_far.tau, tm, strict=True)]
    M = paper.model.mass_matrix
    assert ev_far.state_dot[8:11] == (0.0, 0.0, 0.0)  # ξ̇ = χ − … = 0 at rest
    assert ev_far.state_dot[11:] == pytest.approx([d / M[i][i] for i, d in enumerate(dtau)])
    # a χ equal to z2 leaves (24b) nothing to integrate and (24a) only z1: ρ = J z1
    x_chi = x[:8] + [0.0, 0.0, 0.0] + list(ev_far.diagnostics.z2)
    ev = ctrl.evaluate(x_chi, far)
    assert ev.state_dot[4:8] == pytest.approx([0.0] * 4, abs=1e-12)
    z1 = ev.diagnostics.z1
    c, s = math.cos(far.eta[2]), math.sin(far.eta[2])
    rho = (c * z1[0] - s * z1[1], s * z1[0] + c * z1[1])
    assert ev.state_dot[2:4] == pytest.approx([1e-3 * rho[0], 1e-3 * rho[1]])


def test_projection_keeps_estimates_in_their_boxes(paper):
    ctrl = replace(paper.controller, vc_hat_max_m_s=0.7,
                   phi_hat_bounds=((-1.0, 0.0), (-400.0, -200.0), (-200.0, 0.0),
                                   (-1234.94, -1000.0)))
    x = paper.initial_controller_state.as_tuple()  # v̂_c = (0.7, −0.7): on the box
    meas = Measurement((30.0, 5.0, math.pi / 2), (0.3, 0.6, 0.05))
    free = paper.controller.evaluate(x, meas).state_dot
    boxed = ctrl.evaluate(x, meas).state_dot
    for i, bound in ((2, 0.7), (3, -0.7), (7, -1234.94)):
        if (x[i] >= abs(bound) and free[i] > 0) or (x[i] <= -abs(bound) and free[i] < 0) \
                or (i == 7 and free[i] < 0):
            assert boxed[i] == 0.0
        else:
            assert boxed[i] == free[i]
    s = paper.initial_controller_state
    for _ in range(200):
        _, s, _ = ctrl.step(s, meas, 0.05)
    assert all(abs(v) <= 0.7 for v in s.vc_hat)
    assert all(lo <= v <= hi for v, (lo, hi) in zip(s.phi_hat, ctrl.phi_hat_bounds, strict=True))
