"""The benchmark suite: speed figures with targets, and control quality against baselines.

``python -m benchmarks [--quick] [--out JSON]`` runs everything in
sequence (never two measurements at once: the machine has two cores), prints the
tables (Markdown) and writes the JSON. :func:`run` is the keyword-only entry point,
:func:`main` the thin command line.

Issue 24's figures are also printed as ratios against anchors measured in the same run
(:func:`ratio_table`): the plant step against the supply-vessel step of the Python Vehicle
Simulator (:mod:`benchmarks.anchors`), the campaign against one whole-process
``vesselguide sim``, and the MAVLink loop's lockstep and replay ratios from
``benchmarks.perf_link.measure(quick=...)`` when that module exists (imported lazily; a
line says so when it is absent). That function returns a mapping, one entry per figure:
``{"label", "ours", "anchor", "ratio", "goal", "met", "unit"}`` (missing keys print as
blanks; any other value is printed as it is).
"""

from __future__ import annotations

import argparse
import dataclasses
import importlib
import importlib.util
import json
import math
import os
import sys
import tempfile
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

from controller.baselines import TUNED
from controller.los import TUNED as LOS_TUNED
from controller.registry import build, names
from sim.config import load
from sim.output import replace_between

from . import anchors, inprocess, latency, mavlink_runs
from .campaign import timed_campaign
from .closedloop import quality, run_loop
from .stats import Figure, Target, machine, now_iso, percentile, source_revision, versions

ROOT = Path(__file__).resolve().parent.parent
PAPER = ROOT / "configs" / "paper.toml"
CIRCLE = ROOT / "configs" / "circle.toml"
DEFAULT_OUT = ROOT / "benchmarks" / "results.json"  # a full run: the figures of the docs
QUICK_OUT = Path("out") / "bench-quick.json"  # a quick run: a check, never the tracked file
#: A full run also rewrites the part of this page between the two markers (docs/results.md).
PAGE = ROOT / "docs" / "results.md"
PAGE_BEGIN = "<!-- vesselguide bench: begin (generated; edit benchmarks/suite.py) -->"
PAGE_END = "<!-- vesselguide bench: end -->"
#: ... and this one, issue 24's ratios alone (also ``--ratios --write-results``).
RATIOS_BEGIN = "<!-- vesselguide bench --ratios: begin (generated; edit benchmarks/suite.py) -->"
RATIOS_END = "<!-- vesselguide bench --ratios: end -->"
RATIOS_OUT = Path("out") / "bench-ratios.json"  # --ratios: never the tracked file

#: Every figure the suite produces, in the order printed.
FIGURES = (
    "controller_step_median_us", "controller_step_p99_us", "plant_step_us",
    "closed_loop_plant_steps_per_s", "sampled_run_wall_s", "sampled_run_realtime_factor",
    "sitl_wall_s", "sitl_round_trips_per_s", "sitl_realtime_factor",
    "latency_p50_ms", "latency_p99_ms", "latency_max_ms", "replay_messages_per_s",
    "sitl_peak_rss_mb", "replay_peak_rss_mb", "bridge_peak_rss_mb",
    "pvs_supply_step_us", "plant_step_vs_pvs_ratio", "sim_process_wall_s",
    "campaign_wall_s", "campaign_10k_600s_wall_s", "campaign_speedup_vs_sim",
)
#: issue 24's goals
CONTROLLER_STEP_GOAL_US = 10.0
PLANT_VS_PVS_GOAL = 2.0
CAMPAIGN_10K_GOAL_S = 60.0
CAMPAIGN_WORKERS = 2
CONTROLLERS = ("adaptive", "oracle", "wrong_fixed", "pid", "los", "under")
CONTROLLER_LABELS = {
    "adaptive": "(a) adaptive (paper)",
    "oracle": "(b) backstepping, true v_c and φ (no adaptation)",
    "wrong_fixed": "(c) backstepping, 30 %-wrong v_c and φ (no adaptation)",
    "pid": "(d) PID tracking of the moving point",
    "los": ("(e) ILOS path following, surge/sway/heading loops on the prior φ̂"
            if LOS_TUNED.compensation == "integral" else
            "(e) ALOS path following, surge/sway/heading loops on the prior φ̂"),
    "under": "(f) the underactuated adaptive law, its sway force unused (docs/underactuated.md)",
}


