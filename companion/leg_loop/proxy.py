"""The supervisor side's body: the leg loop as the rest of the companion sees it.

:class:`BodyProxy` offers the parts of :class:`companion.leg_loop.body.Body` the component, the
estimator, line keeping and the calibration use (``execute``, ``request_trim``,
``request_correction``, ``play_routine``, ``abort_routine``, ``routine_clock``, ``feedback``,
``engine``, ``walk_line``, ``joint_listeners``, ``stats``) and turns them into messages to the
leg loop (:class:`companion.leg_loop.host.LoopHost`), wherever that runs; what comes back
becomes the component's callbacks (motion done, faults, loaded feet, progress), the
estimator's joint samples and the latest tick's state. Rotor assist and CALIBRATE's bookkeeping
stay on this side: ``SetRotorAssist`` goes to the assist controller, ``StartCalibration`` to
the calibrator, and what the body needs of them travels as :class:`.messages.AssistState`.
A gripper's new state and what a landing found become the supervisor's events
(:class:`companion.supervisor.GripperChanged`, :class:`companion.supervisor.LegsReport`, through
the component's ``leg_event``); the FC's ATTITUDE (roll, pitch) goes to the leg loop, which a
landing levels by; each gripper's state is published as NAMED_VALUE_FLOAT ``mg_grip1..4``.

:meth:`pump` hands over what arrived (the lockstep runner calls it every period; on the robot a
reader thread does, :meth:`start_reader`). :meth:`watch` (a router timer) sends the heartbeat,
the assist's state when it changed, and reports a leg loop that stopped ticking as a servo
fault (once), and its return.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable

from companion.leg_loop.body import BodyError
from companion.supervisor import (
    GripperChanged,
    LegsReport,
    SetGripper,
    SetRotorAssist,
    StartCalibration,
    StartGait,
)
from foundation.params import GaitParams, RobotParams
from foundation.protocol import GripperState
from modes.walk.engine import GaitEngine

from . import messages as M
from .channel import ChannelClosed

log = logging.getLogger(__name__)

SILENT_AFTER_S = 1.0            # no tick for this long (s): the leg loop has stopped
ATTITUDE_PERIOD_S = 0.05        # the FC's roll and pitch go to the leg loop at most this often (20 Hz)
NV_GRIPPER = "mg_grip"          # + leg number: the gripper's GripperState, a NAMED_VALUE_FLOAT each
# the measured joints are given out only this fresh (s): a read that failed leaves no old angles
# standing in for new ones (positions come every other tick, 10 ms; a few lost reads are fine)
FEEDBACK_MAX_AGE_S = 0.1


class EngineView:
    """The gait engine as the supervisor side sees it: its geometry (a local engine of the same
    params answers) and, from the leg loop's latest tick, its state."""

    def __init__(self, robot: RobotParams, gait: GaitParams, min_assist_fraction: float | None):
        self._local = GaitEngine(robot, gait, min_assist_fraction=min_assist_fraction)
        self.kin = self._local.kin
        self.max_lateral_m = self._local.max_lateral_m
        self.max_heading_rad = self._local.max_heading_rad
        self.max_trim_lateral_m = getattr(self._local, "max_trim_lateral_m", None)
        self.max_trim_yaw_rad = getattr(self._local, "max_trim_yaw_rad", None)
        self.tick: M.Tick | None = None

    def standing_feet(self):
        return self._local.standing_feet()

    def standing_joints(self):
        return self._local.standing_joints()

    @property
    def status(self):
        return self.tick.engine if self.tick is not None else self._local.status

    @property
    def state(self) -> str:
        return self.status.state

    @property
    def trim_status(self):
        return self.tick.trim if self.tick is not None else self._local.trim_status

    @property
    def walk_direction_rad(self) -> float | None:
        return self.tick.walk_direction_rad if self.tick is not None else None

    @property
    def limb_leg(self) -> int | None:
        return self.tick.limb_leg if self.tick is not None else None

    @property
    def is_standing(self) -> bool:
        return self.state == "standing"


