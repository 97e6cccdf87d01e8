"""Small interfaces the controllers are written against; each runner supplies implementations.

* :class:`ServoBus`: the 16 Dynamixel servos (the real driver over dynamixel-sdk implements it,
  on a USB adapter or on the emulator's pty; the lockstep runner has an in-process one).
* :class:`SplitReads`: a bus that can send a read now and take its replies later.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np


@dataclass(frozen=True)
class JointFeedback:
    """Measured joint angles (radians, joint convention, after direction/zero offset)."""

    time_s: float
    legs_rad: np.ndarray        # (4, 3) hip yaw, hip pitch, knee; params leg order
    grippers_rad: np.ndarray    # (4,)


@dataclass(frozen=True)
class ServoHealth:
    """Slow-rate servo telemetry."""

    servo_id: int
    voltage_v: float
    temperature_c: float
    load_fraction: float        # signed, -1..1 of the servo's max
    hardware_error: int         # P2 Hardware Error Status bits (0 = fine)


@runtime_checkable
class ServoBus(Protocol):
    def write_goals(self, legs_rad: np.ndarray, grippers_rad: np.ndarray) -> None:
        """Send all goals in one SyncWrite. Raises a typed fault; refuses out-of-limit goals."""

    def read_feedback(self, include_grippers: bool = True) -> JointFeedback:
        """Present positions of all joints (one SyncRead / bulk read); without the grippers,
        their last read angles. Raises a typed fault."""

    def read_health(self, servo_ids: list[int] | None = None) -> list[ServoHealth]:
        """Voltage, temperature, load, error status of the given servos (all by default)."""

    def set_torque(self, enabled: bool) -> None:
        """Torque on/off for every servo."""

    def reboot(self, servo_id: int) -> None:
        """Reboot one servo (clears its latched hardware error; its torque is off after)."""

    def torque_on(self, servo_id: int) -> None:
        """Torque on for one servo."""

    def close(self) -> None:
        """Apply the configured shutdown torque policy and release the port."""


@runtime_checkable
class SplitReads(Protocol):
    """A bus whose reads can be split in two, so the wire time passes outside the caller's tick
    (the Dynamixel driver: one pending read at a time; any other call drops it first)."""

    def request_feedback(self, include_grippers: bool = True) -> None:
        """Send the position read; the replies are taken by :meth:`collect_feedback`."""

    def collect_feedback(self) -> JointFeedback:
        """The replies to :meth:`request_feedback`, stamped with the request's time."""

    def request_health(self, servo_ids: list[int] | None = None) -> None:
        """Send the health read; the replies are taken by :meth:`collect_health`."""

    def collect_health(self) -> list[ServoHealth]:
        """The replies to :meth:`request_health`."""

