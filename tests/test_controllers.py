"""The Controller protocol and its registry (controller/interface.py, controller/registry.py).

* the runner's rows through the protocol equal the rows of the old direct loop over the
  bare law, bit for bit, and the bridge core's steps likewise;
* every registered controller runs through the same runner with the same columns and
  summary keys, and each that adapts converges on the circle within a bound set by the
  oracle; the "fixed" reference (no adaptation, wrong estimates) holds them and does not;
* the names of the registry are the command line's --controller choices;
* a checkpoint of another controller is refused with one line; --controller bogus and
  [controller] type = "bogus" are one-line errors with exit status 2.
"""

import math

import pytest
from cli_helpers import ROOT, main_in_process

from controller.adaptive import ControllerState
from controller.interface import Controller, named
from controller.registry import REGISTRY, build, names
from sim.config import load
from sim.runner import Mode, make_row, run, sampled_steps

PAPER = ROOT / "configs" / "paper.toml"
CIRCLE = ROOT / "configs" / "circle.toml"


@pytest.fixture(scope="module")
def circle():
    return load(CIRCLE).scenario


def _old_rows(sc, T):
    """The sampled loop as sim.runner ran it before the protocol: the bare law, the flat
    state (γ, γ̇, v̂_c, φ̂, ξ, χ) indexed by position, V4 of the law."""
    law = sc.controller
    rows = []
    for k, t, xp, state, meas, tau, sat, diag in sampled_steps(
            sc, law, sc.initial_controller_state, T):
        if k % sc.controls_per_sample == 0:
            xc = state.as_tuple()
            V4 = law.lyapunov_V4(xc, meas, sc.current_ned, sc.phi_u_true)
            rows.append(make_row(sc, t, xp, xc, tau, diag, sat, V4))
    return rows


def test_rows_through_the_protocol_equal_the_direct_loop_bit_for_bit(paper):
    new = run(paper, mode=Mode.SAMPLED, duration_s=20.0).rows
    old = _old_rows(paper, 20.0)
    assert len(new) == len(old) == 21
    for a, b in zip(new, old, strict=True):
        assert list(a) == list(b)  # same columns, same order
        assert a == b              # same floats (== on floats: bit for bit here)


def test_the_bridge_core_steps_the_same_with_a_bare_law_or_the_registry_controller(paper):
    from bridge.core.bridge import BridgeCore, BridgeSettings
    from sim.wire.codecs import Attitude, Position, WaterVelocity

    recs = {}
    for how, ctrl in (("law", paper.controller), ("registry", build("adaptive", paper))):
        out = []
        core = BridgeCore(ctrl, paper.initial_controller_state, BridgeSettings(),
                          paper.model.tau_max, paper.control_rate_hz, on_step=out.append)
        core.vehicle_seen = True
        xp = paper.initial_plant_state
        for k in range(40):  # a state every 50 ms, the vessel drifting east
            t_us = k * 50_000
            parts = (t_us, Attitude(t_us, xp[2], 0.01),
                     Position(t_us, xp[0], xp[1] + 0.05 * k, 0.0, 1.0),
                     WaterVelocity(t_us, 0.3, -0.1, 0.01))
            core.control.step(parts, now=k * 0.05)
        recs[how] = out
    assert len(recs["law"]) == 40
    assert recs["law"] == recs["registry"]


def test_the_protocol_is_implemented_by_every_registered_controller(paper):
    for name in names():
        c = build(name, paper)
        assert isinstance(c, Controller), name
        assert c.name == name
        s0 = c.initial_state()
        fields = [f.name for f in c.state_fields]
        assert fields[:2] == ["gamma", "gamma_dot"] and len(set(fields)) == len(fields)
        assert all(f.unit for f in c.state_fields)
        assert c.unflatten(c.flatten(s0)) == s0  # named fields round-trip
        assert set(named(c, s0)) == set(fields)
        assert (c.derivative(c.flatten(s0), _meas(paper)) is None) != c.has_derivative
    assert build("oracle", paper).needs.oracle and not build("adaptive", paper).needs.oracle
    # the oracle's estimates are the truth, held (no adaptation)
    o = build("oracle", paper)
    assert o.estimates(o.initial_state()) == (paper.current_ned, paper.model.phi_u)
    assert o.law.gains.Sigma1 == (0.0, 0.0) and set(o.law.gains.Gamma) == {0.0}
    assert build("pid", paper).estimates(build("pid", paper).initial_state()) is None
    # "fixed": the configured (wrong) estimates, held; not an oracle
    f = build("fixed", paper)
    assert not f.needs.oracle and f.initial_state() == paper.initial_controller_state
    assert f.law.gains.Sigma1 == (0.0, 0.0) and set(f.law.gains.Gamma) == {0.0}
    assert f.law.gains.K1 == paper.controller.gains.K1


