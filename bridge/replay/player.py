"""Replay: the bridge's own decode-and-control path, fed from a recorded tlog.

The log's packets are decoded by pymavlink exactly as on a live link (see
:func:`sim.wire.tlog.read_tlog`; ``mavutil.mavlink_connection`` opens the same files, three
times slower), and every message goes through the same :class:`bridge.core.bridge.BridgeCore`
as in flight, in recorded order, with the log's timestamps as the wall clock and the
vehicle's timestamps for the controller's dt. What the core sends is collected instead
of sent.

With ``check``, the setpoints computed are compared with those the bridge recorded:
each control step of a live bridge logs its setpoint followed by a ``DEBUG_VECT
"VG_TAU"`` stamped with the state's time, so a recorded step is "the setpoint just
before a VG_TAU of time t".
"""

from __future__ import annotations

import math
import os
import struct
import sys
from collections import Counter, deque
from collections.abc import Callable
from dataclasses import dataclass, field, replace

from bridge.core.bridge import (
    FROM_GCS,
    WANTED,
    BridgeCore,
    BridgeSettings,
    StepRecord,
    VelocitySource,
)
from bridge.gcs import frontend as gcs
from controller.interface import Estimates, named
from controller.registry import build as build_controller
from sim.config import Config
from sim.runner import columns, make_row
from sim.wire import codecs
from sim.wire.mav import mavlink
from sim.wire.tlog import read_tlog


@dataclass
class RecordedStep:
    t_us: int
    fields: tuple
    tau: tuple[float, float, float]   # VG_TAU: the commanded wrench [N, N, N·m] (float32)


class Comparison:
    """Computed against recorded setpoints, matched by the state's time as they stream by.

    A step is computed when the vehicle's telemetry of time t is read, and the live
    bridge's setpoint for it was recorded just after, so at most a few are ever waiting
    for their partner; the waiting ones are bounded (``max_pending`` each way, the
    oldest dropped and left unmatched), so memory does not grow with the log.
    """

    def __init__(self, max_pending: int = 4096):
        self.max_pending = max_pending
        self._computed: dict[int, tuple] = {}
        self._recorded: dict[int, RecordedStep] = {}
        self.n_computed = self.n_recorded = self.n_compared = self.n_diff = 0
        self.first = None
        self.max_dtau = [0.0, 0.0, 0.0]
        self.sq = [0.0, 0.0, 0.0]

    def computed(self, t_us: int, fields: tuple, tau) -> None:
        self.n_computed += 1
        rec = self._recorded.pop(t_us, None)
        if rec is not None:
            self._match(t_us, fields, tau, rec)
        else:
            self._put(self._computed, t_us, (fields, tau))

    def recorded(self, rec: RecordedStep) -> None:
        self.n_recorded += 1
        comp = self._computed.pop(rec.t_us, None)
        if comp is not None:
            self._match(rec.t_us, comp[0], comp[1], rec)
        else:
            self._put(self._recorded, rec.t_us, rec)

    def _put(self, d: dict, k, v) -> None:
        d.pop(k, None)
        d[k] = v
        if len(d) > self.max_pending:
            del d[next(iter(d))]

    def _match(self, t_us, fields, tau, rec: RecordedStep) -> None:
        self.n_compared += 1
        if fields != rec.fields:
            self.n_diff += 1
            if self.first is None or t_us / 1e6 < self.first["t_s"]:
                self.first = {"t_s": t_us / 1e6, "computed": list(fields),
                              "recorded": list(rec.fields),
                              "tau_computed": [f32(x) for x in tau],
                              "tau_recorded": list(rec.tau)}
        for i in range(3):
            d = abs(f32(tau[i]) - rec.tau[i])
            self.max_dtau[i] = max(self.max_dtau[i], d)
            self.sq[i] += d * d

    def summary(self) -> dict:
        n = self.n_compared
        return {
            "steps_compared": n,
            "steps_recorded": self.n_recorded,
            "steps_computed": self.n_computed,
            "steps_differing": self.n_diff,
            "first_difference": self.first,
            "max_abs_dtau": list(self.max_dtau),
            "rms_dtau": [math.sqrt(s / n) if n else None for s in self.sq],
        }


