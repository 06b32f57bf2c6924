"""Replay of the ground-station side of a run (issue 13): the mission the bridge downloaded
(``replay --path-from mission``), a mission FILE, and the parameter changes and commands
a ground station sent mid-run, each applied at the control step the live bridge applied
it, so that ``--check`` reproduces every recorded setpoint."""

import json
import re
import socket
import threading

import pytest
from cli_helpers import ROOT, explain, run_cli
from mavwire import Wire
from procs import Proc
from tlogtools import header, packets, write

from bridge.core.bridge import BridgeCore, BridgeSettings
from bridge.gcs import params as P
from bridge.gcs.frontend import WAITING, GcsFrontEnd, GcsSettings
from sim.wire import geodesy
from sim.wire.mav import mavlink
from sim.wire.mission import Mission, MissionItem, item_to_msg

PAPER = str(ROOT / "configs" / "paper.toml")
LOOP6 = str(ROOT / "configs" / "loop6.toml")
PLAN = ROOT / "configs" / "missions" / "loop6.plan"
CHECKED = re.compile(r"check: all (\d+) recorded setpoints reproduced exactly")
FAILED = re.compile(r"--check failed: first at t = ([0-9.]+) s")


def _replay(tmp, log, config, *args):
    return run_cli("replay", log, config, "--check", "--out", tmp / "r.csv",
                   "--summary", tmp / "r.json", *args, cwd=tmp)


def _passes(r, steps):
    m = CHECKED.search(r.stdout)
    assert r.returncode == 0 and m and int(m.group(1)) == steps, explain(r) + r.stdout


def _fails_from(r) -> float:
    m = FAILED.search(r.stderr)
    assert r.returncode == 1 and m, explain(r) + r.stdout
    return float(m.group(1))


def test_path_from_mission_on_a_log_without_a_mission_is_one_line_exit_2(tmp_path):
    from benchmarks.replay_memory import write_synthetic_log

    log = tmp_path / "plain.tlog"
    write_synthetic_log(log, 5.0)
    r = run_cli("replay", log, PAPER, "--path-from", "mission", "--out",
                tmp_path / "r.csv", "--summary", tmp_path / "s.json", cwd=tmp_path)
    assert r.returncode == 2, explain(r)
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "holds no mission downloaded by the bridge" in lines[0], r.stderr
    assert "Traceback" not in r.stderr and not (tmp_path / "r.csv").exists()


def _shift_item(pkts, seq: int, dx: int, occurrence: int = 1):
    """The log with mission item ``seq`` (vehicle → bridge; of the ``occurrence``-th
    download) moved by dx × 1e-7° north, re-packed (CRC) under its own header fields."""
    out, done, seen = [], False, 0
    for ts, pkt in pkts:
        if (header(pkt)[2] == mavlink.MAVLINK_MSG_ID_MISSION_ITEM_INT and not done
                and header(pkt)[:2] == (1, 1)):
            m = mavlink.MAVLink(None).parse_char(pkt)
            seen += m.seq == seq
            if m.seq == seq and seen == occurrence:
                m.x += dx
                mav = mavlink.MAVLink(None, srcSystem=pkt[5], srcComponent=pkt[6])
                mav.seq = pkt[4]
                pkt = m.pack(mav)
                done = True
        out.append((ts, pkt))
    assert done
    return out


@pytest.mark.slow
def test_a_mission_run_replays_exactly_and_a_changed_mission_does_not(tmp_path):
    """sitl loop6 --path-from mission (60 s, lockstep): replay takes the mission from the
    log as the bridge downloaded it; with one waypoint moved 0.1 m in the log, or with
    the path from the mission file instead, --check fails."""
    log = tmp_path / "mission.tlog"
    r = run_cli("sitl", LOOP6, "--path-from", "mission", "--duration", "60", "--log", log,
                "--out", tmp_path / "run.csv", "--summary", tmp_path / "run.json",
                cwd=tmp_path, timeout=300)
    assert r.returncode == 0, explain(r)
    _passes(_replay(tmp_path, log, LOOP6, "--path-from", "mission"), 1201)
    s = json.loads((tmp_path / "r.json").read_text())
    assert s["comparison"]["max_abs_dtau"] == [0.0, 0.0, 0.0]
    # the bridge sent zero thrust until the mission arrived: the configured path is wrong
    plain = _replay(tmp_path, log, LOOP6)
    assert _fails_from(plain) == 0.0
    assert "--path-from mission replays the mission as downloaded" in plain.stderr
    # waypoint 3 (item 3 of 10, home at 0) moved 1e-6° (0.11 m) in the log
    moved = tmp_path / "moved.tlog"
    write(moved, _shift_item(packets(log), 3, 10))
    assert _fails_from(_replay(tmp_path, moved, LOOP6, "--path-from", "mission")) < 60.0


