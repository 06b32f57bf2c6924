"""The velocity/current observer (controller/observer.py) on its own, in the bridge and in
closed loop (sim/observed.py)."""

import math
from dataclasses import replace

import numpy as np
import pytest
from mavwire import Wire, heartbeat, telemetry

from bridge.core.bridge import BridgeCore, BridgeSettings, VelocitySource
from bridge.daemon.loop import checkpoint
from controller.observer import ObserverSnapshot, ObserverTuning, VelocityObserver
from sim.current import DriftingCurrent, TidalCurrent
from sim.estimation import EstimatorSettings, VelocityEstimator
from sim.observed import run_observed
from sim.wire.codecs import Attitude, Position, decode_setpoint, wrench_from_normalised

TRUE_VC = (1.0, -1.0)


def _tau(t):
    """A turning, exciting open-loop wrench (surge, sway, yaw)."""
    return (150 * math.sin(0.02 * t) + 60, 80 * math.cos(0.05 * t), 5 * math.sin(0.03 * t))


def _open_loop(paper, obs, seconds, *, gnss_every=4, late_steps=0, outliers=(), hook=None):
    """The plant under _tau, measured at 20 Hz (attitude) and 20/gnss_every Hz (GNSS fix,
    delivered ``late_steps`` control periods late); returns the true states per step."""
    plant = paper.plant
    dt, n_sub = 0.05, 5
    x = (30.0, 0.0, math.pi / 2, 0.5, 0.0, 0.0)
    obs.start(0, x[0], x[1], x[2], current=(0.0, 0.0))
    pending, truth = [], []
    for k in range(round(seconds / dt)):
        t_us = k * 50_000
        tau = _tau(k * dt)
        obs.set_input(t_us, tau)
        obs.measure(t_us, "heading", (x[2],))
        obs.measure(t_us, "yaw_rate", (x[5],))
        if k % gnss_every == 0:
            pos = (x[0] + (20.0 if k in outliers else 0.0), x[1])
            pending.append((k + late_steps, t_us, pos, plant.ground_velocity_ned(x)))
        while pending and pending[0][0] <= k:
            _, ts, pos, vg = pending.pop(0)
            obs.measure(ts, "position", pos)
            obs.measure(ts, "ground_velocity", vg)
        truth.append((t_us, x))
        if hook is not None:
            hook(k, obs, x)
        for i in range(n_sub):
            x = plant.rk4_step(x, tau, dt / n_sub, k * dt + i * dt / n_sub)
    return truth


@pytest.mark.slow
def test_open_loop_error_converges_from_a_wrong_current(paper):
    """Known τ, true damping: ν_r and v_c converge from v̂_c = 0 (1.4 m/s off)."""
    obs = VelocityObserver(paper.model, replace(ObserverTuning(), estimate_damping=False))
    truth = _open_loop(paper, obs, 200.0)
    t_us, x = truth[-1]
    e = obs.estimate(t_us)
    assert math.hypot(e.current[0] - TRUE_VC[0], e.current[1] - TRUE_VC[1]) < 2e-3
    assert max(abs(a - b) for a, b in zip(e.nu_r, x[3:], strict=True)) < 2e-3
    # and the filter's own uncertainty says so (consistent, not overconfident)
    sd = obs.std()
    assert abs(e.current[0] - TRUE_VC[0]) < 5 * sd[6] + 1e-4


@pytest.mark.slow
def test_open_loop_joint_damping_estimate_converges_from_30_percent_off(paper):
    phi0 = tuple(0.7 * p for p in paper.model.phi_u)
    obs = VelocityObserver(paper.model, ObserverTuning(), phi_u=phi0)
    truth = _open_loop(paper, obs, 300.0)
    t_us, x = truth[-1]
    e = obs.estimate(t_us)
    assert math.hypot(e.current[0] - TRUE_VC[0], e.current[1] - TRUE_VC[1]) < 0.02
    assert math.hypot(e.nu_r[0] - x[3], e.nu_r[1] - x[4]) < 0.02


