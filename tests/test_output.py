"""The terminal summary says what the figures mean, without contradicting itself."""

from sim.metrics import summarize
from sim.output import human_summary


def _summary(paper, rows, **extra):
    s = summarize(rows, paper.model.unknown_names, current_ned=paper.current_ned,
                  phi_u_true=paper.phi_u_true)
    s.update(extra)
    return s


def test_the_V4_line_says_increase_only_when_there_was_one(paper, sampled_run):
    rows = sampled_run.rows
    s = _summary(paper, rows, mode="sampled")
    assert s["V4_max_increase"] > 0  # the zero-order hold of the sampled loop
    line = next(x for x in human_summary(s).splitlines() if x.startswith("V4"))
    assert f"largest increase between samples {s['V4_max_increase']:+.3g}" in line
    assert "zero-order hold" in line and "decreas" not in line
    s["V4_max_increase"] = -2.5e-7
    line = next(x for x in human_summary(s).splitlines() if x.startswith("V4"))
    assert "never increased" in line and "+" not in line


def test_the_rms_window_is_the_run_when_it_is_shorter_than_100_s(paper, sampled_run):
    rows = sampled_run.rows
    full = _summary(paper, rows)
    assert full["rms_window_s"] == 100.0
    assert "RMS error last 100 s" in human_summary(full)
    short = _summary(paper, rows[:31])  # t = 0 … 30 s
    assert short["rms_window_s"] == 30.0
    text = human_summary(short)
    assert "last 100" not in text and "whole run (30 s)" in text
    pos = [r["pos_err"] for r in rows[:31]]
    assert short["rms_pos_err_last_100s_m"] == (sum(e * e for e in pos) / 31) ** 0.5
