"""What the vessel's sensors report: the plant's truth plus seeded Gaussian noise.

One :class:`SensorReading` is taken per publication instant and every message of that
instant reports it, so ATTITUDE and DEBUG_VECT "VEL_WATER" carry the same yaw rate (one
gyro) and LOCAL_POSITION_NED and GLOBAL_POSITION_INT the same fix. No MAVLink here: the
endpoint (``sim.mavlink_plant``) puts readings on the wire.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from controller.paths import wrap_angle

from .plant import Plant, PlantState


@dataclass(frozen=True)
class SensorNoise:
    """Standard deviations of the zero-mean Gaussian noise on each measured quantity.

    Zero means exact: no random number is drawn for that quantity.
    """

    position_std_m: float = 0.0         # north and east, each
    heading_std_rad: float = 0.0
    yaw_rate_std_rad_s: float = 0.0
    water_velocity_std_m_s: float = 0.0  # u_r and v_r, each (a DVL in water-track)
    ground_velocity_std_m_s: float = 0.0  # north and east, each (GNSS/EKF)

    def __post_init__(self) -> None:
        for name, value in vars(self).items():
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"{name} must be a non-negative number")


@dataclass(frozen=True, slots=True)
class SensorReading:
    """The measured state at one instant: NED position and ground velocity, heading
    wrapped to [−π, π) as an attitude sensor reports it, body-frame water velocity."""

    north_m: float
    east_m: float
    heading_rad: float
    yaw_rate_rad_s: float
    u_r_m_s: float
    v_r_m_s: float
    v_north_m_s: float
    v_east_m_s: float


class Sensors:
    """Measures a :class:`Plant` state; owns the noise generator (its only state).

    The draws happen in a fixed order per reading, so a seed fixes the whole sequence.
    """

    def __init__(self, plant: Plant, noise: SensorNoise, rng: np.random.Generator):
        self._plant = plant
        self._noise = noise
        self._rng = rng

    def _noisy(self, value: float, std: float) -> float:
        return value + float(self._rng.normal(0.0, std)) if std > 0.0 else value

    def read(self, x: PlantState, t: float = 0.0) -> SensorReading:
        """One reading of the true state ``x`` (ψ unwrapped) at time t through the noise
        model."""
        n = self._noise
        north, east, psi, u_r, v_r, r = x
        v_north, v_east = self._plant.ground_velocity_ned(x, t)
        return SensorReading(
            north_m=self._noisy(north, n.position_std_m),
            east_m=self._noisy(east, n.position_std_m),
            heading_rad=wrap_angle(self._noisy(psi, n.heading_std_rad)),
            yaw_rate_rad_s=self._noisy(r, n.yaw_rate_std_rad_s),
            u_r_m_s=self._noisy(u_r, n.water_velocity_std_m_s),
            v_r_m_s=self._noisy(v_r, n.water_velocity_std_m_s),
            v_north_m_s=self._noisy(v_north, n.ground_velocity_std_m_s),
            v_east_m_s=self._noisy(v_east, n.ground_velocity_std_m_s),
        )
