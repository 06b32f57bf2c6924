"""The plant's MAVLink face: the vessel of ``sim.plant`` as a vehicle on a MAVLink link (SITL).

It publishes what an autopilot would (``docs/mavlink-interface.md``): HEARTBEAT,
ATTITUDE, LOCAL_POSITION_NED, GLOBAL_POSITION_INT and the water-relative velocity as
DEBUG_VECT "VEL_WATER", each at its own rate in simulated time, honours
MAV_CMD_SET_MESSAGE_INTERVAL, and takes the bridge's setpoints (MANUAL_CONTROL,
RC_CHANNELS_OVERRIDE, SET_ACTUATOR_CONTROL_TARGET) as a normalised wrench scaled by the
vessel's ``tau_max``. Between the two ends sits a link model (loss, latency, jitter) and
a sensor model (``sim.sensors``), all seeded, so a run is reproducible. With a MAVLink 2
signing key it signs what it sends and rejects unsigned setpoints (``sim.wire.signing``).

Two time modes:

* ``lockstep`` — deterministic and as fast as the peer answers: each control step
  publishes the telemetry due, waits (wall clock, bounded) for the setpoint that answers
  it, then integrates one control period. With no loss or latency and a bridge answering
  every step, this is the in-process sampled loop of ``sim.runner`` with a link inside.
* ``realtime`` — plant steps paced by the wall clock (× ``speedup``); setpoints are taken
  whenever they arrive, as a real vehicle would.

Simulated time starts at 0 when the first message from a peer arrives; every stamp on
the wire (``time_boot_ms``, ``time_usec``) is that clock. The setpoint decoders here are
the inverse of ``sim.wire.codecs.encode_setpoint`` and are pure functions, tested without
sockets.
"""

from __future__ import annotations

import csv
import heapq
import itertools
import math
import select
import socket
import sys
import threading
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from enum import StrEnum
from typing import IO, Generic, TypeVar

import numpy as np

from sim.config import DEFAULT_ORIGIN, Config, ConfigError
from sim.wire import signing
from sim.wire.codecs import (
    MANUAL_CONTROL_SCALE,
    WATER_VELOCITY_NAME,
    RcMapping,
    Rejected,
)
from sim.wire.geodesy import geodetic_from_ned
from sim.wire.mav import UINT16_MAX, mavlink, mavutil

from .plant import Plant, PlantState
from .sensors import SensorNoise, SensorReading, Sensors

Vec3 = tuple[float, float, float]
Message = mavlink.MAVLink_message

INT16_MAX = 32767
#: Tolerance when comparing simulated times that are sums/products of float periods.
TIME_EPS_S = 1e-9
#: Longest single wall-clock wait, so a ``stop`` request is seen promptly.
POLL_S = 0.1

HEARTBEAT = mavlink.MAVLINK_MSG_ID_HEARTBEAT                      # 0
ATTITUDE = mavlink.MAVLINK_MSG_ID_ATTITUDE                        # 30
LOCAL_POSITION_NED = mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED    # 32
GLOBAL_POSITION_INT = mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT  # 33
DEBUG_VECT = mavlink.MAVLINK_MSG_ID_DEBUG_VECT                    # 250
#: Publication order within one step (the bridge may rely on VEL_WATER closing a step).
STREAM_ORDER = (HEARTBEAT, ATTITUDE, LOCAL_POSITION_NED, GLOBAL_POSITION_INT, DEBUG_VECT)
#: Streams that carry the vessel's state (a HEARTBEAT alone is not answered).
STATE_STREAMS = frozenset(STREAM_ORDER[1:])
#: the parts of one state the bridge needs (default sources): lockstep waits for an
#: answer only when all of them, sent at one instant, have been delivered
ANSWERED_STREAMS = frozenset({ATTITUDE, LOCAL_POSITION_NED, DEBUG_VECT})

TRUTH_COLUMNS = ("t_ms", "t", "x", "y", "psi", "u_r", "v_r", "r", "tau_u", "tau_v", "tau_r",
                 "vc_n", "vc_e")  # the true current v_c(t) [m/s]


class TimeMode(StrEnum):
    LOCKSTEP = "lockstep"
    REALTIME = "realtime"


# ---- settings -------------------------------------------------------------------------


@dataclass(frozen=True)
class LinkModel:
    """One direction of the simulated link: each packet is lost with probability ``loss``,
    else delivered ``latency_s + U(0, jitter_s)`` of simulated time after it was sent."""

    loss: float = 0.0
    latency_s: float = 0.0
    jitter_s: float = 0.0

    def __post_init__(self) -> None:
        if not 0.0 <= self.loss <= 1.0:
            raise ValueError("loss must be a probability within 0..1")
        if not (self.latency_s >= 0.0 and self.jitter_s >= 0.0):
            raise ValueError("latency and jitter must not be negative")


