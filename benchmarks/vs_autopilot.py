"""Back to back: stock ArduRover's own navigation against vesselguide, same mission and current.

``python -m benchmarks.vs_autopilot [--missions survey,loop,station] [--currents 0,0.3,0.6,1]
[--directions across,along,45] [--boats motorboat,omni] [--quick] [--out DIR]`` flies every
(boat, mission, current) of the grid twice where both sides exist: ``vesselguide sitl
--autopilot ardurover --controller autopilot`` (the firmware flies the mission in AUTO,
bridge/sitl/stock.py) and ``vesselguide sitl --autopilot ardurover`` with vesselguide's law
on the same boat. Every run is a ``vesselguide`` command (printed, and kept in the table),
so each row reproduces on its own; its CSV, summary and tlog are kept under ``--out``.

The figures come from the runs' CSVs, the same function for both sides (:func:`metrics`):
the cross-track error (distance to the nearest point of the planned path, γ tracked along
it) over the straight parts of the legs (RMS, p95, max), the time to complete (within
WP_RADIUS of the path's end, having followed it), the same over the last leg alone (where a
learning law has converged), the energy ∫ |τ·ν_r| dt (thrust times
speed through the water, summed over the body axes: a lower bound of ∫ Σ |f_i · v_i| over the
thrusters), and for station keeping the distance to the point over the last 60 s (mean,
p95); a completion flag. ``table.md`` holds the table, ``<mission>.png`` both tracks over the
path for each mission (the strongest current run of the grid).

Boats (the pieces each side needs; a side that cannot be run says why in the table):

- ``motorboat``: ArduRover's builtin motorboat (SIM_Sailboat.cpp, throttle and rudder, no
  sway), WP_SPEED 2 m/s: stock on configs/loop6.toml, vesselguide's underactuated law on
  configs/rover-motorboat-builtin.toml with its model at 2 m/s (:data:`MOTORBOAT_AT_2_M_S`).
- ``skid``: Fossen's Otter as ArduRover's skid-steer boat (configs/rover-skid-bundled.toml,
  bundled JSON physics, surge and yaw only), 1 m/s: stock, and vesselguide's underactuated
  law of issue 21 (``--controller under``, when the registry has it).
- ``omni``: the paper's vessel as ArduRover's omni boat (configs/rover-omni-bundled.toml,
  bundled JSON physics), 1 m/s. Both sides run: the stock AUTO with the firmware's stock
  tuning on the same JSON physics, and vesselguide's law through RC overrides in MANUAL,
  with the project's tuned design (configs/tuned/adaptive.toml, ``--design tuned``, the
  default) or the paper's gains (``--design paper``); docs/vs-autopilot.md says why.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import shlex
import subprocess
import sys
import time
import tomllib
from dataclasses import dataclass
from pathlib import Path
from types import SimpleNamespace

ROOT = Path(__file__).resolve().parent.parent
MISSIONS = ROOT / "configs" / "missions"
#: mission name → (file, hold at the end: station keeping)
MISSION_FILES = {"survey": ("survey3.plan", False), "loop": ("box4.csv", False),
                 "station": ("station.csv", True)}
#: the legs run north-south (survey, loop's long sides): across = from the west
DIRECTIONS = {"across": 90.0, "along": 0.0, "45": 45.0}
CURRENTS = (0.0, 0.3, 0.6, 1.0)
STATION_WINDOW_S = 60.0
WP_RADIUS_M = 3.0


@dataclass(frozen=True)
class Boat:
    name: str
    config: str            # relative to ROOT
    speed_m_s: float
    stock: tuple[str, ...] | None        # the stock run's extra arguments, None: not possible
    ours: tuple[str, ...] | None         # vesselguide's run, None: not possible
    why_not_stock: str = ""
    why_not_ours: str = ""
    ours_config: str | None = None       # vesselguide's run on another config (same boat)


#: configs/rover-motorboat-builtin.toml's model is drawn at 1 m/s; the hull's yaw damping is
#: -1 / (0.947 u) (docs/ardurover.md), so at the stock side's WP_SPEED 2 its N_r is halved,
#: its yaw inertia with it (the 0.4 s lag), its initial estimate 0.7 x, its bounds
MOTORBOAT_AT_2_M_S = (
    "--set", 'vessel.damping=[{name="X_|u|u", coefficient=-0.5, known=false}, '
             '{name="Y_v", coefficient=-20.0, known=true}, '
             '{name="N_r", coefficient=-0.528, known=false}]',
    "--set", "vessel.I_r_kg_m2=0.1056",
    "--set", 'initial.estimates.phi_hat={"X_|u|u"=-0.35, "N_r"=-0.37}',
    # the yaw loop's stable interval scales with N_r (docs/ardurover.md): the bounds halved
    "--set", 'controller.phi_hat_bounds={"X_|u|u"=[-5.0, -0.05], "N_r"=[-0.75, -0.2]}')


#: vesselguide's design on the fully-actuated boat: "tuned" is the project's tuned law
#: (configs/tuned/adaptive.toml, docs/tuning.md, the one rule every controller was tuned
#: by), "paper" the paper's own gains (K1 = 0.04: minutes to learn). See
#: docs/vs-autopilot.md for why the benchmark flies the tuned one.
DESIGNS = ("tuned", "paper")


def design_overrides(design: str) -> tuple[str, ...]:
    """The ``--set`` arguments of vesselguide's adaptive law for ``design``."""
    if design == "paper":
        return ()
    from benchmarks import fair
    out: list[str] = []
    for o in fair.adaptive_overrides(fair.tuned_design("adaptive")):
        out += ["--set", o]
    return tuple(out)


