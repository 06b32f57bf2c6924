"""The bridge against real ArduSub SITL firmware (skipped when the firmware is absent).

The firmware folder comes from $VESSELGUIDE_ARDUPILOT_DIR, default ../shared/ardupilot-sitl
beside the project. Each firmware instance runs in its own temporary directory, on the
ports of a free instance (-I N), with -w and absolute --defaults, at --speedup 20 (its
EKF needs about 40 s of its time for a GPS position), and is always killed at the end.
The bridge runs as the user runs it (`vesselguide bridge`); the tests read what it said
on stderr and what it sent and received from its tlog.
"""

import csv
import json
import os
import signal
import stat
import time

import pytest
from cli_helpers import ROOT, run_cli
from conftest import firmware_dir_or_skip
from procs import Proc

from bridge.sitl.firmware import Firmware, firmware_for
from sim.config import load
from sim.wire.mav import mavlink, mavutil

CONFIG = str(ROOT / "configs" / "ardusub-builtin.toml")
SPEEDUP = 20.0
ARM = mavlink.MAV_CMD_COMPONENT_ARM_DISARM
ARMED = mavlink.MAV_MODE_FLAG_SAFETY_ARMED
BRIDGE = (255, 191)   # the ArduPilot config sends as the GCS id, component 191


def _firmware_dir():
    return firmware_dir_or_skip("ardusub")


@pytest.fixture
def firmware(tmp_path):
    fw = firmware_for(load(CONFIG), autopilot="ardusub", ardupilot_dir=_firmware_dir(),
                      work_dir=tmp_path / "firmware", speedup=SPEEDUP)
    with fw:
        yield fw


def _wait_line(proc: Proc, text: str, timeout_s: float = 120.0, after: int = 0) -> int:
    """Until `text` is in the bridge's stderr (past character `after`); its position."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        err = proc.stderr
        at = err.find(text, after)
        if at >= 0:
            return at
        assert proc.p.poll() is None, f"the bridge exited: {err[-2000:]}"
        time.sleep(0.05)
    raise AssertionError(f"no {text!r} within {timeout_s:.0f} s; stderr:\n{proc.stderr[-3000:]}")


def _wait_rows(proc: Proc, path, rows: int, timeout_s: float = 120.0) -> None:
    """Until the bridge's state CSV at `path` holds more than `rows` data rows."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if path.exists():
            with open(path, "rb") as fh:
                if sum(1 for _ in fh) > rows + 1:  # the header line
                    return
        assert proc.p.poll() is None, f"the bridge exited: {proc.stderr[-2000:]}"
        time.sleep(0.1)
    raise AssertionError(f"{path} has not {rows} rows within {timeout_s:.0f} s; stderr:\n"
                         f"{proc.stderr[-3000:]}")


def _bridge(tmp_path, fw: Firmware, *args, name="bridge"):
    return Proc(["bridge", CONFIG, "--connect", fw.url(0), "--log", tmp_path / f"{name}.tlog",
                 *args], tmp_path / f"{name}.stderr")


def _stop(proc: Proc) -> None:
    proc.signal(signal.SIGTERM)
    assert proc.wait(30.0) == 0


def _tlog(path):
    log = mavutil.mavlink_connection(str(path))
    out = []
    while (m := log.recv_match()) is not None:
        out.append(m)
    return out


def _ours(msgs, typ):
    return [m for m in msgs if m.get_type() == typ
            and (m.get_srcSystem(), m.get_srcComponent()) == BRIDGE]


def _vehicle(msgs, typ):
    return [m for m in msgs if m.get_type() == typ and m.get_srcSystem() == 1
            and m.get_srcComponent() == 1]


# ---- without the firmware -------------------------------------------------------------------

def _one_line(r, text):
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1, r.stderr
    assert text in r.stderr and "Traceback" not in r.stderr


def test_sitl_without_the_firmware_exits_2_with_one_line(tmp_path):
    r = run_cli("sitl", CONFIG, "--autopilot", "ardusub", "--ardupilot-dir", tmp_path / "none")
    _one_line(r, "no ardusub SITL binary")


@pytest.mark.slow
def test_sitl_with_a_firmware_that_is_not_executable_exits_2(tmp_path):
    (tmp_path / "bin").mkdir()
    fake = tmp_path / "bin" / "ardusub"
    fake.write_text("#!/bin/sh\n")
    fake.chmod(stat.S_IRUSR | stat.S_IWUSR)
    _one_line(run_cli("sitl", CONFIG, "--autopilot", "ardusub", "--ardupilot-dir", tmp_path),
              "not executable")


def test_sitl_refuses_a_law_that_needs_sway_on_ardurovers_motorboat(tmp_path):
    # frame-aware (docs/ardurover.md): the builtin motorboat has surge and yaw only
    _one_line(run_cli("sitl", CONFIG, "--autopilot", "ardurover", "--ardupilot-dir", tmp_path),
              "(no sway)")


