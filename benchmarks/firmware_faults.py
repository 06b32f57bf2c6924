"""Faults in the vehicle, against real ArduSub SITL firmware with the bundled vessel as its
JSON physics (configs/ardusub-bundled.toml, the paper's scenario): one fault per run,
injected at a converged point, then the figures of issue 25 per run.

    python -m benchmarks.firmware_faults [--fault NAME ...] [--list] [--at 300]
        [--autopilot ardusub|ardurover]
        [--after 90] [--speedup 20] [--json benchmarks/firmware-faults.json] [--keep DIR]
        [--tuned] [--set KEY=VALUE ...]

``--tuned`` flies the fair-tuned adaptive design (the ``--set`` overrides listed in
configs/tuned/adaptive.toml) instead of the paper's gains; ``--set`` passes any other
override of the scenario to the bridge.

The run: the plant (``vesselguide plant --ardupilot-json``), the firmware, a relay between
its SERIAL0 and the bridge (bridge.sitl.relay: the link that can be cut), the bridge
(``--mode MANUAL``, never ``--arm``: the harness arms once, as the operator), and a
recorder on SERIAL1 (truth, parameter sets, what the firmware says). A fault is an entry
of :data:`FAULTS`: what it does at ``--at`` s of run time (vehicle clock), what it undoes
``duration_s`` later. Figures per run:

- ``max_setpoint_data_age_s``: the oldest vehicle data any non-neutral setpoint was sent
  on (wall clock, from the bridge's tlog: the time since the last vehicle packet it had
  received), against ``telemetry_timeout_s``;
- ``statustext_latency_s``: from the fault being detectable (vehicle clock: the fault's
  own first sign on the firmware's side) to the bridge's first STATUSTEXT about it (its
  tlog, mapped to the vehicle clock through the recorder's wall/vehicle pairs), ≤ 1 s;
- ``recovery_s``: after the fault ends (for a fault that disarms the vehicle: once the
  operator has armed it again), until the true distance to the path is back within 2× its
  RMS over the 60 s before the fault and stays there, at least 10 s, to the end of the run;
  ``recovery_undisturbed_s`` the same against 2× the RMS of the ``undisturbed`` run (no
  fault) from 60 s before ``--at`` to its end (the paper's run is still converging at
  300 s: the error before the fault is not the error the run would have had after it);
- ``return_s`` (``return_undisturbed_s``): the same bands, until the distance is first
  within them for at least 10 s, whatever comes after (the controller's return; a later
  excursion, e.g. its estimates' own wander, is not counted against it);
- ``max_off_path_m``: the largest true distance to the path from the fault to its end
  + 10 s (the 20 m glitch: ≤ 0.5 m);
- ``rows``: the bridge's steps (its closing line) against the rows of its state CSV and
  the setpoints in its tlog (nothing lost).
"""

from __future__ import annotations

import argparse
import contextlib
import csv
import json
import math
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
CONFIG = ROOT / "configs" / "ardusub-bundled.toml"


@dataclass(frozen=True)
class Vehicle:
    """What the harness needs to know of a firmware: its config (the paper's scenario
    with the bundled plant), the operator's modes, the RC inputs of its sticks (index
    into RC_CHANNELS_OVERRIDE's chan1..18) and the channels the bridge commands."""
    config: Path
    takeover_mode: tuple[str, int]
    manual_mode: int
    forward_ch: int
    yaw_ch: int
    bridge_channels: tuple[int, ...]


#: ArduSub (vectored frame: forward 5, yaw 4, lateral 6) and ArduRover (omni boat,
#: configs/rover-omni-bundled.toml: throttle 3, steering 1, lateral 4; bridge/core/autopilot.py)
VEHICLES = {
    "ardusub": Vehicle(CONFIG, ("STABILIZE", 0), 19, forward_ch=5, yaw_ch=4,
                       bridge_channels=(4, 5, 6)),
    "ardurover": Vehicle(ROOT / "configs" / "rover-omni-bundled.toml", ("HOLD", 4), 0,
                         forward_ch=3, yaw_ch=1, bridge_channels=(1, 3, 4)),
}
#: the firmware's parameters each run reads back (the fault injectors' and its failsafes')
READ_BACK = ("SIM_GPS1_ENABLE", "SIM_GPS1_GLTCH_X", "SIM_GPS1_NOISE", "FS_GCS_ENABLE",
             "FS_GCS_TIMEOUT", "RC_OVERRIDE_TIME", "FS_EKF_ACTION", "FS_EKF_THRESH",
             "FS_PILOT_INPUT", "FS_PILOT_TIMEOUT")
#: the bridge's telemetry timeout in these runs (wall clock) [s]
TELEMETRY_TIMEOUT_S = 1.0
#: a restarting fault's run is this much longer (the new boot's EKF and the arming) [s]
RESTART_WAIT_S = 60.0
#: a ``realtime`` fault: real time from this long before the injection to this long after
#: its end (vehicle time) [s]
REALTIME_LEAD_S, REALTIME_TAIL_S = 3.0, 5.0


# ---- the run's parts -------------------------------------------------------------------

