"""Plausibility of each telemetry sample against the last accepted one of its stream.

A field can be in range and still impossible: a 10 km position jump between two
samples 50 ms apart implies 200 km/s. :class:`PlausibilityGate` compares each in-order
sample with the last one accepted on the same stream:

* position: displacement ≤ ``max_speed_m_s``·dt + ``position_noise_m`` (speed);
* ground velocity (in the position message) and water velocity: change ≤
  ``max_accel_m_s2``·dt + ``velocity_noise_m_s`` (acceleration);
* heading: |Δψ| (wrapped) ≤ ``max_yaw_rate_rad_s``·dt + ``heading_noise_rad`` (yaw rate).

A sample that fails is rejected with a reason (``implausible_speed``,
``implausible_acceleration``, ``implausible_yaw_rate``), counted by the caller. If
the vehicle really did jump (an EKF re-initialised, a GNSS re-acquired), the samples
keep arriving at the new place and agree with *each other*: after
``reanchor_samples`` consecutive rejected samples of a stream, each plausible against
the one before it, the newest is accepted and the verdict is ``"reanchor"``; the
bridge then re-seats γ at the path point nearest the new position and resets the
anti-windup filter. An accepted sample in between (the genuine stream interleaved with
a glitch or a forger) clears the chain, so interleaved junk never re-anchors.

The ``[bridge]`` keys are ``gate_max_speed_m_s``, ``gate_max_accel_m_s2``,
``gate_max_yaw_rate_deg_s``, ``gate_position_noise_m``, ``gate_velocity_noise_m_s``,
``gate_heading_noise_deg`` and ``gate_reanchor_samples``, read by
:func:`bridge.core.settings.gate_settings`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from sim.wire.codecs import Attitude, Position, WaterVelocity


@dataclass(frozen=True)
class GateSettings:
    max_speed_m_s: float = 15.0          # ~30 kn: faster than the vessels this is for
    max_accel_m_s2: float = 10.0
    max_yaw_rate_rad_s: float = math.radians(120.0)
    position_noise_m: float = 5.0        # allowance for GNSS/EKF noise on one sample
    velocity_noise_m_s: float = 2.0
    heading_noise_rad: float = math.radians(15.0)
    reanchor_samples: int = 20           # 1 s of samples at 20 Hz

    def __post_init__(self) -> None:
        for k in ("max_speed_m_s", "max_accel_m_s2", "max_yaw_rate_rad_s"):
            v = getattr(self, k)
            if not (math.isfinite(v) and v > 0.0):
                raise ValueError(f"gate {k} must be positive and finite")
        for k in ("position_noise_m", "velocity_noise_m_s", "heading_noise_rad"):
            v = getattr(self, k)
            if not (math.isfinite(v) and v >= 0.0):
                raise ValueError(f"gate {k} must be finite and not negative")
        if not self.reanchor_samples >= 1:
            raise ValueError("gate reanchor_samples must be at least 1")


def _wrap(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


class PlausibilityGate:
    """Per stream: the last accepted sample, and the chain of consistent rejected ones."""

    def __init__(self, settings: GateSettings):
        self.s = settings
        self._last: dict[str, object] = {}
        self._chain: dict[str, tuple[object, int]] = {}  # kind → (newest rejected, count)

    def reset(self) -> None:
        self._last.clear()
        self._chain.clear()

    def why_implausible(self, ref, sample) -> str | None:
        """Reason ``sample`` cannot follow ``ref`` (same stream, sample newer), or None."""
        s = self.s
        dt = max((sample.t_us - ref.t_us) / 1e6, 0.0)
        if isinstance(sample, Position):
            d = math.hypot(sample.north_m - ref.north_m, sample.east_m - ref.east_m)
            if not d <= s.max_speed_m_s * dt + s.position_noise_m:
                return "implausible_speed"
            dv = math.hypot(sample.v_north_m_s - ref.v_north_m_s,
                            sample.v_east_m_s - ref.v_east_m_s)
        elif isinstance(sample, WaterVelocity):
            dv = math.hypot(sample.u_m_s - ref.u_m_s, sample.v_m_s - ref.v_m_s)
        elif isinstance(sample, Attitude):
            if not abs(_wrap(sample.yaw_rad - ref.yaw_rad)) <= (s.max_yaw_rate_rad_s * dt
                                                                 + s.heading_noise_rad):
                return "implausible_yaw_rate"
            return None
        else:
            return None
        if not dv <= s.max_accel_m_s2 * dt + s.velocity_noise_m_s:
            return "implausible_acceleration"
        return None

    def check(self, kind: str, sample) -> str | None:
        """None: accept; "reanchor": accept, the vehicle has moved; else a reason."""
        ref = self._last.get(kind)
        why = None if ref is None else self.why_implausible(ref, sample)
        if why is None:
            self._last[kind] = sample
            self._chain.pop(kind, None)
            return None
        prev = self._chain.get(kind)
        if prev is not None and self.why_implausible(prev[0], sample) is None:
            n = prev[1] + 1
        else:
            n = 1
        if n >= self.s.reanchor_samples:
            self._last[kind] = sample
            self._chain.pop(kind, None)
            return "reanchor"
        self._chain[kind] = (sample, n)
        return why
