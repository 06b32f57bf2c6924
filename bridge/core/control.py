"""The bridge's control step: measurement → controller → saturate → setpoint.

:class:`ControlStep` is the part of :class:`bridge.core.bridge.BridgeCore` that runs the
controller (any :class:`controller.interface.Controller`): the lazy advance over the
vehicle's time step, the measurement of the velocity source, divergence and recovery,
saturation, the setpoint and the ground-station reports. Link supervision (heartbeat,
streams, keep-alive, the stale failsafe, the status line) is in
:mod:`bridge.core.supervision`; message intake in :mod:`bridge.core.bridge`.
"""

from __future__ import annotations

import math
from typing import NamedTuple

from controller.adaptive import Measurement
from controller.interface import Estimates
from controller.model import saturate
from sim.wire import codecs
from sim.wire.mav import mavlink

Vec3 = tuple[float, float, float]
FLOAT32_MAX = 3.4028234663852886e38


class StepRecord(NamedTuple):
    """One control step, in full precision (the bridge's --state-csv row)."""

    t_us: int                    # the state's time on the vehicle clock
    measurement: Measurement     # what the controller was given
    state: object                # the controller state at t (before τ is applied)
    tau: Vec3                    # commanded after saturation [N, N, N·m]
    tau_unsaturated: Vec3
    saturated: tuple[bool, bool, bool]
    pos_err_m: float
    heading_err_rad: float
    zeta: float
    adapted: bool                # whether the step into this state adapted v̂_c, φ̂

    @property
    def t_ms(self) -> int:
        return self.t_us // 1000


def feedback_quantise(n: Vec3, residual: Vec3, q: float) -> tuple[Vec3, Vec3]:
    """Error feedback (first-order noise shaping) to the wire's quantum ``q`` per axis: the
    command sent is ``n`` plus the rounding left over from the last step, rounded to ``q``
    and kept in [−1, 1]; the new residual is what that rounding (or clipping) left out,
    bounded by ``q``. The commands then average to ``n`` over a few steps, where plain
    rounding holds an error of up to ``q/2`` for as long as ``n`` changes slowly (through
    ArduSub's whole-µs RC inputs, ±0.75 N of surge and sway held for seconds)."""
    if q <= 0.0:
        return n, (0.0, 0.0, 0.0)
    sent, left = [], []
    for a, r in zip(n, residual, strict=True):
        want = a + r
        k = max(-1.0, min(1.0, round(want / q) * q))
        sent.append(k)
        left.append(max(-q, min(q, want - k)))
    return tuple(sent), tuple(left)


