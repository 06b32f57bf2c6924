"""The grid search behind :data:`controller.los.TUNED`: ``python -m benchmarks.tune_los``.

The same rule as :mod:`benchmarks.tune_pid`: each point of the grid is a 600 s sampled
run of the paper's scenario (100 Hz plant, 20 Hz control, saturation at tau_max) with
the LOS baseline, scored by the RMS path error over the last 100 s; only designs that
do not saturate during the last 100 s are ranked, and :func:`choose` takes the lowest
inner-loop bandwidth ω_v within 25 % of the best score, then the best score there.

The inner loop's damping is the controller's prior, the scenario's initial φ̂ (30 %
off the truth in the paper's configuration): the LOS baseline knows as much of the
hull as the adaptive law does when it starts. Both compensations (ILOS, ALOS) are in
the grid; ω_ψ is held at 1 rad/s (the heading error is not scored, and the PID's search
showed it hardly moves the path error). Tuned on the paper's scenario only; the circle
gets the same design. Two worker processes (the machine is shared): about 6 min on two
idle cores (216 runs of about 1.9 s each).

``--underactuated``: the same rule for the underactuated form (controller/los.py (L7),
:data:`controller.los.TUNED_UNDERACTUATED`) on configs/paper-underactuated.toml, over
:data:`GRID_UNDER` (ω_ψ searched too: the heading is its only steering), 72 runs.
"""

from __future__ import annotations

import argparse
import itertools
import json
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

from controller.los import LosDesign, LosPathFollower, tuned_los
from sim.config import load

from . import tune_pid
from .closedloop import quality, run_loop

ROOT = Path(__file__).resolve().parent.parent
#: integral gain per compensation: k_i [1/s] for ILOS, k_β [rad/(m·s)] for ALOS
INTEGRAL_GAINS = {"integral": (1.0, 3.0, 10.0), "adaptive": (3.0, 10.0, 30.0)}
GRID = {
    "lookahead_m": (0.25, 0.5, 1.0),
    "omega_along_rad_s": (1.0, 2.0, 4.0),
    "omega_v_rad_s": (2.0, 4.0, 8.0, 16.0),
    "omega_psi_rad_s": (1.0,),
}


#: the underactuated form's grid (a 2 m lookahead … 10 m: the vessel turns on its heading)
INTEGRAL_GAINS_UNDER = {"integral": (0.3, 1.0, 3.0), "adaptive": (0.03, 0.1, 0.3)}
GRID_UNDER = {
    "lookahead_m": (3.0, 5.0, 10.0),
    "omega_along_rad_s": (1.0,),
    "omega_v_rad_s": (1.0, 2.0),
    "omega_psi_rad_s": (1.0, 2.0),
}


def designs(underactuated: bool = False) -> list[LosDesign]:
    gains_of, grid = (INTEGRAL_GAINS_UNDER, GRID_UNDER) if underactuated \
        else (INTEGRAL_GAINS, GRID)
    out = []
    for comp, gains in gains_of.items():
        for k in gains:
            for la, wx, wv, wp in itertools.product(*grid.values()):
                out.append(LosDesign(comp, la, k, wx, wv, wp))
    return out


def los_for(sc, design: LosDesign) -> LosPathFollower:
    """The LOS baseline on a scenario, its inner loop on the controller's prior φ̂; its
    underactuated form on a vessel without sway actuation."""
    c = sc.controller
    return LosPathFollower(sc.model, c.path, c.speed, tuned_los(sc.model, design),
                           phi_u_nominal=sc.initial_controller_state.phi_hat,
                           underactuated=not sc.model.fully_actuated)


def score(design: LosDesign, config: str = "configs/paper.toml",
          duration_s: float = 600.0) -> dict:
    sc = load(ROOT / config).scenario
    los = los_for(sc, design)
    res = run_loop(sc, los, los.initial_state(sc.initial_controller_state.gamma),
                   duration_s=duration_s)
    q = quality(res.rows, min(100.0, duration_s / 2.0))
    t_end = res.rows[-1]["t"]
    q["saturated_last"] = sum(r["saturated"] for r in res.rows
                              if r["t"] >= t_end - min(100.0, duration_s / 2.0))
    return {"design": design._asdict(), **q}


def choose(ok: list[dict], within: float = 1.25) -> dict:
    """The PID's rule (:func:`benchmarks.tune_pid.choose`) on the inner loop's ω_v: its
    gain grows with ω_v, and with it noise gain and actuator demand."""
    return tune_pid.choose(ok, within, key="omega_v_rad_s")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks.tune_los")
    ap.add_argument("--config", default=None,
                    help="default configs/paper.toml (configs/paper-underactuated.toml "
                         "with --underactuated)")
    ap.add_argument("--underactuated", action="store_true",
                    help="tune the underactuated form (L7) over GRID_UNDER")
    ap.add_argument("--duration", type=float, default=600.0)
    ap.add_argument("--top", type=int, default=12)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out", help="write every grid point as JSON here")
    args = ap.parse_args(argv)
    if not (args.duration > 0.0 and args.workers >= 1):
        print("tune_los: --duration must be > 0 and --workers ≥ 1", file=sys.stderr)
        return 2
    if args.config is None:
        args.config = "configs/paper-underactuated.toml" if args.underactuated \
            else "configs/paper.toml"
    ds = designs(args.underactuated)
    t0 = time.monotonic()
    with ProcessPoolExecutor(max_workers=args.workers) as ex:
        results = list(ex.map(score, ds, [args.config] * len(ds),
                              [args.duration] * len(ds), chunksize=4))
    wall = time.monotonic() - t0
    ok = [r for r in results if r["saturated_last"] == 0]
    ok.sort(key=lambda r: r["rms_pos_err_last_m"])
    print(f"{len(results)} designs in {wall:.0f} s on {args.workers} workers, "
          f"{len(ok)} without saturation in the last 100 s")
    print("| comp. | Δ [m] | k_i / k_β | ω_x | ω_v | ω_ψ | RMS last 100 s [m] | max [m] "
          "| t_conv [s] | effort total | sat. |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for r in ok[:args.top]:
        d = r["design"]
        print(f"| {d['compensation']} | {d['lookahead_m']} | {d['integral_gain']} | "
              f"{d['omega_along_rad_s']} | {d['omega_v_rad_s']} | {d['omega_psi_rad_s']} | "
              f"{r['rms_pos_err_last_m']:.4f} | {r['max_pos_err_last_m']:.4f} | "
              f"{r['t_converge_s']} | {r['effort_total']:.0f} | "
              f"{r['saturated_fraction']:.3f} |")
    for comp in (INTEGRAL_GAINS_UNDER if args.underactuated else INTEGRAL_GAINS):
        mine = [r for r in ok if r["design"]["compensation"] == comp]
        if mine:
            b = mine[0]
            print(f"best {comp}: {b['design']} RMS {b['rms_pos_err_last_m']:.4f} m; "
                  f"rule applied within {comp}: {choose(mine)['design']} "
                  f"RMS {choose(mine)['rms_pos_err_last_m']:.4f} m")
    if ok:
        pick = choose(ok)
        print("chosen:", pick["design"], f"RMS {pick['rms_pos_err_last_m']:.4f} m")
    if args.out:
        Path(args.out).write_text(json.dumps(results, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
