"""bridge/gcs/ (front end, parameters), the mission protocol (client and plant store), no
sockets."""

import math

import pytest
from mavwire import Wire, heartbeat, telemetry

from bridge.core.bridge import BridgeCore, BridgeSettings
from bridge.gcs import params as P
from bridge.gcs.frontend import HOLDING, RUNNING, STOPPED, WAITING, GcsFrontEnd, GcsSettings
from controller.adaptive import Measurement
from sim.mission_server import MissionServer
from sim.wire.mav import mavlink
from sim.wire.mission import (
    Mission,
    MissionDownload,
    item_to_msg,
    read_mission_file,
)

SETPOINT = {"SET_ACTUATOR_CONTROL_TARGET", "MANUAL_CONTROL", "RC_CHANNELS_OVERRIDE"}
VEH, GCS = Wire(1, 1), Wire(255, 190)
BRIDGE = Wire(1, 191)
ORIGIN = (38.7369, -9.1427)


def _front(paper, **gs):
    logs = []
    core = BridgeCore(paper.controller, paper.initial_controller_state,
                      BridgeSettings(encoder="actuator_control_target", origin=ORIGIN,
                                     system_id=1),  # BRIDGE below: 1/191
                      paper.model.tau_max, paper.control_rate_hz, log=logs.append)
    return GcsFrontEnd(core, GcsSettings(**gs), log=logs.append), logs


class Loop:
    """The paper's plant driven through a front end, at the control rate."""

    def __init__(self, paper, front, server=None):
        self.paper, self.front, self.server = paper, front, server
        self.xp = paper.initial_plant_state
        self.k = 0
        self.tau = (0.0, 0.0, 0.0)
        self.sent: list = []
        self.now = 0.0
        self.deliver(heartbeat())

    def deliver(self, msg, wire=VEH):
        out = self.front.handle(wire(msg), self.now)
        self._route(out)
        return out

    def _route(self, out):
        for m in out:
            m2 = BRIDGE(m)
            self.sent.append(m2)
            if self.server is not None and m2.get_type().startswith("MISSION_"):
                for r in self.server.handle(m2, self.now):
                    self._route(self.front.handle(VEH(r), self.now))

    def run(self, seconds):
        dt = 1.0 / self.paper.control_rate_hz
        n_sub = self.paper.plant_steps_per_control
        for _ in range(round(seconds / dt)):
            t = self.k * dt
            self.now = t
            self._route(self.front.tick(t))
            if self.server is not None:
                for r in self.server.tick(t):
                    self._route(self.front.handle(VEH(r), t))
            for m in telemetry(self.xp, t, self.paper.current_ned):
                out = self.front.handle(VEH(m), t)
                self._route(out)
                for s in out:
                    if s.get_type() == "SET_ACTUATOR_CONTROL_TARGET":
                        c = s.controls
                        self.tau = tuple(a * b for a, b in zip(
                            (c[3], c[4], c[2]), self.paper.model.tau_max, strict=True))
            for _ in range(n_sub):
                self.xp = self.paper.plant.rk4_step(self.xp, self.tau, dt / n_sub)
            self.k += 1

    def of_type(self, typ):
        return [m for m in self.sent if m.get_type() == typ]

    def texts(self, start=0):
        """STATUSTEXTs, chunks (same id) joined."""
        out, chunks = [], {}
        for m in self.sent[start:]:
            if m.get_type() != "STATUSTEXT":
                continue
            if m.id:
                chunks.setdefault(m.id, []).append(m.text)
            else:
                out.append(m.text)
        return out + ["".join(c) for c in chunks.values()]


def _set(name, value, comp=191):
    return mavlink.MAVLink_param_set_message(1, comp, name.encode(), value, P.REAL32)


def _cmd(command, p1=0.0, comp=191):
    return mavlink.MAVLink_command_long_message(1, comp, command, 0, p1, 0, 0, 0, 0, 0, 0)


# ---- parameters ---------------------------------------------------------------------------


