"""MAVProxy (headless, commands on a piped stdin) as the ground station.

* ``wp load`` of a QGC WPL file into the bundled plant, then the bridge, started with
  ``--path-from mission``, downloads the mission, follows it and converges;
* ``param fetch``/``param show``/``param set`` on the bridge's own component: a gain is
  changed (and applied) and a bad value refused, the old value kept (parameters fetched
  with PARAM_REQUEST_LIST at once; the plant's test keeps MAVProxy's FTP-first default);
* ``long MISSION_START``/``long DO_PAUSE_CONTINUE 0`` get a COMMAND_ACK;
* the plant pointed at a listening MAVProxy (``--listen udpout:``) is detected without
  MAVProxy sending first, answers ``param fetch`` and AUTOPILOT_VERSION, and takes
  MAVProxy's RC override (system 255, the plant's GCS id).

MAVProxy runs without a terminal: ``--nowait`` and no ``--non-interactive`` (which would
stop it reading stdin), its output read line by line; each step waits on a line it prints,
bounded in time.
"""

import csv
import os
import queue
import re
import shutil
import socket
import subprocess
import sys
import threading
import time
from collections import Counter
from pathlib import Path

import pytest
from cli_helpers import ROOT, explain, run_cli
from procs import Proc

from sim.wire.mav import mavlink, mavutil

MAVPROXY = shutil.which("mavproxy.py") or str(Path(sys.executable).parent / "mavproxy.py")
pytestmark = [pytest.mark.slow, pytest.mark.skipif(not Path(MAVPROXY).exists(),
                                                   reason="MAVProxy not installed")]
PAPER = ROOT / "configs" / "paper.toml"
WPL = ROOT / "configs" / "missions" / "loop6.waypoints"
GET_HOME = mavlink.MAV_CMD_GET_HOME_POSITION


