"""The plant's MAVLink face (SITL): the old import path of ``sim.vehicle``.

The vessel of ``sim.plant`` as a vehicle on a MAVLink link: it publishes what an
autopilot would (``docs/mavlink-interface.md``): HEARTBEAT, ATTITUDE, LOCAL_POSITION_NED,
GLOBAL_POSITION_INT and the water-relative velocity as DEBUG_VECT "VEL_WATER", each at
its own rate in simulated time; answers MAV_CMD_SET_MESSAGE_INTERVAL, AUTOPILOT_VERSION
requests and parameter requests; and takes setpoints (the encoders of
``sim.wire.codecs.SETPOINT_CODECS``) from its ground station's system id only, as a
normalised wrench scaled by the vessel's ``tau_max``. Between the two ends sit a link
model and a sensor model, all seeded, so a run is reproducible. With a MAVLink 2 signing
key it signs what it sends and rejects unsigned setpoints (``sim.wire.signing``).

Where each part lives: ``sim.plant_config`` (the ``[plant]`` section),
``sim.vehicle.{clock,streams,telemetry,link,truth,services,endpoint,timemodes,run}``
(see ``sim.vehicle``), ``sim.wire.codecs`` (the setpoint encoders and decoders).
"""

from __future__ import annotations

from sim.plant_config import DEFAULT_GCS_SYSTEM_ID, PlantSettings, plant_settings
from sim.wire.codecs import RC_NO_COMMAND, Setpoint, decode_setpoint, wrench_from_normalised

from .vehicle.clock import TIME_EPS_S, time_boot_ms, time_usec
from .vehicle.endpoint import Counters, Endpoint
from .vehicle.link import DelayLine, LinkModel
from .vehicle.run import run_plant
from .vehicle.streams import (
    ANSWERED_STREAMS,
    ATTITUDE,
    DEBUG_VECT,
    GLOBAL_POSITION_INT,
    HEARTBEAT,
    LOCAL_POSITION_NED,
    STATE_STREAMS,
    STREAM_ORDER,
    StreamSchedule,
)
from .vehicle.telemetry import telemetry_message
from .vehicle.timemodes import TimeMode
from .vehicle.truth import TRUTH_COLUMNS, TruthWriter

__all__ = [
    "ANSWERED_STREAMS", "ATTITUDE", "DEBUG_VECT", "DEFAULT_GCS_SYSTEM_ID", "GLOBAL_POSITION_INT",
    "HEARTBEAT", "LOCAL_POSITION_NED", "RC_NO_COMMAND", "STATE_STREAMS", "STREAM_ORDER",
    "TIME_EPS_S", "TRUTH_COLUMNS", "Counters", "DelayLine", "Endpoint", "LinkModel",
    "PlantSettings", "Setpoint", "StreamSchedule", "TimeMode", "TruthWriter", "decode_setpoint",
    "plant_settings", "run_plant", "telemetry_message", "time_boot_ms", "time_usec",
    "wrench_from_normalised",
]