@dataclass(frozen=True)
class Sizes:
    """How much of everything: ``QUICK`` well under a minute, ``FULL`` a few minutes."""

    pairs: int               # (state, measurement) pairs for the per-step timings
    pairs_duration_s: float  # spread over a run this long
    step_repeats: int
    sampled_duration_s: float
    sampled_repeats: int
    sitl_duration_s: float
    sitl_repeats: int
    latency_samples: int     # per session, after warm-up
    latency_sessions: int
    replay_repeats: int
    memory_sitl_duration_s: float
    quality_duration_s: float
    campaign_runs: int = 10000       # of the benchmark campaign (benchmarks.campaign.SPEC)
    campaign_duration_s: float = 600.0  # each, and the whole-process sim's
    campaign_chunk: int = 2500       # runs per chunk (benchmarks.campaign's default)
    sim_repeats: int = 3             # of the whole-process sim (the campaign's anchor)


FULL = Sizes(pairs=1000, pairs_duration_s=600.0, step_repeats=7, sampled_duration_s=600.0,
             sampled_repeats=5, sitl_duration_s=600.0, sitl_repeats=3, latency_samples=1000,
             latency_sessions=3, replay_repeats=3, memory_sitl_duration_s=600.0,
             quality_duration_s=600.0)
QUICK = Sizes(pairs=1000, pairs_duration_s=60.0, step_repeats=3, sampled_duration_s=60.0,
              sampled_repeats=2, sitl_duration_s=60.0, sitl_repeats=1, latency_samples=200,
              latency_sessions=1, replay_repeats=2, memory_sitl_duration_s=20.0,
              quality_duration_s=60.0, campaign_runs=1000, campaign_duration_s=30.0,
              campaign_chunk=500, sim_repeats=1)
LATENCY_WARMUP = 20


def _per_600(base: float, duration_s: float) -> float:
    return base * duration_s / 600.0


# ---- control quality -----------------------------------------------------------------


def quality_tables(duration_s: float, log: Callable[[str], None]) -> dict:
    """(a)–(e) on the paper's scenario and on the circle, same loop, same metrics.

    The error window is the last 100 s (the last half of a shorter, quick run)."""
    window = min(100.0, duration_s / 2.0)
    out = {}
    for name, path in (("paper", PAPER), ("circle", CIRCLE)):
        sc = load(path).scenario
        # the registry's controllers (controller/registry.py); its "fixed" (the adaptive
        # law with adaptation off from the config's 30 %-wrong estimates) is row (c)
        runs = {name: build(name, sc) for name in names()}
        runs["wrong_fixed"] = runs.pop("fixed")
        order = [k for k in CONTROLLER_LABELS if k in runs]  # the table's order, then
        runs = {k: runs[k] for k in order + sorted(set(runs) - set(order))}  # the rest
        table = {}
        for key, c in runs.items():
            res = run_loop(sc, c, c.initial_state(), duration_s=duration_s)
            table[key] = {"label": CONTROLLER_LABELS.get(key, key), **quality(res.rows, window)}
        out[name] = {"config": str(path.relative_to(ROOT)), "duration_s": duration_s,
                     "window_s": window, "controllers": table}
        log(f"quality: {name} done")
    out["pid_design"] = TUNED._asdict()
    out["los_design"] = LOS_TUNED._asdict()
    return out


# ---- the MAVLink loop's ratios (benchmarks/perf_link.py, when present) ------------------


def link_figures(z: Sizes, quick: bool, log: Callable[[str], None]) -> tuple[dict, dict]:
    """``benchmarks.perf_link.measure`` at the SITL duration and latency samples of ``z``:
    (its rows for :func:`ratio_table`, its raw figures), or ``({"absent": why}, {})``
    without the module."""
    if importlib.util.find_spec(f"{__package__}.perf_link") is None:
        why = "benchmarks/perf_link.py absent: the lockstep and replay ratios are not measured"
        log(why)
        return {"absent": why}, {}
    mod = importlib.import_module(f"{__package__}.perf_link")
    raw = mod.measure(quick=quick, duration_s=z.sitl_duration_s,
                      latency_samples=z.latency_samples, log=log)
    log("MAVLink loop ratios done")
    return mod.rows(raw), dict(raw)


