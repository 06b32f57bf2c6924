"""``vesselguide calibrate``: identify the setpoint calibration of a vehicle.

An excitation run sends MANUAL_CONTROL staircases, one axis at a time, to the vehicle
armed in MANUAL at the surface in still water: each axis steps through levels of
alternating sign and growing magnitude (:func:`schedule`), each held long enough to
show both the transient and the plateau. The run's tlog (our setpoints and the
vehicle's ATTITUDE, LOCAL_POSITION_NED and SERVO_OUTPUT_RAW) is then identified
(:func:`identify`), exactly as a tlog given with ``--from-log``:

1. the time each level took effect on the vehicle's clock: the first SERVO_OUTPUT_RAW
   whose outputs changed after the setpoint was sent (so the link's and the speedup's
   lag do not enter), else the vehicle time at which it was sent;
2. per axis, the measured motion x(t) (body surge and sway velocity from the NED
   velocity and the heading; the yaw rate), and with the known inertia m of the axis
   ([vessel] m_u_kg, m_v_kg, I_r_kg_m2), for every pair of consecutive samples inside
   one level j, the integral of m ẋ = F_j − d₁ x − d₂ x|x|:

       m (x_{k+1} − x_k) = F_j Δt − d₁ ∫x dt − d₂ ∫x|x| dt,

   linear in the unknown forces F_j of the levels and the drag d₁, d₂, solved by least
   squares (levels at zero command have F = 0). The transients fix the scale (through
   m), the plateaus the drag;
3. the calibration curve (sim/wire/calibration.py) fitted to the (command, force)
   pairs: levels whose force is below half the curve's are in the deadband, d is the
   midpoint between the largest such command and the smallest one with a force, and
   the full scale G and exponent p come from a least-squares fit of log|F| against
   log|c| over the levels outside it.

Against SITL (``--autopilot ardusub|ardurover [--physics builtin|bundled]``) the
firmware is started as by ``vesselguide sitl --autopilot`` with the current switched off
(SIM_WIND_SPD 0 for ArduSub's model, SIM_TIDE_SPEED 0 for ArduRover's motorboat, a zero
[current] for the bundled plant, which is started as the JSON physics and released at
``firmware.RELEASE_S``), armed in MANUAL, excited on the axes the frame has
(``firmware.frame_axes``: a skid-steer boat has no sway), and stopped. ArduSub is sent
MANUAL_CONTROL; ArduRover the config's RC overrides ([rc_override], its whole steps), the
setpoint its MANUAL mode reads. An axis the frame lacks keeps the linear map of its
``tau_max`` in the section. With bundled physics the chain's truth is the config's own:
its [thrusters] through the mixer give ``tau_max`` at full command, linearly. The result
is the ``[bridge.calibration]`` section, on stdout or ``--out``.
"""

from __future__ import annotations

import math
import shutil
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import NamedTuple

import numpy as np

from sim.config import Config, ConfigError
from sim.wire import calibration
from sim.wire.calibration import AXES, AxisCalibration, Calibration

Vec3 = tuple[float, float, float]

#: default staircase magnitudes (fraction of full command): dense where deadbands sit
LEVELS = (0.04, 0.08, 0.11, 0.14, 0.18, 0.25, 0.35, 0.5, 0.7, 1.0)
HOLD_S = (3.0, 3.0, 1.0)     # vehicle seconds per level: surge, sway, yaw
REST_S = 3.0                 # zero command before each axis
SEND_HZ = 50.0               # setpoints per vehicle second during the excitation
#: telemetry asked for (vehicle time): the yaw rate settles within about 0.1 s, so ATTITUDE
#: is fast; surge and sway settle in seconds
#: (SIM_STATE, the simulator's own state, only exists in SITL: there it is the velocity used)
STREAMS = {30: 100.0, 32: 20.0, 36: 100.0, 108: 50.0}
#: ATTITUDE, LOCAL_POSITION_NED, SERVO_OUTPUT_RAW, SIM_STATE
MIN_HOLD_S = 0.3             # shorter constant commands are not levels


class CalibrationError(Exception):
    """A calibration that cannot be done as asked (one line; exit status 2)."""


# ---- the excitation ---------------------------------------------------------------------

class Step(NamedTuple):
    """One step of an excitation plan: a command held for a duration of vehicle time."""

    duration_s: float
    command: Vec3   # (c_surge, c_sway, c_yaw), fractions of full command


def schedule(levels=LEVELS, hold_s=HOLD_S, rest_s=REST_S, axes=(0, 1, 2)) -> list[Step]:
    """The plan: for each axis a rest, then +a, −a for every magnitude a, then a final
    rest."""
    out = []
    for i in axes:
        out.append(Step(rest_s, (0.0, 0.0, 0.0)))
        for a in levels:
            for s in (1.0, -1.0):
                c = [0.0, 0.0, 0.0]
                c[i] = s * a
                out.append(Step(hold_s[i], tuple(c)))
    out.append(Step(rest_s, (0.0, 0.0, 0.0)))
    return out


