"""Faults in SITL: a lossy, late link; a telemetry outage; the bridge killed and restarted;
the vehicle rebooted; actuators too weak for the current. Each run is bounded in time."""

import csv
import json
import math
import signal
import time

import numpy as np
import pytest
from procs import PAPER, bridge, plant

from bridge.sitl.bundled import run_sitl
from sim.runner import Mode, run
from sim.wire.mav import mavutil


def _tlog_setpoints(path):
    log = mavutil.mavlink_connection(str(path))
    out = []
    while (m := log.recv_match(type="MANUAL_CONTROL")) is not None:
        out.append((m.x, m.y, m.z, m.r))
    return out


def _assert_sane_setpoints(path):
    sps = _tlog_setpoints(path)
    assert sps, "no setpoints in the log"
    for x, y, z, r in sps:
        assert all(-1000 <= v <= 1000 for v in (x, y, r)) and z == 500


def _truth(path):
    with open(path, newline="") as fh:
        return [{k: float(v) for k, v in r.items()} for r in csv.DictReader(fh)]


LOSSY = ("plant.telemetry_loss=0.2", "plant.setpoint_loss=0.2", "plant.telemetry_latency_s=0.1",
         "plant.setpoint_latency_s=0.1", "plant.latency_jitter_s=0.02")


@pytest.mark.slow
def test_twenty_percent_loss_and_100ms_latency_with_jitter_still_converge(paper_config,
                                                                          tmp_path):
    """Realtime at 20×, 600 s: 20 % of packets lost each way, 100 ms + U(0, 20 ms) each way."""
    res = run_sitl(config=paper_config, config_path=PAPER, time_mode="realtime", speedup=20.0,
                   overrides=LOSSY, tlog_path=str(tmp_path / "lossy.tlog"),
                   log=lambda line: None)
    t = np.array([r["t"] for r in res.rows])
    err = np.array([r["pos_err"] for r in res.rows])
    assert np.sqrt(np.mean(err[t >= 500] ** 2)) < 0.1
    assert err[-1] < 0.1
    assert "lost on the link" in res.plant_stderr
    lost = int(res.plant_stderr.split(" lost on the link")[-2].split()[-1])
    assert lost > 5000  # telemetry packets really were dropped (about 20 % of ~40 000)
    _assert_sane_setpoints(tmp_path / "lossy.tlog")


@pytest.mark.slow
def test_a_five_second_outage_gives_the_safe_behaviour_then_control_resumes(paper_config,
                                                                            tmp_path):
    wd = tmp_path / "wd"
    res = run_sitl(config=paper_config, config_path=PAPER, time_mode="realtime", speedup=10.0,
                   duration_s=300.0, work_dir=str(wd), log=lambda line: None,
                   overrides=("plant.telemetry_outage_start_s=100", "plant.telemetry_outage_s=5",
                              "bridge.telemetry_timeout_s=0.2"))
    log = res.bridge_stderr
    assert "no fresh telemetry" in log and "zero thrust" in log
    assert "control resumed" in log and "telemetry gap of 5.0" in log
    truth = _truth(wd / "truth.csv")
    during = [r for r in truth if 100.0 <= r["t"] < 105.0]
    assert during == []  # nothing was published during the outage …
    first_after = next(r for r in truth if r["t"] >= 105.0)
    assert (first_after["tau_u"], first_after["tau_v"], first_after["tau_r"]) == (0, 0, 0)
    t = np.array([r["t"] for r in res.rows])
    err = np.array([r["pos_err"] for r in res.rows])
    before = err[t == 99.0][0]
    assert np.max(err[(t > 105) & (t < 120)]) > before + 0.3  # it drifted while unpowered
    assert np.min(err[t >= 250]) < 0.1 and err[-1] < 0.3  # and came back
    _assert_sane_setpoints(wd / "run.tlog")


