"""The bridge's decision logic, free of sockets: messages in, messages out.

:class:`BridgeCore` is driven by two calls, ``handle(msg, now)`` for each MAVLink
message received (from a live link or read from a log) and ``tick(now)`` between
them; both return the messages to send. ``now`` is the caller's wall clock in
seconds: it is used only for heartbeats, retries, keep-alives and the staleness
failsafe. The controller itself integrates with the differences of the *vehicle's*
timestamps (``time_boot_ms``/``time_usec``), never with ``now``.

Data path (architecture page): message → :func:`sim.wire.codecs.decode_telemetry` →
:class:`TelemetryAssembler` (latest attitude, position and velocity on the vehicle
clock; complete, fresh states) → the controller (any
:class:`controller.interface.Controller`, :mod:`bridge.core.control`) → saturate →
:func:`sim.wire.codecs.encode_setpoint`. Link supervision (heartbeat, stream requests,
keep-alive, stale failsafe, status line) is :mod:`bridge.core.supervision`. The core is
composed of the two (``core.control``, ``core.supervision``); what they share is one
:class:`bridge.core.state.CoreState` (``core.st``).

The sampled controller is advanced lazily: at the state of time t_k the core first
integrates the controller from t_{k−1} to t_k with the measurement of t_{k−1} held
(the zero-order hold the plant saw), then computes τ_k. With a constant period this
is exactly the in-process ``sampled`` loop of ``sim.runner``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import NamedTuple

from bridge.core.autopilot import SupervisorSettings, VehicleSupervisor
from bridge.core.control import FLOAT32_MAX, ControlStep, StepRecord  # noqa: F401  (re-exported)
from bridge.core.gate import GateSettings, PlausibilityGate
from bridge.core.navigation import DEAD_RECKONING, LOST
from bridge.core.sources import PositionSource, VelocitySource
from bridge.core.state import CoreState, Counters  # noqa: F401  (Counters re-exported)
from bridge.core.supervision import STREAMS, LinkSupervision, heartbeat, wanted_streams
from controller.interface import Estimates
from controller.registry import wrap
from sim.estimation import EstimatorSettings, VelocityEstimator
from sim.wire import codecs
from sim.wire.calibration import Calibration
from sim.wire.codecs import (
    Attitude,
    Encoder,
    GlobalPosition,
    Limits,
    Position,
    RcMapping,
    Rejected,
    WaterVelocity,
)
from sim.wire.mav import mavlink

Vec3 = tuple[float, float, float]


#: the vehicle's messages the core reads; the link decodes (and the tlog keeps) only these
WANTED = {mavlink.MAVLINK_MSG_ID_HEARTBEAT, mavlink.MAVLINK_MSG_ID_COMMAND_ACK,
          mavlink.MAVLINK_MSG_ID_ATTITUDE, mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
          mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, mavlink.MAVLINK_MSG_ID_DEBUG_VECT,
          # the vehicle supervisor's (bridge/core/autopilot.py): identity, GCS id, outputs, warnings
          mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION, mavlink.MAVLINK_MSG_ID_PARAM_VALUE,
          mavlink.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW, mavlink.MAVLINK_MSG_ID_STATUSTEXT,
          # whether the position may be steered on (bridge/core/navigation.py)
          mavlink.MAVLINK_MSG_ID_GPS_RAW_INT, mavlink.MAVLINK_MSG_ID_EKF_STATUS_REPORT,
          # the vehicle's clock, asked for while not commanding: a reboot (TelemetryAssembler)
          mavlink.MAVLINK_MSG_ID_SYSTEM_TIME,
          # the vehicle's side of the mission protocol (bridge/gcs/frontend.py, sim/wire/mission.py)
          mavlink.MAVLINK_MSG_ID_MISSION_COUNT, mavlink.MAVLINK_MSG_ID_MISSION_ITEM_INT,
          mavlink.MAVLINK_MSG_ID_MISSION_ITEM, mavlink.MAVLINK_MSG_ID_MISSION_ACK,
          mavlink.MAVLINK_MSG_ID_MISSION_CURRENT}
#: what a ground station sends the bridge's own component (bridge/gcs/):
#: decoded from any sender, rate-limited per sender, signature-checked when signing is on
FROM_GCS = frozenset({
    mavlink.MAVLINK_MSG_ID_PARAM_REQUEST_LIST, mavlink.MAVLINK_MSG_ID_PARAM_REQUEST_READ,
    mavlink.MAVLINK_MSG_ID_PARAM_SET, mavlink.MAVLINK_MSG_ID_COMMAND_LONG,
    mavlink.MAVLINK_MSG_ID_COMMAND_INT})


@dataclass(frozen=True)
class BridgeSettings:
    encoder: Encoder = Encoder.MANUAL_CONTROL
    velocity_source: VelocitySource = VelocitySource.WATER
    position_source: PositionSource = PositionSource.LOCAL
    vehicle_system_id: int = 1
    vehicle_component_id: int = 1
    system_id: int = 255  # ArduPilot's (and the bundled plant's) GCS id: setpoints count
    component_id: int = mavlink.MAV_COMP_ID_ONBOARD_COMPUTER
    telemetry_timeout_s: float = 1.0   # no fresh state this long (wall, or vehicle time) → failsafe
    max_skew_s: float = 0.1            # vehicle time between the parts of one state
    max_gap_s: float = 0.5             # vehicle time: longer gaps hold the controller state
    keepalive_s: float = 0.25          # wall clock: re-send the last setpoint this often
    heartbeat_s: float = 1.0
    stream_retry_s: float = 1.0
    status_period_s: float = 5.0       # wall clock, one status line
    report_hz: float = 2.0             # vehicle time: state reports to the GCS
    reboot_backstep_s: float = 1.0     # a clock going back more than this may be a reboot …
    reboot_confirm: int = 3            # … once this many messages agree on the new timeline
    future_jump_s: float = 1.0         # a sample this far ahead of the newest accepted one
    #                                    is held back until other streams confirm the jump
    gate: GateSettings = field(default_factory=GateSettings)  # plausibility (bridge.core.gate)
    divergence_path_error_m: float = 25.0   # path error beyond this: recovery (_recover)
    divergence_at_bound_s: float = 300.0    # vehicle time an estimate may sit at its bound
    #                                         before it is reset to its initial value
    water_velocity_name: str = codecs.WATER_VELOCITY_NAME
    water_wait_s: float = 3.0  # wall clock: no VEL_WATER this long → observer (see tick)
    #: vehicle time: GNSS lost, the EKF still vouching for its position: steer on its dead
    #: reckoning (adaptation frozen) at most this long, then zero thrust (core/navigation.py)
    gnss_dead_reckoning_s: float = 10.0
    #: vehicle time: the position trusted again, adaptation stays frozen this long (the
    #: EKF settling back onto the GNSS: core/navigation.py)
    gnss_settle_s: float = 10.0
    #: path error [m]: control resuming after a fault (the operator's hand-back, stale
    #: telemetry back, a reboot, the position back) with the vessel farther than this off
    #: its path re-seats γ at the nearest path point and keeps adaptation frozen until the
    #: error is below it (a dead zone: the error of an uncommanded drift is no evidence
    #: about the current or the damping); 0: off (core/control.py)
    resume_dead_zone_m: float = 1.0
    #: position lost: "hold" (the wrench against the estimated current, heading held:
    #: controller/hold.py) or "zero" (zero thrust)
    position_lost: str = "hold"
    origin: tuple[float, float] | None = None  # (lat, lon) [deg] of the local NED (0, 0)
    #                                            for GLOBAL_POSITION_INT; None: first fix
    limits: Limits = field(default_factory=Limits)
    observer: EstimatorSettings = field(default_factory=EstimatorSettings)  # [observer]
    rc: RcMapping = field(default_factory=RcMapping)
    vehicle: SupervisorSettings = field(default_factory=SupervisorSettings)  # core/autopilot.py
    calibration: Calibration | None = None  # [bridge.calibration]: τ → command; None: τ/tau_max
    #: carry each axis's rounding to the encoder's quantum into the next step (error
    #: feedback): the command averages to τ instead of holding a slow rounding error
    error_feedback: bool = False
    #: the region of normalised commands the vehicle's mixer passes linearly
    #: (codecs.MIXER_REGIONS): a command beyond it is scaled into it, direction kept, so
    #: the wrench the observer is told is the one the vessel gets (docs/status.md)
    mixer_region: str = "box"

    def __post_init__(self) -> None:  # accept the enums' string values too
        if self.mixer_region not in codecs.MIXER_REGIONS:
            raise ValueError(f"mixer_region must be one of {', '.join(codecs.MIXER_REGIONS)}")
        object.__setattr__(self, "encoder", Encoder(self.encoder))
        object.__setattr__(self, "velocity_source", VelocitySource(self.velocity_source))
        object.__setattr__(self, "position_source", PositionSource(self.position_source))


#: vehicle messages the supervisor (bridge/core/autopilot.py) sees
SUPERVISED = frozenset({"HEARTBEAT", "AUTOPILOT_VERSION", "COMMAND_ACK", "PARAM_VALUE",
                        "SERVO_OUTPUT_RAW", "STATUSTEXT"})



class TelemetryState(NamedTuple):
    """One complete state on the vehicle's clock: what a control step is run at."""

    t_us: int                        # the oldest part's time
    attitude: Attitude
    position: Position | None        # None: the observer source steps at an attitude
    water: WaterVelocity | None      # None unless the water velocity source


