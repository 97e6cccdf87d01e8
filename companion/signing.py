"""MAVLink 2 message signing per router endpoint: verify what comes in, sign what goes out.

The router forwards raw frames, so signing is done here on raw bytes, per endpoint, rather than
inside a pymavlink parser (pymavlink's ``check_signature`` also records a frame's timestamp
*before* checking its signature, so one forged frame with a far-future timestamp would lock
the real sender out; :meth:`EndpointSigning.verify` records it only after the signature matched).

Rules (mavlink.io "Message signing"):

* a signed frame carries ``link_id`` (1 byte), a 48-bit timestamp (10 us units since
  2015-01-01 GMT) and the first 6 bytes of ``sha256(key + frame up to and including the
  timestamp)``;
* per stream ``(link_id, sysid, compid)`` timestamps must strictly increase: an older or equal
  one is a replay;
* a stream not seen before is accepted if its timestamp is at most one minute behind the
  local timestamp (the max of the clock and every accepted timestamp);
* on a ``required`` endpoint **all** inbound traffic must be signed, as ArduPilot does once
  signing is on, except RADIO_STATUS / RADIO (injected by telemetry radios, which cannot sign).

Outbound, an endpoint with a key signs every unsigned MAVLink 2 frame it sends (it sets the
signed flag, so the CRC is recomputed with the message's CRC_EXTRA; sequence numbers and
payload are unchanged). Frames already signed (by their originator) are passed through; frames
that cannot be signed (MAVLink 1, unknown message ids) are sent as they are and counted.
"""

from __future__ import annotations

import hashlib
import hmac
import os
import stat
import struct
import time
from dataclasses import dataclass, field
from pathlib import Path

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from foundation.errors import MorphoGearError

KEY_LEN_BYTES = 32
SIGNATURE_BLOCK_BYTES = 13
EPOCH_2015_UNIX_S = 1420070400
NEW_STREAM_MAX_BEHIND_10US = 60 * 100_000          # one minute, in 10 us units
UNSIGNED_ALLOWED_IDS = frozenset({mavlink.MAVLINK_MSG_ID_RADIO_STATUS, mavlink.MAVLINK_MSG_ID_RADIO})
REJECT_REASONS = ("unsigned", "bad_signature", "replay", "stale_stream")

# inbound messages that command the vehicle (named in STATUSTEXT refusals); everything else
# that fails verification is dropped and counted without a message (telemetry, heartbeats)
COMMAND_IDS = frozenset({
    mavlink.MAVLINK_MSG_ID_COMMAND_LONG, mavlink.MAVLINK_MSG_ID_COMMAND_INT,
    mavlink.MAVLINK_MSG_ID_SET_MODE, mavlink.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED,
    mavlink.MAVLINK_MSG_ID_SET_POSITION_TARGET_GLOBAL_INT, mavlink.MAVLINK_MSG_ID_SET_ATTITUDE_TARGET,
    mavlink.MAVLINK_MSG_ID_MISSION_COUNT, mavlink.MAVLINK_MSG_ID_MISSION_ITEM,
    mavlink.MAVLINK_MSG_ID_MISSION_ITEM_INT, mavlink.MAVLINK_MSG_ID_MISSION_CLEAR_ALL,
    mavlink.MAVLINK_MSG_ID_MISSION_SET_CURRENT, mavlink.MAVLINK_MSG_ID_PARAM_SET,
    mavlink.MAVLINK_MSG_ID_MANUAL_CONTROL, mavlink.MAVLINK_MSG_ID_RC_CHANNELS_OVERRIDE,
    mavlink.MAVLINK_MSG_ID_SETUP_SIGNING,
})

_SIG = struct.Struct("<BQ")


class SigningError(MorphoGearError):
    """A signing key file that cannot be used: missing, too open, or not a 32-byte key."""


def now_timestamp_10us(unix_s: float | None = None) -> int:
    """The MAVLink signing timestamp for a wall-clock time: 10 us units since 2015-01-01."""
    t = time.time() if unix_s is None else unix_s
    return max(0, int((t - EPOCH_2015_UNIX_S) * 100_000))


def key_from_passphrase(passphrase: str) -> bytes:
    """The 32-byte key MAVProxy's ``signing setup PASSPHRASE`` derives (sha256 of the text)."""
    return hashlib.sha256(passphrase.encode("ascii")).digest()


def load_key(path: str | os.PathLike[str]) -> bytes:
    """Read a signing key file, refusing one that group or others can read or write.

    The file holds 32 raw bytes, or 64 hex digits, or a passphrase (one line of ASCII, turned
    into a key as MAVProxy does, so ``signing setup PASSPHRASE`` on the ground station matches).

    Raises:
        SigningError: the file is missing, its mode is wider than 0600, or it is empty.
    """
    p = Path(path)
    try:
        st = p.stat()
        data = p.read_bytes()
    except OSError as exc:
        raise SigningError(f"signing key {p}: cannot read: {exc.strerror or exc}") from None
    if not stat.S_ISREG(st.st_mode):
        raise SigningError(f"signing key {p}: not a regular file")
    mode = stat.S_IMODE(st.st_mode)
    if mode & 0o077:
        raise SigningError(f"signing key {p}: mode {mode:04o} lets others read or change it; "
                           f"chmod 600 {p}")
    if len(data) == KEY_LEN_BYTES:
        return data
    text = data.strip()
    if not text:
        raise SigningError(f"signing key {p}: empty file")
    try:
        decoded = text.decode("ascii")
    except UnicodeDecodeError:
        raise SigningError(f"signing key {p}: expected 32 raw bytes, 64 hex digits or an ASCII "
                           f"passphrase, got {len(data)} bytes of binary") from None
    if len(decoded) == 2 * KEY_LEN_BYTES:
        try:
            return bytes.fromhex(decoded)
        except ValueError:
            pass
    if "\n" in decoded:
        raise SigningError(f"signing key {p}: a passphrase must be one line")
    return key_from_passphrase(decoded)


