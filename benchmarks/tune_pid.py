"""The grid search behind :data:`controller.baselines.TUNED`: ``python -m benchmarks.tune_pid``.

*Superseded* by :mod:`benchmarks.tune` (one rule, one search and one budget for every
controller, in a loop that charges for gain: docs/tuning.md); kept as the provenance of
the shipped constants the command line uses.

Each point of the grid is a 600 s sampled run of the paper's scenario (100 Hz plant,
20 Hz control, saturation at tau_max) with the PID baseline, scored by the RMS path
error over the last 100 s. Only designs that keep half the Routh bound on the integral
gain (:func:`robust`) are run, and only those that do not saturate during the last
100 s are ranked; :func:`choose` then takes the lowest bandwidth within 25 % of the
best score. Runs on all cores; takes under two minutes on two.
"""

from __future__ import annotations

import argparse
import itertools
import json
import os
import sys
from concurrent.futures import ProcessPoolExecutor
from dataclasses import replace
from pathlib import Path

from controller.baselines import Bandwidth, tuned_gains
from controller.registry import build
from sim.config import load

from .closedloop import quality, run_loop

ROOT = Path(__file__).resolve().parent.parent
GRID = {
    "omega_xy_rad_s": (0.3, 0.5, 0.8, 1.2, 1.6, 2.0),
    "omega_psi_rad_s": (0.5, 1.0),
    "damping_ratio": (0.2, 0.3, 0.5, 1.0),
    "integral_ratio": (2.0, 3.0, 5.0, 10.0),
}


def robust(d: Bandwidth) -> bool:
    """Half the integral gain at which m s³ + K_d s² + K_p s + K_i loses stability
    (Routh: K_d K_p > m K_i ⇔ 2 ζ_d n_i > 1), ignoring the hull's own damping."""
    return 2.0 * d.damping_ratio * d.integral_ratio >= 2.0


def score(design: Bandwidth, config: str = "configs/paper.toml",
          duration_s: float = 600.0) -> dict:
    sc = load(ROOT / config).scenario
    base = build("pid", sc)  # the registry's PID (controller/registry.py), re-tuned
    pid = replace(base, law=replace(base.law, gains=tuned_gains(sc.model, design)))
    res = run_loop(sc, pid, pid.initial_state(), duration_s=duration_s)
    q = quality(res.rows)
    t_end = res.rows[-1]["t"]
    q["saturated_last"] = sum(r["saturated"] for r in res.rows if r["t"] >= t_end - 100.0)
    return {"design": design._asdict(), **q}


def choose(ok: list[dict], within: float = 1.25, key: str = "omega_xy_rad_s") -> dict:
    """The lowest bandwidth ``key`` whose best RMS is within ``within`` × the grid's best
    (the gains grow with it, and with them sensor-noise gain and actuator demand; for the
    PID K_p grows as ω_xy²), then the best RMS there."""
    best = min(r["rms_pos_err_last_m"] for r in ok)
    good = [r for r in ok if r["rms_pos_err_last_m"] <= within * best]
    w = min(r["design"][key] for r in good)
    return min((r for r in good if r["design"][key] == w),
               key=lambda r: r["rms_pos_err_last_m"])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks.tune_pid")
    ap.add_argument("--config", default="configs/paper.toml")
    ap.add_argument("--duration", type=float, default=600.0)
    ap.add_argument("--top", type=int, default=10)
    ap.add_argument("--out", help="write every grid point as JSON here")
    args = ap.parse_args(argv)
    designs = [d for p in itertools.product(*GRID.values()) if robust(d := Bandwidth(*p))]
    with ProcessPoolExecutor(max_workers=os.cpu_count() or 1) as ex:
        results = list(ex.map(score, designs, [args.config] * len(designs),
                              [args.duration] * len(designs)))
    ok = [r for r in results if r["saturated_last"] == 0]
    ok.sort(key=lambda r: r["rms_pos_err_last_m"])
    print(f"{len(results)} designs, {len(ok)} without saturation in the last 100 s")
    print("| ω_xy | ω_ψ | ζ_d | n_i | RMS last 100 s [m] | t_conv [s] | effort total | sat. |")
    print("|---|---|---|---|---|---|---|---|")
    for r in ok[:args.top]:
        d = r["design"]
        print(f"| {d['omega_xy_rad_s']} | {d['omega_psi_rad_s']} | {d['damping_ratio']} | "
              f"{d['integral_ratio']} | {r['rms_pos_err_last_m']:.4f} | "
              f"{r['t_converge_s']} | {r['effort_total']:.0f} | "
              f"{r['saturated_fraction']:.3f} |")
    if ok:
        pick = choose(ok)
        print("chosen:", pick["design"], f"RMS {pick['rms_pos_err_last_m']:.4f} m")
    if args.out:
        Path(args.out).write_text(json.dumps(results, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
