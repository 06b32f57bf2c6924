"""Where the compute side's time goes (docs/performance.md): the controller step, the
plant step, the campaigns' batch engine and a campaign's per-run set-up.

    python -m benchmarks.profile_compute step            # per-call medians of the parts
    python -m benchmarks.profile_compute opcodes         # bytecodes of one step, by function
    python -m benchmarks.profile_compute batch [-n 2500] [-t 30] [--profile]
    python -m benchmarks.profile_compute setup [-n 500] [-t 3] [--profile]

``step``: the controller step and its parts (``evaluate``, the path, the speed
assignment, ``_advance``, ``as_tuple``) and the plant's RK4 step, each timed one call at
a time as :mod:`benchmarks.inprocess` does (median over the paper's 600 s trajectory,
the median of 9 repeats): robust to a loaded machine, which pre-empts few 20 µs calls.
``batch``: :class:`sim.batch.Batch` of N paper scenarios (benchmarks/campaign.py's
draws: current 0–2 m/s any direction, start 20–40 m) for T s; CPU seconds per simulated
run-second, a hash of the metrics (to compare engines: ``VESSELGUIDE_BATCH_KERNEL=numpy``
or the numba kernel, sim/batch_kernel.py), optionally cProfile's top entries.
``setup``: a campaign of N runs of T s in this process (``workers=1``): CPU per run,
mostly set-up for short runs; optionally cProfile's top entries.
"""

from __future__ import annotations

import argparse
import cProfile
import hashlib
import io
import math
import pstats
import random
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PAPER = ROOT / "configs" / "paper.toml"


def _top(pr: cProfile.Profile, n: int, key: str) -> str:
    buf = io.StringIO()
    pstats.Stats(pr, stream=buf).sort_stats(key).print_stats(n)
    return buf.getvalue()


def step() -> None:
    from sim.config import load

    from . import inprocess
    from .stats import percentile

    sc = load(PAPER).scenario
    cp, pp, _ = inprocess.trajectory_pairs(sc, duration_s=600.0, n_pairs=1000)
    law, plant = sc.controller, sc.plant
    xs = [(s.as_tuple(), m, s) for s, m in cp]
    rates = [law.evaluate(x, m).state_dot for x, m, _ in xs]
    dt_c = 1.0 / sc.control_rate_hz
    dt_p = dt_c / sc.plant_steps_per_control
    clock = time.perf_counter_ns

    def med(f, items):
        meds = []
        for _ in range(9):
            ns = []
            for i, item in enumerate(items):
                t0 = clock()
                f(i, *item)
                ns.append(clock() - t0)
            meds.append(percentile(ns, 50) / 1e3)
        return sorted(meds)[4]

    parts = {
        "controller step (AdaptivePathFollower.step)": lambda i, x, m, s: law.step(s, m, dt_c),
        "  evaluate, with diagnostics": lambda i, x, m, s: law.evaluate(x, m),
        "  evaluate, without": lambda i, x, m, s: law.evaluate(x, m, True, False),
        "    path.evaluate": lambda i, x, m, s: law.path.evaluate(x[0]),
        "    speed.evaluate": lambda i, x, m, s: law.speed.evaluate(x[0]),
        "  _advance (rectangle rule, clamps, new state)":
            lambda i, x, m, s: law._advance(s, x, m, dt_c, True, rates[i]),
        "  ControllerState.as_tuple": lambda i, x, m, s: s.as_tuple(),
        "  (an empty call, the timer's own cost)": lambda i, x, m, s: None,
    }
    # what the bridge's core calls on every step (bridge/core/control.py), through the
    # registry's Controller: evaluate, then the lazy advance with its rates, diverged
    from controller.registry import build

    ctrl = build("adaptive", sc)
    evs = [ctrl.evaluate(s, m) for _, m, s in xs]
    parts |= {
        "the core's calls (registry Controller): evaluate":
            lambda i, x, m, s: ctrl.evaluate(s, m, True),
        "  advance with the rates of evaluate":
            lambda i, x, m, s: ctrl.advance(s, m, dt_c, True, evs[i].aux),
        "  diverged": lambda i, x, m, s: ctrl.diverged(s),
    }
    for label, f in parts.items():
        print(f"{label:52s} {med(f, xs):7.2f} µs")
    print(f"{'plant RK4 step (Plant.rk4_step)':52s} "
          f"{med(lambda i, x, tau: plant.rk4_step(x, tau, dt_p), pp):7.2f} µs")