class Ctx:
    """What a fault's inject/restore get: the run's firmware, relay, recorder, log."""

    def __init__(self, fw, relay, recorder, log, vehicle: Vehicle | None = None):
        self.fw, self.relay, self.rec, self.log = fw, relay, recorder, log
        self.vehicle = vehicle or VEHICLES["ardusub"]
        self.notes: dict = {}
        self.operator: Operator | None = None

    def set_param(self, name: str, value: float, timeout_s: float = 10.0) -> float:
        """PARAM_SET on SERIAL1 until the firmware echoes it; returns the wall time."""
        return self.rec.set_param(name, value, timeout_s)


@dataclass(frozen=True)
class Fault:
    name: str
    what: str
    duration_s: float
    inject: Callable[[Ctx], None]
    restore: Callable[[Ctx], None]
    #: the bridge's STATUSTEXT that answers this fault (a regular expression)
    says: str = ""
    #: what makes it detectable on the firmware's side (the recorder's event name)
    sign: str = "injected"
    #: the target of recovery_s [s] (None: not checked)
    recovery_target_s: float | None = 60.0
    max_off_path_target_m: float | None = None
    #: the firmware disarms itself on this fault (its GCS failsafe, a reboot): the harness,
    #: as the operator, arms it again once the fault has ended (the bridge never does
    #: without --arm)
    rearm: bool = False
    #: the firmware restarts: the plant keeps the vessel (--keep-on-restart)
    restart: bool = False
    #: called on every pass of the loop while the fault lasts (None: nothing)
    during: Callable[[Ctx], None] | None = None
    #: run at real time (SIM_SPEEDUP 1) from ``REALTIME_LEAD_S`` before the injection to
    #: ``REALTIME_TAIL_S`` after the fault ends: the fault lasts as long on the bridge's
    #: wall clock (its telemetry timeout) as on the firmware's (its GCS failsafe)
    realtime: bool = False
    #: the fault is detectable this long after its sign (a link cut: once the telemetry
    #: is older than the bridge's timeout) [s]
    detectable_after_s: float = 0.0


def _gnss(on: bool):
    return lambda c: c.set_param("SIM_GPS1_ENABLE", 1.0 if on else 0.0)


def _glitch(metres: float):
    def inject(c: Ctx):
        c.set_param("SIM_GPS1_GLTCH_X", metres / 111_319.49)  # degrees of latitude
    return inject


def _noise(metres: float):
    return lambda c: c.set_param("SIM_GPS1_NOISE", metres)


def _serial1_opened(c: Ctx) -> int:
    try:
        return c.fw.log_path.read_text(errors="replace").count("SERIAL1 on TCP")
    except OSError:
        return 0


def _reconnect_after(c: Ctx, before: int, timeout_s: float = 60.0) -> None:
    """Wait for the (re)started firmware to open SERIAL1 again; the recorder reconnects."""
    deadline = time.monotonic() + timeout_s
    while _serial1_opened(c) <= before:
        if time.monotonic() > deadline:
            raise RuntimeError("the firmware did not come back: " + c.fw.log_tail())
        time.sleep(0.05)
    c.rec.reconnect(c.fw.url(1))


def _reboot(c: Ctx):
    """MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, armed (param 6: ArduPilot's force value; without
    it an armed vehicle refuses), from SERIAL1."""
    from sim.wire.mav import mavlink
    before = _serial1_opened(c)
    c.rec.tr.conn.mav.command_long_send(1, 1, mavlink.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, 0,
                                        1, 0, 0, 0, 0, 20190226, 0)
    _reconnect_after(c, before)


def _sigkill_restart(c: Ctx):
    """SIGKILL of the firmware's process group, then the same binary started again on the
    same instance (a crash and a watchdog restart)."""
    import signal
    fw = c.fw
    with contextlib.suppress(ProcessLookupError):
        os.killpg(fw.proc.pid, signal.SIGKILL)
    fw.proc.wait()
    c.rec.mark("killed")
    fw.proc = None
    fw.start()
    _reconnect_after(c, 0)


def _nothing(c: Ctx):
    pass




class Operator:
    """A second ground station on SERIAL2, as the GCS id (255: ArduSub takes RC overrides
    only from it): changes the mode, moves the sticks (RC overrides), hands back."""

    def __init__(self, url: str, vehicle: Vehicle | None = None):
        from sim.wire.mav import mavutil
        self.vehicle = vehicle or VEHICLES["ardusub"]
        self.conn = mavutil.mavlink_connection(url, source_system=255, source_component=0,
                                               autoreconnect=False)
        self._next = -math.inf

    def mode(self, custom_mode: int) -> None:
        from sim.wire.mav import mavlink
        self.conn.mav.set_mode_send(1, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, custom_mode)

    def sticks(self, forward_us: int, yaw_us: int) -> None:
        """RC overrides on ArduSub's forward (5) and yaw (4) inputs, at most 10 Hz wall;
        0 releases them."""
        now = time.monotonic()
        if now < self._next:
            return
        self._next = now + 0.1
        ch = [65535] * 18   # UINT16_MAX: leave the channel alone
        ch[self.vehicle.yaw_ch - 1], ch[self.vehicle.forward_ch - 1] = yaw_us, forward_us
        self.conn.mav.rc_channels_override_send(1, 1, *ch)
        with contextlib.suppress(Exception):
            while self.conn.recv_match(blocking=False) is not None:
                pass

    def close(self) -> None:
        with contextlib.suppress(OSError):
            self.conn.close()


