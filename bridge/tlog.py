"""Telemetry logs in pymavlink's tlog format: each packet preceded by a big-endian
64-bit microsecond timestamp. ``mavutil.mavlink_connection(path)`` reads them back
(``msg._timestamp``), so replay opens a log exactly as it opens a link.

The writer flushes at least every ``flush_period_s`` (and fsyncs), so a crash loses at
most that much; the file is opened for appending and never truncated.
"""

from __future__ import annotations

import os
import struct
import time

_STAMP = struct.Struct(">Q")


class TlogWriter:
    def __init__(self, path: str | os.PathLike, flush_period_s: float = 1.0):
        self.path = os.fspath(path)
        parent = os.path.dirname(self.path)
        if parent:
            os.makedirs(parent, exist_ok=True)
        self._fh = open(self.path, "ab", buffering=1 << 16)  # noqa: SIM115 (closed in close())
        self.flush_period_s = flush_period_s
        self._next_flush = time.monotonic() + flush_period_s
        self.packets = 0

    def write(self, packet: bytes | bytearray, wall_s: float | None = None) -> None:
        """Append one raw MAVLink packet stamped with ``wall_s`` (default: now)."""
        t = time.time() if wall_s is None else wall_s
        self._fh.write(_STAMP.pack(int(t * 1e6)))
        self._fh.write(packet)
        self.packets += 1
        self.maybe_flush()

    def maybe_flush(self) -> None:
        now = time.monotonic()
        if now >= self._next_flush:
            self.flush()
            self._next_flush = now + self.flush_period_s

    def flush(self) -> None:
        if not self._fh.closed:
            self._fh.flush()
            os.fsync(self._fh.fileno())

    def close(self) -> None:
        if not self._fh.closed:
            self.flush()
            self._fh.close()
