"""The ``[bridge]`` section of a scenario file, read in one place.

:func:`bridge_settings` builds :class:`bridge.core.bridge.BridgeSettings` from it (command-line
options on top), with the plausibility gate's keys (:func:`gate_settings`) and the
robustness keys (:func:`robustness_settings`); the ``[observer]`` section comes from
``sim.estimation``. The other scenario sections are read in ``sim`` (``sim.config``,
``sim.plant_config``). Every problem is one ``ConfigError`` line naming file and key.
"""

from __future__ import annotations

import math
from dataclasses import replace

from bridge.core.bridge import BridgeSettings
from bridge.core.gate import GateSettings
from sim.config import Config, describe
from sim.estimation import estimator_settings
from sim.wire import calibration, codecs
from sim.wire.codecs import Limits

describe("bridge", {
    "encoder": ("", "setpoint message, a name of SETPOINT_CODECS (sim/wire/codecs.py; "
                    "--encoder)"),
    "velocity_source": ("", "water, ground or observer (--velocity-source)"),
    "position_source": ("", "local (LOCAL_POSITION_NED) or global (GLOBAL_POSITION_INT)"),
    "vehicle_system_id": ("", "the vehicle's system id; other senders are ignored, counted"),
    "vehicle_component_id": ("", "the vehicle's component id (0: any)"),
    "system_id": ("", "the bridge's own system id: the vehicle's GCS id (ArduPilot "
                      "MAV_GCS_SYSID, 255), or its setpoints are ignored"),
    "component_id": ("", "the bridge's own component id"),
    "telemetry_timeout_s": ("s", "no fresh state this long (wall clock, or the vehicle's "
                                 "while its attitude runs on): zero setpoints, adaptation "
                                 "frozen"),
    "max_skew_s": ("s", "vehicle time between the parts (attitude, position, velocity) of "
                        "one state"),
    "max_gap_s": ("s", "vehicle time: longer gaps hold the controller state instead of "
                       "integrating across them"),
    "keepalive_s": ("s", "wall clock: the last setpoint is re-sent this often"),
    "status_period_s": ("s", "wall clock: the status line's period"),
    "report_hz": ("Hz", "vehicle time: rate of the VG_* state reports to a ground station"),
    "water_velocity_name": ("", "the DEBUG_VECT name carrying nu_r (at most 10 characters)"),
    "water_wait_s": ("s", "with water: no VEL_WATER this long switches to the observer"),
    "gnss_dead_reckoning_s": ("s", "vehicle time: GNSS lost but the EKF still has a "
                                   "position: steer on its dead reckoning (not adapting) "
                                   "this long at most, then position_lost"),
    "gnss_settle_s": ("s", "vehicle time: the position trusted again after a GNSS loss or "
                           "glitch, adaptation stays frozen this long (the EKF settling)"),
    "resume_dead_zone_m": ("m", "control resuming after a fault farther than this off the "
                                "path: gamma re-seated at the nearest point, adaptation "
                                "frozen until within it (0: off)"),
    "position_lost": ("", "position not trusted: hold (against the estimated current, "
                          "heading held) or zero (thrust)"),
    "max_speed_m_s": ("m/s", "telemetry speeds beyond are rejected as implausible"),
    "max_position_m": ("m", "positions (and fixes from the origin) beyond are rejected"),
    "max_yaw_rate_deg_s": ("deg/s", "yaw rates beyond are rejected"),
    "error_feedback": ("", "carry each axis's rounding to the encoder's quantum into the "
                           "next command"),
    "mixer_region": ("", "box (any combination of axes), vectored (|surge|+|sway|+|yaw| "
                         "<= 1 of full scale: ArduSub's vectored mixer clamps no motor; a "
                         "command beyond is scaled into it, direction kept) or omni "
                         "(ArduRover MANUAL's own scalings on a skid-steer or OmniX frame: "
                         "throttle+steering, then all three)"),
    "gate_max_speed_m_s": ("m/s", "plausibility gate: position jumps the vessel cannot make"),
    "gate_max_accel_m_s2": ("m/s^2", "plausibility gate: velocity jumps"),
    "gate_max_yaw_rate_deg_s": ("deg/s", "plausibility gate: heading jumps"),
    "gate_position_noise_m": ("m", "plausibility gate: position noise allowed on top"),
    "gate_velocity_noise_m_s": ("m/s", "plausibility gate: velocity noise allowed on top"),
    "gate_heading_noise_deg": ("deg", "plausibility gate: heading noise allowed on top"),
    "gate_reanchor_samples": ("", "consecutive agreeing samples at a new place that "
                                  "re-anchor the gate"),
    "future_jump_s": ("s", "a sample stamped further ahead of the timeline is rejected"),
    "divergence_path_error_m": ("m", "path error that restores older estimates and freezes "
                                     "adaptation"),
    "divergence_at_bound_s": ("s", "an estimate at its bound this long (vehicle time) is "
                                   "reset"),
    "calibration": ("", "[bridge.calibration]: setpoint calibration (vesselguide calibrate)"),
})
# [bridge.calibration] is read by sim.wire.calibration.read (which does not import sim.config)
describe("bridge.calibration", {
    **{f"full_scale_{a}_{u}": (u.replace("_", " "), f"{a}: force at full command; "
                                                     "tau_max must not exceed it")
       for a, u in (("surge", "N"), ("sway", "N"), ("yaw", "N_m"))},
    **{f"deadband_{a}": ("", f"{a}: fraction of full command with no force")
       for a in ("surge", "sway", "yaw")},
    **{f"exponent_{a}": ("", f"{a}: force proportional to |command|^exponent")
       for a in ("surge", "sway", "yaw")},
})


