"""The benchmark suite (benchmarks/): that it produces every figure, well formed.

No timing thresholds here (timing belongs in the benchmarks themselves): the quick run
is checked for completeness and consistency only.
"""

import dataclasses
import datetime as dt
import json
import math
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))  # the benchmarks package lives at the top of the repo

from benchmarks import FIGURES, report, run  # noqa: E402
from benchmarks.closedloop import run_loop  # noqa: E402
from benchmarks.suite import CONTROLLERS, QUICK  # noqa: E402


@pytest.fixture(scope="module")
def quick(tmp_path_factory):
    out = tmp_path_factory.mktemp("bench") / "results.json"
    # the quick sizes, smaller still where only wall time grows (what is checked here is
    # that every figure is produced and well formed, not its value)
    tiny = dataclasses.replace(QUICK, latency_samples=60, sitl_duration_s=30.0,
                               memory_sitl_duration_s=10.0, sampled_repeats=1,
                               replay_repeats=1, campaign_runs=40, campaign_duration_s=5.0,
                               campaign_chunk=20)
    results = run(quick=True, out=out, log=lambda line: None, sizes=tiny)
    return results, out


@pytest.mark.slow
def test_every_figure_is_produced_finite_positive_and_ordered(quick):
    results, _ = quick
    figs = results["figures"]
    assert set(FIGURES) <= set(figs)
    for key in FIGURES:
        f = figs[key]
        assert f["repeats"] >= 1 and f["repeats"] == len(f["values"]), key
        for stat in ("min", "median", "max"):
            assert math.isfinite(f[stat]) and f[stat] > 0.0, (key, stat, f[stat])
        assert f["min"] <= f["median"] <= f["max"], key
        assert f["min"] == min(f["values"]) and f["max"] == max(f["values"]), key
        assert f["unit"] and f["label"], key


@pytest.mark.slow
def test_a_target_is_judged_on_the_median(quick):
    results, _ = quick
    judged = [f for f in results["figures"].values() if "target" in f]
    assert {"controller_step_median_us", "closed_loop_plant_steps_per_s", "sampled_run_wall_s",
            "sitl_wall_s", "sitl_realtime_factor", "latency_p99_ms",
            "replay_messages_per_s"} <= {k for k, f in results["figures"].items()
                                         if "target" in f}
    for f in judged:
        t = f["target"]
        expect = f["median"] <= t["value"] if t["op"] == "<=" else f["median"] >= t["value"]
        assert f["met"] is expect


@pytest.mark.slow
def test_results_json_has_the_machine_versions_and_date(quick):
    results, out = quick
    data = json.loads(out.read_text(encoding="utf-8"))
    assert data == json.loads(json.dumps(results))  # what was returned is what was written
    for key in ("platform", "processor", "cpu_count"):
        assert data["machine"][key], key
    assert data["python"] == sys.version.split()[0]
    import numpy
    assert data["numpy"] == numpy.__version__
    when = dt.datetime.fromisoformat(data["date"])
    assert abs((dt.datetime.now(dt.UTC) - when).total_seconds()) < 3600
    assert data["quick"] is True
    assert set(data["source"]) == {"commit", "modified"}


@pytest.mark.slow
def test_latency_samples_were_all_answered(quick):
    f = quick[0]["figures"]["latency_p99_ms"]
    assert f["samples"] == f["samples_per_session"] * f["sessions"] > 0
    assert f["missed"] == 0
    assert f["pooled_p50"] <= f["pooled_p99"] <= f["pooled_max"]


@pytest.mark.slow
def test_quality_tables_cover_both_scenarios_and_every_controller(quick):
    results, _ = quick
    text = report(results)
    for scenario in ("paper", "circle"):
        table = results["quality"][scenario]["controllers"]
        assert set(table) == set(CONTROLLERS)
        for key, q in table.items():
            assert math.isfinite(q["rms_pos_err_last_m"]) and q["rms_pos_err_last_m"] > 0, key
            axes = q["effort_u_N_s"] + q["effort_v_N_s"] + q["effort_r_N_m_s"]
            assert q["effort_total"] == pytest.approx(axes) and axes > 0, key
            assert q["t_converge_s"] is None or 0.0 <= q["t_converge_s"] <= q["duration_s"]
            assert q["label"] in text
    assert "| controller step (median) |" in text


@pytest.mark.slow
def test_the_oracle_starts_from_the_truth_and_the_fixed_one_from_the_config(quick, paper):
    """(b) and (c) differ only in their initial estimates: same first τ would mean the
    oracle was not given the truth."""
    q = quick[0]["quality"]["paper"]["controllers"]
    assert q["oracle"]["effort_total"] != q["wrong_fixed"]["effort_total"]


