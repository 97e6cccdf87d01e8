"""The stub on a real TCP socket: framing, streams, bad input, several clients, UDP endpoints."""

from __future__ import annotations

import socket
import time

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from mav_sim_stub.fc.server import Endpoint, EndpointError, RealTimeServer

pytestmark = pytest.mark.timeout(60)


def test_heartbeat_bytes_are_mavlink2_from_1_1(client):
    hb = client.recv_match("HEARTBEAT", 3.0)
    assert hb is not None
    assert hb.get_srcSystem() == 1 and hb.get_srcComponent() == 1
    assert client.raw[0] == 0xFD                     # MAVLink 2 start byte
    assert (hb.type, hb.autopilot) == (13, 3)


def test_streams_arrive_unprompted_at_their_rates(client):
    t0 = time.monotonic()
    since = client.mark()
    while time.monotonic() - t0 < 2.5:
        client.pump()
    got = client.received[since:]
    kinds = [m.get_type() for m in got]
    for name in ("SYS_STATUS", "GLOBAL_POSITION_INT", "LOCAL_POSITION_NED", "ATTITUDE", "GPS_RAW_INT",
                 "EXTENDED_SYS_STATE", "BATTERY_STATUS", "VFR_HUD", "HOME_POSITION", "HEARTBEAT"):
        assert name in kinds, name

    def rate_hz(name):   # from the messages' own boot-time stamps: independent of machine load
        t = [m.time_boot_ms for m in got if m.get_type() == name]
        return (len(t) - 1) / ((t[-1] - t[0]) / 1000.0)

    assert rate_hz("ATTITUDE") == pytest.approx(20.0, rel=0.02)
    assert rate_hz("GLOBAL_POSITION_INT") == pytest.approx(10.0, rel=0.02)
    assert rate_hz("LOCAL_POSITION_NED") == pytest.approx(10.0, rel=0.02)
    ss = [m for m in client.received[since:] if m.get_type() == "SYS_STATUS"][-1]
    need = (mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
            | mavlink.MAV_SYS_STATUS_SENSOR_GPS | mavlink.MAV_SYS_STATUS_PREARM_CHECK)
    assert ss.onboard_control_sensors_health & need == need


