"""The bundled plant's mission store: the vehicle side of the MAVLink mission protocol.

It holds one mission (mission_type 0) as an autopilot does, for a ground station
(MAVProxy ``wp load``/``wp list``, QGroundControl) and for the bridge:

* upload: MISSION_COUNT from a GCS → MISSION_REQUEST_INT for each item in turn (sent again
  after ``retry_s`` without an answer; the upload is abandoned after ``timeout_s``) →
  MISSION_ITEM_INT or MISSION_ITEM → MISSION_ACK(ACCEPTED) after the last one, and the
  new mission replaces the old;
* download: MISSION_REQUEST_LIST → MISSION_COUNT; MISSION_REQUEST_INT → MISSION_ITEM_INT,
  MISSION_REQUEST → MISSION_ITEM; the client's MISSION_ACK ends it;
* MISSION_CLEAR_ALL → empty mission, MISSION_ACK; MISSION_SET_CURRENT → MISSION_CURRENT;
* MISSION_CURRENT (seq, total: the items after home) once per ``current_period_s`` from
  :meth:`tick`, while it holds a mission.

Item 0 is stored like any other (ArduPilot keeps home there and MAVProxy's QGC WPL files
start with it; the bridge's ``[gcs] home_item`` says how to read it). Fence and rally
transfers are answered MAV_MISSION_UNSUPPORTED. No I/O here: ``handle``/``tick`` return
the messages to send; the plant sends them.
"""

from __future__ import annotations

import math
from collections.abc import Callable

from sim.wire.mav import mavlink
from sim.wire.mission import Mission, MissionItem, item_from_msg, item_to_msg

MISSION = 0


class MissionServer:
    def __init__(self, system_id: int, component_id: int,
                 log: Callable[[str], None] = lambda line: None, retry_s: float = 0.5,
                 timeout_s: float = 8.0, current_period_s: float = 1.0):
        self.sysid, self.compid = system_id, component_id
        self.log = log
        self.retry_s, self.timeout_s, self.current_period_s = retry_s, timeout_s, \
            current_period_s
        self.items: list[MissionItem] = []
        self.current = 0
        self.version = 0          # bumped on every accepted upload or clear
        self._up: dict | None = None   # upload in progress
        self._next_current = -math.inf

    def preload(self, mission: Mission, home: tuple[float, float]) -> None:
        """Hold a mission as if uploaded (``sitl --path-from mission``); a home item is put
        first if the mission has none (a .plan or CSV), as ArduPilot stores it."""
        items = list(mission.items)
        if not mission.home_item:
            items.insert(0, MissionItem(0, 16, 0, (0.0, 0.0, 0.0, 0.0), home[0], home[1]))
        self.items = [MissionItem(k, it.command, it.frame, it.params, it.x, it.y, it.z,
                                  it.autocontinue) for k, it in enumerate(items)]
        self.current = 1 if len(self.items) > 1 else 0
        self.version += 1

    def _for_me(self, msg) -> bool:
        return (msg.target_system in (self.sysid, 0)
                and msg.target_component in (self.compid, 0))

    def _ack(self, msg, result: int):
        return mavlink.MAVLink_mission_ack_message(msg.get_srcSystem(), msg.get_srcComponent(),
                                                   result, MISSION)

    def handle(self, msg, now: float) -> list:
        typ = msg.get_type()
        if not typ.startswith("MISSION_") or not hasattr(msg, "target_system"):
            return []
        if not self._for_me(msg):
            return []
        if getattr(msg, "mission_type", MISSION) != MISSION:
            if typ in ("MISSION_COUNT", "MISSION_REQUEST_LIST", "MISSION_CLEAR_ALL"):
                return [self._ack(msg, mavlink.MAV_MISSION_UNSUPPORTED)]
            return []
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        if typ == "MISSION_REQUEST_LIST":
            return [mavlink.MAVLink_mission_count_message(*src, len(self.items), MISSION)]
        if typ in ("MISSION_REQUEST_INT", "MISSION_REQUEST"):
            if self._up is not None and self._up["src"] == src:
                return []
            if not 0 <= msg.seq < len(self.items):
                return [self._ack(msg, mavlink.MAV_MISSION_INVALID_SEQUENCE)]
            return [item_to_msg(self.items[msg.seq], *src, int(msg.seq == self.current),
                                as_int=typ == "MISSION_REQUEST_INT")]
        if typ == "MISSION_COUNT":
            n = int(msg.count)
            if n == 0:
                self._replace([], src)
                return [self._ack(msg, mavlink.MAV_MISSION_ACCEPTED)]
            self._up = {"src": src, "count": n, "items": [], "last": now, "started": now}
            return [self._request(0)]
        if typ in ("MISSION_ITEM_INT", "MISSION_ITEM"):
            up = self._up
            if up is None or up["src"] != src:
                return []
            want = len(up["items"])
            if msg.seq != want:
                return [self._request(want)] if msg.seq > want else []
            up["items"].append(item_from_msg(msg))
            up["last"] = now
            if len(up["items"]) < up["count"]:
                return [self._request(len(up["items"]))]
            self._replace(up["items"], src)
            return [self._ack(msg, mavlink.MAV_MISSION_ACCEPTED), self._current_msg()]
        if typ == "MISSION_CLEAR_ALL":
            self._replace([], src)
            return [self._ack(msg, mavlink.MAV_MISSION_ACCEPTED)]
        if typ == "MISSION_SET_CURRENT":
            if 0 <= msg.seq < len(self.items):
                self.current = int(msg.seq)
            return [self._current_msg()]
        return []

    def _replace(self, items: list[MissionItem], src) -> None:
        self.items = items
        self.current = 1 if len(items) > 1 else 0
        self.version += 1
        self._up = None
        self.log(f"plant: mission of {len(items)} items received from {src[0]}/{src[1]}")

    def _request(self, seq: int):
        up = self._up
        return mavlink.MAVLink_mission_request_int_message(*up["src"], seq, MISSION)

    def _current_msg(self):
        # total excludes a home stored as item 0 (common.xml), as ArduPilot reports it
        return mavlink.MAVLink_mission_current_message(self.current,
                                                       max(len(self.items) - 1, 0), 0, 0)

    def tick(self, now: float) -> list:
        """MISSION_CURRENT once per period; re-requests and timeouts of an upload."""
        out = []
        up = self._up
        if up is not None:
            if now - up["last"] > self.timeout_s:
                self.log(f"plant: mission upload from {up['src'][0]}/{up['src'][1]} timed out "
                         f"at item {len(up['items'])} of {up['count']}")
                self._up = None
            elif now - max(up["last"], up.get("sent", -math.inf)) > self.retry_s:
                up["sent"] = now
                out.append(self._request(len(up["items"])))
        if self.items and now >= self._next_current:  # silent while empty
            self._next_current = now + self.current_period_s
            out.append(self._current_msg())
        return out
