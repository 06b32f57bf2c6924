"""Real ArduPilot SITL firmware in the loop: launch it, fly it with the bridge, record the truth.

:class:`Firmware` starts an ArduSub (or ArduRover) SITL binary in its own working
directory (it writes ``eeprom.bin`` and ``logs/`` there) on the ports of a free
instance ``-I N`` (every port + 10·N), with ``-w`` (a wiped eeprom, so the defaults
files apply) and absolute ``--defaults`` paths. The firmware waits for a client on
SERIAL0 (TCP 5760 + 10·N) before its simulation starts, opens SERIAL1 (5762 + 10·N)
after that, and exits when the SERIAL0 client disconnects.

:func:`run_firmware_sitl` is ``vesselguide sitl --autopilot ardusub --physics builtin``:
firmware with its own physics (libraries/SITL/SIM_Submarine.cpp), the bridge on
SERIAL0 with ``--arm --mode MANUAL``, and a truth recorder on SERIAL1 that reads the
simulator's own state (SIM_STATE: position, velocity, attitude, rates), from which
the same rows, summary and tlog as the bundled-plant SITL are built.
"""

from __future__ import annotations

import contextlib
import csv
import math
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

from sim.config import Config, ConfigError
from sim.runner import columns, make_row
from sim.wire.geodesy import ned_from_geodetic

ENV_VAR = "VESSELGUIDE_ARDUPILOT_DIR"
AUTOPILOTS = ("ardusub", "ardurover")
DEFAULT_HOME = (38.7, -9.1)
#: the model and defaults file of each firmware (as in the SITL folder's README)
MODELS = {"ardusub": ("vectored", ("params/sub.parm",))}
#: bundled physics: the run starts at this firmware time (its EKF has a GPS position from
#: about 41 s); the plant drifts with the current until then, and the vehicle is armed then
RELEASE_S = 60.0


class FirmwareError(Exception):
    """The firmware cannot be used as asked (one line; exit status 2)."""


def default_dir() -> Path:
    """``$VESSELGUIDE_ARDUPILOT_DIR``, else ``../shared/ardupilot-sitl`` beside the project."""
    env = os.environ.get(ENV_VAR)
    if env:
        return Path(env)
    beside_checkout = Path(__file__).resolve().parents[3] / "shared" / "ardupilot-sitl"
    if beside_checkout.is_dir():  # a checkout: ../shared beside the project
        return beside_checkout
    return Path("..", "shared", "ardupilot-sitl").resolve()  # an installed package: from cwd


def firmware_binary(ardupilot_dir: str | Path, autopilot: str) -> Path:
    """The SITL binary ``DIR/bin/<autopilot>``; FirmwareError if missing or not executable."""
    path = Path(ardupilot_dir) / "bin" / autopilot
    if not path.is_file():
        raise FirmwareError(f"no {autopilot} SITL binary at {path} (--ardupilot-dir or "
                            f"${ENV_VAR})")
    if not os.access(path, os.X_OK):
        raise FirmwareError(f"{path} is not executable")
    return path.resolve()


def _free(port: int, kind=socket.SOCK_STREAM) -> bool:
    with socket.socket(socket.AF_INET, kind) as s:
        try:
            s.bind(("127.0.0.1", port))
        except OSError:
            return False
    return True


def free_instance(first: int | None = None) -> int:
    """An instance number whose TCP 5760/5762/5763 and UDP 5501/9002/9005 (+10·N) are free.
    Starts from a pid-dependent number so parallel runs rarely probe the same ones."""
    start = (os.getpid() % 50) + 10 if first is None else first
    for k in range(200):
        n = (start + k) % 250 + 1
        if all(_free(p + 10 * n) for p in (5760, 5762, 5763)) and \
                all(_free(p + 10 * n, socket.SOCK_DGRAM) for p in (5501, 9002, 9005)):
            return n
    raise FirmwareError("no free SITL instance (ports 5760 + 10 N) found")


def current_parameters(current_ned: tuple[float, float]) -> dict[str, float]:
    """SITL wind is ArduSub's water current: speed, the direction it comes *from*, and
    SIM_WIND_T 1 (the default profile scales it to about zero at the surface)."""
    n, e = current_ned
    speed = math.hypot(n, e)
    from_deg = (math.degrees(math.atan2(e, n)) + 180.0) % 360.0 if speed > 0 else 0.0
    return {"SIM_WIND_SPD": speed, "SIM_WIND_DIR": from_deg, "SIM_WIND_T": 1.0}


