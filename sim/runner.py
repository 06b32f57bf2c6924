"""In-process closed loop: the plant of sim.plant driven by the controller, two ways.

* ``continuous`` — plant and controller states integrated together by
  ``scipy.integrate.solve_ivp`` (DOP853, tight tolerances): the reference, in which
  the Lyapunov function V4 (22) must not increase. A last state integrates the
  dissipation ``∫ (z1ᵀK1z1 + z2ᵀK2z2 + ζ²/β) dt`` so (25) can be checked.
* ``sampled`` — the plant at its own fixed RK4 step, the controller at its own rate
  with zero-order hold on τ: what a real loop does.

Both return the same rows (see :func:`columns`), one per output sample.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from enum import StrEnum

import numpy as np

from controller.adaptive import Measurement
from controller.interface import Controller, named
from controller.model import saturate as model_saturate
from controller.paths import wrap_angle
from controller.registry import adaptive_fields, as_controller, build

from .scenario import Scenario

Vec3 = tuple[float, float, float]


class Mode(StrEnum):
    CONTINUOUS = "continuous"
    SAMPLED = "sampled"


BASE_COLUMNS = (
    "t", "x", "y", "psi", "u_r", "v_r", "r", "gamma", "gamma_dot", "x_d", "y_d", "psi_d",
    "pos_err", "heading_err", "zeta", "vc_hat_n", "vc_hat_e", "tau_u", "tau_v", "tau_r",
    "V4", "saturated",
)


def columns(unknown_names: Sequence[str]) -> tuple[str, ...]:
    """CSV columns: the fixed ones, then ``phi_hat_<term>`` per estimated coefficient."""
    return BASE_COLUMNS + tuple(f"phi_hat_{n}" for n in unknown_names)


def saturate(tau: Vec3, tau_max: Vec3) -> tuple[Vec3, bool]:
    """Clip each axis to ±tau_max (the plant's actuators); say whether any axis was clipped."""
    out, clipped = model_saturate(tau, tau_max)
    return out, any(clipped)


def make_row(scenario: Scenario, t: float, xp: Sequence[float], xc, tau: Vec3, diag,
             saturated: bool, V4: float | None) -> dict[str, float | None]:
    """One output row from the plant truth ``xp``, the controller's state and τ applied.

    ``xc`` is the state as named fields (:func:`controller.interface.named`), or the
    adaptive controller's flat layout (``ControllerState.as_tuple``). A column the
    controller has no field for (v̂_c and φ̂ of a PID) is None, as is ``V4`` without one.
    """
    if not isinstance(xc, dict):
        xc = dict(zip((f.name for f in adaptive_fields(scenario.model.unknown_names)), xc,
                      strict=True))
    p = diag.path
    row: dict[str, float | None] = {
        "t": t, "x": xp[0], "y": xp[1], "psi": wrap_angle(xp[2]),
        "u_r": xp[3], "v_r": xp[4], "r": xp[5],
        "gamma": xc["gamma"], "gamma_dot": xc["gamma_dot"], "x_d": p.x, "y_d": p.y,
        "psi_d": p.psi,
        "pos_err": diag.pos_err_m, "heading_err": diag.heading_err_rad, "zeta": diag.zeta,
        "vc_hat_n": xc.get("vc_hat_n"), "vc_hat_e": xc.get("vc_hat_e"),
        "tau_u": tau[0], "tau_v": tau[1], "tau_r": tau[2],
        "V4": V4, "saturated": float(saturated),
    }
    for name in scenario.model.unknown_names:
        row[f"phi_hat_{name}"] = xc.get(f"phi_hat_{name}")
    return {k: (None if v is None else float(v)) for k, v in row.items()}


def measurement_of(xp: Sequence[float]) -> Measurement:
    """Perfect sensors: the truth, heading wrapped as an attitude sensor reports it."""
    return Measurement((xp[0], xp[1], wrap_angle(xp[2])), (xp[3], xp[4], xp[5]))


@dataclass
class RunResult:
    mode: Mode
    rows: list[dict[str, float | None]]
    columns: tuple[str, ...]
    wall_s: float
    saturated_steps: int = 0
    control_steps: int = 0
    dissipation: list[float] = field(default_factory=list)  # ∫ −V̇4 dt at each row (continuous)
    controller: str = "adaptive"  # the registry name (controller.registry) of the run's


def run(scenario: Scenario, *, mode: Mode = Mode.SAMPLED, duration_s: float | None = None,
        sample_period_s: float | None = None, rtol: float = 1e-10, atol: float = 1e-10,
        controller_override=None, truth_known: bool = True,
        tau_hook: Callable[[float, Vec3], Vec3] | None = None,
        sensor_hook: Callable[[Measurement], Measurement] | None = None,
        controller: str | Controller | None = None) -> RunResult:
    """Run the closed loop and return one row per output sample.

    ``controller``: a registry name (``controller.registry``) or a
    :class:`~controller.interface.Controller`; default the scenario's ``controller_type``.
    ``controller_override`` replaces the scenario's controller, started from the
    scenario's initial state, e.g. ``scenario.controller.without_adaptation()``.
    ``truth_known`` fills the V4 column (controllers with a Lyapunov function only).
    The continuous mode needs a controller with a continuous-time derivative.
    Sampled mode only: ``sensor_hook`` maps the true measurement to what the controller
    sees, ``tau_hook(t, τ)`` the commanded wrench to what the actuators get (both e.g. to
    model the float32 and integer fields of MAVLink).
    """
    T = scenario.duration_s if duration_s is None else float(duration_s)
    Ts = scenario.sample_period_s if sample_period_s is None else float(sample_period_s)
    if not (T > 0 and Ts > 0):
        raise ValueError("duration and sample period must be positive")
    ctrl = resolve(scenario, controller, controller_override)
    t0 = time.perf_counter()
    if Mode(mode) is Mode.CONTINUOUS:
        res = _run_continuous(scenario, ctrl, T, Ts, rtol, atol, truth_known)
    else:
        res = _run_sampled(scenario, ctrl, T, Ts, truth_known, tau_hook, sensor_hook)
    res.wall_s = time.perf_counter() - t0
    res.controller = ctrl.name
    return res


def resolve(scenario: Scenario, controller=None, controller_override=None) -> Controller:
    """The :class:`Controller` a run uses (see :func:`run`)."""
    if controller_override is not None:
        return as_controller(controller_override, scenario)
    if controller is None:
        controller = getattr(scenario, "controller_type", "adaptive")
    if isinstance(controller, str):
        return build(controller, scenario)
    return as_controller(controller, scenario)


def _V4(scenario, ctrl, xc, meas, truth_known, t=0.0):
    """V4 (22) with the truth at time t (a time-varying current's v_c(t))."""
    if not truth_known:
        return None
    return ctrl.lyapunov(xc, meas, scenario.plant.current_at(t), scenario.phi_u_true)


def samples_per_row(scenario: Scenario, sample_period_s: float) -> int:
    """Control steps per output row; the sample period must be a whole number of them."""
    per_sample = round(sample_period_s * scenario.control_rate_hz)
    if per_sample < 1 or abs(per_sample - sample_period_s * scenario.control_rate_hz) > 1e-9:
        raise ValueError("sample period must be a whole number of control periods")
    return per_sample


def sampled_steps(scenario: Scenario, ctrl, state0, duration_s: float, *,
                  tau_hook: Callable[[float, Vec3], Vec3] | None = None,
                  sensor_hook: Callable[[Measurement], Measurement] | None = None):
    """The sampled loop, for any controller with ``step(state, meas, dt)`` (a
    :class:`~controller.interface.Controller`, or a bare law such as PIDPathTracker).

    Plant RK4 at the scenario's plant rate, the controller at its own rate, zero-order
    hold on τ, saturation at ``tau_max``. Yields ``(k, t, xp, state, meas, tau, saturated,
    diag)`` at each control step k = 0 … n — the true plant state and measurement, the
    controller state before the step and the wrench applied from t on — before the plant
    moves on; callers build their rows from it.
    """
    plant = scenario.plant
    n_sub = scenario.plant_steps_per_control
    dt_c = 1.0 / scenario.control_rate_hz
    dt_p = dt_c / n_sub
    n_steps = round(duration_s * scenario.control_rate_hz)
    tau_max = scenario.model.tau_max
    xp = tuple(scenario.initial_plant_state)
    state = state0
    for k in range(n_steps + 1):
        t = k * dt_c
        meas = measurement_of(xp)
        seen = meas if sensor_hook is None else sensor_hook(meas)
        tau_cmd, next_state, diag = ctrl.step(state, seen, dt_c)
        if tau_hook is not None:
            tau_cmd = tau_hook(t, tau_cmd)
        tau, sat = saturate(tau_cmd, tau_max)
        yield k, t, xp, state, meas, tau, sat, diag
        if k == n_steps:
            return
        for i in range(n_sub):
            xp = plant.rk4_step(xp, tau, dt_p, t + i * dt_p)
        state = next_state


def _run_sampled(scenario, ctrl, T, Ts, truth_known, tau_hook, sensor_hook) -> RunResult:
    per_sample = samples_per_row(scenario, Ts)
    n_steps = round(T * scenario.control_rate_hz)
    rows = []
    sat_count = 0
    for k, t, xp, state, meas, tau, sat, diag in sampled_steps(
            scenario, ctrl, ctrl.initial_state(), T, tau_hook=tau_hook,
            sensor_hook=sensor_hook):
        if k % per_sample == 0:
            xc = ctrl.flatten(state)
            if sensor_hook is not None:  # rows report errors of the truth, not of the sensors
                diag = ctrl.evaluate(state, meas).diagnostics
            rows.append(make_row(scenario, t, xp, named(ctrl, state), tau, diag, sat,
                                 _V4(scenario, ctrl, xc, meas, truth_known, t)))
        if k < n_steps:
            sat_count += sat
    return RunResult(Mode.SAMPLED, rows, columns(scenario.model.unknown_names), 0.0,
                     sat_count, n_steps)


def closed_loop_rhs(scenario: Scenario, ctrl) -> Callable:
    """f(t, y) of the continuous closed loop, y = (plant 6, controller state, ∫ −V̇4 dt)."""
    ctrl = as_controller(ctrl, scenario)
    if not ctrl.has_derivative:
        raise ValueError(f"controller {ctrl.name} has no continuous-time form: "
                         "use the sampled mode")
    plant = scenario.plant
    tau_max = scenario.model.tau_max
    n_c = len(ctrl.state_fields)

    def rhs(t, y):
        xp = y[:6]
        xc = y[6:6 + n_c]
        ev = ctrl.derivative(xc, measurement_of(xp))
        tau, _ = saturate(ev.tau, tau_max)
        dp = plant.derivative(xp, tau, t)  # v_c(t): a time-varying current varies here too
        return [*dp, *ev.state_dot, ctrl.dissipation(ev.diagnostics)]

    return rhs


def _run_continuous(scenario, ctrl, T, Ts, rtol, atol, truth_known) -> RunResult:
    # scipy takes ~0.5 s to import: only the continuous reference needs it, so every
    # command (and the SITL processes) starts without it
    from scipy.integrate import solve_ivp

    tau_max = scenario.model.tau_max
    rhs = closed_loop_rhs(scenario, ctrl)
    n_c = len(ctrl.state_fields)
    names = tuple(f.name for f in ctrl.state_fields)
    y0 = [*scenario.initial_plant_state, *ctrl.flatten(ctrl.initial_state()), 0.0]
    n = int(math.floor(T / Ts + 1e-9))
    t_eval = np.arange(n + 1) * Ts
    sol = solve_ivp(rhs, (0.0, t_eval[-1]), y0, method="DOP853", t_eval=t_eval,
                    rtol=rtol, atol=atol)
    if not sol.success:
        raise RuntimeError(f"continuous integration failed: {sol.message}")
    cols = columns(scenario.model.unknown_names)
    rows, diss, sat_count = [], [], 0
    for i, t in enumerate(sol.t):
        y = sol.y[:, i]
        xp, xc = tuple(y[:6]), tuple(y[6:6 + n_c])
        meas = measurement_of(xp)
        ev = ctrl.derivative(xc, meas)
        tau, sat = saturate(ev.tau, tau_max)
        sat_count += sat
        rows.append(make_row(scenario, float(t), xp, dict(zip(names, xc, strict=True)), tau,
                             ev.diagnostics, sat,
                             _V4(scenario, ctrl, xc, meas, truth_known, float(t))))
        diss.append(float(y[-1]))
    return RunResult(Mode.CONTINUOUS, rows, cols, 0.0, sat_count, len(rows), diss)


def pid_summary(scenario, duration_s: float | None = None) -> tuple[list[dict], dict]:
    """Rows and summary of the PID baseline on a scenario (sampled loop, registry ``pid``)."""
    return controller_summary(scenario, "pid", duration_s)


def controller_summary(scenario, controller: str, duration_s: float | None = None
                       ) -> tuple[list[dict], dict]:
    """Rows and summary (sim.metrics.summarize, V4 not computed) of a sampled run of the
    registry's ``controller`` on a scenario; the summary names the controller."""
    from sim.metrics import summarize

    res = run(scenario, mode=Mode.SAMPLED, duration_s=duration_s, truth_known=False,
              controller=controller)
    summary = summarize(res.rows, scenario.model.unknown_names,
                        current_ned=scenario.plant.current_at(res.rows[-1]["t"]),
                        phi_u_true=scenario.phi_u_true)
    summary["controller"] = res.controller
    return res.rows, summary
