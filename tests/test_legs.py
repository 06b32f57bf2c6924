"""controller/legs.py: a mission as planned (straight legs, C² turns within the turn radius)."""

import math

import numpy as np
import pytest
from cli_helpers import ROOT

from benchmarks.mission_shape import distance_to_legs
from controller.legs import LegPath, PathError
from controller.spline import Waypoint, waypoint_path
from sim.wire.mission import MissionPathOptions, mission_path, read_mission_file

SURVEY = [(-60, -30), (60, -30), (60, 0), (-60, 0), (-60, 30), (60, 30)]
ORIGIN = (38.7369, -9.1427)


@pytest.fixture(scope="module")
def survey():
    """The shipped survey .plan: three 120 m legs 30 m apart (the issue's target)."""
    path, speed, notes = mission_path(read_mission_file(ROOT / "configs/missions/survey3.plan"),
                                      ORIGIN, MissionPathOptions())
    return path, speed


def test_survey_plan_follows_the_legs_away_from_the_corners(survey):
    path, _ = survey
    assert isinstance(path, LegPath) and not path.closed
    pts = list(path.points)
    assert np.allclose(pts, SURVEY, atol=1e-3)
    # the corners' turns take T = 12.5 m of each leg at the default radius 10 m
    assert path.turn_radii == (10.0,) * 4
    worst_straight = worst_far = 0.0
    for g0, g1 in path.straights:
        for g in np.linspace(g0, g1, 200):
            p = path.evaluate(float(g))
            worst_straight = max(worst_straight, distance_to_legs(p.x, p.y, pts))
    for g in np.linspace(0.0, path.length, 4001):
        p = path.evaluate(float(g))
        near_corner = min(math.hypot(p.x - a, p.y - b) for a, b in pts[1:-1])
        if near_corner > 15.0:
            worst_far = max(worst_far, distance_to_legs(p.x, p.y, pts))
        assert distance_to_legs(p.x, p.y, pts) < 3.5  # inside the corner, never beyond it
    assert worst_straight < 1e-9 and worst_far < 0.05
    # most of the path is the planned legs (the spline's 30 m bulge is gone)
    assert sum(g1 - g0 for g0, g1 in path.straights) > 0.75 * path.length
    assert path.evaluate(0.0)[:2] == pytest.approx(SURVEY[0], abs=1e-3)
    assert path.evaluate(path.length)[:2] == pytest.approx(SURVEY[-1], abs=1e-3)


@pytest.mark.parametrize("closed", [False, True])
def test_derivatives_curvature_and_arc_length(closed):
    pts = SURVEY if not closed else [(40, 0), (20, 35), (-20, 35), (-40, 0), (-20, -35), (0, -60)]
    path = LegPath(pts, closed, turn_radius_m=10.0, transition_m=5.0)
    h = 1e-5
    g = np.linspace(-10.0, path.length + 10.0, 1500)
    for gk in g:
        a, b, c = path.evaluate(gk - h), path.evaluate(gk + h), path.evaluate(gk)
        fd = [(b[i] - a[i]) / (2 * h) for i in range(9)]
        fd[2] = math.remainder(b.psi - a.psi, 2 * math.pi) / (2 * h)
        assert fd[:6] == pytest.approx([c.x_g, c.y_g, c.psi_g, c.x_gg, c.y_gg, c.psi_gg],
                                       abs=1e-6)
        assert math.hypot(c.x_g, c.y_g) == pytest.approx(1.0, abs=1e-12)  # γ = arc length
        assert abs(c.psi_g) <= 0.1 + 1e-12  # within the turn radius, 10 m
    # C²: curvature and its derivative continuous everywhere (fine grid, no jumps)
    gs = np.linspace(0.0, path.length, 50001)
    pp = np.array([path.evaluate(float(x)) for x in gs])
    step = gs[1] - gs[0]
    dk_max = np.max(np.abs(pp[:, 8]))
    assert np.max(np.hypot(np.diff(pp[:, 0]), np.diff(pp[:, 1]))) <= step * (1 + 1e-9)
    assert np.max(np.abs(np.diff(pp[:, 5]))) <= 1.01 * dk_max * step  # κ = ψ_dᵞ, no jump
    assert np.max(np.abs(np.diff(pp[:, 8]))) < 0.02 * dk_max          # κ′ = ψ_dᵞᵞ, no jump
    if closed:  # periodic: the lap joins itself
        a, b = path.evaluate(-1e-9), path.evaluate(path.length - 1e-9)
        assert a == pytest.approx(b, abs=1e-7)


def test_short_legs_shrink_the_turns_then_refuse():
    pts = [(0, 0), (50, 0), (50, 12), (0, 12)]  # 12 m between two 90° turns
    path = LegPath(pts, False, turn_radius_m=10.0, transition_m=5.0, min_radius_m=4.0)
    assert max(path.turn_radii) < 10.0 and min(path.turn_radii) >= 4.0
    for g in np.linspace(0, path.length, 2000):
        assert abs(path.evaluate(float(g)).psi_g) <= 1.0 / min(path.turn_radii) + 1e-9
    with pytest.raises(PathError, match="turn at waypoint 2 has radius .* minimum 8 m"):
        LegPath(pts, False, turn_radius_m=10.0, transition_m=5.0, min_radius_m=8.0)
    with pytest.raises(PathError, match="waypoint 2: the mission reverses"):
        LegPath([(0, 0), (50, 0), (10, 0)], False)


def test_open_legs_hold_at_the_last_waypoint():
    wps = [Waypoint(n, e) for n, e in SURVEY]
    path, speed = waypoint_path(wps, 1.0)
    assert speed.stop_at == pytest.approx(path.length)
    assert speed.evaluate(path.length)[0] == pytest.approx(0.0, abs=1e-12)
    assert speed.evaluate(path.length + 1.0)[0] < 0.0
    # past either end the path goes on along the first and last legs
    p = path.evaluate(path.length + 5.0)
    assert (p.x, p.y, p.psi) == pytest.approx((65.0, 30.0, 0.0), abs=1e-9)
    p = path.evaluate(-5.0)
    assert (p.x, p.y) == pytest.approx((-65.0, -30.0), abs=1e-9)
    # the spline stays available: it bulges off the legs where the legs do not
    spline, _ = waypoint_path(wps, 1.0, shape="spline")
    bulge = max(distance_to_legs(*spline.evaluate(float(g))[:2], SURVEY)
                for g in np.linspace(0, spline.length, 2000))
    assert bulge > 5.0