@dataclass(frozen=True)
class PlantSettings:
    """The ``[plant]`` section: ids, stream rates [Hz, simulated time; 0 = off], sensor
    noise, link model, seed and the wall-clock bounds of the waits.

    Built by :func:`plant_settings`, which defaults the attitude, local-position and
    water-velocity rates to the scenario's control rate (20 Hz here is the paper's).
    """

    system_id: int = 1
    component_id: int = 1
    setpoint_timeout_s: float = 1.0
    attitude_hz: float = 20.0
    local_position_hz: float = 20.0
    water_velocity_hz: float = 20.0
    global_position_hz: float = 5.0
    heartbeat_hz: float = 1.0
    noise: SensorNoise = SensorNoise()
    telemetry_link: LinkModel = LinkModel()
    setpoint_link: LinkModel = LinkModel()
    seed: int = 1
    answer_timeout_s: float = 0.5
    connect_timeout_s: float = 30.0
    outage_start_s: float = math.inf   # a telemetry outage (fault injection), sim time
    outage_s: float = 0.0
    #: GNSS model: position fixes at gnss_hz (0: every position message is a fresh fix,
    #: as before), each published gnss_latency_s later, stamped with the fix's time
    gnss_hz: float = 0.0
    gnss_latency_s: float = 0.0

    def in_outage(self, t_s: float) -> bool:
        return self.outage_start_s <= t_s < self.outage_start_s + self.outage_s

    def stream_intervals_s(self) -> dict[int, float | None]:
        """The default interval of each stream by message id (None = not published)."""
        rates = {HEARTBEAT: self.heartbeat_hz, ATTITUDE: self.attitude_hz,
                 LOCAL_POSITION_NED: self.local_position_hz,
                 GLOBAL_POSITION_INT: self.global_position_hz,
                 DEBUG_VECT: self.water_velocity_hz}
        return {m: (1.0 / hz if hz > 0.0 else None) for m, hz in rates.items()}


def plant_settings(config: Config) -> PlantSettings:
    """Read and validate ``config``'s ``[plant]`` section; raises ConfigError (one line)."""
    sec = config.section("plant")
    rate = config.scenario.control_rate_hz

    def probability(key: str) -> float:
        p = sec.number(key, 0.0, non_negative=True)
        if p > 1.0:
            raise sec.fail(key, f"must be a probability within 0..1, got {p:g}")
        return p

    jitter = sec.number("latency_jitter_s", 0.0, non_negative=True)
    settings = PlantSettings(
        system_id=sec.integer("system_id", 1, minimum=1, maximum=255),
        component_id=sec.integer("component_id", 1, minimum=1, maximum=255),
        setpoint_timeout_s=sec.number("setpoint_timeout_s", 1.0, positive=True),
        attitude_hz=sec.number("attitude_hz", rate, non_negative=True),
        local_position_hz=sec.number("local_position_hz", rate, non_negative=True),
        water_velocity_hz=sec.number("water_velocity_hz", rate, non_negative=True),
        global_position_hz=sec.number("global_position_hz", 5.0, non_negative=True),
        heartbeat_hz=sec.number("heartbeat_hz", 1.0, non_negative=True),
        noise=SensorNoise(
            position_std_m=sec.number("position_std_m", 0.0, non_negative=True),
            heading_std_rad=math.radians(sec.number("heading_std_deg", 0.0, non_negative=True)),
            yaw_rate_std_rad_s=math.radians(
                sec.number("yaw_rate_std_deg_s", 0.0, non_negative=True)),
            water_velocity_std_m_s=sec.number("water_velocity_std_m_s", 0.0, non_negative=True),
            ground_velocity_std_m_s=sec.number("ground_velocity_std_m_s", 0.0,
                                               non_negative=True),
        ),
        telemetry_link=LinkModel(probability("telemetry_loss"),
                                 sec.number("telemetry_latency_s", 0.0, non_negative=True),
                                 jitter),
        setpoint_link=LinkModel(probability("setpoint_loss"),
                                sec.number("setpoint_latency_s", 0.0, non_negative=True),
                                jitter),
        seed=sec.integer("seed", 1, minimum=0),
        answer_timeout_s=sec.number("answer_timeout_s", 0.5, positive=True),
        connect_timeout_s=sec.number("connect_timeout_s", 30.0, positive=True),
        outage_start_s=sec.number("telemetry_outage_start_s", math.inf, non_negative=True)
        if "telemetry_outage_start_s" in sec.data else math.inf,
        outage_s=sec.number("telemetry_outage_s", 0.0, non_negative=True),
        gnss_hz=sec.number("gnss_hz", 0.0, non_negative=True),
        gnss_latency_s=sec.number("gnss_latency_s", 0.0, non_negative=True),
    )
    sec.finish()
    return settings


# ---- setpoints in (pure) ----------------------------------------------------------------

#: RC channel values that carry no command: UINT16_MAX and 0 ("ignore" per the spec on
#: channels 1-8 / 9-18) and UINT16_MAX − 1 ("release to RC" on 9-18). Read as a PWM they
#: would be full thrust, so they count as zero on that axis.
RC_NO_COMMAND = frozenset({0, UINT16_MAX, UINT16_MAX - 1})


