"""The ``[plant]`` section of a scenario file: the plant as a MAVLink vehicle (SITL).

Read next to the other scenario readers (``sim.config``); the endpoint that uses these
settings is ``sim.vehicle``. Every problem is one :class:`sim.config.ConfigError` line
naming the file and the key.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from sim.config import Config, describe
from sim.sensors import SensorNoise
from sim.vehicle.link import LinkModel
from sim.vehicle.streams import (
    ATTITUDE,
    DEBUG_VECT,
    GLOBAL_POSITION_INT,
    HEARTBEAT,
    LOCAL_POSITION_NED,
)

#: ArduPilot's default ground-station system id (SYSID_MYGCS, MAV_GCS_SYSID since 4.7):
#: the only sender whose setpoints a vehicle takes
DEFAULT_GCS_SYSTEM_ID = 255


@dataclass(frozen=True)
class PlantSettings:
    """The ``[plant]`` section: ids, stream rates [Hz, simulated time; 0 = off], sensor
    noise, link model, seed and the wall-clock bounds of the waits.

    Built by :func:`plant_settings`, which defaults the attitude, local-position and
    water-velocity rates to the scenario's control rate (20 Hz here is the paper's).
    """

    system_id: int = 1
    component_id: int = 1
    #: setpoints (MANUAL_CONTROL, RC_CHANNELS_OVERRIDE, SET_ACTUATOR_CONTROL_TARGET) are
    #: taken only from this system, as ArduPilot's SYSID_MYGCS / MAV_GCS_SYSID
    gcs_system_id: int = DEFAULT_GCS_SYSTEM_ID
    setpoint_timeout_s: float = 1.0
    attitude_hz: float = 20.0
    local_position_hz: float = 20.0
    water_velocity_hz: float = 20.0
    global_position_hz: float = 5.0
    heartbeat_hz: float = 1.0
    noise: SensorNoise = SensorNoise()
    telemetry_link: LinkModel = LinkModel()
    setpoint_link: LinkModel = LinkModel()
    seed: int = 1
    answer_timeout_s: float = 0.5
    connect_timeout_s: float = 30.0
    outage_start_s: float = math.inf   # a telemetry outage (fault injection), sim time
    outage_s: float = 0.0
    #: GNSS model: position fixes at gnss_hz (0: every position message is a fresh fix,
    #: as before), each published gnss_latency_s later, stamped with the fix's time
    gnss_hz: float = 0.0
    gnss_latency_s: float = 0.0
    #: GNSS outages (fault injection, sim time): the position streams (LOCAL_POSITION_NED,
    #: GLOBAL_POSITION_INT) withheld for gnss_outage_s from gnss_outage_start_s, again
    #: every gnss_outage_period_s (0: once); attitude and water velocity go on
    gnss_outage_start_s: float = math.inf
    gnss_outage_s: float = 0.0
    gnss_outage_period_s: float = 0.0

    def in_outage(self, t_s: float) -> bool:
        return self.outage_start_s <= t_s < self.outage_start_s + self.outage_s

    def in_gnss_outage(self, t_s: float) -> bool:
        since = t_s - self.gnss_outage_start_s
        if since < 0.0 or self.gnss_outage_s <= 0.0:
            return False
        if self.gnss_outage_period_s > 0.0:
            since = math.fmod(since, self.gnss_outage_period_s)
        return since < self.gnss_outage_s

    def stream_intervals_s(self) -> dict[int, float | None]:
        """The default interval of each stream by message id (None = not published)."""
        rates = {HEARTBEAT: self.heartbeat_hz, ATTITUDE: self.attitude_hz,
                 LOCAL_POSITION_NED: self.local_position_hz,
                 GLOBAL_POSITION_INT: self.global_position_hz,
                 DEBUG_VECT: self.water_velocity_hz}
        return {m: (1.0 / hz if hz > 0.0 else None) for m, hz in rates.items()}


describe("plant", {
    "system_id": ("", "the plant's MAVLink system id"),
    "component_id": ("", "the plant's MAVLink component id"),
    "gcs_system_id": ("", "the only system whose setpoints move the plant (as ArduPilot's "
                          "MAV_GCS_SYSID); the bridge's bridge.system_id must equal it"),
    "setpoint_timeout_s": ("s", "no setpoint for this long: zero thrust"),
    "attitude_hz": ("Hz", "ATTITUDE rate (default: controller.rate_hz)"),
    "local_position_hz": ("Hz", "LOCAL_POSITION_NED rate (default: controller.rate_hz)"),
    "water_velocity_hz": ("Hz", "DEBUG_VECT VEL_WATER rate; 0: none (default: rate_hz)"),
    "global_position_hz": ("Hz", "GLOBAL_POSITION_INT rate"),
    "heartbeat_hz": ("Hz", "HEARTBEAT rate"),
    "position_std_m": ("m", "position noise"),
    "heading_std_deg": ("deg", "heading noise"),
    "yaw_rate_std_deg_s": ("deg/s", "yaw-rate noise"),
    "water_velocity_std_m_s": ("m/s", "water-velocity noise"),
    "ground_velocity_std_m_s": ("m/s", "ground-velocity noise"),
    "telemetry_loss": ("", "probability (0..1) that a telemetry packet is lost"),
    "setpoint_loss": ("", "probability (0..1) that a setpoint packet is lost"),
    "telemetry_latency_s": ("s", "telemetry link latency"),
    "setpoint_latency_s": ("s", "setpoint link latency"),
    "latency_jitter_s": ("s", "uniform jitter added to both latencies"),
    "seed": ("", "the noise and loss seed"),
    "answer_timeout_s": ("s", "lockstep: how long (wall clock) the plant waits for the "
                              "setpoint answering its telemetry"),
    "connect_timeout_s": ("s", "no valid message within this long (wall clock): exit 1"),
    "telemetry_outage_start_s": ("s", "fault injection: a telemetry outage starts here",
                                 "none"),
    "telemetry_outage_s": ("s", "fault injection: the outage's length"),
    "gnss_hz": ("Hz", "position fixes at this rate (0: every position message is fresh)"),
    "gnss_latency_s": ("s", "each fix published this much later, stamped with its time"),
    "gnss_outage_start_s": ("s", "fault injection: the position streams stop here (GNSS "
                                 "lost; attitude and water velocity go on)", "none"),
    "gnss_outage_s": ("s", "fault injection: each GNSS outage's length"),
    "gnss_outage_period_s": ("s", "fault injection: a GNSS outage again every this long "
                                  "(0: once)"),
})


def plant_settings(config: Config) -> PlantSettings:
    """Read and validate ``config``'s ``[plant]`` section; raises ConfigError (one line)."""
    sec = config.section("plant")
    rate = config.scenario.control_rate_hz

    def probability(key: str) -> float:
        p = sec.number(key, 0.0, non_negative=True)
        if p > 1.0:
            raise sec.fail(key, f"must be a probability within 0..1, got {p:g}")
        return p

    jitter = sec.number("latency_jitter_s", 0.0, non_negative=True)
    settings = PlantSettings(
        system_id=sec.integer("system_id", 1, minimum=1, maximum=255),
        component_id=sec.integer("component_id", 1, minimum=1, maximum=255),
        gcs_system_id=sec.integer("gcs_system_id", DEFAULT_GCS_SYSTEM_ID, minimum=1,
                                  maximum=255),
        setpoint_timeout_s=sec.number("setpoint_timeout_s", 1.0, positive=True),
        attitude_hz=sec.number("attitude_hz", rate, non_negative=True),
        local_position_hz=sec.number("local_position_hz", rate, non_negative=True),
        water_velocity_hz=sec.number("water_velocity_hz", rate, non_negative=True),
        global_position_hz=sec.number("global_position_hz", 5.0, non_negative=True),
        heartbeat_hz=sec.number("heartbeat_hz", 1.0, non_negative=True),
        noise=SensorNoise(
            position_std_m=sec.number("position_std_m", 0.0, non_negative=True),
            heading_std_rad=math.radians(sec.number("heading_std_deg", 0.0, non_negative=True)),
            yaw_rate_std_rad_s=math.radians(
                sec.number("yaw_rate_std_deg_s", 0.0, non_negative=True)),
            water_velocity_std_m_s=sec.number("water_velocity_std_m_s", 0.0, non_negative=True),
            ground_velocity_std_m_s=sec.number("ground_velocity_std_m_s", 0.0,
                                               non_negative=True),
        ),
        telemetry_link=LinkModel(probability("telemetry_loss"),
                                 sec.number("telemetry_latency_s", 0.0, non_negative=True),
                                 jitter),
        setpoint_link=LinkModel(probability("setpoint_loss"),
                                sec.number("setpoint_latency_s", 0.0, non_negative=True),
                                jitter),
        seed=sec.integer("seed", 1, minimum=0),
        answer_timeout_s=sec.number("answer_timeout_s", 0.5, positive=True),
        connect_timeout_s=sec.number("connect_timeout_s", 30.0, positive=True),
        outage_start_s=sec.number("telemetry_outage_start_s", math.inf, non_negative=True)
        if "telemetry_outage_start_s" in sec.data else math.inf,
        outage_s=sec.number("telemetry_outage_s", 0.0, non_negative=True),
        gnss_hz=sec.number("gnss_hz", 0.0, non_negative=True),
        gnss_latency_s=sec.number("gnss_latency_s", 0.0, non_negative=True),
        gnss_outage_start_s=sec.number("gnss_outage_start_s", math.inf, non_negative=True)
        if "gnss_outage_start_s" in sec.data else math.inf,
        gnss_outage_s=sec.number("gnss_outage_s", 0.0, non_negative=True),
        gnss_outage_period_s=sec.number("gnss_outage_period_s", 0.0, non_negative=True),
    )
    sec.finish()
    return settings
