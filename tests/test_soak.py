"""The soak's pieces: the plant's periodic GNSS outage and the soak's figures and verdicts
(benchmarks/soak.py; the 6 h run itself is a benchmark, docs/robustness.md)."""

import math

import pytest
from conftest import PAPER

from benchmarks.soak import figures
from sim.config import ConfigError, loads
from sim.plant_config import plant_settings


def _plant(*sets):
    return plant_settings(loads(PAPER.read_text(), str(PAPER), overrides=sets))


def test_a_periodic_gnss_outage_withholds_positions_in_its_windows_only():
    s = _plant("plant.gnss_outage_start_s=900", "plant.gnss_outage_s=20",
               "plant.gnss_outage_period_s=1800")
    assert not s.in_gnss_outage(899.95)
    assert s.in_gnss_outage(900.0) and s.in_gnss_outage(919.95)
    assert not s.in_gnss_outage(920.0)
    assert s.in_gnss_outage(2700.0) and not s.in_gnss_outage(2720.0)
    once = _plant("plant.gnss_outage_start_s=10", "plant.gnss_outage_s=5")
    assert once.in_gnss_outage(12.0) and not once.in_gnss_outage(1812.0)
    assert not _plant().in_gnss_outage(900.0)  # none by default
    with pytest.raises(ConfigError, match="gnss_outage_s"):
        _plant("plant.gnss_outage_s=-1")


def _samples(rss_end):
    # 4 windows of 100 s, 20 steps/s of vehicle time at 200 steps per wall second
    return [dict(wall_s=t / 10.0, t_s=float(t), rows=20 * t,
                 bridge_rss_mb=60.0 + (rss_end - 60.0) * t / 400.0, plant_rss_mb=50.0)
            for t in range(0, 401, 10)]


def test_the_soak_verdicts_can_fail():
    rows = [dict(t=float(t), pos_err=0.1) for t in range(401)]
    ok = figures(rows, [None] * 8000, _samples(61.0), 400.0, 100.0, 20.0)
    assert all(ok["targets"].values())
    assert ok["rms_first_m"] == pytest.approx(0.1)
    assert ok["step_rate_first"] == pytest.approx(200.0)
    grew = figures(rows, [], _samples(90.0), 400.0, 100.0, 20.0)
    assert grew["bridge_rss_growth_mb"] == pytest.approx(30.0 - 7.5)
    assert not grew["targets"]["rss_growth_le_10mb"]
    worse = [dict(r, pos_err=0.3 if r["t"] >= 300 else 0.1) for r in rows]
    w = figures(worse, [], _samples(61.0), 400.0, 100.0, 20.0)
    assert not w["targets"]["rms_each_window_le_2x_first"]
    assert math.isclose(w["rms_max_ratio_to_first"], 3.0)
    slow = _samples(61.0)
    for s in slow:
        if s["t_s"] > 300:
            s["wall_s"] = 30.0 + (s["t_s"] - 300) / 5.0  # 100 wall s per 500 steps
    assert not figures(rows, [], slow, 400.0, 100.0, 20.0)["targets"]["no_step_rate_decline"]


def test_the_step_rate_verdict_uses_the_bridges_cpu_per_step_when_sampled():
    rows = [dict(t=float(t), pos_err=0.1) for t in range(401)]
    loaded = _samples(61.0)  # the wall rate halves in the last window (a busy machine) …
    for s in loaded:
        s["wall_s"] = s["t_s"] / 10.0 if s["t_s"] <= 300 else 30.0 + (s["t_s"] - 300) / 5.0
        s["bridge_cpu_s"] = s["rows"] * 1e-3  # … at 1 ms of CPU per step throughout
    f = figures(rows, [], loaded, 400.0, 100.0, 20.0)
    assert f["bridge_cpu_ms_per_step_last"] == pytest.approx(1.0)
    assert f["targets"]["no_step_rate_decline"]
    for s in loaded:  # the bridge itself slower: 1.5 ms per step in the last window
        if s["t_s"] > 300:
            s["bridge_cpu_s"] = 6.0 + (s["rows"] - 6000) * 1.5e-3
    assert not figures(rows, [], loaded, 400.0, 100.0, 20.0)["targets"]["no_step_rate_decline"]


def test_each_gnss_drop_gives_its_peak_and_the_time_back_within_2x_the_rms_before():
    from benchmarks.soak import drops

    def err(t):  # drops at 50 and 150 s (20 s each); back below 0.2 m 30 s after the first
        if 50 <= t < 100:
            return 5.0 if t < 70 else (0.5 if t < 100 else 0.1)
        if t >= 150:
            return 3.0  # the second never comes back
        return 0.1
    rows = [dict(t=float(t), pos_err=err(t)) for t in range(201)]
    first, second = drops(rows, 200.0, 100.0, 20.0, before_s=40.0, hold_s=10.0)
    assert (first["start_s"], first["end_s"]) == (50.0, 70.0)
    assert first["rms_before_m"] == pytest.approx(0.1) and first["peak_m"] == 5.0
    assert first["back_within_2x_s"] == pytest.approx(30.0)
    assert second["back_within_2x_s"] is None and second["peak_m"] == 3.0
    f = figures(rows, [], _samples(61.0), 200.0, 100.0, 20.0)
    assert f["drops_not_back"] == 1 and f["drop_back_max_s"] is None