def _takeover(c: Ctx):
    c.operator = Operator(c.fw.url(2), c.vehicle)
    c.operator.mode(c.vehicle.takeover_mode[1])
    c.rec.mark("operator takes over")


def _sticks(c: Ctx):
    c.operator.sticks(1510, 1500)   # a nudge: 15 N forward (this hull has little drag)


def _hand_back(c: Ctx):
    for _ in range(3):
        c.operator._next = -math.inf
        c.operator.sticks(0, 0)   # released
    c.operator.mode(c.vehicle.manual_mode)
    c.rec.mark("operator hands back")


def _cut(c: Ctx):
    c.relay.cut.set()
    c.rec.mark("cut")


def _uncut(c: Ctx):
    c.relay.cut.clear()


FAULTS: dict[str, Fault] = {f.name: f for f in (
    Fault("undisturbed", "no fault: the reference (its RMS from 60 s before --at to the "
          "end is the undisturbed RMS of the others' recovery_undisturbed_s)", 0.0,
          _nothing, _nothing, recovery_target_s=None),
    Fault("gnss_loss_20s", "GNSS lost for 20 s (SIM_GPS1_ENABLE 0, then 1)", 20.0,
          _gnss(False), _gnss(True), says="GNSS", sign="gps_lost"),
    Fault("glitch_5m", "GNSS position glitch of 5 m north for 10 s (SIM_GPS1_GLTCH_X)",
          10.0, _glitch(5.0), _glitch(0.0), says="position|GNSS", sign="gps_jump"),
    Fault("glitch_20m", "GNSS position glitch of 20 m north for 10 s", 10.0,
          _glitch(20.0), _glitch(0.0), says="position|GNSS", sign="gps_jump",
          max_off_path_target_m=0.5),
    Fault("glitch_100m", "GNSS position glitch of 100 m north for 10 s", 10.0,
          _glitch(100.0), _glitch(0.0), says="position|GNSS", sign="gps_jump"),
    Fault("link_cut_2s", "the link cut for 2 s (relay forwards nothing)", 2.0, _cut, _uncut,
          says="telemetry stale", sign="cut", recovery_target_s=60.0,
          rearm=True, realtime=True, detectable_after_s=TELEMETRY_TIMEOUT_S),
    Fault("link_cut_10s", "the link cut for 10 s", 10.0, _cut, _uncut,
          says="telemetry stale", sign="cut", recovery_target_s=60.0,
          rearm=True, realtime=True, detectable_after_s=TELEMETRY_TIMEOUT_S),
    Fault("link_cut_60s", "the link cut for 60 s", 60.0, _cut, _uncut,
          says="telemetry stale", sign="cut", recovery_target_s=None,
          rearm=True, realtime=True, detectable_after_s=TELEMETRY_TIMEOUT_S),
    Fault("reboot", "the firmware rebooted while armed (MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN)",
          1.0, _reboot, _nothing, says="rebooted", sign="rebooted", rearm=True, restart=True),
    Fault("sigkill_restart", "the firmware SIGKILLed and started again", 1.0,
          _sigkill_restart, _nothing, says="rebooted", sign="rebooted", rearm=True, restart=True),
    Fault("operator_takeover", "the operator takes over from a second GCS (SERIAL2): "
          "STABILIZE and a forward stick for 20 s, then sticks released and MANUAL again",
          20.0, _takeover, _hand_back, says="mode changed", sign="operator takes over",
          during=_sticks),
    Fault("gnss_loss_60s", "GNSS lost for 60 s: the EKF loses its position while armed "
          "(its own failsafe)", 60.0, _gnss(False), _gnss(True), says="GNSS|position",
          sign="gps_lost"),
    Fault("gnss_noise_1m_60s", "GNSS noise 1 m for 60 s (SIM_GPS1_NOISE)", 60.0,
          _noise(1.0), _noise(0.0), says="", sign="injected"),
)}


