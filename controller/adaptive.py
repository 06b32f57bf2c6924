"""The adaptive path-following controller of Almeida, Silvestre & Pascoal (IFAC 2007), Sec. 4.

Implemented from ``docs/controller-math.md`` (the OCR-corrected statement);
equation numbers are the paper's. No clock, no I/O: the caller passes measurements
and time steps in SI units and gets numbers back.

The controller's own state is explicit, :class:`ControllerState`
``(γ, γ̇, v̂_c, φ̂, ξ, χ[, η̂, b̂])``, and has two faces:

* :meth:`AdaptivePathFollower.derivative` / :meth:`~AdaptivePathFollower.evaluate`:
  the continuous-time right-hand side, for an ODE solver that integrates plant and
  controller together;
* :meth:`AdaptivePathFollower.step`: a sampled step that returns τ for the current
  sample and advances the controller's states over ``dt`` by the rectangle rule with
  this sample's rates (forward Euler, the measurement held: zero-order hold).

Why the rectangle rule and not a higher-order scheme: between samples the controller
sees only the measurement of the sample, so every evaluation of the rates must pair the
controller's state with that measurement's instant. A second stage (Heun's method, used
here until issue 23's second round) evaluates z1 at γ(t + dt) against the position of t:
the vessel looks dt·γ̇ behind its reference there, and the averaged γ law settles with
the vessel ahead of p_d(γ) by about γ̇·dt/2 — 2.7 cm at 20 Hz and 1 m/s on the circle,
for every gain, with exact current and damping (docs/tuning.md, "Why the oracle lost on
the circle"). The rectangle rule has no such bias (0.3 mm there); its O(dt²) local error
on the controller's slow states (φ̂ does not feed back into its own rate, v̂_c and γ do
so at ≈ 0.04 s⁻¹ and 1e−3 s⁻¹ for the paper's numbers) is far below that of holding the
measurement itself. The LOS baseline's step (controller.los) does the same for its γ.

The current's estimate v̂_c is the paper's gradient law (24a) by default; with
``current_observer_rad_s`` > 0 it is a kinematic observer of v_c and its rate b = v̇_c
(``docs/varying-currents.md``): η̂̇ = J ν_r + v̂_c + L1 e, v̂̇_c = b̂ + L2 e, b̂̇ = L3 e,
e = (η − η̂) in north and east, its error dynamics linear and independent of the
controller, exact for currents that change at a constant rate (drift; a step is a
decaying transient); the control law (15) uses v̂_c and v̂̇_c by certainty equivalence.

The same law on arrays, N laws at once, is :mod:`controller.adaptive_batch` (the
campaigns' engine, :mod:`sim.batch`): a change to the law here is made there too, line
for line, and ``tests/test_batch.py`` fails until it is.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from typing import NamedTuple

from .adaptive_law import law_function
from .model import CoriolisModel, VesselModel
from .paths import Path, PathPoint, SpeedAssignment

Vec3 = tuple[float, float, float]
FILTER_STATES = 6  # ξ and χ of the anti-windup filter
OBSERVER_STATES = 5  # η̂ (north, east), b̂ (north, east) and the pole p̂ of the current observer
#: the smallest decay κ of the observer's pole schedule ṗ = −p²/κ for which its scaled error
#: matrix A0 + diag(0, 1, 2)/κ is Hurwitz (docs/varying-currents.md, § The pole schedule)
OBSERVER_DECAY_MIN = 3.0 + math.sqrt(3.0)  # 4.732…, the larger root of κ² − 6κ + 6
OBSERVER_DECAY_DEFAULT = 16.0  # κ σ(κ) = 8.2: the scaled error falls as (1 + p0 t/κ)^−8.2
_PI, _TWO_PI = math.pi, 2.0 * math.pi  # of paths.wrap_angle
_new = tuple.__new__  # a NamedTuple from all its fields, without a Python-level call


def _observer_next(obs, rates, dt, obs_k) -> tuple[float, ...]:
    """The current observer's states ``dt`` later by the rectangle rule, its scheduled
    pole stopped at p_ss (``obs_k`` of :class:`LawConstants`); () without an observer."""
    if not obs:
        return ()
    pole = obs[4] + dt * rates[4]
    if pole < obs_k[1]:
        pole = obs_k[1]
    return (obs[0] + dt * rates[0], obs[1] + dt * rates[1], obs[2] + dt * rates[2],
            obs[3] + dt * rates[3], pole)


@dataclass(frozen=True)
class Gains:
    """Controller gains of Sec. 4 (diagonal K1, K2, Σ1 and Γ).

    ``Gamma`` lists Γ's diagonal in the order of the model's uncertain terms φ_u.
    Σ = 0 or Γ = 0 turns the corresponding adaptation off (the estimate is then held).
    """

    K1: Vec3
    K2: Vec3
    lam: float
    beta: float
    Sigma1: tuple[float, float]
    Gamma: tuple[float, ...]

    def __post_init__(self) -> None:
        for name in ("K1", "K2"):
            vals = getattr(self, name)
            if len(vals) != 3 or not all(math.isfinite(k) and k > 0.0 for k in vals):
                raise ValueError(f"{name} must be three positive numbers (K ≻ 0)")
        for name in ("lam", "beta"):
            k = getattr(self, name)
            if not (math.isfinite(k) and k > 0.0):
                raise ValueError(f"{name} must be positive")
        if len(self.Sigma1) != 2 or not all(math.isfinite(k) and k >= 0.0 for k in self.Sigma1):
            raise ValueError("Sigma1 must be two non-negative numbers")
        if not all(math.isfinite(k) and k >= 0.0 for k in self.Gamma):
            raise ValueError("Gamma entries must be non-negative")
        for name in ("K1", "K2", "Sigma1", "Gamma"):
            object.__setattr__(self, name, tuple(float(x) for x in getattr(self, name)))


class ControllerState(NamedTuple):
    """The controller's integrator states: γ, γ̇, v̂_c = (north, east) [m/s], φ̂, ξ, χ.

    Immutable (a NamedTuple: cheap to build, which matters at 20 Hz in Python).

    ξ [m, m, rad] and χ [m/s, m/s, rad/s] are the anti-windup filter (see
    :class:`AdaptivePathFollower`); both stay zero while the wrench never saturates.
    ``obs`` is the current observer's (η̂_n [m], η̂_e [m], b̂_n [m/s²], b̂_e [m/s²],
    p̂ [rad/s], its pole: constant p without a schedule) when
    the law has one (``current_observer_rad_s`` > 0), else empty.
    """

    gamma: float
    gamma_dot: float
    vc_hat: tuple[float, float]
    phi_hat: tuple[float, ...]
    xi: tuple[float, float, float] = (0.0, 0.0, 0.0)
    chi: tuple[float, float, float] = (0.0, 0.0, 0.0)
    obs: tuple[float, ...] = ()

    def as_tuple(self) -> tuple[float, ...]:
        """Flat layout ``(γ, γ̇, v̂_cn, v̂_ce, φ̂_1 … φ̂_n, ξ_u, ξ_v, ξ_r, χ_u, χ_v, χ_r)``,
        then ``(η̂_n, η̂_e, b̂_n, b̂_e, p̂)`` with a current observer."""
        return (self.gamma, self.gamma_dot, self.vc_hat[0], self.vc_hat[1], *self.phi_hat,
                *self.xi, *self.chi, *self.obs)

    @classmethod
    def from_sequence(cls, x: Sequence[float], observer: bool = False) -> ControllerState:
        """The inverse of :meth:`as_tuple`; ``observer``: the layout ends with the
        current observer's five numbers."""
        n_obs = OBSERVER_STATES if observer else 0
        n_u = len(x) - FILTER_STATES - 4 - n_obs
        if n_u < 0:
            raise ValueError(f"a controller state has at least {FILTER_STATES + 4 + n_obs} "
                             "numbers")
        x = [float(v) for v in x]
        k = 4 + n_u
        return cls(x[0], x[1], (x[2], x[3]), tuple(x[4:k]), tuple(x[k:k + 3]),
                   tuple(x[k + 3:k + 6]), tuple(x[k + 6:]))


