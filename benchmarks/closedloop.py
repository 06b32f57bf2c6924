"""One sampled closed loop for any controller with ``step(state, meas, dt)`` (a
:class:`controller.interface.Controller` from ``controller.registry``, or a bare law),
and its figures.

The loop is :func:`sim.runner.sampled_steps`, the runner's own, with rows that do not
depend on the adaptive controller's state layout (v̂_c, φ̂): one per sample period. For
the adaptive controller they are the runner's rows (``tests/test_benchmarks.py``
checks), so the PID baseline is scored by the same loop and the same metrics.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

from sim.metrics import CONVERGED_POS_ERR_M, control_effort, rms_last, time_to_converge
from sim.runner import sampled_steps, samples_per_row
from sim.scenario import Scenario


@dataclass
class LoopResult:
    rows: list[dict]                 # t, pos_err, heading_err, tau_u, tau_v, tau_r, saturated
    plant_states: list[tuple] = field(default_factory=list)  # xp at every control step
    taus: list[tuple] = field(default_factory=list)          # τ applied from that step
    saturated_steps: int = 0
    control_steps: int = 0


def run_loop(scenario: Scenario, controller, state0, *, duration_s: float,
             sample_period_s: float | None = None, keep_trajectory: bool = False,
             on_step: Callable[[int, object, object], None] | None = None) -> LoopResult:
    """Run ``controller`` from ``state0`` on the scenario's plant for ``duration_s``.

    ``on_step(k, state, meas)`` is called before each control step (e.g. to collect
    (state, measurement) pairs). ``keep_trajectory`` keeps the plant state and applied τ
    of every control step.
    """
    Ts = scenario.sample_period_s if sample_period_s is None else sample_period_s
    per_sample = samples_per_row(scenario, Ts)
    n_steps = round(duration_s * scenario.control_rate_hz)
    out = LoopResult([])
    for k, t, xp, state, meas, tau, sat, diag in sampled_steps(scenario, controller, state0,
                                                               duration_s):
        if on_step is not None:
            on_step(k, state, meas)
        if k % per_sample == 0:
            out.rows.append({"t": t, "pos_err": diag.pos_err_m,
                             "heading_err": diag.heading_err_rad, "tau_u": tau[0],
                             "tau_v": tau[1], "tau_r": tau[2], "saturated": float(sat)})
        if keep_trajectory:
            out.plant_states.append(xp)
            out.taus.append(tau)
        if k < n_steps:
            out.saturated_steps += sat
    out.control_steps = n_steps
    return out


def quality(rows: list[dict], window_s: float = 100.0) -> dict:
    """Time to converge below 0.1 m, RMS/max path error over the last ``window_s``, ∫|τ|dt."""
    t = [r["t"] for r in rows]
    err = [r["pos_err"] for r in rows]
    late = [e for ti, e in zip(t, err, strict=True) if ti >= t[-1] - window_s - 1e-9]
    effort = control_effort(rows)
    return {
        "t_converge_s": time_to_converge(t, err, CONVERGED_POS_ERR_M),
        "rms_pos_err_last_m": rms_last(t, err, window_s),
        "max_pos_err_last_m": max(late),
        "final_pos_err_m": err[-1],
        "rms_heading_err_last_deg": math.degrees(math.sqrt(
            sum(r["heading_err"] ** 2 for r in rows if r["t"] >= t[-1] - window_s - 1e-9)
            / len(late))),
        "effort_total": sum(effort),
        "effort_u_N_s": effort[0],
        "effort_v_N_s": effort[1],
        "effort_r_N_m_s": effort[2],
        "saturated_fraction": sum(r["saturated"] for r in rows) / len(rows),
        "window_s": window_s,
        "duration_s": t[-1] - t[0],
    }
