"""Underactuated vessels (issue 21): [vessel] actuated, the plant's mask, the refusal of
laws that need sway, and the underactuated adaptive law `under` (docs/underactuated.md)."""

import math

import numpy as np
import pytest
from cli_helpers import ROOT, main_in_process

from controller.adaptive import Measurement
from controller.registry import REGISTRY, UnactuatedAxis, build, refusal
from sim import runner
from sim.config import ConfigError, load, loads

UNDER = ROOT / "configs" / "paper-underactuated.toml"
OTTER = ROOT / "configs" / "otter.toml"
PAPER = ROOT / "configs" / "paper.toml"


def _on_path(cfg_path, extra=()):
    """The scenario started on the path at γ = 0, pointing along the water velocity the
    path needs in the true current at the speed assignment: no saturation follows, the
    condition of (U9)."""
    sc = load(cfg_path).scenario
    p = sc.controller.path.evaluate(0.0)
    U = sc.controller.speed.evaluate(0.0)[0] * math.hypot(p.x_g, p.y_g)
    chi = math.atan2(p.y_g, p.x_g)
    wn, we = U * math.cos(chi) - sc.current_ned[0], U * math.sin(chi) - sc.current_ned[1]
    sets = [f"initial.x_m={p.x}", f"initial.y_m={p.y}",
            f"initial.psi_deg={math.degrees(math.atan2(we, wn))}",
            f"initial.u_m_s={math.hypot(wn, we)}", *extra]
    return load(cfg_path, sets).scenario


def test_actuation_defaults_to_all_three_axes_and_is_validated():
    assert load(PAPER).scenario.model.actuated == ("surge", "sway", "yaw")
    assert load(UNDER).scenario.model.actuated == ("surge", "yaw")
    text = PAPER.read_text(encoding="utf-8")
    for bad in ('["surge", "heave"]', '["yaw", "yaw"]', '[]', '"surge"'):
        with pytest.raises(ConfigError) as e:
            loads(text, "p.toml", [f"vessel.actuated={bad}"])
        msg = str(e.value)
        assert "\n" not in msg and "vessel.actuated:" in msg, msg
        assert msg.startswith("--set vessel.actuated (over p.toml):"), msg  # the --set blamed


def test_the_underactuated_law_s_gains_are_read_and_validated():
    sc = load(OTTER).scenario
    assert sc.under_gains.Gamma == (5.0, 452.65, 181060.0) and sc.under_gains.k_p == 0.5
    assert build("under", sc).gains.Gamma == (5.0, 452.65, 181060.0)
    text = UNDER.read_text(encoding="utf-8")
    for bad, key in (("controller.underactuated.k_p=-1", "controller.underactuated.k_p"),
                     ("controller.underactuated.kp=1", "controller.underactuated: kp"),
                     ('controller.underactuated.Gamma={"X_|u|u"=1.0}',
                      "controller.underactuated.Gamma.Y_|r|v")):
        with pytest.raises(ConfigError) as e:
            loads(text, "u.toml", [bad])
        assert key in str(e.value) or key.replace(": ", ".") in str(e.value), str(e.value)


def test_the_plant_applies_no_force_on_an_unactuated_axis():
    full, under = load(PAPER).scenario, load(UNDER).scenario
    x = (1.0, 2.0, 0.3, 0.8, 0.1, 0.02)
    cmd = (50.0, 200.0, 5.0)
    d_under = under.plant.derivative(x, cmd)
    assert d_under == under.plant.derivative(x, (50.0, 0.0, 5.0))
    assert d_under[3] == full.plant.derivative(x, (50.0, 0.0, 5.0))[3]
    assert full.plant.derivative(x, cmd)[4] != d_under[4]   # sway force acts when actuated


