"""Bridge setpoint encoders and the plant's decoders are inverses, over the wire (no sockets).

Each message is packed by one MAVLink instance and parsed by a fresh one, so the test
covers the wire format (MAVLink 2 payload truncation, float32, int16) as well as the
mappings of ``sim.wire.codecs.encode_setpoint`` and ``sim.mavlink_plant.decode_setpoint``.
"""

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from sim.mavlink_plant import (
    decode_setpoint,
    wrench_from_normalised,
)
from sim.wire import codecs
from sim.wire.codecs import Encoder, RcMapping, Rejected, encode_setpoint
from sim.wire.mav import UINT16_MAX, mavlink

SYSID, COMPID = 1, 1
DEFAULT_RC = RcMapping()
OTHER_RC = RcMapping(surge_channel=5, sway_channel=6, yaw_channel=7, trim_us=1400,
                     range_us=400)


def tolerance(encoder, rc):
    """Largest decoding error of an encoder: half its quantum (0.5 / 1000 for
    MANUAL_CONTROL, 0.5 / range_us for RC_CHANNELS_OVERRIDE), plus float round-off; 1e-7
    for a float32 field (SET_ACTUATOR_CONTROL_TARGET) of a number in [-1, 1]."""
    res = codecs.CODECS[encoder].resolution(rc)
    return 0.5 * res + 1e-12 if res else 1e-7

axis = st.floats(min_value=-1.0, max_value=1.0, allow_nan=False)
wrenches = st.tuples(axis, axis, axis)


def over_the_wire(msg):
    """Pack as the bridge (1/191) would and parse with a fresh receiver."""
    buf = msg.pack(mavlink.MAVLink(None, srcSystem=1, srcComponent=191))
    parsed = mavlink.MAVLink(None).parse_char(bytearray(buf))
    assert parsed is not None and parsed.get_type() == msg.get_type()
    return parsed


def decode(msg, rc=DEFAULT_RC, system_id=SYSID, component_id=COMPID):
    return decode_setpoint(over_the_wire(msg), system_id=system_id, component_id=component_id,
                           rc=rc)


def encode(encoder, tau_norm, rc=DEFAULT_RC, target_system=SYSID, target_component=COMPID,
           time_usec=123_456_789):
    return encode_setpoint(encoder, tau_norm, target_system=target_system,
                           target_component=target_component, time_usec=time_usec, rc=rc)


@pytest.mark.parametrize("encoder", list(Encoder))
@pytest.mark.parametrize("rc", [DEFAULT_RC, OTHER_RC], ids=["default_rc", "other_rc"])
@given(tau_norm=wrenches)
def test_decoding_an_encoded_setpoint_recovers_the_wrench_within_quantisation(
        encoder, rc, tau_norm):
    sp = decode(encode(encoder, tau_norm, rc=rc), rc=rc)
    tol = tolerance(encoder, rc)
    assert sp is not None
    assert sp.message_type == encoder_message_type(encoder)
    for got, want in zip(sp.tau_norm, tau_norm, strict=True):
        assert abs(got - want) <= tol
    assert not sp.clipped


def encoder_message_type(encoder):
    return codecs.CODECS[encoder].message_type


def test_actuator_control_target_keeps_its_stamp():
    sp = decode(encode(Encoder.ACTUATOR_CONTROL_TARGET, (0.1, 0.2, 0.3), time_usec=4_250_000))
    assert sp.time_usec == 4_250_000
    assert decode(encode(Encoder.MANUAL_CONTROL, (0.1, 0.2, 0.3))).time_usec is None


def test_wrench_is_the_normalised_axes_times_tau_max():
    assert wrench_from_normalised((0.5, -0.25, 1.0), (600.0, 400.0, 100.0)) == (300.0, -100.0,
                                                                                100.0)


@pytest.mark.parametrize("encoder", list(Encoder))
def test_setpoint_for_another_system_is_rejected(encoder):
    with pytest.raises(Rejected) as exc:
        decode(encode(encoder, (0.5, 0.5, 0.5), target_system=2))
    assert exc.value.reason == "wrong_target"


