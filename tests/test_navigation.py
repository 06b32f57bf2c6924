"""GNSS lost, the EKF dead-reckoning, then without a position (bridge/core/navigation.py),
alone and inside BridgeCore, without sockets. The message sequence imitates what ArduSub
4.7 SITL sent with SIM_GPS1_ENABLE 0 (benchmarks/firmware_faults.py): GPS_RAW_INT fix 1
at once, EKF_STATUS_REPORT flags 0x37f → 0x65 (no horizontal position) 7.5 s later →
0xe7 (constant position) 8 s after that; back to a 3D fix and 0x37f."""

from mavwire import Wire, telemetry
from test_vehicle import SETPOINT, _core, sub_heartbeat

from bridge.core.navigation import DEAD_RECKONING, LOST, OK, NavigationWatch
from sim.wire.mav import mavlink

GOOD, NO_HORIZ, CONST = 0x37F, 0x65, 0xE7


def test_the_watch_follows_the_fix_and_the_ekf():
    nav = NavigationWatch(dead_reckoning_s=10.0)
    assert nav.state == OK and nav.gps(3, 0) is None and nav.ekf(GOOD, 0) is None
    assert nav.gps(1, 1_000_000) == DEAD_RECKONING and "fix type 1" in nav.why
    assert nav.ekf(GOOD, 2_000_000) is None            # the EKF still vouches for it
    assert nav.ekf(NO_HORIZ, 8_500_000) == LOST and "no absolute horizontal" in nav.why
    assert nav.ekf(CONST, 16_000_000) is None           # still lost
    assert nav.gps(3, 21_000_000) is None               # a fix, but the EKF has none yet
    assert nav.ekf(GOOD, 21_500_000) == OK and nav.why == ""


def test_dead_reckoning_is_trusted_only_so_long():
    nav = NavigationWatch(dead_reckoning_s=5.0)
    nav.ekf(GOOD, 0)
    assert nav.gps(0, 1_000_000) == DEAD_RECKONING
    assert nav.gps(0, 5_900_000) is None
    assert nav.gps(0, 6_000_000) == LOST and "dead reckoning for 5 s" in nav.why
    assert nav.ekf(GOOD | mavlink.EKF_GPS_GLITCHING, 7_000_000) is None
    # a fix again, but the EKF rejects it: still not trusted (the 5 s are used up)
    assert nav.gps(3, 8_000_000) is None and nav.state == LOST and "glitching" in nav.why
    assert nav.ekf(GOOD, 8_100_000) == OK
    assert nav.ekf(GOOD | mavlink.EKF_GPS_GLITCHING, 9_000_000) == DEAD_RECKONING  # anew


def test_nothing_known_is_ok():
    nav = NavigationWatch()
    assert nav.update(None) is None and nav.state == OK


def _texts(sent):
    return [m.text for _, m in sent if m.get_type() == "STATUSTEXT"]


def _run(core, veh, xp, t0, t1, fix, flags, dt=0.05):
    out = []
    for k in range(round(t0 / dt), round(t1 / dt)):
        t = k * dt
        if k % round(1 / dt) == 0:
            out += [(t, m) for m in core.handle(veh(sub_heartbeat(armed=True)), t)]
        if k % 4 == 0:  # 5 Hz, as requested
            gps = mavlink.MAVLink_gps_raw_int_message(0, fix(t), 0, 0, 0, 0, 0, 0, 0, 10)
            ekf = mavlink.MAVLink_ekf_status_report_message(flags(t), 0, 0, 0, 0, 0)
            out += [(t, m) for m in core.handle(veh(gps), t)]
            out += [(t, m) for m in core.handle(veh(ekf), t)]
        for m in telemetry(xp, t)[:2]:
            out += [(t, m) for m in core.handle(veh(m), t)]
        out += [(t, m) for m in core.tick(t)]
    return out


def _nonzero(m):
    return m.x != 0 or m.y != 0 or m.r != 0


def test_core_dead_reckons_without_adapting_then_zeroes_then_resumes(paper):
    core, logs = _core(paper)
    veh = Wire(1, 1)
    xp = paper.initial_plant_state
    records = []
    core.on_step = records.append
    first = core.handle(veh(sub_heartbeat(armed=True)), 0.0)
    asked = {m.param1 for m in first if m.get_type() == "COMMAND_LONG"
             and m.command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL}
    assert {mavlink.MAVLINK_MSG_ID_GPS_RAW_INT, mavlink.MAVLINK_MSG_ID_EKF_STATUS_REPORT} <= asked

    def fix(t):
        return 1 if 10.0 <= t < 30.0 else 3

    def flags(t):
        return NO_HORIZ if 17.5 <= t < 30.5 else GOOD

    sent = _run(core, veh, xp, 0.0, 10.0, fix, flags)
    assert records and records[-1].adapted
    n = len(records)
    sent = _run(core, veh, xp, 10.0, 17.5, fix, flags)
    texts = _texts(sent)
    assert texts == ["vesselguide: GNSS lost, dead reckoning"]
    # within one GPS_RAW_INT (0.2 s) of the lost fix: said, and still steering, not adapting
    said_at = next(t for t, m in sent if m.get_type() == "STATUSTEXT")
    assert said_at - 10.0 <= 0.2
    dr = records[n + 1:]
    assert len(dr) > 100 and not any(r.adapted for r in dr)
    assert any(_nonzero(m) for t, m in sent if m.get_type() in SETPOINT and t > said_at)
    sent = _run(core, veh, xp, 17.5, 30.5, fix, flags)
    lost_at = next(t for t, m in sent if m.get_type() == "STATUSTEXT")
    assert _texts(sent)[0] == "vesselguide: position lost, thrust zeroed" and lost_at <= 17.61
    sps = [(t, m) for t, m in sent if m.get_type() in SETPOINT]
    assert sps and not any(_nonzero(m) for t, m in sps if t >= lost_at)   # only zeros
    assert max(t for t, _ in sps) > 30.0                              # … kept alive
    assert core.counters.stale_events == 0   # it is not a stale link: no stale failsafe
    held = core.state
    k = len(records)
    sent = _run(core, veh, xp, 30.5, 33.0, fix, flags)
    assert _texts(sent)[0] == "vesselguide: GNSS back, control resumed"
    assert records[k].state == held and not records[k].adapted   # held across the gap
    assert records[-1].adapted
    assert any(_nonzero(m) for _, m in sent if m.get_type() in SETPOINT)
    assert any("dead reckoning for at most 10 s" in line for line in logs)
    assert any("position not trusted (" in line and "0x65" in line for line in logs)


def test_dead_reckoning_longer_than_allowed_zeroes(paper):
    from dataclasses import replace
    core, logs = _core(paper)
    core.s = replace(core.s, gnss_dead_reckoning_s=3.0)
    veh = Wire(1, 1)
    sent = _run(core, veh, paper.initial_plant_state, 0.0, 12.0,
                lambda t: 1 if t >= 5.0 else 3, lambda t: GOOD)
    texts = [(t, m.text) for t, m in sent if m.get_type() == "STATUSTEXT"]
    assert [x for _, x in texts] == ["vesselguide: GNSS lost, dead reckoning",
                                     "vesselguide: position lost, thrust zeroed"]
    assert 7.9 <= texts[1][0] <= 8.3
    assert any("dead reckoning for 3 s" in line for line in logs)
