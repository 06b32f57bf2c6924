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
keep-alive, stale failsafe, status line) is :mod:`bridge.core.supervision`.

The sampled controller is advanced lazily: at the state of time t_k the core first
integrates the controller from t_{k−1} to t_k with the measurement of t_{k−1} held
(the zero-order hold the plant saw), then computes τ_k. With a constant period this
is exactly the in-process ``sampled`` loop of ``sim.runner``.
"""

from __future__ import annotations

import math
from collections import Counter, deque
from collections.abc import Callable
from dataclasses import dataclass, field, replace

from bridge.core.autopilot import SupervisorSettings, VehicleSupervisor
from bridge.core.control import FLOAT32_MAX, ControlStep, StepRecord  # noqa: F401  (re-exported)
from bridge.core.gate import GateSettings, PlausibilityGate
from bridge.core.rates import StreamWatch
from bridge.core.sources import PositionSource, VelocitySource
from bridge.core.supervision import STREAMS, LinkSupervision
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
    telemetry_timeout_s: float = 1.0   # wall clock: no fresh state for this long → failsafe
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

    def __post_init__(self) -> None:  # accept the enums' string values too
        object.__setattr__(self, "encoder", Encoder(self.encoder))
        object.__setattr__(self, "velocity_source", VelocitySource(self.velocity_source))
        object.__setattr__(self, "position_source", PositionSource(self.position_source))


#: vehicle messages the supervisor (bridge/core/autopilot.py) sees
SUPERVISED = frozenset({"HEARTBEAT", "AUTOPILOT_VERSION", "COMMAND_ACK", "PARAM_VALUE",
                        "SERVO_OUTPUT_RAW", "STATUSTEXT"})



@dataclass
class Counters:
    received: Counter = field(default_factory=Counter)   # by message type, vehicle only
    rejected: Counter = field(default_factory=Counter)   # by reason
    foreign: int = 0        # from another system/component than the vehicle
    steps: int = 0          # control steps run
    saturated: list = field(default_factory=lambda: [0, 0, 0])  # steps saturated, per axis
    setpoints_sent: int = 0
    keepalives: int = 0
    zero_setpoints: int = 0
    stale_events: int = 0
    gaps: int = 0
    reboots: int = 0
    jumps: int = 0          # timeline jumps ahead adopted (the end of an outage)
    reanchors: int = 0      # position/heading jumps confirmed by consistent samples
    recoveries: Counter = field(default_factory=Counter)   # controller re-seated, by reason
    step_errors: Counter = field(default_factory=Counter)  # exceptions caught, by type
    reports_skipped: int = 0  # GCS reports not sent: a non-finite or float32-overflowing field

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
        adopted = {k: p[-1] for k, p in self._pending.items() if p}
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

    def missing(self) -> list[str]:
        return sorted(self.need - set(self.latest))

    def complete(self):
        """(t_us, attitude, position, water or None) if every part is present and they
        agree in time within max_skew_s; t_us is the oldest part's time."""
        latest = self.latest
        att, pos, water = latest.get("attitude"), latest.get("position"), latest.get("water")
        if att is None or pos is None or (water is None and "water" in self.need):
            return None
        t_w = att.t_us if water is None else water.t_us
        t_lo, t_hi = min(att.t_us, pos.t_us, t_w), max(att.t_us, pos.t_us, t_w)
        if t_hi - t_lo > self.s.max_skew_s * 1e6:
            return None
        return t_lo, att, pos, water


