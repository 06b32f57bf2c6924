"""GNSS lost, the EKF dead-reckoning, then without a position (bridge/core/navigation.py),
alone and inside BridgeCore, without sockets. The message sequence imitates what ArduSub
4.7 SITL sent with SIM_GPS1_ENABLE 0 (benchmarks/firmware_faults.py): GPS_RAW_INT fix 1
at once, EKF_STATUS_REPORT flags 0x37f → 0x65 (no horizontal position) 7.5 s later →
0xe7 (constant position) 8 s after that; back to a 3D fix and 0x37f."""

import pytest
from mavwire import Wire, telemetry
from test_vehicle import SETPOINT, _core, sub_heartbeat

from bridge.core.navigation import DEAD_RECKONING, LOST, OK, NavigationWatch
from controller.hold import CurrentHold, target_velocity
from controller.model import saturate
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
    # a fix again, but the EKF rejects it: still not trusted
    assert nav.gps(3, 8_000_000) is None and nav.state == LOST and "glitching" in nav.why
    assert nav.ekf(GOOD, 8_100_000) == OK


def test_a_glitching_gnss_is_not_steered_on_and_adaptation_waits_for_the_ekf_to_settle():
    """EKF_GPS_GLITCHING: the EKF's position is disputed (a lane may have taken the jump):
    lost at once, not dead reckoning; trusted again, adapting only settle_s later."""
    nav = NavigationWatch(dead_reckoning_s=10.0, settle_s=10.0)
    nav.gps(3, 0)
    nav.ekf(GOOD, 0)
    assert nav.settled(0)
    assert nav.ekf(GOOD | mavlink.EKF_GPS_GLITCHING, 1_000_000) == LOST
    assert "disputed" in nav.why and not nav.settled(2_000_000)
    assert nav.ekf(GOOD, 12_000_000) == OK
    assert not nav.settled(12_000_000) and not nav.settled(21_900_000)
    assert nav.settled(22_000_000) and nav.settled(22_100_000)
    nav.reset()
    assert nav.settled(0)


def test_nothing_known_is_ok():
    nav = NavigationWatch()
    assert nav.update(None) is None and nav.state == OK


def _texts(sent):
    return [m.text for _, m in sent if m.get_type() == "STATUSTEXT"]


def _run(core, veh, xp, t0, t1, fix, flags, dt=0.05, hb=lambda: sub_heartbeat(armed=True)):
    out = []
    for k in range(round(t0 / dt), round(t1 / dt)):
        t = k * dt
        if k % round(1 / dt) == 0:
            out += [(t, m) for m in core.handle(veh(hb()), t)]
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


@pytest.mark.parametrize("action", ["zero", "hold"])
def test_core_dead_reckons_without_adapting_then_zeroes_or_holds_then_resumes(paper, action):
    import math
    from dataclasses import replace
    core, logs = _core(paper)
    core.s = replace(core.s, position_lost=action)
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
    est = core.controller.estimates(core.state)
    sent = _run(core, veh, xp, 17.5, 30.5, fix, flags)
    lost_at = next(t for t, m in sent if m.get_type() == "STATUSTEXT")
    assert lost_at <= 17.61
    sps = [(t, m) for t, m in sent if m.get_type() in SETPOINT]
    assert max(t for t, _ in sps) > 30.0                              # … kept alive
    if action == "zero":
        assert _texts(sent)[0] == "vesselguide: position lost, thrust zeroed"
        assert sps and not any(_nonzero(m) for t, m in sps if t >= lost_at)   # only zeros
    else:
        assert _texts(sent)[0] == "vesselguide: no position, holding against current"
        # the hold's wrench against the current estimate (frozen since dead reckoning)
        held = [m for t, m in sps if t >= lost_at]
        assert len(held) >= 0.9 * 13 * paper.control_rate_hz
        assert sum(_nonzero(m) for m in held) >= 0.5 * len(held)
        vs = target_velocity(est.vc_hat, xp[2])
        assert math.hypot(*core.control.current_hold.nu) > 0.5 * math.hypot(*vs)
        assert not core.counters.step_errors
        assert core.counters.hold_setpoints == len(held)
        assert any("holding against the estimated current" in line for line in logs)
    assert core.counters.stale_events == 0   # it is not a stale link: no stale failsafe
    held = core.state
    k = len(records)
    sent = _run(core, veh, xp, 30.5, 33.0, fix, flags)
    assert _texts(sent)[0] == "vesselguide: GNSS back, control resumed"
    assert records[k].state == held and not records[k].adapted   # held across the gap
    assert not any(r.adapted for r in records[k:])   # the EKF settling (gnss_settle_s)
    k = len(records)
    sent += _run(core, veh, xp, 33.0, 41.0, fix, flags)
    settled = [r.adapted for r in records[k:]]
    assert not any(settled[:10]) and settled[-1]      # adapting 10 s after 30.5 s
    assert next(r.t_us for r in records[k:] if r.adapted) >= 40_500_000
    assert any(_nonzero(m) for _, m in sent if m.get_type() in SETPOINT)
    assert any("dead reckoning for at most 10 s" in line for line in logs)
    assert any("position not trusted (" in line and "0x65" in line for line in logs)


