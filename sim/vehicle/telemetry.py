"""The plant's telemetry encoders (pure): a sensor reading → the stream's MAVLink message."""

from __future__ import annotations

import math

from sim.sensors import SensorReading
from sim.wire.codecs import WATER_VELOCITY_NAME
from sim.wire.geodesy import geodetic_from_ned
from sim.wire.mav import mavlink

from .clock import time_boot_ms, time_usec
from .streams import ATTITUDE, DEBUG_VECT, GLOBAL_POSITION_INT, HEARTBEAT, LOCAL_POSITION_NED

Message = mavlink.MAVLink_message


def _int16(v: float) -> int:
    """Round to an int16 field, saturating (an absurd noise setting must not crash packing)."""
    return max(-32768, min(32767, round(v)))


def heartbeat() -> Message:
    """The plant's HEARTBEAT: a surface boat, generic autopilot, armed, active."""
    return mavlink.MAVLink_heartbeat_message(
        mavlink.MAV_TYPE_SURFACE_BOAT, mavlink.MAV_AUTOPILOT_GENERIC,
        mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mavlink.MAV_MODE_FLAG_SAFETY_ARMED,
        0, mavlink.MAV_STATE_ACTIVE, 3)


def telemetry_message(msg_id: int, t_s: float, reading: SensorReading | None,
                      origin: tuple[float, float]) -> Message:
    """The message of stream ``msg_id`` stamped ``t_s`` (sim time) reporting ``reading``.

    ``reading`` may be None only for HEARTBEAT. ``origin`` is the (lat, lon) [deg] that
    LOCAL_POSITION_NED's (0, 0) maps to in GLOBAL_POSITION_INT.
    """
    if msg_id == HEARTBEAT:
        return heartbeat()
    if reading is None:
        raise ValueError(f"message {msg_id} needs a sensor reading")
    r = reading
    if msg_id == ATTITUDE:
        return mavlink.MAVLink_attitude_message(
            time_boot_ms(t_s), 0.0, 0.0, r.heading_rad, 0.0, 0.0, r.yaw_rate_rad_s)
    if msg_id == LOCAL_POSITION_NED:
        return mavlink.MAVLink_local_position_ned_message(
            time_boot_ms(t_s), r.north_m, r.east_m, 0.0, r.v_north_m_s, r.v_east_m_s, 0.0)
    if msg_id == GLOBAL_POSITION_INT:
        lat, lon = geodetic_from_ned(r.north_m, r.east_m, *origin)
        hdg = round(math.degrees(r.heading_rad) % 360.0 * 100.0) % 36000
        return mavlink.MAVLink_global_position_int_message(
            time_boot_ms(t_s), round(lat * 1e7), round(lon * 1e7), 0, 0,
            _int16(r.v_north_m_s * 100.0), _int16(r.v_east_m_s * 100.0), 0, hdg)
    if msg_id == DEBUG_VECT:
        return mavlink.MAVLink_debug_vect_message(
            WATER_VELOCITY_NAME.encode(), time_usec(t_s), r.u_r_m_s, r.v_r_m_s,
            r.yaw_rate_rad_s)
    raise ValueError(f"not a plant telemetry stream: message id {msg_id}")
