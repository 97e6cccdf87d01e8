"""Byte transports chosen by their address: the same companion talks TCP, UDP or serial.

An address string decides the transport (no ``if sim:`` anywhere):

* ``tcp:HOST:PORT``      TCP client (ArduPilot SITL and the FC stub serve TCP 5760);
  reconnects when the server goes away.
* ``udpout:HOST:PORT``   UDP, sends to HOST:PORT from an ephemeral port and then replies to
  whoever talks back (the vehicle side of MAVSDK's ``udpin://0.0.0.0:14540``).
* ``udpin:HOST:PORT``    UDP, binds HOST:PORT and replies to the last peer heard.
* ``serial:/dev/ttyX:BAUD`` or a bare device path (``/dev/ttyUSB0``, a pty): a serial port
  (57600 baud when not given).

Every link is non-blocking and exposes ``fileno()`` so that one selector can wait on all of
them; :meth:`Link.read` returns the bytes available now (``b""`` if none), :meth:`Link.write`
sends one whole frame or raises :class:`LinkError`.
"""

from __future__ import annotations

import errno
import ipaddress
import logging
import os
import socket
from dataclasses import dataclass

from foundation.errors import MorphoGearError

log = logging.getLogger(__name__)

DEFAULT_SERIAL_BAUD = 57600
_READ_SIZE = 65536
MAX_TCP_BACKLOG_BYTES = 1 << 20
_MAX_REFUSED_PER_READ = 256     # refused (non-loopback) datagrams skipped per read() call


class LinkError(MorphoGearError):
    """A link's address is malformed, or the link cannot be opened, read or written."""


class LinkClosed(LinkError):
    """The peer closed the connection (TCP) or the device went away (serial)."""


@dataclass(frozen=True)
class LinkAddress:
    """A parsed link address: ``kind`` is ``tcp``, ``udpin``, ``udpout`` or ``serial``."""

    kind: str
    host: str = ""
    port: int = 0
    device: str = ""
    baud: int = 0

    def __str__(self) -> str:
        if self.kind == "serial":
            return f"serial:{self.device}:{self.baud}"
        return f"{self.kind}:{self.host}:{self.port}"


def parse_address(address: str) -> LinkAddress:
    """Parse a link address (see the module docstring for the forms).

    Raises:
        LinkError: the scheme is unknown, the port or baud is not a number or out of range.
    """
    if not isinstance(address, str) or not address:
        raise LinkError(f"empty link address {address!r}")
    if address.startswith("/"):
        return _serial(address, address)
    scheme, sep, rest = address.partition(":")
    if not sep:
        raise LinkError(f"link address {address!r}: expected SCHEME:..., e.g. tcp:127.0.0.1:5760")
    scheme = scheme.lower()
    rest = rest.removeprefix("//")
    if scheme == "serial":
        return _serial(address, rest)
    if scheme not in ("tcp", "udpin", "udpout"):
        raise LinkError(f"link address {address!r}: unknown scheme {scheme!r} "
                        "(tcp, udpin, udpout, serial or a device path)")
    host, sep, port_s = rest.rpartition(":")
    if not sep or not host:
        raise LinkError(f"link address {address!r}: expected {scheme}:HOST:PORT")
    try:
        port = int(port_s)
    except ValueError:
        raise LinkError(f"link address {address!r}: port {port_s!r} is not a number") from None
    if not 0 < port < 65536:
        raise LinkError(f"link address {address!r}: port {port} outside 1..65535")
    return LinkAddress(kind=scheme, host=host, port=port)


def _serial(address: str, rest: str) -> LinkAddress:
    device, baud = rest, DEFAULT_SERIAL_BAUD
    head, sep, tail = rest.rpartition(":")
    if sep and head:
        try:
            device, baud = head, int(tail)
        except ValueError:
            raise LinkError(f"link address {address!r}: baud {tail!r} is not a number") from None
    if not device.startswith("/"):
        raise LinkError(f"link address {address!r}: serial device must be an absolute path")
    if baud <= 0:
        raise LinkError(f"link address {address!r}: baud must be positive, got {baud}")
    return LinkAddress(kind="serial", device=device, baud=baud)


