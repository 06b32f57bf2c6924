"""Missions: files (QGroundControl .plan, QGC WPL 110, CSV), items → path, and the
MAVLink mission protocol (client side, for the bridge; see :class:`MissionDownload`).

A mission is a list of :class:`MissionItem` (the fields of MISSION_ITEM_INT, with
latitude/longitude in degrees). :func:`mission_path` keeps the items the path needs —
``MAV_CMD_NAV_WAYPOINT`` (position) and ``MAV_CMD_DO_CHANGE_SPEED`` (speed from the next
waypoint on) — converts global positions to local NED about the origin with
:mod:`sim.wire.geodesy`, lists every other item as skipped, and builds the path
(:mod:`controller.spline`: the straight legs with smooth turns of :mod:`controller.legs`,
or with ``[path] shape = "spline"`` the interpolating spline), which refuses bad geometry
with one clear line.
"""

from __future__ import annotations

import csv
import json
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path as FsPath

from controller.spline import SHAPES, PathError, PathLimits, Waypoint, waypoint_path

from . import geodesy

# MAVLink numbers used here (common.xml), spelled out so this module needs no pymavlink.
CMD_NAV_WAYPOINT = 16
CMD_DO_CHANGE_SPEED = 178
FRAME_GLOBAL = 0
FRAME_LOCAL_NED = 1
FRAME_MISSION = 2
FRAME_GLOBAL_RELATIVE_ALT = 3
FRAME_GLOBAL_INT = 5
FRAME_GLOBAL_RELATIVE_ALT_INT = 6
FRAME_GLOBAL_TERRAIN_ALT = 10
FRAME_GLOBAL_TERRAIN_ALT_INT = 11
GLOBAL_FRAMES = (FRAME_GLOBAL, FRAME_GLOBAL_RELATIVE_ALT, FRAME_GLOBAL_INT,
                 FRAME_GLOBAL_RELATIVE_ALT_INT, FRAME_GLOBAL_TERRAIN_ALT,
                 FRAME_GLOBAL_TERRAIN_ALT_INT)
COMMAND_NAMES = {16: "NAV_WAYPOINT", 17: "NAV_LOITER_UNLIM", 18: "NAV_LOITER_TURNS",
                 19: "NAV_LOITER_TIME", 20: "NAV_RETURN_TO_LAUNCH", 21: "NAV_LAND",
                 22: "NAV_TAKEOFF", 82: "NAV_SPLINE_WAYPOINT", 93: "NAV_DELAY",
                 112: "CONDITION_DELAY", 177: "DO_JUMP", 178: "DO_CHANGE_SPEED",
                 179: "DO_SET_HOME", 183: "DO_SET_SERVO", 201: "DO_SET_ROI"}


class MissionError(Exception):
    """A mission file or mission that cannot be used, phrased as one line."""


@dataclass(frozen=True)
class MissionItem:
    """One mission item; ``x``/``y`` latitude/longitude [deg] in a global frame, or
    north/east [m] in MAV_FRAME_LOCAL_NED; ``z`` altitude or down [m] (unused)."""

    seq: int
    command: int
    frame: int = FRAME_GLOBAL_RELATIVE_ALT
    params: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
    x: float = 0.0
    y: float = 0.0
    z: float = 0.0
    autocontinue: int = 1


@dataclass
class Mission:
    """Items as the vehicle numbers them; ``home_item``: item 0 is the home position
    (ArduPilot's convention, and QGC WPL files'), not a waypoint to follow."""

    items: list[MissionItem]
    home_item: bool = False
    source: str = "mission"
    notes: list[str] = field(default_factory=list)


def _num(v, where: str) -> float:
    if v is None:
        return math.nan
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise MissionError(f"{where}: not a number: {v!r}")
    return float(v)


