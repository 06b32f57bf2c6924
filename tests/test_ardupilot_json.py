"""The bundled plant as ArduPilot's JSON physics (sim/ardupilot_json.py) and its thrusters
(sim/thrusters.py): the wire format against SIM_JSON's byte layout, the allocation, the
[thrusters] config, and the CLI's bad-input paths. No firmware needed here; the firmware
test is in tests/test_ardupilot.py."""

import json
import math
import socket
import struct
import subprocess
import sys

import numpy as np
import pytest
from cli_helpers import ROOT, run_cli
from conftest import firmware_dir_or_skip

from sim.ardupilot_json import (
    GRAVITY_M_S2,
    MAGIC_16,
    MAGIC_32,
    JsonPhysics,
    ServoPacket,
    encode_servo_packet,
    encode_state,
    firmware_ned,
    parse_servo_packet,
)
from sim.config import ConfigError, load, loads
from sim.thrusters import (
    DEFAULT_LAYOUT,
    VECTORED_FACTORS,
    Thruster,
    from_config,
    pilot_full_scale,
    vectored_mix,
)

PAPER = ROOT / "configs" / "paper.toml"
BUNDLED = ROOT / "configs" / "ardusub-bundled.toml"


# ---- the servo packet ---------------------------------------------------------------

def test_servo_packet_layout_is_sim_jsons():
    # struct servo_packet_16 {uint16 magic = 18458; uint16 frame_rate; uint32 frame_count;
    # uint16 pwm[16];}, little-endian, packed: 40 bytes; the 32-channel one 72 bytes
    pwm = list(range(1100, 1900, 50))
    raw = struct.pack("<HHI16H", 18458, 400, 123456, *pwm)
    assert len(raw) == 40
    assert parse_servo_packet(raw) == ServoPacket(400, 123456, tuple(pwm))
    raw32 = struct.pack("<HHI32H", 29569, 1200, 7, *(pwm + pwm))
    assert len(raw32) == 72
    pkt = parse_servo_packet(raw32)
    assert pkt.frame_rate == 1200 and pkt.frame_count == 7 and pkt.pwm == tuple(pwm + pwm)
    assert encode_servo_packet(400, 123456, pwm) == raw
    assert (MAGIC_16, MAGIC_32) == (18458, 29569)


@pytest.mark.parametrize("data, reason", [
    (b"", "short"), (b"\x1a\x48\x90", "short"),
    (struct.pack("<HHI16H", 18459, 400, 1, *[1500] * 16), "bad_magic"),
    (struct.pack("<HHI16H", 18458, 400, 1, *[1500] * 16)[:-2], "bad_length"),
    (struct.pack("<HHI32H", 18458, 400, 1, *[1500] * 32), "bad_length"),
    (struct.pack("<HHI16H", 18458, 0, 1, *[1500] * 16), "zero_frame_rate"),
    (b'{"timestamp": 1}\n', "bad_magic"),
])
def test_bad_packets_are_reasons_not_exceptions(data, reason):
    assert parse_servo_packet(data) == reason


def test_bad_packets_are_ignored_and_counted():
    phys = JsonPhysics(load(PAPER))
    assert phys.handle(b"garbage") is None
    assert phys.handle(struct.pack("<HHI16H", 1, 400, 1, *[1500] * 16)) is None
    assert phys.counts["short"] == 1 and phys.counts["bad_magic"] == 1
    assert phys.counts["frames"] == 0 and phys.t_fw == 0.0


# ---- the JSON answer ----------------------------------------------------------------

def _answer(reply: bytes) -> dict:
    text = reply.decode()
    assert text.startswith("\n") and text.endswith("\n")  # SIM_JSON takes the text between
    assert "\n" not in text[1:-1]                         # the last two newlines
    return json.loads(text)


def test_answer_format_is_what_sim_json_parses():
    reply = encode_state(1.25, (3.0, -4.0, 7.0, 0.5, 0.1, 0.02), (0.1, 0.2, -9.8),
                         (0.3, 0.4))
    msg = _answer(reply)
    assert msg["timestamp"] == 1.25
    assert msg["imu"]["gyro"] == [0.0, 0.0, 0.02]
    assert msg["imu"]["accel_body"] == [0.1, 0.2, -9.8]
    assert msg["position"] == [3.0, -4.0, 0.0]
    assert msg["velocity"] == [0.3, 0.4, 0.0]
    roll, pitch, yaw = msg["attitude"]
    assert (roll, pitch) == (0.0, 0.0) and yaw == pytest.approx(7.0 - 2 * math.pi)
    text = reply.decode()
    # the firmware's parser: after "key" it skips two characters ('":') and sscanf's
    # "[%f, %f, %f]": no space may follow the colon
    for key in ("timestamp", "gyro", "accel_body", "position", "attitude", "velocity"):
        at = text.index(f'"{key}"') + 1 + len(key) + 2  # strstr finds the bare key
        assert text[at - 1] == ":" and text[at] in "[-0123456789"


