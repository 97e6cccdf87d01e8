"""Dynamixel bus emulator: MX servos on a pty for the companion's real driver (dynamixel-sdk)."""

from mav_sim_stub.dynamixel.backend import (
    JointStateBackend,
    MotionModelBackend,
    PresentState,
    ServoBackend,
)
from mav_sim_stub.dynamixel.coupling import JointCoupling
from mav_sim_stub.dynamixel.emulator import DynamixelBusEmulator

__all__ = ["DynamixelBusEmulator", "JointCoupling", "JointStateBackend", "MotionModelBackend",
           "PresentState", "ServoBackend"]
