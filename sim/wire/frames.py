"""One MAVLink frame in, one pymavlink message out: the decoder every receiver shares.

The bridge daemon's receive path (``bridge.daemon.link``), replay's tlog reader
(``sim.wire.tlog``) and the bundled plant's UDP reader (``sim.vehicle.endpoint``) cut
frames on the header's length field and hand each one to :func:`decode_frame`. For an
unsigned frame on a link without a signing key it does what pymavlink's
``MAVLink.decode`` does, in fewer steps: the checksum (pymavlink's own C CRC,
``mcrf4xx``, with the message's CRC extra), the payload unpacked with the message's own
``struct`` (zero-padded when MAVLink 2 truncated it), fields reordered and strings
terminated as pymavlink does, and the message built by its class, with the same
``_msgbuf``, ``_payload``, ``_crc`` and ``_header`` (tests/test_frames.py checks every
message of the dialect against pymavlink's decode). Everything else (a signed frame,
or any frame on a link with a key: the signature and the replay check are pymavlink's
and ``sim.wire.signing``'s) goes to ``MAVLink.decode`` itself, so nothing about signing
is re-implemented here.

It raises pymavlink's ``MAVError`` for a bad checksum, as ``decode`` does; the caller
has already checked the message id (ids outside the dialect are never decoded) and that
the payload is not longer than the message can be.
"""

from __future__ import annotations

from .mav import mavlink

_HEADER = mavlink.MAVLink_header
_MAVError = mavlink.MAVError
_crc = getattr(mavlink, "mcrf4xx", None)  # pymavlink's C CRC (fastcrc), when installed
_new = object.__new__  # an instance without its __init__ (its __dict__ is then set)


class _Spec:
    """What decoding one message type needs, taken once from pymavlink's class."""

    __slots__ = ("cls", "extra", "size", "unpack", "order", "strings", "arrays", "zeros",
                 "template", "wire_names", "string_names")

    def __init__(self, cls):
        self.cls = cls
        self.extra = bytes([cls.crc_extra])
        self.size = cls.unpacker.size
        self.unpack = cls.unpacker.unpack
        self.zeros = bytes(self.size)
        lengths, orders = cls.lengths, cls.orders
        self.arrays = sum(lengths) != len(lengths)
        #: None: the wire order is the argument order
        self.order = None if list(orders) == list(range(len(orders))) else tuple(orders)
        fmt = cls.unpacker.format
        fmt = fmt.decode() if isinstance(fmt, bytes) else fmt
        self.strings = "s" in fmt  # char[] fields: terminated (rstrip NUL) as pymavlink does
        self.template = self.wire_names = self.string_names = None
        if not self.arrays:
            self._learn_init(fmt)

    def _learn_init(self, fmt: str) -> None:
        """What the class's ``__init__`` leaves in an instance, learnt by running it once
        on markers: if it stores each number under its field name and each char[] field
        ``s`` as pymavlink's generated classes do (the bytes as ``_s_raw``, their text up
        to the first NUL as ``s``), a message is built as a copy of that ``__dict__``
        with the values put in (the same keys, order and values) without running
        ``__init__``; otherwise ``template`` stays None and the class is called."""
        cls = self.cls
        names = list(cls.fieldnames)
        order = self.order or range(len(names))
        wire = [""] * len(names)
        for i, w in enumerate(order):  # field i (argument order) is wire value w
            wire[w] = names[i]
        codes = [c for c in fmt.lstrip("<>=!@") if not c.isdigit()]
        if len(codes) != len(names):
            return
        text = {n for n, c in zip(wire, codes, strict=True) if c == "s"}
        marks = [f"m{k}\x00x".encode() if n in text else object() for k, n in enumerate(names)]
        try:
            obj = cls.__new__(cls)
            cls.__init__(obj, *marks)
        except Exception:  # noqa: BLE001  an __init__ that computes: called per message
            return
        d = dict(obj.__dict__)
        want = {}
        for k, (n, m) in enumerate(zip(names, marks, strict=True)):
            if n in text:
                want[f"_{n}_raw"] = m
                want[n] = f"m{k}"
            else:
                want[n] = m
        for key, v in d.items():
            if key in want:
                if not (v is want[key] or (isinstance(v, str) and v == want[key])):
                    return
            elif any(v is m for m in marks):
                return
        if not want.keys() <= d.keys():
            return
        for key in want:
            d[key] = None
        self.template = d
        self.wire_names = tuple(n if n not in text else f"_{n}_raw" for n in wire)
        self.string_names = tuple((f"_{n}_raw", n) for n in wire if n in text)