@pytest.mark.parametrize("name", [n for n, e in REGISTRY.items() if "sway" in e.axes])
def test_a_law_that_needs_sway_refuses_an_underactuated_vessel_in_one_line(
        name, capsys, monkeypatch):
    sc = load(UNDER).scenario
    why = refusal(name, sc.model)
    assert why and name in why and "sway" in why and "\n" not in why
    with pytest.raises(UnactuatedAxis):
        build(name, sc)
    with pytest.raises(ConfigError, match=f"controller.type: controller {name} needs sway"):
        load(UNDER, [f'controller.type="{name}"'])
    r = main_in_process(["sim", UNDER, "--controller", name, "--duration", "1"], capsys,
                        monkeypatch)
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and f"controller {name} needs sway" in lines[0], r.stderr


def test_the_underactuated_laws_command_no_sway_force():
    sc = load(UNDER).scenario
    for name in ("under", "los"):
        c = build(name, sc)
        tau = c.evaluate(c.initial_state(), runner.measurement_of(sc.initial_plant_state)).tau
        assert tau[1] == 0.0 and tau[0] != 0.0 and tau[2] != 0.0


def test_v_in_never_increases_along_the_continuous_loop_and_dissipates_as_derived():
    """(U9): V̇_in = −(W_u k_u s_u² + W_r k_r s_r²) while τ is not saturated, whatever the
    current and the estimates (30 % off here). Oracle: V_in(0) − V_in(t) equals the
    integrated dissipation the law reports, to the solver's tolerance."""
    sc = _on_path(UNDER)
    res = runner.run(sc, mode=runner.Mode.CONTINUOUS, duration_s=20.0, rtol=1e-9, atol=1e-9,
                     controller="under")
    assert res.saturated_steps == 0
    V = np.array([r["V4"] for r in res.rows])
    assert np.all(np.diff(V) <= 1e-9 * V[0])
    assert V[-1] < 0.5 * V[0]  # it does decrease: s and φ̃ are not at rest
    np.testing.assert_allclose(V[0] - V, res.dissipation, rtol=0, atol=1e-6 * V[0])


def test_the_kinematic_function_decreases_when_the_velocity_is_realised():
    """V̇1 = −k_p‖ε‖²/σ + εᵀz (module docstring): checked pointwise against a finite
    difference of V1 with the vessel's water velocity set to w_d (z = 0)."""
    sc = load(UNDER).scenario
    c = build("under", sc)
    law, st = c.law, c.initial_state()
    meas = Measurement((41.0, 0.5, 1.6), (1.0, 0.1, 0.0))
    for _ in range(3):  # near the references, so that τ is not saturated and v̂_c adapts
        _, xd, d = law.evaluate(st, meas)
        st = st._replace(psi_f=d.psi_d, u_f=d.u_d)
        meas = Measurement((41.0, 0.5, d.psi_d), (d.u_d, 0.1, 0.0))
    _, xd, d = law.evaluate(st, meas)
    assert d.adapting and xd[2] != 0.0
    wn, we = d.w_d
    vc = sc.current_ned
    h = 1e-6
    gn, ge = meas.eta[0] + h * (wn + vc[0]), meas.eta[1] + h * (we + vc[1])
    st2 = st._replace(gamma=st.gamma + h * xd[0],
                      vc_hat=(st.vc_hat[0] + h * xd[2], st.vc_hat[1] + h * xd[3]))
    m2 = Measurement((gn, ge, meas.eta[2]), meas.nu_r)
    dV = (law.kinematic_lyapunov(st2, m2, vc) - law.kinematic_lyapunov(st, meas, vc)) / h
    g = law.gains
    sig = math.sqrt(1.0 + d.pos_err_m ** 2 / g.lookahead_m ** 2)
    assert dV == pytest.approx(-g.k_p * d.pos_err_m ** 2 / sig, rel=1e-4)


