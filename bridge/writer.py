"""The daemon's files written off the control path: one thread behind a bounded queue.

The control step only enqueues (a tlog packet with its wall-clock stamp, a step
record for the state CSV, a controller state for the checkpoint); the thread does the
writing, the tlog's once-a-second flush and fsync, and the checkpoint's atomic
replace. A full queue drops the item and counts it (``dropped``), it never blocks the
loop. :meth:`close` drains the queue, then flushes and closes the files: on SIGTERM or
SIGINT nothing enqueued is lost.
"""

from __future__ import annotations

import queue
import threading
import time
from collections.abc import Callable

_STOP = object()


class BackgroundWriter:
    def __init__(self, *, tlog=None, states=None, row: Callable | None = None,
                 save_checkpoint: Callable | None = None, maxsize: int = 20000,
                 log: Callable[[str], None] = lambda line: None):
        self.tlog = tlog
        self.states = states
        self._row = row
        self._save = save_checkpoint
        self._log = log
        self._q: queue.Queue = queue.Queue(maxsize)
        self.dropped = 0
        self.written = 0
        self.errors = 0
        self._thread = threading.Thread(target=self._run, name="vesselguide-writer",
                                        daemon=True)
        self._thread.start()

    # ---- the control thread's side: never blocks ---------------------------------------
    def _put(self, item) -> None:
        try:
            self._q.put_nowait(item)
        except queue.Full:
            self.dropped += 1

    def packet(self, buf) -> None:
        if self.tlog is not None:
            self._put((0, bytes(buf), time.time()))

    def step(self, rec) -> None:
        if self.states is not None:
            self._put((1, rec, None))

    def checkpoint(self, rec) -> None:
        if self._save is not None and rec is not None:
            self._put((2, rec, None))

    @property
    def pending(self) -> int:
        return self._q.qsize()

    # ---- the writer thread ----------------------------------------------------------------
    def _run(self) -> None:
        q = self._q
        while True:
            try:
                item = q.get(timeout=0.2)
            except queue.Empty:
                item = None
            if item is _STOP:
                return
            if item is not None:
                kind, payload, wall = item
                try:
                    if kind == 0:
                        self.tlog.write(payload, wall)
                    elif kind == 1:
                        self.states.write(self._row(payload))
                    else:
                        self._save(payload)
                    self.written += 1
                except OSError as exc:
                    self.errors += 1
                    if self.errors <= 3:
                        self._log(f"write error: {exc}")
            if self.tlog is not None:
                try:
                    self.tlog.maybe_flush()
                except OSError:
                    self.errors += 1

    def close(self) -> None:
        """Write everything queued, then flush and close the files."""
        if self._thread.is_alive():
            self._q.put(_STOP)  # blocks only until there is room: after the drain
            self._thread.join()
        for f in (self.tlog, self.states):
            if f is not None:
                f.close()
