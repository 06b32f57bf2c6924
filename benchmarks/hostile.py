"""The bridge daemon under hostile traffic: the reliability targets of issue 9, measured.

``python -m benchmarks.hostile [--rate 30000] [--seconds 30] [--quick]`` starts the
real daemon (``python -m bridge.cli bridge configs/paper.toml --log …``) against the
hostile vehicle of ``tests/hostile_peer.py`` (pymavlink and sockets only, no project
code) and prints:

1. a flood of ``--rate`` junk packets/s (random DEBUG_VECT / NAMED_VALUE_FLOAT /
   PARAM_VALUE names, unknown ids, foreign senders) from a second address for
   ``--seconds`` with the genuine stream alive: RSS growth (target ≤ 20 MB), control
   steps as a share of the genuine states sent (≥ 90 %), largest gap between the bridge's
   heartbeats (≤ 1.5 s), and the flood rate achieved;
2. the same flood with the genuine stream stopped inside it: time from the last
   genuine state to the first zero setpoint (≤ telemetry_timeout_s + 0.2 s = 1.2 s);
3. after each hostile phase (junk, unknown ids, one ``FD FF`` per cycle from the
   vehicle's own address, 64 KB ``00 FE`` datagrams at 2.6 MB/s, random garbage)
   ends: time until a clean state is controlled (≤ 1 s).

Figures, not assertions: the tests (tests/test_hostile.py) assert the behaviours.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "tests"))

from hostile_peer import HostilePeer, is_setpoint, is_zero_setpoint, tau_reports  # noqa: E402
from hostile_run import Flooder, rss_mb  # noqa: E402
from procs import PAPER, Proc  # noqa: E402


def _first_fresh_step(peer, t, timeout=10.0):
    """Seconds from ``t`` until the first step on a state sent after ``t``."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        first = next((ms for ts, ms in list(peer.sent_states) if ts >= t), None)
        if first is not None:
            hit = peer.wait_for(lambda m, us=first * 1000: m.get_type() == "DEBUG_VECT"
                                and m.name == "VG_TAU" and m.time_usec >= us,
                                max(0.0, end - time.monotonic()), since=t)
            return None if hit is None else hit[0] - t
        peer.wait_for(lambda m: False, 0.02)
    return None


def _max_gap(times, t0, t1):
    ts = [t0] + sorted(t for t in times if t0 <= t <= t1) + [t1]
    return max(b - a for a, b in zip(ts, ts[1:], strict=False))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks.hostile",
                                 description=__doc__.splitlines()[0])
    ap.add_argument("--rate", type=float, default=30_000, help="flood packets/s")
    ap.add_argument("--seconds", type=float, default=30.0, help="flood duration")
    ap.add_argument("--quick", action="store_true", help="5 s phases")
    a = ap.parse_args(argv)
    seconds = 5.0 if a.quick else a.seconds
    work = tempfile.TemporaryDirectory(prefix="vesselguide-hostile-")
    peer = HostilePeer().start()
    proc = Proc(["bridge", PAPER, "--connect", peer.url, "--log", Path(work.name) / "b.tlog"],
                Path(work.name) / "b.stderr")
    rows = []
    try:
        if peer.wait_for(is_setpoint, 60.0, since=0.0) is None:
            raise RuntimeError("no control: " + proc.stderr)
        port = peer.bridge_addr[1]
        peer.wait_for(lambda m: False, 3.0)  # settle
        pid = proc.p.pid
        rss0 = rss_mb(pid)

        # 1: flood with the genuine stream alive
        f = Flooder(port, "junk", a.rate, seconds, 200_000)
        t0, c0 = f.started, peer.cycles
        rss_max = rss0
        while f.p.poll() is None:
            rss_max = max(rss_max, rss_mb(pid))
            peer.wait_for(lambda m: False, 0.5)
        sent = f.wait()
        t1 = time.monotonic()
        cycles = peer.cycles - c0
        steps = len(tau_reports(peer, t0, t1))
        hb_gap = _max_gap([t for t, _ in peer.messages("HEARTBEAT", t0, t1)], t0, t1)
        rows += [("flood rate achieved", f"{sent / (t1 - t0):,.0f}", "packets/s", ""),
                 ("RSS growth in the flood", f"{rss_max - rss0:.1f}", "MB", "≤ 20 MB"),
                 ("control steps / genuine states in the flood", f"{100 * steps / cycles:.1f}",
                  "%", "≥ 90 %"),
                 ("largest heartbeat gap in the flood", f"{hb_gap:.2f}", "s", "≤ 1.5 s")]
        back = _first_fresh_step(peer, time.monotonic())
        rows.append(("control of a clean stream after the flood", _fmt(back), "s", "≤ 1 s"))

        # 2: the genuine stream stops inside the flood
        f = Flooder(port, "junk", a.rate, max(6.0, seconds / 3), 200_000)
        peer.wait_for(lambda m: False, 2.0)
        last = peer.sent_states[-1][0]
        peer.genuine.clear()
        z = peer.wait_for(is_zero_setpoint, 10.0, since=last)
        rows.append(("first zero setpoint after the stream stopped (in the flood)",
                     _fmt(None if z is None else z[0] - last), "s", "≤ 1.2 s"))
        peer.genuine.set()
        f.wait()
        _first_fresh_step(peer, time.monotonic())

        # 3: each hostile phase, then a clean stream
        phases = [("junk", a.rate, None), ("unknown", a.rate, None),
                  ("fdff", None, None), ("zerofe", 40, None), ("garbage", a.rate, None)]
        for kind, rate, _ in phases:
            if kind == "fdff":  # from the vehicle's own address, before each cycle
                peer.before_cycle.append(lambda p: [b"\xfd\xff"])
                peer.wait_for(lambda m: False, min(seconds, 5.0))
                peer.before_cycle.clear()
            else:
                Flooder(port, kind, rate, min(seconds, 5.0), 50_000).wait()
            back = _first_fresh_step(peer, time.monotonic())
            rows.append((f"control of a clean stream after {kind}", _fmt(back), "s", "≤ 1 s"))
        rows.append(("RSS growth over the whole run", f"{rss_mb(pid) - rss0:.1f}", "MB", ""))
    finally:
        proc.signal()
        code = proc.wait(30)
        peer.close()
    stopped = [line for line in proc.stderr.splitlines() if "stopped:" in line]
    print(f"bridge under hostile traffic ({seconds:g} s phases, flood {a.rate:,.0f}/s):")
    for name, value, unit, target in rows:
        print(f"  {name:<62} {value:>10} {unit:<10} {target}")
    print(f"  bridge exit {code}; {stopped[-1] if stopped else 'no stop line'}")
    work.cleanup()
    return 0


def _fmt(v):
    return "never" if v is None else f"{v:.3f}"


if __name__ == "__main__":
    sys.exit(main())
