"""The gait engine: walking commands in, joint targets for all four legs out, once per tick.

One engine runs every gait of :mod:`modes.walk.schedule` at the control rate (200 Hz by
default, the paper's 5 ms). It is a pure controller: it owns no clock and no I/O; the caller
ticks it. It composes the parts: the plans (:class:`modes.walk.plan.CyclePlan`), the inverse
kinematics (:mod:`modes.walk.kinematics`), the within-cycle trim (:mod:`modes.walk.trim`) and
the limb planner (:mod:`modes.grasp.limb`), and owns what happens between them.

Life of a command::

    standing --command()--> starting --> walking (N cycles) --> stopping --> standing

* ``starting`` / ``stopping`` move the feet between the standing pose and the gait's phase-0
  pose one leg at a time (three feet stay down), on a low arc.
* a command is checked whole before anything moves: every foot target of the start, one cycle
  and the stop must be reachable inside the joint limits, and no joint may need to turn faster
  than its servo can follow (a fraction ``max_joint_speed_margin`` of its no-load speed);
  otherwise a typed error says which leg, joint and limit. Nothing is clipped.
* ``stop()`` finishes at the next hand-over point (all feet down, phase 0 or 0.5) and stands;
  a new command while walking is queued and starts after the same safe hand-over.
* ``halt()`` freezes the joints where they are (a fault); ``stand()`` then returns to the
  standing pose leg by leg.
* ``correct()`` re-plans the next cycle (step shift, heading) at a cycle boundary; ``trim()``
  acts within a cycle (:mod:`modes.walk.trim`): a small planar offset of the body against its
  feet, handed over into the next cycle's plan at each boundary; ``trim_status`` reports it.
* ``limb()`` hands one leg to manipulation (:mod:`modes.grasp.limb`) while standing.

A checked command's cycles are solved once when it is prepared (feet, joints, contacts and
the body's pose for every tick: :mod:`modes.walk.cycles`); a tick of an untrimmed, uncorrected
cycle reads them. A cycle re-planned online (a correction, a trim handed over) is solved a few
ticks ahead at a time, a trimmed tick on its own.

The module is a little over 600 lines because it is the one class whose methods are the
engine's public API (the companion, the simulator and the tests call them); what it composes
lives in the modules named above.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from foundation.params import GaitParams, RobotParams
from modes.errors import (
    GaitAssistError,
    GaitBusyError,
    GaitError,
    GaitReachError,
    GaitSpeedError,
)
from modes.grasp.limb import LimbCommand, LimbHold, LimbPlanner
from modes.walk import corrections
from modes.walk.commands import GaitOutput, TurnCommand, WalkCommand
from modes.walk.cycles import CycleTable, JointRows, OnlineCycle
from modes.walk.kinematics import KinematicsError, LegKinematics
from modes.walk.plan import CyclePlan
from modes.walk.segments import Segment, check_walk_paths, leg_by_leg, movers
from modes.walk.steps import Geometry, StepPlan, plan_command
from modes.walk.trim import BodyTrim, TrimStatus, apply_trim, check_rest, largest_share

__all__ = [
    "GaitAssistError", "GaitBusyError", "GaitEngine", "GaitError", "GaitOutput", "GaitReachError",
    "GaitSpeedError", "LimbCommand", "Prepared", "TrimStatus", "TurnCommand", "WalkCommand",
]


@dataclass(frozen=True)
class Prepared:
    """A checked command, ready to start (see :meth:`GaitEngine.prepare`)."""

    plan: CyclePlan
    cycles: int
    ticks: int
    start: Segment
    stop: Segment
    summary: dict
    trim_error: GaitError | None = None   # why this command cannot take the full trim bounds
    trim_bounds: tuple[float, float] = (0.0, 0.0)   # (lateral m, yaw rad) it was checked for
    steps: StepPlan | None = None         # every cycle's nominal plan (whole steps, partial step)
    tables: tuple[CycleTable, ...] = ()   # those plans' cycles solved ahead, in the same order
    correction_bounds: tuple[float, float] = (0.0, 0.0)   # (lateral m, heading rad) it was checked for
    correction_error: GaitError | None = None   # why it cannot take the engine's full correction limits


class GaitEngine:
    """Runs walking commands at the control rate.

    Args:
        robot: validated robot params (geometry, limits, servo map for speed limits).
        gait: validated gait params; ``gait.common.theta1_init_rad`` sets the standing pose.
        kinematics: optional prebuilt kinematics (else built from ``robot``).
        min_assist_fraction: the least rotor-assist share (of the weight) a gait that needs
            assist may walk with (``params_data/assist.toml`` ``straight_canter_min_weight_fraction``);
            None refuses such gaits outright.

    Raises:
        GaitError: a minimum assist fraction outside [0, 1).
        JointLimitError: the standing pose outside the joint limits.
    """

    def __init__(self, robot: RobotParams, gait: GaitParams, kinematics: LegKinematics | None = None,
                 min_assist_fraction: float | None = None):
        if min_assist_fraction is not None and not (math.isfinite(min_assist_fraction)
                                                    and 0.0 <= min_assist_fraction < 1.0):
            raise GaitError(f"min_assist_fraction {min_assist_fraction!r} must be in [0, 1)")
        self.min_assist_fraction = min_assist_fraction
        self.robot = robot
        self.params = gait
        self.kin = kinematics or LegKinematics.from_params(robot)
        c = gait.common
        self.dt_s = 1.0 / c.control_rate_hz
        self.theta1_init_rad = c.theta1_init_rad
        self._q_stand = self.kin.standing_joints(c.theta1_init_rad)
        self.kin.check_limits(self._q_stand)
        self._feet_stand = self.kin.fk(self._q_stand)
        self.max_speed_rad_s = np.array(robot.joint_max_speed_rad_s()) * c.max_joint_speed_margin
        self._reach_m = self.kin.hip_offset_m + self.kin.femur_m * math.cos(c.theta1_init_rad)
        self._geometry = Geometry.of(self.kin, self._feet_stand, self.theta1_init_rad, self._reach_m)
        self._tick = 0
        self._segments: list[Segment] = []
        self._pending: Prepared | None = None
        self._stop_requested = False
        self._halted = False
        self._q = self._q_stand.copy()
        self._feet = self._feet_stand.copy()
        self._contacts = np.ones(4, dtype=bool)
        self._cmd_disp = np.zeros(2)
        self._cmd_yaw = 0.0
        self._cmd_distance = 0.0
        self._cycles_total = 0
        self._correction: tuple[float, float] | None = None  # (lateral_m, heading_rad), next cycle
        # per-cycle corrections: the engine's limits; every command is checked for a share of
        # them (modes.walk.corrections), max_lateral_m / max_heading_rad say what it took
        self.correction_limit_lateral_m = 0.03
        self.correction_limit_heading_rad = math.radians(3.0)
        self._trim = BodyTrim(self.dt_s)
        self._walk_dir: float | None = None
        # the femur-end lift of each leg in the stop transition (the start's is the trot's swing
        # height). One leg lifts at a time; on the square stance the centre of mass then sits on
        # the edge of the other three feet's triangle and the body tips toward the lifted corner
        # until that foot is down again, so a lower lift tips it less (params_data/gait.toml [common]
        # says what the lockstep experiment measured).
        self.stop_lift_m = gait.common.stop_lift_m
        self.start_lift_m = gait.common.start_lift_m
        self._limb_hold: LimbHold | None = None
        self._limbs = LimbPlanner(
            self.kin.names, self.kin.mount_rad, self.kin.fk, self._solve, self._feet_stand,
            self.max_speed_rad_s, self.dt_s, max(4, round(c.transition_s * c.control_rate_hz)),
            gait.trot.swing_height_m, self.kin.femur_m)
        self._last: GaitOutput = self._output("standing", None, 0.0, 0)

    # ---- queries ----------------------------------------------------------------------------

    def standing_joints(self) -> np.ndarray:
        return self._q_stand.copy()

    def standing_feet(self) -> np.ndarray:
        return self._feet_stand.copy()

    @property
    def status(self) -> GaitOutput:
        return self._last

    @property
    def state(self) -> str:
        return self._last.state

    @property
    def limb_leg(self) -> int | None:
        """The leg away in manipulation, if any."""
        return None if self._limb_hold is None else self._limb_hold.leg

    @property
    def is_standing(self) -> bool:
        return self.state == "standing"

    # the within-cycle trim's bounds and rates (modes.walk.trim.BodyTrim)
    max_trim_lateral_m = property(lambda self: self._trim.max_lateral_m,
                                  lambda self, v: setattr(self._trim, "max_lateral_m", v))
    max_trim_yaw_rad = property(lambda self: self._trim.max_yaw_rad,
                                lambda self, v: setattr(self._trim, "max_yaw_rad", v))
    trim_rate_lateral_m_s = property(lambda self: self._trim.rate_lateral_m_s,
                                     lambda self, v: setattr(self._trim, "rate_lateral_m_s", v))
    trim_rate_yaw_rad_s = property(lambda self: self._trim.rate_yaw_rad_s,
                                   lambda self, v: setattr(self._trim, "rate_yaw_rad_s", v))

    def _walk_segment(self) -> Segment | None:
        """The walking segment of the command under way (starting, walking), if any."""
        return next((sg for sg in self._segments if sg.state == "walking"), None)

    @property
    def max_lateral_m(self) -> float:
        """The largest lateral correction (m) :meth:`correct` takes now: the share of the
        engine's limit the walk under way was checked for, or the limit when none is."""
        seg = self._walk_segment()
        return self.correction_limit_lateral_m if seg is None else seg.correction_bounds[0]

    @property
    def max_heading_rad(self) -> float:
        """The largest heading correction (rad) :meth:`correct` takes now (as max_lateral_m)."""
        seg = self._walk_segment()
        return self.correction_limit_heading_rad if seg is None else seg.correction_bounds[1]

    @property
    def trim_dropped(self) -> int:
        """Hand-overs whose left-over trim target no longer fitted the new cycle (dropped)."""
        return self._trim.dropped

    # ---- commands ---------------------------------------------------------------------------

    def command(self, cmd: WalkCommand | TurnCommand) -> dict:
        """Accept a walk or turn command; returns a summary of the plan.

        From standing it starts at once; while walking it is queued and starts after the next
        safe hand-over. ``command(cmd)`` is ``start(prepare(cmd))``. Raises GaitError (bad
        values), GaitReachError, GaitSpeedError, or GaitBusyError when halted.
        """
        return self.start(self.prepare(cmd))

    def prepare(self, cmd: WalkCommand | TurnCommand) -> Prepared:
        """Plan and check a command without touching the engine's state (safe from another
        thread while the control loop ticks; planning takes milliseconds, ticking microseconds).

        Raises GaitError, GaitReachError or GaitSpeedError.
        """
        sp = plan_command(cmd, self.params, self._geometry, self.min_assist_fraction)
        plan, cycles, ticks, summary = sp.plan, sp.cycles, sp.ticks, sp.summary
        what = summary["what"]
        feet0 = plan.feet(0.0)[0]
        # a partial last step ends elsewhere than a whole one: the stop starts from its end
        feet_end = sp.plans[-1].end_feet() if len(sp.plans) > 1 else feet0
        start = self._solved(self._transition(self._feet_stand, feet0, what, self.start_lift_m))
        stop = self._solved(self._transition(feet_end, self._feet_stand, what, self.stop_lift_m))
        tables = tuple(self._solve_cycle(p, ticks, what) for p in sp.plans)
        start_q = start.rows.joints if start.n_ticks else None
        stop_q = stop.rows.joints if stop.n_ticks else None
        check_walk_paths(self.kin, self._q_stand, sp.full_cycles, sp.ticks, [t.joints for t in tables],
                         start_q, stop_q, self.max_speed_rad_s, self.dt_s, what)
        trim_bounds, trim_error = (0.0, 0.0), None
        if np.any(plan.step):
            # the largest share of the engine's trim bounds this command's cycles take
            feet = np.concatenate([t.feet[:ticks] for t in tables])
            trim_bounds, trim_error = largest_share(self.kin, feet, plan.step, what, self._trim, self.max_speed_rad_s)
        summary["trim_bounds"] = trim_bounds
        limits = (self.correction_limit_lateral_m, self.correction_limit_heading_rad)
        corr_bounds, corr_error = corrections.largest_share(self.kin, sp, limits, what)
        summary["correction_bounds"] = corr_bounds
        return Prepared(plan, cycles, ticks, start, stop, summary, trim_error, trim_bounds, sp, tables,
                        corr_bounds, corr_error)

    def summarize(self, cmd: WalkCommand | TurnCommand) -> dict:
        """What a command comes to (its steps, cycles and duration: the summary :meth:`prepare`
        returns, without the trim and correction bounds) with its values checked but its joints
        neither solved nor checked: milliseconds, for budgets and displays. Only a prepared
        command walks.

        Raises GaitError (bad values) or GaitAssistError, as :meth:`prepare`.
        """
        return dict(plan_command(cmd, self.params, self._geometry, self.min_assist_fraction).summary)

    def start(self, prepared: Prepared) -> dict:
        """Start a prepared command now (standing) or after the next safe hand-over (walking).

        Raises:
            GaitBusyError: halted, or a limb is away in manipulation.
        """
        if self._halted:
            raise GaitBusyError("halted after a fault: stand() first")
        if self.state in ("limb", "limb_moving"):
            raise GaitBusyError("a limb is in manipulation: return it to stance first")
        summary = dict(prepared.summary)
        if self.state != "standing":
            self._pending = prepared
            self._stop_requested = True
            summary["queued"] = True
            return summary
        self._begin(prepared, summary)
        return summary

    def stop(self) -> None:
        """Stop walking at the next hand-over point and stand. Harmless when standing."""
        self._pending = None
        if self.state in ("walking", "starting"):
            self._stop_requested = True

    def correct(self, lateral_m: float = 0.0, heading_rad: float = 0.0) -> None:
        """Correct the next gait cycle: shift its step ``lateral_m`` to the right of the walking
        direction and turn the body by ``heading_rad`` over it (path following). Applied at the
        next cycle boundary, where every foot is down; the last correction given wins.

        Raises:
            GaitError: a value beyond the engine's limits (``correction_limit_*``) or not
                finite.
            GaitReachError: beyond the share of them the walk under way was checked for
                (``max_lateral_m`` / ``max_heading_rad``): a foot of the corrected cycle would
                leave the legs' reach or a joint its limits. Nothing is clipped.
        """
        for name, v, lim in (("lateral", lateral_m, self.correction_limit_lateral_m),
                             ("heading", heading_rad, self.correction_limit_heading_rad)):
            if not math.isfinite(v) or abs(v) > lim + 1e-12:
                raise GaitError(f"correction: {name} {v!r} is outside +-{lim:.4f}")
        seg = self._walk_segment()
        if seg is not None:
            for v, lim in ((lateral_m, seg.correction_bounds[0]), (heading_rad, seg.correction_bounds[1])):
                if abs(v) > lim + 1e-12:
                    raise seg.correction_error or GaitError("correction: beyond this command's bounds")
        self._correction = (float(lateral_m), float(heading_rad))

    def trim(self, lateral_m: float = 0.0, yaw_rad: float = 0.0) -> None:
        """Set the within-cycle body trim target: the body ``lateral_m`` to the right of the
        walking direction and turned ``yaw_rad`` (clockwise from above) about its centre,
        relative to the present cycle's plan. Every planned foot (stance and swing) is moved
        the other way in the body frame each tick, the trim approaching the target by at most
        ``trim_rate_lateral_m_s`` / ``trim_rate_yaw_rad_s``: the stance feet push the body.
        At a cycle boundary the trim reached is handed over (see :mod:`modes.walk.trim`) and
        the target is reduced by it, so a controller that sets ``total - handed``
        (``trim_status``) keeps one body offset across cycles. The last target given wins.

        Raises:
            GaitError: a value beyond +-max_trim_lateral_m / +-max_trim_yaw_rad, or not finite.
            GaitBusyError: not walking (a walk command's cycles), e.g. standing or turning.
            GaitReachError / GaitSpeedError: beyond the share of the bounds this command was
                checked for (``trim_status.max_lateral_m`` / ``max_yaw_rad``; its feet would
                leave the legs' reach or joint limits, or its joints would need more than
                their servos' speed), or a foot of the rest of this cycle would leave reach or
                limits with it (cycles re-planned by a correction or a hand-over are checked
                here, per request). The target is then unchanged; nothing is clipped.
        """
        self._trim.check_value(lateral_m, yaw_rad)
        seg = self._segments[0] if self._segments else None
        if seg is None or seg.state != "walking" or not np.any(seg.nominal_step):
            raise GaitBusyError(f"trim: only while walking ({self.state})")
        for v, lim in ((lateral_m, seg.trim_bounds[0]), (yaw_rad, seg.trim_bounds[1])):
            if abs(v) > lim + 1e-12:
                raise seg.trim_error or GaitError("trim: beyond this command's bounds")
        self._check_trim_rest(seg, float(lateral_m), float(yaw_rad))
        self._trim.target = (float(lateral_m), float(yaw_rad))

    @property
    def walk_direction_rad(self) -> float | None:
        """The walking direction (body frame) of the walk command under way, start and stop
        included; None when standing, turning or moving a limb."""
        return self._walk_dir if self.state in ("starting", "walking", "stopping") else None

    @property
    def trim_status(self) -> TrimStatus:
        seg = self._segments[0] if self._segments else None
        walking = seg is not None and seg.state == "walking"
        return self._trim.status(seg.trim_bounds if walking else (0.0, 0.0))

    def halt(self) -> None:
        """Freeze all joints where they are now (after a fault)."""
        self._halted = True
        self._segments.clear()
        self._pending = None

    def hold(self, joints: np.ndarray) -> None:
        """Hold the measured joints (4, 3) where they are, halted until :meth:`stand` (a
        start-up out of stance that waits for the supervisor to send the legs back)."""
        q = np.asarray(joints, dtype=float).reshape(4, 3)
        self._q, self._feet = q.copy(), self.kin.fk(q)
        self._limb_hold = None
        self.halt()
        self._last = self._output("halted", None, 0.0, self._last.cycle)

    def stand(self, from_joints: np.ndarray | None = None) -> None:
        """Return to the standing pose leg by leg, from now or from measured joints (4, 3).

        Raises:
            GaitReachError: if the measured pose cannot be solved (e.g. a joint out of limits).
        """
        if from_joints is not None:
            q = np.asarray(from_joints, dtype=float).reshape(4, 3)
            self._q = q.copy()
            self._feet = self.kin.fk(q)
        self._halted = False
        self._segments.clear()
        self._pending = None
        self._stop_requested = False
        self._limb_hold = None
        moves = self._transition(self._feet, self._feet_stand, "stand")
        moves.state = "moving"
        if moves.n_ticks:
            self._segments.append(moves)
            self._last = self._output("moving", None, 0.0, self._last.cycle)

    def limb(self, cmd: LimbCommand) -> dict:
        """Move one limb as a manipulator (or back to stance); see :mod:`modes.grasp.limb`.

        Raises:
            GaitBusyError: walking, halted, or another limb is away.
            GaitError: a bad leg index or target; GaitReachError: the target (or the shifted
            stance of the other legs) is unreachable or outside a joint limit.
        """
        if self._halted:
            raise GaitBusyError("halted after a fault: stand() first")
        self._limbs.check(cmd)
        idle = self.state in ("standing", "limb") and not self._segments
        if not idle:
            raise GaitBusyError(f"limb: the legs are busy ({self.state}); stop and stand first")
        hold = self._limb_hold
        if hold is not None and hold.leg != cmd.leg_index:
            raise GaitBusyError(f"limb: leg {self.kin.names[hold.leg]} is away; return it first")
        plan = self._limbs.plan(cmd, hold)
        if not plan.moves:
            return plan.summary
        self._segments = [Segment("limb_moving", mv.n_ticks, mv.fn) for mv in plan.moves]
        self._limb_hold = plan.hold
        self._last = self._output("limb_moving", None, 0.0, self._last.cycle)
        return plan.summary

    # ---- tick -------------------------------------------------------------------------------

    def tick(self) -> GaitOutput:
        """Advance one control period and return the joint targets.

        Raises:
            GaitReachError: only if a target computed online fails IK (cannot happen for a
                validated plan; kept as a guard, never clipped).
        """
        self._tick += 1
        if self._halted:
            self._last = self._output("halted", None, 0.0, self._last.cycle)
            return self._last
        while self._segments and self._segments[0].k >= self._segments[0].n_ticks:
            done = self._segments.pop(0)
            if done.corrected or (done.state == "walking" and self._trim.now != (0.0, 0.0)):
                # corrected cycles left the feet elsewhere than planned: stop from there
                # (where the last tick put them: a trim still applied is in them)
                end = self._feet if done.state == "walking" else done.plan.end_feet()
                stop = self._transition(end, self._feet_stand, "stop", self.stop_lift_m)
                stop.state = "stopping"
                if self._segments and self._segments[0].state == "stopping":
                    self._segments.pop(0)
                if stop.n_ticks:
                    self._segments.insert(0, stop)
        if not self._segments:
            if self._pending is not None:
                prepared, self._pending = self._pending, None
                self._stop_requested = False
                self._last = self._output("standing", None, 0.0, self._last.cycle)
                self.start(prepared)
                self._tick -= 1
                return self.tick()
            hold = self._limb_hold
            if hold is not None:          # a limb is away: hold its pose
                self._q, self._feet = hold.joints_rad, self.kin.fk(hold.joints_rad)
                self._contacts = np.arange(4) != hold.leg
                self._last = self._output("limb", None, 0.0, self._last.cycle)
                return self._last
            self._q, self._feet = self._q_stand.copy(), self._feet_stand.copy()
            self._contacts = np.ones(4, dtype=bool)
            self._last = self._output("standing", None, 0.0, self._last.cycle)
            return self._last
        seg = self._segments[0]
        if seg.state == "walking":
            return self._tick_walk(seg)
        if seg.rows is not None:
            q, feet, contacts = seg.rows.joints[seg.k], seg.rows.feet[seg.k], seg.rows.contacts[seg.k]
        else:
            feet, q, contacts = seg.fn(seg.k)
            if q is None:
                q = self._ik_online(feet)
            else:
                feet = self.kin.fk(q)
        self._q, self._feet, self._contacts = q, feet, contacts
        self._last = self._output(seg.state, seg.gait, 0.0, self._last.cycle)
        seg.k += 1
        return self._last

    def _tick_walk(self, seg: Segment) -> GaitOutput:
        ticks = seg.cycle_ticks
        if seg.k > 0 and seg.k % ticks == 0:
            self._next_cycle(seg)
        cycle, kk = divmod(seg.k, ticks)
        last = seg.k == seg.n_ticks - 1         # phase 1, where the cycle ends: every foot down
        trim = self._trim.advance()
        rows = self._rows(seg)
        row = ticks if last else kk
        feet, contacts = rows.at(row)
        if trim == (0.0, 0.0):
            try:
                q = rows.joints_at(row)
            except KinematicsError as exc:
                self.halt()
                raise GaitReachError(f"tick {self._tick}", exc) from exc
        else:
            feet = apply_trim(feet, seg.nominal_step, *trim)
            q = self._ik_online(feet)
        dx, dy, psi = rows.pose(kk)
        c, sn = math.cos(seg.base_yaw), math.sin(seg.base_yaw)
        self._cmd_disp = seg.base_disp + np.array([c * dx - sn * dy, sn * dx + c * dy])
        self._cmd_yaw = seg.base_yaw + psi
        self._q, self._feet, self._contacts = q, feet, contacts
        self._last = self._output("walking", seg.gait, kk / ticks, cycle)
        if (self._stop_requested and seg.k > 0 and seg.k % (ticks // 2) == 0 and seg.k < seg.n_ticks - 1):
            self._handover(feet)   # this tick's pose has every foot down
        seg.k += 1
        return self._last

    def _rows(self, seg: Segment) -> CycleTable | OnlineCycle:
        """The present cycle's rows: its nominal table, or the online cycle of its plan."""
        if seg.table is not None and seg.table.plan is seg.plan:
            return seg.table
        if seg.online is None or seg.online.plan is not seg.plan:
            seg.online = OnlineCycle(seg.plan, seg.cycle_ticks, self.kin)
        return seg.online

    def _ik_online(self, feet: np.ndarray) -> np.ndarray:
        try:
            return self.kin.ik(feet)
        except KinematicsError as exc:
            self.halt()
            raise GaitReachError(f"tick {self._tick}", exc) from exc

    # ---- internals --------------------------------------------------------------------------

    def _output(self, state: str, gait: str | None, phase: float, cycle: int) -> GaitOutput:
        # the arrays are replaced, never mutated, after each tick: no copies needed
        return GaitOutput(tick=self._tick, joints_rad=self._q, feet_body_m=self._feet,
                          contacts=self._contacts, state=state, gait=gait, phase=phase,
                          cycle=cycle, cycles_total=self._cycles_total,
                          body_displacement_m=self._cmd_disp, body_yaw_rad=self._cmd_yaw,
                          distance_total_m=self._cmd_distance)

    def _solve(self, feet: np.ndarray, what: str) -> np.ndarray:
        try:
            return self.kin.ik(feet)
        except KinematicsError as exc:
            raise GaitReachError(what, exc) from None

    def _solve_cycle(self, plan: CyclePlan, ticks: int, what: str) -> CycleTable:
        """Sample a cycle and solve its joints (raises GaitReachError for a foot out of reach
        or a joint out of its limits)."""
        return CycleTable.solve(plan, ticks, lambda feet: self._solve(feet, what))

    def _solved(self, seg: Segment) -> Segment:
        """A joint-space segment with its ticks solved ahead (joints, feet, contacts)."""
        if seg.n_ticks:
            seg.rows = JointRows.solve(seg.fn, seg.n_ticks, self.kin.fk)
        return seg

    def _transition(self, frm: np.ndarray, to: np.ndarray, what: str, lift_m: float | None = None) -> Segment:
        """Move the feet that differ between frm and to, one leg at a time (three stay down).

        Each moving leg blends in joint space (cosine profile, so every joint starts and stops
        at rest) with the femur raised on the way to lift the foot clear, by ``lift_m`` at the
        femur's end (None: the trot's swing height).

        Raises:
            GaitReachError: if either end pose cannot be solved.
            GaitError: a lift that is not a length in [0, femur].
        """
        c = self.params.common
        leg_ticks = max(4, round(c.transition_s * c.control_rate_hz / 2))
        q_from, q_to = self._solve(frm, what), self._solve(to, what)
        lift_m = self.params.trot.swing_height_m if lift_m is None else lift_m
        if not (math.isfinite(lift_m) and 0.0 <= lift_m <= self.kin.femur_m):
            raise GaitError(f"{what}: transition lift {lift_m!r} m must be in [0, {self.kin.femur_m:.3f}]")
        fn, n = leg_by_leg(q_from, q_to, movers(frm, to), leg_ticks, lift_m / self.kin.femur_m)
        return Segment("transition", n, fn)

    def _begin(self, p: Prepared, summary: dict) -> None:
        self._cmd_disp, self._cmd_yaw = np.zeros(2), 0.0
        self._cmd_distance = summary["distance_m"]
        self._cycles_total = p.cycles
        self._stop_requested = False
        start, stop = p.start.fresh(), p.stop.fresh()
        start.state = "starting"
        stop.state = "stopping"
        # cycles * ticks + 1 ticks: the last one is phase 1 (= 0), every foot down again.
        walk = Segment("walking", p.cycles * p.ticks + 1, None, gait=summary["gait"], plan=p.plan,
                       cycles=p.cycles, cycle_ticks=p.ticks, nominal_step=p.plan.step.copy(),
                       trim_error=p.trim_error, trim_bounds=p.trim_bounds, table=p.tables[0],
                       steps=p.steps, tables=p.tables, correction_bounds=p.correction_bounds,
                       correction_error=p.correction_error)
        self._correction = None
        self._trim.reset()
        self._walk_dir = (math.atan2(float(p.plan.step[1]), float(p.plan.step[0])) if np.any(p.plan.step) else None)
        self._segments = [s for s in (start, walk, stop) if s.n_ticks > 0]
        self._last = self._output("starting", summary["gait"], 0.0, 0)

    def _next_cycle(self, seg: Segment) -> None:
        """At a cycle boundary: book the finished cycle's motion, apply a pending correction."""
        plan = seg.plan
        c, sn = math.cos(seg.base_yaw), math.sin(seg.base_yaw)
        seg.base_disp = seg.base_disp + np.array([c * plan.step[0] - sn * plan.step[1],
                                                  sn * plan.step[0] + c * plan.step[1]])
        seg.base_yaw += plan.turn
        trimmed = self._trim.now != (0.0, 0.0)
        if seg.k >= seg.n_ticks - 1:
            return
        cycle = seg.k // seg.cycle_ticks
        nominal_plan = seg.steps.nominal(cycle)
        if self._correction is None and not seg.corrected and not trimmed:
            if nominal_plan is not plan:        # the partial last step, after the whole ones
                seg.plan, seg.table = nominal_plan, seg.tables[-1]
                seg.nominal_step = nominal_plan.step.copy()
            return
        # a corrected plan does not repeat (it started where the last cycle left the feet):
        # every cycle after a correction gets its own plan, from where this one ends
        lateral, heading = self._correction or (0.0, 0.0)
        self._correction = None
        seg.nominal_step = nominal_plan.step.copy()
        step = corrections.corrected_step(seg.nominal_step, lateral)
        end = plan.end_feet()
        if trimmed:
            end = apply_trim(end, seg.nominal_step, *self._trim.now)
        start_xy = end[:, :2]
        if trimmed:     # hand the trim over: the new plan starts where the trimmed feet are
            self._trim.hand_over()
        seg.plan = plan.replan(step, heading, start_xy)
        seg.corrected = True
        if self._trim.target != (0.0, 0.0):
            try:        # the target left over, against the new cycle (the next trim() is checked)
                self._check_trim_rest(seg, *self._trim.target)
            except GaitReachError:
                self._trim.target = (0.0, 0.0)
                self._trim.dropped += 1

    def _cycle_feet(self, seg: Segment) -> np.ndarray:
        """The present cycle's planned feet (ticks + 1, 4, 3), phase 0 to 1."""
        rows = self._rows(seg)
        return rows.feet if isinstance(rows, CycleTable) else rows.all_feet()

    def _check_trim_rest(self, seg: Segment, lateral_m: float, yaw_rad: float) -> None:
        """Raise GaitReachError if the trim would put a foot of the rest of this cycle out of
        reach or a joint out of its limits (corrected cycles are planned online: the check of
        the command covered the nominal cycle only)."""
        kk = seg.k % seg.cycle_ticks if seg.k < seg.n_ticks - 1 else seg.cycle_ticks
        check_rest(self.kin, self._cycle_feet(seg)[kk:], seg.nominal_step, lateral_m, yaw_rad)

    def _handover(self, feet: np.ndarray) -> None:
        """Leave the walking segment at a hand-over point and stand from where the feet are."""
        self._segments.clear()
        stop = self._transition(feet, self._feet_stand, "stop", self.stop_lift_m)
        stop.state = "stopping"
        if stop.n_ticks:
            self._segments.append(stop)
        self._stop_requested = False
