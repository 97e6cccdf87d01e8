"""Router tests on real loopback sockets: a fake FC on a TCP server, two UDP peers.

They check what leaves each socket: which endpoints a frame reaches (mavlink-router's rules),
that bytes are forwarded unchanged (sequence numbers, signatures), that malformed frames are
counted and dropped, and that the companion's local component gets and sends what it should.
"""

from __future__ import annotations

import re
import select
import socket
import threading
import time

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from companion.links import SO_RXQ_OVFL, LinkAddress, LinkError, SocketLink, parse_address
from companion.router import CONNECT_TIMEOUT_S, PEER_BUDGET, EndpointBudget, Router, RouterError

pytestmark = pytest.mark.timeout(30)


class _Buf:
    def __init__(self):
        self.data = b""

    def write(self, b):
        self.data = b


def encoder(sysid: int, compid: int) -> tuple[mavlink.MAVLink, _Buf]:
    buf = _Buf()
    return mavlink.MAVLink(buf, srcSystem=sysid, srcComponent=compid), buf


def frame(mav: mavlink.MAVLink, msg) -> bytes:
    return msg.pack(mav)


class UdpPeer:
    """A UDP socket on 127.0.0.1:free port standing in for a GCS or a script."""

    def __init__(self):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.05)
        self.port = self.sock.getsockname()[1]
        self.router_addr = None

    def recv_all(self, wait_s: float = 0.3) -> list[bytes]:
        out, end = [], time.monotonic() + wait_s
        while time.monotonic() < end:
            try:
                data, addr = self.sock.recvfrom(65536)
            except TimeoutError:
                continue
            self.router_addr = addr
            out.append(data)
        return out

    def send(self, data: bytes) -> None:
        assert self.router_addr is not None, "peer must hear the router first"
        self.sock.sendto(data, self.router_addr)

    def close(self):
        self.sock.close()


class FakeFc:
    """A TCP server socket the router connects to, as ArduPilot SITL serves 5760."""

    def __init__(self):
        self.server = socket.socket()
        self.server.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self.server.bind(("127.0.0.1", 0))
        self.server.listen(1)
        self.port = self.server.getsockname()[1]
        self.conn: socket.socket | None = None

    def accept(self, timeout_s: float = 3.0) -> None:
        self.server.settimeout(timeout_s)
        self.conn, _ = self.server.accept()
        self.conn.settimeout(0.05)

    def recv_all(self, wait_s: float = 0.3) -> bytes:
        out, end = b"", time.monotonic() + wait_s
        while time.monotonic() < end:
            try:
                data = self.conn.recv(65536)
            except TimeoutError:
                continue
            if not data:
                break
            out += data
        return out

    def close(self):
        if self.conn:
            self.conn.close()
        self.server.close()


def parse(data: bytes) -> list:
    p = mavlink.MAVLink(None)
    p.robust_parsing = True
    return p.parse_buffer(data) or []


class RecordingLocal:
    """A stand-in for the companion component that records what the router hands it."""

    def __init__(self, consume_ids=frozenset()):
        self.intercept_ids = frozenset({mavlink.MAVLINK_MSG_ID_COMMAND_LONG})
        self.consume_commands = consume_ids
        self.handled: list[tuple[str, str]] = []
        self.intercepted: list[int] = []
        self.events: list[tuple[str, bool]] = []

    def intercept(self, msg, source):
        if msg.command in self.consume_commands:
            self.intercepted.append(msg.command)
            return True
        return False

    def handle_message(self, msg, source):
        self.handled.append((msg.get_type(), source))

    def link_event(self, source, up):
        self.events.append((source, up))


@pytest.fixture
def rig():
    """Router with endpoints fc (TCP client), gcs and script (udpout), running in a thread."""
    fc, gcs, script = FakeFc(), UdpPeer(), UdpPeer()
    router = Router()
    local = RecordingLocal(consume_ids={mavlink.MAV_CMD_DO_GRIPPER})
    router.attach(local)
    try:
        accept = threading.Thread(target=fc.accept)
        accept.start()
        router.add_endpoint("fc", f"tcp:127.0.0.1:{fc.port}")
        accept.join()
        router.add_endpoint("gcs", f"udpout:127.0.0.1:{gcs.port}")
        router.add_endpoint("script", f"udpout:127.0.0.1:{script.port}")
        router.start()
        yield router, local, fc, gcs, script
    finally:
        router.stop()
        fc.close()
        gcs.close()
        script.close()


