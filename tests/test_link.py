"""bridge.daemon.link: a datagram parsed on its own, bounded tables and buffers, per-sender limits,
and a short run of the receive-path fuzz (the long one: python -m benchmarks.fuzz_receive)."""

from __future__ import annotations

import socket
import threading

import pytest
from mavwire import heartbeat, telemetry

from benchmarks import fuzz_receive
from bridge.daemon.link import STREAM_BUFFER, BoundedCounter, Link, Receiver, split_frames
from sim.wire.mav import mavlink


def _bytes(msg, system=1, component=1) -> bytes:
    return bytes(msg.pack(mavlink.MAVLink(None, srcSystem=system, srcComponent=component)))


def _rx(**kw):
    mav = mavlink.MAVLink(None)
    mav.robust_parsing = True
    return Receiver(mav, (1, 1), **kw)


def _frames(paper, t=1.0):
    return [_bytes(m) for m in telemetry(paper.initial_plant_state, t, paper.current_ned)]


def test_a_two_byte_datagram_does_not_swallow_the_next(paper):
    rx = _rx()
    assert rx.datagram(b"\xfd\xff") == []
    got = [m.get_type() for f in _frames(paper) for m in rx.datagram(f)]
    assert got == ["ATTITUDE", "LOCAL_POSITION_NED", "DEBUG_VECT"]
    assert rx.dropped["truncated"] == 1


def test_frames_of_one_datagram_and_junk_between_them(paper):
    rx = _rx()
    data = b"\x00\x01" + b"".join(_frames(paper)) + b"\xfd\x10"
    assert [m.get_type() for m in rx.datagram(data)] == ["ATTITUDE", "LOCAL_POSITION_NED",
                                                         "DEBUG_VECT"]
    assert list(split_frames(b"\xfd\xff")) == [(0, None)]
    assert list(split_frames(b"")) == []


def test_a_datagram_of_bad_frames_is_abandoned_after_a_few():
    rx = _rx()
    bad = bytearray(_bytes(heartbeat()))
    bad[-1] ^= 0xFF  # CRC
    out = rx.datagram(bytes(bad) * 50)
    assert len(out) == 4 and all(m.get_type() == "BAD_DATA" for m in out)
    assert rx.dropped["datagram_abandoned"] == 1


def test_unknown_ids_and_sender_keys_never_grow_a_table():
    rx = _rx(max_keys=16)
    for i in range(5000):
        head = bytes([0xFD, 0, 0, 0, i & 0xFF, 1, 1]) + (30000 + i).to_bytes(3, "little")
        rx.datagram(head + b"\x00\x00")
        rx.datagram(_bytes(heartbeat(), system=2 + i % 250, component=i % 256), ("h", i))
    assert rx.dropped["unknown_id"] == 5000
    assert len(rx.foreign) <= 16 and sum(rx.foreign.values()) == 5000
    assert len(rx._buckets) <= 16
    c = BoundedCounter(3)
    for k in "abcdef":
        c.add(k)
    assert len(c) == 3 and c["other"] == 4


def test_a_sender_beyond_its_rate_is_dropped_undecoded(paper):
    rx = _rx(rate_per_s=10, burst=10)
    f = _frames(paper)[0]
    got = sum(len(rx.datagram(f, ("a", 1), now=0.0)) for _ in range(100))
    assert got == 10 and rx.dropped["rate_limited"] == 90
    # another address has a bucket of its own; time refills
    assert len(rx.datagram(f, ("b", 2), now=0.0)) == 1
    assert len(rx.datagram(f, ("a", 1), now=1.0)) == 1


def test_a_stream_resynchronises_on_garbage_and_its_buffer_is_capped(paper):
    rx = _rx()
    frames = _frames(paper)
    data = b"garbage\xfe\x03" + frames[0] + b"\xfd\x01\x02" + frames[1] + frames[2]
    got = []
    for i in range(0, len(data), 7):  # in pieces, as TCP delivers
        got += [m.get_type() for m in rx.stream(data[i:i + 7]) if m.get_type() != "BAD_DATA"]
    assert got == ["ATTITUDE", "LOCAL_POSITION_NED", "DEBUG_VECT"]
    for _ in range(100):
        rx.stream(b"\xfd\xff" + b"\x00" * 1000)
        assert rx.buffered <= STREAM_BUFFER
    assert rx.dropped["buffer_overflow"] + rx.dropped["garbage"] > 0


