"""The PID baseline of controller/baselines.py: its algebra, and what it does in closed loop.

The closed-loop figures asserted here were measured on the paper's scenario with the
tuned gains (600 s, 100 Hz plant, 20 Hz control): max path error 0.256 m after the
first minute, RMS 0.130 m over the last 100 s; with no current and a start on the path
at the reference's velocity, at most 0.0067 m and 0.25°.
"""

import math
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from controller.adaptive import Measurement
from controller.baselines import PIDGains, PIDPathTracker, PIDState, tuned_gains
from controller.paths import wrap_angle

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))  # the benchmarks package
from benchmarks.closedloop import quality, run_loop  # noqa: E402


@pytest.fixture(scope="module")
def pid(paper):
    c = paper.controller
    return PIDPathTracker(paper.model, c.path, c.speed, tuned_gains(paper.model))


@pytest.fixture(scope="module")
def paper_run(paper, pid):
    return run_loop(paper, pid, pid.initial_state(0.0), duration_s=600.0)


def _reference_velocity(pid, gamma, psi):
    p = pid.path.evaluate(gamma)
    vd, _ = pid.speed.evaluate(gamma)
    c, s = math.cos(psi), math.sin(psi)
    return np.array([c * p.x_g * vd + s * p.y_g * vd, -s * p.x_g * vd + c * p.y_g * vd,
                     p.psi_g * vd])


def test_tau_is_minus_pid_of_the_body_error_plus_mass_times_reference_acceleration(pid):
    """An independent matrix-form evaluation, ν̇_ref by central differences in time."""
    rng = np.random.default_rng(7)
    g = pid.gains
    M = np.array(pid.model.mass_matrix)
    for _ in range(20):
        gamma = rng.uniform(0.0, 250.0)
        eta = np.array([rng.uniform(-50, 50), rng.uniform(-50, 50), rng.uniform(-4, 4)])
        nu = rng.uniform(-1.0, 1.0, 3)
        integral = tuple(rng.uniform(-2.0, 2.0, 3))
        state = PIDState(gamma, pid.speed.evaluate(gamma)[0], integral)
        tau, d = pid.evaluate(state, Measurement(tuple(eta), tuple(nu)))
        p = pid.path.evaluate(gamma)
        psi = eta[2]
        J = np.array([[math.cos(psi), -math.sin(psi), 0], [math.sin(psi), math.cos(psi), 0],
                      [0, 0, 1]])
        e_in = np.array([eta[0] - p.x, eta[1] - p.y, wrap_angle(psi - p.psi)])
        e = J.T @ e_in
        nu_ref = _reference_velocity(pid, gamma, psi)
        # d/dt ν_ref along ψ̇ = r, γ̇ = v_d(γ)
        h = 1e-5
        vd = pid.speed.evaluate(gamma)[0]
        dnu = (_reference_velocity(pid, gamma + h * vd, psi + h * nu[2])
               - _reference_velocity(pid, gamma - h * vd, psi - h * nu[2])) / (2 * h)
        expect = (-np.array(g.Kp) * e - np.array(g.Ki) * np.array(integral)
                  - np.array(g.Kd) * (nu - nu_ref) + M @ dnu)
        np.testing.assert_allclose(tau, expect, rtol=1e-6, atol=1e-6)
        np.testing.assert_allclose(d.e, e, atol=1e-12)
        assert d.pos_err_m == pytest.approx(math.hypot(e_in[0], e_in[1]))


def test_heading_error_is_wrapped_so_a_full_turn_changes_nothing(pid):
    s0 = pid.initial_state(0.0)
    p = pid.path.evaluate(0.0)
    out = []
    for turns in (-1, 0, 1, 2):
        psi = p.psi + 0.1 + 2.0 * math.pi * turns
        out.append(pid.evaluate(s0, Measurement((p.x + 1.0, p.y, psi), (0.2, 0.1, 0.0))))
    for tau, d in out:
        assert d.heading_err_rad == pytest.approx(0.1)
        np.testing.assert_allclose(tau, out[1][0], rtol=1e-9, atol=1e-9)


def test_step_integrates_gamma_at_the_speed_assignment_and_the_error_over_dt(pid):
    s0 = pid.initial_state(10.0)
    p = pid.path.evaluate(10.0)
    meas = Measurement((p.x + 0.3, p.y - 0.2, p.psi), (0.4, 0.0, 0.0))
    tau, s1, d = pid.step(s0, meas, 0.05)
    assert tau == pid.control(s0, meas)
    vd = pid.speed.evaluate(10.0)[0]
    assert s1.gamma == pytest.approx(10.0 + 0.05 * vd, rel=1e-6)
    assert s1.gamma_dot == pid.speed.evaluate(s1.gamma)[0]
    np.testing.assert_allclose(s1.integral, 0.05 * np.array(d.e))
    assert s1.as_tuple() == (s1.gamma, s1.gamma_dot, *s1.integral)
    assert pid.step(s0, meas, 0.0)[1] is s0
    with pytest.raises(ValueError):
        pid.step(s0, meas, -0.05)


