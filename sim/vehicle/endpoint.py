"""The vessel on the link: plant state, wrench in force, streams, link and sensor models.

:class:`Endpoint` receives and acts on the peer's messages (setpoints through the
encoder table ``sim.wire.codecs.SETPOINT_CODECS``, commands and parameters through
``sim.vehicle.services``, missions through ``sim.mission_server``), applies the newest
setpoint, and publishes the telemetry due. The loops that drive it in simulated time are
``sim.vehicle.timemodes``; opening the link and the exit codes are ``sim.vehicle.run``.
"""

from __future__ import annotations

import math
import select
import socket
import threading
import time
from collections import Counter, deque
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from sim.config import DEFAULT_ORIGIN, Config
from sim.plant import PlantState
from sim.plant_config import PlantSettings
from sim.sensors import SensorReading, Sensors
from sim.wire.codecs import (
    SETPOINT_TYPES,
    Rejected,
    Setpoint,
    decode_setpoint,
    wrench_from_normalised,
)
from sim.wire.frames import Batch, decode_frame, split_frames
from sim.wire.mav import mavlink, mavutil

from .clock import TIME_EPS_S, time_boot_ms, time_usec
from .link import DelayLine
from .services import VehicleServices
from .streams import (
    ANSWERED_STREAMS,
    GLOBAL_POSITION_INT,
    LOCAL_POSITION_NED,
    STATE_STREAMS,
    StreamSchedule,
    first_multiple_after,
)
from .telemetry import heartbeat, telemetry_message
from .truth import TruthWriter

Vec3 = tuple[float, float, float]
Message = mavlink.MAVLink_message
#: what an injected GNSS outage withholds (plant.gnss_outage_*)
POSITION_STREAMS = frozenset({LOCAL_POSITION_NED, GLOBAL_POSITION_INT})

#: Longest single wall-clock wait, so a ``stop`` request is seen promptly.
POLL_S = 0.1
#: what the services answer (sim/vehicle/services.py)
PARAM_TYPES = frozenset({"PARAM_REQUEST_LIST", "PARAM_REQUEST_READ", "PARAM_SET"})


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


def readable(fd: int, timeout_s: float) -> bool:
    return bool(select.select([fd], [], [], max(0.0, timeout_s))[0])


def bad_data_reason(msg: Message) -> str:
    """The counter key of an unparsable packet: a failed MAVLink 2 signature or other."""
    return "bad_signature" if "signature" in (getattr(msg, "reason", "") or "") else "bad_data"


def speaks_first(conn: mavutil.mavfile) -> bool:
    """Whether the link has a peer address before anything is received (``udpout:``,
    ``tcp:``): a vehicle there sends its heartbeat at once, as one pointed at a GCS."""
    if isinstance(conn, mavutil.mavudp):
        return not conn.udp_server  # udpout and udpbcast
    return isinstance(conn, mavutil.mavtcp)


def bound_address(conn: mavutil.mavfile) -> str:
    """host:port where the link can be reached (the OS's choice for port 0).

    A ``udpout:`` socket is bound only by its first send (call this after one): its
    host is then the wildcard, so the address of the interface that routes to the
    peer is named instead.
    """
    for sock in (getattr(conn, "listen", None), getattr(conn, "port", None)):
        if isinstance(sock, socket.socket):
            try:
                host, port = sock.getsockname()[:2]
            except OSError:
                continue
            dest = getattr(conn, "destination_addr", None)
            if host in ("0.0.0.0", "::") and dest and not getattr(conn, "udp_server", True):
                probe = socket.socket(sock.family, socket.SOCK_DGRAM)
                try:
                    probe.connect(dest)
                    host = probe.getsockname()[0]
                except OSError:
                    pass
                finally:
                    probe.close()
            return f"{host}:{port}"
    return str(conn.address)


