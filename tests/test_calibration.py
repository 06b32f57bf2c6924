"""The setpoint calibration (sim/wire/calibration.py) and its identification
(bridge/sitl/calibrate.py): the mapping's algebra, the fit against synthetic runs with a
known truth, config and command-line errors, and the bridge's hook."""

import math

import numpy as np
import pytest
from cli_helpers import ROOT, main_in_process, run_cli
from conftest import firmware_dir_or_skip
from hypothesis import given
from hypothesis import strategies as st
from mavwire import Wire, heartbeat, telemetry

from bridge.core.bridge import BridgeCore, BridgeSettings
from bridge.daemon.loop import bridge_settings
from bridge.sitl.calibrate import (
    CalibrationError,
    Recording,
    ardusub_truth,
    fit_curve,
    identify,
    levels_of,
    schedule,
)
from sim.config import ConfigError, loads
from sim.wire import calibration
from sim.wire.calibration import EDGE_MARGIN, AxisCalibration, Calibration
from sim.wire.codecs import normalise

BUILTIN = ROOT / "configs" / "ardusub-builtin.toml"

# a deadband is none or a real one (a subnormal one would make the forces underflow to 0)
axes = st.builds(AxisCalibration, st.floats(0.5, 200.0),
                 st.one_of(st.just(0.0), st.floats(1e-4, 0.3)), st.floats(0.5, 3.0))


# ---- the mapping -------------------------------------------------------------------------

@given(axes, st.floats(-1.0, 1.0))
def test_inverse_of_forward_is_the_identity_outside_the_deadband(ax, c):
    if abs(c) <= ax.deadband or c == 0.0:
        assert ax.force(c) == 0.0
        return
    if abs(c) < ax.edge:  # within the margin: the edge is used instead
        assert ax.command(ax.force(c)) == math.copysign(ax.edge, c)
        return
    assert ax.command(ax.force(c)) == pytest.approx(c, rel=1e-9, abs=1e-12)


@given(axes, st.floats(-1.0, 1.0))
def test_forward_of_inverse_reproduces_every_producible_force(ax, u):
    f = u * ax.full_scale
    edge_force = ax.force(ax.edge) if ax.deadband else 0.0
    if abs(f) > edge_force:
        assert ax.force(ax.command(f)) == pytest.approx(f, rel=1e-9, abs=1e-12)
    else:  # inside the deadband's gap: zero below half of it, the edge's force above
        got = ax.force(ax.command(f))
        half = 0.5 * ax.full_scale * ax.deadband ** ax.exponent
        assert got == (0.0 if f == 0.0 or abs(f) < half else math.copysign(edge_force, f))


@given(axes, st.lists(st.floats(-300.0, 300.0), min_size=2, max_size=20))
def test_the_inverse_is_odd_monotone_and_bounded(ax, forces):
    forces = sorted(forces)
    cmds = [ax.command(f) for f in forces]
    assert all(a <= b for a, b in zip(cmds, cmds[1:], strict=False))
    assert all(-1.0 <= c <= 1.0 for c in cmds)
    assert all(ax.command(-f) == -ax.command(f) for f in forces)


def test_zero_maps_to_neutral_and_saturation_to_full_command():
    ax = AxisCalibration(51.48, 0.125, 2.0)
    assert ax.command(0.0) == 0.0 and ax.force(0.0) == 0.0
    assert ax.command(51.48) == 1.0 and ax.command(1e6) == 1.0 and ax.command(-1e6) == -1.0
    assert ax.command(math.nan) == 0.0
    cal = Calibration(ax, ax, AxisCalibration(12.87, 0.125, 2.0))
    assert cal.command((0.0, 0.0, 0.0)) == (0.0, 0.0, 0.0)


def test_the_deadband_gap_rounds_to_the_nearest_producible_force():
    ax = AxisCalibration(51.48, 0.125, 2.0)
    gap = 51.48 * 0.125 ** 2            # 0.80 N: what the smallest command outside gives
    assert ax.command(0.49 * gap) == 0.0
    assert ax.command(0.51 * gap) == pytest.approx(0.125 + EDGE_MARGIN)
    assert ax.force(0.125) == 0.0 and ax.force(0.125 + EDGE_MARGIN) > 0.0


