"""The resyncing MAVLink parsers: what pymavlink's robust parser loses after garbage, these
find (cases found by fuzzing, tests/fuzz). :class:`FrameScanner` is the router's (raw frames,
targets at their byte offsets, unknown ids by policy); :class:`ResyncParser` the FC stub's."""

from __future__ import annotations

import random
import types

import pytest
from fastcrc.crc16 import mcrf4xx
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from companion.mavparse import (
    MAX_FRAME_BYTES,
    SPECS,
    FrameScanner,
    ResyncParser,
    ScanCounts,
    message_specs,
)

_fc = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
HB = _fc.heartbeat_encode(13, 3, 0, 0, 3).pack(_fc)
FRAMES = 15          # 15 x 21 bytes > 280, the longest a false start can hold
FALSE_STARTS = [
    b"\xfd\xff\x00\x00\x00\x01\x01",      # a false STX with LEN 255, unknown message id
    b"\xfd\xff\x00\x00\x00\x01\x01\x00\x00\x00",
    b"\xfe\xff\x00\x01\x01",              # MAVLink 1 false start
    HB[:7],                               # a truncated frame
]


def _plain():
    p = mavlink.MAVLink(None)
    p.robust_parsing = True
    return p


def _heartbeats(parser, garbage: bytes) -> int:
    msgs = (parser.parse_buffer(garbage) or []) + (parser.parse_buffer(HB * FRAMES) or [])
    return sum(m.get_type() == "HEARTBEAT" for m in msgs)


def _mixed_frames() -> list[bytes]:
    """Valid frames of several shapes: MAVLink 2 (payloads truncated of their trailing zeros),
    MAVLink 1, signed, with and without target fields."""
    gcs = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    v1 = mavlink.MAVLink(None, srcSystem=245, srcComponent=190)
    v1.WIRE_PROTOCOL_VERSION = "1.0"
    signer = mavlink.MAVLink(None, srcSystem=250, srcComponent=1)
    signer.signing.secret_key = bytes(range(32))
    signer.signing.sign_outgoing = True
    signer.signing.timestamp = 1_000_000
    out = []
    for i in range(50):
        out += [
            gcs.command_long_encode(1, 191, 31010, 0, i, 0, 0, 0, 0, 0, 0).pack(gcs),
            gcs.param_set_encode(7, 0, b"SIM_SRV_NOISE", 0.001 * i, 9).pack(gcs),
            _fc.attitude_encode(i, 0.1, 0.2, 0.3, 0, 0, 0).pack(_fc),
            _fc.statustext_encode(6, b"x" * (i + 1), 0, 0).pack(_fc),
            _fc.command_ack_encode(400, 0, 0, 0, 0, 0).pack(_fc),     # targets truncated away
            v1.heartbeat_encode(6, 8, 0, 0, 4, 3).pack(v1),
            signer.heartbeat_encode(6, 8, 0, 0, 4).pack(signer),
        ]
    return out


@pytest.mark.parametrize("garbage", FALSE_STARTS)
def test_frames_after_a_false_start_are_all_understood(garbage):
    assert _heartbeats(ResyncParser(), garbage) == FRAMES
    assert _heartbeats(_plain(), garbage) < FRAMES     # what pymavlink alone loses
    scanner = FrameScanner()
    found = list(scanner.frames(garbage)) + list(scanner.frames(HB * FRAMES))
    assert [f.raw for f in found] == [HB] * FRAMES
    c = scanner.counts
    assert c.bad_crc + c.bad_length + c.bad_header + c.unknown_id >= 1     # and it was counted


def test_the_scanner_finds_what_pymavlink_decodes_in_any_chunking():
    frames = _mixed_frames()
    data = b"".join(frames)
    decoded = _plain().parse_buffer(data)
    assert len(decoded) == len(frames)
    rng = random.Random(3)
    scanner, found, i = FrameScanner(), [], 0
    while i < len(data):
        k = rng.randint(1, 90)
        found += list(scanner.frames(data[i:i + k]))
        i += k
    assert [f.raw for f in found] == frames and scanner.counts == ScanCounts()
    for f, m in zip(found, decoded, strict=True):
        assert (f.msgid, f.sysid, f.compid) == (m.get_msgId(), m.get_srcSystem(), m.get_srcComponent())
        assert f.target_system == getattr(m, "target_system", 0)
        assert f.target_component == getattr(m, "target_component", 0)
        assert f.signed == bool(m.get_msgbuf()[2] & mavlink.MAVLINK_IFLAG_SIGNED)


