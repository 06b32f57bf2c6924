"""MAVLink 2 signing: key files, rejection of unsigned, wrongly signed and replayed packets,
and a signed SITL run that a forger on loopback cannot move."""

import csv
import hashlib
import os
import threading
import time
from dataclasses import replace

import pytest
from cli_helpers import ROOT, run_cli
from mavwire import heartbeat, telemetry
from peer import BridgeThread, Peer
from procs import bridge, plant

from bridge.core.bridge import BridgeSettings
from sim.wire import signing
from sim.wire.mav import mavlink, mavutil

KEY = bytes(range(32))


def _key_file(tmp_path, data=KEY, mode=0o600, name="key"):
    p = tmp_path / name
    p.write_bytes(data)
    os.chmod(p, mode)
    return p


def test_key_file_forms(tmp_path):
    assert signing.load_key(_key_file(tmp_path)) == KEY
    phrase = _key_file(tmp_path, b"correct horse battery staple\n", name="phrase")
    assert signing.load_key(phrase) == hashlib.sha256(b"correct horse battery staple").digest()


@pytest.mark.parametrize("problem, expected", [
    ("missing", "No such file"), ("group_readable", "readable by group or others"),
    ("world_readable", "readable by group or others"), ("empty", "empty"),
    ("directory", "not a regular file")])
def test_bad_key_files_are_refused(tmp_path, problem, expected):
    if problem == "missing":
        path = tmp_path / "nope"
    elif problem == "directory":
        path = tmp_path / "dir"
        path.mkdir(mode=0o700)
    else:
        mode = {"group_readable": 0o640, "world_readable": 0o604, "empty": 0o600}[problem]
        path = _key_file(tmp_path, b"" if problem == "empty" else KEY, mode)
    with pytest.raises(signing.KeyError_, match=expected):
        signing.load_key(str(path))


@pytest.mark.parametrize("command", ["bridge", "plant", "sitl"])
def test_every_command_rejects_an_exposed_key_file_with_status_2(tmp_path, command):
    key = _key_file(tmp_path, mode=0o644)
    extra = {"bridge": ["--connect", "udpout:127.0.0.1:9"], "plant": ["--listen",
             "udpin:127.0.0.1:0"], "sitl": []}[command]
    p = run_cli(command, ROOT / "configs" / "paper.toml", *extra, "--signing-key", key,
                cwd=tmp_path, timeout=30)
    assert p.returncode == 2
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and "readable by group or others" in lines[0]


class _Sink:
    def __init__(self):
        self.buf = bytearray()

    def write(self, b):
        self.buf += b


def _signed_sender(key, ts, system=1, component=1):
    mav = mavlink.MAVLink(_Sink(), srcSystem=system, srcComponent=component)
    mav.signing.secret_key = key
    mav.signing.sign_outgoing = True
    mav.signing.link_id = 0
    mav.signing.timestamp = ts
    return mav


def _receiver(key):
    class Conn:
        pass
    c = Conn()
    c.mav = mavlink.MAVLink(None)
    c.mav.robust_parsing = True

    def setup(k, **kw):
        c.mav.signing.secret_key = k
        c.mav.signing.sign_outgoing = kw.get("sign_outgoing", False)
        c.mav.signing.allow_unsigned_callback = kw.get("allow_unsigned_callback")
        c.mav.signing.timestamp = 1
    c.setup_signing = setup
    signing.enable(c, key)
    return c.mav


def _packet(mav, msg):
    mav.file.buf.clear()
    mav.send(msg)
    return bytes(mav.file.buf)


def test_unsigned_wrongly_signed_and_replayed_packets_are_rejected():
    rx = _receiver(KEY)
    att = mavlink.MAVLink_attitude_message(1, 0, 0, 0.5, 0, 0, 0)
    good = _packet(_signed_sender(KEY, 10_000), att)
    assert rx.parse_char(good).get_type() == "ATTITUDE"
    assert rx.parse_char(good).get_type() == "BAD_DATA"  # the same packet again: a replay
    wrong = _packet(_signed_sender(b"x" * 32, 20_000), att)
    assert rx.parse_char(wrong).get_type() == "BAD_DATA"
    unsigned = bytes(att.pack(mavlink.MAVLink(None, srcSystem=1, srcComponent=1)))
    assert rx.parse_char(unsigned).get_type() == "BAD_DATA"
    later = _packet(_signed_sender(KEY, 30_000), att)
    assert rx.parse_char(later).get_type() == "ATTITUDE"


