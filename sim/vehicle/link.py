"""The link model between the plant and its peer: loss, latency and jitter in sim time.

:class:`LinkModel` is one direction's settings (``[plant]`` ``*_loss``, ``*_latency_s``,
``latency_jitter_s``); :class:`DelayLine` the packets in flight on it, seeded so a run
is reproducible.
"""

from __future__ import annotations

import heapq
import itertools
from dataclasses import dataclass
from typing import Generic, TypeVar

import numpy as np

from .clock import TIME_EPS_S

T = TypeVar("T")


@dataclass(frozen=True)
class LinkModel:
    """One direction of the simulated link: each packet is lost with probability ``loss``,
    else delivered ``latency_s + U(0, jitter_s)`` of simulated time after it was sent."""

    loss: float = 0.0
    latency_s: float = 0.0
    jitter_s: float = 0.0

    def __post_init__(self) -> None:
        if not 0.0 <= self.loss <= 1.0:
            raise ValueError("loss must be a probability within 0..1")
        if not (self.latency_s >= 0.0 and self.jitter_s >= 0.0):
            raise ValueError("latency and jitter must not be negative")


class DelayLine(Generic[T]):
    """Packets in flight on one simulated link direction, ordered by arrival time.

    Loss and jitter draw from ``rng`` only when configured, so a link without them
    consumes no random numbers. Packets sent at the same instant keep their order.
    """

    def __init__(self, model: LinkModel, rng: np.random.Generator):
        self._model = model
        self._rng = rng
        self._heap: list[tuple[float, int, T]] = []
        self._seq = itertools.count()

    def send(self, item: T, t_s: float) -> bool:
        """Put ``item`` on the link at sim time ``t_s``; False if the link lost it."""
        m = self._model
        if m.loss > 0.0 and self._rng.random() < m.loss:
            return False
        jitter = float(self._rng.uniform(0.0, m.jitter_s)) if m.jitter_s > 0.0 else 0.0
        delay = m.latency_s + jitter
        heapq.heappush(self._heap, (t_s + delay, next(self._seq), item))
        return True

    def arrived(self, t_s: float) -> list[tuple[float, int, T]]:
        """Remove and return (arrival time, send order, item) of what has arrived by t_s."""
        out = []
        while self._heap and self._heap[0][0] <= t_s + TIME_EPS_S:
            out.append(heapq.heappop(self._heap))
        return out