@pytest.mark.slow
def test_a_mission_file_run_replays_exactly_only_with_the_same_file(tmp_path):
    log = tmp_path / "plan.tlog"
    r = run_cli("sitl", PAPER, "--path-from", PLAN, "--duration", "30", "--log", log,
                "--out", tmp_path / "run.csv", "--summary", tmp_path / "run.json",
                cwd=tmp_path, timeout=300)
    assert r.returncode == 0, explain(r)
    _passes(_replay(tmp_path, log, PAPER, "--path-from", PLAN), 601)
    plan = json.loads(PLAN.read_text())
    item = next(i for i in plan["mission"]["items"] if i.get("command") == 16)
    item["params"][4] += 2e-6  # one waypoint 0.2 m north
    other = tmp_path / "other.plan"
    other.write_text(json.dumps(plan))
    assert _fails_from(_replay(tmp_path, log, PAPER, "--path-from", other)) < 30.0


class Gcs(threading.Thread):
    """A UDP relay between bridge and plant that is also a ground station (255/190): it
    forwards every datagram both ways and, when the plant's clock passes each
    ``(t_s, message)`` of ``script``, sends that message to the bridge."""

    def __init__(self, plant_addr: str, script):
        super().__init__(daemon=True)
        host, port = plant_addr.rsplit(":", 1)
        self.plant = (host, int(port))
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.2)
        self.addr = f"127.0.0.1:{self.sock.getsockname()[1]}"
        self.script = sorted(script, key=lambda e: e[0])
        self.mav = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
        self.parser = mavlink.MAVLink(None)
        self.parser.robust_parsing = True
        self.bridge = None
        self.sent_at: list[float] = []
        self.upload = None                 # the items being uploaded to the plant
        self.upload_acks: list[int] = []   # the plant's MISSION_ACK types to us
        self.stop = threading.Event()

    def _send(self, msg, to):
        if isinstance(msg, Mission):  # an upload to the vehicle, as a GCS does it
            self.upload = msg.items
            msg = mavlink.MAVLink_mission_count_message(1, 1, len(msg.items), 0)
        self.sock.sendto(msg.pack(self.mav), to)

    def _from_plant(self, m):
        if getattr(m, "target_system", None) != 255 or m.target_component != 190:
            return
        if m.get_type() in ("MISSION_REQUEST_INT", "MISSION_REQUEST") and self.upload:
            self._send(item_to_msg(self.upload[m.seq], 1, 1), self.plant)
        elif m.get_type() == "MISSION_ACK":
            self.upload_acks.append(m.type)

    def run(self):
        while not self.stop.is_set():
            try:
                data, src = self.sock.recvfrom(65536)
            except TimeoutError:
                continue
            except OSError:
                return
            if src != self.plant:
                self.bridge = src
                self.sock.sendto(data, self.plant)
                continue
            if self.bridge is None:
                continue
            self.sock.sendto(data, self.bridge)
            for m in self.parser.parse_buffer(data) or []:
                if m.get_type() == "ATTITUDE":
                    t = m.time_boot_ms / 1e3
                    while self.script and t >= self.script[0][0]:
                        self.sent_at.append(t)
                        msg = self.script.pop(0)[1]
                        self._send(msg, self.plant if isinstance(msg, Mission)
                                   else self.bridge)
                else:
                    self._from_plant(m)

    def close(self):
        self.stop.set()
        self.join(5)
        self.sock.close()


def _strip_gcs(pkts):
    """The log without what the ground station (255/190) sent."""
    return [(ts, p) for ts, p in pkts if header(p)[:2] != (255, 190)]