class Link:
    """A non-blocking byte link; subclasses implement one transport."""

    address: LinkAddress

    def fileno(self) -> int:
        raise NotImplementedError

    def read(self) -> bytes:
        """Bytes available now (``b""`` when none). Raises :class:`LinkClosed`/:class:`LinkError`."""
        raise NotImplementedError

    def write(self, data: bytes) -> None:
        """Send one frame. Raises :class:`LinkError` if it cannot be sent whole."""
        raise NotImplementedError

    @property
    def can_send(self) -> bool:
        """False while a UDP link has no peer yet or a TCP link is disconnected."""
        return True

    @property
    def wants_write(self) -> bool:
        """True while bytes wait in a send backlog (TCP): the loop should wait for writability."""
        return False

    def flush(self) -> None:
        """Send what the backlog holds, as far as the socket takes it. Raises :class:`LinkClosed`."""

    def reopen(self, timeout_s: float | None = None) -> None:
        """Re-establish a dropped connection (TCP, serial). Raises :class:`LinkError`."""
        raise LinkError(f"{self.address}: cannot be reopened")

    def close(self) -> None:
        raise NotImplementedError

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.address})"


class TcpClientLink(Link):
    """TCP client; ``reopen()`` reconnects after the server closed the connection."""

    def __init__(self, address: LinkAddress, connect_timeout_s: float = 2.0, connect: bool = True):
        self.address = address
        self._timeout_s = connect_timeout_s
        self._sock: socket.socket | None = None
        self._out = bytearray()
        if connect:
            self.reopen()

    def reopen(self, timeout_s: float | None = None) -> None:
        """(Re)connect, waiting at most ``timeout_s`` (default: the constructor's). Raises LinkError."""
        self.close()
        try:
            sock = socket.create_connection((self.address.host, self.address.port),
                                            timeout=self._timeout_s if timeout_s is None else timeout_s)
        except OSError as exc:
            raise LinkError(f"{self.address}: cannot connect: {exc}") from exc
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        sock.setblocking(False)
        self._sock = sock

    def fileno(self) -> int:
        return self._sock.fileno() if self._sock else -1

    @property
    def can_send(self) -> bool:
        return self._sock is not None

    def read(self) -> bytes:
        if self._sock is None:
            raise LinkClosed(f"{self.address}: not connected")
        try:
            data = self._sock.recv(_READ_SIZE)
        except (BlockingIOError, InterruptedError):
            return b""
        except OSError as exc:
            self.close()
            raise LinkClosed(f"{self.address}: {exc}") from exc
        if not data:
            self.close()
            raise LinkClosed(f"{self.address}: closed by peer")
        return data

    def write(self, data: bytes) -> None:
        if self._sock is None:
            raise LinkClosed(f"{self.address}: not connected")
        if self._out:
            if len(self._out) + len(data) > MAX_TCP_BACKLOG_BYTES:
                raise LinkError(f"{self.address}: send backlog over {MAX_TCP_BACKLOG_BYTES} bytes; "
                                "frame dropped")
            self._out += data
            return
        try:
            sent = self._sock.send(data)
        except (BlockingIOError, InterruptedError):
            sent = 0
        except OSError as exc:
            self.close()
            raise LinkClosed(f"{self.address}: send failed: {exc}") from exc
        if sent < len(data):
            self._out += data[sent:]

    @property
    def wants_write(self) -> bool:
        return bool(self._out)

    def flush(self) -> None:
        if self._sock is None or not self._out:
            return
        try:
            sent = self._sock.send(self._out)
        except (BlockingIOError, InterruptedError):
            return
        except OSError as exc:
            self.close()
            raise LinkClosed(f"{self.address}: send failed: {exc}") from exc
        del self._out[:sent]

    def close(self) -> None:
        self._out.clear()
        if self._sock is not None:
            try:
                self._sock.close()
            finally:
                self._sock = None


