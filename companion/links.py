"""Byte transports chosen by their address: the same companion talks TCP, UDP or serial.

An address string decides the transport (no ``if sim:`` anywhere). The address syntax (both
spellings of each transport, and what is refused) is :mod:`foundation.addresses`'s; its
parser's :class:`LinkError` is the links' error too.

Every link is non-blocking and exposes ``fileno()`` so that one selector can wait on all of
them; :meth:`Link.read` returns the bytes available now (``b""`` if none), :meth:`Link.write`
sends one whole frame or raises :class:`LinkError`. Stream links (TCP, serial) keep what the
kernel does not take in a bounded backlog, sent when the descriptor is writable; a frame that
does not fit is refused with :class:`LinkBusy`, never queued without bound. A datagram link
(UDP) returns one datagram per read (:attr:`Link.datagram`), and counts what the kernel dropped
because the socket was not read fast enough (:attr:`UdpLink.kernel_drops`, Linux).

Five small transports (TCP, two UDP, serial, a wrapped socket) share the Link interface.
"""

from __future__ import annotations

import errno
import ipaddress
import logging
import os
import socket
import struct
import sys

from foundation.addresses import (  # noqa: F401 (re-exported: the companion's address API)
    DEFAULT_SERIAL_BAUD,
    LinkAddress,
    LinkError,
    mavsdk_url,
    parse_address,
)

log = logging.getLogger(__name__)

_READ_SIZE = 65536
MAX_TCP_BACKLOG_BYTES = 256 << 10
SERIAL_BACKLOG_S = 0.5           # a serial backlog holds at most this much wire time
MIN_SERIAL_BACKLOG_BYTES = 4096
_MAX_REFUSED_PER_READ = 256      # refused (non-loopback) datagrams skipped per read() call
# Linux: recvmsg() then carries the socket's count of datagrams dropped for a full buffer
SO_RXQ_OVFL = getattr(socket, "SO_RXQ_OVFL", 40 if sys.platform.startswith("linux") else None)
_OVFL_ANC_BYTES = socket.CMSG_SPACE(4)



class LinkClosed(LinkError):
    """The peer closed the connection (TCP) or the device went away (serial)."""


class LinkBusy(LinkError):
    """A frame not sent because the link's backlog (or the kernel's send buffer) is full."""


class Link:
    """A non-blocking byte link; subclasses implement one transport."""

    address: LinkAddress
    datagram = False       # True: read() returns whole datagrams (frames never span two)

    def fileno(self) -> int:
        raise NotImplementedError

    def read(self, max_bytes: int = _READ_SIZE) -> bytes:
        """Bytes available now (``b""`` when none), at most ``max_bytes`` of a stream (a
        datagram link returns one whole datagram). Raises :class:`LinkClosed`/:class:`LinkError`."""
        raise NotImplementedError

    def write(self, data: bytes) -> None:
        """Send one frame. Raises :class:`LinkBusy` (backlog full) or :class:`LinkError` if it
        cannot be sent whole."""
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

    def begin_reopen(self) -> bool:
        """Start re-establishing a dropped connection without blocking: True when done at once,
        False while it is in progress (wait until :meth:`fileno` is writable, then call
        :meth:`finish_reopen`). This default reopens at once (:meth:`reopen` with no wait).
        Raises :class:`LinkError`."""
        self.reopen(0.0)
        return True

    def finish_reopen(self) -> None:
        """Complete what :meth:`begin_reopen` started. Raises :class:`LinkError` if it failed."""

    def close(self) -> None:
        raise NotImplementedError

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.address})"


class _StreamLink(Link):
    """A byte stream with a bounded send backlog (what the kernel did not take yet)."""

    max_backlog_bytes = MAX_TCP_BACKLOG_BYTES

    def _init_backlog(self) -> None:
        self._out = bytearray()

    def _send_now(self, data) -> int:
        """Write what the descriptor takes now; the number of bytes sent. Raises OSError."""
        raise NotImplementedError

    def _send_failed(self, exc: OSError) -> LinkError:
        self.close()
        return LinkClosed(f"{self.address}: send failed: {exc}")

    def write(self, data: bytes) -> None:
        if not self.can_send:
            raise LinkClosed(f"{self.address}: not connected")
        if self._out:
            if len(self._out) + len(data) > self.max_backlog_bytes:
                raise LinkBusy(f"{self.address}: send backlog over {self.max_backlog_bytes} bytes; "
                               "frame dropped")
            self._out += data
            return
        try:
            sent = self._send_now(data)
        except (BlockingIOError, InterruptedError):
            sent = 0
        except OSError as exc:
            raise self._send_failed(exc) from exc
        if sent < len(data):
            self._out += data[sent:]

    @property
    def wants_write(self) -> bool:
        return bool(self._out)

    @property
    def backlog_bytes(self) -> int:
        """Bytes waiting for the descriptor to take them."""
        return len(self._out)

    def flush(self) -> None:
        if not self.can_send or not self._out:
            return
        try:
            sent = self._send_now(self._out)
        except (BlockingIOError, InterruptedError):
            return
        except OSError as exc:
            raise self._send_failed(exc) from exc
        del self._out[:sent]


