"""The bridge as a ground-station-visible component: parameters, commands, missions.

:class:`GcsFrontEnd` wraps a :class:`bridge.core.bridge.BridgeCore` (``front.core``) with
the interface the daemon drives, ``handle(msg, now)``, ``tick(now)``, ``shutdown(now)``
and ``status_line(now)``, and forwards nothing else: what the core is (its counters, its
last step) is read from ``front.core``. Its parts: :mod:`bridge.gcs.params` (the
parameter protocol), :mod:`bridge.gcs.commands` (the states and the command table),
:mod:`bridge.gcs.missions` (downloads, mission → path). Between two control steps it

* answers the parameter protocol on the bridge's own component (:mod:`bridge.gcs.params`)
  and applies accepted changes by rebuilding the controller with the new gains;
* answers COMMAND_LONG/COMMAND_INT addressed to the bridge's component with COMMAND_ACK:

  ============================================  =========================================
  command                                       effect
  ============================================  =========================================
  MAV_CMD_MISSION_START (300)                   start following (γ re-seated at the
                                                nearest path point)
  MAV_CMD_DO_PAUSE_CONTINUE (193), param1 = 0   hold: keep station at the current path
                                                point (γ frozen, γ̇ = 0, v_d = 0)
  MAV_CMD_DO_PAUSE_CONTINUE (193), param1 = 1   resume following from the held point
  MAV_CMD_COMPONENT_ARM_DISARM (400), p1 = 0    stop: zero thrust, adaptation frozen
  MAV_CMD_COMPONENT_ARM_DISARM (400), p1 = 1    start (as MISSION_START)
  ============================================  =========================================

  anything else addressed to the bridge: MAV_RESULT_UNSUPPORTED; a command not allowed in
  the present state (start without a usable path): MAV_RESULT_DENIED;
* with ``[gcs] path_from = "mission"`` (``--path-from mission``), downloads the vehicle's
  mission after its first heartbeat (:class:`sim.wire.mission.MissionDownload`), turns it
  into a path, and follows it; a bad mission is refused with a STATUSTEXT and no motion.
  It downloads again when the vehicle's MISSION_CURRENT reports another item count, or
  after a MISSION_ACK(accepted) from the vehicle to someone else (an upload finished);
  the new path replaces the old between two steps, γ re-seated at the nearest point of
  the new path, v̂_c and φ̂ kept. A MISSION_CURRENT naming another waypoint re-seats γ
  at that waypoint.

States (STATUSTEXT on every change, heartbeat ``system_status`` STANDBY unless running
or holding, ``custom_mode`` the state's number): 0 waiting for a mission, 1 stopped,
2 running, 3 holding. While not running or holding, the setpoints leaving the core are
replaced by zero setpoints and the controller runs with adaptation off and v_d = 0.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

from bridge.gcs.commands import (  # noqa: F401  (the states, re-exported)
    HOLDING,
    RUNNING,
    START,
    STATE_NAMES,
    STOPPED,
    WAITING,
    command_ack,
    decide,
)
from bridge.gcs.missions import Missions, mission_plan
from bridge.gcs.params import ParamError, ParamServer, f32, param_name
from controller.adaptive import AdaptivePathFollower
from controller.paths import ConstantSpeed, nearest_gamma, period
from sim.config import describe
from sim.wire import codecs
from sim.wire.mav import mavlink
from sim.wire.mission import MissionError, MissionPathOptions

SETPOINT_TYPES = codecs.SETPOINT_TYPES  # every encoder of sim.wire.codecs.SETPOINT_CODECS
_ZERO_SPEED = ConstantSpeed(0.0)
PARAM_TYPES = frozenset({"PARAM_REQUEST_LIST", "PARAM_REQUEST_READ", "PARAM_SET"})


@dataclass(frozen=True)
class ScaledSpeed:
    """v_d(γ) of another assignment times a factor (VG_SPEED_SCL)."""

    base: object
    factor: float

    def evaluate(self, gamma: float) -> tuple[float, float]:
        v, dv = self.base.evaluate(gamma)
        return self.factor * v, self.factor * dv


@dataclass(frozen=True)
class GcsSettings:
    path_from: str = "config"        # or "mission"
    params_file: str | None = None
    autostart: bool = True
    home_item: str = "auto"          # "auto", "yes", "no": mission item 0 is home
    mission_retries: int = 5
    mission_timeout_s: float = 1.5   # VG_MIS_TMO's initial value


describe("gcs", {
    "path_from": ("", "config or mission (--path-from mission: download the vehicle's)"),
    "params_file": ("", "the VG_* parameters' file (--params-file)"),
    "autostart": ("", "start controlling without a ground station's start command"),
    "home_item": ("", "auto (item 0 is home unless the vehicle is PX4), yes or no"),
    "mission_retries": ("", "retries per request of the mission protocol, then cancelled"),
    "mission_timeout_s": ("s", "per request of the mission protocol"),
})


def gcs_settings(config) -> GcsSettings:
    """[gcs] of the scenario file (raises ConfigError)."""
    sec = config.section("gcs")
    s = GcsSettings(
        path_from=sec.string("path_from", "config", ("config", "mission")),
        params_file=sec.get("params_file", None),
        autostart=sec.boolean("autostart", True),
        home_item=sec.string("home_item", "auto", ("auto", "yes", "no")),
        mission_retries=sec.integer("mission_retries", 5, minimum=0, maximum=100))
    if s.params_file is not None and not isinstance(s.params_file, str):
        raise sec.fail("params_file", "must be a file name")
    s = replace(s, mission_timeout_s=sec.number("mission_timeout_s", 1.5, positive=True))
    sec.finish()
    return s


def initial_values(ctrl: AdaptivePathFollower, telemetry_timeout_s: float,
                   mission_timeout_s: float) -> dict[str, float]:
    g = ctrl.gains
    v = {"VG_ENABLE": 1.0, "VG_LAMBDA": g.lam, "VG_BETA": g.beta,
         "VG_SIGMA_N": g.Sigma1[0], "VG_SIGMA_E": g.Sigma1[1], "VG_SPEED_SCL": 1.0,
         "VG_VC_MAX": min(ctrl.vc_hat_max_m_s, 20.0), "VG_TLM_TMO": telemetry_timeout_s,
         "VG_MIS_TMO": mission_timeout_s}
    for i, a in enumerate("UVR"):
        v[f"VG_K1_{a}"] = g.K1[i]
        v[f"VG_K2_{a}"] = g.K2[i]
    return v


class GcsFrontEnd:
    """See the module docstring. ``core`` is a BridgeCore; ``log`` its log function.

    ``passive`` (replay, bridge/replay/player.py): what it would send is dropped and
    tick() is not called, so a mission is read as the log recorded it, from the
    vehicle's MISSION_COUNT to this component on, and a download ends as the recorded
    bridge's did (see :meth:`recorded_output`)."""

    def __init__(self, core, settings: GcsSettings, *, log=lambda line: None,
                 mission_opts: MissionPathOptions | None = None, passive: bool = False):
        s = core.s
        self.core = core
        self.gs = settings
        self.log = log
        self.passive = passive
        self.replay_notes: list[str] = []  # passive: what replay took from the log, or noted
        self.last_set: str | None = None   # passive: the parameter of the last PARAM_SET
        self._noted: set[str] = set()      # passive: parameters already noted as differing
        self.mission_opts = mission_opts or MissionPathOptions()
        self.base_ctrl = core.ctrl         # the configured controller (path, speed, gains)
        # the adaptive law whose gains the VG_* parameters are (another controller's
        # registry entry keeps it as its reference; the gains then do not act on it)
        self.gain_law = getattr(core.controller, "reference", None) or core.ctrl
        self.path, self.speed = core.ctrl.path, core.ctrl.speed
        self.params = ParamServer(
            initial_values(self.gain_law, s.telemetry_timeout_s, settings.mission_timeout_s),
            s.system_id, s.component_id, log=log, file=settings.params_file)
        self.missions = Missions(
            settings, vehicle=(s.vehicle_system_id, s.vehicle_component_id),
            own=(s.system_id, s.component_id),
            timeout_s=lambda: self.params.values["VG_MIS_TMO"], log=log, passive=passive)
        self.mode = WAITING if settings.path_from == "mission" else (
            RUNNING if settings.autostart else STOPPED)
        self.hold_gamma: float | None = None
        self.notes: list[str] = []         # what the missions followed skipped
        self._pending_out: list = []       # STATUSTEXTs said between two calls
        self._text_id = 0                  # the id of the last chunked STATUSTEXT
        self._apply_params(self.params.take_changes() or {}, initial=True)
        if self.params.values["VG_ENABLE"] == 0.0 and self.mode == RUNNING:
            self.mode = STOPPED  # VG_ENABLE = 0 saved in the parameter file
        self._rebuild()

    # ---- state ------------------------------------------------------------------------
    def _say(self, text: str, severity=mavlink.MAV_SEVERITY_INFO) -> None:
        """Log and STATUSTEXT; over 50 characters in chunks (MAVLink 2 id, chunk_seq)."""
        self.log(text)
        full = f"vesselguide: {text}"
        if len(full) <= 50:
            self._pending_out.append(codecs.statustext(full, severity))
            return
        self._text_id = self._text_id % 65535 + 1
        for k in range(0, len(full), 50):
            self._pending_out.append(mavlink.MAVLink_statustext_message(
                severity, full[k:k + 50].encode(), self._text_id, k // 50))

    def set_mode(self, mode: int, why: str = "") -> None:
        """Go to state ``mode`` (said with ``why``); holding freezes γ, running resumes."""
        if mode == self.mode:
            return
        core = self.core
        self.mode = mode
        if mode == HOLDING:
            st = core.state
            self.hold_gamma = st.gamma
            core.state = core.controller.at_path_point(st, st.gamma, 0.0)
        elif mode == RUNNING:
            self.hold_gamma = None
        self._rebuild()
        if mode == RUNNING:  # γ̇ = v_d(γ), as at the start (math page §4)
            st = core.state
            core.state = core.controller.at_path_point(
                st, st.gamma, core.ctrl.speed.evaluate(st.gamma)[0])
        extra = f" at gamma {self.hold_gamma:.1f} m" if mode == HOLDING else ""
        self._say(f"{STATE_NAMES[mode]}{extra}" + (f" ({why})" if why else ""))

    def _rebuild(self) -> None:
        """The controller in force: the followed path, gains from the parameters, speed
        scaled (or zero when not running), adaptation off unless running or holding."""
        p = self.params.values
        g = self.gain_law.gains
        gains = replace(g, K1=tuple(p[f"VG_K1_{a}"] for a in "UVR"),
                        K2=tuple(p[f"VG_K2_{a}"] for a in "UVR"),
                        lam=p["VG_LAMBDA"], beta=p["VG_BETA"],
                        Sigma1=(p["VG_SIGMA_N"], p["VG_SIGMA_E"]))
        if self.mode in (WAITING, STOPPED):
            gains = replace(gains, Sigma1=(0.0, 0.0), Gamma=(0.0,) * len(g.Gamma))
        if self.mode == RUNNING:
            speed = self.speed if p["VG_SPEED_SCL"] == 1.0 else ScaledSpeed(
                self.speed, p["VG_SPEED_SCL"])
        else:
            speed = _ZERO_SPEED
        if isinstance(self.base_ctrl, AdaptivePathFollower):
            self.core.ctrl = replace(self.base_ctrl, path=self.path, speed=speed, gains=gains,
                                     vc_hat_max_m_s=p["VG_VC_MAX"])
        else:  # another controller (controller/registry.py): its path and speed only
            self.core.ctrl = replace(self.base_ctrl, path=self.path, speed=speed)

    def _apply_params(self, changes: dict[str, float], initial: bool = False) -> None:
        if not changes:
            return
        if "VG_TLM_TMO" in changes:
            self.core.s = replace(self.core.s, telemetry_timeout_s=changes["VG_TLM_TMO"])
        if "VG_MIS_TMO" in changes:
            self.missions.set_timeout(changes["VG_MIS_TMO"])
        if "VG_ENABLE" in changes and not initial:
            if changes["VG_ENABLE"] == 0.0:
                self.set_mode(STOPPED, "VG_ENABLE 0")
            else:
                self.start("VG_ENABLE 1")
        if not initial:
            self.log("parameters applied between steps: " + ", ".join(
                f"{k} = {v:g}" for k, v in sorted(changes.items())))
        self._rebuild()

    def _position(self):
        rec = self.core.last_record
        if rec is not None:
            return rec.measurement.eta[0], rec.measurement.eta[1]
        pos = self.core.assembler.latest.get("position")
        if pos is not None and hasattr(pos, "north_m"):
            return pos.north_m, pos.east_m
        return None

    def _gamma_range(self, path):
        lap = period(path)
        if lap is not None:
            return 0.0, lap
        return (0.0, path.length) if hasattr(path, "length") else (-1000.0, 1000.0)

    def _reseat(self, gamma: float | None = None) -> None:
        """γ at the nearest point of the path in force (or at ``gamma``), γ̇ = v_d(γ);
        v̂_c, φ̂ and the anti-windup filter kept."""
        if gamma is None:
            pos = self._position()
            if pos is None:
                return
            gamma = nearest_gamma(self.path, pos[0], pos[1], *self._gamma_range(self.path))
        core = self.core
        v = core.ctrl.speed.evaluate(gamma)[0]
        core.state = core.controller.at_path_point(core.state, gamma, v)

    def start(self, why: str) -> int:
        """Start following (from stopped: γ re-seated at the nearest path point; from
        holding: resume); the MAV_RESULT (DENIED while waiting for a mission)."""
        if self.mode == WAITING:
            return mavlink.MAV_RESULT_DENIED
        if self.mode == HOLDING:
            self.set_mode(RUNNING, why)
            return mavlink.MAV_RESULT_ACCEPTED
        if self.mode == STOPPED:
            self.set_mode(RUNNING, why)
            self._reseat()
        return mavlink.MAV_RESULT_ACCEPTED

    # ---- commands (the table: bridge/gcs/commands.py) -----------------------------------
    def _command(self, msg) -> list:
        c, p1 = msg.command, msg.param1
        d = decide(self.mode, c, p1)
        if d.to == START:
            self.start(d.why)
        elif d.to is not None:
            self.set_mode(d.to, d.why)
        self.log(f"command {c} (param1 {p1:g}) from {msg.get_srcSystem()}/"
                 f"{msg.get_srcComponent()}: result {d.result}")
        return [command_ack(msg, d.result)]

    # ---- missions (downloads: bridge/gcs/missions.py) ------------------------------------
    def _download_finished(self) -> None:
        """Follow the downloaded mission (or say why not)."""
        dl = self.missions.finish()
        if dl.state == "failed":
            self._say(f"mission download failed: {dl.error}", mavlink.MAV_SEVERITY_WARNING)
            return
        origin = self.core.s.origin or self.core.assembler.origin
        if origin is None:
            self._say("mission refused: no origin ([origin] or a global fix)",
                      mavlink.MAV_SEVERITY_WARNING)
            return
        try:
            plan = mission_plan(dl.mission, origin, self.mission_opts)
        except MissionError as exc:
            self.log(str(exc))
            msg = str(exc).split(": ", 1)[-1]
            self._say(f"mission refused: {msg}", mavlink.MAV_SEVERITY_WARNING)
            if self.mode in (RUNNING, HOLDING) and self.missions.total is None:
                self.set_mode(STOPPED, "bad mission")
            return
        for n in plan.notes:
            self.log(n)
        self.notes.extend(plan.notes)
        first = self.missions.total is None
        self.missions.total, self.missions.waypoint_seq = plan.total, plan.waypoint_seq
        path = self.path = plan.path
        self.speed = plan.speed
        self._rebuild()
        self._reseat()
        n_wp = len(path.waypoint_gamma)
        kind = "loop" if path.closed else "open"
        self._say(f"{'mission' if first else 'new mission'}: {n_wp} wp {kind} "
                  f"{path.length:.0f} m, gamma {self.core.state.gamma:.1f}")
        if self.mode == WAITING:
            self.set_mode(RUNNING if self.gs.autostart else STOPPED, "mission loaded")
            self._reseat()

    def _mission_message(self, msg, now: float) -> list:
        ev = self.missions.handle(msg, now, self.mode in (RUNNING, HOLDING))
        if ev.finished:
            self._download_finished()
        elif ev.waypoint is not None:
            seq, g = ev.waypoint
            self._reseat(g)
            if self.mode == HOLDING:
                self.hold_gamma = g
            self._say(f"current item {seq}: gamma {g:.1f} m")
        return ev.out

    def recorded_output(self, msg) -> None:
        """Replay (passive): a message the recorded bridge sent.

        A MISSION_REQUEST_LIST to the vehicle starts reading a download where the live
        bridge started one (from its tick, or on a mission change), unless one is being
        read and waits for its count (a retry); a MISSION_ACK other than accepted to the
        vehicle ends the download being read as failed, as the live bridge's retries ran
        out (its timeouts ran on a clock replay does not have).

        A PARAM_VALUE answering a PARAM_SET is authoritative: the value the live bridge
        took is taken (replay validated the same PARAM_SET with the same code, so they
        agree unless the code or the starting values differ, e.g. a parameter file replay
        does not read); other PARAM_VALUEs that differ from the replay's value are noted,
        not taken (a ``--set`` what-if keeps its values).
        """
        if msg.get_type() != "PARAM_VALUE":
            if self.missions.recorded(msg):
                self._download_finished()
            return
        name = param_name(msg.param_id)
        values = self.params.values
        if name not in values:
            return
        mine = f32(values[name])
        v = float(msg.param_value)
        if mine == v or (math.isnan(v) and math.isnan(mine)):
            return
        if name == self.last_set:
            values[name] = v
            self._apply_params({name: v})
            self.replay_notes.append(f"{name} = {v:g} taken from the recorded PARAM_VALUE "
                                     f"(replay had {mine:g})")
        elif name not in self._noted:
            self._noted.add(name)
            self.replay_notes.append(f"the recorded bridge reported {name} = {v:g}, "
                                     f"replay has {mine:g} (not taken)")

    # ---- the interface ------------------------------------------------------------------
    def handle(self, msg, now: float) -> list:
        """As BridgeCore.handle, and like it never raises (no input may end the daemon)."""
        try:
            return self._handle(msg, now)
        except Exception as exc:  # noqa: BLE001
            return self.core.step_error(exc, now)

    def _handle(self, msg, now: float) -> list:
        typ = msg.get_type()
        core = self.core
        s = core.s
        if typ == "BAD_DATA":  # a frame that failed its checks: the core counts it
            return self._flush(self._filter(core.handle(msg, now)))
        if typ in PARAM_TYPES:
            # a ground station asking the bridge; the vehicle's PARAM_VALUE (e.g. its
            # MAV_GCS_SYSID, asked by bridge/core/autopilot.py) goes on to the core
            out = self.params.handle(msg)
            if self.passive and typ == "PARAM_SET" and out:
                self.last_set = param_name(msg.param_id)
            ch = self.params.take_changes()
            if ch:
                self._apply_params(ch)
            return self._flush(out)
        if typ in ("COMMAND_LONG", "COMMAND_INT") and (
                msg.target_system, msg.target_component) == (s.system_id, s.component_id):
            return self._flush(self._command(msg))
        out = []
        vehicle = (msg.get_srcSystem(), msg.get_srcComponent()) == (
            s.vehicle_system_id, s.vehicle_component_id)
        if vehicle and typ == "HEARTBEAT":
            self.missions.autopilot = msg.autopilot
        if vehicle and typ.startswith("MISSION_"):
            out = self._mission_message(msg, now)
            if typ != "MISSION_CURRENT":
                return self._flush(out)
        out += self._filter(core.handle(msg, now))
        if self.mode == HOLDING and self.hold_gamma is not None:
            core.state = core.controller.at_path_point(core.state, self.hold_gamma, 0.0)
        return self._flush(out)

    def _flush(self, out: list) -> list:
        if self._pending_out:
            out = self._pending_out + out
            self._pending_out = []
        return out

    def _filter(self, msgs: list) -> list:
        """Zero setpoints in place of the core's while neither running nor holding."""
        if self.mode in (RUNNING, HOLDING):
            return msgs
        s = self.core.s
        out = []
        for m in msgs:
            if m.get_type() in SETPOINT_TYPES:
                m = codecs.encode_setpoint(
                    s.encoder, (0.0, 0.0, 0.0), target_system=s.vehicle_system_id,
                    target_component=s.vehicle_component_id,
                    time_usec=getattr(m, "time_usec", 0), rc=s.rc)
            out.append(m)
        return out

    def tick(self, now: float) -> list:
        """As BridgeCore.tick; never raises."""
        try:
            return self._tick(now)
        except Exception as exc:  # noqa: BLE001
            return self.core.step_error(exc, now)

    def _tick(self, now: float) -> list:
        out = self._filter(self.core.tick(now))
        for m in out:
            if m.get_type() == "HEARTBEAT":
                m.system_status = (mavlink.MAV_STATE_ACTIVE if self.mode in (RUNNING, HOLDING)
                                   else mavlink.MAV_STATE_STANDBY)
                m.custom_mode = self.mode
        msgs, failed = self.missions.tick(now, self.core.vehicle_seen)
        out += msgs
        if failed:
            self._download_finished()
        return self._flush(out)

    def shutdown(self, now: float) -> list:
        """As BridgeCore.shutdown."""
        return self.core.shutdown(now)

    def status_line(self, now: float) -> str:
        """The core's status line."""
        return self.core.status_line(now)


def wrap(core, config, log=lambda line: None, passive: bool = False) -> GcsFrontEnd:
    """The daemon's hook: the core behind a GCS front end configured by [gcs] and [path].
    ``passive`` (replay): no parameter file is read or written, missions are read from the
    vehicle's recorded messages, parameter changes and commands from the recorded ground
    station's. Raises ValueError (one line) for a bad [gcs] section or parameter file."""
    from sim.config import ConfigError

    try:
        settings = gcs_settings(config)
    except ConfigError as exc:
        raise ValueError(str(exc)) from None
    if passive:
        settings = replace(settings, params_file=None)
    v0 = getattr(config.scenario.controller.speed, "v0_m_s", 0.5)
    # a mission downloaded from the vehicle is built as the config's own mission file is
    # ([path] type = "waypoints": shape, turn radius and transitions, limits), else defaults
    opts = getattr(config.scenario.controller.path, "mission_opts", None)
    opts = (MissionPathOptions(default_speed_m_s=v0 if v0 > 0 else 0.5) if opts is None
            else opts)
    try:
        return GcsFrontEnd(core, settings, log=log, mission_opts=opts, passive=passive)
    except ParamError as exc:
        raise ValueError(str(exc)) from None


__all__ = ["GcsFrontEnd", "GcsSettings", "gcs_settings", "wrap"]
