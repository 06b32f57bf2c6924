"""Long fuzz of the daemon's receive path: datagrams → bridge.daemon.link.Receiver → BridgeCore.

``python -m benchmarks.fuzz_receive --examples 100000 [--seed S] [--signing]`` feeds
that many datagrams (random bytes, genuine telemetry mutated by bit flips, truncation,
splicing and repetition, ``FD FF`` heads, runs of ``00 FE``, unknown message ids,
foreign and forged senders, NaN/±inf/huge fields, future and past time stamps, random
DEBUG_VECT/NAMED_VALUE names) through the same calls the daemon makes per datagram:
``Receiver.datagram`` then ``BridgeCore.handle`` for each message and ``tick`` in
between; and the same bytes as a TCP-like stream through ``Receiver.stream``. It
prints the number of examples, of escapes (exceptions out of the receive path) and the
sizes of every bounded table at the end. Not run in CI (tests/test_link.py runs a few
thousand examples of the same generator).
"""

from __future__ import annotations

import argparse
import math
import random
import struct
import sys
import time
import traceback
from pathlib import Path

from bridge.core.bridge import BridgeCore, BridgeSettings
from bridge.daemon.link import Receiver
from sim.wire.codecs import WATER_VELOCITY_NAME
from sim.wire.mav import mavlink

KEY = bytes(range(32))


class _Sink:
    def __init__(self):
        self.buf = bytearray()

    def write(self, b):
        self.buf += b


def _packer(system, component, key=None):
    mav = mavlink.MAVLink(_Sink(), srcSystem=system, srcComponent=component)
    if key is not None:
        mav.signing.secret_key = key
        mav.signing.sign_outgoing = True
        mav.signing.timestamp = 10**12
    return mav


def _pack(mav, msg) -> bytes:
    mav.file.buf.clear()
    mav.send(msg)
    return bytes(mav.file.buf)


_WILD = (0.0, 1.0, -1.0, 1e-30, 1e30, 3e38, -3e38, math.nan, math.inf, -math.inf, 123.456)


class Generator:
    """Hostile datagrams, reproducible from a seed."""

    def __init__(self, seed: int, key: bytes | None = None):
        self.rnd = random.Random(seed)
        self.vehicle = _packer(1, 1, key)
        self.forger = _packer(1, 1, b"f" * 32 if key is not None else None)
        self.t_ms = 1000

    def _f(self):
        r = self.rnd
        return r.choice(_WILD) if r.random() < 0.02 else r.uniform(-5, 5)

    def genuine(self) -> list[bytes]:
        r = self.rnd
        self.t_ms += 50 if r.random() < 0.97 else r.choice((0, -50, 1000, 10**6, -10**6))
        t = max(0, min(self.t_ms, 2**32 - 1))
        if r.random() < 0.01:
            t = r.choice((0, 2**32 - 1, t + 1_000_000))
        name = WATER_VELOCITY_NAME.encode() if r.random() < 0.8 else bytes(
            r.randrange(1, 256) for _ in range(r.randrange(0, 11)))
        msgs = [mavlink.MAVLink_attitude_message(t, self._f(), self._f(), self._f(), self._f(),
                                                 self._f(), self._f()),
                mavlink.MAVLink_local_position_ned_message(t, self._f(), self._f(), 0.0,
                                                           self._f(), self._f(), 0.0),
                mavlink.MAVLink_debug_vect_message(name, t * 1000, self._f(), self._f(),
                                                   self._f())]
        if r.random() < 0.1:
            msgs.append(mavlink.MAVLink_heartbeat_message(11, 0, 0, 0, 4, 3))
        if r.random() < 0.01:
            msgs.append(mavlink.MAVLink_command_ack_message(
                mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, r.randrange(0, 6), 0, 0,
                r.randrange(0, 256), r.randrange(0, 256)))
        if r.random() < 0.01:
            msgs.append(mavlink.MAVLink_named_value_float_message(
                t, bytes(r.randrange(1, 128) for _ in range(10)), self._f()))
        mav = self.forger if r.random() < 0.1 else self.vehicle
        return [_pack(mav, m) for m in msgs]

    def datagram(self) -> bytes:
        r = self.rnd
        k = r.random()
        frames = self.genuine()
        if k < 0.35:
            return r.choice(frames)
        if k < 0.45:
            return b"".join(frames)
        if k < 0.6:  # a mutated frame
            b = bytearray(r.choice(frames))
            for _ in range(r.randrange(1, 4)):
                op = r.randrange(3)
                if op == 0 and b:
                    b[r.randrange(len(b))] ^= 1 << r.randrange(8)
                elif op == 1 and b:
                    del b[r.randrange(len(b)):]
                else:
                    b[r.randrange(len(b) + 1):0] = bytes(r.randrange(256)
                                                         for _ in range(r.randrange(1, 8)))
            return bytes(b)
        if k < 0.7:
            return bytes(r.randrange(256) for _ in range(r.randrange(0, 300)))
        if k < 0.75:
            return b"\xfd\xff" if r.random() < 0.5 else b"\xfe\xff"
        if k < 0.78:
            return b"\x00\xfe" * r.randrange(1, 4000)
        if k < 0.88:  # unknown ids, any sender
            payload = bytes(r.randrange(256) for _ in range(r.randrange(0, 40)))
            msgid = r.randrange(0, 1 << 24)
            return struct.pack("<BBBBBBBHB", 0xFD, len(payload), r.choice((0, 1, 2)), 0,
                               r.randrange(256), r.choice((1, r.randrange(256))),
                               r.choice((1, r.randrange(256))), msgid & 0xFFFF,
                               msgid >> 16) + payload + b"\x00\x00"
        if k < 0.95:  # foreign senders
            mav = _packer(r.randrange(256), r.randrange(256))
            return _pack(mav, mavlink.MAVLink_manual_control_message(1, 1000, 1000, 500, 1000,
                                                                      0))
        return r.choice(frames) * r.randrange(2, 5)  # repeats