def step_figures(z: Sizes, sc, cpairs, ppairs, log: Callable[[str], None]) -> list[Figure]:
    """The controller's and the plant's step, and the plant's anchor (issue 24)."""
    dt_c = 1.0 / sc.control_rate_hz
    dt_p = dt_c / sc.plant_steps_per_control
    figs: list[Figure] = []
    # the step as the runner calls it: the registry's Controller (controller/registry.py)
    med, p99 = inprocess.time_controller_step(build("adaptive", sc), cpairs, dt_c,
                                              z.step_repeats)
    g = CONTROLLER_STEP_GOAL_US
    figs.append(Figure("controller_step_median_us", "controller step (median)", "µs", med,
                       Target("<=", g, f"≤ {g:g} µs"), {"pairs": len(cpairs)}))
    figs.append(Figure("controller_step_p99_us", "controller step (p99)", "µs", p99,
                       None, {"pairs": len(cpairs)}))
    plant_us = inprocess.time_plant_step(sc.plant, ppairs, dt_p, z.step_repeats)
    figs.append(Figure("plant_step_us", "plant RK4 step (median)", "µs", plant_us,
                       None, {"pairs": len(ppairs)}))
    # the plant step's anchor: the Python Vehicle Simulator's supply-vessel Euler step,
    # timed the same way right after it (benchmarks/anchors.py)
    pvs_us = anchors.time_supply_step(z.pairs, z.step_repeats)
    figs.append(Figure("pvs_supply_step_us", "anchor: Python Vehicle Simulator supply-vessel "
                       "Euler step (median)", "µs", pvs_us, None, {"steps": z.pairs}))
    g = PLANT_VS_PVS_GOAL
    figs.append(Figure("plant_step_vs_pvs_ratio", "plant RK4 steps/s ÷ supply-vessel Euler "
                       "steps/s", "×", [a / b for a, b in zip(pvs_us, plant_us, strict=True)],
                       Target(">=", g, f"≥ {g:g}×"), {}))
    log("per-step timings done")
    return figs


