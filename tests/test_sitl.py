"""SITL: the bundled plant and the bridge as separate processes over loopback UDP."""

import json

import numpy as np
import pytest
from cli_helpers import ROOT, run_cli
from test_bridge_core import _wire_hooks

from bridge.sitl.bundled import run_sitl
from sim.output import read_csv
from sim.runner import Mode, run
from sim.wire.mav import mavutil

PAPER = str(ROOT / "configs" / "paper.toml")


def _xy(rows):
    return np.array([[r["x"], r["y"]] for r in rows])


@pytest.fixture(scope="module")
def float_sitl(paper_config, tmp_path_factory):
    d = tmp_path_factory.mktemp("sitl_float")
    res = run_sitl(config=paper_config, config_path=PAPER, encoder="actuator_control_target",
                   tlog_path=str(d / "run.tlog"), log=lambda line: None)
    return res, d / "run.tlog"


@pytest.mark.slow
def test_lockstep_sitl_matches_the_in_process_sampled_run(float_sitl, paper, sampled_run):
    """600 s, float encoder, no noise: the same trajectory to 1e-6 m; and bit-identical to
    the in-process loop that sees the wire's float32 fields (any difference is plumbing)."""
    res, _ = float_sitl
    assert res.plant_returncode == 0 and res.bridge_returncode == 0
    assert len(res.rows) == 601 and res.rows[-1]["t"] == 600.0
    dev = np.max(np.hypot(*(_xy(res.rows) - _xy(sampled_run.rows)).T))
    assert dev < 1e-6
    sensor, actuator = _wire_hooks(paper)
    wire = run(paper, mode=Mode.SAMPLED, sensor_hook=sensor, tau_hook=actuator)
    np.testing.assert_array_equal(_xy(res.rows), _xy(wire.rows))
    np.testing.assert_array_equal([r["vc_hat_n"] for r in res.rows],
                                  [r["vc_hat_n"] for r in wire.rows])


@pytest.mark.slow
def test_sitl_tlog_holds_telemetry_and_setpoints_in_order(float_sitl):
    _, tlog = float_sitl
    log = mavutil.mavlink_connection(str(tlog))
    seq, stamps = [], []
    while (m := log.recv_match()) is not None:
        seq.append((m.get_type(), m.get_srcComponent()))
        stamps.append(m._timestamp)
    assert np.all(np.diff(stamps) >= 0)
    att = [i for i, s in enumerate(seq) if s == ("ATTITUDE", 1)]
    sps = [i for i, s in enumerate(seq) if s == ("SET_ACTUATOR_CONTROL_TARGET", 191)]
    assert len(att) >= 12000 and len(sps) >= 12000
    # each setpoint answers the telemetry just before it: vehicle, then bridge, alternately
    assert att[0] < sps[0] < att[1] < sps[1] < att[2]
    assert seq.count(("HEARTBEAT", 1)) >= 600 and ("HEARTBEAT", 191) in seq


@pytest.mark.slow
def test_quantised_manual_control_sitl_still_converges(paper_config, tmp_path):
    res = run_sitl(config=paper_config, config_path=PAPER, encoder="manual_control",
                   log=lambda line: None)
    t = np.array([r["t"] for r in res.rows])
    err = np.array([r["pos_err"] for r in res.rows])
    assert np.max(err[t >= 500]) < 0.05
    vc = res.rows[-1]
    assert abs(vc["vc_hat_n"] - 1.0) < 0.01 and abs(vc["vc_hat_e"] + 1.0) < 0.01


