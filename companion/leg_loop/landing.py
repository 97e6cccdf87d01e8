"""The legs as landing gear, on the control thread: one landing, then the levelled pose it holds.

:class:`LandingDriver` is the body's side of :class:`modes.landing.gear.LandingGear` (the pure
pre-shape / touchdown / level logic):

- ``MoveToPose(PRESHAPED)`` (the supervisor, as the vehicle descends) starts a gear from the
  pose the legs hold now: the stance, or a limb's hold while it carries an object;
- the ``stand`` that follows touchdown is the gear's :meth:`~LandingGear.touchdown`, not the
  ordinary stance: the gear levels the body and stands it, or holds the levelled pose
  (:attr:`LandingDriver.terrain_hold`) on uneven ground;
- a motion that arrives while the gear is landing waits for it (the latest one runs at its end;
  one it supersedes fails with the reason), a halt aborts it;
- a motion that arrives while the levelled pose is held first blends the legs back to the
  stance together (the body takes the ground's tilt), then runs.

Each tick the gear gets which feet carry weight (the knees' latest loads), the fresh measured
joints and the FC's attitude, and gives the legs' goals; what it found goes out as the body's
reports (STATUSTEXT), and the landing command ends with the gear's verdict.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from foundation.grasp_params import LandingParams
from modes.landing.gear import INFO, WARNING, LandingGear


class LandingDriver:
    """One body's landings (see the module doc).

    Args:
        params: ``landing.toml``.
        joint_stall_nm: (3,) the hip-yaw, hip-pitch and knee servos' stall torques (N m).
        period_s: the control period.
        clock: monotonic seconds.
        apply: ``apply(item)``: carry out a body action item (one that waited for the landing).
        done: ``done(token, ok, reason)``: a command's end.
        report: ``report(severity, text)``: a STATUSTEXT of the legs.
    """

    def __init__(self, params: LandingParams, period_s: float, joint_stall_nm, *, clock: Callable[[], float],
                 apply: Callable, done: Callable[[int | None, bool, str], None],
                 report: Callable[[int, str], None]):
        self.params, self.period_s, self.clock = params, period_s, clock
        self.joint_stall_nm = tuple(float(v) for v in joint_stall_nm)
        self._apply, self._done, self._report = apply, done, report
        self.gear: LandingGear | None = None
        self._token: int | None = None
        self.terrain_hold: np.ndarray | None = None   # levelled joints held until the next motion
        self._blend_back = None     # (item, ticks, fn, k): from the levelled pose to stance first
        self._after = None          # an action that came while the landing levelled: run at its end
        self.attitude: tuple[float, float] | None = None   # the FC's latest roll, pitch (rad)

    @property
    def active(self) -> bool:
        """A landing, a blend back or a levelled hold has the legs."""
        return self.gear is not None or self._blend_back is not None or self.terrain_hold is not None

    def intercept(self, item, engine, last_goals: np.ndarray, measured) -> bool:
        """Take a body action item that is the landing's (True), or let it through (False).

        ``measured``: this tick's measured leg joints, or None.
        """
        kind = item[0]
        if kind == "preshape":
            self.begin(item[1], engine, last_goals)
            return True
        if kind == "stand" and self.gear is not None:
            self.gear.touchdown(self.clock(), measured)
            if item[1] is not None:
                self._token = item[1]
            return True
        if kind == "halt":
            self.abort("halted")
            self.terrain_hold, self._blend_back = None, None
            return False
        if self.gear is not None and kind in ("plan", "limb", "routine", "stop"):
            # after touchdown the landing levels the body first; then this (the latest) runs
            if self._after is not None:
                self._done(self._after[1], False, "superseded while the legs were landing")
            self._after = item
            return True
        if self.terrain_hold is not None and kind in ("plan", "limb", "routine", "stand"):
            self._start_blend_back(item, engine)
            return True
        return False

    def begin(self, token: int | None, engine, last_goals: np.ndarray) -> None:
        """Pre-shape for touchdown from the pose the legs hold now (a limb holding an object
        keeps it); the gear then takes the legs until it has stood or levelled."""
        if self.gear is not None:
            return
        self.terrain_hold, self._blend_back = None, None
        try:
            self.gear = LandingGear(engine.kin, self.params, self.period_s, engine.max_speed_rad_s,
                                    last_goals, engine.status.joints_rad.copy(), held_leg=engine.limb_leg,
                                    joint_stall_nm=self.joint_stall_nm)
        except Exception as exc:        # a landing pose out of reach: a params problem, said once
            self._report(WARNING, f"landing: cannot pre-shape the legs ({exc}); they keep their pose")
            return
        self._token = token

    def abort(self, why: str) -> None:
        if self.gear is None:
            return
        self.gear = None
        token, self._token = self._token, None
        if token is not None:
            self._done(token, False, why)
        item, self._after = self._after, None
        if item is not None and item[1] is not None:
            self._done(item[1], False, why)

    def goals(self, loaded: list[bool], loads_known: bool, measured) -> np.ndarray | None:
        """This tick's leg goals while the landing has the legs, else None.

        ``loaded``: each foot carries weight by its knee's latest load (``loads_known``: every
        knee has a reading); ``measured``: this tick's fresh measured joints, or None.
        """
        if self.gear is not None:
            return self._tick_gear(loaded, loads_known, measured)
        if self._blend_back is not None:
            return self._tick_blend_back()
        return self.terrain_hold

    def _tick_gear(self, loaded: list[bool], loads_known: bool, measured) -> np.ndarray:
        gear = self.gear
        gear.loaded[:] = loaded
        gear.loads_known = loads_known
        goals = gear.tick(self.clock(), measured, self.attitude)
        for severity, text in gear.reports:
            self._report(severity, text)
        gear.reports.clear()
        if gear.done:
            self.gear = None
            self.terrain_hold = gear.hold_joints
            token, self._token = self._token, None
            if token is not None:
                self._done(token, True, gear.result.text if gear.result is not None else "")
            item, self._after = self._after, None
            if item is not None:
                self._apply(item)
        return goals

    def _start_blend_back(self, item, engine) -> None:
        """Leave the levelled pose for the stance (all feet moving together: the body takes the
        ground's tilt), then carry out ``item``."""
        q_from, q_to = self.terrain_hold, engine.standing_joints()
        need = float(np.max(np.abs(q_to - q_from) * (np.pi / 2) / engine.max_speed_rad_s))
        n = max(2, int(np.ceil(max(self.params.level_s, need) / self.period_s)))

        def at(k: int) -> np.ndarray:
            w = 0.5 - 0.5 * np.cos(np.pi * min(1.0, (k + 1) / n))
            return q_from + (q_to - q_from) * w

        self._blend_back = (item, n, at, 0)
        self._report(INFO, "leaving the levelled pose for the stance (the body takes the ground's tilt)")

    def _tick_blend_back(self) -> np.ndarray:
        item, n, at, k = self._blend_back
        goals = at(k)
        if k + 1 >= n:
            self._blend_back, self.terrain_hold = None, None
            self._apply(item)
        else:
            self._blend_back = (item, n, at, k + 1)
        return goals
