"""The daemon's files written off the control path: one thread behind a bounded queue.

The control step only appends to a queue (a tlog packet with its wall-clock stamp, a
step record for the state CSV, a step record for the checkpoint); the thread does the
writing, the tlog's once-a-second flush and fsync, and the checkpoint's atomic replace.
A full queue drops the item and counts it (``dropped``), it never blocks the loop. The
thread is not woken per item: it drains the queue every ``period_s`` (0.1 s), so that
on a loaded machine the control thread does not wait for the interpreter lock held by a
writer that the OS has just descheduled. :meth:`close` drains the queue, then flushes
and closes the files: on SIGTERM or SIGINT nothing enqueued is lost.
"""

from __future__ import annotations

import threading
import time
from collections import deque
from collections.abc import Callable


class BackgroundWriter:
    def __init__(self, *, tlog=None, states=None, row: Callable | None = None,
                 save_checkpoint: Callable | None = None, maxsize: int = 20000,
                 period_s: float = 0.1, log: Callable[[str], None] = lambda line: None):
        self.tlog = tlog
        self.states = states
        self._row = row
        self._save = save_checkpoint
        self._log = log
        self._q: deque = deque()  # append and popleft are atomic: no lock needed
        self.maxsize = maxsize
        self.period_s = period_s
        self._closing = threading.Event()
        self.dropped = 0
        self.written = 0
        self.errors = 0
        self._thread = threading.Thread(target=self._run, name="vesselguide-writer",
                                        daemon=True)
        self._thread.start()

    # ---- the control thread's side: never blocks ---------------------------------------
    def _put(self, item) -> None:
        if len(self._q) >= self.maxsize:
            self.dropped += 1
        else:
            self._q.append(item)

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
        return len(self._q)

    # ---- the writer thread ----------------------------------------------------------------
    def _run(self) -> None:
        while True:
            closing = self._closing.wait(self.period_s)
            self._drain()
            if self.tlog is not None:
                try:
                    self.tlog.maybe_flush()
                except OSError:
                    self.errors += 1
            if closing:
                return

    def _drain(self) -> None:
        q = self._q
        while q:
            kind, payload, wall = q.popleft()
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

    def close(self) -> None:
        """Write everything queued, then flush and close the files."""
        if self._thread.is_alive():
            self._closing.set()
            self._thread.join()
        self._drain()  # anything appended after the thread's last pass
        for f in (self.tlog, self.states):
            if f is not None:
                f.close()
