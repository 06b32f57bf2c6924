"""sim.batch: the vectorised sampled loop equals the scalar loop of sim.runner, scenario
by scenario (random draws with saturation and active projection), and its figures equal
sim.metrics.summarize's."""

import math

import numpy as np
import pytest
from conftest import ROOT

from sim.batch import Batch, run_batch, structure_key, supported
from sim.config import loads
from sim.metrics import summarize
from sim.runner import Mode, run

PAPER_TEXT = (ROOT / "configs" / "paper.toml").read_text()
CIRCLE_TEXT = (ROOT / "configs" / "circle.toml").read_text()
TERMS = {"X_|u|u": -0.5, "Y_|r|v": -339.0, "Y_|v|v": -121.2, "N_|r|r": -1764.2}


def _draw(rng, i, extra=()):
    """Overrides of one random scenario; every third saturates hard, every fourth has a
    tight box on φ̂ and v̂_c (projection active)."""
    speed, direction = rng.uniform(0.0, 2.0), rng.uniform(0.0, 2 * math.pi)
    sets = [
        f"current.north_m_s={speed * math.cos(direction)!r}",
        f"current.east_m_s={speed * math.sin(direction)!r}",
        f"initial.x_m={rng.uniform(20.0, 40.0)!r}", f"initial.y_m={rng.uniform(-10, 10)!r}",
        f"initial.psi_deg={rng.uniform(0.0, 360.0)!r}", f"initial.u_m_s={rng.normal(0, .3)!r}",
        f"initial.estimates.vc_hat_north_m_s={rng.uniform(-1, 1)!r}",
        f"initial.estimates.vc_hat_east_m_s={rng.uniform(-1, 1)!r}",
        f"controller.K2=[{rng.uniform(100, 300)!r}, {rng.uniform(100, 300)!r}, 200.0]",
        f"controller.K1=[{rng.uniform(0.02, 0.08)!r}, 0.04, {rng.uniform(0.02, 0.08)!r}]",
        f"controller.lambda={rng.uniform(0.02, 0.1)!r}",
        f"controller.Gamma.\"N_|r|r\"={rng.uniform(5e6, 2e7)!r}",
        *extra,
    ]
    for name, true in TERMS.items():
        sets.append(f"initial.estimates.phi_hat.\"{name}\"={true * rng.uniform(0.5, 1.5)!r}")
    if i % 3 == 0:
        sets += ["vessel.tau_max_surge_N=120.0", "vessel.tau_max_sway_N=90.0",
                 "vessel.tau_max_yaw_N_m=5.0"]
    if i % 4 == 1:
        sets += ["controller.vc_hat_max_m_s=0.3",
                 'controller.phi_hat_bounds."Y_|r|v"=[-300.0, -200.0]',
                 'controller.phi_hat_bounds."N_|r|r"=[-1500.0, -1200.0]',
                 'controller.phi_hat_bounds."X_|u|u"=[-0.45, -0.3]']
    return sets