class Recorder:
    """The truth recorder on SERIAL1 (bridge.sitl.firmware.TruthRecorder) that also sets
    parameters, keeps (wall, vehicle) clock pairs and notes the firmware's GNSS state."""

    def __init__(self, url, home, current, rate_hz):
        from bridge.sitl.firmware import TruthRecorder
        self.tr = TruthRecorder(url, home, current, rate_hz)
        self.clock: list[tuple[float, int]] = []       # (time.time(), time_boot_ms)
        self.events: list[tuple[str, int, float]] = []  # (name, vehicle ms, wall)
        self.texts: list[tuple[int, str]] = []
        self.params: dict[str, float] = {}
        self.fix: int | None = None
        self.ekf_flags: int | None = None
        self._last_fix_pos = None
        self.armed = False
        self._rearm_sent = -math.inf
        self._raw_ms: int | None = None
        self.offset_ms = 0
        self.boots = 0
        self._extra_requested = -math.inf

    @property
    def t_ms(self) -> int:
        return self.tr.t_ms

    def mark(self, name: str) -> None:
        self.events.append((name, self.tr.t_ms, time.time()))

    def pump(self) -> None:
        from sim.wire.mav import mavlink
        tr = self.tr
        now = time.monotonic()
        tr.request(now)
        if now - self._extra_requested > 2.0:
            self._extra_requested = now
            for mid, hz in ((mavlink.MAVLINK_MSG_ID_GPS_RAW_INT, 5.0),
                            (mavlink.MAVLINK_MSG_ID_EKF_STATUS_REPORT, 2.0)):
                tr.conn.mav.command_long_send(1, 1, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                                              float(mid), 1e6 / hz, 0, 0, 0, 0, 0)
        msg = tr.conn.recv_match(blocking=True, timeout=0.05)
        while msg is not None:
            self._one(msg)
            msg = tr.conn.recv_match(blocking=False)

    def _one(self, msg) -> None:
        from sim.wire.mav import mavlink
        tr = self.tr
        if msg.get_srcSystem() != 1:
            return
        typ = msg.get_type()
        if typ == "SIM_STATE":
            tr._sim = msg
        elif typ == "ATTITUDE":
            raw = msg.time_boot_ms
            if self._raw_ms is not None and raw + 1000 < self._raw_ms:  # a new boot
                self.offset_ms += self._raw_ms
                self.boots += 1
                tr.position_seen = False   # its EKF starts again
                tr.t_ms = self.offset_ms + raw
                self.mark("rebooted")
            self._raw_ms = raw
            tr.t_ms = self.offset_ms + raw   # continuous over reboots (the run's clock)
            self.clock.append((time.time(), tr.t_ms))
            if tr._sim is not None:
                tr.rows.append(tr._truth(tr.t_ms, tr._sim))
        elif typ == "LOCAL_POSITION_NED":
            if not tr.position_seen:
                tr.conn.mav.command_long_send(
                    1, 1, mavlink.MAV_CMD_REQUEST_MESSAGE, 0,
                    float(mavlink.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN), 0, 0, 0, 0, 0, 0)
            tr.position_seen = True
        elif typ == "HEARTBEAT" and msg.autopilot == mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA:
            armed = bool(msg.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
            if armed != self.armed and tr.armed_since_ms is not None:
                self.mark("armed" if armed else "disarmed")
            self.armed = armed
            if armed and tr.armed_since_ms is None and tr.position_seen:
                tr.armed_since_ms = tr.t_ms
        elif typ == "GPS_RAW_INT":
            fix = msg.fix_type
            if fix >= 3 and self._last_fix_pos is not None:
                dn = (msg.lat - self._last_fix_pos[0]) * 1e-7 * 111_319.49
                de = (msg.lon - self._last_fix_pos[1]) * 1e-7 * 111_319.49 * math.cos(
                    math.radians(msg.lat * 1e-7))
                if math.hypot(dn, de) > 4.0:
                    self.mark(f"gps_jump {dn:+.1f} {de:+.1f} m")
            self._last_fix_pos = (msg.lat, msg.lon) if fix >= 3 else None
            if self.fix is not None and (fix >= 3) != (self.fix >= 3):
                self.mark("gps_lost" if fix < 3 else "gps_back")
            self.fix = fix
        elif typ == "EKF_STATUS_REPORT":
            if msg.flags != self.ekf_flags:
                self.mark(f"ekf_flags 0x{msg.flags:x}")
                self.ekf_flags = msg.flags
        elif typ == "PARAM_VALUE":
            name = msg.param_id if isinstance(msg.param_id, str) else msg.param_id.decode()
            self.params[name] = msg.param_value
        elif typ == "STATUSTEXT":
            text = msg.text if isinstance(msg.text, str) else msg.text.decode("ascii",
                                                                              "replace")
            self.texts.append((tr.t_ms, text))

    def reconnect(self, url: str) -> None:
        """A new connection to SERIAL1 (the firmware restarted); the records stay."""
        from sim.wire.mav import mavutil
        with contextlib.suppress(OSError):
            self.tr.conn.close()
        self.tr.conn = mavutil.mavlink_connection(url, source_system=254, source_component=190,
                                                  autoreconnect=False)
        self.tr._requested = self._extra_requested = -math.inf
        self.tr._sim = None
        self.mark("recorder reconnected")

    def rearm(self) -> None:
        """The operator arms the vehicle again (once a second until it is)."""
        from sim.wire.mav import mavlink
        now = time.monotonic()
        if self.armed or not self.tr.position_seen or now - self._rearm_sent < 1.0:
            return
        self._rearm_sent = now
        self.mark("operator arms")
        self.tr.conn.mav.command_long_send(1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0,
                                           1, 0, 0, 0, 0, 0, 0)

    def read_params(self, names, timeout_s: float = 5.0) -> dict:
        """PARAM_REQUEST_READ of each name; the values the firmware answered."""
        for n in names:
            self.params.pop(n, None)
            self.tr.conn.mav.param_request_read_send(1, 1, n.encode(), -1)
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline and not all(n in self.params for n in names):
            self.pump()
        return {n: self.params.get(n) for n in names}

    def set_param(self, name: str, value: float, timeout_s: float = 10.0) -> float:
        from sim.wire.mav import mavlink
        self.params.pop(name, None)
        deadline = time.monotonic() + timeout_s
        next_send = -math.inf
        while time.monotonic() < deadline:
            if time.monotonic() >= next_send:
                next_send = time.monotonic() + 1.0
                self.tr.conn.mav.param_set_send(1, 1, name.encode(), float(value),
                                                mavlink.MAV_PARAM_TYPE_REAL32)
            self.pump()
            got = self.params.get(name)
            if got is not None and math.isclose(got, value, rel_tol=1e-5, abs_tol=1e-9):
                self.mark(f"set {name}={value:g}")
                return time.time()
        raise RuntimeError(f"the firmware did not confirm {name} = {value:g} "
                           f"(no PARAM_VALUE within {timeout_s:g} s: unknown name?)")

    def close(self) -> None:
        self.tr.close()


@dataclass
class RunFiles:
    work: Path
    tlog: Path
    states: Path
    truth: Path
    bridge_log: Path


@dataclass
class FaultRun:
    fault: Fault
    at_s: float
    files: RunFiles
    t0_ms: int = 0
    inject_ms: int = 0
    end_ms: int = 0
    events: list = field(default_factory=list)
    texts: list = field(default_factory=list)
    clock: list = field(default_factory=list)
    wall_s: float = 0.0
    relay: dict = field(default_factory=dict)
    params: dict = field(default_factory=dict)
    autopilot: str = "ardusub"


def fly(fault: Fault, *, at_s: float, after_s: float, speedup: float, work: Path,
        extra_bridge_args=(), log=print, timeout_s: float | None = None,
        autopilot: str = "ardusub") -> FaultRun:
    """One run with ``fault`` injected at ``at_s`` of run time; returns its record."""
    from bridge.sitl.children import child_env, kill_child, stop_child
    from bridge.sitl.firmware import (
        RELEASE_S,
        FirmwareRun,
        default_dir,
        firmware_for,
        start_json_plant,
    )
    from bridge.sitl.relay import Relay
    from sim.config import load

    vehicle = VEHICLES[autopilot]
    cfg = load(vehicle.config)
    sc = cfg.scenario
    # a restarted firmware's EKF needs about 45 s (vehicle time) for a position and the
    # operator's arming waits for it: after_s is counted from then
    duration = at_s + fault.duration_s + after_s + (RESTART_WAIT_S if fault.restart else 0.0)
    run = FirmwareRun(config=cfg, config_path=str(vehicle.config), autopilot=autopilot,
                      physics="bundled", duration_s=duration, speedup=speedup,
                      extra_plant_args=("--keep-on-restart",) if fault.restart else (),
                      extra_bridge_args=("--set", f"bridge.telemetry_timeout_s="
                                         f"{TELEMETRY_TIMEOUT_S:g}", *extra_bridge_args))
    fw = firmware_for(cfg, autopilot=autopilot, ardupilot_dir=default_dir(),
                      work_dir=work / "firmware", speedup=speedup, physics="bundled")
    files = RunFiles(work, work / "run.tlog", work / "states.csv", work / "truth-plant.csv",
                     work / "bridge.stderr")
    out = FaultRun(fault, at_s, files, autopilot=autopilot)
    timeout_s = timeout_s or run.default_timeout_s()
    plant = bridge = relay = rec = ctx = None
    berr = open(files.bridge_log, "w+")  # noqa: SIM115
    t_wall = time.monotonic()
    try:
        plant = start_json_plant(fw, run, work)
        fw.start()
        relay = Relay(fw.port(0)).start()
        cmd = run.bridge_command(fw, str(files.tlog), files.states)
        cmd[cmd.index(fw.url(0))] = relay.url
        bridge = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=berr,
                                  env=child_env(), stdin=subprocess.DEVNULL)
        if not fw.wait_for("SERIAL1 on TCP", 30.0):
            raise RuntimeError("the firmware did not open SERIAL1: " + fw.log_tail())
        rec = Recorder(fw.url(1), fw.home, sc.current_ned,
                       max(sc.control_rate_hz, 1.0 / sc.sample_period_s))
        ctx = Ctx(fw, relay, rec, log, vehicle)
        deadline = time.monotonic() + timeout_s
        phase = "before"
        realtime = "off"   # a realtime fault: "off" → "on" → "done"
        while True:
            rec.pump()
            rec.tr.arm_when_positioned(time.monotonic(), RELEASE_S)
            t0 = rec.tr.armed_since_ms
            if t0 is not None:
                t = (rec.t_ms - t0) / 1000.0
                if fault.realtime and realtime == "off" and t >= at_s - REALTIME_LEAD_S:
                    ctx.set_param("SIM_SPEEDUP", 1.0)
                    realtime = "on"
                    log(f"  t={t:.0f} s: real time (SIM_SPEEDUP 1)")
                elif realtime == "on" and phase == "after" and \
                        rec.t_ms >= out.end_ms + REALTIME_TAIL_S * 1e3:
                    ctx.set_param("SIM_SPEEDUP", speedup)
                    realtime = "done"
                    log(f"  t={t:.0f} s: SIM_SPEEDUP {speedup:g} again")
                if phase == "before" and t >= at_s:
                    out.params = rec.read_params(READ_BACK)
                    out.inject_ms = rec.t_ms
                    rec.mark("injected")
                    log(f"  t={t:.0f} s: {fault.what}")
                    fault.inject(ctx)
                    phase = "during"
                elif phase == "during" and fault.during is not None and \
                        rec.t_ms < out.inject_ms + fault.duration_s * 1e3:
                    fault.during(ctx)
                if phase == "during" and rec.t_ms >= out.inject_ms + fault.duration_s * 1e3:
                    out.end_ms = rec.t_ms
                    fault.restore(ctx)
                    rec.mark("restored")
                    log(f"  t={t:.0f} s: restored")
                    phase = "after"
                elif phase == "after" and t >= duration:
                    break
                if phase == "after" and fault.rearm:
                    rec.rearm()
            if bridge.poll() is not None:
                raise RuntimeError(f"the bridge exited early ({bridge.returncode})")
            if not fw.alive:
                raise RuntimeError("the firmware exited: " + fw.log_tail())
            if plant.poll() is not None:
                raise RuntimeError("the JSON plant exited")
            if time.monotonic() > deadline:
                raise RuntimeError(f"the run did not finish within {timeout_s:.0f} s "
                                   f"(vehicle time {rec.t_ms / 1000:.1f} s)")
        stop_child(bridge, wait_s=15.0)
        out.t0_ms = rec.tr.armed_since_ms
    finally:
        if ctx is not None and ctx.operator is not None:
            ctx.operator.close()
        if rec is not None:
            out.events, out.texts, out.clock = rec.events, rec.texts, rec.clock
            rec.close()
        if relay is not None:
            out.relay = dict(relay.counts)
            relay.close()
        kill_child(bridge)
        fw.stop()
        stop_child(plant, wait_s=10.0)
        berr.close()
    out.wall_s = time.monotonic() - t_wall
    return out


