"""Error feedback of the setpoint's quantisation (bridge/core/control.py feedback_quantise):
the pulses average to the command, where rounding holds an error for as long as the
command changes slowly; the bridge sends it only when configured."""

import math
from pathlib import Path

import pytest
from hypothesis import given
from hypothesis import strategies as st
from mavwire import Wire, heartbeat, telemetry

from bridge.core.bridge import BridgeCore, BridgeSettings
from bridge.core.control import feedback_quantise
from bridge.core.settings import bridge_settings
from sim.config import load
from sim.wire.codecs import RcMapping

Q = 1.0 / 400
ROOT = Path(__file__).resolve().parent.parent

axis = st.floats(-1.0, 1.0, allow_nan=False)


@given(st.lists(st.tuples(axis, axis, axis), min_size=1, max_size=200))
def test_sent_commands_are_quanta_in_range_and_their_sum_tracks_the_commands(cmds):
    r = (0.0, 0.0, 0.0)
    total_sent = [0.0] * 3
    total_want = [0.0] * 3
    for n in cmds:
        sent, r = feedback_quantise(n, r, Q)
        for i in range(3):
            assert -1.0 <= sent[i] <= 1.0
            assert abs(sent[i] / Q - round(sent[i] / Q)) < 1e-9
            assert abs(r[i]) <= Q + 1e-12
            total_sent[i] += sent[i]
            total_want[i] += n[i]
    inside = all(abs(a) <= 1.0 - Q for n in cmds for a in n)
    if inside:  # no clipping: the sums never drift apart by more than one quantum
        assert all(abs(a - b) <= Q + 1e-9 for a, b in zip(total_sent, total_want, strict=True))


def test_a_constant_command_between_quanta_averages_out_where_rounding_does_not():
    n = (0.3 * Q, 123.3 * Q, -7.7 * Q)
    r = (0.0, 0.0, 0.0)
    sent = []
    for _ in range(100):
        s, r = feedback_quantise(n, r, Q)
        sent.append(s)
    for i in range(3):
        mean = sum(s[i] for s in sent) / len(sent)
        assert abs(mean - n[i]) < 0.02 * Q                          # error feedback
        assert abs(round(n[i] / Q) * Q - n[i]) >= 0.29 * Q          # plain rounding


def test_float_encoders_are_passed_through():
    assert feedback_quantise((0.1234567, -0.5, 1.0), (0.0, 0.0, 0.0), 0.0) == \
        ((0.1234567, -0.5, 1.0), (0.0, 0.0, 0.0))


def test_the_ardusub_bundled_config_turns_it_on_and_the_default_is_off():
    cfg = load(ROOT / "configs" / "ardusub-bundled.toml")
    assert bridge_settings(cfg).error_feedback is True
    assert BridgeSettings().error_feedback is False
    assert bridge_settings(load(ROOT / "configs" / "paper.toml")).error_feedback is False


@pytest.mark.parametrize("feedback", [False, True])
def test_the_bridge_rc_pulses_average_to_the_commanded_force(paper, feedback):
    """A held state, the same command every step: with error feedback the RC pulses
    average to the controller's τ; rounded, the error is the rounding of that τ."""
    rc = RcMapping(surge_channel=5, sway_channel=6, yaw_channel=4, range_us=400)
    core = BridgeCore(paper.controller, paper.initial_controller_state,
                      BridgeSettings(encoder="rc_override", rc=rc, error_feedback=feedback),
                      paper.model.tau_max, paper.control_rate_hz)
    veh = Wire(1, 1)
    core.handle(veh(heartbeat()), 0.0)
    xp = paper.initial_plant_state
    pulses, taus = [], []
    core.on_step = lambda rec: taus.append(rec.tau)
    for k in range(200):
        t = k / paper.control_rate_hz
        for m in telemetry(xp, t, paper.current_ned):
            for out in core.handle(veh(m), t):
                if out.get_type() == "RC_CHANNELS_OVERRIDE":
                    pulses.append((out.chan5_raw, out.chan6_raw, out.chan4_raw))
    assert len(pulses) == len(taus) > 150
    tm = paper.model.tau_max
    worsts = []
    for i in range(3):
        step = tm[i] / 400
        drift, worst = 0.0, 0.0  # the force sent less the force asked for, summed
        for p, t in zip(pulses, taus, strict=True):
            drift += (p[i] - 1500) / 400 * tm[i] - t[i]
            worst = max(worst, abs(drift))
        if feedback:
            assert worst <= step * (1 + 1e-9)
        else:  # each pulse is the rounded τ of its own step, and the error adds up
            assert all(abs((p[i] - 1500) / 400 * tm[i] - t[i]) <= 0.5 * step + 1e-9
                       for p, t in zip(pulses, taus, strict=True))
        worsts.append(worst / step)
    if not feedback:  # deterministic run: 1.2, 1.6 and 2.9 steps on the three axes
        assert max(worsts) > 2.0
    assert all(math.isfinite(v) for t in taus for v in t)