@pytest.mark.slow
def test_a_run_with_a_gain_change_hold_and_resume_replays_exactly(tmp_path):
    """A ground station sets VG_K2_U 150 at 15 s (accepted), VG_K2_V −5 at 20 s
    (refused), holds at 25 s and resumes at 30 s: replay applies each at the recorded
    step (--check passes); without the ground station's messages it diverges from the
    first change on."""
    cmd = mavlink.MAVLink_command_long_message
    script = [
        (15.0, mavlink.MAVLink_param_set_message(255, 191, b"VG_K2_U", 150.0, P.REAL32)),
        (20.0, mavlink.MAVLink_param_set_message(255, 191, b"VG_K2_V", -5.0, P.REAL32)),
        (25.0, cmd(255, 191, mavlink.MAV_CMD_DO_PAUSE_CONTINUE, 0, 0, 0, 0, 0, 0, 0, 0)),
        (30.0, cmd(255, 191, mavlink.MAV_CMD_DO_PAUSE_CONTINUE, 0, 1, 0, 0, 0, 0, 0, 0)),
    ]
    plant = Proc(["plant", PAPER, "--listen", "udpin:127.0.0.1:0", "--duration", "40"],
                 tmp_path / "plant.stderr")
    gcs = br = None
    log = tmp_path / "bridge.tlog"
    try:
        gcs = Gcs(plant.ready(), script)
        gcs.start()
        br = Proc(["bridge", PAPER, "--connect", f"udpout:{gcs.addr}", "--log", log,
                   "--duration", "300"], tmp_path / "bridge.stderr")
        assert plant.wait(timeout=300) == 0, plant.stderr
        br.signal()
        assert br.wait(timeout=30) == 0, br.stderr
    finally:
        for p in (gcs, br, plant):
            if p is not None:
                p.close()
    err = br.stderr
    assert len(gcs.sent_at) == 4, gcs.sent_at
    assert "parameters applied between steps: VG_K2_U = 150" in err, err
    assert "PARAM_SET VG_K2_V = -5 refused" in err and "holding" in err, err
    assert "command 193 (param1 1) from 255/190: result 0" in err, err
    r = _replay(tmp_path, log, PAPER)
    m = CHECKED.search(r.stdout)
    assert r.returncode == 0 and m and int(m.group(1)) > 700, explain(r) + r.stdout
    stripped = tmp_path / "no_gcs.tlog"
    write(stripped, _strip_gcs(packets(log)))
    first = _fails_from(_replay(tmp_path, stripped, PAPER))
    assert gcs.sent_at[0] <= first < gcs.sent_at[0] + 1.0


def _run_with_gcs(tmp, config, script, sim_s, *bridge_args):
    """Plant (lockstep, ``sim_s`` of vehicle time) ↔ relaying GCS ↔ bridge (tlog kept)."""
    plant = Proc(["plant", config, "--listen", "udpin:127.0.0.1:0", "--duration", str(sim_s)],
                 tmp / "plant.stderr")
    gcs = br = None
    log = tmp / "bridge.tlog"
    try:
        gcs = Gcs(plant.ready(), script)
        gcs.start()
        br = Proc(["bridge", config, "--connect", f"udpout:{gcs.addr}", "--log", log,
                   "--duration", "300", *bridge_args], tmp / "bridge.stderr")
        assert plant.wait(timeout=300) == 0, plant.stderr
        br.signal()
        assert br.wait(timeout=30) == 0, br.stderr
    finally:
        for p in (gcs, br, plant):
            if p is not None:
                p.close()
    return gcs, br.stderr, log


LOOP6_ORIGIN = (38.7369, -9.1427)


@pytest.mark.slow
def test_a_mission_uploaded_mid_run_is_replanned_at_the_recorded_step(tmp_path):
    """loop6 with --path-from mission; at 20 s a GCS uploads a smaller hexagon to the
    plant, the bridge downloads it and re-plans (γ re-seated, estimates kept). Replay
    re-plans at the same step (--check passes); with the second download's waypoint
    moved in the log it diverges, from the re-plan on, not before."""
    pts = [(30, 0), (15, 26), (-15, 26), (-30, 0), (-15, -26), (15, -26), (30, 0)]
    items = [MissionItem(0, 16, 0, x=LOOP6_ORIGIN[0], y=LOOP6_ORIGIN[1])] + [
        MissionItem(k + 1, 16, 3, (0, 0, 0, 0), *geodesy.geodetic_from_ned(n, e, *LOOP6_ORIGIN))
        for k, (n, e) in enumerate(pts)]
    gcs, err, log = _run_with_gcs(tmp_path, LOOP6, [(20.0, Mission(items, home_item=True))],
                                  40, "--path-from", "mission")
    assert gcs.upload_acks == [mavlink.MAV_MISSION_ACCEPTED], gcs.upload_acks
    assert "new mission: 6 wp loop 173 m" in err, err
    r = _replay(tmp_path, log, LOOP6, "--path-from", "mission")
    m = CHECKED.search(r.stdout)
    assert r.returncode == 0 and m and int(m.group(1)) > 700, explain(r) + r.stdout
    events = json.loads((tmp_path / "r.json").read_text())["gcs_events"]
    replan = [e["t_s"] for e in events if e["event"].startswith("new mission: 6 wp loop 173 m")]
    assert len(replan) == 1 and 20.0 <= replan[0] < 25.0, events
    moved = tmp_path / "moved.tlog"
    # the 10 items of the first download, then the new mission's: its waypoint 2
    pk = packets(log)
    n_items = sum(header(p)[2] == mavlink.MAVLINK_MSG_ID_MISSION_ITEM_INT
                  and header(p)[:2] == (1, 1) for _, p in pk)
    assert n_items == 10 + 8, n_items
    write(moved, _shift_item(pk, 2, 10, occurrence=2))
    first = _fails_from(_replay(tmp_path, moved, LOOP6, "--path-from", "mission"))
    assert replan[0] <= first < replan[0] + 1.0