def read_plan(path: str | FsPath) -> Mission:
    """A QGroundControl ``.plan`` file (JSON): ``mission.items`` of ``SimpleItem``s.

    Complex items (survey, corridor scan, structure scan) are refused: QGC computes their
    waypoints itself; convert them to simple waypoints in QGC first.
    """
    src = str(path)
    try:
        data = json.loads(FsPath(path).read_text(encoding="utf-8"))
    except OSError as exc:
        raise MissionError(f"{src}: cannot read: {exc.strerror or exc}") from None
    except (ValueError, UnicodeDecodeError) as exc:
        raise MissionError(f"{src}: not a QGroundControl plan (JSON): {exc}") from None
    if not isinstance(data, dict) or data.get("fileType") != "Plan":
        raise MissionError(f"{src}: not a QGroundControl plan (fileType is not \"Plan\")")
    mission = data.get("mission")
    items = mission.get("items") if isinstance(mission, dict) else None
    if not isinstance(items, list):
        raise MissionError(f"{src}: mission.items: missing or not a list")
    out = []
    for k, it in enumerate(items):
        where = f"{src}: mission.items[{k}]"
        if not isinstance(it, dict):
            raise MissionError(f"{where}: not an object")
        if it.get("type") != "SimpleItem":
            kind = it.get("complexItemType") or it.get("type")
            raise MissionError(f"{where}: {kind} is a complex item, not supported: convert it "
                               "to waypoints in QGroundControl")
        params = it.get("params")
        if not isinstance(params, list) or len(params) != 7:
            raise MissionError(f"{where}: params must be a list of 7 values")
        p = [_num(v, f"{where}.params[{i}]") for i, v in enumerate(params)]
        command = it.get("command")
        frame = it.get("frame", FRAME_GLOBAL_RELATIVE_ALT)
        if not isinstance(command, int) or not isinstance(frame, int):
            raise MissionError(f"{where}: command and frame must be integers")
        out.append(MissionItem(len(out), command, frame, tuple(p[:4]), p[4], p[5], p[6],
                               int(bool(it.get("autoContinue", True)))))
    return Mission(out, home_item=False, source=src)


def read_wpl(path: str | FsPath) -> Mission:
    """A ``QGC WPL 110`` waypoint file (MAVProxy's ``wp save``/``wp load``): tab-separated
    ``seq current frame command p1 p2 p3 p4 x y z autocontinue``; line 0 is home."""
    src = str(path)
    try:
        lines = FsPath(path).read_text(encoding="utf-8").splitlines()
    except OSError as exc:
        raise MissionError(f"{src}: cannot read: {exc.strerror or exc}") from None
    except UnicodeDecodeError:
        raise MissionError(f"{src}: not UTF-8 text") from None
    if not lines or lines[0].strip() != "QGC WPL 110":
        raise MissionError(f"{src}: not a QGC WPL 110 file (first line)")
    out = []
    for n, line in enumerate(lines[1:], start=2):
        if not line.strip():
            continue
        f = line.split()
        if len(f) != 12:
            raise MissionError(f"{src}: line {n}: expected 12 fields, got {len(f)}")
        try:
            seq, _cur, frame, cmd = (int(v) for v in f[:4])
            p = [float(v) for v in f[4:11]]
            ac = int(f[11])
        except ValueError:
            raise MissionError(f"{src}: line {n}: not numbers") from None
        if seq != len(out):
            raise MissionError(f"{src}: line {n}: sequence {seq}, expected {len(out)}")
        out.append(MissionItem(seq, cmd, frame, tuple(p[:4]), p[4], p[5], p[6], ac))
    return Mission(out, home_item=True, source=src)