@dataclass
class ReplayResult:
    rows: list[dict] | None                    # None unless replay(keep_rows=True)
    columns: tuple[str, ...]
    compare: Comparison
    running: RunningSummary
    messages: int = 0
    skipped: Counter = field(default_factory=Counter)
    velocity_source: str = "water"
    notes: list[str] = field(default_factory=list)
    counters: object = None
    log_span_s: float = 0.0
    #: the ground-station side replayed (bridge/gcs/frontend.py's log lines: missions, parameter
    #: changes, commands, state changes), each with the vehicle time [s] of its step
    gcs_events: list[dict] = field(default_factory=list)

    @property
    def n_rows(self) -> int:
        return self.running.n

    def comparison(self) -> dict:
        """How the computed setpoints differ from the recorded ones, step by step."""
        return self.compare.summary()

    def summary(self) -> dict:
        """sim.metrics.summarize of the rows (computed as they went by); {} if none."""
        return self.running.summary() if self.running.n else {}


def f32(v: float) -> float:
    """What a float32 field (VG_TAU) holds of v."""
    return struct.unpack("<f", struct.pack("<f", v))[0]


class ReplayInputError(Exception):
    """The log cannot be replayed (empty, not a tlog, nothing to control from): one line."""


@dataclass
class Prescan:
    water: bool = False             # the vehicle logged DEBUG_VECT VEL_WATER
    setpoint: str | None = None     # the setpoint message type the bridge recorded
    packets: int = 0                # MAVLink packets found
    attitude: bool = False          # the vehicle's ATTITUDE
    position: bool = False          # the vehicle's position, of the configured source
    mission: bool = False           # a mission item from the vehicle to the bridge
    heartbeat: bool = False         # the vehicle's HEARTBEAT


def prescan(path: str, settings: BridgeSettings, mission: bool = False) -> Prescan:
    """What the log holds for replay; stops reading as soon as everything is known
    (with ``mission``, also whether the bridge downloaded a mission)."""
    from bridge.core.bridge import PositionSource

    vehicle = (settings.vehicle_system_id, settings.vehicle_component_id)
    bridge = (settings.system_id, settings.component_id)
    pos_type = ("GLOBAL_POSITION_INT" if settings.position_source is PositionSource.GLOBAL
                else "LOCAL_POSITION_NED")
    p = Prescan()
    for m in read_tlog(path, wanted=WANTED_IDS):
        typ = m.get_type()
        if typ == "BAD_DATA":
            continue
        p.packets += 1
        if typ == "UNUSED":
            continue
        src = (m.get_srcSystem(), m.get_srcComponent())
        if src == vehicle:
            if typ == "DEBUG_VECT" and m.name == settings.water_velocity_name:
                p.water = True
            elif typ == "ATTITUDE":
                p.attitude = True
            elif typ == pos_type:
                p.position = True
            elif typ == "HEARTBEAT":
                p.heartbeat = True
            elif typ in ("MISSION_ITEM_INT", "MISSION_ITEM") and (
                    m.target_system, m.target_component) == bridge:
                p.mission = True
        elif src == bridge and p.setpoint is None and typ in codecs.SETPOINT_TYPES:
            p.setpoint = typ
        # a bridge steps only once it has seen the vehicle's heartbeat, so that is known
        # by the bridge's first setpoint
        if p.water and p.setpoint and p.attitude and p.position and (p.mission or not mission):
            break
    return p


def check_usable(path: str, p: Prescan, settings: BridgeSettings) -> None:
    """Raise ReplayInputError saying why the log cannot be replayed, if it cannot."""
    if os.path.getsize(path) == 0:
        raise ReplayInputError("the log is empty")
    if p.packets == 0:
        raise ReplayInputError("not a tlog: no MAVLink packet in it")
    ids = f"system {settings.vehicle_system_id} component {settings.vehicle_component_id}"
    if not p.attitude and not p.position:
        raise ReplayInputError(f"no usable telemetry: no ATTITUDE or position from the "
                               f"vehicle ({ids})")
    if not p.position:
        raise ReplayInputError(f"the log has no position to control from (no "
                               f"{settings.position_source.value} position from {ids})")
    if not p.attitude:
        raise ReplayInputError(f"no usable telemetry: no ATTITUDE from the vehicle ({ids})")