class TcpClientLink(_StreamLink):
    """TCP client; ``reopen()`` reconnects after the server closed the connection."""

    def __init__(self, address: LinkAddress, connect_timeout_s: float = 2.0, connect: bool = True):
        self.address = address
        self._timeout_s = connect_timeout_s
        self._sock: socket.socket | None = None
        self._connecting: socket.socket | None = None
        self._init_backlog()
        if connect:
            self.reopen()

    def begin_reopen(self) -> bool:
        """Start connecting without blocking the caller (a name other than an IPv4 address is
        resolved first, which may wait for DNS). Raises LinkError."""
        self.close()
        try:
            addr = socket.getaddrinfo(self.address.host, self.address.port, socket.AF_INET,
                                      socket.SOCK_STREAM)[0][4]
        except OSError as exc:
            raise LinkError(f"{self.address}: cannot resolve: {exc}") from exc
        sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        sock.setblocking(False)
        err = sock.connect_ex(addr)
        if err == 0:
            self._connected(sock)
            return True
        if err in (errno.EINPROGRESS, errno.EWOULDBLOCK, errno.EAGAIN):
            self._connecting = sock
            return False
        sock.close()
        raise LinkError(f"{self.address}: cannot connect: {os.strerror(err)}")

    def finish_reopen(self) -> None:
        sock, self._connecting = self._connecting, None
        if sock is None:
            return
        err = sock.getsockopt(socket.SOL_SOCKET, socket.SO_ERROR)
        if err:
            sock.close()
            raise LinkError(f"{self.address}: cannot connect: {os.strerror(err)}")
        self._connected(sock)

    def _connected(self, sock: socket.socket) -> None:
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        sock.setblocking(False)
        self._sock = sock

    def reopen(self, timeout_s: float | None = None) -> None:
        """(Re)connect, waiting at most ``timeout_s`` (default: the constructor's). Raises LinkError."""
        self.close()
        try:
            sock = socket.create_connection((self.address.host, self.address.port),
                                            timeout=self._timeout_s if timeout_s is None else timeout_s)
        except OSError as exc:
            raise LinkError(f"{self.address}: cannot connect: {exc}") from exc
        self._connected(sock)

    def fileno(self) -> int:
        if self._sock is not None:
            return self._sock.fileno()
        return self._connecting.fileno() if self._connecting is not None else -1

    @property
    def can_send(self) -> bool:
        return self._sock is not None

    def _send_now(self, data) -> int:
        return self._sock.send(data)

    def read(self, max_bytes: int = _READ_SIZE) -> bytes:
        if self._sock is None:
            raise LinkClosed(f"{self.address}: not connected")
        try:
            data = self._sock.recv(max_bytes)
        except (BlockingIOError, InterruptedError):
            return b""
        except OSError as exc:
            self.close()
            raise LinkClosed(f"{self.address}: {exc}") from exc
        if not data:
            self.close()
            raise LinkClosed(f"{self.address}: closed by peer")
        return data

    def close(self) -> None:
        self._out.clear()
        if self._connecting is not None:
            self._connecting.close()
            self._connecting = None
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

    On Linux :attr:`kernel_drops` is the number of datagrams the kernel dropped because the
    socket's receive buffer was full (``SO_RXQ_OVFL``: the kernel hands its count over with the
    next datagram it queues after the drops), e.g. while the router did not read this endpoint (over its rate budget).
    """

    datagram = True

    def __init__(self, address: LinkAddress, loopback_only: bool = False):
        self.address = address
        self.loopback_only = loopback_only
        self.refused_datagrams = 0
        self.kernel_drops = 0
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
        self._ovfl = False
        if SO_RXQ_OVFL is not None:
            try:
                self._sock.setsockopt(socket.SOL_SOCKET, SO_RXQ_OVFL, 1)
                self._ovfl = True
            except OSError:
                pass

    @property
    def local_port(self) -> int:
        """The port this link's socket is bound to (useful with port 0 in tests)."""
        return self._sock.getsockname()[1]

    def fileno(self) -> int:
        return self._sock.fileno()

    @property
    def can_send(self) -> bool:
        return self.peer is not None

    def _recv(self):
        if not self._ovfl:
            return self._sock.recvfrom(_READ_SIZE)
        data, anc, _flags, addr = self._sock.recvmsg(_READ_SIZE, _OVFL_ANC_BYTES)
        for level, kind, value in anc:
            if level == socket.SOL_SOCKET and kind == SO_RXQ_OVFL and len(value) >= 4:
                self.kernel_drops = struct.unpack("=I", value[:4])[0]
        return data, addr

    def read(self, max_bytes: int = _READ_SIZE) -> bytes:
        for _ in range(_MAX_REFUSED_PER_READ):   # bounded: a flood cannot hold the loop here
            try:
                data, addr = self._recv()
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
        except BlockingIOError:
            raise LinkBusy(f"{self.address}: datagram not sent (socket buffer full)") from None
        except ConnectionRefusedError:
            # nobody listening (an earlier datagram's ICMP): UDP semantics, the datagram is lost
            raise LinkError(f"{self.address}: datagram not sent (no listener)") from None
        except OSError as exc:
            raise LinkError(f"{self.address}: send failed: {exc}") from exc

    def close(self) -> None:
        self._sock.close()


