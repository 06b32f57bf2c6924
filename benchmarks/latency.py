"""Realtime bridge latency: telemetry sent → setpoint received, against the real daemon.

A fake plant (like ``tests/peer.py``) listens on ``udpin:127.0.0.1:0``, starts the
bridge as a subprocess (``python -m bridge.cli bridge CONFIG --connect udpout:…
--encoder actuator_control_target``), answers its heartbeat and stream requests, then
sends one state every 1/rate seconds of wall clock: ATTITUDE, LOCAL_POSITION_NED and
DEBUG_VECT "VEL_WATER" with the same time stamp, a new one each time (the states of a
sampled run of the scenario, so the controller does its usual work). The latency of a
state is from the return of the ``sendto`` of its last message to the return of
``recv_msg`` with the SET_ACTUATOR_CONTROL_TARGET whose ``time_usec`` is that state's
time: it includes the bridge's decode, control step and encode, both kernels' loopback
path, and this peer's own parse of the setpoint (a few tens of µs). The bridge is
stopped with SIGTERM; its peak RSS comes from :mod:`benchmarks.rss_wrapper`.
"""

from __future__ import annotations

import gc
import math
import os
import select
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

from controller.paths import wrap_angle
from sim.mavlink_plant import (
    ATTITUDE,
    DEBUG_VECT,
    HEARTBEAT,
    LOCAL_POSITION_NED,
    telemetry_message,
)
from sim.sensors import SensorReading
from sim.wire.mav import mavlink, mavutil

from .rss_wrapper import read_rss_mb, wrapped

ROOT = Path(__file__).resolve().parent.parent


@dataclass
class LatencyResult:
    latencies_ms: list[float]
    sent: int
    missed: int                   # states whose setpoint never came (within the timeout)
    warmup: int
    bridge_returncode: int | None
    bridge_maxrss_mb: float | None
    bridge_stderr_tail: list[str] = field(default_factory=list)
    sent_at: list[float] = field(default_factory=list)  # perf_counter of each state's send
    peer_gc: list = field(default_factory=list)  # this process's collections: [start, end, gen]
    #: the bridge process's CPU [s] (user + system, every thread, start-up included), from
    #: its rusage (benchmarks/rss_wrapper.py); None if not recorded
    bridge_cpu_s: float | None = None


def telemetry(xp, t_us: int, current=(0.0, 0.0)) -> list:
    """ATTITUDE, LOCAL_POSITION_NED, DEBUG_VECT VEL_WATER of a true plant state at t_us,
    built by the bundled plant's own encoder (no sensor noise)."""
    x, y, psi, u, v, r = xp
    c, s = math.cos(psi), math.sin(psi)
    reading = SensorReading(north_m=x, east_m=y, heading_rad=wrap_angle(psi),
                            yaw_rate_rad_s=r, u_r_m_s=u, v_r_m_s=v,
                            v_north_m_s=c * u - s * v + current[0],
                            v_east_m_s=s * u + c * v + current[1])
    return [telemetry_message(m, t_us / 1e6, reading, (0.0, 0.0))
            for m in (ATTITUDE, LOCAL_POSITION_NED, DEBUG_VECT)]


def heartbeat():
    return telemetry_message(HEARTBEAT, 0.0, None, (0.0, 0.0))


class FakePlant:
    """The vehicle end of the link: ``udpin`` on a free loopback port."""

    def __init__(self):
        self.conn = mavutil.mavlink_connection("udpin:127.0.0.1:0", source_system=1,
                                               source_component=1)
        self.port = self.conn.port.getsockname()[1]
        self.fd = self.conn.fd

    def send(self, msg) -> None:
        self.conn.write(msg.pack(self.conn.mav))

    def recv_ready(self, timeout_s: float) -> list:
        """Messages that arrive within ``timeout_s`` (returns on the first batch), each
        with the perf_counter time at which ``recv_msg`` returned it."""
        r, _, _ = select.select([self.fd], [], [], max(0.0, timeout_s))
        out = []
        if r:
            while (m := self.conn.recv_msg()) is not None:
                out.append((time.perf_counter(), m))
        return out

    def close(self) -> None:
        self.conn.close()