def run(examples: int, seed: int = 1, signing: bool = False, progress=None) -> dict:
    """Fuzz the receive path; returns counts (examples, escapes, table sizes)."""
    from sim.config import load
    from sim.wire.signing import _check_signature_first

    sc = load(Path(__file__).resolve().parent.parent / "configs" / "paper.toml").scenario
    settings = BridgeSettings(telemetry_timeout_s=0.2)
    core = BridgeCore(sc.controller, sc.initial_controller_state, settings, sc.model.tau_max,
                      sc.control_rate_hz)
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=191)
    mav.robust_parsing = True
    key = KEY if signing else None
    if signing:
        mav.signing.secret_key = KEY
        mav.signing.sign_outgoing = True
        mav.check_signature = lambda buf, s, c: _check_signature_first(mav, buf, s, c)
    rx = Receiver(mav, (1, 1), rate_per_s=1e9)
    stream_rx = Receiver(mav, (1, 1), rate_per_s=1e9)
    gen = Generator(seed, key)
    escapes = []
    now = 0.0
    out_msgs = 0
    for i in range(examples):
        data = gen.datagram()
        now += 0.005
        try:
            for m in rx.datagram(data, ("127.0.0.1", 1), now):
                out_msgs += len(core.handle(m, now))
            for m in stream_rx.stream(data, now):
                out_msgs += len(core.handle(m, now))
            if i % 10 == 0:
                out_msgs += len(core.tick(now))
        except Exception:  # an escape: what the fuzz looks for
            escapes.append((i, data, traceback.format_exc()))
        if progress is not None and i % 10_000 == 0:
            progress(i)
    return {"examples": examples, "escapes": len(escapes), "first_escape": escapes[:1],
            "steps": core.counters.steps, "sent": out_msgs,
            "dropped_keys": len(rx.dropped), "foreign_keys": len(rx.foreign),
            "buckets": len(rx._buckets), "stream_buffer": stream_rx.buffered,
            "rejected_keys": len(core.counters.rejected),
            "received_keys": len(core.counters.received)}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks.fuzz_receive",
                                 description=__doc__.splitlines()[0])
    ap.add_argument("--examples", type=int, default=100_000)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--signing", action="store_true", help="the receiver checks signatures")
    a = ap.parse_args(argv)
    t0 = time.monotonic()
    res = run(a.examples, a.seed, a.signing,
              progress=lambda i: print(f"  {i} examples", file=sys.stderr, flush=True))
    wall = time.monotonic() - t0
    print(f"fuzz_receive: {res['examples']} datagrams (seed {a.seed}, signing "
          f"{'on' if a.signing else 'off'}) in {wall:.1f} s: {res['escapes']} escapes; "
          f"{res['steps']} control steps; tables: dropped {res['dropped_keys']} keys, foreign "
          f"{res['foreign_keys']} keys, buckets {res['buckets']}, rejected "
          f"{res['rejected_keys']} keys, received {res['received_keys']} types; stream buffer "
          f"{res['stream_buffer']} bytes")
    if res["first_escape"]:
        i, data, tb = res["first_escape"][0]
        print(f"first escape at example {i}, datagram {data[:64].hex()}…\n{tb}")
    return 1 if res["escapes"] else 0


if __name__ == "__main__":
    sys.exit(main())
