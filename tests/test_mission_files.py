"""sim/wire/mission.py readers, mission → path, [path] type = "waypoints" and --path-from."""

import csv
import json
import math

import pytest
from cli_helpers import ROOT, run_cli

from controller.paths import nearest_gamma
from sim.config import ConfigError, load
from sim.wire import geodesy
from sim.wire.mission import (
    CMD_DO_CHANGE_SPEED,
    CMD_NAV_WAYPOINT,
    Mission,
    MissionError,
    MissionItem,
    MissionPathOptions,
    mission_path,
    read_csv,
    read_mission_file,
    read_plan,
    read_wpl,
    write_wpl,
)

MISSIONS = ROOT / "configs" / "missions"
LOOP6 = ROOT / "configs" / "loop6.toml"
PAPER = ROOT / "configs" / "paper.toml"
ORIGIN = (38.7369, -9.1427)
HEX = [(40, 0), (20, 35), (-20, 35), (-40, 0), (-20, -35), (20, -35)]


def _wp(seq, n, e):
    lat, lon = geodesy.geodetic_from_ned(n, e, *ORIGIN)
    return MissionItem(seq, CMD_NAV_WAYPOINT, 3, (0.0, 0.0, 0.0, 0.0), lat, lon, 0.0)


@pytest.mark.parametrize("name", ["loop6.plan", "loop6.waypoints", "loop6.csv"])
def test_the_three_shipped_files_give_the_same_loop(name):
    mission = read_mission_file(MISSIONS / name)
    # the spline passes through every waypoint
    path, speed, notes = mission_path(mission, ORIGIN, MissionPathOptions(shape="spline"))
    assert path.closed and notes == []
    assert len(path.waypoint_gamma) == 6
    for g, (n, e) in zip(path.waypoint_gamma, HEX, strict=True):
        p = path.evaluate(g)
        assert (p.x, p.y) == pytest.approx((n, e), abs=1e-3)
    # the legs (the default) turn inside each corner: γ of a waypoint is the path's point
    # nearest it, the middle of the turn, heading along the bisector of the two legs
    legs, speed_legs, _ = mission_path(mission, ORIGIN)
    assert legs.closed and len(legs.waypoint_gamma) == 6
    for k, (g, (n, e)) in enumerate(zip(legs.waypoint_gamma, legs.points, strict=True)):
        assert (n, e) == pytest.approx(HEX[k], abs=1e-3)
        p = legs.evaluate(g)
        assert 0.5 < math.hypot(p.x - n, p.y - e) < 5.0
        g_near = nearest_gamma(legs, n, e, g - 20.0, g + 20.0)
        assert g_near == pytest.approx(g, abs=1e-3)
        (pn, pe), (nn, ne) = legs.points[k - 1], legs.points[(k + 1) % 6]
        h_in, h_out = math.atan2(e - pe, n - pn), math.atan2(ne - e, nn - n)
        bisector = h_in + 0.5 * math.remainder(h_out - h_in, 2 * math.pi)
        assert math.remainder(p.psi - bisector, 2 * math.pi) == pytest.approx(0.0, abs=1e-9)
    # DO_CHANGE_SPEED 0.7 after the fourth waypoint: 0.5 before it, 0.7 after
    for pth, sp in ((path, speed), (legs, speed_legs)):
        g4 = pth.waypoint_gamma[3]
        assert sp.evaluate(g4 - 1.0)[0] == pytest.approx(0.5)
        assert sp.evaluate(g4 + 10.0)[0] == pytest.approx(0.7)


def test_plan_reader_fields():
    m = read_plan(MISSIONS / "loop6.plan")
    assert not m.home_item
    cmds = [it.command for it in m.items]
    assert cmds == [CMD_DO_CHANGE_SPEED, 16, 16, 16, 16, CMD_DO_CHANGE_SPEED, 16, 16, 16]
    assert [it.seq for it in m.items] == list(range(9))
    assert m.items[1].x == pytest.approx(geodesy.geodetic_from_ned(40, 0, *ORIGIN)[0], abs=1e-8)


def test_wpl_reader_skips_home(tmp_path):
    m = read_wpl(MISSIONS / "loop6.waypoints")
    assert m.home_item and m.items[0].seq == 0
    # a home far away does not become a waypoint
    f = tmp_path / "far_home.waypoints"
    write_wpl(f, read_plan(MISSIONS / "loop6.plan"), (38.8, -9.2))
    path, _, _ = mission_path(read_wpl(f), ORIGIN)
    assert path.points[0] == pytest.approx((40.0, 0.0), abs=1e-3)


