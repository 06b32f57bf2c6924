"""GNSS-only operation: the observer velocity source against water velocity and the ground
formula, with sensor noise and with currents that vary in time (issue 11's targets).

    python -m benchmarks.observer [--quick] [--jobs N] [--out JSON]

Every run is the in-process sampled loop through the simulated sensors
(``sim.observed.run_observed``: plant 100 Hz, control 20 Hz, the bridge's own
estimator code) except the first row of each scenario, the plain sampled loop on exact
states (``sim.runner``). Prints one table per scenario: RMS and largest path error over
the last 100 s, the controller's v̂_c error and the observer's at the end (against the
true current at that instant), wall time.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import replace
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
CONFIGS = {"paper": ROOT / "configs" / "paper.toml", "circle": ROOT / "configs" / "circle.toml"}

#: sensor classes: noise of each quantity (standard deviations), GNSS rate; the observer is
#: told the same numbers
NOISE = {
    "none": dict(position_std_m=0.0, heading_std_deg=0.0, yaw_rate_std_deg_s=0.0,
                 ground_velocity_std_m_s=0.0, water_velocity_std_m_s=0.0, gnss_hz=20.0),
    "rtk": dict(position_std_m=0.02, heading_std_deg=0.2, yaw_rate_std_deg_s=0.05,
                ground_velocity_std_m_s=0.02, water_velocity_std_m_s=0.01, gnss_hz=10.0),
    "standard": dict(position_std_m=0.5, heading_std_deg=0.5, yaw_rate_std_deg_s=0.1,
                     ground_velocity_std_m_s=0.1, water_velocity_std_m_s=0.02, gnss_hz=5.0),
}


def _case(scenario: str, label: str, source: str, *, noise: str = "none",
          current: str = "constant", controller: str = "adaptive", duration_s: float,
          latency_s: float = 0.0) -> dict:
    return dict(scenario=scenario, label=label, source=source, noise=noise, current=current,
                controller=controller, duration_s=duration_s, latency_s=latency_s)


def cases(quick: bool, varying_s: float | None = None) -> list[dict]:
    T = 200.0 if quick else 600.0
    Tv = varying_s or (300.0 if quick else 1200.0)
    out = []
    for sc in CONFIGS:
        out += [
            _case(sc, "water, exact state (sim.runner)", "exact", duration_s=T),
            _case(sc, "observer, no noise", "observer", duration_s=T),
            _case(sc, "ground formula, no noise", "ground", duration_s=T),
            _case(sc, "observer, no noise, GNSS 1 Hz, 200 ms late", "observer",
                  duration_s=T, latency_s=0.2),
            _case(sc, "observer, RTK (2 cm, 0.2 deg, 10 Hz)", "observer", noise="rtk",
                  duration_s=T),
            _case(sc, "water, RTK noise", "water", noise="rtk", duration_s=T),
            _case(sc, "observer, standard GNSS (0.5 m, 5 Hz)", "observer", noise="standard",
                  duration_s=T),
            _case(sc, "water, standard GNSS noise", "water", noise="standard", duration_s=T),
        ]
        for cur, what in (("drift", "drift 0.02 m/s per min"),
                          ("tidal", "tidal rotation 90 deg per 30 min")):
            for ctl in ("adaptive", "oracle", "pid"):
                out.append(_case(sc, f"{what}: {ctl}, observer", "observer", current=cur,
                                 controller=ctl, duration_s=Tv))
            out.append(_case(sc, f"{what}: adaptive, water", "water", current=cur,
                             duration_s=Tv))
    return out


def run_case(c: dict) -> dict:
    from controller.observer import ObserverTuning
    from controller.registry import build
    from sim.config import load
    from sim.current import DriftingCurrent, TidalCurrent
    from sim.estimation import EstimatorSettings
    from sim.observed import GnssModel, run_observed
    from sim.runner import run
    from sim.sensors import SensorNoise

    sc = load(CONFIGS[c["scenario"]]).scenario
    vc0 = sc.current_ned
    if c["current"] == "drift":
        sc = replace(sc, current_model=DriftingCurrent(vc0[0], vc0[1],
                                                       speed_rate_m_s2=0.02 / 60.0,
                                                       duration_s=c["duration_s"]))
    elif c["current"] == "tidal":  # 90 deg per 30 min: one rotation per 2 h
        sc = replace(sc, current_model=TidalCurrent(vc0[0], vc0[1], period_s=7200.0))
    ctrl = build(c["controller"], sc)  # controller/registry.py
    n = NOISE[c["noise"]]
    t0 = time.perf_counter()
    if c["source"] == "exact":
        res = run(sc, duration_s=c["duration_s"], controller=ctrl)
        est = None
    else:
        noise = SensorNoise(position_std_m=n["position_std_m"],
                            heading_std_rad=math.radians(n["heading_std_deg"]),
                            yaw_rate_std_rad_s=math.radians(n["yaw_rate_std_deg_s"]),
                            water_velocity_std_m_s=n["water_velocity_std_m_s"],
                            ground_velocity_std_m_s=n["ground_velocity_std_m_s"])
        floor = ObserverTuning()  # the filter is told the sensors' noise (with a floor)
        tuning = replace(
            floor,
            position_std_m=max(floor.position_std_m, n["position_std_m"]),
            ground_velocity_std_m_s=max(floor.ground_velocity_std_m_s,
                                        n["ground_velocity_std_m_s"]),
            heading_std_rad=max(floor.heading_std_rad, math.radians(n["heading_std_deg"])),
            yaw_rate_std_rad_s=max(floor.yaw_rate_std_rad_s,
                                   math.radians(n["yaw_rate_std_deg_s"])))
        gnss_hz = 1.0 if c["latency_s"] else n["gnss_hz"]
        res = run_observed(sc, source=c["source"], noise=noise,
                           gnss=GnssModel(rate_hz=gnss_hz, latency_s=c["latency_s"],
                                          quantised=True),
                           estimator=EstimatorSettings(tuning=tuning),
                           duration_s=c["duration_s"], controller=ctrl)
        est = getattr(res, "estimator", None)
    wall = time.perf_counter() - t0
    rows = res.rows
    t_end = rows[-1]["t"]
    late = [r["pos_err"] for r in rows if r["t"] >= t_end - 100.0 - 1e-9]
    settled = [r["pos_err"] for r in rows if r["t"] >= min(300.0, t_end / 2)]
    vc = sc.plant.current_at(t_end)
    last = rows[-1]

    def err(n_key, e_key):
        a, b = last.get(n_key), last.get(e_key)
        if a is None or b is None or (isinstance(a, float) and math.isnan(a)):
            return None
        return math.hypot(a - vc[0], b - vc[1])

    return {**c, "rms_last_100s_m": math.sqrt(sum(e * e for e in late) / len(late)),
            "max_last_100s_m": max(late), "max_after_settling_m": max(settled),
            "vc_hat_err_m_s": err("vc_hat_n", "vc_hat_e"),
            "observer_vc_err_m_s": err("obs_vc_n", "obs_vc_e"),
            "observer": est.counters() if est is not None else None, "wall_s": wall}


def _fmt(v, nd=4):
    return "—" if v is None else f"{v:.{nd}f}"


def table(results: list[dict]) -> str:
    lines = []
    for sc in CONFIGS:
        rs = [r for r in results if r["scenario"] == sc]
        if not rs:
            continue
        lines += [f"\n{sc} ({CONFIGS[sc].name})", "",
                  "| run | duration | RMS last 100 s | max last 100 s | max after 300 s "
                  "| v̂_c error (controller) | v̂_c error (observer) | wall |",
                  "|---|---:|---:|---:|---:|---:|---:|---:|"]
        for r in rs:
            lines.append(f"| {r['label']} | {r['duration_s']:.0f} s | "
                         f"{_fmt(r['rms_last_100s_m'])} m | {_fmt(r['max_last_100s_m'])} m | "
                         f"{_fmt(r['max_after_settling_m'])} m | "
                         f"{_fmt(r['vc_hat_err_m_s'])} m/s | "
                         f"{_fmt(r['observer_vc_err_m_s'])} m/s | {r['wall_s']:.0f} s |")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks.observer", description=__doc__)
    ap.add_argument("--quick", action="store_true", help="short runs (200 s / 300 s)")
    ap.add_argument("--jobs", type=int, default=2, help="processes (default 2)")
    ap.add_argument("--only", help="run only cases whose label contains this text")
    ap.add_argument("--scenario", choices=tuple(CONFIGS), help="one scenario only")
    ap.add_argument("--varying-duration", type=float, metavar="S",
                    help="length of the drifting/tidal runs (default 1200 s, quick 300 s)")
    ap.add_argument("--out", help="also write the results as JSON here")
    args = ap.parse_args(argv)
    cs = [c for c in cases(args.quick, args.varying_duration)
          if (args.only is None or args.only in c["label"])
          and (args.scenario is None or c["scenario"] == args.scenario)]
    results: list[dict | None] = [None] * len(cs)
    with ProcessPoolExecutor(max_workers=max(1, args.jobs)) as pool:
        futures = {pool.submit(run_case, c): i for i, c in enumerate(cs)}
        for fut in as_completed(futures):
            i = futures[fut]
            try:
                r = fut.result()
            except Exception as exc:  # one failed case must not lose the others
                print(f"failed: {cs[i]['scenario']}: {cs[i]['label']}: {exc!r}",
                      file=sys.stderr, flush=True)
                continue
            results[i] = r
            print(f"done: {r['scenario']}: {r['label']} ({r['wall_s']:.0f} s)", file=sys.stderr,
                  flush=True)
            if args.out:  # as they come, so an interrupted run keeps what it had
                Path(args.out).write_text(json.dumps([x for x in results if x], indent=1))
    results = [r for r in results if r is not None]
    print(table(results))
    if args.out:
        Path(args.out).write_text(json.dumps(results, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
