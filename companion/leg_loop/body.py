"""The robot's body at the control rate: the supervisor's executor and the 200 Hz leg loop.

:class:`Body` carries out the supervisor's motion actions (start or stop a gait, turn, halt
and stand, move a limb, grasp, open or close a gripper, pre-shape for landing, reboot a servo)
with the gait engine (:mod:`modes.walk.engine`) and the servo bus
(:class:`companion.servo.interfaces.ServoBus`, the Dynamixel driver on the robot or on the
emulator's pty). Each tick it

1. takes one bus read: the legs' present positions (with the grippers' now and then), or on a
   health tick one servo's voltage, temperature, load and error bits; with ``split_reads``
   (the companion's default) only the replies to a request sent at the end of the last tick,
   so the read's wire time passes while the loop sleeps,
2. applies the actions queued since the last tick,
3. ticks the gait engine for the legs' goals (or a routine's, or the landing's) and slews the
   grippers toward theirs,
4. writes all goals in one SyncWrite,

and reports back through the component's thread-safe callbacks: progress, the end of every
motion (``motion_done``), servo faults, feet that carry load, gripper verdicts, joints and
gait phase.

The body is the tick and the command bookkeeping (which command runs, when it is done); each
concern it ticks is a room of its own, on the same control thread:

- :class:`.servo_watch.ServoWatch`: which read each tick takes, servo faults and their
  clearing, the servos' latest health and loads, reboots;
- :class:`.grippers.Grippers`: the grippers' judges and goals, and the limb's grasp sequence;
- :class:`.landing.LandingDriver`: the landing gear (pre-shape, touchdown, level) and the
  levelled pose held on uneven ground;
- :class:`.routines.RoutinePlayer`: the onboard calibration's routine (the calibrator hands
  it over with :meth:`Body.play_routine`);
- :class:`.trim_gate.TrimGate`: line keeping's trims and corrections;
- :class:`.rate_loop.FixedRateLoop`: the fixed-rate loop, its deadlines and its counts.

Rotor-assisted walking: ``SetRotorAssist`` goes to :attr:`Body.assist` (a
:class:`companion.rotor_assist.RotorAssistController` in the router thread); a gait plan that
arrives while the assist is engaged but not yet spun up is held and started on the first tick
the rotors carry their share (or failed with the assist's reason); a walk whose gait needs the
assist stops at the next hand-over if it goes away.

Actions arrive from the router's thread (:meth:`Body.execute`); planning a walk takes
milliseconds, so it happens there (``GaitEngine.prepare``), and only the ready plan crosses to
the control thread. A plan the engine refuses raises at once, so the command ends FAILED with
the reason. :meth:`Body.tick` is one cycle without timing, for a lockstep runner;
:meth:`Body.run` / :meth:`Body.start` tick it at the control rate.
"""

from __future__ import annotations

import logging
import queue
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from companion.leg_loop.errors import BodyError
from companion.leg_loop.grippers import Grippers
from companion.leg_loop.joint_log import JointCsvLogger
from companion.leg_loop.landing import LandingDriver
from companion.leg_loop.rate_loop import FixedRateLoop, LoopStats
from companion.leg_loop.routines import RoutinePlayer
from companion.leg_loop.servo_watch import ServoWatch
from companion.leg_loop.trim_gate import TrimGate
from companion.servo.interfaces import JointFeedback, ServoBus, SplitReads
from companion.supervisor import (
    Action,
    HaltAndStand,
    MoveLimb,
    MoveToPose,
    Pose,
    RebootServo,
    SetGripper,
    SetRotorAssist,
    StartCalibration,
    StartGait,
    StartTurn,
    StopGait,
)
from foundation import rt
from foundation.errors import MorphoGearError
from foundation.grasp_params import GraspParams, LandingParams, load_grasp, load_landing
from foundation.params import GaitParams, RobotParams
from modes.walk.engine import GaitEngine, LimbCommand, TurnCommand, WalkCommand
from modes.walk.schedule import GAITS as GAIT_SPECS

log = logging.getLogger(__name__)

