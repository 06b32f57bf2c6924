"""A hostile MAVLink vehicle, written apart from the bundled plant: pymavlink and sockets only.

:class:`HostilePeer` is a vehicle on ``127.0.0.1`` (UDP, a free port): it answers the
bridge's heartbeat and SET_MESSAGE_INTERVAL requests, integrates a simple damped
vessel driven by the MANUAL_CONTROL setpoints it receives, and streams HEARTBEAT (1 Hz),
ATTITUDE, LOCAL_POSITION_NED and DEBUG_VECT "VEL_WATER" at ``rate_hz``. Between its
cycles it sends whatever hostile datagrams a test asks for (``before_cycle``), and it
records every message the bridge sends with its arrival time, parsing each datagram
with a fresh parser.

:func:`flood` (also ``python tests/hostile_peer.py flood PORT KIND RATE SECONDS``, a
separate process so that it has an interpreter of its own) sends hostile traffic at a
given rate: unknown message ids, DEBUG_VECT / NAMED_VALUE_FLOAT / PARAM_VALUE with
random names, foreign senders, garbage, ``FD FF`` and 64 KB ``00 FE`` datagrams.

It imports nothing from the project (neither ``sim`` nor ``bridge``).
"""

from __future__ import annotations

import math
import os
import random
import select
import socket
import struct
import sys
import threading
import time

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import ardupilotmega as mavlink  # noqa: E402

TAU_MAX = (600.0, 600.0, 100.0)
MASS = (421.8, 1008.1, 690.5)     # surge, sway, yaw inertia of a 4 m survey boat
# damping forces of a surface vessel of that size: linear and quadratic, dissipative
DAMP_LIN = (0.5, 30.0, 0.26)
DAMP_QUAD = (0.5, 121.2, 1764.2)
CURRENT = (0.7, -0.7)             # m/s north, east


class _Sink:
    def __init__(self):
        self.buf = bytearray()

    def write(self, b):
        self.buf += b


def packer(system=1, component=1, key: bytes | None = None, timestamp=None):
    """A pymavlink encoder whose output is taken with :func:`pack`."""
    mav = mavlink.MAVLink(_Sink(), srcSystem=system, srcComponent=component)
    if key is not None:
        mav.signing.secret_key = key
        mav.signing.sign_outgoing = True
        mav.signing.link_id = 0
        mav.signing.timestamp = (timestamp if timestamp is not None
                                 else int((time.time() - 1420070400) * 1e5))
    return mav


def pack(mav, msg) -> bytes:
    mav.file.buf.clear()
    mav.send(msg)
    return bytes(mav.file.buf)


def unknown_id_frame(msgid: int, system=1, component=1, seq=0) -> bytes:
    """A MAVLink 2 frame with a message id outside the dialect (pymavlink returns such a
    frame without checking its CRC or signature)."""
    payload = b"\x01\x02\x03\x04"
    head = struct.pack("<BBBBBBBHB", 0xFD, len(payload), 0, 0, seq & 0xFF, system, component,
                       msgid & 0xFFFF, msgid >> 16)
    return head + payload + b"\x00\x00"


