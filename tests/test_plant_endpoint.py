"""The plant's MAVLink endpoint (sim.mavlink_plant) against a scripted peer on loopback.

Each test runs ``run_plant`` in a thread on ``udpin:127.0.0.1:0`` (the port comes from
the READY line) for a few seconds of simulated time, talks to it from a pymavlink
``udpout`` peer, and checks what the peer received against the truth CSV. Lockstep
makes every run deterministic; the wall-clock limit only stops a hung plant.
"""

from __future__ import annotations

import csv
import math
import queue
import re
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import replace

import pytest

from controller.paths import wrap_angle
from sim.config import DEFAULT_ORIGIN, ConfigError
from sim.mavlink_plant import PlantSettings, plant_settings, run_plant
from sim.plant import Plant
from sim.runner import Mode
from sim.runner import run as run_in_process
from sim.wire import signing
from sim.wire.codecs import Encoder, encode_setpoint
from sim.wire.geodesy import ned_from_geodetic
from sim.wire.mav import mavlink, mavutil

PEER_SYSID, PEER_COMPID = 255, 191  # the plant takes setpoints from its GCS id only
WALL_LIMIT_S = 20.0  # a safety stop for a hung plant, not a timing assertion
TAU_MAX = (600.0, 600.0, 100.0)  # configs/paper.toml


# ---- harness ----------------------------------------------------------------------------


def with_plant(config, **plant_keys):
    """``config`` with its [plant] section replaced by ``plant_keys``."""
    return replace(config, sections={**config.sections, "plant": plant_keys})


def with_initial_heading(config, psi_deg):
    x0 = list(config.scenario.initial_plant_state)
    x0[2] = math.radians(psi_deg)
    return replace(config, scenario=replace(config.scenario, initial_plant_state=tuple(x0)))


