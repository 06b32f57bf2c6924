"""The vehicle supervisor (bridge/core/autopilot.py), alone and inside BridgeCore, without sockets.

The messages imitate ArduSub's as the firmware sends them (ids, type 12, autopilot 3,
MANUAL = custom mode 19, base_mode bits), recorded in tests/test_ardupilot.py."""

from collections import Counter

import pytest
from mavwire import Wire, telemetry

from bridge.core.autopilot import SupervisorSettings, VehicleSupervisor, firmware_version
from bridge.core.bridge import BridgeCore, BridgeSettings, VelocitySource
from sim.wire.mav import mavlink

ARMED = mavlink.MAV_MODE_FLAG_SAFETY_ARMED
CUSTOM = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
SETPOINT = {"MANUAL_CONTROL", "RC_CHANNELS_OVERRIDE", "SET_ACTUATOR_CONTROL_TARGET"}


def sub_heartbeat(armed=False, mode=19, autopilot=mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA):
    base = CUSTOM | (ARMED if armed else 0) | mavlink.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
    return mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_SUBMARINE, autopilot, base, mode,
                                             mavlink.MAV_STATE_ACTIVE if armed else
                                             mavlink.MAV_STATE_STANDBY, 3)


def _sup(**kw):
    logs = []
    sup = VehicleSupervisor(SupervisorSettings(**kw), vehicle_system_id=1,
                            vehicle_component_id=1, system_id=255, log=logs.append)
    return sup, logs


def _types(msgs):
    return [m.get_type() for m in msgs]


def _arm_commands(msgs):
    return [m for m in msgs if m.get_type() == "COMMAND_LONG"
            and m.command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM]


def test_ardupilot_is_gated_and_the_bridge_never_arms_by_default():
    sup, logs = _sup()
    veh = Wire(1, 1)
    assert sup.may_command  # nothing known yet: no gate
    out = sup.handle(veh(sub_heartbeat()), 0.0)
    assert sup.gated and not sup.may_command
    assert "PARAM_REQUEST_READ" in _types(out)
    sent = []
    for k in range(100):  # 100 s of waiting
        sent += sup.tick(float(k))
        sent += sup.handle(veh(sub_heartbeat()), float(k))
    assert not _arm_commands(sent) and "SET_MODE" not in _types(sent)
    assert not sup.may_command
    assert any("waiting for the operator: armed" in line and "never arms" in line
               for line in logs)
    sup.handle(veh(sub_heartbeat(armed=True, mode=2)), 101.0)  # armed, ALT_HOLD
    assert not sup.may_command
    sup.handle(veh(sub_heartbeat(armed=True, mode=19)), 102.0)
    assert sup.may_command and sup.engagements == 1


def test_arm_and_mode_are_done_once_and_never_against_the_operator():
    sup, logs = _sup(arm=True, mode="MANUAL")
    veh = Wire(1, 1)
    sup.handle(veh(sub_heartbeat(mode=0)), 0.0)  # disarmed, STABILIZE
    out = sup.tick(0.0)
    modes = [m for m in out if m.get_type() == "SET_MODE"]
    assert len(modes) == 1 and modes[0].custom_mode == 19 and not _arm_commands(out)
    sup.handle(veh(sub_heartbeat(mode=19)), 0.5)
    out = sup.tick(1.0)
    assert len(_arm_commands(out)) == 1 and _arm_commands(out)[0].param1 == 1
    sup.handle(veh(sub_heartbeat(armed=True)), 1.5)
    assert sup.may_command
    # the operator disarms: the bridge stops and does not arm again, however long it waits
    sup.handle(veh(sub_heartbeat(armed=False)), 2.0)
    assert not sup.may_command and sup.released == 1
    later = []
    for k in range(3, 60):
        later += sup.tick(float(k))
    assert not _arm_commands(later) and "SET_MODE" not in _types(later)
    assert any("waiting for the operator" in line for line in logs)
    sup.handle(veh(sub_heartbeat(armed=True)), 60.0)
    assert sup.may_command and sup.engagements == 2
    assert any("control handed back" in line for line in logs)