def _has_controller(name: str) -> bool:
    from controller.registry import names
    return name in names()


def boats(design: str = "tuned") -> dict[str, Boat]:
    under = _has_controller("under")
    return {
        "motorboat": Boat(
            "motorboat", "configs/loop6.toml", 2.0,
            stock=("--autopilot", "ardurover", "--controller", "autopilot"),
            ours=("--autopilot", "ardurover", "--physics", "builtin", "--controller", "under",
                  *MOTORBOAT_AT_2_M_S) if under else None,
            why_not_ours="" if under else "no surge-and-yaw law here (issue 21)",
            ours_config="configs/rover-motorboat-builtin.toml"),
        "omni": Boat(
            "omni", "configs/rover-omni-bundled.toml", 1.0,
            stock=("--autopilot", "ardurover", "--physics", "bundled", "--controller",
                   "autopilot"),
            ours=("--autopilot", "ardurover", "--physics", "bundled",
                  *design_overrides(design))),
        "skid": Boat(
            "skid", "configs/rover-skid-bundled.toml", 1.0,
            stock=("--autopilot", "ardurover", "--physics", "bundled", "--controller",
                   "autopilot"),
            ours=("--autopilot", "ardurover", "--physics", "bundled", "--controller", "under")
            if under else None,
            why_not_ours="" if under else "no surge-and-yaw law here (issue 21)"),
    }


def current_ned(speed: float, direction: str) -> tuple[float, float]:
    a = math.radians(DIRECTIONS[direction])
    return speed * math.cos(a), speed * math.sin(a)


def _mission_path(mission: str):
    from sim.config import load
    file, _ = MISSION_FILES[mission]
    cfg = load(ROOT / "configs" / "loop6.toml",
               overrides=[f'path={{type="waypoints", file="{MISSIONS / file}"}}'])
    return cfg.scenario.controller.path


def run_command(boat: Boat, side: str, mission: str, speed: float, direction: str,
                out: Path, speedup: float, duration_s: float | None = None) -> list[str]:
    """The ``vesselguide sitl`` command of one run (starts at the path's start, heading
    along its first leg; the duration covers the path at the boat's speed, plus 60 s)."""
    path = _mission_path(mission)
    p0 = path.evaluate(0.0)
    n, e = current_ned(speed, direction)
    file, hold = MISSION_FILES[mission]
    # time for the path at the boat's speed, half as much again for slow turns, 60 s more
    duration = 1.5 * path.length / boat.speed_m_s + (STATION_WINDOW_S + 60.0 if hold else 60.0)
    duration = duration if duration_s is None else duration_s
    extra = boat.stock if side == "stock" else boat.ours
    config = boat.ours_config if side != "stock" and boat.ours_config else boat.config
    return [sys.executable, "-m", "bridge.cli", "sitl", str(ROOT / config), *extra,
            "--path-from", str(MISSIONS / file),
            "--set", f'speed={{type="constant", v0_m_s={boat.speed_m_s}}}',
            "--set", f"current.north_m_s={round(n, 6):g}",
            "--set", f"current.east_m_s={round(e, 6):g}",
            "--set", f"initial.x_m={round(p0.x, 3):g}", "--set", f"initial.y_m={round(p0.y, 3):g}",
            "--set", f"initial.psi_deg={round(math.degrees(p0.psi), 3):g}",
            "--set", "controller.gamma0_m=0.0",
            # the estimates start 30 % off the truth, as in the paper's example (a wrong
            # sign throws the observer-fed law off on the omni boat: docs/vs-autopilot.md)
            "--set", f"initial.estimates.vc_hat_north_m_s={round(0.7 * n, 6):g}",
            "--set", f"initial.estimates.vc_hat_east_m_s={round(0.7 * e, 6):g}",
            "--duration", f"{duration:.0f}", "--speedup", f"{speedup:g}",
            "--out", str(out / "run.csv"), "--summary", str(out / "summary.json"),
            "--log", str(out / "run.tlog")]


