"""The session's MAVLink telemetry log.

:class:`TlogWriter` writes MAVProxy's ``.tlog`` format: for every frame, an 8-byte big-endian
timestamp in microseconds since the Unix epoch, then the raw frame bytes. MAVProxy, MAVExplorer
and pymavlink's ``mavutil.mavlink_connection(path)`` read it (:func:`read_tlog` too). Install it
as a router frame hook (``router.frame_hooks.append(tlog.write)``) to log every frame that passes
the companion. The joint log is the leg loop's (:mod:`companion.leg_loop.joint_log`).
"""

from __future__ import annotations

import os
import struct
import threading
import time
from collections.abc import Iterator
from pathlib import Path

from pymavlink.dialects.v20 import ardupilotmega as mavlink

_STAMP = struct.Struct(">Q")


class TlogWriter:
    """Append-only ``.tlog`` writer; thread-safe; flushes at least every ``flush_every`` frames.

    Raises:
        OSError: the file cannot be created.
    """

    def __init__(self, path: str | os.PathLike[str], flush_every: int = 64,
                 wall_clock=time.time):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._f = open(self.path, "ab")
        self._lock = threading.Lock()
        self._clock = wall_clock
        self._flush_every = max(1, int(flush_every))
        self._pending = 0
        self.frames = 0

    def write(self, frame: bytes, t_s: float | None = None) -> None:
        """Log one raw frame at wall time ``t_s`` (now if omitted)."""
        stamp = _STAMP.pack(int((self._clock() if t_s is None else t_s) * 1e6))
        with self._lock:
            if self._f is None:
                return
            self._f.write(stamp + frame)
            self.frames += 1
            self._pending += 1
            if self._pending >= self._flush_every:
                self._f.flush()
                self._pending = 0

    def close(self) -> None:
        with self._lock:
            if self._f is not None:
                self._f.close()
                self._f = None

    def __enter__(self) -> TlogWriter:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def read_tlog(path: str | os.PathLike[str], dialect=mavlink) -> Iterator[tuple[float, object]]:
    """Yield (time_s, message) for every frame of a ``.tlog`` (our own reader, for checks),
    decoded with ``dialect`` (a generated pymavlink module; ardupilotmega by default).

    Raises:
        ValueError: the file is truncated or a frame does not parse.
    """
    data = Path(path).read_bytes()
    parser = dialect.MAVLink(None)
    parser.robust_parsing = True
    i = 0
    while i < len(data):
        if i + 9 > len(data):
            raise ValueError(f"{path}: truncated at byte {i}")
        (t_us,) = _STAMP.unpack_from(data, i)
        i += 8
        magic = data[i]
        if magic == 0xFD:
            n = 12 + data[i + 1] + (13 if data[i + 2] & 0x01 else 0)
        elif magic == 0xFE:
            n = 8 + data[i + 1]
        else:
            raise ValueError(f"{path}: no MAVLink frame at byte {i}")
        msgs = parser.parse_buffer(data[i:i + n]) or []
        if len(msgs) != 1 or msgs[0].get_type() == "BAD_DATA":
            raise ValueError(f"{path}: bad frame at byte {i}")
        yield t_us / 1e6, msgs[0]
        i += n
