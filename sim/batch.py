"""The sampled closed loop of :mod:`sim.runner`, vectorised over N scenarios.

Same loop as :func:`sim.runner.sampled_steps` — plant RK4 at the plant rate, the
controller's sampled step at the control rate with zero-order hold on τ, saturation at
``tau_max`` — with every quantity a numpy array of shape (N,): one element per
scenario. This module holds the vectorised plant (:mod:`sim.plant`'s model, operation for
operation), the loop and the summary's figures; the controller is
:class:`controller.adaptive_batch.BatchAdaptiveLaw` (the adaptive law of
:mod:`controller.adaptive` on arrays: its sampled step (rectangle rule), anti-windup filter and
projections),
each scenario's law and initial state given by its controller's registry entry
(:meth:`controller.registry.Entry.batch_member`: ``adaptive``, ``oracle``, ``fixed``).
Each operation is the scalar code's operation, in the same order, on float64, so each
scenario's trajectory equals the scalar loop's to round-off (``tests/test_batch.py``
compares them, with saturation and active projection).

Scenarios in one batch may differ in every number (current, initial state, estimates,
true coefficients, gains, bounds, path and speed parameters, actuator limits); they
must share a *structure* (:func:`structure_key`): path and speed types, Coriolis model,
which damping terms exist and which are estimated, rates, duration and sample period.
:func:`supported` says whether a scenario can run here at all (a controller of the
registry with a vectorised form, the bundled path and speed types, a current of
:mod:`sim.current` other than a Gauss–Markov drift, a fully-actuated vessel); anything else
goes to the scalar runner. The current's type is part of the structure; its numbers are
columns (:class:`BatchCurrent`), evaluated at each RK4 stage's time as the scalar plant does.

The per-step Python overhead is O(1) in N: about 1500 numpy operations per control
step (20 plant derivative evaluations, 2 controller evaluations) on (N,) arrays.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from controller.adaptive import AdaptivePathFollower
from controller.adaptive_batch import BatchAdaptiveLaw, law_structure, mat_vec, model_columns
from controller.model import CoriolisModel, regressor_table
from controller.paths_batch import PATHS, SPEEDS, column, wrap_angles
from controller.registry import UnknownController, entry
from sim.current import ConstantCurrent, DriftingCurrent, StepCurrent, TidalCurrent
from sim.metrics import CONVERGED_POS_ERR_M
from sim.plant import Plant

from . import batch_kernel
from .scenario import Scenario

WINDOW_S = 100.0  # the summary's "last window" (sim.metrics.summarize)


def supported(scenario: Scenario, controller: str = "adaptive") -> str | None:
    """None if the batch engine runs ``controller`` (a registry name) on this scenario
    exactly, else the reason it cannot (one line)."""
    try:
        if not entry(controller).vectorised:
            return f"controller {controller} has no vectorised form (controller/registry.py)"
    except UnknownController as exc:
        return str(exc)
    ctrl = scenario.controller
    if type(ctrl) is not AdaptivePathFollower:
        return f"controller {type(ctrl).__name__} (batch runs AdaptivePathFollower only)"
    if type(ctrl.path) not in PATHS:
        return f"path {type(ctrl.path).__name__}"
    if type(ctrl.speed) not in SPEEDS:
        return f"speed assignment {type(ctrl.speed).__name__}"
    why = current_unsupported(getattr(scenario, "current_model", None))
    if why:
        return why
    if not scenario.model.fully_actuated:
        return "underactuated vessel ([vessel] actuated)"
    plant = scenario.plant
    if type(plant) is not Plant or len(tuple(plant.current_ned)) != 2:
        return "plant other than sim.plant.Plant"
    if ctrl.model is not scenario.model and ctrl.model != scenario.model:
        return "controller model differs from the plant's"
    return None


def structure_key(scenario: Scenario, duration_s: float | None = None) -> tuple:
    """Scenarios with equal keys can share a batch: the law's structure
    (:func:`controller.adaptive_batch.law_structure`: path and speed types, Coriolis
    model, whether M is diagonal, the damping terms and which are estimated; its model is
    the plant's, :func:`supported`), then the rates, sample period and duration."""
    T = scenario.duration_s if duration_s is None else float(duration_s)
    return (*law_structure(scenario.controller), scenario.control_rate_hz,
            scenario.plant_steps_per_control, scenario.sample_period_s, T,
            current_kind(getattr(scenario, "current_model", None)))


# ---- the current (sim/current.py) on arrays --------------------------------------------

def current_kind(model) -> str:
    """The current's structure: "constant" (no model), "step", "tidal" or "drift"."""
    if model is None or type(model) is ConstantCurrent:
        return "constant"
    return {StepCurrent: "step", TidalCurrent: "tidal", DriftingCurrent: "drift"}.get(
        type(model), type(model).__name__)


def current_unsupported(model) -> str | None:
    kind = current_kind(model)
    if kind not in ("constant", "step", "tidal", "drift"):
        return f"current model {kind}"
    if kind == "drift" and (model.gm_speed_std_m_s > 0.0 or model.gm_direction_std_rad > 0.0):
        return "drifting current with a Gauss-Markov perturbation"
    return None


class BatchCurrent:
    """v_c(t) of N scenarios of one current type, as (N,) arrays: each type's formula of
    :mod:`sim.current`, operation for operation, its numbers per scenario."""

    def __init__(self, scenarios: list[Scenario]):
        models = [getattr(sc, "current_model", None) for sc in scenarios]
        self.kind = current_kind(models[0])

        def per(f):
            return column([f(sc, m) for sc, m in zip(scenarios, models, strict=True)])

        if self.kind == "constant":
            self.const = [per(lambda sc, m, i=i: sc.current_ned[i]) for i in range(2)]
        elif self.kind == "step":
            self.t_step = per(lambda sc, m: m.step_time_s)
            self.before = [per(lambda sc, m: m.north_m_s), per(lambda sc, m: m.east_m_s)]
            self.after = [per(lambda sc, m: m.north_m_s + m.step_north_m_s),
                          per(lambda sc, m: m.east_m_s + m.step_east_m_s)]
        else:
            self.speed0 = per(lambda sc, m: math.hypot(m.north_m_s, m.east_m_s))
            self.dir0 = per(lambda sc, m: math.atan2(m.east_m_s, m.north_m_s))
            if self.kind == "tidal":
                self.w = per(lambda sc, m: 2.0 * math.pi / m.period_s)
                self.amp = per(lambda sc, m: m.speed_amplitude_m_s)
            else:
                self.rate = per(lambda sc, m: m.speed_rate_m_s2)
                self.rot = per(lambda sc, m: m.rotation_rate_rad_s)

    def at(self, t: float):
        """(north, east) at time t [s], each an (N,) array (or a number for all)."""
        if self.kind == "constant":
            return self.const
        if self.kind == "step":
            on = t >= self.t_step
            return [np.where(on, a, b) for a, b in zip(self.after, self.before, strict=True)]
        if self.kind == "tidal":
            speed = np.maximum(0.0, self.speed0 + self.amp * np.sin(self.w * t))
            d = self.dir0 + self.w * t
        else:  # drift without the Gauss–Markov part (its grid is all zeros: + 0.0)
            speed = np.maximum(0.0, self.speed0 + self.rate * t + 0.0)
            d = self.dir0 + self.rot * t + 0.0
        return [speed * np.cos(d), speed * np.sin(d)]


# ---- the batch -------------------------------------------------------------------------

@dataclass
class BatchResult:
    """Per-scenario figures of :func:`sim.metrics.summarize` (arrays of shape (N,))."""

    metrics: dict[str, np.ndarray]
    unknown_names: tuple[str, ...]
    t: np.ndarray                          # row times
    plant_rows: np.ndarray | None = None   # (N, rows, 6) plant state at each row (record=True)
    pos_err_rows: np.ndarray | None = None  # (N, rows)


class Batch:
    """N scenarios of one structure, as arrays; :meth:`run` runs the sampled loop.

    Parameters
    ----------
    scenarios:
        The N scenarios (non-empty, each :func:`supported`, equal :func:`structure_key`).
    duration_s:
        Simulated time [s]; default: the scenarios' own.
    controllers:
        The registry name of the controller each scenario runs (one name for all, or one
        per scenario); each must have a vectorised form.
    """

    def __init__(self, scenarios: list[Scenario], duration_s: float | None = None,
                 controllers: str | Sequence[str] = "adaptive"):
        if not scenarios:
            raise ValueError("a batch needs at least one scenario")
        names = [controllers] * len(scenarios) if isinstance(controllers, str) \
            else list(controllers)
        if len(names) != len(scenarios):
            raise ValueError(f"{len(names)} controller names for {len(scenarios)} scenarios")
        for sc, name in zip(scenarios, names, strict=True):
            why = supported(sc, name)
            if why:
                raise ValueError(f"not supported by the batch engine: {why}")
        key = structure_key(scenarios[0], duration_s)
        if any(structure_key(sc, duration_s) != key for sc in scenarios[1:]):
            raise ValueError("scenarios of one batch must share a structure (structure_key)")
        s0 = scenarios[0]
        self.n = len(scenarios)
        self.T = s0.duration_s if duration_s is None else float(duration_s)
        m0 = s0.model
        self.diag = key[3]
        self.fossen = m0.coriolis is CoriolisModel.FOSSEN
        # the plant's damping: (row, regressor_table index) of every term
        self.all_terms = [(t.row, t.index) for t in m0.damping]
        self.unknown_names = m0.unknown_names
        n_u = len(self.unknown_names)

        def per(f):
            return column([f(sc) for sc in scenarios])

        self.M, self.Mi, self.tm = model_columns([sc.model for sc in scenarios])
        self.coef_all = [per(lambda sc, j=j: sc.model.damping[j].coefficient)
                         for j in range(len(self.all_terms))]
        self.current = BatchCurrent(scenarios)
        self.xp0 = [per(lambda sc, i=i: sc.initial_plant_state[i]) for i in range(6)]
        self.phi_true = [per(lambda sc, j=j: sc.model.phi_u[j]) for j in range(n_u)]
        # the controllers: each scenario's law and initial state from its registry entry
        members = [entry(name).batch_member(sc)
                   for sc, name in zip(scenarios, names, strict=True)]
        self.law = BatchAdaptiveLaw([law for law, _ in members])
        self.xc0 = self.law.flat_state([x0 for _, x0 in members])
        self.control_rate_hz = s0.control_rate_hz
        self.n_sub = s0.plant_steps_per_control
        self.per_sample = s0.controls_per_sample

    # -- the plant (sim/plant.py) ----------------------------------------------------------
    def _plant_f(self, x, tau, t):
        """(8a) η̇ = J(ψ) ν_r + v_c(t) and (8b) M ν̇_r = τ − C(ν_r) ν_r + d(ν_r), d the
        damping terms with their (negative) coefficients, on (N,) arrays, in
        :class:`sim.plant.Plant`'s order of operations."""
        _, _, psi, u, v, r = x
        vc = self.current.at(t)
        c, s = np.cos(psi), np.sin(psi)
        M = self.M
        if self.diag:
            pu, pv = M[0] * u, M[4] * v
        else:
            pu = M[0] * u + M[1] * v + M[2] * r
            pv = M[3] * u + M[4] * v + M[5] * r
        Cn = (-pv * r, pu * r, pv * u - pu * v if self.fossen else 0.0)
        tab = regressor_table(u, v, r)
        D = [0.0, 0.0, 0.0]
        for (row, i), coef in zip(self.all_terms, self.coef_all, strict=True):
            D[row] = D[row] + coef * tab[i]
        f0 = tau[0] - Cn[0] + D[0]
        f1 = tau[1] - Cn[1] + D[1]
        f2 = tau[2] - Cn[2] + D[2]
        a0, a1, a2 = mat_vec(self.Mi, self.diag, f0, f1, f2)
        return (c * u - s * v + vc[0], s * u + c * v + vc[1], r, a0, a1, a2)

    def _rk4(self, x, tau, dt, t):
        f = self._plant_f
        k1 = f(x, tau, t)
        h = 0.5 * dt
        k2 = f([a + h * b for a, b in zip(x, k1, strict=True)], tau, t + h)
        k3 = f([a + h * b for a, b in zip(x, k2, strict=True)], tau, t + h)
        k4 = f([a + dt * b for a, b in zip(x, k3, strict=True)], tau, t + dt)
        d6 = dt / 6.0
        return [a + d6 * (b1 + 2.0 * b2 + 2.0 * b3 + b4)
                for a, b1, b2, b3, b4 in zip(x, k1, k2, k3, k4, strict=True)]

    def use_kernel(self) -> bool:
        """Whether :meth:`run` steps the plant with :mod:`sim.batch_kernel` (numba present,
        not turned off, a constant current); else the numpy path above."""
        return batch_kernel.enabled() and self.current.kind == "constant"

    def use_law_kernel(self) -> bool:
        """Whether :meth:`run` steps the law with :func:`sim.batch_kernel.law_step` (numba
        present and not turned off; any current); else
        :meth:`controller.adaptive_batch.BatchAdaptiveLaw.step`."""
        return batch_kernel.enabled()

    def _kernel_args(self) -> tuple:
        """The plant's numbers as sim.batch_kernel.plant_substeps takes them (C arrays)."""
        n = self.n

        def full(cols):
            return np.ascontiguousarray(np.broadcast_to(np.array(cols, dtype=float),
                                                        (len(cols), n)))

        return (full(self.M), full(self.Mi), self.diag, self.fossen,
                np.array([row for row, _ in self.all_terms], dtype=np.int64),
                np.array([i for _, i in self.all_terms], dtype=np.int64),
                full(self.coef_all) if self.coef_all else np.zeros((0, n)),
                *(np.ascontiguousarray(np.broadcast_to(np.asarray(c, dtype=float), (n,)))
                  for c in self.current.const))

    # -- the loop (sim.runner.sampled_steps) and the summary's figures ---------------------
    def run(self, *, record: bool = False, diverged_pos_err_m: float = 1e4,
            progress=None) -> BatchResult:
        """Run every scenario to the end. ``progress(fraction)``, if given, is called with
        the fraction of the control steps done, about every 5 % (it reads nothing back)."""
        dt_c = 1.0 / self.control_rate_hz
        dt_p = dt_c / self.n_sub
        n_steps = round(self.T * self.control_rate_hz)
        per = self.per_sample
        row_ks = list(range(0, n_steps + 1, per))
        t_rows = [k * dt_c for k in row_ks]
        t_end = t_rows[-1]
        n_rows = len(row_ks)
        N = self.n
        xp = [a.copy() for a in self.xp0]
        xc = [a.copy() for a in self.xc0]
        thr = CONVERGED_POS_ERR_M
        last_bad = np.full(N, -1)
        ss_win = np.zeros(N)
        n_win = 0
        max_win = np.full(N, -np.inf)
        max_all = np.full(N, -np.inf)
        effort = [np.zeros(N), np.zeros(N), np.zeros(N)]
        max_tau = [np.zeros(N), np.zeros(N), np.zeros(N)]
        sat_rows = np.zeros(N)
        diverged = np.zeros(N, dtype=bool)
        prev_tau, prev_t = None, None
        plant_rows = np.empty((N, n_rows, 6)) if record else None
        pos_rows = np.empty((N, n_rows)) if record else None
        last = None
        ri = 0
        kern = self._kernel_args() if self.use_kernel() else None
        # the law compiled (sim/batch_kernel.py) wherever numba is on, any current
        lawk = batch_kernel.law_args(self.law) if self.use_law_kernel() else None
        if lawk is not None:
            xc = np.array(xc)
            if kern is not None:
                xp = np.array(xp)
        with np.errstate(all="ignore"):
            every = max(1, n_steps // 20)
            for k in range(n_steps + 1):
                if progress is not None and k % every == 0 and k:
                    progress(k / n_steps)
                if lawk is not None:  # the same step and clamp, compiled
                    tau_cmd, tau, xc_next, pos_err, head_err = batch_kernel.law_step(
                        xc, xp if kern is not None else np.array(xp), dt_c, *lawk)
                else:
                    meas = (xp[0], xp[1], wrap_angles(xp[2]), xp[3], xp[4], xp[5])
                    tau_cmd, xc_next, (pos_err, head_err) = self.law.step(xc, meas, dt_c)
                    tm = self.tm
                    tau = [np.maximum(-tm[i], np.minimum(tm[i], tau_cmd[i]))
                           for i in range(3)]
                if k % per == 0:
                    t = k * dt_c
                    sat = ((tau[0] != tau_cmd[0]) | (tau[1] != tau_cmd[1])
                           | (tau[2] != tau_cmd[2]))
                    bad = ~(pos_err < thr)
                    last_bad = np.where(bad, ri, last_bad)
                    if t >= t_end - WINDOW_S - 1e-9:
                        ss_win = ss_win + pos_err * pos_err
                        n_win += 1
                        max_win = np.maximum(max_win, pos_err)
                    for i in range(3):
                        at = np.abs(tau[i])
                        max_tau[i] = np.maximum(max_tau[i], at)
                        if prev_tau is not None:
                            effort[i] = effort[i] + 0.5 * (prev_tau[i] + at) * (t - prev_t)
                    prev_tau = [np.abs(a) for a in tau]
                    prev_t = t
                    sat_rows = sat_rows + sat
                    max_all = np.maximum(max_all, pos_err)
                    diverged |= ~np.isfinite(pos_err) | (pos_err > diverged_pos_err_m)
                    if record:
                        for i in range(6):
                            plant_rows[:, ri, i] = xp[i]
                        pos_rows[:, ri] = pos_err
                    last = (pos_err, head_err, [a.copy() for a in xc])
                    ri += 1
                if k == n_steps:
                    break
                t = k * dt_c
                if kern is not None:  # the same sub-steps, compiled (sim/batch_kernel.py)
                    xk = np.array(xp)  # a copy: the recorded rows and xp stay apart
                    batch_kernel.plant_substeps(xk, np.asarray(tau, dtype=float), *kern,
                                                dt_p, self.n_sub)
                    xp = xk if lawk is not None else list(xk)
                else:
                    for i in range(self.n_sub):
                        xp = self._rk4(xp, tau, dt_p, t + i * dt_p)
                xc = xc_next
        pos_err, head_err, xc_last = last
        t_arr = np.array(t_rows)
        conv_i = last_bad + 1
        t_conv = np.where(conv_i < n_rows, t_arr[np.minimum(conv_i, n_rows - 1)], np.nan)
        vcn, vce = xc_last[2], xc_last[3]
        vc_end = self.current.at(t_rows[-1])  # the true current at the last row
        met = {
            "duration_s": np.full(N, t_rows[-1] - t_rows[0]),
            "final_pos_err_m": pos_err,
            "final_heading_err_rad": head_err,
            "t_converge_s": t_conv,
            "rms_pos_err_last_100s_m": np.sqrt(ss_win / n_win),
            "max_pos_err_last_100s_m": max_win,
            "max_pos_err_m": max_all,
            "vc_hat_n_m_s": vcn,
            "vc_hat_e_m_s": vce,
            "vc_err_m_s": np.hypot(vc_end[0] - vcn, vc_end[1] - vce),
            "max_abs_tau_u_N": max_tau[0], "max_abs_tau_v_N": max_tau[1],
            "max_abs_tau_r_N_m": max_tau[2],
            "saturated_fraction": sat_rows / n_rows,
            "effort_u_N_s": effort[0], "effort_v_N_s": effort[1], "effort_r_N_m_s": effort[2],
        }
        for j, name in enumerate(self.unknown_names):
            true = self.phi_true[j]
            met[f"phi_hat_{name}"] = xc_last[4 + j]
            met[f"phi_rel_err_pct_{name}"] = np.where(
                true != 0.0, 100.0 * (true - xc_last[4 + j]) / np.where(true != 0, true, 1.0),
                np.nan)
        diverged |= ~np.isfinite(pos_err)
        met["diverged"] = diverged
        return BatchResult(met, self.unknown_names, t_arr, plant_rows, pos_rows)


def run_batch(scenarios: list[Scenario], duration_s: float | None = None, *,
              record: bool = False, controllers: str | Sequence[str] = "adaptive"
              ) -> BatchResult:
    """Run N scenarios of one structure in one vectorised sampled loop (see :class:`Batch`)."""
    return Batch(scenarios, duration_s, controllers).run(record=record)
