"""The bridge's control step: measurement → controller → saturate → setpoint.

:class:`ControlStep` is the part :class:`bridge.core.bridge.BridgeCore` owns to run the
controller (any :class:`controller.interface.Controller`): the lazy advance over the
vehicle's time step, the measurement of the velocity source, divergence and recovery,
saturation, the setpoint and the ground-station reports. It reads and writes what the
core's parts share through a :class:`bridge.core.state.CoreState`; the rest (the
previous step, the recovery snapshots, error feedback) is its own. Link supervision
(heartbeat, streams, keep-alive, the stale failsafe, the status line) is in
:mod:`bridge.core.supervision`; message intake in :mod:`bridge.core.bridge`.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable
from typing import NamedTuple

from bridge.core.state import CoreState, Snapshot
from controller.adaptive import Measurement
from controller.hold import CurrentHold
from controller.interface import Estimates
from controller.kinematics import relative_velocity_body
from controller.model import saturate
from controller.paths import nearest_gamma, period, wrap_angle
from sim.wire import codecs
from sim.wire.mav import mavlink

Vec3 = tuple[float, float, float]
FLOAT32_MAX = 3.4028234663852886e38
#: vehicle time after a resume far off the path (resume_dead_zone_m) after which the
#: controller adapts again whatever the error [s]
RESUME_FREEZE_MAX_S = 60.0
#: the take-up after a gap looks for the nearest path point within twice the vessel's
#: distance from the held path point plus this, about the held γ [m]
TAKE_UP_WINDOW_M = 10.0
TAKE_UP_MARGIN_M = 0.05
#: a re-seat far off the path joins it where it runs the vessel's way (within this of the
#: vessel's heading) if such a point is at most JOIN_DISTANCE_FACTOR times as far as the
#: nearest point [rad]
JOIN_HEADING_RAD = 0.5 * math.pi
JOIN_DISTANCE_FACTOR = 2.0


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


def feedback_quantise(n: Vec3, residual: Vec3, q: float | Vec3) -> tuple[Vec3, Vec3]:
    """Error feedback (first-order noise shaping) to the wire's quantum ``q`` per axis: the
    command sent is ``n`` plus the rounding left over from the last step, rounded to ``q``
    and kept in [−1, 1]; the new residual is what that rounding (or clipping) left out,
    bounded by ``q``. The commands then average to ``n`` over a few steps, where plain
    rounding holds an error of up to ``q/2`` for as long as ``n`` changes slowly (through
    ArduSub's whole-µs RC inputs, ±0.75 N of surge and sway held for seconds). ``q`` is
    one quantum for every axis or one per axis (0: that axis is not quantised)."""
    qs = (q, q, q) if isinstance(q, (int, float)) else tuple(q)
    if max(qs) <= 0.0:
        return n, (0.0, 0.0, 0.0)
    sent, left = [], []
    for a, r, q in zip(n, residual, qs, strict=True):
        if q <= 0.0:
            sent.append(a)
            left.append(0.0)
            continue
        want = a + r
        k = max(-1.0, min(1.0, round(want / q) * q))
        sent.append(k)
        left.append(max(-q, min(q, want - k)))
    return tuple(sent), tuple(left)


class ControlStep:
    """The controller's side of the core: one :meth:`step` per complete, fresh state.

    Built with the shared ``st``, the ``vehicle`` supervisor (told of each command),
    the saturation ``tau_max``, the controller state recoveries go back to
    (``initial_state``), the core's ``log`` and ``on_step`` (called with each
    :class:`StepRecord`)."""

    def __init__(self, st: CoreState, vehicle, tau_max: Vec3, initial_state,
                 log: Callable[[str], None], on_step: Callable[[StepRecord], None] | None):
        self.st = st
        self.vehicle = vehicle
        self.tau_max = tau_max
        self.log = log
        self.on_step = on_step
        self.initial_state = initial_state
        self.t_last: int | None = None    # vehicle time [µs] of the last step
        self.prev: tuple | None = None    # (measurement, state_dot) of that step
        self.quant_residual = (0.0, 0.0, 0.0)  # error feedback (feedback_quantise)
        self.next_report_t = -math.inf    # vehicle time [µs] of the next GCS reports
        self.needs_reseat: str | None = None   # why the next step must re-seat γ
        self.at_bound_since: dict[int, int] = {}  # flat index → vehicle time [µs]
        self.recovery_logged: dict[str, int] = {}  # reason → vehicle time [µs] last said
        self.current_hold: CurrentHold | None = None  # while the position is lost
        self.t_hold: int | None = None           # vehicle time of the last hold setpoint
        self.diverged_episode = False  # far off the path since the last recovery
        self.resume_frozen = False     # resumed far off the path: adaptation frozen
        #                                until within resume_within_m (_evaluate)
        self.resume_within_m = 0.0     # max(resume_dead_zone_m, 2 × the error before)
        self.resume_since_us = 0       # vehicle time of the resume
        self.last_err_m = 0.0          # the path error of the last step evaluated
        self.take_up_due = False       # a gap ended: _take_up at the first step with a fix
        self.take_up_fixes = 0         # the observer's fix count when the gap ended
        # estimates learnt while near the path, one every 10 s of vehicle time: what a
        # path-error recovery goes back to (the newest at least 10 s old)
        est0 = st.controller.estimates(initial_state)
        self.snapshots: deque[Snapshot] = deque([Snapshot(None, *(est0 or ((), ())))],
                                                maxlen=4)

    def restart_timeline(self) -> None:
        """A vehicle reboot: forget the vehicle-time marks of the old timeline (the
        previous step, recovery logs, at-bound times); the newest snapshot's estimates
        stay, with no time."""
        self.t_last = None
        self.prev = None
        self.recovery_logged.clear()
        last = self.snapshots[-1]
        self.snapshots = deque([Snapshot(None, last.vc_hat, last.phi_hat)], maxlen=4)
        self.at_bound_since.clear()
        self.resume_frozen = False  # its vehicle time is of the old timeline

    # ---- the control step, in its stages -----------------------------------------------
    def step(self, parts, now: float) -> list:
        """The step at the state ``parts`` = (t_us, attitude, position, water or None),
        a :class:`bridge.core.bridge.TelemetryState`; ``now`` the wall clock [s].

        Returns the messages to send: status texts, the setpoint, the reports."""
        t_us, att, pos, water = parts
        st = self.st
        out: list = []
        resumed = self._resume(now, out)
        est = st.estimator
        if resumed:  # taken up at the first step with a position fix after the gap
            self.take_up_due, self.take_up_fixes = True, est.fixes if est is not None else 0
        adapted = self._advance(t_us, resumed)
        meas = self._measure(t_us, att, pos, water)
        take_up = self.take_up_due and (est is None or est.fixes > self.take_up_fixes)
        if take_up:
            self.take_up_due = False
            self._take_up(meas)
        ev = self._evaluate(meas, t_us, out, take_up)  # the resume dead zone at the take-up
        self._snapshot(t_us)
        self.t_last = t_us
        self.prev = (meas, ev.aux)
        st.counters.steps += 1
        st.status_steps += 1
        if not all(math.isfinite(v) for v in ev.tau):
            st.counters.rejected["controller_non_finite"] += 1
            self.log("controller produced a non-finite wrench: zero thrust sent")
            out.append(self.zero(now, t_us))
            return out
        return self._send(ev, meas, t_us, now, adapted, out)

    def _resume(self, now: float, out: list) -> bool:
        """Fresh telemetry at ``now``: True if the step follows a stale or held period."""
        st = self.st
        recovering, st.hold = st.stale or st.hold, False
        if st.stale:
            st.stale = False
            gap = now - (st.last_fresh_wall if st.last_fresh_wall is not None else now)
            self.log(f"telemetry fresh again after {gap:.1f} s: control resumed")
            out.append(codecs.statustext("vesselguide: telemetry back, control resumed",
                                         mavlink.MAV_SEVERITY_INFO))
        st.last_fresh_wall = now
        return recovering

    def _advance(self, t_us: int, recovering: bool) -> bool:
        """The lazy advance from the last step to ``t_us`` with its measurement held;
        returns whether it adapted."""
        st = self.st
        if self.t_last is None or self.prev is None:
            return True
        dt = (t_us - self.t_last) / 1e6  # exact for whole microseconds
        # Across a stale period the thrust was zero, not the τ the controller computed:
        # hold its state (no adaptation, no path progress) rather than integrate it.
        # (dt < 0: a step of another timeline, e.g. restored from a checkpoint across a
        # reboot of the vehicle: nothing to integrate either)
        if recovering or not 0.0 <= dt <= st.settings.max_gap_s:
            st.counters.gaps += 1
            self.log(f"telemetry gap of {dt:.2f} s on the vehicle clock: controller state "
                     "held, not integrated across it")
            return False
        prev_meas, prev_dot = self.prev
        if self.diverged_episode or self.resume_frozen or self.take_up_due:
            # far off, or the observer's prediction through the gap not yet corrected by a
            # fix: learn nothing
            st.state = st.controller.advance(st.state, prev_meas, dt, False)
            return False
        if not st.nav.settled(t_us):  # dead reckoning, or the EKF settling after it:
            #                             steer on it, learn nothing from it
            st.state = st.controller.advance(st.state, prev_meas, dt, False)
            return False
        st.state = st.controller.advance(st.state, prev_meas, dt, True, prev_dot)
        return True

    def _measure(self, t_us: int, att, pos, water) -> Measurement:
        """The controller's measurement from the configured velocity source."""
        st = self.st
        if st.estimator is not None:
            return st.estimator.measurement(t_us, st.estimates())
        psi = att.yaw_rad
        if water is not None:
            nu = (water.u_m_s, water.v_m_s, water.r_rad_s)
        else:  # ν_r ≈ Jᵀ (v_ground − v̂_c), with the current estimate of this instant (8a)
            u, v = relative_velocity_body(psi, pos.v_north_m_s, pos.v_east_m_s,
                                          st.estimates().vc_hat)
            nu = (u, v, att.yaw_rate_rad_s)
        return Measurement((pos.north_m, pos.east_m, psi), nu)

    def _take_up(self, meas: Measurement) -> None:
        """The first step with a position fix after a gap in which the controller's state
        was held (telemetry stale, the position not trusted, the vehicle disarmed, in
        another mode or rebooted; with the observer velocity source the step after its
        first fix, so that its prediction through the gap has been corrected or re-seated:
        sim/estimation.py; adaptation frozen until then): the state of before the gap is
        taken up where the vessel is now.

        * if the vessel is further from the held γ's path point than twice the path error
          of the last step before the gap (+ TAKE_UP_MARGIN_M), γ goes to the path point
          nearest the vessel, searched about the held γ (γ̇ kept): the vessel went on
          (under the firmware's last command) or drifted while γ stood still, and that
          distance to the held γ is not an error of the law;
        * a current observer's η̂ goes to the measured position (v̂_c, b̂ and its pole p̂
          kept): η̂ was held while the vessel moved, and η − η̂ would otherwise be read by
          the observer as current (v̂̇_c = b̂ + L2 (η − η̂)).

        The estimates are kept: what they learnt before the gap still holds."""
        st = self.st
        ctrl = st.controller
        path = ctrl.path
        names = [f.name for f in ctrl.state_fields]
        x = list(ctrl.flatten(st.state))
        gamma, here = x[0], meas.eta[:2]
        moved = False
        if math.isfinite(gamma) and abs(gamma) <= 1e9:
            p = path.evaluate(gamma)
            off = math.hypot(here[0] - p.x, here[1] - p.y)
            moved = off > 2.0 * self.last_err_m + TAKE_UP_MARGIN_M
        if moved:
            half = 2.0 * off + TAKE_UP_WINDOW_M
            lap = period(path)
            if lap is not None:
                half = min(half, 0.5 * lap)
            x[0] = nearest_gamma(path, here[0], here[1], gamma - half, gamma + half)
        if "eta_hat_n" in names and "eta_hat_e" in names:
            x[names.index("eta_hat_n")], x[names.index("eta_hat_e")] = here
        elif not moved:
            return
        st.state = ctrl.unflatten(x)
        said = ([f"γ {gamma:.2f} → {x[0]:.2f} m (the path point nearest the vessel)"]
                if moved else [])
        if "eta_hat_n" in names:
            said.append("the current observer's η̂ at the measured position (its v̂_c, b̂ "
                        "and pole kept)")
        self.log("taken up after the gap: " + "; ".join(said))

    def _evaluate(self, meas: Measurement, t_us: int, out: list, resumed: bool = False):
        """Recoveries due, then τ of this state (the controller's Evaluation); ``resumed``:
        the take-up step after a stale or held period (the first with a position fix:
        the resume dead zone is judged there)."""
        st = self.st
        ctrl = st.controller
        lim = st.settings.divergence_path_error_m
        dz = st.settings.resume_dead_zone_m
        here = meas.eta[:2]  # where the vessel is (measured, or the observer's estimate)
        why = self.needs_reseat or ctrl.diverged(st.state)
        if why:
            out += self.recover(why, here, t_us)
        elif self._long_at_bound(t_us):
            out += self.recover("at_bound", here, t_us)
        learn = not (self.diverged_episode or self.resume_frozen)
        ev = ctrl.evaluate(st.state, meas, learn)
        err = ev.diagnostics.pos_err_m
        if not all(math.isfinite(v) for v in ev.tau):
            out += self.recover("controller_non_finite", here, t_us)
            ev = ctrl.evaluate(st.state, meas, learn)
        elif not self.diverged_episode and err > lim:
            out += self.recover("path_error", here, t_us, meas.eta[2])
            if resumed and dz > 0:
                self._freeze_on_resume(t_us, err)
            ev = ctrl.evaluate(st.state, meas, False)
        elif resumed and dz > 0 and err > max(dz, 2.0 * self.last_err_m):
            # Back in control far off the path (uncommanded in the current meanwhile):
            # take it up from the nearest path point, and learn nothing from this error.
            out += self.recover("resume", here, t_us, meas.eta[2])
            self._freeze_on_resume(t_us, err)
            ev = ctrl.evaluate(st.state, meas, False)
        elif self.diverged_episode and err < 0.5 * lim:
            self.diverged_episode = False
            if self.resume_frozen:   # resumed far off: frozen until within the dead zone
                ev = ctrl.evaluate(st.state, meas, False)
                self.log(f"path error back to {err:.1f} m: adaptation frozen until within "
                         f"{self.resume_within_m:.2f} m (the resume dead zone)")
            else:
                ev = ctrl.evaluate(st.state, meas)
                self.log(f"path error back to {err:.1f} m: adaptation resumed")
                out.append(codecs.statustext("vesselguide: back near the path, adapting "
                                             "again", mavlink.MAV_SEVERITY_INFO))
        elif self.resume_frozen and not self.diverged_episode and (
                err < self.resume_within_m
                or t_us - self.resume_since_us > RESUME_FREEZE_MAX_S * 1e6):
            self.resume_frozen = False
            ev = ctrl.evaluate(st.state, meas)
            self.log(f"path error {err:.2f} m, {(t_us - self.resume_since_us) / 1e6:.0f} s "
                     "after the resume: adaptation resumed")
            out.append(codecs.statustext("vesselguide: back near the path, adapting again",
                                         mavlink.MAV_SEVERITY_INFO))
        if not (self.resume_frozen or self.diverged_episode or self.take_up_due):
            self.last_err_m = err  # (not the held γ's error while the take-up waits)
        return ev

    def _freeze_on_resume(self, t_us: int, err: float) -> None:
        """The resume dead zone: adaptation frozen until the path error is within
        max(resume_dead_zone_m, 2 × the error before the fault), at most
        RESUME_FREEZE_MAX_S (estimates that were still wrong before the fault would
        otherwise hold a steady error above it for ever)."""
        self.resume_frozen = True
        self.resume_since_us = t_us
        self.resume_within_m = max(self.st.settings.resume_dead_zone_m, 2.0 * self.last_err_m)
        self.log(f"resumed {err:.1f} m off the path: adaptation frozen until within "
                 f"{self.resume_within_m:.2f} m (resume_dead_zone_m, or twice the error "
                 f"before), at most {RESUME_FREEZE_MAX_S:g} s")

    def _snapshot(self, t_us: int) -> None:
        """Keep the estimates every 10 s of vehicle time while near the path."""
        if self.diverged_episode:
            return
        last = self.snapshots[-1].t_us
        if last is None or t_us - last >= 10_000_000:
            est = self.st.controller.estimates(self.st.state)
            if est is not None:
                self.snapshots.append(Snapshot(t_us, *est))

    def _send(self, ev, meas: Measurement, t_us: int, now: float, adapted: bool,
              out: list) -> list:
        """Saturate, normalise, encode: the setpoint, VG_TAU and the due reports."""
        st = self.st
        s = st.settings
        tau, clipped = saturate(ev.tau, self.tau_max)
        tau_norm, scaled = self._command(tau)
        if scaled:  # beyond what the mixer passes linearly: every axis short of its ask
            clipped = (True, True, True)
        if s.error_feedback:
            q = codecs.axis_quanta(s.encoder, s.rc)
            tau_norm, self.quant_residual = feedback_quantise(tau_norm, self.quant_residual, q)
        saturated = st.counters.saturated
        for i in range(3):
            saturated[i] += clipped[i]
        sp = self._setpoint(tau_norm, t_us, now)
        out.append(sp)
        out += self.checked([codecs.TAU_REPORT_NAME, t_us, *tau])
        st.counters.setpoints_sent += 1
        d = ev.diagnostics
        rec = StepRecord(t_us, meas, st.state, tau, ev.tau, clipped, d.pos_err_m,
                         d.heading_err_rad, d.zeta, adapted)
        st.last_record = rec
        if self.on_step is not None:
            self.on_step(rec)
        if t_us >= self.next_report_t:
            self.next_report_t = t_us + 1e6 / s.report_hz
            out += self.reports(rec, t_us)
        return out

    def _setpoint(self, tau_norm: Vec3, t_us: int, now: float):
        """The setpoint message of ``tau_norm`` stamped ``t_us``, sent at ``now``: the
        vehicle supervisor and the observer told, kept for the keep-alive."""
        st = self.st
        s = st.settings
        self.vehicle.note_command(tau_norm)
        sp = codecs.encode_setpoint(
            s.encoder, tau_norm, target_system=s.vehicle_system_id,
            target_component=s.vehicle_component_id, time_usec=t_us, rc=s.rc)
        if st.estimator is not None:
            st.estimator.applied(t_us, self._wire_wrench(sp, tau_norm))
        st.last_setpoint = sp
        st.last_send_wall = now
        return sp

    def _wire_wrench(self, sp, tau_norm: Vec3) -> Vec3:
        """The wrench the vehicle applies for setpoint ``sp``: the message decoded as the
        vehicle decodes it (MANUAL_CONTROL carries 1/1000 of full scale, RC overrides
        whole µs), through the calibration if there is one. The observer's model (8b) must
        be driven by this, not by the unquantised τ: the up to ±0.3 N of surge and sway
        rounding, held for seconds, is read by the observer as current and left the
        GNSS-only loop over MAVLink at 0.045 m RMS instead of 0.009 m (docs/observer.md)."""
        s = self.st.settings
        wire = codecs.decode_setpoint(sp, system_id=s.vehicle_system_id,
                                      component_id=s.vehicle_component_id, rc=s.rc)
        return self._force(tau_norm if wire is None else wire.tau_norm)

    def _command(self, tau: Vec3) -> tuple[Vec3, bool]:
        """The normalised command of the (saturated) wrench ``tau``, through the
        calibration if there is one (sim/wire/calibration.py), brought into the mixer's
        linear region (``[bridge] mixer_region``); and whether the region scaled it."""
        s = self.st.settings
        cal = s.calibration
        n = codecs.normalise(tau, self.tau_max) if cal is None else cal.command(tau)
        return codecs.into_mixer_region(n, s.mixer_region)

    def _force(self, tau_norm: Vec3) -> Vec3:
        """The wrench the vehicle applies for the normalised command ``tau_norm``."""
        cal = self.st.settings.calibration
        return (codecs.wrench_from_normalised(tau_norm, self.tau_max) if cal is None
                else cal.force(tau_norm))

    # ---- messages for a ground station ---------------------------------------------------
    def reports(self, rec: StepRecord, time_usec: int) -> list:
        """Controller state for a ground station: path error, current estimate, φ̂."""
        st = rec.state
        t_ms = rec.t_ms
        est = self.st.controller.estimates(st)  # None for a controller without estimates
        vc, phi = ((0.0, 0.0), ()) if est is None else est
        msgs = (self.checked([codecs.ERROR_REPORT_NAME, time_usec, rec.pos_err_m,
                              rec.heading_err_rad, rec.zeta])
                + self.checked([codecs.CURRENT_REPORT_NAME, time_usec, vc[0], vc[1],
                                st.gamma])
                + self.checked(["VG_PATHERR", t_ms, rec.pos_err_m]))
        for i, v in enumerate(phi):
            msgs += self.checked([f"VG_PHI{i}", t_ms, v])
        return msgs

    def checked(self, fields: list) -> list:
        """[name, time, x, y, z] → a DEBUG_VECT, [name, time, v] → a NAMED_VALUE_FLOAT,
        or nothing (counted) if a value is not a finite float32 or the time is not a
        valid field: a diverged state must never stop the daemon in ``pack``."""
        name, t, *vals = fields
        if not (all(math.isfinite(v) and abs(v) <= FLOAT32_MAX for v in vals)
                and 0 <= t < (1 << 63)):
            self.st.counters.reports_skipped += 1
            return []
        if len(vals) == 3:
            return [codecs.debug_vect(name, t, *vals)]
        return [codecs.named_value_float(name, min(t, 0xFFFFFFFF), vals[0])]

    # ---- divergence ---------------------------------------------------------------------
    def _long_at_bound(self, t_us: int) -> str | None:
        """"at_bound" if an estimate has sat at its bound for divergence_at_bound_s of
        vehicle time (the at-bound estimates are then reset to their initial values)."""
        st = self.st
        boxes = st.controller.boxes()
        if not boxes:
            return None
        x = st.controller.flatten(st.state)
        long_ = False
        for i, lo, hi in boxes:
            if x[i] <= lo or x[i] >= hi:
                since = self.at_bound_since.setdefault(i, t_us)
                long_ |= t_us - since > st.settings.divergence_at_bound_s * 1e6
            else:
                self.at_bound_since.pop(i, None)
        return "at_bound" if long_ else None

    def _join_the_vessels_way(self, state, here: tuple[float, float], heading: float):
        """``state`` re-seated at the nearest path point; if the path runs there more than
        JOIN_HEADING_RAD against the vessel's ``heading`` (a drift took it beside a stretch
        going the other way), γ at the nearest point where the path runs within
        JOIN_HEADING_RAD of the heading instead, if that is at most JOIN_DISTANCE_FACTOR
        times as far (searched over a lap of a closed path, or about γ): the vessel joins
        its path going its way rather than turning on the spot first. Turning is what is
        slow (ArduSub's yaw is 60 N·m at full scale, shared with surge and sway in its
        vectored mixer: 161° took 40 s after a reboot, the vessel drifting meanwhile);
        moving sideways a few metres more is not. γ̇ = v_d(γ) there."""
        ctrl = self.st.controller
        path = ctrl.path
        g0 = ctrl.flatten(state)[0]
        p = path.evaluate(g0)
        if abs(wrap_angle(heading - p.psi)) <= JOIN_HEADING_RAD:
            return state
        d0 = math.hypot(here[0] - p.x, here[1] - p.y)
        lap = period(path)
        half = 0.5 * lap if lap is not None else 4.0 * d0 + 2.0 * TAKE_UP_WINDOW_M
        n = 2000
        best, best_d = None, JOIN_DISTANCE_FACTOR * d0
        for i in range(n + 1):
            g = g0 - half + 2.0 * half * i / n
            q = path.evaluate(g)
            d = math.hypot(here[0] - q.x, here[1] - q.y)
            if d <= best_d and abs(wrap_angle(heading - q.psi)) <= JOIN_HEADING_RAD:
                best, best_d = g, d
        if best is None:
            return state
        q = path.evaluate(best)
        self.log(f"joining the path going the vessel's way: γ {g0:.2f} → {best:.2f} m, "
                 f"{best_d:.1f} m off (the nearest point, {d0:.1f} m off, runs "
                 f"{math.degrees(abs(wrap_angle(heading - p.psi))):.0f}° against the heading; "
                 f"here {math.degrees(abs(wrap_angle(heading - q.psi))):.0f}°)")
        return ctrl.at_path_point(state, best, ctrl.speed.evaluate(best)[0])

    def recover(self, why: str, here: tuple[float, float], t_us: int,
                heading: float | None = None) -> list:
        """Put the controller back on its feet; the messages saying so (at most one per
        reason per 5 s of vehicle time).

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
        self.needs_reseat = None
        shared = self.st
        shared.counters.recoveries[why] += 1
        c = shared.controller
        st = shared.state
        if why == "at_bound":
            x, x0 = list(c.flatten(st)), c.flatten(self.initial_state)
            for i in self.at_bound_since:
                x[i] = x0[i]
            shared.state = c.unflatten(x)
            self.at_bound_since.clear()
            what = "estimates long at a bound reset to their initial values"
        else:
            if why == "path_error":
                self.diverged_episode = True
                old = [sn for sn in self.snapshots
                       if sn.t_us is None or sn.t_us <= t_us - 10_000_000]
                _, vc, phi = old[-1] if old else self.snapshots[0]
                st = c.with_estimates(st, Estimates(vc, phi))
            shared.state = c.reseat(st, here[0], here[1], self.initial_state)
            if heading is not None:
                shared.state = self._join_the_vessels_way(shared.state, here, heading)
            what = (f"γ re-seated at {c.flatten(shared.state)[0]:.2f} m, the nearest path "
                    f"point to ({here[0]:.1f}, {here[1]:.1f}) m (going the vessel's way when "
                    "far off); anti-windup filter reset"
                    + ("; estimates of 10 s before restored, adaptation frozen until back"
                       if why == "path_error" else ""))
        said = self.recovery_logged.get(why)
        if said is not None and t_us - said < 5_000_000:
            return []  # logged and announced at most once per 5 s (vehicle time) per reason
        self.recovery_logged[why] = t_us
        self.log(f"controller recovery ({why}): {what}")
        return [codecs.statustext(f"vesselguide: recovery ({why})")]

    def hold(self, att, now: float) -> list:
        """Position lost (bridge/core/navigation.py): at attitude ``att``, the wrench that
        holds the vessel against the estimated current and holds its heading
        (controller/hold.py), through the same saturation and encoder as a step; no
        controller step, no adaptation. The first call fixes the heading to hold."""
        st = self.st
        out: list = []
        self._resume(now, out)
        st.hold = True  # the next control step holds the controller's state across this
        est = st.estimates()
        if est is None:
            return out + [self.zero(now, att.t_us)]
        if self.current_hold is None:  # from the last measured ν and heading
            self.current_hold = CurrentHold(st.controller.model)
            if self.prev is not None and self.t_last is not None:
                meas = self.prev[0]
                rec = st.last_record
                self.current_hold.start(meas.nu_r, meas.eta[2], self.t_last,
                                        rec.tau if rec is not None else (0.0, 0.0, 0.0))
            else:
                self.current_hold.start((0.0, 0.0, att.yaw_rate_rad_s), att.yaw_rad,
                                        att.t_us)
        tau = self.current_hold.wrench(att.t_us, att.yaw_rad, att.yaw_rate_rad_s,
                                       est.vc_hat, est.phi_hat)
        if not all(math.isfinite(v) for v in tau):
            return out + [self.zero(now, att.t_us)]
        tau, _ = saturate(tau, self.tau_max)
        tau_norm, scaled = self._command(tau)
        if scaled:  # the hold is told the wrench it gets
            tau = self._force(tau_norm)
        self.current_hold.applied(tau)
        sp = self._setpoint(tau_norm, att.t_us, now)
        st.counters.hold_setpoints += 1
        self.t_hold = att.t_us
        return out + [sp]

    def zero(self, now: float, t_us: int | None = None):
        """A zero setpoint (counted, the observer told) stamped ``t_us``, else the last
        step's time; ``now`` is when it is sent."""
        st = self.st
        s = st.settings
        if t_us is not None:
            t = t_us
        else:  # the last step's time (0 before the first step)
            t = st.last_record.t_us if st.last_record is not None else 0
        if st.estimator is not None:  # zero thrust from this step on, or just after the last
            st.estimator.applied(t if t_us is not None else t + 1, (0.0, 0.0, 0.0))
        st.counters.zero_setpoints += 1
        st.last_send_wall = now
        return codecs.encode_setpoint(
            s.encoder, (0.0, 0.0, 0.0), target_system=s.vehicle_system_id,
            target_component=s.vehicle_component_id, time_usec=t, rc=s.rc)