# ---- the figures -----------------------------------------------------------------------

def _path_tree(config: Path = CONFIG):
    import numpy as np
    from scipy.spatial import cKDTree

    from controller.paths import period
    from sim.config import load
    path = load(config).scenario.controller.path
    lap = period(path)
    g = np.linspace(0.0, lap, 40001)
    pts = np.array([(p.x, p.y) for p in (path.evaluate(v) for v in g)])
    return cKDTree(pts)


def off_path(truth_csv: Path, config: Path = CONFIG):
    """(run time [s], firmware time [s], true distance to the path [m]) of the plant's
    truth rows."""
    import numpy as np
    with open(truth_csv, newline="") as fh:
        rows = [(float(r["t"]), float(r["t_fw"]), float(r["x"]), float(r["y"]))
                for r in csv.DictReader(fh)]
    a = np.array(rows)
    d, _ = _path_tree(config).query(a[:, 2:4])
    return a[:, 0], a[:, 1], d


def _tlog(path: Path):
    """(wall, srcSystem, type, msg) of every packet in a tlog."""
    from sim.wire.mav import mavutil
    log = mavutil.mavlink_connection(str(path))
    out = []
    while (m := log.recv_match()) is not None:
        out.append((m._timestamp, m.get_srcSystem(), m.get_type(), m))
    return out


