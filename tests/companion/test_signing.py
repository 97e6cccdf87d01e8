"""Who may command the robot: MAVLink 2 signing on the ground-station endpoint, loopback-only
scripts endpoint, key files.

The rig is the real router with the real companion component, a TCP server standing in for the
FC, and a pymavlink ``mavutil`` ground station on a free UDP port with (or without) the key. The
tests check what reaches the FC socket, what the ground station can parse with its key (so what
it gets was signed), and the counters.
"""

from __future__ import annotations

import os
import socket
import threading
import time

import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from companion.component import CompanionComponent
from companion.links import LinkError
from companion.router import Router
from companion.signing import (
    EndpointSigning,
    SigningError,
    key_from_passphrase,
    load_key,
    now_timestamp_10us,
)
from tests.companion.test_router import FakeFc, encoder, frame, parse
from tests.mavproxy_exe import MAVPROXY, needs_mavproxy

pytestmark = pytest.mark.timeout(60)

KEY = key_from_passphrase("morphogear-test")
DO_SET_MODE = mavlink.MAV_CMD_DO_SET_MODE


def _free_udp_port() -> int:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


def gcs_client(port: int):
    """A pymavlink ground station (255/190) listening where the router's gcs endpoint sends."""
    return mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=255,
                                      source_component=190, dialect="ardupilotmega")


def recv_types(m, types, wait_s=1.0) -> list:
    out, end = [], time.monotonic() + wait_s
    while time.monotonic() < end:
        msg = m.recv_match(type=types, blocking=True, timeout=0.05)
        if msg is not None:
            out.append(msg)
    return out


@pytest.fixture
def signed_rig():
    """Router + real companion component; fc = TCP server; gcs endpoint requires the key."""
    fc = FakeFc()
    gcs_port = _free_udp_port()
    gcs = gcs_client(gcs_port)
    router = Router()
    comp = CompanionComponent(fc_timeout_s=30, gcs_timeout_s=30)
    comp.attach(router)
    signing = EndpointSigning(KEY, link_id=2)
    try:
        accept = threading.Thread(target=fc.accept)
        accept.start()
        router.add_endpoint("fc", f"tcp:127.0.0.1:{fc.port}")
        accept.join()
        router.add_endpoint("gcs", f"udpout:127.0.0.1:{gcs_port}", signing=signing)
        router.start()
        fc_mav, _ = encoder(1, 1)
        fc.conn.sendall(frame(fc_mav, fc_mav.heartbeat_encode(13, 3, 0, 0, 3)))
        hb = gcs.recv_match(type="HEARTBEAT", blocking=True, timeout=3)
        assert hb is not None and hb._signed is False, "the GCS hears nothing"
        # mavutil switches to MAVLink 2 on the first v2 frame it hears; sign from then on (and
        # reject unsigned frames: pymavlink's default once a key is set)
        assert gcs.mavlink20()
        gcs.setup_signing(KEY, sign_outgoing=True)
        yield router, comp, fc, gcs, signing, fc_mav
    finally:
        router.stop()
        fc.close()
        gcs.close()


def _set_mode_commands(fc) -> list:
    return [m for m in parse(fc.recv_all(0.5)) if m.get_type() == "COMMAND_LONG" and m.command == DO_SET_MODE]


def test_signed_ground_station_commands_and_gets_signed_telemetry(signed_rig):
    router, comp, fc, gcs, signing, fc_mav = signed_rig
    fc.recv_all(0.1)
    gcs.mav.command_long_send(1, 1, DO_SET_MODE, 0, 1, 4, 0, 0, 0, 0, 0)
    got = _set_mode_commands(fc)
    assert len(got) == 1 and got[0].param2 == 4
    assert got[0].get_msgbuf()[2] & mavlink.MAVLINK_IFLAG_SIGNED     # forwarded as signed, unchanged
    # FC telemetry keeps flowing to the signed GCS: it parses only frames signed with its key
    for i in range(3):
        fc.conn.sendall(frame(fc_mav, fc_mav.attitude_encode(i, 0.1, 0.2, 0.3, 0, 0, 0)))
    atts = recv_types(gcs, "ATTITUDE", 0.6)
    assert len(atts) == 3 and all(a._signed for a in atts)
    assert signing.tx_signed >= 4 and router.endpoints["gcs"].stats.signing_rejected == 0