_SPECS: dict[int, _Spec] = {}
#: the largest datagram :class:`Batch` makes (fits any Ethernet path's MTU unfragmented)
MAX_DATAGRAM = 1200


def frame_size(data, i: int) -> int | None:
    """The length of the frame whose magic byte is at ``data[i]``, or None if its
    header is not all there."""
    b0 = data[i]
    n = len(data)
    if b0 == 0xFD:
        if i + 3 > n:
            return None
        return 12 + data[i + 1] + (13 if data[i + 2] & 0x01 else 0)
    if i + 2 > n:
        return None
    return 8 + data[i + 1]


def frame_header(data, i: int) -> tuple[int, int, int]:
    """(system, component, message id) of the frame at ``data[i]`` (header present)."""
    if data[i] == 0xFD:
        return data[i + 5], data[i + 6], data[i + 7] | data[i + 8] << 8 | data[i + 9] << 16
    return data[i + 3], data[i + 4], data[i + 5]


def next_magic(data, i: int) -> int:
    a = data.find(b"\xfd", i)
    b = data.find(b"\xfe", i)
    if a < 0:
        return b
    if b < 0:
        return a
    return min(a, b)


def split_frames(data: bytes, *, max_frames: int = 64):
    """Cut one datagram into frames: yields (offset, size) for each frame whose bytes are
    all inside ``data``, or (offset, None) for a frame that runs past the end (then stops).
    Bytes between frames are skipped. At most ``max_frames`` frames are yielded; the rest
    is dropped (the caller counts bad frames and stops at its own limit)."""
    i = 0
    n = len(data)
    frames = 0
    while i < n and frames < max_frames:
        j = next_magic(data, i)
        if j < 0:
            return
        size = frame_size(data, j)
        if size is None or j + size > n:
            yield j, None
            return
        yield j, size
        frames += 1
        i = j + size


class Batch:
    """Frames written by pymavlink's encoder during a ``with`` block, sent as few
    datagrams as fit in ``max_bytes`` each (whole frames only), in order.

    ``mav`` is the encoder (its ``file`` is swapped for the block: sequence numbers and
    signing are the encoder's as ever); ``write`` sends one datagram. A batch opened
    inside another adds to the outer one. A MAVLink receiver
    reads a datagram of several frames as it reads them one by one (ArduPilot, PX4,
    pymavlink, this project's receivers: frames are cut on the header's length), so
    batching changes the number of datagrams and wake-ups, not what is received.
    """

    __slots__ = ("mav", "_write", "max_bytes", "_parts", "_n", "_file", "datagrams")

    def __init__(self, mav, write, max_bytes: int = MAX_DATAGRAM):
        self.mav, self._write, self.max_bytes = mav, write, max_bytes
        self._parts: list = []
        self._n = 0
        self._file = None
        self.datagrams = 0

    def __enter__(self):
        self._file = self.mav.file
        if not isinstance(self._file, Batch):  # inside another batch: that one sends
            self.mav.file = self
        return self

    def __exit__(self, *exc) -> None:
        if self.mav.file is self:
            self.mav.file = self._file
            self.flush()

    def write(self, buf) -> None:
        if self._n and self._n + len(buf) > self.max_bytes:
            self.flush()
        self._parts.append(buf)
        self._n += len(buf)

    def flush(self) -> None:
        if self._parts:
            data = self._parts[0] if len(self._parts) == 1 else b"".join(self._parts)
            self._parts.clear()
            self._n = 0
            self.datagrams += 1
            self._write(data)


