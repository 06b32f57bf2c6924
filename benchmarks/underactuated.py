"""The underactuated targets (issue 21): ``python -m benchmarks.underactuated``.

For configs/paper-underactuated.toml and configs/otter.toml, constant current, 600 s in
process (sampled loop: plant RK4 100 Hz, control 20 Hz): the law ``under`` and the
underactuated ALOS baseline ``los`` with water velocity (perfect DVL), and ``under`` with
``--velocity-source observer`` on the sensors of configs/paper-gnss.toml (RTK-class GNSS
2 cm at 5 Hz, 0.2° heading, no water velocity). Prints one table row per run: RMS path
error over the last 100 s, the largest error there, the time from which the error stays
below 0.1 m, and the current estimate's error at the end. docs/underactuated.md quotes it.
Runs one process per row, two at a time (``--workers``), niced by the caller.
"""

from __future__ import annotations

import argparse
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
CONFIGS = ("configs/paper-underactuated.toml", "configs/otter.toml")
#: the sensors and observer of configs/paper-gnss.toml, as --set overrides
GNSS = ("plant.water_velocity_hz=0.0", "plant.position_std_m=0.02",
        "plant.heading_std_deg=0.2", "plant.yaw_rate_std_deg_s=0.05",
        "plant.ground_velocity_std_m_s=0.02", "plant.gnss_hz=5.0",
        "observer.position_std_m=0.05", "observer.ground_velocity_std_m_s=0.05",
        "observer.heading_std_deg=0.3", "observer.yaw_rate_std_deg_s=0.1",
        'observer.damping="estimated"')


def one(job: tuple[str, str, str | None, float]) -> dict:
    from bridge.cli.runs import run_sim

    config, controller, source, duration = job
    sets = GNSS if source == "observer" else ()
    _, _, summary = run_sim(config_path=str(ROOT / config), duration_s=duration,
                         velocity_source=source, overrides=sets, controller=controller)
    return {"config": config, "controller": controller, "source": source or "water",
            **{k: summary.get(k) for k in ("rms_pos_err_last_100s_m",
                                           "max_pos_err_last_100s_m", "t_converge_s",
                                           "vc_err_m_s", "saturated_fraction")}}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks.underactuated")
    ap.add_argument("--duration", type=float, default=600.0)
    ap.add_argument("--workers", type=int, default=2)
    args = ap.parse_args(argv)
    if not (args.duration > 0.0 and args.workers >= 1):
        print("underactuated: --duration must be > 0 and --workers ≥ 1", file=sys.stderr)
        return 2
    jobs = [(c, ctrl, src, args.duration) for c in CONFIGS
            for ctrl, src in (("under", None), ("los", None), ("under", "observer"))]
    with ProcessPoolExecutor(max_workers=args.workers) as ex:
        rows = list(ex.map(one, jobs))
    print(f"{args.duration:g} s in process, constant current, estimates 30 % off")
    print("| config | controller | ν_r from | RMS last 100 s [m] | max last 100 s [m] "
          "| converged (< 0.1 m) from [s] | v̂_c error [m/s] | saturated |")
    print("|---|---|---|---|---|---|---|---|")
    for r in rows:
        vc = "—" if r["vc_err_m_s"] is None else f"{r['vc_err_m_s']:.4f}"
        print(f"| {Path(r['config']).name} | {r['controller']} | {r['source']} | "
              f"{r['rms_pos_err_last_100s_m']:.4f} | {r['max_pos_err_last_100s_m']:.4f} | "
              f"{r['t_converge_s'] if r['t_converge_s'] is not None else 'never'} | {vc} | "
              f"{r['saturated_fraction']:.3f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
