"""The bridge's own MAVLink link: sockets read here, frames decoded by pymavlink.

pymavlink's ``mavfile`` reader is not used for receiving, for three reasons found
against a hostile peer: its UDP reader joins datagrams into one byte stream (a 2-byte
``FD FF`` datagram announces a 255-byte frame and swallows the next genuine packets);
its buffer grows when datagrams of garbage arrive faster than it consumes one bad frame
per read; and ``recv_msg`` caches every message keyed by sender-controlled fields
(``messages["DEBUG_VECT[name]"]``, ``"UNKNOWN_<id>"``, ``param_state``), about 1 KB per
new key, never freed.

Here:

- a UDP datagram is parsed on its own (:func:`split_frames`): frames are cut on the
  MAVLink header's length and decoded by :func:`sim.wire.frames.decode_frame`
  (pymavlink's CRC and message classes; signed frames by pymavlink's ``MAVLink.decode``),
  a frame announced beyond the datagram's end is dropped with the rest of that datagram,
  and a datagram yields at most ``MAX_FRAMES`` frames and ``MAX_BAD`` bad ones;
- TCP and serial links are byte streams: a buffer of at most ``STREAM_BUFFER`` bytes,
  resynchronised byte by byte on garbage (the oldest bytes are dropped past the cap);
- frames from senders other than the vehicle are counted from their header and never
  decoded (in a stream, where a bogus header would swallow what follows, their CRC is
  checked first); each sender (source address, system id, component id) has a token bucket of
  ``rate_per_s`` frames, beyond which its frames are dropped undecoded — except the
  address the link talks to (udpout's destination) and stream links (TCP, serial: one
  peer, bounded by the buffer), whose rate is the vehicle's own (a lockstep SITL plant
  sends far more than 2000 frames/s, and dropping them would change the run);
- every counter table (by reason, by sender) is a :class:`BoundedCounter`: at most
  ``max_keys`` distinct keys, the rest lumped into ``"other"``.

Sending goes through pymavlink's ``MAVLink`` encoder (sequence numbers, MAVLink 2
signing) with this link as its file. Connection strings are pymavlink's: ``udpout:H:P``
(send to H:P, receive from anyone, reply to it), ``udpin:H:P`` / ``udp:H:P`` (bind;
send to the source of the vehicle's last accepted packet, or of the last datagram
before the vehicle is heard), ``tcp:H:P`` (connect), or a serial device
(``/dev/ttyUSB0`` or ``/dev/ttyUSB0,57600``).
"""

from __future__ import annotations

import errno
import os
import socket
import time
from collections import Counter

from sim.wire.frames import (  # noqa: F401  (split_frames: tests and the fuzz mode use it)
    Batch,
    decode_frame,
    frame_header,
    frame_size,
    next_magic,
    split_frames,
)
from sim.wire.mav import mavlink

MAX_FRAMES = 64          # frames taken from one datagram
MAX_BAD = 4              # bad frames in one datagram before the rest of it is dropped
STREAM_BUFFER = 1 << 14  # bytes kept of a TCP/serial stream awaiting a frame's end
READ_CHUNK = 4096        # bytes read from a stream at a time
RCVBUF = 1 << 20         # socket receive buffer asked of the kernel (bounded, not ours)


#: message id → payload length without MAVLink 2's truncation, for the dialect's messages
_PAYLOAD = {mid: cls.unpacker.size for mid, cls in mavlink.mavlink_map.items()}
_DEBUG_VECT = mavlink.MAVLINK_MSG_ID_DEBUG_VECT
_CRC_EXTRA = {mid: cls.crc_extra for mid, cls in mavlink.mavlink_map.items()}


def crc_ok(data, j: int, size: int, msgid: int) -> bool:
    """Whether the frame's checksum is right (pymavlink's x25crc with the CRC extra)."""
    sig = 13 if data[j] == 0xFD and data[j + 2] & 0x01 else 0
    end = j + size - sig
    buf = bytearray(data[j + 1:end - 2])
    buf.append(_CRC_EXTRA[msgid])
    return mavlink.x25crc(buf).crc == (data[end - 2] | data[end - 1] << 8)


class BoundedCounter(Counter):
    """A Counter with at most ``max_keys`` distinct keys; further keys count as "other"."""

    def __init__(self, max_keys: int = 32):
        super().__init__()
        self.max_keys = max_keys

    def __missing__(self, key):
        return 0

    def add(self, key, n: int = 1) -> None:
        if key not in self and len(self) >= self.max_keys - 1:
            key = "other"
        self[key] = self.get(key, 0) + n


