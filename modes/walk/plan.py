"""One gait cycle for one step: where every foot is, body frame, at every phase.

:class:`CyclePlan` composes the parts: the contact schedule (:mod:`modes.walk.schedule`: which
role stands when), the stance (:mod:`modes.walk.stance`: the body's motion over its planted
feet, eq. 4's trot lift) and the swings (:mod:`modes.walk.swing`). It pairs the legs by axis
for the walking direction, fixes each stance foot's point on the ground, and answers
:meth:`CyclePlan.feet` for any phase. It knows nothing of joints: the engine solves the
inverse kinematics and checks limits and speeds.

Body frame FRD; positive yaw is clockwise seen from above. All lengths in metres.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from modes.walk.schedule import GaitSpec
from modes.walk.stance import BodyMotion, TrotLift, rot2
from modes.walk.swing import SwingShape, swing_point


def p_axis_leg_for(mount_rad: np.ndarray, step_m: np.ndarray) -> int:
    """The leg whose axis is most parallel to the step (leg 0 for no step; ties go to the
    lower leg index)."""
    n = len(mount_rad)
    dirs = np.stack([np.cos(mount_rad), np.sin(mount_rad)], axis=1)
    if np.linalg.norm(step_m) > 1e-12:
        u = step_m / np.linalg.norm(step_m)
        return int(np.argmax(np.abs(dirs @ u) + 1e-9 * np.arange(n)[::-1]))
    return 0


class CyclePlan:
    """One gait cycle for one step: foot positions in the body frame as a function of phase.

    Args:
        spec: the gait.
        neutral_feet_m: (4, 3) standing foot positions, body frame: each stance is centred on
            its leg's neutral foot at mid-stance.
        mount_rad: (4,) leg mount angles (which legs share an axis follows from them).
        step_m: (2,) body displacement per cycle, body frame (x, y); or zero with ``turn_rad``.
        turn_rad: body yaw change per cycle (turning in place), else 0.
        swing_p, swing_q: swing shapes for the P and Q roles.
        femur_m, theta1_init_rad, reach_m: geometry for the eq. 4 lift.
        p_axis_leg: which leg's axis is P (default: the one most parallel to the step).
        lift_cap: optional (leg, foot xy, stance z) -> highest lift the leg can reach there;
            a swing never lifts a foot beyond it (the knee's fold limit near the hip).
        start_feet_xy: optional (4, 2) where the feet are at phase 0 (a cycle that follows a
            different one, e.g. after a correction): a leg touching down at phase 0 keeps that
            point for its stance, a leg lifting off at phase 0 swings from it; the others (and
            every later touchdown) are centred on the stance centre as usual.
        stance_centre_xy: optional (4, 2) where each stance is centred at mid-stance, body
            frame (default: the neutral feet; eq. 6's segment middle for the paper's canter).
        eq4_yaw: the reading of eq. 4's hip yaw (:class:`modes.walk.stance.TrotLift`).

    Raises:
        ValueError: if the gait's body segments do not add up to the step.
    """

    def __init__(self, spec: GaitSpec, neutral_feet_m: np.ndarray, mount_rad: np.ndarray,
                 step_m: np.ndarray, turn_rad: float, swing_p: SwingShape, swing_q: SwingShape,
                 femur_m: float, theta1_init_rad: float, reach_m: float,
                 p_axis_leg: int | None = None,
                 lift_cap: Callable[[int, np.ndarray, float], float] | None = None,
                 start_feet_xy: np.ndarray | None = None, stance_centre_xy: np.ndarray | None = None,
                 eq4_yaw: str = "literal"):
        self._args = (spec, neutral_feet_m, mount_rad, swing_p, swing_q, femur_m, theta1_init_rad, reach_m)
        self._kw = {"lift_cap": lift_cap, "stance_centre_xy": stance_centre_xy, "eq4_yaw": eq4_yaw}
        self.spec = spec
        self.lift_cap = lift_cap
        self.neutral = np.asarray(neutral_feet_m, dtype=float)
        self.step = np.asarray(step_m, dtype=float).reshape(2)
        self.turn = float(turn_rad)
        n = len(mount_rad)
        dirs = np.stack([np.cos(mount_rad), np.sin(mount_rad)], axis=1)
        # Pair legs by axis: leg 0 and the leg most opposite to it share an axis.
        if p_axis_leg is None:
            p_axis_leg = p_axis_leg_for(mount_rad, self.step)
        pa = dirs[p_axis_leg]
        self.p_axis_leg = p_axis_leg
        self.is_p = np.abs(dirs @ pa) > math.cos(math.radians(45.0))
        self.p_axis = pa
        self.q_axis = np.array([-pa[1], pa[0]])
        self.roles = [spec.role(bool(p)) for p in self.is_p]
        self.shapes = [swing_p if p else swing_q for p in self.is_p]
        self.motion = BodyMotion(spec, self.step, self.turn, self.p_axis, self.q_axis)
        self.lift = TrotLift(spec, self.motion, self.p_axis, reach_m, femur_m, theta1_init_rad, eq4_yaw)
        centre = self.neutral[:, :2] if stance_centre_xy is None else np.asarray(stance_centre_xy, dtype=float)
        self.stance_centre_xy = centre
        # Each leg's world-fixed stance point (relative to the cycle start pose), centred on
        # its stance centre at mid-stance.
        self._w = np.zeros((n, 2))
        for i, role in enumerate(self.roles):
            s, e = role.stance_start, role.stance_start + role.duty
            d_s, psi_s = self.body_pose(s)
            d_e, psi_e = self.body_pose(e)
            d_h, psi_h = 0.5 * (d_s + d_e), 0.5 * (psi_s + psi_e)
            self._w[i] = rot2(psi_h) @ centre[i] + d_h
        w_nominal = self._w.copy()
        if start_feet_xy is not None:
            for i, role in enumerate(self.roles):
                if abs(role.stance_start) < 1e-12:
                    self._w[i] = np.asarray(start_feet_xy[i], dtype=float)   # landed there at phase 0
        # How far each foot travels over the ground while it swings (world frame): from its
        # stance point to the next cycle's, which is centred on the neutral stance again (a leg
        # that started this cycle off-centre, after a correction or a trim, re-centres).
        self._travel = np.zeros(n)
        for i in range(n):
            w_next = rot2(self.turn) @ w_nominal[i] + self.step
            self._travel[i] = float(np.linalg.norm(w_next - self._w[i]))
        # Where each swing starts and ends, body frame (periodic: the same every cycle).
        self._lo = [self._stance_xy(i, r.stance_start + r.duty) for i, r in enumerate(self.roles)]
        if start_feet_xy is not None:
            for i, r in enumerate(self.roles):
                if abs((r.stance_start + r.duty) % 1.0) < 1e-12:        # lifts off at phase 0
                    self._lo[i] = np.asarray(start_feet_xy[i], dtype=float)
        # touchdown points from the neutral-centred stance points (a leg landing at phase 1
        # lands where the next, uncorrected cycle would have it)
        self._td = [rot2(-self.body_pose(r.stance_start)[1]) @ (w_nominal[i] - self.body_pose(r.stance_start)[0])
                    for i, r in enumerate(self.roles)]
        self._neutral_z = [float(z) for z in self.neutral[:, 2]]
        # plain floats for the per-tick path (numpy's per-call cost dominates on 2-vectors)
        self._w_f = [(float(w[0]), float(w[1])) for w in self._w]
        self._lo_f = [(float(v[0]), float(v[1])) for v in self._lo]
        self._td_f = [(float(v[0]), float(v[1])) for v in self._td]

    def replan(self, step_m: np.ndarray, turn_rad: float, start_feet_xy: np.ndarray) -> CyclePlan:
        """The same gait, legs and geometry for another step, starting from ``start_feet_xy``
        (a correction, a trim handed over, the partial last step)."""
        spec, neutral, mount, swing_p, swing_q, femur, theta1, reach = self._args
        return CyclePlan(spec, neutral, mount, step_m, turn_rad, swing_p, swing_q, femur, theta1, reach,
                         p_axis_leg=self.p_axis_leg, start_feet_xy=start_feet_xy, **self._kw)

    # ---- body ------------------------------------------------------------------------------

    def body_pose(self, phase: float) -> tuple[np.ndarray, float]:
        """Body displacement (2,) and yaw relative to the pose at phase 0; phase may exceed 1."""
        dx, dy, psi = self.motion.pose(phase)
        return np.array([dx, dy]), psi

    def body_lift_m(self, phase: float) -> float:
        """Eq. 4 body lift (up positive) at ``phase`` (see :class:`modes.walk.stance.TrotLift`)."""
        return self.lift.at(phase)

    # ---- feet ------------------------------------------------------------------------------

    def end_feet(self) -> np.ndarray:
        """Foot positions (4, 3) at the end of the cycle (phase 1), body frame. Equal to
        ``feet(0)`` for a periodic plan; differs after a correction (``start_feet_xy``).

        Raises:
            ValueError: if a leg is mid-stride at the cycle boundary (not a gait of this engine).
        """
        out = self.neutral.copy()
        for i, role in enumerate(self.roles):
            if abs((role.stance_start + role.duty) % 1.0) < 1e-12:     # stance ends at phase 1
                out[i, :2] = self._stance_xy(i, role.stance_start + role.duty)
            elif abs(role.stance_start % 1.0) < 1e-12:                  # swing lands at phase 1
                out[i, :2] = self._td[i]
            else:
                raise ValueError(f"{self.spec.name}: leg {i} is mid-stride at the cycle boundary")
        return out

    def _stance_xy(self, i: int, phase_unwrapped: float) -> np.ndarray:
        d, psi = self.body_pose(phase_unwrapped)
        return rot2(-psi) @ (self._w[i] - d)

    def feet(self, phase: float) -> tuple[np.ndarray, np.ndarray]:
        """Foot positions (4, 3) in the body frame and planned contacts (4,) at phase in [0, 1)."""
        rows, contact = self._rows(phase)
        return np.array(rows), np.array(contact)

    def _rows(self, phase: float) -> tuple[list, list]:
        """:meth:`feet` as plain lists (one array for many phases is cheaper than many)."""
        phase = phase % 1.0
        rows = []
        contact = []
        lift = self.lift.at(phase)
        dx0, dy0, psi0 = self.motion.pose(phase)
        sx, sy = self.motion.step_xy
        for i, role in enumerate(self.roles):
            tau = role.stance_time(phase)
            z0 = self._neutral_z[i] + lift
            if tau < role.duty:
                k = math.floor(role.stance_start + tau + 1e-12)   # stance began last cycle: k = 1
                wx, wy = self._w_f[i]
                rx, ry = wx - (dx0 + k * sx), wy - (dy0 + k * sy)
                psi = psi0 + k * self.turn
                if psi:
                    c, s = math.cos(psi), math.sin(psi)
                    rx, ry = c * rx + s * ry, -s * rx + c * ry
                rows.append((rx, ry, z0))
                contact.append(True)
                continue
            sigma = (tau - role.duty) / (1.0 - role.duty)
            (x, y), up = swing_point(self.shapes[i], self._lo_f[i], self._td_f[i], sigma, self._travel[i])
            if self.lift_cap is not None:
                up = min(up, self.lift_cap(i, (x, y), z0))
            rows.append((x, y, z0 - up))
            contact.append(up <= 0.0)
        return rows, contact

    def samples(self, ticks: int) -> tuple[np.ndarray, np.ndarray]:
        """The cycle sampled at ``ticks`` per cycle: feet (ticks + 1, 4, 3) and contacts
        (ticks + 1, 4) at phases k / ticks, the last row the cycle's end (phase 1, every foot
        down: :meth:`end_feet`)."""
        rows = [self._rows(k / ticks) for k in range(ticks)]
        feet = np.array([f for f, _ in rows] + [self.end_feet().tolist()])
        contacts = np.array([c for _, c in rows] + [[True] * len(self.roles)])
        return feet, contacts
