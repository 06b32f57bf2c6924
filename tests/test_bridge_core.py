"""BridgeCore without sockets: the plumbing is exact, and each failsafe does what it says."""

import math
from dataclasses import replace

import numpy as np
import pytest
from mavwire import Wire, f32, heartbeat, telemetry

from bridge.core.bridge import BridgeCore, BridgeSettings, VelocitySource
from controller.adaptive import Measurement
from controller.model import saturate
from sim.runner import Mode, run
from sim.wire import codecs
from sim.wire.codecs import Encoder, normalise
from sim.wire.mav import mavlink

SETPOINT = {"SET_ACTUATOR_CONTROL_TARGET", "MANUAL_CONTROL", "RC_CHANNELS_OVERRIDE"}


def _core(paper, **kw):
    logs = []
    s = BridgeSettings(**kw)
    core = BridgeCore(paper.controller, paper.initial_controller_state, s,
                      paper.model.tau_max, paper.control_rate_hz, log=logs.append)
    return core, logs


def _decode_tau(msg, tau_max, rc):
    """The plant's side of each encoder, written out here independently."""
    t = msg.get_type()
    if t == "SET_ACTUATOR_CONTROL_TARGET":
        n = (msg.controls[3], msg.controls[4], msg.controls[2])
    elif t == "MANUAL_CONTROL":
        n = (msg.x / 1000, msg.y / 1000, msg.r / 1000)
    else:
        ch = [getattr(msg, f"chan{i}_raw") for i in range(1, 19)]
        n = tuple((ch[c - 1] - rc.trim_us) / rc.range_us
                  for c in (rc.surge_channel, rc.sway_channel, rc.yaw_channel))
    return tuple(a * b for a, b in zip(n, tau_max, strict=True))


def _loop(paper, core, seconds):
    """A plant driven through the core, messages packed and parsed both ways."""
    veh, wire_out = Wire(1, 1), Wire(1, 191)
    plant = paper.plant
    n_sub = paper.plant_steps_per_control
    dt = 1.0 / paper.control_rate_hz
    xp = paper.initial_plant_state
    core.handle(veh(heartbeat()), 0.0)
    traj, tau = [], (0.0, 0.0, 0.0)
    for k in range(round(seconds / dt)):
        if k % round(1 / dt) == 0:
            traj.append(xp)
        out = []
        for m in telemetry(xp, k * dt, paper.current_ned):
            out += core.handle(veh(m), k * dt)
        sps = [wire_out(m) for m in out if m.get_type() in SETPOINT]
        assert len(sps) <= 1
        if sps:
            tau = _decode_tau(sps[0], paper.model.tau_max, core.s.rc)
        for _ in range(n_sub):
            xp = plant.rk4_step(xp, tau, dt / n_sub)
    return np.array(traj)


def _wire_hooks(paper, scale=None):
    tm = paper.model.tau_max

    def sensor(m):
        return Measurement(tuple(f32(v) for v in m.eta), tuple(f32(v) for v in m.nu_r))

    def actuator(t, tau):
        n = normalise(saturate(tau, tm)[0], tm)
        n = [f32(a) for a in n] if scale is None else [round(a * scale) / scale for a in n]
        return tuple(a * b for a, b in zip(n, tm, strict=True))

    return sensor, actuator


@pytest.mark.parametrize("encoder, scale", [("actuator_control_target", None),
                                            ("manual_control", 1000),
                                            ("rc_override", 500)])
def test_core_loop_is_the_in_process_sampled_loop_exactly(paper, encoder, scale):
    """Same states, same dt, same arithmetic: with the in-process loop given the wire's
    float32 sensors and the encoder's quantisation, the trajectories are identical."""
    core, _ = _core(paper, encoder=Encoder(encoder))
    traj = _loop(paper, core, 30.0)
    sensor, actuator = _wire_hooks(paper, scale)
    ref = run(paper, mode=Mode.SAMPLED, duration_s=29.0, sensor_hook=sensor, tau_hook=actuator)
    xy = np.array([[r["x"], r["y"]] for r in ref.rows])
    np.testing.assert_array_equal(traj[:, :2], xy)


