"""Telemetry logs in pymavlink's tlog format: each packet preceded by a big-endian
64-bit microsecond timestamp. ``mavutil.mavlink_connection(path)`` reads them back
(``msg._timestamp``); :func:`read_tlog` does the same three times faster, for replay.

The writer flushes at least every ``flush_period_s`` (and fsyncs), so a crash loses at
most that much; the file is opened for appending and never truncated.
"""

from __future__ import annotations

import os
import struct
import time

_STAMP = struct.Struct(">Q")


class TlogWriter:
    def __init__(self, path: str | os.PathLike, flush_period_s: float = 1.0,
                 clock=time.monotonic):
        """``clock``: what the flush period is measured on (tests inject one)."""
        self._clock = clock
        self.path = os.fspath(path)
        parent = os.path.dirname(self.path)
        if parent:
            os.makedirs(parent, exist_ok=True)
        self._fh = open(self.path, "ab", buffering=1 << 16)  # noqa: SIM115 (closed in close())
        self.flush_period_s = flush_period_s
        self._next_flush = clock() + flush_period_s
        self.packets = 0

    def write(self, packet: bytes | bytearray, wall_s: float | None = None) -> None:
        """Append one raw MAVLink packet stamped with ``wall_s`` (default: now)."""
        t = time.time() if wall_s is None else wall_s
        self._fh.write(_STAMP.pack(int(t * 1e6)))
        self._fh.write(packet)
        self.packets += 1
        self.maybe_flush()

    def maybe_flush(self) -> None:
        now = self._clock()
        if now >= self._next_flush:
            self.flush()
            self._next_flush = now + self.flush_period_s

    def flush(self) -> None:
        if not self._fh.closed:
            self._fh.flush()
            os.fsync(self._fh.fileno())

    def push(self) -> None:
        """Hand the buffered packets to the OS (no fsync): they survive a kill of this
        process, not a power cut (the periodic :meth:`flush` covers that)."""
        if not self._fh.closed:
            self._fh.flush()

    def close(self) -> None:
        if not self._fh.closed:
            self.flush()
            self._fh.close()


_DAY3_S = 3 * 24 * 3600.0


class BadRecord:
    """Stands for bytes of a tlog that are not a MAVLink packet (counted, then skipped)."""

    def __init__(self, reason: str, size: int):
        self.reason = reason
        self.size = size

    def get_type(self) -> str:
        return "BAD_DATA"


class UnusedRecord:
    """A packet whose message type the reader was told it need not decode."""

    def __init__(self, msgid: int, system: int, component: int, ts: float):
        self.msgid, self._src, self._timestamp = msgid, (system, component), ts

    def get_type(self) -> str:
        return "UNUSED"

    def get_srcSystem(self) -> int:  # noqa: N802 (pymavlink's spelling)
        return self._src[0]

    def get_srcComponent(self) -> int:  # noqa: N802
        return self._src[1]


def read_tlog(path: str | os.PathLike, mav=None, progress=None, wanted=None):
    """Yield the packets of a tlog as pymavlink messages, each with ``_timestamp`` [s].

    The frames are decoded by :func:`sim.wire.frames.decode_frame`, as on a live link
    (pymavlink's CRC and message classes; signed frames by ``MAVLink.decode``), but the
    records are split here, on the
    tlog's layout (8-byte big-endian µs timestamp, then one MAVLink 1 or 2 frame): that
    is three times faster than ``mavutil``'s byte-by-byte reader, which replay needs.
    Anything that is not a plausible record (garbage, a frame cut short, a timestamp
    more than 3 days from the previous one) yields one :class:`BadRecord` per run of bad
    bytes, and reading resynchronises on the next plausible record; a truncated tail
    yields a ``BadRecord("truncated", n)``. ``progress(fraction)`` is called now and
    then with the share of the file read. With ``wanted`` (a set of message ids), other
    packets are not decoded but yielded as :class:`UnusedRecord` (id and source from the
    header), which saves the decoding of what a reader would throw away.

    The file is read in 256 KB chunks, so memory does not grow with the log's length.
    """
    from .mav import mavlink

    if mav is None:
        mav = mavlink.MAVLink(None)
    with open(path, "rb") as fh:
        total = os.fstat(fh.fileno()).st_size
        yield from _records(fh, total, mav, mavlink.MAVError, progress, wanted)


_CHUNK = 1 << 18   # bytes read at a time: memory is bounded by this, not by the log
_LOOKAHEAD = 512   # > the largest record (8 + 280 bytes): decisions never need more


def _records(fh, total, mav, MAVError, progress, wanted):  # noqa: N803
    buf = b""
    base = 0           # file offset of buf[0]
    eof = False
    i = 0
    last_ts = None
    bad_from = None    # file offset where a run of bad bytes began
    unpack = _STAMP.unpack_from
    from .frames import decode_frame
    from .mav import mavlink
    dialect = mavlink.mavlink_map
    while True:
        if not eof and len(buf) - i < _LOOKAHEAD:
            more = fh.read(_CHUNK)
            eof = not more
            base += i
            buf = buf[i:] + more
            i = 0
        data = buf
        n = len(data)
        if not i + 8 < n:
            break
        ts = unpack(data, i)[0] * 1e-6
        j = i + 8
        b0 = data[j]
        size = None
        if b0 == 0xFD and j + 3 <= n:
            size = 12 + data[j + 1] + (13 if data[j + 2] & 0x01 else 0)
        elif b0 == 0xFE and j + 2 <= n:
            size = 8 + data[j + 1]
        plausible = (size is not None and j + size <= n
                     and (last_ts is None or abs(ts - last_ts) <= _DAY3_S))
        if not plausible:
            if size is not None and j + size > n and bad_from is None and last_ts is not None \
                    and abs(ts - last_ts) <= _DAY3_S:
                yield BadRecord("truncated", n - i)
                return
            if bad_from is None:
                bad_from = base + i
            i += 1
            continue
        if bad_from is not None:
            yield BadRecord("garbage", base + i - bad_from)
            bad_from = None
        if b0 == 0xFD:
            msgid = data[j + 7] | data[j + 8] << 8 | data[j + 9] << 16
        else:
            msgid = data[j + 5]
        if wanted is not None and msgid not in wanted:
            if b0 == 0xFD:
                system, component = data[j + 5], data[j + 6]
            else:
                system, component = data[j + 3], data[j + 4]
            yield UnusedRecord(msgid, system, component, ts)
            last_ts = ts
            i = j + size
            continue
        try:
            if msgid in dialect:
                msg = decode_frame(mav, data, j, size, msgid)
            else:  # outside the dialect: pymavlink's MAVLink_unknown
                msg = mav.decode(bytearray(data[j:j + size]))
        except MAVError as exc:
            yield BadRecord(str(exc), size)
            i = j + size
            continue
        msg._timestamp = ts
        last_ts = ts
        yield msg
        i = j + size
        if progress is not None and (base + i) & 0xFFFF < size:
            progress((base + i) / total if total else 1.0)
    n = len(buf)
    if bad_from is not None:
        yield BadRecord("garbage", base + n - bad_from)
    elif i < n:
        yield BadRecord("truncated", n - i)
