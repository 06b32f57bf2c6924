"""In-process speed: one controller step, one plant step, a whole sampled run.

Per-step times are taken one call at a time with ``time.perf_counter_ns`` around the
call (the timer's own cost, ~0.1 µs here, is included), with the garbage collector on,
as in the running loop: a gen-0 collection that lands in a step shows in its p99.
"""

from __future__ import annotations

import time

from sim.runner import Mode, run
from sim.scenario import Scenario

from .closedloop import run_loop
from .stats import percentile


def trajectory_pairs(scenario: Scenario, *, duration_s: float, n_pairs: int):
    """(controller state, measurement) pairs and (plant state, τ) pairs, spread evenly
    over a sampled run of the scenario's adaptive controller."""
    n_steps = round(duration_s * scenario.control_rate_hz) + 1
    every = max(1, n_steps // n_pairs)
    ctrl_pairs = []

    def keep(k, state, meas):
        if k % every == 0 and len(ctrl_pairs) < n_pairs:
            ctrl_pairs.append((state, meas))

    res = run_loop(scenario, scenario.controller, scenario.initial_controller_state,
                   duration_s=duration_s, keep_trajectory=True, on_step=keep)
    plant_pairs = list(zip(res.plant_states, res.taus, strict=True))[::every][:n_pairs]
    return ctrl_pairs, plant_pairs, res


def _time_calls(fn, pairs, dt: float, repeats: int) -> list[list[float]]:
    """Per repeat, the µs of each call ``fn(a, b, dt)`` over the pairs (after a warm-up)."""
    clock = time.perf_counter_ns
    for a, b in pairs[:50]:
        fn(a, b, dt)
    out = []
    for _ in range(repeats):
        ns = []
        for a, b in pairs:
            t0 = clock()
            fn(a, b, dt)
            ns.append(clock() - t0)
        out.append([x / 1e3 for x in ns])
    return out


def time_controller_step(controller, pairs, dt: float, repeats: int):
    """Per repeat: median and p99 [µs] of ``controller.step`` over (state, meas) pairs."""
    runs = _time_calls(controller.step, pairs, dt, repeats)
    return [percentile(us, 50) for us in runs], [percentile(us, 99) for us in runs]


def time_plant_step(plant, pairs, dt: float, repeats: int):
    """Per repeat: median [µs] of ``plant.rk4_step`` over (state, τ) pairs."""
    return [percentile(us, 50) for us in _time_calls(plant.rk4_step, pairs, dt, repeats)]


def time_sampled_runs(scenario: Scenario, *, duration_s: float, repeats: int):
    """``sim.runner.run`` in sampled mode: wall [s] per repeat and the plant steps of a run."""
    walls = []
    for _ in range(repeats):
        res = run(scenario, mode=Mode.SAMPLED, duration_s=duration_s)
        walls.append(res.wall_s)
    plant_steps = res.control_steps * scenario.plant_steps_per_control
    return walls, plant_steps
