"""What the parts of :class:`bridge.core.bridge.BridgeCore` share, in one explicit object.

The core is composed of its message intake (:mod:`bridge.core.bridge`), its control step
(:class:`bridge.core.control.ControlStep`) and its link supervision
(:class:`bridge.core.supervision.LinkSupervision`). What more than one of them reads or
writes lives in a :class:`CoreState`, handed to each part when it is built: the settings
in force, the controller and its state, the observer, the counters, and the link's
step-to-step flags (stale, hold, the last fresh telemetry and the last setpoint sent).
Everything else a part keeps is its own.
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass, field
from typing import NamedTuple

from bridge.core.navigation import NavigationWatch


@dataclass
class Counters:
    received: Counter = field(default_factory=Counter)   # by message type, vehicle only
    rejected: Counter = field(default_factory=Counter)   # by reason
    foreign: int = 0        # from another system/component than the vehicle
    steps: int = 0          # control steps run
    saturated: list = field(default_factory=lambda: [0, 0, 0])  # steps saturated, per axis
    setpoints_sent: int = 0
    keepalives: int = 0
    zero_setpoints: int = 0
    stale_events: int = 0
    gaps: int = 0
    reboots: int = 0
    clock_back: int = 0     # SYSTEM_TIMEs behind the streams' timeline (a reboot's first sign)
    jumps: int = 0          # timeline jumps ahead adopted (the end of an outage)
    reanchors: int = 0      # position/heading jumps confirmed by consistent samples
    recoveries: Counter = field(default_factory=Counter)   # controller re-seated, by reason
    step_errors: Counter = field(default_factory=Counter)  # exceptions caught, by type
    reports_skipped: int = 0  # GCS reports not sent: a non-finite or float32-overflowing field
    navigation: Counter = field(default_factory=Counter)  # changes of NavigationWatch, by state
    hold_setpoints: int = 0   # setpoints holding against the current (position lost)


class Snapshot(NamedTuple):
    """Estimates learnt near the path, kept for a path-error recovery (control.py)."""

    t_us: int | None   # vehicle time they were learnt; None: no time yet (the initial
    #                    estimates, or those carried across a reboot)
    vc_hat: tuple
    phi_hat: tuple


@dataclass(slots=True, eq=False)
class CoreState:
    """The state the core's intake, control step and link supervision share.

    ``settings`` is a :class:`bridge.core.bridge.BridgeSettings` (replaced, not mutated:
    a ground station's VG_TLM_TMO, the switch to the observer); ``controller`` a
    :class:`controller.interface.Controller` and ``state`` its state; ``estimator`` the
    observer velocity source or None; ``prior`` the estimates it starts from when the
    controller has none."""

    settings: object
    controller: object
    state: object
    prior: object
    counters: Counters = field(default_factory=Counters)
    estimator: object = None
    vehicle_seen: bool = False            # the vehicle's first HEARTBEAT arrived
    streams_ok: bool = False              # every stream request acknowledged
    stale: bool = False                   # no fresh telemetry: thrust zeroed
    hold: bool = False                    # the operator had control: hold the state
    last_fresh_wall: float | None = None  # wall time of the last complete, fresh state
    last_state_us: int | None = None      # vehicle time of the last complete state
    last_send_wall: float = -math.inf     # wall time of the last setpoint sent
    last_setpoint: object = None          # what the keep-alive re-sends
    last_record: object = None            # the last step's StepRecord
    status_steps: int = 0                 # steps since the last status line
    nav: NavigationWatch = field(default_factory=NavigationWatch)  # GNSS/EKF verdict
    announcements: list = field(default_factory=list)  # STATUSTEXTs for when the vehicle is heard

    def estimates(self):
        """The controller's current estimates, else the prior (for the observer)."""
        est = self.controller.estimates(self.state)
        return est if est is not None else self.prior