@pytest.mark.slow
def test_sitl_bundled_physics_without_the_firmware_exits_2(tmp_path):
    _one_line(run_cli("sitl", str(ROOT / "configs" / "ardusub-bundled.toml"), "--autopilot",
                      "ardusub", "--physics", "bundled", "--ardupilot-dir", tmp_path),
              "no ardusub SITL binary")


def test_bridge_rejects_an_unknown_mode_name():
    r = run_cli("bridge", CONFIG, "--connect", "tcp:127.0.0.1:1", "--mode", "WARP")
    assert r.returncode == 2 and "--mode" in r.stderr and "Traceback" not in r.stderr


def test_current_and_autopilot_parameters_reach_the_firmware_defaults(tmp_path):
    cfg = load(CONFIG, overrides=["current.north_m_s=0.2", "current.east_m_s=0.0",
                                  "autopilot.parameters.FS_GCS_ENABLE=0"])
    exe = tmp_path / "bin" / "ardusub"
    exe.parent.mkdir()
    exe.write_text("#!/bin/sh\n")
    exe.chmod(0o700)
    fw = firmware_for(cfg, autopilot="ardusub", ardupilot_dir=tmp_path, work_dir=tmp_path,
                      speedup=1.0)
    p = fw.parameters
    # a current towards the north comes *from* 180 deg
    assert p["SIM_WIND_SPD"] == pytest.approx(0.2) and p["SIM_WIND_DIR"] == pytest.approx(180)
    assert p["SIM_WIND_T"] == 1.0 and p["FS_GCS_ENABLE"] == 0 and p["JS_GAIN_DEFAULT"] == 0.5
    assert fw.model == "vectored" and all(d.is_absolute() for d in fw.defaults)


# ---- against the firmware ---------------------------------------------------------------------

@pytest.mark.slow
def test_bridge_identifies_ardusub_and_waits_for_the_operator_without_arming(tmp_path,
                                                                            firmware):
    br = _bridge(tmp_path, firmware)
    try:
        _wait_line(br, "autopilot MAV_AUTOPILOT_ARDUPILOTMEGA, type MAV_TYPE_SUBMARINE")
        _wait_line(br, "firmware 4.")
        _wait_line(br, "takes manual input from system 255 (MAV_GCS_SYSID): ours")
        first = _wait_line(br, "waiting for the operator: armed")
        assert "the bridge never arms by itself" in br.stderr[first:]
        # a second reminder, 5 s later (about 100 s of vehicle time): still waiting
        _wait_line(br, "waiting for the operator: armed", after=first + 1)
        _stop(br)
    finally:
        br.close()
    msgs = _tlog(tmp_path / "bridge.tlog")
    hbs = _vehicle(msgs, "HEARTBEAT")
    assert len(hbs) >= 20 and not any(h.base_mode & ARMED for h in hbs)
    assert not [m for m in _ours(msgs, "COMMAND_LONG") if m.command == ARM]
    assert not _ours(msgs, "SET_MODE") and not _ours(msgs, "MANUAL_CONTROL")
    assert _vehicle(msgs, "AUTOPILOT_VERSION")


@pytest.mark.slow
def test_arm_and_mode_opt_in_drive_the_vehicle(tmp_path, firmware):
    br = _bridge(tmp_path, firmware, "--arm", "--mode", "MANUAL",
                 "--out", tmp_path / "states.csv")
    try:
        _wait_line(br, "vehicle armed in MANUAL: commanding")
        _wait_line(br, "SERVO_OUTPUT_RAW follows our setpoints")
        # under control for at least 20 s of vehicle time: wait on the rows, not a clock
        _wait_rows(br, tmp_path / "states.csv", 210)
        _stop(br)
    finally:
        br.close()
    msgs = _tlog(tmp_path / "bridge.tlog")
    armed_at = next(i for i, m in enumerate(msgs) if m.get_type() == "HEARTBEAT"
                    and m.get_srcSystem() == 1 and m.base_mode & ARMED)
    assert [m for m in _ours(msgs[:armed_at], "COMMAND_LONG") if m.command == ARM]
    after = msgs[armed_at:]
    servos = _vehicle(after, "SERVO_OUTPUT_RAW")
    assert max(abs(getattr(s, f"servo{i}_raw") - 1500) for s in servos for i in range(1, 7)) > 20
    mc = _ours(after, "MANUAL_CONTROL")
    assert len(mc) > 100 and any(m.x or m.y or m.r for m in mc)
    pos = _vehicle(after, "LOCAL_POSITION_NED")
    moved = ((pos[-1].x - pos[0].x) ** 2 + (pos[-1].y - pos[0].y) ** 2) ** 0.5
    path = sum(((b.x - a.x) ** 2 + (b.y - a.y) ** 2) ** 0.5
               for a, b in zip(pos, pos[1:], strict=False))
    assert path > 3.0 and moved > 0.5
    with open(tmp_path / "states.csv") as fh:
        assert len(list(csv.DictReader(fh))) > 200  # 10 Hz of vehicle time


