"""Issue 9, defects 1, 6, 7 and the NaN attitude, against BridgeCore directly (no sockets)."""

import math

import pytest
from mavwire import Wire, heartbeat, telemetry

from bridge.core.bridge import BridgeCore, BridgeSettings, PositionSource, VelocitySource
from bridge.daemon.loop import bridge_settings
from controller.adaptive import ControllerState, sign_bounds
from sim.config import ConfigError, loads
from sim.wire.mav import mavlink

SETPOINT = {"SET_ACTUATOR_CONTROL_TARGET", "MANUAL_CONTROL", "RC_CHANNELS_OVERRIDE"}
XP = (30.0, 0.0, math.pi / 2, 0.4, 0.1, 0.0)


def _core(paper, **kw):
    logs = []
    core = BridgeCore(paper.controller, paper.initial_controller_state, BridgeSettings(**kw),
                      paper.model.tau_max, paper.control_rate_hz, log=logs.append)
    core.handle(Wire(1, 1)(heartbeat()), 0.0)
    return core, logs


def _feed(core, t0, n, xp=XP, veh=None, mutate=None):
    """n cycles of genuine telemetry from vehicle time t0 at 20 Hz; all messages out."""
    veh = veh or Wire(1, 1)
    out = []
    for k in range(n):
        t = t0 + 0.05 * k
        for m in telemetry(xp, t):
            if mutate is not None:
                mutate(m, k)
            out += core.handle(veh(m), t)
    return out


def _setpoints(out):
    return [m for m in out if m.get_type() in SETPOINT]


# ---- defect 1: one future-stamped message must not lock control out --------------------

@pytest.mark.parametrize("ahead_ms", [1_000_000, 2**32 - 1])
def test_one_future_stamped_attitude_does_not_stop_control(paper, ahead_ms):
    core, _ = _core(paper)
    veh = Wire(1, 1)
    _feed(core, 0.0, 20, veh=veh)
    forged = mavlink.MAVLink_attitude_message(min(ahead_ms, 2**32 - 1), 0.0, 0.0, 1.0, 0.0,
                                              0.0, 0.0)
    core.handle(veh(forged), 1.0)
    steps = core.counters.steps
    out = _feed(core, 1.0, 40, veh=veh)
    assert core.counters.rejected["future_timestamp"] == 1
    assert core.counters.steps - steps == 40 and len(_setpoints(out)) == 40
    assert core.counters.rejected["reboot_pending"] == 0 and core.counters.reboots == 0


def test_a_position_three_seconds_ahead_is_rejected_not_a_lockout(paper):
    core, _ = _core(paper)
    veh = Wire(1, 1)
    _feed(core, 0.0, 20, veh=veh)
    ahead = telemetry(XP, 4.0)[1]
    core.handle(veh(ahead), 1.0)
    steps = core.counters.steps
    _feed(core, 1.0, 20, veh=veh)
    assert core.counters.rejected["future_timestamp"] == 1
    assert core.counters.steps - steps == 20


def test_a_forged_backward_stream_interleaved_never_confirms_a_reboot(paper):
    """A forger's consistent ATTITUDE timeline near 0 (one stream) against a genuine
    vehicle at 100 s: no reboot, every genuine cycle controlled."""
    core, _ = _core(paper)
    veh = Wire(1, 1)
    _feed(core, 100.0, 5, veh=veh)
    steps = core.counters.steps
    for k in range(40):
        t = 100.25 + 0.05 * k
        core.handle(veh(telemetry(XP, 0.05 * k)[0]), t)  # forged, backwards
        for m in telemetry(XP, t):
            core.handle(veh(m), t)
    assert core.counters.reboots == 0 and core.counters.steps - steps == 40
    assert core.counters.rejected["reboot_pending"] == 40


def test_a_real_reboot_interleaved_per_stream_is_still_detected(paper):
    core, _ = _core(paper)
    veh = Wire(1, 1)
    _feed(core, 0.0, 200, veh=veh)
    out = _feed(core, 0.0, 3, veh=veh)  # clock back to 0 on every stream
    assert core.counters.reboots == 1
    assert any(m.get_type() == "COMMAND_LONG" for m in out)
    assert _setpoints(out)


def test_telemetry_back_after_an_outage_is_adopted_on_every_stream_at_once(paper):
    core, logs = _core(paper)
    veh = Wire(1, 1)
    _feed(core, 0.0, 10, veh=veh)
    steps = core.counters.steps
    out = _feed(core, 30.0, 1, veh=veh)  # 30 s later on the vehicle clock
    assert core.counters.jumps == 1 and core.counters.steps == steps + 1
    assert _setpoints(out) and any("jumped ahead" in line for line in logs)


# ---- minor: NaN roll/pitch ------------------------------------------------------------