def read_csv(path: str | FsPath) -> Mission:
    """A plain CSV of ``lat,lon[,speed]`` rows [deg, deg, m/s] (a header row is allowed):
    each row a NAV_WAYPOINT; a speed is the speed from that waypoint on (a DO_CHANGE_SPEED
    after it)."""
    src = str(path)
    try:
        with open(path, encoding="utf-8", newline="") as fh:
            rows = list(csv.reader(fh))
    except OSError as exc:
        raise MissionError(f"{src}: cannot read: {exc.strerror or exc}") from None
    except UnicodeDecodeError:
        raise MissionError(f"{src}: not UTF-8 text") from None
    out: list[MissionItem] = []
    for n, row in enumerate(rows, start=1):
        row = [c.strip() for c in row]
        if not row or not any(row) or row[0].startswith("#"):
            continue
        try:
            vals = [float(c) for c in row if c != ""]
        except ValueError:
            if n == 1:
                continue  # header
            raise MissionError(f"{src}: line {n}: not numbers: {','.join(row)}") from None
        if len(vals) not in (2, 3):
            raise MissionError(f"{src}: line {n}: expected lat,lon[,speed], got {len(vals)} "
                               "values")
        out.append(MissionItem(len(out), CMD_NAV_WAYPOINT, FRAME_GLOBAL_RELATIVE_ALT,
                               (0.0, 0.0, 0.0, 0.0), vals[0], vals[1]))
        if len(vals) == 3:
            out.append(MissionItem(len(out), CMD_DO_CHANGE_SPEED, FRAME_MISSION,
                                   (1.0, vals[2], -1.0, 0.0)))
    return Mission(out, home_item=False, source=src)


def read_mission_file(path: str | FsPath) -> Mission:
    """By extension: ``.plan`` (QGC JSON), ``.waypoints``/``.txt`` (QGC WPL 110), ``.csv``."""
    suffix = FsPath(path).suffix.lower()
    if suffix == ".plan":
        return read_plan(path)
    if suffix == ".csv":
        return read_csv(path)
    if suffix in (".waypoints", ".txt", ".mission"):
        return read_wpl(path)
    raise MissionError(f"{path}: unknown mission file type {suffix or '(none)'}: expected "
                       ".plan, .waypoints (QGC WPL 110) or .csv")


def write_wpl(path: str | FsPath, mission: Mission, home: tuple[float, float]) -> None:
    """Write a QGC WPL 110 file (home line first) that MAVProxy's ``wp load`` reads."""
    lines = ["QGC WPL 110", f"0\t1\t0\t16\t0\t0\t0\t0\t{home[0]:.8f}\t{home[1]:.8f}\t0\t1"]
    items = mission.items[1:] if mission.home_item else mission.items
    for k, it in enumerate(items, start=1):
        lines.append("\t".join(str(v) for v in (
            k, 0, it.frame, it.command, *(f"{p:.6g}" for p in it.params),
            f"{it.x:.8f}", f"{it.y:.8f}", f"{it.z:.6g}", it.autocontinue)))
    FsPath(path).write_text("\n".join(lines) + "\n", encoding="utf-8")


@dataclass(frozen=True)
class MissionPathOptions:
    """[path] settings for a waypoint path (config keys in :func:`config_path`)."""

    default_speed_m_s: float = 0.5
    limits: PathLimits = PathLimits()
    blend_m: float = 5.0
    resample_m: float = 1.0
    shape: str = "legs"                 # "legs" (straight legs, smooth turns) or "spline"
    turn_radius_m: float | None = None  # legs: the turns' radius (None: 2 × min_turn_radius_m)
    turn_transition_m: float | None = None  # legs: curvature transitions (None: radius / 2)