@given(st.floats(0.5, 100.0), st.floats(-200.0, 200.0))
def test_linear_without_deadband_is_the_uncalibrated_encoder(g, f):
    cal = Calibration(*(AxisCalibration(g) for _ in range(3)))
    assert cal.command((f, f, f)) == pytest.approx(normalise((f, f, f), (g, g, g)),
                                                   rel=1e-12, abs=1e-12)


def test_invalid_axes_are_refused():
    for args in ((0.0,), (-1.0,), (math.inf,), (10.0, 1.0), (10.0, -0.1), (10.0, 0.1, 0.0),
                 (10.0, 0.1, 9.0)):
        with pytest.raises(ValueError):
            AxisCalibration(*args)


# ---- the config section ------------------------------------------------------------------

def _cfg(extra: str):
    """The builtin config with its [bridge.calibration] replaced by ``extra``."""
    text = BUILTIN.read_text()
    head, _, tail = text.partition("\n[bridge.calibration]\n")
    rest = tail[tail.index("\n["):] if "\n[" in tail else ""
    return loads(head + rest + "\n" + extra, "x.toml")


def test_the_shipped_builtin_config_has_a_calibration_close_to_the_source():
    s = bridge_settings(loads(BUILTIN.read_text(), str(BUILTIN)))
    truth = ardusub_truth(0.5)
    for got, want in zip(s.calibration.axes, truth.axes, strict=True):
        assert got.full_scale == pytest.approx(want.full_scale, rel=0.05)
        assert got.deadband == pytest.approx(want.deadband, abs=0.02)
        assert got.exponent == pytest.approx(want.exponent, abs=0.1)


def test_the_section_round_trips_through_toml():
    cal = Calibration(AxisCalibration(51.5, 0.125, 2.0), AxisCalibration(40.0, 0.0, 1.5),
                      AxisCalibration(12.6, 0.1, 1.98))
    s = bridge_settings(_cfg(calibration.to_toml(cal, "a comment")))
    for got, want in zip(s.calibration.axes, cal.axes, strict=True):
        assert got.full_scale == pytest.approx(want.full_scale, rel=1e-3)
        assert got.deadband == pytest.approx(want.deadband, abs=1e-4)
        assert got.exponent == pytest.approx(want.exponent, rel=1e-3)


def test_without_the_section_there_is_no_calibration():
    assert bridge_settings(_cfg("")).calibration is None


@pytest.mark.parametrize("section, says", [
    ("[bridge.calibration]\nfull_scale_surge_N = 50\nfull_scale_sway_N = 50\n",
     "bridge.calibration.full_scale_yaw_N_m: missing key"),
    ("[bridge.calibration]\nfull_scale_surge_N = 50\nfull_scale_sway_N = 50\n"
     "full_scale_yaw_N_m = 12\ndeadband_sway = 1.2\n", "bridge.calibration.deadband_sway"),
    ("[bridge.calibration]\nfull_scale_surge_N = 50\nfull_scale_sway_N = 50\n"
     "full_scale_yaw_N_m = 12\nexponent_yaw = 9\n", "bridge.calibration.exponent_yaw"),
    ("[bridge.calibration]\nfull_scale_surge_N = 50\nfull_scale_sway_N = 50\n"
     "full_scale_yaw_N_m = 12\ndeadband_surf = 0.1\n",
     "bridge.calibration.deadband_surf: unknown key; did you mean"),
    ("[bridge.calibration]\nfull_scale_surge_N = 10\nfull_scale_sway_N = 50\n"
     "full_scale_yaw_N_m = 12\n", "below the controller's saturation"),
])
def test_config_errors_name_the_key(section, says):
    with pytest.raises(ConfigError) as e:
        bridge_settings(_cfg(section))
    assert says in str(e.value) and "\n" not in str(e.value)


# ---- the bridge's hook -------------------------------------------------------------------

