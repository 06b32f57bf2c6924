"""The bridge's link supervision: heartbeat, stream requests, keep-alive, the stale
failsafe, the water-velocity fallback and the status line.

:class:`LinkSupervision` is the part :class:`bridge.core.bridge.BridgeCore` owns for what
the wall clock drives (``tick``); it never runs the controller (:mod:`bridge.core.control`)
and reads and writes what the parts share through a :class:`bridge.core.state.CoreState`.
Its :meth:`LinkSupervision.enter_stale` is the one stale failsafe: the live tick and
replay (which takes it from the recorded STATUSTEXT) both call it.

The waiting lines (no heartbeat yet, no complete state yet) back off: 5 s, then twice as
long each time up to a minute, and a hint already given is not repeated word for word.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import replace

from bridge.core.navigation import LOST
from bridge.core.rates import StreamWatch
from bridge.core.sources import PositionSource, VelocitySource
from bridge.core.state import CoreState
from sim.estimation import VelocityEstimator
from sim.wire import codecs
from sim.wire.mav import mavlink

STREAMS = {  # message id → name, for SET_MESSAGE_INTERVAL
    mavlink.MAVLINK_MSG_ID_ATTITUDE: "ATTITUDE",
    mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED: "LOCAL_POSITION_NED",
    mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: "GLOBAL_POSITION_INT",
    mavlink.MAVLINK_MSG_ID_DEBUG_VECT: "DEBUG_VECT",
}
#: the waiting lines: the first interval and the longest (each one twice the last) [s]
WAIT_LINE_FIRST_S, WAIT_LINE_MAX_S = 5.0, 60.0
#: the STATUSTEXT the stale failsafe sends (replay finds the recorded failsafe by it)
STALE_TEXT = "vesselguide: telemetry stale, thrust zeroed"


def wanted_streams(settings) -> list[int]:
    """The message ids the bridge asks for with ``settings``' sources."""
    ids = [mavlink.MAVLINK_MSG_ID_ATTITUDE]
    if settings.position_source is PositionSource.GLOBAL:
        ids.append(mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT)
    if settings.position_source is PositionSource.LOCAL:  # global carries ground velocity
        ids.append(mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED)
    if settings.velocity_source is VelocitySource.WATER:
        ids.append(mavlink.MAVLINK_MSG_ID_DEBUG_VECT)
    return ids


def heartbeat():
    """The bridge's HEARTBEAT (an onboard controller, active)."""
    return mavlink.MAVLink_heartbeat_message(
        mavlink.MAV_TYPE_ONBOARD_CONTROLLER, mavlink.MAV_AUTOPILOT_INVALID, 0, 0,
        mavlink.MAV_STATE_ACTIVE, 3)