def manual_control(cmd: Vec3, target_system: int = 1):
    from sim.wire.codecs import Encoder, encode_setpoint
    return encode_setpoint(Encoder.MANUAL_CONTROL, cmd, target_system=target_system,
                           target_component=1, time_usec=0)


def rc_override(cmd: Vec3, rc, target_system: int = 1):
    """The RC override of ``cmd`` on the mapping ``rc`` (ArduRover's MANUAL inputs)."""
    from sim.wire.codecs import Encoder, encode_setpoint
    return encode_setpoint(Encoder.RC_OVERRIDE, cmd, target_system=target_system,
                           target_component=1, time_usec=0, rc=rc)


# ---- reading a run ------------------------------------------------------------------------

class Command(NamedTuple):
    t: float        # the vehicle time it was sent at (or took effect at)
    cmd: Vec3       # (cx, cy, cr)


class AttitudeSample(NamedTuple):
    t: float
    yaw: float
    yaw_rate: float


class VelocitySample(NamedTuple):
    t: float
    vn: float
    ve: float


class ServoSample(NamedTuple):
    t: float
    outputs: tuple[int, ...]   # servo1..8 [µs]


@dataclass
class Recording:
    """What identification needs from a log, on the vehicle's clock [s] (records as the
    NamedTuples above; plain tuples of the same fields do too)."""

    commands: list[Command] = field(default_factory=list)       # in log order
    attitude: list[AttitudeSample] = field(default_factory=list)
    velocity: list[VelocitySample] = field(default_factory=list)  # of LOCAL_POSITION_NED
    sim_velocity: list[VelocitySample] = field(default_factory=list)  # of SIM_STATE (SITL)
    servos: list[ServoSample] = field(default_factory=list)


def read_log(path: str | Path, rc=None) -> Recording:
    """Our MANUAL_CONTROL (or RC_CHANNELS_OVERRIDE, read on the mapping ``rc`` as the
    firmware reads it; default: the default mapping) and the vehicle's telemetry from a
    tlog. A setpoint's time is the vehicle time of the newest vehicle message before it in
    the log."""
    from sim.wire.codecs import RcMapping, decode_setpoint
    from sim.wire.tlog import BadRecord, read_tlog

    rc = rc or RcMapping()
    rec = Recording()
    t_vehicle = None
    target = None
    try:
        for m in read_tlog(path):
            if isinstance(m, BadRecord):
                continue
            typ = m.get_type()
            if typ == "MANUAL_CONTROL":
                if target is None:
                    target = m.target
                if m.target == target and t_vehicle is not None:
                    rec.commands.append(Command(t_vehicle, (m.x / 1000.0, m.y / 1000.0,
                                                            m.r / 1000.0)))
                continue
            if typ == "RC_CHANNELS_OVERRIDE":
                if target is None:
                    target = m.target_system
                if m.target_system == target and t_vehicle is not None:
                    sp = decode_setpoint(m, system_id=target, component_id=m.target_component,
                                         rc=rc)
                    rec.commands.append(Command(t_vehicle, sp.tau_norm))
                continue
            if target is None or m.get_srcSystem() != target:
                continue
            if typ == "ATTITUDE":
                t_vehicle = m.time_boot_ms / 1000.0
                rec.attitude.append(AttitudeSample(t_vehicle, m.yaw, m.yawspeed))
            elif typ == "LOCAL_POSITION_NED":
                t_vehicle = m.time_boot_ms / 1000.0
                rec.velocity.append(VelocitySample(t_vehicle, m.vx, m.vy))
            elif typ == "SIM_STATE" and t_vehicle is not None:  # no stamp: the ATTITUDE's
                rec.sim_velocity.append(VelocitySample(t_vehicle, m.vn, m.ve))
            elif typ == "SERVO_OUTPUT_RAW":
                rec.servos.append(ServoSample(m.time_usec / 1e6, tuple(
                    getattr(m, f"servo{i}_raw") for i in range(1, 9))))
    except OSError as exc:
        raise CalibrationError(f"{path}: cannot read: {exc.strerror or exc}") from None
    return rec


@dataclass(frozen=True)
class Level:
    t0: float     # vehicle time the level took effect [s]
    t1: float     # … and ended
    cmd: Vec3


def levels_of(rec: Recording, min_hold_s: float = MIN_HOLD_S) -> list[Level]:
    """Runs of one constant command, with the times they took effect on the vehicle."""
    runs: list[Command] = []
    for t, cmd in rec.commands:
        if runs and runs[-1].cmd == cmd:
            continue
        runs.append(Command(t, cmd))
    if not runs:
        return []
    servos = [ServoSample(*s) for s in rec.servos]
    servo_t = np.array([s.t for s in servos]) if servos else np.zeros(0)
    starts = []
    for t, _ in runs:
        starts.append(_effect_time(t, servo_t, servos))
    end = max([t for t, *_ in rec.attitude] + [t for t, *_ in rec.velocity] + [runs[-1].t])
    out = []
    for k, (_t, cmd) in enumerate(runs):
        t0 = starts[k]
        t1 = starts[k + 1] if k + 1 < len(runs) else end
        if t1 - t0 >= min_hold_s:
            out.append(Level(t0, t1, cmd))
    return out