#: what a ground station sends the bridge's component (from any sender, as the daemon
#: takes them), replayed through bridge/gcs/frontend.py
GCS_TYPES = frozenset({"PARAM_REQUEST_LIST", "PARAM_REQUEST_READ", "PARAM_SET",
                       "COMMAND_LONG", "COMMAND_INT"})
#: the vehicle's side of the mission protocol, replayed through bridge/gcs/frontend.py
MISSION_TYPES = frozenset({"MISSION_COUNT", "MISSION_ITEM_INT", "MISSION_ITEM",
                           "MISSION_ACK", "MISSION_CURRENT"})

MAX_GCS_EVENTS = 1000  # kept in ReplayResult.gcs_events (memory bounded); the rest counted

#: the messages replay decodes; the others are counted from their header and skipped:
#: the daemon's (bridge/core/bridge.py) but the vehicle supervisor's identity and outputs, which
#: replay does not supervise, plus the bridge's own MISSION_REQUEST_LIST (where a download
#: starts, bridge/gcs/frontend.py) and its setpoints, every encoder of the table
WANTED_IDS = frozenset((WANTED - {mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION,
                                   mavlink.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW})
                      | FROM_GCS | {mavlink.MAVLINK_MSG_ID_MISSION_REQUEST_LIST}
                      | codecs.SETPOINT_IDS)

#: setpoint message type → the encoder that sends it (sim.wire.codecs.SETPOINT_CODECS)
ENCODER_OF = {c.message_type: codecs.Encoder(c.name) for c in codecs.SETPOINT_CODECS}


def replay(*, config: Config, path: str, settings: BridgeSettings,
           encoder_given: bool = False, sample_period_s: float | None = None,
           progress: Callable[[float], None] | None = None,
           on_row: Callable[[dict], None] | None = None,
           keep_rows: bool = True) -> ReplayResult:
    """Run the controller of ``config`` over the log at ``path``.

    Without ``encoder_given`` the encoder is the one whose setpoints the log recorded
    (so that ``--check`` compares like with like). Without VEL_WATER from the vehicle
    the observer velocity source is used. Both choices are stated in ``notes``.

    Streams: the log is read in chunks, each row (one per sample period) goes to
    ``on_row`` and into a running summary as it is made, setpoints are compared as they
    come; only with ``keep_rows`` are the rows also kept (for a report). Memory is then
    independent of the log's length. Raises ReplayInputError for a log that cannot be
    replayed, FileNotFoundError for a missing one.
    """
    sc = config.scenario
    settings, pre, path_from, notes = _prepare(config, path, settings, encoder_given)
    rows: list[dict] | None = [] if keep_rows else None
    running = RunningSummary()

    def row(r: dict) -> None:
        running.add(r)
        if rows is not None:
            rows.append(r)
        if on_row is not None:
            on_row(r)

    player = _Player(config, settings, pre, path_from, sample_period_s or sc.sample_period_s,
                     row)
    for msg in read_tlog(path, progress=progress, wanted=WANTED_IDS):
        player.message(msg)
    if progress is not None:
        progress(1.0)
    return player.result(rows, running, notes)


def _prepare(config: Config, path: str, settings: BridgeSettings, encoder_given: bool
             ) -> tuple[BridgeSettings, Prescan, str, list[str]]:
    """Check the log and choose what the log decides: (settings, prescan, [gcs] path_from,
    notes). The velocity source falls back to the observer without VEL_WATER; the
    encoder is the recorded one unless given."""
    notes: list[str] = []
    if not os.path.isfile(path):
        raise FileNotFoundError(path)
    try:
        path_from = gcs.gcs_settings(config).path_from
    except Exception as exc:  # noqa: BLE001 — a ConfigError, one line
        raise ReplayInputError(str(exc)) from None
    pre = prescan(path, settings, mission=path_from == "mission")
    check_usable(path, pre, settings)
    if path_from == "mission" and not pre.mission:
        raise ReplayInputError(
            "--path-from mission: the log holds no mission downloaded by the bridge (no "
            f"MISSION_ITEM_INT from the vehicle to {settings.system_id}/"
            f"{settings.component_id}); give the mission FILE")
    recorded_type = pre.setpoint
    if settings.velocity_source is VelocitySource.WATER and not pre.water:
        settings = replace(settings, velocity_source=VelocitySource.OBSERVER)
        notes.append(f"the log has no DEBUG_VECT {settings.water_velocity_name} from system "
                     f"{settings.vehicle_system_id}/{settings.vehicle_component_id}: "
                     "using the observer velocity source")
    if recorded_type and not encoder_given and ENCODER_OF[recorded_type] != settings.encoder:
        settings = replace(settings, encoder=ENCODER_OF[recorded_type])
        notes.append(f"the log's setpoints are {recorded_type}: encoding with "
                     f"{settings.encoder}")
    return settings, pre, path_from, notes


