"""bridge/sitl/stock.py: the autopilot's own navigation as a controller (--controller
autopilot). The mission it is given and the metrics are checked in process; one short
mission is flown by real ArduRover SITL firmware (skipped when it is absent)."""

import csv
import json
import math

import pytest
from cli_helpers import ROOT, main_in_process, run_cli
from conftest import firmware_dir_or_skip

from bridge.sitl.stock import completion, stock_mission, stock_parameters, track_gamma
from sim.config import load
from sim.wire import geodesy
from sim.wire.mission import CMD_DO_CHANGE_SPEED, CMD_NAV_WAYPOINT, MissionUpload

LOOP6 = ROOT / "configs" / "loop6.toml"
SURVEY = ROOT / "configs" / "missions" / "survey3.plan"
SURVEY_PTS = [(-60, -30), (60, -30), (60, 0), (-60, 0), (-60, 30), (60, 30)]
ORIGIN = (38.7369, -9.1427)


def _cfg(*sets):
    return load(LOOP6, overrides=list(sets))


@pytest.mark.lockstep
def test_the_survey_goes_to_the_vehicle_as_planned_and_ends_in_loiter():
    cfg = _cfg(f'path={{type="waypoints", file="{SURVEY}"}}', "speed.v0_m_s=2.0",
               "current.east_m_s=0.6", "current.north_m_s=0.0")
    plan = stock_mission(cfg)
    items = plan.mission.items
    assert plan.mission.home_item and items[0].seq == 0
    assert [it.seq for it in items] == list(range(len(items)))
    wps = [it for it in items[1:] if it.command == CMD_NAV_WAYPOINT]
    got = [geodesy.ned_from_geodetic(it.x, it.y, *ORIGIN) for it in wps]
    assert len(got) == 6
    for (n, e), (gn, ge) in zip(SURVEY_PTS, got, strict=True):
        assert (gn, ge) == pytest.approx((n, e), abs=1e-3)  # the waypoints, not the turns
    assert items[-1].command == 17  # NAV_LOITER_UNLIM at the last waypoint: hold there
    assert geodesy.ned_from_geodetic(items[-1].x, items[-1].y, *ORIGIN) == pytest.approx(
        SURVEY_PTS[-1], abs=1e-3)
    assert not plan.closed and plan.end == pytest.approx(SURVEY_PTS[-1], abs=1e-3)
    p = stock_parameters(cfg, plan)
    assert p["WP_SPEED"] == 2.0 and p["SIM_WIND_SPD"] == 0.0 and p["SIM_WAVE_ENABLE"] == 0.0
    # 0.6 m/s towards the east comes *from* 270°
    assert p["SIM_TIDE_SPEED"] == pytest.approx(0.6) and p["SIM_TIDE_DIR"] == pytest.approx(270)
    assert not any(k.startswith(("PSC_", "ATC_", "WP_RADIUS", "CRUISE")) for k in p)  # stock


@pytest.mark.lockstep
def test_a_loop_repeats_and_speed_changes_go_along():
    plan = stock_mission(_cfg())  # loop6: DO_CHANGE_SPEED 0.7 after the fourth waypoint
    items = plan.mission.items
    assert plan.closed and items[-1].command == 177  # DO_JUMP back to the first waypoint
    first = next(it for it in items[1:] if it.command == CMD_NAV_WAYPOINT)
    assert items[-1].params[0] == first.seq
    speeds = [it.params[1] for it in items if it.command == CMD_DO_CHANGE_SPEED]
    assert speeds == [0.7] and plan.wp_speed_m_s == 0.5
    # a path that is not a mission: points every 5 m along one lap
    circle = stock_mission(load(ROOT / "configs" / "circle.toml"))
    wps = [it for it in circle.mission.items if it.command == CMD_NAV_WAYPOINT][1:]
    assert circle.closed and len(wps) == math.ceil(2 * math.pi * 30 / 5) + 1


