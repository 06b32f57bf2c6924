"""The MAVLink side's speed, each figure a ratio against its anchor measured in the same run.

    python -m benchmarks.perf_link [--quick] [--repeats N]

- **lockstep SITL vs in process**: wall of ``vesselguide sitl configs/paper.toml`` (both
  children, their start-up, the merge of their logs) against ``vesselguide sim`` of the
  same scenario, each a whole process started the same way, alternated, the best of
  ``--repeats`` each (goal ≤ 2);
- **replay vs pymavlink's scan**: messages/s of ``bridge.replay.player.replay`` of the
  SITL run's tlog against a plain ``mavutil.mavlink_connection(tlog)`` /
  ``recv_match()`` loop over the same file, alternated, best of ``--repeats`` (goal ≥ 1.5);
- **peak RSS** [MB] of ``vesselguide sitl`` (the largest process of its tree), of
  ``vesselguide replay`` of that log and of the bridge of the latency run, each under
  ``benchmarks/rss_wrapper.py``;
- **realtime latency** with the bridge's files on (``benchmarks.latency``'s measurement,
  ``--with-files``): p50/p99/max [ms] (goal p99 ≤ 0.5 ms).

``--quick``: a 60 s scenario and 400 latency samples (a smoke run, not the figures).
:func:`measure` returns the figures as a dict (``vesselguide bench`` prints them).
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PAPER = ROOT / "configs" / "paper.toml"

GOALS = {"sitl_vs_sim": 2.0, "replay_vs_pymavlink": 1.5, "latency_p99_ms": 0.5}
#: peak RSS [MB] of main before issue 24 (87dbd83), this module's measurement of it run
#: twice on 2026-12-22 (docs/performance.md): the "unchanged or lower" anchor of the RSS rows
PREVIOUS_RSS_MB = {"sitl": 95.3, "replay": 66.9, "bridge": 66.2}


def pymavlink_scan(tlog: str) -> tuple[float, int]:
    """The anchor: pymavlink's own reader over the whole log; (wall [s], messages)."""
    from sim.wire.mav import mavutil

    t0 = time.perf_counter()
    conn = mavutil.mavlink_connection(tlog)
    n = 0
    while conn.recv_match() is not None:
        n += 1
    wall = time.perf_counter() - t0
    conn.close()
    return wall, n


def _sitl_and_sim(duration_s: float, work: Path, repeats: int, log) -> dict:
    from benchmarks.mavlink_runs import peak_rss_mb

    d = ["--duration", str(duration_s)]
    sim_walls, sitl_walls, sitl_rss = [], [], []
    for i in range(repeats):
        _, w = peak_rss_mb(["sim", str(PAPER), *d, "--out", f"sim{i}.csv",
                            "--summary", f"sim{i}.json"], cwd=str(work))
        sim_walls.append(w)
        mb, w = peak_rss_mb(["sitl", str(PAPER), *d, "--out", f"sitl{i}.csv",
                             "--summary", f"sitl{i}.json", "--log", "sitl.tlog"],
                            cwd=str(work))
        sitl_walls.append(w)
        sitl_rss.append(mb)
        log(f"perf_link: sim {sim_walls[-1]:.2f} s, sitl {sitl_walls[-1]:.2f} s")
    return {"sim_wall_s": min(sim_walls), "sitl_wall_s": min(sitl_walls),
            "sitl_vs_sim": min(sitl_walls) / min(sim_walls),
            "sitl_peak_rss_mb": max(sitl_rss)}


def _replay(tlog: str, work: Path, repeats: int, log) -> dict:
    from benchmarks.mavlink_runs import memory_replay, time_replay
    from sim.config import load

    cfg = load(PAPER)
    scans, replays = [], []
    n_scan = n_replay = 0
    for _ in range(repeats):
        w, n_scan = pymavlink_scan(tlog)
        scans.append(w)
        walls, n_replay = time_replay(cfg, tlog, repeats=1)
        replays.append(walls[0])
    scan_rate, replay_rate = n_scan / min(scans), n_replay / min(replays)
    log(f"perf_link: replay {replay_rate:.0f} msg/s, pymavlink scan {scan_rate:.0f} msg/s")
    return {"replay_messages": n_replay, "replay_msg_per_s": replay_rate,
            "pymavlink_scan_msg_per_s": scan_rate,
            "replay_vs_pymavlink": replay_rate / scan_rate,
            "replay_peak_rss_mb": memory_replay(PAPER, tlog, work=str(work))}


def _latency(samples: int, log) -> dict:
    from benchmarks.inprocess import trajectory_pairs
    from benchmarks.latency import measure as latency
    from benchmarks.stats import percentile
    from sim.config import load

    sc = load(PAPER).scenario
    warm = 20
    n = warm + samples
    _, _, traj = trajectory_pairs(sc, duration_s=n / sc.control_rate_hz + 1, n_pairs=10)
    res = latency(config_path=PAPER, states=traj.plant_states[:n], current=sc.current_ned,
                  rate_hz=sc.control_rate_hz, warmup=warm, with_files=True)
    lat = res.latencies_ms
    if not lat:
        raise RuntimeError("latency: no sample (bridge: "
                           + " / ".join(res.bridge_stderr_tail) + ")")
    log(f"perf_link: latency p99 {percentile(lat, 99):.3f} ms over {len(lat)} samples")
    return {"latency_samples": len(lat), "latency_missed": res.missed,
            "latency_p50_ms": percentile(lat, 50), "latency_p99_ms": percentile(lat, 99),
            "latency_max_ms": max(lat), "bridge_peak_rss_mb": res.bridge_maxrss_mb}