def _pkt(count, pwm, rate=400):
    return encode_servo_packet(rate, count, pwm)


def test_drifting_until_the_release_then_thrust():
    phys = JsonPhysics(load(PAPER), release_s=1.0)   # 400 frames of 1/400 s before the run
    x0 = phys.x0
    prev = None
    for k in range(399):   # disarmed (0 µs), then full thrust: ignored before the release
        msg = _answer(phys.handle(_pkt(k, [0] * 16 if k < 200 else vectored_mix(1, 1, 1))))
        assert msg["timestamp"] == pytest.approx((k + 1) / 400)
        assert msg["imu"]["accel_body"] == [0.0, 0.0, -GRAVITY_M_S2]  # specific force
        assert msg["velocity"] == pytest.approx([1.0, -1.0, 0.0])      # with the current
        if prev is not None:   # one smooth line towards the initial state
            assert msg["position"][0] - prev[0] == pytest.approx(1.0 / 400, rel=5e-3)
        prev = msg["position"]
    assert phys.t_run is None and phys.tau == (0.0, 0.0, 0.0)
    assert prev[0] == pytest.approx(x0[0] - 1.0 / 400, rel=5e-3)  # (the firmware scaling)
    msg = _answer(phys.handle(_pkt(399, [1500] * 16)))   # the release: t = 0, initial state
    assert phys.t_run == 0.0 and phys.x == x0 and msg["timestamp"] == pytest.approx(1.0)
    msg = _answer(phys.handle(_pkt(400, vectored_mix(0.5, 0.0, 0.0))))  # half forward
    assert phys.t_run == pytest.approx(1 / 400)
    assert phys.tau == pytest.approx((300.0, 0.0, 0.0), abs=1.0)
    # heading 90 deg: forward thrust accelerates east; the current (1, -1) m/s acts
    vn, ve, vd = msg["velocity"]
    assert (vn, ve, vd) == pytest.approx((1.0, -1.0 + 300 / 421.8 / 400, 0.0), abs=2e-3)
    ax, ay, az = msg["imu"]["accel_body"]
    assert ax == pytest.approx(300.0 / 421.8, rel=0.02) and az == -GRAVITY_M_S2


def test_repeated_frame_is_answered_again_and_a_reset_restarts():
    phys = JsonPhysics(load(PAPER))
    phys.handle(_pkt(10, vectored_mix(0.5, 0.2, 0.1)))
    a = phys.handle(_pkt(11, vectored_mix(0.5, 0.2, 0.1)))
    x = phys.x
    assert phys.handle(_pkt(11, vectored_mix(-1.0, 0.0, 0.0))) == a  # a resend: no step
    assert phys.x == x and phys.counts["repeated"] == 1
    phys.handle(_pkt(0, [0] * 16))                                     # firmware restarted
    assert phys.counts["reset"] == 1 and phys.t_fw == 0.0 and phys.t_run == 0.0


def test_keep_on_restart_keeps_the_vessel_and_the_run_clock():
    phys = JsonPhysics(load(PAPER), keep_on_restart=True)
    for k in range(40):
        phys.handle(_pkt(k, vectored_mix(0.5, 0.2, 0.1)))
    x, t_run = phys.x, phys.t_run
    msg = _answer(phys.handle(_pkt(0, [0] * 16)))     # the firmware restarted: disarmed
    assert phys.counts["reset"] == 1 and phys.t_fw == pytest.approx(1 / 400)
    assert phys.t_run == pytest.approx(t_run + 1 / 400) and phys.tau == (0.0, 0.0, 0.0)
    assert phys.x != phys.x0 and abs(phys.x[0] - x[0]) < 0.01     # from where it was
    assert msg["timestamp"] == pytest.approx(1 / 400)


