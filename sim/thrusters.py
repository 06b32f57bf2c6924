"""Thrusters of the bundled vessel: servo PWM → thrust per thruster → τ = B f.

Each thruster sits at (x, y) [m] in the body frame (x forward, y starboard), pushes
along ``direction_deg`` (0 = forward, 90 = starboard) and gives, for a servo pulse
``pwm`` [µs] on its channel,

    u = clip((pwm − trim) / range, −1, 1),    u = 0 inside ±deadband of trim or pwm = 0,
    f = f_max · u          ("linear")    or    f = f_max · u |u|    ("quadratic", as
                                               ArduSub's SITL thrusters).

The body wrench is τ = B f with column i of B = (cos α_i, sin α_i, x_i sin α_i − y_i cos α_i).

A layout drives the axes it names (``[thrusters] axes``, by default the vessel's ``[vessel]
actuated``, else all three): a skid-steer pair drives surge and yaw and must leave sway's row
of B at zero.

The default layout (``DEFAULT_LAYOUT``) is four horizontal thrusters at 45° in the pattern
of ArduSub's vectored frame (motors 1–4; motors 5–6 are vertical and do nothing at the
surface), sized for the paper's example: see docs/ardupilot.md. Pure maths, no I/O.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

CURVES = ("linear", "quadratic")
TRIM_US = 1500
RANGE_US = 400       # ArduSub's outputs span 1100–1900 µs (MOT_PWM_MIN/MAX)
MAX_CHANNELS = 32    # the firmware's servo packet holds 16 or 32 channels


@dataclass(frozen=True)
class Thruster:
    channel: int            # servo output channel, 1-based (SERVO1 = motor 1)
    x_m: float
    y_m: float
    direction_deg: float
    max_thrust_N: float
    curve: str = "linear"
    deadband_us: float = 0.0

    def __post_init__(self) -> None:
        if not 1 <= self.channel <= MAX_CHANNELS:
            raise ValueError(f"channel must be within 1..{MAX_CHANNELS}, got {self.channel}")
        if not (math.isfinite(self.max_thrust_N) and self.max_thrust_N > 0):
            raise ValueError("max_thrust_N must be positive")
        if self.curve not in CURVES:
            raise ValueError(f"curve must be one of {', '.join(CURVES)}; got {self.curve!r}")
        if not 0.0 <= self.deadband_us < RANGE_US:
            raise ValueError(f"deadband_us must be within 0..{RANGE_US}, got "
                             f"{self.deadband_us:g}")

    @property
    def column(self) -> tuple[float, float, float]:
        """Its column of B: the wrench of one newton of its thrust."""
        a = math.radians(self.direction_deg)
        c, s = math.cos(a), math.sin(a)
        return (c, s, self.x_m * s - self.y_m * c)

    def command(self, pwm: int) -> float:
        """The normalised command u ∈ [−1, 1] of a servo pulse (0 µs: no output)."""
        if pwm <= 0 or abs(pwm - TRIM_US) <= self.deadband_us:
            return 0.0
        return max(-1.0, min(1.0, (pwm - TRIM_US) / RANGE_US))

    def thrust(self, pwm: int) -> float:
        """Thrust [N] of a servo pulse."""
        u = self.command(pwm)
        return self.max_thrust_N * (u if self.curve == "linear" else u * abs(u))

    def pwm_for(self, thrust_N: float) -> float:
        """The pulse [µs, not rounded] giving ``thrust_N`` (saturated at ±f_max); the
        inverse of :meth:`thrust` outside the deadband."""
        r = max(-1.0, min(1.0, thrust_N / self.max_thrust_N))
        u = r if self.curve == "linear" else math.copysign(math.sqrt(abs(r)), r)
        return TRIM_US + RANGE_US * u


AXES = ("surge", "sway", "yaw")


@dataclass(frozen=True)
class Allocation:
    """The thrusters and the axes they are meant to drive (``axes``, of surge, sway, yaw:
    all three by default; an underactuated layout, e.g. a skid-steer pair, names the axes
    it has and must leave the others alone: those rows of B are zero)."""

    thrusters: tuple[Thruster, ...]
    axes: tuple[str, ...] = AXES

    def __post_init__(self) -> None:
        if not self.thrusters:
            raise ValueError("at least one thruster is needed")
        chans = [t.channel for t in self.thrusters]
        if len(set(chans)) != len(chans):
            raise ValueError("two thrusters on one servo channel")
        if not self.axes or any(a not in AXES for a in self.axes) or \
                len(set(self.axes)) != len(self.axes):
            raise ValueError(f"axes must be distinct names of {', '.join(AXES)}")
        if self.axes == AXES:
            if np.linalg.matrix_rank(self.B) < 3:
                raise ValueError("the thrusters do not span surge, sway and yaw (rank of B < 3)")
            return
        rows = [AXES.index(a) for a in self.axes]
        if np.linalg.matrix_rank(self.B[rows]) < len(rows):
            raise ValueError(f"the thrusters do not span {', '.join(self.axes)}")
        for i, a in enumerate(AXES):
            if i not in rows and np.max(np.abs(self.B[i])) > 1e-9:
                raise ValueError(f"the thrusters push on {a}, which axes leaves out")

    @property
    def B(self) -> np.ndarray:
        """The 3×n allocation matrix: τ = B f."""
        return np.array([t.column for t in self.thrusters]).T

    @property
    def f_max(self) -> np.ndarray:
        return np.array([t.max_thrust_N for t in self.thrusters])

    def thrusts(self, pwm) -> np.ndarray:
        """Thrust per thruster [N] from the servo pulses (pwm[k] is channel k + 1)."""
        n = len(pwm)
        return np.array([t.thrust(pwm[t.channel - 1]) if t.channel <= n else 0.0
                         for t in self.thrusters])

    def wrench(self, pwm) -> tuple[float, float, float]:
        """τ = (X [N], Y [N], N [N m]) from the servo pulses."""
        tau = self.B @ self.thrusts(pwm)
        return (float(tau[0]), float(tau[1]), float(tau[2]))

    def allocate(self, tau) -> tuple[np.ndarray, bool]:
        """f = B⁺ τ (least-norm; an axis the layout lacks is left out); if a thruster would
        exceed its maximum, f is scaled down as a whole (the direction of τ kept).
        Returns (f, saturated)."""
        f = np.linalg.pinv(self.B) @ np.asarray(tau, dtype=float)
        ratio = float(np.max(np.abs(f) / self.f_max))
        return (f / ratio, True) if ratio > 1.0 else (f, False)

    def pwm_for(self, f) -> list[float]:
        """Pulses per thruster for thrusts ``f`` (thruster order)."""
        return [t.pwm_for(float(fi)) for t, fi in zip(self.thrusters, f, strict=True)]


#: ArduSub's SUB_FRAME_VECTORED factors for motors 1–4 (AP_Motors6DOF.cpp): (yaw,
#: forward, lateral); the motor output is clip(Σ factor · input, −1, 1) → 1500 ± 400 µs.
VECTORED_FACTORS = ((1.0, -1.0, 1.0), (-1.0, -1.0, -1.0), (-1.0, 1.0, 1.0), (1.0, 1.0, -1.0))


def vectored_mix(forward: float, lateral: float, yaw: float) -> list[int]:
    """The 16 servo pulses ArduSub's vectored mixer gives for normalised pilot inputs
    (MANUAL mode: forward, lateral, yaw ∈ [−1, 1]); channels 5–16 neutral. As the firmware,
    the pulse is truncated to whole µs."""
    out = [TRIM_US] * 16
    for i, (fy, ff, fl) in enumerate(VECTORED_FACTORS):
        u = max(-1.0, min(1.0, fy * yaw + ff * forward + fl * lateral))
        out[i] = int(TRIM_US + RANGE_US * u)
    return out


#: ArduRover's FRAME_TYPE_OMNIX factors for motors 1–4 (AP_MotorsUGV::setup_omni):
#: (throttle, steering, lateral).
OMNIX_FACTORS = ((1.0, -1.0, -1.0), (1.0, -1.0, 1.0), (1.0, 1.0, -1.0), (1.0, 1.0, 1.0))


def omnix_manual_mix(throttle: float, steering: float, lateral: float) -> list[int]:
    """The 16 servo pulses ArduRover's MANUAL mode gives an OmniX frame for normalised
    pilot inputs (each in [−1, 1]); outputs 5–16 neutral. Mode.cpp's
    get_pilot_desired_steering_and_throttle first divides throttle and steering by
    |throttle| + |steering| when above 1 (every frame with skid steering, omni included);
    output_omni then gives each motor Σ factor · input and divides every motor by the
    largest |output| above 1. Pulses truncated to whole µs, as the firmware's."""
    sat = abs(throttle) + abs(steering)
    if sat > 1.0:
        throttle, steering = throttle / sat, steering / sat
    out = [ft * throttle + fs * steering + fl * lateral for ft, fs, fl in OMNIX_FACTORS]
    largest = max(1.0, *(abs(v) for v in out))
    pwm = [TRIM_US] * 16
    for i, v in enumerate(out):
        pwm[i] = int(TRIM_US + RANGE_US * v / largest)
    return pwm


