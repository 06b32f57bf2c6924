"""bridge.analysis.report: the figures show the run's data, the page links them, matplotlib
is optional."""

import math
import re
import subprocess
import sys
from pathlib import Path

import pytest

from bridge.analysis.report import (
    PlotExtraMissing,
    plot_current,
    plot_forces,
    plot_parameters,
    plot_trajectory,
    render_markdown,
    report_from_csv,
    write_report,
)
from sim.metrics import summarize
from sim.output import write_csv

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
FIGURES = ("trajectory", "errors", "current", "parameters", "forces", "lyapunov")


@pytest.fixture(scope="module")
def short_run(paper):
    from sim.runner import Mode, run
    return run(paper, mode=Mode.SAMPLED, duration_s=60.0)


@pytest.fixture(scope="module")
def short_summary(paper, short_run):
    return summarize(short_run.rows, paper.model.unknown_names,
                     current_ned=paper.current_ned, phi_u_true=paper.model.phi_u)


def _axes(n=1):
    """Axes on a bare Figure: no pyplot, no global state to clean up."""
    from matplotlib.figure import Figure
    fig = Figure()
    return fig.subplots(n, 1) if n > 1 else fig.subplots()


def _column(rows, key):
    return [r[key] for r in rows]


@pytest.mark.slow
def test_every_figure_is_a_png_linked_from_the_report(tmp_path, short_run, short_summary,
                                                      paper_config):
    pytest.importorskip("matplotlib")
    paths = write_report(rows=short_run.rows, columns=list(short_run.columns),
                         out_dir=tmp_path / "rep", summary=short_summary, config=paper_config)
    assert set(paths) == {*FIGURES, "report"}
    for name in FIGURES:
        data = paths[name].read_bytes()
        assert paths[name] == tmp_path / "rep" / f"{name}.png"
        assert data[:8] == PNG_SIGNATURE, name
        assert len(data) > 5000, name
    md = paths["report"].read_text(encoding="utf-8")
    assert md.startswith("# vesselguide run")
    links = re.findall(r"!\[[^\]]*\]\(([^)]+)\)", md)
    assert sorted(links) == sorted(f"{n}.png" for n in FIGURES)
    for fig_no in (2, 3, 4, 5):
        assert f"Fig. {fig_no}" in md
    for key in short_summary:
        assert f"`{key}`" in md
    assert "| `duration_s` | 60 |" in md
    cell = re.search(r"^\| `final_pos_err_m` \| (\S+) \| m \|$", md, re.M).group(1)
    assert float(cell) == pytest.approx(short_summary["final_pos_err_m"], rel=1e-4)


@pytest.mark.slow
def test_lyapunov_figure_is_left_out_when_V4_is_unknown(tmp_path, short_run):
    pytest.importorskip("matplotlib")
    rows = [{**r, "V4": None} for r in short_run.rows]
    paths = write_report(rows=rows, columns=list(short_run.columns), out_dir=tmp_path)
    assert "lyapunov" not in paths
    assert not (tmp_path / "lyapunov.png").exists()
    md = paths["report"].read_text(encoding="utf-8")
    assert "](lyapunov.png)" not in md and "lyapunov.png not drawn: the input has no V4" in md


def test_trajectory_plots_the_run_east_right_north_up_and_the_whole_path(short_run,
                                                                         paper_config):
    pytest.importorskip("matplotlib")
    ax = _axes()
    art = plot_trajectory(ax, short_run.rows, paper_config)
    rows = short_run.rows
    vessel = art["vessel"]
    assert list(vessel.get_xdata()) == _column(rows, "y")  # east horizontal
    assert list(vessel.get_ydata()) == _column(rows, "x")  # north vertical
    assert list(art["desired"].get_xdata()) == _column(rows, "y_d")
    assert list(art["desired"].get_ydata()) == _column(rows, "x_d")
    # The start marker is the vessel's initial position (30 m N, 0 m E).
    assert list(art["start"].get_xdata()) == pytest.approx([0.0])
    assert list(art["start"].get_ydata()) == pytest.approx([30.0])
    # The path curve is the whole lemniscate (a = 40 m), also where the vessel never was.
    north = art["path"].get_ydata()
    assert max(north) == pytest.approx(40.0, abs=1e-6)
    assert min(north) == pytest.approx(-40.0, abs=1e-3)
    assert min(_column(rows, "x")) > -30.0
    assert ax.get_aspect() == 1.0
    assert ax.get_xlabel() == "east [m]" and ax.get_ylabel() == "north [m]"