def test_the_sampled_loop_equals_the_continuous_one_within_a_centimetre():
    """20 Hz rectangle rule against DOP853: within 0.01 m over 20 s from the path (3 mm
    measured over 60 s), the current estimates within 1e-3 m/s."""
    sc = _on_path(UNDER)
    cont = runner.run(sc, mode=runner.Mode.CONTINUOUS, duration_s=20.0, rtol=1e-9, atol=1e-9,
                      controller="under").rows
    samp = runner.run(sc, mode=runner.Mode.SAMPLED, duration_s=20.0, controller="under").rows
    dev = max(math.hypot(a["x"] - b["x"], a["y"] - b["y"]) for a, b in zip(cont, samp,
                                                                            strict=True))
    assert dev < 0.01
    assert max(abs(a["vc_hat_e"] - b["vc_hat_e"]) for a, b in zip(cont, samp,
                                                                   strict=True)) < 1e-3


def test_the_estimates_converge_where_the_path_excites_them():
    """The paper's hull, 150 s on the lemniscate at 1 ± 0.2 m/s: the current to 0.02 m/s,
    the surge and yaw damping (X_|u|u, N_|r|r) to 10 %; the sway terms are not adapted
    (diagonal M: no force reaches them) and stay at their prior."""
    sc = load(UNDER).scenario
    res = runner.run(sc, mode=runner.Mode.SAMPLED, duration_s=150.0, controller="under")
    last = res.rows[-1]
    assert math.hypot(last["vc_hat_n"] - sc.current_ned[0],
                      last["vc_hat_e"] - sc.current_ned[1]) < 0.02
    truth = dict(zip(sc.model.unknown_names, sc.model.phi_u, strict=True))
    prior = dict(zip(sc.model.unknown_names, sc.initial_controller_state.phi_hat,
                     strict=True))
    for n in ("X_|u|u", "N_|r|r"):
        assert abs(last[f"phi_hat_{n}"] / truth[n] - 1.0) < 0.1, n
    for n in ("Y_|r|v", "Y_|v|v"):
        assert last[f"phi_hat_{n}"] == prior[n]
    assert last["pos_err"] < 0.1


def test_the_otter_s_coupled_mass_matrix_is_solved_with_no_sway_force():
    """Otter: M couples sway and yaw (m x_g); (τ_u, τ_r) = A⁻¹(a − P M⁻¹ f̂) must give the
    asked accelerations with τ_v = 0 through the plant's own M⁻¹."""
    from controller.underactuated import surge_yaw_wrench

    sc = load(OTTER).scenario
    m = sc.model
    u, v, r = 0.9, 0.2, 0.05
    C = m.coriolis_force(u, v, r)
    D = m.damping_total(u, v, r)
    f = (D[0] - C[0], D[1] - C[1], D[2] - C[2])
    tu, tr = surge_yaw_wrench(m, 0.3, -0.1, f)
    acc = sc.plant.derivative((0.0, 0.0, 0.0, u, v, r), (tu, 0.0, tr))
    assert acc[3] == pytest.approx(0.3, abs=1e-12) and acc[5] == pytest.approx(-0.1, abs=1e-12)


@pytest.mark.slow
def test_lockstep_sitl_flies_the_underactuated_law_as_the_in_process_loop(
        tmp_path, capsys, monkeypatch):
    """`vesselguide sitl configs/paper-underactuated.toml`: the bundled plant (no sway
    force) and the bridge over loopback, 30 s lockstep with the float encoder: the same
    trajectory as the in-process loop given the wire's float32 fields, bit for bit; and
    `replay --check` reproduces every recorded setpoint from the tlog."""
    from test_bridge_core import _wire_hooks

    from bridge.sitl.bundled import run_sitl

    cfg = load(UNDER)
    tlog = tmp_path / "run.tlog"
    res = run_sitl(config=cfg, config_path=str(UNDER), duration_s=30.0,
                   encoder="actuator_control_target", tlog_path=str(tlog),
                   log=lambda line: None)
    assert res.plant_returncode == 0 and res.bridge_returncode == 0
    assert len(res.rows) == 31
    sensor, actuator = _wire_hooks(cfg.scenario)
    wire = runner.run(cfg.scenario, mode=runner.Mode.SAMPLED, duration_s=30.0,
                      sensor_hook=sensor, tau_hook=actuator, controller="under").rows
    xy = np.array([[r["x"], r["y"]] for r in res.rows])
    np.testing.assert_array_equal(xy, [[r["x"], r["y"]] for r in wire])
    assert all(r["tau_v"] == 0.0 for r in res.rows)
    r = main_in_process(["replay", tlog, UNDER, "--check", "--out",
                         tmp_path / "replay.csv"], capsys, monkeypatch, cwd=tmp_path)
    assert r.returncode == 0 and "reproduced exactly" in r.stdout + r.stderr, r.stderr


