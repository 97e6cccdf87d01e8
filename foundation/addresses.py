"""Link addresses: the one syntax every command and the companion take for a link.

Each transport has two spellings, the colon form of MAVProxy and pymavlink and the URL form of MAVSDK; a user may type
either wherever an address is asked for:

* ``tcp:HOST:PORT`` or ``tcpout://HOST:PORT`` (also ``tcp://``, ``tcpout:``): TCP client
  (ArduPilot SITL and the FC stub serve TCP 5760); reconnects when the server goes away.
* ``udpout:HOST:PORT`` or ``udpout://HOST:PORT``: UDP, sends to HOST:PORT from an ephemeral
  port and then replies to whoever talks back (the vehicle side of MAVSDK's
  ``udpin://0.0.0.0:14540``).
* ``udpin:HOST:PORT`` or ``udpin://HOST:PORT``: UDP, binds HOST:PORT (port 0: a free one) and
  replies to the last peer heard.
* ``serial:DEV:BAUD`` or ``serial://DEV:BAUD`` (so ``serial:///dev/ttyUSB0:921600``), or a bare
  device path (``/dev/ttyUSB0``, a pty): a serial port, 57600 baud when not given; DEV is an
  absolute path.

Refused with a :class:`LinkError` that says what to type instead: ``udp:`` (MAVSDK's ``udp://``
listens, MAVProxy's ``--out udp:`` sends: say ``udpin`` or ``udpout``), ``tcpin:`` (the companion is a TCP
client), IPv6 hosts, a missing or out-of-range port or baud, whitespace, a relative device path.

:func:`mavsdk_url` turns either form into the URL MAVSDK takes, for the mission client and the
example scripts. ``companion.links`` opens a :class:`LinkAddress` as a transport.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

from foundation.errors import MorphoGearError

DEFAULT_SERIAL_BAUD = 57600
_SCHEMES = {"tcp": "tcp", "tcpout": "tcp", "udpin": "udpin", "udpout": "udpout", "serial": "serial"}
_URL_SCHEME = {"tcp": "tcpout", "udpin": "udpin", "udpout": "udpout"}
_HOST_RE = re.compile(r"[A-Za-z0-9]([A-Za-z0-9.-]*[A-Za-z0-9])?")
_FORMS = "tcp:HOST:PORT, tcpout://HOST:PORT, udpin[://]HOST:PORT, udpout[://]HOST:PORT, serial[://]DEV[:BAUD] or /dev/..."


class LinkError(MorphoGearError):
    """A link's address is malformed, or the link cannot be opened, read or written."""


@dataclass(frozen=True)
class LinkAddress:
    """A parsed link address: ``kind`` is ``tcp``, ``udpin``, ``udpout``, ``serial`` (or
    ``socket`` for a :class:`SocketLink`, which has no address string)."""

    kind: str
    host: str = ""
    port: int = 0
    device: str = ""
    baud: int = 0

    def __str__(self) -> str:
        """The colon form (``tcp:127.0.0.1:5760``, ``serial:/dev/ttyUSB0:57600``)."""
        if self.kind == "serial":
            return f"serial:{self.device}:{self.baud}"
        if self.kind == "socket":
            return f"socket:{self.host}"
        return f"{self.kind}:{self.host}:{self.port}"

    @property
    def url(self) -> str:
        """The URL form MAVSDK takes (``tcpout://127.0.0.1:5760``, ``serial:///dev/ttyUSB0:57600``).

        Raises:
            LinkError: a ``socket`` address, which has no URL.
        """
        if self.kind == "serial":
            return f"serial://{self.device}:{self.baud}"
        if self.kind not in _URL_SCHEME:
            raise LinkError(f"{self}: has no URL form")
        return f"{_URL_SCHEME[self.kind]}://{self.host}:{self.port}"


