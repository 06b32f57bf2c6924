"""A link between the firmware's SERIAL0 (TCP) and the bridge (UDP) that can be cut.

The firmware waits for a TCP client on SERIAL0 and exits when it leaves; the bridge can
talk UDP (``--connect udpout:127.0.0.1:PORT``). :class:`Relay` is the TCP client of the
firmware and the UDP peer of the bridge: it splits the firmware's byte stream into whole
MAVLink frames, one datagram each (the bridge parses each datagram on its own), and writes
the bridge's datagrams into the stream. While :attr:`Relay.cut` is set, nothing is
forwarded either way (the bridge's socket sees nothing, the firmware hears nothing of the
bridge), but the TCP connection is kept, so the firmware neither stalls nor exits.
When the firmware goes away (a reboot, a SIGKILL) the relay connects again to the same
port, once a new firmware listens there (:meth:`Relay.retarget` for another port).

Fault injection for benchmarks and tests (benchmarks/firmware_faults.py); 127.0.0.1 only.
"""

from __future__ import annotations

import contextlib
import select
import socket
import threading
import time


def split_stream(buf: bytearray) -> list[bytes]:
    """Remove and return the whole MAVLink frames at the front of ``buf`` (v1 and v2,
    signed or not); bytes before a start byte are dropped, a partial frame is kept."""
    out = []
    while buf:
        i = 0
        while i < len(buf) and buf[i] not in (0xFD, 0xFE):
            i += 1
        del buf[:i]
        if len(buf) < 3:
            break
        if buf[0] == 0xFD:
            size = 12 + buf[1] + (13 if buf[2] & 0x01 else 0)
        else:
            size = 8 + buf[1]
        if len(buf) < size:
            break
        out.append(bytes(buf[:size]))
        del buf[:size]
    return out


class Relay:
    """TCP (firmware) ↔ UDP (bridge) forwarder; ``start()``, ``cut.set()``/``clear()``,
    ``close()``. ``url`` is what the bridge connects to."""

    def __init__(self, tcp_port: int, connect_timeout_s: float = 20.0):
        self.tcp_port = tcp_port
        self.connect_timeout_s = connect_timeout_s
        self.udp = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.udp.bind(("127.0.0.1", 0))
        self.udp.setblocking(False)
        self.port = self.udp.getsockname()[1]
        self.url = f"udpout:127.0.0.1:{self.port}"
        self.cut = threading.Event()
        self.connected = threading.Event()
        self.counts = {"to_bridge": 0, "to_vehicle": 0, "dropped": 0, "reconnects": 0}
        self._bridge = None
        self._tcp: socket.socket | None = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="relay", daemon=True)

    def start(self) -> Relay:
        self._connect()
        self._thread.start()
        return self

    def retarget(self, tcp_port: int) -> None:
        """Connect to the firmware on another port from the next reconnection on."""
        self.tcp_port = tcp_port

    def _connect(self) -> None:
        deadline = time.monotonic() + self.connect_timeout_s
        while not self._stop.is_set():
            try:
                s = socket.create_connection(("127.0.0.1", self.tcp_port), timeout=2.0)
            except OSError:
                if time.monotonic() > deadline:
                    raise ConnectionError(f"no firmware on TCP {self.tcp_port}") from None
                time.sleep(0.05)
                continue
            s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            s.setblocking(False)
            self._tcp = s
            self.connected.set()
            return

    def _run(self) -> None:
        buf = bytearray()
        while not self._stop.is_set():
            tcp = self._tcp
            if tcp is None:
                try:
                    self.connected.clear()
                    self._connect()
                    self.counts["reconnects"] += 1
                    buf.clear()
                except ConnectionError:
                    continue
                continue
            try:
                ready, _, _ = select.select([tcp, self.udp], [], [], 0.05)
            except (OSError, ValueError):
                ready = []
            if tcp in ready:
                try:
                    chunk = tcp.recv(65536)
                except (BlockingIOError, InterruptedError):
                    chunk = None
                except OSError:
                    chunk = b""
                if chunk == b"":  # the firmware went away: wait for the next one
                    with contextlib.suppress(OSError):
                        tcp.close()
                    self._tcp = None
                    continue
                if chunk:
                    buf += chunk
                    for frame in split_stream(buf):
                        if self.cut.is_set() or self._bridge is None:
                            self.counts["dropped"] += 1
                            continue
                        with contextlib.suppress(OSError):
                            self.udp.sendto(frame, self._bridge)
                            self.counts["to_bridge"] += 1
            if self.udp in ready:
                while True:
                    try:
                        data, addr = self.udp.recvfrom(65536)
                    except (BlockingIOError, InterruptedError, ConnectionRefusedError):
                        break
                    except OSError:
                        break
                    self._bridge = addr
                    if self.cut.is_set():
                        self.counts["dropped"] += 1
                        continue
                    try:
                        tcp.sendall(data)
                        self.counts["to_vehicle"] += 1
                    except OSError:
                        break

    def close(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=2.0)
        for s in (self._tcp, self.udp):
            if s is not None:
                with contextlib.suppress(OSError):
                    s.close()