def test_param_list_and_read(paper):
    front, _ = _front(paper)
    out = front.handle(GCS(mavlink.MAVLink_param_request_list_message(1, 191)), 0.0)
    vals = [BRIDGE(m) for m in out]
    assert [m.param_id for m in vals] == [d.name for d in P.DEFS]
    assert all(len(m.param_id) <= 16 and m.param_id.startswith("VG_") for m in vals)
    assert {m.param_count for m in vals} == {len(P.DEFS)}
    assert [m.param_index for m in vals] == list(range(len(P.DEFS)))
    by = {m.param_id: m.param_value for m in vals}
    assert by["VG_K2_U"] == 200.0 and by["VG_LAMBDA"] == pytest.approx(0.05)
    assert by["VG_ENABLE"] == 1.0
    out = front.handle(GCS(mavlink.MAVLink_param_request_read_message(
        1, 191, b"VG_BETA", -1)), 0.0)
    assert BRIDGE(out[0]).param_value == pytest.approx(0.01)
    out = front.handle(GCS(mavlink.MAVLink_param_request_read_message(1, 191, b"", 4)), 0.0)
    assert BRIDGE(out[0]).param_id == P.DEFS[4].name
    # addressed to the vehicle's component: not ours, no answer
    assert front.handle(GCS(mavlink.MAVLink_param_request_list_message(1, 1)), 0.0) == []


def test_param_set_changes_the_gain_between_steps(paper):
    front, logs = _front(paper)
    loop = Loop(paper, front)
    loop.run(2.0)
    out = loop.deliver(_set("VG_K2_U", 150.0), GCS)
    assert [BRIDGE(m).param_value for m in out if m.get_type() == "PARAM_VALUE"] == [150.0]
    assert front.core.ctrl.gains.K2 == (150.0, 200.0, 200.0)
    assert any("VG_K2_U = 150 applied" in line or "VG_K2_U = 150" in line for line in logs)
    # the next τ is the one of a controller with K2 = 150 at the same state
    rec_before = front.core.last_record
    loop.run(0.05)
    rec = front.core.last_record
    assert rec is not rec_before
    ev = front.core.ctrl.evaluate(rec.state.as_tuple(), rec.measurement)
    assert rec.tau_unsaturated == pytest.approx(ev.tau, rel=1e-12)
    from dataclasses import replace
    old = replace(front.core.ctrl, gains=replace(front.core.ctrl.gains, K2=(200.0,) * 3))
    assert old.evaluate(rec.state.as_tuple(), rec.measurement).tau[0] != pytest.approx(
        rec.tau_unsaturated[0], rel=1e-6)


@pytest.mark.parametrize("name, value", [
    ("VG_K2_U", -5.0), ("VG_K1_V", 0.0), ("VG_LAMBDA", math.nan), ("VG_BETA", math.inf),
    ("VG_K2_R", 1e9), ("VG_ENABLE", 0.5), ("VG_SPEED_SCL", 10.0), ("VG_TLM_TMO", 0.0),
])
def test_bad_param_values_are_refused_and_the_old_value_sent_back(paper, name, value):
    front, logs = _front(paper)
    before = dict(front.params.values)
    gains = front.core.ctrl.gains
    out = [BRIDGE(m) for m in front.handle(GCS(_set(name, value)), 0.0)]
    pv = [m for m in out if m.get_type() == "PARAM_VALUE"]
    assert len(pv) == 1 and pv[0].param_value == pytest.approx(before[name], rel=1e-6)
    assert any(m.get_type() == "STATUSTEXT" and "refused" in m.text for m in out)
    assert front.params.values == before and front.core.ctrl.gains == gains
    assert any("refused" in line for line in logs)


def test_setting_the_value_shown_changes_nothing(paper):
    """A GCS writing back the float32 it was shown (λ = 0.05 is not a float32) leaves the
    configured float64 gain alone."""
    front, logs = _front(paper)
    shown = BRIDGE(front.params.value_msg("VG_LAMBDA")).param_value
    front.handle(GCS(_set("VG_LAMBDA", shown)), 0.0)
    assert front.core.ctrl.gains.lam == 0.05
    assert not any("applied" in line for line in logs)


def test_param_set_of_an_unknown_name_or_another_component_is_ignored(paper):
    front, _ = _front(paper)
    assert front.handle(GCS(_set("VG_NOPE", 1.0)), 0.0) == []
    assert front.handle(GCS(_set("VG_K2_U", 150.0, comp=1)), 0.0) == []
    assert front.core.ctrl.gains.K2[0] == 200.0


def test_params_file_saved_and_read_back(paper, tmp_path):
    f = tmp_path / "vg.params"
    front, _ = _front(paper, params_file=str(f))
    front.handle(GCS(_set("VG_K1_R", 0.05)), 0.0)
    assert "VG_K1_R = " in f.read_text()
    front2, _ = _front(paper, params_file=str(f))
    assert front2.core.ctrl.gains.K1[2] == pytest.approx(0.05)
    f.write_text("VG_ENABLE = 0\n")
    front3, _ = _front(paper, params_file=str(f))
    assert front3.mode == STOPPED
    f.write_text("VG_K2_U = -3\n")
    with pytest.raises(P.ParamError, match="line 1: VG_K2_U = -3: must be within"):
        _front(paper, params_file=str(f))
    f.write_text("VG_BOGUS 3\n")
    with pytest.raises(P.ParamError, match="unknown parameter VG_BOGUS"):
        _front(paper, params_file=str(f))


