"""A SITL run's rows: the truth of what the vehicle did, paired with the bridge's controller
states on the vehicle clock.

The truth is the bundled plant's truth CSV (``vesselguide plant --truth``) or, with
firmware, the simulator's own state recorded over SERIAL1 (``firmware.TruthRecorder``);
the states are the bridge's ``--state-csv``. For each sample time t the truth sample
chosen for t is paired with the newest controller state at or before t, and the row is
built as ``vesselguide sim`` builds it (``sim.runner.make_row``): path errors, the
controller's diagnostics and V4 recomputed from the truth. One merger (:func:`merge`),
two ways of choosing the sample times and their truth:

:func:`on_truth_grid`
    the bundled plant's truth rows that fall on the sample grid (its clock is the
    vehicle's, every control period); τ is the truth's (the wrench applied from t on).
:func:`on_sample_clock`
    every sample period from the vehicle time ``t0_ms`` (t = 0 there), the newest truth
    at or before each (the firmware's telemetry has its own rate), until the truth ends or
    has a hole of more than a second; τ is the bridge's.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator, Sequence
from typing import NamedTuple

from controller.interface import named
from controller.registry import build as build_controller
from sim.config import Config
from sim.runner import make_row, measurement_of

Vec3 = tuple[float, float, float]

#: a truth older than this at a sample time is a hole in it: the table stops there
MAX_TRUTH_AGE_MS = 1000


class TruthSample(NamedTuple):
    """The vehicle's state at ``t_ms`` (vehicle clock): NED position [m], heading [rad],
    velocity relative to the water in the body frame [m/s] and yaw rate [rad/s]."""

    t_ms: int
    x: float
    y: float
    psi: float
    u_r: float
    v_r: float
    r: float
    tau: Vec3 | None = None  # the wrench applied from t on (the plant's); None: the bridge's

    @property
    def pose(self) -> tuple[float, float, float, float, float, float]:
        """(x, y, ψ, u_r, v_r, r): the plant state ``sim.runner.make_row`` takes."""
        return (self.x, self.y, self.psi, self.u_r, self.v_r, self.r)


class Sample(NamedTuple):
    """A sample time and the truth chosen for it (None: none yet); ``ended``: the truth
    has ended or has a hole there, so the table stops at the first such sample that has
    a controller state."""

    t_ms: int
    truth: TruthSample | None
    ended: bool = False


def merge(config: Config, samples: Iterable[Sample], states: Sequence[dict], *,
          t0_ms: int = 0) -> list[dict]:
    """The run's rows: each sample paired with the newest controller state at or before it.

    Parameters: ``samples`` in increasing time (:func:`on_truth_grid`,
    :func:`on_sample_clock`); ``states`` the rows of the bridge's state CSV (``t_ms``, the
    controller's state fields, ``tau_*``, ``sat_*``); ``t0_ms`` the vehicle time of t = 0.
    A sample without a truth or without a state before it gives no row.

    Returns: the rows, as ``vesselguide sim`` writes them.
    """
    sc = config.scenario
    ctrl = build_controller(sc.controller_type, sc)  # the controller the bridge ran
    newest = _newest_at_or_before(states)
    out = []
    for s in samples:
        st = newest(s.t_ms)
        if s.truth is None or st is None:
            continue
        if s.ended:
            break
        state = ctrl.unflatten([st[f.name] for f in ctrl.state_fields])
        xc = ctrl.flatten(state)
        xp = s.truth.pose
        meas = measurement_of(xp)
        ev = ctrl.evaluate(state, meas)
        tau = s.truth.tau if s.truth.tau is not None else (st["tau_u"], st["tau_v"], st["tau_r"])
        sat = bool(st.get("sat_u") or st.get("sat_v") or st.get("sat_r"))
        V4 = ctrl.lyapunov(xc, meas, sc.current_ned, sc.phi_u_true)
        out.append(make_row(sc, (s.t_ms - t0_ms) / 1000.0, xp, named(ctrl, state), tau,
                            ev.diagnostics, sat, V4))
    return out


def _newest_at_or_before(states: Sequence[dict]):
    """A lookup, for increasing times, of the newest state at or before a time (None if
    there is none); of states with the same millisecond the last one written counts."""
    by_t = {round(r["t_ms"]): r for r in states}
    times = sorted(by_t)
    j = 0

    def newest(t_ms: int) -> dict | None:
        nonlocal j
        while j + 1 < len(times) and times[j + 1] <= t_ms:
            j += 1
        return by_t[times[j]] if times and times[j] <= t_ms else None

    return newest


def on_truth_grid(truth: Iterable[dict], sample_period_s: float) -> Iterator[Sample]:
    """The truth CSV's rows (``t_ms``, ``x`` … ``r``, ``tau_u`` … ``tau_r``) whose time is a
    multiple of the sample period, each its own sample."""
    step_ms = round(sample_period_s * 1000)
    for tr in truth:
        t_ms = round(tr["t_ms"])
        if t_ms % step_ms:
            continue
        yield Sample(t_ms, TruthSample(t_ms, tr["x"], tr["y"], tr["psi"], tr["u_r"], tr["v_r"],
                                       tr["r"], (tr["tau_u"], tr["tau_v"], tr["tau_r"])))


def on_sample_clock(truth: Sequence[TruthSample], *, t0_ms: int, sample_period_s: float,
                    duration_s: float) -> Iterator[Sample]:
    """Every sample period from ``t0_ms`` to ``duration_s`` after it, with the newest truth
    at or before it; ``ended`` where the truth ended before it or is older than
    :data:`MAX_TRUTH_AGE_MS`."""
    step_ms = round(sample_period_s * 1000)
    i = 0
    k = 0
    while k * sample_period_s <= duration_s + 1e-9:
        t_ms = t0_ms + k * step_ms
        k += 1
        while i + 1 < len(truth) and truth[i + 1].t_ms <= t_ms:
            i += 1
        if not truth or truth[i].t_ms > t_ms:
            yield Sample(t_ms, None)
            continue
        ended = t_ms - truth[i].t_ms > MAX_TRUTH_AGE_MS or truth[-1].t_ms < t_ms
        yield Sample(t_ms, truth[i], ended)
