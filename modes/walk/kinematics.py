"""Kinematics of MorphoGear's yaw-pitch-pitch legs, one leg or all four at once (numpy).

Conventions (see ``foundation.params`` for the frames):
  * joint vector per leg ``q = (hip_yaw, hip_pitch, knee)`` in radians;
  * hip yaw turns about the leg frame's +z (down), i.e. clockwise seen from above;
  * after the yaw, the hip-pitch axis sits ``hip_offset_m`` out along the leg;
  * hip pitch is the femur's angle above horizontal, the knee is relative to the femur, so
    the tibia's angle above horizontal is ``hip_pitch + knee``.

Forward kinematics in the leg plane, with ``a`` the hip offset::

    reach = a + l_F cos(q1) + l_T cos(q1 + q2)
    up    =     l_F sin(q1) + l_T sin(q1 + q2)

Inverse kinematics is the paper's planar two-link solution (eq. 7-10) after the yaw; the knee
branch is chosen explicitly (``negative`` = paper eq. 8). Unreachable targets and targets
that need a joint outside its limits raise, naming the leg and the limit; nothing is clipped.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np

from foundation.params import LEG_JOINTS, RobotParams

_EPS = 1e-9
_DEFAULT_KNEE_MARGIN_RAD = math.radians(3.0)


class KinematicsError(ValueError):
    """A foot target the leg cannot take."""

    def __init__(self, leg: str, message: str):
        self.leg = leg
        super().__init__(f"leg {leg}: {message}")


class UnreachableError(KinematicsError):
    """The target is farther than the stretched leg, nearer than the folded leg, or on the yaw axis."""


class JointLimitError(KinematicsError):
    """The target needs a joint angle outside that joint's limits."""

    def __init__(self, leg: str, joint: str, value_rad: float, lo_rad: float, hi_rad: float):
        self.joint = joint
        self.value_rad = value_rad
        self.lo_rad = lo_rad
        self.hi_rad = hi_rad
        super().__init__(
            leg,
            f"{joint} = {math.degrees(value_rad):.2f} deg is outside its limits "
            f"[{math.degrees(lo_rad):.1f}, {math.degrees(hi_rad):.1f}] deg",
        )


