"""The companion's MAVLink router: one selector loop between the FC and the UDP endpoints.

It follows mavlink-router's rules (REFERENCE.md section 4), so MAVSDK scripts and ground
stations see the vehicle through the companion exactly as without it:

* every endpoint learns the (sysid, compid) pairs it hears;
* a message with ``target_system`` / ``target_component`` fields goes only to the endpoints
  where that target was heard (``target_component == 0`` means any component of the system);
  a broadcast (no target, or target_system 0) goes to every endpoint;
* nothing goes back to the endpoint it came from;
* frames are forwarded as the raw bytes received (never re-packed: sequence numbers and
  signatures survive); malformed frames (bad CRC) are counted and dropped; frames of message
  ids this build cannot decode are forwarded as broadcasts and counted. The parser resyncs
  after a false start (:class:`companion.mavparse.ResyncParser`), so the next valid frame after
  garbage is understood;
* an endpoint may carry MAVLink 2 signing (:class:`companion.signing.EndpointSigning`): with
  ``require_inbound`` every frame it receives must be signed with its key (RADIO_STATUS
  excepted); unsigned, badly signed and replayed frames are dropped before anything learns
  from them, counted per reason, and reported to the local component (which answers refused
  commands with a STATUSTEXT); with ``sign_outbound`` what is sent there is signed, so
  telemetry keeps flowing to a ground station that rejects unsigned frames.

The companion's own component (1/191 by default) is a local endpoint: it receives broadcasts
and messages addressed to it, may *intercept* commands before they are forwarded (the gripper
command, guarded flight commands), and what it sends is routed by the same rules.

Concurrency: the loop runs in one thread (:meth:`Router.start` or :meth:`Router.run`);
:meth:`Router.send_local` and :meth:`Router.call_soon` may be called from any thread.
Timers (:meth:`Router.call_every`) run in the loop thread; the selector sleeps until the next
timer or the next byte, never busy-waits.
"""

from __future__ import annotations

import heapq
import itertools
import logging
import selectors
import socket
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Protocol

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from companion.links import Link, LinkClosed, LinkError, open_link, parse_address
from companion.mavparse import ResyncParser
from companion.signing import EndpointSigning
from foundation.errors import MorphoGearError

log = logging.getLogger(__name__)

COMPANION_SYSID = 1
COMPANION_COMPID = mavlink.MAV_COMP_ID_ONBOARD_COMPUTER  # 191
RECONNECT_PERIOD_S = 1.0
RECONNECT_TIMEOUT_S = 0.2     # a reconnect attempt blocks the loop at most this long
READ_BATCH = 64               # reads per endpoint per wake-up (UDP: datagrams)


class RouterError(MorphoGearError):
    """Misuse of the router: duplicate endpoint name, router not running, ..."""


@dataclass
class EndpointStats:
    """Counters of one endpoint (frames, not bytes, unless named ``_bytes``)."""

    rx_frames: int = 0
    rx_bytes: int = 0
    tx_frames: int = 0
    tx_bytes: int = 0
    malformed: int = 0          # bad CRC / unparsable: dropped
    signing_rejected: int = 0   # failed signature verification: dropped (reasons in Endpoint.signing)
    unknown_id: int = 0         # undecodable message id: forwarded as broadcast
    tx_errors: int = 0          # a frame the link could not send (lost)
    refused_remote: int = 0     # UDP datagrams from non-loopback peers on a loopback-only link
    disconnects: int = 0


class LocalComponent(Protocol):
    """What the router needs from the companion's own component."""

    intercept_ids: frozenset[int]

    def intercept(self, msg, source: str) -> bool:
        """Called for frames whose id is in ``intercept_ids``; True consumes (not forwarded)."""

    def handle_message(self, msg, source: str) -> None:
        """A broadcast or a message addressed to the companion, heard on endpoint ``source``."""

    def frame_refused(self, msg, source: str, reason: str) -> None:
        """A frame dropped on ``source`` because it failed signing (``reason``). Optional."""

    def link_event(self, source: str, up: bool) -> None:
        """An endpoint's link dropped (``up=False``) or was re-established."""


@dataclass
class Endpoint:
    """One link the router forwards to and from, with what it has learned."""

    name: str
    link: Link
    address: str = ""
    up: bool = True
    seen: set[tuple[int, int]] = field(default_factory=set)
    seen_sys: set[int] = field(default_factory=set)
    last_rx_s: float = 0.0
    stats: EndpointStats = field(default_factory=EndpointStats)
    parser: mavlink.MAVLink = field(default=None, repr=False)
    signing: EndpointSigning | None = None

    def __post_init__(self):
        if self.parser is None:
            self.parser = _new_parser()

    def accepts(self, target_system: int, target_component: int) -> bool:
        """mavlink-router's rule: does a message for this target go out on this endpoint?"""
        if target_system == 0:
            return True
        if target_component == 0:
            return target_system in self.seen_sys
        return (target_system, target_component) in self.seen


