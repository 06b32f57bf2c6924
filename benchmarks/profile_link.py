"""Where the MAVLink side's time goes: a CPU-time sampling profile of both children of a
lockstep SITL run, and cProfile of replay.

    python -m benchmarks.profile_link [--duration S] [--replay TLOG] [--top N]

``sitl``: ``bridge.sitl.bundled.run_sitl`` of ``configs/paper.toml`` with each child
(``vesselguide plant``, ``vesselguide bridge``) run under this module's sampler: every
millisecond of the process's CPU time (``ITIMER_PROF``) the main thread's Python stack is
recorded, so the shares are of CPU time, not of wall time (a lockstep child spends most
of its wall time waiting for the other). Printed per child: the share of samples in which
each function is on the stack (inclusive) and at the top (self); a C function's time
(``select``, ``sendto``, a ``struct`` unpack) counts to the Python function that called it.

``--replay TLOG``: ``bridge.replay.player.replay`` of that log under cProfile (sorted by
cumulative time). Without it the SITL run's own tlog is replayed.

``--cpu TLOG [--repeats N]``: CPU seconds (``time.process_time``, this process), N times
alternated: reading the log alone (``read_tlog`` with replay's message ids), pymavlink's
``recv_match`` scan of it (the anchor of ``benchmarks.perf_link``) and the whole
``replay``; the ratio scan / replay is the replay ratio in CPU time, which a loaded
machine disturbs less than the wall time.
"""

from __future__ import annotations

import argparse
import collections
import cProfile
import json
import os
import pstats
import runpy
import signal
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PAPER = ROOT / "configs" / "paper.toml"


def _where(frame) -> str:
    c = frame.f_code
    f = c.co_filename
    f = os.path.relpath(f, ROOT) if f.startswith(str(ROOT)) else os.path.basename(f)
    return f"{f}:{c.co_name}"


def sample_main(out: str, argv: list[str]) -> None:
    """Run ``python -m bridge.cli ARGV`` here, sampling; write the counts to ``out``."""
    own: collections.Counter = collections.Counter()
    incl: collections.Counter = collections.Counter()
    n = [0]

    def handler(signum, frame):
        n[0] += 1
        own[_where(frame)] += 1
        seen = set()
        while frame is not None:
            w = _where(frame)
            if w not in seen:
                seen.add(w)
                incl[w] += 1
            frame = frame.f_back

    sys.argv = ["bridge.cli", *argv]
    signal.signal(signal.SIGPROF, handler)
    signal.setitimer(signal.ITIMER_PROF, 0.001, 0.001)
    try:
        runpy.run_module("bridge.cli", run_name="__main__", alter_sys=True)
    except SystemExit:
        pass
    finally:
        signal.setitimer(signal.ITIMER_PROF, 0, 0)
        with open(out, "w", encoding="utf-8") as fh:
            json.dump({"samples": n[0], "self": own.most_common(200),
                       "inclusive": incl.most_common(200)}, fh)


def profile_sitl(duration_s: float, work: Path, top: int) -> Path:
    """Both children sampled; prints their tables; returns the run's tlog."""
    import bridge.sitl.bundled as bundled
    from sim.config import load

    def cli(command: str) -> list[str]:
        return [sys.executable, "-m", "benchmarks.profile_link", "--sample",
                str(work / f"{command}.json"), command]

    bundled.cli = cli  # the children's command line: this module's sampler around each
    tlog = work / "sitl.tlog"
    t0 = time.perf_counter()
    res = bundled.run_sitl(config=load(PAPER), config_path=str(PAPER), duration_s=duration_s,
                           tlog_path=str(tlog), work_dir=str(work / "run"), log=lambda s: None)
    print(f"sitl {duration_s:g} s: {res.steps} steps, {time.perf_counter() - t0:.2f} s wall "
          "(sampled)")
    for child in ("plant", "bridge"):
        d = json.loads((work / f"{child}.json").read_text())
        n = max(d["samples"], 1)
        print(f"\n== {child}: {d['samples']} samples (ms of CPU, main thread)")
        print("  inclusive:")
        wrappers = ("<frozen runpy>", "benchmarks/profile_link.py", "bridge/cli/__main__.py")
        for k, v in [kv for kv in d["inclusive"] if not kv[0].startswith(wrappers)][:top]:
            print(f"    {100 * v / n:5.1f} %  {k}")
        print("  self:")
        for k, v in d["self"][:top]:
            print(f"    {100 * v / n:5.1f} %  {k}")
    return tlog


def profile_replay(tlog: str, top: int) -> None:
    from bridge.core.settings import bridge_settings
    from bridge.replay.player import replay
    from sim.config import load

    cfg = load(PAPER)
    prof = cProfile.Profile()
    prof.enable()
    res = replay(config=cfg, path=tlog, settings=bridge_settings(cfg))
    prof.disable()
    print(f"\n== replay of {tlog}: {res.messages} messages (cProfile, cumulative)")
    pstats.Stats(prof).sort_stats("cumulative").print_stats(top)


def cpu_replay(tlog: str, repeats: int) -> None:
    from benchmarks.perf_link import pymavlink_scan
    from bridge.core.settings import bridge_settings
    from bridge.replay.player import WANTED_IDS, replay
    from sim.config import load
    from sim.wire.tlog import read_tlog

    cfg = load(PAPER)
    st = bridge_settings(cfg)
    clock = time.process_time
    for _ in range(repeats):
        c0 = clock()
        n = sum(1 for _ in read_tlog(tlog, wanted=WANTED_IDS))
        c1 = clock()
        pymavlink_scan(tlog)
        c2 = clock()
        replay(config=cfg, path=tlog, settings=st, keep_rows=False)
        c3 = clock()
        print(f"{n} messages: read {c1 - c0:.3f} s, pymavlink scan {c2 - c1:.3f} s, replay "
              f"{c3 - c2:.3f} s of CPU; scan / replay {(c2 - c1) / (c3 - c2):.2f}; load "
              f"{os.getloadavg()[0]:.1f}")


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv[:1] == ["--sample"]:  # a child: python -m benchmarks.profile_link --sample OUT …
        sample_main(argv[1], argv[2:])
        return 0
    ap = argparse.ArgumentParser(prog="python -m benchmarks.profile_link",
                                 description=__doc__.split("\n\n")[0])
    ap.add_argument("--duration", type=float, default=600.0, help="simulated seconds")
    ap.add_argument("--replay", metavar="TLOG", help="profile replay of this log instead")
    ap.add_argument("--top", type=int, default=30, help="rows per table")
    ap.add_argument("--cpu", metavar="TLOG", help="CPU of reading, pymavlink's scan and replay")
    ap.add_argument("--repeats", type=int, default=3, help="with --cpu: alternations")
    a = ap.parse_args(argv)
    if a.cpu:
        cpu_replay(a.cpu, a.repeats)
        return 0
    if a.replay:
        profile_replay(a.replay, a.top)
        return 0
    with tempfile.TemporaryDirectory(prefix="vesselguide-profile-") as tmp:
        tlog = profile_sitl(a.duration, Path(tmp), a.top)
        profile_replay(str(tlog), a.top)
    return 0


if __name__ == "__main__":
    sys.exit(main())
