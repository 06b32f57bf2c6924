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
the same rows, summary and tlog as the bundled-plant SITL are built (``bridge.sitl.truth``
merges them with the bridge's states). :class:`FirmwareRun` is what the run is asked for; it
builds the children's command lines (``bridge.sitl.children`` starts and stops them).

ArduRover (``--autopilot ardurover``, docs/ardurover.md): the builtin ``motorboat`` (its
current as SIM_TIDE_*, :func:`current_parameters`) or, with bundled physics, the boat frame
of the config's ``[autopilot.parameters]`` (omni, skid-steer) over its ``[thrusters]``.
The truth is about the EKF origin (LOCAL_POSITION_NED's frame), or about [origin] when the
bridge takes GLOBAL_POSITION_INT (:meth:`FirmwareRun.bridge_positions_global`).
Before anything starts, :func:`refuse_missing_axes` compares the axes the frame has
(:func:`frame_axes`) with those the law commands (:func:`law_axes`): a law that needs an
axis the frame lacks is a one-line FirmwareError.
"""

from __future__ import annotations

import contextlib
import math
import os
import shutil
import socket
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import NamedTuple

from bridge.sitl.children import (
    child_env,
    cli,
    kill_child,
    last_line,
    last_line_of,
    read_back,
    stop_child,
)
from bridge.sitl.truth import TruthSample, merge, on_sample_clock
from sim.config import Config, ConfigError, describe
from sim.output import read_csv
from sim.runner import columns
from sim.wire.geodesy import geodetic_from_ned, ned_from_geodetic

ENV_VAR = "VESSELGUIDE_ARDUPILOT_DIR"
AUTOPILOTS = ("ardusub", "ardurover")
DEFAULT_HOME = (38.7, -9.1)
#: the builtin model and defaults files of each firmware (as in the SITL folder's README)
MODELS = {"ardusub": ("vectored", ("params/sub.parm",)),
          "ardurover": ("motorboat", ("params/rover.parm", "params/motorboat.parm"))}
#: the stock defaults under the bundled plant (JSON physics): the vehicle's own, without the
#: builtin model's (motorboat.parm sets SIM_WIND/WAVE for the builtin boat; the frame, its
#: outputs and its inputs come from the config's [autopilot.parameters])
BUNDLED_DEFAULTS = {"ardusub": ("params/sub.parm",), "ardurover": ("params/rover.parm",)}
#: the axes of the builtin models: ArduSub's vectored frame is fully actuated; ArduRover's
#: motorboat (SIM_Sailboat.cpp, motor on) has throttle and steering, no sway
BUILTIN_AXES = {"ardusub": ("surge", "sway", "yaw"), "ardurover": ("surge", "yaw")}
AXES = ("surge", "sway", "yaw")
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


def current_parameters(current_ned: tuple[float, float],
                       autopilot: str = "ardusub") -> dict[str, float]:
    """The [current] as the builtin model's parameters. ArduSub: SITL wind is its water
    current: speed, the direction it comes *from*, and SIM_WIND_T 1 (the default profile
    scales it to about zero at the surface). ArduRover's motorboat: SIM_TIDE_SPEED and
    SIM_TIDE_DIR (also the direction it comes *from*; SIM_Sailboat.cpp applies it only
    while armed)."""
    n, e = current_ned
    speed = math.hypot(n, e)
    from_deg = (math.degrees(math.atan2(e, n)) + 180.0) % 360.0 if speed > 0 else 0.0
    if autopilot == "ardurover":
        return {"SIM_TIDE_SPEED": speed, "SIM_TIDE_DIR": from_deg}
    return {"SIM_WIND_SPD": speed, "SIM_WIND_DIR": from_deg, "SIM_WIND_T": 1.0}


describe("autopilot", {
    "model": ("", "the firmware's SITL --model", "the firmware's (vectored for ArduSub)"),
    "parameters": ("", "[autopilot.parameters]: firmware parameter name = value, applied "
                       "after the stock defaults"),
})
describe("autopilot.parameters", {"*": ("", "an ArduPilot parameter (A-Z, 0-9, _)")})
def frame_axes(config: Config, autopilot: str, physics: str) -> tuple[str, ...]:
    """The axes (of surge, sway, yaw) the vehicle can push on: with bundled physics those
    its [thrusters] reach (a non-zero row of B), with builtin physics the model's."""
    if physics != "bundled":
        return BUILTIN_AXES[autopilot]
    from sim.thrusters import from_config
    b = from_config(config).B
    return tuple(a for a, row in zip(AXES, b, strict=True) if max(abs(v) for v in row) > 1e-9)


def law_axes(controller_type: str) -> tuple[str, ...]:
    """The axes a registered law commands: its entry's ``axes`` (or its needs'
    ``actuated``) where it states them, else all three (every fully-actuated law)."""
    from controller import registry
    try:
        entry = registry.entry(controller_type)
    except registry.UnknownController:
        return AXES
    for holder in (entry, getattr(entry, "needs", None)):
        for name in ("axes", "actuated"):
            got = getattr(holder, name, None)
            if got and not callable(got):
                return tuple(got)
    return AXES


def refuse_missing_axes(config: Config, autopilot: str, physics: str,
                        controller_type: str) -> None:
    """FirmwareError (one line) where the law needs an axis the frame lacks."""
    have = frame_axes(config, autopilot, physics)
    missing = [a for a in law_axes(controller_type) if a not in have]
    if missing:
        frame = ("its [thrusters]" if physics == "bundled" else
                 f"{autopilot}'s builtin {MODELS[autopilot][0]}")
        raise FirmwareError(
            f"controller {controller_type!r} needs {', '.join(law_axes(controller_type))}; "
            f"{frame} give only {', '.join(have) or 'nothing'} (no {', '.join(missing)}): "
            "choose a law for this vessel's axes (--controller) or a frame that has them")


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
                 instance: int | None = None, heading_deg: float = 0.0):
        self.binary = Path(binary)
        self.model = model
        self.work_dir = Path(work_dir).resolve()
        self.defaults = [Path(d).resolve() for d in defaults]
        self.speedup = speedup
        self.home = home
        self.heading_deg = heading_deg  # the vehicle's heading at start (--home's yaw)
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
                   f"{self.home[0]:.7f},{self.home[1]:.7f},0,{self.heading_deg:g}",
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
        stop_child(self.proc, wait_s=5.0, group=True)  # its own session: the whole group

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
    if autopilot not in MODELS:
        raise FirmwareError(f"unknown autopilot {autopilot!r} (one of {', '.join(MODELS)})")
    binary = firmware_binary(ardupilot_dir, autopilot)
    section = AutopilotSection.read(config)
    model, defaults = MODELS[autopilot]
    if physics == "bundled":
        from sim.config import DEFAULT_ORIGIN
        params, model, home = {}, "JSON:127.0.0.1", config.origin or DEFAULT_ORIGIN
        defaults = BUNDLED_DEFAULTS[autopilot]
    else:
        if (section.model or "").startswith("JSON"):
            raise FirmwareError(f"{config.source}: autopilot.model {section.model!r} is the "
                                "bundled plant's: use --physics bundled")
        params = current_parameters(config.scenario.current_ned, autopilot)
        model = section.model or model
        home = config.origin or DEFAULT_HOME
    params.update(dict(section.parameters))  # the table wins over the derived values
    return Firmware(binary, model=model,
                    defaults=[Path(ardupilot_dir) / d for d in defaults],
                    work_dir=work_dir, speedup=speedup, home=home, parameters=params)


# ---- the truth, read from the simulator over SERIAL1 ---------------------------------------

class GeoSample(NamedTuple):
    """One SIM_STATE on the vehicle clock (the newest ATTITUDE's time): geodetic position
    [deg], heading [rad], body-frame velocity relative to the water [m/s], yaw rate [rad/s]."""

    t_ms: int
    lat: float
    lon: float
    psi: float
    u_r: float
    v_r: float
    r: float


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
        self.rows: list[GeoSample] = []   # see truth()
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

    def pump(self, timeout_s: float = 0.05, most: int | None = None) -> int:
        """Take what has arrived (``most``: at most that many messages, None: all); returns
        how many were taken."""
        from sim.wire.mav import mavlink
        msg = self.conn.recv_match(blocking=True, timeout=timeout_s)
        left = math.inf if most is None else most
        taken = 0
        while msg is not None and left > 0:
            left -= 1
            taken += 1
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
        return taken

    def drain(self, until_ms: int = 0, limit_s: float = 3.0, chunk: int = 2000) -> None:
        """Take everything already received and, if ``until_ms`` is given (the vehicle time
        another link of the same firmware has seen), wait for this link's clock to reach
        it; for at most ``limit_s`` of wall time. At an interruption, before the time flown
        is read: this link may run seconds of vehicle time behind the other on a loaded
        machine, and what the vehicle has already sent belongs in the partial run."""
        end = time.monotonic() + limit_s
        while time.monotonic() < end:
            behind = self.t_ms < until_ms
            if self.pump(0.02 if behind else 0.0, most=chunk) < chunk and not behind:
                return

    def _truth(self, t_ms: int, s) -> GeoSample:
        psi = s.yaw
        dn, de = s.vn - self.current[0], s.ve - self.current[1]
        c, sn = math.cos(psi), math.sin(psi)
        return GeoSample(t_ms, s.lat_int / 1e7, s.lon_int / 1e7, psi, c * dn + sn * de,
                         -sn * dn + c * de, s.zgyro)

    def truth(self) -> list[TruthSample]:
        """The rows with positions about the EKF origin, the frame of the vehicle's
        LOCAL_POSITION_NED (the vehicle may drift with the current before its GPS fix sets
        that origin; --home is where it started, not the origin)."""
        o = self.origin or self.home
        return [TruthSample(g.t_ms, *ned_from_geodetic(g.lat, g.lon, *o), g.psi, g.u_r, g.v_r,
                            g.r) for g in self.rows]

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
    interrupted: bool = False  # stopped by ``stop`` before the duration was flown


@dataclass(frozen=True)
class FirmwareRun:
    """What a firmware SITL run is asked for (the arguments of :func:`run_firmware_sitl`
    that shape the children's command lines and the run's length)."""

    config: Config
    config_path: str
    autopilot: str
    physics: str
    duration_s: float
    speedup: float
    overrides: tuple[str, ...] = ()
    extra_bridge_args: tuple[str, ...] = ()
    extra_plant_args: tuple[str, ...] = ()

    def default_timeout_s(self) -> float:
        # bundled: lockstep with a Python plant, about 10x real time on an idle 2-core machine
        # (0.6x measured with six sessions on the 2 cores: the bound assumes 1x at best)
        pace = self.speedup if self.physics == "builtin" else min(self.speedup, 1.0)
        return 120.0 + 3.0 * (self.duration_s + 60.0) / pace

    def _sets(self) -> list[str]:
        return [a for item in self.overrides for a in ("--set", item)]

    def bridge_positions_global(self) -> bool:
        """True when the bridge takes GLOBAL_POSITION_INT about [origin] (``--position-source
        global`` or [bridge] position_source), not LOCAL_POSITION_NED about the EKF's."""
        args = list(self.extra_bridge_args)
        if "--position-source" in args[:-1]:
            return args[args.index("--position-source") + 1] == "global"
        from bridge.core.settings import bridge_settings
        try:
            return bridge_settings(self.config).position_source == "global"
        except ConfigError:
            return False

    def bridge_command(self, fw: Firmware, tlog: str, state_csv: Path) -> list[str]:
        """``vesselguide bridge`` on SERIAL0, in MANUAL (and armed with builtin physics:
        with bundled physics the run arms the vehicle itself, as the operator would, once
        the EKF has a position and the plant's run has started, RELEASE_S)."""
        arm = ["--arm"] if self.physics == "builtin" else []
        return [*cli("bridge"), self.config_path, "--connect", fw.url(0), *arm,
                "--mode", "MANUAL", "--log", tlog, "--out", str(state_csv),
                "--controller", self.config.scenario.controller_type,
                *self.extra_bridge_args, *self._sets()]

    def plant_command(self, instance: int, truth_csv: Path) -> list[str]:
        """``vesselguide plant --ardupilot-json`` on the JSON port of firmware ``instance``."""
        return [*cli("plant"), self.config_path, "--ardupilot-json",
                f"127.0.0.1:{9002 + 10 * instance}", "--truth", str(truth_csv),
                "--release-at", f"{RELEASE_S:g}", *self.extra_plant_args, *self._sets()]


def run_firmware_sitl(*, config: Config, config_path: str, autopilot: str,
                      ardupilot_dir: str | Path, physics: str = "builtin",
                      duration_s: float | None = None, speedup: float = 10.0,
                      tlog_path: str | None = None, overrides: tuple[str, ...] = (),
                      extra_bridge_args: tuple[str, ...] = (), work_dir: str | None = None,
                      sample_period_s: float | None = None, timeout_s: float | None = None,
                      stop=None,
                      log=lambda line: print(line, file=sys.stderr, flush=True)
                      ) -> FirmwareSitlResult:
    """Firmware + bridge (--arm --mode MANUAL) + truth recorder; duration counted from the
    first armed heartbeat with a position estimate.

    Parameters: as ``vesselguide sitl --autopilot``'s options (``duration_s`` None: the
    scenario's); ``work_dir`` keep the run's files there (None: a temporary folder, removed
    after a run that succeeded); ``timeout_s`` for the whole run (None: from the speedup);
    ``stop`` (a threading.Event, the command line's SIGINT/SIGTERM) ends the flight early:
    the bridge is stopped as at the end (its state log closed), the rows are those flown and
    ``interrupted`` is set.

    Returns: :class:`FirmwareSitlResult`. Raises FirmwareError, ConfigError (bad setup) or
    RuntimeError (a run that failed; its files are kept).
    """
    if physics not in ("builtin", "bundled"):
        raise FirmwareError(f"unknown --physics {physics!r} (builtin or bundled)")
    run = FirmwareRun(config=config, config_path=config_path, autopilot=autopilot,
                      physics=physics, speedup=speedup, overrides=overrides,
                      duration_s=config.scenario.duration_s if duration_s is None
                      else duration_s, extra_bridge_args=extra_bridge_args)
    work = Path(work_dir) if work_dir else Path(tempfile.mkdtemp(prefix="vesselguide-fw-"))
    work.mkdir(parents=True, exist_ok=True)
    try:
        fw = _firmware_of(run, ardupilot_dir, work)
    except (FirmwareError, ConfigError):
        if not work_dir:
            shutil.rmtree(work, ignore_errors=True)
        raise
    state_csv = work / "states.csv"
    tlog = tlog_path or str(work / "run.tlog")
    Path(tlog).unlink(missing_ok=True)
    t_start = time.perf_counter()
    recorder, b_err, flown = _fly(
        run, fw, work=work, tlog=tlog, state_csv=state_csv, log=log, stop=stop,
        timeout_s=run.default_timeout_s() if timeout_s is None else timeout_s)
    if flown is not None:  # interrupted: the rows of the time flown
        run = replace(run, duration_s=flown)
    wall = time.perf_counter() - t_start
    if not state_csv.exists():
        raise RuntimeError("the bridge left no state log")
    states = read_csv(state_csv, omit_empty=True, skip_partial=True).rows
    rows = [] if recorder.armed_since_ms is None else _rows(
        run, fw, recorder, states, sample_period_s or config.scenario.sample_period_s, log)
    if not work_dir:
        shutil.rmtree(work, ignore_errors=True)
    return FirmwareSitlResult(rows=rows, columns=columns(config.scenario.model.unknown_names),
                              wall_s=wall, steps=len(states), bridge_stderr=b_err,
                              instance=fw.instance, t0_ms=recorder.armed_since_ms,
                              interrupted=flown is not None)


def _firmware_of(run: FirmwareRun, ardupilot_dir: str | Path, work: Path) -> Firmware:
    """The run's firmware (not started); a law that needs an axis the frame lacks, and a
    bad [thrusters] of bundled physics, are usage errors, before anything runs."""
    if run.autopilot in MODELS:  # the law against the frame first: a usage error anywhere
        refuse_missing_axes(run.config, run.autopilot, run.physics,
                            run.config.scenario.controller_type)
    fw = firmware_for(run.config, autopilot=run.autopilot, ardupilot_dir=ardupilot_dir,
                      work_dir=work / "firmware", speedup=run.speedup, physics=run.physics)
    if run.physics == "builtin" and run.autopilot == "ardurover" and run.config.origin \
            and run.bridge_positions_global():
        # the builtin boat starts at [initial] (position and heading), as stock navigation's
        # (bridge.sitl.stock): in the frame of [origin], which the bridge and the truth share
        x0 = run.config.scenario.initial_plant_state
        fw.home = geodetic_from_ned(x0[0], x0[1], *run.config.origin)
        fw.heading_deg = math.degrees(x0[2]) % 360.0
    return fw


class _Flight(NamedTuple):
    recorder: TruthRecorder
    bridge_stderr: str
    flown_s: float | None  # interrupted by ``stop``: vehicle time flown since arming


def _fly(run: FirmwareRun, fw: Firmware, *, work: Path, tlog: str, state_csv: Path,
         timeout_s: float, log, stop=None) -> _Flight:
    """Start the plant (bundled physics), the firmware, the bridge and the truth recorder;
    fly until the duration has passed once armed; stop them all."""
    bridge = recorder = plant = None
    bridge_err = open(work / "bridge.stderr", "w+")  # noqa: SIM115
    try:
        if run.physics == "bundled":
            plant = start_json_plant(fw, run, work)
        fw.start()
        bridge = subprocess.Popen(run.bridge_command(fw, tlog, state_csv),
                                  stdout=subprocess.DEVNULL, stderr=bridge_err,
                                  env=child_env(), stdin=subprocess.DEVNULL)
        if not fw.wait_for("SERIAL1 on TCP", 30.0):
            raise RuntimeError("the firmware did not open SERIAL1: " + fw.log_tail())
        sc = run.config.scenario
        recorder = TruthRecorder(fw.url(1), fw.home, sc.current_ned,
                                 max(sc.control_rate_hz, 1.0 / sc.sample_period_s))
        log(f"sitl: {run.autopilot} (instance {fw.instance}, speedup {run.speedup:g}) in "
            f"{fw.work_dir}, bridge on {fw.url(0)}; flying {run.duration_s:g} s once armed "
            "with a position")
        flown = _until_flown(run, fw, recorder, bridge=bridge, bridge_err=bridge_err,
                             plant=plant, timeout_s=timeout_s, stop=stop)
        stop_child(bridge, wait_s=15.0, timeout_error=RuntimeError(
            "the bridge did not stop within 15 s of SIGTERM"))
    except RuntimeError as exc:
        raise RuntimeError(f"{exc} (logs kept in {work})") from None
    finally:
        if recorder is not None:
            recorder.close()
        kill_child(bridge)
        fw.stop()
        stop_child(plant, wait_s=10.0)
        b_err = read_back(bridge_err)
        bridge_err.close()
    return _Flight(recorder, b_err, flown)


def _until_flown(run: FirmwareRun, fw: Firmware, recorder: TruthRecorder, *,
                 bridge: subprocess.Popen, bridge_err, plant: subprocess.Popen | None,
                 timeout_s: float, stop=None) -> float | None:
    """Pump the recorder (and arm, with bundled physics) until a second past the duration
    after the first armed heartbeat; RuntimeError if a child exits or time runs out.
    ``stop`` set: return the vehicle time flown since arming (s; 0 before), else None."""
    deadline = time.monotonic() + timeout_s
    while True:
        recorder.request(time.monotonic())
        recorder.pump()
        if run.physics == "bundled":
            recorder.arm_when_positioned(time.monotonic(), RELEASE_S)
        t0 = recorder.armed_since_ms
        if t0 is not None and recorder.t_ms >= t0 + run.duration_s * 1000 + 1000:
            return None
        if stop is not None and stop.is_set():
            recorder.drain()
            t0 = recorder.armed_since_ms
            return 0.0 if t0 is None else max(0.0, (recorder.t_ms - t0) / 1000.0)
        if bridge.poll() is not None:
            raise RuntimeError(f"the bridge exited early with status {bridge.returncode}: "
                               + last_line(read_back(bridge_err)))
        if not fw.alive:
            raise RuntimeError("the firmware exited: " + fw.log_tail())
        if plant is not None and plant.poll() is not None:
            raise RuntimeError(f"the JSON plant exited with status {plant.returncode}")
        if time.monotonic() > deadline:
            raise RuntimeError(f"the run did not finish within {timeout_s:.0f} s (vehicle "
                               f"time {recorder.t_ms / 1000:.1f} s, armed "
                               f"{'yes' if t0 is not None else 'no'})")


def _rows(run: FirmwareRun, fw: Firmware, recorder: TruthRecorder, states: list[dict],
          sample_period_s: float, log) -> list[dict]:
    """The run's rows: the recorded truth (about the EKF origin; with bundled physics about
    the plant's frame, NED about --home = [origin]) merged with the bridge's states."""
    if run.physics == "bundled":
        recorder.origin = fw.home
    elif run.config.origin and run.bridge_positions_global():
        # the bridge's positions are about [origin] (= --home): the truth in the same frame
        # (ArduRover's motorboat creeps before its EKF sets the origin: 4.7 m measured)
        recorder.origin = run.config.origin
    elif recorder.origin is None:
        log("sitl: the firmware sent no GPS_GLOBAL_ORIGIN: truth about --home instead")
    t0 = recorder.armed_since_ms
    samples = on_sample_clock(recorder.truth(), t0_ms=t0, sample_period_s=sample_period_s,
                              duration_s=run.duration_s)
    return merge(run.config, samples, states, t0_ms=t0)


def start_json_plant(fw: Firmware, run: FirmwareRun, work: Path) -> subprocess.Popen:
    """`vesselguide plant CONFIG --ardupilot-json 127.0.0.1:9002+10N` for the firmware's
    instance (chosen here); waits for its READY line. The plant's own truth (every control
    period of its time) is kept in truth-plant.csv of the work dir."""
    for attempt in range(3):
        fw.instance = free_instance(None if attempt == 0 else fw.instance + 1)
        err = open(work / "plant.stderr", "w")  # noqa: SIM115
        p = subprocess.Popen(run.plant_command(fw.instance, work / "truth-plant.csv"),
                             stdout=subprocess.PIPE, stderr=err, env=child_env(),
                             stdin=subprocess.DEVNULL, text=True)
        err.close()
        line = p.stdout.readline()
        if line.startswith("READY"):
            fw.pin_instance = True
            return p
        p.wait()
    raise RuntimeError("the JSON plant did not start: " + last_line_of(work / "plant.stderr"))


__all__ = ["ENV_VAR", "Firmware", "FirmwareError", "TruthRecorder", "default_dir",
           "firmware_binary", "firmware_for", "free_instance", "run_firmware_sitl",
           "ConfigError"]
