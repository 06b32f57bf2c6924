"""benchmarks.vs_autopilot without the firmware: which design vesselguide's omni side flies
(docs/vs-autopilot.md) and that each run's command carries it."""

import tomllib
from pathlib import Path

from cli_helpers import ROOT

from benchmarks import vs_autopilot as va


def _sets(cmd: list[str]) -> list[str]:
    return [cmd[i + 1] for i, a in enumerate(cmd) if a == "--set"]


def test_the_omni_side_flies_the_tuned_design_by_default_and_stock_is_untouched(tmp_path):
    tuned = tomllib.loads((ROOT / "configs" / "tuned" / "adaptive.toml").read_text())["design"]
    boats = va.boats()
    ours = va.run_command(boats["omni"], "vesselguide", "survey", 0.6, "across", tmp_path, 10)
    sets = _sets(ours)
    assert f"controller.K1=[{tuned['K1']}, {tuned['K1']}, {tuned['K1']}]" in sets
    assert f"controller.K2=[{tuned['K2']}, {tuned['K2']}, {tuned['K2']}]" in sets
    assert f"controller.current_observer_rad_s={tuned['current_observer_rad_s']}" in sets
    stock = va.run_command(boats["omni"], "stock", "survey", 0.6, "across", tmp_path, 10)
    assert not any(s.startswith("controller.K") for s in _sets(stock))  # no tuning of stock
    paper = va.run_command(va.boats("paper")["omni"], "vesselguide", "survey", 0.6, "across",
                           tmp_path, 10)
    assert not any(s.startswith("controller.K") for s in _sets(paper))
    # the same scenario otherwise: the mission, the current, the start
    assert [s for s in sets if not s.startswith("controller.")] == \
        [s for s in _sets(paper) if not s.startswith("controller.")]
    assert Path(ours[4]).name == "rover-omni-bundled.toml"


def test_an_unknown_design_is_refused_in_one_line(capsys):
    import pytest
    with pytest.raises(SystemExit) as exc:
        va.main(["--design", "fastest", "--out", "/nonexistent"])
    assert exc.value.code == 2
    assert "invalid choice: 'fastest'" in capsys.readouterr().err


def test_the_table_says_which_design_each_omni_run_flew(tmp_path):
    tuned = va.run_command(va.boats()["omni"], "vesselguide", "loop", 1.0, "across", tmp_path, 10)
    paper = va.run_command(va.boats("paper")["omni"], "vesselguide", "loop", 1.0, "across",
                           tmp_path, 10)
    recs = [{"boat": "omni", "mission": "loop", "current": 1.0, "direction": "across",
             "side": "vesselguide", "command": " ".join(c), "error": "timed out"}
            for c in (tuned, paper)]
    recs.append({"boat": "skid", "mission": "loop", "current": 1.0, "direction": "across",
                 "side": "vesselguide", "command": "x", "error": "timed out"})
    rows = va.table(recs).splitlines()[2:]
    assert "| vesselguide (tuned) |" in rows[0]
    assert "| vesselguide (paper gains) |" in rows[1]
    assert "| vesselguide | timed out |" in rows[2]
