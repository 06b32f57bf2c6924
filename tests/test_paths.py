import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from controller.paths import (
    Circle,
    ConstantSpeed,
    LemniscateBernoulli,
    LemniscateGerono,
    SinusoidalSpeed,
    StraightLine,
    nearest_gamma,
    wrap_angle,
)

PATHS = {
    "bernoulli": LemniscateBernoulli(40.0),
    "gerono": LemniscateGerono(40.0, 5.0, -3.0),
    "circle_cw": Circle(30.0, 2.0, 1.0, clockwise=True),
    "circle_ccw": Circle(30.0, clockwise=False, heading_offset_rad=0.3),
    "line": StraightLine(1.0, 2.0, math.radians(30.0), heading_offset_rad=-0.5),
    "bernoulli_offset": LemniscateBernoulli(25.0, heading_offset_rad=math.radians(170.0)),
}
H = 1e-4


def _cd(f, g, h=H):
    return (f(g + h) - f(g - h)) / (2 * h)


@pytest.mark.parametrize("name", sorted(PATHS))
@given(gamma=st.floats(-300.0, 300.0, allow_nan=False))
@settings(max_examples=60)
def test_path_derivatives_match_finite_differences(name, gamma):
    path = PATHS[name]
    p = path.evaluate(gamma)
    ev = path.evaluate
    tol = dict(rel=1e-5, abs=1e-6)
    assert p.x_g == pytest.approx(_cd(lambda g: ev(g).x, gamma), **tol)
    assert p.y_g == pytest.approx(_cd(lambda g: ev(g).y, gamma), **tol)
    assert p.x_gg == pytest.approx(_cd(lambda g: ev(g).x_g, gamma), **tol)
    assert p.y_gg == pytest.approx(_cd(lambda g: ev(g).y_g, gamma), **tol)
    dpsi = wrap_angle(ev(gamma + H).psi - ev(gamma - H).psi) / (2 * H)
    assert p.psi_g == pytest.approx(dpsi, **tol)
    assert p.psi_gg == pytest.approx(_cd(lambda g: ev(g).psi_g, gamma), **tol)


@pytest.mark.parametrize("name", sorted(PATHS))
def test_heading_is_the_tangent_plus_offset(name):
    path = PATHS[name]
    for gamma in (0.0, 7.3, 55.0, -120.0):
        p = path.evaluate(gamma)
        off = getattr(path, "heading_offset_rad", 0.0)
        assert wrap_angle(p.psi - math.atan2(p.y_g, p.x_g) - off) == pytest.approx(0.0, abs=1e-12)


def test_bernoulli_starts_where_the_paper_example_expects():
    p = LemniscateBernoulli(40.0).evaluate(0.0)
    assert (p.x, p.y) == pytest.approx((40.0, 0.0))
    assert p.psi == pytest.approx(math.pi / 2)
    assert math.hypot(p.x_g, p.y_g) == pytest.approx(1.0)


@pytest.mark.parametrize("name", ["bernoulli", "gerono", "bernoulli_offset"])
def test_heading_has_no_jumps_along_two_whole_lemniscates(name):
    """Wrapped differences between neighbouring samples are as small as ψ_dᵞ allows."""
    path = PATHS[name]
    a = path.a_m
    n, span = 20000, 4 * math.pi * a
    step = span / n
    prev = path.evaluate(0.0)
    worst = 0.0
    for i in range(1, n + 1):
        p = path.evaluate(i * step)
        jump = abs(wrap_angle(p.psi - prev.psi))
        bound = max(abs(p.psi_g), abs(prev.psi_g)) * step * 1.05 + 1e-12
        assert jump <= bound, f"heading jumps by {jump} rad at gamma={i * step}"
        worst = max(worst, jump)
        prev = p
    assert worst < 0.05


def test_controller_heading_error_ignores_whole_turns(paper):
    """A vessel on the path whose yaw is the tangent plus 2π has zero heading error."""
    from controller.adaptive import Measurement
    ctrl = paper.controller
    x = paper.initial_controller_state.as_tuple()
    p = ctrl.path.evaluate(x[0])
    for k in (-2, -1, 1, 3):
        d = ctrl.evaluate(x, Measurement((p.x, p.y, p.psi + 2 * math.pi * k),
                                         (0.5, 0.0, 0.0))).diagnostics
        assert d.heading_err_rad == pytest.approx(0.0, abs=1e-9)
        assert d.pos_err_m == pytest.approx(0.0, abs=1e-12)


@given(gamma=st.floats(-500.0, 500.0, allow_nan=False))
def test_speed_assignment_derivative(gamma):
    s = SinusoidalSpeed(0.5, -0.2, 0.05)
    vd, vdg = s.evaluate(gamma)
    assert vd == pytest.approx(0.5 - 0.2 * math.sin(2 * gamma / 40.0))
    assert vdg == pytest.approx(_cd(lambda g: s.evaluate(g)[0], gamma), rel=1e-6, abs=1e-9)
    assert ConstantSpeed(1.2).evaluate(gamma) == (1.2, 0.0)


def test_nearest_gamma_finds_the_closest_point_of_a_circle():
    c = Circle(30.0)
    # The point due east of the centre, 5 m outside, is a quarter turn along (clockwise).
    g = nearest_gamma(c, 0.0, 35.0, 0.0, 2 * math.pi * 30.0)
    assert g == pytest.approx(30.0 * math.pi / 2, abs=1e-6)


def test_lemniscate_bernoulli_is_its_generic_form_bit_for_bit():
    """LemniscateBernoulli.evaluate (written out, the products of a formed once) against
    the generic form it came from: _quotient_derivatives and _heading_point, with every
    product of a formed in place (issue 24: the controller's hot path)."""
    import random
    import struct

    from controller.paths import _heading_point, _quotient_derivatives

    def generic(p, gamma):
        a = p.a_m
        th = gamma / a
        s, c = math.sin(th), math.cos(th)
        s2, c2 = 2.0 * s * c, c * c - s * s
        Dd = (1.0 + s * s, s2, 2.0 * c2, -4.0 * s2)
        x0, x1, x2, x3 = _quotient_derivatives((a * c, -a * s, -a * c, a * s), Dd)
        y0, y1, y2, y3 = _quotient_derivatives(
            (0.5 * a * s2, a * c2, -2.0 * a * s2, -4.0 * a * c2), Dd)
        k1, k2, k3 = 1.0 / a, 1.0 / (a * a), 1.0 / (a * a * a)
        return _heading_point(x0 + p.center_north_m, y0 + p.center_east_m, x1 * k1, y1 * k1,
                              x2 * k2, y2 * k2, x3 * k3, y3 * k3, p.heading_offset_rad)

    rng = random.Random(24)
    for p in (LemniscateBernoulli(40.0), LemniscateBernoulli(25.0, 3.0, -2.0, math.radians(170)),
              LemniscateBernoulli(1e-3, heading_offset_rad=0.1), LemniscateBernoulli(123456.789)):
        for _ in range(5000):
            g = rng.choice([rng.uniform(-1e3, 1e3), rng.uniform(-1e8, 1e8), 0.0, -0.0])
            assert struct.pack("9d", *p.evaluate(g)) == struct.pack("9d", *generic(p, g)), g
