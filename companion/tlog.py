"""Session logs on disk: a MAVLink telemetry log and a CSV of joint and pose data.

* :class:`TlogWriter` writes MAVProxy's ``.tlog`` format: for every frame, an 8-byte big-endian
  timestamp in microseconds since the Unix epoch, then the raw frame bytes. MAVProxy, MAVExplorer
  and pymavlink's ``mavutil.mavlink_connection(path)`` read it. Install it as a router frame hook
  (``router.frame_hooks.append(tlog.write)``) to log every frame that passes the companion.
* :class:`JointCsvLogger` writes one row per control sample: time, supervisor state, the 12
  joint angles and 4 gripper angles (radians), an optional body pose (NED m, yaw rad), and the
  12 joint goals the same tick sent to the servos (radians; what a restart or a failsafe
  commanded, next to what the servos measured).
"""

from __future__ import annotations

import csv
import os
import struct
import threading
import time
from collections.abc import Iterator
from pathlib import Path

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from foundation.params import LEG_JOINTS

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


def read_tlog(path: str | os.PathLike[str]) -> Iterator[tuple[float, object]]:
    """Yield (time_s, message) for every frame of a ``.tlog`` (our own reader, for checks).

    Raises:
        ValueError: the file is truncated or a frame does not parse.
    """
    data = Path(path).read_bytes()
    parser = mavlink.MAVLink(None)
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


class JointCsvLogger:
    """CSV of joint and pose data, one row per :meth:`row` call; thread-safe.

    Columns: ``time_s, state, <leg>_<joint>_rad x12, <leg>_gripper_rad x4, north_m, east_m,
    down_m, yaw_rad, <leg>_<joint>_goal_rad x12`` (pose and goal columns empty when unknown).
    """

    def __init__(self, path: str | os.PathLike[str], leg_names: tuple[str, ...]):
        if len(leg_names) != 4:
            raise ValueError(f"expected 4 leg names, got {leg_names!r}")
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._f = open(self.path, "w", newline="")
        self._w = csv.writer(self._f)
        self._lock = threading.Lock()
        self.header = (["time_s", "state"]
                       + [f"{leg}_{j}_rad" for leg in leg_names for j in LEG_JOINTS]
                       + [f"{leg}_gripper_rad" for leg in leg_names]
                       + ["north_m", "east_m", "down_m", "yaw_rad"]
                       + [f"{leg}_{j}_goal_rad" for leg in leg_names for j in LEG_JOINTS])
        self._w.writerow(self.header)

    def row(self, time_s: float, state: str, legs_rad, grippers_rad,
            pose_ned_m: tuple[float, float, float] | None = None, yaw_rad: float | None = None,
            goals_rad=None) -> None:
        """Write one sample (``goals_rad``: the (4, 3) joint goals sent this tick, or None).
        Raises ValueError if the joint arrays have the wrong size."""
        legs = [float(v) for row in legs_rad for v in row]
        grips = [float(v) for v in grippers_rad]
        goals = [float(v) for row in goals_rad for v in row] if goals_rad is not None else None
        if len(legs) != 12 or len(grips) != 4 or (goals is not None and len(goals) != 12):
            raise ValueError(f"expected 4x3 joints, 4 grippers and 4x3 goals, got {len(legs)}, {len(grips)}"
                             f" and {len(goals) if goals is not None else 'none'}")
        pose = list(pose_ned_m) if pose_ned_m is not None else ["", "", ""]
        goal_cols = [f"{v:.6f}" for v in goals] if goals is not None else [""] * 12
        with self._lock:
            if self._f is None:
                return
            self._w.writerow([f"{time_s:.6f}", state, *(f"{v:.6f}" for v in legs + grips), *pose,
                              "" if yaw_rad is None else f"{yaw_rad:.6f}", *goal_cols])

    def close(self) -> None:
        with self._lock:
            if self._f is not None:
                self._f.close()
                self._f = None

    def __enter__(self) -> JointCsvLogger:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
