"""The bundled vessel as ArduPilot's JSON physics backend (``vesselguide plant --ardupilot-json``).

ArduPilot SITL started with ``--model JSON:HOST`` sends one binary servo packet per
physics frame to UDP port 9002 (+ 10·instance) and waits for the answer (lockstep):

    uint16 magic (18458: 16 channels, 29569: 32), uint16 frame_rate [Hz],
    uint32 frame_count, uint16 pwm[16 or 32]              (little-endian, 40 or 72 bytes)

The answer is one JSON object between newlines, sent back to the packet's address:
``timestamp`` [s], ``imu.gyro`` [rad/s, body], ``imu.accel_body`` [m/s², body, specific
force: (0, 0, −g) at rest], ``position`` [m, NED about the firmware's home],
``attitude`` [rad: roll, pitch, yaw] and ``velocity`` [m/s, NED]. The firmware must run
with ``--home`` at the config's [origin]; positions are sent so that its latitude and
longitude are the true WGS-84 ones (:func:`firmware_ned`).

The vessel is the config's (dynamics (8), current) at the surface in 3 DOF: roll = pitch
= 0, z = 0. PWM per servo channel becomes thrust per thruster and τ = B f through
``sim.thrusters``. Each new frame advances the plant by 1/frame_rate with τ held; a
repeated frame_count is answered again without stepping; a smaller one (the firmware
restarted) resets the plant, or with ``keep_on_restart`` (``--keep-on-restart``) only the
firmware's time: the vessel goes on from where it was, at the run's clock. The run starts
at ``release_s`` of the firmware's time (its
EKF needs about 40 s of it for a GPS fix): before, the vessel drifts with the current at
ν_r = 0 (the paper's initial condition), thrust ignored, on the line that brings it to the
configured initial state at ``release_s``; the run's t = 0 is there. So the firmware sees
one smooth motion, and the run starts from the scenario's initial state however long the
firmware took to boot (arm it, and command, from ``release_s`` on). A packet that is
not a servo packet (bad magic, wrong length) is ignored and counted, never answered.
"""

from __future__ import annotations

import contextlib
import csv
import json
import math
import socket
import struct
import sys
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass

from sim.config import DEFAULT_ORIGIN, Config
from sim.plant import Plant, PlantState
from sim.thrusters import Allocation
from sim.thrusters import from_config as thrusters_from_config
from sim.wire.geodesy import geodetic_from_ned

MAGIC_16 = 18458
MAGIC_32 = 29569
HEADER = struct.Struct("<HHI")
SIZES = {MAGIC_16: HEADER.size + 2 * 16, MAGIC_32: HEADER.size + 2 * 32}
GRAVITY_M_S2 = 9.80665
DEFAULT_PORT = 9002
POLL_S = 0.1


@dataclass(frozen=True)
class ServoPacket:
    frame_rate: int
    frame_count: int
    pwm: tuple[int, ...]


def parse_servo_packet(data: bytes) -> ServoPacket | str:
    """The servo packet of ``data``, or the reason it is not one ("short", "bad_magic",
    "bad_length", "zero_frame_rate")."""
    if len(data) < HEADER.size:
        return "short"
    magic, rate, count = HEADER.unpack_from(data)
    size = SIZES.get(magic)
    if size is None:
        return "bad_magic"
    if len(data) != size:
        return "bad_length"
    if rate == 0:
        return "zero_frame_rate"
    n = (size - HEADER.size) // 2
    return ServoPacket(rate, count, struct.unpack_from(f"<{n}H", data, HEADER.size))


def encode_servo_packet(frame_rate: int, frame_count: int, pwm, channels: int = 16) -> bytes:
    """The firmware's side (for tests and tools): a servo packet of 16 or 32 channels."""
    magic = MAGIC_16 if channels == 16 else MAGIC_32
    vals = list(pwm) + [0] * (channels - len(pwm))
    return HEADER.pack(magic, frame_rate, frame_count) + struct.pack(f"<{channels}H",
                                                                     *vals[:channels])


def _wrap(a: float) -> float:
    return math.atan2(math.sin(a), math.cos(a))


#: ArduPilot's Location::offset: metres per 1e-7 degree (a sphere of the WGS-84 equatorial
#: radius), longitude scaled by the cosine of the mid latitude
LOCATION_SCALING_FACTOR = 0.011131884502145034


def firmware_ned(north_m: float, east_m: float, origin: tuple[float, float]):
    """The NED offset from the firmware's home (= ``origin``) that the firmware turns, with
    its own spherical scaling, into the WGS-84 latitude/longitude of (north, east) about
    ``origin``: so its GPS, SIM_STATE and GLOBAL_POSITION_INT carry true positions (0.3 %
    apart otherwise: 0.15 m at 50 m)."""
    lat, lon = geodetic_from_ned(north_m, east_m, *origin)
    dlat = (lat - origin[0]) * 1e7
    n = dlat * LOCATION_SCALING_FACTOR
    scale = max(math.cos(math.radians(origin[0] + dlat / 2e7)), 0.01)
    return n, (lon - origin[1]) * 1e7 * LOCATION_SCALING_FACTOR * scale