def introduce(fc, gcs, script):
    """FC heartbeat out to both peers; each peer answers with its own heartbeat."""
    fc_mav, _ = encoder(1, 1)
    hb = frame(fc_mav, fc_mav.heartbeat_encode(13, 3, 0, 0, 3))
    fc.conn.sendall(hb)
    got_g, got_s = gcs.recv_all(), script.recv_all()
    g_mav, _ = encoder(255, 190)
    s_mav, _ = encoder(245, 190)
    gcs.send(frame(g_mav, g_mav.heartbeat_encode(6, 8, 0, 0, 4)))
    script.send(frame(s_mav, s_mav.heartbeat_encode(6, 8, 0, 0, 4)))
    return hb, got_g, got_s, g_mav, s_mav, fc_mav


def drain(fc, gcs, script):
    fc.recv_all(0.15)
    gcs.recv_all(0.05)
    script.recv_all(0.05)


def test_broadcast_reaches_every_other_endpoint_byte_for_byte(rig):
    router, local, fc, gcs, script = rig
    hb, got_g, got_s, *_ = introduce(fc, gcs, script)
    assert got_g == [hb]
    assert got_s == [hb]
    from_peers = parse(fc.recv_all())
    # both peer heartbeats reach the FC, neither is echoed to its own sender
    assert sorted(m.get_srcSystem() for m in from_peers) == [245, 255]
    assert all(m.get_srcSystem() != 245 for m in parse(b"".join(script.recv_all(0.2))))
    assert ("HEARTBEAT", "fc") in local.handled


def test_targeted_frames_go_only_where_the_target_was_heard(rig):
    router, local, fc, gcs, script = rig
    _, _, _, g_mav, s_mav, fc_mav = introduce(fc, gcs, script)
    drain(fc, gcs, script)
    cmd = frame(g_mav, g_mav.command_long_encode(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0))
    gcs.send(cmd)
    assert fc.recv_all() == cmd               # to the FC, unchanged
    assert script.recv_all(0.2) == []         # not to the script endpoint
    ack = frame(fc_mav, fc_mav.command_ack_encode(400, 0, 0, 0, 245, 190))
    fc.conn.sendall(ack)
    assert script.recv_all() == [ack]
    assert gcs.recv_all(0.2) == []
    # a target nobody has heard is dropped and counted
    before = router.unroutable
    fc.conn.sendall(frame(fc_mav, fc_mav.command_ack_encode(400, 0, 0, 0, 77, 1)))
    assert gcs.recv_all(0.2) == [] and script.recv_all(0.1) == []
    assert router.unroutable == before + 1


def test_sequence_numbers_and_signatures_survive(rig):
    router, local, fc, gcs, script = rig
    introduce(fc, gcs, script)
    drain(fc, gcs, script)
    signer, _ = encoder(1, 1)
    signer.signing.secret_key = bytes(range(32))
    signer.signing.link_id = 3
    signer.signing.sign_outgoing = True
    signer.signing.timestamp = 1_000_000
    signer.seq = 200
    frames = [frame(signer, signer.attitude_encode(i, 0.1, 0.2, 0.3, 0, 0, 0)) for i in range(5)]
    assert frames[0][0] == 0xFD and frames[0][2] & 0x01   # MAVLink 2, signed flag
    fc.conn.sendall(b"".join(frames))
    assert gcs.recv_all() == frames
    assert script.recv_all() == frames


def test_malformed_frame_is_counted_and_dropped(rig):
    router, local, fc, gcs, script = rig
    _, _, _, _, _, fc_mav = introduce(fc, gcs, script)
    drain(fc, gcs, script)
    good1 = frame(fc_mav, fc_mav.attitude_encode(1, 0, 0, 0, 0, 0, 0))
    bad = bytearray(frame(fc_mav, fc_mav.attitude_encode(2, 0, 0, 0, 0, 0, 0)))
    bad[-1] ^= 0xFF
    good2 = frame(fc_mav, fc_mav.attitude_encode(3, 0, 0, 0, 0, 0, 0))
    fc.conn.sendall(good1 + bytes(bad) + b"\x00garbage" + good2)
    assert gcs.recv_all() == [good1, good2]
    assert router.endpoints["fc"].stats.malformed >= 1


def test_unknown_message_id_is_dropped_and_counted(rig):
    router, local, fc, gcs, script = rig
    _, _, _, _, _, fc_mav = introduce(fc, gcs, script)
    drain(fc, gcs, script)
    raw = bytearray(frame(fc_mav, fc_mav.heartbeat_encode(13, 3, 0, 0, 3)))
    raw[7:10] = (0xABCD).to_bytes(3, "little")     # a message id no dialect defines
    raw[5] = 99                                    # from a system nobody has heard
    hb = frame(fc_mav, fc_mav.heartbeat_encode(13, 3, 0, 0, 3))
    fc.conn.sendall(bytes(raw) + hb)
    assert gcs.recv_all() == [hb]                  # its CRC cannot be checked: not forwarded
    st = router.endpoints["fc"].stats
    assert st.unknown_id == 1 and st.unknown_forwarded == 0 and st.malformed == 0
    assert 99 not in router.endpoints["fc"].seen_sys


