"""Where to put a foot so that its gripper's grasp centre lands on an object.

The gripper's fingers close beyond the foot, on the tibia's axis: their grasp centre sits
``beyond_m`` past the foot point along the tibia (``params_data/grasp.toml [reach]``). A point
on the tibia's axis that far out is the foot of the same leg with a tibia ``beyond_m`` longer,
so the joints that put the grasp centre on a target are that longer leg's inverse kinematics,
and the foot target is the real leg's forward kinematics of those joints.

A grasp target is given in the body frame as the body stands when the command arrives; the limb
move first shifts the body ``shift_m`` away from the limb (its centre of mass over the other
three feet, :mod:`modes.grasp.limb`), which moves every point fixed on the ground by the same
shift in the body frame: :func:`limb_shift_m` says how much. Pure; knows the legs only through
a kinematics value (``modes.walk.kinematics.LegKinematics``: a dataclass with ``tibia_m``,
``fk`` and ``ik``). Body frame FRD, metres.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from modes.errors import GaitError


def limb_shift_m(mount_rad: float, shift_m: float) -> np.ndarray:
    """(2,) how far a point fixed on the ground moves in the body frame (x, y) when the body
    shifts ``shift_m`` away from the limb mounted at ``mount_rad`` (the limb move's first step)."""
    return np.array([math.cos(mount_rad), math.sin(mount_rad)]) * shift_m


def foot_for_grasp(kin, leg: int, grasp_point_m, beyond_m: float, joints_rad: np.ndarray) -> tuple[float, float, float]:
    """The foot target (body frame) that puts leg ``leg``'s grasp centre on ``grasp_point_m``.

    Args:
        kin: the legs' kinematics (``LegKinematics``).
        leg: leg index.
        grasp_point_m: (3,) the object's centre, body frame (after any shift).
        beyond_m: the grasp centre's distance past the foot point on the tibia's axis.
        joints_rad: (4, 3) the legs' joints now (the other legs are solved where they are, only
            to satisfy the solver's all-legs shape).

    Raises:
        GaitError: a target that is not three finite numbers, or a negative ``beyond_m``.
        KinematicsError (GaitReachError's kind): the grasp centre cannot reach the target.
    """
    p = np.asarray(grasp_point_m, dtype=float)
    if p.shape != (3,) or not np.all(np.isfinite(p)):
        raise GaitError(f"grasp: target {grasp_point_m!r} must be three finite numbers (m)")
    if not (math.isfinite(beyond_m) and beyond_m >= 0.0):
        raise GaitError(f"grasp: grasp centre {beyond_m!r} m past the foot must be >= 0")
    longer = dataclasses.replace(kin, tibia_m=kin.tibia_m + beyond_m)
    feet = longer.fk(np.asarray(joints_rad, dtype=float))
    feet[leg] = p
    q = longer.ik(feet)
    foot = kin.fk(q)[leg]
    return (float(foot[0]), float(foot[1]), float(foot[2]))