def mission_waypoints(mission: Mission, origin: tuple[float, float]
                      ) -> tuple[list[Waypoint], list[str]]:
    """The usable waypoints of a mission, and one note per skipped item."""
    wps: list[Waypoint] = []
    skipped: list[str] = []
    first_speed = None
    for it in mission.items:
        name = COMMAND_NAMES.get(it.command, f"command {it.command}")
        if mission.home_item and it.seq == 0:
            continue
        if it.command == CMD_DO_CHANGE_SPEED:
            # the speed from the last waypoint reached on (before the first: from the start)
            v = it.params[1]
            if math.isfinite(v) and v in (-1.0, -2.0):  # -1, -2: no change
                continue
            if not (math.isfinite(v) and v > 0.0):
                raise MissionError(f"{mission.source}: item {it.seq}: DO_CHANGE_SPEED to "
                                   f"{v:g} m/s: must be positive (or -1: no change)")
            if wps:
                w = wps[-1]
                wps[-1] = Waypoint(w.north_m, w.east_m, v, w.label)
            else:
                first_speed = v
            continue
        if it.command != CMD_NAV_WAYPOINT:
            skipped.append(f"item {it.seq} ({name})")
            continue
        if it.frame in GLOBAL_FRAMES:
            if not (math.isfinite(it.x) and math.isfinite(it.y)) or abs(it.x) > 90 \
                    or abs(it.y) > 180 or (it.x == 0.0 and it.y == 0.0):
                skipped.append(f"item {it.seq} (NAV_WAYPOINT without a position)")
                continue
            n, e = geodesy.ned_from_geodetic(it.x, it.y, origin[0], origin[1])
        elif it.frame == FRAME_LOCAL_NED:
            n, e = it.x, it.y
        else:
            skipped.append(f"item {it.seq} (NAV_WAYPOINT in frame {it.frame})")
            continue
        wps.append(Waypoint(n, e, first_speed if not wps else None, f"item {it.seq}"))
    return wps, skipped


def mission_path(mission: Mission, origin: tuple[float, float],
                 opts: MissionPathOptions = MissionPathOptions()):
    """(path, speed assignment, notes) of a mission; MissionError (one line) if unusable."""
    wps, skipped = mission_waypoints(mission, origin)
    try:
        path, speed = waypoint_path(wps, opts.default_speed_m_s, opts.limits,
                                    opts.resample_m, opts.blend_m, shape=opts.shape,
                                    turn_radius_m=opts.turn_radius_m,
                                    transition_m=opts.turn_transition_m)
    except PathError as exc:
        raise MissionError(f"{mission.source}: {exc}") from None
    notes = []
    if skipped:
        notes.append(f"{mission.source}: skipped (unsupported): " + ", ".join(skipped))
    return path, speed, notes


def _optional(sec, key: str) -> float | None:
    """A positive number, or None where the key is absent (its default is derived)."""
    return sec.number(key, positive=True) if key in sec.data else None


def config_path(sec, origin_data, source: str, speed_default_m_s: float):
    """[path] type = "waypoints": build the path from ``file`` (relative to the config's
    directory). ``sec`` is config._Section; returns (path, speed, notes)."""
    sec.string("type")
    rel = sec.string("file")
    file = FsPath(rel)
    if not file.is_absolute():
        file = FsPath(source).resolve().parent / file
    limits = PathLimits(
        min_spacing_m=sec.number("min_spacing_m", PathLimits.min_spacing_m, positive=True),
        min_turn_radius_m=sec.number("min_turn_radius_m", PathLimits.min_turn_radius_m,
                                     positive=True),
        max_range_m=sec.number("max_range_m", PathLimits.max_range_m, positive=True),
        close_tol_m=sec.number("close_tol_m", PathLimits.close_tol_m, positive=True))
    opts = MissionPathOptions(
        default_speed_m_s=sec.number("speed_m_s", speed_default_m_s, positive=True),
        limits=limits, blend_m=sec.number("blend_m", 5.0, positive=True),
        resample_m=sec.number("resample_m", 1.0, positive=True),
        shape=sec.string("shape", "legs", choices=SHAPES),
        turn_radius_m=_optional(sec, "turn_radius_m"),
        turn_transition_m=_optional(sec, "turn_transition_m"))
    sec.finish()
    if not isinstance(origin_data, dict) or "lat_deg" not in origin_data \
            or "lon_deg" not in origin_data:
        raise sec.fail("file", "a mission file needs [origin] lat_deg, lon_deg to convert "
                               "its waypoints")
    origin = (float(origin_data["lat_deg"]), float(origin_data["lon_deg"]))
    try:
        mission = read_mission_file(file)
        path, speed, notes = mission_path(mission, origin, opts)
    except MissionError as exc:
        raise sec.fail("file", str(exc)) from None
    path.mission_file = str(file)  # the plant holds it as its mission (sim/mission_server.py)
    path.mission_opts = opts       # a mission downloaded later is built the same way
    return path, speed, notes


