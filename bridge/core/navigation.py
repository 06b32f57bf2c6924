"""Whether the vehicle's position may be steered on: its GNSS fix and its EKF's own verdict.

ArduPilot tells a companion computer both: GPS_RAW_INT.fix_type (below a 3D fix: the
receiver has no position) and EKF_STATUS_REPORT.flags (``EKF_POS_HORIZ_ABS``: the EKF has
an absolute horizontal position; ``EKF_CONST_POS_MODE``: it has given up and holds a
constant position; ``EKF_GPS_GLITCHING``: it is rejecting the GNSS). Measured on ArduSub
4.7 SITL with the GNSS switched off (docs/robustness.md, "Faults in the autopilot, its
GNSS and its link"): the fix is gone within 0.4 s, the EKF dead-reckons on its IMU for
7.5 s still claiming an absolute position, then drops it; 8 s later it enters
constant-position mode; 0.5 s after the GNSS is back it has its position again.

:class:`NavigationWatch` (no I/O, no clock of its own: the caller gives the vehicle time)
turns these into one of three states:

``ok``
    steer as usual (also: a vehicle that sends neither message, as the bundled plant);
``dead_reckoning``
    the GNSS is lost but the EKF still vouches for its position: keep steering on it,
    for at most ``dead_reckoning_s`` of vehicle time, with adaptation frozen (an estimate
    learnt on an unaided position would be learnt on drift);
``lost``
    the GNSS jumped (two consecutive fixes further apart than their velocity explains,
    by more than ``jump_m``: for ``jump_wait_s``, until the EKF has judged it), the EKF
    has no absolute position, it rejects the GNSS (``GPS_GLITCHING``: its
    position is disputed; measured on ArduSub 4.7 SITL, a 5 m jump of the GNSS moved the
    EKF's output by metres through a lane switch before the flag was up, a 20 m jump by
    none), or dead reckoning has lasted too long: the bridge holds against the current
    (or zero thrust), the controller's state held, until the position is trusted again.

Once trusted again the position is steered on at once, but adaptation stays frozen for
``settle_s`` more (the EKF pulls itself back onto the GNSS in that time: an estimate
learnt on that transient is learnt on the EKF's correction, not on the vessel).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from sim.wire.mav import mavlink

OK, DEAD_RECKONING, LOST = "ok", "dead_reckoning", "lost"
FIX_3D = mavlink.GPS_FIX_TYPE_3D_FIX
POS_ABS = mavlink.EKF_POS_HORIZ_ABS
CONST_POS = mavlink.EKF_CONST_POS_MODE
GLITCHING = mavlink.EKF_GPS_GLITCHING
M_PER_DEG = 111_319.49   # metres per degree of latitude (the jump test needs no better)
UNKNOWN_U16 = 65535      # GPS_RAW_INT vel/cog not known


@dataclass
class NavigationWatch:
    dead_reckoning_s: float = 10.0
    state: str = OK
    fix_type: int | None = None
    ekf_flags: int | None = None
    degraded_since_us: int | None = None
    why: str = ""
    #: vehicle time after the position is trusted again with adaptation still frozen [s]
    settle_s: float = 10.0
    ok_since_us: int | None = None   # back to ok at (None: never degraded, or settled)
    #: two consecutive 3D fixes further apart than their own velocity explains by more
    #: than this: the GNSS jumped [m] …
    jump_m: float = 4.0
    #: … and its position is not steered on for this long (vehicle time), the EKF's
    #: GPS_GLITCHING verdict (about 1.2 s later on ArduSub 4.7 SITL) taking over [s]
    jump_wait_s: float = 3.0
    jumped_at_us: int | None = None
    jump: float = 0.0
    _last_fix: tuple | None = None   # (time_usec, lat, lon, vel, cog) of the last 3D fix

    def reset(self) -> None:
        """A rebooted vehicle: nothing known."""
        self.state, self.fix_type, self.ekf_flags = OK, None, None
        self.degraded_since_us, self.why, self.ok_since_us = None, "", None
        self.jumped_at_us, self._last_fix = None, None

    def distrusted(self) -> str:
        """Why the position is not trusted now ("" if it is)."""
        return "" if self.state == OK else (self.why or self.state)

    def settled(self, t_us: int) -> bool:
        """Whether the controller may adapt at vehicle time ``t_us``: ok, and ``settle_s``
        since the position was trusted again."""
        if self.state != OK:
            return False
        if self.ok_since_us is None:
            return True
        if t_us - self.ok_since_us >= self.settle_s * 1e6:
            self.ok_since_us = None
            return True
        return False

    def gps(self, fix_type: int, t_us: int | None, fix: tuple | None = None) -> str | None:
        """GPS_RAW_INT: its fix type and, if given, ``fix`` = (time_usec, lat, lon, vel,
        cog) as in the message (degE7, cm/s, cdeg) for the jump test."""
        self.fix_type = fix_type
        if fix is not None and fix_type >= FIX_3D:
            self._jump_test(fix, t_us)
        else:
            self._last_fix = None
        return self.update(t_us)

    def _jump_test(self, fix: tuple, t_us: int | None) -> None:
        last, self._last_fix = self._last_fix, fix
        if last is None or t_us is None or not 0 < fix[0] - last[0] <= 2_000_000:
            return
        dt = (fix[0] - last[0]) / 1e6
        dn = (fix[1] - last[1]) * 1e-7 * M_PER_DEG
        de = (fix[2] - last[2]) * 1e-7 * M_PER_DEG * math.cos(math.radians(fix[1] * 1e-7))
        pn = pe = 0.0
        if fix[3] != UNKNOWN_U16 and fix[4] != UNKNOWN_U16:
            v, c = fix[3] / 100.0, math.radians(fix[4] / 100.0)
            pn, pe = v * math.cos(c) * dt, v * math.sin(c) * dt
        if math.hypot(dn - pn, de - pe) > self.jump_m:
            self.jumped_at_us, self.jump = t_us, math.hypot(dn, de)

    def ekf(self, flags: int, t_us: int | None) -> str | None:
        self.ekf_flags = flags
        return self.update(t_us)

    def _reasons(self, t_us: int | None) -> tuple[list[str], list[str]]:
        """(why the GNSS is not used, why the EKF's position is not trusted)."""
        degraded, lost = [], []
        if self.jumped_at_us is not None:
            if t_us is not None and t_us - self.jumped_at_us >= self.jump_wait_s * 1e6:
                self.jumped_at_us = None
            else:
                lost.append(f"the GNSS jumped {self.jump:.1f} m between two fixes")
        if self.fix_type is not None and self.fix_type < FIX_3D:
            degraded.append(f"GNSS fix type {self.fix_type} (no 3D fix)")
        f = self.ekf_flags
        if f is not None:
            if f & GLITCHING:
                lost.append("the EKF rejects the GNSS (glitching): its position is disputed")
            if not f & POS_ABS:
                lost.append(f"the EKF has no absolute horizontal position (flags 0x{f:x})")
            elif f & CONST_POS:
                lost.append(f"the EKF holds a constant position (flags 0x{f:x})")
        return degraded, lost

    def update(self, t_us: int | None) -> str | None:
        """The state at vehicle time ``t_us`` (None: not known yet); the new state if it
        changed, else None. ``why`` says why it is not ``ok``."""
        degraded, lost = self._reasons(t_us)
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
        if new == OK:
            self.ok_since_us = t_us
        self.state = new
        return new