def test_dt_comes_from_vehicle_timestamps_not_the_wall_clock(paper):
    """Two cores fed the same telemetry at different wall times compute the same wrench."""
    a, _ = _core(paper)
    b, _ = _core(paper)
    veh = Wire(1, 1)
    xp = paper.initial_plant_state
    for core, wall in ((a, lambda k: 0.05 * k), (b, lambda k: 7.0 + 0.9 * k * k)):
        core.handle(veh(heartbeat()), wall(0))
        for k in range(10):
            for m in telemetry(xp, 0.05 * k, paper.current_ned):
                core.handle(veh(m), wall(k))
    assert a.state == b.state and a.last_record.tau == b.last_record.tau


def test_messages_from_other_ids_are_ignored(paper):
    core, _ = _core(paper)
    stranger = Wire(7, 1)
    other_comp = Wire(1, 42)
    core.handle(Wire(1, 1)(heartbeat()), 0.0)
    for w in (stranger, other_comp):
        for m in telemetry(paper.initial_plant_state, 0.0):
            assert core.handle(w(m), 0.0) == []
    assert core.counters.foreign == 6 and core.counters.steps == 0


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf, 1e9])
def test_non_finite_or_absurd_fields_are_rejected_and_counted(paper, bad):
    core, _ = _core(paper)
    veh = Wire(1, 1)
    core.handle(veh(heartbeat()), 0.0)
    att, lpn, vw = telemetry(paper.initial_plant_state, 0.0)
    lpn.x = bad
    outs = [core.handle(veh(m), 0.0) for m in (att, lpn, vw)]
    assert not any(m.get_type() in SETPOINT for o in outs for m in o)
    reason = "non_finite" if not math.isfinite(bad) else "out_of_range"
    assert core.counters.rejected[reason] == 1 and core.counters.steps == 0
    # the next clean sample is controlled normally
    lpn2 = telemetry(paper.initial_plant_state, 0.0)[1]
    out = core.handle(veh(lpn2), 0.0)
    assert [m.get_type() for m in out if m.get_type() in SETPOINT] == ["MANUAL_CONTROL"]


def test_duplicates_and_out_of_order_samples_are_dropped(paper):
    core, _ = _core(paper)
    veh = Wire(1, 1)
    core.handle(veh(heartbeat()), 0.0)
    for t in (0.0, 0.05, 0.1):
        for m in telemetry(paper.initial_plant_state, t):
            core.handle(veh(m), t)
    steps = core.counters.steps
    for m in telemetry(paper.initial_plant_state, 0.1):   # duplicate
        core.handle(veh(m), 0.2)
    for m in telemetry(paper.initial_plant_state, 0.05):  # older
        core.handle(veh(m), 0.2)
    assert core.counters.steps == steps
    assert core.counters.rejected["duplicate"] == 3
    assert core.counters.rejected["out_of_order"] == 3


def test_stale_telemetry_zeroes_thrust_freezes_adaptation_and_recovers(paper):
    core, logs = _core(paper, telemetry_timeout_s=1.0)
    veh = Wire(1, 1)
    core.handle(veh(heartbeat()), 0.0)
    core.tick(0.0)
    xp = paper.initial_plant_state
    for k in range(10):
        for m in telemetry(xp, 0.05 * k):
            core.handle(veh(m), 0.05 * k)
    frozen = core.state
    out = core.tick(1.6)  # 1.15 s after the last fresh state
    types = [m.get_type() for m in out]
    assert "STATUSTEXT" in types and "MANUAL_CONTROL" in types
    zero = next(m for m in out if m.get_type() == "MANUAL_CONTROL")
    assert (zero.x, zero.y, zero.r) == (0, 0, 0)
    assert core.stale and any("zero thrust" in line for line in logs)
    later = core.tick(1.9)  # zero setpoints keep coming while stale
    assert [(m.x, m.y, m.r) for m in later if m.get_type() == "MANUAL_CONTROL"] == [(0, 0, 0)]
    assert core.state == frozen
    # telemetry returns 5 s later on the vehicle clock: the state is held across the gap
    for m in telemetry(xp, 5.45):
        out = core.handle(veh(m), 6.0)
    assert not core.stale and core.counters.gaps == 1
    assert core.state.vc_hat == frozen.vc_hat and core.state.gamma == frozen.gamma
    assert any(m.get_type() == "MANUAL_CONTROL" and m.x != 0 for m in out)
    for m in telemetry(xp, 5.5):
        core.handle(veh(m), 6.05)
    assert core.state.vc_hat != frozen.vc_hat  # adapting again