@pytest.mark.lockstep
def test_gamma_tracking_stays_on_its_leg_and_completion_needs_the_end():
    cfg = _cfg(f'path={{type="waypoints", file="{SURVEY}"}}')
    path = cfg.scenario.controller.path
    plan = stock_mission(cfg)
    # a vessel 2 m beside the planned legs, sampled every 1 m of path
    gs = [float(k) for k in range(0, int(path.length) + 1)]
    pts = [path.evaluate(g) for g in gs]
    xs = [p.x - 2.0 * math.sin(p.psi) for p in pts]
    ys = [p.y + 2.0 * math.cos(p.psi) for p in pts]
    got = track_gamma(path, path.length, False, xs, ys)
    assert max(abs(a - b) for a, b in zip(got, gs, strict=True)) < 0.5
    rows = [{"t": float(k), "x": x, "y": y, "gamma": g}
            for k, (x, y, g) in enumerate(zip(xs, ys, got, strict=True))]
    assert completion(rows, plan) == (True, pytest.approx(rows[-1]["t"], abs=1.0))
    # stopping 20 m short of the end: not completed
    assert completion(rows[:-20], plan) == (False, None)


@pytest.mark.lockstep
def test_the_upload_client_answers_requests_and_finishes_on_the_ack():
    from sim.wire.mav import mavlink
    plan = stock_mission(_cfg())
    up = MissionUpload(plan.mission, 1, 1, timeout_s=1.0, retries=1)
    (count,) = up.start(0.0)
    assert count.get_type() == "MISSION_COUNT" and count.count == len(plan.mission.items)
    assert up.tick(0.5) == [] and up.tick(1.1)[0].get_type() == "MISSION_COUNT"
    for seq in range(len(plan.mission.items)):
        (item,) = up.handle(mavlink.MAVLink_mission_request_message(255, 190, seq, 0), 2.0)
        assert item.get_type() == "MISSION_ITEM_INT" and item.seq == seq
    up.handle(mavlink.MAVLink_mission_ack_message(255, 190, 0, 0), 2.1)
    assert up.state == "done"
    up2 = MissionUpload(plan.mission, 1, 1)
    up2.start(0.0)
    up2.handle(mavlink.MAVLink_mission_ack_message(255, 190, 4, 0), 0.1)  # NO_SPACE
    assert up2.state == "failed" and up2.result == 4


def _rover():
    return firmware_dir_or_skip("ardurover")


@pytest.mark.slow
def test_autopilot_completes_a_short_mission_in_a_cross_current(tmp_path):
    """Two waypoints 40 m apart across a 0.3 m/s current: stock ArduRover's AUTO flies it
    (the builtin motorboat at WP_SPEED 2) and the run's CSV, summary and tlog say so."""
    d = _rover()
    plan = tmp_path / "short.csv"
    a = geodesy.geodetic_from_ned(0.0, 0.0, *ORIGIN)
    b = geodesy.geodetic_from_ned(40.0, 0.0, *ORIGIN)
    plan.write_text(f"lat_deg,lon_deg\n{a[0]:.9f},{a[1]:.9f}\n{b[0]:.9f},{b[1]:.9f}\n")
    out, summ, tlog = tmp_path / "run.csv", tmp_path / "summary.json", tmp_path / "run.tlog"
    r = run_cli("sitl", LOOP6, "--autopilot", "ardurover", "--controller", "autopilot",
                "--ardupilot-dir", d, "--path-from", plan, "--speedup", 10,
                "--set", "speed.v0_m_s=2.0", "--set", "current.north_m_s=0.0",
                "--set", "current.east_m_s=0.3", "--set", "initial.x_m=0.0",
                "--set", "initial.psi_deg=0.0", "--duration", 40, "--out", out,
                "--summary", summ, "--log", tlog, timeout=300)
    assert r.returncode == 0, r.stderr[-3000:]
    s = json.loads(summ.read_text())
    assert s["controller"] == "autopilot" and s["mode"] == "sitl-ardurover-builtin"
    assert s["completed"] is True and 15.0 < s["t_complete_s"] < 40.0, s
    assert s["autopilot_parameters"]["WP_SPEED"] == 2.0
    with open(out) as fh:
        rows = list(csv.DictReader(fh))
    assert [float(x["t"]) for x in rows] == [float(k) for k in range(41)]
    # it went north along the leg, held within a few metres of it in the current
    assert float(rows[-1]["x"]) > 35.0
    assert max(abs(float(x["y"])) for x in rows) < 5.0
    assert tlog.stat().st_size > 10_000 and "completed at" in r.stdout