#: f_max so that full forward (all four at ±f_max) gives 600 N: 600 / (4 cos 45°)
DEFAULT_MAX_THRUST_N = 600.0 / (4.0 * math.cos(math.radians(45.0)))
#: (channel, x, y, direction) of ArduSub's vectored motors 1–4, in its mixer's pattern:
#: motor 1 front right pushing back-right (forward −1, lateral +1), and so on. Close to the
#: centre (±5 cm): full yaw is 4 f_max (0.05 + 0.05)/√2 = 60 N m, so that one microsecond
#: on the motors (the firmware's outputs are whole µs) is 0.15 N m, against the paper's
#: 8.3 N m peak and about 0.3 N m on the path (at ±0.5 m it was 1.5 N m per µs)
DEFAULT_GEOMETRY = ((1, 0.05, 0.05, 135.0), (2, 0.05, -0.05, -135.0),
                    (3, -0.05, 0.05, 45.0), (4, -0.05, -0.05, -45.0))
DEFAULT_LAYOUT = Allocation(tuple(
    Thruster(ch, x, y, d, DEFAULT_MAX_THRUST_N) for ch, x, y, d in DEFAULT_GEOMETRY))


def pilot_full_scale(alloc: Allocation, yaw_scale: float = 1.0) -> tuple[float, float, float]:
    """The wrench of full forward, full lateral and full yaw alone through ArduSub's vectored
    mixer and these thrusters (yaw_scale = ACRO_YAW_P / 4.5, MANUAL mode's yaw factor):
    the encoder full scales that make the firmware's chain linear with a linear curve."""
    out = []
    for k, (fw, lat, yaw) in enumerate(((1.0, 0.0, 0.0), (0.0, 1.0, 0.0),
                                        (0.0, 0.0, yaw_scale))):
        u = [max(-1.0, min(1.0, fy * yaw + ff * fw + fl * lat))
             for fy, ff, fl in VECTORED_FACTORS]
        pwm = [TRIM_US + RANGE_US * x for x in u] + [TRIM_US] * 12
        out.append(alloc.wrench(pwm)[k])
    return tuple(out)