# ---- the passive front end (fast) ---------------------------------------------------------

VEH, GCS, BRIDGE = Wire(1, 1), Wire(255, 190), Wire(255, 191)


def _passive(paper, **gs):
    core = BridgeCore(paper.controller, paper.initial_controller_state,
                      BridgeSettings(origin=LOOP6_ORIGIN), paper.model.tau_max,
                      paper.control_rate_hz)
    return GcsFrontEnd(core, GcsSettings(**gs), passive=True)


def _value(name, v):
    return BRIDGE(mavlink.MAVLink_param_value_message(name.encode(), v, P.REAL32, 15, 0))


def test_the_recorded_param_value_answering_a_param_set_is_authoritative(paper):
    front = _passive(paper)
    front.handle(GCS(mavlink.MAVLink_param_set_message(255, 191, b"VG_K2_U", 150.0, P.REAL32)),
                 0.0)
    assert front.core.ctrl.gains.K2[0] == 150.0
    front.recorded_output(_value("VG_K2_U", 150.0))  # as replayed: nothing to take
    assert front.replay_notes == []
    # the live bridge took another value (other code, another starting value): taken
    front.recorded_output(_value("VG_K2_U", 170.0))
    assert front.core.ctrl.gains.K2 == (170.0, 200.0, 200.0)
    assert front.params.values["VG_K2_U"] == 170.0
    assert "VG_K2_U = 170 taken from the recorded PARAM_VALUE" in front.replay_notes[0]
    # a PARAM_VALUE that answers no PARAM_SET (a list, a read): noted once, not taken
    for _ in range(2):
        front.recorded_output(_value("VG_K2_V", 180.0))
    assert front.core.ctrl.gains.K2[1] == 200.0
    assert len(front.replay_notes) == 2 and "VG_K2_V = 180" in front.replay_notes[1]


def test_a_passive_download_starts_at_the_recorded_request_and_ends_at_its_cancel(paper):
    front = _passive(paper, path_from="mission")
    assert front.mode == WAITING and front.missions.download is None
    front.recorded_output(BRIDGE(mavlink.MAVLink_mission_request_list_message(1, 1, 0)))
    dl = front.missions.download
    assert dl is not None and dl.state == "count"
    # a retry of the request while the count is awaited: the same download goes on
    front.recorded_output(BRIDGE(mavlink.MAVLink_mission_request_list_message(1, 1, 0)))
    assert front.missions.download is dl
    front.handle(VEH(mavlink.MAVLink_mission_count_message(255, 191, 10, 0)), 0.0)
    assert dl.state == "items"
    # the live bridge gave up (its retries ran out on its own clock): so does replay
    front.recorded_output(BRIDGE(mavlink.MAVLink_mission_ack_message(
        1, 1, mavlink.MAV_MISSION_OPERATION_CANCELLED, 0)))
    assert front.missions.download is None and front.mode == WAITING
    # nothing is ever sent by a passive front end's tick: it is not called in replay, and
    # a download is not started on its own
    assert front.missions.total is None


