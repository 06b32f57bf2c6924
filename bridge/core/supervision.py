"""The bridge's link supervision: heartbeat, stream requests, keep-alive, the stale
failsafe, the water-velocity fallback and the status line.

:class:`LinkSupervision` is the part of :class:`bridge.core.bridge.BridgeCore` driven by the
wall clock (``tick``); it never runs the controller (:mod:`bridge.core.control`).
"""

from __future__ import annotations

import math
from dataclasses import replace

from bridge.core.sources import PositionSource, VelocitySource
from sim.estimation import VelocityEstimator
from sim.wire import codecs
from sim.wire.mav import mavlink

STREAMS = {  # message id → name, for SET_MESSAGE_INTERVAL
    mavlink.MAVLINK_MSG_ID_ATTITUDE: "ATTITUDE",
    mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED: "LOCAL_POSITION_NED",
    mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: "GLOBAL_POSITION_INT",
    mavlink.MAVLINK_MSG_ID_DEBUG_VECT: "DEBUG_VECT",
}


class LinkSupervision:
    """Mixin of :class:`bridge.core.bridge.BridgeCore` (its attributes are the core's)."""

    def _supervise(self, msg, now: float) -> list:
        """The vehicle supervisor's view of the message; one zero setpoint when it takes
        the permission to command away (operator disarm or mode change)."""
        was = self.vehicle.may_command and self.vehicle.heartbeat is not None
        out = self.vehicle.handle(msg, now)
        if was and not self.vehicle.may_command:
            out.append(self._zero(now))
            self._hold, self._last_fresh_wall, self.stale = True, None, False
        return out

    # ---- the clock ----------------------------------------------------------------------
    def _wanted_streams(self) -> list[int]:
        ids = [mavlink.MAVLINK_MSG_ID_ATTITUDE]
        if self.s.position_source is PositionSource.GLOBAL:
            ids.append(mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT)
        if self.s.position_source is PositionSource.LOCAL:  # global carries ground velocity
            ids.append(mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED)
        if self.s.velocity_source is VelocitySource.WATER:
            ids.append(mavlink.MAVLINK_MSG_ID_DEBUG_VECT)
        return ids

    def _stream_requests(self, now: float) -> list:
        if now < self._next_stream_request:
            return []
        self._next_stream_request = now + self.s.stream_retry_s
        interval_us = round(self.period_s * 1e6)
        return [mavlink.MAVLink_command_long_message(
            self.s.vehicle_system_id, self.s.vehicle_component_id,
            mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0, float(mid), float(interval_us),
            0, 0, 0, 0, 0) for mid in self._wanted_streams()]

    def heartbeat(self):
        return mavlink.MAVLink_heartbeat_message(
            mavlink.MAV_TYPE_ONBOARD_CONTROLLER, mavlink.MAV_AUTOPILOT_INVALID, 0, 0,
            mavlink.MAV_STATE_ACTIVE, 3)

    def _tick(self, now: float) -> list:
        out: list = []
        if now >= self._next_heartbeat:
            self._next_heartbeat = now + self.s.heartbeat_s
            out.append(self.heartbeat())
        if self._started is None:
            self._started = now
        out += self.vehicle.tick(now) if self.vehicle_seen else []
        if not self.vehicle_seen:
            if now >= self._next_wait_line:
                self._next_wait_line = now + 5.0
                waited = now - self._started
                hint = (self.wait_hint() if self.wait_hint else "") or (
                    "check the connection URL and port, and the vehicle's system and "
                    "component ids ([bridge] vehicle_system_id, vehicle_component_id)")
                self.log(f"waiting for the vehicle's heartbeat (system {self.s.vehicle_system_id}"
                         f", component {self.s.vehicle_component_id})"
                         + (f" for {waited:.0f} s: {hint}" if waited >= 1.0 else ""))
            return out
        self._maybe_switch_to_observer(now)
        complete = self.assembler.complete() is not None
        if not self.streams_ok and not (complete and self.counters.steps > 0):
            out += self._stream_requests(now)
        elif self.counters.steps > 0 and not self.stale:
            # another GCS may have lowered a stream: ask again for those received too slowly
            slow = self._streams.slow(self._wanted_streams(), now)
            if slow:
                interval_us = round(self.period_s * 1e6)
                out += [mavlink.MAVLink_command_long_message(
                    self.s.vehicle_system_id, self.s.vehicle_component_id,
                    mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0, float(mid), float(interval_us),
                    0, 0, 0, 0, 0) for mid in slow]
        if self.counters.steps == 0 and now >= self._next_wait_line:
            self._next_wait_line = now + 5.0
            missing = self.assembler.missing()
            what = ", ".join(missing) if missing else "parts of one state within max_skew_s"
            self.log(f"waiting for telemetry: {what}")
        if self._last_fresh_wall is not None and self.vehicle.may_command:
            if not self.stale and now - self._last_fresh_wall > self.s.telemetry_timeout_s:
                self.stale = True
                self.counters.stale_events += 1
                self.log(f"no fresh telemetry for {now - self._last_fresh_wall:.1f} s: "
                         "zero thrust, adaptation frozen")
                out.append(codecs.statustext("vesselguide: telemetry stale, thrust zeroed"))
                out.append(self._zero(now))
            elif self.stale and now - self._last_send_wall >= self.s.keepalive_s:
                out.append(self._zero(now))
            elif (not self.stale and self._last_setpoint is not None
                  and now - self._last_send_wall >= self.s.keepalive_s):
                self.counters.keepalives += 1
                self._last_send_wall = now
                out.append(self._last_setpoint)
        if self._next_status is None:
            self._next_status = now + self.s.status_period_s
            self._status_t0 = now
        elif now >= self._next_status:
            self.log(self.status_line(now))
            self._next_status = now + self.s.status_period_s
        return out

    def _maybe_switch_to_observer(self, now: float) -> None:
        """Water velocity configured but none arrives while attitude and position do (for
        water_wait_s of wall time, before any step): switch to the observer, once, saying so."""
        if (self.s.velocity_source is not VelocitySource.WATER or self.counters.steps
                or "water" in self.assembler.latest
                or not {"attitude", "position"} <= set(self.assembler.latest)):
            self._no_water_since = None
            return
        if self._no_water_since is None:
            self._no_water_since = now
        elif now - self._no_water_since >= self.s.water_wait_s:
            self.log(f"no DEBUG_VECT {self.s.water_velocity_name} for "
                     f"{now - self._no_water_since:.1f} s while attitude and position arrive: "
                     "switching to the observer velocity source (GNSS + heading + model)")
            self.s = replace(self.s, velocity_source=VelocitySource.OBSERVER)
            self.assembler.need.discard("water")
            self.estimator = VelocityEstimator(self.controller.model, self.s.observer,
                                               self._estimates())

    def status_line(self, now: float) -> str:
        c = self.counters
        span = max(now - (self._status_t0 or now), 1e-9)
        rate = self._status_steps / span
        self._status_steps, self._status_t0 = 0, now
        rec = self.last_record
        if rec is None:
            head = "no control step yet"
        else:
            est = self.controller.estimates(rec.state)
            head = (f"t={rec.t_ms / 1000:.1f} s path error {rec.pos_err_m:.3f} m heading "
                    f"{math.degrees(rec.heading_err_rad):+.2f} deg, "
                    + (f"current ({est.vc_hat[0]:+.3f}, {est.vc_hat[1]:+.3f}) m/s"
                       if est is not None else f"controller {self.controller.name}"))
        rej = sum(c.rejected.values())
        detail = ", ".join(f"{k} {v}" for k, v in sorted(c.rejected.items()))
        return (f"{head}; {rate:.1f} steps/s; rejected {rej}"
                + (f" ({detail})" if detail else "")
                + f"; foreign {c.foreign}; saturated {sum(c.saturated)}"
                + (f"; {self.link_status()}" if self.link_status else "")
                + ("; STALE" if self.stale else "")
                + (f"; {self.vehicle.status()}" if self.vehicle.gated else ""))

    def shutdown(self, now: float) -> list:
        """Zero thrust, a few times over (UDP may drop one); nothing while the operator
        has the vehicle (a zero MANUAL_CONTROL would override the operator's own input)."""
        return [self._zero(now) for _ in range(3)] if self.vehicle.may_command else []
