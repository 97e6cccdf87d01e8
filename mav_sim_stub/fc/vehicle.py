"""The seam between the simulated flight controller / servo bus and whatever moves the body.

The flight-controller stub and the Dynamixel emulator talk to a :class:`Vehicle`; the MuJoCo
world implements it, and so can a plain rigid body for controller unit tests. World frame NED,
body frame FRD (x forward, y right, z down), as everywhere in the project.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np


@dataclass(frozen=True)
class VehicleState:
    """Truth state of the body at one instant (sensors add their own noise on top)."""

    time_s: float
    position_ned_m: np.ndarray            # (3,) body origin in the world, NED
    velocity_ned_m_s: np.ndarray          # (3,)
    quaternion_wxyz: np.ndarray           # (4,) rotation body FRD -> world NED
    angular_velocity_frd_rad_s: np.ndarray  # (3,) body rates (gyro truth)
    specific_force_frd_m_s2: np.ndarray   # (3,) accelerometer truth (at rest: (0, 0, -9.81))
    feet_in_contact: tuple[bool, ...]     # per leg, params order
    body_in_contact: bool                 # anything but the feet touches the ground


@runtime_checkable
class Vehicle(Protocol):
    """What the FC stub and the servo emulator need from the simulated body."""

    rotor_count: int

    def set_motor_throttle(self, throttle: np.ndarray) -> None:
        """Demand per rotor, 0..1 (rotor order of params_data/robot.toml); motor lag is the vehicle's."""

    def rotor_thrust_n(self) -> np.ndarray:
        """Thrust each rotor produces now, after motor lag (battery model input)."""

    def set_joint_targets(self, legs_rad: np.ndarray, grippers_rad: np.ndarray) -> None:
        """Position-servo goals: legs (4, 3) hip yaw/pitch/knee, grippers (4,)."""

    def joint_positions(self) -> tuple[np.ndarray, np.ndarray]:
        """Measured (legs (4, 3), grippers (4,)) joint angles, radians."""

    def step(self, dt_s: float) -> None:
        """Advance the world by dt_s."""

    def state(self) -> VehicleState:
        """Truth state now."""
