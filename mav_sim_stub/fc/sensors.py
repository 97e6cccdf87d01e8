"""The FC's view of the vehicle: physics truth plus seeded Gaussian noise (an idealised EKF).

Position, velocity, attitude and gyro noise levels come from ``SIM_*_NOISE`` params; the GPS
fix depends on ``SIM_GPS_NUMSATS`` (fewer than 6 satellites: no 3D fix, as a failing prearm
check and position-mode refusal would see it).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from foundation.quat import quat_multiply, quat_to_rotmat  # noqa: F401 (re-exported)
from mav_sim_stub.fc.vehicle import VehicleState


@dataclass(frozen=True)
class Estimate:
    """What the controllers see. World NED, body FRD."""

    time_s: float
    position_ned_m: np.ndarray
    velocity_ned_m_s: np.ndarray
    quaternion_wxyz: np.ndarray
    rates_frd_rad_s: np.ndarray
    accel_frd_m_s2: np.ndarray
    feet_in_contact: int            # how many feet touch the ground
    body_in_contact: bool


def quat_to_euler(q: np.ndarray) -> tuple[float, float, float]:
    """(roll_rad, pitch_rad, yaw_rad), ZYX convention, of a wxyz quaternion."""
    w, x, y, z = q
    roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))
    yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return roll, pitch, yaw


def euler_to_quat(roll: float, pitch: float, yaw: float) -> np.ndarray:
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return np.array([cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
                     cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy])


class Sensors:
    """Noisy estimate from truth. Seeded: the same seed gives the same noise sequence."""

    def __init__(self, pos_noise_m: float, vel_noise_m_s: float, att_noise_rad: float,
                 gyro_noise_rad_s: float, num_sats: int, seed: int):
        self.pos_noise_m = pos_noise_m
        self.vel_noise_m_s = vel_noise_m_s
        self.att_noise_rad = att_noise_rad
        self.gyro_noise_rad_s = gyro_noise_rad_s
        self.num_sats = num_sats
        self._rng = np.random.default_rng(seed)
        self._pos_bias = np.zeros(3)

    @property
    def gps_fix_type(self) -> int:
        """GPS_FIX_TYPE: 3 (3D) with 6+ satellites, 1 (no fix) otherwise."""
        return 3 if self.num_sats >= 6 else 1

    def estimate(self, s: VehicleState) -> Estimate:
        rng = self._rng
        # position noise as a slow random walk (GPS-like), bounded by a first-order decay
        self._pos_bias = 0.995 * self._pos_bias + rng.normal(0.0, self.pos_noise_m * 0.1, 3)
        dq = np.array([1.0, *rng.normal(0.0, self.att_noise_rad / 2.0, 3)])
        q = quat_multiply(np.asarray(s.quaternion_wxyz, dtype=float), dq)
        q /= np.linalg.norm(q)
        return Estimate(
            time_s=s.time_s,
            position_ned_m=np.asarray(s.position_ned_m, dtype=float) + self._pos_bias,
            velocity_ned_m_s=np.asarray(s.velocity_ned_m_s, dtype=float) + rng.normal(0.0, self.vel_noise_m_s, 3),
            quaternion_wxyz=q,
            rates_frd_rad_s=np.asarray(s.angular_velocity_frd_rad_s, dtype=float) + rng.normal(0.0, self.gyro_noise_rad_s, 3),
            accel_frd_m_s2=np.asarray(s.specific_force_frd_m_s2, dtype=float),
            feet_in_contact=sum(1 for c in s.feet_in_contact if c),
            body_in_contact=bool(s.body_in_contact),
        )
