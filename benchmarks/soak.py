"""A long soak in lockstep SITL: hours of vehicle time with loss, jitter and GNSS drops.

``python -m benchmarks.soak [--hours H] [--quick] [--plot PNG] [--json OUT]`` runs the
bundled plant and the bridge (separate processes on loopback, lockstep, as
``vesselguide sitl``) on ``configs/circle.toml`` (a 30 m circle at 1 m/s: a path that never
ends) for ``--hours`` of vehicle time (default 6), with

* 5 % of the packets lost each way (``plant.telemetry_loss``, ``plant.setpoint_loss``),
* 20 ms of latency + U(0, 20 ms) of jitter each way (``*_latency_s``, ``latency_jitter_s``),
* a GNSS drop every 30 min: the position streams stop for 20 s (``plant.gnss_outage_*``;
  attitude and water velocity go on), in the middle of each 30 min window.

While it runs, the RSS of both processes (``/proc/PID/status`` VmRSS) and the vehicle time
the bridge has reached (the last row of its state CSV) are sampled every ``--every``
seconds of wall clock. Afterwards the rows are built from the plant's truth as ``sitl``
builds them (1 s grid). Figures, per 30 min window: RMS path error (truth), control steps
per wall second, the bridge's CPU time per control step (/proc/PID/stat), RSS of the
bridge and of the plant at the window's end. Targets: the bridge's RSS growth ≤ 10 MB
from the end of the first window to the end, no decline of the step rate (the bridge's
CPU per step in the last window within 10 % of the first's: on a shared machine the
wall-clock step rate follows the other jobs' load), each window's RMS ≤ 2× the first's.
``--quick``: 10 min of vehicle time, a 20 s drop every 2 min (windows of 2 min).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from bridge.sitl.bundled import SitlRun, _read_ready
from bridge.sitl.children import child_env, kill_child, stop_child
from bridge.sitl.truth import merge, on_truth_grid
from sim.config import load
from sim.output import read_csv

ROOT = Path(__file__).resolve().parent.parent
CONFIG = ROOT / "configs" / "circle.toml"
LINK = ("plant.telemetry_loss=0.05", "plant.setpoint_loss=0.05",
        "plant.telemetry_latency_s=0.02", "plant.setpoint_latency_s=0.02",
        "plant.latency_jitter_s=0.02")


def rss_mb(pid: int) -> float | None:
    """VmRSS of a running process [MB], None once it has gone."""
    try:
        with open(f"/proc/{pid}/status", encoding="ascii") as fh:
            for line in fh:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1]) / 1024.0
    except OSError:
        return None
    return None


def cpu_s(pid: int) -> float | None:
    """User + system CPU time of a running process [s] (/proc/PID/stat), None once gone."""
    try:
        with open(f"/proc/{pid}/stat", encoding="ascii") as fh:
            fields = fh.read().rsplit(")", 1)[1].split()
    except OSError:
        return None
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


class CsvTail:
    """The newest complete row's first field (t_ms) and the number of rows of a CSV
    another process appends to, read incrementally."""

    def __init__(self, path: Path):
        self.path = path
        self._fh = None
        self._part = b""
        self.rows = 0
        self.t_ms: int | None = None

    def poll(self) -> None:
        if self._fh is None:
            try:
                self._fh = open(self.path, "rb")  # noqa: SIM115
            except OSError:
                return
        data = self._part + self._fh.read()
        *lines, self._part = data.split(b"\n")
        for line in lines:
            head = line.split(b",", 1)[0]
            if head.isdigit():
                self.rows += 1
                self.t_ms = int(head)

    def close(self) -> None:
        if self._fh is not None:
            self._fh.close()


def soak(*, hours: float, period_s: float, drop_s: float, work: Path, every_s: float = 2.0,
         log=lambda line: print(line, file=sys.stderr, flush=True)) -> dict:
    """Run the soak; the samples, the rows' per-window figures and the verdicts."""
    duration = hours * 3600.0
    overrides = (*LINK, f"plant.gnss_outage_start_s={period_s / 2:g}",
                 f"plant.gnss_outage_s={drop_s:g}", f"plant.gnss_outage_period_s={period_s:g}")
    cfg = load(CONFIG, overrides=overrides)
    run = SitlRun(config=cfg, config_path=str(CONFIG), duration_s=duration, overrides=overrides)
    truth_csv, state_csv, tlog = work / "truth.csv", work / "states.csv", work / "run.tlog"
    env = child_env()
    perr = open(work / "plant.stderr", "w")  # noqa: SIM115
    berr = open(work / "bridge.stderr", "w")  # noqa: SIM115
    plant = bridge = None
    samples: list[dict] = []
    t0 = time.monotonic()
    try:
        plant = subprocess.Popen(run.plant_command(truth_csv), stdout=subprocess.PIPE,
                                 stderr=perr, text=True, env=env, stdin=subprocess.DEVNULL,
                                 process_group=0)
        addr = _read_ready(plant, 30.0)
        bridge = subprocess.Popen(run.bridge_command(addr, str(tlog), state_csv),
                                  stdout=subprocess.DEVNULL, stderr=berr, env=env,
                                  stdin=subprocess.DEVNULL, process_group=0)
        tail = CsvTail(state_csv)
        next_log = 0.0
        while plant.poll() is None:
            if bridge.poll() is not None:
                raise RuntimeError(f"the bridge exited early ({bridge.returncode}); see "
                                   f"{work / 'bridge.stderr'}")
            tail.poll()
            wall = time.monotonic() - t0
            samples.append(dict(wall_s=wall, t_s=None if tail.t_ms is None else tail.t_ms / 1e3,
                                rows=tail.rows, bridge_rss_mb=rss_mb(bridge.pid),
                                plant_rss_mb=rss_mb(plant.pid), bridge_cpu_s=cpu_s(bridge.pid),
                                plant_cpu_s=cpu_s(plant.pid)))
            if wall >= next_log and tail.t_ms is not None:
                s = samples[-1]
                log(f"soak: {tail.t_ms / 3.6e6:.2f} of {hours:g} h vehicle time, wall "
                    f"{wall:.0f} s, bridge RSS {s['bridge_rss_mb']:.1f} MB, plant "
                    f"{s['plant_rss_mb']:.1f} MB")
                next_log = wall + 60.0
            try:
                plant.wait(timeout=every_s)
            except subprocess.TimeoutExpired:
                pass
        tail.poll()
        tail.close()
        stop_child(bridge, wait_s=15.0)
    finally:
        kill_child(plant)
        kill_child(bridge)
        if plant is not None and plant.stdout:
            plant.stdout.close()
        perr.close()
        berr.close()
    wall_total = time.monotonic() - t0
    sc = cfg.scenario
    truth = read_csv(truth_csv, omit_empty=True, skip_partial=True).rows
    states = read_csv(state_csv, omit_empty=True, skip_partial=True).rows
    rows = merge(cfg, on_truth_grid(truth, 1.0), states)
    del truth
    res = figures(rows, states, samples, duration, period_s, drop_s)
    res.update(hours=hours, wall_s=wall_total, config=str(CONFIG.relative_to(ROOT)),
               overrides=list(overrides), plant_returncode=plant.returncode,
               bridge_returncode=bridge.returncode,
               speedup=duration / wall_total, control_rate_hz=sc.control_rate_hz)
    res["series"] = dict(
        t_h=[r["t"] / 3600.0 for r in rows], pos_err_m=[r["pos_err"] for r in rows],
        sample_t_h=[None if s["t_s"] is None else s["t_s"] / 3600.0 for s in samples],
        bridge_rss_mb=[s["bridge_rss_mb"] for s in samples],
        plant_rss_mb=[s["plant_rss_mb"] for s in samples],
        sample_wall_s=[s["wall_s"] for s in samples], sample_rows=[s["rows"] for s in samples])
    return res