def frame_ids(raw: bytes) -> tuple[int, int, int]:
    """(msgid, sysid, compid) of a raw frame (MAVLink 1 or 2) already checked by a parser."""
    if raw[0] == mavlink.PROTOCOL_MARKER_V2:
        return raw[7] | (raw[8] << 8) | (raw[9] << 16), raw[5], raw[6]
    return raw[5], raw[3], raw[4]


@dataclass
class EndpointSigning:
    """Signing state of one endpoint.

    Args:
        key: the 32-byte secret.
        require_inbound: drop inbound frames that are unsigned, badly signed or replayed.
        sign_outbound: sign unsigned MAVLink 2 frames sent on this endpoint.
        link_id: the link id put in outbound signatures.
    """

    key: bytes
    require_inbound: bool = True
    sign_outbound: bool = True
    link_id: int = 0
    timestamp_10us: int = field(default_factory=now_timestamp_10us)
    streams: dict[tuple[int, int, int], int] = field(default_factory=dict)
    rejected: dict[str, int] = field(default_factory=lambda: dict.fromkeys(REJECT_REASONS, 0))
    accepted_signed: int = 0
    accepted_unsigned_radio: int = 0
    tx_signed: int = 0
    tx_passed_signed: int = 0     # already signed by their originator
    tx_unsignable: int = 0        # MAVLink 1 or an unknown message id: sent unsigned

    def __post_init__(self):
        if not isinstance(self.key, bytes | bytearray) or len(self.key) != KEY_LEN_BYTES:
            raise SigningError(f"a signing key is {KEY_LEN_BYTES} bytes")
        if not 0 <= self.link_id <= 255:
            raise SigningError(f"link id {self.link_id} outside 0..255")
        self.key = bytes(self.key)

    def verify(self, raw: bytes) -> str | None:
        """Check one inbound frame (already CRC-checked). None if accepted, else the reason
        (one of :data:`REJECT_REASONS`), which is also counted in :attr:`rejected`."""
        reason = self._check(raw)
        if reason is not None:
            self.rejected[reason] += 1
        return reason

    def _check(self, raw: bytes) -> str | None:
        signed = (raw[0] == mavlink.PROTOCOL_MARKER_V2 and raw[2] & mavlink.MAVLINK_IFLAG_SIGNED
                  and len(raw) == 12 + raw[1] + SIGNATURE_BLOCK_BYTES)
        if not signed:
            if frame_ids(raw)[0] in UNSIGNED_ALLOWED_IDS:
                self.accepted_unsigned_radio += 1
                return None
            return "unsigned"
        expected = hashlib.sha256(self.key + raw[:-6]).digest()[:6]
        if not hmac.compare_digest(expected, bytes(raw[-6:])):
            return "bad_signature"
        link_id, ts = _SIG.unpack(bytes(raw[-13:-6]) + b"\0\0")
        stream = (link_id, raw[5], raw[6])
        last = self.streams.get(stream)
        if last is not None:
            if ts <= last:
                return "replay"
        elif ts + NEW_STREAM_MAX_BEHIND_10US < self.timestamp_10us:
            return "stale_stream"
        self.streams[stream] = ts
        self.timestamp_10us = max(self.timestamp_10us, ts)
        self.accepted_signed += 1
        return None

    def sign(self, raw: bytes) -> bytes:
        """The frame to send: ``raw`` signed with this endpoint's key where possible."""
        if raw[0] != mavlink.PROTOCOL_MARKER_V2:
            self.tx_unsignable += 1
            return raw
        if raw[2] & mavlink.MAVLINK_IFLAG_SIGNED:
            self.tx_passed_signed += 1
            return raw
        msgid = raw[7] | (raw[8] << 8) | (raw[9] << 16)
        msgtype = mavlink.mavlink_map.get(msgid)
        if msgtype is None:
            self.tx_unsignable += 1
            return raw
        body = bytearray(raw[:10 + raw[1]])
        body[2] |= mavlink.MAVLINK_IFLAG_SIGNED
        crc = mavlink.x25crc(bytes(body[1:]) + bytes([msgtype.crc_extra])).crc
        self.timestamp_10us = max(self.timestamp_10us + 1, now_timestamp_10us())
        body += struct.pack("<H", crc) + _SIG.pack(self.link_id, self.timestamp_10us)[:7]
        body += hashlib.sha256(self.key + bytes(body)).digest()[:6]
        self.tx_signed += 1
        return bytes(body)
