import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from controller.model import CoriolisModel, DampingTerm, VesselModel, parse_term_name

vel = st.floats(-3.0, 3.0, allow_nan=False)


def test_term_names_parse_into_row_and_regressor():
    assert parse_term_name("X_|u|u") == (0, "|u|u")
    assert parse_term_name("Y_|r|v") == (1, "|r|v")
    assert parse_term_name("N_r") == (2, "r")


@pytest.mark.parametrize("bad", ["Z_u", "X_w", "Xu", "X_", "_u", "X_|u|"])
def test_unknown_term_names_are_rejected_with_the_accepted_forms(bad):
    with pytest.raises(ValueError, match="regressor one of"):
        DampingTerm(bad, -1.0, True)


def test_paper_regressor_matrix_matches_table_1(paper):
    u, v, r = 0.7, -0.4, 0.2
    Phi = paper.model.regressor_matrix(u, v, r)
    expected = np.array([
        [u, abs(u) * u, 0, 0, 0, 0],
        [0, 0, abs(r) * v, abs(v) * v, 0, 0],
        [0, 0, 0, 0, r, abs(r) * r],
    ])
    np.testing.assert_allclose(Phi, expected)
    assert paper.model.unknown_names == ("X_|u|u", "Y_|r|v", "Y_|v|v", "N_|r|r")
    assert [t.name for t in paper.model.known_terms] == ["X_u", "N_r"]


@given(u=vel, v=vel, r=vel)
def test_paper_damping_is_dissipative(paper, u, v, r):
    f = paper.model.damping_total(u, v, r)
    assert u * f[0] + v * f[1] + r * f[2] <= 1e-12


def test_literal_v_times_v_damping_is_not_dissipative():
    """The OCR's Y_vv v_r v_r pushes the hull the same way whatever the sign of v_r."""
    m = VesselModel(((1.0, 0, 0), (0, 1.0, 0), (0, 0, 1.0)),
                    (DampingTerm("Y_v*v", -121.2, True),))
    f_sway = m.damping_total(0.0, -1.0, 0.0)[1]
    assert f_sway < 0.0  # pushes towards −v while already moving at v = −1 m/s:
    assert -1.0 * f_sway > 0.0  # power v·f > 0, energy fed in


def _model(coriolis, M=((421.8, 0, 0), (0, 1008.1, 0), (0, 0, 690.5))):
    return VesselModel(M, (DampingTerm("X_u", -1.0, True),), CoriolisModel(coriolis))


@given(vel, vel, vel)
def test_fossen_coriolis_does_no_work_and_has_the_munk_moment(u, v, r):
    m = _model("fossen")
    c = m.coriolis_force(u, v, r)
    assert abs(u * c[0] + v * c[1] + r * c[2]) < 1e-9
    assert c[2] == pytest.approx((1008.1 - 421.8) * u * v, abs=1e-9)


@given(vel, vel, vel)
def test_paper_coriolis_is_the_matrix_of_section_5(u, v, r):
    c = _model("paper").coriolis_force(u, v, r)
    C = np.array([[0, -1008.1 * r, 0], [421.8 * r, 0, 0], [0, 0, 0]])
    np.testing.assert_allclose(c, C @ np.array([u, v, r]), atol=1e-9)


@pytest.mark.parametrize("M, msg", [
    (((1.0, 0, 0), (0, -1.0, 0), (0, 0, 1.0)), "positive definite"),
    (((1.0, 0.5, 0), (0, 1.0, 0), (0, 0, 1.0)), "symmetric"),
    (((1.0, 0, 0), (0, math.nan, 0), (0, 0, 1.0)), "finite"),
])
def test_invalid_mass_matrices_are_rejected(M, msg):
    with pytest.raises(ValueError, match=msg):
        _model("paper", M)


def test_mass_inverse_is_the_inverse():
    m = _model("paper", ((421.8, 0, 10.0), (0, 1008.1, 30.0), (10.0, 30.0, 690.5)))
    np.testing.assert_allclose(np.asarray(m.mass_matrix) @ np.asarray(m.mass_matrix_inverse),
                               np.eye(3), atol=1e-12)