def test_unsigned_replayed_and_wrong_key_commands_are_refused_with_reasons(signed_rig):
    router, comp, fc, gcs, signing, fc_mav = signed_rig
    fc.recv_all(0.1)
    sock = gcs.port                              # the GCS's own socket, as the router knows it
    peer = ("127.0.0.1", router.endpoints["gcs"].link.local_port)

    def send_raw(data: bytes) -> None:
        sock.sendto(data, peer)

    # 1. unsigned (a GCS without the key)
    plain, _ = encoder(255, 190)
    send_raw(frame(plain, plain.command_long_encode(1, 1, DO_SET_MODE, 0, 1, 5, 0, 0, 0, 0, 0)))
    # 2. wrong key
    wrong, _ = encoder(255, 190)
    wrong.signing.secret_key = key_from_passphrase("not-the-key")
    wrong.signing.sign_outgoing = True
    wrong.signing.timestamp = now_timestamp_10us() + 1000
    send_raw(frame(wrong, wrong.command_long_encode(1, 1, DO_SET_MODE, 0, 1, 6, 0, 0, 0, 0, 0)))
    # 3. a captured signed frame sent again
    good, _ = encoder(255, 190)
    good.signing.secret_key = KEY
    good.signing.sign_outgoing = True
    good.signing.link_id = 7
    good.signing.timestamp = now_timestamp_10us()
    captured = frame(good, good.command_long_encode(1, 1, DO_SET_MODE, 0, 1, 9, 0, 0, 0, 0, 0))
    send_raw(captured)
    time.sleep(0.1)
    send_raw(captured)
    got = _set_mode_commands(fc)
    assert [m.param2 for m in got] == [9]         # only the first copy of the signed one
    assert signing.rejected["unsigned"] == 1
    assert signing.rejected["bad_signature"] == 1
    assert signing.rejected["replay"] == 1
    assert router.endpoints["gcs"].stats.signing_rejected == 3
    texts = [t.text for t in recv_types(gcs, "STATUSTEXT", 0.5)]
    for reason in ("unsigned", "bad signature", "replay"):
        assert f"gcs: {reason}, COMMAND_LONG 255/190 refused" in texts


def test_refusal_texts_are_rate_limited_but_every_refusal_is_counted(signed_rig):
    router, comp, fc, gcs, signing, fc_mav = signed_rig
    plain, _ = encoder(255, 190)
    for _ in range(20):
        gcs.port.sendto(frame(plain, plain.command_long_encode(1, 1, DO_SET_MODE, 0, 1, 5, 0, 0, 0, 0, 0)),
                        ("127.0.0.1", router.endpoints["gcs"].link.local_port))
    time.sleep(0.3)
    assert signing.rejected["unsigned"] == 20
    refusals = [t for t in comp.sent_statustexts if "refused" in t]
    assert len(refusals) == 1 and comp.refusals_unreported == 19
    assert _set_mode_commands(fc) == []


def test_forged_future_timestamp_does_not_lock_out_the_real_sender():
    """pymavlink records a timestamp before checking the signature; we must not."""
    v = EndpointSigning(KEY)
    forged, _ = encoder(255, 190)
    forged.signing.secret_key = bytes(32)
    forged.signing.sign_outgoing = True
    forged.signing.timestamp = now_timestamp_10us() + 10**12
    assert v.verify(frame(forged, forged.heartbeat_encode(6, 8, 0, 0, 4))) == "bad_signature"
    real, _ = encoder(255, 190)
    real.signing.secret_key = KEY
    real.signing.sign_outgoing = True
    real.signing.timestamp = now_timestamp_10us()
    assert v.verify(frame(real, real.heartbeat_encode(6, 8, 0, 0, 4))) is None