@pytest.mark.slow
def test_a_killed_bridge_resumes_from_its_checkpoint(tmp_path):
    ck = tmp_path / "ck.json"
    p = plant(tmp_path, "truth", "--time", "realtime", "--speedup", "10", "--duration", "90")
    try:
        addr = p.ready()
        a = bridge(tmp_path, "a", addr, "--checkpoint", ck, "--checkpoint-period", "0.2")
        time.sleep(5.0)  # ~50 s of simulated time
        a.signal(signal.SIGKILL)
        assert a.wait(10) == -signal.SIGKILL
        assert "no checkpoint" in a.stderr and "starting fresh" in a.stderr
        saved = json.loads(ck.read_text())
        assert abs(saved["vc_hat"][0] - 0.7) > 0.05  # it had learnt something
        # the killed bridge's log is readable up to its last flush
        log = mavutil.mavlink_connection(str(tmp_path / "a.tlog"))
        n = 0
        while log.recv_match() is not None:
            n += 1
        assert n > 1000
        b = bridge(tmp_path, "b", addr, "--checkpoint", ck, "--out", tmp_path / "b.csv")
        assert p.wait(60) == 0
        b.signal()
        assert b.wait(15) == 0
        assert "resumed from checkpoint" in b.stderr
        with open(tmp_path / "b.csv", newline="") as fh:
            first = next(csv.DictReader(fh))
        assert float(first["vc_hat_n"]) == pytest.approx(saved["vc_hat"][0], abs=2e-3)
        assert float(first["gamma"]) == pytest.approx(saved["gamma"], abs=0.05)
    finally:
        p.close()


@pytest.mark.slow
def test_a_rebooted_vehicle_is_noticed_and_control_recovers(tmp_path):
    first = plant(tmp_path, "before", "--time", "realtime", "--speedup", "10", "--duration", "1000")
    b = None
    try:
        addr = first.ready()
        b = bridge(tmp_path, "b", addr, "--set", "bridge.telemetry_timeout_s=0.3")
        time.sleep(6.0)  # ~60 s
        first.signal()
        assert first.wait(10) == 0
        last = _truth(tmp_path / "before.csv")[-1]
        state = {"initial.x_m": last["x"], "initial.y_m": last["y"],
                 "initial.psi_deg": math.degrees(last["psi"]), "initial.u_m_s": last["u_r"],
                 "initial.v_m_s": last["v_r"], "initial.r_deg_s": math.degrees(last["r"])}
        sets = [a for k, v in state.items() for a in ("--set", f"{k}={v!r}")]
        port = addr.split(":")[1]
        second = plant(tmp_path, "after", "--time", "realtime", "--speedup", "10",
                       "--duration", "60", *sets, listen=f"udpin:127.0.0.1:{port}")
        assert second.wait(60) == 0
        b.signal()
        assert b.wait(15) == 0
        log = b.stderr
        assert "zero thrust" in log and "reboot" in log and "control resumed" in log
        after = _truth(tmp_path / "after.csv")
        moving = [r for r in after if r["t"] > 2.0]
        assert moving and all(abs(r["tau_u"]) + abs(r["tau_v"]) > 0 for r in moving)
    finally:
        first.close()
        if b is not None:
            b.close()


@pytest.mark.slow
@pytest.mark.lockstep
def test_too_weak_actuators_saturate_without_winding_up_the_estimates(paper_config, paper):
    """tau_max sway 100 N cannot hold the hull against a 1.4 m/s current: the bridge
    saturates and counts it; the compensation filter keeps V4 (in the compensated errors)
    non-increasing, so the estimates stay where they would be unsaturated."""
    weak = ("vessel.tau_max_sway_N=100",)
    res = run_sitl(config=paper_config, config_path=PAPER, duration_s=300.0, overrides=weak,
                   log=lambda line: None)
    assert "saturated 0;" not in res.bridge_stderr
    sat = np.array([r["saturated"] for r in res.rows])
    assert sat.mean() > 0.3
    from sim.config import load
    cfg = load(PAPER, overrides=weak)
    V0 = res.rows[0]["V4"]
    g = cfg.scenario.controller.gains
    for name, true, Gj in zip(paper.model.unknown_names, paper.phi_u_true, g.Gamma,
                              strict=True):
        phi = np.array([r[f"phi_hat_{name}"] for r in res.rows])
        assert np.max(np.abs(phi - true)) <= np.sqrt(2.0 * Gj * V0 * 1.05), name
    vc = res.rows[-1]
    assert abs(vc["vc_hat_n"] - 1.0) < 0.05 and abs(vc["vc_hat_e"] + 1.0) < 0.05
    # the same in the continuous reference: V4 never increases although saturated
    ref = run(cfg.scenario, mode=Mode.CONTINUOUS, duration_s=300.0)
    V4 = np.array([r["V4"] for r in ref.rows])
    assert np.mean([r["saturated"] for r in ref.rows]) > 0.3
    assert np.max(np.diff(V4)) <= 1e-9 * V4[0]