def test_a_vehicle_reboot_restarts_the_timeline_without_a_huge_or_negative_dt(paper):
    core, logs = _core(paper)
    veh = Wire(1, 1)
    core.handle(veh(heartbeat()), 0.0)
    xp = paper.initial_plant_state
    for k in range(200):  # 10 s
        for m in telemetry(xp, 0.05 * k):
            core.handle(veh(m), 0.05 * k)
    before = core.state
    steps = core.counters.steps
    seen = []
    for k in range(3):  # vehicle came back with its clock at 0
        for m in telemetry(xp, 0.05 * k):
            seen += core.handle(veh(m), 10.0 + 0.05 * k)
    assert core.counters.reboots == 1
    assert any("reboot" in line for line in logs)
    assert any(m.get_type() == "COMMAND_LONG" for m in seen)  # streams requested again
    # the first step after the reboot does not integrate (no dt), later ones use 50 ms
    assert core.counters.steps > steps
    assert abs(core.state.gamma - before.gamma) < 3 * 0.05 * 1.0


def test_a_single_backwards_timestamp_is_not_a_reboot(paper):
    core, _ = _core(paper)
    veh = Wire(1, 1)
    core.handle(veh(heartbeat()), 0.0)
    for k in range(100):
        for m in telemetry(paper.initial_plant_state, 0.05 * k):
            core.handle(veh(m), 0.0)
    att = telemetry(paper.initial_plant_state, 0.2)[0]
    core.handle(veh(att), 0.0)
    assert core.counters.reboots == 0 and core.counters.rejected["reboot_pending"] == 1


def test_saturation_is_applied_and_counted(paper):
    tiny = replace(paper.model, tau_max=(50.0, 50.0, 5.0))
    sc = replace(paper, model=tiny)
    core = BridgeCore(sc.controller, sc.initial_controller_state, BridgeSettings(),
                      tiny.tau_max, sc.control_rate_hz)
    veh = Wire(1, 1)
    core.handle(veh(heartbeat()), 0.0)
    out = []
    for m in telemetry(sc.initial_plant_state, 0.0):
        out += core.handle(veh(m), 0.0)
    sp = next(m for m in out if m.get_type() == "MANUAL_CONTROL")
    assert (sp.x, sp.y, sp.r) == (1000, 1000, 1000)
    assert core.counters.saturated == [1, 1, 1]
    assert core.last_record.tau == (50.0, 50.0, 5.0)


def test_ground_velocity_source_uses_the_current_estimate(paper):
    core, _ = _core(paper, velocity_source=VelocitySource.GROUND)
    veh = Wire(1, 1)
    core.handle(veh(heartbeat()), 0.0)
    xp = (30.0, 0.0, math.pi / 2, 0.4, 0.1, 0.0)
    att, lpn, _ = telemetry(xp, 0.0, paper.current_ned)
    core.handle(veh(att), 0.0)
    out = core.handle(veh(lpn), 0.0)  # complete without VEL_WATER
    assert any(m.get_type() == "MANUAL_CONTROL" for m in out)
    # ν_r ≈ Jᵀ (v_ground − v̂_c) with v̂_c = 0.7 v_c: the sensed u_r differs from the truth
    exp = paper.controller.evaluate(
        paper.initial_controller_state.as_tuple(),
        Measurement((30.0, 0.0, f32(math.pi / 2)),
                    _jt(f32(math.pi / 2), f32(lpn.vx) - 0.7, f32(lpn.vy) + 0.7, 0.0)))
    assert core.last_record.tau_unsaturated == pytest.approx(exp.tau, rel=1e-9)


