"""The autopilot's own navigation as the controller: ``sitl --autopilot ardurover --controller
autopilot``. The firmware flies the scenario's path itself, as a user gets it today, while
vesselguide only records.

:func:`stock_mission` turns the scenario's path into the vehicle's mission: the waypoints
of a mission file (``--path-from FILE`` or ``[path] type = "waypoints"``) as planned, or
points every ``spacing_m`` along any other path (one lap of a closed one; of an open line
as far as the run can go), each a NAV_WAYPOINT, with DO_CHANGE_SPEED where the mission's
speed changes and ``WP_SPEED`` from the speed assignment at γ = 0. A loop repeats
(DO_JUMP back to its first waypoint); an open mission ends with NAV_LOITER_UNLIM at its
last waypoint, so the vehicle keeps station there, as vesselguide holds at the end of an
open path: a mission of one leg is station keeping at a point (LOITER).

:func:`run_stock_sitl` starts the firmware with its stock parameters for the frame, plus
only what the scenario fixes (:func:`stock_parameters`): the current, the speed, and no wind
or waves (the bundled plant has none). It is itself the ground station on SERIAL0 (system
255): it waits for the EKF's position, uploads the mission with the MISSION_ITEM_INT
protocol (:class:`sim.wire.mission.MissionUpload`), switches to AUTO and arms (the mission
starts there); a :class:`bridge.sitl.firmware.TruthRecorder` on SERIAL1 records SIM_STATE.
Before it is armed the motorboat creeps backwards (about 7 m in the EKF's first 40 s, the
firmware's own model): t = 0 is where it then is. Everything the GCS link carried is written
to the tlog. The rows are those of every other controller (:func:`stock_rows`): the truth,
and against the path the point nearest the vessel (γ tracked along the path, so the cross-
track error is ``pos_err``); τ is the motor's thrust from SERVO_OUTPUT_RAW (the builtin
motorboat's ``(pwm − 1500) · 0.1 N``, SIM_Sailboat.cpp), no estimates. :func:`completion`
says whether and when the vessel reached the end of the path within ``WP_RADIUS``.
"""

from __future__ import annotations

import contextlib
import math
import shutil
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

from bridge.sitl.children import stop_child
from bridge.sitl.firmware import (
    RELEASE_S,
    AutopilotSection,
    Firmware,
    FirmwareError,
    FirmwareRun,
    TruthRecorder,
    current_parameters,
    firmware_for,
    start_json_plant,
)
from bridge.sitl.truth import TruthSample, on_sample_clock
from controller.paths import nearest_gamma, period, wrap_angle
from sim.config import DEFAULT_ORIGIN, Config
from sim.runner import columns
from sim.wire.geodesy import geodetic_from_ned
from sim.wire.mission import (
    CMD_NAV_LOITER_UNLIM,
    FRAME_GLOBAL_RELATIVE_ALT,
    RESULT_CANCELLED,
    RESULT_NO_SPACE,
    Mission,
    MissionItem,
    MissionUpload,
    waypoint_mission,
)
from sim.wire.tlog import TlogWriter

#: the builtin model stock navigation is flown on, per firmware (its defaults files:
#: bridge.sitl.firmware.MODELS)
STOCK_FRAMES = {"ardurover": "motorboat"}
ROVER_MODES = {"MANUAL": 0, "HOLD": 4, "LOITER": 5, "AUTO": 10, "GUIDED": 15}
#: the builtin motorboat's WP_RADIUS (params/motorboat.parm), the acceptance radius
STOCK_WP_RADIUS_M = 3.0
CMD_DO_JUMP = 177
#: SIM_STATE's rate [Hz of vehicle time]: enough for 1 s samples, light at a high speedup
TRUTH_RATE_HZ = 10.0
#: mission uploads the firmware gave up on (it times out while starting up) tried again
UPLOAD_TRIES = 10
RETRYABLE = (RESULT_NO_SPACE, RESULT_CANCELLED, None)  # None: no answer at all


