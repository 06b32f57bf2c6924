"""Helpers to put messages 'on the wire' without sockets: pack with a sender's ids, parse back."""

import math

from sim.wire.codecs import WATER_VELOCITY_NAME
from sim.wire.mav import mavlink


class Wire:
    def __init__(self, system=1, component=1):
        self.tx = mavlink.MAVLink(None, srcSystem=system, srcComponent=component)
        self.rx = mavlink.MAVLink(None)

    def __call__(self, msg):
        """The message as a receiver sees it (header, CRC-checked fields)."""
        buf = msg.pack(self.tx)
        out = self.rx.parse_char(bytes(buf))
        assert out is not None
        return out

    def bytes(self, msg) -> bytes:
        return bytes(msg.pack(self.tx))


def telemetry(xp, t_s, current=(0.0, 0.0)):
    """ATTITUDE, LOCAL_POSITION_NED, DEBUG_VECT VEL_WATER of a true plant state at t_s."""
    x, y, psi, u, v, r = xp
    c, s = math.cos(psi), math.sin(psi)
    vn, ve = c * u - s * v + current[0], s * u + c * v + current[1]
    t_ms, t_us = round(t_s * 1e3), round(t_s * 1e6)
    yaw = (psi + math.pi) % (2 * math.pi) - math.pi
    return [
        mavlink.MAVLink_attitude_message(t_ms, 0.0, 0.0, yaw, 0.0, 0.0, r),
        mavlink.MAVLink_local_position_ned_message(t_ms, x, y, 0.0, vn, ve, 0.0),
        mavlink.MAVLink_debug_vect_message(WATER_VELOCITY_NAME.encode(), t_us, u, v, r),
    ]


def heartbeat():
    return mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_SURFACE_BOAT,
                                             mavlink.MAV_AUTOPILOT_GENERIC, 0, 0,
                                             mavlink.MAV_STATE_ACTIVE, 3)


def f32(v: float) -> float:
    import struct
    return struct.unpack("<f", struct.pack("<f", v))[0]
