"""The resyncing MAVLink parser: what pymavlink's robust parser loses after garbage, this one
finds (cases found by fuzzing, tests/fuzz), and the router and the FC stub use it."""

from __future__ import annotations

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from companion.mavparse import ResyncParser

_fc = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
HB = _fc.heartbeat_encode(13, 3, 0, 0, 3).pack(_fc)
FRAMES = 15          # 15 x 21 bytes > 280, the longest a false start can hold


def _plain():
    p = mavlink.MAVLink(None)
    p.robust_parsing = True
    return p


def _heartbeats(parser, garbage: bytes) -> int:
    msgs = (parser.parse_buffer(garbage) or []) + (parser.parse_buffer(HB * FRAMES) or [])
    return sum(m.get_type() == "HEARTBEAT" for m in msgs)


@pytest.mark.parametrize("garbage", [
    b"\xfd\xff\x00\x00\x00\x01\x01",      # a false STX with LEN 255, unknown message id
    b"\xfd\xff\x00\x00\x00\x01\x01\x00\x00\x00",
    b"\xfe\xff\x00\x01\x01",              # MAVLink 1 false start
    HB[:7],                               # a truncated frame
])
def test_frames_after_a_false_start_are_all_understood(garbage):
    assert _heartbeats(ResyncParser(), garbage) == FRAMES
    assert _heartbeats(_plain(), garbage) < FRAMES     # what pymavlink alone loses


def test_oversized_payload_with_a_matching_crc_is_rejected():
    # a MAVLink 1 DEBUG (9-byte payload) claiming 254 bytes, with a CRC that matches
    body = bytearray(b"\xfe\xfe\x00\x01\x01\xfe" + bytes(254))
    crc = mavlink.x25crc(bytes(body[1:]) + bytes([mavlink.mavlink_map[254].crc_extra])).crc
    frame = bytes(body) + crc.to_bytes(2, "little")
    assert _plain().parse_buffer(frame)[0].get_type() == "DEBUG"      # pymavlink cuts and accepts
    msgs = ResyncParser().parse_buffer(frame + HB) or []
    assert [m.get_type() for m in msgs if m.get_type() != "BAD_DATA"] == ["HEARTBEAT"]


def test_unread_bytes_are_parsed_before_the_rest():
    p = ResyncParser()
    assert p.parse_buffer(HB[10:]) is not None          # a tail alone: bad data
    p.unread(HB[:10])
    # what was left unparsed (nothing) follows the bytes put back
    assert [m.get_type() for m in p.parse_buffer(HB[10:]) or []] == ["HEARTBEAT"]