def test_the_estimates_boxes_are_named_by_the_state_fields(paper):
    """Box(index, low, high): v̂_c within ±vc_hat_max, φ̂_j within its bounds, each at the
    flat index of its named field; a tracker has none."""
    c, law = build("adaptive", paper), paper.controller
    boxes = c.boxes()
    assert [c.state_fields[b.index].name for b in boxes] == [
        "vc_hat_n", "vc_hat_e", *(f"phi_hat_{n}" for n in paper.model.unknown_names)]
    b = law.vc_hat_max_m_s
    assert [(x.low, x.high) for x in boxes] == [(-b, b), (-b, b), *law.phi_hat_bounds]
    s0 = c.initial_state()
    assert [c.flatten(s0)[i] for i, _, _ in boxes] == [*s0.vc_hat, *s0.phi_hat]
    assert build("pid", paper).boxes() == () and build("los", paper).boxes() == ()


def _meas(sc):
    from sim.runner import measurement_of
    return measurement_of(sc.initial_plant_state)


def test_every_controller_gives_the_same_columns_and_summary_keys():
    from bridge.cli.runs import run_sim

    seen = {}
    for name in names():
        cols, rows, summary = run_sim(config_path=str(PAPER), duration_s=5.0,
                                      controller=name)
        assert summary["controller"] == name
        seen[name] = (tuple(cols), tuple(sorted(summary)), tuple(rows[0]))
    assert len(set(seen.values())) == 1, seen
    cols, rows, summary = run_sim(config_path=str(PAPER), duration_s=5.0, controller="pid")
    assert rows[-1]["vc_hat_n"] is None and rows[-1]["V4"] is None  # it has no estimates
    assert summary["vc_hat"] is None and summary["phi_hat"] is None


T_CONVERGE = 300.0


@pytest.fixture(scope="module")
def oracle_rows(circle):
    return run(circle, duration_s=T_CONVERGE, controller="oracle", truth_known=False).rows


def _late_max(rows, T=T_CONVERGE):
    return max(r["pos_err"] for r in rows if r["t"] >= T - 50.0)


@pytest.mark.slow
@pytest.mark.parametrize("name", [n for n, e in REGISTRY.items()
                                  if e.variant is None or e.variant.adapt])
def test_each_controller_converges_on_the_circle_within_the_oracle_s_bound(
        circle, oracle_rows, name):
    """From 11 m off the circle, over the last 50 s of 300 s: the path error stays below
    10 × the oracle's (the same backstepping given the truth) + 1 % of the initial error."""
    T = T_CONVERGE

    def late_max(rows):
        return max(r["pos_err"] for r in rows if r["t"] >= T - 50.0)

    oracle = oracle_rows
    rows = run(circle, duration_s=T, controller=name, truth_known=False).rows
    e0 = rows[0]["pos_err"]
    assert e0 > 10.0
    assert late_max(oracle) < 0.01 * e0
    bound = 10.0 * late_max(oracle) + 0.01 * e0
    assert late_max(rows) < bound, (name, late_max(rows), bound)
    assert all(math.isfinite(r["tau_u"]) for r in rows)