def _jt(psi, vn, ve, r):
    c, s = math.cos(psi), math.sin(psi)
    return (c * vn + s * ve, -s * vn + c * ve, r)


def test_no_control_before_the_vehicle_heartbeat(paper):
    core, logs = _core(paper)
    core.tick(0.0)
    assert any("waiting for the vehicle's heartbeat" in line for line in logs)
    out = []
    for m in telemetry(paper.initial_plant_state, 0.0):
        out += core.handle(Wire(1, 1)(m), 0.0)
    assert out == [] and core.counters.steps == 0


def test_stream_requests_ask_for_what_the_sources_need(paper):
    core, _ = _core(paper)
    out = core.handle(Wire(1, 1)(heartbeat()), 0.0)
    asked = sorted(int(m.param1) for m in out if m.get_type() == "COMMAND_LONG")
    assert asked == sorted([mavlink.MAVLINK_MSG_ID_ATTITUDE,
                            mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
                            mavlink.MAVLINK_MSG_ID_DEBUG_VECT])
    assert all(m.param2 == 50000 for m in out if m.get_type() == "COMMAND_LONG")


def _gpi(t_s, lat, lon):
    return mavlink.MAVLink_global_position_int_message(
        round(t_s * 1000), round(lat * 1e7), round(lon * 1e7), 0, 0, 0, 0, 0, 0)


def test_a_global_fix_far_from_the_origin_is_rejected(paper):
    from bridge.core.bridge import PositionSource
    core, _ = _core(paper, position_source=PositionSource.GLOBAL, origin=(38.7369, -9.1427),
                    velocity_source=VelocitySource.GROUND)
    veh = Wire(1, 1)
    core.handle(veh(heartbeat()), 0.0)
    att = telemetry(paper.initial_plant_state, 0.0)[0]
    core.handle(veh(att), 0.0)
    out = core.handle(veh(_gpi(0.0, 47.0, 8.0)), 0.0)  # 1 500 km away
    assert out == [] and core.counters.rejected["out_of_range"] == 1
    assert core.counters.steps == 0


def test_without_an_origin_the_first_fix_is_the_origin(paper):
    from bridge.core.bridge import PositionSource
    core, _ = _core(paper, position_source=PositionSource.GLOBAL, origin=None,
                    velocity_source=VelocitySource.GROUND)
    veh = Wire(1, 1)
    core.handle(veh(heartbeat()), 0.0)
    core.handle(veh(telemetry(paper.initial_plant_state, 0.0)[0]), 0.0)
    core.handle(veh(_gpi(0.0, 47.0, 8.0)), 0.0)
    assert core.counters.steps == 1
    assert core.last_record.measurement.eta[:2] == pytest.approx((0.0, 0.0), abs=1e-9)


def test_the_state_is_held_across_a_stale_period_even_with_a_long_max_gap(paper):
    core, _ = _core(paper, telemetry_timeout_s=0.5, max_gap_s=100.0)
    veh = Wire(1, 1)
    core.handle(veh(heartbeat()), 0.0)
    xp = (30.0, 0.0, math.pi / 2, 0.4, 0.1, 0.01)
    for k in range(5):
        for m in telemetry(xp, 0.05 * k):
            core.handle(veh(m), 0.05 * k)
    held = core.state
    core.tick(1.0)
    assert core.stale
    for m in telemetry(xp, 3.0):
        core.handle(veh(m), 3.0)
    assert not core.stale and core.state == held  # not integrated over the 2.8 s