def test_an_endpoint_may_forward_unknown_ids_unchecked_and_learns_nothing_from_them():
    router = Router()
    a, b = UdpPeer(), UdpPeer()
    try:
        legacy = router.add_endpoint("legacy", f"udpout:127.0.0.1:{a.port}", forward_unknown=True)
        router.add_endpoint("gcs", f"udpout:127.0.0.1:{b.port}")
        mav, _ = encoder(42, 1)
        raw = bytearray(frame(mav, mav.heartbeat_encode(13, 3, 0, 0, 3)))
        raw[7:10] = (0xABCD).to_bytes(3, "little")
        false_start = b"\xfd\x09\x00\x00\x00\x2a\x01\xcd\xab\x00" + frame(mav, mav.heartbeat_encode(1, 2, 0, 0, 3))
        router.feed(legacy, bytes(raw))
        router.feed(legacy, false_start)           # an unknown-id candidate hiding a valid frame
        got = b.recv_all()
        assert got[0] == bytes(raw)
        assert [m.get_type() for m in parse(b"".join(got[1:]))] == ["HEARTBEAT"]
        assert legacy.stats.unknown_forwarded == 1 and legacy.stats.bad_header == 1
        assert legacy.seen == {(42, 1)}             # learned from the valid heartbeat only
        assert legacy.stats.rx_frames == 2
    finally:
        router.stop()
        a.close()
        b.close()


def test_each_kind_of_malformed_input_is_counted_by_reason():
    router = Router()
    peer = UdpPeer()
    try:
        ep = router.add_endpoint("gcs", f"udpout:127.0.0.1:{peer.port}")
        mav, _ = encoder(255, 190)
        good = frame(mav, mav.command_long_encode(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0))
        bad_crc = bytearray(good)
        bad_crc[-1] ^= 0x55
        # a SYSTEM_TIME (12-byte payload) claiming 40 bytes: longer than its message
        long = b"\xfd\x28\x00\x00\x00\xff\xbe\x02\x00\x00" + bytes(42)
        flags = bytearray(good)
        flags[2] = 0x80                                # an incompat flag nobody defined
        router.feed(ep, bytes(bad_crc) + good)
        router.feed(ep, long + good)
        router.feed(ep, bytes(flags) + good)
        router.feed(ep, good + good[:20])             # a frame cut by its datagram's end
        router.feed(ep, bytes(300) + good)             # bytes that start no frame
        st = ep.stats
        assert (st.bad_crc, st.bad_length, st.bad_header, st.truncated) == (1, 1, 1, 1)
        assert st.rx_frames == 5 and st.junk_bytes >= 300
        assert st.drops()["bad_crc"] == 1 and st.malformed == 4
    finally:
        router.stop()
        peer.close()


def test_local_component_receives_and_intercepts(rig):
    router, local, fc, gcs, script = rig
    _, _, _, g_mav, s_mav, _ = introduce(fc, gcs, script)
    drain(fc, gcs, script)
    # addressed to the companion 1/191: delivered locally, not forwarded to the FC
    script.send(frame(s_mav, s_mav.command_long_encode(1, 191, 31010, 0, 1, 0, 0, 0, 0, 0, 0)))
    # DO_GRIPPER for component 0 (what MAVSDK's gripper plugin sends): intercepted
    script.send(frame(s_mav, s_mav.command_long_encode(1, 0, 211, 0, 2, 1, 0, 0, 0, 0, 0)))
    assert fc.recv_all() == b""
    assert ("COMMAND_LONG", "script") in local.handled
    assert local.intercepted == [211]
    assert gcs.recv_all(0.1) == []


def test_send_local_routes_from_another_thread(rig):
    router, local, fc, gcs, script = rig
    introduce(fc, gcs, script)
    drain(fc, gcs, script)
    me, _ = encoder(1, 191)
    hb = frame(me, me.heartbeat_encode(18, 8, 0, 3, 4))
    router.send_local(hb)                       # broadcast: every endpoint
    assert gcs.recv_all() == [hb] and script.recv_all(0.1) == [hb]
    assert parse(fc.recv_all())[0].get_srcComponent() == 191
    ack = frame(me, me.command_ack_encode(31010, 2, 0, 0, 245, 190))
    router.send_local(ack)                      # targeted: only where 245 was heard
    assert script.recv_all() == [ack]
    assert gcs.recv_all(0.1) == []