def opcodes() -> None:
    """The bytecodes one controller step executes (``sys.settrace`` with
    ``f_trace_opcodes``), per function and the busiest lines: what the step's time is
    made of, one bytecode per CPython operation."""
    import collections
    import linecache

    from sim.config import load

    from . import inprocess

    sc = load(PAPER).scenario
    cp, _, _ = inprocess.trajectory_pairs(sc, duration_s=60.0, n_pairs=50)
    state, meas = cp[30]
    law = sc.controller
    per_fn: collections.Counter = collections.Counter()
    per_line: collections.Counter = collections.Counter()

    def trace(frame, event, arg):
        frame.f_trace_opcodes = True
        if event == "opcode":
            per_fn[frame.f_code.co_name] += 1
            per_line[(frame.f_code.co_filename, frame.f_lineno)] += 1
        return trace

    sys.settrace(trace)
    try:
        law.step(state, meas, 1.0 / sc.control_rate_hz)
    finally:
        sys.settrace(None)
    print(f"one step: {sum(per_fn.values())} bytecodes; by function: "
          + ", ".join(f"{k} {v}" for k, v in per_fn.most_common()))
    for (f, line), n in per_line.most_common(15):
        print(f"{n:4d}  {Path(f).name}:{line}  {linecache.getline(f, line).strip()[:80]}")


def _scenarios(n: int):
    from sim.config import loads

    text = PAPER.read_text(encoding="utf-8")
    rng = random.Random(1)
    out = []
    for _ in range(n):
        sp, d = rng.uniform(0.0, 2.0), math.radians(rng.uniform(0.0, 360.0))
        ov = [f"current.north_m_s={sp * math.cos(d)!r}", f"current.east_m_s={sp * math.sin(d)!r}",
              f"initial.x_m={rng.uniform(20.0, 40.0)!r}"]
        out.append(loads(text, source=str(PAPER), overrides=ov).scenario)
    return out


def batch(n: int, t: float, profile: bool) -> None:
    import numpy as np

    from sim.batch import Batch

    b = Batch(_scenarios(n), t)
    pr = cProfile.Profile() if profile else None
    c0 = time.process_time()
    if pr:
        pr.enable()
    res = b.run()
    if pr:
        pr.disable()
    cpu = time.process_time() - c0
    h = hashlib.sha256()
    for k in sorted(res.metrics):
        h.update(np.ascontiguousarray(res.metrics[k]).tobytes())
    print(f"Batch of {n} paper runs, {t:g} s, plant {'numba kernel' if b.use_kernel() else 'numpy'}"
          f": CPU {cpu:.2f} s = {cpu / n / t * 1e6:.2f} µs per run-second"
          f"{' (under cProfile)' if pr else ''}; metrics {h.hexdigest()[:16]}")
    if pr:
        print(_top(pr, 20, "tottime"))


def setup(n: int, t: float, profile: bool) -> None:
    from bridge.analysis.campaign import load_spec, run_campaign

    from .campaign import SPEC

    with tempfile.TemporaryDirectory() as tmp:
        sp = Path(tmp) / "b.toml"
        sp.write_text(SPEC.format(base=PAPER, runs=n, duration=t, chunk=n))
        spec = load_spec(sp)
        pr = cProfile.Profile() if profile else None
        c0 = time.process_time()
        if pr:
            pr.enable()
        run_campaign(spec, Path(tmp) / "out", workers=1, progress=False)
        if pr:
            pr.disable()
        cpu = time.process_time() - c0
    print(f"campaign of {n} runs of {t:g} s in one process: CPU {cpu:.2f} s = "
          f"{cpu / n * 1e3:.2f} ms per run{' (under cProfile)' if pr else ''}")
    if pr:
        print(_top(pr, 20, "cumulative"))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks.profile_compute",
                                 description=__doc__.split("\n")[0])
    sub = ap.add_subparsers(dest="what", required=True)
    sub.add_parser("step", help="per-call medians of the controller step's parts and the plant")
    sub.add_parser("opcodes", help="the bytecodes one controller step executes, by function")
    for name, n, t in (("batch", 2500, 30.0), ("setup", 500, 3.0)):
        p = sub.add_parser(name)
        p.add_argument("-n", type=int, default=n, help=f"runs (default {n})")
        p.add_argument("-t", type=float, default=t, help=f"simulated seconds each (default {t:g})")
        p.add_argument("--profile", action="store_true", help="print cProfile's top entries")
    a = ap.parse_args(argv)
    if a.what == "step":
        step()
    elif a.what == "opcodes":
        opcodes()
    elif a.what == "batch":
        batch(a.n, a.t, a.profile)
    else:
        setup(a.n, a.t, a.profile)
    return 0


if __name__ == "__main__":
    sys.exit(main())