def _effect_time(t_sent: float, servo_t, servos: list[ServoSample]) -> float:
    """The first SERVO_OUTPUT_RAW within 0.5 s after a setpoint was sent whose outputs
    changed (the change happened before it), else the time the setpoint was sent."""
    if len(servo_t) < 2:
        return t_sent
    i = int(np.searchsorted(servo_t, t_sent - 0.05))
    i = max(i, 1)
    ref = servos[i - 1].outputs
    while i < len(servos) and servos[i].t <= t_sent + 0.5:
        if servos[i].outputs != ref:
            return servos[i].t
        i += 1
    return t_sent


def axis_signal(rec: Recording, axis: int, velocity: str = "auto"
                ) -> tuple[np.ndarray, np.ndarray]:
    """(t, x): surge u or sway v [m/s] (NED velocity turned by the heading interpolated at
    its time), or the yaw rate r [rad/s] as the heading's difference quotient (ATTITUDE's
    yawspeed is the low-passed gyro, which smears the yaw transient; the heading is
    integrated from the raw increments). ``velocity``: "sim" (SIM_STATE), "ekf"
    (LOCAL_POSITION_NED) or "auto" (SIM_STATE when the log has it)."""
    if len(rec.attitude) < 3:
        raise CalibrationError("no ATTITUDE in the log: nothing to measure the motion by")
    att = np.array(rec.attitude)
    if axis == 2:
        t, psi = att[:, 0], np.unwrap(att[:, 1])
        ok = np.diff(t) > 0
        return (0.5 * (t[1:] + t[:-1]))[ok], (np.diff(psi)[ok] / np.diff(t)[ok])
    src = rec.sim_velocity if (velocity == "sim" or (velocity == "auto"
                                                      and rec.sim_velocity)) else rec.velocity
    if not src and velocity == "sim":
        raise CalibrationError("no SIM_STATE in the log (only SITL firmware sends it): use "
                               "--velocity-from local_position")
    if not src:
        raise CalibrationError("no LOCAL_POSITION_NED (nor SIM_STATE) in the log: no "
                               "velocity to measure surge and sway by")
    vel = np.array(src)
    psi = np.interp(vel[:, 0], att[:, 0], np.unwrap(att[:, 1]))
    c, s = np.cos(psi), np.sin(psi)
    x = c * vel[:, 1] + s * vel[:, 2] if axis == 0 else -s * vel[:, 1] + c * vel[:, 2]
    return vel[:, 0], x


# ---- identification --------------------------------------------------------------------------

@dataclass(frozen=True)
class AxisFit:
    axis: str
    commands: tuple[float, ...]     # the levels' commands
    forces: tuple[float, ...]       # their identified forces [N or N·m]
    drag: tuple[float, float]       # d₁ (linear), d₂ (quadratic)
    calibration: AxisCalibration
    rms_residual: float             # of the curve fit, relative to the full scale


class LevelForces(NamedTuple):
    commands: tuple[float, ...]     # the active levels' commands on the axis
    forces: tuple[float, ...]       # their identified forces [N or N·m]
    drag: tuple[float, float]       # d₁ (linear), d₂ (quadratic)


def level_forces(t, x, levels: list[Level], axis: int, inertia: float,
                 margin_s: float = 0.0) -> LevelForces:
    """The least squares of the module's docstring: the levels' forces and the drag.
    Samples within ``margin_s`` of a level's ends are left out (a difference quotient
    stamped at its midpoint averages half an interval on each side)."""
    others = [i for i in range(3) if i != axis]
    used = [lv for lv in levels if all(lv.cmd[i] == 0.0 for i in others)]
    active = [lv for lv in used if lv.cmd[axis] != 0.0]
    if not active:
        raise CalibrationError(f"no excitation of {AXES[axis]} in the log (a MANUAL_CONTROL "
                               f"held ≥ {MIN_HOLD_S:g} s on that axis alone)")
    col = {id(lv): j for j, lv in enumerate(active)}
    rows, rhs = [], []
    n = len(active)
    for lv in used:
        k = np.nonzero((t >= lv.t0 + margin_s) & (t <= lv.t1 - margin_s))[0]
        for a, b in zip(k[:-1], k[1:], strict=True):
            dt = t[b] - t[a]
            if not dt > 0.0:
                continue
            row = np.zeros(n + 2)
            if id(lv) in col:
                row[col[id(lv)]] = dt
            row[n] = -0.5 * (x[a] + x[b]) * dt
            row[n + 1] = -0.5 * (x[a] * abs(x[a]) + x[b] * abs(x[b])) * dt
            rows.append(row)
            rhs.append(inertia * (x[b] - x[a]))
    if len(rows) < n + 2:
        raise CalibrationError(f"too few {AXES[axis]} samples inside the levels "
                               f"({len(rows)}) to identify {n} forces and the drag")
    A, y = np.array(rows), np.array(rhs)
    sol, *_ = np.linalg.lstsq(A, y, rcond=None)
    return LevelForces(tuple(lv.cmd[axis] for lv in active), tuple(float(f) for f in sol[:n]),
                       (float(sol[n]), float(sol[n + 1])))