def test_the_bridge_sends_the_calibrated_command_of_its_wrench(paper):
    """A calibrated core: the force the vehicle model gives for each MANUAL_CONTROL sent
    is the saturated τ of the step, to the encoder's 1/1000 resolution."""
    cal = Calibration(AxisCalibration(600.0, 0.1, 2.0), AxisCalibration(600.0, 0.0, 1.5),
                      AxisCalibration(20.0, 0.05, 2.0))
    core = BridgeCore(paper.controller, paper.initial_controller_state,
                      BridgeSettings(calibration=cal), paper.model.tau_max,
                      paper.control_rate_hz)
    veh, xp = Wire(1, 1), paper.initial_plant_state
    core.handle(veh(heartbeat()), 0.0)
    checked = 0
    cmd_sent = (0.0, 0.0, 0.0)
    for k in range(40):
        out = []
        for m in telemetry(xp, 0.05 * k, paper.current_ned):
            out += core.handle(veh(m), 0.05 * k)
        for sp in (m for m in out if m.get_type() == "MANUAL_CONTROL"):
            cmd_sent = (sp.x / 1000, sp.y / 1000, sp.r / 1000)
            tau = core.last_record.tau
            for ax, c, f in zip(cal.axes, (sp.x, sp.y, sp.r), tau, strict=True):
                cmd = ax.command(f)
                assert c == round(1000 * cmd)
                if abs(f) > ax.force(ax.edge):  # outside the gap: the vehicle gives τ
                    slope = ax.exponent * ax.full_scale * (abs(cmd) + 1e-3) ** (
                        ax.exponent - 1)
                    assert ax.force(c / 1000) == pytest.approx(f, abs=slope * 5e-4 + 1e-9)
            checked += 1
        xp = paper.plant.rk4_step(xp, cal.force(cmd_sent), 0.05)
    assert checked >= 30


# ---- identification on synthetic runs (known truth) ----------------------------------------

def synthetic(truth: Calibration, inertia, drag, *, plan=None, rate_hz=100.0, lag_s=0.004,
              servo_hz=100.0, vel_offset=(0.0, 0.0)) -> Recording:
    """A vehicle with the forces of ``truth`` (per axis, m ẋ = F(c) − d₁x − d₂x|x|),
    flown through ``plan``; each setpoint takes effect ``lag_s`` after it is sent; samples
    at ``rate_hz``, servo outputs (a function of the command) at ``servo_hz``."""
    plan = schedule(levels=(0.05, 0.1, 0.15, 0.3, 0.6, 1.0), hold_s=(3.0, 3.0, 1.0)) \
        if plan is None else plan
    h = 1e-3
    t, state, psi = 0.0, [0.0, 0.0, 0.0], 0.0
    rec = Recording()
    t_next_sample = t_next_servo = 0.0
    applied = (0.0, 0.0, 0.0)
    pending = []
    for dur, cmd in plan:
        rec.commands.append((t, cmd))
        pending.append((t + lag_s, cmd))
        t_end = t + dur
        while t < t_end - 1e-12:
            while pending and pending[0][0] <= t:
                applied = pending.pop(0)[1]
            if t >= t_next_servo:
                rec.servos.append((t, tuple(round(1500 + 400 * c) for c in applied)))
                t_next_servo += 1.0 / servo_hz
            if t >= t_next_sample:
                u, v, r = state
                vn = u * math.cos(psi) - v * math.sin(psi) + vel_offset[0]
                ve = u * math.sin(psi) + v * math.cos(psi) + vel_offset[1]
                rec.attitude.append((t, math.remainder(psi, 2 * math.pi), r))
                rec.velocity.append((t, vn, ve))
                t_next_sample += 1.0 / rate_hz
            f = truth.force(applied)

            def deriv(x, i, f=f):
                return (f[i] - drag[i][0] * x - drag[i][1] * x * abs(x)) / inertia[i]
            for i in range(3):  # RK4 per axis (decoupled single-axis motion)
                x = state[i]
                k1 = deriv(x, i)
                k2 = deriv(x + 0.5 * h * k1, i)
                k3 = deriv(x + 0.5 * h * k2, i)
                k4 = deriv(x + h * k3, i)
                state[i] = x + h * (k1 + 2 * k2 + 2 * k3 + k4) / 6
            psi += h * state[2]
            t += h
    return rec


TRUTH = ardusub_truth(0.5)
INERTIA = (10.5, 10.5, 0.268)
DRAG = ((0.0, 48.3), (0.0, 62.1), (0.0, 7.08))