def items_summary(items: Sequence[MissionItem]) -> str:
    wp = sum(1 for it in items if it.command == CMD_NAV_WAYPOINT)
    return f"{len(items)} items, {wp} waypoints"


# ---- the mission protocol, client side ---------------------------------------------------

MISSION_TYPE_MISSION = 0
RESULT_ACCEPTED = 0
RESULT_CANCELLED = 15  # MAV_MISSION_OPERATION_CANCELLED


def item_from_msg(msg) -> MissionItem:
    """MISSION_ITEM_INT (x, y in 1e-7 deg for global frames) or MISSION_ITEM (floats)."""
    x, y = float(msg.x), float(msg.y)
    if msg.get_type() == "MISSION_ITEM_INT" and msg.frame in GLOBAL_FRAMES:
        x, y = x * 1e-7, y * 1e-7
    return MissionItem(int(msg.seq), int(msg.command), int(msg.frame),
                       (float(msg.param1), float(msg.param2), float(msg.param3),
                        float(msg.param4)), x, y, float(msg.z), int(msg.autocontinue))


def item_to_msg(it: MissionItem, target_system: int, target_component: int,
                current: int = 0, as_int: bool = True):
    from .mav import mavlink

    if as_int:
        x, y = it.x, it.y
        if it.frame in GLOBAL_FRAMES:
            x, y = round(x * 1e7), round(y * 1e7)
        else:
            x, y = round(x * 1e4), round(y * 1e4)  # MISSION_ITEM_INT local frames: m × 1e4
        return mavlink.MAVLink_mission_item_int_message(
            target_system, target_component, it.seq, it.frame, it.command, current,
            it.autocontinue, *it.params, x, y, it.z, MISSION_TYPE_MISSION)
    return mavlink.MAVLink_mission_item_message(
        target_system, target_component, it.seq, it.frame, it.command, current,
        it.autocontinue, *it.params, it.x, it.y, it.z, MISSION_TYPE_MISSION)