def _wall_to_vehicle(clock):
    import numpy as np
    w = np.array([c[0] for c in clock])
    v = np.array([c[1] for c in clock], dtype=float)
    return lambda wall: float(np.interp(wall, w, v))


def _recovery(ta, da, end_s: float, threshold: float) -> float | None:
    """From ``end_s`` until the distance ``da`` (at ``ta``) is within ``threshold`` and stays
    there to the end, at least 10 s; None if it never does."""
    import numpy as np
    if not len(ta):
        return None
    bad = np.nonzero(da > threshold)[0]
    if len(bad) == 0:
        return 0.0
    if bad[-1] + 1 < len(ta) and ta[-1] - ta[bad[-1] + 1] >= 10.0:
        return float(ta[bad[-1] + 1] - end_s)
    return None


def _round(x: float | None, nd: int = 1) -> float | None:
    return None if x is None else round(x, nd)


def first_return(ta, da, end_s: float, threshold: float, hold_s: float = 10.0) -> float | None:
    """From ``end_s`` until the distance ``da`` (at ``ta``) is first within ``threshold``
    and stays there at least ``hold_s`` (not necessarily to the end: a later excursion,
    e.g. the adaptation's own wander, does not undo it); None if it never is."""
    import numpy as np
    ok = da <= threshold
    for i in np.nonzero(ok & ~np.r_[False, ok[:-1]])[0]:   # each entry into the band
        out = np.nonzero(~ok[i:])[0]
        t_out = ta[i + out[0]] if len(out) else ta[-1]
        if t_out - ta[i] >= hold_s or (not len(out) and ta[-1] - ta[i] >= hold_s):
            return float(ta[i] - end_s)
    return None


