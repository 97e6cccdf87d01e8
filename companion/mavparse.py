"""MAVLink byte-stream parsers that resynchronise after a false start.

Two parsers live here:

* :class:`FrameScanner`, the router's: it splits bytes into raw frames and checks each one
  (header, payload length, CRC with the message's CRC_EXTRA) without decoding the payload, and
  reads ``target_system`` / ``target_component`` straight from their byte offsets, as
  mavlink-router does. Bytes that start no frame are skipped with one regular-expression search
  for the next start byte, so garbage costs a small fraction of what a frame costs.
* :class:`ResyncParser`, a pymavlink parser (it returns decoded messages) for the FC stub.

Both rescan from the byte after a false start byte. pymavlink's robust parser, on a candidate
frame that fails (bad CRC, bad length, unknown incompat flags), throws away the whole candidate:
``expected_length`` bytes from the start byte. A stray 0xFD in garbage followed by a large
length byte therefore swallows up to 280 bytes, including any valid frame inside them; a
rescanning parser always understands the next valid frame after garbage.

A frame whose message id the dialect does not know has no CRC_EXTRA, so its CRC cannot be
checked: :class:`FrameScanner` accepts it as a frame (``Frame.known`` False) only if the caller
asks for such frames and it looks like one (it ends where the data ends or where the next start
byte is, and no CRC-valid frame of a known id starts inside it); otherwise it is counted and
the bytes after its start byte are rescanned. A frame whose payload is longer than its message
is rejected too (MAVLink C's length check; :func:`length_ok`).
"""

from __future__ import annotations

import re
from collections.abc import Iterator
from dataclasses import dataclass
from typing import NamedTuple

from fastcrc.crc16 import mcrf4xx
from pymavlink.dialects.v20 import ardupilotmega as mavlink

_STX = (mavlink.PROTOCOL_MARKER_V1, mavlink.PROTOCOL_MARKER_V2)
STX_V1 = mavlink.PROTOCOL_MARKER_V1        # 0xFE
STX_V2 = mavlink.PROTOCOL_MARKER_V2        # 0xFD
SIGNATURE_BYTES = 13
MAX_FRAME_BYTES = 10 + 255 + 2 + SIGNATURE_BYTES     # 280: the longest MAVLink 2 frame
_NO_FIELD = 1 << 16                                  # offset of a field a message does not have
_STX_RE = re.compile(b"[\xfd\xfe]")
_TOKEN_RE = re.compile(r"(\d*)([a-zA-Z?])")


class MessageSpec(NamedTuple):
    """What the scanner needs of one message id: CRC_EXTRA (as one byte), the longest payload,
    and the payload offsets of ``target_system`` / ``target_component`` (``_NO_FIELD`` when the
    message has no such field)."""

    crc_extra: bytes
    max_len: int
    target_system_ofs: int
    target_component_ofs: int


def message_specs(dialect=mavlink) -> dict[int, MessageSpec]:
    """The scanner's table for a pymavlink dialect module, built from its generated classes
    (``crc_extra``, ``unpacker``, ``ordered_fieldnames``: the wire order of the fields).

    Raises:
        ValueError: a class whose wire format does not match its field list (a pymavlink whose
            generated code changed shape; the table would be wrong).
    """
    specs = {}
    for msgid, cls in dialect.mavlink_map.items():
        tokens = _TOKEN_RE.findall(cls.unpacker.format.lstrip("<"))
        if len(tokens) != len(cls.ordered_fieldnames):
            raise ValueError(f"{cls.msgname}: wire format {cls.unpacker.format!r} does not match "
                             f"fields {cls.ordered_fieldnames}")
        offsets, ofs = {}, 0
        for name, (count, code) in zip(cls.ordered_fieldnames, tokens, strict=True):
            offsets[name] = ofs
            ofs += int(count or 1) * _SIZES[code]
        if ofs != cls.unpacker.size:
            raise ValueError(f"{cls.msgname}: field sizes add up to {ofs}, not {cls.unpacker.size}")
        specs[msgid] = MessageSpec(bytes([cls.crc_extra]), cls.unpacker.size,
                                   offsets.get("target_system", _NO_FIELD),
                                   offsets.get("target_component", _NO_FIELD))
    return specs


