"""A command's cycles solved ahead: the rows a tick reads instead of planning and solving.

Planning a cycle (:meth:`modes.walk.plan.CyclePlan.feet`) and solving its joints
(:meth:`modes.walk.kinematics.LegKinematics.ik`) costs tens of microseconds a tick in Python;
the same work done for many ticks at once costs little more than for one. The engine keeps:

* :class:`CycleTable`: a prepared command's nominal cycle, every row solved when the command
  is checked (the validation needs them anyway), read-only;
* :class:`OnlineCycle`: a cycle re-planned while walking (a correction, a trim handed over),
  planned and solved :data:`CHUNK_TICKS` ticks ahead at a time;
* :class:`JointRows`: a transition's joints and feet, solved when it is prepared.

Row ``k`` of a cycle is phase ``k / ticks``; row ``ticks`` is its end (phase 1, every foot
down). The rows hold the same numbers a tick-by-tick computation gives (the regression
recording checks it bit for bit).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from modes.walk.kinematics import KinematicsError, LegKinematics
from modes.walk.plan import CyclePlan


def _frozen(a: np.ndarray) -> np.ndarray:
    a.setflags(write=False)
    return a


# ticks of a cycle re-planned online that one inverse-kinematics call solves ahead
CHUNK_TICKS = 16


@dataclass(frozen=True)
class CycleTable:
    """A nominal cycle solved ahead, one row per tick at phases k / ticks: feet (ticks + 1,
    4, 3), joints (ticks + 1, 4, 3) and contacts (ticks + 1, 4), the last row the cycle's end
    (phase 1); and the body's planned pose (x m, y m, yaw rad) at each of the ``ticks``
    phases. Read-only."""

    plan: CyclePlan
    feet: np.ndarray
    joints: np.ndarray
    contacts: np.ndarray
    poses: tuple[tuple[float, float, float], ...]

    @classmethod
    def solve(cls, plan: CyclePlan, ticks: int, solve: Callable[[np.ndarray], np.ndarray]) -> CycleTable:
        """Sample ``plan`` at ``ticks`` per cycle and solve every row with ``solve`` (feet ->
        joints; its errors pass through)."""
        feet, contacts = plan.samples(ticks)
        joints = solve(feet)
        poses = tuple(plan.motion.pose(k / ticks) for k in range(ticks))
        return cls(plan, _frozen(feet), _frozen(joints), _frozen(contacts), poses)

    def at(self, row: int) -> tuple[np.ndarray, np.ndarray]:
        """Feet (4, 3) and contacts (4,) of ``row``."""
        return self.feet[row], self.contacts[row]

    def joints_at(self, row: int) -> np.ndarray:
        return self.joints[row]

    def pose(self, kk: int) -> tuple[float, float, float]:
        """The body's planned (x m, y m, yaw rad) at phase ``kk / ticks``."""
        return self.poses[kk]


class OnlineCycle:
    """A cycle re-planned while walking (a correction, a trim handed over): the same rows as a
    :class:`CycleTable`, planned and solved :data:`CHUNK_TICKS` ticks ahead at a time (one
    inverse-kinematics call per chunk rather than one per tick; the same feet and joints)."""

    def __init__(self, plan: CyclePlan, ticks: int, kin: LegKinematics):
        self.plan, self.ticks, self.kin = plan, ticks, kin
        n = ticks + 1
        self.feet = np.empty((n, len(plan.roles), 3))
        self.contacts = np.empty((n, len(plan.roles)), dtype=bool)
        self.joints = np.empty((n, len(plan.roles), 3))
        self.planned = 0        # rows [0, planned) have feet and contacts
        self.solved = 0         # rows [first chunk start, solved) have joints

    def _plan_to(self, end: int) -> None:
        for r in range(self.planned, end):
            if r == self.ticks:
                self.feet[r], self.contacts[r] = self.plan.end_feet(), True
            else:
                self.feet[r], self.contacts[r] = self.plan.feet(r / self.ticks)
        self.planned = max(self.planned, end)

    def at(self, row: int) -> tuple[np.ndarray, np.ndarray]:
        if row >= self.planned:
            self._plan_to(min(row + CHUNK_TICKS, self.ticks + 1))
        return self.feet[row], self.contacts[row]

    def all_feet(self) -> np.ndarray:
        """Every row's feet (ticks + 1, 4, 3), phase 0 to 1."""
        self._plan_to(self.ticks + 1)
        return self.feet

    def joints_at(self, row: int) -> np.ndarray:
        """The joints of ``row``; raises KinematicsError if its feet cannot be solved (a
        chunk that fails ahead of it is solved row by row, so the error comes at its tick)."""
        if row >= self.solved:
            end = min(row + CHUNK_TICKS, self.ticks + 1)
            self._plan_to(end)
            try:
                self.joints[row:end] = self.kin.ik(self.feet[row:end])
            except KinematicsError:
                self.joints[row] = self.kin.ik(self.feet[row])
                end = row + 1
            self.solved = end
        return self.joints[row]

    def pose(self, kk: int) -> tuple[float, float, float]:
        return self.plan.motion.pose(kk / self.ticks)


@dataclass(frozen=True)
class JointRows:
    """A joint-space segment solved ahead: joints, feet and contacts (n, 4, ...), read-only."""

    joints: np.ndarray
    feet: np.ndarray
    contacts: np.ndarray

    @classmethod
    def solve(cls, fn: Callable, n_ticks: int, fk: Callable[[np.ndarray], np.ndarray]) -> JointRows:
        """The rows of a joint-space generator ``fn(k) -> (None, joints, contacts)`` over
        ``n_ticks`` ticks, with the feet its joints put down (``fk``)."""
        rows = [fn(k) for k in range(n_ticks)]
        q = np.array([r[1] for r in rows])
        return cls(_frozen(q), _frozen(fk(q)), _frozen(np.array([r[2] for r in rows])))