def test_the_stream_watch_names_the_streams_received_below_the_rate_in_each_window():
    from collections import Counter

    from bridge.core.rates import RateWindow, StreamWatch
    from bridge.core.supervision import STREAMS

    att, pos = mavlink.MAVLINK_MSG_ID_ATTITUDE, mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED
    received = Counter(ATTITUDE=500)  # counted before the first window: not in it
    watch = StreamWatch(received, STREAMS, rate_hz=20.0, window_s=3.0, fraction=0.8)
    assert watch.slow([att, pos], 10.0) == []           # the first window starts
    received.update(ATTITUDE=60, LOCAL_POSITION_NED=30)  # 20 Hz and 10 Hz over 3 s
    assert watch.slow([att, pos], 12.0) == []           # the window is not over
    assert watch.slow([att, pos], 13.0) == [pos]        # 30 < 0.8 · 20 · 3
    received.update(ATTITUDE=47, LOCAL_POSITION_NED=48)  # 47 < 48 = 0.8 · 20 · 3
    assert watch.slow([att, pos], 16.0) == [att]
    assert watch.reasserted == 2
    window = RateWindow(received, 3)
    assert window.counts(["ATTITUDE"], 3) is None
    received.update(ATTITUDE=4)
    assert window.counts(["ATTITUDE", "DEBUG_VECT"], 6) == ({"ATTITUDE": 4, "DEBUG_VECT": 0}, 3)


def test_the_stale_failsafe_is_one_public_method_that_replay_calls_too(paper):
    from bridge.replay.player import _recorded_failsafe

    core, logs = _core(paper)
    veh = Wire(1, 1)
    assert core.enter_stale(0.0) == []  # no fresh state yet: nothing to go stale from
    core.handle(veh(heartbeat()), 0.0)
    xp = (30.0, 0.0, math.pi / 2, 0.4, 0.1, 0.01)
    for m in telemetry(xp, 0.0):
        core.handle(veh(m), 0.0)
    assert core.counters.steps == 1
    zeros = core.counters.zero_setpoints
    out = core.enter_stale(0.5)
    assert [m.get_type() for m in out] == ["STATUSTEXT", "MANUAL_CONTROL"]
    assert (out[1].x, out[1].y, out[1].r) == (0, 0, 0)
    assert core.stale and core.counters.stale_events == 1
    assert core.counters.zero_setpoints == zeros + 1
    assert any("no fresh telemetry" in line for line in logs)
    assert core.enter_stale(0.6) == [] and core.counters.stale_events == 1  # once
    # replay: the recorded STATUSTEXT of the live failsafe does the same, once
    core2, _ = _core(paper)
    core2.handle(veh(heartbeat()), 0.0)
    for m in telemetry(xp, 0.0):
        core2.handle(veh(m), 0.0)
    other = mavlink.MAVLink_statustext_message(6, b"vesselguide: recovery (x)")
    _recorded_failsafe(core2, other, 0.5)
    assert not core2.stale
    text = mavlink.MAVLink_statustext_message(4, out[0].text.encode())
    _recorded_failsafe(core2, text, 0.5)
    _recorded_failsafe(core2, text, 0.6)
    assert core2.stale and core2.counters.stale_events == 1
    assert core2.counters.zero_setpoints == zeros + 1


def test_the_waiting_line_backs_off_and_does_not_repeat_its_hint(paper):
    core, logs = _core(paper)
    for second in range(0, 660):  # 11 minutes without a vehicle
        core.tick(float(second))
    waiting = [line for line in logs if "waiting for the vehicle's heartbeat" in line]
    assert 8 <= len(waiting) <= 16  # 5, 10, 20, 40 s, then every 60 s (was 132 lines)
    hinted = [line for line in waiting if "check" in line]
    assert len(hinted) == 1 and all("as above" in line for line in waiting[2:])


