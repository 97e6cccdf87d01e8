"""Router tests on real loopback sockets: a fake FC on a TCP server, two UDP peers.

They check what leaves each socket: which endpoints a frame reaches (mavlink-router's rules),
that bytes are forwarded unchanged (sequence numbers, signatures), that malformed frames are
counted and dropped, and that the companion's local component gets and sends what it should.
"""

from __future__ import annotations

import re
import socket
import threading
import time

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from companion.links import LinkAddress, LinkError, SocketLink, parse_address
from companion.router import Router, RouterError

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


def test_unknown_message_id_is_forwarded_as_broadcast(rig):
    router, local, fc, gcs, script = rig
    _, _, _, _, _, fc_mav = introduce(fc, gcs, script)
    drain(fc, gcs, script)
    raw = bytearray(frame(fc_mav, fc_mav.heartbeat_encode(13, 3, 0, 0, 3)))
    raw[7:10] = (0xABCD).to_bytes(3, "little")     # a message id no dialect defines
    fc.conn.sendall(bytes(raw))
    assert gcs.recv_all() == [bytes(raw)]
    assert router.endpoints["fc"].stats.unknown_id == 1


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