def test_fc_link_drop_is_reported_and_reconnected(rig):
    router, local, fc, gcs, script = rig
    introduce(fc, gcs, script)
    drain(fc, gcs, script)
    fc.conn.close()
    deadline = time.monotonic() + 3
    while ("fc", False) not in local.events and time.monotonic() < deadline:
        time.sleep(0.02)
    assert ("fc", False) in local.events
    fc.accept(timeout_s=5)                     # the router retries once a second
    deadline = time.monotonic() + 3
    while ("fc", True) not in local.events and time.monotonic() < deadline:
        time.sleep(0.02)
    assert local.events[-1] == ("fc", True)
    fc_mav, _ = encoder(1, 1)
    hb = frame(fc_mav, fc_mav.heartbeat_encode(13, 3, 0, 0, 3))
    fc.conn.sendall(hb)
    assert gcs.recv_all() == [hb]


def test_timers_run_in_loop_thread():
    router = Router()
    hits: list[int] = []
    try:
        router.start()
        router.call_every(0.02, lambda: hits.append(threading.get_ident()))
        time.sleep(0.3)
    finally:
        router.stop()
    assert len(hits) >= 5
    assert threading.get_ident() not in hits


def test_bad_setup_is_refused():
    with pytest.raises(ValueError):
        Router().call_every(0, lambda: None)
    r = Router()
    try:
        peer = UdpPeer()
        r.add_endpoint("gcs", f"udpout:127.0.0.1:{peer.port}")
        with pytest.raises(RouterError):
            r.add_endpoint("gcs", f"udpout:127.0.0.1:{peer.port}")
        with pytest.raises(RouterError):
            r.send_local(b"\xfd\x00garbage")
    finally:
        r.stop()
        peer.close()


@pytest.mark.parametrize("colon, url, expected", [
    ("tcp:127.0.0.1:5760", "tcpout://127.0.0.1:5760", LinkAddress("tcp", "127.0.0.1", 5760)),
    ("udpin:0.0.0.0:14550", "udpin://0.0.0.0:14550", LinkAddress("udpin", "0.0.0.0", 14550)),
    ("udpout:localhost:14540", "udpout://localhost:14540", LinkAddress("udpout", "localhost", 14540)),
    ("serial:/dev/ttyUSB0:921600", "serial:///dev/ttyUSB0:921600",
     LinkAddress("serial", device="/dev/ttyUSB0", baud=921600)),
])
def test_both_address_forms_name_the_same_link(colon, url, expected):
    assert parse_address(colon) == parse_address(url) == expected
    assert str(expected) == colon and expected.url == url       # and each form prints back


@pytest.mark.parametrize("address, expected", [
    ("tcp://10.0.0.2:5760", LinkAddress("tcp", "10.0.0.2", 5760)),
    ("tcpout:fc.local:5760", LinkAddress("tcp", "fc.local", 5760)),
    ("TCPOUT://127.0.0.1:5760", LinkAddress("tcp", "127.0.0.1", 5760)),
    ("/dev/pts/7", LinkAddress("serial", device="/dev/pts/7", baud=57600)),
    ("/dev/ttyAMA0:921600", LinkAddress("serial", device="/dev/ttyAMA0", baud=921600)),
    ("serial:/dev/ttyS1", LinkAddress("serial", device="/dev/ttyS1", baud=57600)),
    ("udpin:127.0.0.1:0", LinkAddress("udpin", "127.0.0.1", 0)),
])
def test_other_spellings_a_user_may_type(address, expected):
    assert parse_address(address) == expected


@pytest.mark.parametrize("address, says", [
    ("", "empty"),
    ("tcp:5760", "HOST:PORT"),
    ("tcpout://5760", "HOST:PORT"),
    ("tcp:host:notaport", "not a number"),
    ("tcp:h:70000", "outside 1..65535"),
    ("tcp:h:0", "outside 1..65535"),
    ("udp:127.0.0.1:14550", "ambiguous"),
    ("udp://:14540", "ambiguous"),
    ("tcpin://0.0.0.0:5760", "connects to a TCP server"),
    ("bluetooth:aa:bb", "unknown scheme"),
    ("tcp:[::1]:5760", "IPv6"),
    ("tcp:/127.0.0.1:5760", "not a host name"),
    ("udpout://127.0.0.1:14540/x", "not a number"),
    (" tcp:127.0.0.1:5760", "whitespace"),
    ("serial:ttyUSB0:57600", "absolute path"),
    ("serial:/dev/x:fast", "not a number"),
    ("serial:/dev/x:0", "positive"),
    ("5760", "SCHEME"),
])
def test_bad_addresses_raise_link_error_saying_why(address, says):
    with pytest.raises(LinkError, match=re.escape(says)):
        parse_address(address)