class BadFrame:
    """Bytes that are not a usable MAVLink frame (counted by reason, never decoded)."""

    __slots__ = ("reason",)

    def __init__(self, reason: str):
        self.reason = reason

    def get_type(self) -> str:
        return "BAD_DATA"


class Receiver:
    """The decoding and counting half of :class:`Link`, without a socket: datagrams or
    stream bytes in, the vehicle's accepted messages (plus BadFrame) out. Also what the
    fuzz mode drives."""

    def __init__(self, mav, vehicle: tuple[int, int] = (1, 1), *, rate_per_s: float = 2000.0,
                 burst: float | None = None, max_keys: int = 64,
                 wanted: set[int] | None = None, debug_names: set[bytes] | None = None,
                 from_anyone: frozenset[int] = frozenset()):
        self.mav = mav
        #: message ids decoded from any sender (a ground station talking to the bridge)
        self.from_anyone = from_anyone
        self.vehicle = vehicle
        #: the message ids decoded (None: all); the vehicle's others are counted "unused"
        self.wanted = wanted
        #: the DEBUG_VECT names decoded (None: all), read from the payload before decoding
        self.debug_names = debug_names
        self.rate_per_s = rate_per_s
        self.burst = burst if burst is not None else rate_per_s
        self._buckets: dict = {}
        self.max_keys = max_keys
        #: frames dropped or skipped, by reason (bounded)
        self.dropped = BoundedCounter(max_keys)
        #: frames from other senders, by (system, component) (bounded)
        self.foreign = BoundedCounter(max_keys)
        self.foreign_count = 0
        # the vehicle's sequence numbers, for "dropped N of M"
        self._last_seq: int | None = None
        self.vehicle_received = 0
        self.vehicle_lost = 0
        self.vehicle_addr = None
        #: the address whose sequence numbers count as the vehicle's (None: any)
        self.primary = None
        self._stream_buf = bytearray()

    def _allow(self, key, now: float) -> bool:
        """Token bucket per sender; at most max_keys buckets (the rest share one)."""
        b = self._buckets.get(key)
        if b is None:
            if len(self._buckets) >= self.max_keys:
                key = "other"
                b = self._buckets.get(key)
            if b is None:
                b = self._buckets[key] = [self.burst, now]
        tokens = min(self.burst, b[0] + (now - b[1]) * self.rate_per_s)
        b[1] = now
        if tokens < 1.0:
            b[0] = tokens
            return False
        b[0] = tokens - 1.0
        return True

    def _frame(self, data, j: int, size: int, addr, now: float, out: list,
               check_foreign: bool = False) -> bool:
        """Decode one frame if it is from the vehicle and within its sender's rate; False
        if it was a bad frame (CRC, signature, length)."""
        system, component, msgid = frame_header(data, j)
        if data[j] == 0xFD and data[j + 2] & ~0x01:
            out.append(BadFrame("bad_data"))  # incompatibility flags nobody defines
            return False
        full = _PAYLOAD.get(msgid)
        if full is None:
            self.dropped.add("unknown_id")  # pymavlink would return it unchecked
            return not check_foreign  # in a stream, uncheckable: look inside it too
        if data[j + 1] > full:
            out.append(BadFrame("bad_data"))  # longer than the message can be
            return False
        own = (system, component) == self.vehicle
        if not own:
            if check_foreign and not crc_ok(data, j, size, msgid):
                out.append(BadFrame("bad_data"))  # in a stream: resynchronise after it
                return False
            if msgid not in self.from_anyone:
                self.foreign_count += 1
                self.foreign.add((system, component))
                return True
            # a ground station's request to the bridge (parameters, commands): decoded
            # below, rate-limited per sender and signature-checked like the vehicle's
        else:
            primary = self.primary is None or addr == self.primary
            if primary:  # the vehicle's sequence numbers, from the address the link talks to
                seq = data[j + 4] if data[j] == 0xFD else data[j + 2]
                if self._last_seq is not None:
                    lost = (seq - self._last_seq - 1) % 256
                    if lost < 128:  # larger: a duplicate or reordering, not a loss
                        self.vehicle_lost += lost
                self._last_seq = seq
                self.vehicle_received += 1
            if self.wanted is not None and msgid not in self.wanted:
                self.dropped.add("unused")  # nothing the bridge reads: not decoded
                return True
            if msgid == _DEBUG_VECT and self.debug_names is not None:
                h = 10 if data[j] == 0xFD else 6
                name = bytes(data[j + h + 20:min(j + h + 30, j + h + data[j + 1])]).rstrip(
                    b"\0")
                if name not in self.debug_names:
                    self.dropped.add("unused")
                    return True
        if (addr is not None and addr != self.primary
                and not self._allow((addr, system, component), now)):
            self.dropped.add("rate_limited")
            return True
        try:
            msg = decode_frame(self.mav, data, j, size, msgid)
        except mavlink.MAVError as exc:
            text = str(getattr(exc, "message", exc))
            out.append(BadFrame("bad_signature" if "signature" in text else "bad_data"))
            return False
        if isinstance(msg, mavlink.MAVLink_unknown):
            self.dropped.add("unknown_id")
            return True
        if addr is not None and own:
            self.vehicle_addr = addr
        out.append(msg)
        return True

    def datagram(self, data: bytes, addr=None, now: float | None = None) -> list:
        """The messages of one datagram, parsed on its own."""
        now = time.monotonic() if now is None else now
        out: list = []
        n = len(data)
        if n >= 8 and (data[0] == 0xFE and n == 8 + data[1]
                       or data[0] == 0xFD and n >= 12
                       and n == 12 + data[1] + (13 if data[2] & 0x01 else 0)):
            self._frame(data, 0, n, addr, now, out)  # the usual case: exactly one frame
            return out
        bad = 0
        for j, size in split_frames(data, max_frames=MAX_FRAMES):
            if size is None:
                self.dropped.add("truncated")
                break
            if not self._frame(data, j, size, addr, now, out):
                bad += 1
                if bad >= MAX_BAD:
                    self.dropped.add("datagram_abandoned")
                    break
        return out

    def stream(self, chunk: bytes, now: float | None = None, max_frames: int = 200) -> list:
        """Append stream bytes to the bounded buffer and take the complete frames."""
        now = time.monotonic() if now is None else now
        out: list = []
        buf = self._stream_buf
        buf += chunk
        i = 0
        n = len(buf)
        frames = 0
        while i < n and frames < max_frames:
            j = next_magic(buf, i)
            if j < 0:
                self.dropped.add("garbage")
                i = n
                break
            if j > i:
                self.dropped.add("garbage")
            size = frame_size(buf, j)
            if size is None or j + size > n:
                i = j
                break
            frames += 1
            if self._frame(buf, j, size, None, now, out, check_foreign=True):
                i = j + size
            else:
                i = j + 1  # a bad frame: resynchronise on the next magic byte
        del buf[:i]
        if len(buf) > STREAM_BUFFER:
            self.dropped.add("buffer_overflow")
            del buf[:len(buf) - STREAM_BUFFER]
        return out

    @property
    def buffered(self) -> int:
        return len(self._stream_buf)