@pytest.mark.slow
def test_wrong_fixed_damping_biases_the_current(paper):
    """The consequence of a wrong model, measured: a 30 % damping error held fixed biases
    v̂_c by centimetres per second or more (why the default estimates φ_u jointly)."""
    phi0 = tuple(0.7 * p for p in paper.model.phi_u)
    obs = VelocityObserver(paper.model, replace(ObserverTuning(), estimate_damping=False),
                           phi_u=phi0)
    _open_loop(paper, obs, 200.0)
    e = obs.estimate(obs.t_us)
    assert math.hypot(e.current[0] - TRUE_VC[0], e.current[1] - TRUE_VC[1]) > 0.01


@pytest.mark.slow
def test_a_position_jump_is_rejected_not_followed(paper):
    tn = replace(ObserverTuning(), estimate_damping=False)
    clean = VelocityObserver(paper.model, tn)
    _open_loop(paper, clean, 60.0)
    jumpy = VelocityObserver(paper.model, tn)
    worst = []

    def hook(k, obs, x):
        if 800 <= k:
            worst.append(math.hypot(obs.x[0] - x[0], obs.x[1] - x[1]))

    _open_loop(paper, jumpy, 60.0, outliers={800, 804, 808}, hook=hook)
    assert jumpy.rejected["position"] == 3
    assert clean.rejected["position"] == 0
    assert max(worst) < 0.05  # never pulled towards the 20 m jump
    a, b = clean.estimate(clean.t_us), jumpy.estimate(jumpy.t_us)
    assert math.hypot(a.current[0] - b.current[0], a.current[1] - b.current[1]) < 1e-3


def test_a_persistent_offset_is_reacquired_after_the_gate_count(paper):
    tn = replace(ObserverTuning(), estimate_damping=False, gate_reset_count=5)
    obs = VelocityObserver(paper.model, tn)
    _open_loop(paper, obs, 60.0, outliers=set(range(800, 1200, 4)))
    assert obs.reacquired >= 1
    assert obs.rejected["position"] >= 4


@pytest.mark.slow
def test_late_fixes_are_refiltered_as_if_on_time(paper):
    """GNSS 0.2 s late, after the attitude of later instants: rolling back and
    re-filtering gives the filter that saw everything in time order."""
    tn = replace(ObserverTuning(), estimate_damping=False)
    on_time = VelocityObserver(paper.model, tn)
    late = VelocityObserver(paper.model, tn)
    _open_loop(paper, on_time, 30.0, late_steps=0)
    _open_loop(paper, late, 30.0, late_steps=4)
    # the late one has not seen the last 4 steps' fixes; compare at a fix both have seen
    assert late.too_late == 0
    a = on_time.estimate(on_time.t_us)
    b = late.estimate(on_time.t_us)
    assert math.hypot(a.current[0] - b.current[0], a.current[1] - b.current[1]) < 2e-3


def test_a_fix_older_than_the_history_is_counted_and_ignored(paper):
    obs = VelocityObserver(paper.model, replace(ObserverTuning(), history_s=0.5))
    _open_loop(paper, obs, 5.0)
    before = obs.snapshot()
    assert obs.measure(obs.t_us - 2_000_000, "position", (0.0, 0.0)) == "too_late"
    assert obs.too_late == 1
    assert obs.snapshot() == before


def test_snapshot_round_trip_continues_identically(paper):
    a = VelocityObserver(paper.model)
    _open_loop(paper, a, 10.0)
    d = a.snapshot().as_dict()
    b = VelocityObserver(paper.model)
    b.restore(ObserverSnapshot.from_dict(d, len(paper.model.phi_u)))
    t0 = a.t_us
    for obs in (a, b):
        obs.set_input(t0, (10.0, 0.0, 0.0))
        obs.measure(t0 + 50_000, "heading", (1.6,))
    assert a.estimate(t0 + 100_000) == b.estimate(t0 + 100_000)
    with pytest.raises(ValueError, match="wrong number"):
        ObserverSnapshot.from_dict({**d, "x": d["x"][:3]}, len(paper.model.phi_u))


