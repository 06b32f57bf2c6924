"""One interface for every path-following controller: :class:`Controller`.

Pure maths (no clock, no I/O). Whatever runs a controller — the in-process runner, the
bridge core, replay, SITL, checkpoints, benchmarks — talks to it through this protocol
and never through a controller's own state layout:

* :meth:`Controller.initial_state` — the configured initial state;
* :meth:`Controller.evaluate` — τ at a state and a measurement, the diagnostics, and an
  opaque ``aux`` that :meth:`Controller.advance` may reuse (the adaptive controller's
  state derivative, so the bridge's lazy step costs what it did);
* :meth:`Controller.advance` — the state ``dt`` seconds later with the measurement held
  (zero-order hold), and :meth:`Controller.step`, both at once (τ, next state, diagnostics);
* :meth:`Controller.derivative` — the continuous-time right-hand side where the
  controller has one (``has_derivative``), for an ODE solver;
* :attr:`Controller.state_fields` — the state as named fields with units, in the order of
  :meth:`Controller.flatten` / :meth:`Controller.unflatten` (rows, CSVs, checkpoints);
* :attr:`Controller.needs` — what it must be given: η and ν_r measured, and whether it
  was built from the truth (the oracle);
* :meth:`Controller.estimates` / :meth:`Controller.with_estimates` — the current and
  damping estimates, for controllers that have them (None otherwise);
* :meth:`Controller.diverged`, :meth:`Controller.reseat`, :meth:`Controller.boxes`,
  :meth:`Controller.at_path_point` — what the bridge's recovery and a ground station's
  hold/resume need (:class:`Box`: a bounded number's flat index and bounds).

Implementations: :mod:`controller.registry` (``adaptive``, ``oracle``, ``fixed``, ``pid``,
``los`` …).
Diagnostics of every controller carry at least ``pos_err_m``, ``heading_err_rad``,
``zeta``, ``path`` (a :class:`~controller.paths.PathPoint`), ``v_d`` and ``saturated``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from functools import cached_property
from typing import Any, NamedTuple, Protocol, runtime_checkable

from .adaptive import Measurement

Vec3 = tuple[float, float, float]


class StateField(NamedTuple):
    """One number of a controller's state: its name (a CSV/checkpoint key) and unit."""

    name: str
    unit: str


class Box(NamedTuple):
    """The bounds of one number of a controller's flat state (:meth:`Controller.flatten`):
    its ``index`` there (its name is ``state_fields[index].name``), ``low`` and ``high``."""

    index: int
    low: float
    high: float


def field_index(fields: Sequence[StateField], name: str) -> int:
    """The position of the field called ``name`` in ``fields`` (ValueError if none)."""
    for i, f in enumerate(fields):
        if f.name == name:
            return i
    raise ValueError(f"no state field {name!r}")


class Needs(NamedTuple):
    """What a controller needs. ``measured``: the parts of a
    :class:`~controller.adaptive.Measurement` it reads (η = position and heading, ν_r =
    water-relative velocity); ``oracle``: built from the true current and parameters
    (a reference, not something a vessel can run)."""

    measured: tuple[str, ...] = ("eta", "nu_r")
    oracle: bool = False


class Estimates(NamedTuple):
    """Current [m/s north, east] and damping estimates (in the model's uncertain-term
    order). What the observer velocity source and the ground-station reports read."""

    vc_hat: tuple[float, float]
    phi_hat: tuple[float, ...]


class Evaluated(NamedTuple):
    """τ (unsaturated) [N, N, N·m], the diagnostics, and ``aux`` for :meth:`advance`."""

    tau: Vec3
    diagnostics: Any
    aux: Any = None