def test_target_offsets_agree_with_pymavlink_for_every_message_with_targets():
    rng = random.Random(5)
    checked = 0
    dec = mavlink.MAVLink(None)
    for msgid, spec in SPECS.items():
        if spec.target_system_ofs > 255 and spec.target_component_ofs > 255:
            continue
        payload = bytes(rng.randrange(1, 256) for _ in range(spec.max_len))
        body = bytes([0xFD, len(payload), 0, 0, 0, 9, 8]) + msgid.to_bytes(3, "little") + payload
        crc = mcrf4xx(spec.crc_extra, mcrf4xx(body[1:]))
        raw = body + crc.to_bytes(2, "little")
        (f,) = FrameScanner().frames(raw, datagram=True)
        m = dec.decode(bytearray(raw))
        assert f.target_system == getattr(m, "target_system", 0), m.get_type()
        assert f.target_component == getattr(m, "target_component", 0), m.get_type()
        checked += 1
    assert checked > 80          # every message with a target field in ardupilotmega


def test_oversized_payload_with_a_matching_crc_is_rejected():
    # a MAVLink 1 DEBUG (9-byte payload) claiming 254 bytes, with a CRC that matches
    body = bytearray(b"\xfe\xfe\x00\x01\x01\xfe" + bytes(254))
    crc = mavlink.x25crc(bytes(body[1:]) + bytes([mavlink.mavlink_map[254].crc_extra])).crc
    frame = bytes(body) + crc.to_bytes(2, "little")
    assert _plain().parse_buffer(frame)[0].get_type() == "DEBUG"      # pymavlink cuts and accepts
    msgs = ResyncParser().parse_buffer(frame + HB) or []
    assert [m.get_type() for m in msgs if m.get_type() != "BAD_DATA"] == ["HEARTBEAT"]
    scanner = FrameScanner()
    assert [f.raw for f in scanner.frames(frame + HB)] == [HB]
    assert scanner.counts.bad_length == 1


def test_unknown_ids_are_counted_or_yielded_unchecked_and_false_starts_rescanned():
    unknown = bytearray(HB)
    unknown[7:10] = (0xABCD).to_bytes(3, "little")
    unknown = bytes(unknown)
    drop = FrameScanner()
    assert [f.raw for f in drop.frames(unknown + HB)] == [HB] and drop.counts.unknown_id == 1
    keep = FrameScanner(accept_unknown=True)
    got = list(keep.frames(unknown + HB))
    assert [(f.raw, f.known) for f in got] == [(unknown, False), (HB, True)]
    # an unknown-id start whose claimed length covers a valid frame is a false start
    hiding = b"\xfd\x20\x00\x00\x00\x01\x01\xcd\xab\x00" + HB + bytes(13)
    keep = FrameScanner(accept_unknown=True)
    assert [f.raw for f in keep.frames(hiding, datagram=True)] == [HB]
    assert keep.counts.bad_header == 1 and keep.counts.unknown_id == 0


def test_a_datagram_never_leaves_a_partial_frame_and_a_stream_keeps_at_most_one_frame():
    scanner = FrameScanner()
    assert list(scanner.frames(HB + HB[:15], datagram=True))[0].raw == HB
    assert scanner.counts.truncated == 1 and scanner.pending_bytes == 0
    stream = FrameScanner()
    list(stream.frames(b"\xfd\xff\x00\x00\x00\x01\x01\x00\x00\x00" + bytes(200)))
    assert 0 < stream.pending_bytes <= MAX_FRAME_BYTES
    stream.reset()
    assert stream.pending_bytes == 0 and [f.raw for f in stream.frames(HB)] == [HB]


def test_rewind_rescans_a_signature_that_was_the_next_frames_start():
    signer = mavlink.MAVLink(None, srcSystem=250, srcComponent=1)
    signer.signing.secret_key = bytes(32)
    signer.signing.sign_outgoing = True
    signer.signing.timestamp = 1
    cut = signer.heartbeat_encode(6, 8, 0, 0, 4).pack(signer)[:-13]      # signature lost
    scanner = FrameScanner()
    frames = scanner.frames(cut + HB * 3)
    first = next(frames)
    assert first.signed and first.raw[-13:] == HB[:13]
    scanner.rewind(13)
    assert [f.raw for f in frames] == [HB] * 3


def test_a_dialect_whose_generated_classes_changed_shape_is_refused():
    class Odd:
        msgname = "ODD"
        crc_extra = 1
        ordered_fieldnames = ["a", "b"]
        unpacker = types.SimpleNamespace(format="<I", size=4)

    with pytest.raises(ValueError, match="ODD"):
        message_specs(types.SimpleNamespace(mavlink_map={1: Odd}))


def test_unread_bytes_are_parsed_before_the_rest():
    p = ResyncParser()
    assert p.parse_buffer(HB[10:]) is not None          # a tail alone: bad data
    p.unread(HB[:10])
    # what was left unparsed (nothing) follows the bytes put back
    assert [m.get_type() for m in p.parse_buffer(HB[10:]) or []] == ["HEARTBEAT"]