class SerialLink(_StreamLink):
    """A serial port or pty, opened raw and non-blocking with pyserial. Its send backlog holds
    at most :data:`SERIAL_BACKLOG_S` of wire time at the port's baud rate."""

    def __init__(self, address: LinkAddress, connect: bool = True):
        self.address = address
        self._port = None
        self.max_backlog_bytes = max(MIN_SERIAL_BACKLOG_BYTES, int(address.baud / 10 * SERIAL_BACKLOG_S))
        self._init_backlog()
        if connect:
            self.reopen()

    def reopen(self, timeout_s: float | None = None) -> None:
        import serial

        self.close()
        try:
            self._port = serial.Serial(self.address.device, self.address.baud, timeout=0,
                                       write_timeout=0)
        except (serial.SerialException, OSError) as exc:
            raise LinkError(f"{self.address}: cannot open: {exc}") from exc

    def fileno(self) -> int:
        return self._port.fileno() if self._port else -1

    @property
    def can_send(self) -> bool:
        return self._port is not None

    def _send_now(self, data) -> int:
        return os.write(self._port.fileno(), data)      # the descriptor is O_NONBLOCK

    def read(self, max_bytes: int = _READ_SIZE) -> bytes:
        if self._port is None:
            raise LinkClosed(f"{self.address}: not open")
        try:
            return os.read(self._port.fileno(), max_bytes)
        except BlockingIOError:
            return b""
        except OSError as exc:
            if exc.errno == errno.EAGAIN:
                return b""
            self.close()
            raise LinkClosed(f"{self.address}: {exc}") from exc

    def close(self) -> None:
        self._out.clear()
        if self._port is not None:
            try:
                self._port.close()
            finally:
                self._port = None


class SocketLink(_StreamLink):
    """A link over a socket already connected, e.g. one end of ``socket.socketpair()``: a
    stream socket gets stream semantics and a backlog, a datagram socket one datagram per read.
    For in-process peers (tests, a runner on a simulated clock); it cannot be reopened.

    Args:
        sock: the connected socket (set non-blocking here; closed by :meth:`close`).
        name: what ``str(link.address)`` says (``socket:NAME``).
    """

    def __init__(self, sock: socket.socket, name: str = "pair"):
        self.address = LinkAddress(kind="socket", host=name)
        self.datagram = sock.type == socket.SOCK_DGRAM
        sock.setblocking(False)
        self._sock: socket.socket | None = sock
        self._init_backlog()

    def fileno(self) -> int:
        return self._sock.fileno() if self._sock else -1

    @property
    def can_send(self) -> bool:
        return self._sock is not None

    def _send_now(self, data) -> int:
        return self._sock.send(data)

    def write(self, data: bytes) -> None:
        if not self.datagram:
            return super().write(data)
        if self._sock is None:
            raise LinkClosed(f"{self.address}: closed")
        try:
            self._sock.send(data)
        except BlockingIOError:
            raise LinkBusy(f"{self.address}: datagram not sent (socket buffer full)") from None
        except OSError as exc:
            raise LinkError(f"{self.address}: send failed: {exc}") from exc

    def read(self, max_bytes: int = _READ_SIZE) -> bytes:
        if self._sock is None:
            raise LinkClosed(f"{self.address}: closed")
        try:
            data = self._sock.recv(_READ_SIZE if self.datagram else max_bytes)
        except (BlockingIOError, InterruptedError):
            return b""
        except OSError as exc:
            self.close()
            raise LinkClosed(f"{self.address}: {exc}") from exc
        if not data and not self.datagram:
            self.close()
            raise LinkClosed(f"{self.address}: closed by peer")
        return data

    def close(self) -> None:
        self._out.clear()
        if self._sock is not None:
            try:
                self._sock.close()
            finally:
                self._sock = None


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
    if addr.kind == "serial":
        return SerialLink(addr, connect=connect)
    raise LinkError(f"{addr}: no transport opens this address")