def _recorded_run(path, cfg, seconds, heartbeat_from_s, script=(), server=None,
                  stall_at_s=None):
    """A live bridge as bridge/daemon/loop.py builds it (core behind gcs.wrap), driven in this
    process by the scenario's plant at the control rate, every message in and out written
    to a tlog in the daemon's order (a message received, then what it caused). The
    vehicle's heartbeat starts at ``heartbeat_from_s`` (its streams before: a bridge
    started after the vehicle); ``script``: (t_s, message) a GCS sends the bridge; at
    ``stall_at_s`` the bridge's wall clock jumps 1.5 s between two steps (a loaded machine),
    so that its staleness failsafe runs."""
    from mavwire import heartbeat, telemetry

    from bridge.daemon.loop import bridge_settings
    from bridge.gcs import frontend as gcs
    from sim.wire.tlog import TlogWriter

    sc = cfg.scenario
    core = BridgeCore(sc.controller, sc.initial_controller_state, bridge_settings(cfg),
                      sc.model.tau_max, sc.control_rate_hz)
    front = gcs.wrap(core, cfg)
    tlog = TlogWriter(path)
    clock = [1.7e9]
    script = sorted(script, key=lambda e: e[0])

    def send(out, now):
        for m in out:
            tlog.write(BRIDGE.bytes(m), clock[0])
            if server is not None and m.get_type().startswith("MISSION_"):
                for r in server.handle(BRIDGE(m), now):
                    receive(VEH, r, now)

    def receive(wire, msg, now):
        tlog.write(wire.bytes(msg), clock[0])
        send(front.handle(wire(msg), now), now)

    dt = 1.0 / sc.control_rate_hz
    xp = sc.initial_plant_state
    wall = 0.0  # the bridge's clock minus the vehicle's
    for k in range(round(seconds / dt)):
        t = k * dt
        if stall_at_s is not None and t >= stall_at_s and wall == 0.0:
            wall = 1.5
            clock[0] = 1.7e9 + t + wall
            send(front.tick(t + wall), t + wall)
        clock[0] = 1.7e9 + t + wall
        send(front.tick(t + wall), t + wall)
        if t >= heartbeat_from_s and k % round(1.0 / dt) == 0:
            receive(VEH, heartbeat(), t + wall)
        while script and t >= script[0][0]:
            receive(GCS, script.pop(0)[1], t + wall)
        before = core.counters.steps
        for m in telemetry(xp, t, sc.current_ned):
            receive(VEH, m, t + wall)
        running = core.counters.steps != before and front.mode in (2, 3)  # RUNNING, HOLDING
        tau = core.last_record.tau if running else (0.0, 0.0, 0.0)
        for _ in range(sc.plant_steps_per_control):
            xp = sc.plant.rk4_step(xp, tau, dt / sc.plant_steps_per_control)
    tlog.close()
    return front


def test_an_in_process_mission_run_with_gcs_changes_replays_exactly(tmp_path):
    """Fast: the vehicle's streams 1 s before its heartbeat (the live bridge steps from
    the heartbeat on; replay must too, else the unseen steps while the mission is
    awaited shift the controller's state), the mission downloaded, the bridge stalled
    1.5 s at 3 s (its failsafe, recorded, replayed), a gain change, a hold and a
    resume; replay --path-from mission reproduces every step, and diverges at the gain
    change once the GCS's messages are taken out of the log."""
    from bridge.daemon.loop import bridge_settings
    from bridge.replay.player import replay
    from sim.config import load
    from sim.mission_server import MissionServer
    from sim.wire.mission import read_mission_file

    cfg = load(LOOP6, ['gcs.path_from="mission"'])
    server = MissionServer(1, 1)
    server.preload(read_mission_file(PLAN), LOOP6_ORIGIN)
    cmd = mavlink.MAVLink_command_long_message
    script = [
        (6.0, mavlink.MAVLink_param_set_message(255, 191, b"VG_K2_U", 150.0, P.REAL32)),
        (8.0, cmd(255, 191, mavlink.MAV_CMD_DO_PAUSE_CONTINUE, 0, 0, 0, 0, 0, 0, 0, 0)),
        (9.0, cmd(255, 191, mavlink.MAV_CMD_DO_PAUSE_CONTINUE, 0, 1, 0, 0, 0, 0, 0, 0)),
    ]
    log = tmp_path / "run.tlog"
    live = _recorded_run(log, cfg, 12.0, 1.0, script, server, stall_at_s=3.0)
    assert live.mode == 2 and live.core.ctrl.gains.K2[0] == 150.0
    assert live.core.counters.stale_events == 1 and live.core.counters.gaps == 1
    steps = live.core.counters.steps
    assert 200 < steps < 12 * 20 - 15  # none before the heartbeat
    res = replay(config=cfg, path=str(log), settings=bridge_settings(cfg), keep_rows=False)
    c = res.comparison()
    assert res.counters.stale_events == 1 and res.counters.gaps == 1
    assert c["steps_recorded"] == c["steps_compared"] == steps, c
    assert c["steps_differing"] == 0 and c["max_abs_dtau"] == [0.0, 0.0, 0.0], c
    events = [e["event"] for e in res.gcs_events]
    assert any(e.startswith("mission: 6 wp loop 234 m") for e in events), events
    assert "parameters applied between steps: VG_K2_U = 150" in events, events
    assert any(e.startswith("holding at gamma") for e in events), events
    stripped = tmp_path / "no_gcs.tlog"
    write(stripped, _strip_gcs(packets(log)))
    res = replay(config=cfg, path=str(stripped), settings=bridge_settings(cfg),
                 keep_rows=False)
    first = res.comparison()["first_difference"]
    assert first is not None and 6.0 <= first["t_s"] < 6.2, first
