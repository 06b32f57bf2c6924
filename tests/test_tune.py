"""The fair contest's machinery (benchmarks/fair.py, tune.py, quality.py): designs reach the
controllers, the search stays in its box, the objective charges what it says, the tuned
files round-trip and the table's verdicts follow from its numbers. No long runs."""

import math

import numpy as np
import pytest

from benchmarks import fair, quality, tune


def test_adaptive_design_reaches_the_law(paper_config):
    d = dict(fair.SHIPPED["adaptive"], K1=0.2, K2=500.0, Gamma_scale=3.0,
             current_estimator="observer", current_observer_rad_s=0.07)
    sc = fair.load_scenario("paper", fair.adaptive_overrides(d)).scenario
    g = sc.controller.gains
    assert tuple(g.K1) == (0.2, 0.2, 0.2) and tuple(g.K2) == (500.0, 500.0, 500.0)
    assert np.allclose(g.Gamma, [3.0 * v for v in fair.PAPER_GAMMA.values()])
    assert sc.controller.current_observer_rad_s == 0.07
    off = fair.load_scenario("paper", fair.adaptive_overrides(fair.SHIPPED["adaptive"]))
    assert off.scenario.controller.current_observer_rad_s == 0.0  # (24a)
    # the shipped design is the paper's configuration
    assert off.scenario.controller.gains == paper_config.scenario.controller.gains


@pytest.mark.parametrize("name", ["pid", "los"])
def test_baseline_design_reaches_the_controller(paper, name):
    d = dict(fair.SHIPPED[name])
    key = "omega_xy_rad_s" if name == "pid" else "omega_v_rad_s"
    a = fair.controller_for(name, paper, d)
    b = fair.controller_for(name, paper, {**d, key: d[key] / 2})
    assert a.law.gains != b.law.gains


@pytest.mark.parametrize("controller", sorted(fair.SPACES))
def test_draws_stay_in_the_box_and_are_feasible(controller):
    space = fair.SPACES[controller]
    rng = np.random.default_rng(0)
    around = dict(fair.SHIPPED[controller])
    for i in range(200):
        d = tune._feasible_draw(controller, space, rng, around if i % 2 else None)
        assert fair.feasible(controller, d)
        for k, p in space.items():
            if p.choices:
                assert d[k] in p.choices
            else:
                assert p.low * (1 - 1e-3) <= d[k] <= p.high * (1 + 1e-3), (k, d[k])


def test_objective_charges_error_settling_and_saturation():
    base = {"rms_m": 0.01, "t_settle_s": 0.0, "t_end_s": 240.0, "saturated": 0.0}
    assert tune.case_score(base) == pytest.approx(0.0)
    assert tune.case_score({**base, "rms_m": 0.01 * math.e}) == pytest.approx(1.0)
    assert tune.case_score({**base, "t_settle_s": 120.0}) == pytest.approx(0.5)
    assert tune.case_score({**base, "saturated": 0.5}) == pytest.approx(1.0)
    assert tune.case_score({**base, "rms_m": math.inf}) == tune.FAILED


def test_figures_of_rows():
    rows = [{"t": float(t), "pos_err": 1.0 if t < 50 else 0.05, "saturated": float(t < 10)}
            for t in range(201)]
    f = fair.figures(rows)
    assert f["rms_m"] == pytest.approx(0.05) and f["t_conv_s"] == 50.0
    assert f["t_settle_s"] == 50.0 and f["saturated"] == pytest.approx(10 / 201)
    assert f["max_settled_m"] == pytest.approx(0.05)


def test_tuned_file_round_trips(tmp_path, monkeypatch):
    monkeypatch.setattr(fair, "TUNED_DIR", tmp_path)
    monkeypatch.setattr(fair, "ROOT", tmp_path)
    assert fair.tuned_design("pid") == fair.SHIPPED["pid"]  # not tuned yet
    d = {"compensation": "integral", "lookahead_m": 1.5, "integral_gain": 2.0,
         "omega_along_rad_s": 1.0, "omega_v_rad_s": 3.0, "omega_psi_rad_s": 0.8}
    case = {"case": "T1", "rms_m": 0.02, "t_settle_s": 30.0, "saturated": 0.0, "score": 1.0}
    args = type("A", (), {"random": 2, "local": 1, "seed": 5, "horizon": 240.0})()
    tune.write("los", {"design": d, "objective": 1.0, "cases": [case]}, [{}] * 4, args)
    assert fair.tuned_design("los") == d