def test_firmware_ned_undoes_the_firmwares_spherical_scaling():
    # the firmware adds n / 0.0111318845 [1e-7 deg] to the home latitude (a sphere of the
    # equatorial radius): the WGS-84 meridian radius at 38.7 deg is 0.29 % shorter
    from sim.wire.geodesy import geodetic_from_ned
    origin = (38.7369, -9.1427)
    for n, e in ((50.0, 0.0), (0.0, 50.0), (-40.0, 30.0)):
        fn, fe = firmware_ned(n, e, origin)
        lat = origin[0] + fn / 0.011131884502145034 * 1e-7
        dlat = (lat - origin[0]) * 1e7
        lon = origin[1] + fe / 0.011131884502145034 / math.cos(math.radians(
            origin[0] + dlat / 2e7)) * 1e-7
        want = geodetic_from_ned(n, e, *origin)
        assert lat == pytest.approx(want[0], abs=1e-10)
        assert lon == pytest.approx(want[1], abs=1e-10)
    assert firmware_ned(50.0, 0.0, origin)[0] == pytest.approx(50.0 * 1.0029, rel=5e-4)


# ---- the allocation -----------------------------------------------------------------

def test_round_trip_tau_to_f_to_tau():
    rng = np.random.default_rng(3)
    for _ in range(50):
        tau = rng.uniform([-150, -150, -15], [150, 150, 15])
        f, sat = DEFAULT_LAYOUT.allocate(tau)
        assert not sat
        assert DEFAULT_LAYOUT.B @ f == pytest.approx(tau, abs=1e-9)
        pwm = [0] * 16
        for t, p in zip(DEFAULT_LAYOUT.thrusters, DEFAULT_LAYOUT.pwm_for(f), strict=True):
            pwm[t.channel - 1] = p
        assert DEFAULT_LAYOUT.wrench(pwm) == pytest.approx(tuple(tau), abs=1e-6)


def test_saturation_keeps_the_direction():
    tau = np.array([2000.0, -1000.0, 50.0])
    f, sat = DEFAULT_LAYOUT.allocate(tau)
    assert sat and max(abs(f)) == pytest.approx(DEFAULT_LAYOUT.f_max[0])
    got = DEFAULT_LAYOUT.B @ f
    assert np.cross(got, tau) == pytest.approx(np.zeros(3), abs=1e-6)
    # and a pulse beyond 1900 µs gives no more than f_max
    t = DEFAULT_LAYOUT.thrusters[0]
    assert t.thrust(2100) == t.thrust(1900) == pytest.approx(t.max_thrust_N)


def test_deadband_and_curves():
    q = Thruster(1, 0.0, 0.0, 0.0, 51.48, "quadratic", 25.0)   # SIM_Submarine's thruster
    assert q.thrust(1525) == 0.0 and q.thrust(1475) == 0.0 and q.thrust(0) == 0.0
    assert q.thrust(1700) == pytest.approx(51.48 * 0.25)        # u = 0.5 → u|u| = 0.25
    assert q.thrust(1300) == pytest.approx(-51.48 * 0.25)
    assert q.pwm_for(51.48 * 0.25) == pytest.approx(1700.0)
    lin = Thruster(1, 0.0, 0.0, 0.0, 100.0)
    assert lin.thrust(1600) == pytest.approx(25.0) and lin.thrust(1501) > 0.0


def test_the_vectored_mixer_drives_each_axis_alone():
    # ArduSub's SUB_FRAME_VECTORED factors over the default layout: each pilot axis gives
    # a wrench on that axis only, in proportion (the chain is linear and decoupled)
    for axis in range(3):
        for s in (-1.0, -0.5, 0.3, 1.0):
            inp = [0.0, 0.0, 0.0]
            inp[axis] = s
            tau = DEFAULT_LAYOUT.wrench(vectored_mix(*inp))
            full = (600.0, 600.0, 60.0)[axis]
            assert tau[axis] == pytest.approx(full * s, abs=full / 400 * 2)  # whole-µs pulses
            others = [tau[k] for k in range(3) if k != axis]
            assert others == pytest.approx([0.0, 0.0], abs=1.5)
    assert pilot_full_scale(DEFAULT_LAYOUT) == pytest.approx((600, 600, 60))


