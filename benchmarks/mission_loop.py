"""The six-waypoint loop mission in the paper's current, lockstep SITL: RMS over the last lap.

``python -m benchmarks.mission_loop [--from-vehicle]`` runs ``configs/loop6.toml`` (1200 s,
about 2.5 laps of 234.5 m) and prints the RMS and largest path error over the last lap
(the last ``length`` of γ), computed from the bridge's own state log: the distance from
the true position to η_d(γ) of the path the bridge followed. ``--from-vehicle`` has the
bridge download the mission from the plant (``--path-from mission``) instead of reading
the file; its waypoints then carry the wire's 1e-7 deg rounding, so its path differs from
the file's by about a centimetre.
"""

from __future__ import annotations

import argparse
import math
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
CONFIG = ROOT / "configs" / "loop6.toml"
TARGET_M = 0.05


def last_lap(work: Path, length_m: float) -> tuple[float, float, int]:
    from sim.output import read_csv

    rows = read_csv(work / "states.csv").rows
    g_end = rows[-1]["gamma"]
    lap = [r["pos_err"] for r in rows if r["gamma"] >= g_end - length_m]
    return math.sqrt(sum(e * e for e in lap) / len(lap)), max(lap), len(lap)


def main(argv=None) -> int:
    from bridge.sitl.bundled import run_sitl
    from sim.config import load

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--from-vehicle", action="store_true")
    args = ap.parse_args(argv)
    cfg = load(CONFIG)
    length = cfg.scenario.controller.path.length
    with tempfile.TemporaryDirectory() as d:
        over = ('gcs.path_from="mission"',) if args.from_vehicle else ()
        res = run_sitl(config=cfg, config_path=str(CONFIG), overrides=over, work_dir=d,
                       tlog_path=str(Path(d) / "run.tlog"), log=lambda line: None)
        rms, worst, n = last_lap(Path(d), length)
    src = "downloaded from the plant" if args.from_vehicle else "read from the file"
    print(f"loop6 mission ({src}), lockstep SITL 1200 s, {res.wall_s:.1f} s wall: "
          f"last lap ({n} steps) RMS {rms:.4f} m, max {worst:.4f} m; target <= {TARGET_M} m: "
          + ("met" if rms <= TARGET_M else "NOT met"))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