@pytest.mark.slow
def test_the_fixed_reference_holds_its_wrong_estimates_and_misses_the_circle(circle,
                                                                             oracle_rows):
    """"fixed" is the backstepping without adaptation from the configured estimates (the
    registry's non-adapting references are the oracle and it): its estimates stay where
    they started and its late path error is far above the oracle's (what adaptation buys)."""
    rows = run(circle, duration_s=T_CONVERGE, controller="fixed", truth_known=False).rows
    x0 = circle.initial_controller_state
    assert (rows[-1]["vc_hat_n"], rows[-1]["vc_hat_e"]) == x0.vc_hat
    assert _late_max(rows) > 10.0 * _late_max(oracle_rows) + 0.01 * rows[0]["pos_err"]


def test_the_cli_choices_are_the_registry_s_names():
    from bridge.cli.main import build_parser

    sub = next(a for a in build_parser()._actions if a.dest == "command")
    for cmd in ("sim", "sitl", "bridge", "replay"):
        opt = next(a for a in sub.choices[cmd]._actions if "--controller" in a.option_strings)
        # sitl alone offers the firmware's own navigation too (bridge/sitl/stock.py)
        extra = ("autopilot",) if cmd == "sitl" else ()
        assert tuple(opt.choices) == names() + extra, cmd


@pytest.mark.parametrize("cmd", ["sim", "sitl", "replay"])
def test_an_unknown_controller_is_one_line_and_status_2(cmd, tmp_path, capsys, monkeypatch):
    args = {"sim": ["sim", PAPER], "sitl": ["sitl", PAPER],
            "replay": ["replay", tmp_path / "x.tlog", PAPER]}[cmd]
    p = main_in_process([*args, "--controller", "bogus"], capsys, monkeypatch, cwd=tmp_path)
    assert p.returncode == 2
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and "invalid choice: 'bogus'" in lines[0], p.stderr
    assert all(n in lines[0] for n in names())


def test_an_unknown_controller_type_in_the_config_is_one_line(tmp_path, capsys, monkeypatch):
    cfg = tmp_path / "c.toml"
    cfg.write_text(PAPER.read_text().replace('rate_hz = 20.0\n', 'rate_hz = 20.0\ntype = "bogus"\n',
                                             1))
    p = main_in_process(["sim", cfg, "--duration", "1"], capsys, monkeypatch, cwd=tmp_path)
    assert p.returncode == 2
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1, p.stderr
    assert f"controller.type: must be one of {', '.join(names())}" in lines[0]
    assert "'bogus'" in lines[0]
    # and a known one selects the controller
    cfg.write_text(PAPER.read_text().replace('rate_hz = 20.0\n', 'rate_hz = 20.0\ntype = "pid"\n',
                                             1))
    assert load(cfg).scenario.controller_type == "pid"


def test_a_checkpoint_of_another_controller_is_refused(paper, tmp_path):
    from bridge.daemon.loop import checkpoint

    names_u = paper.model.unknown_names
    pid, ada = build("pid", paper), build("adaptive", paper)
    p = tmp_path / "cp.json"
    s = pid.at_path_point(pid.initial_state(), 12.5, 0.5)
    s = pid.unflatten([*pid.flatten(s)[:2], 0.25, -0.5, 0.01])
    checkpoint.save(str(p), s, names_u, 1_000_000, controller=pid)
    back, _age = checkpoint.load(str(p), names_u, pid)
    assert back == s  # its named state, restored
    with pytest.raises(checkpoint.CheckpointError) as err:
        checkpoint.load(str(p), names_u, ada)
    assert str(err.value).count("\n") == 0
    assert "controller pid" in str(err.value) and "controller adaptive" in str(err.value)
    with pytest.raises(checkpoint.CheckpointError, match="controller oracle"):
        checkpoint.load(str(p), names_u, build("oracle", paper))
    # the adaptive controller's: as before, and refused by the PID
    q = tmp_path / "cp2.json"
    st = paper.initial_controller_state._replace(gamma=3.0)
    checkpoint.save(str(q), st, names_u, 0, controller=ada)
    assert checkpoint.load(str(q), names_u, ada)[0] == ControllerState(
        3.0, st.gamma_dot, st.vc_hat, st.phi_hat)
    assert checkpoint.load(str(q), names_u)[0].gamma == 3.0  # no controller: adaptive
    with pytest.raises(checkpoint.CheckpointError, match="controller adaptive"):
        checkpoint.load(str(q), names_u, pid)