@pytest.mark.slow
def test_the_default_layout_flies_the_papers_example():
    # the paper's 600 s run in process (peaks 266.7 N, 272.8 N, 8.28 N m): every control
    # step's τ, allocated, and through the firmware's mixer at the bundled config's full
    # scales (600, 600, 60), stays within every thruster's maximum
    from sim.runner import run
    sc = load(PAPER).scenario
    res = run(sc)   # 1 s samples; the peaks are at t = 0
    taus = np.array([[r["tau_u"], r["tau_v"], r["tau_r"]] for r in res.rows])
    assert np.max(np.abs(taus), axis=0) == pytest.approx((266.7, 272.8, 8.28), abs=0.5)
    F = taus @ np.linalg.pinv(DEFAULT_LAYOUT.B).T          # B⁺ τ for every step at once
    assert np.max(np.abs(F) / DEFAULT_LAYOUT.f_max) < 0.8
    mixed = np.abs(taus[:, :, None] / np.array([600, 600, 60])[:, None]
                   * np.array([(ff, fl, fy) for fy, ff, fl in VECTORED_FACTORS]).T).sum(1)
    assert mixed.max() < 1.0              # a bound on every motor output: none clipped
    # one step through the mixer: each pulse truncated by < 1 µs, < 0.53 N per thruster
    got = DEFAULT_LAYOUT.wrench(vectored_mix(*(taus[0] / (600, 600, 60))))
    assert all(abs(g - p) < tol for g, p, tol in zip(got, taus[0], (1.5, 1.5, 0.15),
                                                     strict=True)), got


def test_bundled_config_thrusters_are_the_default_layout():
    assert from_config(load(BUNDLED)) == DEFAULT_LAYOUT or np.allclose(
        from_config(load(BUNDLED)).B, DEFAULT_LAYOUT.B)
    assert from_config(load(PAPER)) is DEFAULT_LAYOUT


# ---- [thrusters] config errors ------------------------------------------------------

def _with(extra: str):
    return loads(PAPER.read_text() + "\n" + extra, source="x.toml")


GOOD = """[[thrusters.thruster]]
channel = 1
x_m = 0.5
y_m = 0.5
direction_deg = 135.0
max_thrust_N = 200.0
"""


@pytest.mark.parametrize("extra, message", [
    ("[thrusters]\n", "x.toml: thrusters.thruster: missing key"),
    (GOOD.replace("max_thrust_N", "max_thrust_kN"), "thrusters.thruster[0].max_thrust_N: "
                                                    "missing key"),
    (GOOD + "colour = 1\n", "thrusters.thruster[0]: colour: unknown key" ),
    (GOOD.replace("channel = 1", "channel = 40"), "thrusters.thruster[0].channel: must be "
                                                  "within 1..32"),
    (GOOD + 'curve = "cubic"\n', "thrusters.thruster[0].curve: must be one of linear, "
                                 "quadratic"),
    (GOOD.replace("200.0", "-5.0"), "thrusters.thruster[0].max_thrust_N: must be positive"),
    (GOOD + "deadband_us = 500\n", "deadband_us must be within 0..400"),
    (GOOD, "rank of B < 3"),
    (GOOD + GOOD.replace("[[thrusters.thruster]]", "[[thrusters.thruster]]"),
     "two thrusters on one servo channel"),
    ("[thrusters]\nspare = 1\n" + GOOD, "thrusters.spare: unknown key"),
])
def test_thrusters_config_errors(extra, message):
    with pytest.raises(ConfigError) as err:
        from_config(_with(extra))
    text = str(err.value)
    assert "\n" not in text
    assert message.replace(": colour: unknown key", ".colour: unknown key") in text


def test_bad_thrusters_is_exit_2_one_line(tmp_path):
    cfg = tmp_path / "bad.toml"
    cfg.write_text(PAPER.read_text() + "\n" + GOOD + 'curve = "cubic"\n')
    r = run_cli("plant", str(cfg), "--ardupilot-json", "127.0.0.1:0")
    assert r.returncode == 2
    assert r.stderr.strip().count("\n") == 0 and "curve" in r.stderr


@pytest.mark.parametrize("args, text", [
    (["--ardupilot-json", "127.0.0.1:notaport"], "expected [HOST:]PORT"),
    (["--ardupilot-json", "70000"], "within 0..65535"),
    (["--ardupilot-json", "0", "--listen", "udpin:127.0.0.1:0"], "one of --listen"),
    ([], "one of --listen"),
    (["--ardupilot-json", "0", "--time", "realtime"], "lockstep with the firmware"),
    (["--ardupilot-json", "0", "--release-at", "-1"], "must be a time >= 0 s"),
])
def test_plant_json_bad_arguments(args, text):
    r = run_cli("plant", str(PAPER), *args)
    assert r.returncode == 2, r.stderr
    assert text in r.stderr and "Traceback" not in r.stderr