class HostilePeer:
    def __init__(self, *, rate_hz=20.0, system=1, component=1, key: bytes | None = None,
                 water_name=b"VEL_WATER", speedup: float = 1.0):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.setblocking(False)
        self.port = self.sock.getsockname()[1]
        self.mav = packer(system, component, key)
        self.rate_hz = rate_hz  # per second of the vessel's time
        #: the vessel's clock runs this many times faster than the wall clock (its stamps,
        #: its dynamics and its stream): for tests of what happens, not of when
        self.speedup = speedup
        self.water_name = water_name
        self.bridge_addr = None
        self.genuine = threading.Event()   # set: the genuine stream runs
        self.genuine.set()
        self.before_cycle: list = []      # callables returning datagrams, each cycle
        self.received: list = []          # (monotonic time, message) from the bridge
        self.cycles = 0
        self.sent_states: list = []       # (monotonic time, t_boot_ms) of each state sent
        self.cond = threading.Condition()
        self._stop = threading.Event()
        self.t0 = time.monotonic()
        self.boot_offset_ms = 10_000
        self.state = [30.0, 0.0, math.pi / 2, 1.0, 0.0, 0.0]  # x, y, ψ, u, v, r
        self.tau = (0.0, 0.0, 0.0)
        #: a wrench applied instead of the bridge's (a second sender's setpoints), or None
        self.override_tau = None
        #: applied once to the next cycle's telemetry (a list of messages), then cleared
        self.mutate_next = None
        #: message type → N: send that stream on one cycle in N only (a lowered rate) until
        #: the bridge asks for it again with SET_MESSAGE_INTERVAL
        self.thin: dict[str, int] = {}
        self.rate_requests: list = []     # (time, message id, interval µs) received
        self._thread = threading.Thread(target=self._run, daemon=True)

    @property
    def url(self) -> str:
        return f"udpout:127.0.0.1:{self.port}"

    def start(self):
        self._thread.start()
        return self

    def close(self):
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(5)
        self.sock.close()

    # ---- sending ---------------------------------------------------------------------
    def send_raw(self, data: bytes) -> None:
        if self.bridge_addr is not None:
            try:
                self.sock.sendto(data, self.bridge_addr)
            except OSError:
                pass

    def send(self, msg) -> None:
        self.send_raw(pack(self.mav, msg))

    def t_boot_ms(self) -> int:
        return self.boot_offset_ms + int((time.monotonic() - self.t0) * 1000 * self.speedup)

    def telemetry(self, t_ms: int, state=None) -> list:
        x, y, psi, u, v, r = state or self.state
        c, s = math.cos(psi), math.sin(psi)
        vn, ve = c * u - s * v + CURRENT[0], s * u + c * v + CURRENT[1]
        yaw = (psi + math.pi) % (2 * math.pi) - math.pi
        return [mavlink.MAVLink_attitude_message(t_ms, 0.0, 0.0, yaw, 0.0, 0.0, r),
                mavlink.MAVLink_local_position_ned_message(t_ms, x, y, 0.0, vn, ve, 0.0),
                mavlink.MAVLink_debug_vect_message(self.water_name, t_ms * 1000, u, v, r)]

    def heartbeat(self):
        return mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_SURFACE_BOAT,
                                                 mavlink.MAV_AUTOPILOT_GENERIC, 0, 0,
                                                 mavlink.MAV_STATE_ACTIVE, 3)

    # ---- the vessel ------------------------------------------------------------------
    def _integrate(self, dt: float) -> None:
        x, y, psi, u, v, r = self.state
        tu, tv, tr = self.override_tau or self.tau
        dt = min(dt, 0.2)
        u += dt * (tu - DAMP_LIN[0] * u - DAMP_QUAD[0] * abs(u) * u + MASS[1] * v * r) / MASS[0]
        v += dt * (tv - DAMP_LIN[1] * v - DAMP_QUAD[1] * abs(v) * v - MASS[0] * u * r) / MASS[1]
        r += dt * (tr - DAMP_LIN[2] * r - DAMP_QUAD[2] * abs(r) * r) / MASS[2]
        c, s = math.cos(psi), math.sin(psi)
        x += dt * (c * u - s * v + CURRENT[0])
        y += dt * (s * u + c * v + CURRENT[1])
        psi += dt * r
        self.state = [x, y, psi, u, v, r]

    # ---- the loop --------------------------------------------------------------------
    def _on_datagram(self, data: bytes, addr) -> None:
        self.bridge_addr = addr
        parser = mavlink.MAVLink(None)  # a fresh parser: a datagram is parsed on its own
        parser.robust_parsing = True
        try:
            msgs = parser.parse_buffer(data) or []
        except mavlink.MAVError:
            return
        now = time.monotonic()
        for m in msgs:
            typ = m.get_type()
            if typ == "BAD_DATA":
                continue
            if typ == "MANUAL_CONTROL":
                self.tau = tuple(t * f / 1000.0 for t, f in zip(TAU_MAX, (m.x, m.y, m.r),
                                                                  strict=True))
            elif typ == "COMMAND_LONG":
                if m.command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
                    self.rate_requests.append((now, int(m.param1), int(m.param2)))
                    cls = mavlink.mavlink_map.get(int(m.param1))
                    if cls is not None:
                        self.thin.pop(cls.msgname, None)
                self.send(mavlink.MAVLink_command_ack_message(
                    m.command, mavlink.MAV_RESULT_ACCEPTED, 0, 0, m.get_srcSystem(),
                    m.get_srcComponent()))
            with self.cond:
                self.received.append((now, m))
                self.cond.notify_all()

    def _run(self) -> None:
        period = 1.0 / (self.rate_hz * self.speedup)
        next_cycle = time.monotonic()
        next_hb = next_cycle
        last = next_cycle
        while not self._stop.is_set():
            now = time.monotonic()
            if now >= next_cycle:
                next_cycle += period
                if next_cycle < now:
                    next_cycle = now + period
                self._integrate((now - last) * self.speedup)
                last = now
                if self.bridge_addr is not None:
                    for make in list(self.before_cycle):
                        for d in make(self):
                            self.send_raw(d)
                    if self.genuine.is_set():
                        if now >= next_hb:
                            next_hb = now + 1.0
                            self.send(self.heartbeat())
                        t_ms = self.t_boot_ms()
                        msgs = self.telemetry(t_ms)
                        if self.mutate_next is not None:
                            msgs, self.mutate_next = self.mutate_next(msgs), None
                        for m in msgs:
                            n = self.thin.get(m.get_type())
                            if n and self.cycles % n:
                                continue
                            self.send(m)
                        self.sent_states.append((now, t_ms))
                        self.cycles += 1
            r, _, _ = select.select([self.sock], [], [], max(0.0, next_cycle - time.monotonic()))
            if r:
                for _ in range(256):
                    try:
                        data, addr = self.sock.recvfrom(65536)
                    except (BlockingIOError, InterruptedError):
                        break
                    except OSError:  # ICMP port unreachable after the bridge stopped
                        continue
                    self._on_datagram(data, addr)

    # ---- waiting on events -----------------------------------------------------------
    def wait_for(self, pred, timeout=10.0, since=None):
        """The first message (time, msg) received after ``since`` (monotonic) with
        ``pred(msg)``, waiting up to ``timeout`` seconds; None if none came."""
        since = time.monotonic() if since is None else since
        end = time.monotonic() + timeout
        seen = 0
        with self.cond:
            while True:
                for t, m in self.received[seen:]:
                    if t >= since and pred(m):
                        return t, m
                seen = len(self.received)
                left = end - time.monotonic()
                if left <= 0:
                    return None
                self.cond.wait(left)

    def messages(self, typ, since=0.0, until=math.inf) -> list:
        with self.cond:
            return [(t, m) for t, m in self.received if since <= t < until
                    and m.get_type() == typ]


