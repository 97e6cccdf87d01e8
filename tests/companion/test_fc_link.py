"""FC monitor tests: real MAVLink frames in, supervisor telemetry and link state out; and the
FC link dropping and coming back on a real TCP socket."""

from __future__ import annotations

import math
import socket
import threading
import time

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from companion.component import CompanionComponent
from companion.fc_link import FcMonitor, HeartbeatWatch, command_long
from companion.router import Router
from companion.supervisor import LinkChanged

pytestmark = pytest.mark.timeout(30)


def roundtrip(mav, msg):
    """Encode and parse back, as the router hands messages over."""
    parser = mavlink.MAVLink(None)
    (out,) = parser.parse_buffer(msg.pack(mav))
    return out


FC = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
OTHER = mavlink.MAVLink(None, srcSystem=1, srcComponent=191)


def test_heartbeat_extended_state_battery_and_yaw_become_telemetry():
    m = FcMonitor()
    assert m.update(roundtrip(FC, FC.heartbeat_encode(13, 3, 1 | 128, 4, 4)), 1.0)
    assert m.telemetry.armed and m.telemetry.custom_mode == 4
    assert m.update(roundtrip(FC, FC.extended_sys_state_encode(0, 2)), 1.1)
    assert m.telemetry.landed_state == 2
    batt = FC.battery_status_encode(0, 0, 0, 2500, [65535] * 10, -1, -1, -1, 37)
    assert m.update(roundtrip(FC, batt), 1.2)
    assert m.telemetry.battery_remaining_pct == 37.0
    assert m.update(roundtrip(FC, FC.attitude_encode(0, 0, 0, 1.0, 0, 0, 0)), 1.3)
    # a yaw change under a degree is not worth a supervisor event; over one is
    assert not m.update(roundtrip(FC, FC.attitude_encode(0, 0, 0, 1.0 + math.radians(0.5), 0, 0, 0)), 1.4)
    assert m.update(roundtrip(FC, FC.attitude_encode(0, 0, 0, 1.0 + math.radians(2), 0, 0, 0)), 1.5)
    # the same heartbeat again changes nothing
    assert not m.update(roundtrip(FC, FC.heartbeat_encode(13, 3, 1 | 128, 4, 4)), 1.6)


def test_unknown_battery_and_other_senders_are_ignored_properly():
    m = FcMonitor()
    m.update(roundtrip(FC, FC.heartbeat_encode(13, 3, 1, 0, 3)), 0.0)
    sys_status = FC.sys_status_encode(0, 0, 0, 500, 12000, -1, -1, 0, 0, 0, 0, 0, 0)
    m.update(roundtrip(FC, sys_status), 0.1)
    assert m.telemetry.battery_remaining_pct is None
    assert not m.update(roundtrip(OTHER, OTHER.heartbeat_encode(18, 8, 1 | 128, 9, 4)), 0.2)
    assert not m.telemetry.armed
    gcs_like = FC.heartbeat_encode(mavlink.MAV_TYPE_GCS, 8, 128, 0, 4)
    assert not m.update(roundtrip(FC, gcs_like), 0.3)


def test_link_lost_after_timeout_or_at_once_on_disconnect():
    m = FcMonitor(timeout_s=3.0)
    assert m.check_link(0.0) is None                  # never heard: not "lost"
    m.update(roundtrip(FC, FC.heartbeat_encode(13, 3, 1, 0, 3)), 10.0)
    assert m.check_link(10.0) is True
    assert m.check_link(12.9) is None
    assert m.check_link(13.1) is False
    m.update(roundtrip(FC, FC.heartbeat_encode(13, 3, 1, 0, 3)), 14.0)
    assert m.check_link(14.0) is True
    m.disconnected()
    assert m.check_link(14.1) is False
    with pytest.raises(ValueError):
        FcMonitor(timeout_s=0)


def test_heartbeat_watch():
    w = HeartbeatWatch(timeout_s=5.0)
    assert w.check_link(100.0) is None
    w.heartbeat(245, 190, 100.0)
    assert w.check_link(100.5) is True
    assert w.check_link(106.0) is False
    assert (245, 190) in w.heard


def test_command_long_frame():
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=191)
    frame, msg = command_long(mav, 21, (0, 0, 0, 0, 0, 0, 0))
    (back,) = mavlink.MAVLink(None).parse_buffer(frame)
    assert (back.command, back.target_system, back.target_component) == (21, 1, 1)
    assert back.get_srcComponent() == 191
    with pytest.raises(ValueError):
        command_long(mav, 21, (0, 0))


def test_fc_tcp_drop_is_reported_at_once_and_recovery_after_reconnect():
    server = socket.socket()
    server.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    server.bind(("127.0.0.1", 0))
    server.listen(1)
    port = server.getsockname()[1]
    router = Router()
    comp = CompanionComponent(fc_timeout_s=2.0)
    seen = []
    original = comp._dispatch

    def spy(event):
        if isinstance(event, LinkChanged):
            seen.append((event.link, event.up, time.monotonic()))
        original(event)

    comp._dispatch = spy
    conn = None
    try:
        accepted = []
        t = threading.Thread(target=lambda: accepted.append(server.accept()[0]))
        t.start()
        router.add_endpoint("fc", f"tcp:127.0.0.1:{port}")
        t.join(3)
        conn = accepted[0]
        comp.attach(router)
        router.start()
        conn.sendall(FC.heartbeat_encode(13, 3, 1, 0, 3).pack(FC))
        deadline = time.monotonic() + 3
        while ("fc", True) not in [(a, b) for a, b, _ in seen] and time.monotonic() < deadline:
            time.sleep(0.02)
        t_drop = time.monotonic()
        conn.close()
        while ("fc", False) not in [(a, b) for a, b, _ in seen] and time.monotonic() < deadline + 3:
            time.sleep(0.02)
        lost = [t for a, b, t in seen if (a, b) == ("fc", False)]
        assert lost and lost[0] - t_drop < 1.0         # the socket, not the 2 s timeout
        server.settimeout(5)
        conn = server.accept()[0]                      # the router reconnects by itself
        conn.sendall(FC.heartbeat_encode(13, 3, 1, 0, 3).pack(FC))
        deadline = time.monotonic() + 3
        while [(a, b) for a, b, _ in seen].count(("fc", True)) < 2 and time.monotonic() < deadline:
            time.sleep(0.02)
        assert [(a, b) for a, b, _ in seen] == [("fc", True), ("fc", False), ("fc", True)]
        assert not comp.supervisor.status.faults
    finally:
        router.stop()
        if conn:
            conn.close()
        server.close()


def test_the_fcs_battery_failsafe_comes_from_the_charge_state():
    m = FcMonitor()
    m.update(roundtrip(FC, FC.heartbeat_encode(13, 3, 1, 4, 4)), 1.0)
    ok = FC.battery_status_encode(0, 0, 0, 2500, [3550] * 6 + [65535] * 4, 100, 50, 2000, 97, 0,
                                  mavlink.MAV_BATTERY_CHARGE_STATE_OK)
    assert m.update(roundtrip(FC, ok), 1.1) and not m.telemetry.battery_failsafe
    low = FC.battery_status_encode(0, 0, 0, 2500, [3450] * 6 + [65535] * 4, 100, 50, 2000, 97, 0,
                                   mavlink.MAV_BATTERY_CHARGE_STATE_LOW)
    assert m.update(roundtrip(FC, low), 1.2)            # same percentage, but now it matters
    assert m.telemetry.battery_failsafe and m.telemetry.battery_remaining_pct == 97.0