def test_relative_parameter_errors_start_at_30_percent_and_end_at_the_summary(
        short_run, short_summary, paper_config, paper):
    pytest.importorskip("matplotlib")
    names = paper.model.unknown_names
    axes = _axes(len(names))
    art = plot_parameters(axes, short_run.rows, names, paper_config)
    assert list(art) == list(names)
    # one panel per coefficient, each on its own linear axis
    for ax, name in zip(axes, names, strict=True):
        assert ax.get_lines()[0] is art[name] and ax.get_yscale() == "linear"
        assert name in ax.get_title(loc="left")
    for name, line in art.items():
        assert line.get_xdata()[0] == 0.0
        assert line.get_ydata()[0] == pytest.approx(30.0, abs=1e-9), name
        assert line.get_ydata()[-1] == pytest.approx(short_summary["phi_rel_err_pct"][name])


def test_without_config_the_raw_estimates_are_plotted_and_the_title_says_so(short_run, paper):
    pytest.importorskip("matplotlib")
    names = paper.model.unknown_names
    axes = _axes(len(names))
    art = plot_parameters(axes, short_run.rows, names)
    for ax, (name, line) in zip(axes, art.items(), strict=True):
        assert list(line.get_ydata()) == _column(short_run.rows, f"phi_hat_{name}")
        assert ax.get_lines() == [line]  # mixed units never share an axis
    assert "raw" in axes[0].get_title(loc="left") and "no config" in axes[0].get_title(loc="left")
    # each panel is labelled with its coefficient's SI unit
    assert axes[0].get_ylabel() == "[kg/m]" and axes[3].get_ylabel() == "[kg·m²/rad²]"


def test_current_figure_shows_truth_and_error_norm(short_run, paper_config):
    pytest.importorskip("matplotlib")
    ax, err_ax = _axes(2)
    art = plot_current(ax, short_run.rows, paper_config, error_ax=err_ax)
    assert list(art["vc_hat_n"].get_ydata()) == _column(short_run.rows, "vc_hat_n")
    assert list(art["vc_n"].get_ydata()) == [1.0, 1.0]
    assert list(art["vc_e"].get_ydata()) == [-1.0, -1.0]
    expected = [math.hypot(1.0 - r["vc_hat_n"], -1.0 - r["vc_hat_e"]) for r in short_run.rows]
    assert list(art["error"].get_ydata()) == pytest.approx(expected)
    assert expected[0] == pytest.approx(math.hypot(0.3, 0.3))


def test_force_limits_are_the_vessels_tau_max(short_run, paper_config):
    pytest.importorskip("matplotlib")
    art = plot_forces(_axes(3), short_run.rows, paper_config)
    for key, lim in zip(("tau_u", "tau_v", "tau_r"), (600.0, 600.0, 100.0), strict=True):
        assert list(art[key].get_ydata()) == _column(short_run.rows, key)
        assert art[f"{key}_max"].get_ydata()[0] == lim
        assert art[f"{key}_min"].get_ydata()[0] == -lim


@pytest.mark.slow
def test_report_from_csv_reads_the_run_back(tmp_path, short_run, paper_config):
    pytest.importorskip("matplotlib")
    csv_path = tmp_path / "run.csv"
    write_csv(csv_path, short_run.columns, short_run.rows)
    paths = report_from_csv(csv_path, tmp_path / "rep", config=paper_config,
                            summary={"duration_s": 60.0})
    assert set(paths) == {*FIGURES, "report"}
    md = paths["report"].read_text(encoding="utf-8")
    assert "run.csv" in md.splitlines()[0]
    assert "| `duration_s` | 60 |" in md