def test_unsupported_items_are_listed_and_skipped():
    items = [_wp(0, *HEX[0]), MissionItem(1, 19, 3, (30, 0, 0, 0), 0, 0, 0),  # LOITER_TIME
             _wp(2, *HEX[1]), _wp(3, *HEX[2]), MissionItem(4, 20, 2),  # RTL
             MissionItem(5, CMD_NAV_WAYPOINT, 8, x=1.0, y=2.0)]  # an unsupported frame
    path, _, notes = mission_path(Mission(items, source="m"), ORIGIN)
    assert len(path.waypoint_gamma) == 3 and not path.closed
    assert len(notes) == 1
    assert "item 1 (NAV_LOITER_TIME)" in notes[0] and "item 4 (NAV_RETURN_TO_LAUNCH)" in notes[0]
    assert "item 5 (NAV_WAYPOINT in frame 8)" in notes[0]


def test_local_ned_waypoints_are_used_as_they_are():
    items = [MissionItem(k, CMD_NAV_WAYPOINT, 1, x=n, y=e) for k, (n, e) in
             enumerate([(0, 0), (20, 0), (40, 10)])]
    path, _, _ = mission_path(Mission(items), ORIGIN)
    assert (path.evaluate(path.length).x, path.evaluate(path.length).y) == pytest.approx(
        (40, 10))


@pytest.mark.parametrize("items, message", [
    ([], "at least two usable waypoints"),
    ([MissionItem(0, 20)], "at least two usable waypoints"),
    ([_wp(0, 0, 0), _wp(1, 0, 0.1), _wp(2, 30, 0)], "duplicate"),
    ([_wp(0, 0, 0), _wp(1, 5000, 0)], "beyond the range limit"),
    ([_wp(0, 0, 0), _wp(1, 8, 0), _wp(2, 8, 8), _wp(3, 0, 0)], "tighter than the minimum"),
    ([_wp(0, 0, 0), MissionItem(1, CMD_DO_CHANGE_SPEED, 2, (1, 0.0, -1, 0)), _wp(2, 30, 0)],
     "must be positive"),
])
def test_bad_missions_give_one_line(items, message):
    with pytest.raises(MissionError, match=message) as exc:
        mission_path(Mission(items, source="up"), ORIGIN)
    assert str(exc.value).startswith("up: ") and "\n" not in str(exc.value)


def test_plan_refuses_complex_items_and_bad_files(tmp_path):
    plan = json.loads((MISSIONS / "loop6.plan").read_text())
    plan["mission"]["items"].append({"type": "ComplexItem", "complexItemType": "survey"})
    f = tmp_path / "survey.plan"
    f.write_text(json.dumps(plan))
    with pytest.raises(MissionError, match=r"items\[9\]: survey is a complex item"):
        read_plan(f)
    f.write_text("{not json")
    with pytest.raises(MissionError, match="not a QGroundControl plan"):
        read_plan(f)
    f.write_text(json.dumps({"fileType": "Plan", "mission": {}}))
    with pytest.raises(MissionError, match="mission.items"):
        read_plan(f)
    with pytest.raises(MissionError, match="unknown mission file type"):
        read_mission_file(tmp_path / "x.kml")
    with pytest.raises(MissionError, match="cannot read"):
        read_mission_file(tmp_path / "missing.plan")


def test_csv_reader(tmp_path):
    f = tmp_path / "m.csv"
    f.write_text("lat,lon,speed\n38.7373,-9.1427\n38.7377,-9.1423,0.8\n\n# comment\n"
                 "38.7380,-9.1418\n")
    m = read_csv(f)
    assert [it.command for it in m.items] == [16, 16, CMD_DO_CHANGE_SPEED, 16]
    f.write_text("38.7373,-9.1427\n38.7377,abc\n")
    with pytest.raises(MissionError, match="line 2: not numbers"):
        read_csv(f)
    f.write_text("38.7373\n")
    with pytest.raises(MissionError, match="expected lat,lon"):
        read_csv(f)