@pytest.mark.parametrize("encoder", [Encoder.RC_OVERRIDE, Encoder.ACTUATOR_CONTROL_TARGET])
def test_setpoint_for_another_component_is_rejected_but_broadcast_is_accepted(encoder):
    with pytest.raises(Rejected) as exc:
        decode(encode(encoder, (0.5, 0.5, 0.5), target_component=7))
    assert exc.value.reason == "wrong_target"
    assert decode(encode(encoder, (0.5, 0.0, 0.0), target_component=0)).tau_norm[0] == 0.5


def test_plant_with_another_id_rejects_what_is_addressed_to_system_1():
    with pytest.raises(Rejected):
        decode(encode(Encoder.MANUAL_CONTROL, (0.5, 0.0, 0.0)), system_id=3)


def rc_message(values_by_channel, target_system=SYSID, target_component=COMPID):
    chans = [UINT16_MAX] * 8 + [0] * 10
    for ch, v in values_by_channel.items():
        chans[ch - 1] = v
    return mavlink.MAVLink_rc_channels_override_message(target_system, target_component, *chans)


@pytest.mark.parametrize("no_command", [UINT16_MAX, 0, UINT16_MAX - 1])
def test_rc_channel_without_a_command_means_zero_on_that_axis(no_command):
    rc = DEFAULT_RC
    sp = decode(rc_message({rc.surge_channel: no_command, rc.sway_channel: 1750,
                            rc.yaw_channel: no_command}))
    assert sp.tau_norm == (0.0, 0.5, 0.0)


def test_rc_override_with_every_channel_ignored_is_zero_thrust():
    assert decode(rc_message({})).tau_norm == (0.0, 0.0, 0.0)


def test_rc_override_reads_the_configured_channels():
    sp = decode(rc_message({5: 1800, 6: 1000, 7: 1500, 3: 2000}), rc=OTHER_RC)
    assert sp.tau_norm == (1.0, -1.0, 0.25)


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
@pytest.mark.parametrize("index", [2, 3, 4, 7])
def test_non_finite_actuator_controls_are_rejected(bad, index):
    controls = [0.1] * 8
    controls[index] = bad
    msg = mavlink.MAVLink_set_actuator_control_target_message(1, 0, SYSID, COMPID, controls)
    with pytest.raises(Rejected) as exc:
        decode(msg)
    assert exc.value.reason == "non_finite"


def test_actuator_control_group_other_than_zero_is_rejected():
    msg = mavlink.MAVLink_set_actuator_control_target_message(1, 1, SYSID, COMPID, [0.5] * 8)
    with pytest.raises(Rejected) as exc:
        decode(msg)
    assert exc.value.reason == "wrong_group"


def test_values_beyond_range_are_clipped_to_full_thrust():
    manual = mavlink.MAVLink_manual_control_message(SYSID, 1500, -32000, 500, 1001, 0)
    sp = decode(manual)
    assert sp.tau_norm == (1.0, -1.0, 1.0) and sp.clipped
    rc = DEFAULT_RC
    sp = decode(rc_message({rc.surge_channel: 2600, rc.sway_channel: 900,
                            rc.yaw_channel: 1500}))
    assert sp.tau_norm == (1.0, -1.0, 0.0) and sp.clipped
    controls = [0.0] * 8
    controls[2], controls[3], controls[4] = -7.5, 3.0, 0.25
    msg = mavlink.MAVLink_set_actuator_control_target_message(1, 0, SYSID, COMPID, controls)
    sp = decode(msg)
    assert sp.tau_norm == (1.0, 0.25, -1.0) and sp.clipped


def test_manual_control_z_is_ignored_and_an_invalid_axis_is_zero():
    msg = mavlink.MAVLink_manual_control_message(SYSID, 32767, 250, 1000, -500, 0)
    assert decode(msg).tau_norm == (0.0, 0.25, -0.5)


def test_other_messages_are_not_setpoints():
    hb = mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_ONBOARD_CONTROLLER,
                                           mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3)
    assert decode(hb) is None


# ---- the encoder table (sim.wire.codecs.SETPOINT_CODECS) ---------------------------------