def test_summary_table_formats_none_lists_dicts_and_escapes_pipes():
    summary = {"t_converge_s": None, "vc_hat": [0.99912, -1.00049],
               "phi_rel_err_pct": {"X_|u|u": 12.3456, "N_|r|r": None},
               "control_effort": [12345.6, 0.000123]}
    md = render_markdown("t", {}, summary)
    table = [line for line in md.splitlines() if line.startswith("|")]
    assert len(table) == 2 + len(summary)
    for line in table:  # every row has exactly the three cells of the header
        assert len(re.findall(r"(?<!\\)\|", line)) == 4, line
    assert "| `t_converge_s` | n/a | s |" in md
    assert "| 0.99912, -1.0005 | m/s (north, east) |" in md  # no Python tuple
    assert r"`X_\|u\|u` 12.346" in md and r"`N_\|r\|r` n/a" in md
    assert "| 12346, 0.000123 | N·s, N·s, N·m·s |" in md
    assert "(" not in md.replace("(north, east)", "").replace("(φ", "")


def test_without_matplotlib_write_report_asks_for_the_plot_extra(monkeypatch, tmp_path,
                                                                 short_run):
    monkeypatch.setitem(sys.modules, "matplotlib", None)
    monkeypatch.setitem(sys.modules, "matplotlib.pyplot", None)
    with pytest.raises(PlotExtraMissing, match=r"pip install 'vesselguide\[plot\]'") as exc:
        write_report(rows=short_run.rows, columns=list(short_run.columns), out_dir=tmp_path)
    assert str(exc.value) == "the report needs matplotlib: pip install 'vesselguide[plot]'"
    assert list(tmp_path.iterdir()) == []


def test_importing_the_module_does_not_need_matplotlib():
    code = ("import sys; sys.modules['matplotlib'] = None; import bridge.analysis.report; "
            "assert 'matplotlib.pyplot' not in sys.modules")
    subprocess.run([sys.executable, "-c", code], check=True,
                   cwd=Path(__file__).resolve().parent.parent)


@pytest.mark.slow
def test_report_command_line_from_a_csv_and_from_a_tlog(tmp_path):
    pytest.importorskip("matplotlib")
    from cli_helpers import ROOT, explain, run_cli
    paper = ROOT / "configs" / "paper.toml"
    p = run_cli("sim", paper, "--duration", "30", "--report", tmp_path / "a", cwd=tmp_path)
    assert p.returncode == 0, explain(p)
    assert (tmp_path / "a" / "report.md").exists() and (tmp_path / "a" / "trajectory.png").exists()
    p = run_cli("sitl", paper, "--duration", "10", "--log", tmp_path / "r.tlog", cwd=tmp_path)
    assert p.returncode == 0, explain(p)
    p = run_cli("report", tmp_path / "r.tlog", "--out-dir", tmp_path / "b", paper,
                cwd=tmp_path)
    assert p.returncode == 0, explain(p)
    md = (tmp_path / "b" / "report.md").read_text()
    assert "](errors.png)" in md and (tmp_path / "b" / "errors.png").stat().st_size > 5000
    # a replayed log has no V4: the sixth figure is not drawn, and both outputs say why
    assert not (tmp_path / "b" / "lyapunov.png").exists()
    assert "lyapunov.png not drawn" in p.stderr and "lyapunov.png not drawn" in md
    assert "wrote 5 figures" in p.stdout


def test_replay_progress_bar_only_on_a_terminal():
    import io

    from bridge.replay.player import tty_progress

    class Tty(io.StringIO):
        def isatty(self):
            return True

    assert tty_progress(io.StringIO()) is None
    out = Tty()
    show = tty_progress(out)
    show(0.5)
    show(1.0)
    text = out.getvalue()
    assert "\rreplay [" in text and " 50.0 %" in text and text.endswith("100.0 %\n")


