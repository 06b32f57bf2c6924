"""Issue 9, defect 7: a 40 s full-thrust disturbance at the start of the paper run."""

import math

import pytest

from benchmarks.disturbance import figures, run_through_core
from sim.runner import Mode, run


def _physical(phi, truth):
    return all((p <= 0.0) if c < 0 else (p >= 0.0) for p, c in zip(phi, truth, strict=True))


def test_estimates_keep_their_physical_sign_under_full_thrust_in_process(paper):
    """The controller alone (no bridge): 40 s of full thrust it does not know about; the
    sign-respecting projection keeps every φ̂ dissipative (it went to +1644 before)."""
    tm = paper.model.tau_max
    res = run(paper, mode=Mode.SAMPLED, duration_s=120.0,
              tau_hook=lambda t, tau: tm if t < 40.0 else tau)
    names = paper.model.unknown_names
    assert max(r["pos_err"] for r in res.rows) > 30.0  # the disturbance was felt
    for r in res.rows:
        assert _physical([r[f"phi_hat_{n}"] for n in names], paper.model.phi_u)
        assert abs(r["gamma_dot"]) <= paper.controller.gamma_dot_max


def test_the_bridge_recovers_from_a_disturbance_episode_quickly(paper):
    rows, core = run_through_core(paper, 60.0, 40.0)
    assert core.counters.recoveries["path_error"] >= 1
    assert all(_physical(r["phi_hat"], paper.model.phi_u) for r in rows)
    assert all(math.isfinite(v) for r in rows for v in (*r["phi_hat"], *r["vc_hat"]))


@pytest.mark.slow
def test_after_the_disturbance_the_loop_is_back_to_undisturbed_precision(paper):
    """700 s through the bridge's core, with and without 40 s of full thrust at the
    start: the same RMS over the last 100 s (within 50 %), estimates physical."""
    f = figures(paper, 700.0, 40.0)
    u, d = f["undisturbed"], f["disturbed"]
    assert d["max_pos_err_m"] > 50.0
    assert d["phi_hat_signs_physical_throughout"] and u["phi_hat_signs_physical_throughout"]
    assert d["rms_last_100s_m"] <= 1.5 * u["rms_last_100s_m"]
    assert d["recovery_time_after_disturbance_s"] is not None
    assert d["recovery_time_after_disturbance_s"] < 600.0
    assert u["recoveries"] == {}  # the undisturbed run never triggers a recovery


def test_V4_never_increases_while_the_sign_projection_acts(continuous_run):
    """In the paper run X_|u|u sits at its sign bound (0) for a while: the projection is
    active, and V4 (22) still never increases (docs/robustness.md)."""
    rows = continuous_run.rows
    at_bound = [r["t"] for r in rows if r["phi_hat_X_|u|u"] >= 0.0]
    assert len(at_bound) > 50  # seconds with the projection active
    assert all(r["phi_hat_X_|u|u"] <= 1e-6 for r in rows)  # solve_ivp may step just past 0
    V4 = [r["V4"] for r in rows]
    assert max(b - a for a, b in zip(V4, V4[1:], strict=False)) <= 1e-9 * V4[0]