def test_a_socket_link_has_no_url():
    a, b = socket.socketpair()
    link = SocketLink(a, "sim")
    try:
        assert str(link.address) == "socket:sim" and not link.datagram
        with pytest.raises(LinkError):
            _ = link.address.url
    finally:
        link.close()
        b.close()


def test_connect_refused_raises_link_error():
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()                                   # nothing listens there now
    with pytest.raises(LinkError):
        Router().add_endpoint("fc", f"tcp:127.0.0.1:{port}")


def test_endpoint_can_wait_for_its_server():
    server = socket.socket()
    server.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    server.bind(("127.0.0.1", 0))                     # bound, not listening: refused
    port = server.getsockname()[1]
    router = Router()
    local = RecordingLocal()
    router.attach(local)
    conn = None
    try:
        with pytest.raises(LinkError):
            router.add_endpoint("fc", f"tcp:127.0.0.1:{port}")
        ep = router.add_endpoint("fc", f"tcp:127.0.0.1:{port}", wait=True)
        assert not ep.up
        router.start()
        time.sleep(0.3)
        server.listen(1)
        server.settimeout(5)
        conn, _ = server.accept()
        deadline = time.monotonic() + 3
        while ("fc", True) not in local.events and time.monotonic() < deadline:
            time.sleep(0.02)
        assert local.events == [("fc", True)] and ep.up
        with pytest.raises(LinkError):
            router.add_endpoint("bad", "tcp:nowhere", wait=True)
    finally:
        router.stop()
        if conn:
            conn.close()
        server.close()


# ---------------------------------------------------------------------------------------------
# Budgets and fairness: a runner's clock (the router reads time only through it), socketpair
# and UDP links, run_once driven by the test


class FakeClock:
    def __init__(self, t_s: float = 100.0):
        self.t_s = t_s

    def __call__(self) -> float:
        return self.t_s


def record_select_timeouts(router: Router) -> list[float]:
    """Make the router's selector record each timeout it is asked to sleep, and not sleep."""
    seen: list[float] = []
    real = router._sel.select

    def select(timeout=None):
        seen.append(timeout)
        return real(0)

    router._sel.select = select
    return seen


def flood(peer: UdpPeer, to_port: int, frames: list[bytes]) -> None:
    for f in frames:
        peer.sock.sendto(f, ("127.0.0.1", to_port))


def heartbeats(sysid: int, n: int) -> list[bytes]:
    mav, _ = encoder(sysid, 190)
    return [frame(mav, mav.heartbeat_encode(6, 8, 0, 0, 4)) for _ in range(n)]


@pytest.fixture
def paired():
    """Router on a fake clock: ``fc`` = a socketpair stream (primary), ``gcs`` and ``scripts``
    udpout to two UdpPeers."""
    clock = FakeClock()
    router = Router(clock=clock)
    fc_end, fc_peer = socket.socketpair()
    fc_peer.settimeout(0.2)
    gcs, scripts = UdpPeer(), UdpPeer()
    try:
        router.add_endpoint("fc", SocketLink(fc_end, "fc"))
        router.add_endpoint("gcs", f"udpout:127.0.0.1:{gcs.port}")
        router.add_endpoint("scripts", f"udpout:127.0.0.1:{scripts.port}")
        yield router, clock, fc_peer, gcs, scripts
    finally:
        router.stop()
        fc_peer.close()
        gcs.close()
        scripts.close()


def test_the_fc_link_is_served_first_and_a_flooded_peer_takes_one_budget_per_wakeup(paired):
    router, clock, fc_peer, gcs, scripts = paired
    gcs_ep = router.endpoints["gcs"]
    assert router.endpoints["fc"].primary and not gcs_ep.primary
    flood(gcs, gcs_ep.link.local_port, heartbeats(255, 400))
    fc_mav, _ = encoder(1, 1)
    att = frame(fc_mav, fc_mav.attitude_encode(7, 0, 0, 0, 0, 0, 0))
    fc_peer.sendall(att)
    time.sleep(0.05)                          # every datagram is in the socket's buffer
    router.run_once(0)
    got = scripts.recv_all(0.2)
    assert got[0] == att                      # the FC's frame went out before any of the flood
    assert gcs_ep.stats.rx_frames == PEER_BUDGET.read_datagrams == len(got) - 1
    router.run_once(0)
    assert gcs_ep.stats.rx_frames == 2 * PEER_BUDGET.read_datagrams    # the rest waits its turn


