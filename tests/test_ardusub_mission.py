"""Real ArduSub SITL holds a mission uploaded by a GCS; the bridge's client downloads it.

Finds the firmware through ``VESSELGUIDE_ARDUPILOT_DIR`` (default ``<repo>/../shared/
ardupilot-sitl``); skips without it. No EKF, arming or motion is needed: only the
mission protocol, over the firmware's SERIAL0 (TCP 5760 + 10·instance).
"""

import os
import random
import signal
import socket
import subprocess
import time
from pathlib import Path

import pytest
from cli_helpers import ROOT

from sim.wire.mav import mavlink, mavutil
from sim.wire.mission import MissionDownload, item_to_msg, mission_path, read_mission_file

SITL = Path(os.environ.get("VESSELGUIDE_ARDUPILOT_DIR", ROOT.parent / "shared" / "ardupilot-sitl"))
ARDUSUB = SITL / "bin" / "ardusub"
pytestmark = [pytest.mark.slow, pytest.mark.skipif(
    not ARDUSUB.exists(), reason=f"no ArduPilot SITL at {SITL} (set VESSELGUIDE_ARDUPILOT_DIR)")]
ORIGIN = (38.7369, -9.1427)


def _free_instance() -> int:
    for _ in range(50):
        n = random.randint(20, 90)
        with socket.socket() as s:
            try:
                s.bind(("127.0.0.1", 5760 + 10 * n))
                return n
            except OSError:
                continue
    pytest.skip("no free SITL instance port")


@pytest.fixture
def ardusub(tmp_path):
    n = _free_instance()
    log = open(tmp_path / "sitl.log", "w")  # noqa: SIM115
    p = subprocess.Popen([str(ARDUSUB), "--model", "vectored", "--home",
                          f"{ORIGIN[0]},{ORIGIN[1]},0,0", "--defaults",
                          str(SITL / "params" / "sub.parm"), f"-I{n}", "-w"],
                         cwd=tmp_path, stdout=log, stderr=subprocess.STDOUT,
                         start_new_session=True)
    conn = None
    try:
        deadline = time.monotonic() + 30
        while conn is None:
            try:
                conn = mavutil.mavlink_connection(f"tcp:127.0.0.1:{5760 + 10 * n}",
                                                  source_system=255, retries=0)
            except OSError:
                if time.monotonic() > deadline or p.poll() is not None:
                    pytest.fail("ArduSub SITL did not open its port: "
                                + (tmp_path / "sitl.log").read_text()[-2000:])
                time.sleep(0.5)
        hb = conn.wait_heartbeat(timeout=30)
        assert hb is not None, "no heartbeat from ArduSub"
        yield conn, hb
    finally:
        if conn is not None:
            conn.close()
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGTERM)
            try:
                p.wait(10)
            except subprocess.TimeoutExpired:
                os.killpg(p.pid, signal.SIGKILL)
                p.wait()
        log.close()


def _exchange(conn, first, handle, timeout=30.0):
    """Send ``first``, then feed every mission message to ``handle`` until it says done."""
    for m in first:
        conn.mav.send(m)
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        msg = conn.recv_match(type=["MISSION_REQUEST", "MISSION_REQUEST_INT", "MISSION_ACK",
                                    "MISSION_COUNT", "MISSION_ITEM_INT", "MISSION_ITEM"],
                              blocking=True, timeout=0.5)
        out, done = handle(msg, time.monotonic())
        for m in out:
            conn.mav.send(m)
        if done:
            return
    pytest.fail("mission exchange with ArduSub timed out")


def test_ardusub_accepts_an_upload_and_the_bridge_downloads_it(ardusub):
    conn, hb = ardusub
    assert hb.autopilot == mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA
    ts, tc = hb.get_srcSystem(), hb.get_srcComponent()
    wpl = read_mission_file(ROOT / "configs" / "missions" / "loop6.waypoints")
    items = wpl.items  # home first, as ArduPilot stores it
    acks = []

    def upload(msg, now):
        if msg is None:
            return [], False
        if msg.get_type() in ("MISSION_REQUEST", "MISSION_REQUEST_INT"):
            return [item_to_msg(items[msg.seq], ts, tc)], False
        if msg.get_type() == "MISSION_ACK":
            acks.append(msg.type)
            return [], True
        return [], False

    # until its start-up is over ArduPilot reports no mission space ("Only 0 items are
    # supported", MAV_MISSION_NO_SPACE): try again, bounded
    deadline = time.monotonic() + 90
    while True:
        acks.clear()
        _exchange(conn, [mavlink.MAVLink_mission_count_message(ts, tc, len(items), 0)],
                  upload)
        if acks != [mavlink.MAV_MISSION_NO_SPACE] or time.monotonic() > deadline:
            break
        time.sleep(2.0)
    assert acks == [mavlink.MAV_MISSION_ACCEPTED]

    dl = MissionDownload(ts, tc, timeout_s=1.5, retries=5,
                         home_item=hb.autopilot != mavlink.MAV_AUTOPILOT_PX4)

    def download(msg, now):
        out = dl.tick(now) if msg is None else dl.handle(msg, now)
        return out, not dl.active

    _exchange(conn, dl.start(time.monotonic()), download)
    assert dl.state == "done", dl.error
    got = dl.mission.items
    assert len(got) == len(items)
    for a, b in zip(got[1:], items[1:], strict=True):  # item 0: ArduPilot's own home
        assert a.command == b.command and a.params[1] == pytest.approx(b.params[1])
        if a.command == 16:  # (ArduPilot reports DO_ items in frame 0)
            assert a.frame == b.frame
            assert (a.x, a.y) == pytest.approx((b.x, b.y), abs=2e-7)
    path, speed, notes = mission_path(dl.mission, ORIGIN)
    assert path.closed and len(path.waypoint_gamma) == 6
    # the legs join the planned waypoints (first: 40 m north of the origin); the path itself
    # cuts inside each corner, so the geodesy is checked on the waypoints it was built from
    assert path.points[0] == pytest.approx((40.0, 0.0), abs=0.05)
    assert len(path.points) == 6
