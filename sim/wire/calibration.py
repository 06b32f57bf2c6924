"""Calibration of the setpoint encoders: wrench τ [N, N, N·m] ⇄ normalised command.

Through an autopilot a normalised setpoint is not a force. ArduSub, for instance,
scales MANUAL_CONTROL by its pilot gain, mixes it over the thrusters, and the
thrusters have a curve and a deadband (``docs/ardupilot.md``). Per axis the vehicle's
mapping from the command c ∈ [−1, 1] to the force it produces is modelled as

    F(c) = sign(c) · G · |c|^p   for |c| > d,      F(c) = 0   for |c| ≤ d,

with G the force at full command (``full_scale_*``), d the deadband (a fraction of
full command) and p the curve exponent. :meth:`AxisCalibration.command` is its
inverse, applied by the bridge between the controller's τ and the encoder, so that the
vehicle produces about the τ the controller asked for:

* zero maps to neutral; |τ| ≥ G saturates at full command;
* the smallest command used outside the deadband is its edge d + 0.005 (a margin that
  clears an integer PWM threshold when d is identified to within it); above the edge's
  force the inverse is exact: ``command(force(c)) == c`` for every |c| ≥ d + 0.005;
* a smaller |τ| cannot be produced exactly: it rounds to zero below half the deadband's
  force gap G·d^p, and to the edge above;
* the map is odd and non-decreasing.

No calibration (the default) is the linear map τ / tau_max of the encoders.
Pure: no I/O; used by the bridge (``bridge/core/bridge.py``) and by ``vesselguide calibrate``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

Vec3 = tuple[float, float, float]

AXES = ("surge", "sway", "yaw")
UNITS = ("N", "N", "N_m")
#: command just outside the deadband: 0.005 is 5 MANUAL_CONTROL units (1 µs of ArduSub
#: output at its default gain), enough to clear an integer PWM threshold
EDGE_MARGIN = 0.005


@dataclass(frozen=True)
class AxisCalibration:
    """One axis: ``full_scale`` [N or N·m] at |c| = 1, ``deadband`` d ∈ [0, 1),
    ``exponent`` p > 0."""

    full_scale: float
    deadband: float = 0.0
    exponent: float = 1.0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.full_scale) and self.full_scale > 0.0):
            raise ValueError(f"full scale must be positive, got {self.full_scale!r}")
        if not (0.0 <= self.deadband < 1.0 - EDGE_MARGIN):
            raise ValueError(f"deadband must be within 0 ≤ d < {1 - EDGE_MARGIN:g} of full "
                             f"command, got {self.deadband!r}")
        if not (math.isfinite(self.exponent) and 0.2 <= self.exponent <= 5.0):
            raise ValueError(f"exponent must be within 0.2..5, got {self.exponent!r}")

    def force(self, c: float) -> float:
        """The vehicle's model: the force of command c (clipped to ±1)."""
        a = min(abs(c), 1.0)
        if a <= self.deadband:
            return 0.0
        return math.copysign(self.full_scale * a ** self.exponent, c)

    @property
    def edge(self) -> float:
        """The smallest command used outside the deadband (0 without one)."""
        return min(1.0, self.deadband + EDGE_MARGIN) if self.deadband > 0.0 else 0.0

    def command(self, f: float) -> float:
        """The inverse: the command whose force is closest to ``f``, in [−1, 1]."""
        if not math.isfinite(f) or f == 0.0:
            return 0.0
        a = abs(f)
        if a >= self.full_scale:
            return math.copysign(1.0, f)
        c = (a / self.full_scale) ** (1.0 / self.exponent)
        if self.deadband > 0.0 and c < self.edge:
            gap = self.full_scale * self.deadband ** self.exponent
            c = self.edge if a >= 0.5 * gap else 0.0
        return math.copysign(c, f) if c else 0.0


@dataclass(frozen=True)
class Calibration:
    """Surge, sway and yaw axes."""

    surge: AxisCalibration
    sway: AxisCalibration
    yaw: AxisCalibration

    @property
    def axes(self) -> tuple[AxisCalibration, AxisCalibration, AxisCalibration]:
        return (self.surge, self.sway, self.yaw)

    @property
    def full_scale(self) -> Vec3:
        return (self.surge.full_scale, self.sway.full_scale, self.yaw.full_scale)

    def command(self, tau: Vec3) -> Vec3:
        """τ [N, N, N·m] → normalised command, each axis in [−1, 1]."""
        return (self.surge.command(tau[0]), self.sway.command(tau[1]),
                self.yaw.command(tau[2]))

    def force(self, cmd: Vec3) -> Vec3:
        """Normalised command → the τ the vehicle is modelled to produce."""
        return (self.surge.force(cmd[0]), self.sway.force(cmd[1]), self.yaw.force(cmd[2]))


SECTION = "bridge.calibration"


def read(sec, tau_max: Vec3 | None = None) -> Calibration | None:
    """``[bridge.calibration]`` (a config section view, ``sim.config._Section``) →
    Calibration, or None when the section is absent or empty. Keys, per axis A in
    surge, sway, yaw: ``full_scale_A_N`` (``full_scale_yaw_N_m``), ``deadband_A``
    (fraction of full command, default 0), ``exponent_A`` (default 1). With ``tau_max``
    the controller's saturation must not exceed the full scales. Raises ConfigError."""
    if not sec.data:
        sec.finish()
        return None
    axes = []
    for i, (axis, unit) in enumerate(zip(AXES, UNITS, strict=True)):
        key = f"full_scale_{axis}_{unit}"
        g = sec.number(key, positive=True)
        d = sec.number(f"deadband_{axis}", 0.0, non_negative=True)
        p = sec.number(f"exponent_{axis}", 1.0, positive=True)
        try:
            axes.append(AxisCalibration(g, d, p))
        except ValueError as exc:
            which = "deadband" if "deadband" in str(exc) else \
                "exponent" if "exponent" in str(exc) else "full_scale"
            name = key if which == "full_scale" else f"{which}_{axis}"
            raise sec.fail(name, str(exc)) from None
        if tau_max is not None and tau_max[i] > g * (1.0 + 1e-9):
            unit_s = "N·m" if unit == "N_m" else "N"
            raise sec.fail(key, f"{g:g} {unit_s} is below the controller's saturation "
                                f"[vessel] tau_max_{axis}_{unit} = {tau_max[i]:g}: the "
                                f"vehicle cannot produce it")
    sec.finish()
    return Calibration(*axes)


def to_toml(cal: Calibration, header: str = "") -> str:
    """The ``[bridge.calibration]`` section as TOML text (``header``: comment lines)."""
    lines = [f"# {h}" if h else "#" for h in header.splitlines()] if header else []
    lines.append(f"[{SECTION}]")
    for axis, unit, ax in zip(AXES, UNITS, cal.axes, strict=True):
        lines.append(f"full_scale_{axis}_{unit} = {ax.full_scale:.4g}")
        lines.append(f"deadband_{axis} = {ax.deadband:.4g}")
        lines.append(f"exponent_{axis} = {ax.exponent:.4g}")
    return "\n".join(lines) + "\n"


__all__ = ["AXES", "AxisCalibration", "Calibration", "EDGE_MARGIN", "SECTION", "read",
           "to_toml"]