def test_the_underactuated_los_baseline_crabs_into_a_cross_current_on_a_line():
    """ALOS's design case (Fossen 2023; Børhaug et al. 2008): a straight line at 1 m/s,
    0.4 m/s across it. The tuned underactuated form (L7) holds the line and its course
    through the water is the crab the current needs, −atan(0.4/1), with no sway force."""
    sets = ['path={type="line", start_north_m=0.0, start_east_m=0.0, course_deg=0.0}',
            'speed={type="constant", v0_m_s=1.0}', "current.north_m_s=0.0",
            "current.east_m_s=0.4", "initial.x_m=0.0", "initial.y_m=5.0",
            "initial.psi_deg=0.0", "initial.u_m_s=1.0"]
    sc = load(UNDER, sets).scenario
    rows = runner.run(sc, mode=runner.Mode.SAMPLED, duration_s=200.0, controller="los",
                      truth_known=False).rows
    assert max(r["pos_err"] for r in rows[-10:]) < 0.01
    last = rows[-1]
    course_water = last["psi"] + math.atan2(last["v_r"], last["u_r"])
    assert course_water == pytest.approx(-math.atan(0.4), abs=0.01)
    assert all(r["tau_v"] == 0.0 for r in rows)


def test_a_reference_the_hull_cannot_turn_to_does_not_leave_it_circling():
    """0.8 m/s towards 225°: where the path runs with the current the water velocity
    asked for nearly vanishes and ψ_d swings by ~π. Without the filter's turn-rate limit
    the heading error passed π, wrap() reversed it and the vessel circled for ever at
    its largest turn rate, 240 m off after 400 s (found by configs/campaign-underactuated
    .toml). With it: r_f within r_max, back on the path."""
    s, d = 0.8, math.radians(225.0)
    vn, ve = s * math.cos(d), s * math.sin(d)
    sc = load(UNDER, [f"current.north_m_s={vn}", f"current.east_m_s={ve}",
                      f"initial.estimates.vc_hat_north_m_s={0.7 * vn}",
                      f"initial.estimates.vc_hat_east_m_s={0.7 * ve}"]).scenario
    c = build("under", sc)
    rmax = c.gains.r_max_rad_s
    assert 0.0 < rmax < 0.24  # below the hull's 0.238 rad/s at full yaw moment
    errs, rfs = [], []
    for _k, _, _, st, _, _, _, d in runner.sampled_steps(sc, c, c.initial_state(), 150.0):
        rfs.append(abs(st.r_f))
        errs.append(d.pos_err_m)
    assert max(rfs) <= rmax
    assert max(errs[-200:]) < 0.1


def test_a_campaign_refuses_a_sway_needing_law_on_an_underactuated_base(tmp_path):
    from bridge.analysis.campaign import SpecError, load_spec

    spec = tmp_path / "c.toml"
    spec.write_text(f'[campaign]\nbase = "{UNDER}"\ncontrollers = ["under", "pid"]\n'
                    "[grid]\ncurrent_speed_m_s = [0.3]\n", encoding="utf-8")
    with pytest.raises(SpecError) as e:
        load_spec(spec)
    msg = str(e.value)
    assert "campaign.controllers" in msg and "controller pid needs sway" in msg
    assert "\n" not in msg