def _at(samples: list[dict], t_s: float) -> dict | None:
    """The first sample at or after vehicle time ``t_s`` (else the last)."""
    have = [s for s in samples if s["t_s"] is not None]
    for s in have:
        if s["t_s"] >= t_s:
            return s
    return have[-1] if have else None


def drops(rows, duration: float, period_s: float, drop_s: float, *, before_s: float = 300.0,
          hold_s: float = 30.0) -> list[dict]:
    """Each GNSS drop (``period_s / 2 + k period_s``, ``drop_s`` long): the RMS path error
    over the ``before_s`` before it (the undisturbed reference), the largest error from
    its start to the next drop, and the time from its end until the error is back within
    2× the reference and stays there for ``hold_s`` (None: not back before the next)."""
    out = []
    start = period_s / 2.0
    while start + drop_s <= duration:
        end, nxt = start + drop_s, start + period_s
        ref = [r["pos_err"] for r in rows if start - before_s <= r["t"] < start]
        after = [r for r in rows if start <= r["t"] < min(nxt, duration)]
        rms = math.sqrt(sum(x * x for x in ref) / len(ref)) if ref else None
        back = None
        if rms is not None:
            for i, r in enumerate(after):
                if r["t"] < end or r["pos_err"] > 2.0 * rms:
                    continue
                if all(q["pos_err"] <= 2.0 * rms for q in after[i:]
                       if q["t"] <= r["t"] + hold_s) and after[-1]["t"] >= r["t"] + hold_s:
                    back = r["t"] - end
                    break
        out.append(dict(start_s=start, end_s=end, rms_before_m=rms,
                        peak_m=max((r["pos_err"] for r in after), default=None),
                        back_within_2x_s=back))
        start = nxt
    return out