@dataclass(frozen=True, slots=True)
class Setpoint:
    """A decoded setpoint: each axis (surge, sway, yaw) normalised to [−1, 1].

    ``time_usec`` is the stamp SET_ACTUATOR_CONTROL_TARGET carries (None for the others);
    ``clipped`` says whether any axis was beyond ±1 before clipping.
    """

    message_type: str
    tau_norm: Vec3
    time_usec: int | None = None
    clipped: bool = False


def _rc_axis(pwm: int, rc: RcMapping) -> float:
    return 0.0 if pwm in RC_NO_COMMAND else (pwm - rc.trim_us) / rc.range_us


def _check_target(msg: Message, system_id: int, component_id: int) -> None:
    if msg.target_system != system_id or msg.target_component not in (component_id, 0):
        raise Rejected(
            "wrong_target", f"{msg.get_type()} for {msg.target_system}/{msg.target_component}")


def decode_setpoint(msg: Message, *, system_id: int, component_id: int,
                    rc: RcMapping) -> Setpoint | None:
    """A setpoint message → :class:`Setpoint`; None for any other message type.

    The inverse of ``sim.wire.codecs.encode_setpoint``: MANUAL_CONTROL ``x, y, r`` / 1000
    (``z`` ignored; INT16_MAX marks an invalid axis, read as 0); RC_CHANNELS_OVERRIDE
    ``(pwm − trim) / range`` on ``rc``'s channels (see :data:`RC_NO_COMMAND`);
    SET_ACTUATOR_CONTROL_TARGET group 0 ``controls[3], [4], [2]``. Axes are clipped to
    [−1, 1]. Raises Rejected for a message addressed elsewhere, a control group
    other than 0, or non-finite controls.
    """
    typ = msg.get_type()
    time_usec = None
    if typ == "MANUAL_CONTROL":
        if msg.target != system_id:
            raise Rejected("wrong_target", f"MANUAL_CONTROL for {msg.target}")
        n = tuple(0.0 if a == INT16_MAX else a / MANUAL_CONTROL_SCALE
                  for a in (msg.x, msg.y, msg.r))
    elif typ == "RC_CHANNELS_OVERRIDE":
        _check_target(msg, system_id, component_id)
        n = tuple(_rc_axis(getattr(msg, f"chan{ch}_raw"), rc)
                  for ch in (rc.surge_channel, rc.sway_channel, rc.yaw_channel))
    elif typ == "SET_ACTUATOR_CONTROL_TARGET":
        _check_target(msg, system_id, component_id)
        if msg.group_mlx != 0:
            raise Rejected("wrong_group", f"control group {msg.group_mlx}, not 0")
        controls = msg.controls
        if not all(math.isfinite(c) for c in controls):
            raise Rejected("non_finite", "SET_ACTUATOR_CONTROL_TARGET has NaN/inf")
        n = (controls[3], controls[4], controls[2])  # surge, sway, yaw (old PX4 UUV)
        time_usec = msg.time_usec
    else:
        return None
    clipped = tuple(max(-1.0, min(1.0, float(a))) for a in n)
    return Setpoint(typ, clipped, time_usec, clipped != n)


def wrench_from_normalised(tau_norm: Vec3, tau_max: Vec3) -> Vec3:
    """τ = n × tau_max per axis [N, N, N·m]."""
    return (tau_norm[0] * tau_max[0], tau_norm[1] * tau_max[1], tau_norm[2] * tau_max[2])


# ---- telemetry out (pure) ---------------------------------------------------------------


def _int16(v: float) -> int:
    """Round to an int16 field, saturating (an absurd noise setting must not crash packing)."""
    return max(-32768, min(32767, round(v)))


def time_boot_ms(t_s: float) -> int:
    return round(t_s * 1000.0)


def time_usec(t_s: float) -> int:
    return round(t_s * 1e6)


def telemetry_message(msg_id: int, t_s: float, reading: SensorReading | None,
                      origin: tuple[float, float]) -> Message:
    """The message of stream ``msg_id`` stamped ``t_s`` (sim time) reporting ``reading``.

    ``reading`` may be None only for HEARTBEAT. ``origin`` is the (lat, lon) [deg] that
    LOCAL_POSITION_NED's (0, 0) maps to in GLOBAL_POSITION_INT.
    """
    if msg_id == HEARTBEAT:
        return mavlink.MAVLink_heartbeat_message(
            mavlink.MAV_TYPE_SURFACE_BOAT, mavlink.MAV_AUTOPILOT_GENERIC,
            mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mavlink.MAV_MODE_FLAG_SAFETY_ARMED,
            0, mavlink.MAV_STATE_ACTIVE, 3)
    if reading is None:
        raise ValueError(f"message {msg_id} needs a sensor reading")
    r = reading
    if msg_id == ATTITUDE:
        return mavlink.MAVLink_attitude_message(
            time_boot_ms(t_s), 0.0, 0.0, r.heading_rad, 0.0, 0.0, r.yaw_rate_rad_s)
    if msg_id == LOCAL_POSITION_NED:
        return mavlink.MAVLink_local_position_ned_message(
            time_boot_ms(t_s), r.north_m, r.east_m, 0.0, r.v_north_m_s, r.v_east_m_s, 0.0)
    if msg_id == GLOBAL_POSITION_INT:
        lat, lon = geodetic_from_ned(r.north_m, r.east_m, *origin)
        hdg = round(math.degrees(r.heading_rad) % 360.0 * 100.0) % 36000
        return mavlink.MAVLink_global_position_int_message(
            time_boot_ms(t_s), round(lat * 1e7), round(lon * 1e7), 0, 0,
            _int16(r.v_north_m_s * 100.0), _int16(r.v_east_m_s * 100.0), 0, hdg)
    if msg_id == DEBUG_VECT:
        return mavlink.MAVLink_debug_vect_message(
            WATER_VELOCITY_NAME.encode(), time_usec(t_s), r.u_r_m_s, r.v_r_m_s,
            r.yaw_rate_rad_s)
    raise ValueError(f"not a plant telemetry stream: message id {msg_id}")


