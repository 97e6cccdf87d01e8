"""The leg loop's CSV of joint data: one row per control tick (the time, the gait engine's
state, the 12 joint angles and 4 gripper angles the servos measured, in radians, and the 12 joint
goals the same tick sent: what a restart or a failsafe commanded, next to what the servos did).
The pose columns are there for a logger that knows the body's pose; the leg loop has no
estimate, so in its log they are empty.
"""

from __future__ import annotations

import csv
import os
import threading
from pathlib import Path

from foundation.params import LEG_JOINTS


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
