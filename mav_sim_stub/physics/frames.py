"""Frame conversions at the MuJoCo seam.

MuJoCo is z-up. The world frame of the MuJoCo model is NWU (x north, y west, z up) and the
robot's base body frame is FLU (x forward, y left, z up); both are the project's NED / FRD
turned half a revolution about x, so a vector converts by negating y and z, and a rotation
quaternion (w, x, y, z) converts to (w, x, -y, -z). Nothing outside ``mav_sim_stub.physics``
sees a z-up quantity.
"""

from __future__ import annotations

import numpy as np

from foundation.quat import euler_frd, quat_to_rotmat  # noqa: F401 (euler_frd re-exported)

_FLIP = np.array([1.0, -1.0, -1.0])
_QFLIP = np.array([1.0, 1.0, -1.0, -1.0])


def flip_vec(v) -> np.ndarray:
    """NED <-> NWU, FRD <-> FLU (the map is its own inverse). Works on (..., 3)."""
    return np.asarray(v, dtype=float) * _FLIP


def flip_quat(q_wxyz) -> np.ndarray:
    """Quaternion R(NWU <- FLU) <-> R(NED <- FRD)."""
    return np.asarray(q_wxyz, dtype=float) * _QFLIP


def quat_to_mat(q_wxyz) -> np.ndarray:
    """Rotation matrix (3, 3) of a unit quaternion (w, x, y, z)."""
    return quat_to_rotmat(q_wxyz)


def yaw_quat_nwu(yaw_ned_rad: float) -> np.ndarray:
    """MuJoCo base quaternion for a level body with NED yaw ``yaw_ned_rad`` (clockwise from above)."""
    # A positive NED yaw is a negative rotation about NWU's +z.
    h = -0.5 * yaw_ned_rad
    return np.array([np.cos(h), 0.0, 0.0, np.sin(h)])