def test_checkpoint_keeps_the_observer_and_loads_old_ones(paper, tmp_path):
    names = paper.model.unknown_names
    obs = VelocityObserver(paper.model)
    _open_loop(paper, obs, 5.0)
    p = tmp_path / "cp.json"
    checkpoint.save(str(p), paper.initial_controller_state, names, obs.t_us,
                    observer=obs.snapshot())
    state, _age, snap = checkpoint.load_all(str(p), names)
    assert snap == obs.snapshot()
    old = tmp_path / "old.json"  # a version-1 checkpoint, before the observer existed
    old.write_text('{"version": 1, "unknown_names": ' + str(list(names)).replace("'", '"')
                   + ', "gamma": 1.5, "gamma_dot": 0.5, "vc_hat": [0.9, -0.9], '
                   '"phi_hat": [-0.5, -339.0, -121.2, -1764.2], "vehicle_time_us": 0, '
                   '"written_unix_s": 0}')
    state, _age, snap = checkpoint.load_all(str(old), names)
    assert snap is None and state.gamma == 1.5
    assert checkpoint.load(str(old), names)[0].vc_hat == (0.9, -0.9)
    bad = tmp_path / "bad.json"
    bad.write_text(p.read_text().replace(f'"version": {checkpoint.VERSION}', '"version": 7'))
    with pytest.raises(checkpoint.CheckpointError, match="version 7"):
        checkpoint.load_all(str(bad), names)


def test_estimator_uses_the_applied_saturated_wrench(paper):
    est = VelocityEstimator(paper.model, EstimatorSettings(), paper.initial_controller_state)
    est.add(Attitude(0, 1.0, 0.0))
    est.add(Position(0, 30.0, 0.0, 0.0, 0.0))
    assert est.started
    core_like_tau = (600.0, -600.0, 100.0)  # what saturate() leaves of a huge command
    est.applied(0, core_like_tau)
    assert est.observer._inputs[-1] == (0, core_like_tau)


# ---- in the bridge core ------------------------------------------------------------------


def _drive(paper, core, seconds, with_water=True):
    veh = Wire(1, 1)
    plant = paper.plant
    dt = 1.0 / paper.control_rate_hz
    xp = paper.initial_plant_state
    core.handle(veh(heartbeat()), 0.0)
    tau = (0.0, 0.0, 0.0)
    for k in range(round(seconds / dt)):
        msgs = telemetry(xp, k * dt, paper.current_ned)
        if not with_water:
            msgs = msgs[:2]
        out = []
        for m in msgs:
            out += core.handle(veh(m), k * dt)
        out += core.tick(k * dt)
        rec = core.last_record
        if rec is not None and rec.t_us == round(k * dt * 1e6):
            tau = rec.tau
        for _ in range(paper.plant_steps_per_control):
            xp = plant.rk4_step(xp, tau, dt / paper.plant_steps_per_control)
    return xp


@pytest.mark.slow
def test_bridge_switches_to_the_observer_when_no_water_velocity_arrives(paper):
    logs = []
    core = BridgeCore(paper.controller, paper.initial_controller_state,
                      BridgeSettings(encoder="actuator_control_target", water_wait_s=1.0),
                      paper.model.tau_max, paper.control_rate_hz, log=logs.append)
    _drive(paper, core, 40.0, with_water=False)
    assert core.s.velocity_source is VelocitySource.OBSERVER
    assert any("switching to the observer" in line for line in logs)
    assert core.counters.steps > 700
    e = core.estimator.observer.estimate(core.estimator.observer.t_us)
    assert math.hypot(e.current[0] - 1.0, e.current[1] + 1.0) < 0.1


@pytest.mark.parametrize("encoder", ["manual_control", "rc_override"])
def test_bridge_observer_is_driven_by_the_wrench_the_wire_carries(paper, encoder):
    """The observer's model (8b) gets the setpoint as the vehicle decodes it (1/1000 of
    full scale for MANUAL_CONTROL, whole µs for RC), not the unquantised τ: the rounding,
    held for seconds, otherwise reads as current (0.045 m RMS GNSS-only over MAVLink)."""
    core = BridgeCore(paper.controller, paper.initial_controller_state,
                      BridgeSettings(encoder=encoder, velocity_source="observer"),
                      paper.model.tau_max, paper.control_rate_hz)
    veh = Wire(1, 1)
    xp = paper.initial_plant_state
    core.handle(veh(heartbeat()), 0.0)
    checked = 0
    for k in range(20):
        out = []
        for m in telemetry(xp, 0.05 * k, paper.current_ned)[:2]:
            out += core.handle(veh(m), 0.05 * k)
        for m in out:
            sp = decode_setpoint(m, system_id=1, component_id=1, rc=core.s.rc)
            if sp is None:
                continue
            t_us, told = core.estimator.observer._inputs[-1]
            assert t_us == core.last_record.t_us
            assert told == wrench_from_normalised(sp.tau_norm, paper.model.tau_max)
            assert told != core.last_record.tau  # the quantisation is there to see
            checked += 1
    assert checked >= 15