class MavProxy:
    def __init__(self, master: str, workdir: Path, *extra: str):
        self.lines: queue.Queue[str] = queue.Queue()
        self.seen: list[str] = []
        self.p = subprocess.Popen(
            [sys.executable, MAVPROXY, "--master", master, "--state-basedir", str(workdir),
             "--nowait", *extra], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT, text=True, bufsize=1, cwd=workdir,
            env=dict(os.environ, PYTHONUNBUFFERED="1"))
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self):
        try:
            for line in self.p.stdout:
                self.lines.put(line.rstrip())
        except ValueError:  # the pipe closed by the test's teardown while reading: done
            pass

    def send(self, cmd: str) -> None:
        self.p.stdin.write(cmd + "\n")
        self.p.stdin.flush()

    def wait_for(self, pattern: str, timeout: float = 60.0) -> str:
        rx = re.compile(pattern)
        for line in self.seen:
            if rx.search(line):
                self.seen.remove(line)
                return line
        deadline = time.monotonic() + timeout
        while (left := deadline - time.monotonic()) > 0:
            try:
                line = self.lines.get(timeout=left)
            except queue.Empty:
                break
            if rx.search(line):
                return line
            self.seen.append(line)
        raise AssertionError(f"MAVProxy never printed /{pattern}/; last lines:\n"
                             + "\n".join(self.seen[-30:]))

    def poll(self, cmd: str, pattern: str, timeout: float = 30.0) -> str:
        """Send cmd every second until a line matches (e.g. a value confirmed)."""
        deadline = time.monotonic() + timeout
        while True:
            self.send(cmd)
            try:
                return self.wait_for(pattern, timeout=1.0)
            except AssertionError:
                if time.monotonic() > deadline:
                    raise

    def close(self):
        if self.p.poll() is None:
            self.p.terminate()
            try:
                self.p.wait(10)
            except subprocess.TimeoutExpired:
                self.p.kill()
                self.p.wait()
        self.p.stdout.close()
        self.p.stdin.close()


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_wp_load_into_the_plant_then_the_bridge_follows_it(tmp_path):
    plant = Proc(["plant", PAPER, "--listen", "udpin:127.0.0.1:0", "--duration", "700",
                  "--truth", tmp_path / "truth.csv"], tmp_path / "plant.stderr")
    mp = br = None
    try:
        addr = plant.ready()
        mp = MavProxy(f"udpout:{addr}", tmp_path)
        mp.wait_for(r"Detected vehicle 1:1")
        mp.send(f"wp load {WPL}")
        mp.wait_for(r"Sent all 10 waypoints")
        mp.wait_for(r"MISSION_ACK: TYPE_MISSION: ACCEPTED")
        mp.send("wp list")
        mp.wait_for(r"Requesting 10 waypoints|Saved 10 waypoints|10 waypoints")
        mp.close()
        mp = None
        br = Proc(["bridge", PAPER, "--connect", f"udpout:{addr}", "--path-from", "mission",
                   "--out", tmp_path / "states.csv", "--duration", "300",
                   "--log", tmp_path / "bridge.tlog"],
                  tmp_path / "bridge.stderr")
        assert plant.wait(timeout=300) == 0, plant.stderr
        br.signal()
        assert br.wait(timeout=30) == 0, br.stderr
    finally:
        for p in (mp, br, plant):
            if p is not None:
                p.close()
    assert "mission of 10 items received from 255/230" in plant.stderr
    assert "mission: 6 wp loop" in br.stderr
    rows = list(csv.DictReader(open(tmp_path / "states.csv")))
    assert float(rows[-1]["t_ms"]) > 600e3
    tail = [float(r["pos_err"]) for r in rows[-2000:]]  # the last 100 s
    assert max(tail) < 0.1, max(tail)
    # replay takes the mission from the log as the bridge downloaded it (MAVProxy's
    # upload, through the plant) and reproduces every setpoint, the zero ones before the
    # mission arrived included
    rep = run_cli("replay", tmp_path / "bridge.tlog", PAPER, "--path-from",
                  "mission", "--check", "--out", tmp_path / "replay.csv", "--summary",
                  tmp_path / "replay.json", cwd=tmp_path)
    assert rep.returncode == 0, explain(rep) + rep.stdout
    m = re.search(r"check: all (\d+) recorded setpoints reproduced exactly", rep.stdout)
    assert m and int(m.group(1)) > 13000, explain(rep)  # 700 s at 20 Hz


def test_param_show_and_set_on_the_bridge_component(tmp_path):
    port = _free_udp_port()
    # the bridge's heartbeat is not an autopilot's: name the target component explicitly.
    # MAVProxy tries MAVLink FTP for parameters first and falls back to PARAM_REQUEST_LIST
    # after about 11 s of FTP retries; the plant's test below keeps that default, here the
    # list is asked for at once (the same PARAM_VALUE answers, 11 s sooner)
    mp = MavProxy(f"udpin:127.0.0.1:{port}", tmp_path, "--target-system", "1",
                  "--target-component", "191", "--cmd", "set param_ftp 0")
    pfile = tmp_path / "vg.params"
    br = Proc(["bridge", PAPER, "--connect", f"udpout:127.0.0.1:{port}", "--duration", "120",
               "--params-file", pfile, "--set", "bridge.system_id=1"],  # not MAVProxy's 255
              tmp_path / "bridge.stderr")
    try:
        mp.wait_for(r"Detected vehicle 1:191")
        mp.send("param fetch")
        mp.wait_for(r"Received 15 parameters", timeout=90)
        mp.send("param show VG_K2_U")
        mp.wait_for(r"^(MAV> )*VG_K2_U\s+200\.0")
        mp.send("param set VG_K2_U 150")
        mp.poll("param show VG_K2_U", r"^(MAV> )*VG_K2_U\s+150\.0")
        mp.send("param set VG_K2_V -5")
        mp.wait_for(r"AP: vesselguide: VG_K2_V -5 refused")  # the bridge's STATUSTEXT
        mp.wait_for(r"Failed to set VG_K2_V to -5 \(invalid returned value 200")
        mp.poll("param show VG_K2_V", r"^(MAV> )*VG_K2_V\s+200\.0")
        mp.send("long DO_PAUSE_CONTINUE 0")
        mp.wait_for(r"Got COMMAND_ACK: DO_PAUSE_CONTINUE: ACCEPTED")
        mp.wait_for(r"AP: vesselguide: holding")
        mp.send("long MISSION_START")
        mp.wait_for(r"Got COMMAND_ACK: MISSION_START: ACCEPTED")
    finally:
        mp.close()
        br.signal()
        br.wait(timeout=30)
        br.close()
    err = br.stderr
    assert "PARAM_SET VG_K2_U = 150 accepted" in err
    assert "parameters applied between steps: VG_K2_U = 150" in err
    assert "PARAM_SET VG_K2_V = -5 refused" in err
    assert "VG_K2_U = 150.0" in pfile.read_text()
    assert "VG_K2_V = 200.0" in pfile.read_text()


