"""The stance side of a gait cycle: how the body moves over its planted feet.

A stance foot is fixed in the world, so in the body frame it moves opposite to the body; all
a plan needs for its stance legs is the body's pose over the cycle. :class:`BodyMotion`
resolves a gait's body segments (:class:`modes.walk.schedule.BodySegment`) against one step
(a displacement, body frame, and a yaw change) into that pose as a function of phase;
:class:`TrotLift` is the vertical part the paper adds to the trot's sweep (eq. 4).

Body frame FRD; positive yaw is clockwise seen from above. Lengths in metres, angles in radians.
"""

from __future__ import annotations

import math

import numpy as np

from foundation.params import EQ4_YAW_INPUTS
from modes.walk.equations import trot_body_lift_m
from modes.walk.schedule import GaitSpec


def profile(u: float, kind: str) -> float:
    """Share of a segment done at ``u`` in [0, 1] (clamped): ``linear`` or ``smooth`` (cosine)."""
    u = 0.0 if u < 0.0 else 1.0 if u > 1.0 else u
    if kind == "linear":
        return u
    return 0.5 - 0.5 * math.cos(math.pi * u)


def rot2(psi: float) -> np.ndarray:
    """The 2-D rotation matrix by ``psi``."""
    c, s = math.cos(psi), math.sin(psi)
    return np.array([[c, -s], [s, c]])


class BodyMotion:
    """The body's planar pose over one cycle of ``spec`` for one step.

    Args:
        spec: the gait (its body segments).
        step_m: (2,) body displacement over the cycle, body frame at phase 0.
        turn_rad: body yaw change over the cycle.
        p_axis, q_axis: (2,) unit vectors of the P and Q axes, body frame.

    Raises:
        ValueError: if the segments do not add up to the step and the turn.
    """

    def __init__(self, spec: GaitSpec, step_m: np.ndarray, turn_rad: float, p_axis: np.ndarray,
                 q_axis: np.ndarray):
        self.step = np.asarray(step_m, dtype=float).reshape(2)
        self.turn = float(turn_rad)
        self.segments = []      # (segment, displacement (2,), yaw)
        for seg in spec.body:
            if seg.component == "all":
                vec, rot = self.step * seg.fraction, self.turn * seg.fraction
            else:   # the step's projection on one axis; the turn shared out by duration
                ax = p_axis if seg.component == "P" else q_axis
                vec = ax * float(ax @ self.step) * seg.fraction
                rot = self.turn * (seg.end - seg.start)
            self.segments.append((seg, vec, rot))
        total = sum((v for _, v, _ in self.segments), np.zeros(2))
        if np.linalg.norm(total - self.step) > 1e-9 or abs(sum(r for *_, r in self.segments) - self.turn) > 1e-12:
            raise ValueError(f"{spec.name}: body segments do not add up to the step")
        # plain floats for the per-tick path (numpy's per-call cost dominates on 2-vectors)
        self.step_xy = (float(self.step[0]), float(self.step[1]))
        self._segs_f = [(sg.start, sg.end - sg.start, sg.profile, float(v[0]), float(v[1]), float(r))
                        for sg, v, r in self.segments]

    def pose(self, phase: float) -> tuple[float, float, float]:
        """Body displacement (x, y) and yaw relative to the pose at phase 0; phase may exceed 1
        (whole cycles add whole steps)."""
        k = math.floor(phase)
        f = phase - k
        sx, sy = self.step_xy
        dx, dy, psi = sx * k, sy * k, self.turn * k
        for start, span, prof, vx, vy, rot in self._segs_f:
            w = profile((f - start) / span, prof)
            dx += vx * w
            dy += vy * w
            psi += rot * w
        return dx, dy, psi