def test_the_fit_recovers_gain_deadband_and_curve_of_a_synthetic_vehicle():
    truth = Calibration(AxisCalibration(40.0, 0.12, 1.7), AxisCalibration(60.0, 0.0, 2.2),
                        AxisCalibration(9.0, 0.07, 1.5))
    drag = ((2.0, 30.0), (0.5, 80.0), (0.05, 5.0))
    fits = identify(synthetic(truth, INERTIA, drag), INERTIA)
    for f, want, d in zip(fits, truth.axes, drag, strict=True):
        got = f.calibration
        assert got.full_scale == pytest.approx(want.full_scale, rel=0.03)
        assert got.exponent == pytest.approx(want.exponent, abs=0.05)
        # the deadband lies between the staircase's magnitudes around it
        mags = sorted({abs(c) for c in f.commands})
        lo = max([m for m in mags if m <= want.deadband], default=0.0)
        hi = min(m for m in mags if m > want.deadband)
        assert (lo == 0.0 and got.deadband == 0.0) or lo <= got.deadband < hi
        assert f.drag[1] == pytest.approx(d[1], rel=0.05)


def test_a_curve_fit_on_exact_forces_is_exact():
    ax = AxisCalibration(51.48, 0.125, 2.0)
    cmds = [s * a for a in (0.05, 0.1, 0.15, 0.2, 0.4, 0.7, 1.0) for s in (1, -1)]
    got, rms = fit_curve(cmds, [ax.force(c) for c in cmds])
    assert got.full_scale == pytest.approx(51.48, rel=1e-9)
    assert got.exponent == pytest.approx(2.0, rel=1e-9)
    assert 0.1 < got.deadband < 0.15 and rms < 1e-9


def test_a_constant_velocity_error_cancels_between_the_two_signs():
    """An estimator's velocity offset (seen on ArduSub's EKF: about 0.03 m/s) biases the
    + and − levels in opposite directions; the pooled odd fit keeps the gain close."""
    plan = schedule(levels=(0.1, 0.15, 0.3, 0.6, 1.0), hold_s=(3.0, 3.0, 1.0), axes=(0,))
    rec = synthetic(TRUTH, INERTIA, DRAG, plan=plan, vel_offset=(0.02, 0.0))
    rec.attitude += [(rec.attitude[-1][0] + 0.01 * k, 0.0, 0.0) for k in range(1, 3)]
    lv = levels_of(rec)
    from bridge.sitl.calibrate import axis_signal, level_forces
    cmds, forces, _ = level_forces(*axis_signal(rec, 0), lv, 0, INERTIA[0])
    got, _ = fit_curve(cmds, forces)
    assert got.full_scale == pytest.approx(TRUTH.surge.full_scale, rel=0.05)


def test_level_times_come_from_the_vehicle_outputs_not_the_send_times():
    plan = [(1.0, (0.0, 0.0, 0.0)), (1.0, (0.5, 0.0, 0.0)), (1.0, (0.0, 0.0, 0.0))]
    rec = synthetic(TRUTH, INERTIA, DRAG, plan=plan, lag_s=0.137)
    lv = levels_of(rec)
    assert [v.cmd for v in lv] == [c for _, c in plan]
    assert lv[1].t0 == pytest.approx(1.137, abs=0.011) and lv[1].t0 >= 1.137


def test_a_log_without_an_excitation_is_refused_in_one_line():
    rec = synthetic(TRUTH, INERTIA, DRAG, plan=[(5.0, (0.0, 0.0, 0.0))])
    with pytest.raises(CalibrationError, match="no excitation in the log"):
        identify(rec, INERTIA)
    rec = Recording()
    with pytest.raises(CalibrationError, match="no excitation"):
        identify(rec, INERTIA)


# ---- the command line --------------------------------------------------------------------

def test_calibrate_without_firmware_exits_2_in_one_line(tmp_path):
    r = run_cli("calibrate", BUILTIN, "--autopilot", "ardusub", "--ardupilot-dir",
                tmp_path / "none", timeout=60)
    assert r.returncode == 2, r.stderr
    assert r.stderr.count("\n") == 1 and "no ardusub SITL binary" in r.stderr


