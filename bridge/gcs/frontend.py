"""The bridge as a ground-station-visible component: parameters, commands, missions.

:class:`GcsFrontEnd` wraps a :class:`bridge.core.bridge.BridgeCore` with the same interface
(``handle(msg, now)``, ``tick(now)``, ``shutdown(now)``, everything else delegated), so
the daemon needs one line to use it. Between two control steps it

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

from bridge.gcs.params import ParamError, ParamServer
from bridge.gcs.params import _f32 as param_f32
from bridge.gcs.params import _name as param_name
from controller.adaptive import AdaptivePathFollower
from controller.paths import ConstantSpeed, nearest_gamma, period
from sim.wire import codecs
from sim.wire.mav import mavlink
from sim.wire.mission import MissionDownload, MissionError, MissionPathOptions, mission_path

WAITING, STOPPED, RUNNING, HOLDING = 0, 1, 2, 3
STATE_NAMES = {WAITING: "waiting for a mission", STOPPED: "stopped", RUNNING: "running",
               HOLDING: "holding"}
SETPOINT_TYPES = codecs.SETPOINT_TYPES  # every encoder of sim.wire.codecs.SETPOINT_CODECS
_ZERO_SPEED = ConstantSpeed(0.0)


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
    sec.number("mission_timeout_s", 1.5, positive=True)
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
    """See the module docstring. ``core`` is a BridgeCore; ``log`` its log function."""

    _own = frozenset()

    def __init__(self, core, settings: GcsSettings, *, log=lambda line: None,
                 mission_opts: MissionPathOptions | None = None,
                 mission_timeout_s: float = 1.5, passive: bool = False):
        d = self.__dict__
        # passive (replay, bridge/replay/player.py): what it would send is dropped and tick() is
        # not called, so a mission is read as the log recorded it, from the vehicle's
        # MISSION_COUNT to this component on, and a download ends as the recorded bridge's
        # did (see recorded_output)
        d["passive"] = passive
        d["replay_notes"] = []         # passive: what replay took from the log, or noted
        d["last_set"] = None           # passive: the parameter of the last PARAM_SET
        d["core"] = core
        d["gs"] = settings
        d["log"] = log
        d["mission_opts"] = mission_opts or MissionPathOptions()
        d["base_ctrl"] = core.ctrl        # the configured controller (path, speed, gains)
        # the adaptive law whose gains the VG_* parameters are (another controller's
        # registry entry keeps it as its reference; the gains then do not act on it)
        d["gain_law"] = getattr(core.controller, "reference", None) or core.ctrl
        d["path"], d["speed"] = core.ctrl.path, core.ctrl.speed
        d["params"] = ParamServer(
            initial_values(self.gain_law, core.s.telemetry_timeout_s, mission_timeout_s),
            core.s.system_id, core.s.component_id, log=log, file=settings.params_file)
        d["mode"] = WAITING if settings.path_from == "mission" else (
            RUNNING if settings.autostart else STOPPED)
        d["hold_gamma"] = None
        d["download"] = None
        d["mission_total"] = None      # item count of the mission followed
        d["mission_current"] = None
        d["waypoint_seq"] = {}         # mission seq → γ of that waypoint
        d["autopilot"] = None
        d["pending_out"] = []
        d["notes"] = []
        d["next_download"] = -1.0    # wall time of the next download attempt
        self._apply_params(self.params.take_changes() or {}, initial=True)
        if self.params.values["VG_ENABLE"] == 0.0 and self.mode == RUNNING:
            d["mode"] = STOPPED  # VG_ENABLE = 0 saved in the parameter file
        self._rebuild()

    # delegation: anything not ours is the core's
    def __getattr__(self, name):
        return getattr(self.__dict__["core"], name)

    def __setattr__(self, name, value):
        if name in self.__dict__:
            self.__dict__[name] = value
        else:
            setattr(self.core, name, value)

    # ---- state ------------------------------------------------------------------------
    def _say(self, text: str, severity=mavlink.MAV_SEVERITY_INFO) -> None:
        """Log and STATUSTEXT; over 50 characters in chunks (MAVLink 2 id, chunk_seq)."""
        self.log(text)
        full = f"vesselguide: {text}"
        if len(full) <= 50:
            self.pending_out.append(codecs.statustext(full, severity))
            return
        self.__dict__["text_id"] = self.__dict__.get("text_id", 0) % 65535 + 1
        for k in range(0, len(full), 50):
            self.pending_out.append(mavlink.MAVLink_statustext_message(
                severity, full[k:k + 50].encode(), self.text_id, k // 50))

    def _set_mode(self, mode: int, why: str = "") -> None:
        if mode == self.mode:
            return
        self.mode = mode
        if mode == HOLDING:
            st = self.core.state
            self.hold_gamma = st.gamma
            self.core.state = self.core.controller.at_path_point(st, st.gamma, 0.0)
        elif mode == RUNNING:
            self.hold_gamma = None
        self._rebuild()
        if mode == RUNNING:  # γ̇ = v_d(γ), as at the start (math page §4)
            st = self.core.state
            self.core.state = self.core.controller.at_path_point(
                st, st.gamma, self.core.ctrl.speed.evaluate(st.gamma)[0])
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
        if "VG_MIS_TMO" in changes and self.download is not None:
            self.download.timeout_s = changes["VG_MIS_TMO"]
        if "VG_ENABLE" in changes and not initial:
            if changes["VG_ENABLE"] == 0.0:
                self._set_mode(STOPPED, "VG_ENABLE 0")
            else:
                self._start("VG_ENABLE 1")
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
        st = self.core.state
        v = self.core.ctrl.speed.evaluate(gamma)[0]
        self.core.state = self.core.controller.at_path_point(st, gamma, v)

    def _start(self, why: str) -> int:
        if self.mode == WAITING:
            return mavlink.MAV_RESULT_DENIED
        if self.mode == HOLDING:
            self._set_mode(RUNNING, why)
            return mavlink.MAV_RESULT_ACCEPTED
        if self.mode == STOPPED:
            self._set_mode(RUNNING, why)
            self._reseat()
        return mavlink.MAV_RESULT_ACCEPTED

    # ---- commands -----------------------------------------------------------------------
    def _command(self, msg) -> list:
        c = msg.command
        p1 = msg.param1
        if c == mavlink.MAV_CMD_MISSION_START:
            res = self._start("MISSION_START")
        elif c == mavlink.MAV_CMD_DO_PAUSE_CONTINUE:
            if p1 == 0:
                if self.mode == RUNNING:
                    self._set_mode(HOLDING, "DO_PAUSE_CONTINUE 0")
                res = (mavlink.MAV_RESULT_ACCEPTED if self.mode == HOLDING
                       else mavlink.MAV_RESULT_DENIED)
            elif p1 == 1:
                res = (self._start("DO_PAUSE_CONTINUE 1") if self.mode in (HOLDING, RUNNING)
                       else mavlink.MAV_RESULT_DENIED)
            else:
                res = mavlink.MAV_RESULT_DENIED
        elif c == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
            if p1 == 0:
                if self.mode != WAITING:
                    self._set_mode(STOPPED, "disarmed")
                res = mavlink.MAV_RESULT_ACCEPTED
            elif p1 == 1:
                res = self._start("armed")
            else:
                res = mavlink.MAV_RESULT_DENIED
        else:
            res = mavlink.MAV_RESULT_UNSUPPORTED
        self.log(f"command {c} (param1 {p1:g}) from {msg.get_srcSystem()}/"
                 f"{msg.get_srcComponent()}: result {res}")
        return [mavlink.MAVLink_command_ack_message(
            c, res, 0, 0, msg.get_srcSystem(), msg.get_srcComponent())]

    # ---- missions -----------------------------------------------------------------------
    def _home_item(self) -> bool:
        if self.gs.home_item != "auto":
            return self.gs.home_item == "yes"
        return self.autopilot != mavlink.MAV_AUTOPILOT_PX4

    def _start_download(self, now: float, why: str) -> list:
        s = self.core.s
        self.download = MissionDownload(s.vehicle_system_id, s.vehicle_component_id,
                                        self.params.values["VG_MIS_TMO"],
                                        self.gs.mission_retries, self._home_item())
        self.log(f"downloading the vehicle's mission ({why})")
        return self.download.start(now)

    def _download_finished(self) -> None:
        dl = self.download
        if dl.state == "failed":
            self._say(f"mission download failed: {dl.error}", mavlink.MAV_SEVERITY_WARNING)
            self.download = None
            return
        mission = dl.mission
        self.download = None
        origin = self.core.s.origin or self.core.assembler.origin
        if origin is None:
            self._say("mission refused: no origin ([origin] or a global fix)",
                      mavlink.MAV_SEVERITY_WARNING)
            return
        try:
            path, speed, notes = mission_path(mission, origin, self.mission_opts)
        except MissionError as exc:
            self.log(str(exc))
            msg = str(exc).split(": ", 1)[-1]
            self._say(f"mission refused: {msg}", mavlink.MAV_SEVERITY_WARNING)
            if self.mode in (RUNNING, HOLDING) and self.mission_total is None:
                self._set_mode(STOPPED, "bad mission")
            return
        for n in notes:
            self.log(n)
        self.notes.extend(notes)
        first = self.mission_total is None
        # as MISSION_CURRENT.total counts them: without a home stored as item 0
        self.mission_total = len(mission.items) - (1 if mission.home_item else 0)
        from sim.wire.mission import mission_waypoints

        wps, _ = mission_waypoints(mission, origin)
        self.waypoint_seq = {int(w.label.split()[-1]): g
                             for w, g in zip(wps, path.waypoint_gamma, strict=False)}
        self.path, self.speed = path, speed
        self._rebuild()
        self._reseat()
        n_wp = len(path.waypoint_gamma)
        kind = "loop" if path.closed else "open"
        self._say(f"{'mission' if first else 'new mission'}: {n_wp} wp {kind} "
                  f"{path.length:.0f} m, gamma {self.core.state.gamma:.1f}")
        if self.mode == WAITING:
            self._set_mode(RUNNING if self.gs.autostart else STOPPED, "mission loaded")
            self._reseat()

    def _mission_message(self, msg, now: float) -> list:
        typ = msg.get_type()
        out = []
        if (self.passive and self.download is None and typ == "MISSION_COUNT"
                and self.gs.path_from == "mission" and self._to_me(msg)):
            self._start_download(now, "as the log recorded it")
        if self.download is not None:
            out += self.download.handle(msg, now)
            if self.download.state in ("done", "failed"):
                self._download_finished()
            return out
        if self.gs.path_from != "mission":
            return out
        if typ == "MISSION_CURRENT":
            total = getattr(msg, "total", 0)
            if self.mission_total is not None and total and total != self.mission_total:
                return self._start_download(now, f"MISSION_CURRENT: {total} items")
            seq = int(msg.seq)
            if self.mission_current is not None and seq != self.mission_current \
                    and seq in self.waypoint_seq and self.mode in (RUNNING, HOLDING):
                g = self.waypoint_seq[seq]
                self._reseat(g)
                if self.mode == HOLDING:
                    self.hold_gamma = g
                self._say(f"current item {seq}: gamma {g:.1f} m")
            self.mission_current = seq
        elif typ == "MISSION_ACK" and msg.type == 0 and (
                msg.target_system, msg.target_component) != (self.core.s.system_id,
                                                             self.core.s.component_id):
            return self._start_download(now, "an upload to the vehicle finished")
        return out

    def _to_me(self, msg) -> bool:
        return (getattr(msg, "target_system", None), getattr(msg, "target_component", None)) \
            == (self.core.s.system_id, self.core.s.component_id)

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
        if msg.get_type() == "PARAM_VALUE":
            name = param_name(msg.param_id)
            values = self.params.values
            if name not in values:
                return
            mine = param_f32(values[name])
            v = float(msg.param_value)
            if mine == v or (math.isnan(v) and math.isnan(mine)):
                return
            if name == self.__dict__.get("last_set"):
                values[name] = v
                self._apply_params({name: v})
                self.replay_notes.append(f"{name} = {v:g} taken from the recorded PARAM_VALUE "
                                         f"(replay had {mine:g})")
            elif name not in self.__dict__.setdefault("noted", set()):
                self.noted.add(name)
                self.replay_notes.append(f"the recorded bridge reported {name} = {v:g}, "
                                         f"replay has {mine:g} (not taken)")
            return
        dl = self.download
        s = self.core.s
        if (msg.get_type() == "MISSION_REQUEST_LIST" and self.gs.path_from == "mission"
                and (msg.target_system, msg.target_component) == (s.vehicle_system_id,
                                                                  s.vehicle_component_id)
                and (dl is None or dl.state != "count")):
            self._start_download(0.0, "as the log recorded it")
            return
        if (msg.get_type() == "MISSION_ACK" and dl is not None and dl.active
                and msg.type != mavlink.MAV_MISSION_ACCEPTED):
            dl.state, dl.error = "failed", f"cancelled (MISSION_ACK {msg.type}), as recorded"
            self._download_finished()

    # ---- the interface ------------------------------------------------------------------
    def handle(self, msg, now: float) -> list:
        """As BridgeCore.handle, and like it never raises (no input may end the daemon)."""
        try:
            return self._handle(msg, now)
        except Exception as exc:  # noqa: BLE001
            return self.core._step_error(exc, now)

    def _handle(self, msg, now: float) -> list:
        typ = msg.get_type()
        core = self.core
        out = []
        if typ == "BAD_DATA":  # a frame that failed its checks: the core counts it
            return self._flush(self._filter(core.handle(msg, now)))
        if typ in ("PARAM_REQUEST_LIST", "PARAM_REQUEST_READ", "PARAM_SET"):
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
                msg.target_system, msg.target_component) == (core.s.system_id,
                                                             core.s.component_id):
            return self._flush(self._command(msg))
        vehicle = (msg.get_srcSystem(), msg.get_srcComponent()) == (
            core.s.vehicle_system_id, core.s.vehicle_component_id)
        if vehicle and typ == "HEARTBEAT":
            self.autopilot = msg.autopilot
        if vehicle and typ.startswith("MISSION_"):
            out = self._mission_message(msg, now)
            if typ != "MISSION_CURRENT":
                return self._flush(out)
        out += self._filter(core.handle(msg, now))
        if self.mode == HOLDING and self.hold_gamma is not None:
            core.state = core.controller.at_path_point(core.state, self.hold_gamma, 0.0)
        return self._flush(out)

    def _flush(self, out: list) -> list:
        if self.pending_out:
            out = self.pending_out + out
            self.pending_out = []
        return out

    def _filter(self, msgs: list) -> list:
        if self.mode in (RUNNING, HOLDING):
            return msgs
        core = self.core
        out = []
        for m in msgs:
            if m.get_type() in SETPOINT_TYPES:
                m = codecs.encode_setpoint(
                    core.s.encoder, (0.0, 0.0, 0.0), target_system=core.s.vehicle_system_id,
                    target_component=core.s.vehicle_component_id,
                    time_usec=getattr(m, "time_usec", 0), rc=core.s.rc)
            out.append(m)
        return out

    def tick(self, now: float) -> list:
        """As BridgeCore.tick; never raises."""
        try:
            return self._tick(now)
        except Exception as exc:  # noqa: BLE001
            return self.core._step_error(exc, now)

    def _tick(self, now: float) -> list:
        out = self._filter(self.core.tick(now))
        for m in out:
            if m.get_type() == "HEARTBEAT":
                m.system_status = (mavlink.MAV_STATE_ACTIVE if self.mode in (RUNNING, HOLDING)
                                   else mavlink.MAV_STATE_STANDBY)
                m.custom_mode = self.mode
        if (self.gs.path_from == "mission" and self.mission_total is None
                and self.download is None and self.core.vehicle_seen
                and now >= self.next_download):
            out += self._start_download(now, "vehicle seen, no mission yet")
        if self.download is not None:
            out += self.download.tick(now)
            if self.download.state == "failed":
                self._download_finished()
                self.next_download = now + 5.0  # try again later
        return self._flush(out)

    def shutdown(self, now: float) -> list:
        return self.core.shutdown(now)


def wrap(core, config, log=lambda line: None, passive: bool = False):
    """The daemon's hook: the core behind a GCS front end configured by [gcs] and [path].
    ``passive`` (replay): no parameter file is read or written, missions are read from the
    vehicle's recorded messages, parameter changes and commands from the recorded ground
    station's."""
    from sim.config import ConfigError

    try:
        settings = gcs_settings(config)
        if passive:
            settings = replace(settings, params_file=None)
        timeout = config.section("gcs").number("mission_timeout_s", 1.5, positive=True)
    except ConfigError as exc:
        raise ValueError(str(exc)) from None
    v0 = getattr(config.scenario.controller.speed, "v0_m_s", 0.5)
    opts = MissionPathOptions(default_speed_m_s=v0 if v0 > 0 else 0.5)
    try:
        return GcsFrontEnd(core, settings, log=log, mission_opts=opts,
                           mission_timeout_s=timeout, passive=passive)
    except ParamError as exc:
        raise ValueError(str(exc)) from None


__all__ = ["GcsFrontEnd", "GcsSettings", "gcs_settings", "wrap"]