# ---- commands and states ------------------------------------------------------------------


def _ack(out):
    acks = [BRIDGE(m) for m in out if m.get_type() == "COMMAND_ACK"]
    assert len(acks) == 1
    return acks[0]


def test_hold_keeps_gamma_resume_moves_it(paper):
    front, _ = _front(paper)
    loop = Loop(paper, front)
    loop.run(20.0)
    ack = _ack(loop.deliver(_cmd(mavlink.MAV_CMD_DO_PAUSE_CONTINUE, 0.0), GCS))
    assert ack.result == mavlink.MAV_RESULT_ACCEPTED and front.mode == HOLDING
    g = front.core.state.gamma
    loop.run(20.0)
    assert front.core.state.gamma == g and front.core.state.gamma_dot == 0.0
    assert front.core.ctrl.speed.evaluate(g) == (0.0, 0.0)
    ack = _ack(loop.deliver(_cmd(mavlink.MAV_CMD_DO_PAUSE_CONTINUE, 1.0), GCS))
    assert ack.result == mavlink.MAV_RESULT_ACCEPTED and front.mode == RUNNING
    loop.run(10.0)
    assert front.core.state.gamma > g + 2.0
    texts = loop.texts()
    assert any("holding" in t for t in texts) and any("running" in t for t in texts)


def test_stop_sends_zero_thrust_and_start_reseats_gamma(paper):
    front, _ = _front(paper)
    loop = Loop(paper, front)
    loop.run(5.0)
    ack = _ack(loop.deliver(_cmd(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0.0), GCS))
    assert ack.result == mavlink.MAV_RESULT_ACCEPTED and front.mode == STOPPED
    loop.run(0.1)  # the step into the first state after the change still adapts
    n = len(loop.sent)
    vc = front.core.state.vc_hat
    loop.run(5.0)
    sps = [m for m in loop.sent[n:] if m.get_type() in SETPOINT]
    assert sps and all(list(m.controls[:5]) == [0.0] * 5 for m in sps)
    assert front.core.state.vc_hat == vc  # adaptation frozen while stopped
    hb = [m for m in loop.sent[n:] if m.get_type() == "HEARTBEAT"]
    assert hb and all(m.system_status == mavlink.MAV_STATE_STANDBY and m.custom_mode == 1
                      for m in hb)
    assert hb[0].type == mavlink.MAV_TYPE_ONBOARD_CONTROLLER
    ack = _ack(loop.deliver(_cmd(mavlink.MAV_CMD_MISSION_START), GCS))
    assert ack.result == mavlink.MAV_RESULT_ACCEPTED and front.mode == RUNNING
    path = front.core.ctrl.path
    p = path.evaluate(front.core.state.gamma)
    x, y = front.core.last_record.measurement.eta[:2]
    best = min(math.hypot(path.evaluate(g).x - x, path.evaluate(g).y - y)
               for g in [i * 2 * math.pi * 40 / 4000 for i in range(4000)])
    assert math.hypot(p.x - x, p.y - y) == pytest.approx(best, abs=1e-3)  # nearest point
    assert any("stopped" in t for t in loop.texts())


def test_enable_parameter_stops_and_starts(paper):
    front, _ = _front(paper)
    front.handle(GCS(_set("VG_ENABLE", 0.0)), 0.0)
    assert front.mode == STOPPED
    front.handle(GCS(_set("VG_ENABLE", 1.0)), 0.0)
    assert front.mode == RUNNING


def test_unsupported_and_foreign_commands(paper):
    front, _ = _front(paper)
    ack = _ack(front.handle(GCS(_cmd(mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH)), 0.0))
    assert ack.result == mavlink.MAV_RESULT_UNSUPPORTED
    assert ack.target_system == 255 and ack.target_component == 190
    # for the vehicle's component: not ours (no ACK from the bridge)
    out = front.handle(GCS(_cmd(mavlink.MAV_CMD_DO_PAUSE_CONTINUE, 0.0, comp=1)), 0.0)
    assert not [m for m in out if m.get_type() == "COMMAND_ACK"]
    assert front.mode == RUNNING


# ---- the mission protocol -----------------------------------------------------------------


