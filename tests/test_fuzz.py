"""Property-based tests of the telemetry decoder and of the bridge's receive path.

The receive path is fed a byte stream, as from a socket: pymavlink's robust parser,
then BridgeCore.handle. Invariants: no exception escapes; no NaN or out-of-range
setpoint is ever produced; every rejected input is counted by reason; a clean stream
after the garbage is controlled normally.
"""

import math

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from mavwire import heartbeat, telemetry

from bridge.core.bridge import BridgeCore, BridgeSettings
from sim.wire.codecs import (
    Attitude,
    GlobalPosition,
    Position,
    Rejected,
    WaterVelocity,
    decode_telemetry,
)
from sim.wire.mav import mavlink

EXAMPLES = 300  # per property; the README's reliability table quotes this budget

wild = st.one_of(st.floats(allow_nan=True, allow_infinity=True, width=32),
                 st.sampled_from([0.0, -0.0, 1e30, -1e30, 3.4e38, math.nan, math.inf]))
u32 = st.integers(0, 2**32 - 1)
i32 = st.integers(-2**31, 2**31 - 1)
i16 = st.integers(-2**15, 2**15 - 1)


def _msgs():
    return st.one_of(
        st.builds(lambda t, a, b, c, d, e, f: mavlink.MAVLink_attitude_message(t, a, b, c, d, e, f),
                  u32, wild, wild, wild, wild, wild, wild),
        st.builds(lambda t, a, b, c, d, e, f: mavlink.MAVLink_local_position_ned_message(
            t, a, b, c, d, e, f), u32, wild, wild, wild, wild, wild, wild),
        st.builds(lambda t, la, lo, vx, vy: mavlink.MAVLink_global_position_int_message(
            t, la, lo, 0, 0, vx, vy, 0, 0), u32, i32, i32, i16, i16),
        st.builds(lambda t, x, y, z: mavlink.MAVLink_debug_vect_message(b"VEL_WATER", t, x, y, z),
                  st.integers(0, 2**64 - 1), wild, wild, wild),
    )


def _wire(msg, system=1, component=1):
    mav = mavlink.MAVLink(None, srcSystem=system, srcComponent=component)
    rx = mavlink.MAVLink(None)
    return rx.parse_char(bytes(msg.pack(mav)))


@settings(max_examples=EXAMPLES, deadline=None)
@given(_msgs())
def test_decoder_returns_finite_plausible_samples_or_rejects(msg):
    m = _wire(msg)
    try:
        s = decode_telemetry(m)
    except Rejected as r:
        assert r.reason in {"non_finite", "out_of_range", "no_fix"}
        return
    assert isinstance(s, (Attitude, Position, GlobalPosition, WaterVelocity))
    vals = [getattr(s, f) for f in s.__slots__ if f != "t_us"]
    assert all(math.isfinite(v) for v in vals)
    assert isinstance(s.t_us, int) and s.t_us >= 0


# ---- the receive loop ---------------------------------------------------------------------

KINDS = ("garbage", "truncated", "bad_crc", "wild", "foreign", "duplicate", "older", "reset",
         "clean")


