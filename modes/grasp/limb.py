"""Limb manipulation: hand one leg to a task (reach, grasp) while the other three hold the body.

Moving a limb out of stance takes two moves: first all four feet blend together so the body
shifts away from that limb (its centre of mass then sits inside the other three feet's
triangle), then the limb alone moves in joint space to its target, its femur raised on the
way to clear the ground. Back to stance is the reverse: the limb comes down where it stood
(shifted), then the body shifts back. While the limb is away the pose is held
(:class:`LimbHold`). The gait engine (:meth:`modes.walk.engine.GaitEngine.limb`) runs the
moves this planner returns and decides when a limb may move at all (not while walking).

The planner is pure and knows the legs only through what it is given (names, mount angles,
forward kinematics and a solver that raises :class:`modes.errors.GaitReachError`), so it
needs nothing of :mod:`modes.walk`. Body frame FRD; lengths in metres, angles in radians.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from modes.errors import GaitError

# k -> (foot targets (4, 3) or None, joint targets (4, 3) or None, contacts (4,))
MoveFn = Callable[[int], tuple[np.ndarray | None, np.ndarray | None, np.ndarray]]


@dataclass(frozen=True)
class LimbCommand:
    """Hand one limb to manipulation: move its foot/gripper to ``target_body_m`` (body frame),
    or back to stance with ``None``. Before the first lift the body shifts ``shift_m`` away from
    the limb so its centre of mass sits inside the other three feet's triangle."""

    leg_index: int
    target_body_m: tuple[float, float, float] | None
    speed_fraction: float = 0.5
    shift_m: float = 0.05


@dataclass(frozen=True)
class LimbHold:
    """A limb away in manipulation: which leg, how far the stance feet were shifted (2,) and
    the joints (4, 3) held until the next limb command."""

    leg: int
    shift_m: np.ndarray
    joints_rad: np.ndarray


@dataclass(frozen=True)
class LimbMove:
    """One move: ``n_ticks`` ticks of ``fn`` (joint or foot targets, and contacts)."""

    n_ticks: int
    fn: MoveFn


@dataclass(frozen=True)
class LimbPlan:
    """What a limb command comes to: the moves in order, the hold once they are done (None:
    the limb is back in stance) and a summary for the caller (``what``, ``duration_s``, or
    ``already`` when there was nothing to do)."""

    moves: tuple[LimbMove, ...]
    hold: LimbHold | None
    summary: dict


