"""bridge/sitl/bundled.py's read_logs: only the rows a merge uses are converted, and the
merged table is the one the whole logs give."""

from __future__ import annotations

import csv
import random
from pathlib import Path

from bridge.daemon.loop import state_columns
from bridge.sitl.bundled import read_logs
from bridge.sitl.truth import merge, on_truth_grid
from sim.config import load
from sim.output import read_csv

ROOT = Path(__file__).resolve().parent.parent
TRUTH = ("t_ms", "x", "y", "psi", "u_r", "v_r", "r", "tau_u", "tau_v", "tau_r")


def _write(path: Path, cols, rows, partial: bool = False) -> None:
    with path.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(cols)
        w.writerows(rows)
        if partial:
            fh.write("12345,1.0\n")  # a child killed mid-write


def test_read_logs_gives_the_table_the_whole_logs_give(tmp_path):
    cfg = load(ROOT / "configs" / "paper.toml")
    sc = cfg.scenario
    rng = random.Random(4)
    truth = [[t, *(rng.uniform(-1, 1) for _ in TRUTH[1:])] for t in range(0, 20_050, 50)]
    cols = state_columns(sc.model.unknown_names)
    times = sorted(rng.sample(range(0, 20_000), 300) + [1000, 1000, 2000, 2000])
    states = [[t, *(rng.uniform(0.1, 0.9) for _ in cols[1:])] for t in times]
    _write(tmp_path / "truth.csv", TRUTH, truth, partial=True)
    _write(tmp_path / "states.csv", cols, states, partial=True)
    whole_t = read_csv(tmp_path / "truth.csv", omit_empty=True, skip_partial=True).rows
    whole_s = read_csv(tmp_path / "states.csv", omit_empty=True, skip_partial=True).rows
    t, s, n = read_logs(tmp_path / "truth.csv", tmp_path / "states.csv", 1.0)
    assert n == len(whole_s) == len(states)
    assert len(s) < len(whole_s) / 5  # only what the merge pairs
    want = merge(cfg, on_truth_grid(whole_t, 1.0), whole_s)
    assert want and merge(cfg, on_truth_grid(t, 1.0), s) == want