@dataclass(frozen=True)
class Measurement:
    """What the controller needs from the vehicle.

    ``eta`` = (x north [m], y east [m], ψ [rad]) in the local NED frame;
    ``nu_r`` = (u_r [m/s], v_r [m/s], r [rad/s]), hull velocity relative to the water in
    body (FRD) axes.
    """

    eta: Vec3
    nu_r: Vec3


class Diagnostics(NamedTuple):
    """Signals of Sec. 4 at one sample, for logs and tests."""

    z1: Vec3
    z2: Vec3
    zeta: float
    mu: float
    alpha: Vec3
    sigma: Vec3
    alpha_gamma: Vec3
    pos_err_m: float
    heading_err_rad: float
    path: PathPoint
    v_d: float
    saturated: bool = False  # τ of (15) beyond tau_max on some axis
    z1_bar: Vec3 = (0.0, 0.0, 0.0)  # compensated errors (anti-windup); = z1, z2 unsaturated
    z2_bar: Vec3 = (0.0, 0.0, 0.0)


class Evaluation(NamedTuple):
    tau: Vec3
    state_dot: tuple[float, ...]
    diagnostics: Diagnostics


class LawConstants(NamedTuple):
    """What :meth:`AdaptivePathFollower.evaluate` needs that does not change, looked up
    once and flattened to numbers (a NamedTuple: unpacked in the hot loop as fast as a
    tuple, and every entry a local after that, no indexing per use)."""

    M0: float                        # M, row by row
    M1: float
    M2: float
    M3: float
    M4: float
    M5: float
    M6: float
    M7: float
    M8: float
    Mi0: float                       # M⁻¹, likewise
    Mi1: float
    Mi2: float
    Mi3: float
    Mi4: float
    Mi5: float
    Mi6: float
    Mi7: float
    Mi8: float
    K1a: float                       # K1 (surge, sway, yaw)
    K1b: float
    K1c: float
    K2a: float                       # K2
    K2b: float
    K2c: float
    lam: float                       # λ of (21)
    lam_beta: float                  # λ β of (21), the product formed once
    Sigma1n: float                   # Σ of (24a)
    Sigma1e: float
    tm0: float                       # tau_max
    tm1: float
    tm2: float
    known: tuple[tuple[int, int, float], ...]  # (row, regressor_table index, coefficient)
    #: per φ̂_j: (regressor_table index, the row of Φ_u it acts in, Γ_j of (24b), low, high)
    unknown: tuple[tuple[int, int, float, float, float], ...]
    fossen: bool                     # C ν_r's third row (CoriolisModel.FOSSEN)
    gamma_dot_max: float
    vc_max: float                    # the box of v̂_c
    #: the current observer: None without one, else (held, p_ss, 1/κ): its gains from
    #: the pole p̂ (L1, L2, L3) = (3p̂, 3p̂², p̂³), zero when held; p̂ decays as ṗ = −p̂²/κ
    #: to p_ss (the pole schedule)
    obs: tuple[bool, float, float] | None