def figures(run: FaultRun, reference_m: float | None = None) -> dict:
    """The run's figures; ``reference_m``: the undisturbed run's RMS over the same window
    (from 60 s before the injection to the end), for ``recovery_undisturbed_s``."""
    import numpy as np
    f = run.fault
    files = run.files
    vehicle = VEHICLES[run.autopilot]
    t, t_fw, d = off_path(files.truth, vehicle.config)
    end_ms = run.end_ms
    if f.rearm:  # the fault ends when the operator has armed the vehicle again
        rearmed = [e[1] for e in run.events if e[0] == "armed" and e[1] >= run.inject_ms]
        end_ms = max(end_ms, rearmed[0]) if rearmed else end_ms
    # the firmware's clock of the first row against the plant's: the recorder's clock runs
    # on over a restart (it adds the old boot's time), as the plant's does
    inject_s = run.inject_ms / 1000.0 - (t_fw[0] - t[0])
    end_s = end_ms / 1000.0 - (t_fw[0] - t[0])
    pre = d[(t >= inject_s - 60.0) & (t < inject_s)]
    rms = float(np.sqrt(np.mean(pre ** 2))) if len(pre) else math.nan
    after = t >= end_s
    recovery = _recovery(t[after], d[after], end_s, 2 * rms)
    recovery_ref = (None if reference_m is None else
                    _recovery(t[after], d[after], end_s, 2 * reference_m))
    whole = d[t >= inject_s - 60.0]
    window = (t >= inject_s) & (t <= end_s + 10.0)
    max_off = float(d[window].max()) if window.any() else math.nan
    # the bridge's tlog: setpoints, its STATUSTEXTs, what it received
    packets = _tlog(files.tlog)
    last_rx = None
    max_age = 0.0
    setpoints = 0
    ours = []
    holding = False    # between the bridge's "thrust zeroed" and its "resumed"
    steered_while_holding = 0
    for wall, src, typ, m in packets:
        if src == 1:
            last_rx = wall
        elif typ == "RC_CHANNELS_OVERRIDE":
            setpoints += 1
            neutral = all(getattr(m, f"chan{k}_raw") in (0, 1500, 65535)
                          for k in vehicle.bridge_channels)
            if not neutral and last_rx is not None:
                max_age = max(max_age, wall - last_rx)
            steered_while_holding += holding and not neutral
        elif typ == "STATUSTEXT":
            text = m.text if isinstance(m.text, str) else m.text.decode("ascii", "replace")
            ours.append((wall, text))
            if "zeroed" in text or "commands stopped" in text:
                holding = True
            elif "resumed" in text or "handed back" in text:
                holding = False
    to_vehicle = _wall_to_vehicle(run.clock)
    sign = next((e for e in run.events if e[0].startswith(f.sign) and e[1] >= run.inject_ms),
                None)
    sign_ms = sign[1] if sign else run.inject_ms
    sign_wall = sign[2] if sign else None
    # the bridge's answer: its first matching STATUSTEXT after the injection (its own
    # stream may show the fault before the recorder's does: then the latency is negative,
    # i.e. the bridge said it before the recorder on SERIAL1 could see it)
    inject_wall = next((e[2] for e in run.events if e[0] == "injected"), None)
    said = [(w, x) for w, x in ours if (inject_wall is None or w >= inject_wall - 0.01)
            and (not f.says or re.search(f.says, x))]
    said = [s for s in said if to_vehicle(s[0]) <= run.end_ms + 30_000]
    latency_v = latency_w = None
    if said and sign_wall is not None:
        latency_w = said[0][0] - sign_wall - f.detectable_after_s
        latency_v = (to_vehicle(said[0][0]) - sign_ms) / 1000.0 - f.detectable_after_s
    blog = files.bridge_log.read_text(errors="replace")
    m = re.search(r"; (\d+) steps, (\d+) setpoints", blog)
    steps = int(m.group(1)) if m else None
    with open(files.states, newline="") as fh:
        state_rows = sum(1 for _ in csv.DictReader(fh))
    return {
        "fault": f.name, "what": f.what, "at_s": run.at_s, "duration_s": f.duration_s,
        "fault_end_s": round(end_s, 1),
        "wall_s": round(run.wall_s, 1),
        "rms_before_m": round(rms, 4),
        "max_off_path_m": round(max_off, 3),
        "recovery_s": None if recovery is None else round(recovery, 1),
        "return_s": _round(first_return(t[after], d[after], end_s, 2 * rms)),
        "return_undisturbed_s": (None if reference_m is None else _round(
            first_return(t[after], d[after], end_s, 2 * reference_m))),
        "recovery_target_s": f.recovery_target_s,
        "rms_window_m": round(float(np.sqrt(np.mean(whole ** 2))), 4) if len(whole) else None,
        "reference_rms_m": reference_m,
        "recovery_undisturbed_s": None if recovery_ref is None else round(recovery_ref, 1),
        "max_setpoint_data_age_s": round(max_age, 3),
        "telemetry_timeout_s": TELEMETRY_TIMEOUT_S,
        "statustext": said[0][1] if said else None,
        "statustext_latency_vehicle_s": None if latency_v is None else round(latency_v, 2),
        "statustext_latency_wall_s": None if latency_w is None else round(latency_w, 2),
        "bridge_statustexts": [x for _, x in ours][:20],
        "steered_while_zeroed": steered_while_holding,
        "steps": steps, "state_rows": state_rows, "tlog_setpoints": setpoints,
        "rows_complete": steps is not None and state_rows == steps,
        "firmware_said": sorted({x for ms, x in run.texts if ms >= run.inject_ms})[:20],
        "events": [(e[0], round((e[1] - run.t0_ms) / 1000, 2)) for e in run.events],
        "relay": run.relay,
        "firmware_params": run.params,
    }


