"""What a ground station asks a vehicle, answered as ArduPilot does (pure: messages out).

* COMMAND_LONG: MAV_CMD_SET_MESSAGE_INTERVAL (the plant's streams), MAV_CMD_REQUEST_MESSAGE
  for AUTOPILOT_VERSION or HOME_POSITION, MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES and
  MAV_CMD_GET_HOME_POSITION (which MAVProxy repeats until answered), each acknowledged
  with COMMAND_ACK (MAV_RESULT_UNSUPPORTED for any other command);
* PARAM_REQUEST_LIST / PARAM_REQUEST_READ / PARAM_SET on a small parameter set: the ids
  under ArduPilot 4.7's names (``MAV_SYSID``, formerly ``SYSID_THISMAV``; ``MAV_GCS_SYSID``,
  formerly ``SYSID_MYGCS``; read-only here) and the stream rates (``VG_*_HZ``,
  settable, as with SET_MESSAGE_INTERVAL).

As ArduSub 4.7 answers (checked against its SITL): the COMMAND_ACK comes before the
message asked for; REQUEST_MESSAGE for a message it does not send is MAV_RESULT_FAILED,
an unknown command MAV_RESULT_UNSUPPORTED; a parameter read by name is answered with
param_index 65535, an unknown name or index is not answered at all.

:class:`VehicleServices` holds no socket: ``command(msg)`` and ``param(msg)`` return the
messages to send; the endpoint (``sim.vehicle.endpoint``) sends them.
"""

from __future__ import annotations

import math
from collections.abc import Callable

from sim.wire.mav import mavlink

from .streams import (
    ATTITUDE,
    DEBUG_VECT,
    GLOBAL_POSITION_INT,
    HEARTBEAT,
    LOCAL_POSITION_NED,
    STREAM_ORDER,
    StreamSchedule,
)

Message = mavlink.MAVLink_message

#: AUTOPILOT_VERSION.capabilities: what the plant speaks, the subset of ArduSub 4.7's
#: (0xF9E7) it implements: float parameters, MAVLink 2, the mission protocol with
#: MISSION_ITEM and MISSION_ITEM_INT (sim/mission_server.py); no COMMAND_INT (ArduSub
#: does not claim it either), no FTP, fences, rally points or position targets.
CAPABILITIES = (mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT
                | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
                | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT
                | mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2)
#: flight_sw_version: major.minor.patch and FIRMWARE_VERSION_TYPE_OFFICIAL (255)
FLIGHT_SW_VERSION = (0 << 24) | (1 << 16) | (0 << 8) | 255
#: an ID for this software in AUTOPILOT_VERSION.vendor_id/product_id (no USB ids apply)
VENDOR_ID, PRODUCT_ID = 0, 0

#: stream-rate parameters [Hz of sim time; 0 = off], by stream
RATE_PARAMS = {
    "VG_HEARTBEAT_HZ": HEARTBEAT,
    "VG_ATTITUDE_HZ": ATTITUDE,
    "VG_LOCAL_POS_HZ": LOCAL_POSITION_NED,
    "VG_GLOBAL_POS_HZ": GLOBAL_POSITION_INT,
    "VG_VEL_WATER_HZ": DEBUG_VECT,
}
#: read-only id parameters under ArduPilot 4.7's names (SYSID_THISMAV and SYSID_MYGCS
#: before). ArduPilot types them INT16 and sends the value cast to float, which clients
#: know of ArduPilot from its HEARTBEAT; of a MAV_AUTOPILOT_GENERIC vehicle MAVSDK
#: expects integers byte-wise (and read MAV_GCS_SYSID = 255 as 0), MAVProxy shows the
#: float. So every parameter of the plant is REAL32: the same number for every client.
ID_PARAMS = ("MAV_SYSID", "MAV_GCS_SYSID")
#: PARAM_VALUE.param_index of an answer to a read by name (ArduPilot's)
BY_NAME_INDEX = 65535


def _name(raw) -> str:
    if isinstance(raw, bytes):
        raw = raw.decode("ascii", "replace")
    return raw.rstrip("\x00")