_SIZES = {"c": 1, "b": 1, "B": 1, "?": 1, "s": 1, "h": 2, "H": 2, "i": 4, "I": 4, "l": 4, "L": 4,
          "q": 8, "Q": 8, "f": 4, "d": 8}
SPECS = message_specs()


class Frame(NamedTuple):
    """One frame as received: the raw bytes (forwarded unchanged) and its routing fields.

    ``target_system`` / ``target_component`` are 0 when the message has no such field (or a
    MAVLink 2 payload was truncated before it). ``known`` is False for a message id the dialect
    does not know (its CRC was not checked; its targets read as 0).
    """

    raw: bytes
    msgid: int
    sysid: int
    compid: int
    target_system: int
    target_component: int
    signed: bool
    known: bool


@dataclass
class ScanCounts:
    """What a scanner rejected, by reason (candidates, except ``junk_bytes``)."""

    bad_crc: int = 0        # a known id whose CRC does not match
    bad_length: int = 0     # a payload longer than its message
    bad_header: int = 0     # unknown incompat flags; an unknown-id candidate that is no frame
    truncated: int = 0      # a candidate cut by the end of a datagram
    unknown_id: int = 0     # an unknown-id frame not accepted (the caller's policy)
    junk_bytes: int = 0     # bytes that start no candidate (bytes, not frames)


_new_frame = tuple.__new__      # a Frame without NamedTuple's keyword handling (hot path)

# candidate outcomes
_OK, _MORE, _BAD_HEADER, _BAD_LENGTH, _BAD_CRC, _UNKNOWN = range(6)


def _candidate(buf, mv, j: int, n: int, specs) -> tuple:
    """Check the candidate frame starting at ``buf[j]`` (a start byte) against ``buf[:n]``:
    (outcome, end, msgid, sysid, compid, payload start, payload length, spec, signed)."""
    if buf[j] == STX_V2:
        if n - j < 10:
            return (_MORE,)
        plen, flags = buf[j + 1], buf[j + 2]
        if flags & ~mavlink.MAVLINK_IFLAG_SIGNED & 0xFF:
            return (_BAD_HEADER,)
        signed = bool(flags)
        msgid = buf[j + 7] | buf[j + 8] << 8 | buf[j + 9] << 16
        sysid, compid, start = buf[j + 5], buf[j + 6], j + 10
    else:
        if n - j < 6:
            return (_MORE,)
        plen, signed = buf[j + 1], False
        sysid, compid, msgid, start = buf[j + 3], buf[j + 4], buf[j + 5], j + 6
    end = start + plen + 2 + (SIGNATURE_BYTES if signed else 0)
    if end > n:
        return (_MORE, end)
    spec = specs.get(msgid)
    if spec is None:
        return (_UNKNOWN, end, msgid, sysid, compid, start, plen, None, signed)
    if plen > spec.max_len:
        return (_BAD_LENGTH,)
    crc = mcrf4xx(spec.crc_extra, mcrf4xx(mv[j + 1:start + plen]))
    if crc != buf[start + plen] | buf[start + plen + 1] << 8:
        return (_BAD_CRC,)
    return (_OK, end, msgid, sysid, compid, start, plen, spec, signed)


