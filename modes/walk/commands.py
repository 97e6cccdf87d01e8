"""What goes into the gait engine and what comes out of it each tick (frozen values).

Commands: :class:`WalkCommand` (walk a distance in a direction without turning) and
:class:`TurnCommand` (turn in place). Output: :class:`GaitOutput`, one per control tick. The
limb command is :mod:`modes.grasp.limb`'s :class:`~modes.grasp.limb.LimbCommand`.

Body frame FRD (x forward, y right, z down); positive yaw is clockwise seen from above.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class WalkCommand:
    """Walk ``distance_m`` along ``direction_rad`` (body frame, 0 = forward, +pi/2 = right)
    without turning the body. ``speed_fraction`` scales the gait's cadence (1 = default cycle);
    ``step_length_m`` overrides the default step (whole steps of it, then a final partial step
    for what is left of the distance). ``rotor_assist`` is the share of the weight the rotors
    carry during this walk (0 = legs alone); a gait that needs assist (``canter_assisted``) is
    refused below the engine's minimum."""

    gait: str = "trot"
    direction_rad: float = 0.0
    distance_m: float = 1.0
    speed_fraction: float = 1.0
    step_length_m: float | None = None
    rotor_assist: float = 0.0


@dataclass(frozen=True)
class TurnCommand:
    """Turn the body in place by ``yaw_rad`` (positive = clockwise seen from above, as NED yaw),
    in equal cycles of at most ``max_step_rad``."""

    yaw_rad: float
    speed_fraction: float = 1.0
    max_step_rad: float = math.radians(15.0)


@dataclass(frozen=True)
class GaitOutput:
    """What one tick produces. The arrays are the engine's own and must not be written to
    (some are read-only views of a precomputed cycle); copy them to change them."""

    tick: int
    joints_rad: np.ndarray          # (4, 3) targets: hip yaw, hip pitch, knee
    feet_body_m: np.ndarray         # (4, 3) where those joints put the feet, body frame
    contacts: np.ndarray            # (4,) planned stance
    state: str                      # standing | starting | walking | stopping | moving | halted | limb_moving | limb
    gait: str | None
    phase: float                    # gait phase in [0, 1) while walking, else 0
    cycle: int                      # cycles completed of this command
    cycles_total: int
    body_displacement_m: np.ndarray  # (2,) planned, since the command started, start body frame
    body_yaw_rad: float             # planned, since the command started
    distance_total_m: float

    @property
    def distance_done_m(self) -> float:
        return float(np.linalg.norm(self.body_displacement_m))