@pytest.mark.slow
def test_bridge_observer_is_not_the_ground_formula(paper):
    """A test that fails if the observer silently fell back to ν_r = Jᵀ(v_g − v̂_c):
    the controller's ν_r must differ from that formula by the current-estimate error."""
    core = BridgeCore(paper.controller, paper.initial_controller_state,
                      BridgeSettings(encoder="actuator_control_target",
                                     velocity_source="observer"),
                      paper.model.tau_max, paper.control_rate_hz)
    xp = _drive(paper, core, 60.0)
    rec = core.last_record
    psi = rec.measurement.eta[2]
    c, s = math.cos(psi), math.sin(psi)
    vg = paper.plant.ground_velocity_ned(xp)
    dn, de = vg[0] - rec.state.vc_hat[0], vg[1] - rec.state.vc_hat[1]
    ground = (c * dn + s * de, -s * dn + c * de)
    obs_err = math.hypot(rec.measurement.nu_r[0] - xp[3], rec.measurement.nu_r[1] - xp[4])
    ground_err = math.hypot(ground[0] - xp[3], ground[1] - xp[4])
    assert obs_err < 0.05 < ground_err


# ---- closed loop ------------------------------------------------------------------------


@pytest.mark.slow
def test_closed_loop_observer_learns_the_current_quickly(paper):
    """100 s, no noise: the observer's current is already within 5 cm/s of the truth,
    which the ground formula cannot give (its v̂_c stalls 0.32 m/s off)."""
    res = run_observed(paper, source="observer", duration_s=100.0)
    last = res.rows[-1]
    assert math.hypot(last["obs_vc_n"] - 1.0, last["obs_vc_e"] + 1.0) < 0.05
    assert last["obs_nu_err"] < 0.05
    assert all(math.isfinite(r["pos_err"]) and r["pos_err"] < 60.0 for r in res.rows)


@pytest.mark.slow
def test_closed_loop_paper_targets_without_water_velocity(paper):
    """The issue's target: no water velocity, no noise, RMS last 100 s ≤ 0.02 m and
    v̂_c within 0.02 m/s; the ground formula on the same loop stays far off."""
    res = run_observed(paper, source="observer", duration_s=600.0)
    t = np.array([r["t"] for r in res.rows])
    err = np.array([r["pos_err"] for r in res.rows])
    rms = float(np.sqrt(np.mean(err[t >= 500.0] ** 2)))
    last = res.rows[-1]
    assert rms <= 0.02
    assert math.hypot(last["vc_hat_n"] - 1.0, last["vc_hat_e"] + 1.0) <= 0.02
    ground = run_observed(paper, source="ground", duration_s=600.0)
    g = ground.rows[-1]
    assert math.hypot(g["vc_hat_n"] - 1.0, g["vc_hat_e"] + 1.0) > 0.15


# ---- current models ---------------------------------------------------------------------


