"""A trivial stand-in for the bridge, for ``python -m benchmarks.latency --echo``: the same
process shape (one Python process, ``select`` on a UDP socket, pymavlink decode and encode)
without the bridge's work. It heartbeats once a second and answers each DEBUG_VECT (the last
message of a state) with a SET_ACTUATOR_CONTROL_TARGET carrying its ``time_usec``. A latency
spike that shows here too is the machine's (the scheduler, other processes), not the bridge's.

    python -m benchmarks.echo_bridge udpout:127.0.0.1:PORT
"""

from __future__ import annotations

import select
import signal
import sys
import time


def main(argv=None) -> int:
    from sim.wire.mav import mavlink, mavutil

    url = (argv or sys.argv[1:])[0]
    conn = mavutil.mavlink_connection(url, source_system=255, source_component=190)
    stop = []
    signal.signal(signal.SIGTERM, lambda *a: stop.append(1))
    next_hb = 0.0
    while not stop:
        now = time.monotonic()
        if now >= next_hb:
            conn.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
            next_hb = now + 1.0
        r, _, _ = select.select([conn.fd], [], [], 0.02)
        if not r:
            continue
        while (m := conn.recv_msg()) is not None:
            if m.get_type() == "DEBUG_VECT":
                conn.mav.set_actuator_control_target_send(m.time_usec, 0, 1, 1,
                                                          [0.0] * 8)
    return 0


if __name__ == "__main__":
    sys.exit(main())