class LinkSupervision:
    """The wall clock's side of the core.

    Built with the shared ``st``, the ``vehicle`` supervisor, the ``assembler`` (what
    arrived), ``zero`` (the control step's zero setpoint), the control period and the
    core's ``log``. ``link_status`` and ``wait_hint`` (set by the daemon) add the link's
    figures to the status line and a hint to the "waiting for the heartbeat" line."""

    def __init__(self, st: CoreState, vehicle, assembler, zero: Callable, period_s: float,
                 control_rate_hz: float, log: Callable[[str], None]):
        self.st = st
        self.vehicle = vehicle
        self.assembler = assembler
        self.zero = zero
        self.period_s = period_s
        self.log = log
        self.streams = StreamWatch(st.counters.received, STREAMS, control_rate_hz)
        self.link_status: Callable[[], str] | None = None
        self.wait_hint: Callable[[], str] | None = None
        self._acks = 0
        self._next_heartbeat = -math.inf
        self._next_stream_request = -math.inf
        self._next_wait_line = -math.inf
        self._wait_every = WAIT_LINE_FIRST_S
        self._wait_said = ""  # the last waiting line's hint or missing parts
        self._next_status: float | None = None
        self._status_t0: float | None = None
        self._started: float | None = None
        self._no_water_since: float | None = None

    def supervise(self, msg, now: float) -> list:
        """The vehicle supervisor's view of the message; one zero setpoint when it takes
        the permission to command away (operator disarm or mode change)."""
        st = self.st
        was = self.vehicle.may_command and self.vehicle.heartbeat is not None
        out = self.vehicle.handle(msg, now)
        if was and not self.vehicle.may_command:
            out.append(self.zero(now))
            st.hold, st.last_fresh_wall, st.stale = True, None, False
        return out

    # ---- streams ------------------------------------------------------------------------
    def wanted_streams(self) -> list[int]:
        return wanted_streams(self.st.settings)

    def stream_requests(self, now: float) -> list:
        """SET_MESSAGE_INTERVAL for every wanted stream, at most once per stream_retry_s."""
        s = self.st.settings
        if now < self._next_stream_request:
            return []
        self._next_stream_request = now + s.stream_retry_s
        return self._interval_requests(self.wanted_streams())

    def _interval_requests(self, ids: list[int]) -> list:
        s = self.st.settings
        interval_us = round(self.period_s * 1e6)
        return [mavlink.MAVLink_command_long_message(
            s.vehicle_system_id, s.vehicle_component_id,
            mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0, float(mid), float(interval_us),
            0, 0, 0, 0, 0) for mid in ids]

    def stream_ack(self, msg) -> None:
        """The vehicle's COMMAND_ACK of a SET_MESSAGE_INTERVAL (ours)."""
        if msg.result == mavlink.MAV_RESULT_ACCEPTED:
            self._acks += 1
            if self._acks >= len(self.wanted_streams()):
                self.st.streams_ok = True
        else:
            self.st.counters.rejected["stream_refused"] += 1

    def restart_streams(self, now: float) -> list:
        """A new timeline (vehicle reboot): ask for every stream again, now."""
        self.st.streams_ok = False
        self._acks = 0
        self._next_stream_request = -math.inf
        return self.stream_requests(now)

    # ---- the clock ----------------------------------------------------------------------
    def tick(self, now: float) -> list:
        """Heartbeat, stream requests, the failsafe, keep-alive, the status line."""
        st = self.st
        out: list = []
        if now >= self._next_heartbeat:
            self._next_heartbeat = now + st.settings.heartbeat_s
            out.append(heartbeat())
        if self._started is None:
            self._started = now
        if not st.vehicle_seen:
            self._wait_line(now)
            return out
        if st.announcements:  # said once the vehicle is there to pass them on
            out += [codecs.statustext(text) for text in st.announcements]
            st.announcements.clear()
        out += self.vehicle.tick(now)
        self._maybe_switch_to_observer(now)
        self._streams_due(now, out)
        if st.counters.steps == 0 and now >= self._next_wait_line:
            self._wait_due(now)
            missing = self.assembler.missing()
            what = ", ".join(missing) if missing else "parts of one state within max_skew_s"
            self.log(f"waiting for telemetry: {self._once(what)}")
        if st.last_fresh_wall is not None and self.vehicle.may_command:
            self._failsafe(now, out)
        if self._next_status is None:
            self._next_status = now + st.settings.status_period_s
            self._status_t0 = now
        elif now >= self._next_status:
            self.log(self.status_line(now))
            self._next_status = now + st.settings.status_period_s
        return out

    def _wait_line(self, now: float) -> None:
        """Every 5 s until the vehicle's first heartbeat: what we wait for, and a hint."""
        if now < self._next_wait_line:
            return
        s = self.st.settings
        self._wait_due(now)
        waited = now - self._started
        hint = (self.wait_hint() if self.wait_hint else "") or (
            "check the connection URL and port, and the vehicle's system and "
            "component ids ([bridge] vehicle_system_id, vehicle_component_id)")
        self.log(f"waiting for the vehicle's heartbeat (system {s.vehicle_system_id}"
                 f", component {s.vehicle_component_id})"
                 + (f" for {waited:.0f} s: {self._once(hint)}" if waited >= 1.0 else ""))

    def _wait_due(self, now: float) -> None:
        """The next waiting line: twice as far off as the last, at most a minute."""
        self._next_wait_line = now + self._wait_every
        self._wait_every = min(WAIT_LINE_MAX_S, 2.0 * self._wait_every)

    def _once(self, text: str) -> str:
        """``text`` the first time, then "as above" while it stays the same."""
        if text == self._wait_said:
            return "as above"
        self._wait_said = text
        return text

    def _streams_due(self, now: float, out: list) -> None:
        """Requests until acknowledged; then re-assert streams another GCS lowered."""
        st = self.st
        complete = self.assembler.complete() is not None
        if not st.streams_ok and not (complete and st.counters.steps > 0):
            out += self.stream_requests(now)
        elif st.counters.steps > 0 and not st.stale:
            # another GCS may have lowered a stream: ask again for those received too slowly
            slow = self.streams.slow(self.wanted_streams(), now)
            if slow:
                out += self._interval_requests(slow)

    def _failsafe(self, now: float, out: list) -> None:
        """Stale telemetry → zero thrust (kept alive); fresh → re-send the last setpoint."""
        st = self.st
        s = st.settings
        if st.nav.state == LOST and s.position_lost == "zero":  # zeros until trusted again
            if now - st.last_send_wall >= s.keepalive_s:
                out.append(self.zero(now))
            return
        if not st.stale and now - st.last_fresh_wall > s.telemetry_timeout_s:
            out += self.enter_stale(now)
        elif st.stale and now - st.last_send_wall >= s.keepalive_s:
            out.append(self.zero(now))
        elif (not st.stale and st.last_setpoint is not None
              and now - st.last_send_wall >= s.keepalive_s):
            st.counters.keepalives += 1
            st.last_send_wall = now
            out.append(st.last_setpoint)

    def enter_stale(self, now: float, vehicle_gap_s: float | None = None) -> list:
        """The stale failsafe: zero thrust, adaptation frozen until fresh telemetry (the
        next step then holds the controller's state across the gap).

        Parameters
        ----------
        now : the wall clock [s]
        vehicle_gap_s : set when the vehicle's own clock says so (other streams run on
            while no complete state has come for this long of its time; at a SITL speedup
            that is less wall time than ``telemetry_timeout_s``)

        Returns
        -------
        [STATUSTEXT, zero setpoint]; [] if already stale or no fresh state was seen yet.
        """
        st = self.st
        if st.stale or st.last_fresh_wall is None:
            return []
        st.stale = True
        st.counters.stale_events += 1
        gap = (f"{vehicle_gap_s:.1f} s of the vehicle's time" if vehicle_gap_s is not None
               else f"{now - st.last_fresh_wall:.1f} s")
        self.log(f"no fresh telemetry for {gap}: zero thrust, adaptation frozen")
        return [codecs.statustext(STALE_TEXT), self.zero(now)]

    def _maybe_switch_to_observer(self, now: float) -> None:
        """Water velocity configured but none arrives while attitude and position do (for
        water_wait_s of wall time, before any step): switch to the observer, once, saying so."""
        st = self.st
        s = st.settings
        latest = self.assembler.latest
        if (s.velocity_source is not VelocitySource.WATER or st.counters.steps
                or "water" in latest or not {"attitude", "position"} <= set(latest)):
            self._no_water_since = None
            return
        if self._no_water_since is None:
            self._no_water_since = now
        elif now - self._no_water_since >= s.water_wait_s:
            self.log(f"no DEBUG_VECT {s.water_velocity_name} for "
                     f"{now - self._no_water_since:.1f} s while attitude and position arrive: "
                     "switching to the observer velocity source (GNSS + heading + model)")
            st.settings = replace(s, velocity_source=VelocitySource.OBSERVER)
            self.assembler.need.discard("water")
            st.estimator = VelocityEstimator(st.controller.model, st.settings.observer,
                                             st.estimates())

    def status_line(self, now: float) -> str:
        """One line of figures since the last one (steps/s from then on)."""
        st = self.st
        c = st.counters
        span = max(now - (self._status_t0 or now), 1e-9)
        rate = st.status_steps / span
        st.status_steps, self._status_t0 = 0, now
        rec = st.last_record
        if rec is None:
            head = "no control step yet"
        else:
            est = st.controller.estimates(rec.state)
            head = (f"t={rec.t_ms / 1000:.1f} s path error {rec.pos_err_m:.3f} m heading "
                    f"{math.degrees(rec.heading_err_rad):+.2f} deg, "
                    + (f"current ({est.vc_hat[0]:+.3f}, {est.vc_hat[1]:+.3f}) m/s"
                       if est is not None else f"controller {st.controller.name}"))
        rej = sum(c.rejected.values())
        detail = ", ".join(f"{k} {v}" for k, v in sorted(c.rejected.items()))
        return (f"{head}; {rate:.1f} steps/s; rejected {rej}"
                + (f" ({detail})" if detail else "")
                + f"; foreign {c.foreign}; saturated {sum(c.saturated)}"
                + (f"; {self.link_status()}" if self.link_status else "")
                + ("; STALE" if st.stale else "")
                + (f"; {self.vehicle.status()}" if self.vehicle.gated else ""))

    def shutdown(self, now: float) -> list:
        """Zero thrust, a few times over (UDP may drop one); nothing while the operator
        has the vehicle (a zero MANUAL_CONTROL would override the operator's own input)."""
        return [self.zero(now) for _ in range(3)] if self.vehicle.may_command else []