def _compare(text, draws, T, controllers="adaptive"):
    """The batch of ``draws`` against the scalar loop, scenario by scenario; ``controllers``
    (registry names, one or one per draw) run through their registry entries on both."""
    scenarios = [loads(text, overrides=d).scenario for d in draws]
    assert len({structure_key(sc, T) for sc in scenarios}) == 1
    names = [controllers] * len(scenarios) if isinstance(controllers, str) else controllers
    res = run_batch(scenarios, T, record=True, controllers=names)
    worst = 0.0
    for i, sc in enumerate(scenarios):
        ref = run(sc, mode=Mode.SAMPLED, duration_s=T, controller=names[i])
        xs = np.array([[r["x"], r["y"], r["psi"], r["u_r"], r["v_r"], r["r"]]
                       for r in ref.rows])
        got = res.plant_rows[i].copy()
        got[:, 2] = (got[:, 2] + math.pi) % (2 * math.pi) - math.pi
        worst = max(worst, float(np.max(np.abs(got - xs))))
        s = summarize(ref.rows, sc.model.unknown_names,
                      current_ned=sc.plant.current_at(ref.rows[-1]["t"]),
                      phi_u_true=sc.phi_u_true)
        m = {k: v[i] for k, v in res.metrics.items()}
        assert m["t_converge_s"] == pytest.approx(
            math.nan if s["t_converge_s"] is None else s["t_converge_s"], nan_ok=True)
        for key in ("final_pos_err_m", "rms_pos_err_last_100s_m", "max_pos_err_last_100s_m",
                    "vc_err_m_s", "saturated_fraction", "final_heading_err_rad"):
            assert m[key] == pytest.approx(s[key], rel=1e-9, abs=1e-9), key
        assert [m["effort_u_N_s"], m["effort_v_N_s"], m["effort_r_N_m_s"]] == pytest.approx(
            s["control_effort"], rel=1e-9)
        assert [m["max_abs_tau_u_N"], m["max_abs_tau_v_N"], m["max_abs_tau_r_N_m"]] == \
            pytest.approx(s["max_abs_tau"], rel=1e-9)
        for n in sc.model.unknown_names:
            assert m[f"phi_hat_{n}"] == pytest.approx(s["phi_hat"][n], rel=1e-9, abs=1e-12)
            assert m[f"phi_rel_err_pct_{n}"] == pytest.approx(s["phi_rel_err_pct"][n],
                                                               rel=1e-9, abs=1e-9)
        assert not m["diverged"]
    assert worst <= 1e-9
    return scenarios, res


@pytest.mark.slow
def test_batch_equals_the_scalar_loop_on_random_draws_with_saturation_and_projection():
    rng = np.random.default_rng(2026)
    draws = [_draw(rng, i) for i in range(8)]
    scenarios, res = _compare(PAPER_TEXT, draws, 20.0)
    sat = res.metrics["saturated_fraction"]
    assert np.all(sat[[0, 3, 6]] > 0.1) and np.count_nonzero(sat) < len(sat)
    # the box acts: in the tight-box scenarios some estimate sits on its bound
    on_bound = [any(res.metrics[f"phi_hat_{n}"][i] in sc.controller.phi_hat_bounds[j]
                    for j, n in enumerate(sc.model.unknown_names))
                or abs(res.metrics["vc_hat_n_m_s"][i]) == 0.3
                or abs(res.metrics["vc_hat_e_m_s"][i]) == 0.3
                for i, sc in enumerate(scenarios) if i % 4 == 1]
    assert all(on_bound)


@pytest.mark.slow
def test_batch_equals_the_scalar_loop_on_a_circle_with_fossen_coriolis_and_a_full_M():
    rng = np.random.default_rng(7)
    extra = ('vessel.coriolis="fossen"', "path.heading_offset_deg=10.0", "path.radius_m=35.0")
    text = CIRCLE_TEXT.replace("m_u_kg = 421.8", "mass_matrix_si = [[421.8, 15.0, 3.0], "
                               "[15.0, 1008.1, 40.0], [3.0, 40.0, 690.5]]")
    text = text.replace("m_v_kg = 1008.1", "").replace("I_r_kg_m2 = 690.5", "")
    draws = [[s for s in _draw(rng, i, extra) if not s.startswith("initial.x_m")]
             for i in range(5)]
    _compare(text, draws, 12.0)


@pytest.mark.parametrize("current", [
    ("current.type=step", "current.step_time_s=4.0", "current.step_north_m_s=-0.7",
     "current.step_east_m_s=0.4"),
    ("current.type=tidal", "current.rotation_period_s=60.0", "current.speed_amplitude_m_s=0.3"),
    ("current.type=drift", "current.speed_rate_m_s_per_min=3.0",
     "current.rotation_rate_deg_per_min=90.0"),
])
def test_batch_equals_the_scalar_loop_in_a_current_that_changes(current):
    """Step, tidal and drifting currents, fast enough to matter in 6 s: each scenario's
    trajectory and figures as the scalar plant's (v_c(t) at every RK4 stage)."""
    rng = np.random.default_rng(23)
    draws = [_draw(rng, i, current) for i in (0, 1)]  # saturating; tight box
    scenarios, res = _compare(PAPER_TEXT, draws, 6.0)
    # the current did change: the final true current is not v_c(0)
    for sc in scenarios:
        assert math.dist(sc.plant.current_at(6.0), sc.current_ned) > 0.05


