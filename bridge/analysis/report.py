"""A run's report: the paper's figures 2-5 (plus forces and V4) as PNGs and a markdown page.

matplotlib is an optional extra (``pip install 'vesselguide[plot]'``) imported only
inside :func:`write_report`, so nothing else in the package needs it. The ``plot_*``
functions draw onto axes the caller owns and return the artists they made, keyed by
name, so what a figure shows can be checked without reading pixels.

Rows are dicts from column name to float or None (:func:`sim.output.read_csv`,
:attr:`sim.runner.RunResult.rows`); None and missing cells become gaps. Positions are
NED: the horizontal axis is east (column ``y``), the vertical north (column ``x``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path

from controller.paths import period
from sim.output import atomic_write, read_csv

PATH_SAMPLES = 1000
PHI_PREFIX = "phi_hat_"


class PlotExtraMissing(Exception):
    """matplotlib is not installed."""


# ---- data helpers ------------------------------------------------------------------------

def _series(rows: Sequence[dict], key: str, scale: float = 1.0) -> list[float]:
    """One column as floats, NaN (a gap in the plot) where the cell is None or missing."""
    out = []
    for r in rows:
        v = r.get(key)
        out.append(math.nan if v is None else scale * v)
    return out


def _has_data(rows: Sequence[dict], key: str) -> bool:
    return any(r.get(key) is not None for r in rows)


def path_gamma_range(path, rows: Sequence[dict]) -> tuple[float, float] | None:
    """One period of a closed path; for a line, the γ range the run covered (None if unknown)."""
    lap = period(path)
    if lap is not None:
        return 0.0, lap
    gammas = [r["gamma"] for r in rows if r.get("gamma") is not None]
    return (min(gammas), max(gammas)) if gammas else None


def path_curve(path, gamma_range: tuple[float, float],
               samples: int = PATH_SAMPLES) -> tuple[list[float], list[float]]:
    """(north, east) of the desired path at ``samples + 1`` values of γ over the range."""
    g0, g1 = gamma_range
    pts = [path.evaluate(g0 + (g1 - g0) * i / samples) for i in range(samples + 1)]
    return [p.x for p in pts], [p.y for p in pts]


# ---- does a summary or a config describe these rows? ---------------------------------------

#: summary figures recomputed from the rows alone (no truth needed), and their tolerance
_SUMMARY_FROM_ROWS = ("duration_s", "final_pos_err_m", "max_abs_tau", "control_effort")


def _close(a, b, rel: float = 1e-6) -> bool:
    if isinstance(a, (list, tuple)) and isinstance(b, (list, tuple)):
        return len(a) == len(b) and all(_close(x, y, rel) for x, y in zip(a, b, strict=True))
    if isinstance(a, (int, float)) and isinstance(b, (int, float)):
        return abs(a - b) <= rel * max(1.0, abs(a), abs(b))
    return False


def summary_mismatch(summary: dict, rows: Sequence[dict]) -> str | None:
    """Why ``summary`` is not the summary of ``rows`` (None if it is): the figures that
    need no truth (duration, final error, peak forces, effort) are recomputed from the
    rows and compared, naming both values of the first that differs."""
    from sim.metrics import control_effort

    if not rows:
        return None
    try:
        mine = {"duration_s": rows[-1]["t"] - rows[0]["t"],
                "final_pos_err_m": rows[-1]["pos_err"],
                "max_abs_tau": [max(abs(r[k]) for r in rows) for k in ("tau_u", "tau_v",
                                                                        "tau_r")],
                "control_effort": control_effort(rows)}
    except (KeyError, TypeError):
        mine = {"duration_s": rows[-1]["t"] - rows[0]["t"]}
    for key in _SUMMARY_FROM_ROWS:
        if key not in mine or key not in summary:
            continue
        if not _close(summary[key], mine[key]):
            return (f"its {key} is {format_value(summary[key])}, the run's "
                    f"{format_value(mine[key])}")
    return None


def config_mismatch(config, rows: Sequence[dict], columns: Sequence[str]) -> str | None:
    """Why ``config`` is not the scenario of ``rows`` (None if it may be): the estimated
    terms (``phi_hat_*`` columns against the config's uncertain terms) and the desired
    point (``x_d``, ``y_d`` against the config's path at the row's γ), naming both sides.
    A path from a mission (``gcs.path_from = "mission"``) is not compared."""
    names = _phi_names(columns)
    unknown = list(config.scenario.model.unknown_names)
    if names and names != unknown:
        return (f"the run estimates {', '.join(names)}, the config "
                f"{', '.join(unknown) or 'nothing'}")
    if config.sections.get("gcs", {}).get("path_from") == "mission":
        return None
    path = config.scenario.controller.path
    step = max(1, len(rows) // 20)
    for r in rows[::step]:
        g, xd, yd = r.get("gamma"), r.get("x_d"), r.get("y_d")
        if g is None or xd is None or yd is None:
            continue
        p = path.evaluate(g)
        if math.hypot(p.x - xd, p.y - yd) > 1e-3 * max(1.0, math.hypot(xd, yd)):
            return (f"at t = {r['t']:g} s (gamma = {g:.6g} m) the run's desired point is "
                    f"({xd:.6g}, {yd:.6g}) m, the config's path has ({p.x:.6g}, {p.y:.6g}) m")
    return None


def _phi_names(columns: Sequence[str]) -> list[str]:
    return [c[len(PHI_PREFIX):] for c in columns if c.startswith(PHI_PREFIX)]


# ---- the figures, one function per figure, drawing onto given axes ------------------------

def plot_trajectory(ax, rows: Sequence[dict], config=None) -> dict:
    """Fig. 2: the vessel's track and the desired path, east horizontal, north vertical.

    The vessel's track is drawn wide and pale, the path thin and dark on top of it, so
    the path stays visible where the vessel follows it to within a line's width; the
    desired point p_d(γ) is drawn as markers above both (it lies on the path, which
    would hide a line), with its last position and the vessel's ringed.
    """
    art = {}
    (art["vessel"],) = ax.plot(_series(rows, "y"), _series(rows, "x"),
                               color="tab:blue", lw=3.0, alpha=0.45, zorder=1, label="vessel")
    every = max(1, len(rows) // 60)
    (art["desired"],) = ax.plot(_series(rows, "y_d"), _series(rows, "x_d"), "o",
                                color="tab:orange", ms=3.0, markevery=every, zorder=4,
                                label="desired point p_d(γ)")
    last = rows[-1]
    (art["desired_end"],) = ax.plot([last.get("y_d")], [last.get("x_d")], "o",
                                    mfc="none", mec="tab:orange", ms=9.0, mew=1.5, zorder=5,
                                    label="p_d and vessel at the end")
    (art["vessel_end"],) = ax.plot([last.get("y")], [last.get("x")], "o", mfc="none",
                                   mec="tab:blue", ms=9.0, mew=1.5, zorder=5)
    if config is not None:
        path = config.scenario.controller.path
        rng = path_gamma_range(path, rows)
        if rng is not None:
            north, east = path_curve(path, rng)
            (art["path"],) = ax.plot(east, north, color="k", lw=0.7, zorder=3, label="path")
    first = rows[0]
    (art["start"],) = ax.plot([first.get("y")], [first.get("x")], "o", color="tab:blue",
                              zorder=4, label="vessel start")
    ax.set_xlabel("east [m]")
    ax.set_ylabel("north [m]")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="upper left", fontsize="small")  # the paper's figure-eight leaves it free
    ax.set_title("Trajectory and desired path (cf. paper Fig. 2)")
    return art


def plot_errors(axes, rows: Sequence[dict]) -> dict:
    """Fig. 3: ‖p − p_d‖ [m] on a log axis with the 0.1 m convergence line, and
    ψ − ψ_d [deg], vs time, on two axes."""
    from sim.metrics import CONVERGED_POS_ERR_M

    ax_p, ax_h = axes
    t = _series(rows, "t")
    pos_err = _series(rows, "pos_err")
    # a log axis shows convergence below 0.1 m; exact zeros (none in practice) are gaps
    (pos,) = ax_p.plot(t, [e if e > 0.0 else math.nan for e in pos_err], color="tab:blue")
    threshold = ax_p.axhline(CONVERGED_POS_ERR_M, ls="--", color="0.4", lw=1.0,
                             label=f"{CONVERGED_POS_ERR_M:g} m (converged below)")
    ax_p.set_yscale("log")
    ax_p.set_ylabel("‖p − p_d‖ [m], log")
    ax_p.legend(loc="upper right", fontsize="small")
    ax_p.set_title("Path-following errors (cf. paper Fig. 3)")
    (head,) = ax_h.plot(t, _series(rows, "heading_err", math.degrees(1.0)), color="tab:red")
    ax_h.axhline(0.0, color="0.5", lw=0.8)
    ax_h.set_ylabel("ψ − ψ_d [deg]")
    ax_h.set_xlabel("t [s]")
    ax_p.grid(True, which="both", alpha=0.3)
    ax_h.grid(True, alpha=0.3)
    return {"pos_err": pos, "heading_err": head, "threshold": threshold}


def plot_current(ax, rows: Sequence[dict], config=None, *, error_ax=None) -> dict:
    """Fig. 4: v̂_c (north, east) vs time; with the config, the truth dashed and
    ‖v_c − v̂_c‖ on ``error_ax``."""
    t = _series(rows, "t")
    art = {}
    vn, ve = _series(rows, "vc_hat_n"), _series(rows, "vc_hat_e")
    (art["vc_hat_n"],) = ax.plot(t, vn, color="tab:blue", label="v̂_c north")
    (art["vc_hat_e"],) = ax.plot(t, ve, color="tab:red", label="v̂_c east")
    if config is not None:
        cn, ce = config.scenario.current_ned
        art["vc_n"] = ax.axhline(cn, ls="--", color="tab:blue", lw=1.0, label="v_c north")
        art["vc_e"] = ax.axhline(ce, ls="--", color="tab:red", lw=1.0, label="v_c east")
        if error_ax is not None:
            err = [math.hypot(cn - a, ce - b) for a, b in zip(vn, ve, strict=True)]
            (art["error"],) = error_ax.plot(t, err, color="k")
            error_ax.set_ylabel("‖v_c − v̂_c‖ [m/s]")
            error_ax.set_xlabel("t [s]")
            error_ax.grid(True, alpha=0.3)
    if error_ax is None or config is None:
        ax.set_xlabel("t [s]")
    ax.set_ylabel("current [m/s]")
    ax.set_title("Current estimate (cf. paper Fig. 4)")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize="small", ncol=2)
    return art


#: SI unit of a damping coefficient, by equation row (force or moment) and regressor
_FORCE_UNITS = {"u": "kg/s", "v": "kg/s", "|u|u": "kg/m", "|v|v": "kg/m", "v*v": "kg/m",
                "|r|v": "kg/rad", "r": "kg·m/(s·rad)", "|r|r": "kg·m/rad²"}
_MOMENT_UNITS = {"u": "kg·m/s", "v": "kg·m/s", "|u|u": "kg", "|v|v": "kg", "v*v": "kg",
                 "|r|v": "kg·m/rad", "r": "kg·m²/(s·rad)", "|r|r": "kg·m²/rad²"}


def coefficient_unit(name: str) -> str:
    """The SI unit of a damping coefficient such as ``Y_|r|v`` (N = coefficient·regressor)."""
    row, _, regressor = name.partition("_")
    table = _MOMENT_UNITS if row == "N" else _FORCE_UNITS
    return table.get(regressor, "SI")


def plot_parameters(axes, rows: Sequence[dict], names: Sequence[str], config=None) -> dict:
    """Fig. 5: 100·(φ_u − φ̂)/φ_u [%] vs time, one panel per estimated term.

    Each term has its own linear axis, so a small coefficient whose relative error swings
    through thousands of % early on (X_|u|u) does not flatten the others. Needs the truth
    from the config; without it each panel shows the raw φ̂ in its own unit and the first
    title says so. A term whose true coefficient is zero has no relative error: its panel
    shows φ̂. ``axes`` holds one axes per name (a single axes is accepted for one name).
    """
    axes = list(axes) if isinstance(axes, (list, tuple)) or hasattr(axes, "__len__") \
        else [axes]
    if len(axes) != max(1, len(names)):
        raise ValueError(f"plot_parameters: {len(axes)} axes for {len(names)} terms")
    t = _series(rows, "t")
    art = {}
    truth = ({term.name: term.coefficient for term in config.scenario.model.unknown_terms}
             if config is not None else None)
    if truth is not None:
        missing = [n for n in names if n not in truth]
        if missing:
            raise ValueError(f"the config has no uncertain term {', '.join(missing)}")
    for ax, n in zip(axes, names, strict=False):
        phi_hat = _series(rows, PHI_PREFIX + n)
        if truth is not None and truth[n] != 0.0:
            true = truth[n]
            rel = [100.0 * (true - p) / true for p in phi_hat]
            (art[n],) = ax.plot(t, rel, color="tab:blue")
            ax.axhline(0.0, color="0.5", lw=0.8)
            ax.set_ylabel("[%]")
            clip = robust_limits(rel)
            if clip is not None:  # an early transient (X_|u|u: -2400 %) would flatten it
                ax.set_ylim(*clip)
                worst = max((v for v in rel if math.isfinite(v)), key=abs)
                art[f"{n}_clipped"] = ax.text(
                    0.99, 0.95, f"axis clipped; extreme {worst:+.3g} %",
                    transform=ax.transAxes, ha="right", va="top", fontsize="x-small")
            ax.set_title(f"{n}: 100·(φ_u − φ̂)/φ_u, φ_u = {true:g} {coefficient_unit(n)}",
                         fontsize="small", loc="left")
        else:
            (art[n],) = ax.plot(t, phi_hat, color="tab:green")
            ax.set_ylabel(f"[{coefficient_unit(n)}]")
            ax.set_title(f"{n}: φ̂ [{coefficient_unit(n)}]", fontsize="small", loc="left")
        ax.grid(True, alpha=0.3)
        ax.locator_params(axis="y", nbins=4)
    first = axes[0]
    if truth is None:
        first.set_title("Parameter estimates φ̂, raw: no config, so no truth for Fig. 5\n"
                        + first.get_title(loc="left"), fontsize="small", loc="left")
    else:
        first.set_title("Relative parameter errors (cf. paper Fig. 5)\n"
                        + first.get_title(loc="left"), fontsize="small", loc="left")
    if not names:
        first.text(0.5, 0.5, "no estimated parameters", transform=first.transAxes,
                   ha="center")
    axes[-1].set_xlabel("t [s]")
    return art


def robust_limits(values: Sequence[float], skip: float = 0.1) -> tuple[float, float] | None:
    """Y limits that leave out an early transient: the range of the first value, 0 and
    the values after the first ``skip`` of the run, with a margin; None when the whole
    range is less than three times that (nothing worth leaving out)."""
    vals = [v for v in values if math.isfinite(v)]
    if len(vals) < 20:
        return None
    body = [vals[0], 0.0, *vals[int(skip * len(vals)):]]
    lo, hi = min(body), max(body)
    span = hi - lo
    if span <= 0.0 or (max(vals) - min(vals)) < 3.0 * span:
        return None
    return lo - 0.1 * span, hi + 0.1 * span


def plot_forces(axes, rows: Sequence[dict], config=None) -> dict:
    """τ_u [N], τ_v [N], τ_r [N·m] vs time on three axes, ±tau_max dashed with the config."""
    t = _series(rows, "t")
    limits = config.scenario.model.tau_max if config is not None else (None, None, None)
    art = {}
    spec = (("tau_u", "tau_u [N]"), ("tau_v", "tau_v [N]"), ("tau_r", "tau_r [N·m]"))
    for ax, (key, label), lim in zip(axes, spec, limits, strict=True):
        (art[key],) = ax.plot(t, _series(rows, key), color="tab:blue")
        if lim is not None and math.isfinite(lim):
            art[f"{key}_max"] = ax.axhline(lim, ls="--", color="tab:red", lw=1.0)
            art[f"{key}_min"] = ax.axhline(-lim, ls="--", color="tab:red", lw=1.0)
        ax.set_ylabel(label)
        ax.grid(True, alpha=0.3)
    axes[0].set_title("Control forces and torque" + (", limits dashed" if config else ""))
    axes[-1].set_xlabel("t [s]")
    return art


def plot_lyapunov(ax, rows: Sequence[dict]) -> dict:
    """V4 (22) vs time on a log scale."""
    (line,) = ax.plot(_series(rows, "t"), _series(rows, "V4"), color="tab:purple")
    ax.set_yscale("log")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("V4")
    ax.set_title("Lyapunov function V4 (22), non-increasing by Theorem 1")
    ax.grid(True, which="both", alpha=0.3)
    return {"V4": line}


# ---- markdown --------------------------------------------------------------------------

CAPTIONS = {
    "trajectory": "Vessel trajectory and desired path in the horizontal plane "
                  "(the paper's Fig. 2).",
    "errors": "Position error ‖p − p_d‖ (log scale, 0.1 m dashed) and heading error "
              "ψ − ψ_d vs time (the paper's Fig. 3).",
    "current": "Current estimate v̂_c vs time, true current dashed, and the estimation "
               "error (the paper's Fig. 4).",
    "parameters": "Relative errors of the estimated damping coefficients, "
                  "100·(φ_u − φ̂)/φ_u, vs time, one panel per coefficient "
                  "(the paper's Fig. 5).",
    "parameters_raw": "Raw parameter estimates φ̂ vs time, one panel per coefficient in "
                      "its own unit; without the truth these are not the relative errors "
                      "of the paper's Fig. 5.",
    "forces": "Control forces τ_u, τ_v and torque τ_r vs time, actuator limits dashed "
              "(no figure in the paper).",
    "lyapunov": "Lyapunov function V4 (22) vs time, log scale (no figure in the paper; "
                "Theorem 1 says it does not increase).",
}


def _fmt_number(v: float) -> str:
    if not math.isfinite(v):
        return str(v)
    if v == 0.0:
        return "0"
    if 1e4 <= abs(v) < 1e9:
        return f"{v:.0f}"
    return f"{v:.5g}"


def format_value(v) -> str:
    """A summary value for a markdown cell: numbers to 5 digits, None as n/a."""
    if v is None:
        return "n/a"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return _fmt_number(v)
    if isinstance(v, dict):
        return ", ".join(f"`{k}` {format_value(x)}" for k, x in v.items())
    if isinstance(v, (list, tuple)):
        return ", ".join(format_value(x) for x in v)
    return str(v)


#: units of the summary's keys whose name does not say it (sim.metrics.summarize, the runs)
SUMMARY_UNITS = {
    "vc_hat": "m/s (north, east)", "max_abs_tau": "N, N, N·m",
    "control_effort": "N·s, N·s, N·m·s", "saturated_fraction": "fraction of the rows",
    "phi_rel_err_pct": "%", "phi_hat": "each term's own (φ·regressor in N or N·m)",
    "V4_max_increase": "V4's unit (22)", "wall_s": "s, wall clock", "steps": "control steps",
    "messages_per_s": "1/s, wall clock", "overrides": "", "config": "", "mode": "",
}
_SUFFIX_UNITS = (("_m_s", "m/s"), ("_hz", "Hz"), ("_pct", "%"), ("_rad", "rad"),
                 ("_deg", "deg"), ("_ms", "ms"), ("_m", "m"), ("_s", "s"))


def summary_unit(key: str) -> str:
    """The unit of a summary key: from :data:`SUMMARY_UNITS`, else its name's suffix."""
    if key in SUMMARY_UNITS:
        return SUMMARY_UNITS[key]
    for suffix, unit in _SUFFIX_UNITS:
        if key.endswith(suffix):
            return unit
    return ""


def _cell(text: str) -> str:
    return text.replace("|", "\\|")


def render_markdown(title: str, figures: dict[str, str], summary: dict | None,
                    skipped: dict[str, str] | None = None) -> str:
    """The report page: heading, summary table, then each figure with its caption.

    ``figures`` maps a figure name to its caption key in :data:`CAPTIONS`, in order;
    ``skipped`` a figure left out to the reason, said on the page.
    """
    lines = [f"# {title}", ""]
    for name, why in (skipped or {}).items():
        lines += [f"*{name}.png not drawn: {why}.*", ""]
    if summary:
        lines += ["| quantity | value | unit |", "|---|---|---|"]
        lines += [f"| `{_cell(k)}` | {_cell(format_value(v))} | {_cell(summary_unit(k))} |"
                  for k, v in summary.items()]
        lines.append("")
    for name, caption_key in figures.items():
        caption = CAPTIONS[caption_key]
        lines += [f"![{caption}]({name}.png)", "", f"*{caption}*", ""]
    return "\n".join(lines)


# ---- entry points ------------------------------------------------------------------------

def _pyplot():
    try:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        raise PlotExtraMissing(
            "the report needs matplotlib: pip install 'vesselguide[plot]'") from None
    return plt


#: Why the Lyapunov figure cannot be drawn from rows without V4.
NO_V4 = ("the input has no V4 (22), which needs the true current and parameters: a run "
         "CSV of sim or sitl has it, a replayed log does not")


def write_report(*, rows: list[dict], columns: Sequence[str], out_dir: str | Path,
                 summary: dict | None = None, config=None,
                 title: str = "vesselguide run",
                 skipped: dict[str, str] | None = None) -> dict[str, Path]:
    """Draw the figures into ``out_dir`` and write ``report.md`` there.

    Returns {name: path}: trajectory, errors, current, parameters, forces, lyapunov
    (only if the V4 column has values) and report (the markdown page). A figure left
    out is added to ``skipped`` (if given) with the reason, which the page also says.
    """
    skipped = {} if skipped is None else skipped
    plt = _pyplot()
    if not rows:
        raise ValueError("no rows to report on")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths: dict[str, Path] = {}
    captions: dict[str, str] = {}

    def figure(name: str, nrows: int, height_in: float, draw, caption_key: str = "",
               width_in: float = 7.5) -> None:
        fig, axes = plt.subplots(nrows, 1, sharex=True, figsize=(width_in, height_in))
        try:
            draw(axes)
            fig.suptitle(title, fontsize="small", x=0.01, ha="left")
            fig.tight_layout()
            paths[name] = out / f"{name}.png"
            fig.savefig(paths[name], dpi=120)
        finally:
            plt.close(fig)
        captions[name] = caption_key or name

    figure("trajectory", 1, 7.0, lambda ax: plot_trajectory(ax, rows, config), width_in=6.5)
    figure("errors", 2, 5.5, lambda axes: plot_errors(axes, rows))
    if config is not None:
        figure("current", 2, 5.5,
               lambda axes: plot_current(axes[0], rows, config, error_ax=axes[1]))
    else:
        figure("current", 1, 4.0, lambda ax: plot_current(ax, rows))
    names = _phi_names(columns)
    figure("parameters", max(1, len(names)), 1.2 + 1.5 * max(1, len(names)),
           lambda axes: plot_parameters(axes if len(names) > 1 else [axes], rows, names,
                                        config),
           "parameters" if config is not None else "parameters_raw")
    figure("forces", 3, 7.0, lambda axes: plot_forces(axes, rows, config))
    if _has_data(rows, "V4"):
        figure("lyapunov", 1, 4.0, lambda ax: plot_lyapunov(ax, rows))
    else:
        skipped["lyapunov"] = NO_V4

    paths["report"] = out / "report.md"
    text = render_markdown(title, captions, summary, skipped)
    atomic_write(paths["report"], lambda fh: fh.write(text))
    return paths


def report_from_csv(csv_path: str | Path, out_dir: str | Path, *, config=None,
                    summary: dict | None = None) -> dict[str, Path]:
    """:func:`write_report` on a run CSV written by :func:`sim.output.write_csv`."""
    columns, rows = read_csv(csv_path)
    return write_report(rows=rows, columns=columns, out_dir=out_dir, summary=summary,
                        config=config, title=f"vesselguide run: {Path(csv_path).name}")