@pytest.mark.slow
def test_gnss_only_lockstep_sitl_with_the_bridge_falling_back_meets_the_target(paper_config):
    """Issue 23: the bridge waits for a water velocity named NO_DVL, which never comes
    (VEL_WATER stripped), and falls back to the observer by itself; MANUAL_CONTROL: RMS
    over the last 100 s ≤ 0.02 m, as in process (0.052 m while the observer was told the
    unquantised τ; 0.009 m since). The full 600 s:
    the paper's start converges at about 250 s (a start on the path with the true
    estimates still has a 170 s transient through the observer's start), so no shorter
    horizon measures the converged loop."""
    res = run_sitl(config=paper_config, config_path=PAPER, encoder="manual_control",
                   overrides=('bridge.water_velocity_name="NO_DVL"',), log=lambda line: None)
    assert res.plant_returncode == 0 and res.bridge_returncode == 0
    assert "switching to the observer" in res.bridge_stderr
    t = np.array([r["t"] for r in res.rows])
    err = np.array([r["pos_err"] for r in res.rows])
    assert t[-1] >= 599.0
    assert float(np.sqrt(np.mean(err[t >= t[-1] - 100.0] ** 2))) <= 0.02
    last = res.rows[-1]
    assert abs(last["vc_hat_n"] - 1.0) < 0.01 and abs(last["vc_hat_e"] + 1.0) < 0.01


@pytest.mark.slow
def test_ground_velocity_source_measured_behaviour(paper_config):
    """ν_r ≈ Jᵀ(v_ground − v̂_c) is outside the paper's proof. Measured (README): the
    kinematics then hold exactly with the estimate, so z1 carries no information on the
    current; v̂_c stalls about 0.32 m/s off, the φ̂ absorb the rest, and the path error
    stays at about 0.28 m RMS — bounded, not converging."""
    res = run_sitl(config=paper_config, config_path=PAPER, velocity_source="ground",
                   log=lambda line: None)
    t = np.array([r["t"] for r in res.rows])
    err = np.array([r["pos_err"] for r in res.rows])
    late = err[t >= 500]
    rms = float(np.sqrt(np.mean(late ** 2)))
    assert 0.15 < rms < 0.5
    assert np.max(late) < 1.0
    last = res.rows[-1]
    vc_err = np.hypot(last["vc_hat_n"] - 1.0, last["vc_hat_e"] + 1.0)
    assert 0.2 < vc_err < 0.45
    assert np.max(err[t >= 100]) < 3.0  # still follows the path, metres not tens


@pytest.mark.slow
def test_realtime_sitl_at_20x_keeps_the_loop_closed(paper_config, sampled_run):
    res = run_sitl(config=paper_config, config_path=PAPER, time_mode="realtime", speedup=20.0,
                   duration_s=60.0, encoder="actuator_control_target", log=lambda line: None)
    assert res.bridge_returncode == 0
    assert len(res.rows) == 61
    # the bridge answered (nearly) every state: ~20 Hz of sim time over 60 s
    assert res.steps >= 0.9 * 60 * 20
    err = np.array([r["pos_err"] for r in res.rows])
    ref = np.array([r["pos_err"] for r in sampled_run.rows[:61]])
    assert err[-1] < 0.6 * err[0]
    assert np.max(np.abs(err - ref)) < 0.5  # close to the lockstep loop despite jitter
    # a loaded machine may stall a few 50 ms (wall) moments: allow a couple of timeouts
    timeouts = int(res.plant_stderr.split("setpoint timeouts: ")[1].split(";")[0])
    assert timeouts <= 2


@pytest.mark.slow
def test_sitl_command_line_writes_csv_summary_and_tlog(tmp_path):
    p = run_cli("sitl", PAPER, "--duration", "20", "--log", tmp_path / "r.tlog", "--out",
                tmp_path / "r.csv", "--summary", tmp_path / "s.json", cwd=tmp_path)
    assert p.returncode == 0, p.stderr
    cols, rows = read_csv(tmp_path / "r.csv")
    assert cols == _sim_columns(tmp_path)  # the same CSV as `vesselguide sim`
    assert len(rows) == 21
    s = json.loads((tmp_path / "s.json").read_text())
    assert s["mode"] == "sitl-lockstep" and s["steps"] == 401
    assert (tmp_path / "r.tlog").stat().st_size > 10000


def _sim_columns(tmp_path):
    p = run_cli("sim", PAPER, "--duration", "2", "--out", tmp_path / "sim.csv", "--summary",
                tmp_path / "sim.json", cwd=tmp_path)
    assert p.returncode == 0
    return read_csv(tmp_path / "sim.csv")[0]