# a start-up return that moves some foot farther than this is a real motion (a restart mid-walk):
# the supervisor is told and guards it; less is the stance settling (servo sag under load)
STARTUP_GUARD_FOOT_M = 0.01

__all__ = ["STARTUP_GUARD_FOOT_M", "Body", "BodyError", "LoopStats"]


class Body:
    """Executor of the supervisor's motions and owner of the leg control loop.

    Args:
        robot, gait: validated params.
        bus: the servo bus (opened by the caller; the body never closes it).
        health_every: ticks between health reads of one servo (default 8; >= 2). A health tick does
            not read positions, so no tick does two bus reads (a tick must fit in its 5 ms).
        gripper_feedback_every: ticks between reads of the grippers' positions (default 8).
        load_threshold: |load| fraction of a knee servo above which its foot counts as loaded.
        fault_after_ticks: consecutive ticks whose feedback read failed before a servo fault is
            reported (one lost reply, already retried by the driver, is not a fault).
        fault_probe_every: once that fault is reported, the feedback is read only every this
            many ticks (to see the servo come back): each failed read waits out the driver's
            timeouts and retries (tens of ms), and reading every tick would slow the 200 Hz
            loop -- and with it the safe-stance move -- to a crawl.
        clear_after_reads: consecutive good feedback reads before such a fault counts as cleared
            (a bus that is bad but not dead would otherwise flap between fault and cleared, and
            let a walk start in between).
        log_path: CSV of measured joint data every ``log_every`` ticks, or None.
        clock, sleep: monotonic seconds and a sleep (real time by default).
        min_assist_fraction: the gait engine's minimum rotor-assist share for a gait that needs
            it (``params_data/assist.toml`` ``straight_canter_min_weight_fraction``; None: refused).
        split_reads: ask for the next tick's positions at the end of a tick and take the
            replies at the start of the next (the bus's ``request_feedback`` /
            ``collect_feedback``), so the read's wire time (2.1 ms at 1 Mbps) passes while the
            loop sleeps instead of inside the tick; the positions are then as old as they are
            with a blocking read at the end of the last tick, and stamped with the request time.
        grasp, landing: ``params_data/grasp.toml`` and ``landing.toml`` (default: the bundled
            ones): the grippers' judges and the landing gear.
    """

    def __init__(self, robot: RobotParams, gait: GaitParams, bus: ServoBus, *,
                 health_every: int = 8, gripper_feedback_every: int = 8, feedback_every: int = 1,
                 load_threshold: float = 0.08,
                 fault_after_ticks: int = 3, fault_probe_every: int = 20, clear_after_reads: int = 40,
                 log_path: str | Path | None = None, log_every: int = 4,
                 clock: Callable[[], float] = time.monotonic,
                 sleep: Callable[[float], None] = time.sleep,
                 min_assist_fraction: float | None = None, split_reads: bool = False,
                 grasp: GraspParams | None = None, landing: LandingParams | None = None):
        self.robot = robot
        self.engine = GaitEngine(robot, gait, min_assist_fraction=min_assist_fraction)
        self.bus = bus
        self.rate_hz = gait.common.control_rate_hz
        self.period_s = 1.0 / self.rate_hz
        self.clock, self.sleep = clock, sleep
        self.component = None
        self.stats = LoopStats()
        # the read schedule and the servos' health and faults (failed reads counted in stats)
        self.watch = ServoWatch(robot, self.stats, health_every=health_every, feedback_every=feedback_every,
                                gripper_feedback_every=gripper_feedback_every, load_threshold=load_threshold,
                                fault_after_ticks=fault_after_ticks, fault_probe_every=fault_probe_every,
                                clear_after_reads=clear_after_reads, clock=clock, component=lambda: self.component)
        # the real-time clock and sleep: sleep to each absolute deadline where the OS can
        until = rt.absolute_sleep_until if (clock is time.monotonic and sleep is time.sleep) else None
        self.loop = FixedRateLoop(self.tick, self.period_s, self.stats, clock=clock, sleep=lambda s: self.sleep(s),
                                  on_error=lambda text: self.watch.report_fault(text), sleep_until=until)
        self._actions: queue.SimpleQueue = queue.SimpleQueue()
        self._token: int | None = None
        self._kind: str | None = None
        self._started = False
        self.feedback: JointFeedback | None = None
        self._log_every = log_every
        self._csv = JointCsvLogger(log_path, robot.leg_names) if log_path is not None else None
        self.startup_offset_m = 0.0  # farthest foot from its stance position at startup()
        self.assist = None          # a companion.rotor_assist.RotorAssistController, or None
        # (time_s, measured legs (4, 3) rad, planned contacts (4,)) after every feedback read:
        # the ground-pose estimator's leg odometry (companion/ground_nav.py)
        self.joint_listeners: list[Callable] = []
        self.tick_listeners: list[Callable[[], None]] = []   # after every tick (the leg loop's host reports it)
        self._held = None           # a gait plan waiting for the rotors to spin up
        self.trims = TrimGate(self.engine, self.stats)   # line keeping's trims and corrections
        self.walk_line = None      # a WALK_TO leg's line ((start, target), NED), from its StartGait
        self._assist_lost = False   # the running assisted walk lost its rotor assist
        if split_reads and not isinstance(bus, SplitReads):
            raise ValueError(f"split_reads needs a bus with request_/collect_feedback and _health, "
                             f"{type(bus).__name__} has none")
        self.split_reads = split_reads
        self._requested: tuple[str, float, bool] | None = None   # a split read's kind, time, grippers in it
        self.calibrator = None      # a companion.onboard_calibration.OnboardCalibration, or None
        self.routines = RoutinePlayer(clock, release=self._release, progress=self._routine_progress)
        # the grippers (each judged from its servo, modes.grasp.detect) and the limb's grasp
        self.grippers = Grippers(robot, gait, grasp if grasp is not None else load_grasp(), self.period_s,
                                 clock=clock, done=self._done, component=lambda: self.component)
        # the landing gear (modes.landing.gear), then a levelled pose held on uneven ground
        leg0 = robot.leg_names[0]
        stall = [robot.servo_models[robot.servo(leg0, j).model].stall_torque_nm
                 for j in ("hip_yaw", "hip_pitch", "knee")]
        self.landing = LandingDriver(landing if landing is not None else load_landing(), self.period_s, stall,
                                     clock=clock, apply=self._apply, done=self._done, report=self._report)
        self._last_goals = self.engine.standing_joints()

    def request_trim(self, total_lateral_m: float, total_yaw_rad: float) -> None:
        """Line keeping's body offset since the walk began (:class:`.trim_gate.TrimGate`; any thread)."""
        self.trims.request_trim(total_lateral_m, total_yaw_rad)

    def request_correction(self, lateral_m: float, heading_rad: float) -> None:
        """Line keeping's per-cycle correction (:class:`.trim_gate.TrimGate`; any thread)."""
        self.trims.request_correction(lateral_m, heading_rad)

    def attach(self, component) -> Body:
        """Report to ``component`` (a :class:`companion.component.CompanionComponent`)."""
        self.component = component
        component.executor = self
        return self

    # ---- executor (router thread) ---------------------------------------------------------

    def execute(self, action: Action) -> None:
        """Queue an action for the control loop. Raises BodyError / GaitError with a reason."""
        if isinstance(action, StartGait):
            self.walk_line = action.line_ne      # the line keeper's line for a WALK_TO leg
            # the assist the walk declares to the gait engine is what the rotor-assist
            # controller has been told to carry, not only what the action says
            engaged = self.assist.target if self.assist is not None else 0.0
            declared = min(action.rotor_assist, engaged)
            prepared = self.engine.prepare(WalkCommand(action.gait, action.direction_rad, action.distance_m,
                                                       speed_fraction=action.speed_fraction,
                                                       rotor_assist=declared))
            self._actions.put(("plan", action.token, "walk", prepared))
        elif isinstance(action, StartTurn):
            prepared = self.engine.prepare(TurnCommand(action.yaw_rad, speed_fraction=action.speed_fraction))
            self._actions.put(("plan", action.token, "turn", prepared))
        elif isinstance(action, StopGait):
            self._actions.put(("stop", action.token))
        elif isinstance(action, HaltAndStand):
            self._actions.put(("halt", action.token))
        elif isinstance(action, MoveToPose):
            self._actions.put(("preshape" if action.pose == Pose.PRESHAPED else "stand", action.token))
        elif isinstance(action, MoveLimb):
            if action.grasp_kg > 0 and action.target_body_m is None:
                raise BodyError("a grasp needs a target")
            self._actions.put(("limb", action.token, action.leg_index, action.target_body_m, action.grasp_kg))
        elif isinstance(action, SetGripper):
            if not 0 <= action.leg_index < 4:
                raise BodyError(f"no gripper {action.leg_index + 1}")
            self._actions.put(("grip", None, action.leg_index, action.grab))
        elif isinstance(action, RebootServo):
            self.watch.check_reboot(action.servo_id)
            self._actions.put(("reboot", action.token, action.servo_id))
        elif isinstance(action, StartCalibration):
            if self.calibrator is None:
                raise BodyError("calibration is not wired to the estimator in this body")
            self.calibrator.start(action)
        elif isinstance(action, SetRotorAssist):
            if self.assist is None:
                if action.weight_fraction > 0.0:
                    raise BodyError("rotor assist is not wired to a flight controller in this body")
                return
            self.assist.set(action.weight_fraction, cut=action.cut)
        else:
            raise BodyError(f"unsupported action {type(action).__name__}")

    def play_routine(self, token: int, plan, on_done: Callable[[int, bool, str], None]) -> None:
        """Play ``plan`` (a :class:`companion.calibration.RoutinePlan`) from the next tick; call
        ``on_done(token, ok, reason)`` from the control thread when it ends (or is aborted and
        the legs stand). Any thread."""
        self._actions.put(("routine", token, plan, on_done))

    def abort_routine(self, token: int, reason: str) -> None:
        """Abort routine ``token``: back to stance from where it is, then ``on_done(token,
        False, reason)``. Any thread; nothing if it is not playing."""
        self._actions.put(("routine_abort", token, reason))

    @property
    def routine_clock(self) -> tuple[int, float] | None:
        """(token, start time) of the routine being played, or None."""
        return self.routines.clock_pair

    def _release(self, token: int) -> None:
        if self._token == token:
            self._token, self._kind = None, None

    def _routine_progress(self, token: int, fraction: float) -> None:
        if self.component is not None:
            self.component.progress(token, fraction)

    # ---- control loop (control thread) ----------------------------------------------------

    def set_attitude(self, roll_rad: float, pitch_rad: float) -> None:
        """The FC's latest roll and pitch (rad), which the landing levels by (any thread)."""
        self.landing.attitude = (float(roll_rad), float(pitch_rad))

    def _apply(self, item) -> None:
        kind = item[0]
        if kind == "grip":
            self.grippers.grip(item[2], item[3])
            return
        # pre-shape, touchdown, and what waits for the landing or leaves its levelled pose
        measured = self.feedback.legs_rad if self.feedback is not None else None
        if self.landing.intercept(item, self.engine, self._last_goals, measured):
            return
        try:
            if kind in ("stop", "halt", "stand"):
                q = self.routines.interrupt(kind)      # a routine playing ends, its caller told
                if q is not None and kind != "halt":
                    self.engine.stand(from_joints=q)       # from where the routine had the legs
                    self._begin(item[1], kind)
                    return
            if kind == "routine":
                if self.routines.start(item, self.engine.state):
                    self._begin(item[1], "routine")
                return
            if kind == "routine_abort":
                _, token, reason = item
                q = self.routines.abort(token, reason)
                if q is not None:
                    self.engine.stand(from_joints=q)
                    self._begin(token, "routine_abort")
                return
            if kind == "plan":
                _, token, what, prepared = item
                a = self.assist
                if a is not None and a.engaged and not a.ready():
                    self._held = item          # hand-over: the gait starts once spun up
                    return
                self._held = None
                self.engine.start(prepared)
                self._begin(token, what)
            elif kind == "stop":
                if self.engine.limb_leg is not None:      # a limb is out: bring it back first
                    self.engine.limb(LimbCommand(self.engine.limb_leg, None))
                else:
                    self.engine.stop()
                self._begin(item[1], "stop")
            elif kind == "halt":
                self.engine.halt()
                # from where the joints are (this tick's reading) -- or, if the bus has not
                # answered lately (the fault that caused the halt), from the last goals: a stale
                # reading would send every servo back to where it was before the fault
                fresh = self.feedback is not None and \
                    self.stats.ticks - self.watch.feedback_tick <= self.watch.feedback_every
                self.engine.stand(from_joints=self.feedback.legs_rad if fresh else None)
                self._begin(item[1], "halt")
            elif kind == "stand":
                if self.engine.state in ("standing",):
                    self._done(item[1], True, "")
                    return
                if self.engine.state == "moving":      # already on its way to stance (start-up)
                    self._begin(item[1], "stand")
                    return
                self.engine.stand()
                self._begin(item[1], "stand")
            elif kind == "limb":
                _, token, leg, target, grasp_kg = item
                # a grasp: above the grasp pose first, then straight down onto the object
                target = self.grippers.limb_target(self.engine, token, leg, target, grasp_kg, self._last_goals)
                self.engine.limb(LimbCommand(leg, target))
                self._begin(token, "limb")
            elif kind == "reboot":
                _, token, sid = item
                try:
                    limb = self.engine.limb_leg
                    self.watch.reboot(token, sid, self.bus,
                                      lifted_leg=None if limb is None else self.robot.leg_names[limb])
                finally:
                    self._requested = None          # its blocking read dropped a pending split read
        except Exception as exc:   # typed gait errors: the command fails with the reason
            token = item[1] if len(item) > 1 else None
            self._done(token, False, str(exc))

    def _report(self, severity: int, text: str) -> None:
        c = self.component
        if c is not None and hasattr(c, "legs_report"):
            c.legs_report(text, severity)
        else:
            log.info("%s", text)

    def _check_assist_for_gait(self) -> None:
        """A walk whose gait needs rotor assist (canter_assisted) must not go on without it: if
        the assist fails or is switched off mid-walk, stop at the next hand-over (all feet
        down) and stand, and fail the walk with the reason. Once per walk."""
        st = self.engine.status
        if st.state not in ("starting", "walking") or st.gait not in GAIT_SPECS:
            self._assist_lost = False
            return
        if self._assist_lost or not GAIT_SPECS[st.gait].needs_rotor_assist:
            return
        a = self.assist
        if a is not None and a.engaged and not a.failure:
            return
        self._assist_lost = True
        self.engine.stop()
        why = (a.failure if a is not None and a.failure else "rotor assist switched off")
        if self._token is not None and self._kind == "walk":
            self._done(self._token, False, f"{why} during {st.gait}: stopping at the next hand-over, standing")

    def _begin(self, token: int | None, kind: str) -> None:
        if self._token is not None and self._token != token and kind in ("halt",):
            self._done(self._token, False, "halted")
        if token is not None:
            self._token, self._kind, self._started = token, kind, False

    def _done(self, token: int | None, ok: bool, reason: str) -> None:
        if token is None:
            return
        self.grippers.forget(token)
        if token == self._token:
            self._token, self._kind = None, None
        if self.component is not None:
            self.component.motion_done(token, ok, reason)

    def _take_feedback(self, read: Callable[[], JointFeedback]) -> bool:
        """One position read's bookkeeping; True when it gave fresh feedback."""
        try:
            self.feedback = read()
        except MorphoGearError as exc:
            self.watch.read_failed(exc)
            return False
        self.watch.took_positions(self.stats.ticks)
        return True

    def tick(self) -> None:
        """One control cycle: read, apply actions, tick the engine, write, report."""
        self.stats.ticks += 1
        n = self.stats.ticks
        fresh = False
        sampled = self.clock()
        grips = False
        if self.split_reads:
            if self._requested is not None:         # asked at the end of the last tick
                (kind, t, grips), self._requested = self._requested, None
                if kind == "positions":
                    sampled = t
                    fresh = self._take_feedback(self.bus.collect_feedback)
                else:
                    self._health(self.bus.collect_health)
        elif self.watch.reads_on(n):
            grips = self.watch.grips_on(n, self.grippers.active)
            fresh = self._take_feedback(lambda: self.bus.read_feedback(include_grippers=grips))
        if fresh and grips:
            self.grippers.on_positions(sampled, self.feedback.grippers_rad)
        if fresh:
            # the contacts the engine planned for the goals these joints were moving to
            contacts = self.engine.status.contacts
            for listener in self.joint_listeners:
                listener(sampled, self.feedback.legs_rad, contacts)
        while True:
            try:
                item = self._actions.get_nowait()
            except queue.Empty:
                break
            if self._held is not None and item[0] != "plan":
                held, self._held = self._held, None     # a stop/halt supersedes the held walk
                if item[0] in ("stop", "halt"):
                    self._done(held[1], False, "stopped before the rotors had spun up")
            self._apply(item)
        if self._held is not None:
            a = self.assist
            if a is not None and (a.failure or not a.engaged):
                # failed, or cut / switched off before the spin-up: never walk without it
                held, self._held = self._held, None
                self._done(held[1], False, a.failure or "rotor assist switched off before the spin-up")
            elif a is None or a.ready():
                self._apply(self._held)
        if self.watch.rebooting is not None:
            ended = self.watch.reboot_tick(self.bus)
            if ended is not None:
                self._done(*ended)
        self._check_assist_for_gait()
        self.trims.apply()
        out = self.engine.tick()
        waited = self.routines.waiting_tick(out.state)
        if waited is not None:
            self._apply(waited)
        goals = out.joints_rad
        played = self.routines.goals()
        if played is not None:
            goals = played
        if self.landing.active:
            goals = self.landing.goals(*self.watch.knees_loaded(), self.feedback.legs_rad if fresh else None)
        self._last_goals = goals
        try:
            self.bus.write_goals(goals, self.grippers.slew())
        except MorphoGearError as exc:
            self.stats.servo_errors += 1
            self.watch.report_fault(str(exc))
        if not self.split_reads and self.watch.health_tick(n):
            sid = self.watch.next_health_id(self.grippers.active_ids())
            self._health(lambda: self.bus.read_health([sid]))
        elif self.split_reads:
            self._request_next(n + 1)
        self._progress(out)
        if self._csv is not None and self.stats.ticks % self._log_every == 0:
            self._log_row(out, goals)
        for listener in self.tick_listeners:
            listener()

    def _progress(self, out) -> None:
        c = self.component
        if c is not None:
            c.set_gait_status(out.phase, out.distance_done_m)
            if self.feedback is not None and self.stats.ticks % 20 == 0:
                c.set_joints(self.feedback.legs_rad)
        if self._token is None or self._kind == "routine":
            return
        if self._kind == "routine_abort":
            if out.state == "standing":
                self.routines.stood()
            return
        if out.state not in ("standing", "limb"):
            self._started = True
        if c is not None and out.distance_total_m > 0 and self._kind == "walk":
            c.progress(self._token, min(out.distance_done_m / out.distance_total_m, 0.99))
        idle = out.state == "standing" or (out.state == "limb" and self._kind == "limb")
        grasp = self.grippers.advance(self.engine, self._token, idle and self._started)
        if grasp is not None:                  # a grasp goes on: above, down onto it, close
            if grasp == "moved":
                self._started = False
            return
        # stop, stand and halt are applied before this tick: standing now means done (a halt
        # whose stand had nothing to do, e.g. a fault while standing, ends here too)
        if idle and (self._started or self._kind in ("stop", "stand", "halt")):
            self._done(self._token, True, "")

    def _request_next(self, n: int) -> None:
        """Split reads: send tick ``n``'s read now; its replies cross the wire while the loop
        sleeps, and tick ``n`` takes them."""
        t = self.clock()
        try:
            if self.watch.health_tick(n):
                self.bus.request_health([self.watch.next_health_id(self.grippers.active_ids())])
                self._requested = ("health", t, False)
            elif self.watch.reads_on(n):
                grips = self.watch.grips_on(n, self.grippers.active)
                self.bus.request_feedback(include_grippers=grips)
                self._requested = ("positions", t, grips)
        except MorphoGearError as exc:
            if self.watch.health_tick(n):
                self.watch.health_failed(exc)
            else:
                self.watch.read_failed(exc)

    def _health(self, read: Callable[[], list]) -> None:
        try:
            health = read()
        except MorphoGearError as exc:
            self.watch.health_failed(exc)
            return
        if self.watch.took_health(health):
            self.grippers.on_health(self.clock(), health)

    def _log_row(self, out, goals: np.ndarray) -> None:
        fb = self.feedback
        if fb is not None:
            self._csv.row(self.clock(), out.state, fb.legs_rad, fb.grippers_rad, goals_rad=goals)

    def startup(self, tolerance_rad: float = 0.02, hold_out_of_stance: bool = False) -> str:
        """Read where the legs are and, unless they already stand, return them to the standing
        pose leg by leg from there (never a jump from an assumed pose). Returns what it did.

        With ``hold_out_of_stance`` (the companion's leg loop), legs that are out of stance
        (some foot more than STARTUP_GUARD_FOOT_M from its stance position: a restart mid-walk)
        hold the measured pose instead, until a MoveToPose(STANCE) (the supervisor's, once it is
        up and guards the return: arming is refused until the legs stand) or the loop's
        watchdog sends them back; less than that (the stance settling) returns at once.

        Raises:
            ServoFault: the bus cannot be read; GaitReachError: the measured pose is unsolvable.
        """
        fb = self.bus.read_feedback()
        self.feedback = fb
        self.grippers.start_open(fb.grippers_rad)       # the grippers open at start-up (the feet)
        feet = self.engine.kin.fk(np.asarray(fb.legs_rad, dtype=float))
        self.startup_offset_m = float(np.linalg.norm(feet - self.engine.standing_feet(), axis=1).max())
        if np.max(np.abs(fb.legs_rad - self.engine.standing_joints())) <= tolerance_rad:
            return "standing"
        if hold_out_of_stance and self.startup_offset_m > STARTUP_GUARD_FOOT_M:
            self.engine.hold(fb.legs_rad)
            return ("out of stance: returning to stance from the measured pose once the supervisor side is "
                    "up (held until then)")
        self.engine.stand(from_joints=fb.legs_rad)
        return "returning to stance from the measured pose"

    # ---- real-time loop --------------------------------------------------------------------

    def run(self) -> None:
        """Tick at ``rate_hz`` until :meth:`stop_loop`, one absolute deadline per tick
        (:class:`.rate_loop.FixedRateLoop`)."""
        self.loop.run()

    def start(self, rt_priority: int | None = None) -> Body:
        """Run the loop in its own thread; with ``rt_priority`` (1..99) that thread runs under
        Linux SCHED_FIFO (:mod:`foundation.rt`), so other processes (a simulator, a logger)
        cannot delay a tick's wake-up.

        Raises:
            RealTimeError: the priority is out of range or the OS refused it; the loop is not
                started (the caller asked for real time and must not silently get less).
        """
        self.loop.start(rt_priority)
        return self

    @property
    def _thread(self):
        return self.loop.thread

    @property
    def spin_s(self) -> float:
        """Wake this early and spin to each deadline (0: just sleep)."""
        return self.loop.spin_s

    @spin_s.setter
    def spin_s(self, value: float) -> None:
        self.loop.spin_s = float(value)

    def stop_loop(self, timeout_s: float = 2.0) -> None:
        self.loop.stop(timeout_s)

    def close(self) -> None:
        self.stop_loop()
        if self._csv is not None:
            self._csv.close()
            self._csv = None