def _r(c, sc, n, rms, tc):
    return {"controller": c, "scenario": sc, "sensors": n, "rms_m": rms, "max_settled_m": rms,
            "t_conv_s": tc}


def test_table_verdicts_follow_from_the_numbers():
    res = [_r("adaptive", "paper", "none", 0.01, 110.0), _r("los", "paper", "none", 0.02, 20.0),
           _r("pid", "paper", "none", 0.05, None), _r("oracle", "paper", "none", 0.01, 100.0),
           _r("adaptive", "drift", "rtk", 0.03, 100.0), _r("los", "drift", "rtk", 0.02, 20.0),
           _r("pid", "drift", "rtk", 0.05, 30.0), _r("oracle", "drift", "rtk", 1.0, None)]
    text = quality.table(res)
    paper = next(ln for ln in text.splitlines() if ln.startswith("| paper"))
    drift = next(ln for ln in text.splitlines() if ln.startswith("| drift"))
    assert paper.endswith("| yes | 1.10 |") and "**0.01**" in paper
    assert drift.endswith("| no | – |") and "**0.02**" in drift
    assert "in 1 of 2 rows" in text and "in 1 of 1 constant-current rows" in text


def test_readme_table_is_replaced_between_its_markers(tmp_path):
    page = tmp_path / "README.md"
    page.write_text(f"intro\n{quality.BEGIN}\nold\n{quality.END}\nrest\n")
    assert quality.write_readme("new table", page)
    text = page.read_text()
    assert "old" not in text and "new table" in text and text.endswith(f"{quality.END}\nrest\n")
    page.write_text("no markers\n")
    assert not quality.write_readme("x", page) and page.read_text() == "no markers\n"


def test_noise_free_oracle_on_the_circle_improves_with_gain_and_has_no_sampling_lead():
    """Issue 23: the oracle (exact current, damping and state) sat 2.7 cm ahead of its
    reference on the circle at 20 Hz whatever its gains — the controller's Heun step
    paired γ(t + dt) with the position of t. With the sampled step pairing each state
    with its own measurement, the error is the backstepping's own: it shrinks as K2
    grows and ends far below the old γ̇·dt/2 = 2.5 cm lead."""
    d = dict(fair.SHIPPED["adaptive"], K1=1.0)
    rms = [fair.run("oracle", dict(d, K2=k2), "circle", "none", duration_s=200.0)["rms_m"]
           for k2 in (50.0, 200.0)]
    assert rms[1] < 0.5 * rms[0]
    assert rms[1] < 0.1 * 1.0 * 0.05 / 2  # a tenth of the old half-sample lead at 1 m/s


class _FakePool:
    """pool.map without runs: a case's RMS is the design's distance from a target."""

    def __init__(self, target):
        self.target = target

    def map(self, fn, jobs):
        out = []
        for _controller, design, case, horizon in jobs:
            d = sum((math.log(design[k]) - math.log(v)) ** 2 for k, v in self.target.items())
            fig = {"rms_m": 0.01 * math.exp(d), "t_settle_s": 0.0, "t_end_s": horizon,
                   "saturated": 0.0}
            out.append({"case": case[0], "score": tune.case_score(fig), **fig})
        return out


def test_keep_previous_evaluates_the_previous_winner_and_draws_the_same():
    prev = {**fair.SHIPPED["pid"], "omega_xy_rad_s": 2.5, "omega_psi_rad_s": 0.542}
    pool = _FakePool({"omega_xy_rad_s": 2.5, "omega_psi_rad_s": 0.542})
    kw = dict(random_n=3, local_n=0, seed=23, horizon=200.0, log=lambda _l: None)
    best0, ev0 = tune.tune("pid", pool, **kw)
    best1, ev1 = tune.tune("pid", pool, previous=prev, **kw)
    assert len(ev1) == len(ev0) + 1 and ev1[1]["design"] == prev
    assert [e["design"] for e in ev1[2:]] == [e["design"] for e in ev0[1:]]
    assert best1["design"] == prev and best0["design"] != prev
    assert best1["objective"] < best0["objective"]