class _Player:
    """The core behind a passive GCS front end, fed the log one message at a time."""

    def __init__(self, config: Config, settings: BridgeSettings, pre: Prescan,
                 path_from: str, sample_period_s: float, row: Callable[[dict], None]):
        sc = config.scenario
        self.names = sc.model.unknown_names
        self.settings = settings
        self.path_from = path_from
        self.compare = Comparison()
        self.skipped: Counter = Counter()
        self.events: list[dict] = []
        ctrl = build_controller(sc.controller_type, sc)  # [controller] type or --controller
        self.rower = _Rower(config, sample_period_s, row, ctrl)
        x0 = sc.initial_controller_state
        self.core = core = BridgeCore(ctrl, ctrl.initial_state(), settings, sc.model.tau_max,
                                      sc.control_rate_hz, log=lambda line: None,
                                      prior=Estimates(x0.vc_hat, x0.phi_hat))
        # As live, control starts at the vehicle's first heartbeat: telemetry before it
        # only fills the assembler (a bridge started after the vehicle sees its streams
        # first; steps the live bridge did not make would change the controller's state,
        # unseen while a mission is awaited and its setpoints are zero). A log without
        # the vehicle's heartbeat is controlled from its start.
        core.vehicle_seen = not pre.heartbeat
        # as in flight (bridge/daemon/loop.py): missions, parameters and commands through
        # the GCS front end, passive: each applied at the message, so the step, the live
        # bridge did
        try:
            self.front = gcs.wrap(core, config, log=self._gcs_event, passive=True)
        except ValueError as exc:
            raise ReplayInputError(str(exc)) from None
        self.bridge_ids = (settings.system_id, settings.component_id)
        self.vehicle_ids = (settings.vehicle_system_id, settings.vehicle_component_id)
        self.last_bridge_setpoint = None
        self.mission_unused = False  # the log has a mission the bridge downloaded, not followed
        self.n = 0
        self.t_first = self.t_last = None

    def _gcs_event(self, line: str) -> None:  # what the front end did, at its vehicle time
        if len(self.events) < MAX_GCS_EVENTS:
            rec = self.core.last_record
            self.events.append({"t_s": rec.t_us / 1e6 if rec is not None else None,
                                "event": line})
        else:
            self.skipped["gcs_events_not_kept"] += 1

    def message(self, msg) -> None:
        """One message of the log, in recorded order."""
        self.n += 1
        typ = msg.get_type()
        skipped = self.skipped
        if typ == "BAD_DATA":
            skipped["truncated" if msg.reason == "truncated" else "bad_data"] += 1
            return
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        if typ == "UNUSED":
            skipped["bridge_output" if src == self.bridge_ids else "unused_type"] += 1
            return
        now = msg._timestamp  # pymavlink's: the tlog's time of the packet
        self.t_first = now if self.t_first is None else self.t_first
        self.t_last = now
        if src == self.bridge_ids:
            self._bridge_output(msg, typ, now)
            skipped["bridge_output"] += 1
            return
        if src != self.vehicle_ids and typ not in GCS_TYPES:
            skipped["other_component"] += 1
            return
        if typ in ("PARAM_VALUE", "STATUSTEXT"):  # the vehicle's: not fed to the core
            skipped["unused_type"] += 1
            return
        if (typ in ("MISSION_ITEM_INT", "MISSION_ITEM") and self.path_from != "mission"
                and (msg.target_system, msg.target_component) == self.bridge_ids):
            self.mission_unused = True
        self._input(msg, typ, now)

    def _input(self, msg, typ: str, now: float) -> None:
        """The vehicle's or a ground station's message, through the front end."""
        core = self.core
        before = core.counters.steps
        out = self.front.handle(msg, now)
        rec = core.last_record
        if core.counters.steps != before and rec is not None:
            sp = next((m for m in out if m.get_type() in codecs.SETPOINT_TYPES), None)
            if sp is not None:
                self.compare.computed(rec.t_us, codecs.setpoint_fields(sp), rec.tau)
            self.rower.step(rec)
        elif typ not in ("ATTITUDE", "LOCAL_POSITION_NED", "GLOBAL_POSITION_INT",
                         "DEBUG_VECT", "HEARTBEAT", "COMMAND_ACK") and not (
                typ in GCS_TYPES or typ in MISSION_TYPES):
            self.skipped["unused_type"] += 1

    def _bridge_output(self, msg, typ: str, now: float) -> None:
        """What the recorded bridge sent: setpoints to compare, GCS answers, failsafes."""
        if typ in codecs.SETPOINT_TYPES:
            self.last_bridge_setpoint = msg
        elif (typ == "DEBUG_VECT" and msg.name == codecs.TAU_REPORT_NAME
              and self.last_bridge_setpoint is not None):
            self.compare.recorded(RecordedStep(
                msg.time_usec, codecs.setpoint_fields(self.last_bridge_setpoint),
                (msg.x, msg.y, msg.z)))
            self.last_bridge_setpoint = None
        elif typ in ("MISSION_ACK", "MISSION_REQUEST_LIST", "PARAM_VALUE"):
            self.front.recorded_output(msg)
        elif typ == "STATUSTEXT":
            _recorded_failsafe(self.core, msg, now)

    def result(self, rows: list[dict] | None, running: RunningSummary,
               notes: list[str]) -> ReplayResult:
        """The replay's result once the log is read."""
        core, skipped = self.core, self.skipped
        if self.mission_unused:
            notes.append("the recorded bridge downloaded the vehicle's mission: replayed with "
                         "the configured path (--path-from mission replays the mission as "
                         "downloaded)")
        notes += self.front.replay_notes
        for reason, k in core.counters.rejected.items():
            skipped[f"rejected_{reason}"] += k
        if core.counters.foreign:
            skipped["foreign"] += core.counters.foreign
        span = (self.t_last - self.t_first) if self.t_first is not None else 0.0
        return ReplayResult(rows, columns(self.names), self.compare, running, self.n, skipped,
                            self.settings.velocity_source.value, notes, core.counters, span,
                            self.events)


