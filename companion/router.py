"""The companion's MAVLink router: one selector loop between the FC and the UDP endpoints.

It follows mavlink-router's rules, so MAVSDK scripts and ground stations see the vehicle
through the companion exactly as without it:

* every endpoint learns the (sysid, compid) pairs it hears;
* a message with ``target_system`` / ``target_component`` fields goes only to the endpoints
  where that target was heard (``target_component == 0`` means any component of the system);
  a broadcast (no target, or target_system 0) goes to every endpoint;
* nothing goes back to the endpoint it came from;
* frames are forwarded as the raw bytes received (never re-packed: sequence numbers and
  signatures survive).

Input is checked before anything learns from it (:class:`companion.mavparse.FrameScanner`:
header, payload length, CRC with CRC_EXTRA, the targets read at their byte offsets, the payload
decoded only for the local component). Rejected candidates are counted per endpoint and reason
(:class:`EndpointStats`) and the bytes after a false start are rescanned, so the next valid
frame after garbage is understood. A frame of a message id the dialect does not know cannot
have its CRC checked (there is no CRC_EXTRA for it): it is dropped and counted
(``unknown_id``) unless its endpoint was added with ``forward_unknown=True``, which forwards
such frames as broadcasts (``unknown_forwarded``; nothing is learned from them, the local
component never sees them).

An endpoint may carry MAVLink 2 signing (:class:`companion.signing.EndpointSigning`): with
``require_inbound`` every frame it receives must be signed with its key (RADIO_STATUS
excepted); unsigned, badly signed and replayed frames are dropped before anything learns from
them, counted per reason, and reported to the local component (which answers refused commands
with a STATUSTEXT); with ``sign_outbound`` what is sent there is signed.

Budgets (:class:`EndpointBudget`): one peer's flood cannot delay the FC link or another
endpoint. Each wake-up serves every endpoint with input, the primary ones (the FC link: the
first endpoint added, unless told otherwise) first and the others in turn, each at most its
per-wake-up bytes (a stream) or datagrams; what is left stays in the kernel for the next
wake-up. A non-primary endpoint also has a rate (a token bucket over frames and rejected
candidates): once it is spent the endpoint is not read until the bucket refills, so a UDP flood
fills the socket's receive buffer and the kernel drops the rest (counted in ``rx_overflow``
from ``SO_RXQ_OVFL``) while a TCP sender is held back by flow control. Nothing queues without
bound: a stream link's send backlog is bounded (a frame that does not fit is ``tx_full``), and
every frame not delivered is counted on the endpoint it was meant for.

The companion's own component (1/191 by default) is a local endpoint: it receives broadcasts
and messages addressed to it, may *intercept* commands before they are forwarded (the gripper
command, guarded flight commands), and what it sends is routed by the same rules.

Concurrency: the loop runs in one thread (:meth:`Router.start` or :meth:`Router.run`), or is
driven by a caller through :meth:`Router.run_once` (a runner on a simulated clock passes its
clock to the constructor and calls ``run_once(0)`` each tick). :meth:`Router.send_local` and
:meth:`Router.call_soon` may be called from any thread. Timers (:meth:`Router.call_every`) run
in the loop thread; the selector sleeps until the next timer, reconnect attempt, budget refill
or byte, and never busy-waits.

Size: a little over 800 lines, because the loop, its endpoints' budgets, rates and counters and
the timers are one object's state (the selector, the serving turn, the heap of timers); what
it relies on lives apart: parsing in :mod:`companion.mavparse`, transports in
:mod:`companion.links`, signing in :mod:`companion.signing`.
"""

from __future__ import annotations

import heapq
import inspect
import itertools
import logging
import selectors
import socket
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field, fields
from typing import Protocol

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from companion.links import Link, LinkBusy, LinkClosed, LinkError, open_link, parse_address
from companion.mavparse import MAX_FRAME_BYTES, SIGNATURE_BYTES, Frame, FrameScanner
from companion.signing import EndpointSigning
from foundation import rt
from foundation.errors import MorphoGearError

log = logging.getLogger(__name__)