def test_the_benchmark_loop_reproduces_the_runner_for_the_adaptive_controller(paper):
    """The quality tables' loop is sim.runner's sampled loop, row for row."""
    from sim.runner import Mode
    from sim.runner import run as sim_run
    ref = sim_run(paper, mode=Mode.SAMPLED, duration_s=30.0)
    mine = run_loop(paper, paper.controller, paper.initial_controller_state, duration_s=30.0)
    assert len(mine.rows) == len(ref.rows) == 31
    for a, b in zip(mine.rows, ref.rows, strict=True):
        for k in ("t", "pos_err", "heading_err", "tau_u", "tau_v", "tau_r", "saturated"):
            assert a[k] == b[k], k


@pytest.mark.slow
def test_the_command_line_has_help():
    p = subprocess.run([sys.executable, "-m", "benchmarks", "--help"], cwd=ROOT,
                       capture_output=True, text=True, timeout=60)
    from cli_helpers import explain
    assert p.returncode == 0, explain(p)
    assert "--quick" in p.stdout and "quick.json" in p.stdout


def test_peak_rss_is_the_commands_own_not_this_processs(tmp_path):
    """A child spawned from a large process counts the parent's pre-exec address space;
    the wrapper's figure must not (this test process is well over 100 MB with numpy)."""
    from benchmarks.rss_wrapper import read_rss_mb, wrapped
    out = tmp_path / "rss.json"
    code = "x = bytearray(40 * 2**20)\nfor i in range(0, len(x), 4096): x[i] = 1"
    p = subprocess.run(wrapped([sys.executable, "-S", "-c", code], out), timeout=60)
    assert p.returncode == 0
    mb = read_rss_mb(out)
    assert 40.0 <= mb < 60.0, mb


def test_a_quick_run_never_overwrites_the_tracked_results():
    from benchmarks.suite import DEFAULT_OUT, ROOT, default_out
    assert default_out(quick=False) == DEFAULT_OUT == ROOT / "benchmarks" / "results.json"
    quick = default_out(quick=True)
    assert not quick.is_absolute() and quick.parts[0] == "out"


@pytest.mark.slow
def test_the_results_page_section_is_rewritten_between_its_markers_only(quick, tmp_path):
    from benchmarks.suite import PAGE_BEGIN, PAGE_END, page_section, write_page
    results, _ = quick
    page = tmp_path / "results.md"
    page.write_text(f"# Results\n\nhand-written before\n\n{PAGE_BEGIN}\nold figures\n{PAGE_END}\n"
                    "\nhand-written after\n")
    assert write_page(results, page)
    text = page.read_text()
    assert "old figures" not in text
    assert text.startswith("# Results\n\nhand-written before\n\n" + PAGE_BEGIN)
    assert text.endswith(PAGE_END + "\n\nhand-written after\n")
    section = page_section(results)
    assert section in text
    for key in FIGURES:  # every figure's label, and the run's date and machine
        assert results["figures"][key]["label"] in section, key
    assert results["date"] in section and "load average" in section
    again = page.read_text()
    assert write_page(results, page) and page.read_text() == again  # idempotent
    bare = tmp_path / "bare.md"
    bare.write_text("no markers here\n")
    assert not write_page(results, bare) and bare.read_text() == "no markers here\n"
    assert not write_page(results, tmp_path / "missing.md")


@pytest.mark.slow
def test_issue24_ratios_are_printed_against_anchors_of_the_same_run(quick):
    from benchmarks.suite import ratio_table
    results, _ = quick
    f = results["figures"]
    # the plant's ratio is the anchor's step time over ours, repeat by repeat
    ratios = [a / b for a, b in zip(f["pvs_supply_step_us"]["values"],
                                    f["plant_step_us"]["values"], strict=True)]
    assert f["plant_step_vs_pvs_ratio"]["values"] == pytest.approx(ratios, rel=1e-12)
    assert f["campaign_wall_s"]["runs"] == 40
    table = results["markdown"]["ratios"]
    assert "supply-vessel Euler step" in table and "vesselguide sim" in table
    link = results["link"]
    if "absent" in link:
        assert "perf_link.py absent" in table
    # a perf_link figure, whatever the module returns, gets its own row
    fake = {**results, "link": {"lockstep": {"label": "lockstep vs in-process", "ours": 4.0,
                                             "anchor": 2.0, "ratio": 2.0, "goal": "≤ 2×",
                                             "met": True, "unit": "s"}}}
    row = [line for line in ratio_table(fake).splitlines() if "lockstep vs" in line]
    assert row == ["| lockstep vs in-process | 4 s | 2 s | 2× | ≤ 2× | met |"]