class BodyProxy:
    """See the module doc.

    Args:
        robot, gait: the params the leg loop runs on (its geometry, for the supervisor side).
        channel: this side's end.
        clock: the supervisor side's clock.
        min_assist_fraction: as the body's (the straight-body canter's minimum share).
    """

    def __init__(self, robot: RobotParams, gait: GaitParams, channel, *,
                 clock: Callable[[], float] = time.monotonic, min_assist_fraction: float | None = None):
        self.robot, self.channel, self.clock = robot, channel, clock
        self.engine = EngineView(robot, gait, min_assist_fraction)
        self.component = None
        self.assist = None              # the rotor-assist controller (supervisor side), or None
        self.calibrator = None          # the onboard calibration (supervisor side), or None
        self.joint_listeners: list[Callable] = []
        self.walk_line = None           # the running WALK_TO leg's line, from its StartGait
        self._feedback = None
        self.routine_clock: tuple[int, float] | None = None
        self.stats = M.LoopCounters()      # the leg loop's counters as its last tick reported them
        self.health: dict = {}          # servo id -> its latest ServoHealth (voltage, temperature, load)
        self.startup_note = ""
        self.startup_offset_m = 0.0
        self.started: M.Started | None = None
        self.last_tick_s: float | None = None
        self._routine_done: dict[int, Callable] = {}
        self._assist_sent: M.AssistState | None = None
        self._silent = False
        self._reader: threading.Thread | None = None
        self._closing = False
        self.on_silent: Callable[[str], None] | None = None   # the process supervisor's hook (restart)
        self._attitude_sent_s = -1e9

    @property
    def feedback(self):
        """The latest measured joints (a JointFeedback), or None when they are older than
        :data:`FEEDBACK_MAX_AGE_S` (the bus has not answered lately)."""
        fb = self._feedback
        if fb is None or self.clock() - fb.time_s > FEEDBACK_MAX_AGE_S:
            return None
        return fb

    def attach(self, component) -> BodyProxy:
        """Report to ``component`` (a :class:`companion.component.CompanionComponent`), take the
        FC's attitude from its FC messages, publish the grippers' states in its telemetry."""
        self.component = component
        component.executor = self
        if hasattr(component, "fc_listeners"):
            component.fc_listeners.append(self.on_fc_message)
        if hasattr(component, "telemetry_sources"):
            component.telemetry_sources.append(self.gripper_values)
        return self

    def on_fc_message(self, msg) -> None:
        """The FC's ATTITUDE: roll and pitch to the leg loop (at most every ATTITUDE_PERIOD_S)."""
        if msg.get_type() != "ATTITUDE":
            return
        now = self.clock()
        if now - self._attitude_sent_s < ATTITUDE_PERIOD_S:
            return
        self._attitude_sent_s = now
        self._send(M.Attitude(float(msg.roll), float(msg.pitch)))

    def gripper_values(self) -> list[tuple[str, float]]:
        """``mg_grip<leg>``: each gripper's state (GripperState number) as the supervisor has it."""
        c = self.component
        states = getattr(getattr(getattr(c, "supervisor", None), "status", None), "grippers", None)
        if states is None:
            return []
        return [(f"{NV_GRIPPER}{i + 1}", float(int(st))) for i, st in enumerate(states)]

    # ---- start-up ------------------------------------------------------------------------

    def wait_started(self, timeout_s: float, step: Callable[[], None] | None = None) -> M.Started:
        """Wait for the leg loop's start-up report (``step`` runs the other side in lockstep).

        Raises:
            ServoFault (or the error the leg loop reported), TimeoutError.
        """
        deadline = time.monotonic() + timeout_s
        while self.started is None:
            if step is not None:
                step()
            self.pump(timeout_s=0.05 if step is None else 0.0)
            if self.started is None and time.monotonic() > deadline:
                raise TimeoutError(f"the leg loop did not report its start-up within {timeout_s:g} s")
        return self.started

    # ---- the executor (the component's thread) ---------------------------------------------

    def execute(self, action) -> None:
        """Hand an action to the leg loop, or to the supervisor side's assist / calibration.

        Raises:
            BodyError: no gripper of that number; rotor assist or calibration not wired here.
        """
        if isinstance(action, SetRotorAssist):
            if self.assist is None:
                if action.weight_fraction > 0.0:
                    raise BodyError("rotor assist is not wired to a flight controller in this body")
                return
            self.assist.set(action.weight_fraction, cut=action.cut)
            self.sync_assist()              # before any walk that follows it
            return
        if isinstance(action, StartCalibration):
            if self.calibrator is None:
                raise BodyError("calibration is not wired to the estimator in this body")
            self.calibrator.start(action)
            return
        if isinstance(action, SetGripper) and not 0 <= action.leg_index < 4:
            raise BodyError(f"no gripper {action.leg_index + 1}")
        if isinstance(action, StartGait):
            self.walk_line = action.line_ne      # the line keeper's line for a WALK_TO leg
        self._send(M.Execute(action))

    def request_trim(self, total_lateral_m: float, total_yaw_rad: float) -> None:
        self._send(M.Trim(float(total_lateral_m), float(total_yaw_rad)))

    def request_correction(self, lateral_m: float, heading_rad: float) -> None:
        self._send(M.Correct(float(lateral_m), float(heading_rad)))

    def play_routine(self, token: int, plan, on_done: Callable[[int, bool, str], None]) -> None:
        self._routine_done[token] = on_done
        self._send(M.PlayRoutine(token, plan))

    def abort_routine(self, token: int, reason: str) -> None:
        self._send(M.AbortRoutine(token, reason))

    def _send(self, msg) -> None:
        try:
            self.channel.send(msg)
        except ChannelClosed as exc:
            log.warning("leg loop channel closed: %s", exc)

    # ---- the assist's state, the heartbeat, the watchdog (router timer) --------------------

    def sync_assist(self) -> None:
        a = self.assist
        st = M.AssistState() if a is None else M.AssistState(engaged=a.engaged, ready=a.ready(),
                                                              failure=a.failure, target=a.target)
        if st != self._assist_sent:
            self._assist_sent = st
            self._send(st)

    def watch(self) -> None:
        """Heartbeat to the leg loop, assist state, and the leg loop's own silence."""
        self._send(M.Heartbeat())
        self.sync_assist()
        now = self.clock()
        if self.started is None or self.last_tick_s is None:
            return
        if not self._silent and now - self.last_tick_s > SILENT_AFTER_S:
            self._silent = True
            why = f"leg loop not responding (no tick for {now - self.last_tick_s:.1f} s)"
            log.warning(why)
            if self.component is not None:
                self.component.servo_fault(why)
            if self.on_silent is not None:
                self.on_silent(why)

    # ---- what comes back -----------------------------------------------------------------

    def pump(self, timeout_s: float = 0.0) -> int:
        """Hand over every message that has arrived (waiting up to ``timeout_s`` for the first)."""
        n = 0
        while True:
            try:
                msg = self.channel.receive(timeout_s if n == 0 else 0.0)
            except ChannelClosed:
                return n
            if msg is None:
                return n
            self.take(msg)
            n += 1

    def take(self, msg) -> None:
        c = self.component
        if isinstance(msg, M.Tick):
            self.engine.tick = msg
            self.last_tick_s = self.clock()
            if msg.feedback is not None:
                self._feedback = msg.feedback
            self.routine_clock = msg.routine_clock
            self.stats = msg.counters
            for h in msg.health:
                self.health[h.servo_id] = h
            for sample in msg.joint_samples:
                for listener in self.joint_listeners:
                    listener(*sample)
            if c is not None:
                e = msg.engine
                c.set_gait_status(e.phase, e.distance_done_m)
                if msg.feedback is not None and msg.counters.ticks % 20 < 2:
                    c.set_joints(msg.feedback.legs_rad)
                if msg.progress is not None:
                    c.progress(*msg.progress)
            if self._silent:
                self._silent = False
                log.info("leg loop ticking again")
                if c is not None:
                    c.servo_fault_cleared()
        elif isinstance(msg, M.Done):
            if c is not None:
                c.motion_done(msg.token, msg.ok, msg.reason)
        elif isinstance(msg, M.RoutineDone):
            done = self._routine_done.pop(msg.token, None)
            if done is not None:
                done(msg.token, msg.ok, msg.reason)
        elif isinstance(msg, M.Fault):
            if c is not None:
                c.servo_fault(msg.reason)
        elif isinstance(msg, M.FaultCleared):
            if c is not None:
                c.servo_fault_cleared()
        elif isinstance(msg, M.FeetLoaded):
            if c is not None:
                c.feet_loaded(msg.count)
        elif isinstance(msg, M.GripperChanged):
            if c is not None:
                c.leg_event(GripperChanged(msg.leg_index, GripperState(msg.state), msg.reason))
        elif isinstance(msg, M.LegsReport):
            if c is not None:
                c.leg_event(LegsReport(msg.text, msg.severity))
        elif isinstance(msg, M.Started):
            self.started = msg
            self.startup_note, self.startup_offset_m = msg.note, msg.offset_m
            if c is not None and msg.holding:
                # a leg loop started again (its process had ended) found the legs out of stance
                # and holds them there: the supervisor sends them back and guards the return
                c.startup_return()
        elif isinstance(msg, M.StartFailed):
            self.started_error = msg
            raise _start_error(msg)
        else:
            log.warning("leg loop sent %r", msg)

    # ---- real time ---------------------------------------------------------------------------

    def start_reader(self) -> BodyProxy:
        """Real time: a thread hands over what arrives (the component's callbacks are
        thread-safe; the estimator's joint queue too)."""
        def read():
            while not self._closing:
                try:
                    self.pump(timeout_s=0.1)
                except Exception:       # a message that fails must not end the reading
                    log.exception("leg loop message failed")
        self._reader = threading.Thread(target=read, name="leg-loop-reader", daemon=True)
        self._reader.start()
        return self

    def close(self) -> None:
        self._closing = True
        self._send(M.Stop())
        if self._reader is not None:
            self._reader.join(1.0)


def _start_error(msg: M.StartFailed) -> Exception:
    """The leg loop's start-up error, as the same kind of error here (one clear line)."""
    from companion.servo.faults import ServoFault
    from foundation.errors import MorphoGearError
    from foundation.rt import RealTimeError

    if msg.servo is not None:
        return ServoFault(*msg.servo)
    if msg.kind == "RealTimeError":
        return RealTimeError(msg.message)
    return MorphoGearError(f"leg loop start-up failed: {msg.kind}: {msg.message}")
