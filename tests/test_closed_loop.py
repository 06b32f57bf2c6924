"""The paper's Sec. 5 example, closed loop: the Lyapunov oracle (22)/(25) and Theorem 1."""

from dataclasses import replace

import numpy as np
import pytest

from controller.adaptive import AdaptivePathFollower
from sim.runner import Mode, run


def _col(res, name):
    return np.array([r[name] for r in res.rows])


@pytest.mark.slow
def test_V4_never_increases_along_the_continuous_closed_loop(continuous_run):
    V4 = _col(continuous_run, "V4")
    assert len(V4) == 601  # every second over 600 s
    # Only integration round-off may show as an increase (rtol 1e-10 on states ~1e2).
    assert np.max(np.diff(V4)) <= 1e-9 * V4[0]
    assert V4[-1] < 1e-2 * V4[0]


def test_V4_decrease_equals_the_integral_of_25(continuous_run):
    """V4(0) − V4(T) = ∫ (z1ᵀK1z1 + z2ᵀK2z2 + ζ²/β) dt."""
    V4 = _col(continuous_run, "V4")
    dissipated = continuous_run.dissipation[-1]
    assert V4[0] - V4[-1] == pytest.approx(dissipated, rel=1e-2)
    # and at every sample, not only the end
    drop = V4[0] - V4
    np.testing.assert_allclose(drop[10:], np.array(continuous_run.dissipation)[10:],
                               rtol=1e-2)


class _FlippedAdaptation(AdaptivePathFollower):
    """A deliberately wrong controller: the sign of (24a) or (24b) slipped."""

    flip = slice(0, 0)

    def evaluate(self, x, meas, adapt=True):
        ev = super().evaluate(x, meas, adapt)
        sd = list(ev.state_dot)
        sd[self.flip] = [-v for v in sd[self.flip]]
        return ev._replace(state_dot=tuple(sd))


@pytest.mark.parametrize("law, flip", [("24a", slice(2, 4)), ("24b", slice(4, None))])
def test_the_V4_check_catches_a_sign_slip(paper, law, flip):
    c = paper.controller
    slip = type(f"Slip{law}", (_FlippedAdaptation,), {"flip": flip})(
        c.model, c.path, c.speed, c.gains)
    res = run(replace(paper, controller=slip), mode=Mode.CONTINUOUS, duration_s=120.0)
    assert np.max(np.diff(_col(res, "V4"))) > 1.0


@pytest.mark.slow
@pytest.mark.parametrize("mode", ["continuous", "sampled"])
def test_paper_example_converges(mode, continuous_run, sampled_run, paper):
    """Theorem 1: path error → 0, v̂_c → v_c, φ̂ bounded (not necessarily → φ_u)."""
    res = continuous_run if mode == "continuous" else sampled_run
    t = _col(res, "t")
    late = t >= 500.0
    assert np.max(_col(res, "pos_err")[late]) < 0.05
    assert np.max(np.abs(_col(res, "heading_err")[late])) < np.radians(1.0)
    assert np.max(np.abs(_col(res, "zeta")[late])) < 0.01
    vc_err = np.hypot(_col(res, "vc_hat_n") - paper.current_ned[0],
                      _col(res, "vc_hat_e") - paper.current_ned[1])
    assert np.max(vc_err[late]) < 0.01
    assert vc_err[0] == pytest.approx(0.3 * np.hypot(1.0, 1.0))
    # Bounded as V4 (22) bounds them: ½ φ̃_j²/Γ_j ≤ V4(0) (5 % slack for the sampled loop).
    V0 = res.rows[0]["V4"]
    g = paper.controller.gains
    for name, true, Gj in zip(paper.model.unknown_names, paper.phi_u_true, g.Gamma,
                              strict=True):
        phi = _col(res, f"phi_hat_{name}")
        assert np.all(np.isfinite(phi))
        assert np.max(np.abs(phi - true)) <= np.sqrt(2.0 * Gj * V0 * 1.05), name
    assert np.max(vc_err) <= np.sqrt(2.0 * max(g.Sigma1) * V0 * 1.05)


@pytest.mark.slow
def test_without_current_adaptation_a_30pct_wrong_current_leaves_a_large_error(paper,
                                                                               sampled_run):
    ctrl = replace(paper.controller, gains=replace(paper.controller.gains, Sigma1=(0.0, 0.0)))
    res = run(replace(paper, controller=ctrl), mode=Mode.SAMPLED)
    late = _col(res, "t") >= 500.0
    stuck = _col(res, "pos_err")[late]
    adaptive = _col(sampled_run, "pos_err")[late]
    assert np.all(_col(res, "vc_hat_n") == 0.7)  # the estimate really is held
    assert np.min(stuck) > 1.0          # metres off the path, for good
    assert np.min(stuck) > 50 * np.max(adaptive)


@pytest.mark.slow
def test_sampled_loop_approaches_the_continuous_one_as_the_rate_rises(paper, continuous_run):
    """Zero-order hold costs O(dt): the deviation from the reference halves with dt."""
    ref = np.c_[_col(continuous_run, "x"), _col(continuous_run, "y")]
    dev = {}
    for hz in (10.0, 20.0, 50.0):
        res = run(replace(paper, control_rate_hz=hz), mode=Mode.SAMPLED)
        xy = np.c_[_col(res, "x"), _col(res, "y")]
        dev[hz] = float(np.max(np.hypot(*(xy - ref).T)))
    assert dev[10.0] > dev[20.0] > dev[50.0]
    assert dev[10.0] / dev[20.0] == pytest.approx(2.0, rel=0.25)
    assert dev[50.0] < 0.02


def test_same_scenario_gives_the_same_trajectory(paper, sampled_run):
    again = run(paper, mode=Mode.SAMPLED, duration_s=60.0)
    assert again.rows == sampled_run.rows[:61]