class Link:
    """A MAVLink connection whose receive path is this module's (see the module text).

    ``poll(max_frames, max_s)`` reads what has arrived, at most that many datagrams or
    stream chunks and about that much time, and returns the decoded messages from the
    vehicle (plus BadFrame for the caller to count). ``mav`` is pymavlink's encoder,
    used for sending (``link.send(msg)``); ``rx`` the :class:`Receiver`.
    """

    def __init__(self, url: str, *, source_system: int, source_component: int,
                 vehicle: tuple[int, int] = (1, 1), rate_per_s: float = 2000.0,
                 burst: float | None = None, max_keys: int = 64,
                 wanted: set[int] | None = None, debug_names: set[bytes] | None = None,
                 from_anyone: frozenset[int] = frozenset()):
        self.url = url
        self.mav = mavlink.MAVLink(self, srcSystem=source_system, srcComponent=source_component)
        self.mav.robust_parsing = True
        self.rx = Receiver(self.mav, vehicle, rate_per_s=rate_per_s, burst=burst,
                           max_keys=max_keys, wanted=wanted, debug_names=debug_names,
                           from_anyone=from_anyone)
        self.datagrams = 0
        self.bytes = 0
        self.send_errors = BoundedCounter(8)
        self._dest = None
        self._last_addr = None
        self.kind, self._sock, self._serial = self._open(url)

    # ---- opening ---------------------------------------------------------------------
    def _open(self, url: str):
        def hostport(rest):
            host, _, port = rest.rpartition(":")
            if not host or not port.isdigit():
                raise ValueError(f"expected HOST:PORT, got {rest!r}")
            return host, int(port)

        if url.startswith(("udpout:", "udpin:", "udp:")):
            scheme, rest = url.split(":", 1)
            host, port = hostport(rest)
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RCVBUF)
            if scheme == "udpout":
                self._dest = (socket.gethostbyname(host), port)
                self.rx.primary = self._dest
            else:
                s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
                s.bind((host, port))
            s.setblocking(False)
            return "udp", s, None
        if url.startswith("tcp:"):
            host, port = hostport(url[4:])
            s = socket.create_connection((host, port), timeout=5.0)
            s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            s.setblocking(False)
            return "tcp", s, None
        if url.startswith(("tcpin:", "udpbcast:", "mcast:", "file:")):
            raise ValueError(f"{url.split(':')[0]}: links are not supported by the bridge "
                             "(udpout:, udpin:, udp:, tcp: or a serial device)")
        device, _, baud = url.partition(",")
        if not os.path.exists(device):
            raise ValueError(f"no such serial device {device!r} (or an unknown URL form; "
                             "use udpout:HOST:PORT, udpin:HOST:PORT, tcp:HOST:PORT)")
        import serial  # pyserial, a dependency of pymavlink's serial links

        ser = serial.Serial(device, int(baud) if baud else 115200, timeout=0)
        return "serial", None, ser

    def fileno(self) -> int:
        return self._sock.fileno() if self._sock is not None else self._serial.fileno()

    # ---- sending (pymavlink's encoder writes here) -------------------------------------
    def write(self, buf) -> None:
        try:
            if self.kind == "udp":
                # udpout: always the given address; udpin: the source of the vehicle's
                # last accepted packet, or before it is heard, of the last datagram
                dest = self._dest or self.rx.vehicle_addr or self._last_addr
                if dest is not None:
                    self._sock.sendto(buf, dest)
            elif self.kind == "tcp":
                self._sock.sendall(buf)
            else:
                self._serial.write(buf)
        except OSError as exc:
            if exc.errno not in (errno.ECONNREFUSED, errno.EAGAIN, errno.ENOBUFS):
                raise
            self.send_errors.add(errno.errorcode.get(exc.errno, "error"))

    def batch(self) -> Batch:
        """``with link.batch(): link.send(…) …``: what is sent in the block leaves as few
        datagrams (or writes) as fit :data:`sim.wire.frames.MAX_DATAGRAM` bytes each."""
        return Batch(self.mav, self.write)

    def send(self, msg) -> bytes:
        """Encode (and sign) ``msg`` with pymavlink's encoder and send it; returns the
        bytes sent (for the tlog)."""
        self.mav.send(msg)
        return msg.get_msgbuf()

    def close(self) -> None:
        if self._sock is not None:
            self._sock.close()
        if self._serial is not None:
            self._serial.close()

    def hint(self) -> str:
        """Why the vehicle may not be heard, from what was received (for the waiting line)."""
        rx = self.rx
        if self.datagrams == 0 and self.bytes == 0:
            return (f"nothing received on {self.url}: check the URL and the port, and that "
                    "the vehicle sends to this address")
        if rx.vehicle_received == 0 and rx.foreign:
            top = ", ".join(f"system {k[0]} component {k[1]}" for k, _ in
                            rx.foreign.most_common(3) if isinstance(k, tuple))
            return (f"heard only other ids ({top}), not the configured system "
                    f"{rx.vehicle[0]} component {rx.vehicle[1]}: check [bridge] "
                    "vehicle_system_id and vehicle_component_id")
        return ""

    # ---- receiving -------------------------------------------------------------------
    def poll(self, max_frames: int = 200, max_s: float = 0.01) -> list:
        """Read and decode what has arrived: at most ``max_frames`` datagrams (UDP) or
        chunks (stream), for about ``max_s`` seconds. Never blocks."""
        out: list = []
        deadline = time.monotonic() + max_s
        rx = self.rx
        if self.kind == "udp":
            sock = self._sock
            for _ in range(max_frames):
                try:
                    data, addr = sock.recvfrom(65536)
                except (BlockingIOError, InterruptedError):
                    break
                except ConnectionRefusedError:  # ICMP after an earlier send: not data
                    continue
                now = time.monotonic()
                self.datagrams += 1
                self.bytes += len(data)
                self._last_addr = addr
                out += rx.datagram(data, addr, now)
                if now >= deadline:
                    break
            return out
        for _ in range(max_frames):
            try:
                if self.kind == "tcp":
                    chunk = self._sock.recv(READ_CHUNK)
                    if not chunk:
                        raise ConnectionError("connection closed by the peer")
                else:
                    chunk = self._serial.read(READ_CHUNK)
            except (BlockingIOError, InterruptedError):
                chunk = b""
            now = time.monotonic()
            self.bytes += len(chunk)
            out += rx.stream(chunk, now, max_frames)
            if not chunk or now >= deadline:
                break
        return out


