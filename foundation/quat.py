"""Quaternion and angle arithmetic, defined once: (w, x, y, z) Hamilton quaternions, aerospace
ZYX Euler angles (roll, pitch, yaw) of a body FRD -> world NED rotation, angles wrapped to
(-pi, pi]."""

from __future__ import annotations

import math

import numpy as np


def quat_multiply(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product a * b of wxyz quaternions."""
    w1, x1, y1, z1 = a
    w2, x2, y2, z2 = b
    return np.array([w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
                     w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
                     w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
                     w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2])


def quat_to_rotmat(q_wxyz) -> np.ndarray:
    """Rotation matrix (3, 3) of a unit wxyz quaternion (the frame it rotates from -> to)."""
    w, x, y, z = np.asarray(q_wxyz, dtype=float)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


def euler_frd(q_ned_frd_wxyz) -> tuple[float, float, float]:
    """(roll, pitch, yaw) radians, aerospace ZYX, of a body FRD -> NED quaternion."""
    w, x, y, z = (float(v) for v in q_ned_frd_wxyz)
    roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))
    yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return roll, pitch, yaw


def wrap_angle(a: float) -> float:
    """Angle wrapped to (-pi, pi]."""
    return math.atan2(math.sin(a), math.cos(a))
