"""The vehicle's mission as the bridge follows it: downloads, mission → path, re-plans.

:class:`Missions` runs the mission protocol's downloads (:class:`sim.wire.mission.MissionDownload`)
and decides when one is due: after the vehicle's first heartbeat, when its MISSION_CURRENT
reports another item count, after a MISSION_ACK(accepted) from the vehicle to someone
else (an upload finished), and, passive (replay), where the log shows the recorded bridge
start one. :func:`mission_plan` turns a downloaded mission into the path to follow. The
front end (:mod:`bridge.gcs.frontend`) applies a plan between two control steps.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

from sim.wire.mav import mavlink
from sim.wire.mission import (
    Mission,
    MissionDownload,
    MissionPathOptions,
    mission_path,
    mission_waypoints,
)


class MissionPlan(NamedTuple):
    path: object                    # controller.paths: the waypoints' path
    speed: object                   # its speed assignment v_d(γ)
    notes: list[str]                # what was skipped
    total: int                      # items as MISSION_CURRENT.total counts them (no home)
    waypoint_seq: dict[int, float]  # mission seq → γ of that waypoint


def mission_plan(mission: Mission, origin: tuple[float, float],
                 opts: MissionPathOptions) -> MissionPlan:
    """The path of ``mission`` about ``origin`` (lat, lon [deg]).

    Parameters
    ----------
    mission : a downloaded mission
    origin : the local NED origin
    opts : path options (default speed, limits, resampling)

    Returns
    -------
    A :class:`MissionPlan`; raises :class:`sim.wire.mission.MissionError` (one line)
    for an unusable mission.
    """
    path, speed, notes = mission_path(mission, origin, opts)
    total = len(mission.items) - (1 if mission.home_item else 0)
    wps, _ = mission_waypoints(mission, origin)
    seq = {int(w.label.split()[-1]): g
           for w, g in zip(wps, path.waypoint_gamma, strict=False)}
    return MissionPlan(path, speed, notes, total, seq)


class MissionEvent(NamedTuple):
    out: list                           # messages to send
    finished: bool = False              # the download ended (done or failed): take it
    waypoint: tuple[int, float] | None = None  # the vehicle's current item changed: (seq, γ)


class Missions:
    """Mission downloads for the front end.

    ``settings`` is the front end's :class:`bridge.gcs.frontend.GcsSettings`;
    ``vehicle`` and ``own`` the (system, component) ids of the vehicle and the bridge;
    ``timeout_s`` gives the download timeout in force (VG_MIS_TMO); ``passive``: replay
    (downloads read as the log recorded them)."""

    def __init__(self, settings, *, vehicle: tuple[int, int], own: tuple[int, int],
                 timeout_s: Callable[[], float], log: Callable[[str], None],
                 passive: bool = False):
        self.gs = settings
        self.vehicle, self.own = vehicle, own
        self.timeout_s = timeout_s
        self.log = log
        self.passive = passive
        self.download: MissionDownload | None = None
        self.total: int | None = None        # item count of the mission followed
        self.current: int | None = None      # the vehicle's current item
        self.waypoint_seq: dict[int, float] = {}
        self.autopilot: int | None = None    # the vehicle's (from its HEARTBEAT)
        self.next_download = -1.0            # wall time of the next download attempt

    @property
    def from_vehicle(self) -> bool:
        """Whether the path comes from the vehicle's mission (``[gcs] path_from``)."""
        return self.gs.path_from == "mission"

    def home_item(self) -> bool:
        """Whether mission item 0 is the home position (``[gcs] home_item``)."""
        if self.gs.home_item != "auto":
            return self.gs.home_item == "yes"
        return self.autopilot != mavlink.MAV_AUTOPILOT_PX4

    def start(self, now: float, why: str) -> list:
        """Start a download (replacing one under way); the messages to send."""
        self.download = MissionDownload(*self.vehicle, self.timeout_s(),
                                        self.gs.mission_retries, self.home_item())
        self.log(f"downloading the vehicle's mission ({why})")
        return self.download.start(now)

    def finish(self) -> MissionDownload:
        """The ended download, taken (the next one starts afresh)."""
        dl, self.download = self.download, None
        return dl

    def set_timeout(self, timeout_s: float) -> None:
        """VG_MIS_TMO changed: the download under way uses it from now on."""
        if self.download is not None:
            self.download.timeout_s = timeout_s

    def _to_me(self, msg) -> bool:
        return (getattr(msg, "target_system", None),
                getattr(msg, "target_component", None)) == self.own

    def handle(self, msg, now: float, following: bool) -> MissionEvent:
        """A MISSION_* message from the vehicle; ``following``: running or holding."""
        typ = msg.get_type()
        if (self.passive and self.download is None and typ == "MISSION_COUNT"
                and self.from_vehicle and self._to_me(msg)):
            self.start(now, "as the log recorded it")
        if self.download is not None:
            out = self.download.handle(msg, now)
            return MissionEvent(out, self.download.state in ("done", "failed"))
        if not self.from_vehicle:
            return MissionEvent([])
        if typ == "MISSION_CURRENT":
            total = getattr(msg, "total", 0)
            if self.total is not None and total and total != self.total:
                return MissionEvent(self.start(now, f"MISSION_CURRENT: {total} items"))
            seq = int(msg.seq)
            wp = None
            if (self.current is not None and seq != self.current
                    and seq in self.waypoint_seq and following):
                wp = (seq, self.waypoint_seq[seq])
            self.current = seq
            return MissionEvent([], waypoint=wp)
        if typ == "MISSION_ACK" and msg.type == 0 and (
                msg.target_system, msg.target_component) != self.own:
            return MissionEvent(self.start(now, "an upload to the vehicle finished"))
        return MissionEvent([])

    def tick(self, now: float, vehicle_seen: bool) -> tuple[list, bool]:
        """The first download once the vehicle is seen, retries; (messages, failed)."""
        out: list = []
        if (self.from_vehicle and self.total is None and self.download is None
                and vehicle_seen and now >= self.next_download):
            out += self.start(now, "vehicle seen, no mission yet")
        if self.download is None:
            return out, False
        out += self.download.tick(now)
        if self.download.state == "failed":
            self.next_download = now + 5.0  # try again later
            return out, True
        return out, False

    def recorded(self, msg) -> bool:
        """Replay: the recorded bridge's MISSION_REQUEST_LIST or MISSION_ACK to the vehicle
        (see :meth:`bridge.gcs.frontend.GcsFrontEnd.recorded_output`). True if the
        download being read ended (failed)."""
        dl = self.download
        typ = msg.get_type()
        if (typ == "MISSION_REQUEST_LIST" and self.from_vehicle
                and (msg.target_system, msg.target_component) == self.vehicle
                and (dl is None or dl.state != "count")):
            self.start(0.0, "as the log recorded it")
            return False
        if (typ == "MISSION_ACK" and dl is not None and dl.active
                and msg.type != mavlink.MAV_MISSION_ACCEPTED):
            dl.state, dl.error = "failed", f"cancelled (MISSION_ACK {msg.type}), as recorded"
            return True
        return False