@pytest.mark.slow
def test_global_position_source_follows_the_local_one(paper_config, float_sitl):
    """GLOBAL_POSITION_INT (1e-7 deg ≈ 1 cm) about the configured origin instead of
    LOCAL_POSITION_NED: the same loop to within its quantisation."""
    res = run_sitl(config=paper_config, config_path=PAPER, encoder="actuator_control_target",
                   position_source="global", duration_s=120.0, log=lambda line: None)
    local, _ = float_sitl
    dev = np.max(np.hypot(*(_xy(res.rows) - _xy(local.rows[:121])).T))
    assert 1e-6 < dev < 0.05  # different (quantised), and close


# ---- the parts: child processes and the truth merger ------------------------------------

_IGNORES_SIGTERM = ("import signal, time; signal.signal(signal.SIGTERM, signal.SIG_IGN); "
                    "print('ready', flush=True); time.sleep(60)")


def _child(code):
    import subprocess
    import sys

    p = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    assert p.stdout.readline().strip() == "ready"
    return p


def test_stop_child_kills_one_that_outlives_the_wait_and_raises_only_if_asked():
    from bridge.sitl.children import stop_child

    p = _child(_IGNORES_SIGTERM)
    stop_child(p, wait_s=0.3)  # a timeout means only the kill
    assert p.returncode == -9
    p = _child(_IGNORES_SIGTERM)
    with pytest.raises(TimeoutError, match="did not stop"):
        stop_child(p, wait_s=0.3, timeout_error=TimeoutError("did not stop"))
    assert p.returncode == -9
    p = _child("import time; print('ready', flush=True); time.sleep(60)")
    stop_child(p, wait_s=10.0, timeout_error=TimeoutError("did not stop"))
    assert p.returncode == -15  # stopped by the signal within the wait: no error
    stop_child(p, wait_s=0.1, timeout_error=TimeoutError("did not stop"))  # exited: nothing
    stop_child(None, wait_s=0.1)


def _states(paper, *rows):
    from controller.interface import named
    from controller.registry import build

    ctrl = build(paper.controller_type, paper)
    base = named(ctrl, ctrl.initial_state())
    return [{**base, "t_ms": float(t), "gamma": g, "tau_u": 1.0, "tau_v": 2.0, "tau_r": 3.0}
            for t, g in rows]


def test_the_bundled_truth_grid_pairs_each_sample_with_the_newest_state_before_it(
        paper_config):
    from bridge.sitl.truth import merge, on_truth_grid

    truth = [{"t_ms": float(t), "x": t / 100, "y": 0.0, "psi": 0.0, "u_r": 1.0, "v_r": 0.0,
              "r": 0.0, "tau_u": 10.0, "tau_v": 20.0, "tau_r": 30.0} for t in range(0, 250, 50)]
    states = _states(paper_config.scenario, (40, 9.0), (0, 1.0), (120, 2.0), (120, 3.0))
    rows = merge(paper_config, on_truth_grid(truth, 0.1), states)
    assert [r["t"] for r in rows] == [0.0, 0.1, 0.2]
    assert [r["x"] for r in rows] == [0.0, 1.0, 2.0]
    # sorted by time; of two states of one millisecond the last written counts
    assert [r["gamma"] for r in rows] == [1.0, 9.0, 3.0]
    assert all((r["tau_u"], r["tau_v"], r["tau_r"]) == (10.0, 20.0, 30.0) for r in rows)
    assert merge(paper_config, on_truth_grid(truth, 0.1), []) == []


