"""Pure codecs between MAVLink messages and SI quantities (``docs/mavlink-interface.md``).

* telemetry in: ``ATTITUDE``, ``LOCAL_POSITION_NED``, ``GLOBAL_POSITION_INT`` and the
  water-relative velocity ``DEBUG_VECT "VEL_WATER"`` → small frozen samples on the
  vehicle's clock, or :class:`Rejected` with a reason that the caller counts;
* setpoints: the table :data:`SETPOINT_CODECS`, one entry per encoder (``MANUAL_CONTROL``,
  ``RC_CHANNELS_OVERRIDE``, ``SET_ACTUATOR_CONTROL_TARGET``): τ (already saturated,
  normalised by ``tau_max``) → message for the bridge, message → τ / tau_max for the
  vehicle (the plant);
* the bridge's own state for a ground station: ``DEBUG_VECT``/``NAMED_VALUE_FLOAT``.

No sockets, no clocks: messages are built with the dialect's message classes and
sent by whoever owns the link.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Callable
from dataclasses import dataclass
from enum import StrEnum

from .geodesy import ned_from_geodetic
from .mav import UINT16_MAX, mavlink

Vec3 = tuple[float, float, float]

WATER_VELOCITY_NAME = "VEL_WATER"
#: DEBUG_VECT names of the bridge's own reports (10 characters at most).
TAU_REPORT_NAME = "VG_TAU"      # commanded τ [N, N, N·m] of one control step, time = its state
ERROR_REPORT_NAME = "VG_ERR"    # path error [m], heading error [rad], ζ [m/s]
CURRENT_REPORT_NAME = "VG_VC"   # v̂_c north, east [m/s], γ
MANUAL_CONTROL_SCALE = 1000
MANUAL_CONTROL_Z_NEUTRAL = 500  # ArduSub's legacy 0..1000 throttle: 500 is neutral


# ---- telemetry in ---------------------------------------------------------------------


class Rejected(Exception):
    """A message that decodes but must not be used (telemetry here, setpoints in the
    plant); ``reason`` is a counter key."""

    def __init__(self, reason: str, detail: str):
        super().__init__(f"{reason}: {detail}")
        self.reason = reason
        self.detail = detail


# Samples carry the vehicle's clock as integer microseconds (exact differences: a
# 50 ms step is exactly 0.05 s, as in the in-process loop).


@dataclass(frozen=True, slots=True)
class Attitude:
    t_us: int
    yaw_rad: float
    yaw_rate_rad_s: float


@dataclass(frozen=True, slots=True)
class Position:
    """Local NED position and, when the message has it, ground velocity (NED)."""

    t_us: int
    north_m: float
    east_m: float
    v_north_m_s: float
    v_east_m_s: float


@dataclass(frozen=True, slots=True)
class GlobalPosition:
    t_us: int
    lat_deg: float
    lon_deg: float
    v_north_m_s: float
    v_east_m_s: float

    def to_local(self, origin: tuple[float, float]) -> Position:
        n, e = ned_from_geodetic(self.lat_deg, self.lon_deg, *origin)
        return Position(self.t_us, n, e, self.v_north_m_s, self.v_east_m_s)


@dataclass(frozen=True, slots=True)
class WaterVelocity:
    """ν_r = (u_r, v_r, r): body-frame velocity relative to the water."""

    t_us: int
    u_m_s: float
    v_m_s: float
    r_rad_s: float


@dataclass(frozen=True)
class Limits:
    """Plausibility limits: anything beyond is a corrupt or hostile field, not a vessel."""

    max_speed_m_s: float = 25.0
    max_yaw_rate_rad_s: float = 6.0
    max_position_m: float = 1.0e5  # from the local origin: a path-following vessel's range


def _check(name: str, *fields: tuple[str, float, float]) -> None:
    """Each (field, value, bound): |value| ≤ bound, which NaN and ±inf fail too."""
    for what, value, bound in fields:
        if not abs(value) <= bound:
            if not math.isfinite(value):
                raise Rejected("non_finite", f"{name}.{what} is {value}")
            raise Rejected("out_of_range", f"{name}.{what} = {value:g} beyond ±{bound:g}")


def decode_telemetry(msg, limits: Limits = Limits(),
                     water_velocity_name: str = WATER_VELOCITY_NAME):
    """One MAVLink message → Attitude / Position / GlobalPosition / WaterVelocity.

    Returns None for message types the controller does not use. Raises Rejected for
    non-finite or implausible fields.
    """
    typ = msg.get_type()
    if typ == "ATTITUDE":
        _check(typ, ("roll", msg.roll, 2.0 * math.pi), ("pitch", msg.pitch, 2.0 * math.pi),
               ("yaw", msg.yaw, 2.0 * math.pi),
               ("yawspeed", msg.yawspeed, limits.max_yaw_rate_rad_s))
        return Attitude(msg.time_boot_ms * 1000, msg.yaw, msg.yawspeed)
    if typ == "LOCAL_POSITION_NED":
        _check(typ, ("x", msg.x, limits.max_position_m), ("y", msg.y, limits.max_position_m),
               ("vx", msg.vx, limits.max_speed_m_s), ("vy", msg.vy, limits.max_speed_m_s))
        return Position(msg.time_boot_ms * 1000, msg.x, msg.y, msg.vx, msg.vy)
    if typ == "GLOBAL_POSITION_INT":
        if msg.lat == 0 and msg.lon == 0:
            raise Rejected("no_fix", "GLOBAL_POSITION_INT at 0,0 (no position yet)")
        vn, ve = msg.vx * 1e-2, msg.vy * 1e-2
        _check(typ, ("lat", msg.lat * 1e-7, 90.0), ("lon", msg.lon * 1e-7, 180.0),
               ("vx", vn, limits.max_speed_m_s), ("vy", ve, limits.max_speed_m_s))
        return GlobalPosition(msg.time_boot_ms * 1000, msg.lat * 1e-7, msg.lon * 1e-7, vn, ve)
    if typ == "DEBUG_VECT":
        name = msg.name.rstrip("\x00") if isinstance(msg.name, str) else msg.name
        if name != water_velocity_name:
            return None
        _check(name, ("x", msg.x, limits.max_speed_m_s), ("y", msg.y, limits.max_speed_m_s),
               ("z", msg.z, limits.max_yaw_rate_rad_s))
        return WaterVelocity(int(msg.time_usec), msg.x, msg.y, msg.z)
    return None


# ---- setpoints out --------------------------------------------------------------------


@dataclass(frozen=True)
class RcMapping:
    """RC_CHANNELS_OVERRIDE channels (1-based) and PWM scaling.

    Defaults follow ArduPilot Rover's omni/vectored MANUAL mode: throttle (ch 3) →
    surge, the RCMAP_YAW channel (ch 4, lateral on Rover) → sway, the RCMAP_ROLL
    channel (ch 1, steering) → yaw.

    ``surge_steps``, ``sway_steps``, ``yaw_steps``: the steps each side of trim the axis is
    commanded in (0: whole µs). ArduPilot reads an RC input as an integer ``control_in``
    (RC_Channel::pwm_to_angle_dz_trim, integer division, truncated towards zero): Rover's
    throttle and lateral ±100 (1 % steps, 4 µs at ±400 µs), steering ±4500 centidegrees;
    its mixer then sends each motor a pulse of range × control_in / high µs, truncated to a
    whole µs. With 100 steps on a ±400 µs input every pulse is k × 4 µs, which the
    firmware reads exactly (k %, or 45 k centidegrees) and passes on as exactly 4 k µs to
    the motors; finer pulses are truncated twice (steering: 1 µs in reads 11
    centidegrees, 0.98 µs out, truncated to 0 on one side). Where a step spans 2 µs or
    more the encoder sends k × range / steps µs and the vehicle's side reads the pulse as
    the firmware does (:meth:`axis_quanta` is the quantum for error feedback).
    """

    surge_channel: int = 3
    sway_channel: int = 4
    yaw_channel: int = 1
    trim_us: int = 1500
    range_us: int = 500
    surge_steps: int = 0
    sway_steps: int = 0
    yaw_steps: int = 0

    def stepped(self, axis: int) -> int:
        """The firmware's steps of ``axis`` (0 surge, 1 sway, 2 yaw) where they are coarser
        than 2 µs each, else 0 (the µs is the quantum)."""
        steps = (self.surge_steps, self.sway_steps, self.yaw_steps)[axis]
        return steps if 0 < steps and 2 * steps <= self.range_us else 0

    def axis_quanta(self) -> Vec3:
        """The quantum of each normalised axis between the controller and the firmware's
        reading: one firmware step, or one µs."""
        return tuple(1.0 / (self.stepped(i) or self.range_us) for i in range(3))

    def __post_init__(self) -> None:
        chans = (self.surge_channel, self.sway_channel, self.yaw_channel)
        if len(set(chans)) != 3 or not all(1 <= c <= 18 for c in chans):
            raise ValueError("RC channels must be three distinct channels in 1..18")
        if not (0 < self.range_us and 0 < self.trim_us - self.range_us
                and self.trim_us + self.range_us < UINT16_MAX - 1):
            raise ValueError("PWM trim ± range must stay inside 1..65533 µs")
        if min(self.surge_steps, self.sway_steps, self.yaw_steps) < 0:
            raise ValueError("input steps must be 0 (as many as µs) or positive")


def normalise(tau: Vec3, tau_max: Vec3) -> Vec3:
    """τ / tau_max per axis, clipped to [−1, 1]."""
    return (max(-1.0, min(1.0, tau[0] / tau_max[0])), max(-1.0, min(1.0, tau[1] / tau_max[1])),
            max(-1.0, min(1.0, tau[2] / tau_max[2])))


#: The regions of normalised commands an autopilot's mixer passes linearly (``[bridge]
#: mixer_region``): "box" each axis within ±1 (the mixer takes any combination as asked);
#: "vectored" |surge| + |sway| + |yaw| ≤ 1, the region where no motor of ArduSub's
#: vectored frame (factors ±1 on every axis) clamps — outside it the firmware clamps each
#: motor and the wrench the vessel gets is not the one asked for; "omni" what ArduRover's
#: MANUAL mode does to the inputs of a skid-steering or omni frame (OmniX), exactly
#: (:func:`into_mixer_region`).
MIXER_REGIONS = ("box", "vectored", "omni")


def into_mixer_region(n: Vec3, region: str) -> tuple[Vec3, bool]:
    """The normalised command ``n`` (each axis in [−1, 1]: surge, sway, yaw) brought into
    the mixer's linear ``region``, and whether it was changed.

    "vectored": scaled as a whole into |surge| + |sway| + |yaw| ≤ 1, its direction kept
    (ArduSub clamps each motor outside it; the bridge scales first so that none clamps).

    "omni": the two scalings ArduRover itself applies, in its order, so that the wrench
    the observer is told is the one the motors give. ``Mode::get_pilot_desired_steering_
    and_throttle`` (Rover/mode.cpp), on every frame with skid steering (omni frames
    included), divides throttle and steering (not lateral) by |throttle| + |steering|
    when that exceeds 1; then ``AP_MotorsUGV::output_omni`` gives motor i throttle·T_i +
    steering·S_i + lateral·L_i and scales every motor back by the largest |output| when it
    exceeds 1 — with OmniX's factors (T, S, L) = (1, ±1, ±1), all four sign pairs, that is
    |throttle| + |steering| + |lateral|. The direction is not kept where both act: (1, 0.5,
    1) (surge, sway, yaw) becomes (0.5, 0.5, 0.5)/1.5, not (1, 0.5, 1)/2.5. On a skid-steer
    pair (no sway) ``output_skid_steering`` then scales nothing more (MOT_THST_ASYM 1:
    max(t + |s|, |s| − t) = |t| + |s| ≤ 1), so the region is its chain too."""
    if region == "vectored":
        s = abs(n[0]) + abs(n[1]) + abs(n[2])
        if s > 1.0:
            return (n[0] / s, n[1] / s, n[2] / s), True
    elif region == "omni":
        thr, lat, steer = n
        a = abs(thr) + abs(steer)
        if a > 1.0:  # the mode: throttle and steering together, lateral untouched
            thr, steer = thr / a, steer / a
        m = abs(thr) + abs(steer) + abs(lat)
        if m > 1.0:  # output_omni: every motor back by the largest
            thr, lat, steer = thr / m, lat / m, steer / m
        if a > 1.0 or m > 1.0:
            return (thr, lat, steer), True
    return n, False


#: RC channel values that carry no command: UINT16_MAX and 0 ("ignore" per the spec on
#: channels 1-8 / 9-18) and UINT16_MAX − 1 ("release to RC" on 9-18). Read as a PWM they
#: would be full thrust, so they count as zero on that axis.
RC_NO_COMMAND = frozenset({0, UINT16_MAX, UINT16_MAX - 1})
INT16_MAX = 32767
_F32X8 = struct.Struct("<8f")


@dataclass(frozen=True, slots=True)
class Setpoint:
    """A decoded setpoint: each axis (surge, sway, yaw) normalised to [−1, 1].

    ``time_usec`` is the stamp SET_ACTUATOR_CONTROL_TARGET carries (None for the others);
    ``clipped`` says whether any axis was beyond ±1 before clipping.
    """

    message_type: str
    tau_norm: Vec3
    time_usec: int | None = None
    clipped: bool = False


@dataclass(frozen=True)
class SetpointCodec:
    """One way of carrying the wrench to the vehicle: an entry of :data:`SETPOINT_CODECS`.

    * ``name`` — the ``--encoder`` / ``[bridge] encoder`` value;
    * ``message_type``, ``message_id`` — the MAVLink message;
    * ``encode(tau_norm, target_system, target_component, time_usec, rc)`` → the message
      (the bridge's side; ``tau_norm`` = τ / tau_max per axis, in [−1, 1]);
    * ``decode(msg, system_id, component_id, rc)`` → (axes before clipping, stamp or None)
      (the vehicle's side, the plant's); raises :class:`Rejected` (``wrong_target``, …);
    * ``fields(msg)`` → the fields carrying the command at wire precision (replay compares
      them exactly);
    * ``resolution(rc)`` → the quantum of one normalised axis on the wire, the coarsest
      axis's (0 for floats: their float32 rounding is below 1e-7 of full scale); per axis
      :func:`axis_quanta`.
    """

    name: str
    message_type: str
    message_id: int
    encode: Callable[..., object]
    decode: Callable[..., tuple[Vec3, int | None]]
    fields: Callable[[object], tuple]
    resolution: Callable[[RcMapping], float]


def _check_target(msg, system_id: int, component_id: int) -> None:
    if msg.target_system != system_id or msg.target_component not in (component_id, 0):
        raise Rejected(
            "wrong_target", f"{msg.get_type()} for {msg.target_system}/{msg.target_component}")


# -- MANUAL_CONTROL: x, y, r = 1000 × axis, z at ArduSub's neutral 500 ------------------
def _manual_encode(n: Vec3, target_system, target_component, time_usec, rc):
    s = MANUAL_CONTROL_SCALE
    return mavlink.MAVLink_manual_control_message(
        target_system, round(s * n[0]), round(s * n[1]), MANUAL_CONTROL_Z_NEUTRAL,
        round(s * n[2]), 0)


def _manual_decode(msg, system_id, component_id, rc):
    if msg.target != system_id:
        raise Rejected("wrong_target", f"MANUAL_CONTROL for {msg.target}")
    # INT16_MAX marks an invalid axis: read as 0; z (throttle) is ignored
    return tuple(0.0 if a == INT16_MAX else a / MANUAL_CONTROL_SCALE
                 for a in (msg.x, msg.y, msg.r)), None


# -- RC_CHANNELS_OVERRIDE: trim + range × axis on the mapping's channels -----------------
def _rc_pulse(val: float, rc: RcMapping, axis: int) -> int:
    """The pulse for one normalised axis: trim + range × val rounded to a whole µs, or, in
    steps, trim + range × k / steps with k the nearest step (exact when range / steps is a
    whole number of µs, as the configs choose)."""
    steps = rc.stepped(axis)
    if not steps:
        return round(rc.trim_us + rc.range_us * val)
    return round(rc.trim_us + rc.range_us * round(val * steps) / steps)


def _rc_encode(n: Vec3, target_system, target_component, time_usec, rc):
    chans = [UINT16_MAX] * 8 + [0] * 10  # ignore: UINT16_MAX on 1-8, 0 on 9-18
    for axis, ch in enumerate((rc.surge_channel, rc.sway_channel, rc.yaw_channel)):
        chans[ch - 1] = _rc_pulse(n[axis], rc, axis)
    return mavlink.MAVLink_rc_channels_override_message(target_system, target_component,
                                                        *chans)


def _rc_axis(pwm: int, rc: RcMapping, axis: int = 0) -> float:
    if pwm in RC_NO_COMMAND:
        return 0.0
    steps = rc.stepped(axis)
    if not steps:
        return (pwm - rc.trim_us) / rc.range_us
    return math.trunc((pwm - rc.trim_us) * steps / rc.range_us) / steps  # as the firmware


def _rc_decode(msg, system_id, component_id, rc):
    _check_target(msg, system_id, component_id)
    return tuple(_rc_axis(getattr(msg, f"chan{ch}_raw"), rc, axis) for axis, ch in
                 enumerate((rc.surge_channel, rc.sway_channel, rc.yaw_channel))), None


# -- SET_ACTUATOR_CONTROL_TARGET: group 0, controls[3], [4], [2] (old PX4 UUV) -----------
def _actuator_encode(n: Vec3, target_system, target_component, time_usec, rc):
    controls = [0.0] * 8
    controls[2], controls[3], controls[4] = n[2], n[0], n[1]  # yaw, surge, sway
    return mavlink.MAVLink_set_actuator_control_target_message(
        time_usec, 0, target_system, target_component, controls)


def _actuator_decode(msg, system_id, component_id, rc):
    _check_target(msg, system_id, component_id)
    if msg.group_mlx != 0:
        raise Rejected("wrong_group", f"control group {msg.group_mlx}, not 0")
    controls = msg.controls
    if not all(math.isfinite(c) for c in controls):
        raise Rejected("non_finite", "SET_ACTUATOR_CONTROL_TARGET has NaN/inf")
    return (controls[3], controls[4], controls[2]), msg.time_usec


#: Every setpoint encoder, in ``--encoder`` order (the first is the default). A new
#: encoder is one entry here (and its test is tests/test_setpoint_codecs.py, which runs
#: every entry): the bridge, the plant, replay, the ground-station front and the command
#: line read this table.
SETPOINT_CODECS: tuple[SetpointCodec, ...] = (
    SetpointCodec(
        "manual_control", "MANUAL_CONTROL", mavlink.MAVLINK_MSG_ID_MANUAL_CONTROL,
        _manual_encode, _manual_decode,
        lambda m: (m.x, m.y, m.z, m.r, m.buttons),
        lambda rc: 1.0 / MANUAL_CONTROL_SCALE),
    SetpointCodec(
        "rc_override", "RC_CHANNELS_OVERRIDE", mavlink.MAVLINK_MSG_ID_RC_CHANNELS_OVERRIDE,
        _rc_encode, _rc_decode,
        lambda m: tuple(getattr(m, f"chan{i}_raw") for i in range(1, 19)),
        lambda rc: max(rc.axis_quanta())),
    SetpointCodec(
        "actuator_control_target", "SET_ACTUATOR_CONTROL_TARGET",
        mavlink.MAVLINK_MSG_ID_SET_ACTUATOR_CONTROL_TARGET,
        _actuator_encode, _actuator_decode,
        lambda m: (m.group_mlx, *_F32X8.unpack(_F32X8.pack(*m.controls))),
        lambda rc: 0.0),
)

#: name → entry, message type → entry
CODECS = {c.name: c for c in SETPOINT_CODECS}
CODEC_OF_TYPE = {c.message_type: c for c in SETPOINT_CODECS}
#: the ``--encoder`` choices
ENCODER_NAMES = tuple(c.name for c in SETPOINT_CODECS)
#: the messages that carry a setpoint, one per encoder (names and ids)
SETPOINT_TYPES = frozenset(CODEC_OF_TYPE)
SETPOINT_IDS = frozenset(c.message_id for c in SETPOINT_CODECS)

#: The encoders as an enum (``Encoder.MANUAL_CONTROL == "manual_control"``), derived from
#: the table: settings and tests may name a member, the table stays the one list.
Encoder = StrEnum("Encoder", [(c.name.upper(), c.name) for c in SETPOINT_CODECS],
                  module=__name__)
Encoder.__doc__ = "The setpoint encoders of :data:`SETPOINT_CODECS`, by name."


def encode_setpoint(encoder: str, tau_norm: Vec3, *, target_system: int,
                    target_component: int, time_usec: int, rc: RcMapping = RcMapping()):
    """A normalised wrench (each axis in [−1, 1]) → the encoder's MAVLink message."""
    codec = CODECS.get(str(encoder))
    if codec is None:
        raise ValueError(f"unknown encoder {encoder!r}")
    return codec.encode(tau_norm, target_system, target_component, time_usec, rc)


def decode_setpoint(msg, *, system_id: int, component_id: int,
                    rc: RcMapping) -> Setpoint | None:
    """A setpoint message → :class:`Setpoint`, as the vehicle reads it; None for any other
    message type.

    The inverse of :func:`encode_setpoint` (see each entry of :data:`SETPOINT_CODECS`).
    Axes are clipped to [−1, 1]. Raises Rejected for a message addressed elsewhere, a
    control group other than 0, or non-finite controls.
    """
    codec = CODEC_OF_TYPE.get(msg.get_type())
    if codec is None:
        return None
    n, stamp = codec.decode(msg, system_id, component_id, rc)
    clipped = tuple(max(-1.0, min(1.0, float(a))) for a in n)
    return Setpoint(codec.message_type, clipped, stamp, clipped != n)


def axis_quanta(encoder: str, rc: RcMapping = RcMapping()) -> Vec3:
    """The quantum of each normalised axis of ``encoder`` (for error feedback): the RC
    mapping's per axis (:meth:`RcMapping.axis_quanta`) for RC overrides, else the
    encoder's one resolution on every axis."""
    codec = CODECS.get(str(encoder))
    if codec is None:
        raise ValueError(f"unknown encoder {encoder!r}")
    if codec.name == "rc_override":
        return rc.axis_quanta()
    q = codec.resolution(rc)
    return (q, q, q)


def wrench_from_normalised(tau_norm: Vec3, tau_max: Vec3) -> Vec3:
    """τ = n × tau_max per axis [N, N, N·m]."""
    return (tau_norm[0] * tau_max[0], tau_norm[1] * tau_max[1], tau_norm[2] * tau_max[2])


def setpoint_fields(msg) -> tuple:
    """The fields of a setpoint message that carry the command, at wire precision
    (float32 for the actuator controls), for exact comparison."""
    codec = CODEC_OF_TYPE.get(msg.get_type())
    if codec is None:
        raise ValueError(f"not a setpoint message: {msg.get_type()}")
    return codec.fields(msg)


# ---- the bridge's own reports -----------------------------------------------------------


def debug_vect(name: str, time_usec: int, x: float, y: float, z: float):
    return mavlink.MAVLink_debug_vect_message(name.encode(), time_usec, x, y, z)


def named_value_float(name: str, time_boot_ms: int, value: float):
    return mavlink.MAVLink_named_value_float_message(time_boot_ms, name.encode(), value)


def statustext(text: str, severity: int = mavlink.MAV_SEVERITY_WARNING):
    return mavlink.MAVLink_statustext_message(severity, text[:50].encode())