class VehicleClock(NamedTuple):
    """SYSTEM_TIME's ``time_boot_ms``: the vehicle's clock alone, no state. The supervisor
    asks for it at each heartbeat while the bridge does not command (bridge/core/autopilot.py):
    a new boot, which streams nothing until asked, shows as this clock far behind the
    streams' timeline, evidence for a reboot on a stream of its own (never enough alone)."""

    t_us: int


class TelemetryAssembler:
    """The latest attitude, position and velocity, each on the vehicle's clock.

    Rejects duplicated and out-of-order samples, samples far ahead of the timeline, and
    implausible ones (:class:`bridge.core.gate.PlausibilityGate`). A jump of the timeline is
    adopted only on consistent evidence from more than one stream: each stream keeps its
    own list of pending samples (a clock that went back by more than
    ``reboot_backstep_s``, or ahead of the newest accepted time of any stream by more
    than ``future_jump_s``), consecutive and agreeing with each other; once at least two
    streams have pending samples whose newest times agree within ``reboot_backstep_s``
    and ``reboot_confirm`` samples are pending in all, the jump is adopted: a vehicle
    reboot (back: the timeline restarts) or the end of a telemetry outage (ahead). A
    stream's own in-order sample clears its pending list, so a single forged or corrupt
    timestamp, however far ahead or behind, is rejected (``future_timestamp``,
    ``reboot_pending``) and never locks the genuine stream out.
    """

    def __init__(self, settings: BridgeSettings):
        self.s = settings
        self.need = {"attitude", "position"}
        if settings.velocity_source is VelocitySource.WATER:
            self.need.add("water")
        self.origin = settings.origin
        self.latest: dict[str, object] = {}
        self._pending: dict[str, list] = {}  # kind → consecutive agreeing jumped samples
        self.gate = PlausibilityGate(settings.gate)
        self.jumps = 0  # forward timeline jumps adopted (outages ended)

    def reset(self) -> None:
        self.latest.clear()
        self._pending.clear()
        self.gate.reset()

    def _pend(self, kind: str, sample) -> str | None:
        """Add a jumped sample to its stream's pending list; "reboot" or "jump" once
        confirmed across streams, else None."""
        window_us = self.s.reboot_backstep_s * 1e6
        c = self._pending.setdefault(kind, [])
        if c and not (c[-1].t_us < sample.t_us <= c[-1].t_us + window_us):
            c.clear()
        c.append(sample)
        del c[:-max(self.s.reboot_confirm, 1)]
        newest = [p[-1].t_us for p in self._pending.values() if p]
        if (len(newest) < 2 or max(newest) - min(newest) > window_us
                or sum(len(p) for p in self._pending.values()) < self.s.reboot_confirm):
            return None
        back = any(k in self.latest and p and p[-1].t_us < self.latest[k].t_us
                   for k, p in self._pending.items())
        adopted = {k: p[-1] for k, p in self._pending.items() if p and k != "clock"}
        if back:
            self.reset()
        else:
            self._pending.clear()
            self.gate.reset()  # the vehicle may have moved during the outage
        self.latest.update(adopted)
        return "reboot" if back else "jump"

    def add(self, sample) -> str | None:
        """Store a sample. Returns None if kept, else a reason: "duplicate",
        "out_of_order", "reboot" (kept, timeline restarted), "jump" (kept, the timeline
        jumped ahead on every stream), "unused", "reboot_pending", "future_timestamp",
        "out_of_range" (a global fix farther than max_position_m from the origin), an
        ``implausible_*`` reason of the gate, or "reanchor" (kept: the vehicle really
        moved)."""
        if isinstance(sample, VehicleClock):
            return self._clock(sample)
        if isinstance(sample, Attitude):
            kind = "attitude"
        elif isinstance(sample, WaterVelocity):
            if "water" not in self.need:
                return "unused"
            kind = "water"
        elif isinstance(sample, GlobalPosition):
            if self.s.position_source is not PositionSource.GLOBAL:
                return "unused"
            if self.origin is None:
                self.origin = (sample.lat_deg, sample.lon_deg)
            sample = sample.to_local(self.origin)
            limit = self.s.limits.max_position_m
            if not (abs(sample.north_m) <= limit and abs(sample.east_m) <= limit):
                return "out_of_range"  # a fix far from the origin: a wrong origin or a glitch
            kind = "position"
        elif isinstance(sample, Position):
            if self.s.position_source is not PositionSource.LOCAL:
                return "unused"
            kind = "position"
        else:
            return "unused"
        prev = self.latest.get(kind)
        if prev is not None and sample.t_us <= prev.t_us:
            if prev.t_us - sample.t_us > self.s.reboot_backstep_s * 1e6:
                return self._pend(kind, sample) or "reboot_pending"
            return "duplicate" if sample.t_us == prev.t_us else "out_of_order"
        if self.latest:
            t_ref = max(p.t_us for p in self.latest.values())
            if sample.t_us > t_ref + self.s.future_jump_s * 1e6:
                return self._pend(kind, sample) or "future_timestamp"
        self._pending.pop(kind, None)
        verdict = self.gate.check(kind, sample)
        if verdict is not None and verdict != "reanchor":
            return verdict
        self.latest[kind] = sample
        return verdict

    def _clock(self, sample: VehicleClock) -> str:
        """The vehicle's clock (SYSTEM_TIME) against the newest time of the streams: more
        than ``reboot_backstep_s`` behind it is pending evidence of a reboot ("clock_back",
        or "reboot" once another stream agrees); anything else only clears the clock's
        own pending list ("unused": it is not a part of a state)."""
        if not self.latest:
            return "unused"
        t_ref = max(p.t_us for p in self.latest.values())
        if sample.t_us < t_ref - self.s.reboot_backstep_s * 1e6:
            return self._pend("clock", sample) or "clock_back"
        self._pending.pop("clock", None)
        return "unused"

    def missing(self) -> list[str]:
        return sorted(self.need - set(self.latest))

    def complete(self) -> TelemetryState | None:
        """The state of one instant if every part is present and they agree in time
        within max_skew_s (its t_us is the oldest part's time), else None."""
        latest = self.latest
        att, pos, water = latest.get("attitude"), latest.get("position"), latest.get("water")
        if att is None or pos is None or (water is None and "water" in self.need):
            return None
        t_w = att.t_us if water is None else water.t_us
        t_lo, t_hi = min(att.t_us, pos.t_us, t_w), max(att.t_us, pos.t_us, t_w)
        if t_hi - t_lo > self.s.max_skew_s * 1e6:
            return None
        return TelemetryState(t_lo, att, pos, water)


