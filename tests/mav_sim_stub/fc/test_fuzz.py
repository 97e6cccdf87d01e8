"""Bad input never crashes the firmware: any COMMAND_LONG / COMMAND_INT gets exactly one ACK,
any guided target is applied or ignored with a count, and the FC keeps stepping."""

from __future__ import annotations

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from foundation.params import load_robot
from mav_sim_stub.fc.firmware import FlightController, Mode
from mav_sim_stub.fc.runner import SimLoop, run_lockstep
from mav_sim_stub.rigid_body import RigidBodyVehicle

_gcs = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
_parser = mavlink.MAVLink(None)
_STATE = {}


def _fc():
    if not _STATE:
        robot = load_robot()
        veh = RigidBodyVehicle(robot)
        fc = FlightController(veh, robot=robot)
        loop = SimLoop(fc, veh)
        run_lockstep(loop, 0.2)
        _STATE.update(fc=fc, loop=loop)
    return _STATE["fc"], _STATE["loop"]


def _wire(msg):
    buf = msg.pack(_gcs)
    _gcs.seq = (_gcs.seq + 1) % 256
    return _parser.parse_buffer(buf)[0]


floats = st.one_of(st.floats(allow_nan=True, allow_infinity=True, width=32),
                   st.sampled_from([0.0, 1.0, 4.0, 21196.0, -1.0, 3.0, 148.0, 242.0]))
commands = st.one_of(st.sampled_from([400, 176, 22, 21, 20, 192, 178, 300, 224, 512, 511, 179, 520]),
                     st.integers(0, 65535))


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(commands, st.lists(floats, min_size=7, max_size=7), st.integers(0, 255))
def test_any_command_long_gets_exactly_one_ack(command, params, confirmation):
    fc, loop = _fc()
    replies = fc.handle(_wire(_gcs.command_long_encode(1, 1, command, confirmation, *params)))
    acks = [r for r in replies if r.get_type() == "COMMAND_ACK"]
    assert len(acks) == 1 and acks[0].command == command
    assert acks[0].result in (0, 1, 2, 3, 4)
    loop.tick()                    # and the loop still runs
    fc.outgoing()
    if fc.armed and fc.land_complete is False:
        fc.disarm("fuzz", forced=True)
    if fc.mode != Mode.STABILIZE:
        fc.set_mode(Mode.STABILIZE)


@settings(max_examples=150, deadline=None)
@given(commands, st.integers(0, 21), st.lists(floats, min_size=4, max_size=4),
       st.integers(-2**31, 2**31 - 1), st.integers(-2**31, 2**31 - 1), floats)
def test_any_command_int_gets_exactly_one_ack(command, frame, params, x, y, z):
    fc, loop = _fc()
    replies = fc.handle(_wire(_gcs.command_int_encode(1, 1, frame, command, 0, 0, *params, x, y, z)))
    acks = [r for r in replies if r.get_type() == "COMMAND_ACK"]
    assert len(acks) == 1 and acks[0].command == command
    loop.tick()
    fc.outgoing()


@settings(max_examples=150, deadline=None)
@given(st.integers(0, 21), st.integers(0, 0xFFFF), st.lists(floats, min_size=11, max_size=11))
def test_any_position_target_is_applied_or_counted(frame, mask, vals):
    fc, loop = _fc()
    if fc.mode != Mode.GUIDED:
        fc.set_mode(Mode.GUIDED)
    before = sum(fc.dropped.values())
    replies = fc.handle(_wire(_gcs.set_position_target_local_ned_encode(0, 1, 1, frame, mask, *vals)))
    assert replies == []
    loop.tick()
    assert sum(fc.dropped.values()) >= before
    assert np.all(np.isfinite(fc.throttle))
    fc.outgoing()


def test_server_link_drops_unknown_ids_and_resyncs_after_a_false_start():
    """Found by fuzzing: a frame of an unknown id cannot be CRC-checked, so, as ArduPilot does,
    the stub does not accept it (pymavlink would pass it on and swallow what follows)."""
    import socket

    from mav_sim_stub.fc.server import Link

    a, b = socket.socketpair()
    try:
        link = Link("test", a, 1, 1)
        hb = _gcs.heartbeat_encode(6, 8, 0, 0, 4).pack(_gcs)
        unknown = bytearray(hb)
        unknown[7:10] = (0xABCD).to_bytes(3, "little")
        msgs = link.parse(bytes(unknown) + b"\xfd\xff\x00\x00\x00\x01\x01" + hb * 15)
        assert [m.get_type() for m in msgs] == ["HEARTBEAT"] * 15
        assert link.unknown_ids == 1 and link.bad_frames >= 2
    finally:
        a.close()
        b.close()