def test_garbage_bad_crc_and_unknown_ids_are_counted_and_survived(stub, client):
    client.recv_match("HEARTBEAT", 3.0)
    good = client.mav.command_long_encode(1, 1, mavlink.MAV_CMD_REQUEST_MESSAGE, 0,
                                          mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION, 0, 0, 0, 0, 0, 0)
    frame = bytearray(good.pack(client.mav))
    frame[-1] ^= 0xFF                                  # break the CRC
    client.send_raw(bytes(frame))
    client.send_raw(b"\x00garbage\xfd\x01\x02" * 20)
    # a well-formed MAVLink 2 frame with a message id nobody knows (0xABCDE)
    unk = bytes([0xFD, 1, 0, 0, 7, 255, 190, 0xDE, 0xBC, 0x0A, 0x42, 0x00, 0x00])
    client.send_raw(unk)
    time.sleep(0.3)
    assert stub.server.bad_frames >= 2
    # the stub still answers
    ack = client.command_long(mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
    assert ack is not None and ack.result == mavlink.MAV_RESULT_ACCEPTED
    assert client.recv_match("AUTOPILOT_VERSION", 2.0) is not None


def test_unhandled_messages_are_dropped_and_counted(stub, client):
    client.send(client.mav.rc_channels_override_encode(1, 1, *([1500] * 8)))
    time.sleep(0.3)
    assert stub.fc.dropped.get("unhandled:RC_CHANNELS_OVERRIDE") == 1


def test_arm_over_the_wire_and_second_client_sees_it(stub, client, client_factory):
    other = client_factory(stub.port, sysid=254)
    try:
        ack = client.command_long(mavlink.MAV_CMD_DO_SET_MODE, 1, 4)
        assert ack.result == mavlink.MAV_RESULT_ACCEPTED
        ack = client.command_long(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        assert ack.result == mavlink.MAV_RESULT_ACCEPTED
        assert ack.target_system == 255 and ack.target_component == 190
        hb = other.recv_match("HEARTBEAT", 3.0, lambda m: m.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
        assert hb is not None and hb.custom_mode == 4
        # the other client never saw the ack meant for 255/190
        assert other.recv_match("COMMAND_ACK", 0.3) is None
    finally:
        other.close()


def test_refused_arm_carries_prearm_statustext(stub, client):
    stub.server.call(lambda: stub.fc.params.set("BATT_ARM_VOLT", 40.0))
    time.sleep(0.1)
    since = client.mark()
    ack = client.command_long(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    assert ack.result == mavlink.MAV_RESULT_DENIED
    st = client.recv_match("STATUSTEXT", 2.0, lambda m: m.text.startswith("PreArm"), since)
    assert st is not None and "arming voltage" in st.text


def test_udp_endpoints_send_and_answer(make_fc):
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", 0))
    rx.settimeout(3.0)
    fc, veh, loop = make_fc()
    server = RealTimeServer(loop, ["tcp:127.0.0.1:0", f"udpout:127.0.0.1:{rx.getsockname()[1]}", "udpin:127.0.0.1:0"])
    server.start()
    try:
        parser = mavlink.MAVLink(None)
        data, addr = rx.recvfrom(65535)
        msgs = parser.parse_buffer(data)
        assert msgs and msgs[0].get_srcSystem() == 1
        # ask over the udpin endpoint; the reply comes back to our socket
        gcs = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
        udpin = server.endpoints[2]
        q = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        q.settimeout(0.5)
        q.sendto(gcs.param_request_read_encode(1, 1, b"SYSID_MYGCS", -1).pack(gcs), ("127.0.0.1", udpin.port))
        found = None
        deadline = time.monotonic() + 3.0
        p2 = mavlink.MAVLink(None)
        while found is None and time.monotonic() < deadline:
            try:
                d, _ = q.recvfrom(65535)
            except TimeoutError:
                continue
            for m in p2.parse_buffer(d) or []:
                if m.get_type() == "PARAM_VALUE":
                    found = m
        q.close()
        assert found is not None and found.param_id == "SYSID_MYGCS" and found.param_value == 255.0
    finally:
        server.stop()
        rx.close()


def test_endpoint_addresses_are_checked():
    assert Endpoint.parse("tcp:127.0.0.1:5760") == Endpoint("tcp", "127.0.0.1", 5760)
    for bad in ("tcp:127.0.0.1", "serial:/dev/x:1", "udpin:h:notaport", "tcp:h:70000"):
        with pytest.raises(EndpointError):
            Endpoint.parse(bad)


def test_speed_factor_runs_the_vehicle_clock_faster(make_fc, client_factory):
    fc, veh, loop = make_fc()
    server = RealTimeServer(loop, ["tcp:127.0.0.1:0"], speed=3.0)
    server.start()
    try:
        c = client_factory(server.endpoints[0].port)
        first = c.recv_match("SYSTEM_TIME", 3.0)
        t0 = time.monotonic()
        while time.monotonic() - t0 < 2.0:
            c.pump()
        last = [m for m in c.received if m.get_type() == "SYSTEM_TIME"][-1]
        wall = time.monotonic() - t0
        sim = (last.time_boot_ms - first.time_boot_ms) / 1000.0
    finally:
        server.stop()
    # the pacing, whatever the machine's load: each tick's deadline is fc_dt / 3 of wall time
    # after the last one's (a tick late by more than 50 periods resyncs: those gaps are longer)
    assert server.period_s == pytest.approx(loop.fc_dt_s / 3.0)
    deadlines = np.array(server.tick_times) - np.array(server.tick_lateness)
    gaps = np.diff(deadlines)
    assert len(gaps) > 100
    on_pace = np.isclose(gaps, server.period_s, rtol=0, atol=1e-9)
    assert on_pace.sum() >= len(gaps) - server.overruns
    # and it never runs ahead of 3x (the vehicle's own clock in SYSTEM_TIME, ms resolution)
    assert 0.0 < sim <= 3.0 * wall + 0.01
    with pytest.raises(ValueError):
        RealTimeServer(loop, ["tcp:127.0.0.1:0"], speed=0.0)


def test_a_loop_that_cannot_keep_up_still_answers_commands_between_two_ticks(make_fc, client_factory):
    # every tick made to cost twice its period: the loop is behind for good, and catches up by
    # resyncing every 50 periods; a command must still be read and acked right after the tick
    # it arrived in, not when the loop next resyncs
    fc, veh, loop = make_fc()
    real_tick = loop.tick

    def slow_tick():
        time.sleep(2.0 * loop.fc_dt_s)
        real_tick()
    loop.tick = slow_tick
    server = RealTimeServer(loop, ["tcp:127.0.0.1:0"])
    server.start()
    try:
        c = client_factory(server.endpoints[0].port)
        c.recv_match("HEARTBEAT", 5.0)
        ticks = []
        for _ in range(7):
            t0 = fc.time_s
            ack = c.command_long(mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION,
                                 timeout=5.0)
            assert ack is not None and ack.result == mavlink.MAV_RESULT_ACCEPTED
            ticks.append(round((fc.time_s - t0) / loop.fc_dt_s))
            time.sleep(0.05 * (1 + len(ticks)))     # at another point of the resync cycle each time
    finally:
        server.stop()
    assert server.overruns > 0                      # it was behind for good
    # a few ticks pass between sending and reading the ack (the client's own wake-ups), not the
    # dozens before the next resync (before the fix: a median of 20 here)
    assert sorted(ticks)[len(ticks) // 2] <= 4, ticks