#: the live core's staleness failsafe (BridgeCore.tick): recorded, as it ran on the wall
#: clock between messages, which replay does not have
STALE_TEXT = b"vesselguide: telemetry stale"


def _recorded_failsafe(core: BridgeCore, msg, now: float) -> None:
    """The recorded bridge went stale here (no fresh telemetry for telemetry_timeout_s of
    its wall clock, e.g. while it built a spline on a loaded machine): so does replay's
    core, with the live tick's own failsafe (:meth:`BridgeCore.enter_stale`: zero thrust
    applied; the next step holds the controller's state across the gap instead of
    integrating it). What it would send is not sent."""
    text = msg.text if isinstance(msg.text, bytes) else msg.text.encode()
    if text.startswith(STALE_TEXT):
        core.enter_stale(now)


class _Rower:
    """One row per sample period of the replayed steps (measured state, no truth)."""

    def __init__(self, config: Config, sample_period_s: float, sink, controller):
        self.sc, self.period, self.sink = config.scenario, sample_period_s, sink
        self.ctrl = controller
        self.next_t = -math.inf

    def step(self, rec: StepRecord) -> None:
        t = rec.t_us / 1e6
        if t + 1e-9 < self.next_t:
            return
        self.next_t = t + self.period
        meas = rec.measurement
        ev = self.ctrl.evaluate(rec.state, meas)
        xp = (*meas.eta, *meas.nu_r)
        self.sink(make_row(self.sc, t, xp, named(self.ctrl, rec.state), rec.tau,
                           ev.diagnostics, any(rec.saturated), None))


