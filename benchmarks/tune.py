"""One tuning rule for every controller: ``python -m benchmarks.tune [--controllers ...]``.

Replaces the per-controller grids of ``benchmarks.tune_pid`` and ``benchmarks.tune_los``
(which ranked 600 s noise-free runs by RMS alone, so nothing charged for gain and LOS won
at the edge of its grid). The rule (docs/tuning.md):

* **Loop**: :func:`benchmarks.fair.run`, the same for all: 100 Hz plant, 20 Hz control
  with zero-order hold, saturation at tau_max, the bridge's observer on quantised GNSS
  with noise and latency as the velocity source.
* **Tuning cases** (:data:`CASES`, seeds not used by the evaluation table): T1 the
  paper's lemniscate with standard GNSS (0.5 m, 0.5°, 5 Hz, 0.2 s late); T2 the circle in
  a drifting current (+0.02 m/s per minute) with RTK GNSS (2 cm, 0.2°, 10 Hz, 0.1 s late);
  T3 the circle in its constant current, no noise; T4 the lemniscate with a 0.5 m/s step
  of the current at 120 s, RTK GNSS; each :data:`HORIZON_S` long.
* **Objective** (lower is better), the mean over the cases of
  ``ln(RMS_last100 / 1 cm) + t_settle / T + 2 × saturated share``: the RMS path error over
  the last 100 s on a log scale, the time to settle into max(0.1 m, 2 × that RMS) as a
  share of the horizon (never: 1), and the share of control steps at an actuator bound.
  A non-finite run scores :data:`FAILED`.
* **Search**, the same method and budget for every controller: the shipped design, then
  ``random`` designs drawn log-uniformly (uniformly for choices) from the controller's box
  (:data:`benchmarks.fair.SPACES`) with one seed, then ``local`` designs around the best so
  far in rounds of :data:`LOCAL_ROUND` (each log-parameter × exp(N(0, 0.3²)), kept in
  the box). Infeasible designs (the PID
  beyond half its Routh bound) are redrawn, not counted.

Writes ``configs/tuned/<controller>.toml`` (the design, its objective, the rule's
parameters) and prints every evaluation. Two worker processes (the machine is shared).
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from concurrent.futures import ProcessPoolExecutor

import numpy as np

from . import fair

HORIZON_S = 200.0
FAILED = 20.0
#: (name, scenario, sensors, seed, scenario overrides)
CASES = (
    ("T1 paper, standard GNSS", "paper", "standard", 101, ()),
    ("T2 circle, drift 0.02 m/s/min, RTK", "circle", "rtk", 102,
     ('current.type="drift"', "current.speed_rate_m_s_per_min=0.02",
      "current.rotation_rate_deg_per_min=0.0")),
    ("T3 circle, constant current, no noise", "circle", "none", 103, ()),
    ("T4 paper, 0.5 m/s step at 120 s, RTK", "step", "rtk", 104, ("current.step_time_s=120.0",)),
    # fourth round: the tide the table's rows lose on, its rotation three times as fast
    # (2400 s a turn) so that 200 s charge what the 600 s row does (docs/tuning.md)
    ("T5 paper, tidal 2400 s a turn, RTK", "tidal", "rtk", 105,
     ("current.rotation_period_s=2400.0",)),
)
#: local designs are drawn in rounds of this many, each about the best so far
LOCAL_ROUND = 5


def case_score(fig: dict) -> float:
    rms = fig["rms_m"]
    if not math.isfinite(rms):
        return FAILED
    return (math.log(max(rms, 1e-6) / 0.01) + fig["t_settle_s"] / fig["t_end_s"]
            + 2.0 * fig["saturated"])


def _evaluate(job) -> dict:
    controller, design, case, horizon = job
    name, scenario, sensors, seed, ov = case
    try:
        fig = fair.run(controller, design, scenario, sensors, seed=seed, duration_s=horizon,
                       scenario_overrides=ov)
    except (ValueError, ArithmeticError) as exc:  # a design the law refuses, or overflow
        fig = {"rms_m": math.inf, "error": str(exc), "t_settle_s": horizon,
               "t_end_s": horizon, "saturated": 1.0}
    return {"case": name, "score": case_score(fig), **fig}


def draw(space: dict, rng: np.random.Generator, around: dict | None = None,
         spread: float = 0.3) -> dict:
    d = {}
    for k, p in space.items():
        if p.choices:
            if around is not None and rng.random() > 0.2:
                d[k] = around[k]
            else:
                d[k] = p.choices[rng.integers(len(p.choices))]
            continue
        lo, hi = (math.log(p.low), math.log(p.high)) if p.log else (p.low, p.high)
        if around is None:
            x = rng.uniform(lo, hi)
        else:
            c = math.log(around[k]) if p.log else around[k]
            x = min(hi, max(lo, c + rng.normal(0.0, spread * (1.0 if p.log else hi - lo))))
        d[k] = float(math.exp(x) if p.log else x)
        d[k] = float(f"{d[k]:.3g}")
    return d


def _feasible_draw(controller, space, rng, around=None) -> dict:
    for _ in range(1000):
        d = draw(space, rng, around)
        if fair.feasible(controller, d):
            return d
    raise RuntimeError(f"no feasible design drawn for {controller}")


def evaluate_all(controller: str, designs: list[dict], pool, horizon: float) -> list[dict]:
    jobs = [(controller, d, c, horizon) for d in designs for c in CASES]
    res = list(pool.map(_evaluate, jobs))
    out = []
    for i, d in enumerate(designs):
        per = res[i * len(CASES):(i + 1) * len(CASES)]
        out.append({"design": d, "objective": float(np.mean([r["score"] for r in per])),
                    "cases": per})
    return out


def tune(controller: str, pool, *, random_n: int, local_n: int, seed: int,
         horizon: float, log=print, previous: dict | None = None) -> tuple[dict, list[dict]]:
    """The search for one controller; ``previous`` (``--keep-previous``): a design
    evaluated with the shipped one before the draws (the previous round's winner, so
    that a round never ends worse by its own objective); the draws are the same."""
    space = dict(fair.SPACES[controller])
    shipped = dict(fair.SHIPPED[controller])
    for k, v in shipped.items():  # keys a merged law adds to SHIPPED must have a space
        space.setdefault(k, fair.Param(choices=(v,)))
    rng = np.random.default_rng(seed)
    start = [shipped] + ([dict(previous)] if previous and previous != shipped else [])
    first = start + [_feasible_draw(controller, space, rng) for _ in range(random_n)]
    evals = evaluate_all(controller, first, pool, horizon)
    for e in evals:
        log(_line(controller, e))
    best = min(evals, key=lambda e: e["objective"])
    left = local_n
    while left > 0:
        k = min(LOCAL_ROUND, left)
        left -= k
        second = [_feasible_draw(controller, space, rng, best["design"]) for _ in range(k)]
        more = evaluate_all(controller, second, pool, horizon)
        for e in more:
            log(_line(controller, e))
        evals += more
        best = min(evals, key=lambda e: e["objective"])
    return best, evals


def _line(controller: str, e: dict) -> str:
    per = "; ".join(f"RMS {c['rms_m']:.4f} m settle {c['t_settle_s']:.0f} s sat "
                    f"{c['saturated']:.2f}" for c in e["cases"])
    return f"{controller:8s} J={e['objective']:+.3f}  {e['design']}  [{per}]"


def write(controller: str, best: dict, evals: list[dict], args) -> str:
    path = fair.TUNED_DIR / f"{controller}.toml"
    fair.TUNED_DIR.mkdir(parents=True, exist_ok=True)
    prev = " + previous" if getattr(args, "keep_previous", False) else ""
    lines = [f"# {controller}: written by `python -m benchmarks.tune` (docs/tuning.md); edit",
             "# by re-running it. The design of the lowest objective over "
             f"{len(evals)} evaluations.",
             f'controller = "{controller}"',
             f"objective = {best['objective']:.6g}",
             f"evaluations = {len(evals)}",
             f"search = \"shipped{prev} + "
             f"{args.random} random + {args.local} local, seed "
             f"{args.seed}, horizon {args.horizon:g} s\"",
             "", "[design]"]
    lines += [f"{k} = {fair._toml(v)}" for k, v in best["design"].items()]
    for c in best["cases"]:
        lines += ["", "[[tuning_case]]", f'name = "{c["case"]}"',
                  f"rms_last_100s_m = {c['rms_m']:.6g}", f"t_settle_s = {c['t_settle_s']:g}",
                  f"saturated_share = {c['saturated']:.4g}", f"score = {c['score']:.6g}"]
    if controller == "adaptive":
        lines += ["", "# the same as --set overrides of any scenario file:"]
        lines += [f"# --set '{o}'" for o in fair.adaptive_overrides(best["design"])]
    path.write_text("\n".join(lines) + "\n")
    return str(path.relative_to(fair.ROOT))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks.tune", description=__doc__.split(
        "\n\n")[0])
    ap.add_argument("--controllers", nargs="+", default=["adaptive", "pid", "los"],
                    choices=sorted(fair.SPACES))
    ap.add_argument("--random", type=int, default=6, help="random designs (default 6)")
    ap.add_argument("--local", type=int, default=10,
                    help="designs about the best, in rounds of 5 (default 10)")
    ap.add_argument("--seed", type=int, default=23)
    ap.add_argument("--horizon", type=float, default=HORIZON_S)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--dry-run", action="store_true", help="do not write configs/tuned/")
    ap.add_argument("--keep-previous", action="store_true",
                    help="evaluate the design in configs/tuned/ (the previous round's "
                         "winner) with the shipped one; `--random 0 --local 0` re-scores it")
    args = ap.parse_args(argv)
    if args.random < 0 or args.local < 0 or args.workers < 1 or not args.horizon > 100.0:
        print("tune: --random/--local must be ≥ 0, --workers ≥ 1, --horizon > 100 s",
              file=sys.stderr)
        return 2
    t0 = time.monotonic()
    with ProcessPoolExecutor(max_workers=args.workers) as pool:
        for c in args.controllers:
            prev = fair.tuned_design(c) if args.keep_previous else None
            best, evals = tune(c, pool, random_n=args.random, local_n=args.local,
                               seed=args.seed, horizon=args.horizon, previous=prev)
            print(f"best {c}: J={best['objective']:+.3f} {best['design']}")
            if not args.dry_run:
                print("wrote", write(c, best, evals, args))
    print(f"{time.monotonic() - t0:.0f} s wall on {args.workers} workers")
    return 0


if __name__ == "__main__":
    sys.exit(main())