@dataclass(frozen=True)
class AdaptivePathFollower:
    """Control law (15), path-parameter law (21) and adaptation laws (24a, 24b).

    Anti-windup (not in the paper, whose proof assumes τ is applied as computed), two
    standard mechanisms that change nothing while the wrench stays within ``tau_max``:

    * a saturation-compensation filter (as in command-filtered backstepping, Farrell,
      Polycarpou, Sharma & Dong, IEEE TAC 2009): with Δτ = sat(τ) − τ,

          ξ̇ = −r S ξ − K1 ξ + χ,        M χ̇ = −K2 χ − ξ + Δτ,        ξ(0) = χ(0) = 0,

      and the laws (21), (24a), (24b) use the compensated errors z̄1 = z1 − ξ and
      z̄2 = z2 − χ in ρ, π and μ. Subtracting the filter from (26a, 26b) with the
      saturated wrench applied leaves exactly the unsaturated error dynamics in z̄1, z̄2,
      so V4 written in z̄1, z̄2 still obeys (25) under saturation: the estimates stay
      bounded by V4(0) whatever the actuators can do, instead of integrating an error
      they cannot remove. The control law (15) itself keeps z1, z2;
    * projection onto a box: each component of v̂_c stays within ±``vc_hat_max_m_s``
      and each φ̂_j within ``phi_hat_bounds[j]``; at a bound a rate pointing outwards
      is set to zero (the sampled step clamps to the box). With the truth inside the
      box this does not increase V4 (Ioannou & Sun, Robust Adaptive Control, §8.5).
      By default (``phi_hat_bounds=None``) the box respects the sign of each uncertain
      term's nominal coefficient (``model.unknown_terms``): [−∞, 0] for a negative one
      (dissipative damping), [0, ∞] for a positive one, unbounded for zero;
    * the path parameter's rate: |γ̇| ≤ ``gamma_dot_max`` by the same projection (γ̈ set
      to zero at a bound when it points outwards; the sampled step clamps γ̇). With
      ``gamma_dot_max`` ≥ sup |v_d| the removed γ̈ has the sign of ζ = γ̇ − v_d at the
      bound, so the projection only lowers V̇4 (docs/robustness.md).

    The current's estimate (``docs/varying-currents.md``): with ``current_observer_rad_s``
    = 0 (default) the paper's (24a); with p = ``current_observer_rad_s`` > 0 the kinematic
    observer of the module docstring, its error polynomial (s + p)³ (L1 = 3p, L2 = 3p²,
    L3 = p³) and v̂_c in the same box. Its states η̂, b̂ end the flat state. The sampled
    step re-seats η̂ at the measured position when ‖η − η̂‖ > ``observer_reset_m`` (at the
    first sample of a vessel that is not where the initial state says, or after a jump),
    keeping v̂_c and b̂.
    """

    model: VesselModel
    path: Path
    speed: SpeedAssignment
    gains: Gains
    vc_hat_max_m_s: float = math.inf
    phi_hat_bounds: tuple[tuple[float, float], ...] | None = None
    gamma_dot_max: float = math.inf
    current_observer_rad_s: float = 0.0
    observer_start_rad_s: float = 0.0  # the pole schedule's p̂(0); ≤ p: none (p̂ = p)
    observer_decay: float = OBSERVER_DECAY_DEFAULT  # its κ (> OBSERVER_DECAY_MIN)
    observer_reset_m: float = 5.0
    observer_held: bool = False  # the observer's gains zero (without_adaptation)
    _n_u: int = field(init=False, repr=False)
    _k: LawConstants = field(init=False, repr=False, compare=False)  # of the hot loop
    #: the law compiled for this structure (controller/adaptive_law.py): evaluate's on
    #: the flat state's parts (γ, γ̇, v̂_cn, v̂_ce, φ̂, ξ, χ, (η̂, b̂), meas, adapt,
    #: diagnostics), and step's (also the instance's ``step``, shadowing the method)
    _law: Callable = field(init=False, repr=False, compare=False)
    _step: Callable = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        n_u = len(self.model.unknown_terms)
        if len(self.gains.Gamma) != n_u:
            raise ValueError(
                f"Gamma has {len(self.gains.Gamma)} entries but the model has {n_u} "
                f"uncertain terms ({', '.join(self.model.unknown_names)})"
            )
        object.__setattr__(self, "_n_u", n_u)
        if not self.vc_hat_max_m_s > 0.0:
            raise ValueError("vc_hat_max_m_s must be positive")
        if not self.gamma_dot_max > 0.0:
            raise ValueError("gamma_dot_max must be positive")
        p = self.current_observer_rad_s
        if not (math.isfinite(p) and p >= 0.0):
            raise ValueError("current_observer_rad_s must be a non-negative number")
        if not self.observer_reset_m > 0.0:
            raise ValueError("observer_reset_m must be positive")
        if not (math.isfinite(self.observer_start_rad_s) and self.observer_start_rad_s >= 0.0):
            raise ValueError("observer_start_rad_s must be a non-negative number")
        if self.observer_start_rad_s > 0.0 and p == 0.0:
            raise ValueError("current_observer_start_rad_s (the pole schedule) needs a "
                             "current observer: current_observer_rad_s > 0")
        if not (math.isfinite(self.observer_decay)
                and self.observer_decay > OBSERVER_DECAY_MIN):
            raise ValueError(f"the pole schedule's κ (current_observer_decay) must exceed "
                             f"{OBSERVER_DECAY_MIN:.4f} (3 + √3: "
                             f"below it the pole schedule is not stable), got "
                             f"{self.observer_decay!r}")
        if self.phi_hat_bounds is None:
            object.__setattr__(self, "phi_hat_bounds", sign_bounds(self.model))
        elif len(self.phi_hat_bounds) != n_u or any(
                not lo < hi for lo, hi in self.phi_hat_bounds):
            raise ValueError(f"phi_hat_bounds needs {n_u} (low, high) pairs with low < high")
        m, g = self.model, self.gains
        # Everything evaluate() needs that does not change, looked up once: the entries
        # of M and M⁻¹, the gains, the damping terms as indices into regressor_table.
        object.__setattr__(self, "_k", LawConstants(
            *(v for row in m.mass_matrix for v in row),
            *(v for row in m.mass_matrix_inverse for v in row),
            *g.K1, *g.K2, g.lam, g.lam * g.beta, *g.Sigma1, *m.tau_max,
            m.known_table_terms,
            tuple((i, row, gj, lo, hi) for i, row, gj, (lo, hi) in zip(
                m.unknown_table_index, m.unknown_rows, g.Gamma, self.phi_hat_bounds,
                strict=True)),
            m.coriolis is CoriolisModel.FOSSEN, self.gamma_dot_max, self.vc_hat_max_m_s,
            None if p == 0.0 else (self.observer_held, p, 1.0 / self.observer_decay),
        ))
        self._compile()

    def _compile(self) -> None:
        law, step = law_function(self._k, self.path.evaluate, self.speed.evaluate,
                                 self.seat_observer, Evaluation, Diagnostics,
                                 ControllerState, _new)
        object.__setattr__(self, "_law", law)
        object.__setattr__(self, "_step", step)
        # the sampled loop's call goes straight to the compiled step (no Python frame
        # of the method below in between)
        object.__setattr__(self, "step", step)

    def __getstate__(self) -> dict:
        # the compiled law is a closure (not picklable): rebuilt on unpickling
        d = dict(self.__dict__)
        for name in ("_law", "_step", "step"):
            d.pop(name, None)
        return d

    def __setstate__(self, d: dict) -> None:
        self.__dict__.update(d)
        self._compile()

    @property
    def observer_start(self) -> float:
        """p̂(0): the schedule's start pole, or p itself without a schedule."""
        return max(self.current_observer_rad_s, self.observer_start_rad_s)

    @property
    def has_observer(self) -> bool:
        """Whether v̂_c comes from the kinematic current observer (state ends with η̂, b̂)."""
        return self.current_observer_rad_s > 0.0

    def initial_state(self, vc_hat: tuple[float, float], phi_hat: Sequence[float],
                      gamma0: float = 0.0, eta0: tuple[float, float] = (0.0, 0.0)
                      ) -> ControllerState:
        """γ = γ₀, γ̇ = v_d(γ₀) (math page §4), and the initial estimates; with a current
        observer η̂ = ``eta0`` (the vessel's position, north and east [m]) and b̂ = 0."""
        if len(phi_hat) != self._n_u:
            raise ValueError(f"phi_hat needs {self._n_u} entries")
        obs = (float(eta0[0]), float(eta0[1]), 0.0, 0.0, self.observer_start
               ) if self.has_observer else ()
        return ControllerState(float(gamma0), self.speed.evaluate(gamma0)[0],
                               (float(vc_hat[0]), float(vc_hat[1])),
                               tuple(float(p) for p in phi_hat), obs=obs)

    # ---- the continuous-time controller --------------------------------------------------
    def evaluate(self, x: Sequence[float], meas: Measurement, adapt: bool = True,
                 diagnostics: bool = True) -> Evaluation:
        """τ (15), the state derivative ((21), (24a), (24b), anti-windup) and diagnostics.

        ``x`` is the flat state ``(γ, γ̇, v̂_cn, v̂_ce, φ̂_1 … φ̂_n, ξ_u, ξ_v, ξ_r,
        χ_u, χ_v, χ_r)`` (:meth:`ControllerState.as_tuple`). With ``adapt=False`` the
        estimates are held (their rates are zero) while τ and γ evolve as usual. With
        ``diagnostics=False`` the returned diagnostics are None (the integrator's inner
        evaluations need only τ and the rates).

        Scalar 3-DOF algebra, written out: S z = (−z_b, z_a, 0), Jᵀw = (c w0 + s w1,
        −s w0 + c w1, w2), J q = (c q0 − s q1, s q0 + c q1, q2).
        """
        k = 4 + self._n_u  # the layout of ControllerState.as_tuple
        return self._law(x[0], x[1], x[2], x[3], x[4:k], x[k:k + 3], x[k + 3:k + 6],
                         x[k + 6:], meas, adapt, diagnostics)

    def evaluate_state(self, state: ControllerState, meas: Measurement, adapt: bool = True,
                       diagnostics: bool = True) -> Evaluation:
        """:meth:`evaluate` at ``state`` itself (the same numbers as at
        ``state.as_tuple()``, without forming and slicing the flat copy)."""
        gamma, gamma_dot, vc, phi, xi, chi, obs = state
        return self._law(gamma, gamma_dot, vc[0], vc[1], phi, xi, chi, obs, meas, adapt,
                         diagnostics)

    def clamp(self, x: list[float]) -> list[float]:
        """The flat state with γ̇ and the estimates clamped into their boxes (in place)."""
        g = self.gamma_dot_max
        if not -g <= x[1] <= g:
            x[1] = min(g, max(-g, x[1]))
        b = self.vc_hat_max_m_s
        for i in (2, 3):
            if not -b <= x[i] <= b:
                x[i] = min(b, max(-b, x[i]))
        for j, (lo, hi) in enumerate(self.phi_hat_bounds):
            v = x[4 + j]
            if not lo <= v <= hi:
                x[4 + j] = min(hi, max(lo, v))
        return x

    def derivative(self, x: Sequence[float], meas: Measurement, adapt: bool = True):
        """d/dt of the flat controller state (for an ODE solver)."""
        return self.evaluate(x, meas, adapt).state_dot

    def control(self, state: ControllerState, meas: Measurement) -> Vec3:
        """τ of (15) at this state and measurement [N, N, N·m]."""
        return self.evaluate(state.as_tuple(), meas).tau

    # ---- the sampled controller -------------------------------------------------------
    def step(self, state: ControllerState, meas: Measurement, dt: float,
             adapt: bool = True) -> tuple[Vec3, ControllerState, Diagnostics]:
        """τ for this sample, and the state ``dt`` seconds later with ``meas`` held.

        The rectangle rule (see the module docstring for why). ``adapt=False``
        holds v̂_c and φ̂ while γ and the filter states evolve. The law's compiled step
        (controller/adaptive_law.py: ``dt`` checked, the observer seated, the law and the
        rectangle rule with the clamps of :meth:`_advance` in one pass); an instance
        calls it directly (its ``step`` attribute), this method is the same call.
        """
        return self._step(state, meas, dt, adapt)

    def seat_observer(self, state: ControllerState, meas: Measurement) -> ControllerState:
        """``state`` with η̂ at the measured position if it is more than
        ``observer_reset_m`` from it (v̂_c and b̂ kept); ``state`` itself otherwise and
        without a current observer."""
        if not state.obs:
            return state
        xn, ye = meas.eta[0], meas.eta[1]
        if math.hypot(xn - state.obs[0], ye - state.obs[1]) <= self.observer_reset_m:
            return state
        # the observer's model was broken (a jump, a current that changed faster than it
        # follows): its pole schedule starts again (p̂ = p0; without one p̂ = p as before)
        return state._replace(obs=(xn, ye, state.obs[2], state.obs[3], self.observer_start))

    def advance(self, state: ControllerState, meas: Measurement, dt: float,
                adapt: bool = True, state_dot: Sequence[float] | None = None
                ) -> ControllerState:
        """The controller state ``dt`` seconds later with ``meas`` held (rectangle rule).

        ``state_dot`` may pass the derivative at (state, meas, adapt) already computed
        by :meth:`evaluate`, saving one evaluation (recomputed if the observer is
        re-seated, :meth:`seat_observer`).
        """
        seated = self.seat_observer(state, meas)
        if seated is not state:
            state, state_dot = seated, None
        return self._advance(state, None, meas, dt, adapt, state_dot)

    def _advance(self, state, x0, meas, dt, adapt, state_dot) -> ControllerState:
        """The rectangle rule from ``state`` with the rates ``state_dot`` (the flat
        layout; evaluated at (state, meas, adapt) when None) and the clamps; ``x0``: the
        flat state if the caller has it (unused: the state's parts are read)."""
        if not (dt >= 0.0 and math.isfinite(dt)):
            raise ValueError(f"dt must be finite and non-negative, got {dt!r}")
        if dt == 0.0:
            return state
        if state_dot is None:
            state_dot = self.evaluate_state(state, meas, adapt, diagnostics=False).state_dot
        # the rectangle rule: the rates of this sample's (state, measurement) pair only
        # (a second stage would pair γ(t + dt) with the position of t; module docstring);
        # x + dt ẋ on each entry of the flat layout, from the state's parts, then γ̇ and
        # the estimates clamped into their boxes (clamp() written out)
        gamma, gamma_dot, vc, phi, xi, chi, obs = state
        k = self._k
        g, b = k.gamma_dot_max, k.vc_max
        r = state_dot
        y = gamma_dot + dt * r[1]
        if not -g <= y <= g:
            y = min(g, max(-g, y))
        vn = vc[0] + dt * r[2]
        if not -b <= vn <= b:
            vn = min(b, max(-b, vn))
        ve = vc[1] + dt * r[3]
        if not -b <= ve <= b:
            ve = min(b, max(-b, ve))
        phi_next = []
        j = 4
        for (_, _, _, lo, hi), ph in zip(k.unknown, phi, strict=True):
            q = ph + dt * r[j]
            if not lo <= q <= hi:
                q = min(hi, max(lo, q))
            phi_next.append(q)
            j += 1
        # j = 4 + n_u: the layout of ControllerState.as_tuple; built as the tuple it is
        return _new(ControllerState, (
            gamma + dt * r[0], y, (vn, ve), tuple(phi_next),
            (xi[0] + dt * r[j], xi[1] + dt * r[j + 1], xi[2] + dt * r[j + 2]),
            (chi[0] + dt * r[j + 3], chi[1] + dt * r[j + 4], chi[2] + dt * r[j + 5]),
            _observer_next(obs, r[j + 6:], dt, k.obs)))

    # ---- Lyapunov functions (Sec. 4, Step 4 and Step 5) ---------------------------------
    def lyapunov_V3(self, x: Sequence[float], meas: Measurement) -> float:
        """V3 (17) = ½ z1ᵀz1 + ½ z2ᵀ M z2 + ζ²/(2λβ), in the compensated errors z̄1, z̄2
        (the paper's z1, z2 unless the wrench has saturated; see the class docstring)."""
        d = self.evaluate(x, meas).diagnostics
        z1, z2 = d.z1_bar, d.z2_bar
        Mz2 = self.model.mass_times(*z2)
        return (0.5 * (z1[0] ** 2 + z1[1] ** 2 + z1[2] ** 2)
                + 0.5 * (z2[0] * Mz2[0] + z2[1] * Mz2[1] + z2[2] * Mz2[2])
                + d.zeta ** 2 / (2.0 * self.gains.lam * self.gains.beta))

    def lyapunov_V4(self, x: Sequence[float], meas: Measurement,
                    vc_true: tuple[float, float], phi_u_true: Sequence[float]) -> float:
        """V4 (22) = V3 + ½ ṽ_cᵀ Σ⁺ ṽ_c + ½ φ̃ᵀ Γ⁻¹ φ̃, needing the truth (v_c, φ_u).

        Σ⁺ and Γ⁻¹ are taken as pseudo-inverses: an estimate whose gain is zero is not
        adapted and contributes nothing. With the current observer v̂_c is not adapted
        by (24a): V4 = V3 + ½ φ̃ᵀ Γ⁻¹ φ̃ (docs/varying-currents.md, its V̇ = −W + ρᵀ ṽ_c);
        with its pole schedule Γ is the scheduled Γ p / p̂ of the state's pole p̂.
        """
        g = self.gains
        V = self.lyapunov_V3(x, meas)
        for i in range(2):
            if g.Sigma1[i] > 0.0 and not self.has_observer:
                V += 0.5 * (vc_true[i] - x[2 + i]) ** 2 / g.Sigma1[i]
        scale = 1.0
        if self.has_observer and x[-1] > self.current_observer_rad_s:
            scale = self.current_observer_rad_s / x[-1]
        for j, Gj in enumerate(g.Gamma):
            if Gj > 0.0:
                V += 0.5 * (phi_u_true[j] - x[4 + j]) ** 2 / (Gj * scale)
        return V

    def dissipation_rate(self, x: Sequence[float], meas: Measurement) -> float:
        """−V̇4 of (25) = z̄1ᵀ K1 z̄1 + z̄2ᵀ K2 z̄2 + ζ²/β."""
        return dissipation(self.gains, self.evaluate(x, meas).diagnostics)

    def without_adaptation(self) -> AdaptivePathFollower:
        """The same backstepping with Σ = 0 and Γ = 0 (estimates held at their initial
        values); a current observer keeps its states but its gains are zero (v̂_c and b̂
        held, η̂ dead-reckoned)."""
        g = replace(self.gains, Sigma1=(0.0, 0.0), Gamma=(0.0,) * self._n_u)
        return replace(self, gains=g, observer_held=self.has_observer)

    def published(self) -> AdaptivePathFollower:
        """The paper's law as published: no projection of v̂_c, φ̂ or γ̇ (the anti-windup
        filter stays: it is identically zero while τ is within tau_max)."""
        return replace(self, vc_hat_max_m_s=math.inf,
                       phi_hat_bounds=((-math.inf, math.inf),) * self._n_u,
                       gamma_dot_max=math.inf)


def sign_bounds(model: VesselModel) -> tuple[tuple[float, float], ...]:
    """The default box of φ̂: the sign of each uncertain term's nominal coefficient.

    A negative coefficient (dissipative damping, e.g. X_|u|u, N_|r|r) gives [−∞, 0], a
    positive one [0, ∞], zero no bound: the estimate may be wrong in size but never
    turns damping into anti-damping.
    """
    out = []
    for t in model.unknown_terms:
        c = t.coefficient
        out.append((-math.inf, 0.0) if c < 0.0 else (0.0, math.inf) if c > 0.0
                   else (-math.inf, math.inf))
    return tuple(out)


def dissipation(gains: Gains, d: Diagnostics) -> float:
    """−V̇4 of (25) from a step's diagnostics: z̄1ᵀ K1 z̄1 + z̄2ᵀ K2 z̄2 + ζ²/β."""
    K1, K2 = gains.K1, gains.K2
    a, b = d.z1_bar, d.z2_bar
    return (K1[0] * a[0] ** 2 + K1[1] * a[1] ** 2 + K1[2] * a[2] ** 2
            + K2[0] * b[0] ** 2 + K2[1] * b[1] ** 2 + K2[2] * b[2] ** 2
            + d.zeta ** 2 / gains.beta)