def measure(quick: bool = False, *, repeats: int | None = None,
            duration_s: float | None = None, latency_samples: int | None = None,
            log=lambda line: print(line, file=sys.stderr, flush=True)) -> dict:
    """The figures of the module text, in one run: a dict of numbers (walls [s], rates
    [msg/s], RSS [MB], latencies [ms]) with the ratios ``sitl_vs_sim`` and
    ``replay_vs_pymavlink`` and the machine's load average at the start and the end.
    ``duration_s`` and ``latency_samples`` replace the sizes ``quick`` picks."""
    duration = duration_s or (60.0 if quick else 600.0)
    repeats = repeats or (1 if quick else 2)
    out: dict = {"duration_s": duration, "repeats": repeats,
                 "loadavg_start": os.getloadavg()[0]}
    with tempfile.TemporaryDirectory(prefix="vesselguide-perf-link-") as tmp:
        work = Path(tmp)
        out.update(_sitl_and_sim(duration, work, repeats, log))
        out.update(_replay(str(work / "sitl.tlog"), work, max(repeats, 2), log))
    out.update(_latency(latency_samples or (400 if quick else 2000), log))
    out["loadavg_end"] = os.getloadavg()[0]
    return out


def rows(fig: dict) -> dict:
    """:func:`measure`'s figures as the rows of ``benchmarks.suite.ratio_table``: one dict
    per figure, ``{"label", "ours", "anchor", "ratio", "goal", "met", "unit"}``."""
    d = f"{fig['duration_s']:g}"
    r_sitl, r_replay, p99 = (fig["sitl_vs_sim"], fig["replay_vs_pymavlink"],
                             fig["latency_p99_ms"])
    out = {
        "lockstep": {"label": f"lockstep SITL of the paper's {d} s vs `vesselguide sim` of it "
                              "(whole processes)", "ours": fig["sitl_wall_s"],
                     "anchor": fig["sim_wall_s"], "ratio": r_sitl, "unit": "s",
                     "goal": f"≤ {GOALS['sitl_vs_sim']:g}×",
                     "met": r_sitl <= GOALS["sitl_vs_sim"]},
        "replay": {"label": f"`replay` of that {d} s tlog vs pymavlink's `recv_match` scan of "
                            "it", "ours": fig["replay_msg_per_s"],
                   "anchor": fig["pymavlink_scan_msg_per_s"], "ratio": r_replay,
                   "unit": "msg/s", "goal": f"≥ {GOALS['replay_vs_pymavlink']:g}×",
                   "met": r_replay >= GOALS["replay_vs_pymavlink"]},
        "latency": {"label": f"realtime latency p99, files on ({fig['latency_samples']} "
                             f"samples; p50 {fig['latency_p50_ms']:.3f} ms)", "ours": p99,
                    "unit": "ms", "goal": f"≤ {GOALS['latency_p99_ms']:g} ms",
                    "met": p99 <= GOALS["latency_p99_ms"]},
    }
    for key, what in (("sitl", "`vesselguide sitl`"), ("replay", "`vesselguide replay`"),
                      ("bridge", "the bridge (latency run)")):
        mb = fig.get(f"{key}_peak_rss_mb")
        if mb is not None:
            before = PREVIOUS_RSS_MB[key]
            out[f"rss_{key}"] = {"label": f"peak RSS, {what}; anchor: main before issue 24 "
                                          "(87dbd83)", "ours": mb, "anchor": before,
                                 "ratio": mb / before, "unit": "MB",
                                 "goal": "not above main's", "met": mb <= before}
    return out


def report(fig: dict) -> str:
    def goal(key, ok):
        return f"(goal {'≤' if key != 'replay_vs_pymavlink' else '≥'} {GOALS[key]:g}: " \
               f"{'met' if ok else 'not met'})"

    return "\n".join([
        f"lockstep SITL of the paper's {fig['duration_s']:g} s: {fig['sitl_wall_s']:.2f} s vs "
        f"in process {fig['sim_wall_s']:.2f} s = {fig['sitl_vs_sim']:.2f}x "
        + goal("sitl_vs_sim", fig["sitl_vs_sim"] <= GOALS["sitl_vs_sim"]),
        f"replay of its tlog: {fig['replay_msg_per_s']:.0f} msg/s vs pymavlink's recv_match "
        f"scan {fig['pymavlink_scan_msg_per_s']:.0f} msg/s = {fig['replay_vs_pymavlink']:.2f}x "
        + goal("replay_vs_pymavlink", fig["replay_vs_pymavlink"] >= GOALS["replay_vs_pymavlink"]),
        f"peak RSS: sitl {fig['sitl_peak_rss_mb']:.1f} MB, replay "
        f"{fig['replay_peak_rss_mb']:.1f} MB, bridge "
        f"{fig['bridge_peak_rss_mb'] or float('nan'):.1f} MB",
        f"realtime latency, files on ({fig['latency_samples']} samples, "
        f"{fig['latency_missed']} missed): p50 {fig['latency_p50_ms']:.3f} ms, p99 "
        f"{fig['latency_p99_ms']:.3f} ms, max {fig['latency_max_ms']:.3f} ms "
        + goal("latency_p99_ms", fig["latency_p99_ms"] <= GOALS["latency_p99_ms"]),
        f"load average: {fig['loadavg_start']:.2f} at the start, "
        f"{fig['loadavg_end']:.2f} at the end",
    ])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks.perf_link",
                                 description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="60 s scenario, 400 latency samples")
    ap.add_argument("--repeats", type=int, default=None,
                    help="runs of each kind, the best kept (default 2, quick 1)")
    a = ap.parse_args(argv)
    print(report(measure(a.quick, repeats=a.repeats)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