def test_plant_json_over_udp(tmp_path):
    """The CLI plant on a free port: a servo packet in, the JSON state back to the sender;
    garbage ignored (no answer); the summary on SIGTERM counts both."""
    truth = tmp_path / "truth.csv"
    p = subprocess.Popen([sys.executable, "-m", "bridge.cli", "plant", str(PAPER),
                          "--ardupilot-json", "127.0.0.1:0", "--truth", str(truth)],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                         env={"PYTHONPATH": str(ROOT), "PATH": "/usr/bin:/bin"})
    try:
        line = p.stdout.readline()
        assert line.startswith("READY 127.0.0.1:")
        port = int(line.split(":")[-1])
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.settimeout(10.0)
        s.sendto(b"not a servo packet", ("127.0.0.1", port))
        for k in range(30):
            s.sendto(_pkt(k, vectored_mix(0.2, -0.1, 0.05)), ("127.0.0.1", port))
            msg = _answer(s.recv(2048))   # the garbage got no answer: this is frame k's
            assert msg["timestamp"] == pytest.approx(k / 400)   # the run starts at frame 0
        s.close()
    finally:
        p.terminate()
        _, err = p.communicate(timeout=20)
    assert p.returncode == 0, err
    assert "30 frames, 0 repeated, 0 resets, 1 ignored (bad_magic 1)" in err
    rows = truth.read_text().splitlines()
    assert rows[0].startswith("t,t_fw,x,y,psi") and len(rows) >= 2


# ---- against the firmware (skipped without it) --------------------------------------

@pytest.mark.slow
def test_firmware_flies_the_json_plant_with_the_bridges_setpoints(tmp_path):
    """ArduSub with --model JSON against `plant --ardupilot-json`, the bridge on SERIAL0:
    the vehicle arms, takes the bridge's MANUAL_CONTROL, and the plant's τ (from the PWM the
    firmware mixed) follows the sign of the bridge's setpoint on every axis."""
    import csv

    from bridge.sitl.firmware import run_firmware_sitl

    d = firmware_dir_or_skip("ardusub")
    res = run_firmware_sitl(config=load(BUNDLED), config_path=str(BUNDLED),
                            autopilot="ardusub", ardupilot_dir=d, physics="bundled",
                            duration_s=20.0, speedup=50.0, tlog_path=str(tmp_path / "r.tlog"),
                            work_dir=str(tmp_path / "work"), log=lambda line: None)
    assert len(res.rows) >= 15
    assert "vehicle armed in MANUAL: commanding" in res.bridge_stderr
    assert "the vehicle accepts them" in res.bridge_stderr
    with open(tmp_path / "work" / "states.csv") as fh:
        states = [(float(r["t_ms"]) / 1000, [float(r[k]) for k in ("tau_u", "tau_v", "tau_r")])
                  for r in csv.DictReader(fh)]
    with open(tmp_path / "work" / "truth-plant.csv") as fh:
        plant = [(float(r["t_fw"]), [float(r[k]) for k in ("tau_u", "tau_v", "tau_r")])
                 for r in csv.DictReader(fh)]
    assert plant and plant[-1][0] - plant[0][0] > 15.0
    tp = np.array([p[0] for p in plant])
    full = (600.0, 600.0, 100.0)
    for axis in range(3):
        agree = total = 0
        for t, tau in states:
            # the plant row one control period after the setpoint (the firmware's clock is
            # the plant's: time_boot_ms = its physics time)
            k = int(np.searchsorted(tp, t + 0.06))
            if k >= len(plant) or abs(tau[axis]) < 0.03 * full[axis]:
                continue
            total += 1
            agree += math.copysign(1, plant[k][1][axis]) == math.copysign(1, tau[axis])
        assert total >= 20, (axis, total)
        assert agree >= 0.9 * total, (axis, agree, total)


@pytest.mark.slow
def test_the_observer_steps_on_global_positions(tmp_path):
    """[bridge] velocity_source observer with position_source global (the bundled config's
    pair): the observer gets GLOBAL_POSITION_INT about the origin and the bridge steps (it
    never did when the observer was handed the raw global fix). Lockstep SITL with the
    bundled MAVLink plant, no firmware."""
    out = tmp_path / "run.csv"
    r = run_cli("sitl", str(BUNDLED), "--duration", "5", "--encoder", "manual_control",
                "--out", out, "--summary",
                tmp_path / "s.json", "--log", tmp_path / "r.tlog", timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    rows = out.read_text().splitlines()
    assert len(rows) >= 5
    summary = json.loads((tmp_path / "s.json").read_text())
    assert summary["steps"] >= 80 and summary["velocity_source"] == "observer"
    assert summary["position_source"] == "global"
    assert max(summary["max_abs_tau"]) > 1.0  # the plant took the setpoints (GCS id 255)