class BridgeCore:
    """Heartbeat, stream requests, telemetry → controller → setpoints, failsafes.

    ``controller`` is a :class:`controller.interface.Controller` (or a bare
    :class:`~controller.adaptive.AdaptivePathFollower`, wrapped); ``initial_state`` its
    state to start from. ``prior``: the current and damping estimates the observer
    velocity source starts from when the controller has none of its own (a PID).
    ``core.controller`` is the Controller, ``core.ctrl`` its law (what a ground station
    retunes: assigning it replaces the law inside the Controller).

    Composed of its message intake (here), a :class:`bridge.core.control.ControlStep`
    (``core.control``) and a :class:`bridge.core.supervision.LinkSupervision`
    (``core.supervision``); what they share is one :class:`bridge.core.state.CoreState`
    (``core.st``), which the properties below expose."""

    def __init__(self, controller, initial_state,
                 settings: BridgeSettings, tau_max: Vec3, control_rate_hz: float,
                 log: Callable[[str], None] = lambda line: None,
                 on_step: Callable[[StepRecord], None] | None = None,
                 prior: Estimates | None = None):
        controller = wrap(controller, initial_state)
        est0 = controller.estimates(initial_state)
        #: what the parts share (settings in force, controller and state, observer, flags)
        self.st = st = CoreState(settings, controller, initial_state,
                                 est0 if est0 is not None else prior)
        self.tau_max = tau_max
        self.period_s = 1.0 / control_rate_hz
        self._period_us = round(1e6 / control_rate_hz)
        self.log = log
        self.assembler = TelemetryAssembler(settings)
        #: the observer velocity source (None for water and ground)
        if settings.velocity_source is VelocitySource.OBSERVER:
            st.estimator = VelocityEstimator(controller.model, settings.observer,
                                             st.estimates())
        self.vehicle = VehicleSupervisor(
            settings.vehicle, vehicle_system_id=settings.vehicle_system_id,
            vehicle_component_id=settings.vehicle_component_id, system_id=settings.system_id,
            component_id=settings.component_id,
            streams=[(m, STREAMS[m], control_rate_hz) for m in wanted_streams(settings)],
            received=st.counters.received, heartbeat=heartbeat,
            position_untrusted=st.nav.distrusted, log=log)
        self.control = ControlStep(st, self.vehicle, tau_max, initial_state, log, on_step)
        self.supervision = LinkSupervision(st, self.vehicle, self.assembler,
                                           self.control.zero, self.period_s,
                                           control_rate_hz, log)

    # ---- what the daemon, replay, the GCS front end and tests read and set -------------
    @property
    def s(self) -> BridgeSettings:
        """The settings in force (a ground station may change the telemetry timeout)."""
        return self.st.settings

    @s.setter
    def s(self, settings: BridgeSettings) -> None:
        self.st.settings = settings

    @property
    def controller(self):
        """The :class:`controller.interface.Controller`."""
        return self.st.controller

    @controller.setter
    def controller(self, controller) -> None:
        self.st.controller = controller

    @property
    def ctrl(self):
        """The controller's law (an AdaptivePathFollower for adaptive and oracle)."""
        return self.st.controller.law

    @ctrl.setter
    def ctrl(self, law) -> None:
        self.st.controller = replace(self.st.controller, law=law)

    @property
    def state(self):
        """The controller's state."""
        return self.st.state

    @state.setter
    def state(self, state) -> None:
        self.st.state = state

    @property
    def prior(self) -> Estimates | None:
        """The estimates the observer starts from (the controller's, else ``prior``)."""
        return self.st.prior

    @property
    def counters(self) -> Counters:
        return self.st.counters

    @property
    def estimator(self) -> VelocityEstimator | None:
        """The observer velocity source (None for water and ground)."""
        return self.st.estimator

    @property
    def last_record(self) -> StepRecord | None:
        """The last control step."""
        return self.st.last_record

    @property
    def stale(self) -> bool:
        """Whether the stale failsafe holds thrust at zero."""
        return self.st.stale

    @property
    def streams_ok(self) -> bool:
        return self.st.streams_ok

    @property
    def vehicle_seen(self) -> bool:
        """The vehicle's first heartbeat arrived (replay sets it for a log without one)."""
        return self.st.vehicle_seen

    @vehicle_seen.setter
    def vehicle_seen(self, seen: bool) -> None:
        self.st.vehicle_seen = seen

    @property
    def on_step(self) -> Callable[[StepRecord], None] | None:
        """Called with each control step's :class:`StepRecord`."""
        return self.control.on_step

    @on_step.setter
    def on_step(self, fn: Callable[[StepRecord], None] | None) -> None:
        self.control.on_step = fn

    @property
    def link_status(self) -> Callable[[], str] | None:
        """Extra figures of the link for the status line (the daemon's: packets lost)."""
        return self.supervision.link_status

    @link_status.setter
    def link_status(self, fn: Callable[[], str] | None) -> None:
        self.supervision.link_status = fn

    @property
    def wait_hint(self) -> Callable[[], str] | None:
        """A hint for the "waiting for the vehicle's heartbeat" line (the daemon's link)."""
        return self.supervision.wait_hint

    @wait_hint.setter
    def wait_hint(self, fn: Callable[[], str] | None) -> None:
        self.supervision.wait_hint = fn

    def heartbeat(self):
        """The bridge's HEARTBEAT message."""
        return heartbeat()

    def status_line(self, now: float) -> str:
        """The periodic status line (figures since the last one)."""
        return self.supervision.status_line(now)

    def shutdown(self, now: float) -> list:
        """Zero thrust, a few times over; nothing while the operator has the vehicle."""
        return self.supervision.shutdown(now)

    def enter_stale(self, now: float) -> list:
        """The stale failsafe (:meth:`LinkSupervision.enter_stale`): what the live tick
        does after telemetry_timeout_s without a fresh state, and replay where the log
        recorded it."""
        return self.supervision.enter_stale(now)

    # ---- guarded entry points ---------------------------------------------------------
    def handle(self, msg, now: float) -> list:
        """Messages to send in answer to ``msg``. Never raises: an exception inside is
        counted by type, logged once per type, answered with a zero setpoint, and the
        controller is re-seated at the next step."""
        try:
            return self._handle(msg, now)
        except Exception as exc:  # noqa: BLE001  (no input may end the daemon)
            return self.step_error(exc, now)

    def tick(self, now: float) -> list:
        """Heartbeat, retries, keep-alive, failsafe. Never raises (as :meth:`handle`)."""
        try:
            return self.supervision.tick(now)
        except Exception as exc:  # noqa: BLE001
            return self.step_error(exc, now)

    def step_error(self, exc: Exception, now: float) -> list:
        """An exception caught while handling input (here or in a wrapper such as the
        GCS front end): counted by type, logged once per type; returns a zero setpoint,
        and the next step re-seats the controller."""
        kind = type(exc).__name__
        errors = self.st.counters.step_errors
        errors[kind] += 1
        if errors[kind] == 1:
            self.log(f"internal error ({kind}: {exc}): zero thrust, controller re-seated at "
                     "the next step (logged once per kind)")
        self.control.needs_reseat = "step_error"
        try:
            return [self.control.zero(now)]
        except Exception:  # noqa: BLE001
            return []

    # ---- messages in ------------------------------------------------------------------
    def _handle(self, msg, now: float) -> list:
        st = self.st
        s = st.settings
        counters = st.counters
        typ = msg.get_type()
        if typ == "BAD_DATA":
            reason = getattr(msg, "reason", "") or ""
            counters.rejected["bad_signature" if "signature" in reason else "bad_data"] += 1
            return []
        if (msg.get_srcSystem(), msg.get_srcComponent()) != (s.vehicle_system_id,
                                                             s.vehicle_component_id):
            counters.foreign += 1
            return []
        counters.received[typ] += 1
        sup = self.supervision
        out: list = sup.supervise(msg, now) if typ in SUPERVISED else []
        if typ == "HEARTBEAT":
            if self.vehicle.reheard:
                self.vehicle.reheard = False
                out += sup.restart_streams(now)
            if not st.vehicle_seen:
                st.vehicle_seen = True
                self.log(f"vehicle heartbeat from system {s.vehicle_system_id} component "
                         f"{s.vehicle_component_id} (type {msg.type}); requesting streams")
                out += sup.stream_requests(now)
            return out
        if typ in ("GPS_RAW_INT", "EKF_STATUS_REPORT"):
            return out + self._navigation(msg, now)
        if typ == "COMMAND_ACK":
            ts, tc = getattr(msg, "target_system", 0), getattr(msg, "target_component", 0)
            if (ts, tc) != (0, 0) and (ts, tc) != (s.system_id, s.component_id):
                counters.rejected["ack_for_another"] += 1  # another GCS's command
            elif msg.command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
                sup.stream_ack(msg)
            return out
        if typ == "SYSTEM_TIME":
            return out + self._vehicle_clock(msg, now)
        try:
            sample = codecs.decode_telemetry(msg, s.limits, s.water_velocity_name)
        except Rejected as rej:
            counters.rejected[rej.reason] += 1
            return out
        if sample is None:
            return out
        verdict = self.assembler.add(sample)
        if verdict is not None and not self._verdict(verdict, sample, now, out):
            return out
        if not st.vehicle_seen:
            return out
        if isinstance(sample, Attitude):
            out += self._stale_on_vehicle_clock(sample, now)
        if st.nav.state == LOST:
            return out + (self._position_lost(sample, now) if isinstance(sample, Attitude)
                          else [])
        state = self._state_due(sample)
        if state is not None:
            st.last_state_us = state.t_us
        if state is None or not self.vehicle.may_command:
            return out
        t_last = self.control.t_last
        if t_last is not None and state.t_us < t_last + self._period_us - 1000:
            return out  # not yet time for the next step at the configured rate (1 ms slack)
        return out + self.control.step(state, now)

    def _vehicle_clock(self, msg, now: float) -> list:
        """SYSTEM_TIME (asked for while not commanding): its clock far behind the streams'
        is a new boot's, which streams nothing until asked: ask for the streams at once;
        their first samples on the new clock confirm the reboot (never this one alone)."""
        out: list = []
        sample = VehicleClock(int(msg.time_boot_ms) * 1000)
        verdict = self.assembler.add(sample)
        if verdict == "clock_back":
            self.st.counters.clock_back += 1
            self.log(f"vehicle clock (SYSTEM_TIME) at {sample.t_us / 1e6:.3f} s, behind its "
                     "streams' timeline: a reboot? asking for the streams again")
            out += self.supervision.restart_streams(now)
        elif verdict == "reboot":
            self._verdict(verdict, sample, now, out)
        return out

    def _position_lost(self, att, now: float) -> list:
        """An attitude while the position is not trusted: the hold's setpoint at the
        control rate (``position_lost = "hold"``), and the attitude to the observer, not
        the position the watch distrusts (a glitch, the EKF's constant position): it
        predicts on its model."""
        st = self.st
        st.last_state_us = att.t_us  # the hold steers on the attitude alone
        out: list = []
        if self.vehicle.may_command and st.settings.position_lost == "hold" \
                and st.last_fresh_wall is not None:
            t_hold = self.control.t_hold
            if t_hold is None or att.t_us >= t_hold + self._period_us - 1000:
                out = self.control.hold(att, now)
        self._state_due(att)
        return out

    def _stale_on_vehicle_clock(self, att, now: float) -> list:
        """The stale failsafe on the vehicle's clock: its attitude runs on while no
        complete state has come for ``telemetry_timeout_s`` of its time (the position
        streams stopped). The wall-clock failsafe covers a silent link; this one a
        vehicle faster than real time (SITL at a speedup), where a gap of seconds of
        vehicle time passes in less wall time than the timeout and the keep-alive would
        re-send a setpoint computed on data that old."""
        st = self.st
        t0 = st.last_state_us
        if (st.stale or t0 is None or not self.vehicle.may_command
                or att.t_us - t0 <= st.settings.telemetry_timeout_s * 1e6):
            return []
        return self.supervision.enter_stale(now, vehicle_gap_s=(att.t_us - t0) / 1e6)

    def _navigation(self, msg, now: float) -> list:
        """GPS_RAW_INT / EKF_STATUS_REPORT: whether the position may be steered on
        (:class:`bridge.core.navigation.NavigationWatch`); what changes is said, as a log
        line and a STATUSTEXT, and losing it zeroes the thrust."""
        st = self.st
        nav = st.nav
        nav.dead_reckoning_s = st.settings.gnss_dead_reckoning_s
        nav.settle_s = st.settings.gnss_settle_s
        att = self.assembler.latest.get("attitude")
        t_us = att.t_us if att is not None else None
        new = (nav.gps(msg.fix_type, t_us, (msg.time_usec, msg.lat, msg.lon, msg.vel,
                                            msg.cog))
               if msg.get_type() == "GPS_RAW_INT" else nav.ekf(msg.flags, t_us))
        return self._navigation_changed(new, now)

    def _navigation_changed(self, new: str | None, now: float) -> list:
        st = self.st
        nav = st.nav
        if new is None:
            return []
        st.counters.navigation[new] += 1
        if st.counters.steps == 0:  # before the first step (the EKF starting): only a line
            self.log(f"navigation: {new}" + (f" ({nav.why})" if nav.why else ""))
            return []
        if new == DEAD_RECKONING:
            self.log(f"GNSS not used ({nav.why}): steering on the EKF's dead reckoning for "
                     f"at most {nav.dead_reckoning_s:g} s of vehicle time, adaptation frozen")
            return [codecs.statustext("vesselguide: GNSS lost, dead reckoning")]
        if new == LOST:
            st.hold = True
            self.control.current_hold = self.control.t_hold = None
            if st.settings.position_lost == "hold":
                self.log(f"position not trusted ({nav.why}): holding against the estimated "
                         "current with the heading held (attitude and the learnt current "
                         "and damping are still trusted), controller state held until the "
                         "EKF has a GNSS position again")
                return [codecs.statustext("vesselguide: no position, holding against current",
                                          mavlink.MAV_SEVERITY_CRITICAL)]
            self.log(f"position not trusted ({nav.why}): zero thrust, controller state "
                     "held until the EKF has a GNSS position again")
            out = [codecs.statustext("vesselguide: position lost, thrust zeroed",
                                     mavlink.MAV_SEVERITY_CRITICAL)]
            if self.vehicle.may_command and st.last_fresh_wall is not None:
                out.append(self.control.zero(now))
            return out
        self.control.current_hold = None
        self.log("GNSS position trusted again (3D fix, EKF absolute position): control "
                 f"resumed, adapting again after {nav.settle_s:g} s of vehicle time")
        st.hold = True  # the next step holds the state across the gap
        return [codecs.statustext("vesselguide: GNSS back, control resumed",
                                  mavlink.MAV_SEVERITY_INFO)]

    def _verdict(self, verdict: str, sample, now: float, out: list) -> bool:
        """Act on the assembler's verdict on ``sample``; True if it was kept."""
        st = self.st
        if verdict == "reboot":
            st.counters.reboots += 1
            self.log(f"vehicle clock went back to {sample.t_us / 1e6:.3f} s (reboot?): timeline "
                     "restarted, streams requested again")
            self.control.restart_timeline()
            if st.estimator is not None:
                st.estimator.reset(st.estimates())
            out += self.supervision.restart_streams(now)
            st.nav.reset()
            st.last_state_us = None  # a new clock: no state on it yet
            out += self.vehicle.rebooted()
        elif verdict == "jump":
            st.counters.jumps += 1
            self.log(f"vehicle clock jumped ahead to {sample.t_us / 1e6:.3f} s on every stream "
                     "(telemetry back after an outage)")
        elif verdict == "reanchor":
            st.counters.reanchors += 1
            self.control.needs_reseat = "reanchor"
            self.log(f"{type(sample).__name__} jumped and stayed there for "
                     f"{st.settings.gate.reanchor_samples} samples: accepted, the controller "
                     "is re-seated on the path")
            out.append(codecs.statustext("vesselguide: vehicle jumped, path re-seated"))
        elif verdict == "unused":
            return False
        else:  # duplicate, out_of_order, future_timestamp, implausible_…
            st.counters.rejected[verdict] += 1
            return False
        return True

    def _state_due(self, sample) -> TelemetryState | None:
        """The state a step may run at after ``sample``, if any."""
        estimator = self.st.estimator
        if estimator is None:
            return self.assembler.complete()
        # the observer: a step at each attitude once it runs
        if self.control.t_last is None and not self.vehicle.may_command:
            # The observer starts with the first control step, as in process: before
            # the operator hands control over, ArduPilot's GLOBAL_POSITION_INT has moving
            # positions with zero velocity until its EKF has an origin, which the
            # observer would take for a ground velocity (docs/ardupilot.md).
            return None
        if isinstance(sample, GlobalPosition):  # the observer takes it about the origin
            sample = self.assembler.latest["position"]
        att = self.assembler.latest.get("attitude")
        return TelemetryState(att.t_us, att, None, None) if estimator.add(sample) else None