def _mission():
    from cli_helpers import ROOT
    return read_mission_file(ROOT / "configs" / "missions" / "loop6.plan")


def _upload(server, mission, drop=()):
    """A GCS uploading through the plant's store (items numbered from 0, home first)."""
    gcs = Wire(255, 190)
    items = mission.items
    out = server.handle(gcs(mavlink.MAVLink_mission_count_message(1, 1, len(items), 0)), 0.0)
    acks = []
    t = 0.0
    while out:
        nxt = []
        for m in out:
            m = VEH(m)
            if m.get_type() == "MISSION_REQUEST_INT":
                it = items[m.seq]
                nxt += server.handle(gcs(item_to_msg(it, 1, 1)), t)
            elif m.get_type() == "MISSION_ACK":
                acks.append(m.type)
        out = nxt
    return acks


def test_upload_then_download_returns_the_same_items():
    server = MissionServer(1, 1)
    m = _mission()
    assert _upload(server, m) == [0]
    dl = MissionDownload(1, 1)
    out = dl.start(0.0)
    while out:
        nxt = []
        for msg in out:
            for r in server.handle(BRIDGE(msg), 0.0):
                nxt += dl.handle(VEH(r), 0.0)
        out = nxt
    assert dl.state == "done"
    got = dl.mission.items
    assert [(i.seq, i.command, i.frame) for i in got] == [
        (i.seq, i.command, i.frame) for i in m.items]
    for a, b in zip(got, m.items, strict=True):
        assert (a.x, a.y) == pytest.approx((b.x, b.y), abs=2e-7)  # 1e-7 deg on the wire
        assert a.params[1] == pytest.approx(b.params[1])


def test_download_retries_lost_messages_and_gives_up_on_silence():
    server = MissionServer(1, 1)
    server.preload(_mission(), ORIGIN)
    dl = MissionDownload(1, 1, timeout_s=1.0, retries=5)
    sent = dl.start(0.0)
    lost = {0, 3, 4, 7}  # requests lost on the way (by order)
    k, t = 0, 0.0
    while dl.active and t < 60:
        nxt = []
        for msg in sent:
            k += 1
            if k - 1 in lost:
                continue
            for r in server.handle(BRIDGE(msg), t):
                nxt += dl.handle(VEH(r), t)
        t += 0.5
        sent = nxt + dl.tick(t)
    assert dl.state == "done" and len(dl.mission.items) == len(server.items)
    assert dl.retries_used >= 3
    # no answer at all: 1 + 5 requests, then failed and cancelled
    dl = MissionDownload(1, 1, timeout_s=1.0, retries=5)
    sent, n_req, t = dl.start(0.0), 1, 0.0
    while dl.active:
        t += 0.25
        out = dl.tick(t)
        n_req += sum(m.get_type() == "MISSION_REQUEST_LIST" for m in out)
        last = out
    assert dl.state == "failed" and n_req == 6 and "no MISSION_COUNT" in dl.error
    assert BRIDGE(last[-1]).type == 15  # MAV_MISSION_OPERATION_CANCELLED


def test_server_refuses_fence_and_unknown_sequence():
    server = MissionServer(1, 1)
    out = server.handle(GCS(mavlink.MAVLink_mission_count_message(1, 1, 3, 1)), 0.0)
    assert VEH(out[0]).type == mavlink.MAV_MISSION_UNSUPPORTED
    out = server.handle(GCS(mavlink.MAVLink_mission_request_int_message(1, 1, 5, 0)), 0.0)
    assert VEH(out[0]).type == mavlink.MAV_MISSION_INVALID_SEQUENCE


