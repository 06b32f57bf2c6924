"""Stream rates as received: how many of each stream arrived over a window of a clock.

:class:`RateWindow` is the one stream-rate watcher of the bridge. It reads the core's
running count of the vehicle's messages by type (``Counters.received``) at the ends of a
window of any clock the caller gives, so it costs nothing per message. Two watchers use
it, on different clocks for different jobs:

* :class:`StreamWatch` (the core's link supervision, wall clock): SET_MESSAGE_INTERVAL
  is the vehicle's global setting, not a per-GCS one, so another ground station may
  lower a stream the bridge asked for (the bridge then ran at 20 Hz on 10 Hz attitude);
  it names the streams received at less than ``fraction`` of the requested rate in each
  window, so the bridge can ask again;
* :class:`bridge.core.autopilot.VehicleSupervisor` (vehicle heartbeats as the clock, so
  the check holds at any SITL speedup): a stream below half its rate once is asked for
  the old way (REQUEST_DATA_STREAM).

The plant's side, :mod:`sim.vehicle.streams`, schedules what a vehicle sends; it
measures nothing.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Iterable


class RateWindow:
    """Messages of each named stream over windows of ``window`` units of a clock.

    ``received`` is a running Counter by message type (the core's ``Counters.received``)."""

    def __init__(self, received: Counter, window: float):
        self.received = received
        self.window = window
        self._base: dict[str, int] = {}
        self._t0: float | None = None

    def counts(self, names: Iterable[str], now: float) -> tuple[dict[str, int], float] | None:
        """At the end of each window (``now`` at least ``window`` after its start): the
        messages of each of ``names`` received in it, and its span; None before. The
        first call starts the first window."""
        if self._t0 is None:
            self._restart(names, now)
            return None
        span = now - self._t0
        if span < self.window:
            return None
        base, received = self._base, self.received
        got = {n: received[n] - base[n] if n in base else 0 for n in names}
        self._restart(names, now)
        return got, span

    def _restart(self, names: Iterable[str], now: float) -> None:
        self._t0 = now
        self._base = {n: self.received[n] for n in names}


class StreamWatch:
    """The wanted streams received below ``fraction`` of ``rate_hz``, per wall-clock
    window of ``window_s``; ``names`` maps message ids to types (supervision.STREAMS)."""

    def __init__(self, received: Counter, names: dict[int, str], rate_hz: float,
                 window_s: float = 3.0, fraction: float = 0.8):
        self.rate_hz = rate_hz
        self.fraction = fraction
        self.names = names
        self._window = RateWindow(received, window_s)
        self.reasserted = 0

    def slow(self, wanted: list[int], now: float) -> list[int]:
        """At the end of each window: the wanted streams received below the rate."""
        got = self._window.counts([self.names[mid] for mid in wanted], now)
        if got is None:
            return []
        counts, span = got
        low = [mid for mid in wanted
               if counts[self.names[mid]] < self.fraction * self.rate_hz * span]
        self.reasserted += len(low)
        return low