def _read_rows(csv_path: Path) -> list[dict]:
    from sim.output import read_csv
    return read_csv(csv_path, omit_empty=True).rows


def metrics(rows: list[dict], mission: str) -> dict:
    """The figures of one run from its rows (either side; see the module's docstring)."""
    from bridge.sitl.stock import completion, track_gamma

    path = _mission_path(mission)
    _, hold = MISSION_FILES[mission]
    closed = bool(getattr(path, "closed", False))
    g = track_gamma(path, path.length, closed, [r["x"] for r in rows], [r["y"] for r in rows])
    xte, last_leg = [], []
    final = max(path.straights, key=lambda ab: ab[1])  # the last straight part of the path
    for r, gk in zip(rows, g, strict=True):
        p = path.evaluate(gk)
        d = math.hypot(r["x"] - p.x, r["y"] - p.y)
        gl = gk % path.length if closed else gk
        if any(a + 1.0 <= gl <= b - 1.0 for a, b in path.straights):
            xte.append(d)
            if final[0] + 1.0 <= gl <= final[1] - 1.0 and (closed or gk > g[0]):
                last_leg.append(d)
    xte.sort()
    last_leg.sort()
    out: dict = {"straight_samples": len(xte)}
    if xte:
        out.update(xte_rms_m=math.sqrt(sum(e * e for e in xte) / len(xte)),
                   xte_p95_m=xte[min(len(xte) - 1, int(0.95 * len(xte)))], xte_max_m=xte[-1])
    if last_leg:  # where a learning law has converged: the last leg alone
        out.update(last_leg_rms_m=math.sqrt(sum(e * e for e in last_leg) / len(last_leg)),
                   last_leg_p95_m=last_leg[min(len(last_leg) - 1, int(0.95 * len(last_leg)))])
    # completion: within WP_RADIUS of the end after following the path (one lap of a loop),
    # the same function as the autopilot run's summary, on the γ tracked here for both sides
    end = path.evaluate(path.length)
    along = SimpleNamespace(closed=closed, length=path.length, end=(end.x, end.y),
                            end_waypoint=path.points[0] if closed else path.points[-1])
    done, done_t = completion([dict(r, gamma=gk) for r, gk in zip(rows, g, strict=True)],
                              along, WP_RADIUS_M)
    out.update(completed=done, t_complete_s=done_t)
    dt = rows[1]["t"] - rows[0]["t"] if len(rows) > 1 else 1.0
    out["energy_J"] = sum(abs(r["tau_u"] * r["u_r"]) + abs(r["tau_v"] * r["v_r"])
                          + abs(r["tau_r"] * r["r"]) for r in rows) * dt
    if hold:
        t_end = rows[-1]["t"]
        ds = sorted(math.hypot(r["x"] - end.x, r["y"] - end.y) for r in rows
                    if r["t"] >= t_end - STATION_WINDOW_S)
        out.update(station_mean_m=sum(ds) / len(ds),
                   station_p95_m=ds[min(len(ds) - 1, int(0.95 * len(ds)))])
    return out


def _run(cmd: list[str], work: Path, timeout_s: float) -> tuple[bool, str]:
    work.mkdir(parents=True, exist_ok=True)
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    with open(work / "stdout.txt", "w") as so, open(work / "stderr.txt", "w") as se:
        try:
            p = subprocess.run(cmd, stdout=so, stderr=se, env=env, timeout=timeout_s,
                               cwd=work)
        except subprocess.TimeoutExpired:
            return False, f"timed out after {timeout_s:.0f} s"
    if p.returncode != 0:
        tail = (work / "stderr.txt").read_text().strip().splitlines()[-1:] or ["?"]
        return False, f"exit {p.returncode}: {tail[0][:120]}"
    return True, ""


def _fmt(v, spec=".2f", unit="") -> str:
    if v is None:
        return "—"
    if isinstance(v, bool):
        return "yes" if v else "**no**"
    return format(v, spec) + unit