def test_the_link_hint_names_the_ids_heard_and_the_ids_configured():
    from types import SimpleNamespace

    from bridge.daemon.link import BoundedCounter, Link
    foreign = BoundedCounter(8)
    foreign.add((42, 1))
    fake = SimpleNamespace(datagrams=3, bytes=90, url="udpin:0.0.0.0:14550",
                           rx=SimpleNamespace(vehicle_received=0, foreign=foreign,
                                              vehicle=(1, 1)))
    hint = Link.hint(fake)
    assert "system 42 component 1" in hint and "not the configured system 1 component 1" \
        in hint


def _on_path(core, u=0.5):
    """A plant state on the path at the controller's γ, heading along it."""
    pt = core.st.controller.path.evaluate(core.state.gamma)
    return (pt.x, pt.y, pt.psi, u, 0.0, 0.0)


def _on_path_then_stale(paper, **kw):
    """20 steps on the path, then the stale failsafe at 2 s (telemetry_timeout_s 1 s);
    returns core, logs, the vehicle's wire and the state before the gap."""
    core, logs = _core(paper, telemetry_timeout_s=1.0, **kw)
    veh = Wire(1, 1)
    core.handle(veh(heartbeat()), 0.0)
    core.tick(0.0)
    for k in range(20):
        for m in telemetry(_on_path(core), 0.05 * k):
            core.handle(veh(m), 0.05 * k)
    before = core.state
    core.tick(2.0)
    assert core.stale
    return core, logs, veh, before


def _stale_then_back_at(paper, offset, **kw):
    """20 steps on the path, the stale failsafe, telemetry back 5 s later ``offset``
    (north, east) [m] from the path point (the vessel drifted meanwhile), 20 steps there,
    then 20 on the path again; returns core, logs, the state before, what the resumed
    steps sent and the records of the 40 steps after the gap."""
    core, logs, veh, before = _on_path_then_stale(paper, **kw)
    x, y, psi, u, v, r = _on_path(core)
    far = (x + offset[0], y + offset[1], psi, u, v, r)
    out, records = [], []
    for k in range(40):
        xp = far if k < 20 else _on_path(core)
        for m in telemetry(xp, 6.0 + 0.05 * k):
            out += core.handle(veh(m), 6.0 + 0.05 * k)
        records.append(core.last_record)
    return core, logs, before, out, records


def test_resuming_far_off_the_path_reseats_gamma_and_freezes_adaptation(paper):
    """The resume dead zone (resume_dead_zone_m): telemetry back with the vessel 6 m off
    its path point (it drifted, uncommanded): γ re-seated at the nearest path point,
    adaptation frozen while the error is above max(1 m, 2× the error before), said; back
    on the path, adapting again."""
    core, logs, before, out, records = _stale_then_back_at(paper, (-6.0, 0.0))
    assert core.counters.recoveries["resume"] == 1
    assert any("adaptation frozen until within 1.00 m" in line for line in logs)
    texts = [m.text for m in out if m.get_type() == "STATUSTEXT"]
    assert "vesselguide: recovery (resume)" in texts
    far, back = records[:20], records[20:]
    assert all(rec.pos_err_m > 1.0 and not rec.adapted for rec in far)
    assert far[-1].state.vc_hat == before.vc_hat   # learnt nothing from the drift's error
    assert texts[-1] == "vesselguide: back near the path, adapting again"
    assert any(rec.adapted for rec in back)


def test_without_the_dead_zone_the_resume_adapts_on_the_drift(paper):
    core, logs, before, out, records = _stale_then_back_at(paper, (-6.0, 0.0),
                                                           resume_dead_zone_m=0.0)
    assert core.counters.recoveries["resume"] == 0
    assert any(rec.adapted for rec in records[1:20])
    assert records[19].state.vc_hat != before.vc_hat


def test_resuming_where_it_was_neither_reseats_nor_freezes(paper):
    core, logs, before, out, records = _stale_then_back_at(paper, (0.3, 0.0))
    assert core.counters.recoveries["resume"] == 0
    assert all(rec.adapted for rec in records[1:])