def test_new_stream_more_than_a_minute_old_is_refused_and_radio_status_passes():
    v = EndpointSigning(KEY)
    old, _ = encoder(255, 190)
    old.signing.secret_key = KEY
    old.signing.sign_outgoing = True
    old.signing.timestamp = now_timestamp_10us() - 61 * 100_000
    assert v.verify(frame(old, old.heartbeat_encode(6, 8, 0, 0, 4))) == "stale_stream"
    radio, _ = encoder(51, 68)
    assert v.verify(frame(radio, radio.radio_status_encode(200, 190, 90, 80, 70, 0, 0))) is None
    assert v.rejected["stale_stream"] == 1


def test_signed_frames_parse_in_pymavlink_with_the_key_only():
    s = EndpointSigning(KEY, link_id=4)
    fc_mav, _ = encoder(1, 1)
    raw = frame(fc_mav, fc_mav.sys_status_encode(1, 1, 1, 500, 16000, -1, 80, 0, 0, 0, 0, 0, 0))
    signed = s.sign(raw)
    keyed = mavlink.MAVLink(None)
    keyed.signing.secret_key = KEY
    msg = keyed.parse_buffer(signed)[0]
    assert msg.get_type() == "SYS_STATUS" and msg._signed and msg.get_seq() == raw[4]
    other = mavlink.MAVLink(None)
    other.signing.secret_key = bytes(32)
    with pytest.raises(mavlink.MAVError):
        other.parse_buffer(signed)


def test_key_file_must_be_private(tmp_path):
    p = tmp_path / "gcs.key"
    p.write_bytes(KEY)
    os.chmod(p, 0o644)
    with pytest.raises(SigningError, match="chmod 600"):
        load_key(p)
    os.chmod(p, 0o600)
    assert load_key(p) == KEY
    p.write_text("morphogear-test\n")
    assert load_key(p) == KEY                       # a MAVProxy passphrase
    p.write_text(KEY.hex())
    assert load_key(p) == KEY
    with pytest.raises(SigningError, match="cannot read"):
        load_key(tmp_path / "missing.key")


def test_scripts_endpoint_refuses_remote_peers_and_counts_them():
    try:
        probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        probe.connect(("192.0.2.1", 9))            # no packet is sent: picks the outgoing interface
        remote_ip = probe.getsockname()[0]
        probe.close()
    except OSError:
        pytest.skip("no non-loopback interface")
    if remote_ip.startswith("127."):
        pytest.skip("no non-loopback interface")
    port = _free_udp_port()
    router = Router()
    comp = CompanionComponent()
    comp.attach(router)
    remote = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    local = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        ep = router.add_endpoint("scripts", f"udpin:0.0.0.0:{port}", loopback_only=True)
        router.start()
        remote.bind((remote_ip, 0))
        local.bind(("127.0.0.1", 0))
        s_mav, _ = encoder(245, 190)
        hb = frame(s_mav, s_mav.heartbeat_encode(6, 8, 0, 0, 4))
        for _ in range(3):
            remote.sendto(hb, (remote_ip, port))
        local.sendto(hb, ("127.0.0.1", port))
        deadline = time.monotonic() + 3
        while ep.stats.rx_frames < 1 and time.monotonic() < deadline:
            time.sleep(0.02)
        time.sleep(0.1)
        assert ep.stats.rx_frames == 1 and ep.stats.refused_remote == 3
        assert ep.link.peer[0] == "127.0.0.1"       # a remote never becomes the reply peer
        with pytest.raises(LinkError, match="loopback"):
            router.add_endpoint("scripts2", f"udpout:{remote_ip}:14540", loopback_only=True)
    finally:
        router.stop()
        remote.close()
        local.close()


def test_truncated_signed_frame_does_not_swallow_the_next_signed_frames():
    """Found by fuzzing: a signed frame cut before its signature takes the next frame's first
    13 bytes as its signature; the router rescans them once the signature fails."""
    router = Router()
    peer = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    peer.bind(("127.0.0.1", 0))
    try:
        ep = router.add_endpoint("gcs", f"udpout:127.0.0.1:{peer.getsockname()[1]}",
                                 signing=EndpointSigning(KEY))
        mav, _ = encoder(255, 190)
        mav.signing.secret_key = KEY
        mav.signing.sign_outgoing = True
        mav.signing.timestamp = now_timestamp_10us()
        cut = frame(mav, mav.command_long_encode(1, 1, DO_SET_MODE, 0, 1, 4, 0, 0, 0, 0, 0))[:-13]
        hbs = b"".join(frame(mav, mav.heartbeat_encode(6, 8, 0, 0, 4)) for _ in range(5))
        router.feed(ep, cut + hbs)
        assert ep.stats.rx_frames == 5 and ep.signing.rejected["bad_signature"] == 1
    finally:
        router.stop()
        peer.close()


