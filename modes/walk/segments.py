"""The engine's stretches of ticks, the leg-by-leg transitions, and the checks before moving.

A :class:`Segment` is a run of ticks with a generator ``fn(k) -> (feet or None, joints or
None, contacts)``: the walking cycles, a transition between the standing pose and a gait's
first pose, a limb's move. The engine ticks the first one of its list and drops it when done.

:func:`leg_by_leg` builds the transitions: the feet that differ move one leg at a time (three
stay down), each in joint space on a cosine profile with the femur raised to lift the foot.
:func:`check_joint_path` is what the engine runs on every joint sequence of a command before
anything moves (:func:`check_walk_paths` lists them): joint limits and servo speeds, naming the
leg and joint that fails.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from foundation.params import LEG_JOINTS
from modes.errors import GaitReachError, GaitSpeedError
from modes.walk.kinematics import KinematicsError, LegKinematics
from modes.walk.plan import CyclePlan

# k -> (foot targets (4, 3) or None, joint targets (4, 3) or None, contacts (4,))
SegmentFn = Callable[[int], tuple[np.ndarray | None, np.ndarray | None, np.ndarray]]


@dataclass
class Segment:
    """A stretch of ticks with a foot or joint generator; the engine may end it early at a
    hand-over. A walking segment also carries its plans and the motion booked so far."""

    state: str
    n_ticks: int
    fn: SegmentFn | None
    gait: str | None = None
    plan: CyclePlan | None = None
    cycles: int = 0
    cycle_ticks: int = 0
    k: int = 0
    base_disp: np.ndarray = field(default_factory=lambda: np.zeros(2))
    base_yaw: float = 0.0
    nominal_step: np.ndarray | None = None
    corrected: bool = False
    trim_error: Exception | None = None
    trim_bounds: tuple[float, float] = (0.0, 0.0)
    correction_error: Exception | None = None
    correction_bounds: tuple[float, float] = (0.0, 0.0)
    online: object | None = None    # a walk: its present cycle re-planned online (engine.OnlineCycle)
    table: object | None = None     # a walk: its present nominal cycle solved ahead (engine.CycleTable)
    steps: object | None = None     # a walk: every cycle's nominal plan (steps.StepPlan)
    tables: tuple = ()              # a walk: those plans' cycles solved ahead
    rows: object | None = None      # a joint-space segment solved ahead (engine.JointRows)

    def fresh(self) -> Segment:
        """A copy at its first tick (a prepared segment may be started more than once)."""
        return dataclasses.replace(self, k=0)


def movers(feet_from: np.ndarray, feet_to: np.ndarray, tol_m: float = 5e-4) -> list[int]:
    """The legs whose foot moves more than ``tol_m`` between two poses (4, 3)."""
    return [i for i in range(len(feet_from))
            if np.linalg.norm(np.asarray(feet_to[i]) - np.asarray(feet_from[i])) > tol_m]


def leg_by_leg(q_from: np.ndarray, q_to: np.ndarray, legs: list[int], leg_ticks: int,
               lift_rad: float) -> tuple[SegmentFn, int]:
    """Joint targets that move ``legs`` from ``q_from`` to ``q_to`` one at a time, in that
    order, ``leg_ticks`` each; returns the generator and its length in ticks.

    Each moving leg blends in joint space on a cosine (every joint starts and stops at rest),
    its hip pitch raised by ``lift_rad`` on a half sine so the foot clears the ground; the
    others stay down.
    """

    def fn(k: int):
        q = q_from.copy()
        contact = np.ones(len(q_from), dtype=bool)
        j, kk = divmod(k, leg_ticks)
        for m in legs[:j]:
            q[m] = q_to[m]
        if j < len(legs):
            m = legs[j]
            s = (kk + 1) / leg_ticks
            w = 0.5 - 0.5 * math.cos(math.pi * s)
            q[m] = q_from[m] + (q_to[m] - q_from[m]) * w
            q[m, 1] += lift_rad * math.sin(math.pi * s)
            contact[m] = s >= 1.0
        return None, q, contact

    return fn, leg_ticks * len(legs)


def check_joint_path(kin: LegKinematics, q: np.ndarray, max_speed_rad_s: np.ndarray, dt_s: float,
                     what: str) -> None:
    """Check a joint sequence (n, 4, 3), one row per tick: every joint inside its limits and
    no joint turning faster than ``max_speed_rad_s`` (4, 3) between consecutive rows.

    Raises:
        GaitReachError: a joint outside its limits (names the leg, joint and limits).
        GaitSpeedError: a joint too fast (names the leg, joint and both speeds).
    """
    for qq in (q.min(axis=0), q.max(axis=0)):
        try:
            kin.check_limits(qq)
        except KinematicsError as exc:
            raise GaitReachError(what, exc) from None
    speed = np.abs(np.diff(q, axis=0)) / dt_s
    over = speed > max_speed_rad_s[None]
    if np.any(over):
        worst = np.unravel_index(np.argmax(speed / max_speed_rad_s[None]), speed.shape)
        _, leg, j = (int(v) for v in worst)
        raise GaitSpeedError(kin.names[leg], LEG_JOINTS[j], float(speed[worst]),
                             float(max_speed_rad_s[leg, j]), what)


def check_walk_paths(kin: LegKinematics, q_stand: np.ndarray, full_cycles: int, ticks: int,
                     cycles: list[np.ndarray], start_q: np.ndarray | None, stop_q: np.ndarray | None,
                     max_speed_rad_s: np.ndarray, dt_s: float, what: str) -> None:
    """Every joint sequence a walk can run, checked with :func:`check_joint_path`: from
    standing through the start into a whole step (``cycles[0]``, its rows (ticks + 1, 4, 3))
    and its wrap into the next, and the stop; with a partial last step (``cycles[1]``), the
    last whole step into it and it into the stop. ``start_q`` / ``stop_q``: the transitions'
    joints (None: no transition).

    Raises:
        GaitReachError / GaitSpeedError: as :func:`check_joint_path`.
    """
    a = cycles[0]
    start = [start_q] if start_q is not None else []
    stop = [stop_q] if stop_q is not None else []
    if len(cycles) == 1:
        paths = [[q_stand[None], *start, a[:ticks], a[:1], *stop]]
    else:
        paths = [[q_stand[None], *start, a[:ticks]] + ([a[:1]] if full_cycles > 1 else []),
                 [a[ticks - 1:ticks], cycles[1], *stop]]
    for parts in paths:
        check_joint_path(kin, np.concatenate(parts), max_speed_rad_s, dt_s, what)