class VehicleServices:
    """Commands and parameters of the plant as a vehicle.

    ``schedule`` is the endpoint's stream schedule (changed by SET_MESSAGE_INTERVAL and
    the rate parameters); ``log`` gets one line per change; ``now`` gives the sim time
    for those lines.
    """

    def __init__(self, *, system_id: int, component_id: int, gcs_system_id: int,
                 schedule: StreamSchedule, log: Callable[[str], None],
                 now: Callable[[], float] = lambda: 0.0,
                 home: tuple[float, float] = (0.0, 0.0)):
        self.system_id, self.component_id = system_id, component_id
        self.home = home  # (lat, lon) [deg] of the local NED origin, where the run starts
        self.gcs_system_id = gcs_system_id
        self.schedule, self.log, self.now = schedule, log, now
        self.names = (*ID_PARAMS, *RATE_PARAMS)

    # ---- commands ---------------------------------------------------------------------
    def command(self, msg: Message) -> list[Message]:
        """COMMAND_LONG → COMMAND_ACK (and the message asked for, after the ACK, as
        ArduPilot sends it)."""
        cmd = msg.command
        extra: list[Message] = []
        if cmd == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
            result = self.set_message_interval(msg.param1, msg.param2)
        elif cmd == mavlink.MAV_CMD_REQUEST_MESSAGE:
            if msg.param1 == mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
                result, extra = mavlink.MAV_RESULT_ACCEPTED, [self.autopilot_version()]
            elif msg.param1 == mavlink.MAVLINK_MSG_ID_HOME_POSITION:
                result, extra = mavlink.MAV_RESULT_ACCEPTED, [self.home_position()]
            else:
                result = mavlink.MAV_RESULT_FAILED
        elif cmd == mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            if msg.param1 == 1:
                result, extra = mavlink.MAV_RESULT_ACCEPTED, [self.autopilot_version()]
            else:
                result = mavlink.MAV_RESULT_ACCEPTED  # param1 0: nothing asked
        elif cmd == mavlink.MAV_CMD_GET_HOME_POSITION:
            result, extra = mavlink.MAV_RESULT_ACCEPTED, [self.home_position()]
        else:
            result = mavlink.MAV_RESULT_UNSUPPORTED
        ack = mavlink.MAVLink_command_ack_message(
            cmd, result, progress=0, result_param2=0, target_system=msg.get_srcSystem(),
            target_component=msg.get_srcComponent())
        return [ack, *extra]

    def autopilot_version(self) -> Message:
        uid2 = bytes(18)
        return mavlink.MAVLink_autopilot_version_message(
            CAPABILITIES, FLIGHT_SW_VERSION, 0, 0, 0, bytes(8), bytes(8), bytes(8),
            VENDOR_ID, PRODUCT_ID, self.system_id, uid2)

    def home_position(self) -> Message:
        """HOME_POSITION: the local NED origin, at the surface (altitude 0)."""
        return mavlink.MAVLink_home_position_message(
            round(self.home[0] * 1e7), round(self.home[1] * 1e7), 0, 0.0, 0.0, 0.0,
            [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, time_usec=round(self.now() * 1e6))

    def set_message_interval(self, param1: float, param2: float) -> int:
        """MAV_CMD_SET_MESSAGE_INTERVAL: param1 message id, param2 µs (>0 set, −1 off, 0
        default). Returns the MAV_RESULT."""
        if not (math.isfinite(param1) and math.isfinite(param2)) or param1 != int(param1):
            return mavlink.MAV_RESULT_DENIED
        msg_id = int(param1)
        if msg_id not in STREAM_ORDER:
            return mavlink.MAV_RESULT_DENIED
        if param2 > 0.0:
            self.schedule.set_interval(msg_id, param2 * 1e-6)
        elif param2 == -1.0:
            self.schedule.set_interval(msg_id, None)
        elif param2 == 0.0:
            self.schedule.reset(msg_id)
        else:
            return mavlink.MAV_RESULT_DENIED
        self._log_interval(msg_id)
        return mavlink.MAV_RESULT_ACCEPTED

    def _log_interval(self, msg_id: int) -> None:
        interval = self.schedule.interval_s(msg_id)
        name = mavlink.mavlink_map[msg_id].msgname
        self.log(f"plant: t={self.now():.3f} s: {name} "
                 + ("off" if interval is None else f"every {interval:g} s"))

    # ---- parameters -------------------------------------------------------------------
    def value(self, name: str) -> float:
        if name == "MAV_SYSID":
            return float(self.system_id)
        if name == "MAV_GCS_SYSID":
            return float(self.gcs_system_id)
        interval = self.schedule.interval_s(RATE_PARAMS[name])
        return 0.0 if interval is None else 1.0 / interval

    def param_value(self, name: str, by_name: bool = False) -> Message:
        kind = mavlink.MAV_PARAM_TYPE_REAL32  # see ID_PARAMS
        index = BY_NAME_INDEX if by_name else self.names.index(name)
        return mavlink.MAVLink_param_value_message(
            name.encode(), self.value(name), kind, len(self.names), index)

    def param(self, msg: Message) -> list[Message]:
        """PARAM_REQUEST_LIST → every parameter; PARAM_REQUEST_READ → one, by name
        (param_index −1) or index, nothing for an unknown one (as ArduPilot); PARAM_SET →
        the value now in force (a rate parameter changes its stream; the ids are
        read-only, so the answer is the old value)."""
        typ = msg.get_type()
        if typ == "PARAM_REQUEST_LIST":
            return [self.param_value(n) for n in self.names]
        if typ == "PARAM_REQUEST_READ":
            if msg.param_index >= 0:
                if msg.param_index >= len(self.names):
                    return []
                return [self.param_value(self.names[msg.param_index])]
            name = _name(msg.param_id)
            return [self.param_value(name, by_name=True)] if name in self.names else []
        if typ == "PARAM_SET":
            name = _name(msg.param_id)
            if name not in self.names:
                return []
            if name in RATE_PARAMS:
                hz = msg.param_value
                if math.isfinite(hz) and hz >= 0.0:
                    self.schedule.set_interval(RATE_PARAMS[name], 1.0 / hz if hz > 0 else None)
                    self._log_interval(RATE_PARAMS[name])
            return [self.param_value(name, by_name=True)]
        return []