def encode_state(t_s: float, x: PlantState, accel_body, vel_ned, origin=None) -> bytes:
    """The JSON answer for plant state ``x`` (x, y, ψ, u_r, v_r, r) at time ``t_s``;
    with ``origin`` (the firmware's home) the position through :func:`firmware_ned`."""
    pn, pe = (x[0], x[1]) if origin is None else firmware_ned(x[0], x[1], origin)
    msg = {"timestamp": round(t_s, 9),
           "imu": {"gyro": [0.0, 0.0, x[5]], "accel_body": list(accel_body)},
           "position": [pn, pe, 0.0],
           "attitude": [0.0, 0.0, _wrap(x[2])],
           "velocity": [vel_ned[0], vel_ned[1], 0.0]}
    # compact: the firmware's parser expects '"key":value' and '[a,b,c]'
    return ("\n" + json.dumps(msg, separators=(",", ":")) + "\n").encode()


def specific_force_body(plant: Plant, x: PlantState, tau, t_s: float) -> tuple[float, ...]:
    """What the accelerometer reads at the surface: body acceleration minus gravity,
    a_b = (u̇_r − r v_r, v̇_r + r u_r) + Rᵀ v̇_c, and −g on z."""
    d = plant.derivative(x, tau, t_s)
    _, _, psi, u, v, r = x
    ax, ay = d[3] - r * v, d[4] + r * u
    if plant.current is not None:  # a time-varying current accelerates the vessel too
        h = 0.05
        a0, a1 = plant.current_at(max(t_s - h, 0.0)), plant.current_at(t_s + h)
        dn, de = (a1[0] - a0[0]) / (t_s + h - max(t_s - h, 0.0)), \
            (a1[1] - a0[1]) / (t_s + h - max(t_s - h, 0.0))
        c, s = math.cos(psi), math.sin(psi)
        ax, ay = ax + c * dn + s * de, ay - s * dn + c * de
    return (ax, ay, -GRAVITY_M_S2)


class JsonPhysics:
    """The plant's side of the interface, without sockets: one answer per servo packet."""

    def __init__(self, config: Config, allocation: Allocation | None = None,
                 release_s: float = 0.0, keep_on_restart: bool = False):
        sc = config.scenario
        self.plant = sc.plant
        self.alloc = allocation if allocation is not None else thrusters_from_config(config)
        self.x0: PlantState = sc.initial_plant_state
        self.release_s = release_s
        #: a firmware restart keeps the vessel's state and the run's clock (only the
        #: firmware's time restarts), as on the water; else the plant restarts too
        self.keep_on_restart = keep_on_restart
        #: the firmware's home: start it with --home at [origin] (DEFAULT_ORIGIN without)
        self.origin = config.origin or DEFAULT_ORIGIN
        self.counts: Counter[str] = Counter()
        self.reset()

    def reset(self) -> None:
        self.x = self.x0
        self.t_fw = 0.0            # the firmware's physics time (the timestamp we send)
        self.t_run: float | None = None   # plant time since release; None before
        self.tau = (0.0, 0.0, 0.0)
        self.last_count: int | None = None
        self.last_reply: bytes | None = None

    def drifting(self, t_fw: float) -> PlantState:
        """Before the release: x0 less the current's drift until ``release_s``."""
        vc = self.plant.current_at(0.0)
        back = self.release_s - t_fw
        x = self.x0
        return (x[0] - vc[0] * back, x[1] - vc[1] * back, x[2], 0.0, 0.0, 0.0)

    def handle(self, data: bytes) -> bytes | None:
        """The answer to one datagram (None: not a servo packet, ignored and counted)."""
        pkt = parse_servo_packet(data)
        if isinstance(pkt, str):
            self.counts[pkt] += 1
            return None
        if self.last_count is not None:
            if pkt.frame_count == self.last_count:
                self.counts["repeated"] += 1
                return self.last_reply
            if pkt.frame_count < self.last_count:
                self.counts["reset"] += 1
                if self.keep_on_restart and self.t_run is not None:
                    self.t_fw, self.last_count, self.last_reply = 0.0, None, None
                    self.tau = (0.0, 0.0, 0.0)
                else:
                    self.reset()
        self.counts["frames"] += 1
        dt = 1.0 / pkt.frame_rate
        if self.t_run is None and self.t_fw + dt >= self.release_s - 1e-9:
            self.t_run = 0.0
            self.x = self.x0
            self.t_fw = self.release_s
        elif self.t_run is not None:
            self.tau = self.alloc.wrench(pkt.pwm)
            self.x = self.plant.rk4_step(self.x, self.tau, dt, self.t_run)
            self.t_run += dt
            self.t_fw += dt
        else:
            self.t_fw += dt
            self.x = self.drifting(self.t_fw)
        t = self.t_run or 0.0
        acc = specific_force_body(self.plant, self.x, self.tau, t)
        vel = self.plant.ground_velocity_ned(self.x, t)
        self.last_count = pkt.frame_count
        self.last_reply = encode_state(self.t_fw, self.x, acc, vel, self.origin)
        return self.last_reply


