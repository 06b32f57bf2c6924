"""The LOS baseline of controller/los.py: its algebra, its integrators' fixed points and
its closed loop.

Oracles: on a straight line with a constant current the ILOS/ALOS compensation settles
at the crab angle atan(c_n / U) the cross-path current c_n needs at the path speed U, the
along-track estimate at the along-path current c_t; with the integrators off the offsets
are the textbook ones, y_e = Δ c_n / U and x_e = c_t / k_s.
"""

import math
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from controller.adaptive import Measurement
from controller.los import TUNED, LosDesign, LosPathFollower, LosState, tuned_los
from controller.paths import ConstantSpeed, StraightLine, wrap_angle
from sim.plant import Plant
from sim.runner import measurement_of

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))  # the benchmarks package
from benchmarks.closedloop import run_loop  # noqa: E402

LINE_COURSE = math.radians(30.0)
CURRENT = (0.25, -0.30)  # NED [m/s]
SPEED = 0.6


def _line_los(model, compensation, **over):
    design = LosDesign(compensation, 1.0, 1.0 if compensation == "integral" else 3.0,
                       1.0, 4.0, 1.0)
    gains = replace(tuned_los(model, design), **over)
    return LosPathFollower(model, StraightLine(0.0, 0.0, LINE_COURSE, 0.0),
                           ConstantSpeed(SPEED), gains)


def _path_axes_current():
    c, s = math.cos(LINE_COURSE), math.sin(LINE_COURSE)
    vn, ve = CURRENT
    return c * vn + s * ve, -s * vn + c * ve  # (c_t, c_n)


def _simulate(los, model, duration_s=150.0, rate_hz=20.0, sub=5):
    """Plant RK4 at 100 Hz, controller at 20 Hz, ZOH, saturation: start 3 m off the line."""
    plant = Plant(model, CURRENT)
    xp = (-3.0 * math.sin(LINE_COURSE) + 2.0, 3.0 * math.cos(LINE_COURSE), LINE_COURSE + 0.2,
          0.0, 0.0, 0.0)
    state = los.initial_state(0.0)
    dt = 1.0 / rate_hz
    tm = model.tau_max
    for _ in range(round(duration_s * rate_hz)):
        tau, state, d = los.step(state, measurement_of(xp), dt)
        tau = tuple(max(-m, min(m, t)) for t, m in zip(tau, tm, strict=True))
        for _ in range(sub):
            xp = plant.rk4_step(xp, tau, dt / sub)
    return state, los.evaluate(state, measurement_of(xp))[1]


@pytest.mark.parametrize("compensation", ["integral", "adaptive"])
def test_on_a_line_in_a_current_the_compensation_settles_at_the_crab_angle(paper,
                                                                           compensation):
    los = _line_los(paper.model, compensation)
    state, d = _simulate(los, paper.model)
    c_t, c_n = _path_axes_current()
    crab = math.atan2(c_n, SPEED)  # the oracle
    assert d.crab_rad == pytest.approx(crab, abs=2e-3)
    assert state.along == pytest.approx(c_t, abs=2e-3)
    assert abs(d.cross_track_m) < 2e-3 and abs(d.along_track_m) < 2e-3
    assert abs(d.heading_err_rad) < 1e-3
    # the path parameter runs at the speed assignment once x_e = 0
    assert state.gamma_dot == pytest.approx(SPEED, abs=2e-3)


def test_without_integrators_the_offsets_are_the_textbook_ones(paper):
    los = _line_los(paper.model, "integral", integral_gain=0.0, along_integral=0.0)
    state, d = _simulate(los, paper.model)
    c_t, c_n = _path_axes_current()
    D, ks = los.gains.lookahead_m, los.gains.along_gain
    # w_n = −U y_e/Δ cancels c_n; ẋ_e = c_t − k_s x_e
    assert d.cross_track_m == pytest.approx(D * c_n / SPEED, rel=0.02)
    assert d.along_track_m == pytest.approx(c_t / ks, rel=0.02)
    assert state.cross == 0.0 and state.along == 0.0


def test_the_inner_loop_on_a_wrong_damping_is_absorbed_by_the_integrators(paper):
    wrong = tuple(0.5 * x for x in paper.model.phi_u)
    los = replace(_line_los(paper.model, "adaptive"), phi_u_nominal=wrong)
    _, d = _simulate(los, paper.model, duration_s=200.0)
    assert abs(d.cross_track_m) < 5e-3 and abs(d.along_track_m) < 5e-3


@settings(max_examples=200, deadline=None)
@given(gamma=st.floats(0.0, 250.0), dx=st.floats(-50.0, 50.0), dy=st.floats(-50.0, 50.0),
       cross=st.floats(-20.0, 20.0), along=st.floats(-2.0, 2.0),
       la=st.floats(0.05, 20.0), comp=st.sampled_from(["integral", "adaptive"]))