def test_the_supply_vessel_anchor_moves_and_stays_finite():
    import numpy as np

    from benchmarks.anchors import SupplyVesselStep
    v = SupplyVesselStep()
    eta, nu, n = v.initial()
    for _ in range(500):  # 10 s with the main propellers commanded to 100 RPM
        eta, nu, n = v.step(eta, nu, n, np.array([0.0, 0.0, 100.0, 100.0]), 0.02)
    assert np.all(np.isfinite(eta)) and eta[0] > 1.0 and nu[0] > 0.1
    assert n[2] == pytest.approx(100.0 * (1 - (1 - 0.02) ** 500), rel=1e-9)


def _link_figures(**over):
    fig = {"duration_s": 600.0, "sitl_wall_s": 3.0, "sim_wall_s": 2.0, "sitl_vs_sim": 1.5,
           "replay_msg_per_s": 40000.0, "pymavlink_scan_msg_per_s": 20000.0,
           "replay_vs_pymavlink": 2.0, "latency_samples": 100, "latency_p50_ms": 0.2,
           "latency_p99_ms": 0.6, "sitl_peak_rss_mb": 60.0, "replay_peak_rss_mb": 61.0,
           "bridge_peak_rss_mb": None}
    return {**fig, **over}


def test_perf_link_rows_judge_each_goal_on_its_own_side():
    from benchmarks.perf_link import rows
    r = rows(_link_figures())
    assert r["lockstep"]["met"] and r["replay"]["met"] and not r["latency"]["met"]
    assert r["lockstep"]["ratio"] == 1.5 and r["replay"]["anchor"] == 20000.0
    assert "rss_bridge" not in r and r["rss_sitl"]["ours"] == 60.0  # no figure: no row
    assert r["rss_sitl"]["met"] and not rows(_link_figures(replay_peak_rss_mb=99.0)
                                             )["rss_replay"]["met"]
    r = rows(_link_figures(sitl_vs_sim=2.5, replay_vs_pymavlink=1.2, latency_p99_ms=0.5))
    assert not r["lockstep"]["met"] and not r["replay"]["met"] and r["latency"]["met"]


@pytest.mark.slow
def test_the_ratios_section_is_rewritten_between_its_own_markers(quick, tmp_path):
    from benchmarks.perf_link import rows
    from benchmarks.suite import (
        PAGE_BEGIN,
        PAGE_END,
        RATIOS_BEGIN,
        RATIOS_END,
        ratios_section,
        write_ratios,
    )
    results, _ = quick
    results = {**results, "link": rows(_link_figures())}
    page = tmp_path / "results.md"
    page.write_text(f"intro\n\n{RATIOS_BEGIN}\nold ratios\n{RATIOS_END}\n\n{PAGE_BEGIN}\n"
                    f"suite\n{PAGE_END}\n")
    assert write_ratios(results, page)
    text = page.read_text()
    assert "old ratios" not in text and f"{PAGE_BEGIN}\nsuite\n{PAGE_END}" in text
    section = ratios_section(results)
    assert section in text and "--write-results" in section
    assert "| `replay` of that 600 s tlog vs pymavlink's `recv_match` scan of it | 40 000 " \
           "msg/s | 20 000 msg/s | 2× | ≥ 1.5× | met |" in section
    bare = tmp_path / "bare.md"
    bare.write_text("no markers\n")
    assert not write_ratios(results, bare) and bare.read_text() == "no markers\n"


def test_the_ratios_section_judges_idle_by_the_load_before_its_own_work(quick):
    """The end's 1-min load average holds the benchmark's own campaign workers: a run that
    starts idle is an idle machine's whatever its end says; one that starts loaded is not."""
    from benchmarks.perf_link import rows
    from benchmarks.suite import ratios_section
    results, _ = quick
    results = {**results, "link": rows(_link_figures())}

    def said(start, end):
        m = {**results["machine"], "loadavg_1_5_15_start": [start, 0.0, 0.0],
             "loadavg_1_5_15_end": [end, 0.0, 0.0]}
        return ratios_section({**results, "machine": m})
    assert "an idle machine (load average 0.2 at the start; 0.9 at the end" in said(0.2, 0.9)
    assert "**loaded**" not in said(0.2, 0.9)
    assert "a **loaded** machine (load average 1.5 at the start" in said(1.5, 0.3)


@pytest.mark.parametrize("args, says", [
    (["--write-results"], "go with --ratios"),
    (["--campaign-runs", "5"], "go with --ratios"),
    (["--ratios", "--campaign-runs", "0"], "0"),
])
def test_bench_ratio_options_are_checked_before_anything_runs(args, says):
    p = subprocess.run([sys.executable, "-m", "bridge.cli", "bench", *args], cwd=ROOT,
                       capture_output=True, text=True, timeout=60)
    assert p.returncode == 2, p.stderr
    assert says in p.stderr and "Traceback" not in p.stderr