class CurveFit(NamedTuple):
    calibration: AxisCalibration
    rms_residual: float             # of (F_j − F(c_j)) / G


def fit_curve(commands, forces) -> CurveFit:
    """(c_j, F_j) → the calibration curve (module docstring, step 3) and the rms of
    (F_j − F(c_j)) / G. Levels of both signs are pooled (the curve is odd). The deadband
    is chosen among the midpoints between consecutive magnitudes (and zero) as the one
    whose fit leaves the smallest squared force residual over all levels."""
    c = np.abs(np.asarray(commands, dtype=float))
    f = np.asarray(forces, dtype=float) * np.sign(np.asarray(commands, dtype=float))
    if len(c) == 0 or not np.any(f > 0):
        raise CalibrationError("no level produced a force in the commanded direction")
    mags = np.unique(c)
    candidates = [0.0] + [0.5 * (lo + hi) for lo, hi in zip(mags[:-1], mags[1:], strict=True)]
    best = None
    for d in candidates:
        live = (c > d) & (f > 0)
        if len(np.unique(c[live])) < 2 or np.any(f[(c > d)] <= 0):
            continue
        p, lg = np.polyfit(np.log(c[live]), np.log(f[live]), 1)
        p = float(min(max(p, 0.2), 5.0))
        try:
            cal = AxisCalibration(math.exp(lg), float(d), p)
        except ValueError:
            continue
        sse = float(np.sum((f - np.array([cal.force(v) for v in c])) ** 2))
        if best is None or sse < best[0]:
            best = (sse, cal)
    if best is None:
        raise CalibrationError("fewer than two levels with a force in the commanded direction "
                               "outside a deadband: cannot fit the curve")
    sse, cal = best
    return CurveFit(cal, math.sqrt(sse / len(c)) / cal.full_scale)


def identify(rec: Recording, inertia: Vec3, velocity: str = "auto",
             axes=(0, 1, 2)) -> list[AxisFit]:
    """The fits of ``axes`` (default all three) from a recording (CalibrationError when
    one has no excitation)."""
    levels = levels_of(rec)
    if not any(any(v != 0.0 for v in lv.cmd) for lv in levels):
        raise CalibrationError("no excitation in the log: no MANUAL_CONTROL held "
                               f"≥ {MIN_HOLD_S:g} s away from neutral (record one with "
                               "`vesselguide calibrate CONFIG --autopilot ardusub`)")
    fits = []
    for axis in axes:
        t, x = axis_signal(rec, axis, velocity)
        margin = 0.5 * float(np.median(np.diff(t))) if axis == 2 and len(t) > 1 else 0.0
        cmds, forces, drag = level_forces(t, x, levels, axis, inertia[axis], margin)
        cal, rms = fit_curve(cmds, forces)
        fits.append(AxisFit(AXES[axis], cmds, forces, drag, cal, rms))
    return fits


def inertia_of(config: Config) -> Vec3:
    M = config.scenario.model.mass_matrix
    return (float(M[0][0]), float(M[1][1]), float(M[2][2]))


# ---- against the firmware ----------------------------------------------------------------

def streams_for(loop_rate_hz: float | None) -> dict[int, float]:
    """:data:`STREAMS`, each at most 0.8 of the firmware's main loop rate (GCS_Common's
    cap_message_interval denies a faster one: "Requested rate … too fast. Increase
    SCHED_LOOP_RATE"); None: the vehicle's default loop (400 Hz on ArduSub)."""
    if not loop_rate_hz:
        return dict(STREAMS)
    return {mid: min(hz, 0.8 * float(loop_rate_hz)) for mid, hz in STREAMS.items()}


#: still water for each builtin model: ArduSub's current is the SITL wind, the motorboat's
#: SIM_TIDE (drag on the ground velocity then)
STILL_WATER = {"ardusub": {"SIM_WIND_SPD": 0.0}, "ardurover": {"SIM_TIDE_SPEED": 0.0}}