class Endpoint:
    """One instance serves one run; ``sim.vehicle.timemodes`` drives it."""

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
        self._ignored_senders: set[int] = set()  # systems whose setpoints were ignored
        self._bad_signature_said = False
        self.missions = _mission_server(config, settings, log)  # issue 13
        # UDP: datagrams read here, each parsed on its own (sim.wire.frames, as the
        # bridge's receive path); other links: pymavlink's reader
        self._udp = isinstance(conn, mavutil.mavudp)
        self._inbox: deque = deque()
        self.services = VehicleServices(
            system_id=settings.system_id, component_id=settings.component_id,
            gcs_system_id=settings.gcs_system_id, schedule=self.schedule, log=log,
            now=lambda: self.t_s, home=config.origin or DEFAULT_ORIGIN)

    def send(self, msgs) -> None:
        if msgs:
            with self.batch():
                for m in msgs:
                    self.conn.mav.send(m)

    def batch(self) -> Batch:
        """``with ep.batch():`` what is sent in the block leaves in as few datagrams as fit."""
        return Batch(self.conn.mav, self.conn.write)

    # -- receiving ----------------------------------------------------------------------

    def wait_for_peer(self) -> bool:
        """Block until a first valid message arrives (sim time 0); False on timeout/stop.

        On a link with a peer address (``speaks_first``) the plant sends its heartbeat
        every 1 / heartbeat_hz s (wall clock) meanwhile, as a vehicle does.
        """
        deadline = time.monotonic() + self.settings.connect_timeout_s
        beat_s = 1.0 / self.settings.heartbeat_hz if self.settings.heartbeat_hz > 0 else None
        next_beat = time.monotonic() if beat_s is not None and speaks_first(self.conn) \
            else math.inf
        while not self.stop.is_set():
            if time.monotonic() >= next_beat:
                self.conn.mav.send(heartbeat())
                next_beat += beat_s
            msg = self.recv()
            if msg is not None:
                if msg.get_type() == "BAD_DATA":
                    self._bad_data(msg)
                    continue
                self.log(f"plant: first message from {msg.get_srcSystem()}/"
                         f"{msg.get_srcComponent()} ({msg.get_type()}); sim time starts")
                self.handle(msg, 0.0)
                return True
            remaining = deadline - time.monotonic()
            if remaining <= 0.0:
                return False
            readable(self.conn.fd, min(remaining, POLL_S, max(0.0, next_beat
                                                                - time.monotonic())))
        return False

    def recv(self) -> Message | None:
        """The next message received (BAD_DATA for a bad frame), None if none is waiting.

        On UDP each datagram is cut into frames on the header's length field and each
        frame decoded on its own by :func:`sim.wire.frames.decode_frame` (pymavlink's CRC
        and classes; signatures by pymavlink), as the bridge reads; a frame announced
        past the datagram's end is BAD_DATA, never joined to the next datagram."""
        if not self._udp:
            return self.conn.recv_msg()
        if not self._inbox:
            self._read_datagrams()
        return self._inbox.popleft() if self._inbox else None

    def _read_datagrams(self) -> None:
        """Read datagrams until one yields a message or none is waiting."""
        conn, inbox, dialect = self.conn, self._inbox, mavlink.mavlink_map
        while not inbox:
            data = conn.recv()  # pymavlink's: recvfrom and the reply address; "" if none
            if not data:
                return
            for j, size in split_frames(data):
                if size is None:
                    inbox.append(mavlink.MAVLink_bad_data(data[j:], "truncated frame"))
                    break
                if data[j] == 0xFD:
                    if data[j + 2] & ~0x01:
                        inbox.append(mavlink.MAVLink_bad_data(data[j:j + size],
                                                              "invalid incompat_flags"))
                        continue
                    msgid = data[j + 7] | data[j + 8] << 8 | data[j + 9] << 16
                else:
                    msgid = data[j + 5]
                if msgid not in dialect:
                    continue  # nothing the vehicle knows
                try:
                    inbox.append(decode_frame(conn.mav, data, j, size, msgid))
                except mavlink.MAVError as exc:
                    inbox.append(mavlink.MAVLink_bad_data(
                        data[j:j + size], str(getattr(exc, "message", exc))))

    def drain(self, t_s: float) -> None:
        """Handle everything already received (non-blocking)."""
        while True:
            msg = self.recv()
            if msg is not None:
                self.handle(msg, t_s)
            elif self._udp or not readable(self.conn.fd, 0.0):
                return

    def _bad_data(self, msg: Message) -> None:
        reason = bad_data_reason(msg)
        self.counters.rejected[reason] += 1
        if reason == "bad_signature" and not self._bad_signature_said:
            self._bad_signature_said = True
            self.log("plant: a packet with a bad signature (a different signing key, or "
                     "none): ignored, as every such packet will be")

    def handle(self, msg: Message, t_s: float) -> Setpoint | None:
        """Count and act on one received message; return it decoded if an accepted setpoint.

        An accepted setpoint is put on the setpoint link at ``t_s`` (it may be lost there).
        """
        typ = msg.get_type()
        if typ == "BAD_DATA":
            self._bad_data(msg)
            return None
        if typ == "COMMAND_LONG":
            if msg.target_system not in (self.settings.system_id, 0):
                self.counters.rejected["command_wrong_target"] += 1
            else:
                self.send(self.services.command(msg))
            return None
        if typ in PARAM_TYPES:
            if msg.target_system in (self.settings.system_id, 0):
                self.send(self.services.param(msg))
            return None
        if typ.startswith("MISSION_"):  # the mission store: sim/mission_server.py
            self.send(self.missions.handle(msg, time.monotonic()))
            return None
        if typ in SETPOINT_TYPES and msg.get_srcSystem() != self.settings.gcs_system_id:
            self._not_from_gcs(msg)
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

    def _not_from_gcs(self, msg: Message) -> None:
        """A setpoint from a system other than the GCS: ignored, as ArduPilot does."""
        self.counters.rejected["not_from_gcs"] += 1
        src = msg.get_srcSystem()
        if src not in self._ignored_senders:
            self._ignored_senders.add(src)
            self.log(f"plant: t={self.t_s:.3f} s: ignoring {msg.get_type()} from system "
                     f"{src}: setpoints are taken only from the ground station, system "
                     f"{self.settings.gcs_system_id} ([plant] gcs_system_id, as ArduPilot's "
                     "MAV_GCS_SYSID)")

    def await_answer(self, t_s: float, stamps_usec: set[int]) -> None:
        """Lockstep: handle messages until the setpoint answering this step's telemetry.

        SET_ACTUATOR_CONTROL_TARGET answers when it carries the stamp of a state message
        delivered in this step; the other setpoints carry no stamp, so the first one
        received after the telemetry answers. Gives up after answer_timeout_s (wall).
        """
        deadline = time.monotonic() + self.settings.answer_timeout_s
        while not self.stop.is_set():
            msg = self.recv()
            if msg is not None:
                sp = self.handle(msg, t_s)
                if sp is not None and (sp.time_usec is None or sp.time_usec in stamps_usec):
                    return
            remaining = deadline - time.monotonic()
            if remaining <= 0.0:
                self.counters.late_answers += 1
                return
            if msg is None:
                readable(self.conn.fd, min(remaining, POLL_S))
                self.idle()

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
        self.send(self.missions.tick(time.monotonic()))  # MISSION_CURRENT, upload retries
        due = self.schedule.due(t_s)
        if due and self.settings.in_outage(t_s):  # injected outage: nothing leaves
            self.counters.telemetry_withheld += len(due)
            due = []
        no_fix = bool(due) and self.settings.in_gnss_outage(t_s)  # injected GNSS loss
        if no_fix:
            withheld = [m for m in due if m in POSITION_STREAMS]
            self.counters.telemetry_withheld += len(withheld)
            due = [m for m in due if m not in POSITION_STREAMS]
        gnss = self.settings.gnss_hz > 0.0
        fix_now = gnss and t_s >= self._fix_due - TIME_EPS_S
        state_due = any(m in STATE_STREAMS for m in due)
        reading = self.sensors.read(self.x, t_s) if state_due or fix_now else None
        if fix_now:
            self._fixes.append((t_s, reading))
            self._fix_due = first_multiple_after(t_s, 1.0 / self.settings.gnss_hz)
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
                group[2] |= not delivered or no_fix  # no position: nothing to answer
        if fix is not None:
            self._latest_fix = fix
        stamps: set[int] = set()
        with self.batch():  # the step's telemetry in one datagram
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

    def idle(self) -> None:
        """Housekeeping during long wall-clock waits."""
        if self.truth is not None:
            self.truth.flush_if_due()


def _mission_server(config: Config, settings: PlantSettings, log):
    """The vehicle's mission store, holding the scenario's mission file if it has one."""
    from sim.mission_server import MissionServer
    from sim.wire.mission import read_mission_file

    server = MissionServer(settings.system_id, settings.component_id, log)
    file = getattr(config.scenario.controller.path, "mission_file", None)
    if file:
        server.preload(read_mission_file(file), config.origin or DEFAULT_ORIGIN)
    return server
