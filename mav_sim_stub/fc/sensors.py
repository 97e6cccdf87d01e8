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


@dataclass(frozen=True, slots=True)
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
        self._pos_bias = (0.0, 0.0, 0.0)

    @property
    def gps_fix_type(self) -> int:
        """GPS_FIX_TYPE: 3 (3D) with 6+ satellites, 1 (no fix) otherwise."""
        return 3 if self.num_sats >= 6 else 1

    def estimate(self, s: VehicleState) -> Estimate:
        """The estimate of one truth state: the noise of four draws of three (position walk,
        attitude, velocity, gyro, in that order) taken in one call, the quaternion product on
        floats (numpy on 4-vectors costs more per call than the arithmetic)."""
        z = self._rng.standard_normal(12).tolist()
        # position noise as a slow random walk (GPS-like), bounded by a first-order decay
        k = self.pos_noise_m * 0.1
        b = self._pos_bias
        b0, b1, b2 = 0.995 * b[0] + z[0] * k, 0.995 * b[1] + z[1] * k, 0.995 * b[2] + z[2] * k
        self._pos_bias = (b0, b1, b2)
        ha = self.att_noise_rad / 2.0
        w2, x2, y2, z2 = 1.0, z[3] * ha, z[4] * ha, z[5] * ha
        w1, x1, y1, z1 = np.asarray(s.quaternion_wxyz, dtype=float).tolist()
        qw = w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2
        qx = w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2
        qy = w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2
        qz = w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2
        n = math.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
        p0, p1, p2 = np.asarray(s.position_ned_m, dtype=float).tolist()
        v0, v1, v2 = np.asarray(s.velocity_ned_m_s, dtype=float).tolist()
        g0, g1, g2 = np.asarray(s.angular_velocity_frd_rad_s, dtype=float).tolist()
        kv, kg = self.vel_noise_m_s, self.gyro_noise_rad_s
        return Estimate(
            time_s=s.time_s,
            position_ned_m=np.array([p0 + b0, p1 + b1, p2 + b2]),
            velocity_ned_m_s=np.array([v0 + z[6] * kv, v1 + z[7] * kv, v2 + z[8] * kv]),
            quaternion_wxyz=np.array([qw / n, qx / n, qy / n, qz / n]),
            rates_frd_rad_s=np.array([g0 + z[9] * kg, g1 + z[10] * kg, g2 + z[11] * kg]),
            accel_frd_m_s2=np.asarray(s.specific_force_frd_m_s2, dtype=float),
            feet_in_contact=int(sum(s.feet_in_contact)),
            body_in_contact=bool(s.body_in_contact),
        )