# ---- the pieces of the endpoint ---------------------------------------------------------

T = TypeVar("T")


class DelayLine(Generic[T]):
    """Packets in flight on one simulated link direction, ordered by arrival time.

    Loss and jitter draw from ``rng`` only when configured, so a link without them
    consumes no random numbers. Packets sent at the same instant keep their order.
    """

    def __init__(self, model: LinkModel, rng: np.random.Generator):
        self._model = model
        self._rng = rng
        self._heap: list[tuple[float, int, T]] = []
        self._seq = itertools.count()

    def send(self, item: T, t_s: float) -> bool:
        """Put ``item`` on the link at sim time ``t_s``; False if the link lost it."""
        m = self._model
        if m.loss > 0.0 and self._rng.random() < m.loss:
            return False
        jitter = float(self._rng.uniform(0.0, m.jitter_s)) if m.jitter_s > 0.0 else 0.0
        delay = m.latency_s + jitter
        heapq.heappush(self._heap, (t_s + delay, next(self._seq), item))
        return True

    def arrived(self, t_s: float) -> list[tuple[float, int, T]]:
        """Remove and return (arrival time, send order, item) of what has arrived by t_s."""
        out = []
        while self._heap and self._heap[0][0] <= t_s + TIME_EPS_S:
            out.append(heapq.heappop(self._heap))
        return out


class StreamSchedule:
    """When each telemetry stream is next due: at multiples of its interval, sim time.

    A stream is published at the first step whose time is ≥ its due time; after that
    (or after its interval changes) it is due at the first multiple of the interval
    strictly after the last publication instant.
    """

    def __init__(self, intervals_s: dict[int, float | None]):
        self._default = dict(intervals_s)
        self._interval = dict(intervals_s)
        self._next_due = dict.fromkeys(intervals_s, 0.0)
        self._last_t: float | None = None

    @staticmethod
    def _first_multiple_after(t_s: float, interval_s: float) -> float:
        return (math.floor(t_s / interval_s + TIME_EPS_S) + 1) * interval_s

    def due(self, t_s: float) -> list[int]:
        """The streams to publish at t_s, in :data:`STREAM_ORDER`; advances their schedule."""
        out = []
        for m in STREAM_ORDER:
            interval = self._interval[m]
            if interval is not None and t_s >= self._next_due[m] - TIME_EPS_S:
                out.append(m)
                self._next_due[m] = self._first_multiple_after(t_s, interval)
        self._last_t = t_s
        return out

    def interval_s(self, msg_id: int) -> float | None:
        return self._interval[msg_id]

    def set_interval(self, msg_id: int, interval_s: float | None) -> None:
        """Publish ``msg_id`` every ``interval_s`` from now on (None: stop publishing it)."""
        self._interval[msg_id] = interval_s
        if interval_s is not None:
            self._next_due[msg_id] = (0.0 if self._last_t is None
                                      else self._first_multiple_after(self._last_t, interval_s))

    def reset(self, msg_id: int) -> None:
        self.set_interval(msg_id, self._default[msg_id])


class TruthWriter:
    """The truth CSV (:data:`TRUTH_COLUMNS`), floats at full precision, flushed ≥ 1/s."""

    FLUSH_EVERY_S = 1.0

    def __init__(self, path: str, plant: Plant | None = None):
        self._plant = plant
        self._file: IO[str] = open(path, "w", newline="", encoding="utf-8")
        self._csv = csv.writer(self._file)
        self._csv.writerow(TRUTH_COLUMNS)
        self._flushed = time.monotonic()
        self._dirty = True

    def row(self, t_s: float, x: PlantState, tau: Vec3) -> None:
        # csv writes floats with repr: full precision
        vc = self._plant.current_at(t_s) if self._plant is not None else (math.nan, math.nan)
        self._csv.writerow([time_boot_ms(t_s), t_s, *x, *tau, *vc])
        self._dirty = True
        self.flush_if_due()

    def flush_if_due(self) -> None:
        """Flush rows written more than FLUSH_EVERY_S ago (also called while waiting)."""
        now = time.monotonic()
        if self._dirty and now - self._flushed >= self.FLUSH_EVERY_S:
            self._file.flush()
            self._flushed, self._dirty = now, False

    def close(self) -> None:
        self._file.close()