@pytest.mark.parametrize("region", ["box", "vectored", "omni"])
def test_the_mixer_region_scales_a_combined_command_as_a_whole(paper, region):
    """[bridge] mixer_region = "vectored": a command beyond |surge| + |sway| + |yaw| ≤ 1 of
    full scale (where ArduSub's vectored mixer clamps motors) is scaled into it with its
    direction kept, counted as saturated, and the observer is told that wrench; "box"
    sends it per axis."""
    core, _ = _core(paper, mixer_region=region, velocity_source=VelocitySource.OBSERVER)
    told = []
    recs = []
    core.on_step = recs.append
    veh = Wire(1, 1)
    core.handle(veh(heartbeat()), 0.0)
    x, y, psi, u, v, r = paper.initial_plant_state
    far = (x + 40.0, y - 40.0, psi + 1.0, u, v, r)  # far off: every axis asks for its all
    sent = []
    for k in range(40):
        for m in telemetry(far, 0.05 * k):
            sent += core.handle(veh(m), 0.05 * k)
        if core.st.estimator is not None and not told:
            orig = core.st.estimator.applied

            def spy(t_us, tau, orig=orig):
                told.append(tau)
                return orig(t_us, tau)
            core.st.estimator.applied = spy
    sps = [m for m in sent if m.get_type() == "MANUAL_CONTROL"]
    assert len(sps) > 10
    sums = [abs(m.x) + abs(m.y) + abs(m.r) for m in sps]
    if region == "omni":  # ArduRover MANUAL: surge + yaw within 1, then all three
        assert max(sums) <= 1000 + 2
        assert max(abs(m.x) + abs(m.r) for m in sps) <= 1000 + 2
        assert all(core.counters.saturated[i] > 0 for i in range(3))
        tmax = paper.model.tau_max
        assert told and all(abs(t[0]) / tmax[0] + abs(t[1]) / tmax[1] + abs(t[2]) / tmax[2]
                            <= 1.0 + 3e-3 for t in told)
        # each setpoint is the firmware's own image of the law's (clipped) ask
        # (tests/test_ardurover.py: that image is the firmware's MANUAL chain)
        assert len(recs) == len(sps)
        scaled = 0
        for rec, sp in zip(recs, sps, strict=True):
            want, was = codecs.into_mixer_region(normalise(rec.tau, tmax), "omni")
            assert (sp.x, sp.y, sp.r) == pytest.approx(tuple(1000 * w for w in want), abs=3)
            scaled += was
        assert scaled > 5
    elif region == "vectored":
        assert max(sums) <= 1000 + 2  # the mixer's linear region (whole thousandths)
        big = [m for m, s_ in zip(sps, sums, strict=True) if s_ > 990]
        assert big  # it did reach the boundary
        assert all(core.counters.saturated[i] > 0 for i in range(3))
        tmax = paper.model.tau_max
        assert told and all(abs(t[0]) / tmax[0] + abs(t[1]) / tmax[1] + abs(t[2]) / tmax[2]
                            <= 1.0 + 3e-3 for t in told)
    else:
        assert max(sums) > 1100  # per axis: a combination the mixer would clamp