def test_a_forged_future_timestamp_does_not_lock_out_the_genuine_stream():
    """pymavlink records a packet's timestamp before checking its signature; a forger could
    then push the stream's timestamp far ahead. Our check verifies the signature first."""
    rx = _receiver(KEY)
    att = mavlink.MAVLink_attitude_message(1, 0, 0, 0.5, 0, 0, 0)
    forged = _packet(_signed_sender(b"f" * 32, 2**47), att)  # wrong key, far-future time
    assert rx.parse_char(forged).get_type() == "BAD_DATA"
    genuine = _packet(_signed_sender(KEY, 50_000), att)
    assert rx.parse_char(genuine).get_type() == "ATTITUDE"


@pytest.mark.slow
def test_a_signed_bridge_ignores_unsigned_and_wrong_key_telemetry(paper_config, paper,
                                                                  tmp_path):
    peer = Peer()
    try:
        b = BridgeThread(paper_config, peer.url, replace(BridgeSettings(), keepalive_s=10.0),
                         signing_key=KEY)
        assert peer.wait_for(lambda m: m.get_type() == "HEARTBEAT", 5.0) is not None
        # unsigned, then signed with another key: nothing is controlled
        for key in (None, b"z" * 32):
            if key is not None:
                peer.conn.setup_signing(key, sign_outgoing=True)
            peer.send(heartbeat())
            for k in range(5):
                for m in telemetry(paper.initial_plant_state, 0.05 * k):
                    peer.send(m)
            got = [m for m in peer.pump(0.3) if m.get_type() == "MANUAL_CONTROL"]
            assert got == []
        peer.conn.setup_signing(KEY, sign_outgoing=True)
        peer.send(heartbeat())
        for k in range(10, 15):
            for m in telemetry(paper.initial_plant_state, 0.05 * k):
                peer.send(m)
        ok = peer.wait_for(lambda m: m.get_type() == "MANUAL_CONTROL", 3.0)
        assert ok is not None and ok.get_signed()
        assert b.stop() == 0
        assert "bad_signature" in b.logs[-1]
    finally:
        peer.close()


def _forger(port, stop, started):
    """Floods the plant with full-thrust setpoints: unsigned, and signed with another key."""
    unsigned = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=1,
                                          source_component=191)
    wrong = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=1,
                                       source_component=191)
    wrong.setup_signing(b"w" * 32, sign_outgoing=True)
    n = 0
    while not stop.is_set() and n < 200_000:
        for c in (unsigned, wrong):
            c.mav.manual_control_send(1, 1000, 1000, 500, 1000, 0)
            c.mav.set_actuator_control_target_send(0, 0, 1, 1, [1.0] * 8)
        n += 1
        if n == 10:
            started.set()
        time.sleep(0.0005)
    unsigned.close()
    wrong.close()


def _lockstep_run(tmp_path, name, *key_args, forger=False):
    p = plant(tmp_path, name, "--duration", "60", *key_args)
    stop, started = threading.Event(), threading.Event()
    t = None
    try:
        addr = p.ready()
        if forger:  # flooding before the bridge starts, and all through the run
            t = threading.Thread(target=_forger, args=(int(addr.split(":")[1]), stop, started),
                                 daemon=True)
            t.start()
            assert started.wait(10)
        b = bridge(tmp_path, f"{name}_bridge", addr, *key_args)
        assert p.wait(120) == 0
        b.signal()
        assert b.wait(15) == 0
    finally:
        stop.set()
        if t is not None:
            t.join(10)
        p.close()
    with open(tmp_path / f"{name}.csv", newline="") as fh:
        return list(csv.reader(fh)), p.stderr


@pytest.fixture(scope="module")
def unsigned_run(tmp_path_factory):
    """The 60 s lockstep run without a forger and without signing: the reference of both
    tests below (made once)."""
    rows, _ = _lockstep_run(tmp_path_factory.mktemp("unsigned"), "unsigned")
    return rows


@pytest.mark.slow
def test_a_forger_cannot_move_a_signed_vessel(tmp_path, unsigned_run):
    key = _key_file(tmp_path)
    signed, err = _lockstep_run(tmp_path, "signed", "--signing-key", key, forger=True)
    assert len(signed) == len(unsigned_run) == 1202  # header + 1201 steps
    assert signed == unsigned_run  # bit for bit: no forged setpoint was ever applied
    rejected = int(err.split("bad_signature=")[1].split()[0].rstrip(";,"))
    assert rejected > 100


@pytest.mark.slow
def test_without_signing_the_same_forger_does_move_the_vessel(tmp_path, unsigned_run):
    """The contrast that shows the signed test above can fail."""
    forged, _ = _lockstep_run(tmp_path, "forged", forger=True)
    assert forged != unsigned_run