@runtime_checkable
class Controller(Protocol):
    """See the module docstring. ``S`` below is the controller's own (immutable) state."""

    name: str
    model: Any          # controller.model.VesselModel
    path: Any           # controller.paths.Path
    speed: Any          # controller.paths.SpeedAssignment
    needs: Needs
    #: the state's numbers, named, in the order of flatten()
    state_fields: tuple[StateField, ...]
    #: whether it has a continuous-time derivative (derivative() is then not None)
    has_derivative: bool

    def initial_state(self) -> Any: ...

    def evaluate(self, state, meas: Measurement, adapt: bool = True) -> Evaluated: ...

    def advance(self, state, meas: Measurement, dt: float, adapt: bool = True,
                aux=None) -> Any: ...

    def step(self, state, meas: Measurement, dt: float,
             adapt: bool = True) -> tuple[Vec3, Any, Any]: ...

    def derivative(self, x: Sequence[float], meas: Measurement):
        """τ, the flat state's derivative and the diagnostics (an
        :class:`~controller.adaptive.Evaluation`), or None without a continuous form."""

    def dissipation(self, diag) -> float | None:
        """−V̇ of its Lyapunov function from a step's diagnostics (None without one)."""

    def flatten(self, state) -> tuple[float, ...]: ...

    def unflatten(self, x: Sequence[float]) -> Any: ...

    def estimates(self, state) -> Estimates | None: ...

    def with_estimates(self, state, est: Estimates) -> Any: ...

    def boxes(self) -> tuple[Box, ...]:
        """The bounds of the state's numbers that have them (the estimates' projection
        boxes); () for none."""

    def diverged(self, state) -> str | None: ...

    def reseat(self, state, north_m: float, east_m: float, fallback) -> Any: ...

    def at_path_point(self, state, gamma: float, gamma_dot: float) -> Any: ...

    def lyapunov(self, state, meas: Measurement, vc_true, phi_u_true) -> float | None: ...


def named(ctrl: Controller, state) -> dict[str, float]:
    """The state as ``{field name: value}``."""
    return dict(zip((f.name for f in ctrl.state_fields), ctrl.flatten(state), strict=True))


def flat_diverged(x, max_abs: float = 1e6) -> str | None:
    """A flat controller state ``x`` (γ first) gone wrong: ``"non_finite"``, ``"absurd"``
    (γ beyond 1000 × ``max_abs``, any other number beyond ``max_abs``), or None."""
    if not all(math.isfinite(v) for v in x):
        return "non_finite"
    if abs(x[0]) > 1e3 * max_abs or any(abs(v) > max_abs for v in x[1:]):
        return "absurd"
    return None


class OfALaw:
    """What a controller adapter forwards to its ``law``: the model, path and speed
    assignment (the adapters of :mod:`controller.registry` and
    :class:`controller.underactuated.UnderactuatedController`)."""

    @property
    def model(self):
        return self.law.model

    @property
    def path(self):
        return self.law.path

    @property
    def speed(self):
        return self.law.speed


class CurrentAndDamping:
    """The estimates of a law with v̂_c (``vc_hat``) and φ̂ (``phi_hat``) in its state and
    ``vc_hat_max_m_s``/``phi_hat_bounds`` as their projection: :meth:`estimates`,
    :meth:`with_estimates` and :meth:`boxes` for the adaptive and the underactuated
    adapters (which also have ``state_fields`` and ``law``)."""

    def estimates(self, state) -> Estimates:
        return Estimates(state.vc_hat, state.phi_hat)

    def with_estimates(self, state, est: Estimates):
        return state._replace(vc_hat=tuple(est.vc_hat), phi_hat=tuple(est.phi_hat))

    def boxes(self) -> tuple[Box, ...]:
        """v̂_c within ±vc_hat_max_m_s, each φ̂_j within phi_hat_bounds[j] (the law's
        projection), indexed by their names in ``state_fields``."""
        return self._boxes

    @cached_property
    def _boxes(self) -> tuple[Box, ...]:
        # built once per controller: the law is frozen, and a change of gains
        # (bridge/gcs/frontend.py) builds a new controller (dataclasses.replace)
        f, law = self.state_fields, self.law
        b = law.vc_hat_max_m_s
        return (Box(field_index(f, "vc_hat_n"), -b, b), Box(field_index(f, "vc_hat_e"), -b, b),
                *(Box(field_index(f, f"phi_hat_{n}"), lo, hi)
                  for n, (lo, hi) in zip(law.model.unknown_names, law.phi_hat_bounds,
                                         strict=True)))