def gate_settings(sec) -> GateSettings:
    """The gate's keys of a validated ``[bridge]`` section (sim.config._Section)."""
    d = GateSettings()
    return GateSettings(
        max_speed_m_s=sec.number("gate_max_speed_m_s", d.max_speed_m_s, positive=True),
        max_accel_m_s2=sec.number("gate_max_accel_m_s2", d.max_accel_m_s2, positive=True),
        max_yaw_rate_rad_s=math.radians(sec.number(
            "gate_max_yaw_rate_deg_s", math.degrees(d.max_yaw_rate_rad_s), positive=True)),
        position_noise_m=sec.number("gate_position_noise_m", d.position_noise_m,
                                    non_negative=True),
        velocity_noise_m_s=sec.number("gate_velocity_noise_m_s", d.velocity_noise_m_s,
                                      non_negative=True),
        heading_noise_rad=math.radians(sec.number(
            "gate_heading_noise_deg", math.degrees(d.heading_noise_rad), non_negative=True)),
        reanchor_samples=sec.integer("gate_reanchor_samples", d.reanchor_samples, minimum=1,
                                     maximum=10_000),
    )


def robustness_settings(sec) -> dict:
    """The BridgeSettings keywords read from ``[bridge]`` for the plausibility gate, the
    timeline-jump bound and divergence detection (units in the key names)."""
    d = BridgeSettings()
    return dict(
        gate=gate_settings(sec),
        future_jump_s=sec.number("future_jump_s", d.future_jump_s, positive=True),
        divergence_path_error_m=sec.number("divergence_path_error_m",
                                           d.divergence_path_error_m, positive=True),
        divergence_at_bound_s=sec.number("divergence_at_bound_s", d.divergence_at_bound_s,
                                         positive=True),
    )


def bridge_settings(config: Config, **overrides) -> BridgeSettings:
    """[bridge] of the scenario file, validated; keyword overrides (from the command
    line) win over the file. Raises ConfigError."""
    sec = config.section("bridge")
    d = BridgeSettings()
    try:
        s = BridgeSettings(
            encoder=_choice(sec, "encoder", d.encoder),
            velocity_source=_choice(sec, "velocity_source", d.velocity_source),
            position_source=_choice(sec, "position_source", d.position_source),
            vehicle_system_id=sec.integer("vehicle_system_id", 1, minimum=1, maximum=255),
            vehicle_component_id=sec.integer("vehicle_component_id", 1, minimum=0, maximum=255),
            system_id=sec.integer("system_id", d.system_id, minimum=1, maximum=255),
            component_id=sec.integer("component_id", d.component_id, minimum=1, maximum=255),
            telemetry_timeout_s=sec.number("telemetry_timeout_s", d.telemetry_timeout_s,
                                           positive=True),
            max_skew_s=sec.number("max_skew_s", d.max_skew_s, non_negative=True),
            max_gap_s=sec.number("max_gap_s", d.max_gap_s, positive=True),
            keepalive_s=sec.number("keepalive_s", d.keepalive_s, positive=True),
            status_period_s=sec.number("status_period_s", d.status_period_s, positive=True),
            report_hz=sec.number("report_hz", d.report_hz, positive=True),
            water_velocity_name=sec.string("water_velocity_name", d.water_velocity_name),
            water_wait_s=sec.number("water_wait_s", d.water_wait_s, positive=True),
            gnss_dead_reckoning_s=sec.number("gnss_dead_reckoning_s",
                                             d.gnss_dead_reckoning_s, non_negative=True),
            gnss_settle_s=sec.number("gnss_settle_s", d.gnss_settle_s, non_negative=True),
            position_lost=sec.string("position_lost", d.position_lost, ("hold", "zero")),
            resume_dead_zone_m=sec.number("resume_dead_zone_m", d.resume_dead_zone_m,
                                          non_negative=True),
            origin=config.origin,
            limits=Limits(
                max_speed_m_s=sec.number("max_speed_m_s", Limits.max_speed_m_s, positive=True),
                max_position_m=sec.number("max_position_m", Limits.max_position_m,
                                          positive=True),
                max_yaw_rate_rad_s=math.radians(sec.number(
                    "max_yaw_rate_deg_s", math.degrees(Limits.max_yaw_rate_rad_s),
                    positive=True))),
            rc=config.rc,
            error_feedback=sec.boolean("error_feedback", d.error_feedback),
            mixer_region=sec.string("mixer_region", d.mixer_region, codecs.MIXER_REGIONS),
            **robustness_settings(sec),
            observer=estimator_settings(config),
            calibration=calibration.read(sec.table("calibration", {}),
                                         config.scenario.model.tau_max),
        )
    except ValueError as exc:
        raise sec.fail(None, str(exc)) from None
    sec.finish()
    if len(s.water_velocity_name.encode()) > 10:
        raise sec.fail("water_velocity_name", "DEBUG_VECT names have at most 10 characters")
    overrides = {k: v for k, v in overrides.items() if v is not None}
    return replace(s, **overrides)


def _choice(sec, key, default):
    enum = type(default)
    return enum(sec.string(key, default.value, tuple(e.value for e in enum)))


