"""The MAVLink side: lockstep SITL over loopback, replay of its log, and peak memory.

Peak memory is the kernel's ``ru_maxrss`` of the command, taken by
:mod:`benchmarks.rss_wrapper` (``os.wait4`` in a small intermediate process): the
largest resident set of the command and of the descendants it waited for (for
``vesselguide sitl``: the largest of the orchestrator, the plant and the bridge, not
their sum). Measured from this process instead, a child would report at least this
process's own size (its pre-exec address space counts), and
``getrusage(RUSAGE_CHILDREN)`` is a maximum over all children so far, which a delta
cannot isolate.
"""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

from bridge.daemon.loop import bridge_settings
from bridge.replay.player import replay
from bridge.sitl.bundled import run_sitl
from sim.config import Config

from .rss_wrapper import read_rss_mb, wrapped

ROOT = Path(__file__).resolve().parent.parent
ENCODER = "actuator_control_target"


def time_sitl(config: Config, config_path: str | os.PathLike, *, duration_s: float,
              repeats: int, tlog_path: str) -> tuple[list[float], list[int], str]:
    """Lockstep SITL runs: wall [s] and control steps per repeat; the first run's tlog
    is left at ``tlog_path``."""
    walls, steps = [], []
    for i in range(repeats):
        path = tlog_path if i == 0 else tlog_path + f".{i}"
        res = run_sitl(config=config, config_path=str(config_path), duration_s=duration_s,
                       encoder=ENCODER, time_mode="lockstep", tlog_path=path,
                       log=lambda line: None)
        if not res.rows or res.bridge_returncode != 0:
            raise RuntimeError(f"SITL run failed: bridge exit {res.bridge_returncode}")
        walls.append(res.wall_s)
        steps.append(res.steps)
        if i:
            Path(path).unlink(missing_ok=True)
    return walls, steps, tlog_path


def time_replay(config: Config, tlog_path: str, *, repeats: int) -> tuple[list[float], int]:
    """``bridge.replay.player.replay`` of a log: wall [s] per repeat and the messages read."""
    settings = bridge_settings(config)
    walls = []
    n = 0
    for _ in range(repeats):
        t0 = time.perf_counter()
        res = replay(config=config, path=tlog_path, settings=settings)
        walls.append(time.perf_counter() - t0)
        n = res.messages
        if not res.counters.steps:
            raise RuntimeError("replay ran no control step")
    return walls, n


def peak_rss_mb(args: list[str], *, cwd: str, timeout_s: float = 600.0) -> tuple[float, float]:
    """Run ``python -m bridge.cli ARGS``; return (peak RSS [MB], wall [s])."""
    env = dict(os.environ)
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    rss_json = Path(cwd) / f"rss-{args[0]}.json"
    cmd = wrapped([sys.executable, "-m", "bridge.cli", *args], rss_json)
    t0 = time.perf_counter()
    p = subprocess.run(cmd, cwd=cwd, env=env, stdin=subprocess.DEVNULL,
                       stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                       timeout=timeout_s)
    wall = time.perf_counter() - t0
    if p.returncode != 0:
        tail = p.stderr.strip().splitlines()[-3:]
        raise RuntimeError(f"vesselguide {args[0]} exited {p.returncode}: {tail}")
    mb = read_rss_mb(rss_json)
    if mb is None:
        raise RuntimeError(f"vesselguide {args[0]}: no peak RSS recorded")
    return mb, wall


def memory_sitl(config_path: str | os.PathLike, *, duration_s: float, work: str) -> float:
    mb, _ = peak_rss_mb(["sitl", str(config_path), "--duration", str(duration_s),
                         "--encoder", ENCODER, "--log", "mem.tlog", "--out", "mem.csv",
                         "--summary", "mem.json"], cwd=work)
    return mb


def memory_replay(config_path: str | os.PathLike, tlog_path: str, *, work: str) -> float:
    mb, _ = peak_rss_mb(["replay", str(tlog_path), str(config_path),
                         "--out", "replay.csv", "--summary", "replay.json"], cwd=work)
    return mb