def test_current_models_start_at_the_configured_current_and_vary_as_stated():
    d = DriftingCurrent(1.0, 0.0, speed_rate_m_s2=0.02 / 60.0)
    assert d.at(0.0) == (1.0, 0.0)
    assert d.at(600.0)[0] == pytest.approx(1.2)
    tide = TidalCurrent(0.0, 0.5, period_s=7200.0)
    n, e = tide.at(1800.0)  # a quarter period: 90° clockwise from east is south
    assert n == pytest.approx(-0.5) and e == pytest.approx(0.0, abs=1e-12)
    gm = DriftingCurrent(1.0, 0.0, gm_speed_std_m_s=0.1, gm_direction_std_rad=0.1, seed=3)
    same = DriftingCurrent(1.0, 0.0, gm_speed_std_m_s=0.1, gm_direction_std_rad=0.1, seed=3)
    assert gm.at(1234.5) == same.at(1234.5) != gm.at(1300.0)
    assert gm.at(10.0) == pytest.approx(gm.at(10.0 + 1e-6), abs=1e-6)  # continuous in t
    from sim.current import StepCurrent
    step = StepCurrent(1.0, -1.0, step_time_s=300.0, step_north_m_s=0.5)
    assert step.at(0.0) == step.at(299.999) == (1.0, -1.0) and step.at(300.0) == (1.5, -1.0)
    with pytest.raises(ValueError, match="step_time_s"):
        StepCurrent(1.0, 0.0, step_time_s=math.nan)


@pytest.mark.slow
def test_invariant_an_exact_observer_on_the_exact_model_is_the_water_loop(paper):
    """Started at the truth, with the true damping and the plant's step, the observer's
    innovations are zero, so it stays exact and the closed loop through it is the loop
    that measures ν_r (to round-off): a sign or term wrong anywhere in the observer's
    model, its input timing or the estimator's plumbing breaks this at once."""
    ctrl = paper.controller
    x0 = paper.initial_controller_state
    exact0 = ctrl.initial_state(paper.current_ned, paper.model.phi_u, x0.gamma)
    tn = replace(ObserverTuning(), max_step_s=0.01)
    est = EstimatorSettings(tuning=tn, damping="nominal")
    # "nominal" uses the initial estimates, here the true φ_u
    obs_run = run_observed(paper, source="observer", duration_s=30.0, state0=exact0,
                           estimator=est, sample_period_s=0.05)
    a = obs_run.rows[1:]  # from the first fix on (the observer starts there)
    assert max(r["obs_nu_err"] for r in a) < 1e-9
    assert max(r["obs_pos_err"] for r in a) < 1e-9
    last = a[-1]  # the observer's current never moved off the truth it started at
    assert (last["obs_vc_n"], last["obs_vc_e"]) == pytest.approx(paper.current_ned, abs=1e-9)



def test_observer_prior_seeds_the_observer_and_defaults_to_the_controllers(paper):
    """``observer_prior`` (issue 23's RTK diagnostic): the default is the controller's
    initial estimates (the rows are bit-identical when they are passed explicitly); the
    truth as the prior starts the observer's current there, the oracle's default."""
    from controller.interface import Estimates

    x0 = paper.initial_controller_state
    default = run_observed(paper, source="observer", duration_s=3.0)
    same = run_observed(paper, source="observer", duration_s=3.0,
                        observer_prior=Estimates(tuple(x0.vc_hat), tuple(x0.phi_hat)))
    assert same.rows == default.rows
    truth = run_observed(paper, source="observer", duration_s=3.0,
                         observer_prior=Estimates(tuple(paper.current_ned),
                                                  tuple(paper.model.phi_u)))
    first = next(r for r in truth.rows if r["obs_vc_n"] is not None)
    first_default = next(r for r in default.rows if r["obs_vc_n"] is not None)
    err = math.hypot(first["obs_vc_n"] - paper.current_ned[0],
                     first["obs_vc_e"] - paper.current_ned[1])
    err_default = math.hypot(first_default["obs_vc_n"] - paper.current_ned[0],
                             first_default["obs_vc_e"] - paper.current_ned[1])
    assert err < 0.05 < err_default  # configured 30 % off: 0.42 m/s