def measure(*, config_path: str | os.PathLike, states: list, current=(0.0, 0.0),
            rate_hz: float = 20.0, warmup: int = 20, answer_timeout_s: float = 0.5,
            log=lambda line: None, with_files: bool = False,
            echo: bool = False, trace: str | os.PathLike | None = None) -> LatencyResult:
    """Drive a fresh bridge with ``states`` (plant states at consecutive control steps).
    ``with_files``: the bridge also writes a tlog, a state CSV and a checkpoint (the
    writes that the control step must not wait for). ``echo``: drive
    :mod:`benchmarks.echo_bridge` instead (the same path without the bridge's work).
    ``trace``: run the bridge under :mod:`benchmarks.latency_trace`, which writes its
    control thread's busy periods, collections and writer passes to this file."""
    peer = FakePlant()
    env = dict(os.environ)
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    err = tempfile.TemporaryFile(mode="w+")
    work = tempfile.TemporaryDirectory(prefix="vesselguide-latency-")
    rss_json = Path(work.name) / "rss.json"
    cmd = [sys.executable, "-m", "bridge.cli", "bridge", str(config_path), "--connect",
           f"udpout:127.0.0.1:{peer.port}", "--encoder", "actuator_control_target"]
    if echo:
        cmd = [sys.executable, "-m", "benchmarks.echo_bridge", f"udpout:127.0.0.1:{peer.port}"]
    elif trace is not None:
        cmd[1:3] = ["-m", "benchmarks.latency_trace", str(trace)]
    if with_files and not echo:
        cmd += ["--log", str(Path(work.name) / "b.tlog"), "--out",
                str(Path(work.name) / "b.csv"), "--checkpoint", str(Path(work.name) / "b.json")]
    proc = subprocess.Popen(wrapped(cmd, rss_json), stdin=subprocess.DEVNULL,
                            stdout=subprocess.DEVNULL, stderr=err, env=env,
                            start_new_session=True)  # a group of our own, to clean up
    latencies: list[float] = []
    sent_at: list[float] = []
    pending: dict[int, float] = {}
    missed = 0
    rss_mb = cpu_s = None
    period = 1.0 / rate_hz
    period_us = round(1e6 * period)
    want = "SET_ACTUATOR_CONTROL_TARGET"

    def handle(batch):
        for t_rx, m in batch:
            typ = m.get_type()
            if typ == want:
                t_send = pending.pop(m.time_usec, None)
                if t_send is not None and m.time_usec > warm_until_us:
                    latencies.append(1e3 * (t_rx - t_send))
                    sent_at.append(t_send)
            elif typ == "COMMAND_LONG":
                peer.send(mavlink.MAVLink_command_ack_message(
                    m.command, mavlink.MAV_RESULT_ACCEPTED, 0, 0, m.get_srcSystem(),
                    m.get_srcComponent()))

    warm_until_us = warmup * period_us
    peer_gc: list = []  # the measuring side's own collections (its delays are not the bridge's)
    gc_start = []

    def on_gc(phase, info):
        if phase == "start":
            gc_start[:] = [time.perf_counter()]
        elif gc_start:
            peer_gc.append([gc_start[0], time.perf_counter(), info.get("generation")])

    gc.callbacks.append(on_gc)
    try:
        # The bridge speaks first (udpout): its heartbeat tells the peer where it is.
        deadline = time.monotonic() + 30.0
        seen = False
        while not seen and time.monotonic() < deadline:
            if proc.poll() is not None:
                break
            for _, m in peer.recv_ready(0.1):
                seen = seen or m.get_type() == "HEARTBEAT"
        if not seen:
            raise RuntimeError("the bridge sent no heartbeat within 30 s")
        peer.send(heartbeat())
        t_hb = time.monotonic()
        end = time.perf_counter() + 0.3  # let it request its streams
        while time.perf_counter() < end:
            handle(peer.recv_ready(end - time.perf_counter()))
        t0 = time.perf_counter()
        for k, xp in enumerate(states):
            t_due = t0 + k * period
            while (left := t_due - time.perf_counter()) > 0:
                handle(peer.recv_ready(left))
            t_us = (k + 1) * period_us
            bufs = [m.pack(peer.conn.mav) for m in telemetry(xp, t_us, current)]
            for b in bufs:
                peer.conn.write(b)
            pending[t_us] = time.perf_counter()
            # Wait for this state's answer (or the next state's time, whichever is first).
            stop_at = t0 + (k + 1) * period
            while t_us in pending and (left := stop_at - time.perf_counter()) > 0:
                handle(peer.recv_ready(left))
            for old in [t for t, ts in pending.items()
                        if time.perf_counter() - ts > answer_timeout_s]:
                del pending[old]
                missed += old > warm_until_us
            if time.monotonic() - t_hb >= 1.0:  # in the idle time, not before a state
                peer.send(heartbeat())
                t_hb = time.monotonic()
        end = time.perf_counter() + answer_timeout_s
        while pending and time.perf_counter() < end:
            handle(peer.recv_ready(end - time.perf_counter()))
        missed += sum(1 for t in pending if t > warm_until_us)
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(timeout=15.0)
        except subprocess.TimeoutExpired:
            pass
        rss_mb = read_rss_mb(rss_json)
        cpu_s = _cpu_s(rss_json)
    finally:
        if proc.poll() is None:  # SIGKILL is not forwarded: end the wrapper's group
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
        peer.close()
        gc.callbacks.remove(on_gc)
        err.seek(0)
        tail = err.read().strip().splitlines()[-5:]
        err.close()
        work.cleanup()
    log(f"latency: {len(latencies)} samples, {missed} missed; bridge exit {proc.returncode}")
    return LatencyResult(latencies, len(states), missed, warmup, proc.returncode, rss_mb, tail,
                         sent_at, peer_gc, cpu_s)