@pytest.mark.slow
def test_a_wrong_system_id_is_reported_as_ignored_setpoints(tmp_path, firmware):
    br = _bridge(tmp_path, firmware, "--arm", "--mode", "MANUAL",
                 "--set", "bridge.system_id=200")
    try:
        _wait_line(br, "only from system 255 (MAV_GCS_SYSID) and we send as system 200")
        _wait_line(br, "vehicle armed in MANUAL: commanding")
        _wait_line(br, "the vehicle ignores our setpoints")
        _stop(br)
    finally:
        br.close()
    msgs = _tlog(tmp_path / "bridge.tlog")
    servos = _vehicle(msgs, "SERVO_OUTPUT_RAW")
    # 0 µs: no output yet (the firmware's first frames, before its outputs are enabled)
    moved = [(i, pwm, s.time_usec) for s in servos for i in range(1, 7)
             if (pwm := getattr(s, f"servo{i}_raw")) != 0 and abs(pwm - 1500) > 8]
    assert servos and not moved, moved[:20]
    ours = [m for m in msgs if m.get_type() == "MANUAL_CONTROL" and m.get_srcSystem() == 200]
    assert any(max(abs(m.x), abs(m.y), abs(m.r)) >= 100 for m in ours)


@pytest.mark.slow
def test_operator_disarm_stops_the_commands_and_the_hand_back_resumes(tmp_path, firmware):
    br = _bridge(tmp_path, firmware, "--arm", "--mode", "MANUAL",
                 "--out", tmp_path / "states.csv")
    op = None
    try:
        _wait_line(br, "SERVO_OUTPUT_RAW follows our setpoints")
        # the operator: a ground station on SERIAL1 with the GCS id (as QGroundControl)
        op = mavutil.mavlink_connection(firmware.url(1), source_system=255, source_component=190,
                                        autoreconnect=False)
        op.mav.command_long_send(1, 1, ARM, 0, 0, 21196, 0, 0, 0, 0, 0)
        at = _wait_line(br, "vehicle disarmed: commands stopped")
        _wait_line(br, "waiting for the operator: armed", after=at)
        time.sleep(1.0)  # about 20 s of vehicle time with the operator in charge
        op.mav.command_long_send(1, 1, ARM, 0, 1, 0, 0, 0, 0, 0, 0)
        at = _wait_line(br, "control handed back", after=at)
        time.sleep(1.0)
        _stop(br)
    finally:
        if op is not None:
            op.close()
        br.close()
    msgs = _tlog(tmp_path / "bridge.tlog")
    hb = [(i, bool(m.base_mode & ARMED)) for i, m in enumerate(msgs)
          if m.get_type() == "HEARTBEAT" and m.get_srcSystem() == 1 and m.get_srcComponent() == 1]
    first_armed = next(i for i, a in hb if a)
    released = next(i for i, a in hb if not a and i > first_armed)
    rearmed = next(i for i, a in hb if a and i > released)
    # the bridge armed only at the start, never against the operator
    assert all(msgs.index(m) < first_armed for m in _ours(msgs, "COMMAND_LONG")
               if m.command == ARM)
    between = _ours(msgs[released:rearmed], "MANUAL_CONTROL")
    assert len(between) == 1 and (between[0].x, between[0].y, between[0].r) == (0, 0, 0)
    resumed = _ours(msgs[rearmed:], "MANUAL_CONTROL")
    assert len(resumed) > 20 and any(m.x or m.y or m.r for m in resumed)
    with open(tmp_path / "states.csv") as fh:
        rows = list(csv.DictReader(fh))
    t = [int(r["t_ms"]) for r in rows]
    gap = max(range(1, len(t)), key=lambda k: t[k] - t[k - 1])
    assert t[gap] - t[gap - 1] > 10_000  # the operator's time: no control steps
    # state held: the first step after the hand-back starts from the estimates the last one
    # left, learning nothing from it; γ too, unless the vessel drifted beyond the resume
    # dead zone meanwhile (then γ is re-seated at the nearest path point, and said)
    assert rows[gap]["adapted"] == "0"
    for k in ("vc_hat_n", "vc_hat_e", "phi_hat_X_|u|u"):
        assert rows[gap][k] == rows[gap - 1][k], k
    texts = [m.text for m in _ours(msgs[rearmed:], "STATUSTEXT")]
    if "vesselguide: recovery (resume)" not in texts:
        for k in ("gamma", "gamma_dot"):
            assert rows[gap][k] == rows[gap - 1][k], k
    else:  # re-seated: γ moved to the point nearest where the vessel drifted
        assert rows[gap]["gamma"] != rows[gap - 1]["gamma"]