COMPANION_SYSID = 1
COMPANION_COMPID = mavlink.MAV_COMP_ID_ONBOARD_COMPUTER  # 191
RECONNECT_PERIOD_S = 1.0
CONNECT_TIMEOUT_S = 2.0       # a reconnect attempt in progress is given up after this long
RESUME_S = 0.01               # an endpoint over its rate waits for at least this much refill
_SETUP_SIGNING = mavlink.MAVLINK_MSG_ID_SETUP_SIGNING


class RouterError(MorphoGearError):
    """Misuse of the router: duplicate endpoint name, router not running, ..."""


@dataclass(frozen=True)
class EndpointBudget:
    """How much of the router's loop one endpoint may take.

    Args:
        read_bytes: at most this many bytes read per wake-up (a stream link: one read; a
            datagram link stops after the datagram that reaches it).
        read_datagrams: at most this many datagrams per wake-up (a datagram link).
        rate_frames_s: sustained work per second, in frames: every frame accepted, every
            candidate rejected and every :data:`~companion.mavparse.MAX_FRAME_BYTES` of bytes
            that start no frame count one. None: no limit (the FC link).
        burst_frames: what the bucket holds (the most the endpoint may take at once after a
            quiet spell).

    Raises:
        ValueError: a count or rate that is not positive.
    """

    read_bytes: int = 2048
    read_datagrams: int = 16
    rate_frames_s: float | None = 1000.0
    burst_frames: int = 500

    def __post_init__(self):
        for name in ("read_bytes", "read_datagrams", "burst_frames"):
            v = getattr(self, name)
            if not isinstance(v, int) or isinstance(v, bool) or v < 1:
                raise ValueError(f"EndpointBudget.{name} must be a positive integer, got {v!r}")
        r = self.rate_frames_s
        if r is not None and not (isinstance(r, int | float) and r > 0 and r != float("inf")):
            raise ValueError(f"EndpointBudget.rate_frames_s must be positive and finite or None, got {r!r}")


PEER_BUDGET = EndpointBudget()
PRIMARY_BUDGET = EndpointBudget(read_bytes=4096, read_datagrams=32, rate_frames_s=None)

RX_DROP_REASONS = ("bad_crc", "bad_length", "bad_header", "truncated", "unknown_id",
                   "signing_rejected", "undecodable", "unroutable", "rx_overflow", "refused_remote")
TX_DROP_REASONS = ("tx_full", "tx_no_peer", "tx_link_down", "tx_errors")


@dataclass
class EndpointStats:
    """Counters of one endpoint (frames, not bytes, unless named ``_bytes``).

    Inbound drops, by reason (:data:`RX_DROP_REASONS`): ``bad_crc``, ``bad_length`` (payload
    longer than its message), ``bad_header`` (unknown incompat flags, an unknown-id candidate
    that is no frame), ``truncated`` (cut by the end of its datagram), ``unknown_id`` (a frame of
    a message id the dialect does not know, dropped: its CRC cannot be checked),
    ``signing_rejected`` (reasons in ``Endpoint.signing.rejected``), ``undecodable`` (passed the
    checks, pymavlink could not decode it for the local component), ``unroutable`` (targeted, and
    no endpoint has heard the target), ``rx_overflow`` (datagrams the kernel dropped because the
    socket was not read fast enough), ``refused_remote`` (datagrams from non-loopback peers on a
    loopback-only link). ``junk_bytes`` counts bytes that started no frame.

    Outbound drops (:data:`TX_DROP_REASONS`), counted on the endpoint the frame was meant for:
    ``tx_full`` (send backlog or socket buffer full), ``tx_no_peer`` (a UDP link that has heard
    nobody yet), ``tx_link_down`` (the link is down), ``tx_errors`` (the send failed).
    """

    rx_frames: int = 0
    rx_bytes: int = 0
    tx_frames: int = 0
    tx_bytes: int = 0
    bad_crc: int = 0
    bad_length: int = 0
    bad_header: int = 0
    truncated: int = 0
    unknown_id: int = 0
    signing_rejected: int = 0
    undecodable: int = 0
    unroutable: int = 0
    rx_overflow: int = 0
    refused_remote: int = 0
    junk_bytes: int = 0
    tx_full: int = 0
    tx_no_peer: int = 0
    tx_link_down: int = 0
    tx_errors: int = 0
    unknown_forwarded: int = 0   # unknown-id frames forwarded (forward_unknown=True): not drops
    rate_pauses: int = 0         # times the endpoint was not read for being over its rate
    disconnects: int = 0

    @property
    def malformed(self) -> int:
        """Candidates that were no valid frame: bad CRC, bad length, bad header, truncated."""
        return self.bad_crc + self.bad_length + self.bad_header + self.truncated

    def drops(self) -> dict[str, int]:
        """Every drop reason (inbound and outbound) and its count, zeros included."""
        return {name: getattr(self, name) for name in RX_DROP_REASONS + TX_DROP_REASONS}

    def as_dict(self) -> dict[str, int]:
        """All counters by name."""
        return {f.name: getattr(self, f.name) for f in fields(self)}