def test_peers_take_turns(paired):
    router, clock, fc_peer, gcs, scripts = paired
    a, b = router.endpoints["gcs"], router.endpoints["scripts"]
    flood(gcs, a.link.local_port, heartbeats(255, 200))
    flood(scripts, b.link.local_port, heartbeats(245, 200))
    time.sleep(0.05)
    for _ in range(5):
        router.run_once(0)
        assert a.stats.rx_frames == b.stats.rx_frames    # one budget each per wake-up
    assert a.stats.rx_frames == 5 * PEER_BUDGET.read_datagrams


def test_a_peer_over_its_rate_is_not_read_until_its_bucket_refills_and_the_loop_sleeps(paired):
    router, clock, fc_peer, gcs, scripts = paired
    ep = router.endpoints["gcs"]
    ep.budget = EndpointBudget(rate_frames_s=100.0, burst_frames=40)
    ep.tokens = 40.0
    flood(gcs, ep.link.local_port, heartbeats(255, 300))
    time.sleep(0.05)
    timeouts = record_select_timeouts(router)
    for _ in range(10):
        router.run_once(0)
    taken = ep.stats.rx_frames
    assert 40 <= taken <= 40 + PEER_BUDGET.read_datagrams and ep.stats.rate_pauses == 1
    assert ep.paused_until_s > clock.t_s
    timeouts.clear()
    router.run_once(5.0)                      # idle but for the paused peer: sleep until it refills
    assert timeouts == [pytest.approx(ep.paused_until_s - clock.t_s)] and timeouts[0] > 0
    assert ep.stats.rx_frames == taken
    clock.t_s += 0.3                          # 30 frames' worth of refill
    for _ in range(10):
        router.run_once(0)
    assert 30 <= ep.stats.rx_frames - taken <= 30 + PEER_BUDGET.read_datagrams


def test_an_idle_loop_sleeps_until_the_next_timer(paired):
    router, clock, *_ = paired
    timeouts = record_select_timeouts(router)
    router.run_once(0.5)
    router.call_every(0.2, lambda: None)
    router.run_once(0.5)                      # runs the queued call_every
    router.run_once(0.5)
    assert timeouts == [0.5, 0.5, pytest.approx(0.2)]


@pytest.mark.skipif(SO_RXQ_OVFL is None, reason="SO_RXQ_OVFL is Linux only")
def test_every_datagram_of_a_flood_is_either_accepted_or_counted_as_a_kernel_drop(paired):
    router, clock, fc_peer, gcs, scripts = paired
    ep = router.endpoints["gcs"]
    ep.budget = EndpointBudget(rate_frames_s=50.0, burst_frames=20)
    ep.tokens = 20.0
    ep.link._sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
    sent = 2000
    flood(gcs, ep.link.local_port, heartbeats(255, sent))
    for _ in range(2000):                     # until the socket is empty
        clock.t_s += 1.0
        router.run_once(0)
        if not select.select([ep.link.fileno()], [], [], 0)[0]:
            break
    # the kernel reports its drop count with the next datagram it queues after them
    flood(gcs, ep.link.local_port, heartbeats(255, 1))
    time.sleep(0.02)
    clock.t_s += 1.0
    router.run_once(0)
    st = ep.stats
    assert st.rx_overflow > 0 and st.rx_frames > 0
    assert st.rx_frames + st.rx_overflow == sent + 1


def test_a_stream_peer_that_does_not_read_gets_a_bounded_backlog_and_counted_drops(paired):
    router, clock, fc_peer, gcs, scripts = paired
    fc = router.endpoints["fc"]
    fc.link._sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 4096)
    fc.link.max_backlog_bytes = 4096
    gcs_ep = router.endpoints["gcs"]
    mav, _ = encoder(255, 190)
    cmds = [frame(mav, mav.command_long_encode(0, 0, 31999, 0, i, 0, 0, 0, 0, 0, 0)) for i in range(3000)]
    router.feed(gcs_ep, b"".join(cmds))       # broadcasts: every one is meant for the FC link
    st = fc.stats
    assert st.tx_full > 0 and st.tx_frames + st.tx_full == len(cmds)
    assert fc.link.backlog_bytes <= 4096
    # once the peer reads, the backlog goes out in order, whole frames only
    received = b""
    for _ in range(200):
        router.run_once(0)
        try:
            received += fc_peer.recv(1 << 20)
        except TimeoutError:
            pass
        if not fc.link.wants_write and len(parse(received)) == st.tx_frames:
            break
    msgs = parse(received)
    assert len(msgs) == st.tx_frames and not fc.link.wants_write
    seqs = [int(m.param1) for m in msgs]
    assert seqs == sorted(seqs)