@pytest.mark.parametrize("field", ["roll", "pitch"])
def test_attitude_with_nan_roll_or_pitch_is_rejected(paper, field):
    core, _ = _core(paper)
    veh = Wire(1, 1)
    att, lpn, vw = telemetry(XP, 0.0)
    setattr(att, field, math.nan)
    out = core.handle(veh(att), 0.0) + core.handle(veh(lpn), 0.0) + core.handle(veh(vw), 0.0)
    assert core.counters.rejected["non_finite"] == 1 and not _setpoints(out)


# ---- defect 6: plausibility gate ------------------------------------------------------

def test_a_single_10_km_position_jump_is_rejected_and_learns_nothing(paper):
    ref, _ = _core(paper)
    core, _ = _core(paper)
    _feed(ref, 0.0, 40)

    def jump(m, k):
        if k == 20 and m.get_type() == "LOCAL_POSITION_NED":
            m.x += 10_000.0
    _feed(core, 0.0, 40, mutate=jump)
    assert core.counters.rejected["implausible_speed"] == 1
    # the jumped sample never reached the controller: the estimates follow the clean run
    assert core.state.vc_hat == pytest.approx(ref.state.vc_hat, abs=1e-3)
    assert core.state.phi_hat == pytest.approx(ref.state.phi_hat, rel=1e-3)
    assert max(core.counters.saturated) == 0


def test_a_heading_jump_is_rejected_by_yaw_rate(paper):
    core, _ = _core(paper)

    def flip(m, k):
        if k == 10 and m.get_type() == "ATTITUDE":
            m.yaw = -m.yaw
    _feed(core, 0.0, 20, mutate=flip)
    assert core.counters.rejected["implausible_yaw_rate"] == 1


def test_a_vehicle_that_really_moved_is_reanchored(paper):
    core, logs = _core(paper)
    _feed(core, 0.0, 20)
    moved = (XP[0] + 5000.0, *XP[1:])
    out = _feed(core, 1.0, 40, xp=moved)
    n = core.s.gate.reanchor_samples
    assert core.counters.rejected["implausible_speed"] == n - 1
    assert core.counters.reanchors == 1 and core.counters.recoveries["reanchor"] == 1
    assert any(m.get_type() == "STATUSTEXT" for m in out)
    assert any("re-seated" in line for line in logs)
    # γ re-seated at the path point nearest the new place, and control goes on
    p = paper.controller.path.evaluate(core.state.gamma)
    assert core.last_record.pos_err_m == pytest.approx(
        min(math.hypot(moved[0] - q.x, moved[1] - q.y)
            for q in (paper.controller.path.evaluate(g / 10) for g in range(2600))), abs=0.5)
    assert math.isfinite(p.x) and _setpoints(out)


def test_interleaved_junk_positions_never_reanchor(paper):
    core, _ = _core(paper)

    def junk(m, k):  # every other cycle a position 8 km away; the genuine one in between
        if k % 2 == 1 and m.get_type() == "LOCAL_POSITION_NED":
            m.x += 8000.0
    _feed(core, 0.0, 200, mutate=junk)
    assert core.counters.reanchors == 0
    assert core.counters.rejected["implausible_speed"] == 100


def test_gate_keys_are_read_and_validated(paper_config):
    from dataclasses import replace
    cfg = replace(paper_config, sections={"bridge": {"gate_max_speed_m_s": 3.0,
                                                     "gate_reanchor_samples": 5,
                                                     "divergence_path_error_m": 40.0}})
    s = bridge_settings(cfg)
    assert s.gate.max_speed_m_s == 3.0 and s.gate.reanchor_samples == 5
    assert s.divergence_path_error_m == 40.0
    for bad in ({"gate_max_speed_m_s": -1.0}, {"gate_reanchor_samples": 0},
                {"gate_max_speed_kn": 3.0}):
        with pytest.raises(ConfigError):
            bridge_settings(replace(paper_config, sections={"bridge": bad}))


# ---- defect 7: divergence, overflow, exceptions ------------------------------------------

def test_a_diverged_state_is_recovered_and_reports_never_overflow(paper):
    core, logs = _core(paper)
    _feed(core, 0.0, 10)
    st = core.state
    core.state = st._replace(gamma=1e37, gamma_dot=1e33)  # as seen under load in issue 9
    out = _feed(core, 0.5, 5)
    assert core.counters.recoveries["absurd"] == 1
    assert abs(core.state.gamma_dot) <= paper.controller.gamma_dot_max
    for m in out:
        m.pack(mavlink.MAVLink(None))  # every outgoing message packs
    assert any("recovery" in line for line in logs)
    sps = _setpoints(out)
    assert sps and all(abs(v) <= 1000 for m in sps for v in (m.x, m.y, m.r))


def test_a_non_float32_report_is_skipped_and_counted(paper):
    core, _ = _core(paper)
    _feed(core, 0.0, 2)
    core.state = core.state._replace(gamma=1e39)  # finite in float64, not in float32
    core.control.next_report_t = -math.inf
    rec = core.last_record._replace(state=core.state)
    msgs = core.control.reports(rec, 100)
    assert core.counters.reports_skipped == 1 and len(msgs) == 1 + 1 + 4  # VG_VC skipped
    for m in msgs:
        m.pack(mavlink.MAVLink(None))