def tuned_overrides(path: Path = ROOT / "configs" / "tuned" / "adaptive.toml") -> list[str]:
    """The ``--set`` overrides a tuned design file lists (its ``# --set '…'`` lines)."""
    found = re.findall(r"^# --set '([^']+)'$", path.read_text(), flags=re.M)
    if not found:
        raise SystemExit(f"{path}: no '# --set' overrides listed")
    return found


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--fault", nargs="+", choices=list(FAULTS), metavar="NAME",
                    help="the faults to run (default: all); --list names them")
    ap.add_argument("--list", action="store_true", help="name the faults and exit")
    ap.add_argument("--at", type=float, default=300.0, help="inject at this run time [s]")
    ap.add_argument("--after", type=float, default=90.0,
                    help="run this long after the fault ends [s]")
    ap.add_argument("--speedup", type=float, default=20.0)
    ap.add_argument("--autopilot", choices=list(VEHICLES), default="ardusub",
                    help="the firmware (ardurover: configs/rover-omni-bundled.toml)")
    ap.add_argument("--json", metavar="OUT", default=None,
                    help="write the figures here (e.g. benchmarks/firmware-faults.json)")
    ap.add_argument("--keep", metavar="DIR", help="keep each run's files under DIR")
    ap.add_argument("--tuned", action="store_true",
                    help="the bridge flies the tuned adaptive design (configs/tuned/adaptive.toml)")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="an override of the scenario for the bridge (repeatable)")
    args = ap.parse_args(argv)
    overrides = (tuned_overrides() if args.tuned else []) + list(args.set)
    bridge_args = tuple(a for kv in overrides for a in ("--set", kv))
    if args.list:
        for f in FAULTS.values():
            print(f"{f.name:20s} {f.what}")
        return 0
    from bridge.sitl.firmware import default_dir
    b = default_dir() / "bin" / args.autopilot
    if not (b.is_file() and os.access(b, os.X_OK)):
        print(f"no {args.autopilot} SITL firmware at {b}: nothing to measure", file=sys.stderr)
        return 2
    results = []
    names = args.fault or list(FAULTS)
    if "undisturbed" in names:   # first: the others' reference
        names = ["undisturbed"] + [n for n in names if n != "undisturbed"]
    reference = None
    for name in names:
        fault = FAULTS[name]
        work = Path(args.keep) / name if args.keep else Path(
            tempfile.mkdtemp(prefix=f"vg-fault-{name}-"))
        work.mkdir(parents=True, exist_ok=True)
        print(f"{name}: {fault.what}; inject at {args.at:g} s, speedup {args.speedup:g}",
              flush=True)
        try:
            run = fly(fault, at_s=args.at, after_s=args.after, speedup=args.speedup,
                      work=work, log=lambda line: print(line, flush=True),
                      autopilot=args.autopilot, extra_bridge_args=bridge_args)
            r = figures(run, reference)
            if name == "undisturbed":
                reference = r["rms_window_m"]
        except RuntimeError as exc:
            print(f"  failed: {exc} (files in {work})", flush=True)
            results.append({"fault": name, "error": str(exc)})
            continue
        r["load_avg"] = [round(x, 2) for x in os.getloadavg()]
        r["bridge_overrides"] = overrides
        results.append(r)
        print(f"  RMS before {r['rms_before_m']:.3f} m; max off path {r['max_off_path_m']:.3f}"
              f" m; recovery {r['recovery_s']} s (undisturbed reference: "
              f"{r['recovery_undisturbed_s']} s); oldest data under a setpoint "
              f"{r['max_setpoint_data_age_s']:.2f} s; STATUSTEXT {r['statustext']!r} after "
              f"{r['statustext_latency_vehicle_s']} s (vehicle) / "
              f"{r['statustext_latency_wall_s']} s (wall); rows {r['state_rows']}/"
              f"{r['steps']} steps", flush=True)
        if not args.keep:
            shutil.rmtree(work, ignore_errors=True)
    print()
    print(f"{'fault':20s} {'RMS before':>10s} {'max off':>8s} {'recovery':>9s} "
          f"{'vs undist':>9s} {'data age':>9s} {'text after':>10s} {'rows':>12s}")
    for r in results:
        if "error" in r:
            print(f"{r['fault']:20s} failed: {r['error']}")
            continue
        print(f"{r['fault']:20s} {r['rms_before_m']:10.3f} {r['max_off_path_m']:8.3f} "
              f"{str(r['recovery_s']):>9s} {str(r['recovery_undisturbed_s']):>9s} "
              f"{r['max_setpoint_data_age_s']:9.2f} "
              f"{str(r['statustext_latency_vehicle_s']):>10s} "
              f"{r['state_rows']:>5d}/{r['steps']!s:<6s}")
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    with contextlib.suppress(KeyboardInterrupt):
        sys.exit(main())