@dataclass(frozen=True)
class LegKinematics:
    """Geometry of the four legs, precomputed as arrays (leg order = params order)."""

    names: tuple[str, ...]
    hip_offset_m: float
    femur_m: float
    tibia_m: float
    knee_sign: float
    mount_rad: np.ndarray          # (4,)
    hip_body_m: np.ndarray         # (4, 3) hip-yaw axis at hip height, body frame
    rot: np.ndarray                # (4, 3, 3) leg frame -> body frame
    lower_rad: np.ndarray          # (3,)
    upper_rad: np.ndarray          # (3,)

    @classmethod
    def from_params(cls, robot: RobotParams) -> LegKinematics:
        g = robot.leg_geometry
        mount = np.array([leg.mount_angle_rad for leg in robot.legs])
        c, s = np.cos(mount), np.sin(mount)
        rot = np.zeros((len(mount), 3, 3))
        rot[:, 0, 0], rot[:, 0, 1], rot[:, 1, 0], rot[:, 1, 1], rot[:, 2, 2] = c, -s, s, c, 1.0
        for arr in (mount, rot):
            arr.setflags(write=False)
        hip = np.array([leg.hip_position_m for leg in robot.legs])
        hip.setflags(write=False)
        lo = np.array(g.lower_limits_rad)
        hi = np.array(g.upper_limits_rad)
        lo.setflags(write=False)
        hi.setflags(write=False)
        return cls(names=robot.leg_names, hip_offset_m=g.hip_offset_m, femur_m=g.femur_m,
                   tibia_m=g.tibia_m, knee_sign=-1.0 if g.knee_branch == "negative" else 1.0,
                   mount_rad=mount, hip_body_m=hip, rot=rot, lower_rad=lo, upper_rad=hi)

    # ---- frames -----------------------------------------------------------------------------

    def leg_to_body(self, p_leg: np.ndarray) -> np.ndarray:
        """Points (..., 4, 3) in each leg's frame -> body frame."""
        return np.einsum("lij,...lj->...li", self.rot, p_leg) + self.hip_body_m

    def body_to_leg(self, p_body: np.ndarray) -> np.ndarray:
        """Points (..., 4, 3) in the body frame -> each leg's frame."""
        return np.einsum("lji,...lj->...li", self.rot, p_body - self.hip_body_m)

    # ---- forward ----------------------------------------------------------------------------

    def fk_leg_frame(self, q: np.ndarray) -> np.ndarray:
        """Foot positions (..., 3) in the leg frames for joint angles q (..., 3)."""
        q = np.asarray(q, dtype=float)
        q0, q1, q2 = q[..., 0], q[..., 1], q[..., 2]
        reach = self.hip_offset_m + self.femur_m * np.cos(q1) + self.tibia_m * np.cos(q1 + q2)
        up = self.femur_m * np.sin(q1) + self.tibia_m * np.sin(q1 + q2)
        return np.stack([reach * np.cos(q0), reach * np.sin(q0), -up], axis=-1)

    def fk(self, q: np.ndarray) -> np.ndarray:
        """Foot positions (..., 4, 3) in the body frame for joint angles q (..., 4, 3)."""
        return self.leg_to_body(self.fk_leg_frame(q))

    def knee_leg_frame(self, q: np.ndarray) -> np.ndarray:
        """Knee positions (..., 3) in the leg frames."""
        q = np.asarray(q, dtype=float)
        reach = self.hip_offset_m + self.femur_m * np.cos(q[..., 1])
        up = self.femur_m * np.sin(q[..., 1])
        return np.stack([reach * np.cos(q[..., 0]), reach * np.sin(q[..., 0]), -up], axis=-1)

    # ---- inverse ----------------------------------------------------------------------------

    def ik_leg_frame(self, p_leg: np.ndarray, check_limits: bool = True) -> np.ndarray:
        """Joint angles (..., 4, 3) that put each foot at p_leg (..., 4, 3), leg frames.

        Raises:
            UnreachableError: a target out of the leg's annulus or on the hip-yaw axis.
            JointLimitError: a solution outside the joint limits (first offending leg/joint).
        """
        p = np.asarray(p_leg, dtype=float)
        if p.shape[-2:] != (len(self.names), 3):
            raise ValueError(f"expected foot targets of shape (..., {len(self.names)}, 3), got {p.shape}")
        x, y, z = p[..., 0], p[..., 1], p[..., 2]
        horiz = np.hypot(x, y)
        rho = horiz - self.hip_offset_m
        lf, lt = self.femur_m, self.tibia_m
        d2 = rho * rho + z * z
        c2 = (d2 - (lf * lf + lt * lt)) * (1.0 / (2.0 * lf * lt))
        ok = (np.abs(c2) <= 1.0 + 1e-12) & (horiz >= _EPS)     # False for NaN too
        if not ok.all():
            self._raise_unreachable(p, horiz, d2, c2, ok)
        q = np.empty(p.shape)
        q[..., 0] = np.arctan2(y, x)
        q2 = np.arccos(np.minimum(np.maximum(c2, -1.0), 1.0))  # only rounding is bounded here
        if self.knee_sign < 0:
            q2 = -q2
        q1 = np.arctan2(-z, rho) - np.arctan2(lt * np.sin(q2), lf + lt * np.cos(q2))
        q[..., 1] = np.where(q1 > np.pi, q1 - 2.0 * np.pi, q1)
        q[..., 2] = q2
        if check_limits:
            self.check_limits(q)
        return q

    def _raise_unreachable(self, p, horiz, d2, c2, ok) -> None:
        idx = tuple(int(v) for v in np.argwhere(~ok)[0])
        i = idx[-1]
        lf, lt = self.femur_m, self.tibia_m
        target = np.round(p[idx], 4).tolist()
        if not np.all(np.isfinite(p[idx])):
            raise UnreachableError(self.names[i], f"target {target} is not finite")
        d = math.sqrt(d2[idx])
        if horiz[idx] < _EPS:
            why = "target lies on the hip-yaw axis"
        elif c2[idx] > 1.0:
            why = f"target {d * 1000:.1f} mm from the hip-pitch axis is beyond the stretched leg ({(lf + lt) * 1000:.1f} mm)"
        else:
            why = f"target {d * 1000:.1f} mm from the hip-pitch axis is inside the folded leg ({abs(lf - lt) * 1000:.1f} mm)"
        raise UnreachableError(self.names[i], f"{why} (target {target} m, leg frame)")

    def ik(self, feet_body: np.ndarray, check_limits: bool = True) -> np.ndarray:
        """Joint angles (..., 4, 3) that put the feet at feet_body (..., 4, 3), body frame.

        Raises as ik_leg_frame."""
        return self.ik_leg_frame(self.body_to_leg(np.asarray(feet_body, dtype=float)), check_limits)

    def check_limits(self, q: np.ndarray, tol_rad: float = 1e-9) -> None:
        """Raise JointLimitError for the first joint of q (..., 4, 3) outside its limits."""
        q = np.asarray(q)
        over = (q < self.lower_rad - tol_rad) | (q > self.upper_rad + tol_rad)
        if over.any():
            idx = tuple(int(v) for v in np.argwhere(over)[0])
            leg, j = idx[-2], idx[-1]
            raise JointLimitError(self.names[leg], LEG_JOINTS[j], float(q[idx]),
                                  float(self.lower_rad[j]), float(self.upper_rad[j]))

    def max_lift_m(self, leg: int, foot_xy_body: np.ndarray, stance_z_body: float,
                   knee_margin_rad: float = math.radians(3.0)) -> float:
        """Highest a foot above (x, y) can be lifted from the stance plane before the knee
        reaches its fold limit less a margin (a foot near the hip cannot be lifted far)."""
        if knee_margin_rad == _DEFAULT_KNEE_MARGIN_RAD:
            d_min2 = self._fold_d_min2
        else:
            fold = min(-self.lower_rad[2], self.upper_rad[2]) - knee_margin_rad
            lf, lt = self.femur_m, self.tibia_m
            d_min2 = lf * lf + lt * lt + 2.0 * lf * lt * math.cos(fold)
        hx, hy, hz = self._hip_f[leg]
        rho = math.hypot(foot_xy_body[0] - hx, foot_xy_body[1] - hy) - self.hip_offset_m
        depth = stance_z_body - hz
        rest = d_min2 - rho * rho
        return depth - math.sqrt(rest) if rest > 0.0 else depth

    @functools.cached_property
    def _hip_f(self) -> tuple[tuple[float, float, float], ...]:
        return tuple(tuple(float(v) for v in h) for h in self.hip_body_m)

    @functools.cached_property
    def _fold_d_min2(self) -> float:
        fold = min(-self.lower_rad[2], self.upper_rad[2]) - _DEFAULT_KNEE_MARGIN_RAD
        lf, lt = self.femur_m, self.tibia_m
        return float(lf * lf + lt * lt + 2.0 * lf * lt * math.cos(fold))

    # ---- poses ------------------------------------------------------------------------------

    def standing_joints(self, theta1_init_rad: float) -> np.ndarray:
        """The standing pose: no yaw, femur theta1_init below horizontal, tibia vertical."""
        q = np.zeros((len(self.names), 3))
        q[:, 1] = -theta1_init_rad
        q[:, 2] = -(math.pi / 2 - theta1_init_rad)
        return q

    def standing_height_m(self, theta1_init_rad: float) -> float:
        """Paper eq. 5: H = l_F sin(theta1_init) + l_T (hip-pitch axis above the foot)."""
        return self.femur_m * math.sin(theta1_init_rad) + self.tibia_m