class FrameScanner:
    """Splits received bytes into checked frames (see the module docstring).

    Args:
        counts: where rejections are counted: any object with the int attributes of
            :class:`ScanCounts` (the router passes the endpoint's stats); a new
            :class:`ScanCounts` if omitted.
        accept_unknown: yield frames of unknown message ids that look like frames (``known``
            False) instead of counting them in ``unknown_id``.
        specs: the message table (default: ardupilotmega, :func:`message_specs`).
    """

    def __init__(self, counts=None, *, accept_unknown: bool = False,
                 specs: dict[int, MessageSpec] | None = None):
        self.counts = counts if counts is not None else ScanCounts()
        self.accept_unknown = accept_unknown
        self._specs = SPECS if specs is None else specs
        self._pending = b""        # a stream's incomplete last candidate (at most one frame)
        self._next = 0             # where the running scan goes on (see rewind)

    @property
    def pending_bytes(self) -> int:
        """Bytes of an incomplete frame kept for the next :meth:`frames` call (a stream)."""
        return len(self._pending)

    def reset(self) -> None:
        """Forget an incomplete frame (the link was reopened)."""
        self._pending = b""

    def rewind(self, nbytes: int) -> None:
        """Rescan the last ``nbytes`` of the frame just yielded (call it before asking for the
        next frame): a signed frame cut before its signature took the next frame's first 13
        bytes as one; once its signature fails, they are parsed again."""
        self._next -= nbytes

    def frames(self, data: bytes, *, datagram: bool = False) -> Iterator[Frame]:
        """Yield the checked frames in ``data``, counting what is rejected.

        ``datagram=True``: ``data`` is one whole datagram: frames never span datagrams, and a
        candidate cut by its end is rejected (``truncated``) and the bytes after its start byte
        rescanned. Otherwise ``data`` continues a byte stream: an incomplete last candidate is
        kept (at most :data:`MAX_FRAME_BYTES`) and completed by the next call.
        """
        if self._pending and not datagram:
            buf = self._pending + bytes(data)
            self._pending = b""
        else:
            buf = bytes(data)
        n = len(buf)
        mv = memoryview(buf)
        counts, specs, search = self.counts, self._specs, _STX_RE.search
        make = _new_frame
        i = 0
        while i < n:
            if buf[i] == STX_V2 and n - i >= 10:
                # the common case inlined: a MAVLink 2 frame right where the last one ended
                plen, flags = buf[i + 1], buf[i + 2]
                spec = specs.get(buf[i + 7] | buf[i + 8] << 8 | buf[i + 9] << 16)
                if flags <= 1 and spec is not None and plen <= spec.max_len:
                    crc_at = i + 10 + plen
                    end = crc_at + (15 if flags else 2)
                    if end <= n:
                        if mcrf4xx(spec.crc_extra, mcrf4xx(mv[i + 1:crc_at])) \
                                != buf[crc_at] | buf[crc_at + 1] << 8:
                            counts.bad_crc += 1
                            i += 1
                            continue
                        tso, tco = spec.target_system_ofs, spec.target_component_ofs
                        self._next = end
                        yield make(Frame, (buf[i:end], buf[i + 7] | buf[i + 8] << 8 | buf[i + 9] << 16,
                                           buf[i + 5], buf[i + 6], buf[i + 10 + tso] if tso < plen else 0,
                                           buf[i + 10 + tco] if tco < plen else 0, flags == 1, True))
                        i = self._next
                        continue
            m = search(buf, i)
            if m is None:
                counts.junk_bytes += n - i
                return
            j = m.start()
            if j > i:
                counts.junk_bytes += j - i
            c = _candidate(buf, mv, j, n, specs)
            outcome = c[0]
            if outcome == _OK:
                _, end, msgid, sysid, compid, start, plen, spec, signed = c
                ts = buf[start + spec.target_system_ofs] if spec.target_system_ofs < plen else 0
                tc = buf[start + spec.target_component_ofs] if spec.target_component_ofs < plen else 0
                self._next = end
                yield make(Frame, (buf[j:end], msgid, sysid, compid, ts, tc, signed, True))
                i = self._next
                continue
            if outcome == _MORE:
                if not datagram:
                    self._pending = buf[j:]
                    return
                counts.truncated += 1
            elif outcome == _UNKNOWN:
                _, end, msgid, sysid, compid, start, plen, spec, signed = c
                if self._looks_like_frame(buf, mv, j, end, n):
                    if self.accept_unknown:
                        self._next = end
                        yield make(Frame, (buf[j:end], msgid, sysid, compid, 0, 0, signed, False))
                        i = self._next
                    else:
                        counts.unknown_id += 1
                        i = end
                    continue
                counts.bad_header += 1
            elif outcome == _BAD_CRC:
                counts.bad_crc += 1
            elif outcome == _BAD_LENGTH:
                counts.bad_length += 1
            else:
                counts.bad_header += 1
            i = j + 1           # a false start: rescan from the byte after its start byte

    def _looks_like_frame(self, buf, mv, j: int, end: int, n: int) -> bool:
        """An unknown-id candidate ``buf[j:end]`` ends at the data's end or at a start byte, and
        no CRC-valid frame of a known id starts inside it."""
        if end < n and buf[end] not in _STX:
            return False
        k = j + 1
        while True:
            m = _STX_RE.search(buf, k, end)
            if m is None:
                return True
            k = m.start()
            if _candidate(buf, mv, k, n, self._specs)[0] == _OK:
                return False
            k += 1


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
