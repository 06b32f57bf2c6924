"""Connection URLs of ``bridge --connect`` and ``plant --listen``, checked before a link opens.

pymavlink's ``mavlink_connection`` takes almost any string and fails late, with a
traceback (``udpout:127.0.0.1:99999``) or an unrelated message (``foo:bar``: "invalid
literal for int()"). :func:`parse` accepts the forms the project documents and says,
in one line, which forms exist when a string is none of them. ``tcpin:`` (listen for a
TCP client) is a form of the plant's ``--listen`` only: the bridge's own link does not
open it, so ``--connect`` neither accepts nor lists it. A MAVSDK-style URL
(``udp://HOST:PORT``, ``serial:///dev/ttyUSB0:57600``) is answered with its equivalent here.
"""

from __future__ import annotations

import importlib.util
import re
from dataclasses import dataclass

#: The accepted forms of ``--connect``, as shown in every error message.
FORMS = ("udpin:HOST:PORT, udpout:HOST:PORT, udp:HOST:PORT (= udpin), tcp:HOST:PORT, "
         "or a serial device DEVICE[,BAUD] such as /dev/ttyUSB0,57600 "
         "(serial needs pyserial, a dependency of vesselguide)")
#: ``--listen`` (the plant, pymavlink's link) also takes tcpin:
LISTEN_FORMS = FORMS.replace("tcp:HOST:PORT, ", "tcp:HOST:PORT, tcpin:HOST:PORT, ")

#: Forms that listen: port 0 asks the OS for a free port.
LISTENING = ("udpin", "udp", "tcpin")
NETWORK = ("udpin", "udpout", "udp", "tcp", "tcpin")
DEFAULT_BAUD = 115200
_SERIAL = re.compile(r"^(/dev/\S+|COM\d+)$", re.IGNORECASE)


class UrlError(ValueError):
    """A connection URL that is none of the accepted forms (one line for the user)."""


@dataclass(frozen=True)
class LinkUrl:
    kind: str                 # udpin, udpout, udp, tcp, tcpin or serial
    device: str               # what pymavlink opens: "udpout:HOST:PORT" or the device path
    host: str | None = None
    port: int | None = None
    baud: int | None = None   # serial only


_SCHEME = re.compile(r"^(?P<scheme>[a-z]+)://(?P<rest>.*)$", re.IGNORECASE)


def _url_hint(scheme: str, rest: str) -> str:
    """What to write here for a MAVSDK-style ``scheme://rest`` URL."""
    scheme = scheme.lower()
    if scheme == "serial":
        dev, _, baud = rest.rpartition(":") if rest.count(":") else (rest, "", "")
        return f"write {dev or rest}{',' + baud if baud else ''}"
    host, _, port = rest.rpartition(":")
    host = host or "0.0.0.0"
    if scheme in ("udp", "udpin"):
        return (f"write udpin:{host}:{port} (listen, as MAVSDK's {scheme}://) or "
                f"udpout:{host}:{port} (send to a vehicle or router listening there)")
    if scheme == "udpout":
        return f"write udpout:{host}:{port}"
    if scheme in ("tcp", "tcpout"):
        return f"write tcp:{host}:{port}"
    return "not a form of this command"


def parse(text: str, option: str = "--connect", *, tcp_listen: bool = False) -> LinkUrl:
    """Check ``text`` against the accepted forms; raise :class:`UrlError` if it is none.

    ``tcp_listen``: also accept ``tcpin:`` (the plant's ``--listen``; the bridge cannot
    open it)."""
    forms = LISTEN_FORMS if tcp_listen else FORMS

    def bad(why: str) -> UrlError:
        return UrlError(f"{option} {text!r}: cannot open link: {why}; accepted: {forms}")

    text = text.strip()
    m = _SCHEME.match(text)
    if m:
        raise bad(f"{m['scheme']}:// is MAVSDK's URL form: {_url_hint(m['scheme'], m['rest'])}")
    kind, sep, rest = text.partition(":")
    if sep and kind.lower() == "tcpin" and not tcp_listen:
        raise bad("the bridge connects to a TCP server (tcp:HOST:PORT, e.g. ArduPilot SITL's "
                  "tcp:127.0.0.1:5760) and does not listen for one")
    if sep and kind.lower() in NETWORK:
        kind = kind.lower()
        host, sep2, port_text = rest.rpartition(":")
        if not sep2 or not host:
            raise bad(f"{kind} needs HOST:PORT")
        if not port_text.isdigit():
            raise bad(f"port {port_text!r} is not a number")
        port = int(port_text)
        lowest = 0 if kind in LISTENING else 1
        if not lowest <= port <= 65535:
            raise bad(f"port {port} is outside {lowest}..65535")
        return LinkUrl(kind, f"{kind}:{host}:{port}", host, port)
    device, comma, baud_text = text.partition(",")
    if _SERIAL.match(device):
        baud = DEFAULT_BAUD
        if comma:
            if not baud_text.isdigit() or int(baud_text) <= 0:
                raise bad(f"baud rate {baud_text!r} is not a positive whole number")
            baud = int(baud_text)
        if importlib.util.find_spec("serial") is None:
            raise UrlError(f"{option} {text!r}: a serial device needs pyserial, which is not "
                           "installed (pip install pyserial)")
        return LinkUrl("serial", device, baud=baud)
    raise bad("not a connection URL")