def test_the_los_course_stays_within_90_degrees_of_the_tangent(paper, gamma, dx, dy, cross,
                                                                along, la, comp):
    c = paper.controller
    gains = tuned_los(paper.model, TUNED._replace(compensation=comp, lookahead_m=la))
    los = LosPathFollower(paper.model, c.path, c.speed, gains)
    p = c.path.evaluate(gamma)
    meas = Measurement((p.x + dx, p.y + dy, 0.3), (0.2, -0.1, 0.01))
    tau, d = los.evaluate(LosState(gamma, 0.5, cross, along), meas)
    off = wrap_angle(d.course_d_rad - d.path_course_rad)
    assert abs(off) < 0.5 * math.pi
    # steers towards the path: the LOS course's cross component opposes y_e
    assert math.sin(off) * d.cross_track_m <= 0.0
    assert d.path_course_rad == pytest.approx(math.atan2(p.y_g, p.x_g))
    # x_e, y_e are the error in path axes
    assert math.hypot(d.along_track_m, d.cross_track_m) == pytest.approx(d.pos_err_m)
    assert all(math.isfinite(t) for t in tau)


def test_feedforward_is_the_rate_of_the_reference_along_the_path(paper):
    """On the path (x_e = y_e = 0, ψ = ψ_d, no current estimate) the vessel moving with
    γ̇ = v_d sees ν_ref change at the feed-forward rate: central differences in γ."""
    c = paper.controller
    los = LosPathFollower(paper.model, c.path, c.speed, tuned_los(paper.model))
    M = np.array(paper.model.mass_matrix)

    def at(gamma):
        p = c.path.evaluate(gamma)
        vd = c.speed.evaluate(gamma)[0]
        r = p.psi_g * vd
        meas = Measurement((p.x, p.y, p.psi), (0.0, 0.0, r))
        return los.evaluate(LosState(gamma, vd, 0.0, 0.0), meas)[1], vd, meas

    for gamma in (3.0, 40.0, 97.0, 180.0):
        d, vd, meas = at(gamma)
        h = 1e-4
        dp, dm = at(gamma + h * vd)[0], at(gamma - h * vd)[0]
        dnu = (np.array(dp.nu_ref) - np.array(dm.nu_ref)) / (2 * h)
        C = np.array(paper.model.coriolis_force(*meas.nu_r))
        D = np.array(los.nominal_damping(*meas.nu_r))
        ff = np.linalg.solve(M, np.array(d.tau_ff) - C + D)
        np.testing.assert_allclose(ff, dnu, rtol=1e-5, atol=1e-7)
        assert d.cross_track_m == pytest.approx(0.0, abs=1e-9)


def test_step_is_the_rates_over_dt_and_control_is_evaluate(paper):
    c = paper.controller
    for comp in ("integral", "adaptive"):
        los = LosPathFollower(paper.model, c.path, c.speed,
                              tuned_los(paper.model, TUNED._replace(compensation=comp)),
                              anti_windup=False)  # the tuned gains saturate on this state
        p = c.path.evaluate(20.0)
        meas = Measurement((p.x + 0.05, p.y - 0.04, p.psi + 0.01), (0.45, 0.1, 0.02))
        s0 = LosState(20.0, 0.5, 0.02, 0.2)  # inside the clamps
        tau, s1, d = los.step(s0, meas, 0.05)
        assert d.integrating
        assert tau == los.control(s0, meas)
        rates = los.rates(s0, meas)
        assert (s1.cross - s0.cross) / 0.05 == pytest.approx(rates.cross, rel=1e-12)
        assert (s1.along - s0.along) / 0.05 == pytest.approx(rates.along, rel=1e-12)
        assert rates.gamma == pytest.approx(d.gamma_dot, rel=1e-12)
        assert (s1.gamma - s0.gamma) / 0.05 == pytest.approx(rates.gamma, rel=1e-12)
        assert s1.gamma_dot == rates.gamma  # the rate used over the step
        # γ̇ = v_d + k_s x_e / q, x_e the along-track error of this sample
        q = math.hypot(p.x_g, p.y_g)
        x_e = ((meas.eta[0] - p.x) * p.x_g + (meas.eta[1] - p.y) * p.y_g) / q
        assert rates.gamma == pytest.approx(
            c.speed.evaluate(20.0)[0] + los.gains.along_gain * x_e / q, rel=1e-12)
        assert s1.as_tuple() == (s1.gamma, s1.gamma_dot, s1.cross, s1.along)
        assert los.step(s0, meas, 0.0)[1] is s0


