"""pymavlink, imported once with MAVLink 2 and a fixed dialect.

pymavlink picks its wire version and dialect from environment variables at import
time (``MAVLINK20``, ``MAVLINK_DIALECT``); everything in vesselguide that touches
MAVLink imports it from here so all ends agree: MAVLink 2, ``ardupilotmega`` (a
superset of ``common``, and what ArduPilot ground-station logs need).
"""

from __future__ import annotations

import os

os.environ["MAVLINK20"] = "1"
# the dialect mavutil loads at import: ours, not its default "all" (a second, larger
# module that every process would import for nothing: about 30 ms of each start-up)
os.environ.setdefault("MAVLINK_DIALECT", "ardupilotmega")

from pymavlink import mavutil  # noqa: E402

mavutil.set_dialect("ardupilotmega")
mavlink = mavutil.mavlink

UINT16_MAX = 65535

__all__ = ["mavutil", "mavlink", "UINT16_MAX"]