class _Truth:
    """The plant's truth every ``period_s`` of run time (CSV, flushed every 100 rows)."""

    FIELDS = ("t", "t_fw", "x", "y", "psi", "u_r", "v_r", "r", "tau_u", "tau_v", "tau_r")

    def __init__(self, path: str, period_s: float):
        self.fh = open(path, "w", newline="", encoding="utf-8")  # noqa: SIM115
        self.w = csv.writer(self.fh)
        self.w.writerow(self.FIELDS)
        self.period_s = period_s
        self.next_t = 0.0
        self.n = 0

    def maybe(self, phys: JsonPhysics) -> None:
        t = phys.t_run
        if t is None or t + 1e-9 < self.next_t:
            return
        self.next_t += self.period_s
        self.w.writerow((f"{t:.6f}", f"{phys.t_fw:.6f}", *(f"{v:.9g}" for v in phys.x),
                         *(f"{v:.9g}" for v in phys.tau)))
        self.n += 1
        if self.n % 100 == 0:
            self.fh.flush()

    def close(self) -> None:
        with contextlib.suppress(OSError):
            self.fh.close()


def parse_address(text: str) -> tuple[str, int]:
    """``[HOST:]PORT`` → (host, port); ValueError with one line."""
    host, sep, port = text.rpartition(":")
    host = host if sep else "127.0.0.1"
    try:
        p = int(port)
    except ValueError:
        raise ValueError(f"--ardupilot-json {text!r}: expected [HOST:]PORT") from None
    if not 0 <= p <= 65535:
        raise ValueError(f"--ardupilot-json {text!r}: port must be within 0..65535")
    return host or "127.0.0.1", p


def run_json_plant(*, config: Config, address: str, duration_s: float | None = None,
                   truth_csv: str | None = None, stop=None, release_s: float = 0.0,
                   keep_on_restart: bool = False,
                   ready: Callable[[str], None] = print,
                   log: Callable[[str], None] = lambda s: print(s, file=sys.stderr,
                                                                flush=True)) -> int:
    """Serve the firmware until ``duration_s`` of run time (after release), ``stop`` is set,
    or forever. Prints ``READY host:port`` once bound. Returns the exit status."""
    host, port = parse_address(address)
    phys = JsonPhysics(config, release_s=release_s, keep_on_restart=keep_on_restart)
    sc = config.scenario
    truth = _Truth(truth_csv, 1.0 / sc.control_rate_hz) if truth_csv else None
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        sock.bind((host, port))
    except OSError as exc:
        sock.close()
        raise ValueError(f"--ardupilot-json {address}: cannot bind: "
                         f"{exc.strerror or exc}") from None
    sock.settimeout(POLL_S)
    bound = sock.getsockname()
    ready(f"READY {bound[0]}:{bound[1]}")
    log(f"plant: JSON physics on udp {bound[0]}:{bound[1]}, {len(phys.alloc.thrusters)} "
        f"thrusters; drifting with the current until the run starts at {release_s:g} s of "
        "firmware time")
    released = False
    t_wall = time.monotonic()
    try:
        while stop is None or not stop.is_set():
            try:
                data, peer = sock.recvfrom(512)
            except TimeoutError:
                continue
            except OSError:
                continue
            reply = phys.handle(data)
            if reply is None:
                continue
            with contextlib.suppress(OSError):
                sock.sendto(reply, peer)
            if phys.t_run is not None and not released:
                released = True
                log(f"plant: run started at firmware time {phys.t_fw:.3f} s")
            if truth is not None:
                truth.maybe(phys)
            if duration_s is not None and phys.t_run is not None and \
                    phys.t_run >= duration_s - 1e-9:
                break
    finally:
        sock.close()
        if truth is not None:
            truth.close()
        c = phys.counts
        bad = {k: v for k, v in c.items() if k not in ("frames", "repeated", "reset")}
        why = ", ".join(f"{k} {v}" for k, v in sorted(bad.items()))
        log(f"plant: {c['frames']} frames, {c['repeated']} repeated, {c['reset']} resets, "
            f"{sum(bad.values())} ignored" + (f" ({why})" if bad else "")
            + f"; {time.monotonic() - t_wall:.1f} s wall")
    return 0
