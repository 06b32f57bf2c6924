"""report.md and figures of a campaign, from its table (bridge.analysis.campaign).

Success (per controller): the run finished, did not diverge, and its path error fell
below 0.1 m and stayed there (the summary's convergence time exists). Figures need
matplotlib (the plot extra); without it, report.md alone.

* ``map_rms.png``: median RMS path error over the last 100 s over current speed ×
  direction (polar: angle = the direction the water flows towards, radius = speed),
  one panel per controller, one colour scale;
* ``map_converge.png``: the same for the convergence time (grey: never converged);
* ``hist.png``: histograms of the final RMS error and of the convergence time;
* ``worst.png``: each controller's worst run, its trajectory (re-run alone, scalar).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

MAP_METRICS = (("rms_pos_err_last_100s_m", "RMS path error, last 100 s [m]", "map_rms.png"),
               ("t_converge_s", "time to converge below 0.1 m [s]", "map_converge.png"))


def _vals(rows, key):
    return np.array([np.nan if r.get(key) is None else float(r[key]) for r in rows])


def _pct(a, q):
    a = a[np.isfinite(a)]
    return float(np.percentile(a, q)) if a.size else math.nan


def _f(v, fmt=".3g"):
    return "—" if v is None or not math.isfinite(v) else format(v, fmt)


def summary_table(records) -> list[dict]:
    """Per controller: runs, failed, diverged, success rate and percentiles."""
    out = []
    for c in dict.fromkeys(r["controller"] for r in records):
        rows = [r for r in records if r["controller"] == c]
        ok = [r for r in rows if r.get("status") == "ok"]
        rms = _vals(ok, "rms_pos_err_last_100s_m")
        tc = _vals(ok, "t_converge_s")
        eff = np.array([sum(r.get(k) or 0.0 for k in ("effort_u_N_s", "effort_v_N_s"))
                        for r in ok])
        sat = _vals(ok, "saturated_fraction")
        out.append({
            "controller": c, "runs": len(rows),
            "failed": sum(r.get("status") == "failed" for r in rows),
            "diverged": sum(bool(r.get("diverged")) for r in ok),
            "success": sum(bool(r.get("converged")) for r in rows),
            "rms_p50": _pct(rms, 50), "rms_p90": _pct(rms, 90), "rms_max": _pct(rms, 100),
            "tc_p50": _pct(tc, 50), "tc_p90": _pct(tc, 90),
            "effort_p50": _pct(eff, 50), "sat_p90": _pct(sat, 90),
        })
    return out


def _polar_map(plt, records, key, label, path, log):
    ctrls = list(dict.fromkeys(r["controller"] for r in records))
    ok = [r for r in records if r.get("status") == "ok" and r.get("current_speed_m_s")
          is not None]
    # the drawn values where the spec varied them (a zero current keeps its direction)
    sk = "draw.current_speed_m_s" if "draw.current_speed_m_s" in ok[0] else "current_speed_m_s"
    dk = ("draw.current_direction_deg" if "draw.current_direction_deg" in ok[0]
          else "current_direction_deg")
    sp = np.round(_vals(ok, sk), 9)
    dr = np.round(_vals(ok, dk), 6) % 360.0
    speeds, dirs = np.unique(sp), np.unique(dr)
    if len(speeds) > 40 or len(dirs) > 72:  # random draws: bin them
        speeds = np.linspace(sp.min(), sp.max(), 11)
        dirs = np.linspace(0.0, 360.0, 25)[:-1]
    s_edges = _edges(speeds)
    d_step = 360.0 / max(len(dirs), 1) if len(dirs) > 1 else 360.0
    d_edges = np.radians(np.append(dirs - d_step / 2, dirs[-1] + d_step / 2))
    grids = []
    for c in ctrls:
        g = np.full((len(speeds), len(dirs)), np.nan)
        sel = [i for i, r in enumerate(ok) if r["controller"] == c]
        v = _vals([ok[i] for i in sel], key)
        si = np.clip(np.searchsorted(s_edges, sp[sel], side="right") - 1, 0, len(speeds) - 1)
        di = np.argmin(np.abs(((dr[sel][:, None] - dirs[None, :]) + 180) % 360 - 180), axis=1)
        for a, b, x in zip(si, di, v, strict=True):
            cell = g[a, b]
            g[a, b] = x if math.isnan(cell) else np.nanmedian([cell, x])
        grids.append(g)
    allv = np.concatenate([g[np.isfinite(g)] for g in grids]) if grids else np.array([])
    from matplotlib.colors import LogNorm, Normalize
    if allv.size == 0:
        return None
    lo, hi = float(allv.min()), float(allv.max())
    norm = LogNorm(max(lo, 1e-4), max(hi, 1e-4 * 10)) if log and hi > 0 else \
        Normalize(lo, hi if hi > lo else lo + 1)
    fig, axes = plt.subplots(1, len(ctrls), subplot_kw={"projection": "polar"},
                             figsize=(2.9 * len(ctrls) + 1.0, 3.4), squeeze=False,
                             layout="constrained")
    for ax, c, g in zip(axes[0], ctrls, grids, strict=True):
        ax.set_theta_zero_location("N")
        ax.set_theta_direction(-1)  # clockwise, as a compass
        ax.set_facecolor("0.85")
        D, S = np.meshgrid(d_edges, s_edges)
        pm = ax.pcolormesh(D, S, np.ma.masked_invalid(np.where(g > 0, g, 1e-4) if log else g),
                           norm=norm, cmap="viridis", shading="flat")
        ax.set_title(c, pad=12)
        ax.set_ylim(0, s_edges[-1])
        ticks = np.linspace(0.0, speeds[-1], 5)[1:] if speeds[-1] > 0 else [s_edges[-1]]
        ax.set_rticks(ticks)
        ax.set_yticklabels([f"{t:g}" for t in ticks], fontsize=6)
        ax.set_xticks(np.radians(np.arange(0, 360, 90)))
        ax.set_xticklabels(["N", "E", "S", "W"], fontsize=7)
    fig.colorbar(pm, ax=axes[0].tolist(), shrink=0.75, label=label)
    fig.suptitle(f"{label}: current speed [m/s] (radius) × direction (towards, from N)",
                 fontsize=9)
    fig.savefig(path, dpi=80)
    plt.close(fig)
    return path


def _edges(v):
    v = np.asarray(v, float)
    if len(v) == 1:
        return np.array([max(v[0] - 0.5, 0.0), v[0] + 0.5])
    mid = (v[1:] + v[:-1]) / 2
    return np.concatenate([[max(v[0] - (mid[0] - v[0]), 0.0)], mid,
                           [v[-1] + (v[-1] - mid[-1])]])


def _hist(plt, records, path):
    ctrls = list(dict.fromkeys(r["controller"] for r in records))
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(9, 3.4))
    ok = [r for r in records if r.get("status") == "ok"]
    rms_all = _vals(ok, "rms_pos_err_last_100s_m")
    rms_all = rms_all[np.isfinite(rms_all) & (rms_all > 0)]
    if rms_all.size:
        bins = np.logspace(np.log10(rms_all.min()), np.log10(rms_all.max()) + 1e-9, 30)
        for c in ctrls:
            v = _vals([r for r in ok if r["controller"] == c], "rms_pos_err_last_100s_m")
            a1.hist(v[np.isfinite(v) & (v > 0)], bins=bins, histtype="step", label=c)
        a1.set_xscale("log")
    a1.set_xlabel("RMS path error, last 100 s [m]")
    a1.set_ylabel("runs")
    a1.legend(fontsize=8)
    for c in ctrls:
        v = _vals([r for r in ok if r["controller"] == c], "t_converge_s")
        if np.isfinite(v).any():
            a2.hist(v[np.isfinite(v)], bins=30, histtype="step", label=c)
    a2.set_xlabel("time to converge below 0.1 m [s] (runs that converged)")
    if a2.get_legend_handles_labels()[0]:
        a2.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    plt.close(fig)
    return path


def worst_runs(records, n=4):
    ok = [r for r in records if r.get("status") == "ok"]
    return sorted(ok, key=lambda r: -(r.get("rms_pos_err_last_100s_m") or math.inf
                                      if not r.get("diverged") else math.inf))[:n]


def worst_per_controller(records):
    """The worst run (largest final RMS error, diverged first) of each controller."""
    out = []
    for c in dict.fromkeys(r["controller"] for r in records):
        out += worst_runs([r for r in records if r["controller"] == c], 1)
    return out


def _trajectories(plt, records, spec, path, n=4):
    from controller.registry import entry
    from sim import config as config_mod
    from sim.runner import Mode, controller_summary, run

    worst = worst_per_controller(records)[:n]
    if not worst:
        return None
    fig, axes = plt.subplots(1, len(worst), figsize=(3.3 * len(worst), 3.5), squeeze=False)
    for ax, rec in zip(axes[0], worst, strict=True):
        plan = spec.runs[rec["run_id"]]
        sc = config_mod.loads(spec.base_text, source=spec.base_path,
                              overrides=plan.overrides).scenario
        if not entry(plan.controller).vectorised:  # pid, los, any tracker of the registry
            rows = controller_summary(sc, plan.controller, spec.duration_s)[0]
        else:  # a variant of the adaptive law: the run's overrides realise it
            rows = run(sc, mode=Mode.SAMPLED, duration_s=spec.duration_s,
                       truth_known=False).rows
        ax.plot([r["y_d"] for r in rows], [r["x_d"] for r in rows], "k--", lw=0.8,
                label="path")
        ax.plot([r["y"] for r in rows], [r["x"] for r in rows], lw=1.0, label="vessel")
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_title(f"run {rec['run_id']} ({plan.controller})\n|v_c| "
                     f"{rec.get('current_speed_m_s', 0):.2f} m/s → "
                     f"{rec.get('current_direction_deg', 0):.0f}°, RMS "
                     f"{_f(rec.get('rms_pos_err_last_100s_m'))} m", fontsize=8)
        ax.set_xlabel("east [m]", fontsize=8)
        ax.set_ylabel("north [m]", fontsize=8)
        ax.tick_params(labelsize=7)
    axes[0][0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    plt.close(fig)
    return path


def write_report(records, out_dir, spec, *, worst: int = 4) -> dict:
    """Write report.md (and the figures when matplotlib is there); returns the paths."""
    out = Path(out_dir)
    paths: dict = {}
    try:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        plt = None
    if plt is not None:
        for key, label, name in MAP_METRICS:
            p = _polar_map(plt, records, key, label, out / name, key.startswith("rms"))
            if p:
                paths[name] = p
        paths["hist.png"] = _hist(plt, records, out / "hist.png")
        if worst:
            p = _trajectories(plt, records, spec, out / "worst.png", worst)
            if p:
                paths["worst.png"] = p
    lines = [f"# Campaign {spec.path}", "",
             f"Base scenario `{spec.base_path}`, {len(records)} runs "
             f"({len(spec.runs) // max(len(spec.controllers), 1)} cases × "
             f"{len(spec.controllers)} controllers), seed {spec.seed}, "
             f"duration {spec.duration_s or 'of the base'} s. Success: finished, not "
             "diverged, path error below 0.1 m to the end.", "",
             "| controller | runs | failed | diverged | success | RMS last 100 s p50 / p90 / "
             "max [m] | converged by p50 / p90 [s] | ∫(|τ_u|+|τ_v|) p50 [N s] | "
             "saturated p90 |", "|---|---:|---:|---:|---:|---|---|---:|---:|"]
    for s in summary_table(records):
        lines.append(
            f"| {s['controller']} | {s['runs']} | {s['failed']} | {s['diverged']} | "
            f"{100 * s['success'] / max(s['runs'], 1):.1f} % | {_f(s['rms_p50'])} / "
            f"{_f(s['rms_p90'])} / {_f(s['rms_max'])} | {_f(s['tc_p50'], '.0f')} / "
            f"{_f(s['tc_p90'], '.0f')} | {_f(s['effort_p50'], '.4g')} | "
            f"{_f(100 * s['sat_p90'], '.1f')} % |")
    lines += ["", "## Worst runs of each controller (re-run one alone with its command)", ""]
    for c in dict.fromkeys(r["controller"] for r in records):
        mine = [r for r in records if r["controller"] == c]
        for r in worst_runs(mine, 2):
            lines += [f"- {c}: run {r['run_id']}, RMS "
                      f"{_f(r.get('rms_pos_err_last_100s_m'))} m, diverged "
                      f"{'yes' if r.get('diverged') else 'no'}", f"  `{r['command']}`"]
    failed = [r for r in records if r.get("status") == "failed"]
    if failed:
        lines += ["", "## Failed runs", ""]
        lines += [f"- run {r['run_id']}: {r.get('error')}" for r in failed[:20]]
    if plt is not None:
        lines += ["", "## Figures", ""] + [f"![{k}]({k})" for k in paths]
    else:
        lines += ["", "(figures need matplotlib: pip install 'vesselguide[plot]')"]
    rp = out / "report.md"
    rp.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return {"report": rp, **paths}