def figures(rows, states, samples, duration: float, period_s: float, drop_s: float) -> dict:
    """Per window of ``period_s``: RMS path error (truth rows), steps per wall second
    (from the samples), RSS at its end; and the verdicts against the targets."""
    n_win = max(1, math.ceil(duration / period_s - 1e-9))
    wins = []
    for w in range(n_win):
        a, b = w * period_s, min(duration, (w + 1) * period_s)
        e = [r["pos_err"] for r in rows if a <= r["t"] < b or (w == n_win - 1 and r["t"] == b)]
        sa, sb = _at(samples, a), _at(samples, b)
        rate = cpu_ms = None
        if sa is not None and sb is not None and sb["wall_s"] > sa["wall_s"]:
            rate = (sb["rows"] - sa["rows"]) / (sb["wall_s"] - sa["wall_s"])
            ca, cb = sa.get("bridge_cpu_s"), sb.get("bridge_cpu_s")
            if sb["rows"] > sa["rows"] and ca is not None and cb is not None:
                cpu_ms = 1e3 * (cb - ca) / (sb["rows"] - sa["rows"])
        wins.append(dict(start_h=a / 3600.0, end_h=b / 3600.0,
                         rms_m=math.sqrt(sum(x * x for x in e) / len(e)) if e else None,
                         max_m=max(e) if e else None, steps_per_wall_s=rate,
                         bridge_cpu_ms_per_step=cpu_ms,
                         bridge_rss_mb=sb and sb["bridge_rss_mb"],
                         plant_rss_mb=sb and sb["plant_rss_mb"]))
    # the first window holds the initial convergence: its RMS is the reference, as the
    # target says; the second's is given too (the first steady one)
    rms0 = wins[0]["rms_m"]
    rss = [s["bridge_rss_mb"] for s in samples if s["bridge_rss_mb"] is not None]
    prss = [s["plant_rss_mb"] for s in samples if s["plant_rss_mb"] is not None]
    after_first = wins[0]["bridge_rss_mb"]
    growth = (max(rss) - after_first) if rss and after_first is not None else None
    rates = [w["steps_per_wall_s"] for w in wins if w["steps_per_wall_s"] is not None]
    cpu = [w["bridge_cpu_ms_per_step"] for w in wins if w["bridge_cpu_ms_per_step"] is not None]
    ratio = [w["rms_m"] / rms0 for w in wins if w["rms_m"] is not None and rms0]
    expected = round(duration * 20.0)
    gnss = drops(rows, duration, period_s, drop_s)
    backs = [d["back_within_2x_s"] for d in gnss]
    return dict(
        windows=wins, period_s=period_s, drop_s=drop_s, steps=len(states),
        drops=gnss, drop_peak_max_m=max((d["peak_m"] for d in gnss if d["peak_m"] is not None),
                                        default=None),
        drop_back_max_s=(max(backs) if backs and None not in backs else None),
        drops_not_back=sum(b is None for b in backs),
        steps_expected_without_loss=expected,
        bridge_rss_first_mb=rss[0] if rss else None,
        bridge_rss_after_first_window_mb=after_first,
        bridge_rss_end_mb=rss[-1] if rss else None, bridge_rss_max_mb=max(rss) if rss else None,
        bridge_rss_growth_mb=growth,
        plant_rss_after_first_window_mb=wins[0]["plant_rss_mb"],
        plant_rss_max_mb=max(prss) if prss else None,
        step_rate_first=rates[0] if rates else None, step_rate_last=rates[-1] if rates else None,
        step_rate_min=min(rates) if rates else None,
        bridge_cpu_ms_per_step_first=cpu[0] if cpu else None,
        bridge_cpu_ms_per_step_last=cpu[-1] if cpu else None,
        bridge_cpu_ms_per_step_max=max(cpu) if cpu else None,
        rms_first_m=rms0, rms_max_ratio_to_first=max(ratio) if ratio else None,
        rms_max_ratio_to_second=(max(w["rms_m"] for w in wins[1:]) / wins[1]["rms_m"]
                                 if len(wins) > 2 and wins[1]["rms_m"] else None),
        targets=dict(
            rss_growth_le_10mb=growth is not None and growth <= 10.0,
            # the bridge's own cost per step: the wall-clock step rate of a shared machine
            # follows its load; a slowdown of the bridge itself shows as more CPU per step
            no_step_rate_decline=(bool(cpu) and cpu[-1] <= 1.1 * cpu[0]) if cpu
            else (bool(rates) and rates[-1] >= 0.9 * rates[0]),
            rms_each_window_le_2x_first=bool(ratio) and max(ratio) <= 2.0))