def test_integrators_hold_while_surge_or_sway_saturates(paper):
    c = paper.controller
    los = LosPathFollower(paper.model, c.path, c.speed, tuned_los(paper.model))
    p = c.path.evaluate(0.0)
    s0 = LosState(0.0, 0.5, 0.3, 0.1)
    far = Measurement((p.x + 5.0, p.y + 30.0, p.psi), (3.0, -2.0, 0.0))
    tau, s1, d = los.step(s0, far, 0.05)
    assert d.saturated and not d.integrating
    assert max(abs(tau[0]) - paper.model.tau_max[0], abs(tau[1]) - paper.model.tau_max[1]) > 0
    assert (s1.cross, s1.along) == (s0.cross, s0.along)
    free = replace(los, anti_windup=False)
    _, s2, d2 = free.step(s0, far, 0.05)
    assert d2.integrating and s2.cross != s0.cross


def test_alos_estimate_is_clipped_to_theta_max(paper):
    c = paper.controller
    gains = tuned_los(paper.model, TUNED._replace(compensation="adaptive", integral_gain=1e4))
    los = LosPathFollower(paper.model, c.path, c.speed, gains, anti_windup=False)
    p = c.path.evaluate(0.0)
    meas = Measurement((p.x + 10.0, p.y, p.psi), (0.0, 0.0, 0.0))
    _, s1, _ = los.step(LosState(0.0, 0.5, 0.0, 0.0), meas, 0.05)
    assert abs(s1.cross) == pytest.approx(gains.theta_max_rad)
    tau, d = los.evaluate(s1, meas)
    # the LOS angle atan(y_e/Δ) + β̂ is clipped too: w_n = ∓U tan θ_max, finite
    p1 = c.path.evaluate(s1.gamma)
    U = c.speed.evaluate(s1.gamma)[0] * math.hypot(p1.x_g, p1.y_g)
    assert abs(d.w_path[1]) == pytest.approx(U * math.tan(gains.theta_max_rad))
    assert all(math.isfinite(t) for t in tau)


@pytest.mark.parametrize("over, message", [
    ({"compensation": "pid"}, "compensation"),
    ({"lookahead_m": 0.0}, "lookahead_m"),
    ({"lookahead_m": float("nan")}, "lookahead_m"),
    ({"integral_gain": -1.0}, "integral_gain"),
    ({"omega_v_rad_s": 0.0}, "omega_v_rad_s"),
    ({"theta_max_rad": math.pi / 2}, "theta_max_rad"),
    ({"along_integral": float("inf")}, "along_integral"),
])
def test_bad_gains_raise_with_a_clear_message(paper, over, message):
    base = tuned_los(paper.model)
    with pytest.raises(ValueError, match=message):
        replace(base, **over)


def test_bad_arguments_raise(paper):
    c = paper.controller
    los = LosPathFollower(paper.model, c.path, c.speed, tuned_los(paper.model))
    with pytest.raises(ValueError, match="phi_u_nominal"):
        replace(los, phi_u_nominal=(1.0,))
    with pytest.raises(ValueError, match="gains"):
        LosPathFollower(paper.model, c.path, c.speed, TUNED)
    with pytest.raises(ValueError, match="gamma0"):
        los.initial_state(float("nan"))
    meas = Measurement((30.0, 0.0, 1.5), (0.0, 0.0, 0.0))
    for dt in (-0.05, float("nan")):
        with pytest.raises(ValueError, match="dt"):
            los.step(los.initial_state(0.0), meas, dt)


@pytest.mark.slow
def test_paper_run_converges_and_the_path_parameter_stays_bounded(paper):
    """600 s of the paper's scenario with the tuned design, inner loop on the prior φ̂
    (the tuning's and the tables' setting): measured RMS 0.00228 m over the last 100 s,
    max 0.0034 m, 0.1 m reached at 21 s."""
    c = paper.controller
    x0 = paper.initial_controller_state
    los = LosPathFollower(paper.model, c.path, c.speed, tuned_los(paper.model),
                          phi_u_nominal=x0.phi_hat)
    seen = []
    res = run_loop(paper, los, los.initial_state(x0.gamma), duration_s=600.0,
                   on_step=lambda k, s, m: seen.append(s) if k % 20 == 0 else None)
    late = [r["pos_err"] for r in res.rows if r["t"] >= 500.0]
    assert math.sqrt(sum(e * e for e in late) / len(late)) < 0.005
    assert max(late) < 0.01
    # γ never runs away from the speed assignment: γ̇ − v_d = k_s x_e / q stays small
    # after the transient, and γ keeps moving forward
    for a, b in zip(seen[60:], seen[61:], strict=False):
        assert b.gamma > a.gamma
    ks = los.gains.along_gain
    vd_max = 0.7
    for s in seen[60:]:
        assert 0.0 < s.gamma_dot < vd_max + ks * 0.2 / 0.7
    # after the transient γ advances at the speed assignment: ∫v_d dt over 540 s
    assert seen[-1].gamma - seen[60].gamma == pytest.approx(sum(
        c.speed.evaluate(s.gamma)[0] for s in seen[60:-1]), rel=0.01)