class MissionDownload:
    """Download the vehicle's mission: MISSION_REQUEST_LIST → MISSION_COUNT, then for each
    item MISSION_REQUEST_INT → MISSION_ITEM_INT, then MISSION_ACK (accepted).

    Driven like the core: :meth:`start`, :meth:`handle` (each message from the vehicle)
    and :meth:`tick` return the messages to send. A request unanswered for ``timeout_s``
    (wall clock) is sent again, up to ``retries`` times (QGroundControl's defaults are of
    this order: 1.5 s, 5 retries); then the transfer fails and is cancelled with
    MISSION_ACK(MAV_MISSION_OPERATION_CANCELLED), as a GCS does. An item with another
    sequence number than the one requested is ignored (a late duplicate) and the wanted
    one requested again. ``state``: "idle", "count", "items", "done", "failed";
    ``mission`` holds the result once "done", ``error`` the reason once "failed".
    MISSION_ITEM (float) answers are accepted too (older autopilots).
    """

    def __init__(self, target_system: int, target_component: int, timeout_s: float = 1.5,
                 retries: int = 5, home_item: bool = False):
        self.ts, self.tc = target_system, target_component
        self.timeout_s, self.retries = timeout_s, retries
        self.home_item = home_item
        self.state = "idle"
        self.items: list[MissionItem] = []
        self.count = 0
        self.mission: Mission | None = None
        self.error = ""
        self.requests_sent = 0
        self.retries_used = 0
        self._deadline = math.inf
        self._tries = 0
        self._last = None

    @property
    def active(self) -> bool:
        return self.state in ("count", "items")

    def _send(self, msg, now: float, retry: bool = False) -> list:
        self._last = msg
        self._deadline = now + self.timeout_s
        self.requests_sent += 1
        if not retry:
            self._tries = 0
        return [msg]

    def start(self, now: float) -> list:
        from .mav import mavlink

        self.state, self.items, self.count = "count", [], 0
        self.mission, self.error = None, ""
        return self._send(mavlink.MAVLink_mission_request_list_message(
            self.ts, self.tc, MISSION_TYPE_MISSION), now)

    def _request(self, seq: int, now: float) -> list:
        from .mav import mavlink

        return self._send(mavlink.MAVLink_mission_request_int_message(
            self.ts, self.tc, seq, MISSION_TYPE_MISSION), now)

    def _ack(self, result: int):
        from .mav import mavlink

        return mavlink.MAVLink_mission_ack_message(self.ts, self.tc, result,
                                                   MISSION_TYPE_MISSION)

    def handle(self, msg, now: float) -> list:
        typ = msg.get_type()
        if not self.active or getattr(msg, "mission_type", 0) != MISSION_TYPE_MISSION:
            return []
        if typ == "MISSION_COUNT" and self.state == "count":
            self.count = int(msg.count)
            if self.count == 0:
                self.state, self.error = "failed", "the vehicle holds no mission"
                return [self._ack(RESULT_ACCEPTED)]
            self.state = "items"
            return self._request(0, now)
        if typ in ("MISSION_ITEM_INT", "MISSION_ITEM") and self.state == "items":
            want = len(self.items)
            if msg.seq != want:
                return self._request(want, now) if msg.seq > want else []
            self.items.append(item_from_msg(msg))
            if len(self.items) < self.count:
                return self._request(len(self.items), now)
            self.state = "done"
            self._deadline = math.inf
            self.mission = Mission(self.items, home_item=self.home_item, source="mission")
            return [self._ack(RESULT_ACCEPTED)]
        if typ == "MISSION_ACK" and msg.type != RESULT_ACCEPTED:
            self.state, self.error = "failed", f"the vehicle refused (MISSION_ACK {msg.type})"
            self._deadline = math.inf
        return []

    def tick(self, now: float) -> list:
        if not self.active or now < self._deadline:
            return []
        if self._tries >= self.retries:
            self.state = "failed"
            what = "MISSION_COUNT" if self.count == 0 else f"item {len(self.items)}"
            self.error = (f"no {what} after {self.retries + 1} requests "
                          f"{self.timeout_s:g} s apart")
            self._deadline = math.inf
            return [self._ack(RESULT_CANCELLED)]
        self._tries += 1
        self.retries_used += 1
        msg = self._last
        out = self._send(msg, now, retry=True)
        return out


# ---- the mission protocol, uploading (a GCS giving the vehicle its mission) ---------------

CMD_NAV_LOITER_UNLIM = 17
RESULT_NO_SPACE = 4  # MAV_MISSION_NO_SPACE: ArduPilot's answer while it is starting up