def _logged(tlog: Path, mtype: str) -> bool:
    """Whether ``tlog`` (being written) already holds a message of type ``mtype``."""
    if not tlog.exists():
        return False
    log = mavutil.mavlink_connection(str(tlog))
    try:
        return log.recv_match(type=mtype) is not None
    finally:
        log.close()


def test_the_plant_pointed_at_a_listening_mavproxy_is_detected_and_answers(tmp_path):
    port = _free_udp_port()
    mp = MavProxy(f"udpin:127.0.0.1:{port}", tmp_path)
    plant = Proc(["plant", PAPER, "--listen", f"udpout:127.0.0.1:{port}", "--time", "realtime",
                  "--duration", "900", "--truth", tmp_path / "truth.csv"],  # stopped below
                 tmp_path / "plant.stderr")
    try:
        addr = plant.ready()
        assert re.fullmatch(r"127\.0\.0\.1:\d+", addr) and not addr.endswith(":0"), addr
        mp.wait_for(r"Detected vehicle 1:1")  # from the plant's heartbeat: it spoke first
        mp.send("param fetch")
        mp.wait_for(r"Received 7 parameters", timeout=30)
        mp.send("param show MAV_GCS_SYSID")
        mp.wait_for(r"^(\S+> )*MAV_GCS_SYSID\s+255")  # prompt MAV> or MANUAL>
        mp.send("param set VG_ATTITUDE_HZ 4")
        mp.poll("param show VG_ATTITUDE_HZ", r"^(\S+> )*VG_ATTITUDE_HZ\s+4\.0")
        mp.send("long REQUEST_MESSAGE 148")  # answered in its tlog, checked below
        mp.send("rc 3 1750")  # RC override on the surge channel: half surge
        plant_out = tmp_path / "truth.csv"
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline:
            with open(plant_out) as f:
                surge = [r["tau_u"] for r in csv.DictReader(f)]
            if any(v and v[0].isdigit() and float(v) > 0.0 for v in surge[:-1]):  # whole rows
                break
            time.sleep(0.2)
        else:
            raise AssertionError("MAVProxy's RC override never moved the plant")
        # MAVProxy runs typed commands on its own thread: on a loaded machine the request
        # may not even have been sent yet, so wait for the answer in its tlog before closing
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline and not _logged(tmp_path / "mav.tlog",
                                                          "AUTOPILOT_VERSION"):
            time.sleep(0.2)
    finally:
        mp.close()
        plant.signal()
        plant.wait(timeout=30)
        plant.close()
    err = plant.stderr
    assert "first message from 255/" in err
    assert "ATTITUDE every 0.25 s" in err
    seen = mavutil.mavlink_connection(str(tmp_path / "mav.tlog"))  # what MAVProxy received
    types, homes = Counter(), 0
    while (m := seen.recv_match()) is not None:
        types[m.get_type()] += 1
        if m.get_type() == "COMMAND_LONG" and m.command == GET_HOME:
            homes += 1
    assert types["AUTOPILOT_VERSION"] >= 1 and types["HOME_POSITION"] >= 1, types
    assert homes <= 3, f"MAVProxy asked for the home position {homes} times"