@pytest.mark.slow
def test_bridge_downloads_follows_and_replans(paper):
    server = MissionServer(1, 1)
    server.preload(_mission(), ORIGIN)
    front, logs = _front(paper, path_from="mission")
    assert front.mode == WAITING
    loop = Loop(paper, front, server)
    loop.run(60.0)
    assert front.mode == RUNNING and front.path.closed
    assert len(front.path.waypoint_gamma) == 6
    assert any("mission: 6 wp loop" in t for t in loop.texts())
    # MISSION_CURRENT every second with the same total (home excluded): no new download
    assert len(loop.of_type("MISSION_REQUEST_LIST")) == 1
    st = front.core.state
    # a new upload: a smaller hexagon; the bridge downloads again and re-seats γ
    from sim.wire import geodesy
    from sim.wire.mission import MissionItem
    pts = [(30, 0), (15, 26), (-15, 26), (-30, 0), (-15, -26), (15, -26), (30, 0)]
    items = [MissionItem(0, 16, 0, x=ORIGIN[0], y=ORIGIN[1])] + [
        MissionItem(k + 1, 16, 3, (0, 0, 0, 0), *geodesy.geodetic_from_ned(n, e, *ORIGIN))
        for k, (n, e) in enumerate(pts)]
    captured = []
    orig = front._download_finished

    def spy():
        before = front.core.state
        orig()
        captured.append((before, front.core.state))

    front.__dict__["_download_finished"] = spy
    _upload(server, Mission(items, home_item=True))
    n = len(loop.sent)
    loop.run(3.0)
    assert len(captured) == 1
    before, after = captured[0]
    assert (after.vc_hat, after.phi_hat, after.xi, after.chi) == (
        before.vc_hat, before.phi_hat, before.xi, before.chi)  # the learnt estimates kept
    assert any("new mission: 6 wp loop" in t for t in loop.texts(n))
    # the uploaded hexagon's legs (perimeter 180 m), its corners turned inside them
    got = [c for q in front.path.points for c in q]
    assert got == pytest.approx([c for q in pts[:-1] for c in q], abs=0.01)
    assert 0.9 * 180.0 < front.path.length < 180.0
    assert st.gamma != after.gamma
    p = front.path.evaluate(after.gamma)
    x, y = front.core.last_record.measurement.eta[:2]
    # re-seated at the nearest point of the new path
    best = min(math.hypot(front.path.evaluate(g).x - x, front.path.evaluate(g).y - y)
               for g in [i * front.path.length / 2000 for i in range(2000)])
    assert math.hypot(p.x - x, p.y - y) == pytest.approx(best, abs=0.1)  # moved < 3 s


def test_a_bad_mission_is_refused_and_nothing_moves(paper):
    server = MissionServer(1, 1)
    from sim.wire.mission import MissionItem
    server.preload(Mission([MissionItem(0, 16, 3, x=ORIGIN[0], y=ORIGIN[1] + 1e-4)]), ORIGIN)
    front, _ = _front(paper, path_from="mission")
    loop = Loop(paper, front, server)
    loop.run(5.0)
    assert front.mode == WAITING
    assert any("mission refused" in t and "two usable" in t for t in loop.texts())
    sps = loop.of_type("SET_ACTUATOR_CONTROL_TARGET")
    assert sps and all(list(m.controls[:5]) == [0.0] * 5 for m in sps)
    ack = _ack(loop.deliver(_cmd(mavlink.MAV_CMD_MISSION_START), GCS))
    assert ack.result == mavlink.MAV_RESULT_DENIED


def test_measurement_type_is_what_the_core_uses(paper):
    assert Measurement is not None


@pytest.mark.parametrize("shape", ["legs", "spline"])
def test_a_downloaded_mission_is_built_as_the_configs_own_mission_file(shape):
    """configs/loop6.toml's [path] (a mission file) with --path-from mission and the
    corners' turn radius set to 15 m: the mission the bridge downloads from the vehicle is
    built with the same [path] settings (shape, turn radius) as the file was, not with the
    defaults (legs with 10 m turns)."""
    from pathlib import Path

    from bridge.daemon.loop import bridge_settings
    from bridge.gcs import frontend as gcs
    from controller.legs import LegPath
    from controller.spline import WaypointPath
    from sim.config import load
    from sim.wire.mission import MissionPathOptions, mission_path

    cfg = load(Path(__file__).parent.parent / "configs" / "loop6.toml",
               overrides=[f'path.shape="{shape}"', "path.turn_radius_m=15.0",
                          'gcs.path_from="mission"'])
    sc = cfg.scenario
    core = BridgeCore(sc.controller, sc.initial_controller_state, bridge_settings(cfg),
                      sc.model.tau_max, sc.control_rate_hz)
    front = gcs.wrap(core, cfg)
    mission = read_mission_file(sc.controller.path.mission_file)
    server = MissionServer(1, 1)
    server.preload(mission, cfg.origin)
    Loop(sc, front, server).run(20.0)
    assert front.mode == RUNNING
    kind = WaypointPath if shape == "spline" else LegPath
    assert isinstance(front.path, kind) and isinstance(sc.controller.path, kind)
    # the file's path and the downloaded one: the same curve (length to a few cm; the
    # defaults' 10 m turns would make the legs' loop longer by metres)
    assert front.path.length == pytest.approx(sc.controller.path.length, abs=0.05)
    default, _, _ = mission_path(mission, cfg.origin, MissionPathOptions(shape=shape))
    if shape == "legs":
        assert abs(default.length - front.path.length) > 1.0