def test_a_generic_autopilot_has_no_gate():
    sup, _ = _sup()
    out = sup.handle(Wire(1, 1)(sub_heartbeat(autopilot=mavlink.MAV_AUTOPILOT_GENERIC)), 0.0)
    assert not sup.gated and sup.may_command and out == [] and sup.tick(1.0) == []


def test_identification_from_autopilot_version_and_the_gcs_id():
    sup, logs = _sup()
    veh = Wire(1, 1)
    sup.handle(veh(sub_heartbeat()), 0.0)
    out = sup.tick(0.0)
    req = [m for m in out if m.get_type() == "COMMAND_LONG"]
    assert req[0].command == mavlink.MAV_CMD_REQUEST_MESSAGE
    assert req[0].param1 == mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION
    ver = mavlink.MAVLink_autopilot_version_message(
        63975, 67567616, 0, 0, 0, list(b"2598e9d4"), [0] * 8, [0] * 8, 0, 0, 0, [0] * 18)
    sup.handle(veh(ver), 0.1)
    assert sup.version == "4.7.0-dev" and any("2598e9d4" in line for line in logs)
    sup.handle(veh(mavlink.MAVLink_param_value_message(b"MAV_GCS_SYSID", 200.0, 4, 1, 0)), 0.2)
    assert sup.gcs_sysid == 200
    assert any("only from system 200" in line and "system_id = 200" in line for line in logs)


@pytest.mark.parametrize("sw, text", [(0x04070000, "4.7.0-dev"), (0x040600FF, "4.6.0"),
                                      (0x04050380, "4.5.3-beta")])
def test_firmware_version_decoding(sw, text):
    assert firmware_version(sw) == text


def _servo(t_s, pwm):
    return mavlink.MAVLink_servo_output_raw_message(round(t_s * 1e6), 0, *([pwm] * 8))


def test_unmoved_outputs_under_a_real_command_are_reported_once():
    sup, logs = _sup()
    veh = Wire(1, 1)
    sup.handle(veh(sub_heartbeat(armed=True)), 0.0)
    sup.note_command((0.5, 0.0, 0.0))
    for k in range(25):  # 5 Hz, 5 s of vehicle time, outputs at neutral
        sup.handle(veh(_servo(k * 0.2, 1500)), 0.0)
    assert sup.ignored
    assert sum("ignores our setpoints" in line for line in logs) == 1
    assert any("system 255" in line for line in logs)


def test_moving_outputs_or_a_small_command_are_not_reported():
    sup, logs = _sup()
    veh = Wire(1, 1)
    sup.handle(veh(sub_heartbeat(armed=True)), 0.0)
    sup.note_command((0.05, 0.0, 0.0))  # too small to be sure it moves anything
    for k in range(25):
        sup.handle(veh(_servo(k * 0.2, 1500)), 0.0)
    assert not sup.ignored
    sup.note_command((0.5, 0.0, 0.0))
    sup.handle(veh(_servo(5.2, 1600)), 0.0)
    assert sup.followed and not sup.ignored


def test_a_stream_below_half_its_rate_falls_back_to_request_data_stream():
    received = Counter()
    logs = []
    sup = VehicleSupervisor(SupervisorSettings(), vehicle_system_id=1, vehicle_component_id=1,
                            system_id=255, received=received, log=logs.append,
                            streams=[(mavlink.MAVLINK_MSG_ID_ATTITUDE, "ATTITUDE", 10.0),
                                     (mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
                                      "LOCAL_POSITION_NED", 10.0)])
    veh = Wire(1, 1)
    out = []
    for k in range(12):  # one heartbeat per vehicle second
        received["ATTITUDE"] += 10
        received["LOCAL_POSITION_NED"] += 2 if k > 0 else 0
        out += sup.handle(veh(sub_heartbeat()), float(k))
    rds = [m for m in out if m.get_type() == "REQUEST_DATA_STREAM"]
    assert [m.req_stream_id for m in rds] == [mavlink.MAV_DATA_STREAM_POSITION]
    assert rds[0].req_message_rate == 10 and rds[0].start_stop == 1
    assert sup.fallbacks == ["LOCAL_POSITION_NED"]
    assert any("ATTITUDE: 10.0 Hz received" in line for line in logs)