def _gap_run(paper, monkeypatch, reseat: bool):
    """The estimator on the plant under _tau with the true current: 60 s measured, then
    2.1 s without any sample while the estimator is told zero thrust (the bridge's stale
    failsafe) though the plant keeps _tau (the firmware holding its last RC override
    through a link cut), then 5 s measured again. Returns the estimator, its current
    before the gap and after, and its position error at the first fix after the gap."""
    import sim.estimation as estimation
    if not reseat:
        monkeypatch.setattr(estimation, "RESEAT_GAP_S", 1e9)
    plant = paper.plant
    est = VelocityEstimator(paper.model, EstimatorSettings(), paper.initial_controller_state)
    dt, n_sub = 0.05, 5
    x = (30.0, 0.0, math.pi / 2, 0.5, 0.0, 0.0)
    gap = (60.0, 62.1)
    before = first_err = None
    for k in range(round(67.0 / dt)):
        t, t_us = k * dt, k * 50_000
        tau = _tau(t)
        if not gap[0] <= t < gap[1]:
            vg = plant.ground_velocity_ned(x)
            est.add(Attitude(t_us, x[2], x[5]))
            est.add(Position(t_us, x[0], x[1], vg[0], vg[1]))
            if est.started:
                est.applied(t_us, tau)
            if t >= gap[1] and first_err is None:
                e = est.observer.estimate(t_us)
                first_err = math.hypot(e.eta[0] - x[0], e.eta[1] - x[1])
        elif before is None:
            before = est.observer.estimate(t_us).current
            est.applied(t_us, (0.0, 0.0, 0.0))
        for i in range(n_sub):
            x = plant.rk4_step(x, tau, dt / n_sub, t + i * dt / n_sub)
    return est, before, est.observer.estimate(t_us).current, first_err


def test_a_fix_rejected_after_a_gap_reseats_the_observer_and_keeps_its_current(paper,
                                                                               monkeypatch):
    """After 2.1 s without samples on a wrong input (told zero, the plant under _tau) the
    first fix fails the gate: it is taken as the position (VelocityObserver.reseat) and
    the current estimate stays where it was; without the re-seat the filter rejects
    gate_reset_count fixes, steers on its own drifting prediction for a second, then
    re-acquires with its covariance × 10, which pulls the current far off."""
    est, before, after, first_err = _gap_run(paper, monkeypatch, reseat=True)
    assert est.observer.reseated == 1 and est.observer.reacquired == 0
    assert first_err < 0.01
    moved = math.dist(before, after)
    _, b0, a0, err0 = _gap_run(paper, monkeypatch, reseat=False)
    moved_without = math.dist(b0, a0)
    assert err0 > 0.1                      # the prediction through the gap was wrong
    assert moved < 0.2 * moved_without


def test_a_reboot_keeps_the_current_and_damping_with_their_covariance(paper):
    """VelocityEstimator.reset (the vehicle rebooted): the new filter starts at the next fix
    with the old one's current and damping estimates and their covariance (the water and
    the hull did not change with the vehicle's clock), not the initial 1 m/s on the
    current; position, ν_r and heading start afresh from the fix."""
    from controller.observer import N_STATES, VCE, VCN
    plant = paper.plant
    est = VelocityEstimator(paper.model, EstimatorSettings(), paper.initial_controller_state)
    x = (30.0, 0.0, math.pi / 2, 0.5, 0.0, 0.0)
    for k in range(600):
        t_us = k * 50_000
        vg = plant.ground_velocity_ned(x)
        est.add(Attitude(t_us, x[2], x[5]))
        est.add(Position(t_us, x[0], x[1], vg[0], vg[1]))
        est.applied(t_us, _tau(k * 0.05))
        for i in range(5):
            x = plant.rk4_step(x, _tau(k * 0.05), 0.01, k * 0.05 + i * 0.01)
    old = est.observer
    idx = [VCN, VCE] + list(range(N_STATES, old.n))
    x_old, P_old = old.x[idx].copy(), old.P[np.ix_(idx, idx)].copy()
    assert P_old[0, 0] < 0.05 ** 2       # learnt: far below the initial (1 m/s)²
    est.reset()
    vg = plant.ground_velocity_ned(x)
    est.add(Attitude(2_000_000, x[2], x[5]))   # the new boot's clock
    est.add(Position(2_000_000, x[0], x[1], vg[0], vg[1]))
    new = est.observer
    assert new.started and new is not old
    assert np.array_equal(new.x[idx], x_old) and np.array_equal(new.P[np.ix_(idx, idx)], P_old)
    assert new.x[0] == x[0] and new.P[0, 0] == new.tuning.initial_position_std_m ** 2