@dataclass
class Counters:
    """What happened on the link, for the summary line."""

    accepted: Counter[str] = field(default_factory=Counter)   # setpoints, per message type
    rejected: Counter[str] = field(default_factory=Counter)   # inputs, per reason
    clipped: int = 0
    setpoints_lost: int = 0      # by the setpoint link model
    setpoints_superseded: int = 0  # arrived but never applied: a newer one was taken
    telemetry_sent: int = 0
    telemetry_lost: int = 0      # by the telemetry link model
    telemetry_withheld: int = 0  # by an injected outage
    late_answers: int = 0        # lockstep: no answer within answer_timeout_s
    setpoint_timeouts: int = 0   # times the setpoint in force went stale
    max_lag_s: float = 0.0       # realtime: worst wall-clock lag behind the schedule

    def summary(self) -> str:
        def fmt(c: Counter[str]) -> str:
            return ", ".join(f"{k}={v}" for k, v in sorted(c.items())) or "none"

        return (f"setpoints accepted: {fmt(self.accepted)} ({self.clipped} clipped, "
                f"{self.setpoints_lost} lost on the link, {self.setpoints_superseded} "
                f"superseded); "
                f"rejected: {fmt(self.rejected)}; late answers: {self.late_answers}; "
                f"setpoint timeouts: {self.setpoint_timeouts}; telemetry: "
                f"{self.telemetry_sent} sent, {self.telemetry_lost} lost on the link, "
                f"{self.telemetry_withheld} withheld by an outage")


def _readable(fd: int, timeout_s: float) -> bool:
    return bool(select.select([fd], [], [], max(0.0, timeout_s))[0])


def _bad_data_reason(msg: Message) -> str:
    """The counter key of an unparsable packet: a failed MAVLink 2 signature or other."""
    return "bad_signature" if "signature" in (getattr(msg, "reason", "") or "") else "bad_data"


def _bound_address(conn: mavutil.mavfile) -> str:
    """host:port the connection is bound to (the OS's choice for port 0), if a socket."""
    for sock in (getattr(conn, "listen", None), getattr(conn, "port", None)):
        if isinstance(sock, socket.socket):
            host, port = sock.getsockname()[:2]
            return f"{host}:{port}"
    return str(conn.address)