#: the table's figures: (key of metrics(), format, unit)
COLUMNS = (("xte_rms_m", ".3f", " m"), ("xte_p95_m", ".3f", " m"), ("xte_max_m", ".3f", " m"),
           ("last_leg_rms_m", ".3f", " m"), ("last_leg_p95_m", ".3f", " m"),
           ("completed", "", ""), ("t_complete_s", ".0f", " s"), ("energy_J", ".0f", " J"),
           ("station_mean_m", ".2f", " m"), ("station_p95_m", ".2f", " m"))


def side_label(rec: dict) -> str:
    """The table's side: the omni boat's vesselguide runs say which design they flew (read
    from the run's own command, so folders of any round collect alike), and a vesselguide
    run flown with a ``[bridge] mixer_region`` other than "box" says which (recorded with
    the run since that key existed; runs of earlier rounds have none: "box")."""
    side = rec["side"]
    notes = []
    if rec.get("boat") == "omni" and side == "vesselguide" and rec.get("command"):
        notes.append("tuned" if "controller.K1=" in rec["command"] else "paper gains")
    region = rec.get("mixer_region", "box")
    if side == "vesselguide" and region != "box":
        notes.append(f"region {region}")
    return side + (f" ({', '.join(notes)})" if notes else "")


def mixer_region_of(config: str, extra: tuple[str, ...]) -> str:
    """The ``[bridge] mixer_region`` a run of ``config`` with these arguments flies."""
    for a, b in zip(extra, extra[1:], strict=False):
        if a == "--set" and b.startswith("bridge.mixer_region="):
            return b.split("=", 1)[1].strip().strip('"')
    try:
        with open(ROOT / config, "rb") as f:
            return str(tomllib.load(f).get("bridge", {}).get("mixer_region", "box"))
    except (OSError, tomllib.TOMLDecodeError):
        return "box"