@dataclass(frozen=True)
class StockPlan:
    """The vehicle's mission for a scenario: ``mission`` (item 0 home), ``wp_speed_m_s``,
    ``closed`` (a loop, repeated), ``end`` the path's end point (NED, m), ``length``, and
    ``end_waypoint`` the mission's last waypoint as planned (a loop's: its first)."""

    mission: Mission
    wp_speed_m_s: float
    closed: bool
    end: tuple[float, float]
    length: float
    end_waypoint: tuple[float, float] | None = None


def stock_mission(config: Config, *, spacing_m: float = 5.0) -> StockPlan:
    """The scenario's path as the autopilot's mission (see the module's docstring)."""
    sc = config.scenario
    path, speed = sc.controller.path, sc.controller.speed
    origin = config.origin or DEFAULT_ORIGIN
    v0 = float(speed.evaluate(0.0)[0])
    if v0 <= 0.0:
        raise FirmwareError("the speed assignment is not positive at gamma = 0: no WP_SPEED")
    lap = period(path)
    closed = lap is not None
    speeds: list[float | None]
    if hasattr(path, "points"):  # a mission file's waypoints (legs or spline), as planned
        pts = list(path.points)
        gammas = list(path.waypoint_gamma)
        changes = dict(getattr(speed, "changes", ()))
        speeds = [changes.get(g) for g in gammas]
        length = path.length
        if closed:
            pts.append(pts[0])
            speeds.append(None)
    else:
        length = lap if closed else min(sc.duration_s * v0, 5000.0)
        n = max(3, math.ceil(length / spacing_m))
        gammas = [length * k / n for k in range(n + 1)]
        pts = [(path.evaluate(g).x, path.evaluate(g).y) for g in gammas]
        vs = [float(speed.evaluate(g)[0]) for g in gammas]
        speeds, last = [], v0
        for v in vs:
            speeds.append(v if abs(v - last) > 0.05 and v > 0 else None)
            last = v if speeds[-1] is not None else last
    mission = waypoint_mission(pts, origin, speeds=speeds)
    items = list(mission.items)
    if closed:  # repeat the lap: jump back to the first waypoint (after its speed item)
        first = next(it.seq for it in items[1:] if it.command == 16)
        items.append(MissionItem(len(items), CMD_DO_JUMP, 0, (float(first), 1000.0, 0.0, 0.0)))
    else:  # keep station at the last waypoint, as vesselguide holds at the end
        lat, lon = geodetic_from_ned(*pts[-1], *origin)
        items.append(MissionItem(len(items), CMD_NAV_LOITER_UNLIM, FRAME_GLOBAL_RELATIVE_ALT,
                                 (0.0, 0.0, 0.0, 0.0), lat, lon, 0.0))
    p_end = path.evaluate(length)
    return StockPlan(Mission(items, home_item=True, source=mission.source), v0, closed,
                     (p_end.x, p_end.y), length, tuple(pts[-1]))


def stock_parameters(config: Config, plan: StockPlan) -> dict[str, float]:
    """What is set on top of the frame's stock defaults, and why: the scenario's current
    (SIM_TIDE_*), its speed (WP_SPEED), and no wind or waves (SIM_WIND_SPD 0,
    SIM_WAVE_ENABLE 0: motorboat.parm turns them on; the bundled plant has neither, and
    the comparison is in the current alone). The navigation itself (WP_RADIUS, PSC_*,
    ATC_*, CRUISE_*) stays stock."""
    return {**current_parameters(config.scenario.current_ned, "ardurover"),
            "SIM_WIND_SPD": 0.0, "SIM_WAVE_ENABLE": 0.0, "WP_SPEED": plan.wp_speed_m_s}


@dataclass
class StockResult:
    rows: list[dict]
    columns: tuple[str, ...]
    wall_s: float
    steps: int
    instance: int
    t0_ms: int
    completed: bool
    t_complete_s: float | None
    reached: list[int] = field(default_factory=list)  # MISSION_ITEM_REACHED seqs
    parameters: dict = field(default_factory=dict)
    interrupted: bool = False  # stopped by ``stop`` before the duration was flown