def test_the_vehicle_sequence_alone_counts_as_lost(paper):
    rx = _rx()
    rx.primary = ("v", 1)
    tx = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    forger = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    for k in range(10):
        m = telemetry(paper.initial_plant_state, k * 0.05)[0]
        rx.datagram(bytes(m.pack(tx)), ("v", 1))
        tx.seq = (tx.seq + 1) % 256  # pack does not count, send does
        if k == 4:
            tx.seq = (tx.seq + 3) % 256  # three lost
        for _ in range(7):  # a forger's own sequence: not the vehicle's
            rx.datagram(bytes(m.pack(forger)), ("f", 2))
            forger.seq = (forger.seq + 5) % 256
    assert (rx.vehicle_lost, rx.vehicle_received) == (3, 10)


@pytest.mark.slow
def test_udpin_answers_the_vehicle_not_the_last_sender(paper):
    link = Link("udpin:127.0.0.1:0", source_system=1, source_component=191)
    port = link._sock.getsockname()[1]
    vehicle = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    forger = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        vehicle.bind(("127.0.0.1", 0))
        vehicle.settimeout(5)
        vehicle.sendto(_bytes(heartbeat()), ("127.0.0.1", port))
        got = threading.Event()

        def poll_until_heard():
            for _ in range(500):
                if link.poll():
                    got.set()
                    return
                threading.Event().wait(0.01)

        poll_until_heard()
        assert got.is_set()
        forger.sendto(_bytes(heartbeat(), system=9), ("127.0.0.1", port))
        for _ in range(500):
            link.poll()
            if link._last_addr == forger.getsockname():
                break
            threading.Event().wait(0.01)
        link.send(mavlink.MAVLink_heartbeat_message(18, 8, 0, 0, 4, 3))
        data, _ = vehicle.recvfrom(4096)
        assert data[0] == 0xFD
    finally:
        link.close()
        vehicle.close()
        forger.close()


@pytest.mark.parametrize("bad", ["tcpin:127.0.0.1:1", "udpout:nohostport", "/no/such/tty"])
def test_bad_connection_strings_are_one_line_errors(bad):
    with pytest.raises(ValueError) as exc:
        Link(bad, source_system=1, source_component=191)
    assert "\n" not in str(exc.value)


@pytest.mark.slow
@pytest.mark.parametrize("signing", [False, True])
def test_fuzzed_datagrams_never_escape_the_receive_path(signing):
    res = fuzz_receive.run(3000, seed=7, signing=signing)
    assert res["escapes"] == 0, res["first_escape"]
    assert res["dropped_keys"] <= 64 and res["foreign_keys"] <= 64 and res["buckets"] <= 64
    assert res["stream_buffer"] <= STREAM_BUFFER
    assert res["steps"] > 0  # the genuine part of the stream was controlled


def test_only_wanted_ids_and_debug_names_are_decoded(paper):
    mav = mavlink.MAVLink(None)
    rx = Receiver(mav, (1, 1), wanted={mavlink.MAVLINK_MSG_ID_ATTITUDE,
                                       mavlink.MAVLINK_MSG_ID_DEBUG_VECT},
                  debug_names={b"VEL_WATER"})
    att, pos, water = _frames(paper)
    other = _bytes(mavlink.MAVLink_debug_vect_message(b"RANDOM1234", 1, 1, 2, 3))
    got = [m.get_type() for d in (att, pos, water, other) for m in rx.datagram(d)]
    assert got == ["ATTITUDE", "DEBUG_VECT"]
    assert rx.dropped["unused"] == 2 and rx.vehicle_received == 4