def test_setup_signing_sets_the_gcs_key_once_from_the_trusted_endpoint_only():
    fc = FakeFc()
    script = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    script.bind(("127.0.0.1", 0))
    gcs_port = _free_udp_port()
    gcs = gcs_client(gcs_port)
    router = Router()
    comp = CompanionComponent(fc_timeout_s=30, gcs_timeout_s=30)
    comp.attach(router)
    logged: list[bytes] = []
    router.frame_hooks.append(logged.append)
    try:
        accept = threading.Thread(target=fc.accept)
        accept.start()
        router.add_endpoint("fc", f"tcp:127.0.0.1:{fc.port}")
        accept.join()
        scripts = router.add_endpoint("scripts", f"udpout:127.0.0.1:{script.getsockname()[1]}",
                                      loopback_only=True)
        gcs_ep = router.add_endpoint("gcs", f"udpout:127.0.0.1:{gcs_port}")
        router.start()
        s_mav, _ = encoder(245, 190)
        g_mav, _ = encoder(255, 190)
        to_router = ("127.0.0.1", scripts.link.local_port)
        # from the ground station itself: refused (it is not the trusted link)
        gcs.port.sendto(frame(g_mav, g_mav.setup_signing_encode(1, 191, list(KEY), now_timestamp_10us())),
                        ("127.0.0.1", gcs_ep.link.local_port))
        script.sendto(frame(s_mav, s_mav.setup_signing_encode(1, 191, list(KEY), now_timestamp_10us())), to_router)
        deadline = time.monotonic() + 3
        while gcs_ep.signing is None and time.monotonic() < deadline:
            time.sleep(0.02)
        assert gcs_ep.signing is not None and gcs_ep.signing.key == KEY
        assert comp.signing_setups_refused == 1
        other = key_from_passphrase("second")
        script.sendto(frame(s_mav, s_mav.setup_signing_encode(1, 191, list(other), now_timestamp_10us())), to_router)
        time.sleep(0.3)
        assert gcs_ep.signing.key == KEY and comp.signing_setups_refused == 2     # set once
        # from now on the GCS endpoint refuses unsigned commands
        gcs.port.sendto(frame(g_mav, g_mav.command_long_encode(1, 1, DO_SET_MODE, 0, 1, 4, 0, 0, 0, 0, 0)),
                        ("127.0.0.1", gcs_ep.link.local_port))
        time.sleep(0.3)
        assert gcs_ep.signing.rejected["unsigned"] == 1 and _set_mode_commands(fc) == []
        assert any("SETUP_SIGNING refused: not accepted from gcs" in t for t in comp.sent_statustexts)
        assert not any(raw[7] | raw[8] << 8 == 256 for raw in logged if raw[0] == 0xFD)  # key never logged
    finally:
        router.stop()
        fc.close()
        script.close()
        gcs.close()


