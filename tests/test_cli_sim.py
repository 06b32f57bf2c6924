"""`vesselguide sim` end to end, through a subprocess."""

import json
import math

import pytest
from cli_helpers import ROOT, explain, run_cli

from sim.output import read_csv

REQUIRED_COLUMNS = ("t, x, y, psi, u_r, v_r, r, gamma, gamma_dot, x_d, y_d, psi_d, pos_err, "
                    "heading_err, zeta, vc_hat_n, vc_hat_e, tau_u, tau_v, tau_r, V4").split(", ")
REQUIRED_SUMMARY = ("duration_s final_pos_err_m final_heading_err_rad t_converge_s "
                    "rms_pos_err_last_100s_m vc_hat vc_err_m_s phi_rel_err_pct "
                    "V4_max_increase max_abs_tau wall_s").split()


@pytest.mark.slow
def test_sim_of_the_paper_writes_csv_and_summary(tmp_path):
    p = run_cli("sim", ROOT / "configs" / "paper.toml", "--out", tmp_path / "run.csv",
                "--summary", tmp_path / "s.json", cwd=tmp_path)
    assert p.returncode == 0, explain(p)
    assert "final path error" in p.stdout
    cols, rows = read_csv(tmp_path / "run.csv")
    for c in REQUIRED_COLUMNS:
        assert c in cols, c
    for name in ("X_|u|u", "Y_|r|v", "Y_|v|v", "N_|r|r"):
        assert f"phi_hat_{name}" in cols
    assert len(rows) == 601 and rows[-1]["t"] == 600.0
    s = json.loads((tmp_path / "s.json").read_text())
    for k in REQUIRED_SUMMARY:
        assert k in s, k
    assert s["duration_s"] == 600.0
    assert s["final_pos_err_m"] == rows[-1]["pos_err"]
    assert s["final_pos_err_m"] < 0.05 and s["vc_err_m_s"] < 0.01
    assert s["t_converge_s"] is not None and 0 < s["t_converge_s"] < 500
    assert all(rows[i]["pos_err"] < 0.1 for i in range(int(s["t_converge_s"]), 601))
    assert set(s["phi_rel_err_pct"]) == {"X_|u|u", "Y_|r|v", "Y_|v|v", "N_|r|r"}
    assert s["phi_rel_err_pct"]["Y_|v|v"] == (
        100 * (-121.2 - rows[-1]["phi_hat_Y_|v|v"]) / -121.2)
    assert math.isfinite(s["wall_s"]) and s["wall_s"] > 0


@pytest.mark.slow
def test_sim_continuous_mode_with_a_sample_period(tmp_path):
    p = run_cli("sim", ROOT / "configs" / "paper.toml", "--mode", "continuous",
                "--duration", "20", "--sample-period", "0.5", cwd=tmp_path)
    assert p.returncode == 0, explain(p)
    cols, rows = read_csv(tmp_path / "run.csv")
    assert [r["t"] for r in rows][:3] == [0.0, 0.5, 1.0] and len(rows) == 41
    s = json.loads((tmp_path / "summary.json").read_text())
    assert s["mode"] == "continuous" and s["V4_max_increase"] < 0