class _Gcs:
    """The ground station on SERIAL0: every message both ways into the tlog."""

    def __init__(self, url: str, tlog: str):
        from sim.wire.mav import mavutil
        self.conn = mavutil.mavlink_connection(url, source_system=255, source_component=190,
                                               autoreconnect=False)
        self.tlog = TlogWriter(tlog)
        self.conn.mav.set_send_callback(lambda m: self.tlog.write(m.get_msgbuf()))
        self.heartbeat = None
        self.armed = False
        self.armed_since_ms: int | None = None  # vehicle time of the first armed heartbeat
        self.t_ms = 0                           # vehicle time, from SERVO_OUTPUT_RAW
        self.mode: int | None = None
        self.thrust: list[tuple[int, float]] = []   # (t_ms, N), from SERVO_OUTPUT_RAW
        self.reached: list[int] = []
        self.texts: list[str] = []

    def send(self, msgs) -> None:
        for m in msgs:
            self.conn.mav.send(m)

    def command(self, cmd: int, *params: float) -> None:
        p = list(params) + [0.0] * (7 - len(params))
        self.conn.mav.command_long_send(1, 1, cmd, 0, *p)

    def pump(self, upload: MissionUpload | None, timeout_s: float = 0.02,
             most: int = 200) -> None:
        """Handle what has arrived (at most ``most`` messages, so neither link starves)."""
        from sim.wire.mav import mavlink
        msg = self.conn.recv_match(blocking=True, timeout=timeout_s)
        while msg is not None and most > 0:
            most -= 1
            if msg.get_type() != "BAD_DATA":
                self.tlog.write(msg.get_msgbuf())
            typ = msg.get_type()
            if msg.get_srcSystem() == 1:
                if typ == "HEARTBEAT" and msg.autopilot == mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA:
                    self.heartbeat = msg
                    self.armed = bool(msg.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
                    if self.armed and self.armed_since_ms is None and self.t_ms:
                        self.armed_since_ms = self.t_ms
                    self.mode = msg.custom_mode
                elif typ == "SERVO_OUTPUT_RAW":
                    pwm = msg.servo3_raw
                    self.t_ms = msg.time_usec // 1000
                    self.thrust.append((msg.time_usec // 1000,
                                        (pwm - 1500) * 0.1 if pwm > 0 else 0.0))
                elif typ == "MISSION_ITEM_REACHED":
                    self.reached.append(int(msg.seq))
                elif typ == "STATUSTEXT":
                    self.texts.append(msg.text)
                elif upload is not None and typ.startswith("MISSION_"):
                    self.send(upload.handle(msg, time.monotonic()))
            msg = self.conn.recv_match(blocking=False)

    def close(self) -> None:
        with contextlib.suppress(OSError):
            self.conn.close()
        self.tlog.close()


def run_stock_sitl(*, config: Config, autopilot: str, ardupilot_dir: str | Path,
                   physics: str = "builtin", config_path: str | None = None,
                   overrides: tuple[str, ...] = (),
                   duration_s: float | None = None, speedup: float = 10.0,
                   tlog_path: str | None = None, work_dir: str | None = None,
                   sample_period_s: float | None = None, timeout_s: float | None = None,
                   stop=None,
                   log=lambda line: print(line, file=sys.stderr, flush=True)) -> StockResult:
    """The firmware flies the scenario's path in AUTO; duration counted from arming.
    ``stop`` (a threading.Event, the command line's SIGINT/SIGTERM) ends the flight early:
    the result holds the rows flown, ``interrupted`` set.

    ``physics``: ``"builtin"`` (the firmware's motorboat) or ``"bundled"`` (the scenario's
    vessel as the firmware's JSON physics, ``config_path`` and ``overrides`` give the plant
    its scenario; the frame from ``[autopilot.parameters]``, armed once the plant is
    released, RELEASE_S). Raises FirmwareError (bad setup, exit 2) or RuntimeError (a run
    that failed)."""
    if autopilot not in STOCK_FRAMES:
        raise FirmwareError(f"--controller autopilot flies {', '.join(STOCK_FRAMES)} "
                            f"(its AUTO mode and mission), not {autopilot}")
    sc = config.scenario
    duration = sc.duration_s if duration_s is None else duration_s
    plan = stock_mission(config)
    params = stock_parameters(config, plan)
    model = STOCK_FRAMES[autopilot]
    origin = config.origin or DEFAULT_ORIGIN
    x0 = sc.initial_plant_state
    work = Path(work_dir) if work_dir else Path(tempfile.mkdtemp(prefix="vesselguide-stock-"))
    work.mkdir(parents=True, exist_ok=True)
    # the frame's stock defaults and [autopilot.parameters] (bridge/sitl/firmware.py), then
    # what the scenario fixes; the vehicle starts at [initial] (position and heading)
    fw = firmware_for(config, autopilot=autopilot, ardupilot_dir=ardupilot_dir,
                      work_dir=work / "firmware", speedup=speedup, physics=physics)
    if physics == "bundled":
        if config_path is None:
            raise FirmwareError("bundled physics needs the scenario's file for the plant")
        params = {"WP_SPEED": plan.wp_speed_m_s}  # the plant has the current, no wind
    elif fw.model != model:
        raise FirmwareError(f"--controller autopilot flies the builtin {model}, not "
                            f"{fw.model} ([autopilot] model)")
    params = {**params, **dict(AutopilotSection.read(config).parameters)}
    fw.parameters.update(params)
    if physics == "builtin":
        fw.home = geodetic_from_ned(x0[0], x0[1], *origin)
        fw.heading_deg = math.degrees(x0[2]) % 360.0
    home = fw.home
    tlog = tlog_path or str(work / "run.tlog")
    Path(tlog).unlink(missing_ok=True)
    # wall-clock bound: the firmware's speedup is not reached on a loaded machine (1.4x
    # seen for a nominal 10x with six sessions on 2 cores), so it is not counted on
    limit = (120.0 + 1.5 * (duration + 60.0)) if timeout_s is None else timeout_s
    t_start = time.perf_counter()
    gcs = recorder = plant = None
    try:
        if physics == "bundled":
            plant = start_json_plant(fw, FirmwareRun(
                config=config, config_path=config_path, autopilot=autopilot,
                physics=physics, duration_s=duration, speedup=speedup,
                overrides=overrides), work)
        fw.start()
        gcs = _Gcs(fw.url(0), tlog)
        if not fw.wait_for("SERIAL1 on TCP", 30.0):
            raise RuntimeError("the firmware did not open SERIAL1: " + fw.log_tail())
        recorder = TruthRecorder(fw.url(1), home, sc.current_ned,
                                 max(TRUTH_RATE_HZ, 1.0 / sc.sample_period_s))
        log(f"sitl: {autopilot} {fw.model} (instance {fw.instance}, speedup {speedup:g}) flying "
            f"its own mission in AUTO ({len(plan.mission.items) - 1} items, WP_SPEED "
            f"{plan.wp_speed_m_s:g}); {duration:g} s once armed")
        flown = _fly(fw, gcs, recorder, plan, duration, limit,
                     arm_after_ms=RELEASE_S * 1000 if physics == "bundled" else 0.0,
                     plant=plant, stop=stop)
    except RuntimeError as exc:
        raise RuntimeError(f"{exc} (logs kept in {work})") from None
    finally:
        if recorder is not None:
            recorder.close()
        if gcs is not None:
            gcs.close()
        fw.stop()
        stop_child(plant, wait_s=10.0)
    wall = time.perf_counter() - t_start
    if physics == "builtin":
        recorder.origin = origin  # SIM_STATE is geodetic: positions about [origin]
        t0, truth, thrust = recorder.armed_since_ms, recorder.truth(), gcs.thrust
    else:  # the plant's own truth (every control period, its wrench included)
        t0, truth = gcs.armed_since_ms, _plant_truth(work / "truth-plant.csv")
        thrust = [(tr.t_ms, tr.tau) for tr in truth]
    if flown is not None:  # interrupted: the rows of the time flown
        duration = flown
    rows = [] if t0 is None else stock_rows(
        config, truth, thrust, t0_ms=t0, duration_s=duration,
        sample_period_s=sample_period_s or sc.sample_period_s)
    done, t_done = completion(rows, plan)
    if not work_dir:
        shutil.rmtree(work, ignore_errors=True)
    return StockResult(rows=rows, columns=columns(sc.model.unknown_names), wall_s=wall,
                       steps=len(truth), instance=fw.instance, t0_ms=t0,
                       completed=done, t_complete_s=t_done, reached=gcs.reached,
                       parameters=params, interrupted=flown is not None)


def _plant_truth(truth_csv: Path) -> list[TruthSample]:
    """The JSON plant's truth on the firmware clock, with the wrench its thrusters gave."""
    from sim.output import read_csv
    return [TruthSample(round(r["t_fw"] * 1000), r["x"], r["y"], r["psi"], r["u_r"],
                        r["v_r"], r["r"], (r["tau_u"], r["tau_v"], r["tau_r"]))
            for r in read_csv(truth_csv, omit_empty=True, skip_partial=True).rows]


def _fly(fw: Firmware, gcs: _Gcs, recorder: TruthRecorder, plan: StockPlan,
         duration_s: float, limit_s: float, arm_after_ms: float = 0.0,
         plant=None, stop=None) -> float | None:
    """Position → upload → AUTO → arm → fly ``duration_s`` of vehicle time. ``plant``:
    bundled physics, whose clock is read from the GCS link (SERVO_OUTPUT_RAW), light enough
    to keep up where the truth recorder's link may lag on a loaded machine; the truth is
    then the plant's own. ``stop`` (an Event) set: return early with the vehicle time flown
    since arming (s; 0 before arming), else None."""
    clock = recorder if plant is None else gcs
    from sim.wire.mav import mavlink
    deadline = time.monotonic() + limit_s
    upload: MissionUpload | None = None
    tries = 0
    next_try = 0.0
    next_cmd = 0.0
    while True:
        now = time.monotonic()
        recorder.request(now)
        gcs.pump(upload, 0.01)
        recorder.pump(0.0, most=200)
        gcs.pump(upload, 0.0)
        if now > next_cmd and gcs.heartbeat is not None:
            gcs.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL,
                        float(mavlink.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW), 1e5)
        if recorder.position_seen and gcs.heartbeat is not None:
            if upload is None or (upload.state == "failed" and now > next_try
                                  and upload.result in RETRYABLE and tries < UPLOAD_TRIES):
                upload = MissionUpload(plan.mission, 1, 1, timeout_s=3.0)
                gcs.send(upload.start(now))
                tries += 1
                next_try = now + 2.0
            elif upload.state == "failed" and (upload.result not in RETRYABLE
                                               or tries >= UPLOAD_TRIES):
                raise RuntimeError(f"mission upload ({tries} tries): {upload.error}")
            gcs.send(upload.tick(now))
        if upload is not None and upload.state == "done" and now > next_cmd \
                and clock.t_ms >= arm_after_ms:
            # AUTO first, then arm: the mission starts as the vehicle arms (t = 0, when
            # the current starts too: SIM_TIDE acts only while armed)
            next_cmd = now + 0.5
            if gcs.mode != ROVER_MODES["AUTO"]:
                gcs.command(mavlink.MAV_CMD_DO_SET_MODE, 1, ROVER_MODES["AUTO"])
            elif not gcs.armed:
                gcs.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        elif now > next_cmd:
            next_cmd = now + 1.0
        t0 = clock.armed_since_ms
        if t0 is not None and clock.t_ms >= t0 + duration_s * 1000 + 1000:
            return None
        if stop is not None and stop.is_set():
            # what the vehicle has sent up to the GCS link's time is recorded, then the
            # time flown is read
            recorder.drain(until_ms=gcs.t_ms if clock is recorder else 0)
            t0 = clock.armed_since_ms
            return 0.0 if t0 is None else max(0.0, (clock.t_ms - t0) / 1000.0)
        if not fw.alive:
            raise RuntimeError("the firmware exited: " + fw.log_tail())
        if plant is not None and plant.poll() is not None:
            raise RuntimeError(f"the JSON plant exited with status {plant.returncode}")
        if now > deadline:
            raise RuntimeError(f"the run did not finish within {limit_s:.0f} s (vehicle time "
                               f"{clock.t_ms / 1000:.1f} s, armed "
                               f"{'yes' if t0 is not None else 'no'}, mission "
                               f"{upload.state if upload else 'not sent'})")


