"""The robot's body at the control rate: the supervisor's executor and the 200 Hz leg loop.

:class:`Body` carries out the supervisor's motion actions (start or stop a gait, turn, halt
and stand, move a limb, open or close a gripper) with the gait engine
(:mod:`modes.walk.engine`) and the servo bus (:class:`companion.servo.interfaces.ServoBus`, the
Dynamixel driver on the robot or on the emulator's pty). Each tick it

1. reads the legs' present positions (one SyncRead / bulk read; the grippers' every
   ``gripper_feedback_every`` ticks), except on a health tick (5.), so each tick does one read,
2. applies the actions queued since the last tick,
3. ticks the gait engine for the legs' goals and slews the grippers toward theirs,
4. writes all goals in one SyncWrite,
5. every ``health_every`` ticks reads one servo's voltage, temperature, load and error bits
   (by default all 16 in 0.64 s: a whole-bus health SyncRead takes 5.4 ms at 1 Mbps, more
   than a tick),
6. with ``split_reads`` (the companion's default), step 1 only takes the replies to a
   request sent at the end of the last tick (6.): the read's wire time passes while the loop
   sleeps,

and reports back through the component's thread-safe callbacks: progress, the end of every
motion (``motion_done``), servo faults, feet that carry load, joints and gait phase.

Calibration (``StartCalibration``) goes to :attr:`Body.calibrator` (a
:class:`companion.onboard_calibration.OnboardCalibration`), which hands a routine back with
:meth:`Body.play_routine`: the control loop then writes the routine's joint targets instead of
the engine's (which stays standing, all feet planned in contact, so the leg odometry runs) until
it ends on the standing pose. A stop, halt or stand aborts it (the legs return to stance from
where the routine had them, or from the measured pose for a halt); :meth:`Body.abort_routine` does the
same for the calibrator's own reasons (the external pose went away). The routine's end, or its
abort once the legs stand, goes to the routine's ``on_done`` callback, not to the component.

Rotor-assisted walking: ``SetRotorAssist`` goes to :attr:`Body.assist` (a
:class:`companion.rotor_assist.RotorAssistController` in the router thread); a gait plan that
arrives while the assist is engaged but not yet spun up is held and started on the first tick
the rotors carry their share (or failed with the assist's reason).

Actions arrive from the router's thread (:meth:`execute`); planning a walk takes milliseconds,
so it happens there (``GaitEngine.prepare``), and only the ready plan crosses to the control
thread. A plan the engine refuses raises at once, so the command ends FAILED with the reason.

:meth:`run` is a fixed-rate loop with an absolute deadline per tick (one sleep to the next
deadline, never a chain of relative sleeps); it counts deadline misses and records each tick's
start lateness, which ``bench/companion_loop.py`` reports. :meth:`tick` is the same cycle
without timing, for a lockstep runner.

Size: about 1,100 lines, more than a room should hold: the tick, the servo health reads, the
grippers' judges and grasp commands and the landing gear's tick all work on the control
thread's state (goals, feedback, the action queue). The grippers and the landing are the next
to move into objects of their own that the tick calls.
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from companion.leg_loop.joint_log import JointCsvLogger
from companion.servo.interfaces import JointFeedback, ServoBus, SplitReads
from companion.supervisor import (
    GRASP_MISSED,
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
from foundation.protocol import GripperState
from modes.grasp.detect import GripperChange, GripperJudge
from modes.grasp.reach import foot_for_grasp, limb_shift_m
from modes.landing.gear import LandingGear
from modes.walk.engine import GaitEngine, GaitError, LimbCommand, TurnCommand, WalkCommand
from modes.walk.follow import TRIM_FALLBACK_SHARES, trim_request
from modes.walk.schedule import GAITS as GAIT_SPECS

log = logging.getLogger(__name__)

# a start-up return that moves some foot farther than this is a real motion (a restart mid-walk):
# the supervisor is told and guards it; less is the stance settling (servo sag under load)
STARTUP_GUARD_FOOT_M = 0.01

# a routine that arrives while the legs settle into stance (a start-up return) waits this long
ROUTINE_SETTLE_WAIT_S = 10.0
# a rebooted servo answers again, with its RAM at the defaults, within this (an MX boots in tens
# of ms); its torque is switched back on after it
REBOOT_BOOT_S = 0.5

HW_ERROR_NAMES = {0: "input voltage", 2: "overheating", 3: "motor encoder", 4: "electrical shock",
                  5: "overload"}


class BodyError(MorphoGearError):
    """An action the body cannot carry out (the reason goes back in the FAILED ack)."""


@dataclass
class LoopStats:
    ticks: int = 0
    deadline_misses: int = 0
    servo_errors: int = 0
    trims: int = 0                  # body trims applied (request_trim), at the bounds, refused
    trims_saturated: int = 0
    trims_refused: int = 0
    corrections: int = 0            # per-cycle corrections handed to the engine (request_correction), refused
    corrections_refused: int = 0
    lateness_s: list[float] = field(default_factory=list)   # tick start minus its deadline
    duration_s: list[float] = field(default_factory=list)   # how long each tick took (run() only)

    def summary(self) -> dict:
        late = np.array(self.lateness_s) if self.lateness_s else np.zeros(1)
        return {"ticks": self.ticks, "deadline_misses": self.deadline_misses,
                "servo_errors": self.servo_errors,
                "trims": self.trims, "trims_saturated": self.trims_saturated, "trims_refused": self.trims_refused,
                "corrections": self.corrections, "corrections_refused": self.corrections_refused,
                "lateness_p50_ms": float(np.percentile(late, 50) * 1e3),
                "lateness_p99_ms": float(np.percentile(late, 99) * 1e3),
                "lateness_max_ms": float(late.max() * 1e3)}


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
        if health_every < 2 or gripper_feedback_every < 1 or feedback_every < 1:
            raise ValueError("health_every must be >= 2 (a health tick skips the position read), "
                             "gripper_feedback_every and feedback_every >= 1")
        self.feedback_every = feedback_every
        self.health_every = health_every
        self.gripper_feedback_every = gripper_feedback_every
        self._health_ids = [s.id for s in robot.servos]
        self._health_next = 0
        self._health_latest: dict = {}
        self._knee_ids = {robot.servo(leg, "knee").id for leg in robot.leg_names}
        # servo id -> (leg name, joint, that leg's knee id)
        self._servo_of = {s.id: (s.leg, s.joint, robot.servo(s.leg, "knee").id) for s in robot.servos}
        self._rebooting: tuple[int, int, float] | None = None   # (token, servo id, boot done at)
        self.load_threshold = load_threshold
        if fault_after_ticks < 1:
            raise ValueError(f"fault_after_ticks must be >= 1, got {fault_after_ticks}")
        self.fault_after_ticks = fault_after_ticks
        if fault_probe_every < 1:
            raise ValueError(f"fault_probe_every must be >= 1, got {fault_probe_every}")
        self.fault_probe_every = fault_probe_every
        if clear_after_reads < 1:
            raise ValueError(f"clear_after_reads must be >= 1, got {clear_after_reads}")
        self.clear_after_reads = clear_after_reads
        self._good_reads = 0
        self._feedback_tick = 0         # tick of the last good feedback read
        self._read_failures = 0
        self._health_failures = 0
        self.clock, self.sleep = clock, sleep
        self.component = None
        self.stats = LoopStats()
        self._actions: queue.SimpleQueue = queue.SimpleQueue()
        self._token: int | None = None
        self._kind: str | None = None
        self._started = False
        self._g_open, self._g_closed = robot.gripper.open_rad, robot.gripper.closed_rad
        self._grip_goal = np.full(4, self._g_open)
        self._grip_cmd = np.full(4, self._g_open)
        gripper_model = robot.servo_models[robot.servo(robot.leg_names[0], "gripper").model]
        self._grip_step = gripper_model.max_speed_rad_s * gait.common.max_joint_speed_margin * self.period_s
        self.feedback: JointFeedback | None = None
        self._fault: str | None = None
        self._loaded = -1
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._log_every = log_every
        self._csv = JointCsvLogger(log_path, robot.leg_names) if log_path is not None else None
        self.startup_offset_m = 0.0  # farthest foot from its stance position at startup()
        self.assist = None          # a companion.rotor_assist.RotorAssistController, or None
        # (time_s, measured legs (4, 3) rad, planned contacts (4,)) after every feedback read:
        # the ground-pose estimator's leg odometry (companion/ground_nav.py)
        self.joint_listeners: list[Callable] = []
        self.tick_listeners: list[Callable[[], None]] = []   # after every tick (the leg loop's host reports it)
        self._held = None           # a gait plan waiting for the rotors to spin up
        self._trim_request: tuple[float, float] | None = None   # latest request_trim, not yet applied
        self._correction_request: tuple[float, float] | None = None   # latest request_correction
        self.walk_line = None      # a WALK_TO leg's line ((start, target), NED), from its StartGait
        self._assist_lost = False   # the running assisted walk lost its rotor assist
        if split_reads and not isinstance(bus, SplitReads):
            raise ValueError(f"split_reads needs a bus with request_/collect_feedback and _health, "
                             f"{type(bus).__name__} has none")
        self.split_reads = split_reads
        self.spin_s = 0.0           # run(): wake this early and spin to the deadline (0: just sleep)
        self._requested: tuple[str, float, bool] | None = None   # a split read's kind, time, grippers in it
        self.calibrator = None      # a companion.onboard_calibration.OnboardCalibration, or None
        # the routine being played: (token, start time on self.clock, plan, on_done); replaced,
        # never mutated, so the router thread may read it (routine_clock)
        self._routine = None
        self._routine_abort: tuple[int, Callable, str] | None = None   # aborted, returning to stance
        self._routine_wait = None   # (routine item, deadline): waiting for the legs to stand
        # ---- grippers: each judged from its servo (modes.grasp.detect) -----------------------
        self.grasp = grasp if grasp is not None else load_grasp()
        self.landing_params = landing if landing is not None else load_landing()
        gr = robot.gripper
        self.judges = [GripperJudge(i, self.grasp.detect, gr.open_rad, gr.closed_rad, self.grasp.squeeze_rad)
                       for i in range(len(robot.legs))]
        self._grip_ids = [robot.servo(leg, "gripper").id for leg in robot.leg_names]
        self._grip_leg = {sid: i for i, sid in enumerate(self._grip_ids)}
        self._grip_health_turn = False      # health reads alternate with a closing/holding gripper's
        self._grip_health_next = 0
        # a LIMB_MOVE grasp: (token, leg, "above" | "reach" | "close", the grasp pose's foot target)
        self._grasping: tuple | None = None
        # ---- landing: the gear (modes.landing.gear), then a levelled pose held on uneven ground
        self._landing: LandingGear | None = None
        self._landing_token: int | None = None
        self.terrain_hold: np.ndarray | None = None   # levelled joints held until the next motion
        self._blend_back = None     # (item, ticks, fn, k): from the levelled pose to stance first
        self._after_landing = None  # an action that came while the landing levelled: run at its end
        self.attitude: tuple[float, float] | None = None   # the FC's latest roll, pitch (rad)
        self._last_goals = self.engine.standing_joints()

    def request_trim(self, total_lateral_m: float, total_yaw_rad: float) -> None:
        """Ask for a body offset across the walking direction (m, right) and in yaw (rad) since
        the walk began (``companion.line_keeping.LineKeeper``, any thread). The next tick turns
        it into the engine's trim (``GaitEngine.trim``: less what was handed over, within the
        command's bounds) while walking; the latest request wins. Counted in :attr:`stats`."""
        self._trim_request = (float(total_lateral_m), float(total_yaw_rad))

    def request_correction(self, lateral_m: float, heading_rad: float) -> None:
        """Ask for a per-cycle correction of the running walk (``GaitEngine.correct``: the next
        cycle's step shifted ``lateral_m`` right, the body turned ``heading_rad``), from
        ``companion.line_keeping.LineKeeper`` (any thread). The next tick hands it to the engine
        while walking; the latest request wins; counted in :attr:`stats`."""
        self._correction_request = (float(lateral_m), float(heading_rad))

    def _apply_correction(self) -> None:
        req, self._correction_request = self._correction_request, None
        if req is None or self.engine.state != "walking":
            return
        try:
            self.engine.correct(*req)
        except GaitError:           # beyond the engine's bounds: the law clamps, so a bug if seen
            self.stats.corrections_refused += 1
            return
        self.stats.corrections += 1

    def _apply_trim(self) -> None:
        req, self._trim_request = self._trim_request, None
        if req is None or self.engine.state != "walking":
            return
        st = self.engine.trim_status
        if not st.available:
            return
        t = trim_request(*req, st.handed_lateral_m, st.handed_yaw_rad, st.max_lateral_m, st.max_yaw_rad)
        # a trim the rest of the cycle cannot take is refused by the engine: less of the step
        # toward it is tried (TRIM_FALLBACK_SHARES), then the present target is kept
        for share, yaw_share in TRIM_FALLBACK_SHARES:
            try:
                self.engine.trim(st.lateral_m + share * (t.lateral_m - st.lateral_m),
                                 st.yaw_rad + yaw_share * (t.yaw_rad - st.yaw_rad))
            except GaitError:
                self.stats.trims_refused += 1
                continue
            self.stats.trims += 1
            self.stats.trims_saturated += int(t.saturated)
            return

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
            self._check_reboot(action.servo_id)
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

    def _check_reboot(self, servo_id: int) -> None:
        """Refuse at once what no reading can change: no such servo, or a reboot under way.
        Whether its leg carries weight is judged in the loop from a fresh read
        (:meth:`_refuse_loaded_leg`).

        Raises:
            BodyError: no such servo, or a reboot under way.
        """
        if servo_id not in self._servo_of:
            raise BodyError(f"no servo {servo_id} on this robot")
        if self._rebooting is not None:
            raise BodyError(f"servo {self._rebooting[1]} is rebooting")

    def _refuse_loaded_leg(self, servo_id: int) -> None:
        """A reboot turns the servo's torque off while it boots: refuse it for a servo whose
        leg's knee is loaded. The knee's load is read now (one health read in this tick), not
        taken from the round-robin's last reading, which may date from before the legs stood.

        Raises:
            BodyError: the knee is loaded (the reason gives its load), or its read failed.
        """
        leg, joint, knee = self._servo_of[servo_id]
        if joint == "gripper":
            return
        try:
            (h,) = self.bus.read_health([knee])
        except MorphoGearError as exc:
            raise BodyError(f"servo {servo_id} ({leg}.{joint}): its leg's load could not be read: {exc}") from exc
        finally:
            self._requested = None          # the blocking read dropped a pending split read
        self._health_latest[knee] = h
        if abs(h.load_fraction) > self.load_threshold:
            raise BodyError(f"servo {servo_id} ({leg}.{joint}): its leg carries weight (knee load "
                            f"{abs(h.load_fraction):.2f} > {self.load_threshold:g}); lift it first "
                            "(in the air, or the leg handed to manipulation)")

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
        r = self._routine
        return (r[0], r[1]) if r is not None else None

    def _routine_goals(self) -> np.ndarray | None:
        r = self._routine
        return None if r is None else r[2].joints_at(self.clock() - r[1])

    def _end_routine(self, reason: str) -> None:
        """A stop or halt ends the routine: its caller is told, the stop/halt moves the legs."""
        r, self._routine = self._routine, None
        if self._token == r[0]:
            self._token, self._kind = None, None
        r[3](r[0], False, reason)

    # ---- control loop (control thread) ----------------------------------------------------

    def set_attitude(self, roll_rad: float, pitch_rad: float) -> None:
        """The FC's latest roll and pitch (rad), which the landing levels by (any thread)."""
        self.attitude = (float(roll_rad), float(pitch_rad))

    def _apply(self, item) -> None:
        kind = item[0]
        if kind == "grip":
            self._grip(item[2], item[3])
            return
        if kind == "preshape":
            self._begin_landing(item[1])
            return
        if kind == "stand" and self._landing is not None:
            # touchdown: the landing levels the body and stands (or holds the levelled pose)
            self._landing.touchdown(self.clock(), self.feedback.legs_rad if self.feedback is not None else None)
            if item[1] is not None:
                self._landing_token = item[1]
            return
        if kind == "halt":
            self._abort_landing("halted")
            self.terrain_hold = None
            self._blend_back = None
        elif self._landing is not None and kind in ("plan", "limb", "routine", "stop"):
            # after touchdown the landing levels the body first; then this (the latest) runs
            if self._after_landing is not None:
                self._done(self._after_landing[1], False, "superseded while the legs were landing")
            self._after_landing = item
            return
        if self.terrain_hold is not None and kind in ("plan", "limb", "routine", "stand"):
            self._start_blend_back(item)
            return
        try:
            if kind in ("stop", "halt", "stand") and self._routine_abort is not None:
                (token, on_done, reason), self._routine_abort = self._routine_abort, None
                on_done(token, False, reason)        # it was on its way back already
            if kind in ("stop", "halt", "stand") and self._routine is not None:
                q = self._routine_goals()
                self._end_routine({"stop": "stopped", "halt": "halted", "stand": "sent to stance"}[kind])
                if kind != "halt":
                    self.engine.stand(from_joints=q)       # from where the routine had the legs
                    self._begin(item[1], kind)
                    return
            if kind in ("stop", "halt", "stand") and self._routine_wait is not None:
                (_, token, _, on_done), _ = self._routine_wait
                self._routine_wait = None
                on_done(token, False, "stopped before it started")
            if kind == "routine":
                _, token, plan, on_done = item
                if self._routine is None and self.engine.state == "moving":
                    # the legs are still settling into stance (a start-up return): start from there
                    self._routine_wait = (item, self.clock() + ROUTINE_SETTLE_WAIT_S)
                    return
                if self._routine is not None or self.engine.state != "standing":
                    on_done(token, False, f"the body is not standing still ({self.engine.state})")
                    return
                self._routine = (token, self.clock(), plan, on_done)
                self._begin(token, "routine")
                return
            if kind == "routine_abort":
                _, token, reason = item
                r = self._routine
                if r is None or r[0] != token:
                    return
                q = self._routine_goals()
                self._routine = None
                self.engine.stand(from_joints=q)
                self._routine_abort = (token, r[3], reason)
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
                fresh = self.feedback is not None and self.stats.ticks - self._feedback_tick <= self.feedback_every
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
                grasp = None
                if grasp_kg > 0:
                    # above the grasp pose first, then straight down onto the object
                    grasp = self._grasp_foot(leg, target)
                    target = (grasp[0], grasp[1], grasp[2] - self.grasp.approach_m)
                self.engine.limb(LimbCommand(leg, target))
                self._begin(token, "limb")
                self._grasping = (token, leg, "above", grasp) if grasp is not None else None
            elif kind == "reboot":
                _, token, sid = item
                self._check_reboot(sid)
                self._refuse_loaded_leg(sid)
                self.bus.reboot(sid)
                self._rebooting = (token, sid, self.clock() + REBOOT_BOOT_S)
        except Exception as exc:   # typed gait errors: the command fails with the reason
            token = item[1] if len(item) > 1 else None
            self._done(token, False, str(exc))

    # ---- grippers ----------------------------------------------------------------------------

    def _grasp_foot(self, leg: int, top) -> tuple[float, float, float]:
        """The foot target that puts leg's grasp centre ``grasp_depth_m`` below ``top``, the
        centre of the object's top face (body frame as the body stands now; the limb move's
        shift away from the limb is added when the limb is not away yet).

        Raises:
            KinematicsError: a point beyond the gripper's reach.
        """
        p = np.asarray(top, dtype=float).copy()
        p[2] += self.grasp.grasp_depth_m
        if self.engine.limb_leg is None:
            p[:2] += limb_shift_m(float(self.engine.kin.mount_rad[leg]), LimbCommand(leg, None).shift_m)
        return foot_for_grasp(self.engine.kin, leg, p, self.grasp.grasp_beyond_foot_m, self._last_goals)

    def _grip(self, leg: int, grab: bool) -> None:
        j = self.judges[leg]
        change = j.grab(self.clock()) if grab else j.release()
        if not grab and self._grasping is not None and self._grasping[1] == leg:
            token, self._grasping = self._grasping[0], None
            self._done(token, False, f"{GRASP_MISSED}gripper {leg + 1} released before it held")
        self._gripper_changed(change)

    def _gripper_changed(self, change: GripperChange | None) -> None:
        if change is None:
            return
        c = self.component
        if c is not None and hasattr(c, "gripper_changed"):
            c.gripper_changed(change.leg_index, change.state, change.reason)
        g = self._grasping
        if g is None or g[1] != change.leg_index or g[2] != "close":
            return
        token, leg = g[0], g[1]
        if change.state == GripperState.HOLDING:
            self._grasping = None
            self._done(token, True, f"gripper {leg + 1} {change.reason}")
        elif change.state in (GripperState.EMPTY, GripperState.SLIPPED, GripperState.UNKNOWN):
            self._grasping = None
            opened = self.judges[leg].release()
            self._done(token, False, f"{GRASP_MISSED}gripper {leg + 1} {change.reason}; opened again, "
                                     "the leg stays at the target")
            self._gripper_changed(opened)

    def _judge_positions(self, t: float) -> None:
        fb = self.feedback
        for i, j in enumerate(self.judges):
            self._gripper_changed(j.on_position(t, float(fb.grippers_rad[i])))

    @property
    def grippers_active(self) -> bool:
        """A gripper is closing or holding: its position and load are read often."""
        return any(j.wants_readings for j in self.judges)

    # ---- landing -----------------------------------------------------------------------------

    def _begin_landing(self, token: int | None) -> None:
        """Pre-shape for touchdown from the pose the legs hold now (a limb holding an object
        keeps it); the landing gear then takes the legs until it has stood or levelled."""
        if self._landing is not None:
            return
        self.terrain_hold, self._blend_back = None, None
        held = self.engine.limb_leg
        base = self.engine.status.joints_rad.copy()
        try:
            self._landing = LandingGear(self.engine.kin, self.landing_params, self.period_s,
                                        self.engine.max_speed_rad_s, self._last_goals, base, held_leg=held)
        except Exception as exc:        # a landing pose out of reach: a params problem, said once
            self._report(4, f"landing: cannot pre-shape the legs ({exc}); they keep their pose")
            return
        self._landing_token = token

    def _abort_landing(self, why: str) -> None:
        if self._landing is None:
            return
        self._landing = None
        token, self._landing_token = self._landing_token, None
        if token is not None:
            self._done(token, False, why)
        item, self._after_landing = self._after_landing, None
        if item is not None and item[1] is not None:
            self._done(item[1], False, why)

    def _tick_landing(self, fresh: bool) -> np.ndarray:
        gear = self._landing
        # which feet carry weight, by their knee servo's latest load (the health reads)
        known = True
        for i, leg in enumerate(self.robot.leg_names):
            h = self._health_latest.get(self.robot.servo(leg, "knee").id)
            known = known and h is not None
            gear.loaded[i] = h is not None and abs(h.load_fraction) > self.load_threshold
        gear.loads_known = known
        goals = gear.tick(self.clock(), self.feedback.legs_rad if fresh else None, self.attitude)
        for severity, text in gear.reports:
            self._report(severity, text)
        gear.reports.clear()
        if gear.done:
            self._landing = None
            self.terrain_hold = gear.hold_joints
            token, self._landing_token = self._landing_token, None
            if token is not None:
                self._done(token, True, gear.result.text if gear.result is not None else "")
            item, self._after_landing = self._after_landing, None
            if item is not None:
                self._apply(item)
        return goals

    def _report(self, severity: int, text: str) -> None:
        c = self.component
        if c is not None and hasattr(c, "legs_report"):
            c.legs_report(text, severity)
        else:
            log.info("%s", text)

    def _start_blend_back(self, item) -> None:
        """Leave the levelled pose for the stance (all feet moving together: the body takes the
        ground's tilt), then carry out ``item``."""
        q_from, q_to = self.terrain_hold, self.engine.standing_joints()
        need = float(np.max(np.abs(q_to - q_from) * (np.pi / 2) / self.engine.max_speed_rad_s))
        n = max(2, int(np.ceil(max(self.landing_params.level_s, need) / self.period_s)))

        def at(k: int) -> np.ndarray:
            w = 0.5 - 0.5 * np.cos(np.pi * min(1.0, (k + 1) / n))
            return q_from + (q_to - q_from) * w

        self._blend_back = (item, n, at, 0)
        self._report(6, "leaving the levelled pose for the stance (the body takes the ground's tilt)")

    def _tick_blend_back(self) -> np.ndarray:
        item, n, at, k = self._blend_back
        goals = at(k)
        if k + 1 >= n:
            self._blend_back, self.terrain_hold = None, None
            self._apply(item)
        else:
            self._blend_back = (item, n, at, k + 1)
        return goals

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
        if self._grasping is not None and self._grasping[0] == token:
            self._grasping = None
        if token == self._token:
            self._token, self._kind = None, None
        if self.component is not None:
            self.component.motion_done(token, ok, reason)

    def _reads_on(self, n: int) -> bool:
        """Tick ``n`` takes a position read (one bus read per tick: a health tick has its own)."""
        if n % self.feedback_every or self._health_tick(n):
            return False
        # a servo fault reported already: probe now and then, keep the rate
        return not (self._read_failures >= self.fault_after_ticks and n % self.fault_probe_every)

    def _grips_on(self, n: int) -> bool:
        # the grippers ride along half a health period away from the health reads; with every
        # position read while one is closing or holding (its judge needs them)
        g = self.gripper_feedback_every
        return n % g == (self.health_every // 2) % g or self.grippers_active

    def _take_feedback(self, read: Callable[[], JointFeedback]) -> bool:
        """One position read's bookkeeping; True when it gave fresh feedback."""
        try:
            self.feedback = read()
        except MorphoGearError as exc:
            self._read_failed(exc)
            return False
        self._feedback_tick = self.stats.ticks
        self._read_failures = 0
        self._good_reads += 1
        if self._fault is not None and not self._fault.startswith("hardware") \
                and self._good_reads >= self.clear_after_reads:
            self._fault = None
            if self.component is not None:
                self.component.servo_fault_cleared()
        return True

    def _read_failed(self, exc: MorphoGearError) -> None:
        # a lost status packet now and then is bus life (the driver has retried already);
        # a servo that stays silent for fault_after_ticks ticks is a fault
        self.stats.servo_errors += 1
        self._good_reads = 0
        if self._rebooting is not None:
            return          # a booting servo does not answer: not a fault while it boots
        self._read_failures += 1
        if self._read_failures >= self.fault_after_ticks:
            self._report_fault(str(exc))

    def _reboot_done(self) -> None:
        """The rebooted servo has had its boot time: its torque on again, its hardware error
        (if that was the fault) cleared, the command done."""
        token, sid, done_at = self._rebooting
        if self.clock() < done_at:
            return
        self._rebooting = None
        try:
            self.bus.torque_on(sid)
        except MorphoGearError as exc:
            self._done(token, False, f"servo {sid} did not come back after its reboot: {exc}")
            return
        leg, joint, _ = self._servo_of[sid]
        if self._fault is not None and self._fault.startswith(f"hardware error on servo {sid}:"):
            self._fault = None
            self._read_failures = self._health_failures = 0
            if self.component is not None:
                self.component.servo_fault_cleared()
        self._done(token, True, f"servo {sid} ({leg}.{joint}) rebooted, torque on")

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
        elif self._reads_on(n):
            grips = self._grips_on(n)
            fresh = self._take_feedback(lambda: self.bus.read_feedback(include_grippers=grips))
        if fresh and grips:
            self._judge_positions(sampled)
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
        if self._rebooting is not None:
            self._reboot_done()
        self._check_assist_for_gait()
        self._apply_trim()
        self._apply_correction()
        out = self.engine.tick()
        if self._routine_wait is not None:
            item, deadline = self._routine_wait
            if out.state == "standing":
                self._routine_wait = None
                self._apply(item)
            elif self.clock() > deadline or out.state != "moving":
                self._routine_wait = None
                item[3](item[1], False, f"the legs did not settle into stance ({out.state})")
        goals = out.joints_rad
        r = self._routine
        if r is not None:
            t = self.clock() - r[1]
            if t >= r[2].duration_s:            # ends on the standing pose the engine holds
                self._routine = None
                self._token, self._kind = None, None
                r[3](r[0], True, "")
            else:
                goals = r[2].joints_at(t)
                if self.component is not None:
                    self.component.progress(r[0], 0.95 * t / r[2].duration_s)
        if self._landing is not None:
            goals = self._tick_landing(fresh)
        elif self._blend_back is not None:
            goals = self._tick_blend_back()
        elif self.terrain_hold is not None:
            goals = self.terrain_hold
        self._last_goals = goals
        for i, j in enumerate(self.judges):
            self._grip_goal[i] = j.goal_rad
        step = np.clip(self._grip_goal - self._grip_cmd, -self._grip_step, self._grip_step)
        self._grip_cmd = self._grip_cmd + step
        try:
            self.bus.write_goals(goals, self._grip_cmd)
        except MorphoGearError as exc:
            self.stats.servo_errors += 1
            self._report_fault(str(exc))
        if not self.split_reads and self._health_tick(n):
            sid = self._next_health_id()
            self._health(lambda: self.bus.read_health([sid]))
        elif self.split_reads:
            self._request_next(n + 1)
        self._progress(out)
        if self._csv is not None and self.stats.ticks % self._log_every == 0:
            self._log_row(out, goals)
        for listener in self.tick_listeners:
            listener()

    def _health_tick(self, n: int) -> bool:
        # with positions every tick a health tick takes the position read's place; with
        # positions every N > 1 ticks it falls on a tick between them (offset 1), so the legs
        # keep their full feedback rate
        return n % self.health_every == (1 if self.feedback_every > 1 else 0)

    def _progress(self, out) -> None:
        c = self.component
        if c is not None:
            c.set_gait_status(out.phase, out.distance_done_m)
            if self.feedback is not None and self.stats.ticks % 20 == 0:
                c.set_joints(self.feedback.legs_rad)
        if self._token is None or self._kind == "routine":
            return
        if self._kind == "routine_abort":
            if out.state == "standing" and self._routine_abort is not None:
                (token, on_done, reason), self._routine_abort = self._routine_abort, None
                self._token, self._kind = None, None
                on_done(token, False, reason)
            return
        if out.state not in ("standing", "limb"):
            self._started = True
        if c is not None and out.distance_total_m > 0 and self._kind == "walk":
            c.progress(self._token, min(out.distance_done_m / out.distance_total_m, 0.99))
        idle = out.state == "standing" or (out.state == "limb" and self._kind == "limb")
        g = self._grasping
        if g is not None and g[0] == self._token:
            if idle and self._started and g[2] == "above":
                self._grasping = (g[0], g[1], "reach", g[3])
                try:
                    self.engine.limb(LimbCommand(g[1], g[3]))
                except Exception as exc:      # typed gait errors: the command fails with the reason
                    self._done(g[0], False, f"{GRASP_MISSED}cannot come down on the object: {exc}")
                    return
                self._started = False
            elif idle and self._started and g[2] == "reach":
                # at the target: close; the gripper's judge ends the command (_gripper_changed)
                self._grasping = (g[0], g[1], "close", g[3])
                self._gripper_changed(self.judges[g[1]].grab(self.clock()))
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
            if self._health_tick(n):
                self.bus.request_health([self._next_health_id()])
                self._requested = ("health", t, False)
            elif self._reads_on(n):
                grips = self._grips_on(n)
                self.bus.request_feedback(include_grippers=grips)
                self._requested = ("positions", t, grips)
        except MorphoGearError as exc:
            if self._health_tick(n):
                self._health_failed(exc)
            else:
                self._read_failed(exc)

    def _next_health_id(self) -> int:
        active = [i for i, j in enumerate(self.judges) if j.wants_readings]
        if active:
            # every other health read is a closing or holding gripper's load (each in turn)
            self._grip_health_turn = not self._grip_health_turn
            if self._grip_health_turn:
                self._grip_health_next = (self._grip_health_next + 1) % len(active)
                return self._grip_ids[active[self._grip_health_next]]
        sid = self._health_ids[self._health_next]
        self._health_next = (self._health_next + 1) % len(self._health_ids)
        return sid

    def _health_failed(self, exc: MorphoGearError) -> None:
        self.stats.servo_errors += 1
        if self._rebooting is not None:
            return
        self._health_failures += 1
        if self._health_failures >= self.fault_after_ticks:
            self._report_fault(str(exc))

    def _health(self, read: Callable[[], list]) -> None:
        try:
            health = read()
            self._health_failures = 0
        except MorphoGearError as exc:
            self._health_failed(exc)
            return
        for h in health:
            if h.hardware_error:
                bits = [name for b, name in HW_ERROR_NAMES.items() if h.hardware_error >> b & 1]
                self._report_fault(f"hardware error on servo {h.servo_id}: {', '.join(bits) or h.hardware_error}")
                return
        now = self.clock()
        for h in health:
            self._health_latest[h.servo_id] = h
            leg = self._grip_leg.get(h.servo_id)
            if leg is not None:
                self._gripper_changed(self.judges[leg].on_load(now, h.load_fraction))
        if self._health_next != 0:           # a whole round of the bus every 16 reads
            return
        loaded = sum(1 for i, h in self._health_latest.items()
                     if i in self._knee_ids and abs(h.load_fraction) > self.load_threshold)
        if loaded != self._loaded:
            self._loaded = loaded
            if self.component is not None:
                self.component.feet_loaded(loaded)

    def _report_fault(self, reason: str) -> None:
        if reason == self._fault:
            return
        self._fault = reason
        log.warning("servo fault: %s", reason)
        if self.component is not None:
            self.component.servo_fault(reason)

    def _log_row(self, out, goals: np.ndarray) -> None:
        fb = self.feedback
        if fb is not None:
            self._csv.row(self.clock(), out.state, fb.legs_rad, fb.grippers_rad, goals_rad=goals)

    def startup(self, tolerance_rad: float = 0.02) -> str:
        """Read where the legs are and, unless they already stand, return them to the standing
        pose leg by leg from there (never a jump from an assumed pose). Returns what it did.

        Raises:
            ServoFault: the bus cannot be read; GaitReachError: the measured pose is unsolvable.
        """
        fb = self.bus.read_feedback()
        self.feedback = fb
        self._grip_cmd = np.array(fb.grippers_rad, dtype=float)
        for j in self.judges:              # the grippers open at start-up (the feet)
            j.start_open()
        self._grip_goal = np.array([j.goal_rad for j in self.judges])
        feet = self.engine.kin.fk(np.asarray(fb.legs_rad, dtype=float))
        self.startup_offset_m = float(np.linalg.norm(feet - self.engine.standing_feet(), axis=1).max())
        if np.max(np.abs(fb.legs_rad - self.engine.standing_joints())) <= tolerance_rad:
            return "standing"
        self.engine.stand(from_joints=fb.legs_rad)
        return "returning to stance from the measured pose"

    # ---- real-time loop --------------------------------------------------------------------

    def run(self) -> None:
        """Tick at ``rate_hz`` until :meth:`stop_loop`, one absolute deadline per tick."""
        deadline = self.clock()
        while not self._stop.is_set():
            now = self.clock()
            self.stats.lateness_s.append(now - deadline)
            if len(self.stats.lateness_s) > 200_000:
                del self.stats.lateness_s[:100_000]
            try:
                self.tick()
            except Exception as exc:   # a bug must not kill the loop: report, keep the goals
                log.exception("control tick failed")
                self._report_fault(f"control loop error: {exc}")
            deadline += self.period_s
            end = self.clock()
            self.stats.duration_s.append(end - now)
            if len(self.stats.duration_s) > 200_000:
                del self.stats.duration_s[:100_000]
            now = end
            if now > deadline:
                self.stats.deadline_misses += 1
                if now - deadline > self.period_s:       # far behind: skip, don't burst
                    deadline = now
                continue
            if self.spin_s > 0.0 and deadline - now > self.spin_s:
                # sleep to just before the deadline, then spin: the OS wake-up and the wait
                # for the interpreter lock fall inside the margin instead of making the tick late
                self.sleep(deadline - now - self.spin_s)
                while self.clock() < deadline:
                    pass
            else:
                self.sleep(deadline - now)

    def start(self, rt_priority: int | None = None) -> Body:
        """Run the loop in its own thread; with ``rt_priority`` (1..99) that thread runs under
        Linux SCHED_FIFO (:mod:`foundation.rt`), so other processes (a simulator, a logger)
        cannot delay a tick's wake-up.

        Raises:
            RealTimeError: the priority is out of range or the OS refused it; the loop is not
                started (the caller asked for real time and must not silently get less).
        """
        self._stop.clear()
        self._thread = None
        self._thread = rt.start_thread(self.run, "body-200Hz", rt_priority, "the 200 Hz control loop")
        return self

    def stop_loop(self, timeout_s: float = 2.0) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout_s)
            self._thread = None

    def close(self) -> None:
        self.stop_loop()
        if self._csv is not None:
            self._csv.close()
            self._csv = None
