"""Whether the vehicle's position may be steered on: its GNSS fix and its EKF's own verdict.

ArduPilot tells a companion computer both: GPS_RAW_INT.fix_type (below a 3D fix: the
receiver has no position) and EKF_STATUS_REPORT.flags (``EKF_POS_HORIZ_ABS``: the EKF has
an absolute horizontal position; ``EKF_CONST_POS_MODE``: it has given up and holds a
constant position; ``EKF_GPS_GLITCHING``: it is rejecting the GNSS). Measured on ArduSub
4.7 SITL with the GNSS switched off (docs/robustness.md, "Faults in the vehicle"): the fix
is gone within 0.4 s, the EKF dead-reckons on its IMU for 7.5 s still claiming an absolute
position, then drops it; 8 s later it enters constant-position mode; 0.5 s after the GNSS
is back it has its position again.

:class:`NavigationWatch` (no I/O, no clock of its own: the caller gives the vehicle time)
turns these into one of three states:

``ok``
    steer as usual (also: a vehicle that sends neither message, as the bundled plant);
``dead_reckoning``
    the GNSS is lost or rejected but the EKF still vouches for its position: keep
    steering on it, for at most ``dead_reckoning_s`` of vehicle time, with adaptation
    frozen (an estimate learnt on an unaided position would be learnt on drift);
``lost``
    the EKF has no absolute position, or dead reckoning has lasted too long: zero thrust,
    the controller's state held, until the position is trusted again.
"""

from __future__ import annotations

from dataclasses import dataclass

from sim.wire.mav import mavlink

OK, DEAD_RECKONING, LOST = "ok", "dead_reckoning", "lost"
FIX_3D = mavlink.GPS_FIX_TYPE_3D_FIX
POS_ABS = mavlink.EKF_POS_HORIZ_ABS
CONST_POS = mavlink.EKF_CONST_POS_MODE
GLITCHING = mavlink.EKF_GPS_GLITCHING


@dataclass
class NavigationWatch:
    dead_reckoning_s: float = 10.0
    state: str = OK
    fix_type: int | None = None
    ekf_flags: int | None = None
    degraded_since_us: int | None = None
    why: str = ""

    def reset(self) -> None:
        """A rebooted vehicle: nothing known."""
        self.state, self.fix_type, self.ekf_flags = OK, None, None
        self.degraded_since_us, self.why = None, ""

    def gps(self, fix_type: int, t_us: int | None) -> str | None:
        self.fix_type = fix_type
        return self.update(t_us)

    def ekf(self, flags: int, t_us: int | None) -> str | None:
        self.ekf_flags = flags
        return self.update(t_us)

    def _reasons(self) -> tuple[list[str], list[str]]:
        """(why the GNSS is not used, why the EKF's position is not trusted)."""
        degraded, lost = [], []
        if self.fix_type is not None and self.fix_type < FIX_3D:
            degraded.append(f"GNSS fix type {self.fix_type} (no 3D fix)")
        f = self.ekf_flags
        if f is not None:
            if f & GLITCHING:
                degraded.append("the EKF rejects the GNSS (glitching)")
            if not f & POS_ABS:
                lost.append(f"the EKF has no absolute horizontal position (flags 0x{f:x})")
            elif f & CONST_POS:
                lost.append(f"the EKF holds a constant position (flags 0x{f:x})")
        return degraded, lost

    def update(self, t_us: int | None) -> str | None:
        """The state at vehicle time ``t_us`` (None: not known yet); the new state if it
        changed, else None. ``why`` says why it is not ``ok``."""
        degraded, lost = self._reasons()
        if not degraded and not lost:
            new = OK
            self.degraded_since_us = None
        else:
            if self.degraded_since_us is None and t_us is not None:
                self.degraded_since_us = t_us
            long = (t_us is not None and self.degraded_since_us is not None
                    and t_us - self.degraded_since_us >= self.dead_reckoning_s * 1e6)
            if lost:
                new = LOST
            elif long:
                new = LOST
                degraded.append(f"dead reckoning for {self.dead_reckoning_s:g} s")
            else:
                new = DEAD_RECKONING
        self.why = "; ".join(degraded + lost)
        if new == self.state:
            return None
        self.state = new
        return new
