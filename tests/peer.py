"""A test peer on loopback: a pretend vehicle (or forger) that the bridge talks to."""

import select
import threading
import time

from sim.wire.mav import mavlink, mavutil


class Peer:
    """``udpin:127.0.0.1:0`` with the OS's choice of port; replies go to the last sender."""

    def __init__(self, system=1, component=1):
        self.conn = mavutil.mavlink_connection("udpin:127.0.0.1:0", source_system=system,
                                               source_component=component)
        self.port = self.conn.port.getsockname()[1]
        self.received: list = []

    @property
    def url(self) -> str:
        return f"udpout:127.0.0.1:{self.port}"

    def pump(self, timeout=0.05) -> list:
        """Receive whatever arrives within ``timeout`` seconds."""
        got = []
        end = time.monotonic() + timeout
        while True:
            left = end - time.monotonic()
            r, _, _ = select.select([self.conn.fd], [], [], max(0.0, left))
            if r:
                while (m := self.conn.recv_msg()) is not None:
                    if m.get_type() != "BAD_DATA":
                        got.append(m)
            if left <= 0:
                break
        self.received += got
        return got

    def wait_for(self, pred, timeout=5.0):
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            for m in self.pump(0.02):
                if pred(m):
                    return m
        return None

    def send(self, msg):
        self.conn.mav.send(msg)

    def send_as(self, msg, system, component):
        mav = mavlink.MAVLink(None, srcSystem=system, srcComponent=component)
        self.conn.write(msg.pack(mav))

    def send_raw(self, data: bytes):
        self.conn.write(data)

    def close(self):
        self.conn.close()


class BridgeThread:
    """``run_bridge`` in a background thread, stopped (and joined) by ``stop()``."""

    def __init__(self, config, url, settings, **kw):
        from bridge.daemon.loop import run_bridge
        self.logs: list[str] = []
        self.stop_event = threading.Event()
        self.result = None

        def target():
            self.result = run_bridge(config=config, connect=url, settings=settings,
                                     stop=self.stop_event, log=self.logs.append, **kw)

        self.thread = threading.Thread(target=target, daemon=True)
        self.thread.start()

    def stop(self, timeout=10.0):
        self.stop_event.set()
        self.thread.join(timeout)
        assert not self.thread.is_alive(), "bridge did not stop"
        return self.result
