"""ArduRover SITL firmware with the bundled plant as its JSON physics (skipped when the
firmware is absent): the omni boat identified, gated and driven on all three axes by the
bridge; the skid-steer boat driven in surge and yaw, never in sway, by the calibration's
excitation (docs/ardurover.md). Each run is 60 s of firmware time before the plant's
release (the EKF's GPS fix) and a few seconds after, at a high speedup. And the firmware's
own builtin motorboat (SIM_Sailboat.cpp) brought back onto its path by the underactuated
law through RC overrides in MANUAL, in a current set as SIM_TIDE_*."""

import csv

import numpy as np
import pytest
from cli_helpers import ROOT
from conftest import firmware_dir_or_skip

from bridge.sitl.calibrate import Step, identify, inertia_of, read_log, run_excitation
from bridge.sitl.firmware import run_firmware_sitl
from sim.config import load

OMNI = ROOT / "configs" / "rover-omni-bundled.toml"
SKID = ROOT / "configs" / "rover-skid-bundled.toml"
MOTORBOAT = ROOT / "configs" / "rover-motorboat-builtin.toml"

pytestmark = pytest.mark.slow


def _rover_dir():
    return firmware_dir_or_skip("ardurover")


def _plant_truth(path):
    with open(path) as fh:
        rows = list(csv.DictReader(fh))
    return {k: np.array([float(r[k]) for r in rows]) for k in rows[0]}


def test_the_omni_boat_is_identified_gated_and_driven_on_all_three_axes(tmp_path):
    d = _rover_dir()
    res = run_firmware_sitl(config=load(OMNI), config_path=str(OMNI), autopilot="ardurover",
                            ardupilot_dir=d, physics="bundled", duration_s=12.0,
                            speedup=50.0, tlog_path=str(tmp_path / "r.tlog"),
                            work_dir=str(tmp_path / "work"), log=lambda line: None)
    err = res.bridge_stderr
    assert "type MAV_TYPE_SURFACE_BOAT" in err
    assert "vehicle armed in MANUAL: commanding" in err
    assert "the vehicle accepts them" in err
    assert len(res.rows) >= 10
    with open(tmp_path / "work" / "states.csv") as fh:
        states = [(float(r["t_ms"]) / 1000, [float(r[k]) for k in ("tau_u", "tau_v", "tau_r")])
                  for r in csv.DictReader(fh)]
    plant = _plant_truth(tmp_path / "work" / "truth-plant.csv")
    tau_max = load(OMNI).scenario.model.tau_max
    for axis, name in enumerate(("tau_u", "tau_v", "tau_r")):
        close = total = 0
        for t, tau in states:
            # the plant's τ one control period after the setpoint (its clock is the
            # firmware's: t_fw = time_boot_ms)
            k = int(np.searchsorted(plant["t_fw"], t + 0.06))
            if k >= len(plant["t_fw"]) or abs(tau[axis]) < 0.03 * tau_max[axis]:
                continue
            total += 1
            # one 1 % step of the encoder and a µs of the mixer's rounding
            close += abs(plant[name][k] - tau[axis]) <= 0.015 * tau_max[axis]
        assert total >= 20, (name, total)
        assert close >= 0.8 * total, (name, close, total)


def test_the_skid_steer_boat_is_driven_in_surge_and_yaw_and_never_in_sway(tmp_path):
    d = _rover_dir()
    cfg = load(SKID)
    plan = [Step(2.0, (0.0, 0.0, 0.0))]
    for axis in (0, 2):
        for a in (0.3, 0.6):
            for s in (1.0, -1.0):
                c = [0.0, 0.0, 0.0]
                c[axis] = s * a
                plan.append(Step(2.0, tuple(c)))
        plan.append(Step(2.0, (0.0, 0.0, 0.0)))
    tlog = tmp_path / "cal.tlog"
    run_excitation(cfg, ardupilot_dir=d, tlog_path=tlog, speedup=50.0, plan=plan,
                   work_dir=tmp_path / "work", autopilot="ardurover", physics="bundled",
                   config_path=str(SKID), log=lambda line: None)
    plant = _plant_truth(tmp_path / "work" / "truth-plant.csv")
    assert len(plant["t"]) > 200
    assert np.all(plant["tau_v"] == 0.0)            # no sway force at any step
    tau_max = cfg.scenario.model.tau_max
    for axis, name in ((0, "tau_u"), (2, "tau_r")):
        levels = sorted({round(v / tau_max[axis], 2) for v in plant[name]})
        # the staircase reached the plant on this axis: ±0.3 and ±0.6 of full scale
        for want in (-0.6, -0.3, 0.3, 0.6):
            assert any(abs(v - want) <= 0.011 for v in levels), (name, want, levels)
    # the motion: surge forward under forward thrust, a turn under yaw, little sway
    surge_on = plant["tau_u"] > 0.5 * tau_max[0]
    yaw_on = plant["tau_r"] > 0.5 * tau_max[2]
    assert np.mean(plant["u_r"][surge_on]) > 0.2
    assert np.mean(plant["r"][yaw_on]) > 0.05
    assert np.max(np.abs(plant["v_r"])) < 0.5 * np.max(np.abs(plant["u_r"]))
    # and the calibration identifies the frame's full scales on its two axes
    fits = identify(read_log(tlog, cfg.rc), inertia_of(cfg), axes=(0, 2))
    assert [f.axis for f in fits] == ["surge", "yaw"]
    for f, full in zip(fits, (tau_max[0], tau_max[2]), strict=True):
        assert f.calibration.full_scale == pytest.approx(full, rel=0.15), f


def test_the_underactuated_law_brings_the_builtin_motorboat_onto_its_path(tmp_path):
    """configs/rover-motorboat-builtin.toml, 40 s, its boat started 3 m inside the lemniscate
    (x = 37 m where the path runs east at x = 40 m), in the config's 0.42 m/s current
    (SIM_TIDE_*): the cross-track error (the truth, from SIM_STATE) decreases from the
    offset to a fraction of it. No sway is ever commanded."""
    d = _rover_dir()
    sets = ("initial.x_m=37.0",)
    res = run_firmware_sitl(config=load(MOTORBOAT, overrides=list(sets)),
                            config_path=str(MOTORBOAT), overrides=sets,
                            autopilot="ardurover", ardupilot_dir=d, physics="builtin",
                            duration_s=40.0, speedup=5.0, tlog_path=str(tmp_path / "m.tlog"),
                            work_dir=str(tmp_path / "work"), sample_period_s=1.0,
                            log=lambda line: None)
    assert "vehicle armed in MANUAL: commanding" in res.bridge_stderr
    err = np.array([float(r["pos_err"]) for r in res.rows])
    assert len(err) >= 35
    assert err[:3].mean() > 2.0, err          # the offset (less the pre-arm creep)
    # decreasing: the last 10 s all below a quarter of the start, and below its first 5 s
    assert err[-10:].max() < 0.25 * err[:3].mean(), err
    assert err[-10:].max() < err[:5].min(), err
    with open(tmp_path / "work" / "states.csv") as fh:
        tau_v = [float(r["tau_v"]) for r in csv.DictReader(fh)]
    assert tau_v and all(v == 0.0 for v in tau_v)