def _stream(draw_events, paper):
    """Bytes of a stream of events, and how many of each bad kind were sent."""
    tx = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    stranger = mavlink.MAVLink(None, srcSystem=42, srcComponent=1)
    out = bytearray(heartbeat().pack(tx))
    t = t_max = 10.0
    xp = paper.initial_plant_state
    for kind, payload in draw_events:
        if kind == "garbage":
            out += payload
        elif kind == "truncated":
            pkt = telemetry(xp, t)[0].pack(tx)
            out += pkt[: max(1, len(pkt) * payload[0] // 256 if payload else 3)]
        elif kind == "bad_crc":
            pkt = bytearray(telemetry(xp, t)[1].pack(tx))
            pkt[-1] ^= 0x5A
            out += pkt
        elif kind == "wild":
            att, lpn, vw = telemetry(xp, t)
            lpn.x = math.nan
            vw.y = math.inf
            t += 0.05
            out += att.pack(tx) + lpn.pack(tx) + vw.pack(tx)
        elif kind == "foreign":
            for m in telemetry(xp, t):
                out += m.pack(stranger)
        elif kind == "duplicate":
            for m in telemetry(xp, t):
                out += m.pack(tx)
            for m in telemetry(xp, t):
                out += m.pack(tx)
        elif kind == "older":
            for m in telemetry(xp, t - 0.3):
                out += m.pack(tx)
        elif kind == "reset":
            t = 0.5
        else:
            t += 0.05
            for m in telemetry(xp, t):
                out += m.pack(tx)
        t_max = max(t_max, t)
    return bytes(out), t_max


events = st.lists(st.tuples(st.sampled_from(KINDS), st.binary(min_size=0, max_size=60)),
                  min_size=1, max_size=40)


def _check_setpoint(m, tau_max):
    t = m.get_type()
    if t == "MANUAL_CONTROL":
        assert all(-1000 <= v <= 1000 for v in (m.x, m.y, m.r)) and m.z == 500
    elif t == "SET_ACTUATOR_CONTROL_TARGET":
        assert all(math.isfinite(c) and -1.0 <= c <= 1.0 for c in m.controls)
    elif t == "DEBUG_VECT":
        assert all(math.isfinite(v) for v in (m.x, m.y, m.z))
    elif t == "NAMED_VALUE_FLOAT":
        assert math.isfinite(m.value)


@settings(max_examples=EXAMPLES, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
@pytest.mark.slow
@given(evs=events, encoder=st.sampled_from(["manual_control", "actuator_control_target"]))
def test_receive_loop_survives_any_stream_and_recovers(paper, evs, encoder):
    core = BridgeCore(paper.controller, paper.initial_controller_state,
                      BridgeSettings(encoder=encoder), paper.model.tau_max, paper.control_rate_hz)
    data, t = _stream(evs, paper)
    rx = mavlink.MAVLink(None)
    rx.robust_parsing = True
    tx = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    # then a clean stream, after everything else on the vehicle clock: 1 s of it, since a
    # stray start byte with a large length field (garbage b"\xfd\xf5") makes the parser take
    # the next ~260 bytes as one frame and re-scan them byte by byte after its CRC fails —
    # six 50 ms steps of this stream, found by hypothesis — and the gate then drops the first
    # sample after the gap; what follows must be controlled normally
    clean_times = [round((t + 1.0 + 0.05 * k) * 1000) for k in range(20)]
    for t_ms in clean_times:
        for m in telemetry(paper.initial_plant_state, t_ms / 1000):
            data += bytes(m.pack(tx))
    parsed, sent = [], []
    for i in range(0, len(data), 37):  # arbitrary chunking, as datagrams or reads would
        for m in rx.parse_buffer(data[i:i + 37]) or []:
            parsed.append(m)
            sent += core.handle(m, 0.0)
    for m in sent:
        _check_setpoint(m, paper.model.tau_max)
    c = core.counters
    # every input the parser delivered is accounted for, by reason
    bad = sum(m.get_type() == "BAD_DATA" for m in parsed)
    assert c.rejected["bad_data"] == bad
    good = [m for m in parsed if m.get_type() != "BAD_DATA"]
    assert c.foreign == sum((m.get_srcSystem(), m.get_srcComponent()) != (1, 1) for m in good)
    ours = [m for m in good if (m.get_srcSystem(), m.get_srcComponent()) == (1, 1)]
    assert c.rejected["non_finite"] == sum(not _finite_fields(m) for m in ours)
    assert sum(c.received.values()) == len(ours)
    # and the clean stream at the end is controlled normally
    assert core.last_record is not None
    assert core.last_record.t_ms == clean_times[-1]
    n_sp = sum(m.get_type() in ("MANUAL_CONTROL", "SET_ACTUATOR_CONTROL_TARGET") for m in sent)
    assert n_sp >= 5


def _finite_fields(m) -> bool:
    t = m.get_type()
    if t == "ATTITUDE":
        vals = (m.yaw, m.yawspeed)
    elif t == "LOCAL_POSITION_NED":
        vals = (m.x, m.y, m.vx, m.vy)
    elif t == "DEBUG_VECT":
        vals = (m.x, m.y, m.z)
    else:
        vals = ()
    return all(math.isfinite(v) for v in vals)
