"""Why the adaptive law converges later than its oracle with RTK GNSS (issue 23, fourth round).

    python -m benchmarks.rtk_convergence [--duration 120] [--set KEY=VALUE ...]

With the ``rtk`` sensor class both controllers see the bridge's observer (an EKF of η, ν_r,
the current and the damping) instead of the exact state. Prints, for the constant-current
rows (paper, circle, loop6) with RTK:

1. the convergence time (below 0.1 m for good) of the adaptive law and of the oracle with
   the observer seeded as the contest seeds it (the controller's initial estimates, as the
   bridge does: the configured ones for the law, the truth for the oracle), at the
   configured estimates for both, and at the truth for both;
2. the adaptive law's convergence time as its current observer's pole schedule starts
   faster (``current_observer_start_rad_s`` = p0), with RTK and with no noise;
3. the first 30 s of the paper's RTK run: the law's v̂_c, the observer's current, the truth.

The design is ``configs/tuned/adaptive.toml`` with ``--set`` changes (numbers only). About
a minute on one core. ``--objective``: only the design's objective on the tuning cases.
docs/tuning.md (fourth round) quotes what it printed.
"""

from __future__ import annotations

import argparse
import sys

from . import fair

ROWS = ("paper", "circle", "loop6")
STARTS = (1.5, 3.0)


def _t(fig) -> str:
    return "never" if fig["t_conv_s"] is None else f"{fig['t_conv_s']:.0f} s"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks.rtk_convergence",
                                 description=__doc__.split("\n\n")[0])
    ap.add_argument("--duration", type=float, default=120.0)
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    ap.add_argument("--objective", action="store_true",
                    help="only print the design's objective J on the tuning cases "
                         "(benchmarks.tune.CASES, 2 workers)")
    args = ap.parse_args(argv)
    design = fair.tuned_design("adaptive")
    for kv in args.set:
        k, sep, v = kv.partition("=")
        if not sep or k not in design:
            print(f"rtk_convergence: --set {kv!r}: not a key of the design "
                  f"({', '.join(design)})", file=sys.stderr)
            return 2
        try:
            design[k] = float(v)
        except ValueError:
            print(f"rtk_convergence: --set {kv!r}: not a number", file=sys.stderr)
            return 2
    T = args.duration
    print(f"design: {design}")
    if args.objective:
        from concurrent.futures import ProcessPoolExecutor

        from . import tune

        with ProcessPoolExecutor(max_workers=2) as pool:
            e = tune.evaluate_all("adaptive", [design], pool, tune.HORIZON_S)[0]
        print(tune._line("adaptive", e))
        return 0
    print("\n1. convergence below 0.1 m, RTK; the observer seeded at: the controller's "
          "estimates (the contest) · the configured · the truth")
    for row in ROWS:
        cells = []
        for c in ("adaptive", "oracle"):
            figs = [fair.run(c, design, row, "rtk", duration_s=T, observer_prior=p)
                    for p in (None, "configured", "truth")]
            cells.append(f"{c} " + " · ".join(_t(f) for f in figs))
        print(f"  {row:7s}", " | ".join(cells), flush=True)
    p0 = design["current_observer_start_rad_s"]
    print(f"\n2. the adaptive law's convergence as the schedule starts faster "
          f"(p0 = {p0:g} as tuned, then {', '.join(map(str, STARTS))} rad/s)")
    for sensors in ("rtk", "none"):
        for row in ROWS:
            ts = [_t(fair.run("adaptive", {**design, "current_observer_start_rad_s": s}, row,
                              sensors, duration_s=T)) for s in (p0, *STARTS)]
            oracle = _t(fair.run("oracle", design, row, sensors, duration_s=T))
            print(f"  {row:7s} {sensors:5s} adaptive {' · '.join(ts)}   oracle {oracle}",
                  flush=True)
    print("\n3. paper, RTK, the first 30 s: t · path error · law v̂_c · observer's current "
          "(true 1.0, −1.0 m/s)")
    rows: list = []
    fair.run("adaptive", design, "paper", "rtk", duration_s=30.0, rows=rows)
    for r in rows:
        if abs(r["t"] / 3.0 - round(r["t"] / 3.0)) < 1e-6 and r["obs_vc_n"] is not None:
            print(f"  {r['t']:4.0f} s  {r['pos_err']:6.3f} m  "
                  f"({r['vc_hat_n']:+.3f}, {r['vc_hat_e']:+.3f})  "
                  f"({r['obs_vc_n']:+.3f}, {r['obs_vc_e']:+.3f})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