def _cpu_s(rss_json) -> float | None:
    import json

    try:
        with open(rss_json, encoding="utf-8") as fh:
            d = json.load(fh)
        return d["user_s"] + d["sys_s"]
    except (OSError, ValueError, KeyError):
        return None


def _overlap(x, a: float, b: float) -> float:
    """The length of [x[0], x[1]] within [a, b]."""
    return max(0.0, min(x[1], b) - max(x[0], a))


def explain(latencies_ms: list[float], sent_at: list[float], trace: dict,
            peer_gc: list | None = None) -> list[dict]:
    """For each latency sample, what the bridge did over its interval (the send of the
    state to the answer's receipt), from :mod:`benchmarks.latency_trace`'s record: the
    wait before its control thread woke (``wake_ms``: the kernel not running it, or the
    thread busy with something else), that thread's wall and CPU time busy in the interval
    and its context switches there (involuntary: preempted by the kernel; voluntary: a
    wait, for the interpreter lock), the collections (ms, generation) and the writer's
    passes overlapping it."""
    busy, gcs, drains = trace["busy"], trace["gc"], trace["drains"]
    out = []
    for lat, a in zip(latencies_ms, sent_at, strict=True):
        b = a + lat / 1e3
        mine = [x for x in busy if x[1] > a and x[0] < b]
        woke = [x[0] for x in mine if x[0] >= a]
        out.append(dict(
            latency_ms=lat, sent_at=a,
            wake_ms=1e3 * (min(woke) - a) if woke else None,
            busy_ms=1e3 * sum(_overlap(x, a, b) for x in mine),
            busy_cpu_ms=1e3 * sum(x[2] for x in mine),
            involuntary=sum(x[4] for x in mine), voluntary=sum(x[3] for x in mine),
            gc=[(round(1e3 * (x[1] - x[0]), 3), x[2]) for x in gcs if x[1] > a and x[0] < b],
            writer_ms=1e3 * sum(_overlap(x, a, b) for x in drains),
            writer_items=sum(x[2] for x in drains if x[1] > a and x[0] < b),
            peer_gc_ms=1e3 * sum(_overlap(x, a, b) for x in peer_gc or ())))
        out[-1]["causes"] = causes(out[-1])
    return out


def causes(w: dict, over_ms: float = 1.0) -> list[str]:
    """What took more than ``over_ms`` of a sample (:func:`explain`'s record): "woken late"
    (the send to the control thread's wake-up: it was runnable but not run, or not woken),
    "preempted" (busy wall time beyond its CPU time, with an involuntary switch), "gc",
    "writer" (the writer thread ran in the interval), "peer gc" (a collection in the
    measuring process), "after the answer" (the answer's
    send to its receipt: the peer not run, or loopback), "bridge cpu"."""
    out = []
    if (w["wake_ms"] or 0.0) > over_ms:
        out.append("woken late")
    if w["involuntary"] > 0 and w["busy_ms"] - w["busy_cpu_ms"] > over_ms:
        out.append("preempted")
    if sum(ms for ms, _ in w["gc"]) > over_ms:
        out.append("gc")
    if w["writer_ms"] > over_ms:
        out.append("writer")
    if w.get("peer_gc_ms", 0.0) > over_ms:
        out.append("peer gc")
    if w["latency_ms"] - (w["wake_ms"] or 0.0) - w["busy_ms"] > over_ms:
        out.append("after the answer")
    if w["busy_cpu_ms"] > over_ms:
        out.append("bridge cpu")
    return out