class _Endpoint:
    """The vessel on the link: plant state, wrench in force, streams, link and sensor models.

    One instance serves one run; the two ``run_*`` methods are the time modes.
    """

    def __init__(self, conn: mavutil.mavfile, config: Config, settings: PlantSettings,
                 truth: TruthWriter | None, log: Callable[[str], None],
                 stop: threading.Event):
        scenario = config.scenario
        self.conn, self.config, self.settings = conn, config, settings
        self.truth, self.log, self.stop = truth, log, stop
        self.plant = scenario.plant
        self.x: PlantState = tuple(scenario.initial_plant_state)
        self.tau: Vec3 = (0.0, 0.0, 0.0)
        # Independent streams, so e.g. enabling loss does not change the sensor noise.
        sensor_rng, telemetry_rng, setpoint_rng = (
            np.random.default_rng(s) for s in np.random.SeedSequence(settings.seed).spawn(3))
        self.sensors = Sensors(self.plant, settings.noise, sensor_rng)
        # per send time: [state messages sent, delivered, any lost] (see publish)
        self._in_flight: dict[float, list] = {}
        self.telemetry_link: DelayLine[tuple[int, float, Message]] = DelayLine(
            settings.telemetry_link, telemetry_rng)
        self.setpoint_link: DelayLine[Setpoint] = DelayLine(settings.setpoint_link,
                                                            setpoint_rng)
        self.schedule = StreamSchedule(settings.stream_intervals_s())
        self.counters = Counters()
        self.setpoint: Setpoint | None = None   # in force
        self.setpoint_order = -1                # its send order on the setpoint link
        self.setpoint_since_s = 0.0             # its arrival time (sim)
        self.timed_out = False
        self.t_s = 0.0
        self.steps = 0
        self._fixes: list[tuple[float, SensorReading]] = []  # GNSS fixes not yet available
        self._fix_due = 0.0
        self._fix_sent: dict[int, float] = {}  # position stream → stamp of its last fix
        self._latest_fix: tuple[float, SensorReading] | None = None
        self.missions = _mission_server(config, settings, log)  # issue 13

    # -- receiving ----------------------------------------------------------------------

    def wait_for_peer(self) -> bool:
        """Block until a first valid message arrives (sim time 0); False on timeout/stop."""
        deadline = time.monotonic() + self.settings.connect_timeout_s
        while not self.stop.is_set():
            msg = self.conn.recv_msg()
            if msg is not None:
                if msg.get_type() == "BAD_DATA":
                    self.counters.rejected[_bad_data_reason(msg)] += 1
                    continue
                self.log(f"plant: first message from {msg.get_srcSystem()}/"
                         f"{msg.get_srcComponent()} ({msg.get_type()}); sim time starts")
                self.handle(msg, 0.0)
                return True
            remaining = deadline - time.monotonic()
            if remaining <= 0.0:
                return False
            _readable(self.conn.fd, min(remaining, POLL_S))
        return False

    def drain(self, t_s: float) -> None:
        """Handle everything already received (non-blocking)."""
        while True:
            msg = self.conn.recv_msg()
            if msg is not None:
                self.handle(msg, t_s)
            elif not _readable(self.conn.fd, 0.0):
                return

    def handle(self, msg: Message, t_s: float) -> Setpoint | None:
        """Count and act on one received message; return it decoded if an accepted setpoint.

        An accepted setpoint is put on the setpoint link at ``t_s`` (it may be lost there).
        """
        typ = msg.get_type()
        if typ == "BAD_DATA":
            self.counters.rejected[_bad_data_reason(msg)] += 1
            return None
        if typ == "COMMAND_LONG":
            self._command(msg)
            return None
        if typ.startswith("MISSION_"):  # the mission store: sim/mission_server.py
            for m in self.missions.handle(msg, time.monotonic()):
                self.conn.mav.send(m)
            return None
        try:
            sp = decode_setpoint(msg, system_id=self.settings.system_id,
                                 component_id=self.settings.component_id, rc=self.config.rc)
        except Rejected as exc:
            self.counters.rejected[exc.reason] += 1
            return None
        if sp is None:
            return None
        self.counters.accepted[typ] += 1
        self.counters.clipped += sp.clipped
        if not self.setpoint_link.send(sp, t_s):
            self.counters.setpoints_lost += 1
        return sp

    def _command(self, msg: Message) -> None:
        if msg.target_system not in (self.settings.system_id, 0):
            self.counters.rejected["command_wrong_target"] += 1
            return
        if msg.command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
            result = self._set_message_interval(msg.param1, msg.param2)
        else:
            result = mavlink.MAV_RESULT_UNSUPPORTED
        self.conn.mav.command_ack_send(msg.command, result, progress=0, result_param2=0,
                                       target_system=msg.get_srcSystem(),
                                       target_component=msg.get_srcComponent())

    def _set_message_interval(self, param1: float, param2: float) -> int:
        """MAV_CMD_SET_MESSAGE_INTERVAL: param1 message id, param2 µs (>0 set, −1 off, 0
        default). Returns the MAV_RESULT."""
        if not (math.isfinite(param1) and math.isfinite(param2)) or param1 != int(param1):
            return mavlink.MAV_RESULT_DENIED
        msg_id = int(param1)
        if msg_id not in STREAM_ORDER:
            return mavlink.MAV_RESULT_DENIED
        if param2 > 0.0:
            self.schedule.set_interval(msg_id, param2 * 1e-6)
        elif param2 == -1.0:
            self.schedule.set_interval(msg_id, None)
        elif param2 == 0.0:
            self.schedule.reset(msg_id)
        else:
            return mavlink.MAV_RESULT_DENIED
        interval = self.schedule.interval_s(msg_id)
        name = mavlink.mavlink_map[msg_id].msgname
        self.log(f"plant: t={self.t_s:.3f} s: {name} "
                 + ("off" if interval is None else f"every {interval:g} s"))
        return mavlink.MAV_RESULT_ACCEPTED

    def await_answer(self, t_s: float, stamps_usec: set[int]) -> None:
        """Lockstep: handle messages until the setpoint answering this step's telemetry.

        SET_ACTUATOR_CONTROL_TARGET answers when it carries the stamp of a state message
        delivered in this step; the other setpoints carry no stamp, so the first one
        received after the telemetry answers. Gives up after answer_timeout_s (wall).
        """
        deadline = time.monotonic() + self.settings.answer_timeout_s
        while not self.stop.is_set():
            msg = self.conn.recv_msg()
            if msg is not None:
                sp = self.handle(msg, t_s)
                if sp is not None and (sp.time_usec is None or sp.time_usec in stamps_usec):
                    return
            remaining = deadline - time.monotonic()
            if remaining <= 0.0:
                self.counters.late_answers += 1
                return
            if msg is None:
                _readable(self.conn.fd, min(remaining, POLL_S))
                self._idle()

    # -- the vessel ---------------------------------------------------------------------

    def apply_setpoint(self, t_s: float) -> None:
        """Take the newest setpoint that has arrived by t_s; zero thrust once it is stale."""
        arrived = self.setpoint_link.arrived(t_s)
        if arrived:
            arrival_s, order, sp = max(arrived, key=lambda a: a[1])
            taken = order > self.setpoint_order  # else reordered behind the one in force
            if taken:
                self.setpoint, self.setpoint_order, self.setpoint_since_s = sp, order, arrival_s
                if self.timed_out:
                    self.timed_out = False
                    self.log(f"plant: t={t_s:.3f} s: setpoints resumed")
            self.counters.setpoints_superseded += len(arrived) - taken
        if self.setpoint is None:
            self.tau = (0.0, 0.0, 0.0)
            return
        age_s = t_s - self.setpoint_since_s
        if age_s > self.settings.setpoint_timeout_s + TIME_EPS_S:
            if not self.timed_out:
                self.timed_out = True
                self.counters.setpoint_timeouts += 1
                self.log(f"plant: t={t_s:.3f} s: no setpoint for {age_s:.3f} s "
                         f"(timeout {self.settings.setpoint_timeout_s:g} s): zero thrust")
            self.tau = (0.0, 0.0, 0.0)
        else:
            self.tau = wrench_from_normalised(self.setpoint.tau_norm,
                                              self.config.scenario.model.tau_max)

    def publish(self, t_s: float) -> tuple[bool, set[int]]:
        """Put the telemetry due at t_s on the telemetry link and send what has arrived.

        Returns whether a state stream was due at t_s, and the stamps (µs) of the states
        that became complete now: every state message (attitude, local position, water
        velocity) sent at one instant delivered, none lost. Only such a state can be
        answered, so lockstep waits for an answer only then. Stamps are ``time_usec``
        and ``time_boot_ms`` × 1000, so an answer stamped from either field matches.
        """
        for m in self.missions.tick(time.monotonic()):  # MISSION_CURRENT, upload retries
            self.conn.mav.send(m)
        due = self.schedule.due(t_s)
        if due and self.settings.in_outage(t_s):  # injected outage: nothing leaves
            self.counters.telemetry_withheld += len(due)
            due = []
        gnss = self.settings.gnss_hz > 0.0
        fix_now = gnss and t_s >= self._fix_due - TIME_EPS_S
        state_due = any(m in STATE_STREAMS for m in due)
        reading = self.sensors.read(self.x, t_s) if state_due or fix_now else None
        if fix_now:
            self._fixes.append((t_s, reading))
            self._fix_due = StreamSchedule._first_multiple_after(t_s, 1.0 / self.settings.gnss_hz)
        fix = None
        while self._fixes and self._fixes[0][0] + self.settings.gnss_latency_s <= t_s + TIME_EPS_S:
            fix = self._fixes.pop(0)  # the newest fix available by now
        for m in due:
            stamp, rd = t_s, reading
            if gnss and m in (LOCAL_POSITION_NED, GLOBAL_POSITION_INT):
                latest = fix if fix is not None else self._latest_fix
                if latest is None or self._fix_sent.get(m) == latest[0]:
                    continue  # no new fix for this stream
                stamp, rd = latest
                self._fix_sent[m] = stamp
            msg = telemetry_message(m, stamp, rd, self.config.origin or DEFAULT_ORIGIN)
            self.counters.telemetry_sent += 1
            delivered = self.telemetry_link.send((m, t_s, msg), t_s)
            if not delivered:
                self.counters.telemetry_lost += 1
            if m in ANSWERED_STREAMS:
                group = self._in_flight.setdefault(t_s, [0, 0, False])
                group[0] += 1
                group[2] |= not delivered
        if fix is not None:
            self._latest_fix = fix
        stamps: set[int] = set()
        for _, _, (m, sent_s, msg) in self.telemetry_link.arrived(t_s):
            self.conn.mav.send(msg)
            group = self._in_flight.get(sent_s)
            if m in ANSWERED_STREAMS and group is not None:
                group[1] += 1
                if group[1] == group[0] and not group[2]:
                    stamps.update((time_usec(sent_s), time_boot_ms(sent_s) * 1000))
        for sent_s in [k for k, g in self._in_flight.items() if g[2] or g[1] == g[0]]:
            del self._in_flight[sent_s]
        return state_due, stamps

    def write_truth(self, t_s: float) -> None:
        if self.truth is not None:
            self.truth.row(t_s, self.x, self.tau)

    def _idle(self) -> None:
        """Housekeeping during long wall-clock waits."""
        if self.truth is not None:
            self.truth.flush_if_due()

    # -- the time modes -----------------------------------------------------------------

    def run_lockstep(self, duration_s: float) -> None:
        """Per control step: publish, await the answer, apply, record, integrate."""
        scenario = self.config.scenario
        n_sub = scenario.plant_steps_per_control
        dt_c = 1.0 / scenario.control_rate_hz   # the same expressions as sim.runner,
        dt_p = dt_c / n_sub                     # so the arithmetic is bit-identical
        n_steps = round(duration_s * scenario.control_rate_hz)
        for k in range(n_steps + 1):
            if self.stop.is_set():
                return
            t = self.t_s = k * dt_c
            self.drain(t)  # what arrived before this step's telemetry answers nothing here
            _, stamps = self.publish(t)
            if stamps:
                self.await_answer(t, stamps)
            self.apply_setpoint(t)
            self.write_truth(t)
            self.steps += 1
            if k == n_steps:
                return
            for i in range(n_sub):
                self.x = self.plant.rk4_step(self.x, self.tau, dt_p, t + i * dt_p)

    def run_realtime(self, duration_s: float, speedup: float) -> None:
        """Per plant step: receive, apply, publish, integrate; paced by the wall clock."""
        scenario = self.config.scenario
        dt_p = (1.0 / scenario.control_rate_hz) / scenario.plant_steps_per_control
        n_steps = round(duration_s / dt_p)
        wall0 = time.monotonic()
        for j in range(n_steps + 1):
            if self.stop.is_set():
                return
            t = self.t_s = j * dt_p
            self.drain(t)
            self.apply_setpoint(t)
            state_due, _ = self.publish(t)
            if state_due:
                self.write_truth(t)
            self.steps += 1
            if j == n_steps:
                return
            self.x = self.plant.rk4_step(self.x, self.tau, dt_p, t)
            tick = wall0 + (j + 1) * dt_p / speedup  # against the start: no drift
            lag = time.monotonic() - tick
            self.counters.max_lag_s = max(self.counters.max_lag_s, lag)
            while (wait := tick - time.monotonic()) > 0.0 and not self.stop.is_set():
                self.stop.wait(min(wait, POLL_S))
                self._idle()