def _new_parser() -> mavlink.MAVLink:
    return ResyncParser()


class Router:
    """Forwards MAVLink frames between endpoints; hosts the companion's local component.

    Args:
        local_sysid, local_compid: the companion's own MAVLink id (1/191).
        clock: monotonic seconds, for timers and ``last_rx_s``.
    """

    def __init__(self, local_sysid: int = COMPANION_SYSID, local_compid: int = COMPANION_COMPID,
                 clock: Callable[[], float] = time.monotonic):
        self.local_sysid = local_sysid
        self.local_compid = local_compid
        self.clock = clock
        self.endpoints: dict[str, Endpoint] = {}
        self.local: LocalComponent | None = None
        self.frame_hooks: list[Callable[[bytes], None]] = []   # every frame routed (tlog) but SETUP_SIGNING
        self.unroutable = 0          # targeted frames whose target no endpoint has heard
        self.local_tx_frames = 0
        self._sel = selectors.DefaultSelector()
        self._timers: list = []
        self._seq = itertools.count()
        self._queue: deque[Callable[[], None]] = deque()
        self._wake_r, self._wake_w = socket.socketpair()
        self._wake_r.setblocking(False)
        self._wake_w.setblocking(False)
        self._sel.register(self._wake_r, selectors.EVENT_READ, None)
        self._thread: threading.Thread | None = None
        self._loop_ident: int | None = None
        self._stopping = threading.Event()
        self._down: dict[str, float] = {}    # endpoint -> next reconnect attempt time

    # -----------------------------------------------------------------------------------------
    # Setup

    def add_endpoint(self, name: str, link: Link | str, wait: bool = False,
                     signing: EndpointSigning | None = None, loopback_only: bool = False) -> Endpoint:
        """Add a link (or an address to open) under a unique name.

        ``signing``: verify inbound and/or sign outbound frames on this endpoint (module doc).
        ``loopback_only``: a UDP address accepts datagrams from 127.0.0.0/8 only (the others
        are counted in ``stats.refused_remote``); a non-loopback ``udpout`` address is refused.

        With ``wait=True`` an address whose TCP server or serial device is not there yet is
        added down and retried every second (the local component gets ``link_event(name,
        True)`` once it connects) instead of raising.

        Raises:
            RouterError: the name is taken. LinkError: bad address, or it cannot be opened
            (unless ``wait``).
        """
        if name in self.endpoints or name == "local":
            raise RouterError(f"endpoint name {name!r} already in use")
        down = False
        if isinstance(link, str):
            address = link
            try:
                link = open_link(address, loopback_only=loopback_only)
            except LinkError:
                if not wait or parse_address(address).kind not in ("tcp", "serial"):
                    raise
                link, down = open_link(address, connect=False), True
        else:
            address = str(link.address)
        ep = Endpoint(name=name, link=link, address=address, up=not down, signing=signing)
        ep.last_rx_s = self.clock()
        self.endpoints[name] = ep
        if down:
            self._down[name] = self.clock() + RECONNECT_PERIOD_S
        else:
            self._register(ep)
        return ep

    def attach(self, local: LocalComponent) -> None:
        """Install the companion's own component (the local endpoint)."""
        self.local = local

    def _register(self, ep: Endpoint) -> None:
        events = selectors.EVENT_READ | (selectors.EVENT_WRITE if ep.link.wants_write else 0)
        self._sel.register(ep.link.fileno(), events, ep)

    # -----------------------------------------------------------------------------------------
    # Thread-safe entry points

    def call_soon(self, fn: Callable[[], None]) -> None:
        """Run ``fn`` in the loop thread (now if already there). Safe from any thread."""
        if self._loop_ident == threading.get_ident():
            fn()
            return
        self._queue.append(fn)
        try:
            self._wake_w.send(b"\0")
        except (BlockingIOError, OSError):
            pass   # a wake byte is already pending

    def send_local(self, frame: bytes, msg=None) -> None:
        """Route a frame the companion itself produced (source = local endpoint).

        ``msg`` is the pymavlink message the frame encodes (parsed from ``frame`` if omitted).
        Safe from any thread.
        """
        if msg is None:
            parsed = _new_parser().parse_buffer(frame) or []
            if len(parsed) != 1 or parsed[0].get_type() == "BAD_DATA":
                raise RouterError("send_local expects exactly one valid MAVLink frame")
            msg = parsed[0]
        self.call_soon(lambda: self._route_local(frame, msg))

    def call_every(self, period_s: float, fn: Callable[[], None], first_s: float | None = None) -> None:
        """Run ``fn`` in the loop thread every ``period_s`` seconds. Raises ValueError."""
        if not period_s > 0:
            raise ValueError(f"timer period must be positive, got {period_s!r} s")

        def add():
            due = self.clock() + (period_s if first_s is None else first_s)
            heapq.heappush(self._timers, (due, next(self._seq), period_s, fn))

        self.call_soon(add)

    # -----------------------------------------------------------------------------------------
    # Loop

    def start(self) -> Router:
        """Run the loop in a daemon thread until :meth:`stop`."""
        if self._thread is not None:
            raise RouterError("router already started")
        self._stopping.clear()
        self._thread = threading.Thread(target=self.run, name="mavlink-router", daemon=True)
        self._thread.start()
        return self

    def stop(self, timeout_s: float = 2.0) -> None:
        """Stop the loop (if running) and close every link."""
        self._stopping.set()
        try:
            self._wake_w.send(b"\0")
        except OSError:
            pass
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout_s)
        self._thread = None
        for ep in self.endpoints.values():
            try:
                ep.link.close()
            except OSError:
                pass
        self._sel.close()
        self._wake_r.close()
        self._wake_w.close()

    def __enter__(self) -> Router:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    def run(self) -> None:
        """Run the loop in the calling thread until :meth:`stop`."""
        self._loop_ident = threading.get_ident()
        try:
            while not self._stopping.is_set():
                self.run_once(1.0)
        finally:
            self._loop_ident = None

    def run_once(self, timeout_s: float) -> None:
        """Wait up to ``timeout_s`` (less if a timer is due) and handle what arrived."""
        now = self.clock()
        if self._timers:
            timeout_s = max(0.0, min(timeout_s, self._timers[0][0] - now))
        if self._down:
            timeout_s = max(0.0, min(timeout_s, min(self._down.values()) - now))
        for key, events in self._sel.select(timeout_s):
            ep = key.data
            if ep is None:
                try:
                    self._wake_r.recv(4096)
                except BlockingIOError:
                    pass
                continue
            if events & selectors.EVENT_READ:
                self._read(ep)
            if events & selectors.EVENT_WRITE and ep.up:
                try:
                    ep.link.flush()
                except LinkClosed as exc:
                    self._link_down(ep, exc)
                else:
                    self._update_write_interest(ep)
        while self._queue:
            self._queue.popleft()()
        self._run_timers()
        if self._down:
            self._try_reconnect()

    def _run_timers(self) -> None:
        now = self.clock()
        while self._timers and self._timers[0][0] <= now:
            due, _, period_s, fn = heapq.heappop(self._timers)
            nxt = due + period_s
            if nxt <= now:          # fell behind (e.g. long stall): skip, do not burst
                nxt = now + period_s
            heapq.heappush(self._timers, (nxt, next(self._seq), period_s, fn))
            try:
                fn()
            except Exception:  # a timer's fault must not stop routing
                log.exception("router timer %r failed", fn)

    # -----------------------------------------------------------------------------------------
    # Receiving and routing

    def _read(self, ep: Endpoint) -> None:
        # a datagram link returns one datagram per read: drain a bounded batch per wake-up
        for _ in range(READ_BATCH):
            try:
                data = ep.link.read()
            except LinkClosed as exc:
                self._link_down(ep, exc)
                return
            except LinkError as exc:
                log.warning("%s: %s", ep.name, exc)
                return
            ep.stats.refused_remote = getattr(ep.link, "refused_datagrams", 0)
            if not data:
                return
            ep.stats.rx_bytes += len(data)
            ep.last_rx_s = self.clock()
            self.feed(ep, data)
            if not ep.up:
                return

    def feed(self, ep: Endpoint, data: bytes) -> None:
        """Handle bytes received on ``ep`` (the read path after the link; loop thread only)."""
        msg = ep.parser.parse_char(data)       # one frame at a time (see bad_signature below)
        while msg is not None:
            self._from_endpoint(ep, msg)
            if not ep.up:
                return
            msg = ep.parser.parse_char(b"")

    def _from_endpoint(self, ep: Endpoint, msg) -> None:
        mtype = msg.get_type()
        if mtype == "BAD_DATA":
            ep.stats.malformed += 1
            return
        raw = msg.get_msgbuf()
        if ep.signing is not None and ep.signing.require_inbound:
            reason = ep.signing.verify(raw)
            if reason is not None:
                ep.stats.signing_rejected += 1
                if reason == "bad_signature":
                    # a truncated frame may have taken the next frame's first bytes as its
                    # signature: rescan them (found by fuzzing)
                    ep.parser.unread(raw[-13:])
                refused = getattr(self.local, "frame_refused", None)
                if refused is not None:
                    refused(msg, ep.name, reason)
                return
        ep.stats.rx_frames += 1
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        if src not in ep.seen:
            ep.seen.add(src)
            ep.seen_sys.add(src[0])
        if msg.get_msgId() != mavlink.MAVLINK_MSG_ID_SETUP_SIGNING:    # it carries the key: never logged
            for hook in self.frame_hooks:
                hook(raw)
        if mtype.startswith("UNKNOWN_"):
            ep.stats.unknown_id += 1
            self._forward(raw, 0, 0, ep)
            return
        ts = getattr(msg, "target_system", 0)
        tc = getattr(msg, "target_component", 0)
        local = self.local
        for_local = local is not None and (ts == 0 or (ts == self.local_sysid and tc in (0, self.local_compid)))
        if local is not None and msg.get_msgId() in local.intercept_ids and ts in (0, self.local_sysid):
            if local.intercept(msg, ep.name):
                return
        if not (ts == self.local_sysid and tc == self.local_compid):
            sent = self._forward(raw, ts, tc, ep)
            if ts != 0 and not sent and not for_local:
                self.unroutable += 1
        if for_local:
            local.handle_message(msg, ep.name)

    def _forward(self, raw: bytes, ts: int, tc: int, source: Endpoint | None) -> bool:
        sent = False
        for ep in self.endpoints.values():
            if ep is source or not ep.up:
                continue
            if ts != 0 and not ep.accepts(ts, tc):
                continue
            sent = True
            if not ep.link.can_send:
                continue
            data = raw if ep.signing is None or not ep.signing.sign_outbound else ep.signing.sign(raw)
            try:
                ep.link.write(data)
            except LinkClosed as exc:
                ep.stats.tx_errors += 1
                self._link_down(ep, exc)
                continue
            except LinkError:
                ep.stats.tx_errors += 1
                continue
            ep.stats.tx_frames += 1
            ep.stats.tx_bytes += len(data)
            if ep.link.wants_write:
                self._update_write_interest(ep)
        return sent

    def _route_local(self, frame: bytes, msg) -> None:
        self.local_tx_frames += 1
        for hook in self.frame_hooks:
            hook(frame)
        ts = getattr(msg, "target_system", 0)
        tc = getattr(msg, "target_component", 0)
        if not self._forward(frame, ts, tc, None) and ts != 0:
            self.unroutable += 1

    def _update_write_interest(self, ep: Endpoint) -> None:
        events = selectors.EVENT_READ | (selectors.EVENT_WRITE if ep.link.wants_write else 0)
        try:
            self._sel.modify(ep.link.fileno(), events, ep)
        except (KeyError, ValueError):
            pass

    # -----------------------------------------------------------------------------------------
    # Link loss and reconnection

    def _link_down(self, ep: Endpoint, exc: Exception) -> None:
        if not ep.up:
            return
        log.warning("endpoint %s down: %s", ep.name, exc)
        ep.up = False
        ep.stats.disconnects += 1
        ep.seen.clear()
        ep.seen_sys.clear()
        ep.parser = _new_parser()
        for key in list(self._sel.get_map().values()):
            if key.data is ep:
                self._sel.unregister(key.fileobj)
        ep.link.close()
        self._down[ep.name] = self.clock() + RECONNECT_PERIOD_S
        if self.local is not None:
            self.local.link_event(ep.name, False)

    def _try_reconnect(self) -> None:
        now = self.clock()
        for name, due in list(self._down.items()):
            if due > now:
                continue
            ep = self.endpoints[name]
            try:
                ep.link.reopen(RECONNECT_TIMEOUT_S)   # short: the loop waits for it
            except LinkError:
                self._down[name] = now + RECONNECT_PERIOD_S
                continue
            del self._down[name]
            ep.up = True
            ep.last_rx_s = now
            self._register(ep)
            log.info("endpoint %s reconnected", name)
            if self.local is not None:
                self.local.link_event(name, True)

    # -----------------------------------------------------------------------------------------

    def stats(self) -> dict[str, EndpointStats]:
        """Counters per endpoint name (live objects; read them from the loop thread or after stop)."""
        return {name: ep.stats for name, ep in self.endpoints.items()}
