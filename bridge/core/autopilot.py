"""The vehicle as a companion computer sees it: who it is, whether we may command it.

:class:`VehicleSupervisor` is a small state machine, free of sockets and clocks like
:class:`bridge.core.bridge.BridgeCore`, which owns one. It is fed the vehicle's HEARTBEAT,
AUTOPILOT_VERSION, COMMAND_ACK, PARAM_VALUE and SERVO_OUTPUT_RAW messages with the
caller's wall clock ``now``, returns the messages to send, and keeps one flag,
:attr:`VehicleSupervisor.may_command`, that the core obeys.

- **Identification**: the autopilot and vehicle type from the first HEARTBEAT, the
  firmware version from AUTOPILOT_VERSION (asked for with MAV_CMD_REQUEST_MESSAGE),
  the ground station id the vehicle takes manual input from (parameter
  ``MAV_GCS_SYSID``, ``SYSID_MYGCS`` before ArduPilot 4.7).
- **The operator gate** (only for ArduPilot, ``autopilot == MAV_AUTOPILOT_ARDUPILOTMEGA``):
  we command only while the vehicle is armed and in the manual mode. By default the
  bridge never arms and never changes the mode; it says what it waits for.
  ``arm=True`` / ``mode="MANUAL"`` opt in to doing it, once, at the start: when the
  operator later disarms or changes the mode the bridge stops commanding and waits for
  the hand-back; it does not fight the operator. Other autopilots (the bundled plant
  says MAV_AUTOPILOT_GENERIC) have no gate: ``may_command`` is always true.
- **Ignored setpoints**: while engaged and commanding at least ``IGNORED_MIN_COMMAND``
  of full scale on some axis, SERVO_OUTPUT_RAW is watched; if no output leaves neutral
  for ``ignored_after_s`` of vehicle time, the vehicle ignores us (usually: we do not
  send with its GCS system id), and we say so.
- **Streams**: the rate at which each requested stream actually arrives is measured
  over vehicle heartbeats (1 Hz of vehicle time, so the check holds at any SITL
  speedup); a stream below half its requested rate is asked for again the old way,
  REQUEST_DATA_STREAM for ArduPilot's stream group holding it (the counting is
  :class:`bridge.core.rates.RateWindow`, as for the core's wall-clock re-assertion).
- **The vehicle's clock while not commanding**: at each vehicle heartbeat while not
  engaged (disarmed, another mode), SYSTEM_TIME is asked for (MAV_CMD_REQUEST_MESSAGE):
  ArduPilot boots disarmed and streams nothing until asked, so a reboot shows at the new
  boot's first heartbeat as its clock far behind the streams' timeline (the core's
  :class:`bridge.core.bridge.TelemetryAssembler` takes it as evidence on a stream of its
  own, confirmed by the streams asked for again at once).
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass

from bridge.core.rates import RateWindow
from sim.wire.codecs import statustext
from sim.wire.mav import mavlink

#: ArduPilot's custom_mode numbers, by vehicle (ArduSub/mode.h, Rover/mode.h).
SUB_MODES = {"STABILIZE": 0, "ACRO": 1, "ALT_HOLD": 2, "AUTO": 3, "GUIDED": 4,
             "CIRCLE": 7, "SURFACE": 9, "POSHOLD": 16, "MANUAL": 19, "MOTOR_DETECT": 20,
             "SURFTRAK": 21}
ROVER_MODES = {"MANUAL": 0, "ACRO": 1, "STEERING": 3, "HOLD": 4, "LOITER": 5, "FOLLOW": 6,
               "SIMPLE": 7, "DOCK": 8, "CIRCLE": 9, "AUTO": 10, "RTL": 11, "SMART_RTL": 12,
               "GUIDED": 15, "INITIALISING": 16}
MODE_NAMES = frozenset(SUB_MODES) | frozenset(ROVER_MODES)
#: the mode the bridge waits for unless told otherwise: pilot input straight to the mixer
MANUAL = "MANUAL"

#: ArduPilot's legacy stream groups (GCS_Common ap_message lists), for the fallback
STREAM_GROUP = {
    "ATTITUDE": mavlink.MAV_DATA_STREAM_EXTRA1,
    "SIMSTATE": mavlink.MAV_DATA_STREAM_EXTRA1,
    "LOCAL_POSITION_NED": mavlink.MAV_DATA_STREAM_POSITION,
    "GLOBAL_POSITION_INT": mavlink.MAV_DATA_STREAM_POSITION,
    "SERVO_OUTPUT_RAW": mavlink.MAV_DATA_STREAM_RC_CHANNELS,
}

IGNORED_MIN_COMMAND = 0.1   # normalised setpoint magnitude that must move some output
SERVO_NEUTRAL_US = 1500
SERVO_MOVED_US = 8          # an output this far from neutral has moved
SERVO_MONITOR_HZ = 5.0
#: the GNSS fix and the EKF's verdict, asked for with the identification (core/navigation.py)
NAVIGATION_STREAMS = ((mavlink.MAVLINK_MSG_ID_GPS_RAW_INT, 5.0),
                      (mavlink.MAVLINK_MSG_ID_EKF_STATUS_REPORT, 5.0))
RATE_WINDOW_BEATS = 3       # vehicle heartbeats (≈ s of vehicle time) per rate check
RATE_MIN_FRACTION = 0.5
REHEARD_AFTER_S = 3.0       # wall clock without a vehicle heartbeat: ask for streams again
#: vehicle heartbeats (1 Hz of its time) in a row with none of the streams we asked for
#: between them: ask for them again (a reboot faster than REHEARD_AFTER_S, as SITL at a
#: speedup, comes back streaming nothing; or another client switched them off)
STREAMLESS_BEATS = 3


def modes_for(mav_type: int) -> dict[str, int] | None:
    if mav_type == mavlink.MAV_TYPE_SUBMARINE:
        return SUB_MODES
    if mav_type in (mavlink.MAV_TYPE_GROUND_ROVER, mavlink.MAV_TYPE_SURFACE_BOAT):
        return ROVER_MODES
    return None


def _enum_name(enum: str, value: int) -> str:
    entry = mavlink.enums.get(enum, {}).get(value)
    return entry.name if entry is not None else str(value)


def firmware_version(sw: int) -> str:
    """AUTOPILOT_VERSION.flight_sw_version: major, minor, patch, release type bytes."""
    kind = {0: "-dev", 64: "-alpha", 128: "-beta", 192: "-rc", 255: ""}.get(sw & 0xFF,
                                                                           f"-{sw & 0xFF}")
    return f"{(sw >> 24) & 0xFF}.{(sw >> 16) & 0xFF}.{(sw >> 8) & 0xFF}{kind}"


@dataclass(frozen=True)
class SupervisorSettings:
    arm: bool = False              # arm the vehicle (once, at the start)
    mode: str | None = None        # select this mode (once, at the start); None: wait
    #                                for the operator to select MANUAL
    retry_s: float = 1.0           # wall clock, between arm/mode/version requests
    wait_line_s: float = 5.0       # wall clock, between "waiting for …" lines
    ignored_after_s: float = 2.0   # vehicle time of unmoved outputs → "ignored" warning
    version_attempts: int = 3

    def __post_init__(self) -> None:
        if self.mode is not None and self.mode not in MODE_NAMES:
            raise ValueError(f"unknown mode {self.mode!r} (one of: "
                             + ", ".join(sorted(MODE_NAMES)) + ")")


class VehicleSupervisor:
    def __init__(self, settings: SupervisorSettings, *, vehicle_system_id: int,
                 vehicle_component_id: int, system_id: int, component_id: int = 0,
                 streams: list[tuple[int, str, float]] = (),
                 received: Counter | None = None, heartbeat: Callable[[], object] | None = None,
                 position_untrusted: Callable[[], str] = lambda: "",
                 log: Callable[[str], None] = lambda line: None):
        self.s = settings
        self.sysid, self.compid = vehicle_system_id, vehicle_component_id
        self.our_sysid, self.our_compid = system_id, component_id
        self.log = log
        self._our_heartbeat = heartbeat
        self.streams = list(streams)          # (msgid, name, requested Hz) the core asked for
        self.received = received if received is not None else Counter()
        self.heartbeat = None                 # the vehicle's latest HEARTBEAT
        self.autopilot: int | None = None
        self.mav_type: int | None = None
        self.version: str | None = None
        self.gcs_sysid: int | None = None
        self.engaged = False                  # armed and in the wanted mode
        self.engagements = 0
        self.released = 0                     # hand-overs to the operator
        self.arm_requests = 0
        self.mode_requests = 0
        self.ignored = False                  # SERVO_OUTPUT_RAW never moved while commanded
        self.followed = False                 # SERVO_OUTPUT_RAW moved while commanded
        self.fallbacks: list[str] = []        # streams asked for with REQUEST_DATA_STREAM
        self._arm_done = not settings.arm     # the opt-ins act once, at the start
        self._mode_done = settings.mode is None
        self._next_arm = self._next_mode = self._next_version = -math.inf
        self._version_tries = 0
        self._next_wait = -math.inf
        #: why the vehicle's position is not trusted now ("" if it is: the navigation
        #: watch's verdict, bridge/core/navigation.py): --arm waits for it, for a vehicle
        #: armed without a position would only be held, and drifts meanwhile
        self.position_untrusted = position_untrusted
        self._command_norm = 0.0              # largest |axis| of the latest setpoint
        self._quiet_since_us: int | None = None
        self._beats = 0                       # gated vehicle heartbeats: the rates' clock
        self._rates = RateWindow(self.received, RATE_WINDOW_BEATS)
        self._rate_checked: set[str] = set()
        self._last_heartbeat_wall: float | None = None
        self.reheard = False   # set when heard again after a silence; the core clears it
        self._streamless_beats = 0
        self._streams_seen_at = -1            # sum of the streams' counts at the last beat
        self._last_requested: int | None = None   # MAV_CMD_REQUEST_MESSAGE's last message id
        self._clock_refused = False           # the vehicle refused SYSTEM_TIME: not asked
        self.clock_requests = 0

    # ---- what the core asks -----------------------------------------------------------
    @property
    def gated(self) -> bool:
        """Whether the operator gate applies (ArduPilot firmware)."""
        return self.autopilot == mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA

    @property
    def may_command(self) -> bool:
        return not self.gated or self.engaged

    @property
    def wanted_mode(self) -> str:
        return self.s.mode or MANUAL

    def note_command(self, tau_norm) -> None:
        """The core sent a setpoint (normalised axes)."""
        self._command_norm = max(abs(v) for v in tau_norm)

    # ---- messages in ------------------------------------------------------------------
    def handle(self, msg, now: float) -> list:
        typ = msg.get_type()
        if typ == "HEARTBEAT":
            return self._heartbeat(msg, now)
        if typ == "AUTOPILOT_VERSION":
            if self.version is None:
                self.version = firmware_version(msg.flight_sw_version)
                custom = bytes(msg.flight_custom_version).rstrip(b"\0").decode("ascii",
                                                                               "replace")
                self.log(f"firmware {self.version}" + (f" (git {custom})" if custom else ""))
            return []
        if typ == "PARAM_VALUE":
            name = msg.param_id if isinstance(msg.param_id, str) else msg.param_id.decode()
            if name in ("MAV_GCS_SYSID", "SYSID_MYGCS") and self.gcs_sysid is None:
                self.gcs_sysid = round(msg.param_value)
                if self.gcs_sysid == self.our_sysid:
                    self.log(f"the vehicle takes manual input from system {self.gcs_sysid} "
                             f"({name}): ours")
                else:
                    self.log(f"WARNING: the vehicle takes manual input only from system "
                             f"{self.gcs_sysid} ({name}) and we send as system "
                             f"{self.our_sysid}: it will ignore our setpoints; set "
                             f"[bridge] system_id = {self.gcs_sysid}")
            return []
        if typ == "COMMAND_ACK":
            if (getattr(msg, "target_system", 0), getattr(msg, "target_component", 0)) not in \
                    ((0, 0), (self.our_sysid, self.our_compid)):
                return []  # an answer to another client (the operator's ground station)
            if msg.command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM and self.s.arm:
                if msg.result != mavlink.MAV_RESULT_ACCEPTED:
                    self.log("arming refused: "
                             + _enum_name("MAV_RESULT", msg.result)
                             + " (see the vehicle's STATUSTEXT for the failed check)")
            elif msg.command == mavlink.MAV_CMD_REQUEST_MESSAGE and \
                    msg.result != mavlink.MAV_RESULT_ACCEPTED:
                # the ack does not say which message: the one we asked for last
                if self._last_requested == mavlink.MAVLINK_MSG_ID_SYSTEM_TIME:
                    if not self._clock_refused:
                        self._clock_refused = True
                        self.log("the vehicle refused SYSTEM_TIME ("
                                 + _enum_name("MAV_RESULT", msg.result) + "): a reboot is "
                                 "seen only once its streams are back")
                elif self.version is None:
                    self.log("the vehicle refused AUTOPILOT_VERSION: "
                             + _enum_name("MAV_RESULT", msg.result))
                    self._version_tries = self.s.version_attempts
            return []
        if typ == "SERVO_OUTPUT_RAW":
            self._servo(msg)
        elif typ == "STATUSTEXT" and self.gated and msg.severity <= mavlink.MAV_SEVERITY_WARNING:
            text = msg.text if isinstance(msg.text, str) else msg.text.decode("ascii", "replace")
            self.log(f"vehicle says: {text}")
        return []

    def rebooted(self) -> list:
        """The vehicle's clock went back on every stream (the core's timeline verdict): a
        new boot. Identify it again (version, GCS id, output and navigation streams); the
        opt-ins act again only with --arm / --mode (a rebooted vehicle is a new start, not
        the operator's hand-over). Returns the requests to send."""
        self.version, self._version_tries, self.gcs_sysid = None, 0, None
        self.ignored = self.followed = False
        self._quiet_since_us = None
        self._rate_checked.clear()
        self.fallbacks.clear()
        self._beats = 0
        if self.s.arm:
            self._arm_done = False
        if self.s.mode is not None:
            self._mode_done = False
        self.log("vehicle rebooted: identifying it again; "
                 + ("--arm: it will be armed again once it can be" if self.s.arm else
                    "not arming it (the bridge arms only with --arm): waiting for the "
                    "operator"))
        return [statustext("vesselguide: vehicle rebooted, " + (
            "re-arming (--arm)" if self.s.arm else "not arming it"),
            mavlink.MAV_SEVERITY_WARNING), *self._identify_requests()]

    def _ask_again(self, why: str) -> list:
        """Its streams may be gone (a silence, a fast reboot): say ``why``, flag the core
        to ask for its own streams again (``reheard``), ask for ours."""
        self.log(why)
        self.reheard = True
        return self._identify_requests()

    def _heartbeat(self, msg, now: float) -> list:
        out: list = []
        first = self.heartbeat is None
        if not first and self.gated and self._last_heartbeat_wall is not None and \
                now - self._last_heartbeat_wall >= REHEARD_AFTER_S:
            # silent for seconds (a cut link, a reboot): its stream rates may be gone
            out += self._ask_again(f"vehicle heard again after "
                                   f"{now - self._last_heartbeat_wall:.1f} s of silence: "
                                   "asking for its streams again")
        elif not first and self.gated and self.streams:
            seen = sum(self.received[n] for _, n, _ in self.streams)
            self._streamless_beats = self._streamless_beats + 1 if (
                seen == self._streams_seen_at and seen > 0) else 0
            self._streams_seen_at = seen
            if self._streamless_beats >= STREAMLESS_BEATS:
                self._streamless_beats = 0
                out += self._ask_again(f"{STREAMLESS_BEATS} vehicle heartbeats without any "
                                       "of its streams (a reboot, or another client switched "
                                       "them off): asking for them again")
        self._last_heartbeat_wall = now
        self.heartbeat = msg
        if first:
            self.autopilot, self.mav_type = msg.autopilot, msg.type
            self.log(f"vehicle: autopilot {_enum_name('MAV_AUTOPILOT', msg.autopilot)}, type "
                     f"{_enum_name('MAV_TYPE', msg.type)}"
                     + (f"; we command it only while it is armed in {self.wanted_mode}"
                        if self.gated else "; no arming/mode gate for this autopilot"))
            if self.gated:
                out += self._identify_requests()
                if modes_for(msg.type) is None:
                    self.log(f"no mode table for vehicle type {msg.type}: waiting for it to "
                             "be armed only")
                elif self.wanted_mode not in modes_for(msg.type):
                    self.log(f"this vehicle has no mode {self.wanted_mode}: it will never be "
                             "commanded")
        if not self.gated:
            return out
        if self._our_heartbeat is not None:
            # One of ours per vehicle heartbeat (1 Hz of *vehicle* time): at a SITL speedup
            # the wall-clock 1 Hz would let the firmware's GCS failsafe (FS_GCS_TIMEOUT,
            # 5 s of its time) disarm it.
            out.append(self._our_heartbeat())
        out += self._rate_check(now)
        armed = bool(msg.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
        in_mode = self._in_mode(msg)
        engaged = armed and in_mode
        if engaged and not self.engaged:
            self.engaged = True
            self.engagements += 1
            self._quiet_since_us = None
            self._arm_done = self._mode_done = True  # from now on, never override the operator
            self.log(f"vehicle armed in {self.wanted_mode}: commanding"
                     + (" (control handed back)" if self.engagements > 1 else ""))
            if self.engagements > 1:
                out.append(statustext("vesselguide: control handed back, commanding",
                                      mavlink.MAV_SEVERITY_INFO))
        elif not engaged and self.engaged:
            self.engaged = False
            self.released += 1
            # what we commanded is over (a zero, then silence): re-engaged, the outputs
            # are judged against the next setpoint, not this one (a rebooted ArduRover
            # armed before its EKF had a position got no setpoint and was called deaf)
            self._command_norm = 0.0
            why = "disarmed" if not armed else f"mode changed to {self.mode_name(msg)}"
            self.log(f"vehicle {why}: commands stopped (one zero setpoint, then silence), "
                     "controller state held; waiting for the operator to hand control back "
                     f"(armed, {self.wanted_mode})")
            out.append(statustext("vesselguide: " + ("disarmed" if not armed else
                                                     "mode changed") + ", commands stopped",
                                  mavlink.MAV_SEVERITY_WARNING))
        if not self.engaged and not self._clock_refused:
            # Not commanding (disarmed: a reboot comes back so; a mode change): its clock
            # at each heartbeat. A new boot streams nothing until asked, so its clock going
            # back is seen at its first heartbeat this way, not once its streams are back.
            out.append(self._request_message(mavlink.MAVLINK_MSG_ID_SYSTEM_TIME))
            self.clock_requests += 1
        return out

    def _request_message(self, msgid: int):
        """MAV_CMD_REQUEST_MESSAGE for ``msgid`` (remembered: its ack does not name it)."""
        self._last_requested = msgid
        return mavlink.MAVLink_command_long_message(
            self.sysid, self.compid, mavlink.MAV_CMD_REQUEST_MESSAGE, 0, float(msgid),
            0, 0, 0, 0, 0, 0)

    def _in_mode(self, msg) -> bool:
        table = modes_for(msg.type)
        if table is None:
            return True
        want = table.get(self.wanted_mode)
        return want is not None and bool(msg.base_mode
                                         & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED) and \
            msg.custom_mode == want

    def mode_name(self, msg=None) -> str:
        msg = msg or self.heartbeat
        if msg is None:
            return "?"
        for name, num in (modes_for(msg.type) or {}).items():
            if num == msg.custom_mode:
                return name
        return f"mode {msg.custom_mode}"

    def _identify_requests(self) -> list:
        out = []
        for name in (b"MAV_GCS_SYSID", b"SYSID_MYGCS"):  # the one the firmware has answers
            out.append(mavlink.MAVLink_param_request_read_message(self.sysid, self.compid,
                                                                  name, -1))
        out.append(mavlink.MAVLink_command_long_message(
            self.sysid, self.compid, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
            float(mavlink.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW), 1e6 / SERVO_MONITOR_HZ,
            0, 0, 0, 0, 0))
        for mid, hz in NAVIGATION_STREAMS:  # is the position GNSS-aided? (core/navigation.py)
            out.append(mavlink.MAVLink_command_long_message(
                self.sysid, self.compid, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                float(mid), 1e6 / hz, 0, 0, 0, 0, 0))
        return out

    # ---- the clock --------------------------------------------------------------------
    def tick(self, now: float) -> list:
        if not self.gated:
            return []
        out: list = []
        if self.version is None and self._version_tries < self.s.version_attempts \
                and now >= self._next_version:
            self._version_tries += 1
            self._next_version = now + 2 * self.s.retry_s
            out.append(self._request_message(mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION))
        if self.engaged:
            return out
        hb = self.heartbeat
        armed = bool(hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
        in_mode = self._in_mode(hb)
        table = modes_for(hb.type) or {}
        if not self._mode_done and not in_mode and now >= self._next_mode \
                and self.s.mode in table:
            self._next_mode = now + self.s.retry_s
            self.mode_requests += 1
            if self.mode_requests == 1:
                self.log(f"--mode: selecting {self.s.mode}")
            out.append(mavlink.MAVLink_set_mode_message(
                self.sysid, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, table[self.s.mode]))
        untrusted = "" if self._arm_done or armed else self.position_untrusted()
        if not self._arm_done and not armed and (in_mode or self._mode_done) \
                and not untrusted and now >= self._next_arm:
            self._next_arm = now + self.s.retry_s
            self.arm_requests += 1
            if self.arm_requests == 1:
                self.log("--arm: arming the vehicle")
            out.append(mavlink.MAVLink_command_long_message(
                self.sysid, self.compid, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0,
                1, 0, 0, 0, 0, 0, 0))
        if now >= self._next_wait:
            self._next_wait = now + self.s.wait_line_s
            need = [w for w, ok in (("armed", armed), (self.wanted_mode, in_mode)) if not ok]
            if untrusted:
                need.append(f"a trusted position before --arm ({untrusted})")
            who = "the operator" if (self._arm_done and self._mode_done) else "the vehicle"
            self.log(f"waiting for {who}: {' and '.join(need)} (now "
                     f"{'armed' if armed else 'disarmed'}, {self.mode_name()})"
                     + ("; the bridge never arms by itself (--arm)" if not self.s.arm
                        and not armed else ""))
        return out

    # ---- do our setpoints move the vehicle? -----------------------------------------------
    def _servo(self, msg) -> None:
        if not (self.gated and self.engaged) or self.ignored or self.followed:
            return
        outs = [getattr(msg, f"servo{i}_raw") for i in range(1, 9)]
        moved = any(v and abs(v - SERVO_NEUTRAL_US) > SERVO_MOVED_US for v in outs)
        if moved and self._command_norm >= IGNORED_MIN_COMMAND:
            self.followed = True
            self.log("SERVO_OUTPUT_RAW follows our setpoints: the vehicle accepts them")
            return
        if self._command_norm < IGNORED_MIN_COMMAND or moved:
            self._quiet_since_us = None
            return
        if self._quiet_since_us is None:
            self._quiet_since_us = msg.time_usec
        elif msg.time_usec - self._quiet_since_us >= self.s.ignored_after_s * 1e6:
            self.ignored = True
            gcs = (f"its GCS system id is {self.gcs_sysid}" if self.gcs_sysid is not None
                   else "ArduPilot takes it only from its GCS system id, MAV_GCS_SYSID "
                        "(SYSID_MYGCS), 255 by default")
            self.log(f"WARNING: the vehicle ignores our setpoints: its outputs "
                     f"(SERVO_OUTPUT_RAW) have not moved in {self.s.ignored_after_s:g} s "
                     f"while we command {self._command_norm:.0%} of full scale. We send as "
                     f"system {self.our_sysid}; {gcs}: set [bridge] system_id")

    # ---- are the streams arriving at the rate we asked? ----------------------------------
    def _rate_check(self, now: float) -> list:
        if not self.gated or not self.streams:
            return []
        self._beats += 1
        if self._beats < 3:  # from two heartbeats after the core's first request
            return []
        got = self._rates.counts([n for _, n, _ in self.streams], self._beats)
        if got is None:
            return []
        counts, beats = got
        out = []
        for _, name, hz in self.streams:
            if name in self._rate_checked or not self.received[name]:
                continue  # checked, or nothing yet (e.g. no position before a GPS fix)
            rate = counts[name] / beats
            if rate >= RATE_MIN_FRACTION * hz:
                self._rate_checked.add(name)
                self.log(f"stream {name}: {rate:.1f} Hz received ({hz:g} Hz requested)")
                continue
            out += self._fallback(name, rate, hz)
        return out

    def _fallback(self, name: str, got: float, hz: float) -> list:
        """A stream below half its rate: ask with REQUEST_DATA_STREAM, once."""
        group = STREAM_GROUP.get(name)
        if group is None or name in self.fallbacks:
            self._rate_checked.add(name)
            self.log(f"stream {name}: {got:.1f} Hz received, {hz:g} Hz requested; the "
                     "vehicle does not stream it"
                     + (" (ArduPilot never streams DEBUG_VECT: water velocity must come "
                        "from another component, or use --velocity-source ground)"
                        if name == "DEBUG_VECT" else ""))
            return []
        self.fallbacks.append(name)
        self.log(f"stream {name}: {got:.1f} Hz received, {hz:g} Hz requested with "
                 "SET_MESSAGE_INTERVAL; asking with REQUEST_DATA_STREAM")
        return [mavlink.MAVLink_request_data_stream_message(
            self.sysid, self.compid, group, max(1, round(hz)), 1)]

    def status(self) -> str:
        if not self.gated:
            return ""
        state = "engaged" if self.engaged else "waiting for the operator"
        return (f"vehicle {state}" + ("; IGNORES OUR SETPOINTS" if self.ignored else ""))