def track_gamma(path, length: float, closed: bool, xs, ys, window_m: float = 15.0):
    """γ of the path point nearest each position, followed along the path: the first by a
    search over the whole path, each next one within ``window_m`` ahead of and behind the
    last (so a path that passes near itself, a survey's legs, is not jumped across)."""
    out = []
    g = None
    for x, y in zip(xs, ys, strict=True):
        if g is None:
            g = nearest_gamma(path, x, y, 0.0, length, samples=max(200, int(length)))
        else:
            lo, hi = g - window_m, g + window_m
            if not closed:
                lo, hi = max(lo, 0.0), min(hi, length)
            g = nearest_gamma(path, x, y, lo, hi, samples=60)
        out.append(g)
    return out


def stock_rows(config: Config, truth: list[TruthSample], thrust: list[tuple[int, object]], *,
               t0_ms: int, duration_s: float, sample_period_s: float) -> list[dict]:
    """The run's rows as ``sim.runner.make_row`` writes them, for a controller vesselguide
    did not run: γ the nearest path point's (tracked), ``pos_err`` the distance to it."""
    sc = config.scenario
    path = sc.controller.path
    lap = period(path)
    closed = lap is not None
    length = lap if closed else getattr(path, "length", sc.duration_s * 2.0)
    samples = [s for s in on_sample_clock(truth, t0_ms=t0_ms,
                                          sample_period_s=sample_period_s,
                                          duration_s=duration_s) if s.truth is not None]
    cut = next((k for k, s in enumerate(samples) if s.ended), len(samples))
    samples = samples[:cut]
    if not samples:
        return []
    gam = track_gamma(path, length, closed, [s.truth.x for s in samples],
                      [s.truth.y for s in samples])
    rows, j, prev = [], 0, None
    for s, g in zip(samples, gam, strict=True):
        while j + 1 < len(thrust) and thrust[j + 1][0] <= s.t_ms:
            j += 1
        f = thrust[j][1] if thrust and thrust[j][0] <= s.t_ms else 0.0
        tau = f if isinstance(f, tuple) else (f, 0.0, 0.0)
        tr = s.truth
        p = path.evaluate(g)
        t = (s.t_ms - t0_ms) / 1000.0
        gdot = 0.0 if prev is None or t == prev[0] else (g - prev[1]) / (t - prev[0])
        prev = (t, g)
        err = math.hypot(tr.x - p.x, tr.y - p.y)
        row = {"t": t, "x": tr.x, "y": tr.y, "psi": wrap_angle(tr.psi), "u_r": tr.u_r,
               "v_r": tr.v_r, "r": tr.r, "gamma": g, "gamma_dot": gdot, "x_d": p.x,
               "y_d": p.y, "psi_d": p.psi, "pos_err": err,
               "heading_err": wrap_angle(tr.psi - p.psi), "zeta": None, "vc_hat_n": None,
               "vc_hat_e": None, "tau_u": tau[0], "tau_v": tau[1], "tau_r": tau[2], "V4": None,
               "saturated": 0.0}
        for name in sc.model.unknown_names:
            row[f"phi_hat_{name}"] = None
        rows.append(row)
    return rows