class UdpLink(Link):
    """UDP either way: ``udpout`` starts by sending to the address, ``udpin`` binds it.

    Both reply to the last peer heard from (mavlink-router's behaviour for a UDP server), so a
    ``udpout`` link also works when the peer answers from another port.

    With ``loopback_only=True`` datagrams from peers outside 127.0.0.0/8 are dropped and
    counted (:attr:`refused_datagrams`); they never become the reply peer. A ``udpout`` address
    that is not loopback is then refused at once (LinkError).
    """

    def __init__(self, address: LinkAddress, loopback_only: bool = False):
        self.address = address
        self.loopback_only = loopback_only
        self.refused_datagrams = 0
        if loopback_only and address.kind == "udpout" and not _is_loopback(address.host):
            raise LinkError(f"{address}: not a loopback address, and this endpoint accepts "
                            "loopback peers only")
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            if address.kind == "udpin":
                self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
                self._sock.bind((address.host, address.port))
                self.peer: tuple[str, int] | None = None
            else:
                self._sock.bind(("0.0.0.0" if address.host not in ("127.0.0.1", "localhost")
                                 else "127.0.0.1", 0))
                self.peer = (address.host, address.port)
        except OSError as exc:
            self._sock.close()
            raise LinkError(f"{address}: cannot bind: {exc}") from exc
        self._sock.setblocking(False)

    @property
    def local_port(self) -> int:
        """The port this link's socket is bound to (useful with port 0 in tests)."""
        return self._sock.getsockname()[1]

    def fileno(self) -> int:
        return self._sock.fileno()

    @property
    def can_send(self) -> bool:
        return self.peer is not None

    def read(self) -> bytes:
        for _ in range(_MAX_REFUSED_PER_READ):   # bounded: a flood cannot hold the loop here
            try:
                data, addr = self._sock.recvfrom(_READ_SIZE)
            except (BlockingIOError, InterruptedError):
                return b""
            except ConnectionRefusedError:
                # ICMP port unreachable from an earlier send: nobody listens yet; not fatal.
                return b""
            except OSError as exc:
                raise LinkError(f"{self.address}: {exc}") from exc
            if not self.loopback_only or _is_loopback(addr[0]):
                self.peer = addr
                return data
            self.refused_datagrams += 1      # and read the next datagram, if any
            if self.refused_datagrams == 1 or self.refused_datagrams % 1000 == 0:
                log.warning("%s: refused %d datagram(s) from non-loopback peer(s), last %s:%d",
                            self.address, self.refused_datagrams, addr[0], addr[1])
        return b""

    def write(self, data: bytes) -> None:
        if self.peer is None:
            raise LinkError(f"{self.address}: no peer heard yet")
        try:
            self._sock.sendto(data, self.peer)
        except (BlockingIOError, ConnectionRefusedError):
            # Full socket buffer or nobody listening: UDP semantics, the datagram is lost.
            raise LinkError(f"{self.address}: datagram not sent (no listener or buffer full)") from None
        except OSError as exc:
            raise LinkError(f"{self.address}: send failed: {exc}") from exc

    def close(self) -> None:
        self._sock.close()


class SerialLink(Link):
    """A serial port or pty, opened raw and non-blocking with pyserial."""

    def __init__(self, address: LinkAddress, connect: bool = True):
        self.address = address
        self._port = None
        if connect:
            self.reopen()

    def reopen(self, timeout_s: float | None = None) -> None:
        import serial

        self.close()
        try:
            self._port = serial.Serial(self.address.device, self.address.baud, timeout=0,
                                       write_timeout=1.0)
        except (serial.SerialException, OSError) as exc:
            raise LinkError(f"{self.address}: cannot open: {exc}") from exc

    def fileno(self) -> int:
        return self._port.fileno() if self._port else -1

    @property
    def can_send(self) -> bool:
        return self._port is not None

    def read(self) -> bytes:
        if self._port is None:
            raise LinkClosed(f"{self.address}: not open")
        try:
            return os.read(self._port.fileno(), _READ_SIZE)
        except BlockingIOError:
            return b""
        except OSError as exc:
            if exc.errno == errno.EAGAIN:
                return b""
            self.close()
            raise LinkClosed(f"{self.address}: {exc}") from exc

    def write(self, data: bytes) -> None:
        if self._port is None:
            raise LinkClosed(f"{self.address}: not open")
        try:
            self._port.write(data)
        except Exception as exc:  # pyserial raises SerialException/SerialTimeoutException
            raise LinkError(f"{self.address}: write failed: {exc}") from exc

    def close(self) -> None:
        if self._port is not None:
            try:
                self._port.close()
            finally:
                self._port = None


def _is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def open_link(address: str | LinkAddress, connect: bool = True, loopback_only: bool = False) -> Link:
    """Open the transport an address names (``connect=False``: TCP and serial links are created
    closed, for a caller that calls ``reopen()`` later; UDP sockets are always bound).
    ``loopback_only``: a UDP link accepts loopback peers only (see :class:`UdpLink`).

    Raises:
        LinkError: malformed address, or the transport cannot be opened.
    """
    addr = parse_address(address) if isinstance(address, str) else address
    if addr.kind == "tcp":
        return TcpClientLink(addr, connect=connect)
    if addr.kind in ("udpin", "udpout"):
        return UdpLink(addr, loopback_only=loopback_only)
    return SerialLink(addr, connect=connect)
