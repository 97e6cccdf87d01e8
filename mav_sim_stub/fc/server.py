"""Real-time MAVLink server for the FC stub: one selector thread, sockets, fixed-rate loop.

One thread owns everything: it waits in ``select`` until either a socket is readable/writable
or the next FC tick is due (an explicit deadline, no busy-wait, no chain of sleeps; the
``select`` timeout has microsecond resolution, unlike epoll's milliseconds). On each tick the
:class:`~.runner.SimLoop` advances physics and FC by one FC period and the FC's queued output is
framed (pymavlink, MAVLink 2, sysid/compid of the FC) onto every link.

Endpoints, chosen by address (as ArduPilot SITL and MAVProxy spell them):

* ``tcp:HOST:PORT``: listen; any number of clients (SITL's first serial port is tcp:5760);
* ``udpin:HOST:PORT``: bind and answer whoever sent last;
* ``udpout:HOST:PORT``: send to that address (e.g. a ground station on 14550) and read replies.

Bytes that do not parse (bad CRC, unknown message ids, garbage) are dropped and counted per link
(:attr:`Link.bad_frames`; unknown ids also in :attr:`Link.unknown_ids`: their CRC cannot be
checked without the message's CRC_EXTRA, so, as ArduPilot does, they are not accepted); they
never reach the firmware and never stop the loop. The parser resyncs after a false start.
"""

from __future__ import annotations

import selectors
import socket
import threading
import time
from collections import deque
from dataclasses import dataclass

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from companion.mavparse import ResyncParser
from mav_sim_stub.fc.runner import SimLoop


class EndpointError(ValueError):
    """An endpoint address that cannot be parsed or bound."""


@dataclass(frozen=True)
class Endpoint:
    kind: str      # "tcp", "udpin", "udpout"
    host: str
    port: int

    @classmethod
    def parse(cls, address: str) -> Endpoint:
        """An endpoint in either address form the companion takes (``companion.links``):
        ``tcp:HOST:PORT`` or ``tcpin://HOST:PORT`` (the stub serves TCP, as SITL does),
        ``udpin[://]HOST:PORT``, ``udpout[://]HOST:PORT``. Raises EndpointError, saying what to
        type for a client-side TCP address or a serial port."""
        from companion.links import LinkError, parse_address

        scheme, sep, rest = address.partition(":")
        scheme = scheme.lower()
        if sep and scheme == "tcpout":
            raise EndpointError(f"endpoint {address!r}: the simulated vehicle serves TCP (as SITL does): "
                                "tcp:HOST:PORT or tcpin://HOST:PORT")
        if sep and scheme == "tcp" and rest.startswith("//"):
            raise EndpointError(f"endpoint {address!r}: tcp:// is MAVSDK's client form; the simulated vehicle "
                                "serves TCP: tcp:HOST:PORT or tcpin://HOST:PORT")
        server = sep and scheme in ("tcp", "tcpin")
        # a server binds: its HOST:PORT is checked as a bound UDP one's is (port 0: a free one)
        checked = f"udpin:{rest.removeprefix('//')}" if server else address
        try:
            a = parse_address(checked)
        except LinkError as exc:
            raise EndpointError(str(exc).replace(repr(checked), repr(address))) from None
        if server:
            return cls("tcp", a.host, a.port)
        if a.kind not in ("tcp", "udpin", "udpout"):
            raise EndpointError(f"endpoint {address!r}: the simulated vehicle serves tcp, udpin or udpout "
                                "endpoints, not a serial port")
        return cls(a.kind, a.host, a.port)

    def __str__(self) -> str:
        return f"{self.kind}:{self.host}:{self.port}"


class _Writer:
    """File-like target for pymavlink's ``MAVLink.send``: appends to the link's buffer."""

    def __init__(self, link: Link):
        self.link = link

    def write(self, data: bytes) -> None:
        self.link.queue_bytes(data)


class Link:
    """One MAVLink peer: its socket, parser, sequence numbers and output buffer."""

    def __init__(self, name: str, sock: socket.socket, sysid: int, compid: int,
                 udp_peer: tuple[str, int] | None = None, is_udp: bool = False):
        self.name = name
        self.sock = sock
        self.is_udp = is_udp
        self.udp_peer = udp_peer
        # resyncs after a false start, so the next valid frame after garbage is understood
        self.mav = ResyncParser(_Writer(self), srcSystem=sysid, srcComponent=compid)
        self.out = bytearray()
        self.bad_frames = 0
        self.unknown_ids = 0
        self.tx_errors = 0
        self.rx_messages = 0
        self.tx_messages = 0
        self.closed = False

    def queue_bytes(self, data: bytes) -> None:
        if self.is_udp:
            if self.udp_peer is not None:
                try:
                    self.sock.sendto(data, self.udp_peer)
                except OSError:
                    self.tx_errors += 1   # nobody listening yet (ICMP refused): UDP is lossy
            return
        self.out += data

    def send(self, msg) -> None:
        self.mav.send(msg)
        self.tx_messages += 1

    def parse(self, data: bytes) -> list:
        try:
            msgs = self.mav.parse_buffer(data) or []
        except Exception:       # pymavlink raises on some malformed input even when robust
            self.bad_frames += 1
            return []
        good = []
        for m in msgs:
            mtype = m.get_type()
            if mtype == "BAD_DATA":
                self.bad_frames += 1
            elif mtype.startswith("UNKNOWN_"):
                self.bad_frames += 1
                self.unknown_ids += 1
            else:
                good.append(m)
        self.rx_messages += len(good)
        return good