def run_excitation(config: Config, *, ardupilot_dir, tlog_path: str | Path,
                   speedup: float = 5.0, plan=None, work_dir: str | Path | None = None,
                   timeout_s: float | None = None, autopilot: str = "ardusub",
                   physics: str = "builtin", config_path: str | None = None,
                   log=lambda line: print(line, file=sys.stderr, flush=True)) -> None:
    """Start the firmware (still water), arm it in MANUAL, play the excitation ``plan``
    (default :func:`schedule`; (duration_s, command) pairs) in vehicle time, and record
    both directions in a tlog.

    Parameters: ``tlog_path`` the tlog written; ``work_dir`` the firmware's folder (None: a
    temporary one, removed); ``timeout_s`` for the whole run (None: from the plan and the
    speedup); ``autopilot``, ``physics`` as ``vesselguide sitl``'s (bundled physics needs
    ``config_path``, the plant's file). Raises CalibrationError (a run that failed),
    FirmwareError (bad setup).
    """
    from bridge.sitl.children import stop_child
    from bridge.sitl.firmware import RELEASE_S, FirmwareRun, firmware_for, start_json_plant
    from sim.wire.mav import mavutil
    from sim.wire.tlog import TlogWriter

    plan = [Step(*s) for s in (schedule() if plan is None else plan)]
    total = sum(s.duration_s for s in plan)
    if physics == "bundled" and config_path is None:
        raise CalibrationError("bundled physics needs the config's path (for the plant)")
    tmp = Path(work_dir) if work_dir else Path(tempfile.mkdtemp(prefix="vesselguide-cal-"))
    tmp.mkdir(parents=True, exist_ok=True)
    fw = firmware_for(config, autopilot=autopilot, ardupilot_dir=ardupilot_dir,
                      work_dir=tmp / "firmware", speedup=speedup, physics=physics)
    if physics == "builtin":
        fw.parameters.update(STILL_WATER[autopilot])
    release = RELEASE_S if physics == "bundled" else 0.0
    if timeout_s is None:
        pace = speedup if physics == "builtin" else min(speedup, 3.0)
        timeout_s = 60.0 + 4.0 * (total + 60.0 + release) / pace
    Path(tlog_path).unlink(missing_ok=True)
    tlog = TlogWriter(tlog_path)
    conn = plant = None
    try:
        if physics == "bundled":
            still = FirmwareRun(config=config, config_path=config_path, autopilot=autopilot,
                                physics=physics, duration_s=total, speedup=speedup,
                                overrides=("current.north_m_s=0", "current.east_m_s=0"))
            plant = start_json_plant(fw, still, tmp)
        fw.start()
        conn = mavutil.mavlink_connection(fw.url(0), source_system=255, source_component=191,
                                          autoreconnect=False)
        log(f"calibrate: {autopilot} SITL ({physics} physics, instance {fw.instance}, "
            f"speedup {speedup:g}); excitation of {total:g} s once armed in MANUAL with a "
            "position")
        send = manual_control if autopilot == "ardusub" else \
            (lambda cmd: rc_override(cmd, config.rc))
        ex = _Excitation(conn, tlog, plan, log, send=send, after_s=release,
                         streams=streams_for(fw.parameters.get("SCHED_LOOP_RATE")))
        _excite(ex, fw, timeout_s)
    finally:
        tlog.close()
        if conn is not None:
            conn.close()
        fw.stop()
        stop_child(plant, wait_s=10.0)
        if not work_dir:
            shutil.rmtree(tmp, ignore_errors=True)


def _excite(ex: _Excitation, fw, timeout_s: float) -> None:
    """Drive ``ex`` until its plan has been played (then neutral and disarm), or raise
    CalibrationError when the firmware exits or ``timeout_s`` passes."""
    deadline = time.monotonic() + timeout_s
    while True:
        if time.monotonic() > deadline:
            raise CalibrationError(
                f"the excitation did not finish within {timeout_s:.0f} s (vehicle time "
                f"{ex.t_vehicle:.1f} s, armed {'yes' if ex.armed else 'no'}, position "
                f"{'yes' if ex.positioned else 'no'}); firmware: {fw.log_tail()}")
        if not fw.alive:
            raise CalibrationError("the firmware exited: " + fw.log_tail())
        ex.ask(time.monotonic())
        ex.receive()
        ex.heartbeat()
        if ex.play():
            break
    ex.finish()


