"""The bridge's decision logic, free of sockets: messages in, messages out.

:class:`BridgeCore` is driven by two calls, ``handle(msg, now)`` for each MAVLink
message received (from a live link or read from a log) and ``tick(now)`` between
them; both return the messages to send. ``now`` is the caller's wall clock in
seconds: it is used only for heartbeats, retries, keep-alives and the staleness
failsafe. The controller itself integrates with the differences of the *vehicle's*
timestamps (``time_boot_ms``/``time_usec``), never with ``now``.

Data path (architecture page): message → :func:`sim.wire.codecs.decode_telemetry` →
:class:`TelemetryAssembler` (latest attitude, position and velocity on the vehicle
clock; complete, fresh states) → :meth:`AdaptivePathFollower.evaluate` → saturate →
:func:`sim.wire.codecs.encode_setpoint`.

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
from enum import StrEnum
from typing import NamedTuple

from controller.adaptive import AdaptivePathFollower, ControllerState, Measurement
from controller.model import saturate
from controller.recovery import diverged, reseat
from sim.wire import codecs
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

from .estimation import EstimatorSettings, VelocityEstimator
from .gate import GateSettings, PlausibilityGate
from .streams import StreamWatch
from .vehicle import SupervisorSettings, VehicleSupervisor

Vec3 = tuple[float, float, float]
FLOAT32_MAX = 3.4028234663852886e38


class VelocitySource(StrEnum):
    WATER = "water"    # ν_r measured (DEBUG_VECT VEL_WATER): the paper's assumption
    GROUND = "ground"  # ν_r ≈ Jᵀ (v_ground − v̂_c), certainty equivalence
    OBSERVER = "observer"  # ν̂_r, v̂_c of an observer on GNSS + heading + τ (estimation.py)


class PositionSource(StrEnum):
    LOCAL = "local"    # LOCAL_POSITION_NED
    GLOBAL = "global"  # GLOBAL_POSITION_INT about an origin


@dataclass(frozen=True)
class BridgeSettings:
    encoder: Encoder = Encoder.MANUAL_CONTROL
    velocity_source: VelocitySource = VelocitySource.WATER
    position_source: PositionSource = PositionSource.LOCAL
    vehicle_system_id: int = 1
    vehicle_component_id: int = 1
    system_id: int = 1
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
    gate: GateSettings = field(default_factory=GateSettings)  # plausibility (bridge.gate)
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
    vehicle: SupervisorSettings = field(default_factory=SupervisorSettings)  # bridge/vehicle.py

    def __post_init__(self) -> None:  # accept the enums' string values too
        object.__setattr__(self, "encoder", Encoder(self.encoder))
        object.__setattr__(self, "velocity_source", VelocitySource(self.velocity_source))
        object.__setattr__(self, "position_source", PositionSource(self.position_source))


#: vehicle messages the supervisor (bridge/vehicle.py) sees
SUPERVISED = frozenset({"HEARTBEAT", "AUTOPILOT_VERSION", "COMMAND_ACK", "PARAM_VALUE",
                        "SERVO_OUTPUT_RAW", "STATUSTEXT"})

STREAMS = {  # message id → name, for SET_MESSAGE_INTERVAL
    mavlink.MAVLINK_MSG_ID_ATTITUDE: "ATTITUDE",
    mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED: "LOCAL_POSITION_NED",
    mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: "GLOBAL_POSITION_INT",
    mavlink.MAVLINK_MSG_ID_DEBUG_VECT: "DEBUG_VECT",
}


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


class StepRecord(NamedTuple):
    """One control step, in full precision (the bridge's --state-csv row)."""

    t_us: int                    # the state's time on the vehicle clock
    measurement: Measurement     # what the controller was given
    state: ControllerState       # the controller state at t (before τ is applied)
    tau: Vec3                    # commanded after saturation [N, N, N·m]
    tau_unsaturated: Vec3
    saturated: tuple[bool, bool, bool]
    pos_err_m: float
    heading_err_rad: float
    zeta: float
    adapted: bool                # whether the step into this state adapted v̂_c, φ̂

    @property
    def t_ms(self) -> int:
        return self.t_us // 1000


class TelemetryAssembler:
    """The latest attitude, position and velocity, each on the vehicle's clock.

    Rejects duplicated and out-of-order samples, samples far ahead of the timeline, and
    implausible ones (:class:`bridge.gate.PlausibilityGate`). A jump of the timeline is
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


class BridgeCore:
    """Heartbeat, stream requests, telemetry → controller → setpoints, failsafes."""

    def __init__(self, controller: AdaptivePathFollower, initial_state: ControllerState,
                 settings: BridgeSettings, tau_max: Vec3, control_rate_hz: float,
                 log: Callable[[str], None] = lambda line: None,
                 on_step: Callable[[StepRecord], None] | None = None):
        self.ctrl = controller
        self.state = initial_state
        self.s = settings
        self.tau_max = tau_max
        self.period_s = 1.0 / control_rate_hz
        self._period_us = round(1e6 / control_rate_hz)
        self.log = log
        self.on_step = on_step
        self.counters = Counters()
        self.assembler = TelemetryAssembler(settings)
        #: the observer velocity source (None for water and ground)
        self.estimator = (VelocityEstimator(controller.model, settings.observer, initial_state)
                          if settings.velocity_source is VelocitySource.OBSERVER else None)
        self.vehicle_seen = False
        self.streams_ok = False
        self.stale = False
        self._t_last: int | None = None          # vehicle time [µs] of the last step
        self._prev: tuple | None = None           # (measurement, state_dot) of that step
        self._last_fresh_wall: float | None = None
        self._last_setpoint = None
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
        self._snapshots: deque = deque([(-(1 << 62), initial_state.vc_hat,
                                         initial_state.phi_hat)], maxlen=4)
        self._diverged_episode = False  # far off the path since the last recovery
        self._hold = False  # the operator had control: hold the controller state, not integrate
        self.vehicle = VehicleSupervisor(
            settings.vehicle, vehicle_system_id=settings.vehicle_system_id,
            vehicle_component_id=settings.vehicle_component_id, system_id=settings.system_id,
            component_id=settings.component_id,
            streams=[(m, STREAMS[m], control_rate_hz) for m in self._wanted_streams()],
            received=self.counters.received, heartbeat=self.heartbeat, log=log)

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
                self.estimator.reset(self.state)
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

    # ---- the control step -------------------------------------------------------------
    def _control_step(self, parts, now: float) -> list:
        t_us, att, pos, water = parts
        out: list = []
        recovering, self._hold = self.stale or self._hold, False
        if self.stale:
            self.stale = False
            gap = now - (self._last_fresh_wall if self._last_fresh_wall is not None else now)
            self.log(f"telemetry fresh again after {gap:.1f} s: control resumed")
            out.append(codecs.statustext("vesselguide: telemetry back, control resumed",
                                         mavlink.MAV_SEVERITY_INFO))
        self._last_fresh_wall = now
        adapted = True
        if self._t_last is not None and self._prev is not None:
            dt = (t_us - self._t_last) / 1e6  # exact for whole microseconds
            # Across a stale period the thrust was zero, not the τ the controller computed:
            # hold its state (no adaptation, no path progress) rather than integrate it.
            if recovering or dt > self.s.max_gap_s:
                self.counters.gaps += 1
                adapted = False
                self.log(f"telemetry gap of {dt:.2f} s on the vehicle clock: controller state "
                         "held, not integrated across it")
            else:
                prev_meas, prev_dot = self._prev
                if self._diverged_episode:  # far off the path: learn nothing (see _recover)
                    adapted = False
                    self.state = self.ctrl.advance(self.state, prev_meas, dt, False)
                else:
                    self.state = self.ctrl.advance(self.state, prev_meas, dt, True, prev_dot)
        psi = att.yaw_rad
        if self.estimator is not None:
            meas = self.estimator.measurement(t_us, self.state)
        elif water is not None:
            nu = (water.u_m_s, water.v_m_s, water.r_rad_s)
        else:  # ν_r ≈ Jᵀ (v_ground − v̂_c), with the current estimate of this instant
            c, s = math.cos(psi), math.sin(psi)
            dn = pos.v_north_m_s - self.state.vc_hat[0]
            de = pos.v_east_m_s - self.state.vc_hat[1]
            nu = (c * dn + s * de, -s * dn + c * de, att.yaw_rate_rad_s)
        if self.estimator is None:
            meas = Measurement((pos.north_m, pos.east_m, psi), nu)
        here = meas.eta[:2]  # where the vessel is (measured, or the observer's estimate)
        why = self._needs_reseat or diverged(self.ctrl, self.state.as_tuple())
        if why:
            out += self._recover(why, here, t_us)
        elif self._long_at_bound(t_us):
            out += self._recover("at_bound", here, t_us)
        ev = self.ctrl.evaluate(self.state.as_tuple(), meas, not self._diverged_episode)
        err = ev.diagnostics.pos_err_m
        if not all(math.isfinite(v) for v in ev.tau):
            out += self._recover("controller_non_finite", here, t_us)
            ev = self.ctrl.evaluate(self.state.as_tuple(), meas, not self._diverged_episode)
        elif not self._diverged_episode and err > self.s.divergence_path_error_m:
            out += self._recover("path_error", here, t_us)
            ev = self.ctrl.evaluate(self.state.as_tuple(), meas, False)
        elif self._diverged_episode and err < 0.5 * self.s.divergence_path_error_m:
            self._diverged_episode = False
            ev = self.ctrl.evaluate(self.state.as_tuple(), meas)
            self.log(f"path error back to {err:.1f} m: adaptation resumed")
            out.append(codecs.statustext("vesselguide: back near the path, adapting again",
                                         mavlink.MAV_SEVERITY_INFO))
        if not self._diverged_episode and t_us - self._snapshots[-1][0] >= 10_000_000:
            self._snapshots.append((t_us, self.state.vc_hat, self.state.phi_hat))
        self._t_last = t_us
        self._prev = (meas, ev.state_dot)
        self.counters.steps += 1
        self._status_steps += 1
        if not all(math.isfinite(v) for v in ev.tau):
            self.counters.rejected["controller_non_finite"] += 1
            self.log("controller produced a non-finite wrench: zero thrust sent")
            return out + [self._zero(now, t_us)]
        tau, clipped = saturate(ev.tau, self.tau_max)
        if self.estimator is not None:
            self.estimator.applied(t_us, tau)
        for i in range(3):
            self.counters.saturated[i] += clipped[i]
        time_usec = t_us
        self.vehicle.note_command(tau_norm := codecs.normalise(tau, self.tau_max))
        sp = codecs.encode_setpoint(
            self.s.encoder, tau_norm,
            target_system=self.s.vehicle_system_id,
            target_component=self.s.vehicle_component_id, time_usec=time_usec, rc=self.s.rc)
        out.append(sp)
        out += self._checked([codecs.TAU_REPORT_NAME, time_usec, *tau])
        self._last_setpoint = sp
        self._last_send_wall = now
        self.counters.setpoints_sent += 1
        d = ev.diagnostics
        rec = StepRecord(t_us, meas, self.state, tau, ev.tau, clipped, d.pos_err_m,
                         d.heading_err_rad, d.zeta, adapted)
        self.last_record = rec
        self._last_time_usec = time_usec
        if self.on_step is not None:
            self.on_step(rec)
        if t_us >= self._next_report_t:
            self._next_report_t = t_us + 1e6 / self.s.report_hz
            out += self._reports(rec, time_usec)
        return out

    def _reports(self, rec: StepRecord, time_usec: int) -> list:
        """Controller state for a ground station: path error, current estimate, φ̂."""
        st = rec.state
        t_ms = rec.t_ms
        msgs = (self._checked([codecs.ERROR_REPORT_NAME, time_usec, rec.pos_err_m,
                               rec.heading_err_rad, rec.zeta])
                + self._checked([codecs.CURRENT_REPORT_NAME, time_usec, st.vc_hat[0],
                                 st.vc_hat[1], st.gamma])
                + self._checked(["VG_PATHERR", t_ms, rec.pos_err_m]))
        for i, v in enumerate(st.phi_hat):
            msgs += self._checked([f"VG_PHI{i}", t_ms, v])
        return msgs

    def _checked(self, fields: list) -> list:
        """[name, time, x, y, z] → a DEBUG_VECT, [name, time, v] → a NAMED_VALUE_FLOAT,
        or nothing (counted) if a value is not a finite float32 or the time is not a
        valid field: a diverged state must never stop the daemon in ``pack``."""
        name, t, *vals = fields
        if not (all(math.isfinite(v) and abs(v) <= FLOAT32_MAX for v in vals)
                and 0 <= t < (1 << 63)):
            self.counters.reports_skipped += 1
            return []
        if len(vals) == 3:
            return [codecs.debug_vect(name, t, *vals)]
        return [codecs.named_value_float(name, min(t, 0xFFFFFFFF), vals[0])]

    # ---- divergence ---------------------------------------------------------------------
    def _long_at_bound(self, t_us: int) -> str | None:
        """"at_bound" if an estimate has sat at its bound for divergence_at_bound_s of
        vehicle time (the at-bound estimates are then reset to their initial values)."""
        x = self.state.as_tuple()
        ctrl = self.ctrl
        boxes = [(2, -ctrl.vc_hat_max_m_s, ctrl.vc_hat_max_m_s),
                 (3, -ctrl.vc_hat_max_m_s, ctrl.vc_hat_max_m_s)]
        boxes += [(4 + j, lo, hi) for j, (lo, hi) in enumerate(ctrl.phi_hat_bounds)]
        long_ = False
        for i, lo, hi in boxes:
            if x[i] <= lo or x[i] >= hi:
                since = self._at_bound_since.setdefault(i, t_us)
                long_ |= t_us - since > self.s.divergence_at_bound_s * 1e6
            else:
                self._at_bound_since.pop(i, None)
        return "at_bound" if long_ else None

    def _recover(self, why: str, here: tuple[float, float], t_us: int) -> list:
        """Put the controller back on its feet.

        * "at_bound": the estimates that sat at a bound for divergence_at_bound_s are
          reset to their initial values (nothing else changes);
        * "path_error" (the vessel more than divergence_path_error_m off the path: a
          disturbance the model does not know, e.g. thrust from another sender): the
          estimates go back to those learnt at least 10 s before (what was learnt while
          the disturbance built up is discarded), γ is re-seated at the nearest path
          point, the anti-windup filter zeroed, and adaptation is frozen until the error
          is below half the bound again;
        * anything else (non-finite or absurd state, an internal error, a confirmed jump
          of the vehicle): γ re-seated, filter zeroed, non-finite estimates replaced by
          the initial ones.
        """
        self._needs_reseat = None
        self.counters.recoveries[why] += 1
        st = self.state
        if why == "at_bound":
            x, x0 = list(st.as_tuple()), self._initial_state.as_tuple()
            for i in self._at_bound_since:
                x[i] = x0[i]
            self.state = ControllerState.from_sequence(x)
            self._at_bound_since.clear()
            what = "estimates long at a bound reset to their initial values"
        else:
            if why == "path_error":
                self._diverged_episode = True
                old = [sn for sn in self._snapshots if sn[0] <= t_us - 10_000_000]
                _, vc, phi = old[-1] if old else self._snapshots[0]
                st = st._replace(vc_hat=vc, phi_hat=phi)
            self.state = reseat(self.ctrl, st, here[0], here[1], self._initial_state)
            what = (f"γ re-seated at {self.state.gamma:.2f} m, the nearest path point to "
                    f"({here[0]:.1f}, {here[1]:.1f}) m; anti-windup filter reset"
                    + ("; estimates of 10 s before restored, adaptation frozen until back"
                       if why == "path_error" else ""))
        if t_us - self._last_recovery_log.get(why, -(1 << 62)) < 5_000_000:
            return []  # logged and announced at most once per 5 s (vehicle time) per reason
        self._last_recovery_log[why] = t_us
        self.log(f"controller recovery ({why}): {what}")
        return [codecs.statustext(f"vesselguide: recovery ({why})")]

    def _zero(self, now: float, t_us: int | None = None):
        t = self._last_time_usec if t_us is None else t_us
        if self.estimator is not None:  # zero thrust from this step on, or just after the last
            self.estimator.applied(t if t_us is not None else t + 1, (0.0, 0.0, 0.0))
        self.counters.zero_setpoints += 1
        self._last_send_wall = now
        return codecs.encode_setpoint(
            self.s.encoder, (0.0, 0.0, 0.0), target_system=self.s.vehicle_system_id,
            target_component=self.s.vehicle_component_id, time_usec=t, rc=self.s.rc)

    def _supervise(self, msg, now: float) -> list:
        """The vehicle supervisor's view of the message; one zero setpoint when it takes
        the permission to command away (operator disarm or mode change)."""
        was = self.vehicle.may_command and self.vehicle.heartbeat is not None
        out = self.vehicle.handle(msg, now)
        if was and not self.vehicle.may_command:
            out.append(self._zero(now))
            self._hold, self._last_fresh_wall, self.stale = True, None, False
        return out

    # ---- the clock ----------------------------------------------------------------------
    def _wanted_streams(self) -> list[int]:
        ids = [mavlink.MAVLINK_MSG_ID_ATTITUDE]
        if self.s.position_source is PositionSource.GLOBAL:
            ids.append(mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT)
        if self.s.position_source is PositionSource.LOCAL:  # global carries ground velocity
            ids.append(mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED)
        if self.s.velocity_source is VelocitySource.WATER:
            ids.append(mavlink.MAVLINK_MSG_ID_DEBUG_VECT)
        return ids

    def _stream_requests(self, now: float) -> list:
        if now < self._next_stream_request:
            return []
        self._next_stream_request = now + self.s.stream_retry_s
        interval_us = round(self.period_s * 1e6)
        return [mavlink.MAVLink_command_long_message(
            self.s.vehicle_system_id, self.s.vehicle_component_id,
            mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0, float(mid), float(interval_us),
            0, 0, 0, 0, 0) for mid in self._wanted_streams()]

    def heartbeat(self):
        return mavlink.MAVLink_heartbeat_message(
            mavlink.MAV_TYPE_ONBOARD_CONTROLLER, mavlink.MAV_AUTOPILOT_INVALID, 0, 0,
            mavlink.MAV_STATE_ACTIVE, 3)

    def _tick(self, now: float) -> list:
        out: list = []
        if now >= self._next_heartbeat:
            self._next_heartbeat = now + self.s.heartbeat_s
            out.append(self.heartbeat())
        if self._started is None:
            self._started = now
        out += self.vehicle.tick(now) if self.vehicle_seen else []
        if not self.vehicle_seen:
            if now >= self._next_wait_line:
                self._next_wait_line = now + 5.0
                waited = now - self._started
                hint = (self.wait_hint() if self.wait_hint else "") or (
                    "check the connection URL and port, and the vehicle's system and "
                    "component ids ([bridge] vehicle_system_id, vehicle_component_id)")
                self.log(f"waiting for the vehicle's heartbeat (system {self.s.vehicle_system_id}"
                         f", component {self.s.vehicle_component_id})"
                         + (f" for {waited:.0f} s: {hint}" if waited >= 1.0 else ""))
            return out
        self._maybe_switch_to_observer(now)
        complete = self.assembler.complete() is not None
        if not self.streams_ok and not (complete and self.counters.steps > 0):
            out += self._stream_requests(now)
        elif self.counters.steps > 0 and not self.stale:
            # another GCS may have lowered a stream: ask again for those received too slowly
            slow = self._streams.slow(self._wanted_streams(), now)
            if slow:
                interval_us = round(self.period_s * 1e6)
                out += [mavlink.MAVLink_command_long_message(
                    self.s.vehicle_system_id, self.s.vehicle_component_id,
                    mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0, float(mid), float(interval_us),
                    0, 0, 0, 0, 0) for mid in slow]
        if self.counters.steps == 0 and now >= self._next_wait_line:
            self._next_wait_line = now + 5.0
            missing = self.assembler.missing()
            what = ", ".join(missing) if missing else "parts of one state within max_skew_s"
            self.log(f"waiting for telemetry: {what}")
        if self._last_fresh_wall is not None and self.vehicle.may_command:
            if not self.stale and now - self._last_fresh_wall > self.s.telemetry_timeout_s:
                self.stale = True
                self.counters.stale_events += 1
                self.log(f"no fresh telemetry for {now - self._last_fresh_wall:.1f} s: "
                         "zero thrust, adaptation frozen")
                out.append(codecs.statustext("vesselguide: telemetry stale, thrust zeroed"))
                out.append(self._zero(now))
            elif self.stale and now - self._last_send_wall >= self.s.keepalive_s:
                out.append(self._zero(now))
            elif (not self.stale and self._last_setpoint is not None
                  and now - self._last_send_wall >= self.s.keepalive_s):
                self.counters.keepalives += 1
                self._last_send_wall = now
                out.append(self._last_setpoint)
        if self._next_status is None:
            self._next_status = now + self.s.status_period_s
            self._status_t0 = now
        elif now >= self._next_status:
            self.log(self.status_line(now))
            self._next_status = now + self.s.status_period_s
        return out

    def _maybe_switch_to_observer(self, now: float) -> None:
        """Water velocity configured but none arrives while attitude and position do (for
        water_wait_s of wall time, before any step): switch to the observer, once, saying so."""
        if (self.s.velocity_source is not VelocitySource.WATER or self.counters.steps
                or "water" in self.assembler.latest
                or not {"attitude", "position"} <= set(self.assembler.latest)):
            self._no_water_since = None
            return
        if self._no_water_since is None:
            self._no_water_since = now
        elif now - self._no_water_since >= self.s.water_wait_s:
            self.log(f"no DEBUG_VECT {self.s.water_velocity_name} for "
                     f"{now - self._no_water_since:.1f} s while attitude and position arrive: "
                     "switching to the observer velocity source (GNSS + heading + model)")
            self.s = replace(self.s, velocity_source=VelocitySource.OBSERVER)
            self.assembler.need.discard("water")
            self.estimator = VelocityEstimator(self.ctrl.model, self.s.observer, self.state)

    def status_line(self, now: float) -> str:
        c = self.counters
        span = max(now - (self._status_t0 or now), 1e-9)
        rate = self._status_steps / span
        self._status_steps, self._status_t0 = 0, now
        rec = self.last_record
        if rec is None:
            head = "no control step yet"
        else:
            head = (f"t={rec.t_ms / 1000:.1f} s path error {rec.pos_err_m:.3f} m heading "
                    f"{math.degrees(rec.heading_err_rad):+.2f} deg, current "
                    f"({rec.state.vc_hat[0]:+.3f}, {rec.state.vc_hat[1]:+.3f}) m/s")
        rej = sum(c.rejected.values())
        detail = ", ".join(f"{k} {v}" for k, v in sorted(c.rejected.items()))
        return (f"{head}; {rate:.1f} steps/s; rejected {rej}"
                + (f" ({detail})" if detail else "")
                + f"; foreign {c.foreign}; saturated {sum(c.saturated)}"
                + (f"; {self.link_status()}" if self.link_status else "")
                + ("; STALE" if self.stale else "")
                + (f"; {self.vehicle.status()}" if self.vehicle.gated else ""))

    def shutdown(self, now: float) -> list:
        """Zero thrust, a few times over (UDP may drop one); nothing while the operator
        has the vehicle (a zero MANUAL_CONTROL would override the operator's own input)."""
        return [self._zero(now) for _ in range(3)] if self.vehicle.may_command else []
