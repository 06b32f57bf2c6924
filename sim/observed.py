"""The in-process sampled loop with sensors: the controller sees a simulated sensor stream.

Where ``sim.runner``'s sampled loop hands the controller the plant's true (η, ν_r), this
loop measures the plant through ``sim.sensors`` (seeded noise) and a GNSS model (fix
rate, latency, the 1e−7 deg / 1 cm/s quantisation of GLOBAL_POSITION_INT), and builds
the controller's measurement the way the bridge does, from one of three sources:

* ``water`` — ν_r from the (noisy) water-velocity sensor, η from the last fix delivered
  (this instant's, without latency: the bridge steps when VEL_WATER completes a state);
* ``ground`` — ν_r ≈ Jᵀ(v_ground − v̂_c) (the bridge's ground source, the same
  :func:`controller.kinematics.relative_velocity_body`);
* ``observer`` — ``sim.estimation.VelocityEstimator``, the bridge's own observer code,
  fed with the same decoded samples (``sim.wire.codecs.Attitude``/``Position``) in the
  order the plant publishes them: at each control instant the attitude first (which
  triggers the control step), then any GNSS fix delivered by then.

The plant, its RK4 step and the zero-order hold are those of ``sim.runner``.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from controller.adaptive import Measurement
from controller.interface import Estimates, named
from controller.kinematics import relative_velocity_body
from controller.paths import wrap_angle
from sim.estimation import EstimatorSettings, VelocityEstimator
from sim.runner import Mode, RunResult, columns, make_row, measurement_of, resolve, saturate
from sim.scenario import Scenario
from sim.sensors import SensorNoise, Sensors
from sim.wire.codecs import Attitude, Position
from sim.wire.geodesy import geodetic_from_ned, ned_from_geodetic

SOURCES = ("water", "ground", "observer")
EXTRA_COLUMNS = ("vc_n", "vc_e", "obs_vc_n", "obs_vc_e", "obs_nu_err", "obs_pos_err")


@dataclass(frozen=True)
class GnssModel:
    """Fix rate [Hz] (a whole divisor of the control rate), latency [s] (rounded up to
    control periods, as a vehicle delivers it), quantised like GLOBAL_POSITION_INT."""

    rate_hz: float = 20.0
    latency_s: float = 0.0
    quantised: bool = False
    origin: tuple[float, float] = (38.7369, -9.1427)

    def __post_init__(self) -> None:
        if not (math.isfinite(self.rate_hz) and self.rate_hz > 0.0):
            raise ValueError("GNSS rate must be positive")
        if not (math.isfinite(self.latency_s) and self.latency_s >= 0.0):
            raise ValueError("GNSS latency must not be negative")

    def fix(self, t_us: int, north: float, east: float, vn: float, ve: float) -> Position:
        if self.quantised:  # GLOBAL_POSITION_INT: lat/lon in 1e-7 deg, vx/vy in cm/s
            lat, lon = geodetic_from_ned(north, east, *self.origin)
            north, east = ned_from_geodetic(round(lat * 1e7) / 1e7, round(lon * 1e7) / 1e7,
                                            *self.origin)
            vn, ve = round(vn * 100.0) / 100.0, round(ve * 100.0) / 100.0
        return Position(t_us, north, east, vn, ve)


def run_observed(scenario: Scenario, *, source: str = "observer",
                 noise: SensorNoise | None = None, gnss: GnssModel | None = None,
                 estimator: EstimatorSettings | None = None, seed: int = 1,
                 duration_s: float | None = None, sample_period_s: float | None = None,
                 controller_override=None, state0=None, controller=None,
                 observer_prior: Estimates | None = None) -> RunResult:
    """Run the closed loop through sensors; rows as ``sim.runner`` plus EXTRA_COLUMNS
    (the true current, the observer's current, |ν̂_r − ν_r| and |η̂ − η| in position).

    ``observer_prior``: the observer's initial current and damping; by default, as the
    bridge does, the controller's initial estimates (an oracle's are the truth), or the
    scenario's configured ones for a controller without estimates.

    ``controller_override``/``state0``: another controller with ``step(state, meas, dt)``
    (e.g. the PID baseline or the oracle); its rows then carry the path error of the
    truth and NaN where the adaptive controller's state is missing.
    """
    if source not in SOURCES:
        raise ValueError(f"velocity source must be one of {', '.join(SOURCES)}")
    import time as _time

    noise = SensorNoise() if noise is None else noise
    gnss = GnssModel() if gnss is None else gnss
    estimator = EstimatorSettings() if estimator is None else estimator

    t_wall = _time.perf_counter()
    sc = scenario
    ctrl = resolve(sc, controller, controller_override)  # a controller.interface.Controller
    state = state0 if state0 is not None else ctrl.initial_state()
    T = sc.duration_s if duration_s is None else float(duration_s)
    Ts = sc.sample_period_s if sample_period_s is None else float(sample_period_s)
    rate = sc.control_rate_hz
    per_sample = round(Ts * rate)
    per_fix = round(rate / gnss.rate_hz)
    if per_fix < 1 or abs(per_fix * gnss.rate_hz - rate) > 1e-9 * rate:
        raise ValueError(f"GNSS rate {gnss.rate_hz} Hz must divide the control rate {rate} Hz")
    delay_steps = math.ceil(gnss.latency_s * rate - 1e-9)
    plant = sc.plant
    sensors = Sensors(plant, noise, np.random.default_rng(seed))
    adaptive = ctrl.estimates(state) is not None  # a controller with v̂_c and φ̂
    # the observer starts from the controller's initial estimates (v̂_c, φ̂), as in the
    # bridge; from the scenario's for a controller without them (the PID baseline)
    x0 = sc.initial_controller_state
    est_state = ctrl.estimates(state) if adaptive else Estimates(x0.vc_hat, x0.phi_hat)
    if observer_prior is not None:
        est_state = Estimates(tuple(observer_prior.vc_hat), tuple(observer_prior.phi_hat))
    est = (VelocityEstimator(sc.model, estimator, est_state) if source == "observer"
           else None)
    n_sub = sc.plant_steps_per_control
    dt_c = 1.0 / rate
    dt_p = dt_c / n_sub
    period_us = round(1e6 / rate)
    n_steps = round(T * rate)
    tau_max = sc.model.tau_max
    xp = tuple(sc.initial_plant_state)
    tau = (0.0, 0.0, 0.0)
    sat = False
    in_flight: deque[tuple[int, Position]] = deque()
    last_fix: Position | None = None
    cols = columns(sc.model.unknown_names) + EXTRA_COLUMNS
    rows: list[dict] = []
    sat_count = steps = 0
    for k in range(n_steps + 1):
        t = k * dt_c
        t_us = k * period_us
        rd = sensors.read(xp, t)
        if k % per_fix == 0:
            in_flight.append((k + delay_steps, gnss.fix(t_us, rd.north_m, rd.east_m,
                                                        rd.v_north_m_s, rd.v_east_m_s)))
        att = Attitude(t_us, rd.heading_rad, rd.yaw_rate_rad_s)
        arrived = []
        while in_flight and in_flight[0][0] <= k:
            arrived.append(in_flight.popleft()[1])
        meas = None
        if est is not None:
            if est.add(att):
                meas = est.measurement(t_us, ctrl.estimates(state) if adaptive else est_state)
        else:  # the bridge steps once VEL_WATER, published last, completes the state
            if arrived:
                last_fix = arrived[-1]
            if last_fix is not None:
                if source == "water":
                    nu = (rd.u_r_m_s, rd.v_r_m_s, rd.yaw_rate_rad_s)
                else:
                    vc = ctrl.estimates(state).vc_hat if adaptive else (0.0, 0.0)
                    u, v = relative_velocity_body(att.yaw_rad, last_fix.v_north_m_s,
                                                  last_fix.v_east_m_s, vc)
                    nu = (u, v, att.yaw_rate_rad_s)
                meas = Measurement((last_fix.north_m, last_fix.east_m, att.yaw_rad), nu)
        next_state = state
        if meas is not None:
            tau_cmd, next_state, _ = ctrl.step(state, meas, dt_c)
            if not all(math.isfinite(v) for v in tau_cmd):
                tau_cmd = (0.0, 0.0, 0.0)
            tau, sat = saturate(tau_cmd, tau_max)
            if est is not None:
                est.applied(t_us, tau)
            steps += 1
        if est is not None:
            for fix in arrived:  # after the attitude-triggered step, as on the wire
                est.add(fix)
        if k % per_sample == 0:
            rows.append(_row(sc, ctrl, adaptive, t, xp, state, tau, sat, est, plant))
        if k == n_steps:
            break
        sat_count += sat and meas is not None
        for i in range(n_sub):
            xp = plant.rk4_step(xp, tau, dt_p, t + i * dt_p)
        state = next_state
    res = RunResult(Mode.SAMPLED, rows, cols, _time.perf_counter() - t_wall, sat_count, steps)
    res.estimator = est  # type: ignore[attr-defined]  (its counters, for the summary)
    return res


def adaptive_state(state) -> bool:
    return hasattr(state, "vc_hat") and hasattr(state, "phi_hat")


def _row(sc, ctrl, adaptive, t, xp, state, tau, sat, est, plant) -> dict:
    true_meas = measurement_of(xp)
    if adaptive:
        diag = ctrl.evaluate(state, true_meas).diagnostics
        row = make_row(sc, t, xp, named(ctrl, state), tau, diag, sat, None)
    else:  # another controller: the truth's errors about its γ
        p = ctrl.path.evaluate(state.gamma)
        row = {c: math.nan for c in columns(sc.model.unknown_names)}
        row.update(t=t, x=xp[0], y=xp[1], psi=wrap_angle(xp[2]), u_r=xp[3], v_r=xp[4],
                   r=xp[5], gamma=state.gamma, gamma_dot=state.gamma_dot, x_d=p.x, y_d=p.y,
                   psi_d=p.psi, pos_err=math.hypot(xp[0] - p.x, xp[1] - p.y),
                   heading_err=wrap_angle(xp[2] - p.psi), tau_u=tau[0], tau_v=tau[1],
                   tau_r=tau[2], saturated=float(sat), V4=None)
    vc = plant.current_at(t)
    row["vc_n"], row["vc_e"] = vc
    if est is not None and est.started:
        e = est.observer.estimate(round(t * 1e6))
        row["obs_vc_n"], row["obs_vc_e"] = e.current
        row["obs_nu_err"] = math.sqrt(sum((a - b) ** 2 for a, b in zip(e.nu_r, xp[3:],
                                                                      strict=True)))
        row["obs_pos_err"] = math.hypot(e.eta[0] - xp[0], e.eta[1] - xp[1])
    else:
        row["obs_vc_n"] = row["obs_vc_e"] = row["obs_nu_err"] = row["obs_pos_err"] = None
    return row