@pytest.mark.parametrize("reset_m,start", [(5.0, 0.0), (0.002, 0.0), (5.0, 3.0), (0.002, 3.0)])
def test_batch_equals_the_scalar_loop_with_the_current_observer(reset_m, start):
    """The law with the kinematic current observer (v̂_c and its rate, docs/varying-
    currents.md) in a drifting current, vectorised as the scalar law; with a 2 mm reset
    radius η̂ is re-seated at many samples, in both alike; with a pole schedule (from
    3 rad/s, κ 6: still decaying at 6 s, 0.75 rad/s) the pole and the scaled Γ alike."""
    rng = np.random.default_rng(31)
    extra = ("current.type=drift", "current.speed_rate_m_s_per_min=3.0",
             "controller.current_observer_rad_s=0.15",
             f"controller.current_observer_reset_m={reset_m}",
             f"controller.current_observer_start_rad_s={start}",
             "controller.current_observer_decay=6.0")
    scenarios, res = _compare(PAPER_TEXT, [_draw(rng, i, extra) for i in (0, 1)], 6.0)
    assert all(sc.controller.has_observer for sc in scenarios)


def test_a_gauss_markov_drift_goes_to_the_scalar_runner(paper):
    sc = loads(PAPER_TEXT, overrides=["current.type=drift",
                                      "current.gauss_markov_speed_std_m_s=0.1"]).scenario
    assert "Gauss-Markov" in supported(sc)
    step = loads(PAPER_TEXT, overrides=["current.type=step", "current.step_time_s=1.0"])
    assert supported(step.scenario) is None
    assert structure_key(step.scenario) != structure_key(paper)


def test_scenarios_of_different_structure_do_not_share_a_batch(paper):
    circle = loads(CIRCLE_TEXT).scenario
    with pytest.raises(ValueError, match="structure"):
        Batch([paper, circle], 5.0)


def test_what_the_batch_cannot_run_is_said(paper):
    from dataclasses import replace

    from controller.baselines import PIDPathTracker, tuned_gains
    from controller.registry import names, vectorised_names
    c = paper.controller
    pid = PIDPathTracker(paper.model, c.path, c.speed, tuned_gains(paper.model))
    assert "PIDPathTracker" in supported(replace(paper, controller=pid))
    assert supported(paper) is None
    # the registry says which controllers have a vectorised form
    assert vectorised_names() == ("adaptive", "oracle", "fixed")
    for name in names():
        why = supported(paper, name)
        assert (why is None) == (name in vectorised_names()), name
        if why:
            assert "no vectorised form" in why and len(why.splitlines()) == 1
    assert "unknown controller 'bogus'" in supported(paper, "bogus")
    with pytest.raises(ValueError, match="no vectorised form"):
        Batch([paper], 5.0, "pid")
    with pytest.raises(ValueError, match="2 controller names for 1 scenarios"):
        Batch([paper], 5.0, ["adaptive", "oracle"])


def test_the_registry_s_references_run_vectorised_as_the_scalar_loop_runs_them():
    """oracle (truth, held) and fixed (configured estimates, held) built from their
    registry entries, mixed with adaptive in one batch, equal the scalar runner's
    controller of the same name; the oracle's current error stays 0, fixed's does not."""
    rng = np.random.default_rng(11)
    draws = [_draw(rng, i) for i in (0, 2, 3)]  # no tight box (the truth inside it)
    names = ["adaptive", "oracle", "fixed"]
    _, res = _compare(PAPER_TEXT, draws, 10.0, names)
    assert res.metrics["vc_err_m_s"][1] == 0.0 and res.metrics["vc_err_m_s"][2] > 0.0


@pytest.mark.slow
def test_batch_equals_the_scalar_loop_over_the_paper_run(paper):
    """600 s, the paper's scenario and three variations, to 1e-9 m."""
    rng = np.random.default_rng(5)
    _compare(PAPER_TEXT, [[]] + [_draw(rng, i) for i in range(1, 4)], 600.0)