def spec(msgid: int) -> _Spec | None:
    s = _SPECS.get(msgid)
    if s is None:
        cls = mavlink.mavlink_map.get(msgid)
        if cls is None:
            return None
        s = _SPECS[msgid] = _Spec(cls)
    return s


def decode_frame(mav, data, j: int, size: int, msgid: int):
    """The message of the frame ``data[j:j + size]`` (message id ``msgid``, in the
    dialect); pymavlink's ``mav.decode`` for signed frames or a link with a key."""
    v2 = data[j] == 0xFD
    if (v2 and data[j + 2] & 0x01) or mav.signing.secret_key is not None or _crc is None:
        return mav.decode(bytearray(data[j:j + size]))
    s = _SPECS.get(msgid) or spec(msgid)
    if s.arrays:  # array fields: pymavlink's decode (none is on a hot path)
        return mav.decode(bytearray(data[j:j + size]))
    end = j + size
    crc = _crc(s.extra, _crc(data[j + 1:end - 2], 0xFFFF))
    got = data[end - 2] | data[end - 1] << 8
    if crc != got:
        raise _MAVError(f"invalid MAVLink CRC in msgID {msgid} 0x{got:04x} should be "
                        f"0x{crc:04x}")
    h = 10 if v2 else 6
    mlen = data[j + 1]
    payload = data[j + h:end - 2]
    if mlen < s.size:
        payload = b"".join((payload, s.zeros[mlen:]))
    elif mlen > s.size:
        payload = payload[:s.size]
    t = s.unpack(payload)
    buf = bytearray(data[j:end])
    hdr = _new(_HEADER)
    if v2:  # MAVLink_header's __init__, its attributes in its order
        hdr.__dict__ = {"mlen": mlen, "seq": data[j + 4], "srcSystem": data[j + 5],
                        "srcComponent": data[j + 6], "msgId": msgid,
                        "incompat_flags": data[j + 2], "compat_flags": data[j + 3]}
    else:
        hdr.__dict__ = {"mlen": mlen, "seq": data[j + 2], "srcSystem": data[j + 3],
                        "srcComponent": data[j + 4], "msgId": msgid, "incompat_flags": 0,
                        "compat_flags": 0}
    d = s.template
    if d is not None:
        # the instance's __dict__ as the class's __init__ and MAVLink.decode leave it
        # (_Spec._learn_init), the fields by name from the wire order: no __init__ call,
        # no reordered copy of the values
        d = d.copy()
        d.update(zip(s.wire_names, t, strict=True))
        for raw, name in s.string_names:  # terminated as MAVLink.decode, then as __init__
            b = d[raw] = d[raw].rstrip(b"\x00")
            d[name] = b.split(b"\x00", 1)[0].decode("ascii", errors="replace")
        d["_header"] = hdr
        d["_payload"] = buf[6:-2]
        d["_msgbuf"] = buf
        d["_crc"] = crc
        m = _new(s.cls)
        m.__dict__ = d
        return m
    if s.order is not None:
        t = [t[o] for o in s.order]
    if s.strings:
        t = [e.rstrip(b"\x00") if isinstance(e, bytes) else e for e in t]
    try:
        m = s.cls(*t)
    except Exception as exc:  # noqa: BLE001 — as pymavlink: one MAVError
        raise _MAVError(f"Unable to instantiate MAVLink message of type {s.cls}: {exc}") \
            from None
    m._msgbuf = buf
    m._payload = buf[6:-2]
    m._crc = crc
    m._header = hdr
    return m


__all__ = ["Batch", "decode_frame", "frame_header", "frame_size", "next_magic", "spec",
           "split_frames"]
