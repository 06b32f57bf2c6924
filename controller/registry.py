"""The controllers by name, and the adapters that give each the :class:`Controller` face.

Pure maths. :data:`REGISTRY` maps a name to an :class:`Entry`: a builder taking a
scenario (duck-typed: ``controller`` — the configured
:class:`~controller.adaptive.AdaptivePathFollower`, which carries the path, speed and
gains —, ``initial_controller_state``, ``model``, ``current_ned``) and, for the
controllers that are the adaptive law (as configured or made a reference of it), the
:class:`AdaptiveVariant` that says how: those have a vectorised form
(:class:`controller.adaptive_batch.BatchAdaptiveLaw`, :meth:`Entry.batch_member`) that
campaigns run through :mod:`sim.batch`. The one place where a name becomes a
controller: the command line's ``--controller`` choices, ``[controller] type``, the
campaign's controllers and their engine are derived from it.

* ``adaptive`` — the paper's law (15, 21, 24) as configured;
* ``oracle`` — the same backstepping without adaptation (Σ = 0, Γ = 0), its estimates
  set to the true current and damping: what the adaptive law converges to;
* ``fixed`` — the same backstepping without adaptation from the configured (wrong)
  estimates: what adaptation buys;
* ``pid`` — :class:`controller.baselines.PIDPathTracker` with its tuned gains;
* ``los`` — :class:`controller.los.LosPathFollower` (ILOS/ALOS) with its tuned design;
  its underactuated form (heading for the crab angle, no sway force) on a vessel without
  sway actuation;
* ``under`` — :class:`controller.underactuated.UnderactuatedFollower`, the adaptive law
  for a vessel actuated in surge and yaw only (docs/underactuated.md).

Each entry names the axes its law needs (:attr:`Entry.axes`); :func:`refusal` says, in
one line, why a law cannot drive a vessel lacking one (``[vessel] actuated``).

:class:`AdaptiveController` calls :class:`~controller.adaptive.AdaptivePathFollower`'s
own methods, so runs through it are bit-identical to runs through the law itself.
:class:`TrackerController` wraps any tracker with PIDPathTracker's duck-typed API
(``initial_state(gamma0)``, ``evaluate(state, meas) -> (tau, diag)``,
``step(state, meas, dt) -> (tau, next_state, diag)``, a state with ``gamma``,
``gamma_dot`` and ``as_tuple()``), so a new one is a builder and one registry entry
(:func:`tracker_builder`); a new reference made of the adaptive law is one entry
``variant_entry(name, AdaptiveVariant(...))``, and runs vectorised in campaigns with
nothing else to change.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from functools import cached_property
from typing import Any, NamedTuple

from .adaptive import AdaptivePathFollower, ControllerState, Measurement, dissipation
from .interface import (
    Box,
    Controller,
    CurrentAndDamping,
    Estimates,
    Evaluated,
    Needs,
    OfALaw,
    StateField,
    flat_diverged,
)
from .model import AXES
from .paths import nearest_gamma
from .recovery import diverged as adaptive_diverged
from .recovery import gamma_window
from .recovery import reseat as adaptive_reseat

Vec3 = tuple[float, float, float]
_new = tuple.__new__  # a NamedTuple from all its fields, without a Python-level call
_AXES = ("u", "v", "r")


def adaptive_fields(unknown_names: Sequence[str], observer: bool = False
                    ) -> tuple[StateField, ...]:
    """The layout of :meth:`ControllerState.as_tuple`, named (the CSV column names);
    ``observer``: the law's current observer adds η̂, b̂ and its pole p̂
    (docs/varying-currents.md)."""
    obs = (StateField("eta_hat_n", "m"), StateField("eta_hat_e", "m"),
           StateField("vc_rate_hat_n", "m/s^2"), StateField("vc_rate_hat_e", "m/s^2"),
           StateField("observer_pole", "rad/s")) if observer else ()
    return (StateField("gamma", "m"), StateField("gamma_dot", "m/s"),
            StateField("vc_hat_n", "m/s"), StateField("vc_hat_e", "m/s"),
            *(StateField(f"phi_hat_{n}", "SI (coefficient)") for n in unknown_names),
            StateField("xi_u", "m"), StateField("xi_v", "m"), StateField("xi_r", "rad"),
            StateField("chi_u", "m/s"), StateField("chi_v", "m/s"),
            StateField("chi_r", "rad/s"), *obs)


@dataclass(frozen=True)
class AdaptiveController(CurrentAndDamping, OfALaw):
    """:class:`AdaptivePathFollower` (``law``) as a :class:`Controller`."""

    law: AdaptivePathFollower
    initial: ControllerState
    name: str = "adaptive"
    needs: Needs = Needs()
    has_derivative: bool = True

    @cached_property
    def state_fields(self) -> tuple[StateField, ...]:
        return adaptive_fields(self.law.model.unknown_names, self.law.has_observer)

    def __post_init__(self) -> None:
        # the sampled loop's hot call goes straight to the law (same signature, no extra
        # Python frame per step): the instance attribute shadows the method below
        try:
            object.__setattr__(self, "step", self.law.step)
        except Exception:  # noqa: BLE001  a law without step: the method below says so
            pass

    @property
    def gains(self):
        return self.law.gains

    def initial_state(self) -> ControllerState:
        return self.initial

    def evaluate(self, state: ControllerState, meas: Measurement,
                 adapt: bool = True) -> Evaluated:
        tau, state_dot, diag = self.law.evaluate_state(state, meas, adapt)
        return _new(Evaluated, (tau, diag, state_dot))  # Evaluated(τ, diagnostics, aux)

    def advance(self, state, meas, dt, adapt=True, aux=None) -> ControllerState:
        return self.law.advance(state, meas, dt, adapt, aux)

    def step(self, state, meas, dt, adapt=True):
        return self.law.step(state, meas, dt, adapt)

    def derivative(self, x, meas):
        """The law's :meth:`~AdaptivePathFollower.evaluate` on the flat state: τ, the
        state derivative and the diagnostics."""
        return self.law.evaluate(x, meas)

    def dissipation(self, diag) -> float | None:
        return dissipation(self.law.gains, diag)

    def flatten(self, state: ControllerState) -> tuple[float, ...]:
        return state.as_tuple()

    def unflatten(self, x: Sequence[float]) -> ControllerState:
        return ControllerState.from_sequence(x, self.law.has_observer)

    def diverged(self, state) -> str | None:
        return adaptive_diverged(self.law, state.as_tuple())

    def reseat(self, state, north_m, east_m, fallback) -> ControllerState:
        return adaptive_reseat(self.law, state, north_m, east_m, fallback)

    def at_path_point(self, state, gamma: float, gamma_dot: float) -> ControllerState:
        return state._replace(gamma=gamma, gamma_dot=gamma_dot)

    def lyapunov(self, x, meas, vc_true, phi_u_true) -> float | None:
        """V4 (22) on the flat state ``x``."""
        return self.law.lyapunov_V4(x, meas, vc_true, phi_u_true)


def _scalar(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def tracker_fields(state) -> tuple[StateField, ...]:
    """Names of a tracker state's numbers from its fields (a dataclass or NamedTuple):
    a number keeps its name, a tuple of three becomes ``name_u``, ``name_v``, ``name_r``,
    another tuple ``name_0`` …; units SI (γ [m], γ̇ [m/s])."""
    if dataclasses.is_dataclass(state):
        items = [(f.name, getattr(state, f.name)) for f in dataclasses.fields(state)]
    else:
        items = list(state._asdict().items())
    units = {"gamma": "m", "gamma_dot": "m/s"}
    out = []
    for name, v in items:
        if _scalar(v):
            out.append(StateField(name, units.get(name, "SI")))
        else:
            sub = _AXES if len(v) == 3 else tuple(str(i) for i in range(len(v)))
            out += [StateField(f"{name}_{s}", "SI") for s in sub]
    if tuple(f.name for f in out[:2]) != ("gamma", "gamma_dot"):
        raise ValueError("a tracker state starts with gamma and gamma_dot")
    return tuple(out)


def _rebuild_like(template, x: Sequence[float]):
    """A state of ``template``'s type from the flat numbers (inverse of as_tuple for
    states whose fields are numbers and tuples of numbers, in order)."""
    if dataclasses.is_dataclass(template):
        names = [f.name for f in dataclasses.fields(template)]
    else:
        names = list(template._fields)
    vals, i = {}, 0
    for n in names:
        v = getattr(template, n)
        if _scalar(v):
            vals[n] = float(x[i])
            i += 1
        else:
            vals[n] = tuple(float(a) for a in x[i:i + len(v)])
            i += len(v)
    if i != len(x):
        raise ValueError(f"a state of {type(template).__name__} has {i} numbers, got {len(x)}")
    return type(template)(**vals)


@dataclass(frozen=True)
class TrackerController(OfALaw):
    """A tracker with PIDPathTracker's duck-typed API as a :class:`Controller`.

    No estimates, no continuous derivative, no Lyapunov function; ``adapt`` is ignored
    (a tracker's integrator is part of its control law, not an estimate). ``reference``
    is the configured adaptive law: only the ground station's VG_* gain parameters read
    it (they do not act on this controller)."""

    law: Any
    initial: Any
    name: str
    reference: AdaptivePathFollower | None = None
    needs: Needs = Needs()
    has_derivative: bool = False

    @cached_property
    def state_fields(self) -> tuple[StateField, ...]:
        return tracker_fields(self.initial)

    def initial_state(self):
        return self.initial

    def evaluate(self, state, meas, adapt=True) -> Evaluated:
        tau, diag = self.law.evaluate(state, meas)
        return Evaluated(tau, diag, None)

    def advance(self, state, meas, dt, adapt=True, aux=None):
        return self.law.step(state, meas, dt)[1]

    def step(self, state, meas, dt, adapt=True):
        return self.law.step(state, meas, dt)

    def derivative(self, x, meas):
        return None

    def dissipation(self, diag) -> float | None:
        return None

    def flatten(self, state) -> tuple[float, ...]:
        return tuple(state.as_tuple())

    def unflatten(self, x):
        return _rebuild_like(self.initial, x)

    def estimates(self, state) -> Estimates | None:
        return None

    def with_estimates(self, state, est):
        return state

    def boxes(self) -> tuple[Box, ...]:
        return ()

    def diverged(self, state, max_abs: float = 1e6) -> str | None:
        return flat_diverged(self.flatten(state), max_abs)

    def reseat(self, state, north_m, east_m, fallback):
        """γ at the nearest path point, γ̇ = v_d(γ); the other numbers kept if finite,
        else taken from ``fallback``."""
        g = nearest_gamma(self.path, north_m, east_m,
                          *gamma_window(self.law, state.gamma, north_m, east_m))
        x = [v if math.isfinite(v) else f
             for v, f in zip(self.flatten(state), self.flatten(fallback), strict=True)]
        x[0], x[1] = g, self.speed.evaluate(g)[0]
        return self.unflatten(x)

    def at_path_point(self, state, gamma: float, gamma_dot: float):
        x = list(self.flatten(state))
        x[0], x[1] = gamma, gamma_dot
        return self.unflatten(x)

    def lyapunov(self, x, meas, vc_true, phi_u_true) -> float | None:
        return None


# ---- the builders ------------------------------------------------------------------------

class AdaptiveVariant(NamedTuple):
    """A controller that is the configured adaptive law, as is or made a reference of it.

    ``adapt``: Σ and Γ as configured (True) or zero, the estimates held (False,
    :meth:`~controller.adaptive.AdaptivePathFollower.without_adaptation`);
    ``from_truth``: the estimates start at the true current and coefficients (an oracle,
    :attr:`Needs.oracle`) instead of the configured ones. Campaigns express the same
    as ``--set`` overrides of the scenario (bridge.analysis.campaign.spec).
    """

    adapt: bool = True
    from_truth: bool = False

    def law(self, sc) -> tuple[AdaptivePathFollower, ControllerState]:
        """The law and its initial state for scenario ``sc``.

        Returns
        -------
        (law, initial state): ``sc.controller`` or its non-adapting copy, started from
        ``sc.initial_controller_state`` or from the truth at the same γ₀.
        """
        law, x0 = sc.controller, sc.initial_controller_state
        if self.from_truth:
            x0 = law.initial_state(sc.current_ned, sc.model.phi_u, x0.gamma,
                                   x0.obs[:2] if x0.obs else (0.0, 0.0))
        if not self.adapt:
            law = law.without_adaptation()
        return law, x0


def variant_builder(name: str, variant: AdaptiveVariant
                    ) -> Callable[[Any], AdaptiveController]:
    """A builder of the adaptive law made ``variant``, called ``name``."""
    def build(sc) -> AdaptiveController:
        law, x0 = variant.law(sc)
        return AdaptiveController(law, x0, name=name, needs=Needs(oracle=variant.from_truth))
    return build


def build_pid(sc) -> TrackerController:
    from .baselines import PIDPathTracker, tuned_gains

    law = sc.controller
    pid = PIDPathTracker(sc.model, law.path, law.speed, tuned_gains(sc.model))
    return TrackerController(pid, pid.initial_state(sc.initial_controller_state.gamma),
                             "pid", reference=law)


def tracker_builder(name: str, make: Callable[[Any], Any]) -> Callable[[Any], TrackerController]:
    """A builder for any tracker with PIDPathTracker's API: ``make(scenario)`` returns
    the tracker (e.g. ``LosPathFollower(sc.model, sc.controller.path,
    sc.controller.speed, …)``)."""
    def build(sc) -> TrackerController:
        t = make(sc)
        return TrackerController(t, t.initial_state(sc.initial_controller_state.gamma),
                                 name, reference=sc.controller)
    return build


def _los(sc):
    """The ILOS/ALOS baseline (controller/los.py) with its tuned design; its inner loop
    knows the hull as the adaptive law does at t = 0, from the prior φ̂(0)."""
    from .los import LosPathFollower, tuned_los

    law = sc.controller
    if not sc.model.fully_actuated:
        from .los import TUNED_UNDERACTUATED
        return LosPathFollower(sc.model, law.path, law.speed,
                               tuned_los(sc.model, TUNED_UNDERACTUATED),
                               phi_u_nominal=sc.initial_controller_state.phi_hat,
                               underactuated=True)
    return LosPathFollower(sc.model, law.path, law.speed, tuned_los(sc.model),
                           phi_u_nominal=sc.initial_controller_state.phi_hat)


def build_under(sc):
    """The underactuated adaptive law (controller/underactuated.py) on scenario ``sc``:
    the path, speed, estimate bounds and initial estimates of the configured adaptive
    law, its gains from ``[controller.underactuated]`` (``sc.under_gains``; defaults of
    :class:`~controller.underactuated.UnderGains`, Γ by
    :func:`~controller.underactuated.default_gamma`), the command filter started at
    ``[initial]``'s heading, surge speed and yaw rate."""
    from .underactuated import (
        UnderactuatedController,
        UnderactuatedFollower,
        UnderGains,
        default_gamma,
        turn_rate_limit,
    )

    law, x0 = sc.controller, sc.initial_controller_state
    gains = getattr(sc, "under_gains", None) or UnderGains()
    if len(gains.Gamma) != len(sc.model.unknown_terms):
        gains = dataclasses.replace(gains, Gamma=default_gamma(
            sc.model, gains, abs(law.speed.evaluate(x0.gamma)[0])))
    if gains.r_max_rad_s == math.inf:
        gains = dataclasses.replace(gains, r_max_rad_s=turn_rate_limit(sc.model, x0.phi_hat))
    u = UnderactuatedFollower(sc.model, law.path, law.speed, gains, law.vc_hat_max_m_s,
                              tuple(law.phi_hat_bounds))
    xp = sc.initial_plant_state
    st = u.initial_state(x0.vc_hat, x0.phi_hat, x0.gamma, xp[2], xp[3], xp[5])
    return UnderactuatedController(u, st, "under", reference=law)


@dataclass(frozen=True)
class Entry:
    """One controller of the registry.

    ``build``: scenario → :class:`Controller`; ``variant``: the
    :class:`AdaptiveVariant` it is, for a controller that is the adaptive law (it then
    has a vectorised form), None for the others.
    """

    build: Callable[[Any], Controller]
    variant: AdaptiveVariant | None = None
    #: the axes of :data:`controller.model.AXES` the law needs force on
    axes: tuple[str, ...] = AXES

    @property
    def vectorised(self) -> bool:
        """Whether it has a vectorised form (:mod:`controller.adaptive_batch`)."""
        return self.variant is not None

    def batch_member(self, sc) -> tuple[AdaptivePathFollower, ControllerState]:
        """What this controller is in a :class:`~controller.adaptive_batch.BatchAdaptiveLaw`
        for scenario ``sc``: the law and its initial state (:meth:`AdaptiveVariant.law`).
        ValueError for a controller without a vectorised form."""
        if self.variant is None:
            raise ValueError("this controller has no vectorised form")
        return self.variant.law(sc)


def variant_entry(name: str, variant: AdaptiveVariant) -> Entry:
    """The registry entry of the adaptive law made ``variant``, called ``name``: its
    builder and its vectorised form."""
    return Entry(variant_builder(name, variant), variant)


#: name → entry. The command line, ``[controller] type`` and campaigns list these.
REGISTRY: dict[str, Entry] = {
    "adaptive": variant_entry("adaptive", AdaptiveVariant()),
    "oracle": variant_entry("oracle", AdaptiveVariant(adapt=False, from_truth=True)),
    "fixed": variant_entry("fixed", AdaptiveVariant(adapt=False)),
    "pid": Entry(build_pid),
    "los": Entry(tracker_builder("los", lambda sc: _los(sc)), axes=("surge", "yaw")),
    "under": Entry(build_under, axes=("surge", "yaw")),
}

DEFAULT = "adaptive"


def names() -> tuple[str, ...]:
    """Every registered name, in the registry's order."""
    return tuple(REGISTRY)


def vectorised_names() -> tuple[str, ...]:
    """The names of the controllers with a vectorised form (:attr:`Entry.vectorised`)."""
    return tuple(n for n, e in REGISTRY.items() if e.vectorised)


class UnknownController(ValueError):
    pass


def entry(name: str) -> Entry:
    """The registry's entry called ``name``; UnknownController (one line, listing the
    names) for another name."""
    try:
        return REGISTRY[name]
    except (KeyError, TypeError):
        raise UnknownController(f"unknown controller {name!r}; one of "
                                f"{', '.join(REGISTRY)}") from None


def refusal(name: str, model) -> str | None:
    """None if the controller ``name`` can drive a vessel actuated as ``model`` is
    (``model.actuated``), else why not, in one line naming the law and the axis."""
    e = REGISTRY.get(name)
    if e is None:
        return None
    actuated = tuple(getattr(model, "actuated", AXES))
    missing = [a for a in e.axes if a not in actuated]
    if not missing:
        return None
    alt = [n for n, x in REGISTRY.items() if all(a in actuated for a in x.axes)]
    return (f"controller {name} needs {' and '.join(missing)} actuation, and this vessel "
            f"is actuated in {', '.join(actuated)} only ([vessel] actuated); one of "
            f"{', '.join(alt) or 'none'} can drive it")


class UnactuatedAxis(ValueError):
    pass


def build(name: str, scenario) -> Controller:
    """The controller called ``name`` for ``scenario``; UnknownController (one line,
    listing the names) for another name, UnactuatedAxis (:func:`refusal`) for a law
    that needs an axis the vessel lacks."""
    e = entry(name)
    why = refusal(name, scenario.model)
    if why:
        raise UnactuatedAxis(why)
    return e.build(scenario)


def _CONTROLLERS() -> tuple[type, ...]:  # noqa: N802  the adapters already Controllers
    from .underactuated import UnderactuatedController

    return (AdaptiveController, TrackerController, UnderactuatedController)


def wrap(obj, initial) -> Controller:
    """``obj`` as a :class:`Controller` started at ``initial``: itself if it is one, a
    bare AdaptivePathFollower or tracker wrapped."""
    if isinstance(obj, _CONTROLLERS()):
        return obj
    if isinstance(obj, AdaptivePathFollower):
        return AdaptiveController(obj, initial)
    return TrackerController(obj, initial, type(obj).__name__)


def as_controller(obj, scenario, initial=None) -> Controller:
    """``obj`` as a :class:`Controller`: itself if it is one, an
    :class:`AdaptivePathFollower` (e.g. ``without_adaptation()``) or a tracker with
    PIDPathTracker's API wrapped (``initial`` defaults to the scenario's, or the
    tracker's own at the scenario's γ₀)."""
    if isinstance(obj, _CONTROLLERS()):
        return obj
    if isinstance(obj, AdaptivePathFollower):
        return AdaptiveController(obj, initial if initial is not None
                                  else scenario.initial_controller_state,
                                  name="adaptive" if obj is scenario.controller else "custom")
    g0 = scenario.initial_controller_state.gamma
    return TrackerController(obj, initial if initial is not None else obj.initial_state(g0),
                             type(obj).__name__, reference=scenario.controller)