class _Excitation:
    """The operator's side of an excitation run on the vehicle's clock: ask for the
    streams, MANUAL and arming until the vehicle is armed in MANUAL with a position, then
    play the plan; everything sent and received goes to the tlog."""

    #: messages read per pass, then send: the setpoints and heartbeats must keep up
    BUDGET = 20

    def __init__(self, conn, tlog, plan: list[Step], log, send=manual_control,
                 after_s: float = 0.0, streams: dict[int, float] | None = None):
        from sim.wire.mav import mavlink
        self.ml = mavlink
        self.conn, self.tlog, self.plan, self.log = conn, tlog, plan, log
        self.setpoint = send          # command → the setpoint message
        self.after_s = after_s        # arm from this vehicle time on (a bundled plant's run)
        self.manual_mode = 19         # ArduSub's MANUAL until a heartbeat names the vehicle
        self.streams = STREAMS if streams is None else streams
        self.t_vehicle = 0.0
        self.armed = self.manual = self.positioned = False
        self.start: float | None = None   # vehicle time the plan started
        self.step = 0                     # the plan's step being played …
        self.t_step: float | None = None  # … since this vehicle time
        self._next_req = self._next_hb = -math.inf
        self._next_send = 0.0

    def send(self, msg) -> None:
        self.conn.mav.send(msg)
        self.tlog.write(msg.get_msgbuf())

    def ask(self, now: float) -> None:
        """Before the plan starts, once a second (wall clock): the streams, then MANUAL,
        then arming, each once the one before holds."""
        ml = self.ml
        if now < self._next_req or self.start is not None:
            return
        self._next_req = now + 1.0
        for mid, hz in self.streams.items():
            self.send(ml.MAVLink_command_long_message(
                1, 1, ml.MAV_CMD_SET_MESSAGE_INTERVAL, 0, float(mid), 1e6 / hz, 0, 0, 0, 0, 0))
        if self.positioned and not self.manual:
            self.send(ml.MAVLink_set_mode_message(1, ml.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                                                  self.manual_mode))
        if self.positioned and self.manual and not self.armed and \
                self.t_vehicle >= self.after_s:
            self.send(ml.MAVLink_command_long_message(
                1, 1, ml.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0))

    def receive(self) -> None:
        """Up to :attr:`BUDGET` messages (waiting up to 0.05 s for the first); the vehicle
        leaving MANUAL or disarming during the plan is a CalibrationError."""
        ml = self.ml
        msg = self.conn.recv_match(blocking=True, timeout=0.05)
        budget = self.BUDGET
        while msg is not None:
            self.tlog.write(msg.get_msgbuf())
            typ = msg.get_type()
            if msg.get_srcSystem() == 1:
                if typ == "ATTITUDE":
                    self.t_vehicle = msg.time_boot_ms / 1000.0
                elif typ == "LOCAL_POSITION_NED":
                    self.positioned = True
                elif typ == "HEARTBEAT" and msg.autopilot == ml.MAV_AUTOPILOT_ARDUPILOTMEGA:
                    from bridge.core.autopilot import MANUAL, modes_for
                    self.manual_mode = (modes_for(msg.type) or {}).get(MANUAL, 19)
                    self.armed = bool(msg.base_mode & ml.MAV_MODE_FLAG_SAFETY_ARMED)
                    self.manual = msg.custom_mode == self.manual_mode
                    if self.start is not None and not (self.armed and self.manual):
                        raise CalibrationError("the vehicle left MANUAL or disarmed during "
                                               "the excitation")
                elif typ == "STATUSTEXT" and self.start is None:
                    self.log(f"calibrate: vehicle says: {msg.text}")
            budget -= 1
            msg = self.conn.recv_match(blocking=False) if budget > 0 else None

    def heartbeat(self) -> None:
        """The GCS heartbeat, once a vehicle second (the GCS failsafe counts those)."""
        if self.t_vehicle >= self._next_hb:
            self._next_hb = self.t_vehicle + 1.0
            self.send(self.ml.MAVLink_heartbeat_message(
                self.ml.MAV_TYPE_GCS, self.ml.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3))

    def play(self) -> bool:
        """Start the plan once armed in MANUAL with a position, then send the current
        step's setpoint at SEND_HZ (vehicle time); True when the plan has been played."""
        if self.start is None and self.armed and self.manual and self.positioned:
            self.start = self.t_step = self.t_vehicle
            self.log(f"calibrate: armed in MANUAL at vehicle time {self.t_vehicle:.1f} s: "
                     "exciting")
        if self.start is None:
            return False
        while self.step < len(self.plan) and \
                self.t_vehicle >= self.t_step + self.plan[self.step].duration_s:
            self.t_step += self.plan[self.step].duration_s
            self.step += 1
        if self.step >= len(self.plan):
            return True
        if self.t_vehicle >= self._next_send:
            self._next_send = self.t_vehicle + 1.0 / SEND_HZ
            self.send(self.setpoint(self.plan[self.step].command))
        return False

    def finish(self) -> None:
        """Neutral, then disarm."""
        self.send(self.setpoint((0.0, 0.0, 0.0)))
        self.send(self.ml.MAVLink_command_long_message(
            1, 1, self.ml.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, 0, 0, 0, 0, 0, 0))


# ---- truth of ArduSub's SITL model ----------------------------------------------------------

#: libraries/SITL/SIM_Submarine.cpp (thrust per thruster 51.48 N·u|u|, u = (pwm − 1500)/400,
#: no thrust within 1475..1525 µs, 0.25 m lever arm) with ArduSub's MANUAL_CONTROL scaling
#: (RC = 1500 + 0.4·gain·x µs) and the vectored frame (4 horizontal thrusters, factors ±1)
SUB_THRUST_N = 51.48
SUB_ARM_M = 0.25
SUB_DEADBAND_US = 25.0