@pytest.mark.parametrize("nu0", [(0.0, 0.0, 0.0), (0.5, 0.2, 0.02)])
def test_the_hold_keeps_the_vessel_still_against_the_current(paper, nu0):
    """The paper's vessel in its 1.4 m/s current, estimates = truth, from drifting with the
    water (ν = 0) or moving along the path: held, it stops within 8 m and stays; with zero
    thrust it drifts 90-140 m."""
    import math
    plant, model = paper.plant, paper.model
    x0 = (0.0, 0.0, math.radians(90.0), *nu0)
    for hold in (True, False):
        h = CurrentHold(model)
        h.start(nu0, x0[2], 0)
        xp, t = x0, 0.0
        dist = []
        for _ in range(2000):   # 100 s at 20 Hz, the plant in 10 ms steps
            tau = (0.0, 0.0, 0.0)
            if hold:
                tau = saturate(h.wrench(round(t * 1e6), xp[2], xp[5], paper.current_ned,
                                        model.phi_u), model.tau_max)[0]
                h.applied(tau)
            for _ in range(5):
                xp = plant.rk4_step(xp, tau, 0.01, t)
                t += 0.01
            dist.append(math.hypot(xp[0], xp[1]))
        if hold:
            # from drifting with the water (1.4 m/s over ground) the velocity loop
            # (k_ν = 0.2 /s) stops it within about 1.4 / 0.2 = 7 m
            assert max(dist) < 8.0 and dist[-1] - dist[-200] < 0.2, (max(dist), dist[-1])
            assert abs(xp[2] - x0[2]) < 0.05
        else:
            assert dist[-1] > 60.0


def test_a_gnss_jump_is_not_steered_on_until_the_ekf_has_judged_it():
    """Two consecutive fixes 5 m apart that their velocity does not explain: lost at once
    (the EKF flags GPS_GLITCHING only about 1.2 s later), for jump_wait_s; moving fixes
    that their velocity explains, and 1 m of noise, are no jump."""
    import math
    nav = NavigationWatch(jump_m=4.0, jump_wait_s=3.0)
    nav.ekf(GOOD, 0)
    lat0, deg = 387369000, 1e7 / 111_319.49   # degE7 per metre north
    t = 0
    for k in range(20):   # 2 m/s north, fixes at 5 Hz, ±1 m of noise
        t = k * 200_000
        noise = 1.0 if k % 2 else -1.0
        assert nav.gps(3, t, (t, round(lat0 + (0.4 * k + noise) * deg), -91427000, 200, 0)) \
            in (None, OK)
        assert nav.state == OK
    lat = lat0 + (0.4 * 20 + 1.0) * deg   # where the last fix (noise +1 m) predicts
    t += 200_000
    assert nav.gps(3, t, (t, round(lat + 5.0 * deg), -91427000, 200, 0)) == LOST
    assert "jumped 5." in nav.why
    t2 = t + 1_200_000
    assert nav.ekf(GOOD | mavlink.EKF_GPS_GLITCHING, t2) is None   # the EKF agrees: still lost
    assert nav.ekf(GOOD, t + 2_900_000) is None                   # within jump_wait_s
    assert nav.ekf(GOOD, t + 3_000_000) == OK                     # judged: not a glitch
    assert math.isclose(nav.jump, 5.4, abs_tol=0.2)