class ControlStep:
    """Mixin of :class:`bridge.core.bridge.BridgeCore` (its attributes are the core's)."""

    # ---- the control step -------------------------------------------------------------
    def _control_step(self, parts, now: float) -> list:
        t_us, att, pos, water = parts
        out: list = []
        recovering, self._hold = self.stale or self._hold, False
        if self.stale:
            self.stale = False
            gap = now - (self._last_fresh_wall if self._last_fresh_wall is not None else now)
            self.log(f"telemetry fresh again after {gap:.1f} s: control resumed")
            out.append(codecs.statustext("vesselguide: telemetry back, control resumed",
                                         mavlink.MAV_SEVERITY_INFO))
        self._last_fresh_wall = now
        adapted = True
        ctrl = self.controller
        if self._t_last is not None and self._prev is not None:
            dt = (t_us - self._t_last) / 1e6  # exact for whole microseconds
            # Across a stale period the thrust was zero, not the τ the controller computed:
            # hold its state (no adaptation, no path progress) rather than integrate it.
            if recovering or dt > self.s.max_gap_s:
                self.counters.gaps += 1
                adapted = False
                self.log(f"telemetry gap of {dt:.2f} s on the vehicle clock: controller state "
                         "held, not integrated across it")
            else:
                prev_meas, prev_dot = self._prev
                if self._diverged_episode:  # far off the path: learn nothing (see _recover)
                    adapted = False
                    self.state = ctrl.advance(self.state, prev_meas, dt, False)
                else:
                    self.state = ctrl.advance(self.state, prev_meas, dt, True, prev_dot)
        psi = att.yaw_rad
        if self.estimator is not None:
            meas = self.estimator.measurement(t_us, self._estimates())
        elif water is not None:
            nu = (water.u_m_s, water.v_m_s, water.r_rad_s)
        else:  # ν_r ≈ Jᵀ (v_ground − v̂_c), with the current estimate of this instant
            c, s = math.cos(psi), math.sin(psi)
            vc = self._estimates().vc_hat
            dn = pos.v_north_m_s - vc[0]
            de = pos.v_east_m_s - vc[1]
            nu = (c * dn + s * de, -s * dn + c * de, att.yaw_rate_rad_s)
        if self.estimator is None:
            meas = Measurement((pos.north_m, pos.east_m, psi), nu)
        here = meas.eta[:2]  # where the vessel is (measured, or the observer's estimate)
        why = self._needs_reseat or self.controller.diverged(self.state)
        if why:
            out += self._recover(why, here, t_us)
        elif self._long_at_bound(t_us):
            out += self._recover("at_bound", here, t_us)
        ev = ctrl.evaluate(self.state, meas, not self._diverged_episode)
        err = ev.diagnostics.pos_err_m
        if not all(math.isfinite(v) for v in ev.tau):
            out += self._recover("controller_non_finite", here, t_us)
            ev = ctrl.evaluate(self.state, meas, not self._diverged_episode)
        elif not self._diverged_episode and err > self.s.divergence_path_error_m:
            out += self._recover("path_error", here, t_us)
            ev = ctrl.evaluate(self.state, meas, False)
        elif self._diverged_episode and err < 0.5 * self.s.divergence_path_error_m:
            self._diverged_episode = False
            ev = ctrl.evaluate(self.state, meas)
            self.log(f"path error back to {err:.1f} m: adaptation resumed")
            out.append(codecs.statustext("vesselguide: back near the path, adapting again",
                                         mavlink.MAV_SEVERITY_INFO))
        if not self._diverged_episode and t_us - self._snapshots[-1][0] >= 10_000_000:
            est = ctrl.estimates(self.state)
            if est is not None:
                self._snapshots.append((t_us, *est))
        self._t_last = t_us
        self._prev = (meas, ev.aux)
        self.counters.steps += 1
        self._status_steps += 1
        if not all(math.isfinite(v) for v in ev.tau):
            self.counters.rejected["controller_non_finite"] += 1
            self.log("controller produced a non-finite wrench: zero thrust sent")
            return out + [self._zero(now, t_us)]
        tau, clipped = saturate(ev.tau, self.tau_max)
        cal = self.s.calibration  # sim/wire/calibration.py: the vehicle's force of a command
        tau_norm = codecs.normalise(tau, self.tau_max) if cal is None else cal.command(tau)
        if self.s.error_feedback:
            q = codecs.CODECS[self.s.encoder].resolution(self.s.rc)
            tau_norm, self._quant_residual = feedback_quantise(tau_norm, self._quant_residual, q)
        if self.estimator is not None:
            self.estimator.applied(t_us, tau if cal is None else cal.force(tau_norm))
        for i in range(3):
            self.counters.saturated[i] += clipped[i]
        time_usec = t_us
        self.vehicle.note_command(tau_norm)
        sp = codecs.encode_setpoint(
            self.s.encoder, tau_norm,
            target_system=self.s.vehicle_system_id,
            target_component=self.s.vehicle_component_id, time_usec=time_usec, rc=self.s.rc)
        out.append(sp)
        out += self._checked([codecs.TAU_REPORT_NAME, time_usec, *tau])
        self._last_setpoint = sp
        self._last_send_wall = now
        self.counters.setpoints_sent += 1
        d = ev.diagnostics
        rec = StepRecord(t_us, meas, self.state, tau, ev.tau, clipped, d.pos_err_m,
                         d.heading_err_rad, d.zeta, adapted)
        self.last_record = rec
        self._last_time_usec = time_usec
        if self.on_step is not None:
            self.on_step(rec)
        if t_us >= self._next_report_t:
            self._next_report_t = t_us + 1e6 / self.s.report_hz
            out += self._reports(rec, time_usec)
        return out

    def _reports(self, rec: StepRecord, time_usec: int) -> list:
        """Controller state for a ground station: path error, current estimate, φ̂."""
        st = rec.state
        t_ms = rec.t_ms
        est = self.controller.estimates(st)  # None for a controller without estimates
        vc, phi = ((0.0, 0.0), ()) if est is None else est
        msgs = (self._checked([codecs.ERROR_REPORT_NAME, time_usec, rec.pos_err_m,
                               rec.heading_err_rad, rec.zeta])
                + self._checked([codecs.CURRENT_REPORT_NAME, time_usec, vc[0], vc[1],
                                 st.gamma])
                + self._checked(["VG_PATHERR", t_ms, rec.pos_err_m]))
        for i, v in enumerate(phi):
            msgs += self._checked([f"VG_PHI{i}", t_ms, v])
        return msgs

    def _checked(self, fields: list) -> list:
        """[name, time, x, y, z] → a DEBUG_VECT, [name, time, v] → a NAMED_VALUE_FLOAT,
        or nothing (counted) if a value is not a finite float32 or the time is not a
        valid field: a diverged state must never stop the daemon in ``pack``."""
        name, t, *vals = fields
        if not (all(math.isfinite(v) and abs(v) <= FLOAT32_MAX for v in vals)
                and 0 <= t < (1 << 63)):
            self.counters.reports_skipped += 1
            return []
        if len(vals) == 3:
            return [codecs.debug_vect(name, t, *vals)]
        return [codecs.named_value_float(name, min(t, 0xFFFFFFFF), vals[0])]

    # ---- divergence ---------------------------------------------------------------------
    def _long_at_bound(self, t_us: int) -> str | None:
        """"at_bound" if an estimate has sat at its bound for divergence_at_bound_s of
        vehicle time (the at-bound estimates are then reset to their initial values)."""
        boxes = self.controller.boxes()
        if not boxes:
            return None
        x = self.controller.flatten(self.state)
        long_ = False
        for i, lo, hi in boxes:
            if x[i] <= lo or x[i] >= hi:
                since = self._at_bound_since.setdefault(i, t_us)
                long_ |= t_us - since > self.s.divergence_at_bound_s * 1e6
            else:
                self._at_bound_since.pop(i, None)
        return "at_bound" if long_ else None

    def _recover(self, why: str, here: tuple[float, float], t_us: int) -> list:
        """Put the controller back on its feet.

        * "at_bound": the estimates that sat at a bound for divergence_at_bound_s are
          reset to their initial values (nothing else changes);
        * "path_error" (the vessel more than divergence_path_error_m off the path: a
          disturbance the model does not know, e.g. thrust from another sender): the
          estimates go back to those learnt at least 10 s before (what was learnt while
          the disturbance built up is discarded), γ is re-seated at the nearest path
          point, the anti-windup filter zeroed, and adaptation is frozen until the error
          is below half the bound again;
        * anything else (non-finite or absurd state, an internal error, a confirmed jump
          of the vehicle): γ re-seated, filter zeroed, non-finite estimates replaced by
          the initial ones.
        """
        self._needs_reseat = None
        self.counters.recoveries[why] += 1
        st = self.state
        if why == "at_bound":
            c = self.controller
            x, x0 = list(c.flatten(st)), c.flatten(self._initial_state)
            for i in self._at_bound_since:
                x[i] = x0[i]
            self.state = c.unflatten(x)
            self._at_bound_since.clear()
            what = "estimates long at a bound reset to their initial values"
        else:
            if why == "path_error":
                self._diverged_episode = True
                old = [sn for sn in self._snapshots if sn[0] <= t_us - 10_000_000]
                _, vc, phi = old[-1] if old else self._snapshots[0]
                st = self.controller.with_estimates(st, Estimates(vc, phi))
            self.state = self.controller.reseat(st, here[0], here[1], self._initial_state)
            what = (f"γ re-seated at {self.state.gamma:.2f} m, the nearest path point to "
                    f"({here[0]:.1f}, {here[1]:.1f}) m; anti-windup filter reset"
                    + ("; estimates of 10 s before restored, adaptation frozen until back"
                       if why == "path_error" else ""))
        if t_us - self._last_recovery_log.get(why, -(1 << 62)) < 5_000_000:
            return []  # logged and announced at most once per 5 s (vehicle time) per reason
        self._last_recovery_log[why] = t_us
        self.log(f"controller recovery ({why}): {what}")
        return [codecs.statustext(f"vesselguide: recovery ({why})")]

    def _zero(self, now: float, t_us: int | None = None):
        t = self._last_time_usec if t_us is None else t_us
        if self.estimator is not None:  # zero thrust from this step on, or just after the last
            self.estimator.applied(t if t_us is not None else t + 1, (0.0, 0.0, 0.0))
        self.counters.zero_setpoints += 1
        self._last_send_wall = now
        return codecs.encode_setpoint(
            self.s.encoder, (0.0, 0.0, 0.0), target_system=self.s.vehicle_system_id,
            target_component=self.s.vehicle_component_id, time_usec=t, rc=self.s.rc)