def test_the_firmware_sample_clock_holds_the_truth_and_stops_where_it_ends(paper_config):
    from bridge.sitl.truth import TruthSample, merge, on_sample_clock

    t0 = 5000
    truth = [TruthSample(t, 1.0, 2.0, 0.0, 0.5, 0.0, 0.0) for t in
             (4990, 5030, 5090, 5210, 6500, 6600)]  # a hole of 1.29 s after 5210
    states = _states(paper_config.scenario, (4950, 1.0), (5150, 2.0))
    samples = list(on_sample_clock(truth, t0_ms=t0, sample_period_s=0.1, duration_s=2.0))
    assert [s.t_ms for s in samples] == list(range(5000, 7001, 100))
    rows = merge(paper_config, samples, states, t0_ms=t0)
    assert [r["t"] for r in rows] == [0.0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9,
                                      1.0, 1.1, 1.2]  # 1.3: the truth is 1.09 s old
    assert [r["gamma"] for r in rows[:3]] == [1.0, 1.0, 2.0]
    assert all((r["tau_u"], r["tau_v"], r["tau_r"]) == (1.0, 2.0, 3.0) for r in rows)
    late = _states(paper_config.scenario, (5150, 2.0))  # no state before t = 0.2 s
    assert [r["t"] for r in merge(paper_config, on_sample_clock(
        truth, t0_ms=t0, sample_period_s=0.1, duration_s=2.0), late, t0_ms=t0)][:1] == [0.2]


def test_the_children_command_lines_are_built_from_named_parts(paper_config, tmp_path):
    from bridge.sitl.bundled import SitlRun

    run = SitlRun(config=paper_config, config_path="p.toml", duration_s=30.0,
                  encoder="manual_control", signing_key="k.key", overrides=("a=1", "b=2"))
    plant = run.plant_command(tmp_path / "t.csv")
    assert plant[1:] == ["-m", "bridge.cli", "plant", "p.toml", "--listen",
                         "udpin:127.0.0.1:0", "--time", "lockstep", "--duration", "30.0",
                         "--truth", str(tmp_path / "t.csv"), "--signing-key", "k.key",
                         "--set", "a=1", "--set", "b=2"]  # --speedup paces realtime only
    bridge = run.bridge_command("127.0.0.1:5555", "r.tlog", tmp_path / "s.csv")
    assert bridge[1:] == ["-m", "bridge.cli", "bridge", "--connect", "udpout:127.0.0.1:5555",
                          "p.toml", "--log", "r.tlog", "--out", str(tmp_path / "s.csv"),
                          "--encoder", "manual_control", "--controller",
                          paper_config.scenario.controller_type, "--signing-key", "k.key",
                          "--set", "a=1", "--set", "b=2"]
    rt = SitlRun(config=paper_config, config_path="p.toml", duration_s=30.0,
                 time_mode="realtime", speedup=4.0)
    assert rt.plant_command(tmp_path / "t.csv")[8:11] == ["realtime", "--speedup", "4.0"]
    assert rt.default_timeout_s() == 60.0 + 30.0 / 4.0


def test_a_wrong_gcs_system_id_is_refused_before_the_run_naming_both_ids(tmp_path):
    from bridge.sitl.bundled import id_mismatch
    from sim.config import load
    assert id_mismatch(load(PAPER)) is None
    why = id_mismatch(load(PAPER, overrides=["bridge.system_id=1"]))
    assert "bridge.system_id = 1" in why and "plant.gcs_system_id = 255" in why
    why = id_mismatch(load(PAPER, overrides=["plant.system_id=7"]))
    assert "bridge.vehicle_system_id = 1" in why and "plant.system_id = 7" in why
    p = run_cli("sitl", PAPER, "--set", "bridge.system_id=1", "--duration", "1",
                "--out", tmp_path / "r.csv", cwd=tmp_path)
    assert p.returncode == 2 and "bridge.system_id = 1" in p.stderr
    assert len(p.stderr.strip().splitlines()) == 1 and not (tmp_path / "r.csv").exists()


@pytest.mark.slow
def test_the_plants_reason_for_a_stall_is_relayed_once(tmp_path):
    # past the command line's check (run_sitl is the API): the plant ignores every setpoint
    from sim.config import load
    sets = ("bridge.system_id=1", "plant.answer_timeout_s=0.02")
    lines = []
    run_sitl(config=load(PAPER, overrides=sets), config_path=PAPER, duration_s=1.0,
             overrides=sets, log=lines.append, work_dir=str(tmp_path))
    said = [x for x in lines if "ignoring" in x]
    assert len(said) == 1 and "from system 1" in said[0] and "255" in said[0]