class BridgeCore(ControlStep, LinkSupervision):
    """Heartbeat, stream requests, telemetry → controller → setpoints, failsafes.

    ``controller`` is a :class:`controller.interface.Controller` (or a bare
    :class:`~controller.adaptive.AdaptivePathFollower`, wrapped); ``initial_state`` its
    state to start from. ``prior``: the current and damping estimates the observer
    velocity source starts from when the controller has none of its own (a PID).
    ``core.controller`` is the Controller, ``core.ctrl`` its law (what a ground station
    retunes: assigning it replaces the law inside the Controller)."""

    def __init__(self, controller, initial_state,
                 settings: BridgeSettings, tau_max: Vec3, control_rate_hz: float,
                 log: Callable[[str], None] = lambda line: None,
                 on_step: Callable[[StepRecord], None] | None = None,
                 prior: Estimates | None = None):
        self.controller = wrap(controller, initial_state)
        self.state = initial_state
        est0 = self.controller.estimates(initial_state)
        #: the estimates the observer starts from (the controller's, else ``prior``)
        self.prior = est0 if est0 is not None else prior
        self.s = settings
        self.tau_max = tau_max
        self.period_s = 1.0 / control_rate_hz
        self._period_us = round(1e6 / control_rate_hz)
        self.log = log
        self.on_step = on_step
        self.counters = Counters()
        self.assembler = TelemetryAssembler(settings)
        #: the observer velocity source (None for water and ground)
        self.estimator = (VelocityEstimator(self.controller.model, settings.observer,
                                            self._estimates())
                          if settings.velocity_source is VelocitySource.OBSERVER else None)
        self.vehicle_seen = False
        self.streams_ok = False
        self.stale = False
        self._t_last: int | None = None          # vehicle time [µs] of the last step
        self._prev: tuple | None = None           # (measurement, state_dot) of that step
        self._last_fresh_wall: float | None = None
        self._last_setpoint = None
        self._quant_residual = (0.0, 0.0, 0.0)  # error feedback (control_step.py)
        self._last_send_wall = -math.inf
        self._next_heartbeat = -math.inf
        self._next_stream_request = -math.inf
        self._next_wait_line = -math.inf
        self._next_status = None
        self._next_report_t = -math.inf
        self._acks = 0
        self._status_steps = 0
        self._status_t0: float | None = None
        self.last_record: StepRecord | None = None
        #: extra figures of the link for the status line (the daemon's: packets lost)
        self.link_status: Callable[[], str] | None = None
        #: a hint for the "waiting for the vehicle's heartbeat" line (the daemon's link)
        self.wait_hint: Callable[[], str] | None = None
        self._started: float | None = None
        self._streams = StreamWatch(control_rate_hz)
        self._last_time_usec = 0
        self._no_water_since: float | None = None
        self._initial_state = initial_state
        self._needs_reseat: str | None = None   # why the next step must re-seat γ
        self._at_bound_since: dict[int, int] = {}  # flat index → vehicle time [µs]
        self._last_recovery_log: dict[str, int] = {}
        # estimates learnt while near the path, one every 10 s of vehicle time: what a
        # path-error recovery goes back to (the newest at least 10 s old)
        self._snapshots: deque = deque([(-(1 << 62), *(est0 or ((), ())))], maxlen=4)
        self._diverged_episode = False  # far off the path since the last recovery
        self._hold = False  # the operator had control: hold the controller state, not integrate
        self.vehicle = VehicleSupervisor(
            settings.vehicle, vehicle_system_id=settings.vehicle_system_id,
            vehicle_component_id=settings.vehicle_component_id, system_id=settings.system_id,
            component_id=settings.component_id,
            streams=[(m, STREAMS[m], control_rate_hz) for m in self._wanted_streams()],
            received=self.counters.received, heartbeat=self.heartbeat, log=log)

    @property
    def ctrl(self):
        """The controller's law (an AdaptivePathFollower for adaptive and oracle)."""
        return self.controller.law

    @ctrl.setter
    def ctrl(self, law) -> None:
        self.controller = replace(self.controller, law=law)

    def _estimates(self) -> Estimates | None:
        """The controller's current estimates, else the prior (for the observer)."""
        est = self.controller.estimates(self.state)
        return est if est is not None else self.prior

    # ---- guarded entry points ---------------------------------------------------------
    def handle(self, msg, now: float) -> list:
        """Messages to send in answer to ``msg``. Never raises: an exception inside is
        counted by type, logged once per type, answered with a zero setpoint, and the
        controller is re-seated at the next step."""
        try:
            return self._handle(msg, now)
        except Exception as exc:  # noqa: BLE001  (no input may end the daemon)
            return self._step_error(exc, now)

    def tick(self, now: float) -> list:
        """Heartbeat, retries, keep-alive, failsafe. Never raises (as :meth:`handle`)."""
        try:
            return self._tick(now)
        except Exception as exc:  # noqa: BLE001
            return self._step_error(exc, now)

    def _step_error(self, exc: Exception, now: float) -> list:
        kind = type(exc).__name__
        self.counters.step_errors[kind] += 1
        if self.counters.step_errors[kind] == 1:
            self.log(f"internal error ({kind}: {exc}): zero thrust, controller re-seated at "
                     "the next step (logged once per kind)")
        self._needs_reseat = "step_error"
        try:
            return [self._zero(now)]
        except Exception:  # noqa: BLE001
            return []

    # ---- messages in ------------------------------------------------------------------
    def _handle(self, msg, now: float) -> list:
        typ = msg.get_type()
        if typ == "BAD_DATA":
            reason = getattr(msg, "reason", "") or ""
            self.counters.rejected["bad_signature" if "signature" in reason else "bad_data"] += 1
            return []
        if (msg.get_srcSystem(), msg.get_srcComponent()) != (self.s.vehicle_system_id,
                                                             self.s.vehicle_component_id):
            self.counters.foreign += 1
            return []
        self.counters.received[typ] += 1
        self._streams.seen(getattr(msg, "id", -1))
        out: list = self._supervise(msg, now) if typ in SUPERVISED else []
        if typ == "HEARTBEAT":
            if not self.vehicle_seen:
                self.vehicle_seen = True
                self.log(f"vehicle heartbeat from system {self.s.vehicle_system_id} component "
                         f"{self.s.vehicle_component_id} (type {msg.type}); requesting streams")
                out += self._stream_requests(now)
            return out
        if typ == "COMMAND_ACK":
            ts, tc = getattr(msg, "target_system", 0), getattr(msg, "target_component", 0)
            if (ts, tc) != (0, 0) and (ts, tc) != (self.s.system_id, self.s.component_id):
                self.counters.rejected["ack_for_another"] += 1  # another GCS's command
                return out
            if msg.command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
                if msg.result == mavlink.MAV_RESULT_ACCEPTED:
                    self._acks += 1
                    if self._acks >= len(self._wanted_streams()):
                        self.streams_ok = True
                else:
                    self.counters.rejected["stream_refused"] += 1
            return out
        try:
            sample = codecs.decode_telemetry(msg, self.s.limits, self.s.water_velocity_name)
        except Rejected as rej:
            self.counters.rejected[rej.reason] += 1
            return out
        if sample is None:
            return out
        verdict = self.assembler.add(sample)
        if verdict == "reboot":
            self.counters.reboots += 1
            self.log(f"vehicle clock went back to {sample.t_us / 1e6:.3f} s (reboot?): timeline "
                     "restarted, streams requested again")
            self._t_last = None
            self._prev = None
            self._last_recovery_log.clear()   # vehicle-time marks of the old timeline
            self._snapshots = deque([(-(1 << 62), *self._snapshots[-1][1:])], maxlen=4)
            self._at_bound_since.clear()
            if self.estimator is not None:
                self.estimator.reset(self._estimates())
            self.streams_ok = False
            self._acks = 0
            self._next_stream_request = -math.inf
            out += self._stream_requests(now)
        elif verdict == "jump":
            self.counters.jumps += 1
            self.log(f"vehicle clock jumped ahead to {sample.t_us / 1e6:.3f} s on every stream "
                     "(telemetry back after an outage)")
        elif verdict == "reanchor":
            self.counters.reanchors += 1
            self._needs_reseat = "reanchor"
            self.log(f"{type(sample).__name__} jumped and stayed there for "
                     f"{self.s.gate.reanchor_samples} samples: accepted, the controller is "
                     "re-seated on the path")
            out.append(codecs.statustext("vesselguide: vehicle jumped, path re-seated"))
        elif verdict == "unused":
            return out
        elif verdict is not None:  # duplicate, out_of_order, future_timestamp, implausible_…
            self.counters.rejected[verdict] += 1
            return out
        if not self.vehicle_seen:
            return out
        if self.estimator is not None:  # a step at each attitude once the observer runs
            if self._t_last is None and not self.vehicle.may_command:
                # The observer starts with the first control step, as in process: before
                # the operator hands control over, ArduPilot's GLOBAL_POSITION_INT has moving
                # positions with zero velocity until its EKF has an origin, which the
                # observer would take for a ground velocity (docs/ardupilot.md).
                return out
            if isinstance(sample, GlobalPosition):  # the observer takes it about the origin
                sample = self.assembler.latest["position"]
            state = self.assembler.latest.get("attitude")
            state = (state.t_us, state, None, None) if self.estimator.add(sample) else None
        else:
            state = self.assembler.complete()
        if state is None or not self.vehicle.may_command:
            return out
        t_us = state[0]
        if self._t_last is not None and t_us < self._t_last + self._period_us - 1000:
            return out  # not yet time for the next step at the configured rate (1 ms slack)
        return out + self._control_step(state, now)