def test_frames_for_a_udp_endpoint_with_no_peer_yet_are_counted():
    router = Router()
    peer = UdpPeer()
    try:
        waiting = router.add_endpoint("gcs", "udpin:127.0.0.1:0")
        src = router.add_endpoint("scripts", f"udpout:127.0.0.1:{peer.port}")
        router.feed(src, heartbeats(245, 1)[0])
        assert waiting.stats.tx_no_peer == 1 and waiting.stats.drops()["tx_no_peer"] == 1
    finally:
        router.stop()
        peer.close()


def test_a_stream_frame_split_over_reads_is_forwarded_once_whole(paired):
    router, clock, fc_peer, gcs, scripts = paired
    fc_mav, _ = encoder(1, 1)
    att = frame(fc_mav, fc_mav.attitude_encode(7, 0, 0, 0, 0, 0, 0))
    fc_peer.sendall(att[:11])
    time.sleep(0.02)
    router.run_once(0)
    assert router.endpoints["fc"].scanner.pending_bytes == 11
    fc_peer.sendall(att[11:])
    time.sleep(0.02)
    router.run_once(0)
    assert gcs.recv_all(0.2) == [att]


def test_a_false_start_at_a_datagrams_end_does_not_hold_the_next_datagram(paired):
    router, clock, fc_peer, gcs, scripts = paired
    ep = router.endpoints["gcs"]
    port = ep.link.local_port
    gcs.sock.sendto(b"\xfd\xff\x00\x00\x00\xff\xbe\x4c\x00\x00", ("127.0.0.1", port))  # claims 255 bytes
    cmd = heartbeats(255, 1)[0]
    gcs.sock.sendto(cmd, ("127.0.0.1", port))
    time.sleep(0.02)
    router.run_once(0)
    assert fc_peer.recv(4096) == cmd
    assert ep.stats.truncated == 1 and ep.stats.rx_frames == 1


def test_bad_budgets_are_refused():
    for kwargs in ({"read_bytes": 0}, {"read_datagrams": -1}, {"rate_frames_s": 0.0},
                   {"rate_frames_s": float("inf")}, {"burst_frames": 1.5}):
        with pytest.raises(ValueError, match="EndpointBudget"):
            EndpointBudget(**kwargs)


def test_a_serial_link_on_a_pty_carries_frames_both_ways():
    import os
    import tty

    master, slave = os.openpty()
    tty.setraw(master)
    os.set_blocking(master, False)
    router = Router()
    peer = UdpPeer()
    try:
        fc = router.add_endpoint("fc", f"serial:{os.ttyname(slave)}:921600")
        gcs = router.add_endpoint("gcs", f"udpout:127.0.0.1:{peer.port}")
        assert fc.link.max_backlog_bytes == 46080       # half a second of wire at 921600 baud
        router.start()
        fc_mav, _ = encoder(1, 1)
        hb = frame(fc_mav, fc_mav.heartbeat_encode(13, 3, 0, 0, 3))
        os.write(master, hb[:9])
        time.sleep(0.05)
        os.write(master, hb[9:])
        assert peer.recv_all() == [hb]
        g_mav, _ = encoder(255, 190)
        cmd = frame(g_mav, g_mav.command_long_encode(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0))
        peer.send(cmd)
        deadline, got = time.monotonic() + 2, b""
        while len(got) < len(cmd) and time.monotonic() < deadline:
            time.sleep(0.02)
            try:
                got += os.read(master, 4096)
            except BlockingIOError:
                pass
        assert got == cmd and gcs.stats.rx_frames == 1
    finally:
        router.stop()
        peer.close()
        os.close(master)
        os.close(slave)


def test_input_that_arrives_during_a_timer_is_served_before_the_next_timer(paired):
    router, clock, fc_peer, gcs, scripts = paired
    fc_mav, _ = encoder(1, 1)
    att = frame(fc_mav, fc_mav.attitude_encode(7, 0, 0, 0, 0, 0, 0))
    seen_by_second: list[int] = []
    router.call_every(1.0, lambda: fc_peer.sendall(att), first_s=0.5)
    router.call_every(1.0, lambda: seen_by_second.append(router.endpoints["fc"].stats.rx_frames),
                      first_s=0.5)
    router.run_once(0)                  # the queued call_every registrations
    clock.t_s += 0.5                    # both due now
    router.run_once(0)
    assert seen_by_second == [1]
    assert gcs.recv_all(0.2) == [att]


