"""The real daemon against a hostile vehicle (tests/hostile_peer.py): defects 2–5 of
issue 9 and the minor ones of the link (tlog, sequence counts, acks for another GCS).

Every assertion is a behaviour (bounded memory, a zero setpoint after the stream stops,
control during and after the hostile phase), waited for on events; the timing figures
are measured by benchmarks/hostile.py.
"""

from __future__ import annotations

import time

import pytest
from hostile_peer import (
    is_setpoint,
    is_zero_setpoint,
    mavlink,
    pack,
    packer,
    tau_reports,
)
from hostile_run import Flooder, bridge_against, bridge_port, fresh_step_after, rss_mb, wait_steps

from sim.wire.tlog import read_tlog


def _heartbeats(peer, since, until):
    return [t for t, m in peer.messages("HEARTBEAT", since, until)]


@pytest.mark.slow
def test_junk_with_sender_chosen_keys_does_not_grow_memory(tmp_path):
    """Defect 2: distinct unknown ids and random DEBUG_VECT/NAMED_VALUE/PARAM_VALUE names
    were each cached by pymavlink's reader, about 1 KB per key, never freed."""
    with bridge_against(tmp_path) as (peer, proc):
        assert wait_steps(peer, 10, time.monotonic(), 30.0)
        before = rss_mb(proc.p.pid)
        for kind, n in (("unknown", 120_000), ("junk", 60_000)):
            f = Flooder(bridge_port(peer), kind, 20_000, n / 20_000, n)
            f.wait()
        # the flood has been read (or dropped by the kernel) once a fresh state is controlled
        assert fresh_step_after(peer, time.monotonic(), 30.0) is not None, proc.stderr
        grown = rss_mb(proc.p.pid) - before
    assert grown < 20.0, f"RSS grew {grown:.1f} MB"


@pytest.mark.slow
def test_a_flood_does_not_starve_the_failsafe_heartbeat_or_keepalive(tmp_path):
    """Defect 3: with input arriving faster than it was parsed, the loop never reached the
    tick: no zero setpoint after the genuine stream stopped, no heartbeat."""
    with bridge_against(tmp_path) as (peer, proc):
        f = Flooder(bridge_port(peer), "junk", 0, 12.0, 50_000)
        try:
            assert fresh_step_after(peer, time.monotonic(), 10.0) is not None, \
                "no control inside the flood with the genuine stream alive"
            t_stop = time.monotonic()
            peer.genuine.clear()
            zero = peer.wait_for(is_zero_setpoint, 8.0, since=t_stop)
            assert zero is not None, "no zero setpoint after the stream stopped in the flood"
            hb = peer.wait_for(lambda m: m.get_type() == "HEARTBEAT", 5.0, since=zero[0])
            assert hb is not None, "no heartbeat inside the flood"
            keep = peer.wait_for(is_zero_setpoint, 5.0, since=zero[0] + 1e-6)
            assert keep is not None, "no zero keep-alive inside the flood"
            peer.genuine.set()
            t_back = time.monotonic()
            assert fresh_step_after(peer, t_back, 10.0) is not None, \
                "control did not resume inside the flood"
        finally:
            f.kill()
        assert fresh_step_after(peer, time.monotonic(), 10.0) is not None


@pytest.mark.slow
def test_a_two_byte_datagram_each_cycle_does_not_swallow_telemetry(tmp_path):
    """Defect 4: ``FD FF`` announces a 255-byte frame; pymavlink's UDP reader joined the
    next datagrams (the next cycle's telemetry) into it and dropped them on its CRC."""
    with bridge_against(tmp_path) as (peer, proc):
        peer.before_cycle.append(lambda p: [b"\xfd\xff"])
        t0 = time.monotonic()
        c0 = peer.cycles
        steps = wait_steps(peer, 20, t0, 30.0)
        cycles = peer.cycles - c0
        assert len(steps) >= 20, f"{len(steps)} control steps in {cycles} cycles"
        # and the steps are on current states, not on a trickle of survivors
        assert len(steps) >= 0.5 * cycles, f"{len(steps)} control steps in {cycles} cycles"
        peer.before_cycle.clear()
    assert "truncated" in proc.stderr