def campaign_figures(z: Sizes, log: Callable[[str], None]) -> list[Figure]:
    """The campaign's engine against one whole-process ``vesselguide sim`` (issue 24)."""
    figs: list[Figure] = []
    Dc, R = z.campaign_duration_s, z.campaign_runs
    sim_walls = anchors.sim_process_wall(PAPER, Dc, z.sim_repeats)
    figs.append(Figure("sim_process_wall_s", f"anchor: one whole-process vesselguide sim, "
                       f"{Dc:g} s", "s", sim_walls, None, {"duration_s": Dc}))
    camp = timed_campaign(R, Dc, CAMPAIGN_WORKERS, chunk_size=z.campaign_chunk)
    if camp["ok_runs"] != R:
        raise RuntimeError(f"benchmark campaign: {camp['ok_runs']} of {R} runs ok")
    from sim import batch_kernel  # numba's law and plant ([fast]) or numpy's, as the workers chose
    kernel = "numba" if batch_kernel.enabled() else "numpy"
    ctx = {"runs": R, "duration_s": Dc, "workers": CAMPAIGN_WORKERS, "cpu_s": camp["cpu_s"],
           "engines": camp["engines"], "plant_kernel": kernel}
    figs.append(Figure("campaign_wall_s", f"campaign, {R} × {Dc:g} s on {CAMPAIGN_WORKERS} "
                       "workers", "s", [camp["wall_s"]], None, ctx))
    # a full run measures issue 24's campaign itself (scale 1); a quick one scales its
    # smaller campaign by run-seconds, which weighs start-up and set-up 600/D times more
    scale = 10000 * 600.0 / (R * Dc)
    g = CAMPAIGN_10K_GOAL_S
    label = "campaign, 10 000 × 600 s" + ("" if scale == 1.0 else " (extrapolated from it)")
    figs.append(Figure("campaign_10k_600s_wall_s", label, "s", [camp["wall_s"] * scale],
                       Target("<=", g, f"≤ {g:g} s"), {**ctx, "scale": scale}))
    sim_med = sorted(sim_walls)[len(sim_walls) // 2]
    figs.append(Figure("campaign_speedup_vs_sim", "one whole-process sim ÷ campaign wall per "
                       "run", "×", [sim_med / (camp["wall_s"] / R)], None, ctx))
    log("campaign done")
    return figs


# ---- the suite -------------------------------------------------------------------------


def run(*, quick: bool = False, out: str | Path | None = DEFAULT_OUT,
        log: Callable[[str], None] = lambda line: print(line, file=sys.stderr, flush=True),
        sizes: Sizes | None = None) -> dict:
    """Run every benchmark; return the results (and write them to ``out`` unless None).

    ``sizes`` replaces ``QUICK``/``FULL`` (the test suite checks the figures' form on
    smaller runs still)."""
    z = sizes or (QUICK if quick else FULL)
    load_start = os.getloadavg()
    cfg = load(PAPER)
    sc = cfg.scenario
    figs: list[Figure] = []

    # 1, 2: per-step timings on states of the paper's trajectory
    log(f"collecting {z.pairs} states from a {z.pairs_duration_s:g} s sampled run")
    cpairs, ppairs, traj = inprocess.trajectory_pairs(sc, duration_s=z.pairs_duration_s,
                                                      n_pairs=z.pairs)
    figs += step_figures(z, sc, cpairs, ppairs, log)

    # 2, 3: sampled in-process runs
    D = z.sampled_duration_s
    walls, plant_steps = inprocess.time_sampled_runs(sc, duration_s=D, repeats=z.sampled_repeats)
    ctx = {"duration_s": D, "plant_steps": plant_steps}
    figs.append(Figure("closed_loop_plant_steps_per_s", "closed loop in process", "plant steps/s",
                       [plant_steps / w for w in walls], Target(">=", 20000.0, "≥ 20 000 /s"),
                       ctx))
    figs.append(Figure("sampled_run_wall_s", f"sampled run, {D:g} s simulated", "s", walls,
                       Target("<=", _per_600(2.0, D), f"≤ {_per_600(2.0, D):g} s "
                                                      "(2 s per 600 s)"), ctx))
    figs.append(Figure("sampled_run_realtime_factor", "sampled run, real-time factor", "×",
                       [D / w for w in walls], Target(">=", 300.0, "≥ 300× (2 s per 600 s)"),
                       ctx))
    log("sampled runs done")

    with tempfile.TemporaryDirectory(prefix="vesselguide-bench-") as tmp:
        # 4: lockstep SITL
        Ds = z.sitl_duration_s
        tlog = str(Path(tmp) / "sitl.tlog")
        walls, steps, tlog = mavlink_runs.time_sitl(cfg, PAPER, duration_s=Ds,
                                                   repeats=z.sitl_repeats, tlog_path=tlog)
        ctx = {"duration_s": Ds, "encoder": mavlink_runs.ENCODER, "steps": steps}
        figs.append(Figure("sitl_wall_s", f"lockstep SITL, {Ds:g} s simulated", "s", walls,
                           Target("<=", _per_600(10.0, Ds), f"≤ {_per_600(10.0, Ds):g} s "
                                                            "(10 s per 600 s)"), ctx))
        figs.append(Figure("sitl_round_trips_per_s", "lockstep SITL round trips", "steps/s",
                           [s / w for s, w in zip(steps, walls, strict=True)], None, ctx))
        figs.append(Figure("sitl_realtime_factor", "lockstep SITL, real-time factor", "×",
                           [Ds / w for w in walls], Target(">=", 60.0, "≥ 60×"), ctx))
        log("SITL done")

        # 5: realtime bridge latency
        n_states = LATENCY_WARMUP + z.latency_samples
        states = traj.plant_states[:n_states]
        while len(states) < n_states:  # a short trajectory: go round it again
            states = states + traj.plant_states[:n_states - len(states)]
        p50s, p99s, maxs, pooled, missed, rss = [], [], [], [], 0, []
        for _ in range(z.latency_sessions):
            res = latency.measure(config_path=PAPER, states=states, current=sc.current_ned,
                                  rate_hz=sc.control_rate_hz, warmup=LATENCY_WARMUP, log=log)
            if not res.latencies_ms:
                raise RuntimeError(f"no latency samples; bridge said {res.bridge_stderr_tail}")
            p50s.append(percentile(res.latencies_ms, 50))
            p99s.append(percentile(res.latencies_ms, 99))
            maxs.append(max(res.latencies_ms))
            pooled += res.latencies_ms
            missed += res.missed
            if res.bridge_maxrss_mb is not None:
                rss.append(res.bridge_maxrss_mb)
        ctx = {"samples_per_session": z.latency_samples, "sessions": z.latency_sessions,
               "samples": len(pooled), "missed": missed, "rate_hz": sc.control_rate_hz,
               "pooled_p50": percentile(pooled, 50), "pooled_p99": percentile(pooled, 99),
               "pooled_max": max(pooled)}
        figs.append(Figure("latency_p50_ms", "realtime latency p50", "ms", p50s, None, ctx))
        figs.append(Figure("latency_p99_ms", "realtime latency p99", "ms", p99s,
                           Target("<=", 2.0, "≤ 2 ms"), ctx))
        figs.append(Figure("latency_max_ms", "realtime latency max", "ms", maxs, None, ctx))
        figs.append(Figure("bridge_peak_rss_mb", "peak RSS, bridge daemon (latency run)", "MB",
                           rss, None, {"seconds": n_states / sc.control_rate_hz}))
        log("latency done")

        # 6: replay throughput, on the SITL log
        walls, n_msgs = mavlink_runs.time_replay(cfg, tlog, repeats=z.replay_repeats)
        figs.append(Figure("replay_messages_per_s", f"replay of a {Ds:g} s SITL log",
                           "messages/s", [n_msgs / w for w in walls],
                           Target(">=", 50000.0, "≥ 50 000 /s"),
                           {"messages": n_msgs, "log_s": Ds, "wall_s": walls}))
        log("replay done")

        # 7: peak memory of the CLI's sitl and replay, as child processes
        Dm = z.memory_sitl_duration_s
        figs.append(Figure("sitl_peak_rss_mb", f"peak RSS, vesselguide sitl ({Dm:g} s)", "MB",
                           [mavlink_runs.memory_sitl(PAPER, duration_s=Dm, work=tmp)], None,
                           {"duration_s": Dm, "note": "largest of orchestrator, plant, bridge"}))
        figs.append(Figure("replay_peak_rss_mb", f"peak RSS, vesselguide replay ({Ds:g} s log)",
                           "MB", [mavlink_runs.memory_replay(PAPER, tlog, work=tmp)], None,
                           {"log_s": Ds}))
        log("memory done")

    figs += campaign_figures(z, log)

    link, link_raw = link_figures(z, quick, log)
    qual = quality_tables(z.quality_duration_s, log)
    results = {
        "machine": {**machine(), "loadavg_1_5_15_start": load_start,
                    "loadavg_1_5_15_end": os.getloadavg()},
        **versions(),
        "date": now_iso(),
        "source": source_revision(ROOT),
        "quick": quick,
        "sizes": z.__dict__,
        "figures": {f.key: f.summary() for f in figs},
        "link": link,
        "link_figures": link_raw,
        "quality": qual,
    }
    missing = set(FIGURES) - set(results["figures"])
    if missing:
        raise RuntimeError(f"figures not produced: {sorted(missing)}")
    results["markdown"] = {"speed": speed_table(results), "ratios": ratio_table(results),
                           "quality_paper": quality_table(results, "paper"),
                           "quality_circle": quality_table(results, "circle")}
    if out is not None:
        Path(out).parent.mkdir(parents=True, exist_ok=True)
        Path(out).write_text(json.dumps(results, indent=2, ensure_ascii=False) + "\n",
                             encoding="utf-8")
    return results


def run_ratios(*, quick: bool = False, campaign_runs: int | None = None,
               out: str | Path | None = None,
               log: Callable[[str], None] = lambda line: print(line, file=sys.stderr,
                                                               flush=True)) -> dict:
    """Issue 24's figures only (:func:`ratio_table`): the steps and the plant's anchor, the
    campaign against one whole-process sim, and ``benchmarks.perf_link``'s lockstep,
    replay, RSS and latency figures, at the sizes of ``QUICK``/``FULL``. ``campaign_runs``
    replaces the campaign's 10 000 (or the quick 1000) runs; the 10 000 × 600 s figure is
    then extrapolated by run-seconds, and labelled so."""
    z = QUICK if quick else FULL
    if campaign_runs:
        z = dataclasses.replace(z, campaign_runs=campaign_runs,
                                campaign_chunk=min(z.campaign_chunk, campaign_runs))
    load_start = os.getloadavg()
    sc = load(PAPER).scenario
    log(f"collecting {z.pairs} states from a {z.pairs_duration_s:g} s sampled run")
    cpairs, ppairs, _ = inprocess.trajectory_pairs(sc, duration_s=z.pairs_duration_s,
                                                   n_pairs=z.pairs)
    figs = step_figures(z, sc, cpairs, ppairs, log) + campaign_figures(z, log)
    link, link_raw = link_figures(z, quick, log)
    results = {
        "machine": {**machine(), "loadavg_1_5_15_start": load_start,
                    "loadavg_1_5_15_end": os.getloadavg()},
        **versions(), "date": now_iso(), "source": source_revision(ROOT), "quick": quick,
        "ratios_only": True, "sizes": z.__dict__,
        "figures": {f.key: f.summary() for f in figs},
        "link": link, "link_figures": link_raw,
    }
    results["markdown"] = {"ratios": ratio_table(results)}
    if out is not None:
        Path(out).parent.mkdir(parents=True, exist_ok=True)
        Path(out).write_text(json.dumps(results, indent=2, ensure_ascii=False) + "\n",
                             encoding="utf-8")
    return results


def ratios_section(results: dict) -> str:
    """The generated table of issue 24's ratios in docs/results.md, with how it was made."""
    m = results["machine"]
    a, b = m["loadavg_1_5_15_start"][0], m["loadavg_1_5_15_end"][0]
    z = results["sizes"]
    cmd = "vesselguide bench" + (" --ratios" if results.get("ratios_only") else "") \
        + (" --quick" if results["quick"] else "")
    if results.get("ratios_only") and z["campaign_runs"] != (QUICK if results["quick"]
                                                             else FULL).campaign_runs:
        cmd += f" --campaign-runs {z['campaign_runs']}"
    src = results.get("source") or {}
    rev = f"commit {(src.get('commit') or 'unknown')[:10]}"
    if src.get("modified"):
        rev += f" with {len(src['modified'])} modified file(s)"
    # the load at the start is other work's; the end's 1-min average holds the benchmark's
    # own campaign workers (2 of them at full load for about a minute), so it is only said
    state = (f"an idle machine (load average {a:.1f} at the start; {b:.1f} at the end, "
             "the benchmark's own campaign workers included)" if a < 0.5 else
             f"a **loaded** machine (load average {a:.1f} at the start, {b:.1f} at the end, "
             f"on {m['cpu_count']} CPUs: other work shared the cores, so these are not the "
             "idle machine's figures; the lockstep ratio and the latency suffer most)")
    head = (f"Produced by `{cmd} --write-results` on {results['date']}, source {rev}, "
            f"{m['processor'] or m['platform']}, {m['cpu_count']} CPUs, Python "
            f"{results['python']}, numpy {results['numpy']}, on {state}. Each ratio is "
            "against its anchor measured in the same run; `benchmarks/README.md` says how.")
    return "\n\n".join([head, ratio_table(results)])


def write_ratios(results: dict, page: Path = PAGE) -> bool:
    """Replace the ratios' section of ``page``; False (nothing written) without it."""
    return replace_between(page, RATIOS_BEGIN, RATIOS_END, ratios_section(results))


# ---- printing ---------------------------------------------------------------------------


def _num(v: float | None, digits: int = 4) -> str:
    if v is None:
        return "never"
    if not math.isfinite(v):
        return str(v)
    a = abs(v)
    if a >= 1000:
        return f"{v:,.0f}".replace(",", " ")
    if a >= 100:
        return f"{v:.1f}"
    return f"{v:.{digits}g}"


def speed_table(results: dict) -> str:
    lines = ["| figure | median | min | max | repeats | unit | target | met |",
             "|---|---:|---:|---:|---:|---|---|---|"]
    for key in FIGURES:
        f = results["figures"][key]
        tgt = f.get("target", {}).get("text", "")
        met = "" if "met" not in f else ("met" if f["met"] else "**not met**")
        lines.append(f"| {f['label']} | {_num(f['median'])} | {_num(f['min'])} | "
                     f"{_num(f['max'])} | {f['repeats']} | {f['unit']} | {tgt} | {met} |")
    return "\n".join(lines)


def ratio_table(results: dict) -> str:
    """Issue 24's figures, each against its anchor of the same run."""
    f = results["figures"]

    def met(key):
        return "" if "met" not in f[key] else ("met" if f[key]["met"] else "**not met**")

    c, p, a = f["controller_step_median_us"], f["plant_step_us"], f["pvs_supply_step_us"]
    r, sim = f["plant_step_vs_pvs_ratio"], f["sim_process_wall_s"]
    cw, cx, cs = f["campaign_wall_s"], f["campaign_10k_600s_wall_s"], f["campaign_speedup_vs_sim"]
    lines = ["| figure | ours | anchor | ratio | goal | met |", "|---|---:|---:|---:|---|---|",
             f"| controller step (median) | {_num(c['median'])} µs | — | — | "
             f"{c['target']['text']} | {met('controller_step_median_us')} |",
             f"| plant RK4 step vs the Python Vehicle Simulator's supply-vessel Euler step | "
             f"{_num(1e6 / p['median'])} steps/s | {_num(1e6 / a['median'])} steps/s | "
             f"{_num(r['median'], 3)}× | {r['target']['text']} | "
             f"{met('plant_step_vs_pvs_ratio')} |",
             f"| campaign {cw['runs']} × {cw['duration_s']:g} s ({cw['workers']} workers, "
             f"{'numba law and plant' if cw.get('plant_kernel') == 'numba' else 'numpy engine'}"
             ") vs one "
             f"whole-process `vesselguide sim` of {sim['duration_s']:g} s | {_num(cw['median'])} s "
             f"| {_num(sim['median'])} s | {_num(cs['median'], 3)}× per run | — | |",
             f"| {cx['label']} | {_num(cx['median'])} s | — | — | "
             f"{cx['target']['text']} | {met('campaign_10k_600s_wall_s')} |"]
    link = results.get("link") or {}
    notes = []
    for key, v in link.items():
        if key == "absent":
            notes.append(str(v))
        elif isinstance(v, dict):
            m = v.get("met")
            lines.append("| {} | {} | {} | {} | {} | {} |".format(
                v.get("label", key), _cell(v.get("ours"), v.get("unit")),
                _cell(v.get("anchor"), v.get("unit")), _cell(v.get("ratio"), "×"),
                v.get("goal", ""), "" if m is None else ("met" if m else "**not met**")))
        else:
            lines.append(f"| {key} | {_cell(v)} | | | | |")
    return "\n".join(lines + ([""] + notes if notes else []))


def _cell(v, unit: str | None = None) -> str:
    if v is None:
        return ""
    if isinstance(v, (int, float)) and not isinstance(v, bool):
        return f"{_num(float(v), 3)}{'×' if unit == '×' else (' ' + unit if unit else '')}"
    return str(v)


def quality_table(results: dict, scenario: str) -> str:
    q = results["quality"][scenario]
    w = f"{q['window_s']:g}"
    lines = [f"**{q['config']}**, sampled in process, {q['duration_s']:g} s "
             "(100 Hz plant, 20 Hz control, saturation at tau_max)",
             "",
             f"| controller | converged < 0.1 m from [s] | RMS path error, last {w} s [m] "
             f"| max, last {w} s [m] | ∫\\|τ\\|dt, sum of axes | ∫\\|τ_u\\|dt [N·s] "
             "| ∫\\|τ_v\\|dt [N·s] | ∫\\|τ_r\\|dt [N·m·s] |",
             "|---|---:|---:|---:|---:|---:|---:|---:|"]
    for key in CONTROLLERS:
        r = q["controllers"][key]
        lines.append(f"| {r['label']} | {_num(r['t_converge_s'])} | "
                     f"{_num(r['rms_pos_err_last_m'], 3)} | {_num(r['max_pos_err_last_m'], 3)} | "
                     f"{_num(r['effort_total'])} | {_num(r['effort_u_N_s'])} | "
                     f"{_num(r['effort_v_N_s'])} | {_num(r['effort_r_N_m_s'])} |")
    return "\n".join(lines)


def report(results: dict) -> str:
    m = results["machine"]
    head = (f"vesselguide benchmarks{' (quick)' if results['quick'] else ''}, {results['date']}"
            f"\n{m['processor']}, {m['cpu_count']} CPUs, {m['platform']}; Python "
            f"{results['python']}, numpy {results['numpy']}")
    return "\n\n".join([head, speed_table(results), speed_footnote(results),
                        "Issue 24's figures against their anchors (same run):",
                        ratio_table(results),
                        quality_table(results, "paper"), quality_table(results, "circle")])


def speed_footnote(results: dict) -> str:
    """The line under the speed table: the latency samples, and what a quick run judges."""
    lat = results["figures"]["latency_p99_ms"]
    foot = (f"Latency: {lat['samples']} samples in {lat['sessions']} session(s) at "
            f"{lat['rate_hz']:g} Hz, {lat['missed']} missed; pooled p50/p99/max "
            f"{lat['pooled_p50']:.3f} / {lat['pooled_p99']:.3f} / {lat['pooled_max']:.3f} ms.")
    if results["quick"]:
        foot += (" Quick run: the targets of whole runs are scaled to the shorter durations,"
                 " where process start-up (about 0.7 s for SITL) weighs more; only a full run"
                 " judges them.")
    return foot


def page_section(results: dict) -> str:
    """The generated part of docs/results.md: every figure of the run, with how to redo it."""
    m = results["machine"]
    load = m["loadavg_1_5_15_start"]
    idle = "idle" if load[0] < 0.5 else f"**not idle** (load {load[0]:.1f})"
    src = results.get("source") or {}
    rev = f"commit {(src.get('commit') or 'unknown')[:10]}"
    if src.get("modified"):
        rev += f" with {len(src['modified'])} modified file(s)"
    head = (f"Produced by `vesselguide bench` (the same as `python -m benchmarks`) on "
            f"{results['date']}, source {rev}: {m['processor'] or m['platform']}, "
            f"{m['cpu_count']} CPUs, Python {results['python']}, numpy {results['numpy']}; "
            f"machine {idle} at the start (load average 1/5/15 min "
            f"{' / '.join(f'{x:.2f}' for x in load)}), "
            f"{' / '.join(f'{x:.2f}' for x in m['loadavg_1_5_15_end'])} at the end. "
            "The raw figures, every repeat, are in `benchmarks/results.json`; "
            "`benchmarks/README.md` says how each is measured.")
    return "\n\n".join([
        head, "### Speed and memory", speed_table(results), speed_footnote(results),
        "### Against their anchors, measured in the same run (issue 24)",
        ratio_table(results),
        "### Control quality: every controller on the same runs",
        quality_table(results, "paper"), quality_table(results, "circle")])


def write_page(results: dict, page: Path = PAGE) -> bool:
    """Replace the generated section of ``page``; False (and nothing written) if the page or
    its markers are missing."""
    return replace_between(page, PAGE_BEGIN, PAGE_END, page_section(results))


def default_out(quick: bool) -> Path:
    """Where results go without --out: the tracked file for a full run only."""
    return QUICK_OUT if quick else DEFAULT_OUT


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks", description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true",
                    help="small sizes (short runs, few repeats): well under a minute")
    ap.add_argument("--out", metavar="JSON",
                    help=f"results file (default: {DEFAULT_OUT.relative_to(ROOT)} for a full "
                         f"run, {QUICK_OUT} under the current folder with --quick, "
                         f"{RATIOS_OUT} with --ratios)")
    ap.add_argument("--ratios", action="store_true",
                    help="issue 24's figures only, each against its anchor of the same run "
                         "(steps, campaign, lockstep, replay, RSS, latency)")
    ap.add_argument("--campaign-runs", type=int, metavar="N",
                    help="with --ratios: N runs instead of 10 000 (quick: 1000); the "
                         "10 000-run figure is then extrapolated, and says so")
    ap.add_argument("--write-results", action="store_true",
                    help=f"with --ratios: rewrite the ratios' section of "
                         f"{PAGE.relative_to(ROOT)} (a full run rewrites its sections anyway)")
    args = ap.parse_args(argv)
    if (args.campaign_runs is not None or args.write_results) and not args.ratios:
        ap.error("--campaign-runs and --write-results go with --ratios")
    if args.campaign_runs is not None and args.campaign_runs < 1:
        ap.error(f"--campaign-runs: a positive number of runs, not {args.campaign_runs}")
    page = PAGE.relative_to(ROOT)
    if args.ratios:
        out = args.out or str(RATIOS_OUT)
        results = run_ratios(quick=args.quick, campaign_runs=args.campaign_runs, out=out)
        print(ratios_section(results))
        print(f"\nwrote {out}")
        if args.write_results:
            print(f"updated issue 24's ratios in {page}" if write_ratios(results) else
                  f"not updated: {page} (missing, or without the ratios' markers)")
        return 0
    if args.out is None:
        args.out = str(default_out(args.quick))
    results = run(quick=args.quick, out=args.out)
    print(report(results))
    print(f"\nwrote {args.out}")
    if not args.quick and Path(args.out).resolve() == DEFAULT_OUT.resolve():
        if write_page(results):
            print(f"updated the generated section of {page}")
        else:
            print(f"not updated: {page} (missing, or without its markers)")
        if write_ratios(results):
            print(f"updated issue 24's ratios in {page}")
    return 0