def test_arm_waits_for_a_trusted_position_then_arms_once(paper):
    """--arm against a vehicle whose EKF has no absolute position yet (ArduRover's builtin
    motorboat armed ~14 s before its EKF had one, and drifted meanwhile: the bridge would
    only have held): no ARM request while the navigation watch distrusts the position, the
    wait line says why; one as soon as it is trusted."""
    core, logs = _core(paper, arm=True, mode="MANUAL")
    veh = Wire(1, 1)
    xp = paper.initial_plant_state

    def arms(sent):
        return [t for t, m in sent if m.get_type() == "COMMAND_LONG"
                and m.command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM and m.param1 == 1]

    def feed(t0, t1, fix_type, flags):
        return _run(core, veh, xp, t0, t1, lambda t: fix_type, lambda t: flags,
                    hb=lambda: sub_heartbeat(mode=19))

    waiting = feed(0.0, 20.0, 0, NO_HORIZ)
    assert core.st.nav.state == LOST
    assert not [t for t in arms(waiting) if t >= 0.5], arms(waiting)  # none once it is known
    assert any("a trusted position before --arm" in line and "no absolute horizontal"
               in line for line in logs), logs
    trusted = feed(20.0, 23.0, 3, GOOD)
    assert core.st.nav.state == OK
    assert arms(trusted) and arms(trusted)[0] < 20.5, arms(trusted)


def test_positions_stopping_at_a_speedup_trip_the_failsafe_on_the_vehicle_clock(paper):
    """A vehicle 40x faster than the wall clock (SITL at a speedup) whose position streams
    stop while its attitude runs on: 1 s of wall time is 40 s of its time, so the
    wall-clock failsafe alone would let the keep-alive re-send, for that long, a setpoint
    computed on data seconds old (seen in the soak: 15 s). After telemetry_timeout_s of
    the vehicle's time without a complete state: the stale STATUSTEXT and zero thrust;
    fresh states again: control resumes."""
    from test_vehicle import _core as core_of
    core, logs = core_of(paper)
    veh = Wire(1, 1)
    xp = paper.initial_plant_state
    speedup, dt = 40.0, 0.05
    sent = []

    def feed(t0, t1, with_position):
        for k in range(round(t0 / dt), round(t1 / dt)):
            t = k * dt
            wall = t / speedup
            if k % 20 == 0:
                sent.extend((t, m) for m in core.handle(veh(sub_heartbeat(armed=True)), wall))
            msgs = telemetry(xp, t)[:2] if with_position else telemetry(xp, t)[:1]
            for m in msgs:
                sent.extend((t, m) for m in core.handle(veh(m), wall))
            sent.extend((t, m) for m in core.tick(wall))

    feed(0.0, 10.0, True)
    assert core.counters.steps > 150 and not core.st.stale
    n = len(sent)
    feed(10.0, 45.0, False)              # 0.875 s of wall time, under the 1 s timeout
    gap = sent[n:]
    texts = [(t, m.text) for t, m in gap if m.get_type() == "STATUSTEXT"]
    assert texts and texts[0][1] == "vesselguide: telemetry stale, thrust zeroed", texts
    assert texts[0][0] <= 10.0 + 1.0 + 2 * dt, texts       # 1 s of the vehicle's time
    # no setpoint but zeros once its data is older than the timeout
    late = [m for t, m in gap if m.get_type() in SETPOINT and t > 11.0 + 2 * dt]
    assert late and all(not _nonzero(m) for m in late), late[:3]
    assert any("of the vehicle's time" in line for line in logs), logs[-5:]
    feed(45.0, 47.0, True)
    assert not core.st.stale
    back = [m for t, m in sent if t >= 45.0 and m.get_type() in SETPOINT]
    assert any(_nonzero(m) for m in back)