# ---- inside BridgeCore ----------------------------------------------------------------------

def _core(scn, **vehicle):
    logs = []
    s = BridgeSettings(velocity_source=VelocitySource.GROUND, system_id=255,
                       vehicle=SupervisorSettings(**vehicle))
    return BridgeCore(scn.controller, scn.initial_controller_state, s, scn.model.tau_max,
                      scn.control_rate_hz, log=logs.append), logs


def _run(core, veh, xp, t0, t1, hb, dt=0.05):
    """Telemetry every dt and a heartbeat hb(t) each second; every message the core sends."""
    out = []
    k0, k1 = round(t0 / dt), round(t1 / dt)
    for k in range(k0, k1):
        t = k * dt
        if k % round(1 / dt) == 0:
            out += [(t, m) for m in core.handle(veh(hb(t)), t)]
        for m in telemetry(xp, t)[:2]:
            out += [(t, m) for m in core.handle(veh(m), t)]
        out += [(t, m) for m in core.tick(t)]
    return out


def test_core_commands_only_while_engaged_zeroes_once_and_holds_its_state(paper):
    core, logs = _core(paper)
    veh = Wire(1, 1)
    xp = paper.initial_plant_state

    def hb(armed):
        return lambda t: sub_heartbeat(armed=armed)

    sent = _run(core, veh, xp, 0.0, 5.0, hb(False))
    assert not [m for _, m in sent if m.get_type() in SETPOINT]
    assert core.counters.steps == 0 and core.counters.stale_events == 0
    sent = _run(core, veh, xp, 5.0, 10.0, hb(True))
    sps = [m for _, m in sent if m.get_type() in SETPOINT]
    assert len(sps) >= 0.9 * 5 * paper.control_rate_hz
    assert any(m.x != 0 or m.y != 0 or m.r != 0 for m in sps)
    records = []
    core.on_step = records.append
    before = core.last_record
    steps = core.counters.steps
    sent = _run(core, veh, xp, 10.0, 20.0, hb(False))  # the operator disarms
    sps = [m for _, m in sent if m.get_type() in SETPOINT]
    assert len(sps) == 1 and (sps[0].x, sps[0].y, sps[0].r) == (0, 0, 0)  # once, then silence
    assert core.counters.steps == steps and core.counters.stale_events == 0 and not records
    assert core.shutdown(20.0) == []  # no zeros over the operator's own input
    sent = _run(core, veh, xp, 20.0, 22.0, hb(True))  # handed back
    assert any(m.get_type() in SETPOINT for _, m in sent)
    # the first step after the hand-back starts from the state held at the release
    first = records[0]
    assert first.t_us > before.t_us + 9_000_000
    assert first.state == before.state and not first.adapted
    assert records[1].adapted
    assert any("commands stopped" in line for line in logs)
    assert any("control handed back" in line for line in logs)


def test_the_start_of_control_far_off_the_path_adapts_a_later_hand_back_freezes(paper):
    """The resume dead zone is for a resume: the first arming of a run whose vessel starts
    far off its path is the law's own approach, adapted through; a hand-back far off after
    commanding on the path is a resume, frozen."""
    core, logs = _core(paper)
    veh = Wire(1, 1)
    xp = paper.initial_plant_state
    records = []
    core.on_step = records.append
    _run(core, veh, xp, 0.0, 3.0, lambda t: sub_heartbeat(armed=False))
    _run(core, veh, xp, 3.0, 9.0, lambda t: sub_heartbeat(armed=True))
    assert records and records[0].pos_err_m > 1.0  # far off at the start
    assert core.counters.recoveries["resume"] == 0
    assert all(rec.adapted for rec in records[1:])
    pt = core.st.controller.path.evaluate(core.state.gamma)  # then on its path a while
    on = (pt.x, pt.y, pt.psi, 0.5, 0.0, 0.0)
    _run(core, veh, on, 9.0, 10.0, lambda t: sub_heartbeat(armed=True))
    off = (pt.x + 8.0, pt.y, pt.psi, 0.5, 0.0, 0.0)  # the operator holds it, it drifts
    _run(core, veh, off, 10.0, 12.0, lambda t: sub_heartbeat(armed=False))
    n = len(records)
    _run(core, veh, off, 12.0, 13.0, lambda t: sub_heartbeat(armed=True))
    assert core.counters.recoveries["resume"] == 1
    assert len(records) > n and not any(rec.adapted for rec in records[n:])


