"""A vehicle reboot seen within a second of the new boot's first heartbeat (issue 25).

The peer is a scripted autopilot written here, sharing no code with the bundled plant: it
behaves as ArduSub SITL did in the harness's runs (benchmarks/firmware_faults.py) — it
streams only what SET_MESSAGE_INTERVAL asked for, boots disarmed, streams nothing after a
reboot until asked again, sends GLOBAL_POSITION_INT only once its EKF has a position (about
40 s after boot), and answers MAV_CMD_REQUEST_MESSAGE for SYSTEM_TIME with its own clock.
Time runs 20× faster than the wall clock given to the core, as SITL at --speedup 20.
"""

import math

from mavwire import Wire

from bridge.core.autopilot import SupervisorSettings
from bridge.core.bridge import BridgeCore, BridgeSettings, PositionSource, VelocitySource
from sim.wire.mav import mavlink

SPEEDUP = 20.0
REBOOTED = "vesselguide: vehicle rebooted, not arming it"


class ScriptedAutopilot:
    """Just enough of ArduSub for the bridge's supervisor: heartbeats at 1 Hz of its clock,
    the streams asked for, SYSTEM_TIME on request, a reboot."""

    def __init__(self, *, answers_clock=True, position_after_s=40.0):
        self.wire = Wire(1, 1)
        self.answers_clock = answers_clock
        self.position_after_s = position_after_s
        self.t = 0.0               # elapsed time of the run [s] (the wall clock × SPEEDUP)
        self.boot_at = -300.0      # self.t at this boot (up for 300 s when the run starts)
        self.up_at = 0.0           # self.t from which it sends (a reboot is gone meanwhile)
        self.armed = True
        self.intervals: dict[int, float] = {}
        self._next: dict[int, float] = {}
        self._next_heartbeat = 0.0
        self.heartbeats_of_boot = 0   # heartbeats sent by this boot
        self.boots = 1

    # the clock of this boot [ms]
    def millis(self) -> int:
        return round((self.t - self.boot_at) * 1e3)

    def reboot(self, gone_s=1.8):
        self.boots += 1
        self.up_at = self.t + gone_s
        self.boot_at = self.t + gone_s - 0.5   # its clock starts before it sends
        self.armed = False
        self.intervals.clear()
        self._next.clear()
        self._next_heartbeat = self.up_at
        self.heartbeats_of_boot = 0

    def _heartbeat(self):
        base = (mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
                | mavlink.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
                | (mavlink.MAV_MODE_FLAG_SAFETY_ARMED if self.armed else 0))
        return mavlink.MAVLink_heartbeat_message(
            mavlink.MAV_TYPE_SUBMARINE, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, base, 19,
            mavlink.MAV_STATE_ACTIVE if self.armed else mavlink.MAV_STATE_STANDBY, 3)

    def _stream(self, mid):
        ms = self.millis()
        if mid == mavlink.MAVLINK_MSG_ID_ATTITUDE:
            return mavlink.MAVLink_attitude_message(ms, 0.0, 0.0, 0.3, 0.0, 0.0, 0.0)
        if mid == mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT:
            if self.t - self.boot_at < self.position_after_s and self.boots > 1:
                return None   # the new boot's EKF has no position yet
            return mavlink.MAVLink_global_position_int_message(
                ms, 383_000_000, -94_000_000, 0, 0, 50, 20, 0, 3000)
        return None

    def advance(self, dt_s: float) -> list:
        """dt_s of its time: what it sends meanwhile (parsed, as the bridge receives it)."""
        out = []
        end = self.t + dt_s
        while self.t < end - 1e-12:
            self.t = min(end, self.t + 0.01)
            if self.t < self.up_at:
                continue
            if self.t >= self._next_heartbeat:
                self._next_heartbeat += 1.0
                self.heartbeats_of_boot += 1
                out.append(self._heartbeat())
            for mid, interval in self.intervals.items():
                if self.t >= self._next.get(mid, 0.0):
                    self._next[mid] = self.t + interval
                    m = self._stream(mid)
                    if m is not None:
                        out.append(m)
        return [self.wire(m) for m in out]

    def receive(self, msgs) -> list:
        """The bridge's messages: SET_MESSAGE_INTERVAL, REQUEST_MESSAGE (acked)."""
        out = []
        if self.t < self.up_at:
            return out   # gone: lost
        for m in msgs:
            if m.get_type() != "COMMAND_LONG":
                continue
            result = mavlink.MAV_RESULT_ACCEPTED
            if m.command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
                self.intervals[int(m.param1)] = m.param2 / 1e6
            elif m.command == mavlink.MAV_CMD_REQUEST_MESSAGE:
                if int(m.param1) == mavlink.MAVLINK_MSG_ID_SYSTEM_TIME and self.answers_clock:
                    out.append(mavlink.MAVLink_system_time_message(0, self.millis()))
                elif int(m.param1) != mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
                    result = mavlink.MAV_RESULT_UNSUPPORTED
            out.append(mavlink.MAVLink_command_ack_message(
                m.command, result, 0, 0, 255, mavlink.MAV_COMP_ID_ONBOARD_COMPUTER))
        return [self.wire(m) for m in out]