@pytest.mark.slow
def test_sitl_with_the_firmware_writes_rows_summary_and_tlog_from_the_simulator_truth(
        tmp_path):
    d = _firmware_dir()
    out, summ, tlog = tmp_path / "run.csv", tmp_path / "summary.json", tmp_path / "run.tlog"
    r = run_cli("sitl", CONFIG, "--autopilot", "ardusub", "--ardupilot-dir", d,
                "--speedup", SPEEDUP, "--duration", 30, "--out", out, "--summary", summ,
                "--log", tlog, "--work-dir", tmp_path / "work", timeout=300)
    assert r.returncode == 0, r.stderr[-3000:]
    with open(out) as fh:
        rows = list(csv.DictReader(fh))
    # from arming on the sample clock, to the end: the bridge's first state may come a
    # sample after arming (it arms once the position is trusted, and steps on the next
    # state after the armed heartbeat), and a row needs a state at or before its time
    t = [float(x["t"]) for x in rows]
    assert t[0] in (0.0, 1.0) and t == [t[0] + k for k in range(len(t))] and t[-1] == 30.0, t
    assert all(abs(float(x["pos_err"])) < 20 for x in rows)
    s = json.loads(summ.read_text())
    # the summary's duration is the rows' span (30 s, or 29 s when they start a sample late)
    assert s["mode"] == "sitl-ardusub-builtin" and s["duration_s"] == t[-1] - t[0]
    msgs = _tlog(tlog)
    assert _vehicle(msgs, "HEARTBEAT") and len(_ours(msgs, "MANUAL_CONTROL")) > 200
    # the simulator's truth (SIM_STATE about the EKF origin) against the firmware's own
    # estimate (LOCAL_POSITION_NED), at the same vehicle time: two independent sources
    t0 = s["vehicle_t0_ms"]  # the rows' t = 0 on the vehicle clock
    pos = _vehicle(msgs, "LOCAL_POSITION_NED")
    worst = 0.0
    for x in rows[5:]:
        t_ms = t0 + 1000 * float(x["t"])
        p = min(pos, key=lambda m: abs(m.time_boot_ms - t_ms))
        worst = max(worst, ((p.x - float(x["x"])) ** 2 + (p.y - float(x["y"])) ** 2) ** 0.5)
    assert worst < 0.5  # measured: 0.16 m at most, 0.10 m on average
    assert (tmp_path / "work" / "firmware" / "eeprom.bin").exists()  # its own working dir
    # the firmware's log replays like our own: every recorded setpoint reproduced exactly
    r = run_cli("replay", tlog, CONFIG, "--check", "--out", tmp_path / "rp.csv",
                "--summary", tmp_path / "rp.json")
    assert r.returncode == 0 and "reproduced exactly" in r.stdout, r.stderr[-2000:]


@pytest.mark.slow
def test_the_gate_and_opt_ins_work_with_ardurover_too(tmp_path):
    """The motorboat is not the paper's vessel (no sway), but identification, Rover's mode
    table (MANUAL = 0) and arming are the same code. The firmware boots into HOLD
    (INITIAL_MODE 4): with Rover's default, MANUAL, whether the bridge sees it still
    INITIALISING (and selects MANUAL) or already in MANUAL (nothing to select) is a race
    with the firmware's start-up, which an idle machine lost three times in four."""
    d = _firmware_dir()
    exe = d / "bin" / "ardurover"
    if not os.access(exe, os.X_OK):
        pytest.skip(f"no ArduRover SITL firmware at {exe}")
    hold = tmp_path / "hold.parm"
    hold.write_text("INITIAL_MODE 4\n")
    fw = Firmware(exe, model="motorboat", work_dir=tmp_path / "firmware", speedup=SPEEDUP,
                  defaults=[d / "params" / "rover.parm", d / "params" / "motorboat.parm",
                            hold])
    with fw:
        br = _bridge(tmp_path, fw, "--encoder", "rc_override", "--arm", "--mode", "MANUAL")
        try:
            _wait_line(br, "type MAV_TYPE_SURFACE_BOAT")
            _wait_line(br, "vehicle armed in MANUAL: commanding")
            _wait_line(br, "SERVO_OUTPUT_RAW follows our setpoints")
            _stop(br)
        finally:
            br.close()
    msgs = _tlog(tmp_path / "bridge.tlog")
    modes = _ours(msgs, "SET_MODE")
    assert modes and all(m.custom_mode == 0 for m in modes)
    assert _ours(msgs, "RC_CHANNELS_OVERRIDE")
