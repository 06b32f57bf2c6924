"""The real daemon (``python -m bridge.cli bridge``) against :mod:`hostile_peer`, for the
daemon-level tests of issue 9 (tests/test_hostile.py, tests/test_hostile_core.py)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from contextlib import contextmanager

from cli_helpers import ROOT
from hostile_peer import HostilePeer, is_setpoint, tau_reports
from procs import PAPER, Proc


def rss_mb(pid: int) -> float:
    with open(f"/proc/{pid}/status") as fh:
        for line in fh:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    raise RuntimeError("no VmRSS")


@contextmanager
def bridge_against(tmp_path, *args, peer: HostilePeer | None = None, name="hostile"):
    """A started HostilePeer and a bridge process pointed at it, controlling (one
    control step seen). Yields (peer, proc); on exit SIGTERM, and the bridge must exit 0
    without a traceback."""
    peer = peer or HostilePeer()
    peer.start()
    proc = Proc(["bridge", PAPER, "--connect", peer.url, "--log", tmp_path / f"{name}.tlog",
                 *args], tmp_path / f"{name}.stderr")
    ok = False
    try:
        assert peer.wait_for(is_setpoint, 60.0, since=0.0) is not None, proc.stderr
        yield peer, proc
        ok = True
    finally:
        proc.signal(signal.SIGTERM)
        code = proc.wait(30)
        peer.close()
        if ok:
            assert code == 0, proc.stderr
            assert "Traceback" not in proc.stderr, proc.stderr


class Flooder:
    """``hostile_peer.py flood`` as a process of its own (an interpreter of its own)."""

    def __init__(self, port: int, kind: str, rate: float, seconds: float, n: int = 200_000):
        env = dict(os.environ, PYTHONPATH=str(ROOT / "tests"))
        self.p = subprocess.Popen([sys.executable, str(ROOT / "tests" / "hostile_peer.py"),
                                   "flood", str(port), kind, str(rate), str(seconds), str(n)],
                                  stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                  env=env, stdin=subprocess.DEVNULL)
        line = self.p.stdout.readline()
        assert line.strip() == "READY", self.p.stderr.read()
        self.started = time.monotonic()

    def wait(self, timeout=120.0) -> int:
        out, _ = self.p.communicate(timeout=timeout)
        return int(out.split("SENT")[-1])

    def kill(self):
        if self.p.poll() is None:
            self.p.kill()
        self.p.communicate()


def bridge_port(peer: HostilePeer) -> int:
    assert peer.bridge_addr is not None
    return peer.bridge_addr[1]


def wait_steps(peer: HostilePeer, n: int, since: float, timeout: float) -> list:
    """Wait (on the peer's arrivals) until ``n`` control steps (VG_TAU reports) have come
    after ``since``, or ``timeout``; returns those seen."""
    end = time.monotonic() + timeout
    while True:
        got = tau_reports(peer, since)
        left = end - time.monotonic()
        if len(got) >= n or left <= 0:
            return got
        peer.wait_for(lambda m: m.get_type() == "DEBUG_VECT", min(left, 1.0))


def fresh_step_after(peer: HostilePeer, t: float, timeout: float):
    """The first control step computed on a state the peer sent after ``t`` (monotonic)."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        first_ms = next((ms for ts, ms in list(peer.sent_states) if ts >= t), None)
        if first_ms is not None:
            t_us = first_ms * 1000
            hit = peer.wait_for(lambda m, t_us=t_us: m.get_type() == "DEBUG_VECT"
                                and m.name == "VG_TAU" and m.time_usec >= t_us,
                                max(0.0, end - time.monotonic()), since=t)
            return hit
        time.sleep(0.02)
    return None
