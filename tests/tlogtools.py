"""Read and write tlogs packet by packet, to build damaged logs in tests."""

import struct


def packets(path):
    """[(timestamp_us, raw packet bytes)] of a tlog of MAVLink 2 packets."""
    data = open(path, "rb").read()
    out, i = [], 0
    while i + 8 < len(data):
        (ts,) = struct.unpack(">Q", data[i:i + 8])
        j = i + 8
        assert data[j] == 0xFD, "MAVLink 2 only"
        n = data[j + 1]
        signed = data[j + 2] & 0x01
        end = j + 10 + n + 2 + (13 if signed else 0)
        out.append((ts, data[j:end]))
        i = end
    return out


def write(path, items):
    with open(path, "wb") as fh:
        for ts, pkt in items:
            fh.write(struct.pack(">Q", ts))
            fh.write(pkt)


def header(pkt):
    """(system, component, message id) of a MAVLink 2 packet."""
    return pkt[5], pkt[6], pkt[7] | pkt[8] << 8 | pkt[9] << 16
