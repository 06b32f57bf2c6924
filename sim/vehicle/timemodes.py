"""The plant's two time modes: the loops that drive :class:`sim.vehicle.endpoint.Endpoint`.

* ``lockstep`` — deterministic and as fast as the peer answers: each control step
  publishes the telemetry due, waits (wall clock, bounded) for the setpoint that answers
  it, then integrates one control period. With no loss or latency and a bridge answering
  every step, this is the in-process sampled loop of ``sim.runner`` with a link inside.
* ``realtime`` — plant steps paced by the wall clock (× ``speedup``); setpoints are taken
  whenever they arrive, as a real vehicle would.
"""

from __future__ import annotations

import time
from enum import StrEnum

from .endpoint import POLL_S, Endpoint


class TimeMode(StrEnum):
    LOCKSTEP = "lockstep"
    REALTIME = "realtime"


def run_lockstep(ep: Endpoint, duration_s: float) -> None:
    """Per control step: publish, await the answer, apply, record, integrate."""
    scenario = ep.config.scenario
    n_sub = scenario.plant_steps_per_control
    dt_c = 1.0 / scenario.control_rate_hz   # the same expressions as sim.runner,
    dt_p = dt_c / n_sub                     # so the arithmetic is bit-identical
    n_steps = round(duration_s * scenario.control_rate_hz)
    for k in range(n_steps + 1):
        if ep.stop.is_set():
            return
        t = ep.t_s = k * dt_c
        ep.drain(t)  # what arrived before this step's telemetry answers nothing here
        _, stamps = ep.publish(t)
        if stamps:
            ep.await_answer(t, stamps)
        ep.apply_setpoint(t)
        ep.write_truth(t)
        ep.steps += 1
        if k == n_steps:
            return
        for i in range(n_sub):
            ep.x = ep.plant.rk4_step(ep.x, ep.tau, dt_p, t + i * dt_p)


def run_realtime(ep: Endpoint, duration_s: float, speedup: float) -> None:
    """Per plant step: receive, apply, publish, integrate; paced by the wall clock."""
    scenario = ep.config.scenario
    dt_p = (1.0 / scenario.control_rate_hz) / scenario.plant_steps_per_control
    n_steps = round(duration_s / dt_p)
    wall0 = time.monotonic()
    for j in range(n_steps + 1):
        if ep.stop.is_set():
            return
        t = ep.t_s = j * dt_p
        ep.drain(t)
        ep.apply_setpoint(t)
        state_due, _ = ep.publish(t)
        if state_due:
            ep.write_truth(t)
        ep.steps += 1
        if j == n_steps:
            return
        ep.x = ep.plant.rk4_step(ep.x, ep.tau, dt_p, t)
        tick = wall0 + (j + 1) * dt_p / speedup  # against the start: no drift
        lag = time.monotonic() - tick
        ep.counters.max_lag_s = max(ep.counters.max_lag_s, lag)
        while (wait := tick - time.monotonic()) > 0.0 and not ep.stop.is_set():
            ep.stop.wait(min(wait, POLL_S))
            ep.idle()