class _Exploding:
    """A controller stand-in whose every method raises (a bug deep in a step)."""

    def __getattr__(self, name):
        raise ZeroDivisionError("boom")


def test_an_exception_in_a_step_never_escapes_and_zeroes_thrust(paper):
    core, logs = _core(paper)
    _feed(core, 0.0, 5)
    good = core.ctrl
    core.ctrl = _Exploding()
    out = _feed(core, 0.25, 10)
    assert core.counters.step_errors["ZeroDivisionError"] >= 10  # one per step attempted
    assert sum("internal error" in line for line in logs) == 1  # once per kind
    zeros = _setpoints(out)
    assert zeros and all((m.x, m.y, m.r) == (0, 0, 0) for m in zeros)
    core.tick(0.8)  # tick keeps working
    core.ctrl = good
    out = _feed(core, 0.75, 3)
    assert core.counters.recoveries["step_error"] == 1
    assert any(m.x != 0 or m.y != 0 for m in _setpoints(out))


def test_a_path_error_beyond_the_bound_restores_old_estimates_and_freezes_adaptation(paper):
    core, logs = _core(paper, divergence_path_error_m=25.0)
    _feed(core, 0.0, 300)   # 15 s near the path: a snapshot at 10 s
    far = (XP[0] + 60.0, *XP[1:])
    _feed(core, 15.0, 1, xp=(XP[0] + 2.0, *XP[1:]))
    core.assembler.gate.reset()  # a real excursion (the gate would otherwise hold it)
    _feed(core, 15.05, 20, xp=far)
    assert core.counters.recoveries["path_error"] == 1
    assert core.control.diverged_episode and not core.last_record.adapted
    assert any("adaptation frozen" in line for line in logs)
    snap = [sn for sn in core.control.snapshots
            if sn.t_us is None or sn.t_us <= 15_050_000 - 10_000_000][-1]
    assert core.state.phi_hat == snap.phi_hat and core.state.vc_hat == snap.vc_hat
    core.assembler.gate.reset()
    _feed(core, 16.1, 3)
    assert not core.control.diverged_episode and any("adaptation resumed" in line for line in logs)


# ---- controller: sign-respecting bounds and the γ̇ bound ---------------------------------

def test_default_bounds_follow_the_sign_of_each_coefficient(paper):
    assert all(hi == 0.0 and lo < 0.0 for lo, hi in paper.controller.phi_hat_bounds)
    assert sign_bounds(paper.model) == ((-math.inf, 0.0),) * 4


def test_explicit_bounds_win_and_gamma_dot_max_is_validated():
    text = open("configs/paper.toml").read()
    cfg = loads(text, overrides=['controller.phi_hat_bounds."Y_|r|v"=[-1000, 1000]',
                                 "controller.gamma_dot_max_m_s=1.5"])
    assert cfg.scenario.controller.phi_hat_bounds[1] == (-1000.0, 1000.0)
    assert cfg.scenario.controller.gamma_dot_max == 1.5
    with pytest.raises(ConfigError, match="gamma_dot_max_m_s"):
        loads(text, overrides=["controller.gamma_dot_max_m_s=0.6"])  # sup v_d = 0.7


def test_gamma_dot_projection_stops_at_the_bound(paper):
    from dataclasses import replace

    from controller.adaptive import Measurement
    ctrl = paper.controller
    free = replace(ctrl, gamma_dot_max=math.inf)
    g = ctrl.gamma_dot_max
    x = ControllerState(0.0, g, (0.7, -0.7), paper.initial_controller_state.phi_hat)
    meas = Measurement((40.0, 500.0, math.pi / 2), (0.5, 0.0, 0.0))  # far ahead on the path
    assert free.evaluate(x.as_tuple(), meas).state_dot[1] > 0.0   # (21) would speed γ up
    assert ctrl.evaluate(x.as_tuple(), meas).state_dot[1] == 0.0  # projected
    inside = x._replace(gamma_dot=0.5 * g).as_tuple()
    assert ctrl.evaluate(inside, meas).state_dot == free.evaluate(inside, meas).state_dot
    _, nxt, _ = ctrl.step(x, meas, 0.05)
    assert nxt.gamma_dot == g


def test_position_source_global_still_gates(paper):
    core, _ = _core(paper, position_source=PositionSource.GLOBAL, origin=(38.7369, -9.1427),
                    velocity_source=VelocitySource.GROUND)
    veh = Wire(1, 1)
    from sim.wire.geodesy import geodetic_from_ned
    for k in range(10):
        t = 0.05 * k
        north = 30.0 if k != 5 else 9000.0
        lat, lon = geodetic_from_ned(north, 0.0, 38.7369, -9.1427)
        core.handle(veh(telemetry(XP, t)[0]), t)
        core.handle(veh(mavlink.MAVLink_global_position_int_message(
            round(t * 1000), round(lat * 1e7), round(lon * 1e7), 0, 0, 0, 0, 0, 0)), t)
    assert core.counters.rejected["implausible_speed"] == 1