def test_signed_fc_link_signs_what_scripts_send_and_requires_signed_fc_frames():
    fc = FakeFc()
    script = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    script.bind(("127.0.0.1", 0))
    script.settimeout(0.5)
    router = Router()
    try:
        accept = threading.Thread(target=fc.accept)
        accept.start()
        fc_ep = router.add_endpoint("fc", f"tcp:127.0.0.1:{fc.port}", signing=EndpointSigning(KEY, link_id=1))
        accept.join()
        scripts = router.add_endpoint("scripts", f"udpout:127.0.0.1:{script.getsockname()[1]}",
                                      loopback_only=True)
        router.start()
        # an unsigned frame from the FC side is dropped; a signed one reaches the script
        fc_mav, _ = encoder(1, 1)
        fc.conn.sendall(frame(fc_mav, fc_mav.heartbeat_encode(13, 3, 0, 0, 3)))
        fc_mav.signing.secret_key = KEY
        fc_mav.signing.sign_outgoing = True
        fc_mav.signing.timestamp = now_timestamp_10us()
        signed_hb = frame(fc_mav, fc_mav.heartbeat_encode(13, 3, 0, 0, 3))
        fc.conn.sendall(signed_hb)
        assert script.recv(4096) == signed_hb
        # what the script sends (unsigned: MAVSDK cannot sign) reaches the FC signed
        s_mav, _ = encoder(245, 190)
        script.sendto(frame(s_mav, s_mav.command_long_encode(1, 1, DO_SET_MODE, 0, 1, 4, 0, 0, 0, 0, 0)),
                      ("127.0.0.1", scripts.link.local_port))
        data = fc.recv_all(0.5)
        keyed = mavlink.MAVLink(None)
        keyed.signing.secret_key = KEY           # an ArduPilot with the key: accepts it
        [cmd] = keyed.parse_buffer(data)
        assert cmd.get_type() == "COMMAND_LONG" and cmd._signed and cmd.get_srcSystem() == 245
        assert fc_ep.signing.rejected["unsigned"] == 1
    finally:
        router.stop()
        fc.close()
        script.close()


@needs_mavproxy
@pytest.mark.parametrize("with_key", [True, False], ids=["mavproxy-signed", "mavproxy-unsigned"])
def test_mavproxy_commands_through_the_signed_endpoint_only_with_the_key(tmp_path, with_key):
    """The real ground station: MAVProxy ``signing key PASSPHRASE`` (it then rejects unsigned
    frames, so seeing the vehicle proves the companion signs what it sends) repeats a
    DO_SET_MODE; with the key it reaches the FC signed, without it it is refused and counted."""
    import subprocess
    import sys

    exe = MAVPROXY
    fc = FakeFc()
    port = _free_udp_port()
    router = Router()
    comp = CompanionComponent(fc_timeout_s=30, gcs_timeout_s=30)
    comp.attach(router)
    signing = EndpointSigning(KEY, link_id=2)
    proc = None
    try:
        accept = threading.Thread(target=fc.accept)
        accept.start()
        router.add_endpoint("fc", f"tcp:127.0.0.1:{fc.port}")
        accept.join()
        router.add_endpoint("gcs", f"udpout:127.0.0.1:{port}", signing=signing)
        router.start()
        cmds = ("signing key morphogear-test; " if with_key else "") + "repeat add 0.5 long DO_SET_MODE 1 4"
        proc = subprocess.Popen([sys.executable, exe, f"--master=udpin:127.0.0.1:{port}", "--nowait",
                                 "--non-interactive", "--source-system=255", "--state-basedir", str(tmp_path),
                                 "--cmd", cmds], cwd=tmp_path, stdout=subprocess.PIPE,
                                stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, text=True)
        fc_mav, _ = encoder(1, 1)
        got, end = [], time.monotonic() + 30
        while time.monotonic() < end and not got:
            fc.conn.sendall(frame(fc_mav, fc_mav.heartbeat_encode(13, 3, 0, 0, 3)))
            got = [m for m in parse(fc.recv_all(0.3)) if m.get_type() == "COMMAND_LONG" and m.command == DO_SET_MODE]
            if not with_key and signing.rejected["unsigned"] >= 3:
                break
    finally:
        if proc is not None:
            proc.terminate()
            try:
                out = proc.communicate(timeout=15)[0]
            except subprocess.TimeoutExpired:
                proc.kill()
                out = proc.communicate()[0]
        router.stop()
        fc.close()
    if with_key:
        assert got and got[0].param2 == 4 and got[0].get_msgbuf()[2] & mavlink.MAVLINK_IFLAG_SIGNED
        assert "Detected vehicle 1:1" in out, out
        assert sum(signing.rejected.values()) == 0 and signing.accepted_signed > 0
    else:
        assert got == [] and signing.rejected["unsigned"] >= 3
        assert any(t.startswith("gcs: unsigned, COMMAND_LONG 255/") for t in comp.sent_statustexts)
