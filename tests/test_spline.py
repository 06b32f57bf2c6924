"""controller/spline.py: the spline waypoint path (quintic, ≈ arc length), its speed assignment."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from controller.spline import (
    MissionSpeed,
    PathError,
    PathLimits,
    Waypoint,
)
from controller.spline import waypoint_path as _waypoint_path


def waypoint_path(*args, **kwargs):
    """The spline shape (the default for missions is the legs, tests/test_legs.py)."""
    return _waypoint_path(*args, shape="spline", **kwargs)


HEX = [(40, 0), (20, 35), (-20, 35), (-40, 0), (-20, -35), (20, -35), (40, 0)]
OPEN = [(0, 0), (50, 10), (80, 60), (60, 110), (90, 150)]


def _wps(pts, speeds=None):
    speeds = speeds or [None] * len(pts)
    return [Waypoint(n, e, v) for (n, e), v in zip(pts, speeds, strict=True)]


@pytest.fixture(scope="module")
def loop():
    return waypoint_path(_wps(HEX, [None, None, None, 0.7, None, None, None]), 0.5)


@pytest.fixture(scope="module")
def open_path():
    return waypoint_path(_wps(OPEN), 0.6)


def _cd(f, g, h=1e-4):
    return (f(g + h) - f(g - h)) / (2 * h)


def _check_derivatives(path, g):
    ev = path.evaluate
    p = ev(g)
    tol = dict(rel=1e-5, abs=1e-6)
    assert p.x_g == pytest.approx(_cd(lambda s: ev(s).x, g), **tol)
    assert p.y_g == pytest.approx(_cd(lambda s: ev(s).y, g), **tol)
    assert p.x_gg == pytest.approx(_cd(lambda s: ev(s).x_g, g), **tol)
    assert p.y_gg == pytest.approx(_cd(lambda s: ev(s).y_g, g), **tol)
    unwrapped = lambda s: p.psi + math.remainder(ev(s).psi - p.psi, 2 * math.pi)  # noqa: E731
    assert p.psi_g == pytest.approx(_cd(unwrapped, g), **tol)
    assert p.psi_gg == pytest.approx(_cd(lambda s: ev(s).psi_g, g), **tol)


@given(frac=st.floats(-0.3, 2.3))
@settings(max_examples=80, deadline=None)
def test_loop_derivatives_match_finite_differences(loop, frac):
    path, _ = loop
    _check_derivatives(path, frac * path.length)


@given(frac=st.floats(-0.3, 1.3))
@settings(max_examples=80, deadline=None)
def test_open_path_derivatives_match_finite_differences(open_path, frac):
    path, _ = open_path
    _check_derivatives(path, frac * path.length)


@pytest.mark.parametrize("which", ["loop", "open_path"])
def test_continuous_up_to_psi_gg_at_every_joint(which, request):
    """Position, 1st and 2nd derivatives (and the heading's, which need the 3rd) agree
    on both sides of every knot, of the lap's closing point and of the open path's ends."""
    path, _ = request.getfixturevalue(which)
    joints = list(path._breaks)
    eps = 1e-7
    for g in joints:
        a, b = path.evaluate(g - eps), path.evaluate(g + eps)
        for f in ("x", "y", "x_g", "y_g", "x_gg", "y_gg", "psi_g", "psi_gg"):
            assert getattr(a, f) == pytest.approx(getattr(b, f), abs=1e-5), (g, f)
        assert math.remainder(a.psi - b.psi, 2 * math.pi) == pytest.approx(0.0, abs=1e-5)


def test_passes_through_every_waypoint_at_its_arc_length(loop, open_path):
    for (path, _), pts in ((loop, HEX[:-1]), (open_path, OPEN)):
        assert len(path.waypoint_gamma) == len(pts)
        for g, (n, e) in zip(path.waypoint_gamma, pts, strict=True):
            p = path.evaluate(g)
            assert (p.x, p.y) == pytest.approx((n, e), abs=1e-9)
    path, _ = loop
    p0, pL = path.evaluate(0.0), path.evaluate(path.length)
    assert (p0.x, p0.y) == pytest.approx((pL.x, pL.y), abs=1e-9)


def test_parameter_is_arc_length(loop, open_path):
    for path, _ in (loop, open_path):
        lo, hi = path.speed_range(20000)
        assert 1 - 1e-3 < lo <= hi < 1 + 1e-3
        # and the polyline of a dense sample is as long as γ says
        g = np.linspace(0.0, path.length, 20001)
        xy = np.array([(path.evaluate(float(s)).x, path.evaluate(float(s)).y) for s in g])
        assert np.hypot(*np.diff(xy, axis=0).T).sum() == pytest.approx(path.length, rel=1e-6)


def test_closed_iff_the_mission_ends_on_its_start(loop, open_path):
    assert loop[0].closed and not open_path[0].closed
    path, _ = loop
    for g in (3.0, 100.0):
        a, b = path.evaluate(g), path.evaluate(g + 2 * path.length)
        assert (a.x, a.y, a.psi) == pytest.approx((b.x, b.y, b.psi), abs=1e-9)


def test_open_path_continues_straight_past_its_ends(open_path):
    path, _ = open_path
    end = path.evaluate(path.length)
    for d in (1.0, 10.0):
        p = path.evaluate(path.length + d)
        assert (p.x, p.y) == pytest.approx((end.x + d * end.x_g, end.y + d * end.y_g))
        assert p.psi_g == 0.0 and p.psi_gg == 0.0


def test_speed_assignment_blends_changes_and_is_periodic_on_a_loop(loop):
    path, speed = loop
    assert speed.evaluate(1.0)[0] == pytest.approx(0.5)
    g4 = path.waypoint_gamma[3]
    assert speed.evaluate(g4 - 0.1)[0] == pytest.approx(0.5)
    assert speed.evaluate(g4 + speed.blend_m + 0.1)[0] == pytest.approx(0.7)
    # back to the lap's initial speed when closing the lap, continuously
    assert speed.evaluate(path.length - 1e-9)[0] == pytest.approx(0.5, abs=1e-6)
    for g in np.linspace(-10, 2 * path.length, 997):
        v, dv = speed.evaluate(float(g))
        assert 0.5 - 1e-12 <= v <= 0.7 + 1e-12
        assert dv == pytest.approx(_cd(lambda s: speed.evaluate(s)[0], float(g)), abs=1e-6)


def test_open_path_speed_stops_at_the_last_point(open_path):
    path, speed = open_path
    assert speed.evaluate(0.0)[0] == pytest.approx(0.6)
    assert speed.evaluate(path.length)[0] == 0.0
    assert speed.evaluate(path.length + 1.0)[0] < 0.0  # pulled back: γ settles at the end
    for g in np.linspace(0, path.length + 5, 301):
        assert speed.evaluate(float(g))[1] == pytest.approx(
            _cd(lambda s: speed.evaluate(s)[0], float(g)), abs=1e-6)


@pytest.mark.parametrize("pts, limits, message", [
    ([(0, 0)], PathLimits(), "at least two usable waypoints"),
    ([], PathLimits(), "at least two usable waypoints"),
    ([(0, 0), (10, 0), (10.1, 0.1), (30, 5)], PathLimits(), "duplicate"),
    ([(0, 0), (30, 0), (30, 30), (0, 0)], PathLimits(min_turn_radius_m=20.0), "tighter"),
    ([(0, 0), (300, 0), (300, 3000)], PathLimits(), "beyond the range limit"),
    ([(0, 0), (50, 0), (0, 0)], PathLimits(), "at least three distinct"),
    ([(0, 0), (math.nan, 0)], PathLimits(), "not finite"),
])
def test_bad_missions_are_refused_with_one_line(pts, limits, message):
    with pytest.raises(PathError, match=message) as exc:
        waypoint_path(_wps(pts), 0.5, limits)
    assert "\n" not in str(exc.value)


def test_a_tight_turn_is_refused_but_a_gentle_one_accepted():
    pts = [(0, 0), (30, 0), (30, 30), (0, 30), (0, 0)]
    with pytest.raises(PathError, match="turn near"):
        waypoint_path(_wps(pts), 0.5, PathLimits(min_turn_radius_m=25.0))
    path, _ = waypoint_path(_wps(pts), 0.5, PathLimits(min_turn_radius_m=18.0))
    assert 1.0 / path.sample()[:, 2].max() >= 18.0


def test_bad_speeds_are_refused():
    with pytest.raises(PathError, match="default speed"):
        waypoint_path(_wps(OPEN), 0.0)
    with pytest.raises(PathError, match="speed must be positive"):
        waypoint_path(_wps(OPEN, [None, -1.0, None, None, None]), 0.5)


def test_mission_speed_without_changes_is_constant():
    s = MissionSpeed(0.8)
    assert s.evaluate(123.0) == (0.8, 0.0)
