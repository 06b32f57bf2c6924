"""Peak memory of ``vesselguide replay`` against the log's length, on synthetic logs.

``python -m benchmarks.replay_memory [--hours 1 24]`` writes, for each length, a tlog as
a live bridge would have recorded it (the vehicle's ATTITUDE, LOCAL_POSITION_NED and
DEBUG_VECT VEL_WATER at 20 Hz and a 1 Hz heartbeat, the bridge's MANUAL_CONTROL and
VG_TAU per step), replays it with ``vesselguide replay --check`` in a child process
under ``benchmarks/rss_wrapper.py`` and prints the peak RSS and the wall time.
:func:`write_synthetic_log` is also used by tests/test_replay.py.
"""

from __future__ import annotations

import argparse
import math
import os
import struct
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from bridge.core.bridge import BridgeSettings
from controller.paths import LemniscateBernoulli
from sim.wire.codecs import TAU_REPORT_NAME, WATER_VELOCITY_NAME
from sim.wire.mav import mavlink

from .rss_wrapper import read_rss_mb, wrapped

ROOT = Path(__file__).resolve().parent.parent


def write_synthetic_log(path, duration_s: float, *, rate_hz: float = 20.0,
                        with_bridge: bool = True, start_wall_s: float = 1.7e9) -> int:
    """A vessel going round the paper's lemniscate (a = 40 m) at about 0.5 m/s; returns
    the number of packets written. Fast: one pack per message, written in blocks."""
    veh = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    ids = BridgeSettings()  # the bridge's default ids, which replay looks for
    br = mavlink.MAVLink(None, srcSystem=ids.system_id, srcComponent=ids.component_id)
    stamp = struct.Struct(">Q").pack
    n = 0
    dt = 1.0 / rate_hz
    lemniscate = LemniscateBernoulli(40.0)
    with open(path, "wb") as fh:
        buf = bytearray()
        for k in range(round(duration_s * rate_hz)):
            t = k * dt
            pt = lemniscate.evaluate(0.5 * t)
            x, y, psi = pt.x, pt.y, pt.psi
            yaw = (psi + math.pi) % (2 * math.pi) - math.pi
            t_ms, t_us = round(t * 1e3), round(t * 1e6)
            wall = stamp(round((start_wall_s + t) * 1e6))
            msgs = [(veh, mavlink.MAVLink_attitude_message(t_ms, 0.0, 0.0, yaw, 0.0, 0.0,
                                                           0.01)),
                    (veh, mavlink.MAVLink_local_position_ned_message(
                        t_ms, x + 0.3, y, 0.0, 0.5 * math.cos(psi), 0.5 * math.sin(psi), 0.0)),
                    (veh, mavlink.MAVLink_debug_vect_message(WATER_VELOCITY_NAME.encode(),
                                                             t_us, 0.5, 0.0, 0.01))]
            if k % round(rate_hz) == 0:
                msgs.insert(0, (veh, mavlink.MAVLink_heartbeat_message(
                    mavlink.MAV_TYPE_SURFACE_BOAT, mavlink.MAV_AUTOPILOT_GENERIC, 0, 0,
                    mavlink.MAV_STATE_ACTIVE, 3)))
            if with_bridge:
                msgs += [(br, mavlink.MAVLink_manual_control_message(1, 1, 10, -20, 500, 3, 0)),
                         (br, mavlink.MAVLink_debug_vect_message(TAU_REPORT_NAME.encode(), t_us,
                                                                 6.0, -12.0, 0.3))]
            for mav, m in msgs:
                buf += wall
                buf += m.pack(mav)
                n += 1
            if len(buf) > 1 << 20:
                fh.write(buf)
                buf.clear()
        fh.write(buf)
    return n


def measure(hours: float, work: str, rate_hz: float = 20.0) -> dict:
    log = os.path.join(work, f"synthetic_{hours:g}h.tlog")
    t0 = time.perf_counter()
    packets = write_synthetic_log(log, hours * 3600.0, rate_hz=rate_hz)
    t_gen = time.perf_counter() - t0
    rss_json = os.path.join(work, f"rss_{hours:g}h.json")
    env = dict(os.environ)
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    cmd = [sys.executable, "-m", "bridge.cli", "replay", log,
           str(ROOT / "configs" / "paper.toml"), "--out", os.path.join(work, "r.csv"),
           "--summary", os.path.join(work, "s.json")]
    t0 = time.perf_counter()
    p = subprocess.run(wrapped(cmd, rss_json), cwd=work, env=env, capture_output=True,
                       text=True, check=False)
    wall = time.perf_counter() - t0
    size = os.path.getsize(log)
    os.unlink(log)
    return {"hours": hours, "packets": packets, "log_MB": size / 2**20,
            "generate_s": t_gen, "replay_wall_s": wall, "returncode": p.returncode,
            "peak_rss_MB": read_rss_mb(rss_json),
            "stderr_tail": p.stderr.strip().splitlines()[-1:] if p.returncode else []}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--hours", type=float, nargs="+", default=[1.0, 24.0])
    ap.add_argument("--rate-hz", type=float, default=20.0,
                    help="telemetry and step rate of the synthetic logs (default 20 Hz)")
    ap.add_argument("--work", default=None, help="directory for the logs (default: a temp dir)")
    a = ap.parse_args(argv)
    with tempfile.TemporaryDirectory(dir=a.work) as work:
        print("| log | packets | size | replay wall | peak RSS |")
        print("|---|---:|---:|---:|---:|")
        for h in a.hours:
            r = measure(h, work, a.rate_hz)
            print(f"| {h:g} h synthetic at {a.rate_hz:g} Hz | {r['packets']:,} | "
                  f"{r['log_MB']:.0f} MB | "
                  f"{r['replay_wall_s']:.0f} s | {r['peak_rss_MB']:.1f} MB |"
                  + (f" (exit {r['returncode']}: {r['stderr_tail']})" if r["returncode"]
                     else ""), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