def test_errors_figure_is_logarithmic_with_the_convergence_line(short_run):
    pytest.importorskip("matplotlib")
    from bridge.analysis.report import plot_errors
    ax_p, ax_h = _axes(2)
    art = plot_errors((ax_p, ax_h), short_run.rows)
    assert ax_p.get_yscale() == "log"
    assert list(art["threshold"].get_ydata()) == [0.1, 0.1]
    assert list(art["pos_err"].get_ydata()) == _column(short_run.rows, "pos_err")


def test_the_path_is_drawn_thin_on_top_of_the_vessel(short_run, paper_config):
    pytest.importorskip("matplotlib")
    art = plot_trajectory(_axes(), short_run.rows, paper_config)
    assert art["path"].get_zorder() > art["vessel"].get_zorder()
    assert art["path"].get_linewidth() < art["vessel"].get_linewidth()


def test_coefficient_units_follow_from_the_regressor():
    from bridge.analysis.report import coefficient_unit
    assert coefficient_unit("X_|u|u") == "kg/m"  # N = kg/m · (m/s)²
    assert coefficient_unit("X_u") == "kg/s"
    assert coefficient_unit("N_r") == "kg·m²/(s·rad)"
    assert coefficient_unit("N_|u|u") == "kg"


def _sim_with_summary(tmp_path, capsys, monkeypatch, *extra):
    from cli_helpers import ROOT, explain, main_in_process
    p = main_in_process(["sim", "configs/paper.toml", "--duration", "20", "--out",
                         tmp_path / "run.csv", "--summary", tmp_path / "summary.json", *extra],
                        capsys, monkeypatch, cwd=ROOT)
    assert p.returncode == 0, explain(p)


@pytest.mark.slow
def test_report_takes_the_config_from_the_summary_beside_the_csv(tmp_path, capsys,
                                                                  monkeypatch):
    pytest.importorskip("matplotlib")
    from cli_helpers import ROOT, explain, main_in_process
    _sim_with_summary(tmp_path, capsys, monkeypatch, "--set", "current.north_m_s=0.5")
    p = main_in_process(["report", tmp_path / "run.csv", "--out-dir", tmp_path / "rep"],
                        capsys, monkeypatch, cwd=ROOT)
    assert p.returncode == 0, explain(p)
    assert "configs/paper.toml (recorded in" in p.stderr and "current.north_m_s=0.5" in p.stderr
    assert "wrote 6 figures" in p.stdout
    md = (tmp_path / "rep" / "report.md").read_text()
    assert "| `duration_s` | 20 |" in md  # the summary found beside the CSV is tabulated
    assert "Fig. 5" in md and "Raw parameter estimates" not in md


@pytest.mark.slow
def test_report_says_plainly_when_it_has_no_config(tmp_path, capsys, monkeypatch):
    pytest.importorskip("matplotlib")
    import json

    from cli_helpers import ROOT, explain, run_cli
    _sim_with_summary(tmp_path, capsys, monkeypatch)
    s = json.loads((tmp_path / "summary.json").read_text())
    s["config"] = "gone/missing.toml"
    (tmp_path / "summary.json").write_text(json.dumps(s))
    p = run_cli("report", tmp_path / "run.csv", "--out-dir", tmp_path / "rep", cwd=ROOT)
    assert p.returncode == 0, explain(p)
    assert "names the config gone/missing.toml, which is not there" in p.stderr
    assert "Raw parameter estimates" in (tmp_path / "rep" / "report.md").read_text()


def test_report_of_a_file_that_is_not_a_run_csv_is_one_line(tmp_path, capsys, monkeypatch):
    from cli_helpers import main_in_process  # the README.md case also runs as a subprocess
    for name, text in (("README.md", "# a title\n\nsome, text\n"),
                       ("other.csv", "a,b\n1,2\n")):
        (tmp_path / name).write_text(text)
        p = main_in_process(["report", tmp_path / name, "--out-dir", tmp_path / "rep"], capsys,
                            monkeypatch, cwd=tmp_path)
        assert p.returncode == 2
        lines = p.stderr.strip().splitlines()
        assert len(lines) == 1 and "not a run CSV" in lines[0] and "Traceback" not in p.stderr


