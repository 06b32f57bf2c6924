"""Stream rates as received: re-assert a rate another ground station lowered.

SET_MESSAGE_INTERVAL is the vehicle's global setting, not a per-GCS one: another ground
station may lower a stream the bridge asked for (the bridge then ran at 20 Hz on 10 Hz
attitude). :class:`StreamWatch` counts the vehicle's messages of each wanted stream over
a window of wall-clock time and names the streams received at less than ``fraction`` of
the requested rate, so the bridge can ask again.
"""

from __future__ import annotations


class StreamWatch:
    def __init__(self, rate_hz: float, window_s: float = 3.0, fraction: float = 0.8):
        self.rate_hz = rate_hz
        self.window_s = window_s
        self.fraction = fraction
        self._counts: dict[int, int] = {}
        self._t0: float | None = None
        self.reasserted = 0

    def seen(self, msgid: int) -> None:
        if msgid in self._counts:
            self._counts[msgid] += 1

    def slow(self, wanted: list[int], now: float) -> list[int]:
        """At the end of each window: the wanted streams received below the rate."""
        if self._t0 is None:
            self._t0 = now
            self._counts = dict.fromkeys(wanted, 0)
            return []
        span = now - self._t0
        if span < self.window_s:
            return []
        low = [mid for mid in wanted
               if self._counts.get(mid, 0) < self.fraction * self.rate_hz * span]
        self._t0 = now
        self._counts = dict.fromkeys(wanted, 0)
        self.reasserted += len(low)
        return low