def table(results: list[dict]) -> str:
    head = ("| boat | mission | current | side | XTE RMS | p95 | max | last leg RMS | p95 | "
            "complete | time | energy | station mean | p95 |\n"
            "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    lines = [head]
    for r in results:
        m = r.get("metrics") or {}
        cur = f"{r['current']:g} m/s {r['direction']}"
        if r.get("error"):
            lines.append(f"| {r['boat']} | {r['mission']} | {cur} | {side_label(r)} | "
                         f"{r['error']} |" + " |" * (len(COLUMNS) - 1))
            continue
        lines.append(
            f"| {r['boat']} | {r['mission']} | {cur} | {side_label(r)} | "
            + " | ".join(_fmt(m.get(k), spec, unit) for k, spec, unit in COLUMNS) + " |")
    return "\n".join(lines) + "\n"


def plot(results: list[dict], out: Path) -> list[Path]:
    """One figure per mission: the planned path and every side's track (strongest current)."""
    try:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return []
    made = []
    for mission in sorted({r["mission"] for r in results}):
        runs = [r for r in results if r["mission"] == mission and not r.get("error")]
        if not runs:
            continue
        top = max(r["current"] for r in runs)
        runs = [r for r in runs if r["current"] == top]
        path = _mission_path(mission)
        gs = [path.length * k / 2000 for k in range(2001)]
        pts = [path.evaluate(g) for g in gs]
        fig, ax = plt.subplots(figsize=(6, 5))
        ax.plot([p.y for p in pts], [p.x for p in pts], "k-", lw=1, label="path (planned)")
        for r in runs:
            rows = _read_rows(Path(r["dir"]) / "run.csv")
            ax.plot([q["y"] for q in rows], [q["x"] for q in rows], lw=1,
                    label=f"{r['boat']} {side_label(r)} ({top:g} m/s {r['direction']})")
        ax.set_xlabel("east [m]")
        ax.set_ylabel("north [m]")
        ax.set_aspect("equal")
        ax.legend(fontsize=7)
        ax.set_title(f"{mission}: tracks over the planned path")
        f = out / f"{mission}.png"
        fig.savefig(f, dpi=110, bbox_inches="tight")
        plt.close(fig)
        made.append(f)
    return made


def collect(dirs: list[Path], out: Path) -> int:
    """One table and the plots from the runs of several earlier ``--out`` folders."""
    results = []
    for d in dirs:
        if not (d / "results.json").exists():
            print(f"vs_autopilot: {d}: no results.json (a run still going?), skipped",
                  file=sys.stderr)
            continue
        for rec in json.loads((d / "results.json").read_text()):
            csv_path = Path(rec["dir"]) / "run.csv"
            if not rec.get("error") and csv_path.exists():
                rec["metrics"] = metrics(_read_rows(csv_path), rec["mission"])
            results.append(rec)
    order = {b: i for i, b in enumerate(("motorboat", "omni", "skid"))}
    results.sort(key=lambda r: (r["mission"], r["current"], r["direction"],
                                order.get(r["boat"], 9), r["side"]))
    out.mkdir(parents=True, exist_ok=True)
    return _write(results, out)


def _write(results: list[dict], out: Path) -> int:
    """The table (with each run's command), results.json and the plots into ``out``."""
    text = table(results)
    (out / "table.md").write_text(text + "\nCommands:\n\n" + "".join(
        f"- `{r['command']}`\n" for r in results if r.get("command")))
    (out / "results.json").write_text(json.dumps(results, indent=1))
    figs = plot(results, out)
    print(text)
    print(f"wrote {out / 'table.md'}, {out / 'results.json'}"
          + "".join(f", {f}" for f in figs))
    return 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--missions", default="survey,loop,station")
    ap.add_argument("--currents", default=",".join(f"{c:g}" for c in CURRENTS))
    ap.add_argument("--directions", default="across,along,45")
    ap.add_argument("--boats", default="motorboat,omni,skid")
    ap.add_argument("--sides", default="stock,vesselguide")
    ap.add_argument("--quick", action="store_true",
                    help="the survey in 0 and 0.6 m/s across only")
    ap.add_argument("--speedup", type=float, default=10.0)
    ap.add_argument("--duration", type=float, metavar="S",
                    help="vehicle seconds per run (default: 1.5 x the path at the boat's "
                         "speed, + 60 s)")
    ap.add_argument("--design", choices=DESIGNS, default="tuned",
                    help="vesselguide's adaptive law on the omni boat: the project's tuned "
                         "design (configs/tuned/adaptive.toml, default) or the paper's gains")
    ap.add_argument("--out", default="out/vs_autopilot")
    ap.add_argument("--collect", nargs="+", metavar="DIR",
                    help="run nothing: gather the runs of earlier --out folders (their "
                         "results.json), recompute the figures, write one table and the "
                         "plots into --out")
    args = ap.parse_args(argv)
    if args.collect:
        return collect([Path(d) for d in args.collect], Path(args.out))
    if args.quick:
        args.missions, args.currents, args.directions = "survey", "0,0.6", "across"
    try:
        missions = [m for m in args.missions.split(",") if m]
        currents = [float(c) for c in args.currents.split(",") if c]
        directions = [d for d in args.directions.split(",") if d]
        bad = [m for m in missions if m not in MISSION_FILES] + \
            [d for d in directions if d not in DIRECTIONS]
        if bad:
            raise ValueError(f"unknown: {', '.join(bad)}")
        all_boats = boats(args.design)
        chosen = [all_boats[b] for b in args.boats.split(",") if b]
    except (ValueError, KeyError) as exc:
        print(f"vs_autopilot: {exc}", file=sys.stderr)
        return 2
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    results = []
    for boat in chosen:
        for mission in missions:
            for speed in currents:
                for direction in (directions if speed > 0 else directions[:1]):
                    for side in args.sides.split(","):
                        name = f"{boat.name}-{mission}-{speed:g}-{direction}-{side}"
                        rec = {"boat": boat.name, "mission": mission, "current": speed,
                               "direction": direction if speed > 0 else "-", "side": side,
                               "dir": str(out / name)}
                        extra = boat.stock if side == "stock" else boat.ours
                        if extra is None:
                            rec["error"] = "not run: " + (boat.why_not_stock if side == "stock"
                                                          else boat.why_not_ours)
                            results.append(rec)
                            continue
                        if side != "stock":
                            rec["mixer_region"] = mixer_region_of(
                                boat.ours_config or boat.config, extra)
                        cmd = run_command(boat, side, mission, speed, direction,
                                          out / name, args.speedup, args.duration)
                        # as run from the checkout (the config and mission paths relative)
                        rec["command"] = "vesselguide " + shlex.join(cmd[3:]).replace(
                            str(ROOT) + os.sep, "")
                        t0 = time.perf_counter()
                        ok, err = _run(cmd, out / name, timeout_s=1800.0)
                        rec["wall_s"] = time.perf_counter() - t0
                        if ok:
                            rec["metrics"] = metrics(_read_rows(out / name / "run.csv"),
                                                     mission)
                        else:
                            rec["error"] = err
                        print(f"{name}: " + (err or json.dumps(
                            {k: round(v, 3) if isinstance(v, float) else v
                             for k, v in rec["metrics"].items()})), flush=True)
                        results.append(rec)
    return _write(results, out)


if __name__ == "__main__":
    raise SystemExit(main())
