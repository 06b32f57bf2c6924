"""A scenario: the vessel's truth, the controller that drives it, and the rates of the loop."""

from __future__ import annotations

import math
from dataclasses import dataclass

from controller.adaptive import AdaptivePathFollower, ControllerState
from controller.model import VesselModel

from .current import CurrentModel
from .plant import Plant, PlantState


@dataclass(frozen=True)
class Scenario:
    """Everything a closed-loop run needs, validated when built (see sim.config).

    ``model`` is the truth: the plant uses all its damping coefficients; the
    controller uses the same model but only the *known* coefficients, estimating
    the others (φ̂). ``current_ned`` is the true current, unknown to the controller.
    """

    model: VesselModel
    current_ned: tuple[float, float]
    initial_plant_state: PlantState
    controller: AdaptivePathFollower
    initial_controller_state: ControllerState
    control_rate_hz: float = 20.0
    plant_rate_hz: float = 100.0
    duration_s: float = 600.0
    sample_period_s: float = 1.0
    #: a time-varying current (sim.current); None: the constant ``current_ned``, which
    #: is then v_c(0)
    current_model: CurrentModel | None = None
    #: which controller drives the vessel (a name of controller.registry; ``controller``
    #: above is the configured adaptive law, which also carries the path, speed and gains
    #: every controller follows)
    controller_type: str = "adaptive"
    #: the underactuated law's gains (``[controller.underactuated]``, a
    #: controller.underactuated.UnderGains); None: its defaults
    under_gains: object | None = None

    def __post_init__(self) -> None:
        for name in ("control_rate_hz", "plant_rate_hz", "duration_s", "sample_period_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0.0):
                raise ValueError(f"{name} must be positive")

    @property
    def plant(self) -> Plant:
        return Plant(self.model, self.current_ned, self.current_model)

    @property
    def plant_steps_per_control(self) -> int:
        """Plant steps in one control period; the rates must divide evenly."""
        ratio = self.plant_rate_hz / self.control_rate_hz
        n = round(ratio)
        if n < 1 or abs(ratio - n) > 1e-9 * ratio:
            raise ValueError(
                f"plant rate {self.plant_rate_hz} Hz must be an integer multiple of the "
                f"control rate {self.control_rate_hz} Hz"
            )
        return n

    @property
    def controls_per_sample(self) -> int:
        ratio = self.sample_period_s * self.control_rate_hz
        n = round(ratio)
        if n < 1 or abs(ratio - n) > 1e-9 * max(ratio, 1.0):
            raise ValueError(
                f"sample period {self.sample_period_s} s must be a whole number of control "
                f"periods (1/{self.control_rate_hz} s)"
            )
        return n

    @property
    def phi_u_true(self) -> tuple[float, ...]:
        return self.model.phi_u
