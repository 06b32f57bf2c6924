"""Campaign throughput: N runs of the paper's 600 s scenario through ``vesselguide campaign``
(sim.batch in local worker processes) against the scalar loop, in the same process run.

    python -m benchmarks.campaign [--runs 10000] [--workers 2] [--chunk-size 2500]
                                  [--duration 600] [--scalar-runs 3] [--dask] [--json OUT]

Each run draws the current (0–2 m/s, any direction) and the initial x (20–40 m) at random,
with estimates 30 % off the truth (the spec is written to a temporary directory). Prints
wall time, runs/s, the speed-up over the scalar loop (``sim.runner.run``, sampled, same
duration), peak memory (this process and the largest worker) and the load average before
and after (the machine may be shared). ``--dask`` runs the same campaign again on a Dask
LocalCluster and says whether every metric is identical.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PAPER = ROOT / "configs" / "paper.toml"

SPEC = """
[campaign]
base = "{base}"
seed = 2026
draws = {runs}
controllers = ["adaptive"]
duration_s = {duration}
chunk_size = {chunk}

[grid]
estimate_error_pct = [30.0]

[random]
current_speed_m_s = {{uniform = [0.0, 2.0]}}
current_direction_deg = {{uniform = [0.0, 360.0]}}
"initial.x_m" = {{uniform = [20.0, 40.0]}}
"""


def _cpu_s() -> float:
    me, kids = resource.getrusage(resource.RUSAGE_SELF), \
        resource.getrusage(resource.RUSAGE_CHILDREN)
    return me.ru_utime + me.ru_stime + kids.ru_utime + kids.ru_stime


def _rss_mb(who) -> float:
    return resource.getrusage(who).ru_maxrss / 1024.0  # Linux: kB


def timed_campaign(runs: int, duration_s: float, workers: int, chunk_size: int) -> dict:
    """The benchmark's campaign (:data:`SPEC`: ``runs`` draws of the paper's scenario) run
    by ``bridge.analysis.campaign`` in ``workers`` local processes, without progress bar:
    wall [s], CPU [s] of this process and its workers, runs ok (for benchmarks.suite)."""
    from bridge.analysis.campaign import load_spec, run_campaign

    with tempfile.TemporaryDirectory() as tmp:
        spec_path = Path(tmp) / "bench.toml"
        spec_path.write_text(SPEC.format(base=PAPER, runs=runs, duration=duration_s,
                                         chunk=chunk_size))
        t0 = time.perf_counter()
        cpu0 = _cpu_s()
        res = run_campaign(load_spec(spec_path), Path(tmp) / "out", workers=workers,
                           progress=False)
        wall = time.perf_counter() - t0
        cpu = _cpu_s() - cpu0
    return {"wall_s": wall, "cpu_s": cpu,
            "ok_runs": sum(r.get("status") == "ok" for r in res.records),
            "engines": sorted({r.get("engine") or "-" for r in res.records})}


def scalar_rate(duration_s: float, runs: int) -> float:
    from sim.config import load
    from sim.runner import Mode, run

    sc = load(PAPER).scenario
    t0 = time.perf_counter()
    for _ in range(runs):
        run(sc, mode=Mode.SAMPLED, duration_s=duration_s, truth_known=False)
    return runs / (time.perf_counter() - t0)


def _count(minimum: int):
    def parse(text: str) -> int:
        try:
            n = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"not a whole number: {text!r}") from None
        if n < minimum:
            raise argparse.ArgumentTypeError(f"must be at least {minimum}, got {n}")
        return n
    return parse


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks.campaign", description=__doc__)
    ap.add_argument("--runs", type=_count(1), default=10000)
    ap.add_argument("--workers", type=_count(1), default=os.cpu_count() or 1)
    ap.add_argument("--chunk-size", type=_count(1), default=2500)
    ap.add_argument("--duration", type=float, default=600.0)
    ap.add_argument("--scalar-runs", type=_count(0), default=3,
                    help="whole scalar runs timed for the speed-up (0: skip the comparison)")
    ap.add_argument("--dask", action="store_true", help="also on a Dask LocalCluster; compare")
    ap.add_argument("--json", metavar="OUT", help="write the figures here")
    a = ap.parse_args(argv)
    from bridge.analysis.campaign import load_spec, run_campaign

    load0 = os.getloadavg()
    out: dict = {"runs": a.runs, "workers": a.workers, "chunk_size": a.chunk_size,
                 "duration_s": a.duration, "cpus": os.cpu_count(), "load_before": load0}
    with tempfile.TemporaryDirectory() as tmp:
        spec_path = Path(tmp) / "bench.toml"
        spec_path.write_text(SPEC.format(base=PAPER, runs=a.runs, duration=a.duration,
                                         chunk=a.chunk_size))
        t0 = time.perf_counter()
        spec = load_spec(spec_path)
        out["plan_s"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        cpu0 = _cpu_s()
        res = run_campaign(spec, Path(tmp) / "local", workers=a.workers, progress=True)
        wall = time.perf_counter() - t0
        # CPU seconds of this process and its (reaped) workers: less sensitive to a shared
        # machine than wall time; cpu_s / workers is the wall time on idle cores
        out["cpu_s"] = _cpu_s() - cpu0
        out["cpu_s_per_run"] = out["cpu_s"] / a.runs
        ok = sum(r.get("status") == "ok" for r in res.records)
        out.update(wall_s=wall, runs_per_s=a.runs / wall, ok_runs=ok,
                   engines=sorted({r.get("engine") or "-" for r in res.records}),
                   errors=res.errors)
        out["load_after_campaign"] = os.getloadavg()
        out["peak_rss_main_mb"] = _rss_mb(resource.RUSAGE_SELF)
        out["peak_rss_worker_mb"] = _rss_mb(resource.RUSAGE_CHILDREN)
        if a.dask:
            from dask.distributed import Client, LocalCluster
            with LocalCluster(n_workers=a.workers, threads_per_worker=1, processes=True,
                              dashboard_address=None) as cl, Client(cl) as client:
                t0 = time.perf_counter()
                res2 = run_campaign(load_spec(spec_path), Path(tmp) / "dask", client=client,
                                    progress=True)
                out["dask_wall_s"] = time.perf_counter() - t0

            def strip(rs):
                return [{k: v for k, v in r.items() if k != "command"} for r in rs]
            out["dask_identical"] = strip(res2.records) == strip(res.records)
    if a.scalar_runs:
        c0 = time.process_time()
        out["scalar_runs_per_s"] = scalar_rate(a.duration, a.scalar_runs)
        out["scalar_cpu_s_per_run"] = (time.process_time() - c0) / a.scalar_runs
        out["speedup_vs_scalar"] = out["runs_per_s"] / out["scalar_runs_per_s"]
        out["cpu_speedup_per_run"] = out["scalar_cpu_s_per_run"] / out["cpu_s_per_run"]
    out["load_after"] = os.getloadavg()
    print(f"campaign: {a.runs} runs of {a.duration:g} s (sampled, 100 Hz plant, 20 Hz "
          f"control), {a.workers} workers, chunks of {a.chunk_size}")
    print(f"  wall {wall:.1f} s, {out['runs_per_s']:.1f} runs/s, {ok} ok, engines "
          f"{out['engines']}; extrapolated to 10 000 runs: "
          f"{10000 / out['runs_per_s'] / 60:.1f} min")
    if a.scalar_runs:
        print(f"  scalar loop: {out['scalar_runs_per_s']:.3f} runs/s (one process) -> "
              f"speed-up {out['speedup_vs_scalar']:.0f}x")
        scalar = (f", scalar {out['scalar_cpu_s_per_run'] * 1e3:.0f} ms "
                  f"({out['cpu_speedup_per_run']:.0f}x)")
    else:
        scalar = " (scalar comparison skipped: --scalar-runs 0)"
    print(f"  CPU per run: campaign {out['cpu_s_per_run'] * 1e3:.1f} ms{scalar}; "
          f"10 000 runs on {a.workers} idle cores: "
          f"{10000 * out['cpu_s_per_run'] / a.workers / 60:.1f} min")
    print(f"  peak RSS: main {out['peak_rss_main_mb']:.0f} MB, largest worker "
          f"{out['peak_rss_worker_mb']:.0f} MB")
    if a.dask:
        print(f"  Dask LocalCluster: {out['dask_wall_s']:.1f} s, identical metrics: "
              f"{out['dask_identical']}")
    print("  load average before {:.2f} {:.2f} {:.2f}, after {:.2f} {:.2f} {:.2f} "
          "({} CPUs)".format(*load0, *out["load_after"], out["cpus"]))
    if a.json:
        Path(a.json).write_text(json.dumps(out, indent=2) + "\n")
    return 0 if ok == a.runs and out.get("dask_identical", True) else 1


if __name__ == "__main__":
    sys.exit(main())
