"""A large disturbance at the start of the paper run, through the bridge's core.

The plant is driven through :class:`bridge.core.bridge.BridgeCore` (telemetry built as the
bundled plant sends it, setpoints decoded as it decodes them, no sockets), and for the
first ``disturbance_s`` seconds the actuators apply full thrust on every axis whatever
the bridge commands: a second sender with full-thrust setpoints, as in issue 9. The
bridge does not know. Figures: the path error over the last 100 s, the time after
which the error stays below 0.1 m, and the signs of φ̂ throughout, against the same run
undisturbed. ``python -m benchmarks.disturbance [--duration S]`` prints them.
"""

from __future__ import annotations

import argparse
import json
import math

from bridge.core.bridge import BridgeCore, BridgeSettings
from sim.metrics import rms_last, time_to_converge
from sim.wire.codecs import Encoder
from sim.wire.mav import mavlink

from .latency import telemetry  # the bundled plant's own encoder


class _Wire:
    """Pack with the vehicle's ids and parse back, as a receiver sees a message."""

    def __init__(self, system=1, component=1):
        self.tx = mavlink.MAVLink(None, srcSystem=system, srcComponent=component)
        self.rx = mavlink.MAVLink(None)

    def __call__(self, msg):
        return self.rx.parse_char(bytes(msg.pack(self.tx)))


def run_through_core(scenario, duration_s: float, disturbance_s: float = 0.0,
                     disturbance=None, settings: BridgeSettings | None = None):
    """(rows, core): one row per second: t, pos_err (of the truth), φ̂, v̂_c."""
    s = settings or BridgeSettings(encoder=Encoder.ACTUATOR_CONTROL_TARGET)
    core = BridgeCore(scenario.controller, scenario.initial_controller_state, s,
                      scenario.model.tau_max, scenario.control_rate_hz)
    veh = _Wire(1, 1)
    tm = scenario.model.tau_max
    dist = tuple(tm) if disturbance is None else tuple(disturbance)
    plant = scenario.plant
    n_sub = scenario.plant_steps_per_control
    dt = 1.0 / scenario.control_rate_hz
    xp = scenario.initial_plant_state
    core.handle(veh(mavlink.MAVLink_heartbeat_message(
        mavlink.MAV_TYPE_SURFACE_BOAT, mavlink.MAV_AUTOPILOT_GENERIC, 0, 0,
        mavlink.MAV_STATE_ACTIVE, 3)), 0.0)
    tau = (0.0, 0.0, 0.0)
    rows = []
    per_row = round(1.0 / dt)
    for k in range(round(duration_s / dt) + 1):
        t = k * dt
        out = []
        for m in telemetry(xp, round(t * 1e6), scenario.current_ned):
            out += core.handle(veh(m), t)
        for m in out:
            if m.get_type() == "SET_ACTUATOR_CONTROL_TARGET":
                c = m.controls
                tau = (c[3] * tm[0], c[4] * tm[1], c[2] * tm[2])
        if k % per_row == 0 and core.last_record is not None:
            st = core.state
            p = scenario.controller.path.evaluate(st.gamma)
            rows.append(dict(t=t, pos_err=math.hypot(xp[0] - p.x, xp[1] - p.y),
                             phi_hat=st.phi_hat, vc_hat=st.vc_hat))
        applied = dist if t < disturbance_s else tau
        for _ in range(n_sub):
            xp = plant.rk4_step(xp, applied, dt / n_sub)
    return rows, core


def figures(scenario, duration_s: float = 700.0, disturbance_s: float = 40.0) -> dict:
    out, series = {}, {}
    for name, d in (("undisturbed", 0.0), ("disturbed", disturbance_s)):
        rows, core = run_through_core(scenario, duration_s, d)
        t = [r["t"] for r in rows]
        e = [r["pos_err"] for r in rows]
        series[name] = (t, e)
        phi = [r["phi_hat"] for r in rows]
        signs_ok = all(
            all((p <= 0.0) if c < 0 else (p >= 0.0) if c > 0 else True
                for p, c in zip(ph, scenario.model.phi_u, strict=True)) for ph in phi)
        vc = rows[-1]["vc_hat"]
        cur = scenario.current_ned
        out[name] = dict(
            final_pos_err_m=e[-1], rms_last_100s_m=rms_last(t, e, 100.0),
            max_last_100s_m=max(x for ti, x in zip(t, e, strict=True) if ti >= t[-1] - 100),
            t_below_0_1m_s=time_to_converge(t, e), max_pos_err_m=max(e),
            vc_err_m_s=math.hypot(cur[0] - vc[0], cur[1] - vc[1]),
            phi_hat_final=dict(zip(scenario.model.unknown_names, phi[-1], strict=True)),
            phi_hat_signs_physical_throughout=signs_ok,
            recoveries=dict(core.counters.recoveries))
    u, dd = out["undisturbed"], out["disturbed"]
    t, e = series["disturbed"]
    tb = time_to_converge(t, e, 2.0 * u["max_last_100s_m"])
    dd["t_back_within_2x_undisturbed_max_s"] = tb
    dd["recovery_time_after_disturbance_s"] = None if tb is None else tb - disturbance_s
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default="configs/paper.toml")
    ap.add_argument("--duration", type=float, default=700.0)
    ap.add_argument("--disturbance", type=float, default=40.0)
    a = ap.parse_args(argv)
    from sim.config import load
    sc = load(a.config).scenario
    print(json.dumps(figures(sc, a.duration, a.disturbance), indent=2, default=float))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