@pytest.mark.parametrize("source", ["water", "observer"])
def test_after_a_gap_gamma_and_the_current_observer_are_taken_up_where_the_vessel_is(source):
    """The take-up after a gap (bridge/core/control.py, ``_take_up``): telemetry back after
    the stale failsafe with the vessel 0.8 m further along its path (it went on under the
    firmware's last command; below the resume dead zone's 1 m): the first step's γ is the
    path point nearest the vessel (not the held γ 0.8 m behind it), the current observer's
    η̂ is at the measured position, and its v̂_c is not moved by the gap (held η̂, η − η̂
    read as current: v̂̇_c = b̂ + L2 (η − η̂)). With the observer velocity source the take-up
    comes at the step after the first fix (its prediction through the gap corrected first),
    and adaptation waits for it; the error before the gap, not that of the held γ meanwhile,
    is what the vessel's move is compared with."""
    from conftest import ROOT

    from sim.config import loads
    sc = loads((ROOT / "configs" / "paper.toml").read_text(),
               overrides=["controller.current_observer_rad_s=0.1",   # the fake's water
                          "initial.estimates.vc_hat_north_m_s=0.0",  # is still: v̂_c
                          "initial.estimates.vc_hat_east_m_s=0.0"]).scenario  # right
    assert sc.controller.has_observer
    core, logs = _core(sc, telemetry_timeout_s=1.0, velocity_source=VelocitySource(source))
    veh = Wire(1, 1)
    core.handle(veh(heartbeat()), 0.0)
    core.tick(0.0)
    path = core.st.controller.path

    def at(g, u=0.5):
        pt = path.evaluate(g)
        return (pt.x, pt.y, pt.psi, u, 0.0, 0.0)

    for k in range(40):
        for m in telemetry(at(core.state.gamma), 0.05 * k):
            core.handle(veh(m), 0.05 * k)
        if k == 19:
            learnt = core.state.vc_hat
    before = core.state
    core.tick(3.0)
    assert core.stale
    g_on = before.gamma + 0.8
    records = []
    for k in range(20):
        for m in telemetry(at(g_on + 0.025 * k), 7.0 + 0.05 * k):
            core.handle(veh(m), 7.0 + 0.05 * k)
        records.append(core.last_record)
    # the observer: no step at the first samples (its fix comes after the attitude), one
    # waiting for the fix (held γ, not adapting), then the take-up
    k = 0 if source == "water" else 2
    first = records[k]
    if k:
        assert records[1].t_us == 7_050_000 and not records[1].adapted
        assert not first.adapted and records[k + 1].adapted
    assert core.counters.recoveries["resume"] == 0   # below the dead zone: no recovery
    assert first.pos_err_m < 0.05                     # held γ: 0.8 m
    assert abs(first.state.gamma - (g_on + 0.025 * k)) < 0.05
    # v̂_c learns after the gap at the rate it learnt before it (the last 20 steps), not
    # from the 0.8 m of held η̂
    moved, rate_before = (math.dist(records[-1].state.vc_hat, before.vc_hat),
                          math.dist(before.vc_hat, learnt))
    assert moved < 2.0 * rate_before
    pt = path.evaluate(g_on + 0.025 * k)
    assert math.dist(first.state.obs[:2], (pt.x, pt.y)) < 0.01
    assert any("taken up after the gap" in line for line in logs)


def test_resuming_beside_a_stretch_going_the_other_way_joins_the_path_going_its_way(paper):
    """The reboot of the firmware fault harness (ArduSub, the tuned design): 44 s adrift
    took the vessel (heading 9.9°) 11.9 m from its nearest path point, where the path runs
    161° against that heading; re-seated there the law turned on the spot first (ArduSub's
    yaw: 60 N·m, 40 s for the turn). The resume re-seats γ where the path runs within 90°
    of the heading instead, as that point is at most twice as far (21.0 m, 51°), and says
    so; facing the nearest point's way it keeps the nearest."""
    from controller.paths import wrap_angle

    for heading_deg, joins in ((9.85, True), (9.85 - 161.35, False)):
        core, logs, veh, _ = _on_path_then_stale(paper)
        far = (-7.78, -21.56, math.radians(heading_deg), 0.0, 0.0, 0.0)
        for m in telemetry(far, 6.0):
            core.handle(veh(m), 6.0)
        rec = core.last_record
        rc = core.counters.recoveries
        assert rc["resume"] + rc["path_error"] == 1
        pt = paper.controller.path.evaluate(rec.state.gamma)
        off = math.hypot(far[0] - pt.x, far[1] - pt.y)
        against = abs(math.degrees(wrap_angle(far[2] - pt.psi)))
        if joins:
            assert against <= 90.0 and 11.9 < off <= 2 * 11.95, (against, off)
            assert any("joining the path going the vessel's way" in line for line in logs)
        else:
            assert against < 1.0 and off < 11.95
            assert not any("joining the path" in line for line in logs)