def parse_address(address: str) -> LinkAddress:
    """Parse a link address in either form (see the module docstring).

    Raises:
        LinkError: the scheme is unknown or ambiguous, the host, port, device or baud is
            missing, malformed or out of range; the message names the forms accepted.
    """
    if not isinstance(address, str) or not address:
        raise LinkError(f"empty link address {address!r}: expected {_FORMS}")
    if address != address.strip() or any(ch.isspace() for ch in address):
        raise LinkError(f"link address {address!r} contains whitespace")
    if address.startswith("/"):
        return _serial(address, address)
    scheme, sep, rest = address.partition(":")
    if not sep:
        raise LinkError(f"link address {address!r}: expected SCHEME:..., one of {_FORMS}")
    scheme = scheme.lower()
    url = rest.startswith("//")
    if url:
        rest = rest[2:]
    if scheme in ("udp", "udpbcast"):
        raise LinkError(f"link address {address!r}: '{scheme}' is ambiguous (MAVSDK's udp:// listens, "
                        "MAVProxy's --out udp: sends): say udpin:HOST:PORT to bind HOST:PORT and "
                        "answer whoever talks, or udpout:HOST:PORT to send to HOST:PORT")
    if scheme == "tcpin":
        raise LinkError(f"link address {address!r}: the companion does not serve TCP; it connects "
                        "to a TCP server: tcp:HOST:PORT or tcpout://HOST:PORT")
    if scheme not in _SCHEMES:
        raise LinkError(f"link address {address!r}: unknown scheme {scheme!r}; expected {_FORMS}")
    kind = _SCHEMES[scheme]
    if kind == "serial":
        return _serial(address, rest)
    if rest.startswith("["):
        raise LinkError(f"link address {address!r}: IPv6 hosts are not supported (IPv4 or a host name)")
    host, sep, port_s = rest.rpartition(":")
    if not sep or not host:
        raise LinkError(f"link address {address!r}: expected {scheme}{'://' if url else ':'}HOST:PORT")
    if not _HOST_RE.fullmatch(host):
        raise LinkError(f"link address {address!r}: {host!r} is not a host name or an IPv4 address")
    if not port_s.isdigit():
        raise LinkError(f"link address {address!r}: port {port_s!r} is not a number")
    port = int(port_s)
    lowest = 0 if kind == "udpin" else 1          # udpin:HOST:0 binds a free port
    if not lowest <= port < 65536:
        raise LinkError(f"link address {address!r}: port {port} outside {lowest}..65535")
    return LinkAddress(kind=kind, host=host, port=port)


def mavsdk_url(address: str) -> str:
    """The MAVSDK connection URL of a link address in either form (``udpin:0.0.0.0:14540`` or
    ``udpin://0.0.0.0:14540``, ``tcp:H:P`` or ``tcpout://H:P``, ``serial:/dev/ttyUSB0:57600``),
    checked by the companion's own address parser; ``tcpin:H:P`` / ``tcpin://H:P`` (MAVSDK
    serves TCP) passes too.

    Raises:
        LinkError: a malformed or ambiguous address, with what to type instead.
    """
    scheme, sep, rest = address.partition(":")
    if sep and scheme.lower() == "tcpin":
        a = parse_address("tcp:" + rest.removeprefix("//"))
        return f"tcpin://{a.host}:{a.port}"
    try:
        return parse_address(address).url
    except LinkError as exc:
        raise LinkError(f"{exc} (MAVSDK also takes tcpin://HOST:PORT to serve TCP)") from None


def _serial(address: str, rest: str) -> LinkAddress:
    device, baud = rest, DEFAULT_SERIAL_BAUD
    head, sep, tail = rest.rpartition(":")
    if sep and head:
        if not tail.isdigit():
            raise LinkError(f"link address {address!r}: baud {tail!r} is not a number")
        device, baud = head, int(tail)
    if not device.startswith("/") or device.startswith("//"):
        raise LinkError(f"link address {address!r}: the serial device must be an absolute path "
                        "(serial:/dev/ttyUSB0:57600 or serial:///dev/ttyUSB0:57600)")
    if baud <= 0:
        raise LinkError(f"link address {address!r}: baud must be positive, got {baud}")
    return LinkAddress(kind="serial", device=device, baud=baud)
