"""A survey mission as planned: the legs path against the spline, on the shipped survey.

``python -m benchmarks.mission_shape [FILE]`` (default configs/missions/survey3.plan: three
120 m legs 30 m apart) builds both shapes of ``[path] type = "waypoints"`` and prints, for
each, the largest distance from the planned legs on the straight parts (the legs shape's
``straights``) and anywhere, the share of the path on the planned legs, the smallest turn
radius, |dp/dγ| and the cost of one ``evaluate``. Target: the straight parts within 0.05 m.
"""

from __future__ import annotations

import math
import sys
import timeit
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
ORIGIN = (38.7369, -9.1427)
TARGET_M = 0.05


def distance_to_legs(x, y, pts, closed=False):
    """The distance [m] from (x, y) to the polyline of waypoints ``pts`` (closed: back to
    the first): the planned legs, the oracle of the leg path's shape."""
    segs = list(zip(pts, pts[1:] + (pts[:1] if closed else []), strict=False))
    best = math.inf
    for (ax, ay), (bx, by) in segs:
        dx, dy = bx - ax, by - ay
        t = min(1.0, max(0.0, ((x - ax) * dx + (y - ay) * dy) / (dx * dx + dy * dy)))
        best = min(best, math.hypot(x - ax - t * dx, y - ay - t * dy))
    return best


def main(argv=None) -> int:
    from sim.wire.mission import MissionPathOptions, mission_path, read_mission_file

    args = sys.argv[1:] if argv is None else argv
    file = Path(args[0]) if args else ROOT / "configs" / "missions" / "survey3.plan"
    mission = read_mission_file(file)
    legs, _, _ = mission_path(mission, ORIGIN, MissionPathOptions(shape="legs"))
    spline, _, _ = mission_path(mission, ORIGIN, MissionPathOptions(shape="spline"))
    pts = list(legs.points)
    print(f"{file.name}: {len(pts)} waypoints, {'loop' if legs.closed else 'open'}")
    for name, path in (("legs", legs), ("spline", spline)):
        n = 8000
        gs = [path.length * k / n for k in range(n + 1)]
        d = [distance_to_legs(*path.evaluate(g)[:2], pts, legs.closed) for g in gs]
        on = [dk for g, dk in zip(gs, d, strict=True)
              if any(a <= g <= b for a, b in legs.straights)] if name == "legs" else []
        s = path.sample(n)
        kmax = float(s[:, 2].max())
        us = timeit.timeit(lambda p=path: p.evaluate(0.37 * p.length), number=5000) / 5000
        line = (f"  {name:6s} length {path.length:7.2f} m; off the legs: max {max(d):.3g} m"
                f" anywhere")
        if name == "legs":
            share = sum(b - a for a, b in legs.straights) / legs.length
            line += (f", {max(on):.2g} m on the straight parts ({100 * share:.0f} % of the "
                     f"path; target <= {TARGET_M} m: "
                     + ("met" if max(on) <= TARGET_M else "NOT met") + ")")
        line += (f"; tightest radius {1 / kmax:.1f} m; |dp/dgamma| in [{s[:, 1].min():.12f}, "
                 f"{s[:, 1].max():.12f}]; evaluate {us * 1e6:.0f} us")
        print(line)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
