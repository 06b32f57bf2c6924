"""The bridge daemon over loopback UDP, driven by a test peer that plays the vehicle.

Every test is bounded in time and stops the bridge itself; ports are the OS's choice.
"""

import math
import os
import signal
import subprocess
import sys
import time
from dataclasses import replace

import pytest
from cli_helpers import ROOT
from mavwire import heartbeat, telemetry
from peer import BridgeThread, Peer

from bridge.core.bridge import BridgeSettings
from sim.wire.mav import mavlink, mavutil

FAST = dict(telemetry_timeout_s=0.4, keepalive_s=0.1, status_period_s=0.5)


@pytest.fixture
def peer():
    p = Peer()
    yield p
    p.close()


def _is_setpoint(m):
    return m.get_type() == "MANUAL_CONTROL"


def _drive(peer, paper, t0, n, xp=None, dt=0.05, pause=0.0, system=1, component=1):
    """Send n steps of telemetry of a fixed state; return the setpoints that came back."""
    xp = xp or paper.initial_plant_state
    got = []
    for k in range(n):
        for m in telemetry(xp, t0 + k * dt, paper.current_ned):
            if (system, component) == (1, 1):
                peer.send(m)
            else:
                peer.send_as(m, system, component)
        got += [m for m in peer.pump(0.01 + pause) if _is_setpoint(m)]
    return got


def _start(peer, paper_config, tmp_path, **kw):
    s = replace(BridgeSettings(), **{**FAST, **kw})
    b = BridgeThread(paper_config, peer.url, s, tlog_path=str(tmp_path / "b.tlog"))
    hb = peer.wait_for(lambda m: m.get_type() == "HEARTBEAT", 5.0)
    assert hb is not None and hb.type == mavlink.MAV_TYPE_ONBOARD_CONTROLLER
    assert hb.get_srcComponent() == mavlink.MAV_COMP_ID_ONBOARD_COMPUTER
    peer.send(heartbeat())
    return b


def test_heartbeat_stream_requests_and_a_setpoint_per_state(peer, paper_config, paper, tmp_path):
    b = _start(peer, paper_config, tmp_path)
    req = peer.wait_for(lambda m: m.get_type() == "COMMAND_LONG", 3.0)
    assert req is not None and req.command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL
    sps = _drive(peer, paper, 0.0, 10)
    sps += [m for m in peer.pump(0.2) if _is_setpoint(m)]
    assert b.stop() == 0
    status = [line for line in b.logs if "steps/s" in line]
    assert status and "dropped 0 of" in status[-1] and "path error" in status[-1]
    distinct = {(m.x, m.y, m.r) for m in sps}
    assert len(sps) >= 10 and len(distinct) >= 5  # a new wrench per state, plus keep-alives
    assert all(m.target == 1 and m.z == 500 for m in sps)


@pytest.mark.slow
def test_stale_telemetry_gives_zero_thrust_and_a_statustext_then_recovers(peer, paper_config,
                                                                           paper, tmp_path):
    b = _start(peer, paper_config, tmp_path)
    assert _drive(peer, paper, 0.0, 10)
    t_silent = time.monotonic()
    text = peer.wait_for(lambda m: m.get_type() == "STATUSTEXT", 3.0)
    waited = time.monotonic() - t_silent
    assert text is not None and "stale" in text.text
    assert 0.3 < waited < 3.0  # the 0.4 s timeout, with room for a loaded machine
    zeros = [m for m in peer.pump(0.3) if _is_setpoint(m)]
    assert zeros and all((m.x, m.y, m.r) == (0, 0, 0) for m in zeros)
    back = _drive(peer, paper, 5.0, 5)
    assert b.stop() == 0
    assert any((m.x, m.y, m.r) != (0, 0, 0) for m in back)
    assert any("zero thrust" in line for line in b.logs)
    assert any("control resumed" in line for line in b.logs)


def test_telemetry_from_other_ids_is_ignored(peer, paper_config, paper, tmp_path):
    b = _start(peer, paper_config, tmp_path)
    got = _drive(peer, paper, 0.0, 10, system=9, component=1)
    got += _drive(peer, paper, 0.0, 10, system=1, component=77)
    assert b.stop() == 0
    assert got == []
    assert any("foreign 60" in line for line in b.logs[-1:])