class RunningSummary:
    """:func:`sim.metrics.summarize` of rows seen one at a time, without keeping them:
    the same figures, bit for bit (same sums in the same order), for replay's rows
    (no truth: current and φ errors are None). Keeps the last 100 s of path error."""

    WINDOW_S = 100.0

    def __init__(self, unknown_names=None):
        self.n = 0
        self.first = self.last = None
        self._window: deque = deque()     # (t, pos_err) of the last 100 s
        self._conv_t = None               # t of the row after the last one ≥ threshold
        self._prev_bad = False
        self._any_bad = False
        self._max_tau = [0.0, 0.0, 0.0]
        self._sat = 0.0
        self._effort = [0.0, 0.0, 0.0]
        self._v4_all = True
        self._v4_prev = None
        self._v4_max_inc = None

    def add(self, r: dict) -> None:
        from sim.metrics import CONVERGED_POS_ERR_M

        if self.first is None:
            self.first = r
        prev = self.last
        self.n += 1
        t, e = r["t"], r["pos_err"]
        if self._prev_bad:
            self._conv_t = t
        bad = not e < CONVERGED_POS_ERR_M
        self._prev_bad = bad
        self._any_bad |= bad
        self._window.append((t, e))
        w = self._window
        while w[0][0] < t - self.WINDOW_S - 1e-9:
            w.popleft()
        for i, k in enumerate(("tau_u", "tau_v", "tau_r")):
            self._max_tau[i] = max(self._max_tau[i], abs(r[k]))
            if prev is not None:
                self._effort[i] += 0.5 * (abs(prev[k]) + abs(r[k])) * (t - prev["t"])
        self._sat += r.get("saturated") or 0.0
        v = r.get("V4")
        if v is None:
            self._v4_all = False
        elif self._v4_prev is not None:
            inc = v - self._v4_prev
            self._v4_max_inc = inc if self._v4_max_inc is None else max(self._v4_max_inc, inc)
        self._v4_prev = v
        self.last = r

    def summary(self) -> dict:
        last, t0, t1 = self.last, self.first["t"], self.last["t"]
        names = [k[len("phi_hat_"):] for k in last if k.startswith("phi_hat_")]
        sel = [e for ti, e in self._window if ti >= t1 - self.WINDOW_S - 1e-9]
        if self._prev_bad:
            conv = None
        else:
            conv = self._conv_t if self._any_bad else float(t0)
        return {
            "duration_s": t1 - t0,
            "final_pos_err_m": last["pos_err"],
            "final_heading_err_rad": last["heading_err"],
            "t_converge_s": None if conv is None else float(conv),
            "rms_pos_err_last_100s_m": math.sqrt(sum(e * e for e in sel) / len(sel)),
            "max_pos_err_last_100s_m": max(sel),
            "rms_window_s": min(self.WINDOW_S, t1 - t0),  # as sim.metrics.summarize
            "vc_hat": ([last["vc_hat_n"], last["vc_hat_e"]]
                       if last.get("vc_hat_n") is not None else None),  # None: a PID
            "vc_err_m_s": None,
            "phi_hat": ({n: last[f"phi_hat_{n}"] for n in names}
                        if last.get("vc_hat_n") is not None else None),
            "phi_rel_err_pct": None,
            "V4_max_increase": (self._v4_max_inc if self._v4_all and self.n > 1 else None),
            "max_abs_tau": list(self._max_tau),
            "saturated_fraction": self._sat / self.n,
            "control_effort": list(self._effort),
        }


def tty_progress(stream=sys.stderr):
    """A one-line progress bar on a terminal; None (quiet) when not a TTY."""
    if not stream.isatty():
        return None

    def show(frac: float) -> None:
        width = 30
        full = int(frac * width)
        stream.write(f"\rreplay [{'#' * full}{'.' * (width - full)}] {100 * frac:5.1f} %")
        if frac >= 1.0:
            stream.write("\n")
        stream.flush()

    return show