def main(argv=None) -> int:
    """``python -m benchmarks.latency [--samples N] [--with-files]``: p50/p99/max."""
    import argparse

    from sim.config import load

    from .inprocess import trajectory_pairs
    from .stats import percentile

    ap = argparse.ArgumentParser(prog="python -m benchmarks.latency", description=main.__doc__)
    ap.add_argument("--samples", type=int, default=2000)
    ap.add_argument("--with-files", action="store_true",
                    help="the bridge writes --log, --state-csv and --checkpoint too")
    ap.add_argument("--echo", action="store_true",
                    help="a trivial echo process instead of the bridge (the machine's share)")
    ap.add_argument("--json", default=None, help="write every latency [ms] with its time")
    ap.add_argument("--trace", action="store_true",
                    help="trace the bridge (benchmarks/latency_trace.py) and explain the "
                         "slowest samples: wake-up, CPU, context switches, GC, writer")
    a = ap.parse_args(argv)
    if a.trace and a.echo:
        ap.error("--trace traces the bridge, not the echo process")
    with open("/proc/loadavg", encoding="ascii") as fh:
        load_before = fh.read().split()[0]
    paper = ROOT / "configs" / "paper.toml"
    sc = load(paper).scenario
    warm = 20
    n = warm + a.samples
    _, _, traj = trajectory_pairs(sc, duration_s=n / sc.control_rate_hz + 1, n_pairs=10)
    states = traj.plant_states[:n]
    tmp = tempfile.TemporaryDirectory(prefix="vesselguide-latency-trace-")
    trace_json = Path(tmp.name) / "trace.json" if a.trace else None
    res = measure(config_path=paper, states=states, current=sc.current_ned,
                  rate_hz=sc.control_rate_hz, warmup=warm, with_files=a.with_files,
                  echo=a.echo, trace=trace_json)
    lat = res.latencies_ms
    if not lat:
        print(f"no latency samples ({res.missed} missed); bridge exit {res.bridge_returncode}:"
              f" {' | '.join(res.bridge_stderr_tail)}", file=sys.stderr)
        return 1
    why = None
    if trace_json is not None:
        import json
        try:
            why = explain(lat, res.sent_at, json.loads(trace_json.read_text()), res.peer_gc)
        except (OSError, ValueError) as exc:
            print(f"no trace from the bridge ({exc})", file=sys.stderr)
    tmp.cleanup()
    if a.json:
        import json
        Path(a.json).write_text(json.dumps({"latencies_ms": lat, "sent_at": res.sent_at,
                                            "explained": why, "load_before": load_before}))
    what = "echo" if a.echo else f"files {'on' if a.with_files else 'off'}"
    print(f"latency over {len(lat)} states ({res.missed} missed, {what}): "
          f"p50 {percentile(lat, 50):.3f} ms, "
          f"p99 {percentile(lat, 99):.3f} ms, max {max(lat):.3f} ms; bridge exit "
          f"{res.bridge_returncode}, peak RSS {res.bridge_maxrss_mb} MB, CPU "
          f"{'?' if res.bridge_cpu_s is None else f'{res.bridge_cpu_s:.2f}'} s; load average "
          f"{load_before} before")
    if why:
        p99 = percentile(lat, 99)
        tail = [w for w in why if w["latency_ms"] > p99]
        print(f"above p99 ({len(tail)}): with a collection {sum(bool(w['gc']) for w in tail)},"
              f" preempted (involuntary switch) {sum(w['involuntary'] > 0 for w in tail)}, "
              f"writer running {sum(w['writer_ms'] > 0 for w in tail)}, woken > 1 ms late "
              f"{sum((w['wake_ms'] or 0) > 1 for w in tail)}")
        in_gc = [w for w in why if w["gc"]]
        print(f"every sample: {len(in_gc)} of {len(why)} with a collection of the bridge in "
              f"its interval ({sum(ms for w in in_gc for ms, _ in w['gc']):.2f} ms in all), "
              f"{sum(w['writer_ms'] > 0 for w in why)} with the writer running, median "
              f"control-thread CPU {percentile([w['busy_cpu_ms'] for w in why], 50):.3f} ms")
        from collections import Counter
        slow = [w for w in why if w["latency_ms"] > 5.0]
        told = Counter(c for w in slow for c in w["causes"])
        print(f"above 5 ms ({len(slow)}): " + (", ".join(f"{c} {n}" for c, n in
                                                        told.most_common()) or "none")
              + f"; none of these {sum(not w['causes'] for w in slow)}")
        for w in sorted(why, key=lambda w: -w["latency_ms"])[:5]:
            wake = "-" if w["wake_ms"] is None else f"{w['wake_ms']:.2f}"
            print(f"  {w['latency_ms']:.3f} ms: woke after {wake} ms, control thread busy "
                  f"{w['busy_ms']:.2f} ms (CPU {w['busy_cpu_ms']:.2f} ms, "
                  f"{w['involuntary']} involuntary / {w['voluntary']} voluntary switches), "
                  f"GC {w['gc'] or 'none'}, writer {w['writer_ms']:.2f} ms "
                  f"({w['writer_items']} items), peer GC {w['peer_gc_ms']:.2f} ms: "
                  f"{', '.join(w['causes']) or '-'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