def ardusub_truth(gain: float = 0.5) -> Calibration:
    """The calibration that ArduSub SITL's vectored frame has, read from its source."""
    g2 = gain * gain
    d = SUB_DEADBAND_US / (400.0 * gain)
    return Calibration(AxisCalibration(4 * SUB_THRUST_N * g2, d, 2.0),
                       AxisCalibration(4 * SUB_THRUST_N * g2, d, 2.0),
                       AxisCalibration(4 * SUB_THRUST_N * SUB_ARM_M * g2, d, 2.0))


def _truth_of(cfg: Config, args, rec: Recording, gain: float) -> Calibration | None:
    """What the identified curve is compared with: ArduSub's SITL model read from its
    source (a run against it, or a log with SIM_STATE); the config's linear chain
    (tau_max at full command) through a bundled plant; nothing for ArduRover's motorboat."""
    if args.autopilot == "ardurover" and args.physics == "builtin":
        return None
    if args.autopilot and args.physics == "bundled":
        return Calibration(*(AxisCalibration(t, 0.0, 1.0)
                             for t in cfg.scenario.model.tau_max))
    return ardusub_truth(gain) if args.autopilot or rec.sim_velocity else None


def report_lines(fits: list[AxisFit], truth: Calibration | None = None,
                 axes=(0, 1, 2)) -> list[str]:
    lines = []
    for i, f in zip(axes, fits, strict=True):
        c = f.calibration
        unit = "N·m" if i == 2 else "N"
        line = (f"{f.axis}: full scale {c.full_scale:.3g} {unit}, deadband {c.deadband:.3f}, "
                f"exponent {c.exponent:.3f} (fit rms {100 * f.rms_residual:.1f} % of full "
                f"scale; drag {f.drag[0]:.3g}·x + {f.drag[1]:.3g}·x|x|; {len(f.forces)} levels)")
        if truth is not None:
            t = truth.axes[i]
            line += (f"; source: {t.full_scale:.4g} {unit}, {t.deadband:.3f}, "
                     f"{t.exponent:g}: error {100 * (c.full_scale / t.full_scale - 1):+.1f} %")
        lines.append(line)
    return lines


# ---- the command line ------------------------------------------------------------------------

def add_parser(sub):
    c = sub.add_parser(
        "calibrate", help="identify the setpoint calibration (gain, deadband, curve per axis)",
        description="Identify [bridge.calibration] (per axis: force at full command, deadband, "
                    "curve exponent) from an excitation run: MANUAL_CONTROL staircases one "
                    "axis at a time, the vehicle armed in MANUAL at the surface in still "
                    "water. --autopilot ardusub|ardurover runs it against SITL firmware "
                    "(--physics builtin: its own model; bundled: the config's plant as its "
                    "JSON physics), on the axes the frame has; "
                    "--from-log identifies it from the tlog of such a run. The section is "
                    "written to stdout or --out; the figures to stderr.")
    c.add_argument("config", help="scenario file (TOML): [vessel] inertia, [autopilot]")
    src = c.add_mutually_exclusive_group(required=True)
    src.add_argument("--autopilot", choices=("ardusub", "ardurover"),
                     help="run the excitation against this SITL firmware")
    src.add_argument("--from-log", metavar="TLOG", help="identify from the tlog of a run")
    c.add_argument("--ardupilot-dir", metavar="DIR",
                   help="folder with bin/ardusub and params/ (default: "
                        "$VESSELGUIDE_ARDUPILOT_DIR or ../shared/ardupilot-sitl)")
    c.add_argument("--physics", choices=("builtin", "bundled"), default="builtin",
                   help="with --autopilot: the firmware's own vehicle model, or the bundled "
                        "plant of the config as its JSON physics (as `sitl --physics`)")
    c.add_argument("--speedup", type=float, default=5.0,
                   help="the firmware's speedup (default 5: the telemetry is fast)")
    c.add_argument("--log", metavar="TLOG", help="keep the excitation run's tlog here")
    c.add_argument("--levels", metavar="A,B,…",
                   help="staircase magnitudes, fractions of full command (default "
                        + ",".join(f"{v:g}" for v in LEVELS) + ")")
    c.add_argument("--hold", metavar="S,S,S", help="seconds per level for surge, sway, yaw "
                   "(default " + ",".join(f"{v:g}" for v in HOLD_S) + ")")
    c.add_argument("--velocity-from", choices=("auto", "sim_state", "local_position"),
                   default="auto",
                   help="surge and sway velocity: the simulator's SIM_STATE (SITL only), the "
                        "vehicle's estimate LOCAL_POSITION_NED, or auto: SIM_STATE when the "
                        "log has it")
    c.add_argument("--out", metavar="FILE", help="write the section here (default: stdout)")
    c.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a config value (TOML value)")
    return c


