"""sim/wire/frames.py's decoder against pymavlink's ``MAVLink.decode``, message by message."""

from __future__ import annotations

import random
import struct

import pytest

from sim.wire.frames import decode_frame
from sim.wire.mav import mavlink


def _frame(msgid: int, payload: bytes, *, v1: bool = False, seq: int = 7, src=(1, 1)) -> bytes:
    cls = mavlink.mavlink_map[msgid]
    if v1:
        head = struct.pack("<BBBBBB", 0xFE, len(payload), seq, src[0], src[1], msgid)
    else:
        head = struct.pack("<BBBBBBBHB", 0xFD, len(payload), 0, 0, seq, src[0], src[1],
                           msgid & 0xFFFF, msgid >> 16)
    crc = mavlink.x25crc(head[1:] + payload + bytes([cls.crc_extra])).crc
    return head + payload + struct.pack("<H", crc)


def _same(a, b) -> None:
    assert type(a) is type(b)
    assert a.get_type() == b.get_type()
    assert a.get_msgbuf() == b.get_msgbuf()
    assert a.get_payload() == b.get_payload()
    assert a.get_crc() == b.get_crc()
    assert vars(a.get_header()) == vars(b.get_header())
    assert a._signed == b._signed
    # NaN != NaN: compare the fields by their repr
    assert {k: repr(getattr(a, k)) for k in a.get_fieldnames()} == \
        {k: repr(getattr(b, k)) for k in b.get_fieldnames()}
    # the whole instance: the same attributes, in the same order, the same values
    # (decode_frame may build it without running the class's __init__)
    assert list(vars(a)) == list(vars(b))
    assert {k: repr(v) for k, v in vars(a).items() if k != "_header"} == \
        {k: repr(v) for k, v in vars(b).items() if k != "_header"}
    assert list(vars(a.get_header()).items()) == list(vars(b.get_header()).items())


@pytest.mark.parametrize("msgid", sorted(mavlink.mavlink_map))
def test_every_message_decodes_as_pymavlink_does(msgid):
    rng = random.Random(msgid)
    size = mavlink.mavlink_map[msgid].unpacker.size
    mav = mavlink.MAVLink(None)
    payloads = [bytes(rng.randrange(256) for _ in range(size)) for _ in range(3)]
    payloads.append(payloads[0][:max(1, size // 2)])  # truncated as MAVLink 2 does
    payloads.append(b"\x00")                          # all zero but the first byte
    for p in payloads:
        variants = [_frame(msgid, p)]
        if msgid < 256 and len(p) == size:
            variants.append(_frame(msgid, p, v1=True))
        for f in variants:
            try:
                want = mav.decode(bytearray(f))
            except mavlink.MAVError:
                with pytest.raises(mavlink.MAVError):
                    decode_frame(mav, f, 0, len(f), msgid)
                continue
            _same(decode_frame(mav, f, 0, len(f), msgid), want)
            # inside a larger buffer (a datagram or a tlog chunk) at an offset
            buf = b"\x55" * 5 + f + b"\xaa" * 3
            _same(decode_frame(mav, memoryview(buf), 5, len(f), msgid), want)
            _same(decode_frame(mav, bytearray(buf), 5, len(f), msgid), want)


def test_most_messages_are_built_from_their_learnt_dict():
    """The fast build (no __init__ call) is taken for the messages without arrays, the
    hot ones among them; the comparison above covers both builds."""
    from sim.wire.frames import spec

    hot = ("ATTITUDE", "LOCAL_POSITION_NED", "GLOBAL_POSITION_INT", "DEBUG_VECT",
           "NAMED_VALUE_FLOAT", "HEARTBEAT", "MANUAL_CONTROL", "COMMAND_LONG")
    for name in hot:
        cls = getattr(mavlink, f"MAVLink_{name.lower()}_message")
        assert spec(cls.id).template is not None, name
    assert spec(mavlink.MAVLINK_MSG_ID_DEBUG_VECT).string_names == (("_name_raw", "name"),)


def test_a_bad_checksum_is_a_mavlink_error():
    f = bytearray(_frame(mavlink.MAVLINK_MSG_ID_ATTITUDE, bytes(28)))
    f[-1] ^= 0x01
    with pytest.raises(mavlink.MAVError):
        mavlink.MAVLink(None).decode(bytearray(f))
    with pytest.raises(mavlink.MAVError, match="CRC"):
        decode_frame(mavlink.MAVLink(None), bytes(f), 0, len(f), mavlink.MAVLINK_MSG_ID_ATTITUDE)