def test_core_with_the_bundled_plant_heartbeat_is_not_gated(paper):
    core, _ = _core(paper)
    veh = Wire(1, 1)
    hb = mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_SURFACE_BOAT,
                                           mavlink.MAV_AUTOPILOT_GENERIC, 0, 0,
                                           mavlink.MAV_STATE_ACTIVE, 3)
    sent = _run(core, veh, paper.initial_plant_state, 0.0, 2.0, lambda t: hb)
    assert any(m.get_type() in SETPOINT for _, m in sent)
    assert not [m for _, m in sent if m.get_type() in ("PARAM_REQUEST_READ", "SET_MODE")]
    assert len(core.shutdown(2.0)) == 3


def test_answers_to_another_client_are_not_taken_for_ours():
    logs = []
    sup = VehicleSupervisor(SupervisorSettings(arm=True), vehicle_system_id=1,
                            vehicle_component_id=1, system_id=255, component_id=191,
                            log=logs.append)
    veh = Wire(1, 1)
    sup.handle(veh(sub_heartbeat()), 0.0)
    refused = mavlink.MAV_RESULT_FAILED
    ack = mavlink.MAVLink_command_ack_message
    sup.handle(veh(ack(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, refused, 0, 0, 255, 190)), 0.1)
    assert not any("arming refused" in line for line in logs)  # the operator's (190)
    sup.handle(veh(ack(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, refused, 0, 0, 255, 191)), 0.2)
    assert any("arming refused: MAV_RESULT_FAILED" in line for line in logs)


def test_the_observer_starts_with_the_first_step_not_on_the_pre_arm_telemetry(paper):
    """ArduPilot's GLOBAL_POSITION_INT moves with the vessel but reads zero velocity until
    its EKF has an origin. Fed to the observer before the operator hands control over, that
    left ν̂_r 0.54 m/s off at the first step (the firmware run's 6-7 m start). The observer
    must start with the first step: the first command after arming is the one a bridge
    that never saw the disarmed period sends."""
    current = (1.0, -1.0)
    x0 = paper.initial_plant_state

    def at(t):  # drifting with the current at nu_r = 0 (the plant before its release)
        return (x0[0] + current[0] * t, x0[1] + current[1] * t, *x0[2:])

    def feed(core, t0, t1, armed, zero_velocity):
        veh = Wire(1, 1)
        records = []
        core.on_step = records.append
        for k in range(round(t0 / 0.05), round(t1 / 0.05)):
            t = k * 0.05
            if k % 20 == 0:
                core.handle(veh(sub_heartbeat(armed=armed)), t)
            att, pos = telemetry(at(t), t, current)[:2]
            if zero_velocity:
                pos.vx = pos.vy = 0.0
            core.handle(veh(att), t)
            core.handle(veh(pos), t)
            core.tick(t)
        return records

    def observer_core():
        s = BridgeSettings(velocity_source=VelocitySource.OBSERVER, system_id=255,
                           encoder="rc_override", vehicle=SupervisorSettings())
        return BridgeCore(paper.controller, paper.initial_controller_state, s,
                          paper.model.tau_max, paper.control_rate_hz)

    core = observer_core()
    assert feed(core, 0.0, 10.0, armed=False, zero_velocity=True) == []
    assert not core.estimator.started
    first = feed(core, 10.0, 11.0, armed=True, zero_velocity=False)
    fresh = observer_core()
    fresh.handle(Wire(1, 1)(sub_heartbeat(armed=False)), 9.0)  # known as ArduPilot
    ref = feed(fresh, 10.0, 11.0, armed=True, zero_velocity=False)
    assert first and len(first) == len(ref)
    assert first[0].measurement == ref[0].measurement and first[-1].tau == ref[-1].tau