def completion(rows: list[dict], plan: StockPlan,
               radius_m: float = STOCK_WP_RADIUS_M) -> tuple[bool, float | None]:
    """(completed, time): the first row at which the vessel, having followed the path to
    its end (γ within ``radius_m`` of the length; one lap of a loop), is within
    ``radius_m`` of the end point or of the last waypoint as planned (a loop's corner,
    which the firmware passes through and the legs' turn does not) — the firmware's own
    acceptance, WP_RADIUS."""
    ends = [plan.end] + ([plan.end_waypoint] if getattr(plan, "end_waypoint", None) else [])
    lap_start = rows[0]["gamma"] if rows else 0.0
    travelled = 0.0
    last = lap_start
    for r in rows:
        d = r["gamma"] - last
        if plan.closed:
            d = math.remainder(d, plan.length)
        travelled += d
        last = r["gamma"]
        far_enough = travelled >= plan.length - (lap_start if not plan.closed else 0.0) \
            - radius_m
        if far_enough and min(math.hypot(r["x"] - a, r["y"] - b) for a, b in ends) <= radius_m:
            return True, r["t"]
    return False, None


__all__ = ["STOCK_FRAMES", "StockPlan", "StockResult", "completion", "run_stock_sitl",
           "stock_mission", "stock_parameters", "stock_rows", "track_gamma"]