@dataclass(frozen=True)
class AutopilotSection:
    """``[autopilot]`` of a scenario: ``model`` and ``[autopilot.parameters]``
    (firmware parameter name → value, applied through a defaults file after the stock one)."""

    model: str | None = None
    parameters: tuple[tuple[str, float], ...] = ()

    @classmethod
    def read(cls, config: Config) -> AutopilotSection:
        sec = config.section("autopilot")
        model = sec.string("model", None) if "model" in sec.data else None
        params = sec.table("parameters", {})
        out = []
        for name in params.data:
            if not (name.isascii() and name.replace("_", "").isalnum() and name.upper() == name
                    and len(name) <= 16):
                raise params.fail(name, "not an ArduPilot parameter name (A-Z, 0-9, _, at "
                                        "most 16 characters)")
            out.append((name, params.number(name)))
        params.finish()
        sec.finish()
        return cls(model, tuple(out))


class Firmware:
    """One SITL instance; use as a context manager (always stopped on exit)."""

    def __init__(self, binary: str | Path, *, model: str, defaults: list[str | Path],
                 work_dir: str | Path, speedup: float = 1.0,
                 home: tuple[float, float] = DEFAULT_HOME, parameters: dict | None = None,
                 instance: int | None = None):
        self.binary = Path(binary)
        self.model = model
        self.work_dir = Path(work_dir).resolve()
        self.defaults = [Path(d).resolve() for d in defaults]
        self.speedup = speedup
        self.home = home
        self.parameters = dict(parameters or {})
        self.instance = instance
        self.pin_instance = False   # True: a JSON plant listens on this instance's port
        self.proc: subprocess.Popen | None = None
        self.log_path = self.work_dir / "firmware.log"

    def port(self, serial: int = 0) -> int:
        return {0: 5760, 1: 5762, 2: 5763}[serial] + 10 * self.instance

    def url(self, serial: int = 0) -> str:
        return f"tcp:127.0.0.1:{self.port(serial)}"

    def start(self, timeout_s: float = 20.0) -> Firmware:
        self.work_dir.mkdir(parents=True, exist_ok=True)
        defaults = list(self.defaults)
        if self.parameters:
            extra = self.work_dir / "vesselguide.parm"
            extra.write_text("".join(f"{k} {v:.9g}\n" for k, v in self.parameters.items()))
            defaults.append(extra)
        for attempt in range(3):  # a port taken between the probe and the bind: next one
            if self.instance is None or (attempt and not self.pin_instance):
                self.instance = free_instance(None if attempt == 0 else self.instance + 1)
            cmd = [str(self.binary), "--model", self.model, "--home",
                   f"{self.home[0]:.7f},{self.home[1]:.7f},0,0",
                   "--defaults", ",".join(str(d) for d in defaults),
                   f"-I{self.instance}", "-w", "--speedup", f"{self.speedup:g}"]
            with open(self.log_path, "w") as log:
                self.proc = subprocess.Popen(cmd, cwd=self.work_dir, stdout=log,
                                             stderr=subprocess.STDOUT,
                                             stdin=subprocess.DEVNULL, start_new_session=True)
            if self.wait_for("Waiting for connection", timeout_s):
                return self
            self.stop()
        raise FirmwareError(f"{self.binary.name} did not start: "
                            + (self.log_tail() or "no output"))

    def wait_for(self, text: str, timeout_s: float) -> bool:
        """Until ``text`` appears in the firmware's output; False if it exited or timed out."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            with contextlib.suppress(OSError):
                if text in self.log_path.read_text(errors="replace"):
                    return True
            if self.proc is None or self.proc.poll() is not None:
                return False
            time.sleep(0.02)
        return False

    def log_tail(self, n: int = 1) -> str:
        try:
            lines = self.log_path.read_text(errors="replace").strip().splitlines()
        except OSError:
            return ""
        return " | ".join(lines[-n:])

    @property
    def alive(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def stop(self) -> None:
        p = self.proc
        if p is None or p.poll() is not None:
            return
        with contextlib.suppress(ProcessLookupError):
            os.killpg(p.pid, signal.SIGTERM)
        try:
            p.wait(timeout=5.0)
        except subprocess.TimeoutExpired:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(p.pid, signal.SIGKILL)
            p.wait()

    def __enter__(self) -> Firmware:
        return self.start() if self.proc is None else self

    def __exit__(self, *exc) -> None:
        self.stop()


def firmware_for(config: Config, *, autopilot: str, ardupilot_dir: str | Path,
                 work_dir: str | Path, speedup: float, physics: str = "builtin") -> Firmware:
    """The firmware of a scenario: its binary, model, stock defaults, the [autopilot]
    parameters and the [current] as SIM_WIND_* (builtin physics). With bundled physics the
    model is JSON:127.0.0.1 and home the config's [origin] (the plant's frame).
    Raises FirmwareError, ConfigError."""
    if autopilot == "ardurover":
        raise FirmwareError("ArduRover's boats are not fully actuated (the motorboat has "
                            "throttle and steering, no sway): the paper's controller needs "
                            "surge, sway and yaw; use --autopilot ardusub")
    if autopilot not in MODELS:
        raise FirmwareError(f"unknown autopilot {autopilot!r} (one of {', '.join(MODELS)})")
    binary = firmware_binary(ardupilot_dir, autopilot)
    section = AutopilotSection.read(config)
    model, defaults = MODELS[autopilot]
    if physics == "bundled":
        from sim.config import DEFAULT_ORIGIN
        params, model, home = {}, "JSON:127.0.0.1", config.origin or DEFAULT_ORIGIN
    else:
        if (section.model or "").startswith("JSON"):
            raise FirmwareError(f"{config.source}: autopilot.model {section.model!r} is the "
                                "bundled plant's: use --physics bundled")
        params = current_parameters(config.scenario.current_ned)
        model = section.model or model
        home = config.origin or DEFAULT_HOME
    params.update(dict(section.parameters))  # the table wins over the derived values
    return Firmware(binary, model=model,
                    defaults=[Path(ardupilot_dir) / d for d in defaults],
                    work_dir=work_dir, speedup=speedup, home=home, parameters=params)


# ---- the truth, read from the simulator over SERIAL1 ---------------------------------------

class TruthRecorder:
    """A second MAVLink client (system 254, not the GCS id, so it masks no failsafe) that
    asks for SIM_STATE and ATTITUDE and turns them into truth rows on the vehicle clock."""

    def __init__(self, url: str, home: tuple[float, float], current_ned, rate_hz: float):
        from sim.wire.mav import mavutil
        self.conn = mavutil.mavlink_connection(url, source_system=254, source_component=190,
                                               autoreconnect=False)
        self.home = home
        self.current = current_ned
        self.rate_hz = rate_hz
        self.rows: list[tuple] = []   # (t_ms, lat, lon, psi, u_r, v_r, r); see truth()
        self.origin: tuple[float, float] | None = None  # the EKF's, as LOCAL_POSITION_NED's
        self.t_ms = 0
        self.armed_since_ms: int | None = None
        self.position_seen = False
        self._sim = None
        self._requested = -math.inf
        self._arm_sent = -math.inf

    def request(self, now: float) -> None:
        from sim.wire.mav import mavlink
        if now - self._requested < 1.0:
            return
        self._requested = now
        for mid in (mavlink.MAVLINK_MSG_ID_SIM_STATE, mavlink.MAVLINK_MSG_ID_ATTITUDE,
                    mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED):
            self.conn.mav.command_long_send(1, 1, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                                            float(mid), 1e6 / self.rate_hz, 0, 0, 0, 0, 0)

    def arm_when_positioned(self, now: float, after_s: float = 0.0) -> None:
        """Arm (once a second until armed) when the EKF has a position and the vehicle's
        clock has passed ``after_s``: the operator's part in a bundled-physics run
        (commands are taken from any system id)."""
        from sim.wire.mav import mavlink
        if not self.position_seen or self.armed_since_ms is not None or \
                now - self._arm_sent < 1.0 or self.t_ms < after_s * 1000:
            return
        self._arm_sent = now
        self.conn.mav.command_long_send(1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0,
                                        1, 0, 0, 0, 0, 0, 0)

    def pump(self, timeout_s: float = 0.05) -> None:
        from sim.wire.mav import mavlink
        msg = self.conn.recv_match(blocking=True, timeout=timeout_s)
        while msg is not None:
            typ = msg.get_type()
            if msg.get_srcSystem() == 1:
                if typ == "SIM_STATE":
                    self._sim = msg
                elif typ == "ATTITUDE":
                    self.t_ms = msg.time_boot_ms
                    if self._sim is not None:
                        self.rows.append(self._truth(self.t_ms, self._sim))
                elif typ == "LOCAL_POSITION_NED":
                    if not self.position_seen:  # the EKF has set its origin by now
                        self.conn.mav.command_long_send(
                            1, 1, mavlink.MAV_CMD_REQUEST_MESSAGE, 0,
                            float(mavlink.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN), 0, 0, 0, 0, 0, 0)
                    self.position_seen = True
                elif typ == "GPS_GLOBAL_ORIGIN":
                    self.origin = (msg.latitude / 1e7, msg.longitude / 1e7)
                elif typ == "HEARTBEAT" and msg.autopilot == mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA:
                    armed = bool(msg.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
                    if armed and self.armed_since_ms is None and self.position_seen:
                        self.armed_since_ms = self.t_ms
            msg = self.conn.recv_match(blocking=False)

    def _truth(self, t_ms: int, s) -> tuple:
        psi = s.yaw
        dn, de = s.vn - self.current[0], s.ve - self.current[1]
        c, sn = math.cos(psi), math.sin(psi)
        return (t_ms, s.lat_int / 1e7, s.lon_int / 1e7, psi, c * dn + sn * de,
                -sn * dn + c * de, s.zgyro)

    def truth(self) -> list[tuple]:
        """(t_ms, x, y, psi, u_r, v_r, r): positions about the EKF origin, the frame of the
        vehicle's LOCAL_POSITION_NED (the vehicle may drift with the current before its GPS
        fix sets that origin; --home is where it started, not the origin)."""
        o = self.origin or self.home
        return [(t, *ned_from_geodetic(lat, lon, *o), *rest) for t, lat, lon, *rest in self.rows]

    def close(self) -> None:
        with contextlib.suppress(OSError):
            self.conn.close()


@dataclass
class FirmwareSitlResult:
    rows: list[dict]
    columns: tuple[str, ...]
    wall_s: float
    steps: int
    bridge_stderr: str
    instance: int
    t0_ms: int          # vehicle time (time_boot_ms) of the rows' t = 0


def _read_states(path: Path) -> list[dict]:
    with open(path, newline="", encoding="utf-8") as fh:
        return [{k: float(v) for k, v in r.items() if v != ""} for r in csv.DictReader(fh)]


def rows_from_truth(config: Config, truth: list[tuple], states: list[dict], t0_ms: int,
                    sample_period_s: float, duration_s: float) -> list[dict]:
    """Rows every sample period from ``t0_ms`` (t = 0 there): the newest truth and
    controller state at or before each sample time, path errors and V4 from the truth."""
    from controller.interface import named
    from controller.registry import build as build_controller
    from sim.runner import measurement_of

    sc = config.scenario
    ctrl = build_controller(sc.controller_type, sc)  # the controller the bridge ran
    out = []
    i = j = 0
    step_ms = round(sample_period_s * 1000)
    k = 0
    while True:
        t_ms = t0_ms + k * step_ms
        if k * sample_period_s > duration_s + 1e-9:
            break
        while i + 1 < len(truth) and truth[i + 1][0] <= t_ms:
            i += 1
        while j + 1 < len(states) and states[j + 1]["t_ms"] <= t_ms:
            j += 1
        k += 1
        if not truth or not states or truth[i][0] > t_ms or states[j]["t_ms"] > t_ms:
            continue
        if t_ms - truth[i][0] > 1000 or truth[-1][0] < t_ms:
            break  # the truth ended (or has a hole): stop the table there
        st = states[j]
        state = ctrl.unflatten([st[f.name] for f in ctrl.state_fields])
        xc = ctrl.flatten(state)
        xp = truth[i][1:]
        meas = measurement_of(xp)
        ev = ctrl.evaluate(state, meas)
        tau = (st["tau_u"], st["tau_v"], st["tau_r"])
        sat = bool(st.get("sat_u") or st.get("sat_v") or st.get("sat_r"))
        V4 = ctrl.lyapunov(xc, meas, sc.current_ned, sc.phi_u_true)
        out.append(make_row(sc, (t_ms - t0_ms) / 1000.0, xp, named(ctrl, state), tau,
                            ev.diagnostics, sat, V4))
    return out


def run_firmware_sitl(*, config: Config, config_path: str, autopilot: str,
                      ardupilot_dir: str | Path, physics: str = "builtin",
                      duration_s: float | None = None, speedup: float = 10.0,
                      tlog_path: str | None = None, overrides: tuple[str, ...] = (),
                      extra_bridge_args: tuple[str, ...] = (), work_dir: str | None = None,
                      sample_period_s: float | None = None, timeout_s: float | None = None,
                      log=lambda line: print(line, file=sys.stderr, flush=True)
                      ) -> FirmwareSitlResult:
    """Firmware + bridge (--arm --mode MANUAL) + truth recorder; duration counted from the
    first armed heartbeat with a position estimate. Raises FirmwareError (bad setup) or
    RuntimeError (a run that failed)."""
    if physics not in ("builtin", "bundled"):
        raise FirmwareError(f"unknown --physics {physics!r} (builtin or bundled)")
    sc = config.scenario
    T = sc.duration_s if duration_s is None else duration_s
    tmp = Path(work_dir) if work_dir else Path(tempfile.mkdtemp(prefix="vesselguide-fw-"))
    tmp.mkdir(parents=True, exist_ok=True)
    try:
        fw = firmware_for(config, autopilot=autopilot, ardupilot_dir=ardupilot_dir,
                          work_dir=tmp / "firmware", speedup=speedup, physics=physics)
        if physics == "bundled":
            from sim.thrusters import from_config
            from_config(config)  # a bad [thrusters] is a usage error, before anything runs
    except (FirmwareError, ConfigError):
        if not work_dir:
            shutil.rmtree(tmp, ignore_errors=True)
        raise
    state_csv = tmp / "states.csv"
    tlog = tlog_path or str(tmp / "run.tlog")
    Path(tlog).unlink(missing_ok=True)
    env = dict(os.environ)
    root = str(Path(__file__).resolve().parents[2])  # the folder holding bridge/
    env["PYTHONPATH"] = root + os.pathsep + env.get("PYTHONPATH", "")
    if timeout_s is None:
        # bundled: lockstep with a Python plant, about 10x real time on an idle 2-core machine
        timeout_s = 120.0 + 3.0 * (T + 60.0) / (speedup if physics == "builtin" else
                                                min(speedup, 3.0))
    t_start = time.perf_counter()
    bridge = recorder = plant = None
    bridge_err = open(tmp / "bridge.stderr", "w+")  # noqa: SIM115
    try:
        if physics == "bundled":
            plant = _start_json_plant(fw, config_path, overrides, tmp, env)
        fw.start()
        # bundled: the run arms the vehicle itself (as the operator would) once the EKF has
        # a position and the plant's run has started (RELEASE_S)
        arm = ["--arm"] if physics == "builtin" else []
        cmd = [sys.executable, "-m", "bridge.cli", "bridge", config_path,
               "--connect", fw.url(0), *arm, "--mode", "MANUAL", "--log", tlog,
               "--state-csv", str(state_csv), "--controller",
               config.scenario.controller_type, *extra_bridge_args]
        for item in overrides:
            cmd += ["--set", item]
        bridge = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=bridge_err, env=env,
                                  stdin=subprocess.DEVNULL)
        if not fw.wait_for("SERIAL1 on TCP", 30.0):
            raise RuntimeError("the firmware did not open SERIAL1: " + fw.log_tail())
        recorder = TruthRecorder(fw.url(1), fw.home, sc.current_ned,
                                 max(sc.control_rate_hz, 1.0 / sc.sample_period_s))
        log(f"sitl: {autopilot} (instance {fw.instance}, speedup {speedup:g}) in {fw.work_dir}"
            f", bridge on {fw.url(0)}; flying {T:g} s once armed with a position")
        deadline = time.monotonic() + timeout_s
        while True:
            recorder.request(time.monotonic())
            recorder.pump()
            if physics == "bundled":
                recorder.arm_when_positioned(time.monotonic(), RELEASE_S)
            t0 = recorder.armed_since_ms
            if t0 is not None and recorder.t_ms >= t0 + T * 1000 + 1000:
                break
            if bridge.poll() is not None:
                raise RuntimeError(f"the bridge exited early with status {bridge.returncode}: "
                                   + _last_line(bridge_err))
            if not fw.alive:
                raise RuntimeError("the firmware exited: " + fw.log_tail())
            if plant is not None and plant.poll() is not None:
                raise RuntimeError(f"the JSON plant exited with status {plant.returncode}")
            if time.monotonic() > deadline:
                raise RuntimeError(f"the run did not finish within {timeout_s:.0f} s (vehicle "
                                   f"time {recorder.t_ms / 1000:.1f} s, armed "
                                   f"{'yes' if t0 is not None else 'no'})")
        bridge.send_signal(signal.SIGTERM)
        bridge.wait(timeout=15.0)
    except RuntimeError as exc:
        raise RuntimeError(f"{exc} (logs kept in {tmp})") from None
    finally:
        if recorder is not None:
            recorder.close()
        if bridge is not None and bridge.poll() is None:
            bridge.kill()
            bridge.wait()
        fw.stop()
        if plant is not None:
            _stop_plant(plant)
    wall = time.perf_counter() - t_start
    bridge_err.seek(0)
    b_err = bridge_err.read()
    bridge_err.close()
    if not state_csv.exists():
        raise RuntimeError("the bridge left no state log")
    states = _read_states(state_csv)
    if physics == "bundled":  # the plant's frame: NED about --home = [origin]
        recorder.origin = fw.home
    elif recorder.origin is None:
        log("sitl: the firmware sent no GPS_GLOBAL_ORIGIN: truth about --home instead")
    rows = rows_from_truth(config, recorder.truth(), states, recorder.armed_since_ms,
                           sample_period_s or sc.sample_period_s, T)
    if not work_dir:
        shutil.rmtree(tmp, ignore_errors=True)
    return FirmwareSitlResult(rows, columns(sc.model.unknown_names), wall, len(states), b_err,
                              fw.instance, recorder.armed_since_ms)


def _start_json_plant(fw: Firmware, config_path: str, overrides, tmp: Path, env):
    """`vesselguide plant CONFIG --ardupilot-json 127.0.0.1:9002+10N` for the firmware's
    instance (chosen here); waits for its READY line. The plant's own truth (every control
    period of its time) is kept in truth-plant.csv of the work dir."""
    for attempt in range(3):
        fw.instance = free_instance(None if attempt == 0 else fw.instance + 1)
        cmd = [sys.executable, "-m", "bridge.cli", "plant", config_path, "--ardupilot-json",
               f"127.0.0.1:{9002 + 10 * fw.instance}", "--truth", str(tmp / "truth-plant.csv"),
               "--release-at", f"{RELEASE_S:g}"]
        for item in overrides:
            cmd += ["--set", item]
        err = open(tmp / "plant.stderr", "w")  # noqa: SIM115
        p = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=err, env=env,
                             stdin=subprocess.DEVNULL, text=True)
        err.close()
        line = p.stdout.readline()
        if line.startswith("READY"):
            fw.pin_instance = True
            return p
        p.wait()
    raise RuntimeError("the JSON plant did not start: " + _tail(tmp / "plant.stderr"))


def _stop_plant(p) -> None:
    with contextlib.suppress(ProcessLookupError):
        p.send_signal(signal.SIGTERM)
    try:
        p.wait(timeout=10.0)
    except subprocess.TimeoutExpired:
        p.kill()
        p.wait()


def _tail(path: Path) -> str:
    try:
        return (path.read_text(errors="replace").strip().splitlines() or ["(no output)"])[-1]
    except OSError:
        return "(no output)"


def _last_line(fh) -> str:
    fh.flush()
    fh.seek(0)
    return (fh.read().strip().splitlines() or ["(no output)"])[-1]


__all__ = ["ENV_VAR", "Firmware", "FirmwareError", "TruthRecorder", "default_dir",
           "firmware_binary", "firmware_for", "free_instance", "run_firmware_sitl",
           "ConfigError"]
