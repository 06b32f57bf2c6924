"""Replay: the bridge's own decode-and-control path, fed from a recorded tlog.

The log's packets are decoded by pymavlink exactly as on a live link (see
:func:`bridge.tlog.read_tlog`; ``mavutil.mavlink_connection`` opens the same files, three
times slower), and every message goes through the same :class:`bridge.core.BridgeCore`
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
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field, replace

from sim.runner import columns, make_row

from . import codecs
from .config import Config
from .core import BridgeCore, BridgeSettings, StepRecord, VelocitySource
from .mav import mavlink
from .tlog import read_tlog


@dataclass
class RecordedStep:
    t_us: int
    fields: tuple
    tau: tuple[float, float, float]   # VG_TAU: the commanded wrench [N, N, N·m] (float32)


@dataclass
class ReplayResult:
    rows: list[dict]
    columns: tuple[str, ...]
    computed: dict[int, tuple]                 # t_us → (setpoint fields, τ [N])
    recorded: dict[int, RecordedStep]
    messages: int = 0
    skipped: Counter = field(default_factory=Counter)
    velocity_source: str = "water"
    notes: list[str] = field(default_factory=list)
    counters: object = None
    log_span_s: float = 0.0

    def comparison(self) -> dict:
        """How the computed setpoints differ from the recorded ones, step by step."""
        common = sorted(set(self.computed) & set(self.recorded))
        first = None
        n_diff = 0
        max_dtau = [0.0, 0.0, 0.0]
        sq = [0.0, 0.0, 0.0]
        for t in common:
            fields, tau = self.computed[t]
            rec = self.recorded[t]
            if fields != rec.fields:
                n_diff += 1
                if first is None:
                    first = {"t_s": t / 1e6, "computed": list(fields), "recorded": list(rec.fields)}
            for i in range(3):
                d = abs(f32(tau[i]) - rec.tau[i])
                max_dtau[i] = max(max_dtau[i], d)
                sq[i] += d * d
        n = len(common)
        return {
            "steps_compared": n,
            "steps_recorded": len(self.recorded),
            "steps_computed": len(self.computed),
            "steps_differing": n_diff,
            "first_difference": first,
            "max_abs_dtau": max_dtau,
            "rms_dtau": [math.sqrt(s / n) if n else None for s in sq],
        }


def f32(v: float) -> float:
    """What a float32 field (VG_TAU) holds of v."""
    return struct.unpack("<f", struct.pack("<f", v))[0]


def prescan(path: str, settings: BridgeSettings) -> tuple[bool, str | None]:
    """Whether the vehicle logged DEBUG_VECT VEL_WATER, and which setpoint message the
    bridge recorded (None if none). Stops reading as soon as both are known."""
    vehicle = (settings.vehicle_system_id, settings.vehicle_component_id)
    bridge = (settings.system_id, settings.component_id)
    water, setpoint = False, None
    for m in read_tlog(path):
        typ = m.get_type()
        if typ == "BAD_DATA":
            continue
        src = (m.get_srcSystem(), m.get_srcComponent())
        if src == vehicle and typ == "DEBUG_VECT" and m.name == settings.water_velocity_name:
            water = True
        elif src == bridge and setpoint is None and typ in codecs.SETPOINT_TYPES:
            setpoint = typ
        if water and setpoint:
            break
    return water, setpoint


#: the messages replay decodes; the others are counted from their header and skipped
WANTED_IDS = frozenset({
    mavlink.MAVLINK_MSG_ID_HEARTBEAT, mavlink.MAVLINK_MSG_ID_ATTITUDE,
    mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
    mavlink.MAVLINK_MSG_ID_DEBUG_VECT, mavlink.MAVLINK_MSG_ID_COMMAND_ACK,
    mavlink.MAVLINK_MSG_ID_MANUAL_CONTROL, mavlink.MAVLINK_MSG_ID_RC_CHANNELS_OVERRIDE,
    mavlink.MAVLINK_MSG_ID_SET_ACTUATOR_CONTROL_TARGET,
})

ENCODER_OF = {"MANUAL_CONTROL": codecs.Encoder.MANUAL_CONTROL,
              "RC_CHANNELS_OVERRIDE": codecs.Encoder.RC_OVERRIDE,
              "SET_ACTUATOR_CONTROL_TARGET": codecs.Encoder.ACTUATOR_CONTROL_TARGET}


def replay(*, config: Config, path: str, settings: BridgeSettings,
           encoder_given: bool = False, sample_period_s: float | None = None,
           progress: Callable[[float], None] | None = None) -> ReplayResult:
    """Run the controller of ``config`` over the log at ``path``.

    Without ``encoder_given`` the encoder is the one whose setpoints the log recorded
    (so that ``--check`` compares like with like). Without VEL_WATER from the vehicle
    the observer velocity source is used. Both choices are stated in ``notes``.
    """
    sc = config.scenario
    names = sc.model.unknown_names
    notes: list[str] = []
    if not os.path.isfile(path):
        raise FileNotFoundError(path)
    water, recorded_type = prescan(path, settings)
    if settings.velocity_source is VelocitySource.WATER and not water:
        settings = replace(settings, velocity_source=VelocitySource.OBSERVER)
        notes.append(f"the log has no DEBUG_VECT {settings.water_velocity_name} from system "
                     f"{settings.vehicle_system_id}/{settings.vehicle_component_id}: "
                     "using the observer velocity source")
    if recorded_type and not encoder_given and ENCODER_OF[recorded_type] != settings.encoder:
        settings = replace(settings, encoder=ENCODER_OF[recorded_type])
        notes.append(f"the log's setpoints are {recorded_type}: encoding with "
                     f"{settings.encoder}")
    steps: list[StepRecord] = []
    computed: dict[int, tuple] = {}
    core = BridgeCore(sc.controller, sc.initial_controller_state, settings, sc.model.tau_max,
                      sc.control_rate_hz, log=lambda line: None)
    core.vehicle_seen = True  # no handshake in a log: telemetry counts from the start
    bridge_ids = (settings.system_id, settings.component_id)
    vehicle_ids = (settings.vehicle_system_id, settings.vehicle_component_id)
    recorded: dict[int, RecordedStep] = {}
    last_bridge_setpoint = None
    skipped: Counter = Counter()
    n = 0
    t_first = t_last = None
    for msg in read_tlog(path, progress=progress, wanted=WANTED_IDS):
        n += 1
        typ = msg.get_type()
        if typ == "BAD_DATA":
            skipped["truncated" if msg.reason == "truncated" else "bad_data"] += 1
            continue
        if typ == "UNUSED":
            src = (msg.get_srcSystem(), msg.get_srcComponent())
            skipped["bridge_output" if src == bridge_ids else "unused_type"] += 1
            continue
        now = msg._timestamp
        t_first = now if t_first is None else t_first
        t_last = now
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        if src == bridge_ids:
            if typ in codecs.SETPOINT_TYPES:
                last_bridge_setpoint = msg
            elif (typ == "DEBUG_VECT" and msg.name == codecs.TAU_REPORT_NAME
                  and last_bridge_setpoint is not None):
                recorded[msg.time_usec] = RecordedStep(
                    msg.time_usec, codecs.setpoint_fields(last_bridge_setpoint),
                    (msg.x, msg.y, msg.z))
                last_bridge_setpoint = None
            skipped["bridge_output"] += 1
            continue
        if src != vehicle_ids:
            skipped["other_component"] += 1
            continue
        before = core.counters.steps
        out = core.handle(msg, now)
        if core.counters.steps != before and core.last_record is not None:
            rec = core.last_record
            sp = next((m for m in out if m.get_type() in codecs.SETPOINT_TYPES), None)
            if sp is not None:
                computed[rec.t_us] = (codecs.setpoint_fields(sp), rec.tau)
            steps.append(rec)
        elif typ not in ("ATTITUDE", "LOCAL_POSITION_NED", "GLOBAL_POSITION_INT",
                         "DEBUG_VECT", "HEARTBEAT", "COMMAND_ACK"):
            skipped["unused_type"] += 1
    if progress is not None:
        progress(1.0)
    for reason, k in core.counters.rejected.items():
        skipped[f"rejected_{reason}"] += k
    if core.counters.foreign:
        skipped["foreign"] += core.counters.foreign
    rows = _rows(config, steps, sample_period_s or sc.sample_period_s)
    return ReplayResult(rows, columns(names), computed, recorded, n, skipped,
                        settings.velocity_source.value, notes, core.counters,
                        (t_last - t_first) if t_first is not None else 0.0)


def _rows(config: Config, steps, sample_period_s: float) -> list[dict]:
    """One row per sample period of the replayed steps (measured state, no truth)."""
    sc = config.scenario
    ctrl = sc.controller
    out = []
    next_t = -math.inf
    for rec in steps:
        meas = rec.measurement
        t = rec.t_us / 1e6
        if t + 1e-9 < next_t:
            continue
        next_t = t + sample_period_s
        xc = rec.state.as_tuple()
        ev = ctrl.evaluate(xc, meas)
        xp = (*meas.eta, *meas.nu_r)
        out.append(make_row(sc, t, xp, xc, rec.tau, ev.diagnostics, any(rec.saturated), None))
    return out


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