def test_config_with_a_waypoint_path():
    cfg = load(LOOP6)
    ctrl = cfg.scenario.controller
    # six legs of 40.3 m, 60° turns of radius 10 m between them
    assert ctrl.path.closed and ctrl.path.length == pytest.approx(234.50, abs=0.01)
    assert ctrl.path.turn_radii == (10.0,) * 6
    r20 = load(LOOP6, overrides=["path.turn_radius_m=20.0"]).scenario.controller.path
    assert r20.length == pytest.approx(227.76, abs=0.01) and r20.turn_radii == (20.0,) * 6
    assert cfg.scenario.initial_controller_state.gamma_dot == pytest.approx(0.5)
    spline = load(LOOP6, overrides=['path.shape="spline"']).scenario.controller.path
    assert spline.closed and spline.length == pytest.approx(252.6, abs=0.1)


@pytest.mark.parametrize("override, message", [
    ('path.file="missions/missing.plan"', "path.file: .*cannot read"),
    ("path.min_turn_radius_m=100.0", "path.file: .*turn radius 10 m is below the minimum 100"),
    (('path.shape="spline"', "path.min_turn_radius_m=100.0"),
     "path.file: .*tighter than the minimum 100 m"),
    ("path.max_range_m=30.0", "beyond the range limit 30 m"),
    ("path.bogus=1", "path.bogus: unknown key"),
    ('path.shape="bezier"', "path.shape: must be one of legs, spline"),
    ("path.turn_radius_m=-3", "path.turn_radius_m: must be positive"),
    ("path.turn_radius_m=6", "path.file: .*turn radius 6 m is below the minimum 10 m"),
    (("path.turn_radius_m=100", "path.min_turn_radius_m=40"),
     "path.file: .*turn at item 1 has radius .* minimum 40 m"),
])
def test_config_errors_name_the_key(override, message):
    with pytest.raises(ConfigError, match=message):
        load(LOOP6, overrides=[override] if isinstance(override, str) else list(override))


def test_config_needs_an_origin(tmp_path):
    text = LOOP6.read_text()
    a = text.index("[origin]")
    b = text.index("[path]")
    f = tmp_path / "no_origin.toml"
    f.write_text(text[:a] + text[b:].replace("missions/loop6.plan",
                                             str(MISSIONS / "loop6.plan")))
    with pytest.raises(ConfigError, match=r"needs \[origin\]"):
        load(f)


@pytest.mark.slow
def test_sim_path_from_file_follows_the_mission(tmp_path):
    out = tmp_path / "run.csv"
    r = run_cli("sim", PAPER, "--path-from", MISSIONS / "loop6.csv", "--duration", "20",
                "--out", out, "--summary", tmp_path / "s.json", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    rows = list(csv.DictReader(out.open()))
    path, _, _ = mission_path(read_csv(MISSIONS / "loop6.csv"), ORIGIN)
    for row in rows:
        p = path.evaluate(float(row["gamma"]))
        assert (float(row["x_d"]), float(row["y_d"])) == pytest.approx((p.x, p.y), abs=1e-6)


@pytest.mark.parametrize("args, message", [
    (["sim", PAPER, "--path-from", "missing.plan"], "no such mission file"),
    (["sim", PAPER, "--path-from", "mission"], "needs a vehicle"),
])
def test_path_from_errors_exit_2(args, message, tmp_path):
    r = run_cli(*args, cwd=tmp_path)
    assert r.returncode == 2 and message in r.stderr and "Traceback" not in r.stderr


def test_path_from_a_bad_mission_exits_2(tmp_path):
    f = tmp_path / "bad.csv"
    f.write_text("38.7369,-9.1427\n")
    r = run_cli("sim", PAPER, "--path-from", f, cwd=tmp_path)
    assert r.returncode == 2 and "at least two usable waypoints" in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1


@pytest.mark.slow
def test_paper_convergence_on_the_loop_mission():
    """The paper's vessel and current on the six-waypoint loop: converges, last lap small."""
    from sim.runner import Mode, run

    sc = load(LOOP6).scenario
    res = run(sc, mode=Mode.SAMPLED, duration_s=1200.0, sample_period_s=1.0)
    rows = res.rows
    L = sc.controller.path.length
    g_end = rows[-1]["gamma"]
    lap = [r["pos_err"] for r in rows if r["gamma"] >= g_end - L]
    rms = math.sqrt(sum(e * e for e in lap) / len(lap))
    assert g_end - rows[0]["gamma"] > 2 * L  # more than two laps
    assert rms < 0.05
    vc = (rows[-1]["vc_hat_n"], rows[-1]["vc_hat_e"])
    assert vc == pytest.approx(sc.current_ned, abs=0.01)