def _run(paper, peer, until_s, core=None, logs=None, texts=None, step_s=0.01):
    """Run peer and core together until the peer's run time until_s; returns the core."""
    if core is None:
        s = BridgeSettings(velocity_source=VelocitySource.OBSERVER,
                           position_source=PositionSource.GLOBAL, system_id=255,
                           encoder="rc_override", vehicle=SupervisorSettings())
        core = BridgeCore(paper.controller, paper.initial_controller_state, s,
                          paper.model.tau_max, paper.control_rate_hz,
                          log=(logs.append if logs is not None else (lambda line: None)))
    while peer.t < until_s - 1e-9:
        now = 100.0 + peer.t / SPEEDUP
        sent = core.tick(now)
        for m in peer.advance(step_s):
            sent += core.handle(m, now)
        for m in sent:
            if m.get_type() == "STATUSTEXT" and texts is not None:
                texts.append((peer.t, m.text if isinstance(m.text, str) else m.text.decode()))
        replies = peer.receive(sent)
        while replies:   # the answers, at once (loopback)
            more = []
            for m in replies:
                more += core.handle(m, now)
            for m in more:
                if m.get_type() == "STATUSTEXT" and texts is not None:
                    texts.append((peer.t, m.text if isinstance(m.text, str)
                                  else m.text.decode()))
            replies = peer.receive(more)
    return core


def _first(texts, text, after=-math.inf):
    return next((t for t, x in texts if x == text and t >= after), None)


def _reboot_run(paper, **peer_kw):
    peer = ScriptedAutopilot(**peer_kw)
    logs, texts = [], []
    core = _run(paper, peer, 20.0, logs=logs, texts=texts)
    assert peer.intervals and core.counters.received["ATTITUDE"] > 100   # streaming
    assert core.vehicle.engaged
    peer.reboot()
    first_beat = peer.up_at   # the new boot's first heartbeat (its run time)
    _run(paper, peer, 75.0, core=core, logs=logs, texts=texts)
    return core, peer, logs, texts, first_beat


def test_a_reboot_is_confirmed_within_a_second_of_the_new_boots_first_heartbeat(paper):
    core, peer, logs, texts, first_beat = _reboot_run(paper)
    t = _first(texts, REBOOTED)
    assert t is not None, texts
    assert t - first_beat <= 1.0, (t - first_beat, texts)
    assert core.counters.reboots == 1 and core.counters.clock_back >= 1
    assert any("SYSTEM_TIME" in line for line in logs)
    assert not core.vehicle.engaged   # never armed by the bridge
    # the new boot was asked for its streams again
    assert mavlink.MAVLINK_MSG_ID_ATTITUDE in peer.intervals


def test_without_the_vehicle_clock_the_reboot_waits_for_a_second_stream(paper):
    """The same reboot with a vehicle that refuses SYSTEM_TIME: the reboot is confirmed
    only once a second stream (the position, ~40 s on) is back — what the clock saves."""
    core, peer, logs, texts, first_beat = _reboot_run(paper, answers_clock=False)
    t = _first(texts, REBOOTED)
    assert t is not None and t - first_beat > 30.0, (t, first_beat)
    assert any("refused SYSTEM_TIME" in line for line in logs)
    assert core.counters.reboots == 1


def test_forged_vehicle_clocks_alone_never_confirm_a_reboot(paper):
    """A forger sending SYSTEM_TIMEs near 0 (its own consistent clock) while the genuine
    vehicle streams on, disarmed: evidence on one stream only, never a reboot."""
    peer = ScriptedAutopilot()
    peer.armed = False
    logs = []
    core = _run(paper, peer, 20.0, logs=logs)
    wire = Wire(1, 1)   # the vehicle's ids: forged
    for k in range(20):
        forged = wire(mavlink.MAVLink_system_time_message(0, 500 + 100 * k))
        now = 100.0 + peer.t / SPEEDUP
        core.handle(forged, now)
        _run(paper, peer, peer.t + 0.1, core=core)
    assert core.counters.clock_back >= 1
    assert core.counters.reboots == 0
    assert core.counters.received["ATTITUDE"] > 300   # the genuine streams went on


def test_a_forged_clock_and_one_forged_attitude_do_not_confirm_a_reboot(paper):
    peer = ScriptedAutopilot()
    core = _run(paper, peer, 20.0)
    wire = Wire(1, 1)
    now = 100.0 + peer.t / SPEEDUP
    core.handle(wire(mavlink.MAVLink_system_time_message(0, 1000)), now)
    core.handle(wire(mavlink.MAVLink_attitude_message(1020, 0.0, 0.0, 0.3, 0.0, 0.0, 0.0)),
                now)
    _run(paper, peer, 30.0, core=core)
    assert core.counters.reboots == 0