class MissionUpload:
    """Upload a mission: MISSION_COUNT → the vehicle's MISSION_REQUEST_INT (or MISSION_REQUEST)
    for each item → MISSION_ITEM_INT (always: ArduPilot asks with MISSION_REQUEST but
    refuses MISSION_ITEM answers) → its MISSION_ACK.

    Driven as :class:`MissionDownload`: :meth:`start`, :meth:`handle`, :meth:`tick`
    return the messages to send. The vehicle drives the transfer; an unanswered
    MISSION_COUNT is sent again after ``timeout_s`` up to ``retries`` times. ``state``:
    "idle", "sending", "done", "failed" (``error`` says why; ``result`` holds the ACK's
    MAV_MISSION_RESULT, e.g. :data:`RESULT_NO_SPACE` while ArduPilot is starting up, which
    the caller may retry later). ``mission.items`` are sent as they are numbered (with
    ArduPilot, item 0 is home).
    """

    def __init__(self, mission: Mission, target_system: int, target_component: int,
                 timeout_s: float = 1.5, retries: int = 5):
        self.mission = mission
        self.ts, self.tc = target_system, target_component
        self.timeout_s, self.retries = timeout_s, retries
        self.state = "idle"
        self.error = ""
        self.result: int | None = None
        self.sent: set[int] = set()
        self._deadline = math.inf
        self._tries = 0

    @property
    def active(self) -> bool:
        return self.state == "sending"

    def _count(self):
        from .mav import mavlink

        return mavlink.MAVLink_mission_count_message(self.ts, self.tc,
                                                     len(self.mission.items),
                                                     MISSION_TYPE_MISSION)

    def start(self, now: float) -> list:
        self.state, self.error, self.result, self.sent = "sending", "", None, set()
        self._deadline, self._tries = now + self.timeout_s, 0
        return [self._count()]

    def handle(self, msg, now: float) -> list:
        typ = msg.get_type()
        if not self.active or getattr(msg, "mission_type", 0) != MISSION_TYPE_MISSION:
            return []
        if typ in ("MISSION_REQUEST_INT", "MISSION_REQUEST"):
            seq = int(msg.seq)
            if not 0 <= seq < len(self.mission.items):
                return []
            self.sent.add(seq)
            self._deadline = now + 8.0 * self.timeout_s  # the vehicle asks again itself
            # ArduPilot asks with MISSION_REQUEST and wants MISSION_ITEM_INT answers
            # ("got MISSION_ITEM; GCS should send MISSION_ITEM_INT", and it refuses them)
            return [item_to_msg(self.mission.items[seq], self.ts, self.tc)]
        if typ == "MISSION_ACK":
            self.result = int(msg.type)
            self._deadline = math.inf
            if self.result == RESULT_ACCEPTED and len(self.sent) == len(self.mission.items):
                self.state = "done"
            else:
                self.state = "failed"
                self.error = f"the vehicle refused the mission (MISSION_ACK {msg.type})"
        return []

    def tick(self, now: float) -> list:
        if not self.active or now < self._deadline:
            return []
        if self._tries >= self.retries:
            self.state = "failed"
            self.error = f"no answer to the upload after {self.retries + 1} tries"
            self._deadline = math.inf
            return []
        self._tries += 1
        self._deadline = now + self.timeout_s
        return [self._count()] if not self.sent else []


def waypoint_mission(points_ne: Sequence[tuple[float, float]], origin: tuple[float, float],
                     *, speeds: Sequence[float | None] | None = None,
                     home: tuple[float, float] | None = None) -> Mission:
    """An ArduPilot mission (item 0 home) of NAV_WAYPOINTs at local NED points about
    ``origin``, with a DO_CHANGE_SPEED before a waypoint wherever ``speeds`` gives one
    (the speed from that waypoint on)."""
    items = [MissionItem(0, CMD_NAV_WAYPOINT, 0, x=(home or origin)[0], y=(home or origin)[1])]
    for k, (n, e) in enumerate(points_ne):
        v = speeds[k] if speeds else None
        if v is not None:
            items.append(MissionItem(len(items), CMD_DO_CHANGE_SPEED, 2, (1.0, v, -1.0, 0.0)))
        lat, lon = geodesy.geodetic_from_ned(n, e, *origin)
        items.append(MissionItem(len(items), CMD_NAV_WAYPOINT, FRAME_GLOBAL_RELATIVE_ALT,
                                 (0.0, 0.0, 0.0, 0.0), lat, lon, 0.0))
    return Mission(items, home_item=True, source="waypoints")


def loiter_mission(point_ne: tuple[float, float], origin: tuple[float, float]) -> Mission:
    """Station keeping as a mission: home, then NAV_LOITER_UNLIM at ``point_ne``."""
    lat, lon = geodesy.geodetic_from_ned(*point_ne, *origin)
    return Mission([MissionItem(0, CMD_NAV_WAYPOINT, 0, x=origin[0], y=origin[1]),
                    MissionItem(1, CMD_NAV_LOITER_UNLIM, FRAME_GLOBAL_RELATIVE_ALT,
                                (0.0, 0.0, 0.0, 0.0), lat, lon, 0.0)],
                   home_item=True, source="loiter")