def plot(res: dict, path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    s = res["series"]
    fig, ax = plt.subplots(3, 1, figsize=(9, 8), sharex=True)
    ts = [t for t in s["sample_t_h"]]
    pts = [(t, b, p) for t, b, p in zip(ts, s["bridge_rss_mb"], s["plant_rss_mb"], strict=True)
           if t is not None and b is not None and p is not None]
    ax[0].plot([p[0] for p in pts], [p[1] for p in pts], label="bridge")
    ax[0].plot([p[0] for p in pts], [p[2] for p in pts], label="plant")
    ax[0].set_ylabel("RSS [MB]")
    ax[0].legend(loc="center right")
    w = res["windows"]
    rated = [x for x in w if x["steps_per_wall_s"] is not None]
    if rated:  # each window's value over the whole window (its end point repeated)
        ax[1].step([x["start_h"] for x in rated] + [rated[-1]["end_h"]],
                   [x["steps_per_wall_s"] for x in rated] + [rated[-1]["steps_per_wall_s"]],
                   where="post", label="steps / wall s")
    ax[1].set_ylabel("control steps / wall s")
    ax[1].set_ylim(bottom=0)
    cpu = [(x["start_h"], x["bridge_cpu_ms_per_step"]) for x in w
           if x["bridge_cpu_ms_per_step"] is not None]
    if cpu:  # the bridge's own cost, which the machine's load does not change
        twin = ax[1].twinx()
        ends = [x["end_h"] for x in w if x["bridge_cpu_ms_per_step"] is not None]
        twin.step([c[0] for c in cpu] + [ends[-1]], [c[1] for c in cpu] + [cpu[-1][1]],
                  where="post", color="C3")
        twin.set_ylabel("bridge CPU ms / step", color="C3")
        twin.set_ylim(bottom=0)
    ax[2].semilogy(s["t_h"], [max(e, 1e-4) for e in s["pos_err_m"]], lw=0.5,
                   label="path error (truth, 1 s)")
    ax[2].step([x["start_h"] for x in w] + [w[-1]["end_h"]],
               [x["rms_m"] for x in w] + [w[-1]["rms_m"]], where="post", color="k",
               label=f"RMS per {res['period_s'] / 60:g} min window")
    ax[2].set_ylabel("path error [m]")
    ax[2].set_xlabel("vehicle time [h]")
    ax[2].legend(loc="upper right")
    fig.suptitle(f"soak: {res['hours']:g} h lockstep SITL, configs/circle.toml, 5 % loss, "
                 f"jitter, {res['drop_s']:g} s GNSS drop every {res['period_s'] / 60:g} min",
                 fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks.soak",
                                 description=__doc__.splitlines()[0])
    ap.add_argument("--hours", type=float, default=6.0, help="vehicle time (default 6)")
    ap.add_argument("--quick", action="store_true",
                    help="10 min of vehicle time, a GNSS drop every 2 min")
    ap.add_argument("--period", type=float, default=None,
                    help="GNSS drop (and window) period [s] (default 1800; --quick 120)")
    ap.add_argument("--drop", type=float, default=20.0, help="GNSS drop length [s]")
    ap.add_argument("--every", type=float, default=2.0, help="sampling period [wall s]")
    ap.add_argument("--plot", default=None, help="write the figure here (e.g. docs/soak.png)")
    ap.add_argument("--json", default=None, help="write the figures (and series) here")
    ap.add_argument("--work-dir", default=None, help="keep the children's files here")
    a = ap.parse_args(argv)
    hours = 10.0 / 60.0 if a.quick else a.hours
    period = a.period if a.period is not None else (120.0 if a.quick else 1800.0)
    if not (hours > 0 and period > a.drop > 0 and a.every > 0):
        ap.error("need --hours > 0 and --period > --drop > 0")
    with tempfile.TemporaryDirectory(prefix="vesselguide-soak-") as tmp:
        work = Path(a.work_dir) if a.work_dir else Path(tmp)
        work.mkdir(parents=True, exist_ok=True)
        res = soak(hours=hours, period_s=period, drop_s=a.drop, work=work, every_s=a.every)
    if a.plot:
        plot(res, Path(a.plot))
    if a.json:
        Path(a.json).write_text(json.dumps(res, indent=1, default=float) + "\n")
    out = {k: v for k, v in res.items() if k not in ("series",)}
    print(json.dumps(out, indent=1, default=float))
    return 0 if all(res["targets"].values()) else 1


if __name__ == "__main__":
    os.environ.setdefault("PYTHONHASHSEED", "0")
    sys.exit(main())