def test_nan_and_infinite_fields_are_rejected(peer, paper_config, paper, tmp_path):
    b = _start(peer, paper_config, tmp_path)
    got = []
    for k in range(6):
        att, lpn, vw = telemetry(paper.initial_plant_state, 0.05 * k)
        vw.x = math.nan if k % 2 else math.inf
        for m in (att, lpn, vw):
            peer.send(m)
        got += [m for m in peer.pump(0.02) if _is_setpoint(m)]
    assert got == []
    ok = _drive(peer, paper, 1.0, 3)
    assert b.stop() == 0
    assert ok and all(math.isfinite(v) for m in ok for v in (m.x, m.y, m.r))
    assert "non_finite 6" in b.logs[-1]


def test_garbage_bytes_are_counted_and_do_not_stop_control(peer, paper_config, paper, tmp_path):
    b = _start(peer, paper_config, tmp_path)
    peer.send_raw(b"\xfd\x09garbage\x00\x01\x02" * 20)
    ok = _drive(peer, paper, 0.0, 5)
    assert b.stop() == 0
    assert ok
    assert "bad_data" in b.logs[-1]


@pytest.mark.slow
def test_a_vehicle_reboot_is_detected_and_handled(peer, paper_config, paper, tmp_path):
    b = _start(peer, paper_config, tmp_path)
    _drive(peer, paper, 20.0, 10)
    peer.pump(0.1)
    mark = len(peer.received)
    after = _drive(peer, paper, 0.0, 10)  # the clock restarted at 0
    peer.pump(0.3)
    again = [m for m in peer.received[mark:] if m.get_type() == "COMMAND_LONG"]
    assert b.stop() == 0
    assert any("reboot" in line for line in b.logs)
    assert again, "streams must be requested again after a reboot"
    assert after and all(abs(m.x) <= 1000 for m in after)


@pytest.mark.slow
@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_a_stop_signal_sends_zero_thrust_closes_the_log_and_exits_0(peer, paper, tmp_path, sig):
    tlog = tmp_path / "run.tlog"
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    proc = subprocess.Popen([sys.executable, "-m", "bridge.cli", "bridge",
                             str(ROOT / "configs" / "paper.toml"), "--connect", peer.url,
                             "--log", str(tlog)], env=env, stderr=subprocess.PIPE, text=True,
                            stdin=subprocess.DEVNULL)
    try:
        assert peer.wait_for(lambda m: m.get_type() == "HEARTBEAT", 10.0) is not None
        peer.send(heartbeat())
        sps = _drive(peer, paper, 0.0, 10)
        assert any((m.x, m.y, m.r) != (0, 0, 0) for m in sps)
        proc.send_signal(sig)
        rc = proc.wait(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
    last = [m for m in peer.pump(0.3) if _is_setpoint(m)]
    assert rc == 0
    assert last and all((m.x, m.y, m.r) == (0, 0, 0) for m in last)
    assert "Traceback" not in proc.stderr.read()
    log = mavutil.mavlink_connection(str(tlog))
    types = []
    while (m := log.recv_match()) is not None:
        types.append((m.get_type(), m.get_srcComponent()))
    assert ("ATTITUDE", 1) in types and ("MANUAL_CONTROL", 191) in types
    assert types[-1] == ("MANUAL_CONTROL", 191)  # the final zero setpoint is logged too


def test_bad_connection_string_is_one_line_and_status_2(tmp_path):
    from cli_helpers import run_cli
    p = run_cli("bridge", ROOT / "configs" / "paper.toml", "--connect", "udpout:no-such-host:x",
                "--duration", "1", cwd=tmp_path)
    assert p.returncode == 2, p.stderr
    assert "cannot open link" in p.stderr and "Traceback" not in p.stderr


@pytest.mark.slow
def test_the_status_line_counts_packets_lost_on_the_link(peer, paper_config, paper, tmp_path):
    b = _start(peer, paper_config, tmp_path)
    _drive(peer, paper, 0.0, 5)
    peer.conn.mav.seq = (peer.conn.mav.seq + 7) % 256  # seven packets "lost" in transit
    _drive(peer, paper, 0.25, 5)
    peer.pump(0.6)  # a status line is due every 0.5 s
    assert b.stop() == 0
    assert "dropped 7 of" in b.logs[-1]
