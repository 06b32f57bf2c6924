"""The bridge with a trace of where its time goes, for ``python -m benchmarks.latency --trace``.

    python -m benchmarks.latency_trace OUT.json bridge CONFIG ...   (the ``vesselguide`` arguments)

runs ``vesselguide`` unchanged except that, on the monotonic clock the latency benchmark
stamps its sends with (``time.perf_counter``, CLOCK_MONOTONIC on Linux: one clock for all
processes), it records

* every busy period of the control thread, from its ``select`` returning to its next
  ``select`` call, with the thread's own CPU time over it and its voluntary and
  involuntary context switches (``getrusage(RUSAGE_THREAD)``: an involuntary one is the
  kernel preempting the thread for another task; a voluntary one inside a busy period is
  a wait, here for the interpreter lock);
* every garbage collection (``gc.callbacks``): start, end, generation;
* every pass of the writer thread over its queue (start, end, items).

and writes them to ``OUT.json`` when the bridge exits. A latency sample's interval (its
send to its answer) is then matched against these (:func:`benchmarks.latency.explain`).
"""

from __future__ import annotations

import atexit
import gc
import json
import resource
import select as _select
import sys
import threading
import time

clock = time.perf_counter


def _ru():
    r = resource.getrusage(resource.RUSAGE_THREAD)
    return r.ru_nvcsw, r.ru_nivcsw


def install(out: str) -> None:
    from bridge.daemon import loop, writer

    busy: list[list] = []  # [t_start, t_end, cpu_s, voluntary, involuntary]
    gcs: list[list] = []  # [t_start, t_end, generation]
    drains: list[list] = []  # [t_start, t_end, items]
    state = {"t": None, "cpu": 0.0, "ru": (0, 0), "gc": None}

    class Select:
        @staticmethod
        def select(r, w, x, timeout=None):
            if state["t"] is not None:
                v, i = _ru()
                busy.append([state["t"], clock(), time.thread_time() - state["cpu"],
                             v - state["ru"][0], i - state["ru"][1]])
            try:
                return _select.select(r, w, x, timeout)
            finally:
                state["t"], state["cpu"], state["ru"] = clock(), time.thread_time(), _ru()

    loop.select = Select

    def on_gc(phase, info):
        if phase == "start":
            state["gc"] = clock()
        elif state["gc"] is not None:
            gcs.append([state["gc"], clock(), info.get("generation")])

    gc.callbacks.append(on_gc)
    drain = writer.BackgroundWriter._drain

    def traced_drain(self, *a, **k):
        n, t = len(self._q), clock()
        try:
            return drain(self, *a, **k)
        finally:
            if n:
                drains.append([t, clock(), n])

    writer.BackgroundWriter._drain = traced_drain

    def dump():
        with open(out, "w", encoding="utf-8") as fh:
            json.dump({"busy": busy, "gc": gcs, "drains": drains,
                       "threads": threading.active_count()}, fh)

    atexit.register(dump)


def main() -> None:
    out, args = sys.argv[1], sys.argv[2:]
    install(out)
    from bridge.cli.main import main as cli
    code = cli(args)
    sys.exit(code)


if __name__ == "__main__":
    main()