class PlantRun:
    """A plant in a background thread and a test peer talking to it.

    ``with PlantRun(...) as run: run.serve(answer)`` feeds every message from the plant
    to ``answer(msg)`` (which may return a message to send back) until the plant exits.
    """

    def __init__(self, config, tmp_path, *, name="truth", time_mode="lockstep",
                 duration_s=2.0, speedup=1.0, signing_key=None):
        self.signing_key = signing_key
        self.truth_path = tmp_path / f"{name}.csv"
        self.stop = threading.Event()
        self.log: list[str] = []
        self.received: list = []
        self.status: int | None = None
        self._ready: queue.Queue[str] = queue.Queue()

        def target():
            self.status = run_plant(
                config=config, listen="udpin:127.0.0.1:0", time_mode=time_mode,
                speedup=speedup, duration_s=duration_s, truth_csv=str(self.truth_path),
                ready=self._ready.put, log=self.log.append, stop=self.stop,
                signing_key=signing_key)

        self._thread = threading.Thread(target=target, name="plant", daemon=True)

    def __enter__(self) -> PlantRun:
        self._thread.start()
        line = self._ready.get(timeout=10)
        match = re.fullmatch(r"READY 127\.0\.0\.1:(\d+)", line)
        assert match, line
        self.peer_address = f"udpout:127.0.0.1:{match[1]}"
        self.peer = mavutil.mavlink_connection(self.peer_address, source_system=PEER_SYSID,
                                               source_component=PEER_COMPID)
        if self.signing_key is not None:
            signing.enable(self.peer, self.signing_key)
        self.peer.mav.heartbeat_send(mavlink.MAV_TYPE_ONBOARD_CONTROLLER,
                                     mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        return self

    def __exit__(self, *exc_info) -> None:
        self.stop.set()
        self._thread.join(10)
        self.peer.close()
        assert not self._thread.is_alive(), "plant thread did not stop"

    def send(self, msg) -> None:
        self.peer.mav.send(msg)

    def messages(self) -> Iterator:
        """Every message from the plant, in order, until it has exited and all are read."""
        deadline = time.monotonic() + WALL_LIMIT_S
        while True:
            running = self._thread.is_alive()
            msg = self.peer.recv_match(blocking=running, timeout=0.05 if running else None)
            if msg is None:
                if not running:
                    return
                if time.monotonic() > deadline:
                    self.stop.set()
                    pytest.fail(f"plant still running after {WALL_LIMIT_S} s of wall time")
                continue
            self.received.append(msg)
            yield msg

    def serve(self, answer: Callable | None = None) -> PlantRun:
        for msg in self.messages():
            reply = answer(msg) if answer is not None else None
            if reply is not None:
                self.send(reply)
        return self

    def truth(self) -> list[dict[str, float]]:
        with open(self.truth_path, newline="") as f:
            return [{k: (int(v) if k == "t_ms" else float(v)) for k, v in row.items()}
                    for row in csv.DictReader(f)]

    def of_type(self, typ: str) -> list:
        return [m for m in self.received if m.get_type() == typ]

    def summary(self) -> str:
        lines = [line for line in self.log if re.match(r"plant: (lockstep|realtime) ", line)]
        assert len(lines) == 1, self.log
        return lines[0]

    def count(self, label: str) -> int:
        match = re.search(rf"{re.escape(label)}[:=] ?(\d+)", self.summary())
        return int(match[1]) if match else 0


def manual(tau_norm, target=1):
    return encode_setpoint(Encoder.MANUAL_CONTROL, tau_norm, target_system=target,
                           target_component=1, time_usec=0)


def actuator(tau_norm, time_usec, target_system=1):
    return encode_setpoint(Encoder.ACTUATOR_CONTROL_TARGET, tau_norm,
                           target_system=target_system, target_component=1,
                           time_usec=time_usec)


def is_step_end(msg) -> bool:
    """DEBUG_VECT VEL_WATER is published last in each step."""
    return msg.get_type() == "DEBUG_VECT"


def constant(tau_norm):
    """A peer answering every step with the same MANUAL_CONTROL setpoint."""
    return lambda msg: manual(tau_norm) if is_step_end(msg) else None


def by_stamp(messages, field="time_boot_ms"):
    return {getattr(m, field): m for m in messages}


# ---- settings ---------------------------------------------------------------------------


def test_settings_default_to_the_controller_rate_and_paper_defaults(paper_config):
    bare = replace(paper_config, sections={})
    s = plant_settings(bare)
    assert (s.attitude_hz, s.local_position_hz, s.water_velocity_hz) == (20.0, 20.0, 20.0)
    assert (s.global_position_hz, s.heartbeat_hz, s.system_id, s.component_id) == (5, 1, 1, 1)
    slower = replace(bare, scenario=replace(bare.scenario, control_rate_hz=10.0))
    assert plant_settings(slower).attitude_hz == 10.0


def test_example_plant_section_of_paper_toml_is_valid_and_holds_the_defaults(paper_config):
    assert "plant" in paper_config.sections
    assert plant_settings(paper_config) == plant_settings(replace(paper_config, sections={}))


def test_settings_convert_degrees_and_share_the_jitter(paper_config):
    s = plant_settings(with_plant(paper_config, heading_std_deg=2.0, latency_jitter_s=0.01,
                                  telemetry_latency_s=0.1, setpoint_loss=0.25))
    assert s.noise.heading_std_rad == pytest.approx(math.radians(2.0))
    assert (s.telemetry_link.latency_s, s.telemetry_link.jitter_s) == (0.1, 0.01)
    assert (s.setpoint_link.loss, s.setpoint_link.jitter_s) == (0.25, 0.01)
    assert isinstance(s, PlantSettings)


@pytest.mark.parametrize("keys, expected", [
    ({"bogus_hz": 1.0}, "plant.bogus_hz: unknown key"),
    ({"telemetry_loss": 1.5}, "plant.telemetry_loss: must be a probability"),
    ({"system_id": 0}, "plant.system_id: must be within 1..255"),
    ({"attitude_hz": -1.0}, "plant.attitude_hz: must not be negative"),
    ({"answer_timeout_s": 0.0}, "plant.answer_timeout_s: must be positive"),
    ({"seed": "one"}, "plant.seed: must be a whole number"),
])
def test_bad_plant_settings_name_the_file_and_key(paper_config, keys, expected):
    with pytest.raises(ConfigError) as exc:
        plant_settings(with_plant(paper_config, **keys))
    assert str(exc.value).startswith(f"{paper_config.source}: {expected}")


def test_bad_settings_exit_2_without_opening_a_link(paper_config, tmp_path):
    log = []
    status = run_plant(config=with_plant(paper_config, seed=-1), listen="udpin:127.0.0.1:0",
                       ready=log.append, log=log.append)
    assert status == 2 and len(log) == 1 and "plant.seed" in log[0]


# ---- telemetry --------------------------------------------------------------------------


def test_telemetry_reports_the_truth_in_order_with_yaw_wrapped(paper_config, tmp_path):
    # Heading 175° and full yaw moment: ψ passes π within the run, so the wrap is exercised.
    config = with_initial_heading(paper_config, 175.0)
    with PlantRun(config, tmp_path, duration_s=3.0) as run:
        run.serve(constant((0.3, 0.1, 1.0)))
    assert run.status == 0
    truth = run.truth()
    assert len(truth) == 61 and [r["t_ms"] for r in truth] == [50 * k for k in range(61)]
    assert any(r["psi"] > math.pi for r in truth)

    expected_order = []
    for k in range(61):
        expected_order += (["HEARTBEAT"] if k % 20 == 0 else []) + [
            "ATTITUDE", "LOCAL_POSITION_NED"] + (["GLOBAL_POSITION_INT"] if k % 4 == 0 else []
                                                 ) + ["DEBUG_VECT"]
    assert [m.get_type() for m in run.received] == expected_order

    plant = Plant(config.scenario.model, config.scenario.current_ned)
    att, lpn = by_stamp(run.of_type("ATTITUDE")), by_stamp(run.of_type("LOCAL_POSITION_NED"))
    gpi = by_stamp(run.of_type("GLOBAL_POSITION_INT"))
    dv = by_stamp(run.of_type("DEBUG_VECT"), "time_usec")
    f32 = {"rel": 1e-6, "abs": 1e-6}
    for row in truth:
        t_ms = row["t_ms"]
        x = (row["x"], row["y"], row["psi"], row["u_r"], row["v_r"], row["r"])
        a = att[t_ms]
        assert -math.pi <= a.yaw <= math.pi
        assert a.yaw == pytest.approx(wrap_angle(row["psi"]), **f32)
        assert (a.roll, a.pitch, a.rollspeed, a.pitchspeed) == (0, 0, 0, 0)
        assert a.yawspeed == pytest.approx(row["r"], **f32)
        p = lpn[t_ms]
        vn, ve = plant.ground_velocity_ned(x)
        assert (p.x, p.y, p.z) == (pytest.approx(row["x"], **f32),
                                   pytest.approx(row["y"], **f32), 0)
        assert (p.vx, p.vy, p.vz) == (pytest.approx(vn, **f32), pytest.approx(ve, **f32), 0)
        w = dv[t_ms * 1000]
        assert w.name == "VEL_WATER"
        assert (w.x, w.y, w.z) == (pytest.approx(row["u_r"], **f32),
                                   pytest.approx(row["v_r"], **f32),
                                   pytest.approx(row["r"], **f32))
        if t_ms in gpi:
            g = gpi[t_ms]
            n, e = ned_from_geodetic(g.lat * 1e-7, g.lon * 1e-7,
                                     *(config.origin or DEFAULT_ORIGIN))
            assert math.hypot(n - row["x"], e - row["y"]) < 0.02
            assert (g.alt, g.relative_alt, g.vz) == (0, 0, 0)
            assert abs(g.vx - vn * 100) <= 0.5 + 1e-6 and abs(g.vy - ve * 100) <= 0.5 + 1e-6
            hdg = math.degrees(row["psi"]) % 360.0 * 100.0
            assert 0 <= g.hdg < 36000
            assert min(abs(g.hdg - hdg), 36000 - abs(g.hdg - hdg)) <= 0.5 + 1e-6
    assert len(gpi) == 16

    for hb in run.of_type("HEARTBEAT"):
        assert (hb.get_srcSystem(), hb.get_srcComponent()) == (1, 1)
        assert (hb.type, hb.autopilot, hb.custom_mode, hb.system_status) == (
            mavlink.MAV_TYPE_SURFACE_BOAT, mavlink.MAV_AUTOPILOT_GENERIC, 0,
            mavlink.MAV_STATE_ACTIVE)
        assert hb.base_mode == (mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
                                | mavlink.MAV_MODE_FLAG_SAFETY_ARMED)


def command_long(command, param1=0.0, param2=0.0, target_system=1, target_component=1):
    return mavlink.MAVLink_command_long_message(target_system, target_component, command, 0,
                                                param1, param2, 0, 0, 0, 0, 0)


def set_interval(msg_id, interval_us, target_system=1):
    return command_long(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, interval_us,
                        target_system=target_system)


def test_set_message_interval_changes_rates_and_is_acked(paper_config, tmp_path):
    att_id = mavlink.MAVLINK_MSG_ID_ATTITUDE
    with PlantRun(paper_config, tmp_path, duration_s=2.5) as run:
        run.send(set_interval(att_id, 200_000))                                  # 5 Hz
        run.send(set_interval(mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, -1))   # off
        run.send(set_interval(mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION, 1e5))  # denied
        run.send(set_interval(att_id, 1_000_000, target_system=9))              # not ours
        run.send(command_long(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1.0))        # unsupported
        reset_sent = False
        for msg in run.messages():
            if msg.get_type() == "ATTITUDE" and msg.time_boot_ms >= 1000 and not reset_sent:
                run.send(set_interval(att_id, 0))  # back to the default (the control rate)
                reset_sent = True
            if is_step_end(msg):
                run.send(manual((0.0, 0.0, 0.0)))
    assert run.status == 0

    acks = [(i, m) for i, m in enumerate(run.received) if m.get_type() == "COMMAND_ACK"]
    assert [(m.command, m.result) for _, m in acks] == [
        (511, mavlink.MAV_RESULT_ACCEPTED), (511, mavlink.MAV_RESULT_ACCEPTED),
        (511, mavlink.MAV_RESULT_DENIED), (400, mavlink.MAV_RESULT_UNSUPPORTED),
        (511, mavlink.MAV_RESULT_ACCEPTED)]
    assert all((m.target_system, m.target_component) == (PEER_SYSID, PEER_COMPID)
               for _, m in acks)

    def stamps(typ, start, end=None):
        return [m.time_boot_ms for m in run.received[start:end] if m.get_type() == typ]

    def count(typ):
        return sum(m.get_type() == typ for m in run.received)

    slow = stamps("ATTITUDE", acks[3][0], acks[4][0])
    assert len(slow) >= 4 and all(t % 200 == 0 for t in slow)
    assert all(b - a == 200 for a, b in zip(slow, slow[1:], strict=False))
    fast = stamps("ATTITUDE", acks[4][0])
    # Reset during the wait of the step at 1.0 s: the default rate resumes at the next step.
    assert fast[0] == 1050
    assert len(fast) >= 10 and all(b - a == 50 for a, b in zip(fast, fast[1:], strict=False))
    assert stamps("GLOBAL_POSITION_INT", acks[1][0]) == []
    assert count("DEBUG_VECT") == count("LOCAL_POSITION_NED") == 51  # others untouched
    assert any("ATTITUDE every 0.2 s" in line for line in run.log)


# ---- lockstep ---------------------------------------------------------------------------


def test_lockstep_waits_for_the_answer_to_every_step(paper_config, tmp_path):
    steps = 0

    def slow_constant_peer(msg):
        nonlocal steps
        if not is_step_end(msg):
            return None
        steps += 1
        if steps % 10 == 0:
            time.sleep(0.02)  # a slow controller step: the plant must wait for it
        return manual((0.5, 0.0, 0.0))

    with PlantRun(paper_config, tmp_path, duration_s=3.0) as run:
        run.serve(slow_constant_peer)
    assert run.status == 0
    truth = run.truth()
    assert len(truth) == 61
    assert all((r["tau_u"], r["tau_v"], r["tau_r"]) == (300.0, 0.0, 0.0) for r in truth)
    assert run.count("late answers") == 0
    assert run.count("MANUAL_CONTROL") == 61


def test_lockstep_with_a_constant_wrench_is_bit_identical_to_the_in_process_loop(
        paper_config, tmp_path):
    with PlantRun(paper_config, tmp_path, duration_s=3.0) as run:
        run.serve(constant((0.5, -0.25, 0.5)))
    tau = (300.0, -150.0, 50.0)
    reference = run_in_process(paper_config.scenario, mode=Mode.SAMPLED, duration_s=3.0,
                               sample_period_s=0.05, truth_known=False,
                               tau_hook=lambda t, tau_cmd: tau)
    truth = run.truth()
    assert len(truth) == len(reference.rows) == 61
    for got, want in zip(truth, reference.rows, strict=True):
        assert got["t"] == want["t"]
        assert [got[k] for k in ("x", "y", "u_r", "v_r", "r")] == [
            want[k] for k in ("x", "y", "u_r", "v_r", "r")]
        assert wrap_angle(got["psi"]) == want["psi"]
        assert (got["tau_u"], got["tau_v"], got["tau_r"]) == tau


def stamp_coded(msg):
    """Answer each step with surge 0.1 + (stamp of the telemetry answered) / 10 s, so the
    truth CSV tells which step's answer is in force."""
    if is_step_end(msg):
        return actuator((0.1 + msg.time_usec * 1e-7, 0.0, 0.0), msg.time_usec)
    return None


def surge_of_stamp(t_s):
    return 0.1 + t_s / 10.0


def test_actuator_control_target_answers_only_the_step_it_is_stamped_with(paper_config,
                                                                         tmp_path):
    def late_then_current(msg):
        if not is_step_end(msg):
            return None
        if msg.time_usec > 0:  # a late answer to the previous step arrives first
            run.send(actuator((0.9, 0.0, 0.0), msg.time_usec - 50_000))
        return actuator((0.5, 0.0, 0.0), msg.time_usec)

    with PlantRun(paper_config, tmp_path, duration_s=2.0) as run:
        run.serve(late_then_current)
    truth = run.truth()
    assert len(truth) == 41
    assert all(r["tau_u"] == 300.0 for r in truth)
    assert run.count("late answers") == 0
    assert re.search(r"40 superseded", run.summary())


def feedback_peer():
    """A small state-feedback controller answering with SET_ACTUATOR_CONTROL_TARGET,
    stamped with the telemetry it answers: the trajectory depends on every measurement."""
    last = {}

    def answer(msg):
        last[msg.get_type()] = msg
        if not is_step_end(msg):
            return None
        yaw_rate = last["ATTITUDE"].yawspeed
        east = last["LOCAL_POSITION_NED"].y
        n = (0.5 - 0.5 * msg.x, max(-1.0, min(1.0, -0.05 * east)),
             max(-1.0, min(1.0, -3.0 * yaw_rate)))
        return actuator(n, msg.time_usec)

    return answer


NOISY = dict(position_std_m=0.5, heading_std_deg=2.0, yaw_rate_std_deg_s=1.0,
             water_velocity_std_m_s=0.05, ground_velocity_std_m_s=0.1)


def test_lockstep_runs_are_deterministic(paper_config, tmp_path):
    config = with_plant(paper_config, seed=3, **NOISY)
    texts = []
    for name in ("first", "second"):
        with PlantRun(config, tmp_path, name=name, duration_s=3.0) as run:
            run.serve(feedback_peer())
        assert run.status == 0 and run.count("late answers") == 0
        assert run.count("SET_ACTUATOR_CONTROL_TARGET") == 61
        texts.append(run.truth_path.read_text())
    assert texts[0] == texts[1]
    assert len({row.split(",")[8] for row in texts[0].splitlines()[2:]}) > 30  # τ varies


@pytest.mark.slow
def test_silent_peer_times_out_to_zero_thrust(paper_config, tmp_path):
    config = with_plant(paper_config, setpoint_timeout_s=0.5, answer_timeout_s=0.02)

    def answers_until_1s(msg):
        if is_step_end(msg) and msg.time_usec < 1_000_000:
            return manual((0.5, 0.0, 0.0))
        return None

    with PlantRun(config, tmp_path, duration_s=2.5) as run:
        run.serve(answers_until_1s)
    truth = run.truth()
    last_answer_t = 0.95
    for row in truth:
        expected = 300.0 if row["t"] - last_answer_t <= 0.5 + 1e-9 else 0.0
        assert row["tau_u"] == expected, row
    assert truth[-1]["tau_u"] == 0.0 and any(r["tau_u"] == 300.0 for r in truth)
    assert run.count("setpoint timeouts") == 1
    assert run.count("late answers") == 31  # t = 1.0, 1.05, … 2.5 s
    assert any("zero thrust" in line for line in run.log)


def test_setpoints_for_another_vehicle_do_not_move_it(paper_config, tmp_path):
    config = with_plant(paper_config, answer_timeout_s=0.01)

    def misaddressed(msg):
        if not is_step_end(msg):
            return None
        run.send(manual((1.0, 1.0, 1.0), target=2))
        run.send(actuator((1.0, 1.0, 1.0), msg.time_usec, target_system=5))
        return encode_setpoint(Encoder.RC_OVERRIDE, (1.0, 1.0, 1.0), target_system=1,
                               target_component=9, time_usec=0)

    with PlantRun(config, tmp_path, duration_s=1.0) as run:
        run.serve(misaddressed)
    truth = run.truth()
    assert len(truth) == 21
    assert all(r[k] == 0.0 for r in truth for k in ("tau_u", "tau_v", "tau_r", "u_r", "v_r",
                                                      "r"))
    assert run.count("wrong_target") == 3 * 21
    assert run.count("late answers") == 21


def noisy_measurements(run):
    att, lpn = run.of_type("ATTITUDE"), run.of_type("LOCAL_POSITION_NED")
    dv = run.of_type("DEBUG_VECT")
    return [(a.yaw, a.yawspeed, p.x, p.y, p.vx, p.vy, w.x, w.y, w.z)
            for a, p, w in zip(att, lpn, dv, strict=True)]


def test_sensor_noise_is_seeded_reproducible_and_of_the_configured_size(paper_config,
                                                                        tmp_path):
    runs = {}
    for name, seed in (("a", 7), ("b", 7), ("c", 8)):
        with PlantRun(with_plant(paper_config, seed=seed, **NOISY), tmp_path, name=name,
                      duration_s=3.0) as run:
            run.serve(constant((0.5, 0.0, 0.2)))
        runs[name] = run
    a, b, c = (noisy_measurements(runs[k]) for k in "abc")
    assert a == b
    assert a != c
    truth = runs["a"].truth()
    assert truth == runs["c"].truth()  # constant setpoints: noise never reaches the plant
    plant = Plant(paper_config.scenario.model, paper_config.scenario.current_ned)
    errors = {name: [] for name in ("yaw", "r", "x", "y", "vn", "ve", "u_r", "v_r")}
    for m, row in zip(a, truth, strict=True):
        x = (row["x"], row["y"], row["psi"], row["u_r"], row["v_r"], row["r"])
        vn, ve = plant.ground_velocity_ned(x)
        assert m[1] == m[8]  # one gyro: ATTITUDE.yawspeed and VEL_WATER.z agree
        for name, got, want in (("yaw", m[0], wrap_angle(row["psi"])), ("r", m[1], row["r"]),
                                ("x", m[2], row["x"]), ("y", m[3], row["y"]),
                                ("vn", m[4], vn), ("ve", m[5], ve),
                                ("u_r", m[6], row["u_r"]), ("v_r", m[7], row["v_r"])):
            errors[name].append(wrap_angle(got - want) if name == "yaw" else got - want)
    configured = {"yaw": math.radians(2.0), "r": math.radians(1.0), "x": 0.5, "y": 0.5,
                  "vn": 0.1, "ve": 0.1, "u_r": 0.05, "v_r": 0.05}
    for name, e in errors.items():
        rms = math.sqrt(sum(v * v for v in e) / len(e))
        assert 0.5 * configured[name] < rms < 2.0 * configured[name], name


def test_latency_delays_telemetry_and_setpoints_by_their_sim_time(paper_config, tmp_path):
    config = with_plant(paper_config, telemetry_latency_s=0.1, setpoint_latency_s=0.15)


    with PlantRun(config, tmp_path, duration_s=2.0) as run:
        run.serve(stamp_coded)
    truth = run.truth()
    assert len(truth) == 41
    for row in truth:
        expected = surge_of_stamp(row["t"] - 0.25) if row["t"] >= 0.25 - 1e-9 else 0.0
        assert row["tau_u"] / 600.0 == pytest.approx(expected, abs=1e-7), row
    # Telemetry stamped t left at t and arrived 0.1 s later: the last 2 steps never arrive.
    assert run.of_type("ATTITUDE")[-1].time_boot_ms == 1900
    assert run.count("late answers") == 0


def test_telemetry_loss_drops_about_the_configured_fraction(paper_config, tmp_path):
    config = with_plant(paper_config, telemetry_loss=0.5, answer_timeout_s=0.005)
    with PlantRun(config, tmp_path, duration_s=2.0) as run:
        run.serve()
    match = re.search(r"telemetry: (\d+) sent, (\d+) lost", run.summary())
    sent, lost = int(match[1]), int(match[2])
    assert sent == 41 * 3 + 11 + 3  # ATT, LPN, VEL_WATER per step; GPI at 5 Hz; HB at 1 Hz
    assert len(run.received) == sent - lost
    assert 0.35 < lost / sent < 0.65


def test_setpoint_loss_holds_the_previous_wrench(paper_config, tmp_path):
    config = with_plant(paper_config, setpoint_loss=0.5, setpoint_timeout_s=10.0)

    with PlantRun(config, tmp_path, duration_s=2.0) as run:
        run.serve(stamp_coded)
    truth = run.truth()
    fresh, previous = 0, 0.0
    for row in truth:
        if row["tau_u"] == pytest.approx(surge_of_stamp(row["t"]) * 600.0, abs=1e-4):
            fresh += 1
        else:
            assert row["tau_u"] == previous, row  # the lost setpoint left τ as it was
        previous = row["tau_u"]
    lost = int(re.search(r"(\d+) clipped, (\d+) lost on the link", run.summary())[2])
    assert fresh == run.count("SET_ACTUATOR_CONTROL_TARGET") - lost
    assert 0.3 < fresh / len(truth) < 0.7
    assert run.count("late answers") == 0


# ---- realtime, start and stop -----------------------------------------------------------


def test_realtime_publishes_on_the_sim_clock(paper_config, tmp_path):
    with PlantRun(paper_config, tmp_path, time_mode="realtime", speedup=2.0,
                  duration_s=1.0) as run:
        run.serve(constant((0.5, 0.0, 0.0)))
    assert run.status == 0
    truth = run.truth()
    assert [r["t_ms"] for r in truth] == [50 * k for k in range(21)]
    assert [m.time_boot_ms for m in run.of_type("ATTITUDE")] == [r["t_ms"] for r in truth]
    assert truth[0]["tau_u"] == 0.0  # nothing commanded before the first telemetry
    assert {r["tau_u"] for r in truth} <= {0.0, 300.0}
    assert any(r["tau_u"] == 300.0 for r in truth)
    assert "plant: realtime finished" in run.summary()


def test_no_peer_within_connect_timeout_exits_1(paper_config, tmp_path):
    log, ready = [], []
    status = run_plant(config=with_plant(paper_config, connect_timeout_s=0.2),
                       listen="udpin:127.0.0.1:0", truth_csv=str(tmp_path / "t.csv"),
                       ready=ready.append, log=log.append)
    assert status == 1
    assert re.fullmatch(r"READY 127\.0\.0\.1:\d+", ready[0])
    assert len(log) == 1 and "no message" in log[0]


def test_unwritable_truth_csv_exits_1_before_listening(paper_config, tmp_path):
    log = []
    status = run_plant(config=paper_config, listen="udpin:127.0.0.1:0",
                       truth_csv=str(tmp_path / "missing" / "truth.csv"),
                       ready=log.append, log=log.append)
    assert status == 1 and len(log) == 1 and "cannot write" in log[0]


def test_stop_ends_the_run_cleanly_with_a_complete_truth_csv(paper_config, tmp_path):
    with PlantRun(paper_config, tmp_path, duration_s=600.0) as run:
        for msg in run.messages():
            if is_step_end(msg):
                if msg.time_usec >= 1_000_000:
                    run.stop.set()
                run.send(manual((0.5, 0.0, 0.0)))
    assert run.status == 0
    truth = run.truth()
    assert 1.0 <= truth[-1]["t"] < 600.0
    assert all(len(row) == 13 for row in truth)  # TRUTH_COLUMNS, the true current last
    assert "plant: lockstep stopped" in run.summary()


def test_with_a_signing_key_only_signed_setpoints_move_the_vessel(paper_config, tmp_path):
    key = bytes(range(32))
    with PlantRun(paper_config, tmp_path, duration_s=1.0, signing_key=key) as run:
        intruder = mavutil.mavlink_connection(run.peer_address, source_system=PEER_SYSID,
                                              source_component=PEER_COMPID)
        try:
            for msg in run.messages():
                if is_step_end(msg):
                    intruder.mav.send(manual((0.0, 1.0, 0.0)))  # unsigned: full sway
                    run.send(manual((0.5, 0.0, 0.0)))           # signed: half surge
        finally:
            intruder.close()
    assert run.status == 0
    truth = run.truth()
    assert len(truth) == 21
    assert all((r["tau_u"], r["tau_v"]) == (300.0, 0.0) for r in truth)
    assert run.count("bad_signature") >= 20
    assert run.count("MANUAL_CONTROL") == 21


def test_gnss_fixes_come_at_their_rate_late_and_stamped_with_the_fix_time(paper_config,
                                                                        tmp_path):
    """gnss_hz = 5, gnss_latency_s = 0.2: LOCAL_POSITION_NED only for new fixes, stamped
    with the fix time, published 0.2 s after it; attitude still every step."""
    config = with_plant(paper_config, gnss_hz=5.0, gnss_latency_s=0.2)
    with PlantRun(config, tmp_path, duration_s=2.0) as run:
        run.serve(constant((0.5, 0.0, 0.0)))
    pos = run.of_type("LOCAL_POSITION_NED")
    assert [m.time_boot_ms for m in pos] == list(range(0, 1801, 200))
    assert len(run.of_type("ATTITUDE")) == 41
    truth = {r["t_ms"]: r for r in run.truth()}
    for m in pos:  # each fix reports the state at its own stamp
        assert m.x == pytest.approx(truth[m.time_boot_ms]["x"], abs=1e-5)
    # and the truth CSV has the true current
    assert truth[1000]["vc_n"] == 1.0 and truth[1000]["vc_e"] == -1.0


# ---- held to the firmware's behaviour (issue 12, point 5) --------------------------------


def test_setpoints_from_another_system_than_the_gcs_are_ignored_and_said_once(paper_config,
                                                                            tmp_path):
    """As ArduSub: only the GCS system id (255 by default) commands the vehicle."""
    with PlantRun(paper_config, tmp_path, duration_s=1.0) as run:
        other = mavutil.mavlink_connection(run.peer_address, source_system=1,
                                           source_component=PEER_COMPID)
        try:
            for msg in run.messages():
                if is_step_end(msg):
                    other.mav.send(manual((0.0, 1.0, 0.0)))  # system 1: full sway, ignored
                    run.send(manual((0.5, 0.0, 0.0)))        # system 255: half surge
        finally:
            other.close()
    truth = run.truth()
    assert len(truth) == 21 and all((r["tau_u"], r["tau_v"]) == (300.0, 0.0) for r in truth)
    assert run.count("not_from_gcs") >= 20 and run.count("MANUAL_CONTROL") == 21
    said = [line for line in run.log if "ignoring MANUAL_CONTROL from system 1" in line]
    assert len(said) == 1 and "system 255" in said[0], run.log


@pytest.mark.slow
def test_gcs_system_id_is_configurable(paper_config, tmp_path):
    config = with_plant(paper_config, gcs_system_id=PEER_SYSID - 5)
    with PlantRun(config, tmp_path, duration_s=0.5) as run:
        run.serve(constant((0.5, 0.0, 0.0)))
    assert all(r["tau_u"] == 0.0 for r in run.truth())
    assert run.count("MANUAL_CONTROL") == 0 and run.count("not_from_gcs") >= 10
    with pytest.raises(ConfigError, match="plant.gcs_system_id: must be within 1..255"):
        plant_settings(with_plant(paper_config, gcs_system_id=256))


def _answers(run, request, types):
    """Send ``request`` at the first step end (answering every step with zero thrust); the
    messages of ``types`` that follow it."""
    sent = []
    for msg in run.messages():
        if is_step_end(msg):
            if not sent:
                run.send(request)
                sent.append(True)
            run.send(manual((0.0, 0.0, 0.0)))
        elif sent and msg.get_type() in types:
            sent.append(msg)
    return sent[1:]


@pytest.mark.parametrize("request_msg", [
    command_long(mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION),
    command_long(mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, 1.0),
], ids=["request_message", "request_autopilot_capabilities"])
def test_autopilot_version_is_answered_after_its_ack(paper_config, tmp_path, request_msg):
    with PlantRun(paper_config, tmp_path, duration_s=0.5) as run:
        got = _answers(run, request_msg, ("COMMAND_ACK", "AUTOPILOT_VERSION"))
    assert [m.get_type() for m in got] == ["COMMAND_ACK", "AUTOPILOT_VERSION"]
    ack, version = got
    assert ack.command == request_msg.command and ack.result == mavlink.MAV_RESULT_ACCEPTED
    assert (ack.target_system, ack.target_component) == (PEER_SYSID, PEER_COMPID)
    for cap in ("MAVLINK2", "PARAM_FLOAT", "MISSION_INT"):
        assert version.capabilities & getattr(mavlink, f"MAV_PROTOCOL_CAPABILITY_{cap}")
    assert not version.capabilities & mavlink.MAV_PROTOCOL_CAPABILITY_FTP  # not spoken
    assert version.flight_sw_version >> 24 == 0 and version.flight_sw_version & 0xFF == 255


def test_request_message_for_a_message_it_does_not_send_fails(paper_config, tmp_path):
    with PlantRun(paper_config, tmp_path, duration_s=0.3) as run:
        got = _answers(run, command_long(mavlink.MAV_CMD_REQUEST_MESSAGE, 9999.0),
                       ("COMMAND_ACK", "AUTOPILOT_VERSION"))
    assert [(m.get_type(), m.result) for m in got] == [("COMMAND_ACK",
                                                        mavlink.MAV_RESULT_FAILED)]


def test_param_list_and_read_report_the_ids_and_stream_rates(paper_config, tmp_path):
    config = with_plant(paper_config, global_position_hz=2.0)
    with PlantRun(config, tmp_path, duration_s=0.5) as run:
        listed = _answers(run, mavlink.MAVLink_param_request_list_message(1, 1),
                          ("PARAM_VALUE",))
    values = {m.param_id: m.param_value for m in listed}
    assert values == {"MAV_SYSID": 1.0, "MAV_GCS_SYSID": 255.0, "VG_HEARTBEAT_HZ": 1.0,
                      "VG_ATTITUDE_HZ": 20.0, "VG_LOCAL_POS_HZ": 20.0,
                      "VG_GLOBAL_POS_HZ": 2.0, "VG_VEL_WATER_HZ": 20.0}
    assert sorted(m.param_index for m in listed) == list(range(len(listed)))
    assert all(m.param_count == len(listed) for m in listed)
    # floats, so a client reads the same number whatever it assumes of integer encoding
    assert {m.param_type for m in listed} == {mavlink.MAV_PARAM_TYPE_REAL32}
    with PlantRun(paper_config, tmp_path, name="read", duration_s=0.5) as run:
        one = _answers(run, mavlink.MAVLink_param_request_read_message(1, 1, b"MAV_GCS_SYSID",
                                                                       -1), ("PARAM_VALUE",))
    assert [(m.param_id, m.param_value) for m in one] == [("MAV_GCS_SYSID", 255.0)]
    with PlantRun(paper_config, tmp_path, name="unknown", duration_s=0.5) as run:
        none = _answers(run, mavlink.MAVLink_param_request_read_message(1, 1, b"SYSID_MYGCS",
                                                                        -1), ("PARAM_VALUE",))
    assert none == []  # the pre-4.7 name: not a parameter of ArduSub 4.7 either


def test_param_set_of_a_stream_rate_changes_the_stream(paper_config, tmp_path):
    request = mavlink.MAVLink_param_set_message(1, 1, b"VG_ATTITUDE_HZ", 5.0,
                                                mavlink.MAV_PARAM_TYPE_REAL32)
    with PlantRun(paper_config, tmp_path, duration_s=2.0) as run:
        got = _answers(run, request, ("PARAM_VALUE", "ATTITUDE"))
    assert [(m.param_id, m.param_value) for m in got if m.get_type() == "PARAM_VALUE"] == [
        ("VG_ATTITUDE_HZ", 5.0)]
    stamps = [m.time_boot_ms for m in got if m.get_type() == "ATTITUDE"]
    assert stamps and all(t % 200 == 0 for t in stamps), stamps  # every 0.2 s from now on
    assert 8 <= len(stamps) <= 10


def test_with_udpout_the_plant_speaks_first_and_names_its_real_address(paper_config):
    """A vehicle pointed at a listening ground station: heartbeats before any packet from
    it, and READY names the address its packets come from."""
    gcs = mavutil.mavlink_connection("udpin:127.0.0.1:0", source_system=PEER_SYSID,
                                     source_component=PEER_COMPID)
    port = gcs.port.getsockname()[1]
    ready: queue.Queue[str] = queue.Queue()
    stop = threading.Event()
    log: list[str] = []
    config = with_plant(paper_config, connect_timeout_s=10.0, answer_timeout_s=0.02)
    plant = threading.Thread(target=run_plant, kwargs=dict(
        config=config, listen=f"udpout:127.0.0.1:{port}", duration_s=0.5, ready=ready.put,
        log=log.append, stop=stop), daemon=True)
    plant.start()
    try:
        line = ready.get(timeout=10)
        beats = []
        deadline = time.monotonic() + 5.0
        while len(beats) < 2 and time.monotonic() < deadline:  # two: 1 Hz while waiting
            m = gcs.recv_match(type="HEARTBEAT", blocking=True, timeout=0.5)
            if m is not None:
                beats.append(m)
        assert len(beats) == 2, log
        (host, port_seen), = gcs.clients  # where the heartbeats came from
        assert line == f"READY {host}:{port_seen}" and host == "127.0.0.1", (line, gcs.clients)
        assert not any("first message" in entry for entry in log)  # it spoke first
        gcs.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        plant.join(10)
        assert not plant.is_alive() and any("first message from 255/191" in e for e in log)
    finally:
        stop.set()
        plant.join(10)
        gcs.close()


def test_a_signing_key_mismatch_is_named_with_the_count_of_bad_packets(paper_config):
    ready: queue.Queue[str] = queue.Queue()
    log: list[str] = []
    status: list[int] = []
    config = with_plant(paper_config, connect_timeout_s=1.5)
    plant = threading.Thread(target=lambda: status.append(run_plant(
        config=config, listen="udpin:127.0.0.1:0", duration_s=0.5, ready=ready.put,
        log=log.append, signing_key=bytes(range(32)))), daemon=True)
    plant.start()
    port = re.fullmatch(r"READY 127\.0\.0\.1:(\d+)", ready.get(timeout=10))[1]
    peer = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=PEER_SYSID,
                                      source_component=PEER_COMPID)
    signing.enable(peer, bytes(range(1, 33)))  # another key
    try:
        sent = 0
        while plant.is_alive() and sent < 400:
            peer.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID,
                                    0, 0, 0)
            sent += 1
            plant.join(0.02)
        plant.join(10)
    finally:
        peer.close()
    assert status == [1]
    last = log[-1]
    match = re.search(r"no valid message on \S+ within 1.5 s: (\d+) packets with a bad "
                      r"signature", last)
    assert match and 1 <= int(match[1]) <= sent, log
    assert sum("bad signature" in line for line in log) == 2  # said once, then counted


def test_home_position_is_the_local_origin(paper_config, tmp_path):
    """MAVProxy asks MAV_CMD_GET_HOME_POSITION every second until it is answered."""
    with PlantRun(paper_config, tmp_path, duration_s=0.3) as run:
        got = _answers(run, command_long(mavlink.MAV_CMD_GET_HOME_POSITION),
                       ("COMMAND_ACK", "HOME_POSITION"))
    assert [m.get_type() for m in got] == ["COMMAND_ACK", "HOME_POSITION"]
    home = got[1]
    origin = paper_config.origin or DEFAULT_ORIGIN
    assert (home.latitude, home.longitude) == (round(origin[0] * 1e7), round(origin[1] * 1e7))
    assert (home.x, home.y, home.z, home.altitude) == (0.0, 0.0, 0.0, 0)