def test_a_summary_or_config_of_another_run_is_named_as_such(short_run, short_summary,
                                                              paper_config):
    from bridge.analysis.report import config_mismatch, format_value, summary_mismatch
    from sim.config import load
    rows, cols = short_run.rows, list(short_run.columns)
    assert summary_mismatch(short_summary, rows) is None
    other = dict(short_summary, final_pos_err_m=short_summary["final_pos_err_m"] + 1.0)
    why = summary_mismatch(other, rows)
    assert why is not None and "final_pos_err_m" in why
    # both sides are named: the summary's value and the run's
    assert format_value(other["final_pos_err_m"]) in why
    assert format_value(short_summary["final_pos_err_m"]) in why
    assert config_mismatch(paper_config, rows, cols) is None
    circle = load("configs/circle.toml")
    why = config_mismatch(circle, rows, cols)
    assert why is not None and "desired point" in why and "config's path" in why


def test_report_refuses_a_summary_or_config_of_another_run(tmp_path, capsys, monkeypatch):
    from cli_helpers import ROOT, main_in_process
    for name in ("paper", "circle"):
        p = main_in_process(["sim", f"configs/{name}.toml", "--duration", "3", "--out",
                             tmp_path / f"{name}.csv", "--summary", tmp_path / f"{name}.json"],
                            capsys, monkeypatch, cwd=ROOT)
        assert p.returncode == 0
    p = main_in_process(["report", tmp_path / "circle.csv", "--out-dir", tmp_path / "rep",
                         "--summary", tmp_path / "paper.json"], capsys, monkeypatch, cwd=ROOT)
    assert p.returncode == 2 and "paper.json is not the summary of" in p.stderr
    p = main_in_process(["report", tmp_path / "circle.csv", "--out-dir", tmp_path / "rep",
                         "configs/paper.toml"], capsys, monkeypatch, cwd=ROOT)
    assert p.returncode == 2 and "are not the same scenario" in p.stderr
    assert "CONFIG configs/paper.toml" in p.stderr
    assert "configs/paper.toml" in p.stderr and "circle.csv" in p.stderr
    assert not (tmp_path / "rep").exists()


def test_fig5_leaves_out_an_early_transient_and_fig2_shows_the_desired_point(short_run,
                                                                             paper_config):
    pytest.importorskip("matplotlib")
    from bridge.analysis.report import plot_parameters, robust_limits
    values = [30.0, -2400.0, -900.0] + [30.0 - 0.3 * k for k in range(97)]
    lo, hi = robust_limits(values)
    assert lo < min(values[3:]) and hi > max(values[3:]) and lo > -900.0
    assert robust_limits([30.0 - 0.3 * k for k in range(100)]) is None
    truth = {t.name: t.coefficient for t in paper_config.scenario.model.unknown_terms}
    rows = [{"t": float(k),
             "phi_hat_X_|u|u": truth["X_|u|u"] * (1.0 - v / 100.0),  # a -2400 % transient
             "phi_hat_Y_|r|v": truth["Y_|r|v"] * (1.0 - (30.0 - 0.3 * k) / 100.0)}
            for k, v in enumerate(values)]
    names = ["X_|u|u", "Y_|r|v"]
    import matplotlib.pyplot as plt
    fig, axes = plt.subplots(2, 1)
    art = plot_parameters(axes, rows, names, paper_config)
    assert "X_|u|u_clipped" in art and "Y_|r|v_clipped" not in art
    assert axes[0].get_ylim()[0] > -2000.0
    plt.close(fig)
    art = plot_trajectory(_axes(), short_run.rows, paper_config)
    assert art["desired"].get_zorder() > art["path"].get_zorder()
    assert art["desired"].get_linestyle() == "None" and art["desired"].get_marker() == "o"
