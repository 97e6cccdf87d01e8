"""Joint angles <-> servo ticks, per servo of the params' map.

servo_rad = direction * joint_rad + zero_offset_rad; ticks = 2048 + servo_rad * 4096 / (2 pi).
Joint limits come from ``robot.leg_geometry`` (legs) and ``robot.gripper`` (open..closed);
they become the servos' position limits, rounded outward to whole ticks so that a goal at a
joint limit is always accepted by the servo.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from foundation.control_table import CENTRE_TICKS, TICKS_PER_REV
from foundation.params import LEG_JOINTS, RobotParams

from .faults import ServoLimitError

TICKS_PER_RAD = TICKS_PER_REV / (2.0 * math.pi)
# Goals this close outside a limit (float noise from IK) are accepted as the limit itself.
LIMIT_TOLERANCE_RAD = 1e-9


@dataclass(frozen=True)
class JointServo:
    """One servo of the map with what the driver needs to convert and check its goals."""

    servo_id: int
    model: str
    leg: str
    leg_index: int
    joint: str
    joint_index: int          # 0..2 hip yaw / hip pitch / knee, 3 gripper
    direction: int
    zero_offset_rad: float
    lower_rad: float          # joint limits
    upper_rad: float
    expected_model_number: int

    def to_ticks(self, joint_rad: float) -> int:
        """Goal ticks for a joint angle (no limit check here)."""
        servo_rad = self.direction * joint_rad + self.zero_offset_rad
        return int(round(CENTRE_TICKS + servo_rad * TICKS_PER_RAD))

    def to_joint_rad(self, ticks: int) -> float:
        """Joint angle for a present position in ticks."""
        servo_rad = (ticks - CENTRE_TICKS) / TICKS_PER_RAD
        return (servo_rad - self.zero_offset_rad) * self.direction

    def tick_limits(self) -> tuple[int, int]:
        """(min, max) position limit in ticks, rounded outward."""
        a = CENTRE_TICKS + (self.direction * self.lower_rad + self.zero_offset_rad) * TICKS_PER_RAD
        b = CENTRE_TICKS + (self.direction * self.upper_rad + self.zero_offset_rad) * TICKS_PER_RAD
        lo, hi = min(a, b), max(a, b)
        return math.floor(lo + 1e-6), math.ceil(hi - 1e-6)

    def within(self, joint_rad: float) -> bool:
        return self.lower_rad - LIMIT_TOLERANCE_RAD <= joint_rad <= self.upper_rad + LIMIT_TOLERANCE_RAD


def build_joint_map(robot: RobotParams, protocol: int) -> tuple[JointServo, ...]:
    """The servo map of ``robot`` in params order (legs in leg order, then joints).

    Raises:
        ValueError: if a servo's limits fall outside 0..4095 ticks (zero offset too large).
    """
    g = robot.leg_geometry
    out = []
    for leg in robot.legs:
        for j, joint in enumerate((*LEG_JOINTS, "gripper")):
            spec = robot.servo(leg.name, joint)
            if joint == "gripper":
                lo = min(robot.gripper.open_rad, robot.gripper.closed_rad)
                hi = max(robot.gripper.open_rad, robot.gripper.closed_rad)
            else:
                lo, hi = g.lower_limits_rad[j], g.upper_limits_rad[j]
            model = robot.servo_models[spec.model]
            js = JointServo(
                servo_id=spec.id, model=spec.model, leg=leg.name, leg_index=leg.index, joint=joint,
                joint_index=j, direction=spec.direction, zero_offset_rad=spec.zero_offset_rad,
                lower_rad=lo, upper_rad=hi,
                expected_model_number=model.model_number_p1 if protocol == 1 else model.model_number_p2)
            tlo, thi = js.tick_limits()
            if tlo < 0 or thi > TICKS_PER_REV - 1:
                raise ValueError(f"servo {spec.id} ({leg.name}.{joint}): limits map to ticks "
                                 f"{tlo}..{thi}, outside 0..4095; check zero_offset_deg/direction")
            out.append(js)
    return tuple(out)


def goals_to_ticks(joints: tuple[JointServo, ...], legs_rad, grippers_rad) -> dict[int, int]:
    """Check goals (legs (4, 3), grippers (4,), rad) against the joint limits and convert them to
    goal ticks per servo id: what a SyncWrite of the map carries.

    Raises:
        ValueError: wrong shapes or non-finite values.
        ServoLimitError: the first goal outside its joint's limits (nothing is converted).
    """
    legs = np.asarray(legs_rad, dtype=float)
    grips = np.asarray(grippers_rad, dtype=float)
    if legs.shape != (4, 3) or grips.shape != (4,):
        raise ValueError(f"expected legs (4, 3) and grippers (4,), got {legs.shape} and {grips.shape}")
    if not (np.all(np.isfinite(legs)) and np.all(np.isfinite(grips))):
        raise ValueError("goals must be finite")
    out = {}
    for js in joints:
        q = float(grips[js.leg_index]) if js.joint_index == 3 else float(legs[js.leg_index, js.joint_index])
        if not js.within(q):
            raise ServoLimitError(js.servo_id, f"{js.leg}.{js.joint}", q, js.lower_rad, js.upper_rad)
        q = min(max(q, js.lower_rad), js.upper_rad)    # only float noise is left to absorb
        out[js.servo_id] = js.to_ticks(q)
    return out