@pytest.mark.parametrize("arm", [False, True])
def test_a_rebooted_vehicle_is_identified_again_and_armed_again_only_with_arm(arm):
    sup, logs = _sup(arm=arm, mode="MANUAL" if arm else None)
    veh = Wire(1, 1)
    sup.handle(veh(sub_heartbeat(armed=True)), 0.0)
    assert sup.may_command
    out = sup.rebooted()
    asked = {m.param1 for m in out if m.get_type() == "COMMAND_LONG"}
    assert float(mavlink.MAVLINK_MSG_ID_GPS_RAW_INT) in asked
    assert "PARAM_REQUEST_READ" in _types(out) and sup.version is None
    sent = []
    for k in range(1, 10):   # the new boot: disarmed
        sent += sup.handle(veh(sub_heartbeat(armed=False)), float(k))
        sent += sup.tick(float(k))
    assert not sup.may_command
    assert bool(_arm_commands(sent)) == arm
    assert any("vehicle rebooted: identifying it again" in line for line in logs)
    assert any(("--arm: it will be armed again" if arm else "not arming it") in line
               for line in logs)


def test_a_heartbeat_after_seconds_of_silence_asks_for_the_streams_again():
    sup, logs = _sup()
    veh = Wire(1, 1)
    sup.handle(veh(sub_heartbeat(armed=True)), 0.0)
    out = sup.handle(veh(sub_heartbeat(armed=True)), 1.0)
    assert not sup.reheard and "PARAM_REQUEST_READ" not in _types(out)
    out = sup.handle(veh(sub_heartbeat(armed=True)), 5.0)   # 4 s of silence
    assert sup.reheard and "PARAM_REQUEST_READ" in _types(out)
    assert any("heard again after 4.0 s of silence" in line for line in logs)


def test_heartbeats_without_the_streams_ask_for_them_again():
    """A reboot quicker than REHEARD_AFTER_S (SITL at a speedup) streams nothing: three
    vehicle heartbeats in a row without any of our streams ask for them again; a stream
    between the beats does not."""
    from collections import Counter

    from bridge.core.autopilot import STREAMLESS_BEATS
    received = Counter()
    logs = []
    sup = VehicleSupervisor(SupervisorSettings(), vehicle_system_id=1, vehicle_component_id=1,
                            system_id=255, log=logs.append, received=received,
                            streams=[(mavlink.MAVLINK_MSG_ID_ATTITUDE, "ATTITUDE", 20.0)])
    veh = Wire(1, 1)
    t = 0.0
    sup.handle(veh(sub_heartbeat(armed=True)), t)   # the first: identified
    for _ in range(10):   # streaming: never asked again
        received["ATTITUDE"] += 20
        t += 0.1
        out = sup.handle(veh(sub_heartbeat(armed=True)), t)
        assert not sup.reheard and "PARAM_REQUEST_READ" not in _types(out)
    asked = []
    for _ in range(STREAMLESS_BEATS):   # the streams gone, beats 0.1 s apart (wall)
        t += 0.1
        out = sup.handle(veh(sub_heartbeat(armed=True)), t)
        asked.append("PARAM_REQUEST_READ" in _types(out))
    assert asked == [False] * (STREAMLESS_BEATS - 1) + [True] and sup.reheard
    assert any("heartbeats without any of its streams" in line for line in logs)


def test_the_ignored_watch_forgets_the_command_of_before_a_disarm():
    """Commanding 37 %, then disarmed (a reboot), armed again with no setpoint sent yet
    (no position: nothing to steer on): neutral outputs are no sign of being ignored."""
    sup, logs = _sup()
    veh = Wire(1, 1)
    sup.handle(veh(sub_heartbeat(armed=True)), 0.0)
    sup.note_command((0.37, 0.0, 0.0))
    sup.handle(veh(sub_heartbeat(armed=False)), 1.0)
    sup.handle(veh(sub_heartbeat(armed=True)), 2.0)
    assert sup.engaged
    for k in range(40):   # 4 s of neutral outputs, no setpoint since the re-arming
        sup.handle(veh(mavlink.MAVLink_servo_output_raw_message(
            int(2e6 + k * 1e5), 0, *([1500] * 8))), 2.0 + 0.1 * k)
    assert not sup.ignored
    assert not any("ignores our setpoints" in line for line in logs)