def _describe_keys() -> None:
    from sim.config import describe
    describe("thrusters", {"thruster": ("", "one [[thrusters.thruster]] table per thruster"),
                           "axes": ("", "the axes the layout pushes on", "[vessel] actuated")})
    describe("thrusters.thruster[]", {
        "channel": ("", "servo output, 1-based"),
        "x_m": ("m", "position, body frame, forward"),
        "y_m": ("m", "position, body frame, starboard"),
        "direction_deg": ("deg", "thrust direction: 0 forward, 90 starboard"),
        "max_thrust_N": ("N", "thrust at full output"),
        "curve": ("", "linear or quadratic (f proportional to u|u|)"),
        "deadband_us": ("us", "deadband, +- about 1500 us"),
    })


_describe_keys()


def from_config(config) -> Allocation:
    """The ``[thrusters]`` section of a loaded config (sim.config.Config), or the default
    layout without one. Raises sim.config.ConfigError (one line naming the key)."""
    from sim.config import ConfigError

    if "thrusters" not in config.sections:
        return DEFAULT_LAYOUT
    sec = config.section("thrusters")
    # the vessel's own axes by default ([vessel] actuated), all three without it
    actuated = getattr(config.scenario.model, "actuated", AXES)
    axes = sec.get("axes", list(actuated))
    if not (isinstance(axes, list) and all(isinstance(a, str) for a in axes)):
        raise sec.fail("axes", f"must be a list of names of {', '.join(AXES)}")
    raw = sec.get("thruster")
    if not isinstance(raw, list) or not raw:
        raise sec.fail("thruster", "must be a non-empty array of tables "
                                   "[[thrusters.thruster]]")
    out = []
    for i, item in enumerate(raw):
        if not isinstance(item, dict):
            raise sec.fail(f"thruster[{i}]", "must be a table")
        t = sec.child(item, f"thrusters.thruster[{i}]")
        fields = dict(
            channel=t.integer("channel", minimum=1, maximum=MAX_CHANNELS),
            x_m=t.number("x_m"), y_m=t.number("y_m"),
            direction_deg=t.number("direction_deg"),
            max_thrust_N=t.number("max_thrust_N", positive=True),
            curve=t.string("curve", "linear", CURVES),
            deadband_us=t.number("deadband_us", 0.0, non_negative=True))
        t.finish()
        try:
            out.append(Thruster(**fields))
        except ValueError as exc:
            raise t.fail(None, str(exc)) from None
    sec.finish()
    try:
        return Allocation(tuple(out), tuple(axes))
    except ValueError as exc:
        raise ConfigError(f"{sec.source}: thrusters: {exc}") from None