def test_calibrate_from_a_log_without_an_excitation_exits_2(tmp_path):
    from sim.wire.mav import mavlink
    from sim.wire.tlog import TlogWriter

    path = tmp_path / "idle.tlog"
    w = TlogWriter(path)
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    for k in range(50):
        w.write(mav.attitude_encode(20 * k, 0, 0, 0.1, 0, 0, 0).pack(mav))
    mav255 = mavlink.MAVLink(None, srcSystem=255, srcComponent=191)
    w.write(mav255.manual_control_encode(1, 0, 0, 500, 0, 0).pack(mav255))
    w.close()
    r = run_cli("calibrate", BUILTIN, "--from-log", path, timeout=60)
    assert r.returncode == 2, r.stderr
    assert r.stderr.count("\n") == 1 and "no excitation in the log" in r.stderr
    r = run_cli("calibrate", BUILTIN, "--from-log", tmp_path / "missing.tlog", timeout=60)
    assert r.returncode == 2 and "no such file" in r.stderr


@pytest.mark.parametrize("opt, val, says", [
    ("--levels", "x", "--levels: expected numbers"), ("--levels", "0,-1", "positive numbers"),
    ("--levels", "2,0.5", "at most 1"), ("--hold", "1,2", "expected 3 positive numbers"),
    ("--speedup", "0", "--speedup must be positive"),
])
def test_calibrate_bad_options_exit_2_saying_which(opt, val, says, capsys, monkeypatch):
    r = main_in_process(["calibrate", BUILTIN, "--autopilot", "ardusub", opt, val,
                         "--ardupilot-dir", "/nonexistent"], capsys, monkeypatch)
    assert r.returncode == 2 and says in r.stderr and r.stderr.count("\n") == 1, r.stderr


def test_schedule_excites_one_axis_at_a_time_with_both_signs():
    plan = schedule(levels=(0.2, 0.5), hold_s=(2.0, 2.0, 1.0))
    assert all(sum(c != 0.0 for c in cmd) <= 1 for _, cmd in plan)
    for i in range(3):
        vals = sorted(cmd[i] for _, cmd in plan if cmd[i] != 0.0)
        assert vals == [-0.5, -0.2, 0.2, 0.5]
    assert plan[0][1] == plan[-1][1] == (0.0, 0.0, 0.0)
    assert np.isclose(sum(d for d, _ in plan), 4 * 3.0 + 4 * (2 + 2 + 1))


# ---- against the firmware (skipped without it) ---------------------------------------------

@pytest.mark.slow
def test_calibrate_against_ardusub_sitl_finds_the_source_gains(tmp_path):
    """A short excitation (three magnitudes, 26 s of vehicle time at speedup 5): the
    identified full scales within 5 % (surge, sway) and 10 % (yaw) of SIM_Submarine's
    thrust through ArduSub's gain and mix; the same section again from the run's log."""
    firmware_dir_or_skip("ardusub")
    out, log = tmp_path / "cal.toml", tmp_path / "cal.tlog"
    r = run_cli("calibrate", BUILTIN, "--autopilot", "ardusub", "--speedup", "5",
                "--levels", "0.1,0.25,0.5", "--hold", "1.5,1.5,0.5", "--log", log,
                "--out", out, timeout=240)
    assert r.returncode == 0, r.stderr[-3000:]
    s = bridge_settings(_cfg(out.read_text()))
    truth = ardusub_truth(0.5)
    for got, want, tol in zip(s.calibration.axes, truth.axes, (0.05, 0.05, 0.10), strict=True):
        assert got.full_scale == pytest.approx(want.full_scale, rel=tol)
        assert got.exponent == pytest.approx(2.0, abs=0.15)
        assert 0.1 < got.deadband < 0.25   # between the dead 0.1 and the live 0.25
    again = run_cli("calibrate", BUILTIN, "--from-log", log, timeout=60)
    assert again.returncode == 0, again.stderr
    strip = [ln for ln in again.stdout.splitlines() if not ln.startswith("#")]
    assert strip == [ln for ln in out.read_text().splitlines() if not ln.startswith("#")]
