"""The plant's telemetry streams: their message ids, order and schedule in sim time."""

from __future__ import annotations

import math

from sim.wire.mav import mavlink

from .clock import TIME_EPS_S

HEARTBEAT = mavlink.MAVLINK_MSG_ID_HEARTBEAT                      # 0
ATTITUDE = mavlink.MAVLINK_MSG_ID_ATTITUDE                        # 30
LOCAL_POSITION_NED = mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED    # 32
GLOBAL_POSITION_INT = mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT  # 33
DEBUG_VECT = mavlink.MAVLINK_MSG_ID_DEBUG_VECT                    # 250
#: Publication order within one step (the bridge may rely on VEL_WATER closing a step).
STREAM_ORDER = (HEARTBEAT, ATTITUDE, LOCAL_POSITION_NED, GLOBAL_POSITION_INT, DEBUG_VECT)
#: Streams that carry the vessel's state (a HEARTBEAT alone is not answered).
STATE_STREAMS = frozenset(STREAM_ORDER[1:])
#: the parts of one state the bridge needs (default sources): lockstep waits for an
#: answer only when all of them, sent at one instant, have been delivered
ANSWERED_STREAMS = frozenset({ATTITUDE, LOCAL_POSITION_NED, DEBUG_VECT})


def first_multiple_after(t_s: float, interval_s: float) -> float:
    """The first multiple of ``interval_s`` strictly after ``t_s`` (within TIME_EPS_S)."""
    return (math.floor(t_s / interval_s + TIME_EPS_S) + 1) * interval_s


class StreamSchedule:
    """When each telemetry stream is next due: at multiples of its interval, sim time.

    A stream is published at the first step whose time is ≥ its due time; after that
    (or after its interval changes) it is due at the first multiple of the interval
    strictly after the last publication instant.
    """

    def __init__(self, intervals_s: dict[int, float | None]):
        self._default = dict(intervals_s)
        self._interval = dict(intervals_s)
        self._next_due = dict.fromkeys(intervals_s, 0.0)
        self._last_t: float | None = None

    _first_multiple_after = staticmethod(first_multiple_after)

    def due(self, t_s: float) -> list[int]:
        """The streams to publish at t_s, in :data:`STREAM_ORDER`; advances their schedule."""
        out = []
        for m in STREAM_ORDER:
            interval = self._interval[m]
            if interval is not None and t_s >= self._next_due[m] - TIME_EPS_S:
                out.append(m)
                self._next_due[m] = self._first_multiple_after(t_s, interval)
        self._last_t = t_s
        return out

    def interval_s(self, msg_id: int) -> float | None:
        return self._interval[msg_id]

    def set_interval(self, msg_id: int, interval_s: float | None) -> None:
        """Publish ``msg_id`` every ``interval_s`` from now on (None: stop publishing it)."""
        self._interval[msg_id] = interval_s
        if interval_s is not None:
            self._next_due[msg_id] = (0.0 if self._last_t is None
                                      else self._first_multiple_after(self._last_t, interval_s))

    def reset(self, msg_id: int) -> None:
        self.set_interval(msg_id, self._default[msg_id])