@pytest.mark.slow
def test_heavy_garbage_keeps_telemetry_fresh_and_the_failsafe_on_schedule(tmp_path):
    """Defect 5: 64 KB datagrams of ``00 FE`` (2.6 MB/s) grew pymavlink's buffer: steps on
    telemetry 5–22 s old, no heartbeat for 31 s, no stale event."""
    with bridge_against(tmp_path) as (peer, proc):
        f = Flooder(bridge_port(peer), "zerofe", 40, 15.0, 1)
        try:
            t0 = time.monotonic()
            steps = wait_steps(peer, 100, t0, 30.0)  # about 5 s of the garbage
            assert len(steps) >= 100
            sent = list(peer.sent_states)
            lags = []
            for t_arr, t_us in steps:
                newest = max(ms for ts, ms in sent if ts <= t_arr)
                lags.append(newest - t_us / 1000)
            # each step is on one of the last states sent, not on seconds-old telemetry
            assert max(lags) <= 1000, f"steps on telemetry up to {max(lags):.0f} ms old"
            assert len(_heartbeats(peer, t0, time.monotonic())) >= 1
            t_stop = time.monotonic()
            peer.genuine.clear()
            assert peer.wait_for(is_zero_setpoint, 8.0, since=t_stop) is not None
            peer.genuine.set()
            assert fresh_step_after(peer, time.monotonic(), 10.0) is not None
        finally:
            f.kill()


@pytest.mark.slow
def test_tlog_holds_only_what_passed_the_checks_and_drops_count_the_vehicle(tmp_path):
    """Minor: junk went into the tlog; "dropped N of M" counted every sender's sequence."""
    with bridge_against(tmp_path, name="checks") as (peer, proc):
        other = packer(42, 7)
        junk = [pack(other, mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3))
                for _ in range(30)]
        junk += [b"\x00\xfe" * 50, b"\xfd\xff", b"\xfd\x05\x00\x00\x00\x01\x01\x99\x99\x99"
                 b"abcde\x00\x00"]
        t0 = time.monotonic()
        for d in junk:
            peer.send_raw(d)
        # an ack meant for another GCS: counted, not taken as the bridge's
        peer.send(mavlink.MAVLink_command_ack_message(
            mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAV_RESULT_DENIED, 0, 0, 200, 190))
        assert fresh_step_after(peer, t0, 10.0) is not None
    log = tmp_path / "checks.tlog"
    srcs = {(m.get_srcSystem(), m.get_srcComponent()) for m in read_tlog(log)
            if m.get_type() not in ("BAD_DATA", "UNUSED")}
    bad = [m for m in read_tlog(log) if m.get_type() == "BAD_DATA"]
    assert srcs == {(1, 1), (255, 191)} and not bad, srcs  # the vehicle, the bridge (GCS id)
    stopped = [line for line in proc.stderr.splitlines() if "stopped:" in line][-1]
    # 30 heartbeats of system 42, and the 00 FE run's frames (whose headers name others)
    assert int(stopped.split("foreign ")[1].split(";")[0]) >= 30
    assert "ack_for_another 1" in stopped
    assert "dropped 0 of" in stopped  # the foreign sender's sequence numbers are not the vehicle's
    assert "stream_refused" not in stopped  # the denied ack was for another GCS


@pytest.mark.slow
def test_control_of_a_clean_stream_resumes_after_every_hostile_phase(tmp_path):
    """After a phase of each kind ends, the next clean state is controlled."""
    with bridge_against(tmp_path, name="phases") as (peer, proc):
        port = bridge_port(peer)
        for kind, rate, seconds in (("garbage", 5000, 1.0), ("fdff", 5000, 1.0),
                                    ("unknown", 5000, 1.0), ("zerofe", 40, 1.0)):
            Flooder(port, kind, rate, seconds, 5000).wait()
            hit = fresh_step_after(peer, time.monotonic(), 10.0)
            assert hit is not None and is_setpoint(peer.messages("MANUAL_CONTROL")[-1][1]), kind
        assert len(tau_reports(peer)) > 0


@pytest.mark.slow
def test_a_stream_rate_lowered_by_another_gcs_is_asserted_again(tmp_path):
    """Minor: a stream another ground station lowered (the bridge then ran at 20 Hz on
    10 Hz attitude) was never requested again."""
    with bridge_against(tmp_path, name="rates") as (peer, proc):
        assert wait_steps(peer, 10, time.monotonic(), 30.0)
        t0 = time.monotonic()
        peer.thin["ATTITUDE"] = 2  # as if another GCS had set ATTITUDE to 10 Hz
        hit = peer.wait_for(lambda m: m.get_type() == "COMMAND_LONG"
                            and m.command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL
                            and int(m.param1) == mavlink.MAVLINK_MSG_ID_ATTITUDE, 20.0, since=t0)
        assert hit is not None, "ATTITUDE at half rate was not requested again"
        assert int(hit[1].param2) == 50_000  # the control period, 20 Hz