class RealTimeServer:
    """Serve a :class:`SimLoop` on MAVLink endpoints, paced by the wall clock.

    Args:
        loop: physics + FC.
        endpoints: addresses (see module docstring); port 0 picks a free port.
        speed: simulated seconds per wall-clock second (1.0 = real time).

    Use as a context manager, or call :meth:`start` and :meth:`stop`.

    Raises:
        EndpointError: an address that cannot be parsed or bound.
        ValueError: a non-positive speed.
    """

    def __init__(self, loop: SimLoop, endpoints: list[str] | tuple[str, ...] = ("tcp:127.0.0.1:5760",),
                 speed: float = 1.0, stats_window: int = 20000):
        if not speed > 0:
            raise ValueError(f"speed must be positive, got {speed}")
        self.loop = loop
        self.fc = loop.fc
        self.speed = float(speed)
        self.period_s = loop.fc_dt_s / self.speed
        self._sel = selectors.SelectSelector()
        self._links: list[Link] = []
        self._listeners: list[tuple[socket.socket, Endpoint]] = []
        self.endpoints: list[Endpoint] = []
        self._wake_r, self._wake_w = socket.socketpair()
        self._wake_r.setblocking(False)
        self._sel.register(self._wake_r, selectors.EVENT_READ, ("wake", None))
        self._lock = threading.Lock()
        self._calls: deque = deque()
        self._thread: threading.Thread | None = None
        self._running = False
        self.tick_times: deque[float] = deque(maxlen=stats_window)      # wall time each tick started
        self.tick_lateness: deque[float] = deque(maxlen=stats_window)   # start minus its deadline, s
        self.overruns = 0
        self.cpu_s = 0.0
        self.wall_s = 0.0
        try:
            for addr in endpoints:
                self._open(Endpoint.parse(addr))
        except Exception:
            self._close_all()
            raise

    # ---- sockets
    def _open(self, ep: Endpoint) -> None:
        try:
            if ep.kind == "tcp":
                s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
                s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
                s.bind((ep.host, ep.port))
                s.listen(8)
                s.setblocking(False)
                self._sel.register(s, selectors.EVENT_READ, ("listen", ep))
                self._listeners.append((s, ep))
                bound = Endpoint("tcp", ep.host, s.getsockname()[1])
            else:
                s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                s.setblocking(False)
                if ep.kind == "udpin":
                    s.bind((ep.host, ep.port))
                    peer = None
                    bound = Endpoint("udpin", ep.host, s.getsockname()[1])
                else:
                    s.bind(("127.0.0.1" if ep.host in ("127.0.0.1", "localhost") else "0.0.0.0", 0))
                    peer = (ep.host, ep.port)
                    bound = ep
                link = Link(str(bound), s, self.fc.sysid, self.fc.compid, udp_peer=peer, is_udp=True)
                self._links.append(link)
                self._sel.register(s, selectors.EVENT_READ, ("link", link))
        except OSError as exc:
            raise EndpointError(f"cannot open {ep}: {exc}") from None
        self.endpoints.append(bound)

    def _close_link(self, link: Link) -> None:
        if link.closed:
            return
        link.closed = True
        try:
            self._sel.unregister(link.sock)
        except (KeyError, ValueError):
            pass
        link.sock.close()
        if link in self._links:
            self._links.remove(link)

    def _close_all(self) -> None:
        for link in list(self._links):
            self._close_link(link)
        for s, _ in self._listeners:
            try:
                self._sel.unregister(s)
            except (KeyError, ValueError):
                pass
            s.close()
        self._listeners.clear()
        for s in (self._wake_r, self._wake_w):
            try:
                s.close()
            except OSError:
                pass
        self._sel.close()

    @property
    def links(self) -> list[Link]:
        return list(self._links)

    @property
    def bad_frames(self) -> int:
        return sum(link.bad_frames for link in self._links) + self._closed_bad

    _closed_bad = 0

    # ---- thread
    def start(self) -> RealTimeServer:
        if self._thread is not None:
            raise RuntimeError("server already started")
        self._running = True
        self._thread = threading.Thread(target=self._run, name="fc-stub", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        """Stop the loop thread and close every socket (idempotent)."""
        if self._thread is not None:
            self._running = False
            try:
                self._wake_w.send(b"x")
            except OSError:
                pass
            self._thread.join(timeout=5.0)
            self._thread = None
        if self._sel.get_map() is not None:
            self._close_all()

    def __enter__(self) -> RealTimeServer:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    def call(self, fn) -> None:
        """Run fn() on the loop thread before the next tick (thread-safe access to the FC)."""
        with self._lock:
            self._calls.append(fn)
        try:
            self._wake_w.send(b"x")
        except OSError:
            pass

    def _run(self) -> None:
        cpu0 = time.thread_time()
        wall0 = time.monotonic()
        next_t = time.monotonic()
        period = self.period_s
        while self._running:
            now = time.monotonic()
            if now >= next_t:
                self.tick_times.append(now)
                self.tick_lateness.append(now - next_t)
                with self._lock:
                    calls = list(self._calls)
                    self._calls.clear()
                for fn in calls:
                    fn()
                self.loop.tick()
                self._flush_fc()
                next_t += period
                if time.monotonic() - next_t > 50 * period:   # hopelessly behind: resync
                    self.overruns += 1
                    next_t = time.monotonic() + period
                # behind or not, the sockets are served between two ticks (at once when
                # behind): a loop catching up on a busy machine must not leave a command
                # unread, or its ack unsent, until it has caught up
                timeout = max(0.0, next_t - time.monotonic())
            else:
                timeout = next_t - now
            for key, mask in self._sel.select(timeout):
                kind, obj = key.data
                if kind == "wake":
                    try:
                        self._wake_r.recv(4096)
                    except OSError:
                        pass
                elif kind == "listen":
                    self._accept(key.fileobj, obj)
                elif kind == "link":
                    if mask & selectors.EVENT_READ:
                        self._read(obj)
                    if mask & selectors.EVENT_WRITE and not obj.closed:
                        self._write(obj)
            self.cpu_s = time.thread_time() - cpu0
            self.wall_s = time.monotonic() - wall0

    def _accept(self, lsock: socket.socket, ep: Endpoint) -> None:
        try:
            conn, addr = lsock.accept()
        except OSError:
            return
        conn.setblocking(False)
        conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        link = Link(f"tcp:{addr[0]}:{addr[1]}", conn, self.fc.sysid, self.fc.compid)
        self._links.append(link)
        self._sel.register(conn, selectors.EVENT_READ, ("link", link))

    def _read(self, link: Link) -> None:
        try:
            if link.is_udp:
                data, addr = link.sock.recvfrom(65535)
                if link.udp_peer is None or link.name.startswith("udpin"):
                    link.udp_peer = addr
            else:
                data = link.sock.recv(65536)
        except (BlockingIOError, InterruptedError):
            return
        except OSError:
            data = b"" if not link.is_udp else None
            if data is None:
                return
        if not data:
            if not link.is_udp:
                self._closed_bad += link.bad_frames
                self._close_link(link)
            return
        for msg in link.parse(data):
            try:
                replies = self.fc.handle(msg, link)
            except Exception as exc:     # a firmware bug must not kill the vehicle's loop
                self.fc.count_drop(f"handler_error:{type(exc).__name__}")
                self.fc.statustext(mavlink.MAV_SEVERITY_ERROR, f"internal error on {msg.get_type()}")
                replies = []
            for r in replies:
                link.send(r)
        self._update_write_interest(link)

    def _write(self, link: Link) -> None:
        if not link.out:
            self._update_write_interest(link)
            return
        try:
            n = link.sock.send(link.out)
        except (BlockingIOError, InterruptedError):
            return
        except OSError:
            self._close_link(link)
            return
        del link.out[:n]
        if len(link.out) > 4 * 1024 * 1024:   # a client that stopped reading: cut it off
            self._close_link(link)
            return
        self._update_write_interest(link)

    def _update_write_interest(self, link: Link) -> None:
        if link.closed or link.is_udp:
            return
        events = selectors.EVENT_READ | (selectors.EVENT_WRITE if link.out else 0)
        try:
            self._sel.modify(link.sock, events, ("link", link))
        except (KeyError, ValueError):
            pass

    def _flush_fc(self) -> None:
        out = self.fc.outgoing()
        if not out:
            return
        for msg, dest in out:
            if dest is None:
                for link in self._links:
                    link.send(msg)
            elif isinstance(dest, Link) and not dest.closed:
                dest.send(msg)
        for link in list(self._links):
            if link.out:
                self._write(link)
