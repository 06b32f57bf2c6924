"""Broken scenario files: one clear line naming the file and the key, exit status 2."""

import pytest
from cli_helpers import ROOT, explain, run_cli

from sim.config import ConfigError, load, loads

PAPER_TEXT = (ROOT / "configs" / "paper.toml").read_text()


def _edit(old, new):
    assert old in PAPER_TEXT, old
    return PAPER_TEXT.replace(old, new, 1)


CASES = {
    "missing_key": (_edit("beta = 0.01\n", ""), "controller.beta: missing key"),
    "wrong_type": (_edit("K2 = [200.0, 200.0, 200.0]", 'K2 = "big"'),
                   "controller.K2: must be a list of 3 numbers"),
    "non_positive_gain": (_edit("lambda = 0.05", "lambda = 0.0"),
                          "controller.lambda: must be positive"),
    "negative_gain_entry": (_edit("K1 = [0.04, 0.04, 0.04]", "K1 = [0.04, -0.04, 0.04]"),
                            "controller.K1: must be 3 positive numbers"),
    "negative_mass": (_edit("m_v_kg = 1008.1", "m_v_kg = -1008.1"),
                      "vessel.m_v_kg: must be positive"),
    "unknown_regressor": (_edit('name = "Y_|v|v"', 'name = "Y_|w|w"'),
                          "vessel.damping[3].name: unknown damping term 'Y_|w|w'"),
    "unknown_path_type": (_edit('type = "lemniscate_bernoulli"', 'type = "spiral"'),
                          "path.type: must be one of lemniscate_bernoulli"),
    "unknown_key": (_edit("beta = 0.01", "beta = 0.01\nbeat = 0.02"),
                    "controller.beat: unknown key"),
    "gamma_for_a_known_term": (_edit('"X_|u|u" = 10.0', '"X_|u|u" = 10.0\n"X_u" = 1.0'),
                               "controller.Gamma.X_u: not an uncertain damping term"),
    "missing_initial_estimate": (_edit('"N_|r|r" = -1234.94\n', ""),
                                 "initial.estimates.phi_hat.N_|r|r: missing key"),
    "boolean_as_number": (_edit("beta = 0.01", "beta = true"),
                          "controller.beta: must be a number"),
    "rates_do_not_divide": (_edit("plant_rate_hz = 100.0", "plant_rate_hz = 30.0"),
                            "must be an integer multiple"),
    "bad_toml": (PAPER_TEXT + "\n[oops\n", "not valid TOML"),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_config_error_names_the_key(case):
    text, expected = CASES[case]
    with pytest.raises(ConfigError) as exc:
        loads(text, source="x.toml")
    msg = str(exc.value)
    assert msg.startswith("x.toml: ")
    assert expected in msg
    assert "\n" not in msg


@pytest.mark.parametrize("case", ["missing_key", "wrong_type", "non_positive_gain",
                                  "negative_mass", "unknown_regressor", "unknown_path_type"])
def test_command_line_reports_config_errors_with_status_2(tmp_path, case):
    text, expected = CASES[case]
    cfg = tmp_path / f"{case}.toml"
    cfg.write_text(text)
    p = run_cli("sim", cfg, "--duration", "1", cwd=tmp_path)
    assert p.returncode == 2, explain(p)
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1, p.stderr
    assert str(cfg) in lines[0] and expected in lines[0]
    assert "Traceback" not in p.stderr and p.stdout == ""
    assert not (tmp_path / "run.csv").exists()


def test_missing_file_is_a_usage_error(tmp_path):
    p = run_cli("sim", tmp_path / "nope.toml", cwd=tmp_path)
    assert p.returncode == 2
    assert "nope.toml: cannot read" in p.stderr and "Traceback" not in p.stderr


@pytest.mark.slow
def test_bad_arguments_give_one_line_and_status_2(tmp_path):
    p = run_cli("sim", ROOT / "configs" / "paper.toml", "--mode", "fast", cwd=tmp_path)
    assert p.returncode == 2 and len(p.stderr.strip().splitlines()) == 1
    assert "invalid choice" in p.stderr
    p = run_cli("sim", ROOT / "configs" / "paper.toml", "--duration", "-3", cwd=tmp_path)
    assert p.returncode == 2 and "positive" in p.stderr


def test_the_shipped_configs_load():
    from bridge.analysis.campaign import load_spec

    for path in sorted((ROOT / "configs").glob("*.toml")):
        if path.name.startswith("campaign-"):  # campaign specs (bridge/analysis/campaign.py)
            assert len(load_spec(path).runs) > 0
        else:
            assert load(path).scenario.duration_s > 0


def test_current_types_and_observer_section_are_validated(tmp_path):
    from bridge.daemon.loop import bridge_settings
    from sim.estimation import estimator_settings

    text = (ROOT / "configs" / "paper.toml").read_text()
    cfg = loads(text, overrides=["current.type=tidal", "current.rotation_period_s=7200"])
    # v_c(0) = (1, -1) points to 315 deg; a quarter turn clockwise later, to 045 deg
    assert cfg.scenario.current_model.at(1800.0) == pytest.approx((1.0, 1.0))
    with pytest.raises(ConfigError, match=r"current\.rotation_period_s: missing key"):
        loads(text, overrides=["current.type=tidal"])
    with pytest.raises(ConfigError, match=r"current\.speed_rate_m_s_per_min: unknown key"):
        loads(text, overrides=["current.speed_rate_m_s_per_min=0.02"])
    step = loads(text, overrides=["current.type=step", "current.step_time_s=300",
                                  "current.step_north_m_s=0.5"]).scenario.current_model
    assert step.at(299.99) == (1.0, -1.0) and step.at(300.0) == (1.5, -1.0)
    with pytest.raises(ConfigError, match=r"current\.step_time_s: missing key"):
        loads(text, overrides=["current.type=step"])
    with pytest.raises(ConfigError, match=r"current\.step_time_s: must not be negative"):
        loads(text, overrides=["current.type=step", "current.step_time_s=-1"])
    with pytest.raises(ConfigError, match=r"current\.type: must be one of"):
        loads(text, overrides=["current.type=wavy"])
    cfg = loads(text, overrides=["observer.position_std_m=0.5", "observer.damping=nominal"])
    est = estimator_settings(cfg)
    assert est.tuning.position_std_m == 0.5 and not est.tuning.estimate_damping
    assert bridge_settings(cfg).observer == est
    for bad, msg in (("observer.position_std=1", "unknown key"),
                     ("observer.position_std_m=-1", "must be positive"),
                     ("observer.damping=magic", "must be one of")):
        with pytest.raises(ConfigError, match=msg):
            estimator_settings(loads(text, overrides=[bad]))
