"""A MAVLink byte-stream parser that resynchronises after a false start.

pymavlink's robust parser, on a candidate frame that fails (bad CRC, bad length, unknown
incompat flags), throws away the whole candidate: ``expected_length`` bytes from the start
byte. A stray 0xFD in garbage followed by a large length byte therefore swallows up to 280
bytes, including any valid frame inside them. :class:`ResyncParser` rescans from the byte after
the false start byte instead (as the Dynamixel parsers here do), so the next valid frame after
garbage is always understood. pymavlink cannot check the CRC of a message id it does not know,
so a false start with an unknown id would pass as an ``UNKNOWN_n`` message; such a candidate
is rejected as well when a CRC-valid frame of a known id starts inside it. A frame whose payload
is longer than its message is rejected too (:func:`length_ok`). Each rejected candidate is still returned as one ``BAD_DATA``
message, for the caller to count. Exceptions pymavlink raises on malformed input (it should
not, in robust mode) are turned into ``BAD_DATA`` too and the parser starts afresh.
"""

from __future__ import annotations

from pymavlink.dialects.v20 import ardupilotmega as mavlink

_STX = (mavlink.PROTOCOL_MARKER_V1, mavlink.PROTOCOL_MARKER_V2)


class ResyncParser(mavlink.MAVLink):
    """``mavlink.MAVLink(None)`` in robust mode that rescans after a rejected candidate frame."""

    def __init__(self, *args, **kwargs):
        if not args and "file" not in kwargs:
            args = (None,)
        super().__init__(*args, **kwargs)
        self.robust_parsing = True
        self.parse_exceptions = 0

    def unread(self, data: bytes) -> None:
        """Put ``data`` back in front of the bytes not parsed yet (they are parsed next)."""
        self.buf = bytearray(data) + self.buf[self.buf_index:]
        self.buf_index = 0
        self.expected_length = mavlink.HEADER_LEN_V1 + 2

    def parse_char(self, c):
        try:
            m = super().parse_char(c)
        except Exception as exc:  # noqa: BLE001 - pymavlink bug on malformed bytes: count, restart
            self.parse_exceptions += 1
            data = bytes(self.buf[self.buf_index:])
            self.buf = bytearray()
            self.buf_index = 0
            self.expected_length = mavlink.HEADER_LEN_V1 + 2
            return mavlink.MAVLink_bad_data(data, f"parser exception {type(exc).__name__}: {exc}")
        if m is None:
            return None
        mtype = m.get_type()
        if mtype != "BAD_DATA" and not mtype.startswith("UNKNOWN_") and not length_ok(m):
            m = mavlink.MAVLink_bad_data(m._msgbuf, f"{mtype} payload longer than the message")
        elif mtype.startswith("UNKNOWN_") and _known_frame_inside(bytes(m._msgbuf), self.buf[self.buf_index:]):
            m = mavlink.MAVLink_bad_data(m._msgbuf, f"false start: {mtype} hides a valid frame")
        if (m.get_type() == "BAD_DATA" and len(m.data) > 1
                and m.data[0] in _STX and m.reason != "Bad prefix"):
            # rescan what followed the false start byte
            self.buf = bytearray(m.data[1:]) + self.buf[self.buf_index:]
            self.buf_index = 0
        return m


def length_ok(msg) -> bool:
    """A frame's payload is at most its message's length (MAVLink C's length check; pymavlink
    decodes a longer payload by cutting it, so a false start with a CRC that happens to match
    would otherwise be accepted and swallow the frames after it -- found by fuzzing)."""
    return msg.get_msgbuf()[1] <= type(msg).unpacker.size


def _known_frame_inside(candidate: bytes, rest: bytes) -> bool:
    """Does a CRC-valid frame of a known message id start inside ``candidate`` (after byte 0)?"""
    tail = bytes(rest[:280])
    for i in range(1, len(candidate)):
        if candidate[i] not in _STX:
            continue
        probe = mavlink.MAVLink(None)
        probe.robust_parsing = True
        try:
            first = probe.parse_char(candidate[i:] + tail)
        except Exception:  # noqa: BLE001 - a probe only; malformed means "no frame here"
            continue
        if first is not None and first.get_type() != "BAD_DATA" and not first.get_type().startswith("UNKNOWN_") \
                and length_ok(first):
            return True
    return False