class TrotLift:
    """Eq. 4's body lift over the trot's (and gallop's) support sweep, up positive.

    The support pair sweeps +-half the lift segment's step about its fixed feet; the hip-yaw
    deviation at the ends of the sweep, ``theta_max``, is the step's component across the
    support axis over the reach ``l`` (hip-yaw axis to the standing foot). Eq. 4 gives the
    lift ``L(theta0)`` for a hip yaw ``theta0``; which ``theta0`` over the sweep (``u`` from 0
    to 1) is a reading of the paper, ``eq4_yaw``:

    * ``"literal"``: the paper's words, the yaw "increasing during the first half of the step
      and then decreasing": ``theta0 = theta_max sin(pi u)``, lift ``L(theta0)``: the body
      rises to ``L(theta_max)`` mid-sweep and comes back down;
    * ``"support_leg"``: the support legs' own yaw as the sweep turns them,
      ``theta0 = atan2((w(u) - 1/2) d, l)`` from ``-theta_max`` through 0 to ``+theta_max``
      (``w`` the body's share of the segment done, ``d`` the step across the support axis),
      the lift measured from the sweep's ends, ``L(theta0) - L(theta_max)``: the body is at its
      standing height where the sweep starts and ends (the hand-over to the other pair) and
      lowest, by ``L(theta_max)``, mid-sweep where the compression eq. 1 describes is zero.

    With exact inverse kinematics the feet land where planned either way: the lift changes
    the body's height over the sweep, not where it goes.

    Args:
        spec: the gait; no lift unless ``spec.eq4_lift_segment`` names a body segment.
        motion: the cycle's body motion (its resolved segments).
        p_axis: (2,) unit vector of the P axis (across the support pair).
        reach_m: ``l``, the horizontal hip-yaw-axis-to-foot distance of the standing pose.
        femur_m, theta1_init_rad: the femur and the standing hip pitch of eq. 4.
        eq4_yaw: one of :data:`EQ4_YAW_INPUTS`.

    Raises:
        ValueError: an unknown ``eq4_yaw``.
    """

    def __init__(self, spec: GaitSpec, motion: BodyMotion, p_axis: np.ndarray, reach_m: float,
                 femur_m: float, theta1_init_rad: float, eq4_yaw: str = "literal"):
        if eq4_yaw not in EQ4_YAW_INPUTS:
            raise ValueError(f"eq4_yaw {eq4_yaw!r} is not one of {EQ4_YAW_INPUTS}")
        self.eq4_yaw = eq4_yaw
        self.reach_m = reach_m
        self.femur_m, self.theta1_init_rad = femur_m, theta1_init_rad
        self.theta_max_rad = 0.0
        self.segment = None
        if spec.eq4_lift_segment is not None:
            seg, vec, _ = motion.segments[spec.eq4_lift_segment]
            self.segment = seg
            self.across_m = abs(float(vec @ p_axis))
            self.theta_max_rad = math.atan2(0.5 * self.across_m, reach_m)
        self.peak_m = trot_body_lift_m(self.theta_max_rad, theta1_init_rad, femur_m)

    def at(self, phase: float) -> float:
        """Body lift (m, up positive) at ``phase``; zero outside the sweep."""
        if self.segment is None or self.peak_m == 0.0:
            return 0.0
        seg = self.segment
        f = phase % 1.0
        if not seg.start <= f < seg.end:
            return 0.0
        u = (f - seg.start) / (seg.end - seg.start)
        if self.eq4_yaw == "literal":
            theta0 = self.theta_max_rad * math.sin(math.pi * u)
            return trot_body_lift_m(theta0, self.theta1_init_rad, self.femur_m)
        theta0 = math.atan2((profile(u, seg.profile) - 0.5) * self.across_m, self.reach_m)
        return trot_body_lift_m(theta0, self.theta1_init_rad, self.femur_m) - self.peak_m

    def support_yaw_rad(self, phase: float) -> float:
        """The support legs' yaw deviation the sweep gives at ``phase`` (the ``support_leg``
        reading's ``theta0``; 0 outside the sweep)."""
        if self.segment is None:
            return 0.0
        seg = self.segment
        f = phase % 1.0
        if not seg.start <= f < seg.end:
            return 0.0
        u = (f - seg.start) / (seg.end - seg.start)
        return math.atan2((profile(u, seg.profile) - 0.5) * self.across_m, self.reach_m)
