"""MAVLink 2 signing: keys from a file, and a link that accepts only signed packets.

Key file: exactly 32 bytes are the key itself; anything else is a passphrase whose
SHA-256 is the key (as MAVProxy's ``signing setup PASSPHRASE`` does; surrounding white
space is stripped). The file must not be readable by group or others: a key that
anyone on the machine can read is no key.

With a key set, pymavlink rejects unsigned packets, packets signed with another key
and replays (a timestamp not newer than the last one of the same stream); it raises,
and in robust parsing mode returns them as BAD_DATA with reason "Invalid signature".
pymavlink's own check records a packet's timestamp *before* checking its signature,
so a forger could push a stream's timestamp into the future and have the genuine
packets rejected; :func:`enable` installs a check that verifies the signature first.
"""

from __future__ import annotations

import hashlib
import hmac
import os
import stat
import time

KEY_LEN = 32


class KeyError_(Exception):
    """A key file problem, phrased as one line."""


def load_key(path: str) -> bytes:
    try:
        st = os.stat(path)
    except OSError as exc:
        raise KeyError_(f"signing key {path}: {exc.strerror or exc}") from None
    if not stat.S_ISREG(st.st_mode):
        raise KeyError_(f"signing key {path}: not a regular file")
    if st.st_mode & 0o077:
        raise KeyError_(f"signing key {path}: readable by group or others "
                        f"(mode {stat.S_IMODE(st.st_mode):o}); chmod 600 it")
    try:
        with open(path, "rb") as fh:
            data = fh.read(4097)
    except OSError as exc:
        raise KeyError_(f"signing key {path}: {exc.strerror or exc}") from None
    if len(data) == KEY_LEN:
        return data
    phrase = data.strip()
    if not phrase:
        raise KeyError_(f"signing key {path}: empty")
    return hashlib.sha256(phrase).digest()


def _check_signature_first(mav, msgbuf, src_system, src_component) -> bool:
    """pymavlink's check with the order fixed: signature, then timestamp bookkeeping."""
    signing = mav.signing
    h = hashlib.sha256()
    h.update(signing.secret_key)
    h.update(msgbuf[:-6])
    if not hmac.compare_digest(h.digest()[:6], bytes(msgbuf[-6:])):
        return False
    tlow, thigh = mav.mav_sign_unpacker.unpack(msgbuf[-12:-6])
    timestamp = tlow + (thigh << 32)
    key = (msgbuf[-13], src_system, src_component)
    last = signing.stream_timestamps.get(key)
    if last is not None and timestamp <= last:
        return False  # replayed or reordered
    if last is None and timestamp + 6000 * 1000 < signing.timestamp:
        return False  # a "new" stream more than a minute old: a replay
    signing.stream_timestamps[key] = timestamp
    signing.timestamp = max(signing.timestamp, timestamp)
    return True


_EPOCH_2015 = 1420070400  # MAVLink 2 signing timestamps count 10 µs units from 2015


def enable(conn, key: bytes, link_id: int = 0) -> None:
    """Sign everything sent on ``conn`` (anything with a pymavlink ``MAVLink`` as ``mav``:
    a ``mavfile`` or a :class:`bridge.daemon.link.Link`) and accept only packets signed with
    ``key``. Without ``conn.setup_signing`` (a Link), sets what ``mavfile.setup_signing``
    sets, on ``conn.mav`` directly."""
    mav = conn.mav
    if hasattr(conn, "setup_signing"):
        conn.setup_signing(key, sign_outgoing=True, allow_unsigned_callback=None,
                           link_id=link_id)
    else:
        sig = mav.signing
        sig.secret_key = key
        sig.sign_outgoing = True
        sig.allow_unsigned_callback = None
        sig.link_id = link_id
        sig.timestamp = int((max(time.time(), _EPOCH_2015) - _EPOCH_2015) * 100 * 1000)
    mav.check_signature = lambda buf, s, c: _check_signature_first(mav, buf, s, c)