@pytest.mark.lockstep
def test_autopilot_needs_the_firmware_and_is_only_for_sitl(tmp_path, capsys, monkeypatch):
    r = main_in_process(["sitl", str(LOOP6), "--controller", "autopilot",
                         "--out", str(tmp_path / "r.csv")], capsys, monkeypatch)
    assert r.returncode == 2 and "needs --autopilot ardurover" in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1 and "Traceback" not in r.stderr
    r = main_in_process(["sim", str(LOOP6), "--controller", "autopilot"], capsys, monkeypatch)
    assert r.returncode == 2 and "invalid choice" in r.stderr  # not one of sim's controllers
    assert not (tmp_path / "r.csv").exists()


def _armed_for(tlog, seconds: float, deadline_s: float) -> bool:
    """True once the tlog holds the vehicle (system 1) armed for ``seconds`` of its own
    time (time_boot_ms or time_usec of its messages after its first armed HEARTBEAT); False
    at the deadline. Re-reads the growing file every half second."""
    import time

    from pymavlink import mavutil

    end = time.monotonic() + deadline_s
    while time.monotonic() < end:
        if tlog.exists():
            m = mavutil.mavlink_connection(str(tlog), robust_parsing=True)
            t_ms = armed_ms = None
            try:
                while (msg := m.recv_match()) is not None:
                    if msg.get_srcSystem() != 1:
                        continue
                    tb = getattr(msg, "time_boot_ms", None)
                    tu = getattr(msg, "time_usec", None)
                    t_ms = tb if tb else (tu // 1000 if tu else t_ms)
                    if msg.get_type() == "HEARTBEAT" and msg.base_mode & 128 and armed_ms is None:
                        armed_ms = t_ms
                    if armed_ms is not None and t_ms is not None \
                            and t_ms - armed_ms >= seconds * 1000:
                        return True
            finally:
                m.close()
        time.sleep(0.5)
    return False


@pytest.mark.slow
@pytest.mark.parametrize("controller", ["autopilot", "under"])
def test_a_firmware_run_interrupted_by_sigint_writes_the_partial_run(tmp_path, controller):
    """SIGINT to `vesselguide sitl --autopilot ardurover` (builtin motorboat) once the vehicle
    has been armed for 8 s of its time: the run stops, writes the rows flown (CSV and
    summary, "interrupted": true), says so in one line and exits 130 — for the stock
    navigation and for the bridge's own law."""
    import signal
    import subprocess

    from cli_helpers import vesselguide_cmd

    d = _rover()
    out, summ, tlog = tmp_path / "run.csv", tmp_path / "summary.json", tmp_path / "run.tlog"
    p = subprocess.Popen([*vesselguide_cmd(), "sitl", str(ROOT / "configs" /
                                                         "rover-motorboat-builtin.toml"),
                          "--autopilot", "ardurover", "--controller", controller,
                          "--ardupilot-dir", str(d), "--speedup", "5", "--out", str(out),
                          "--summary", str(summ), "--log", str(tlog)],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                         stdin=subprocess.DEVNULL)
    try:
        assert _armed_for(tlog, 8.0, 120.0), "the vehicle was not armed for 8 s within 120 s"
        p.send_signal(signal.SIGINT)
        stdout, stderr = p.communicate(timeout=60)
    finally:
        if p.poll() is None:
            p.kill()
            p.communicate()
    assert p.returncode == 130, stderr[-3000:]
    assert "Traceback" not in stderr
    assert "interrupted by SIGINT" in stderr and "partial run" in stderr
    s = json.loads(summ.read_text())
    assert s["interrupted"] is True and s["controller"] == controller
    with open(out) as fh:
        t = [float(r["t"]) for r in csv.DictReader(fh)]
    # the rows flown, from arming on the sample clock (the bridge's first state may come a
    # sample after arming): at least the 8 s seen, well short of the config's 600 s
    assert t[0] <= 1.0 and 8.0 <= t[-1] < 120.0, t[-3:]
    assert t == [t[0] + k for k in range(len(t))]