def is_setpoint(m) -> bool:
    return m.get_type() == "MANUAL_CONTROL"


def is_zero_setpoint(m) -> bool:
    return m.get_type() == "MANUAL_CONTROL" and m.x == 0 and m.y == 0 and m.r == 0


def tau_reports(peer, since=0.0, until=math.inf) -> list:
    """(arrival time, time_usec) of the bridge's VG_TAU reports: one per control step."""
    return [(t, m.time_usec) for t, m in peer.messages("DEBUG_VECT", since, until)
            if m.name == "VG_TAU"]


# ---- floods --------------------------------------------------------------------------
def junk_pool(n: int, seed=1) -> list[bytes]:
    """n distinct hostile packets: DEBUG_VECT, NAMED_VALUE_FLOAT and PARAM_VALUE with
    random names from the vehicle's ids, the same from foreign ids, unknown ids."""
    rnd = random.Random(seed)
    veh, other = packer(1, 1), packer(rnd.randrange(2, 250), 77)
    out = []
    for i in range(n):
        name = "".join(rnd.choice("ABCDEFGHIJKLMNOPQRSTUVWXYZ0123456789_") for _ in range(10))
        k = i % 5
        if k == 0:
            out.append(pack(veh, mavlink.MAVLink_debug_vect_message(name.encode(), i, 1, 2, 3)))
        elif k == 1:
            out.append(pack(veh, mavlink.MAVLink_named_value_float_message(i, name.encode(), 1)))
        elif k == 2:
            out.append(pack(veh, mavlink.MAVLink_param_value_message(
                name[:16].encode(), 1.0, 9, 60000, i % 60000)))
        elif k == 3:
            out.append(pack(other, mavlink.MAVLink_debug_vect_message(name.encode(), i, 1, 2,
                                                                      3)))
        else:
            out.append(unknown_id_frame(300_000 + i * 7 % 16_000_000))
    return out


def datagrams(kind: str, n: int, seed=1):
    """An endless cycle of datagrams of one kind."""
    if kind == "junk":
        pool = junk_pool(n, seed)
    elif kind == "unknown":  # distinct ids, vehicle sender: pymavlink caches each one
        pool = [unknown_id_frame(20_000 + i, seq=i) for i in range(n)]
    elif kind == "garbage":
        rnd = random.Random(seed)
        pool = [bytes(rnd.randrange(256) for _ in range(rnd.randrange(1, 300)))
                for _ in range(min(n, 2000))]
    elif kind == "fdff":
        pool = [b"\xfd\xff"]
    elif kind == "zerofe":
        pool = [b"\x00\xfe" * 32000]  # 64 000 bytes (a UDP datagram holds 65 507)
    else:
        raise ValueError(f"unknown flood kind {kind!r}")
    while True:
        yield from pool


def flood(port: int, kind: str, rate: float, seconds: float, n: int = 200_000,
          host="127.0.0.1", stop: threading.Event | None = None, ready=lambda: None) -> int:
    """Send datagrams of ``kind`` to host:port at ``rate`` per second (0: as fast as
    possible) for ``seconds``; returns how many were sent. ``ready()`` is called once
    the datagrams are built, just before the first is sent."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 1 << 20)
    gen = datagrams(kind, n)
    first = next(gen)
    ready()
    sock.sendto(first, (host, port))
    sent = 1
    t0 = time.monotonic()
    end = t0 + seconds
    batch = 50
    while (stop is None or not stop.is_set()):
        now = time.monotonic()
        if now >= end:
            break
        if rate > 0 and sent > (now - t0) * rate:
            time.sleep(min(0.005, batch / rate))
            continue
        for _ in range(batch):
            try:
                sock.sendto(next(gen), (host, port))
                sent += 1
            except OSError:  # ENOBUFS, ECONNREFUSED: keep going
                pass
    sock.close()
    return sent


def _main(argv) -> int:
    if len(argv) < 5 or argv[0] != "flood":
        print("usage: hostile_peer.py flood PORT KIND RATE SECONDS [N]", file=sys.stderr)
        return 2
    port, kind, rate, seconds = int(argv[1]), argv[2], float(argv[3]), float(argv[4])
    n = int(argv[5]) if len(argv) > 5 else 200_000
    sent = flood(port, kind, rate, seconds, n, ready=lambda: print("READY", flush=True))
    print(f"SENT {sent}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(_main(sys.argv[1:]))