class LimbPlanner:
    """Plans limb moves for one robot.

    Args:
        names: leg names, leg order (for messages).
        mount_rad: (4,) leg mount angles: the body shifts away from a limb along its mount.
        fk: joints (4, 3) -> feet (4, 3), body frame.
        solve: (feet (4, 3), what) -> joints (4, 3); raises GaitReachError.
        standing_feet_m: (4, 3) the standing pose's feet.
        max_speed_rad_s: (4, 3) the joint speeds the engine may command.
        dt_s: the control period.
        shift_ticks: ticks of the body shift (all feet blending together).
        lift_height_m, femur_m: the femur-end lift of a limb leaving or rejoining the ground.
    """

    def __init__(self, names: tuple[str, ...], mount_rad: np.ndarray,
                 fk: Callable[[np.ndarray], np.ndarray], solve: Callable[[np.ndarray, str], np.ndarray],
                 standing_feet_m: np.ndarray, max_speed_rad_s: np.ndarray, dt_s: float, shift_ticks: int,
                 lift_height_m: float, femur_m: float):
        self.names = names
        self.mount_rad = mount_rad
        self.fk, self.solve = fk, solve
        self.standing_feet_m = standing_feet_m
        self.max_speed_rad_s = max_speed_rad_s
        self.dt_s = dt_s
        self.shift_ticks = shift_ticks
        self.lift_height_m, self.femur_m = lift_height_m, femur_m

    def check(self, cmd: LimbCommand) -> None:
        """Check the command's leg, speed and shift (the target is checked by :meth:`plan`).

        Raises:
            GaitError: naming the bad value and its allowed range.
        """
        n = len(self.names)
        if not 0 <= cmd.leg_index < n:
            raise GaitError(f"limb: leg index {cmd.leg_index!r} must be 0..{n - 1}")
        if not (math.isfinite(cmd.speed_fraction) and 0.05 <= cmd.speed_fraction <= 1.0):
            raise GaitError(f"limb: speed fraction {cmd.speed_fraction!r} must be in [0.05, 1]")
        if not (math.isfinite(cmd.shift_m) and 0.0 <= cmd.shift_m <= 0.1):
            raise GaitError(f"limb: shift {cmd.shift_m!r} m must be in [0, 0.1]")

    def plan(self, cmd: LimbCommand, hold: LimbHold | None) -> LimbPlan:
        """The moves for ``cmd`` from standing (``hold`` None) or from the limb's hold (the same
        leg: the engine refuses another one first).

        Raises:
            GaitError: a target that is not three finite numbers.
            GaitReachError: the target, or the shifted stance of the other legs, is
                unreachable or outside a joint limit.
        """
        leg, name = cmd.leg_index, self.names[cmd.leg_index]
        if cmd.target_body_m is None:
            what = f"limb {name} to stance"
            if hold is None:
                return LimbPlan((), None, {"what": what, "already": True})
            shifted = self.standing_feet_m.copy()
            shifted[:, :2] += hold.shift_m
            q_down = self.solve(shifted, what)
            lower = self._blend_leg(hold.joints_rad, q_down, leg, cmd.speed_fraction, lift_end=True)
            unshift = self._feet_blend(shifted, self.standing_feet_m, what)
            moves = (lower, unshift)
            return LimbPlan(moves, None, {"what": what, "duration_s": self._duration_s(moves)})
        target = np.asarray(cmd.target_body_m, dtype=float)
        if target.shape != (3,) or not np.all(np.isfinite(target)):
            raise GaitError(f"limb: target {cmd.target_body_m!r} must be three finite numbers (m)")
        what = f"limb {name} to {np.round(target, 3).tolist()} m"
        moves = []
        if hold is None:
            m = np.array([math.cos(self.mount_rad[leg]), math.sin(self.mount_rad[leg])])
            shift = m * cmd.shift_m        # feet move toward the limb = body away from it
            shifted = self.standing_feet_m.copy()
            shifted[:, :2] += shift
            q_from = self.solve(shifted, what)
            moves.append(self._feet_blend(self.standing_feet_m, shifted, what))
        else:
            shift = hold.shift_m
            q_from = hold.joints_rad
        goal_feet = self.fk(q_from)
        goal_feet[leg] = target
        q_to = self.solve(goal_feet, what)
        moves.append(self._blend_leg(q_from, q_to, leg, cmd.speed_fraction, lift_start=hold is None))
        moves = tuple(moves)
        return LimbPlan(moves, LimbHold(leg, shift, q_to), {"what": what, "duration_s": self._duration_s(moves)})

    def _duration_s(self, moves) -> float:
        return sum(mv.n_ticks for mv in moves) * self.dt_s

    def _blend_leg(self, q_from: np.ndarray, q_to: np.ndarray, leg: int, speed_fraction: float,
                   lift_start: bool = False, lift_end: bool = False) -> LimbMove:
        """Move one leg in joint space (cosine profile) within its servos' speeds, the femur
        raised on a half sine when the foot leaves (``lift_start``) or rejoins (``lift_end``)
        the ground."""
        delta = np.abs(q_to[leg] - q_from[leg])
        lift = self.lift_height_m / self.femur_m if (lift_start or lift_end) else 0.0
        need_s = float(np.max((delta + lift) * (math.pi / 2) / self.max_speed_rad_s[leg]))
        n = max(4, math.ceil(need_s / speed_fraction / self.dt_s))
        others = np.arange(len(q_from)) != leg

        def fn(k: int):
            s = (k + 1) / n
            w = 0.5 - 0.5 * math.cos(math.pi * s)
            q = q_from.copy()
            q[leg] = q_from[leg] + (q_to[leg] - q_from[leg]) * w
            q[leg, 1] += lift * math.sin(math.pi * s)      # femur raised: the foot clears the ground
            contact = others.copy()
            contact[leg] = lift_end and s >= 1.0
            return None, q, contact

        return LimbMove(n, fn)

    def _feet_blend(self, frm: np.ndarray, to: np.ndarray, what: str) -> LimbMove:
        """All feet on the ground, moving together (the body shifts over them).

        Raises:
            GaitReachError: if the end pose cannot be solved.
        """
        n = self.shift_ticks
        self.solve(to, what)

        def fn(k: int):
            w = 0.5 - 0.5 * math.cos(math.pi * (k + 1) / n)
            return frm + (to - frm) * w, None, np.ones(len(frm), dtype=bool)

        return LimbMove(n, fn)