def _mission_server(config: Config, settings: PlantSettings, log):
    """The vehicle's mission store, holding the scenario's mission file if it has one."""
    from sim.wire.mission import read_mission_file

    from .mission_server import MissionServer

    server = MissionServer(settings.system_id, settings.component_id, log)
    file = getattr(config.scenario.controller.path, "mission_file", None)
    if file:
        server.preload(read_mission_file(file), config.origin or DEFAULT_ORIGIN)
    return server


# ---- the entry point --------------------------------------------------------------------


def _print_ready(line: str) -> None:
    print(line, flush=True)


def _log_stderr(line: str) -> None:
    print(line, file=sys.stderr, flush=True)


def run_plant(*, config: Config, listen: str, time_mode: str = TimeMode.LOCKSTEP,
              speedup: float = 1.0, duration_s: float | None = None,
              truth_csv: str | None = None, ready: Callable[[str], None] = _print_ready,
              log: Callable[[str], None] = _log_stderr,
              stop: threading.Event | None = None, signing_key: bytes | None = None) -> int:
    """Run the plant as a MAVLink vehicle on ``listen`` until ``duration_s`` of sim time.

    ``listen`` is a pymavlink connection string (``udpin:127.0.0.1:0`` lets the OS pick
    the port); once open, ``ready("READY host:port")`` tells the caller where. Returns 0
    at the end or when ``stop`` is set, 1 if no peer speaks within connect_timeout_s or
    the link or truth CSV cannot be opened, 2 for bad settings (each reported as one
    ``log`` line). With ``signing_key`` (32 bytes, see ``sim.wire.signing``) everything
    sent is signed and unsigned or badly signed packets are rejected (``bad_signature``).
    """
    try:
        settings = plant_settings(config)
        mode = TimeMode(time_mode)
        duration = config.scenario.duration_s if duration_s is None else float(duration_s)
        if not (math.isfinite(duration) and duration > 0.0):
            raise ValueError(f"duration must be a positive number of seconds, got {duration}")
        if not (math.isfinite(speedup) and speedup > 0.0):
            raise ValueError(f"speedup must be a positive number, got {speedup}")
    except ConfigError as exc:
        log(str(exc))
        return 2
    except ValueError as exc:
        log(f"plant: {exc}")
        return 2
    stop = stop if stop is not None else threading.Event()
    try:
        truth = TruthWriter(truth_csv, config.scenario.plant) if truth_csv else None
    except OSError as exc:
        log(f"plant: cannot write {truth_csv}: {exc.strerror or exc}")
        return 1
    try:
        try:
            conn = mavutil.mavlink_connection(listen, source_system=settings.system_id,
                                              source_component=settings.component_id)
        # mavutil raises OSError, ValueError, serial.SerialException, … depending on the
        # kind of link; to the user each means "fix --listen": usage error, status 2
        except Exception as exc:
            log(f"plant: cannot open link {listen!r}: {exc}")
            return 2
        try:
            if signing_key is not None:
                signing.enable(conn, signing_key)
            ready(f"READY {_bound_address(conn)}")
            endpoint = _Endpoint(conn, config, settings, truth, log, stop)
            if not endpoint.wait_for_peer():
                if stop.is_set():
                    return 0
                log(f"plant: no message on {listen} within "
                    f"{settings.connect_timeout_s:g} s; giving up")
                return 1
            wall0 = time.monotonic()
            if mode is TimeMode.LOCKSTEP:
                endpoint.run_lockstep(duration)
            else:
                endpoint.run_realtime(duration, speedup)
            wall = time.monotonic() - wall0
            c = endpoint.counters
            pace = (f"{endpoint.steps / wall:.0f} steps/s" if wall > 0 else "")
            lag = f", worst lag {c.max_lag_s:.3f} s" if mode is TimeMode.REALTIME else ""
            log(f"plant: {mode.value} {'stopped' if stop.is_set() else 'finished'} at "
                f"t={endpoint.t_s:.3f} s after {endpoint.steps} steps in {wall:.2f} s wall "
                f"({pace}{lag}); {c.summary()}")
            return 0
        finally:
            conn.close()
    finally:
        if truth is not None:
            truth.close()
