"""In-process MAVLink links for the lockstep runner: socket pairs instead of ports.

The companion's router is given :class:`PipeLink` endpoints (one end of a
``socket.socketpair``): real file descriptors, so its selector loop runs unchanged, and every
message crosses as MAVLink bytes, framed, parsed and routed as on the robot. The other ends are
held by the simulated world: the FC stub (:class:`FcPipe`, its firmware's own link framing), the
mocap and the experiment's client (:class:`MavPeer`). Nothing is lost or reordered; a socket
pair's buffer is drained every control period.
"""

from __future__ import annotations

import socket

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from companion.links import Link, LinkAddress, LinkClosed, LinkError
from companion.mavparse import ResyncParser
from mav_sim_stub.fc.server import Link as FcLink

_READ_SIZE = 1 << 16
MAX_BACKLOG_BYTES = 1 << 20


def socket_pair() -> tuple[socket.socket, socket.socket]:
    a, b = socket.socketpair(socket.AF_UNIX, socket.SOCK_STREAM)
    for s in (a, b):
        s.setblocking(False)
        s.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 1 << 20)
        s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
    return a, b


class PipeLink(Link):
    """The companion's end of a socket pair, as a router endpoint link."""

    def __init__(self, name: str, sock: socket.socket):
        self.address = LinkAddress(kind="pipe", host=name)
        self._sock: socket.socket | None = sock
        self._out = bytearray()

    def fileno(self) -> int:
        return self._sock.fileno() if self._sock is not None else -1

    def read(self) -> bytes:
        if self._sock is None:
            raise LinkClosed(f"{self.address}: closed")
        try:
            data = self._sock.recv(_READ_SIZE)
        except (BlockingIOError, InterruptedError):
            return b""
        if not data:
            raise LinkClosed(f"{self.address}: closed by peer")
        return data

    def write(self, data: bytes) -> None:
        if self._sock is None:
            raise LinkClosed(f"{self.address}: closed")
        if self._out:
            if len(self._out) + len(data) > MAX_BACKLOG_BYTES:
                raise LinkError(f"{self.address}: backlog over {MAX_BACKLOG_BYTES} bytes; frame dropped")
            self._out += data
            return
        try:
            sent = self._sock.send(data)
        except (BlockingIOError, InterruptedError):
            sent = 0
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
        del self._out[:sent]

    def close(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None


def _drain(sock: socket.socket) -> bytes:
    chunks = []
    while True:
        try:
            data = sock.recv(_READ_SIZE)
        except (BlockingIOError, InterruptedError):
            break
        if not data:
            break
        chunks.append(data)
        if len(data) < _READ_SIZE:
            break
    return b"".join(chunks)


def _send_all(sock: socket.socket, data: bytes | bytearray, what: str) -> None:
    view = memoryview(data)
    while view:
        try:
            n = sock.send(view)
        except BlockingIOError:
            raise LinkError(f"{what}: the companion is not reading (pipe full)") from None
        view = view[n:]


class MavPeer:
    """A MAVLink sender and receiver on the far end of a pipe (a script, a mocap, a GCS)."""

    def __init__(self, sock: socket.socket, sysid: int, compid: int, name: str = "peer"):
        self.sock, self.name = sock, name
        self.mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        self._parser = ResyncParser()
        self.bad_frames = 0

    def send(self, msg) -> None:
        _send_all(self.sock, msg.pack(self.mav), self.name)

    def send_bytes(self, frames: bytes) -> None:
        _send_all(self.sock, frames, self.name)

    def receive(self) -> list:
        """Every message that arrived since the last call, in order (bad frames counted)."""
        data = _drain(self.sock)
        if not data:
            return []
        out = []
        msg = self._parser.parse_char(data)
        while msg is not None:
            if msg.get_type() == "BAD_DATA":
                self.bad_frames += 1
            else:
                out.append(msg)
            msg = self._parser.parse_char(b"")
        return out


class FcPipe:
    """The FC stub's end of its link: what the companion sends is handed to the firmware, what
    the firmware queues is framed (its sysid/compid, its sequence numbers) and sent, once per
    FC step (:meth:`pump`), as the real-time server does for a TCP client."""

    def __init__(self, fc, sock: socket.socket):
        self.fc = fc
        self.sock = sock
        self.link = FcLink("lockstep", sock, fc.sysid, fc.compid)

    def pump(self) -> None:
        data = _drain(self.sock)
        link, fc = self.link, self.fc
        if data:
            for msg in link.parse(data):
                for reply in fc.handle(msg, link):
                    link.send(reply)
        for msg, dest in fc.outgoing():
            if dest is None or dest is link:
                link.send(msg)
        if link.out:
            _send_all(self.sock, link.out, "FC link")
            link.out.clear()