def _floats(text: str, what: str, n: int | None = None) -> tuple[float, ...]:
    try:
        vals = tuple(float(v) for v in text.split(","))
    except ValueError:
        raise CalibrationError(f"{what}: expected numbers separated by commas, got "
                               f"{text!r}") from None
    if (n is not None and len(vals) != n) or not all(math.isfinite(v) and v > 0 for v in vals):
        raise CalibrationError(f"{what}: expected {n or 'some'} positive numbers, got {text!r}")
    return vals


def _excited(cfg: Config, args, axes=(0, 1, 2)) -> Recording:
    """``calibrate --autopilot``: the excitation run of the options on ``axes``, read
    back."""
    from bridge.sitl.firmware import FirmwareError, default_dir

    levels = _floats(args.levels, "--levels") if args.levels else LEVELS
    if any(v > 1.0 for v in levels):
        raise CalibrationError(f"--levels: magnitudes must be at most 1, got {args.levels}")
    hold = _floats(args.hold, "--hold", 3) if args.hold else HOLD_S
    if not (math.isfinite(args.speedup) and args.speedup > 0):
        raise CalibrationError(f"--speedup must be positive, got {args.speedup:g}")
    keep = args.log
    tmp = None if keep else tempfile.mkdtemp(prefix="vesselguide-cal-")
    path = keep or str(Path(tmp) / "calibrate.tlog")
    t0 = time.perf_counter()
    try:
        run_excitation(cfg, ardupilot_dir=args.ardupilot_dir or default_dir(),
                       tlog_path=path, speedup=args.speedup,
                       plan=schedule(levels, hold, axes=axes), autopilot=args.autopilot,
                       physics=args.physics, config_path=args.config)
    except FirmwareError as exc:
        raise CalibrationError(str(exc)) from None
    print(f"calibrate: excitation done in {time.perf_counter() - t0:.1f} s of wall time",
          file=sys.stderr)
    rec = read_log(path, cfg.rc)
    if tmp:
        shutil.rmtree(tmp, ignore_errors=True)
    return rec


def command(args) -> int:
    """The ``calibrate`` subcommand. CalibrationError and ConfigError become exit 2."""
    from bridge.sitl.firmware import AutopilotSection
    from sim import config as config_mod

    cfg = config_mod.load(args.config, overrides=args.set)
    inertia = inertia_of(cfg)
    gain = dict(AutopilotSection.read(cfg).parameters).get("JS_GAIN_DEFAULT", 0.5)
    axes = (0, 1, 2)
    if args.from_log:
        if not Path(args.from_log).is_file():
            raise CalibrationError(f"{args.from_log}: no such file")
        rec = read_log(args.from_log, cfg.rc)
        origin = f"from the log {args.from_log}"
    else:
        from bridge.sitl.firmware import frame_axes
        from sim.wire.calibration import AXES as NAMES
        axes = tuple(NAMES.index(a) for a in frame_axes(cfg, args.autopilot, args.physics))
        rec = _excited(cfg, args, axes)
        name = {"ardusub": "ArduSub", "ardurover": "ArduRover"}[args.autopilot]
        origin = f"against {name} SITL ({args.physics} physics) at speedup {args.speedup:g}"
    fits = identify(rec, inertia, {"sim_state": "sim", "local_position": "ekf"}.get(
        args.velocity_from, "auto"), axes)
    truth = _truth_of(cfg, args, rec, gain)
    for line in report_lines(fits, truth, axes):
        print(f"calibrate: {line}", file=sys.stderr)
    tau_max = cfg.scenario.model.tau_max
    by_axis = {a: f.calibration for a, f in zip(axes, fits, strict=True)}
    for a in range(3):
        if a not in by_axis:  # not on this frame: the linear map of tau_max
            print(f"calibrate: {AXES[a]}: not on this frame (the linear map of tau_max "
                  "kept)", file=sys.stderr)
    cal = Calibration(*(by_axis.get(a, AxisCalibration(tau_max[a], 0.0, 1.0))
                        for a in range(3)))
    text = calibration.to_toml(
        cal, f"identified by `vesselguide calibrate` {origin}\n"
             "force at full command [N, N, N m], deadband (fraction of full command), "
             "curve exponent")
    tau_max = cfg.scenario.model.tau_max
    over = [f"{a} {t:g} > {g:.3g}" for a, t, g in zip(AXES, tau_max, cal.full_scale,
                                                        strict=True) if t > g]
    if over:
        print("calibrate: [vessel] tau_max exceeds what the vehicle gives at full command ("
              + ", ".join(over) + "): lower it before using this section", file=sys.stderr)
    if args.out:
        Path(args.out).write_text(text, encoding="utf-8")
        print(f"calibrate: wrote {args.out}", file=sys.stderr)
    else:
        sys.stdout.write(text)
    return 0


__all__ = ["AttitudeSample", "AxisFit", "CalibrationError", "Command", "ConfigError",
           "CurveFit", "Level", "LevelForces", "Recording", "ServoSample", "Step",
           "VelocitySample", "add_parser", "ardusub_truth", "command", "fit_curve", "identify",
           "level_forces", "levels_of", "read_log", "run_excitation", "schedule"]