def test_a_local_component_may_name_the_broadcasts_it_wants(paired):
    router, clock, fc_peer, gcs, scripts = paired
    local = RecordingLocal()
    local.wanted_ids = frozenset({mavlink.MAVLINK_MSG_ID_HEARTBEAT})
    router.attach(local)
    fc_mav, _ = encoder(1, 1)
    att = frame(fc_mav, fc_mav.attitude_encode(7, 0, 0, 0, 0, 0, 0))
    hb = frame(fc_mav, fc_mav.heartbeat_encode(13, 3, 0, 0, 3))
    g_mav, _ = encoder(255, 190)
    probe = frame(g_mav, g_mav.command_long_encode(1, 191, 512, 0, 148, 0, 0, 0, 0, 0, 0))
    router.feed(router.endpoints["fc"], att + hb)
    router.feed(router.endpoints["gcs"], probe)
    assert local.handled == [("HEARTBEAT", "fc"), ("COMMAND_LONG", "gcs")]   # addressed: always
    assert scripts.recv_all(0.2)[:2] == [att, hb]           # forwarded all the same


def test_a_link_whose_read_takes_no_size_is_read_whole():
    class OldLink(SocketLink):
        def read(self):                       # a Link subclass written before read(max_bytes)
            return super().read(1 << 16)

    router = Router()
    a, b = socket.socketpair()
    peer = UdpPeer()
    try:
        ep = router.add_endpoint("fc", OldLink(a, "old"))
        router.add_endpoint("gcs", f"udpout:127.0.0.1:{peer.port}")
        hbs = heartbeats(1, 400)                  # 8,400 bytes: more than the FC's budget
        b.sendall(b"".join(hbs))
        time.sleep(0.02)
        router.run_once(0)
        assert ep.stats.rx_frames == 400
    finally:
        router.stop()
        b.close()
        peer.close()


def test_a_reconnect_in_progress_does_not_hold_the_loop():
    server = socket.socket()
    server.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    server.bind(("127.0.0.1", 0))                     # bound, not listening: refused
    port = server.getsockname()[1]
    clock = FakeClock()
    router = Router(clock=clock)
    local = RecordingLocal()
    router.attach(local)
    peers, queued = [UdpPeer(), UdpPeer()], []
    try:
        fc = router.add_endpoint("fc", f"tcp:127.0.0.1:{port}", wait=True)
        a = router.add_endpoint("a", f"udpout:127.0.0.1:{peers[0].port}")
        router.add_endpoint("b", f"udpout:127.0.0.1:{peers[1].port}")
        server.listen(0)                              # a full accept queue: SYNs go unanswered
        for _ in range(2):
            c = socket.socket()
            c.setblocking(False)
            c.connect_ex(("127.0.0.1", port))
            queued.append(c)
        time.sleep(0.05)
        clock.t_s += 1.0                              # the reconnect attempt is due
        router.run_once(0)
        assert not fc.up and fc.connecting_until_s is not None     # in progress, not waited for
        router.feed(a, heartbeats(255, 1)[0])          # and the others are routed meanwhile
        assert len(peers[1].recv_all(0.2)) == 1
        conns = [server.accept()[0] for _ in range(len(queued))]    # room in the queue again
        deadline = time.monotonic() + 5
        while not fc.up and time.monotonic() < deadline:
            router.run_once(0.1)                      # the SYN is sent again about 1 s later
            if select.select([server], [], [], 0)[0]:
                conns.append(server.accept()[0])
        assert fc.up and local.events == [("fc", True)]
        for c in conns:
            c.close()
    finally:
        router.stop()
        server.close()
        for c in queued:
            c.close()
        for p in peers:
            p.close()


def test_a_reconnect_that_gets_no_answer_is_given_up_and_retried():
    server = socket.socket()
    server.bind(("127.0.0.1", 0))
    port = server.getsockname()[1]
    clock = FakeClock()
    router = Router(clock=clock)
    queued = []
    try:
        fc = router.add_endpoint("fc", f"tcp:127.0.0.1:{port}", wait=True)
        server.listen(0)
        for _ in range(2):
            c = socket.socket()
            c.setblocking(False)
            c.connect_ex(("127.0.0.1", port))
            queued.append(c)
        time.sleep(0.05)
        clock.t_s += 1.0
        router.run_once(0)
        assert fc.connecting_until_s is not None
        clock.t_s += CONNECT_TIMEOUT_S
        router.run_once(0)
        assert fc.connecting_until_s is None and not fc.up and "fc" in router._down
    finally:
        router.stop()
        server.close()
        for c in queued:
            c.close()