def test_the_check_verdict_says_when_another_controller_replayed_the_log():
    from bridge.replay.verdict import check_verdict

    differ = {"steps_recorded": 10, "steps_compared": 10, "steps_differing": 10,
              "first_difference": {"t_s": 0.05, "computed": [1, 2, 3], "recorded": [4, 5, 6]}}
    rc, out, err = check_verdict(differ, "pid", "adaptive")
    assert rc == 1 and not out
    assert "--check failed" in err[0] and "controller pid" in err[1]
    assert "differ by design" in err[1]
    rc, out, err = check_verdict(differ, "adaptive", "adaptive")
    assert rc == 1 and len(err) == 1  # the same controller: a plain failure
    same = dict(differ, steps_differing=0, first_difference=None)
    assert check_verdict(same, "adaptive", "adaptive") == (
        0, ["check: all 10 recorded setpoints reproduced exactly"], [])
    assert check_verdict(dict(same, steps_recorded=0), "pid", "adaptive")[0] == 1


@pytest.mark.slow
def test_a_ground_station_holds_and_resumes_the_pid_as_the_adaptive_controller(paper):
    """The GCS front end (hold: γ frozen, γ̇ = 0; resume) through the protocol's
    at_path_point, with a controller whose state is not the adaptive one's."""
    from test_gcs import GCS, ORIGIN, Loop, _ack, _cmd

    from bridge.core.bridge import BridgeCore, BridgeSettings
    from bridge.gcs.frontend import HOLDING, RUNNING, GcsFrontEnd, GcsSettings
    from sim.wire.mav import mavlink

    pid = build("pid", paper)
    core = BridgeCore(pid, pid.initial_state(),
                      BridgeSettings(encoder="actuator_control_target", origin=ORIGIN,
                                     system_id=1),  # test_gcs's BRIDGE: 1/191
                      paper.model.tau_max, paper.control_rate_hz)
    front = GcsFrontEnd(core, GcsSettings())
    loop = Loop(paper, front)
    loop.run(10.0)
    assert type(front.core.state).__name__ == "PIDState"
    ack = _ack(loop.deliver(_cmd(mavlink.MAV_CMD_DO_PAUSE_CONTINUE, 0.0), GCS))
    assert ack.result == mavlink.MAV_RESULT_ACCEPTED and front.mode == HOLDING
    g = front.core.state.gamma
    loop.run(5.0)
    assert front.core.state.gamma == g and front.core.state.gamma_dot == 0.0
    ack = _ack(loop.deliver(_cmd(mavlink.MAV_CMD_DO_PAUSE_CONTINUE, 1.0), GCS))
    assert front.mode == RUNNING
    loop.run(5.0)
    assert front.core.state.gamma > g + 1.0
    assert front.core.controller.name == "pid" and front.core.counters.steps > 300
    assert not front.core.counters.step_errors


def test_the_state_csv_columns_of_the_adaptive_controller_are_unchanged(paper):
    from bridge.daemon.loop import state_columns

    names_u = paper.model.unknown_names
    legacy = ("t_ms", "gamma", "gamma_dot", "vc_hat_n", "vc_hat_e",
              *(f"phi_hat_{n}" for n in names_u), "xi_u", "xi_v", "xi_r",
              "chi_u", "chi_v", "chi_r",
              "tau_u", "tau_v", "tau_r", "tau_u_unsat", "tau_v_unsat", "tau_r_unsat",
              "sat_u", "sat_v", "sat_r", "pos_err", "heading_err", "zeta", "adapted")
    assert state_columns(names_u) == legacy
    assert state_columns(names_u, build("adaptive", paper)) == legacy
    pid_cols = state_columns(names_u, build("pid", paper))
    assert pid_cols[:6] == ("t_ms", "gamma", "gamma_dot", "integral_u", "integral_v",
                            "integral_r")
    assert pid_cols[6:] == legacy[-13:]