def test_an_integrator_is_held_only_while_integrating_would_deepen_saturation(pid):
    p = pid.path.evaluate(0.0)
    c, s = math.cos(p.psi), math.sin(p.psi)
    nu_ref = tuple(_reference_velocity(pid, 0.0, p.psi))

    def ahead(d_m, integral_u, slow_m_s=0.0):  # d_m metres ahead of the point, slow_m_s slower
        state = PIDState(0.0, pid.speed.evaluate(0.0)[0], (integral_u, 0.0, 0.0))
        nu = (nu_ref[0] - slow_m_s, nu_ref[1], nu_ref[2])
        return state, Measurement((p.x + d_m * c, p.y + d_m * s, p.psi), nu)

    # 5 m ahead: τ_u = −K_p·5 far below −tau_max; integrating e_u > 0 pushes further.
    s0, m0 = ahead(5.0, 0.0)
    tau, s1, d = pid.step(s0, m0, 0.05)
    assert tau[0] < -pid.model.tau_max[0] and d.e[0] > 0
    assert s1.integral[0] == 0.0 and not d.integrating[0]
    # 0.1 m ahead but 3 m/s slow, with a negative integral: τ_u beyond +tau_max, and
    # e_u > 0 integrates it back towards the range: the integrator runs.
    s0, m0 = ahead(0.1, -3.0, slow_m_s=3.0)
    tau, s1, d = pid.step(s0, m0, 0.05)
    assert tau[0] > pid.model.tau_max[0] and d.e[0] > 0
    assert s1.integral[0] == pytest.approx(-3.0 + 0.05 * d.e[0]) and d.integrating[0]
    # without anti-windup the first case integrates too
    raw = replace(pid, anti_windup=False)
    s0, m0 = ahead(5.0, 0.0)
    assert raw.step(s0, m0, 0.05)[1].integral[0] == pytest.approx(0.05 * 5.0)


def test_gains_must_be_positive_and_finite():
    with pytest.raises(ValueError):
        PIDGains((1.0, 0.0, 1.0), (0, 0, 0), (0, 0, 0))
    with pytest.raises(ValueError):
        PIDGains((1.0, 1.0, 1.0), (0, -1.0, 0), (0, 0, 0))
    with pytest.raises(ValueError):
        PIDGains((1.0, math.nan, 1.0), (0, 0, 0), (0, 0, 0))


@pytest.mark.slow
def test_on_the_paper_scenario_the_pid_converges_to_a_bounded_nonzero_error(paper_run):
    rows = paper_run.rows
    t = np.array([r["t"] for r in rows])
    err = np.array([r["pos_err"] for r in rows])
    assert err[0] == pytest.approx(10.0)
    assert np.max(err[t >= 60.0]) < 0.4          # measured 0.256 m
    q = quality(rows)
    # The integrator lags a current that rotates in body axes as the vessel turns: a
    # residual error of about 0.13 m RMS stays (the adaptive law goes below 0.02 m).
    assert 0.05 < q["rms_pos_err_last_m"] < 0.2  # measured 0.130 m
    assert q["rms_heading_err_last_deg"] < 0.5   # measured 0.019°


@pytest.mark.slow
def test_with_no_current_and_a_start_on_the_path_the_error_stays_small(paper, pid):
    p = pid.path.evaluate(0.0)
    nu = _reference_velocity(pid, 0.0, p.psi)
    calm = replace(paper, current_ned=(0.0, 0.0), initial_plant_state=(p.x, p.y, p.psi, *nu))
    res = run_loop(calm, pid, pid.initial_state(0.0), duration_s=300.0)
    assert max(r["pos_err"] for r in res.rows) < 0.02                         # 0.0067 m
    assert max(abs(r["heading_err"]) for r in res.rows) < math.radians(1.0)  # 0.25°


@pytest.mark.slow
@pytest.mark.parametrize("anti_windup", [True, False])
def test_anti_windup_keeps_the_integrals_bounded_under_saturation(paper, anti_windup):
    """With 20 N, 20 N, 5 N·m the vessel cannot follow; clamping bounds |K_i ∫e| by
    tau_max, without it the integrals run away (the contrast shows the test can fail)."""
    weak = replace(paper.model, tau_max=(20.0, 20.0, 5.0))
    sc = replace(paper, model=weak)
    c = paper.controller
    pid = PIDPathTracker(weak, c.path, c.speed, tuned_gains(paper.model),
                         anti_windup=anti_windup)
    seen = []
    res = run_loop(sc, pid, pid.initial_state(0.0), duration_s=200.0,
                   on_step=lambda k, s, m: seen.append(s.integral))
    assert quality(res.rows)["saturated_fraction"] > 0.9
    peak = np.max(np.abs(np.array(seen)) * np.array(pid.gains.Ki), axis=0)
    if anti_windup:
        assert np.all(peak <= np.array(weak.tau_max) * (1 + 1e-12))
        assert peak[0] == pytest.approx(weak.tau_max[0])  # the clamp was reached
    else:
        assert np.max(peak / np.array(weak.tau_max)) > 100.0