def _takes_max_bytes(link: Link) -> bool:
    """Does ``link.read`` take ``max_bytes``? (A link class written before it did is read
    whole: its reads are bounded only by what it returns.)"""
    try:
        return len(inspect.signature(link.read).parameters) >= 1
    except (TypeError, ValueError):
        return False


def _work(s: EndpointStats) -> int:
    """What an endpoint's input has cost so far, in frames (see :class:`EndpointBudget`)."""
    return (s.rx_frames + s.bad_crc + s.bad_length + s.bad_header + s.truncated + s.unknown_id
            + s.signing_rejected + s.junk_bytes // MAX_FRAME_BYTES)


class LocalComponent(Protocol):
    """What the router needs from the companion's own component.

    Optional: ``wanted_ids`` (a set of message ids, or None for all): the broadcasts it wants;
    the others are forwarded without being decoded for it (decoding is most of what a frame
    costs the router). Messages addressed to the companion are handed over whatever their id.
    """

    intercept_ids: frozenset[int]

    def intercept(self, msg, source: str) -> bool:
        """Called for frames whose id is in ``intercept_ids``; True consumes (not forwarded)."""

    def handle_message(self, msg, source: str) -> None:
        """A broadcast or a message addressed to the companion, heard on endpoint ``source``."""

    def frame_refused(self, msg, source: str, reason: str) -> None:
        """A frame dropped on ``source`` because it failed signing (``reason``). Optional."""

    def link_event(self, source: str, up: bool) -> None:
        """An endpoint's link dropped (``up=False``) or was re-established."""


@dataclass(eq=False)
class Endpoint:
    """One link the router forwards to and from, with what it has learned.

    ``primary`` endpoints are served first at each wake-up; ``budget`` bounds what the
    endpoint may take of the loop; ``forward_unknown`` forwards frames of unknown message ids
    (unchecked) instead of dropping them.
    """

    name: str
    link: Link
    address: str = ""
    up: bool = True
    seen: set[tuple[int, int]] = field(default_factory=set)
    seen_sys: set[int] = field(default_factory=set)
    last_rx_s: float = 0.0
    stats: EndpointStats = field(default_factory=EndpointStats)
    signing: EndpointSigning | None = None
    budget: EndpointBudget = PEER_BUDGET
    primary: bool = False
    forward_unknown: bool = False
    scanner: FrameScanner = field(default=None, repr=False)
    tokens: float = 0.0                      # the rate bucket (frames)
    refilled_s: float = 0.0
    paused_until_s: float | None = None      # not read until then (over its rate)
    connecting_until_s: float | None = None  # a reconnect in progress, given up then
    _events: int = field(default=0, repr=False)   # what the selector waits for on it
    _fd: int = field(default=-1, repr=False)
    _sized_read: bool = field(default=True, repr=False)

    def __post_init__(self):
        if self.scanner is None:
            self.scanner = FrameScanner(self.stats, accept_unknown=self.forward_unknown)
        self.tokens = float(self.budget.burst_frames)
        self._sized_read = _takes_max_bytes(self.link)

    def accepts(self, target_system: int, target_component: int) -> bool:
        """mavlink-router's rule: does a message for this target go out on this endpoint?"""
        if target_system == 0:
            return True
        if target_component == 0:
            return target_system in self.seen_sys
        return (target_system, target_component) in self.seen


class Router:
    """Forwards MAVLink frames between endpoints; hosts the companion's local component.

    Args:
        local_sysid, local_compid: the companion's own MAVLink id (1/191).
        clock: monotonic seconds, for timers, rate budgets and ``last_rx_s`` (a simulated
            clock for a runner that drives :meth:`run_once`).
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
        self.wakeups = 0             # selector calls (the loop sleeps when idle: benches print it)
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
        self._paused: set[Endpoint] = set()
        self._connecting: set[Endpoint] = set()
        self._primaries: list[Endpoint] = []
        self._peers: list[Endpoint] = []
        self._turn = 0                       # which peer is served first at the next wake-up
        self._decoder = mavlink.MAVLink(None)   # decodes frames for the local component only

    # -----------------------------------------------------------------------------------------
    # Setup

    def add_endpoint(self, name: str, link: Link | str, wait: bool = False,
                     signing: EndpointSigning | None = None, loopback_only: bool = False, *,
                     budget: EndpointBudget | None = None, primary: bool | None = None,
                     forward_unknown: bool = False) -> Endpoint:
        """Add a link (or an address to open) under a unique name.

        ``signing``: verify inbound and/or sign outbound frames on this endpoint (module doc).
        ``loopback_only``: a UDP address accepts datagrams from 127.0.0.0/8 only (the others
        are counted in ``stats.refused_remote``); a non-loopback ``udpout`` address is refused.
        ``primary``: served first at every wake-up, with :data:`PRIMARY_BUDGET` (no rate limit)
        unless ``budget`` says otherwise; default: the first endpoint added is primary (the
        companion adds the FC link first), the others get :data:`PEER_BUDGET`.
        ``forward_unknown``: forward frames of message ids the dialect does not know, unchecked,
        as broadcasts (default: drop and count them, ``stats.unknown_id``).

        With ``wait=True`` an address whose TCP server or serial device is not there yet is
        added down and retried every second (the local component gets ``link_event(name,
        True)`` once it connects) instead of raising.

        Raises:
            RouterError: the name is taken. LinkError: bad address, or it cannot be opened
            (unless ``wait``).
        """
        if name in self.endpoints or name == "local":
            raise RouterError(f"endpoint name {name!r} already in use")
        if primary is None:
            primary = not self.endpoints
        if budget is None:
            budget = PRIMARY_BUDGET if primary else PEER_BUDGET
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
        ep = Endpoint(name=name, link=link, address=address, up=not down, signing=signing,
                      budget=budget, primary=primary, forward_unknown=forward_unknown)
        ep.last_rx_s = ep.refilled_s = self.clock()
        self.endpoints[name] = ep
        (self._primaries if primary else self._peers).append(ep)
        if down:
            self._down[name] = self.clock() + RECONNECT_PERIOD_S
        else:
            self._set_interest(ep)
        return ep

    def attach(self, local: LocalComponent) -> None:
        """Install the companion's own component (the local endpoint)."""
        self.local = local

    def _set_interest(self, ep: Endpoint) -> None:
        """Register what the selector should wait for on ``ep``: input unless it is paused or
        down, writability while its backlog holds bytes."""
        events = 0
        if ep.connecting_until_s is not None:
            events = selectors.EVENT_WRITE       # writable: the connection is made (or failed)
        elif ep.up:
            if ep.paused_until_s is None:
                events |= selectors.EVENT_READ
            if ep.link.wants_write:
                events |= selectors.EVENT_WRITE
        if events == ep._events:
            return
        if ep._events:
            if events:
                self._sel.modify(ep._fd, events, ep)
            else:
                self._sel.unregister(ep._fd)
        else:
            ep._fd = ep.link.fileno()
            self._sel.register(ep._fd, events, ep)
        ep._events = events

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

        ``msg`` is the pymavlink message the frame encodes (decoded from ``frame`` if omitted).
        Safe from any thread.

        Raises:
            RouterError: ``msg`` omitted and ``frame`` is not exactly one valid frame of a
            known message id.
        """
        if msg is None:
            found = list(FrameScanner().frames(frame, datagram=True))
            if len(found) != 1 or len(found[0].raw) != len(frame):
                raise RouterError("send_local expects exactly one valid MAVLink frame")
            msg = self._decoder.decode(bytearray(frame))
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
        if threading.current_thread() is self._thread:
            rt.name_os_thread("mavlink-router")
        try:
            while not self._stopping.is_set():
                self.run_once(1.0)
        finally:
            self._loop_ident = None

    def run_once(self, timeout_s: float) -> None:
        """Wait up to ``timeout_s`` (less if a timer, a reconnect attempt or a budget refill is
        due) and handle what arrived: input (each endpoint within its budget, primaries first),
        then what :meth:`call_soon` queued, then the timers due, with the input that arrived
        meanwhile served between one timer and the next."""
        now = self.clock()
        if self._timers:
            timeout_s = min(timeout_s, self._timers[0][0] - now)
        if self._down:
            timeout_s = min(timeout_s, min(self._down.values()) - now)
        if self._paused:
            timeout_s = min(timeout_s, min(ep.paused_until_s for ep in self._paused) - now)
        if self._connecting:
            timeout_s = min(timeout_s, min(ep.connecting_until_s for ep in self._connecting) - now)
        self._poll(max(0.0, timeout_s))
        while self._queue:
            fn = self._queue.popleft()
            try:
                fn()
            except Exception:  # a queued call's fault must not stop routing
                log.exception("router call %r failed", fn)
        self._run_timers()
        if self._down:
            self._try_reconnect()
        if self._connecting:
            now = self.clock()
            for ep in [ep for ep in self._connecting if ep.connecting_until_s <= now]:
                self._connect_failed(ep, LinkError(f"{ep.link.address}: no connection in "
                                                   f"{CONNECT_TIMEOUT_S:g} s"))
        if self._paused:
            self._resume()

    def _poll(self, timeout_s: float) -> None:
        """Wait up to ``timeout_s`` for input or writability, then serve what is ready."""
        ready: list[Endpoint] = []
        for key, events in self._sel.select(timeout_s):
            ep = key.data
            if ep is None:
                try:
                    self._wake_r.recv(4096)
                except BlockingIOError:
                    pass
                continue
            if ep.connecting_until_s is not None:
                self._connect_done(ep)
                continue
            if events & selectors.EVENT_WRITE and ep.up:
                try:
                    ep.link.flush()
                except LinkClosed as exc:
                    self._link_down(ep, exc)
                    continue
                self._set_interest(ep)
            if events & selectors.EVENT_READ:
                ready.append(ep)
        self.wakeups += 1
        if ready:
            self._serve(ready)

    def _serve(self, ready: list[Endpoint]) -> None:
        """Read each endpoint with input once, within its budget: primaries first (in the
        order added), then the others starting one further along at each wake-up."""
        if len(ready) > 1:
            peers = self._peers
            n = len(peers)
            if n:
                self._turn = (self._turn + 1) % n
            rank = {id(ep): (0, i) for i, ep in enumerate(self._primaries)}
            rank.update({id(ep): (1, (i - self._turn) % n) for i, ep in enumerate(peers)})
            ready.sort(key=lambda ep: rank[id(ep)])
        for ep in ready:
            if ep.up and ep.paused_until_s is None:
                self._read(ep)

    def _run_timers(self) -> None:
        now = self.clock()
        first = True
        while self._timers and self._timers[0][0] <= now:
            if not first:
                # what arrived while the last timer ran goes before the next one: a burst of
                # due timers delays a frame by one timer's work, not by all of them
                self._poll(0.0)
            first = False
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
        """One endpoint's share of a wake-up: at most its budget's bytes or datagrams."""
        link, budget, st = ep.link, ep.budget, ep.stats
        work0 = _work(st)
        try:
            if link.datagram:
                left_bytes = budget.read_bytes
                for _ in range(budget.read_datagrams):
                    data = link.read()
                    if not data:
                        break
                    self._received(ep, data)
                    if not ep.up:
                        return
                    left_bytes -= len(data)
                    if left_bytes <= 0:
                        break
                st.refused_remote = getattr(link, "refused_datagrams", 0)
                st.rx_overflow = getattr(link, "kernel_drops", 0)
            else:
                data = link.read(budget.read_bytes) if ep._sized_read else link.read()
                if data:
                    self._received(ep, data)
        except LinkClosed as exc:
            self._link_down(ep, exc)
            return
        except LinkError as exc:
            log.warning("%s: %s", ep.name, exc)
        if budget.rate_frames_s is not None and ep.up:
            self._charge(ep, _work(st) - work0)

    def _received(self, ep: Endpoint, data: bytes) -> None:
        ep.stats.rx_bytes += len(data)
        ep.last_rx_s = self.clock()
        self.feed(ep, data)

    def _charge(self, ep: Endpoint, work: int) -> None:
        """Take ``work`` frames from the endpoint's bucket; pause it when the bucket is empty."""
        b, now = ep.budget, self.clock()
        ep.tokens = min(float(b.burst_frames), ep.tokens + (now - ep.refilled_s) * b.rate_frames_s) - work
        ep.refilled_s = now
        if ep.tokens >= 1.0:
            return
        want = min(float(b.burst_frames), max(1.0, b.rate_frames_s * RESUME_S))
        ep.paused_until_s = now + (want - ep.tokens) / b.rate_frames_s
        ep.stats.rate_pauses += 1
        self._paused.add(ep)
        self._set_interest(ep)

    def _resume(self) -> None:
        now = self.clock()
        for ep in [ep for ep in self._paused if ep.paused_until_s <= now]:
            self._paused.discard(ep)
            ep.paused_until_s = None
            if ep.up:
                self._set_interest(ep)

    def feed(self, ep: Endpoint, data: bytes) -> None:
        """Handle bytes received on ``ep`` (the read path after the link; loop thread only).
        A datagram link's ``data`` is one datagram (frames never span two)."""
        for f in ep.scanner.frames(data, datagram=ep.link.datagram):
            self._from_endpoint(ep, f)
            if not ep.up:
                return

    def _decode(self, ep: Endpoint, raw: bytes):
        """The pymavlink message of a checked frame (for the local component), or None."""
        try:
            return self._decoder.decode(bytearray(raw))
        except Exception:  # noqa: BLE001 - pymavlink raises assorted errors on odd payloads
            ep.stats.undecodable += 1
            return None

    def _from_endpoint(self, ep: Endpoint, f: Frame) -> None:
        raw, st = f.raw, ep.stats
        signing = ep.signing
        if signing is not None and signing.require_inbound:
            reason = signing.verify(raw)
            if reason is not None:
                st.signing_rejected += 1
                if reason == "bad_signature" and f.signed:
                    # a frame cut before its signature may have taken the next frame's first
                    # bytes as one: rescan them (found by fuzzing)
                    ep.scanner.rewind(SIGNATURE_BYTES)
                refused = getattr(self.local, "frame_refused", None)
                if refused is not None and f.known:
                    msg = self._decode(ep, raw)
                    if msg is not None:
                        refused(msg, ep.name, reason)
                return
        st.rx_frames += 1
        if not f.known:          # forward_unknown: unchecked, so nothing learns from it
            st.unknown_forwarded += 1
            for hook in self.frame_hooks:
                hook(raw)
            self._forward(raw, 0, 0, ep)
            return
        src = (f.sysid, f.compid)
        if src not in ep.seen:
            ep.seen.add(src)
            ep.seen_sys.add(f.sysid)
        if f.msgid != _SETUP_SIGNING:    # it carries the key: never logged
            for hook in self.frame_hooks:
                hook(raw)
        ts, tc = f.target_system, f.target_component
        local = self.local
        msg = None
        if local is None:
            for_local = False
        elif ts == 0:
            wanted = getattr(local, "wanted_ids", None)
            for_local = wanted is None or f.msgid in wanted
        else:
            for_local = ts == self.local_sysid and tc in (0, self.local_compid)
        if local is not None and f.msgid in local.intercept_ids and ts in (0, self.local_sysid):
            msg = self._decode(ep, raw)
            if msg is None:
                return
            if local.intercept(msg, ep.name):
                return
        if not (ts == self.local_sysid and tc == self.local_compid):
            sent = self._forward(raw, ts, tc, ep)
            if ts != 0 and not sent and not for_local:
                self.unroutable += 1
                st.unroutable += 1
        if for_local:
            if msg is None:
                msg = self._decode(ep, raw)
            if msg is not None:
                local.handle_message(msg, ep.name)

    def _forward(self, raw: bytes, ts: int, tc: int, source: Endpoint | None) -> bool:
        """Send ``raw`` to every endpoint it is for; True if there was one (delivered or not:
        what could not be sent is counted on that endpoint)."""
        sent = False
        for ep in self.endpoints.values():
            if ep is source:
                continue
            if ts != 0 and not ep.accepts(ts, tc):
                continue
            sent = True
            st = ep.stats
            if not ep.up:
                st.tx_link_down += 1
                continue
            link = ep.link
            if not link.can_send:
                st.tx_no_peer += 1
                continue
            data = raw if ep.signing is None or not ep.signing.sign_outbound else ep.signing.sign(raw)
            try:
                link.write(data)
            except LinkBusy:
                st.tx_full += 1
                continue
            except LinkClosed as exc:
                st.tx_errors += 1
                self._link_down(ep, exc)
                continue
            except LinkError:
                st.tx_errors += 1
                continue
            st.tx_frames += 1
            st.tx_bytes += len(data)
            if link.wants_write and not ep._events & selectors.EVENT_WRITE:
                self._set_interest(ep)
        return sent

    def _route_local(self, frame: bytes, msg) -> None:
        self.local_tx_frames += 1
        for hook in self.frame_hooks:
            hook(frame)
        ts = getattr(msg, "target_system", 0)
        tc = getattr(msg, "target_component", 0)
        if not self._forward(frame, ts, tc, None) and ts != 0:
            self.unroutable += 1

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
        ep.scanner.reset()
        self._set_interest(ep)          # unregisters it (before the descriptor is closed)
        ep.link.close()
        self._down[ep.name] = self.clock() + RECONNECT_PERIOD_S
        if self.local is not None:
            self.local.link_event(ep.name, False)

    def _try_reconnect(self) -> None:
        """Start a reconnect attempt for each link down whose time has come; a TCP connection
        in progress is waited for by the selector, not by the loop."""
        now = self.clock()
        for name, due in list(self._down.items()):
            if due > now:
                continue
            ep = self.endpoints[name]
            del self._down[name]
            try:
                done = ep.link.begin_reopen()
            except LinkError:
                self._down[name] = now + RECONNECT_PERIOD_S
                continue
            if done:
                self._reconnected(ep)
            else:
                ep.connecting_until_s = now + CONNECT_TIMEOUT_S
                self._connecting.add(ep)
                self._set_interest(ep)

    def _connect_done(self, ep: Endpoint) -> None:
        self._connecting.discard(ep)
        ep.connecting_until_s = None
        self._set_interest(ep)              # unregisters the connecting socket
        try:
            ep.link.finish_reopen()
        except LinkError:
            ep.link.close()
            self._down[ep.name] = self.clock() + RECONNECT_PERIOD_S
            return
        self._reconnected(ep)

    def _connect_failed(self, ep: Endpoint, exc: LinkError) -> None:
        log.info("endpoint %s: %s", ep.name, exc)
        self._connecting.discard(ep)
        ep.connecting_until_s = None
        self._set_interest(ep)
        ep.link.close()
        self._down[ep.name] = self.clock() + RECONNECT_PERIOD_S

    def _reconnected(self, ep: Endpoint) -> None:
        ep.up = True
        ep.last_rx_s = self.clock()
        ep.scanner.reset()
        self._set_interest(ep)
        log.info("endpoint %s reconnected", ep.name)
        if self.local is not None:
            self.local.link_event(ep.name, True)

    # -----------------------------------------------------------------------------------------

    def stats(self) -> dict[str, EndpointStats]:
        """Counters per endpoint name (live objects; read them from the loop thread or after stop)."""
        return {name: ep.stats for name, ep in self.endpoints.items()}
