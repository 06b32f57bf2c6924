"""The daemon's files written off the control path: one thread behind a bounded queue.

The control step only appends to a queue (a tlog packet with its wall-clock stamp, a
step record for the state CSV, a step record for the checkpoint); the thread does the
writing, the tlog's once-a-second flush and fsync, and the checkpoint's atomic replace.
A full queue drops the item and counts it (``dropped``), it never blocks the loop. The
thread is not woken per item: it drains the queue every ``period_s`` (0.1 s), so that
on a loaded machine the control thread does not wait for the interpreter lock held by a
writer that the OS has just descheduled. :meth:`close` drains the queue, then flushes
and closes the files: on SIGTERM or SIGINT nothing enqueued is lost. After each pass the
files' buffers go to the OS (fsync once a second): a SIGKILL loses at most what was
enqueued since the last pass (0.1 s), not a second of buffered rows.

The writer also yields to the control thread between items: the loop calls :meth:`busy`
when its ``select`` returns and :meth:`idle` before it waits again, and the writer waits
(the lock released) while the control thread is busy, at most ``yield_s`` per item. Without
this, every socket call of the control step (each releases the interpreter lock) handed
the lock to the writer, and the control thread waited a switch interval to get it back:
with the checkpoint's encoding and the tlog's writes under way, a step took up to 10 ms
instead of 1 (docs/robustness.md, "Realtime latency with the files on"). Its thread runs
at a lower OS priority (nice + ``WRITER_NICE``) than the control thread.
"""

from __future__ import annotations

import contextlib
import os
import threading
import time
from collections import deque
from collections.abc import Callable

#: the writer thread's nice value (added to the process's): the scheduler runs the control
#: thread first when both are runnable on a busy machine
WRITER_NICE = 10


class BackgroundWriter:
    def __init__(self, *, tlog=None, states=None, row: Callable | None = None,
                 save_checkpoint: Callable | None = None, maxsize: int = 20000,
                 period_s: float = 0.1, log: Callable[[str], None] = lambda line: None,
                 yield_s: float = 0.05):
        self.tlog = tlog
        self.states = states
        self._row = row
        self._save = save_checkpoint
        self._log = log
        self._q: deque = deque()  # append and popleft are atomic: no lock needed
        self.maxsize = maxsize
        self.period_s = period_s
        self._closing = threading.Event()
        self._idle = threading.Event()  # set: the control thread waits in select
        self._passed = threading.Event()  # set after each pass of the writer thread
        self._idle.set()
        self.yield_s = yield_s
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

    def busy(self) -> None:
        """The control thread has input to handle: the writer waits between items."""
        self._idle.clear()

    def idle(self) -> None:
        """The control thread waits for input again: the writer may go on."""
        self._idle.set()

    def wait_passes(self, n: int = 2, timeout: float = 5.0) -> bool:
        """Wait until the writer thread has made ``n`` more passes (two: everything enqueued
        before the call has been written and handed to the OS); False on timeout."""
        for _ in range(n):
            self._passed.clear()
            if not self._passed.wait(timeout):
                return False
        return True

    @property
    def pending(self) -> int:
        return len(self._q)

    # ---- the writer thread ----------------------------------------------------------------
    def _run(self) -> None:
        # below the control thread for the OS scheduler too (best effort, Linux: a thread
        # is a task with its own nice value; raising it needs no privilege)
        with contextlib.suppress(AttributeError, OSError):
            os.setpriority(os.PRIO_PROCESS, threading.get_native_id(), WRITER_NICE)
        while True:
            closing = self._closing.wait(self.period_s)
            wrote = self.written
            self._drain()
            # each pass's writes go to the OS at once (a SIGKILL loses at most the queue, one
            # period), and to the disk (fsync) once a flush period
            for f in (self.tlog, self.states):
                if f is None or self.written == wrote:
                    continue
                try:
                    getattr(f, "push", lambda: None)()
                except OSError:
                    self.errors += 1
            if self.tlog is not None:
                try:
                    self.tlog.maybe_flush()
                except OSError:
                    self.errors += 1
            self._passed.set()
            if closing:
                return

    def _drain(self, yielding: bool = True) -> None:
        q = self._q
        idle = self._idle
        while q:
            if yielding and not idle.is_set():
                idle.wait(self.yield_s)  # the control step first (bounded: never starved)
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
        """Write everything queued, then flush and close the files. The control thread
        has stopped: nothing to yield to (its last mark may have been :meth:`busy`, and
        the last pass would then wait ``yield_s`` before each item left in the queue)."""
        self._idle.set()
        if self._thread.is_alive():
            self._closing.set()
            self._thread.join()
        self._drain(yielding=False)  # anything appended after the thread's last pass
        for f in (self.tlog, self.states):
            if f is not None:
                f.close()
