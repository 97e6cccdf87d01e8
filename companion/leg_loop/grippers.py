"""The four grippers at the control rate: their judges, their goals, and the limb's grasp.

:class:`Grippers` runs on the control thread. Each gripper has a
:class:`modes.grasp.detect.GripperJudge` that says, from its servo's position and load alone,
whether it is open, closing, holding an object, closed on nothing or slipped; the judge sets
the gripper's goal (a held object's goal eases to a squeeze instead of a stall), and every
tick :meth:`slew` moves the commanded goal toward it within the servo's speed.

A grasp (``MoveLimb`` with a payload) is a sequence: the limb's foot goes above the grasp pose
(``approach_m`` higher), then straight down onto the object, then the gripper closes; the
judge's verdict ends the command (holding: done; empty, slipped or unknown: failed with
:data:`companion.supervisor.GRASP_MISSED` and the gripper opened again, the leg staying where
it is). Every verdict also goes to the component's ``gripper_changed``.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from companion.supervisor import GRASP_MISSED
from foundation.grasp_params import GraspParams
from foundation.params import GaitParams, RobotParams
from foundation.protocol import GripperState
from modes.grasp.detect import GripperChange, GripperJudge
from modes.grasp.reach import foot_for_grasp, limb_shift_m
from modes.walk.engine import LimbCommand


class Grippers:
    """The grippers of one body (see the module doc).

    Args:
        robot, gait: validated params (the gripper's travel and servo speed, the speed margin).
        grasp: ``grasp.toml``: the judges' thresholds and the grasp pose.
        period_s: the control period.
        clock: monotonic seconds.
        done: ``done(token, ok, reason)``: a grasp command's end.
        component: returns the component to tell about verdicts, or None.
    """

    def __init__(self, robot: RobotParams, gait: GaitParams, grasp: GraspParams, period_s: float, *,
                 clock: Callable[[], float], done: Callable[[int, bool, str], None],
                 component: Callable[[], object | None] = lambda: None):
        self.grasp = grasp
        self.clock, self._done, self.component = clock, done, component
        gr = robot.gripper
        self.judges = [GripperJudge(i, grasp.detect, gr.open_rad, gr.closed_rad, grasp.squeeze_rad)
                       for i in range(len(robot.legs))]
        self.ids = [robot.servo(leg, "gripper").id for leg in robot.leg_names]
        self._leg_of = {sid: i for i, sid in enumerate(self.ids)}
        model = robot.servo_models[robot.servo(robot.leg_names[0], "gripper").model]
        self._step = model.max_speed_rad_s * gait.common.max_joint_speed_margin * period_s
        self.goal = np.full(4, gr.open_rad)
        self.cmd = np.full(4, gr.open_rad)
        # a LIMB_MOVE grasp: (token, leg, "above" | "reach" | "close", the grasp pose's foot target)
        self.grasping: tuple | None = None

    @property
    def active(self) -> bool:
        """A gripper is closing or holding: its position and load are read often."""
        return any(j.wants_readings for j in self.judges)

    def active_ids(self) -> list[int]:
        """The servo ids of the grippers closing or holding."""
        return [self.ids[i] for i, j in enumerate(self.judges) if j.wants_readings]

    def start_open(self, measured_rad) -> None:
        """Start-up: the commanded goals start where the grippers are, and they open (feet)."""
        self.cmd = np.array(measured_rad, dtype=float)
        for j in self.judges:
            j.start_open()
        self.goal = np.array([j.goal_rad for j in self.judges])

    def slew(self) -> np.ndarray:
        """This tick's commanded goals: toward the judges' goals within the servo's speed."""
        for i, j in enumerate(self.judges):
            self.goal[i] = j.goal_rad
        self.cmd = self.cmd + np.clip(self.goal - self.cmd, -self._step, self._step)
        return self.cmd

    # ---- readings --------------------------------------------------------------------------

    def on_positions(self, t: float, grippers_rad) -> None:
        for i, j in enumerate(self.judges):
            self.changed(j.on_position(t, float(grippers_rad[i])))

    def on_health(self, t: float, health: list) -> None:
        """The grippers' loads among health readings go to their judges."""
        for h in health:
            leg = self._leg_of.get(h.servo_id)
            if leg is not None:
                self.changed(self.judges[leg].on_load(t, h.load_fraction))

    # ---- commands --------------------------------------------------------------------------

    def grip(self, leg: int, grab: bool) -> None:
        """Close (grab) or open gripper ``leg``; opening during that leg's grasp fails it."""
        j = self.judges[leg]
        change = j.grab(self.clock()) if grab else j.release()
        if not grab and self.grasping is not None and self.grasping[1] == leg:
            token, self.grasping = self.grasping[0], None
            self._done(token, False, f"{GRASP_MISSED}gripper {leg + 1} released before it held")
        self.changed(change)

    def changed(self, change: GripperChange | None) -> None:
        """A judge's verdict: to the component, and to the grasp waiting for it."""
        if change is None:
            return
        c = self.component()
        if c is not None and hasattr(c, "gripper_changed"):
            c.gripper_changed(change.leg_index, change.state, change.reason)
        g = self.grasping
        if g is None or g[1] != change.leg_index or g[2] != "close":
            return
        token, leg = g[0], g[1]
        if change.state == GripperState.HOLDING:
            self.grasping = None
            self._done(token, True, f"gripper {leg + 1} {change.reason}")
        elif change.state in (GripperState.EMPTY, GripperState.SLIPPED, GripperState.UNKNOWN):
            self.grasping = None
            opened = self.judges[leg].release()
            self._done(token, False, f"{GRASP_MISSED}gripper {leg + 1} {change.reason}; opened again, "
                                     "the leg stays at the target")
            self.changed(opened)

    def forget(self, token: int) -> None:
        """Command ``token`` ended: a grasp of its is over."""
        if self.grasping is not None and self.grasping[0] == token:
            self.grasping = None

    # ---- the limb's grasp ------------------------------------------------------------------

    def grasp_foot(self, engine, leg: int, top, last_goals: np.ndarray) -> tuple[float, float, float]:
        """The foot target that puts leg's grasp centre ``grasp_depth_m`` below ``top``, the
        centre of the object's top face (body frame as the body stands now; the limb move's
        shift away from the limb is added when the limb is not away yet).

        Raises:
            KinematicsError: a point beyond the gripper's reach.
        """
        p = np.asarray(top, dtype=float).copy()
        p[2] += self.grasp.grasp_depth_m
        if engine.limb_leg is None:
            p[:2] += limb_shift_m(float(engine.kin.mount_rad[leg]), LimbCommand(leg, None).shift_m)
        return foot_for_grasp(engine.kin, leg, p, self.grasp.grasp_beyond_foot_m, last_goals)

    def limb_target(self, engine, token: int, leg: int, target, grasp_kg: float,
                    last_goals: np.ndarray):
        """The first foot target of a limb move (for a grasp, above the grasp pose: the grasp
        then goes on in :meth:`advance`).

        Raises:
            KinematicsError: the grasp pose is beyond the gripper's reach.
        """
        if grasp_kg <= 0:
            self.grasping = None
            return target
        foot = self.grasp_foot(engine, leg, target, last_goals)
        self.grasping = (token, leg, "above", foot)
        return (foot[0], foot[1], foot[2] - self.grasp.approach_m)

    def advance(self, engine, token: int, arrived: bool) -> str | None:
        """The grasp of command ``token`` once its limb move has ``arrived``: None if there
        is none, "wait" (still moving, or the gripper closing), "moved" (the next limb move
        began), "failed" (the command ended)."""
        g = self.grasping
        if g is None or g[0] != token:
            return None
        if not arrived:
            return "wait"
        if g[2] == "above":
            self.grasping = (g[0], g[1], "reach", g[3])
            try:
                engine.limb(LimbCommand(g[1], g[3]))
            except Exception as exc:      # typed gait errors: the command fails with the reason
                self._done(g[0], False, f"{GRASP_MISSED}cannot come down on the object: {exc}")
                return "failed"
            return "moved"
        if g[2] == "reach":
            # at the target: close; the gripper's judge ends the command (changed)
            self.grasping = (g[0], g[1], "close", g[3])
            self.changed(self.judges[g[1]].grab(self.clock()))
        return "wait"