TAU_MAX = (600.0, 400.0, 100.0)
wrench_si = st.tuples(*(st.floats(-m, m, allow_nan=False) for m in TAU_MAX))


@pytest.mark.parametrize("codec", codecs.SETPOINT_CODECS, ids=lambda c: c.name)
@pytest.mark.parametrize("rc", [DEFAULT_RC, OTHER_RC], ids=["default_rc", "other_rc"])
@given(tau=wrench_si)
def test_every_registered_encoder_round_trips_the_wrench_within_its_resolution(codec, rc,
                                                                              tau):
    """τ → encode (bridge) → wire → decode (plant) → τ', |τ' − τ| within half the
    field's quantum (the entry's resolution) of full scale, plus float32 round-off."""
    msg = codec.encode(codecs.normalise(tau, TAU_MAX), SYSID, COMPID, 123_456, rc)
    assert msg.get_type() == codec.message_type and msg.id == codec.message_id
    sp = decode(msg, rc=rc)
    assert sp.message_type == codec.message_type
    back = wrench_from_normalised(sp.tau_norm, TAU_MAX)
    for got, want, m in zip(back, tau, TAU_MAX, strict=True):
        assert abs(got - want) <= (0.5 * codec.resolution(rc) + 1e-7) * m


@pytest.mark.parametrize("codec", codecs.SETPOINT_CODECS, ids=lambda c: c.name)
def test_registered_resolution_is_the_smallest_step_the_wire_carries(codec):
    """The resolution is not too generous: a step of two quanta changes the decoded axis,
    and half a quantum below the half-way point does not (integer fields only)."""
    res = codec.resolution(DEFAULT_RC)
    if res == 0.0:  # a float field: exact to float32
        sp = decode(codec.encode((1e-6, 0.0, 0.0), SYSID, COMPID, 1, DEFAULT_RC))
        assert sp.tau_norm[0] == pytest.approx(1e-6, rel=1e-6)
        return
    assert decode(codec.encode((2 * res, 0.0, 0.0), SYSID, COMPID, 1,
                               DEFAULT_RC)).tau_norm[0] == pytest.approx(2 * res)
    assert decode(codec.encode((0.4 * res, 0.0, 0.0), SYSID, COMPID, 1,
                               DEFAULT_RC)).tau_norm[0] == 0.0


def test_the_table_has_one_entry_per_name_type_and_id_and_the_enum_follows_it():
    names = [c.name for c in codecs.SETPOINT_CODECS]
    assert len(set(names)) == len(names) == len(codecs.SETPOINT_TYPES) \
        == len(codecs.SETPOINT_IDS)
    assert [e.value for e in Encoder] == names == list(codecs.ENCODER_NAMES)
    for c in codecs.SETPOINT_CODECS:
        assert mavlink.mavlink_map[c.message_id].msgname == c.message_type


def test_cli_encoder_choices_are_the_registry_names():
    from bridge.cli.main import ENCODERS, build_parser

    assert tuple(ENCODERS) == codecs.ENCODER_NAMES
    parser = build_parser()
    choices = {a.dest: a.choices for sub in parser._subparsers._group_actions
               for p in sub.choices.values() for a in p._actions if a.dest == "encoder"}
    assert tuple(choices["encoder"]) == codecs.ENCODER_NAMES


def test_replay_reads_the_registry_ids_and_encoders():
    from bridge.replay import player as replay

    assert codecs.SETPOINT_IDS <= replay.WANTED_IDS
    assert {t: e.value for t, e in replay.ENCODER_OF.items()} == {
        c.message_type: c.name for c in codecs.SETPOINT_CODECS}


def test_bridge_config_encoder_choices_are_the_registry_names(paper_config):
    from dataclasses import replace

    from bridge.core.settings import bridge_settings
    from sim.config import ConfigError

    for name in codecs.ENCODER_NAMES:
        cfg = replace(paper_config, sections={"bridge": {"encoder": name}})
        assert bridge_settings(cfg).encoder == name
    cfg = replace(paper_config, sections={"bridge": {"encoder": "pwm"}})
    with pytest.raises(ConfigError, match="must be one of " + ", ".join(codecs.ENCODER_NAMES)):
        bridge_settings(cfg)
