"""The supervisor's transition function :func:`step` and its holder :class:`Supervisor`."""

from __future__ import annotations

from dataclasses import replace

from foundation.protocol import (
    CalibrateRequest,
    Faults,
    GripperRequest,
    LimbMoveRequest,
    MavResult,
    Request,
    RotorAssistRequest,
    ServoRebootRequest,
    StopAndStandRequest,
    TurnRequest,
    WalkRequest,
    WalkToRequest,
)
from foundation.protocol import (
    SupervisorState as S,
)

from .common import (
    _failsafe_stop,
    _ground_state,
    _new_token,
)
from .flight import (
    _fc_update,
    _flight_command,
    _touchdown,
)
from .grasp import gripper_changed
from .ground import (
    _calibrate,
    _gripper,
    _limb_move,
    _prepare_takeoff,
    _rotor_assist,
    _servo_reboot,
    _stop_and_stand,
    _walk_or_turn,
    _walk_to,
    _walk_to_leg_done,
)
from .vocabulary import (
    GRASP_MISSED,
    IN_AIR,
    Ack,
    Action,
    CommandReceived,
    Decision,
    Event,
    FcUpdate,
    FeetLoaded,
    FlightCommand,
    GripperChanged,
    LegsReport,
    LinkChanged,
    Motion,
    MotionDone,
    MoveToPose,
    Pose,
    Report,
    ServoFault,
    ServoFaultCleared,
    SetRotorAssist,
    StartupReturn,
    SupervisorConfig,
    SupervisorStatus,
)

# ---------------------------------------------------------------------------------------------
# The transition function


def step(s: SupervisorStatus, event: Event) -> Decision:
    """One transition: status and event in, new status and actions out. Never raises for a
    well-typed event; refusals are DENIED acks with a reason.

    Raises:
        TypeError: ``event`` is not one of the event types.
    """
    if isinstance(event, CommandReceived):
        return _command(s, event.token, event.request)
    if isinstance(event, FlightCommand):
        return _flight_command(s, event)
    if isinstance(event, FcUpdate):
        return _fc_update(s, event.telemetry)
    if isinstance(event, LinkChanged):
        return _link(s, event)
    if isinstance(event, ServoFault):
        return _servo_fault(s, event.reason)
    if isinstance(event, ServoFaultCleared):
        if not s.faults & Faults.SERVO_FAULT:
            return Decision(s)
        return Decision(replace(s, faults=s.faults & ~Faults.SERVO_FAULT),
                        (Report("servo fault cleared", 5),))
    if isinstance(event, FeetLoaded):
        if s.state == S.LANDING and event.count >= s.config.touchdown_feet:
            return _touchdown(s, f"touchdown: {event.count} feet loaded")
        return Decision(s)
    if isinstance(event, MotionDone):
        return _motion_done(s, event)
    if isinstance(event, GripperChanged):
        return gripper_changed(s, event)
    if isinstance(event, LegsReport):
        return Decision(s, (Report(event.text, event.severity),))
    if isinstance(event, StartupReturn):
        tok, s = _new_token(s)
        return Decision(replace(s, legs_pose=Pose.MOVING, motion=Motion(tok, "startup")),
                        (MoveToPose(tok, Pose.STANCE),
                         Report("start-up: legs out of stance, returning from the measured pose", 4)))
    raise TypeError(f"not a supervisor event: {event!r}")



def _command(s: SupervisorStatus, token: int, req: Request) -> Decision:
    if isinstance(req, (WalkRequest, TurnRequest)):
        return _walk_or_turn(s, token, req)
    if isinstance(req, WalkToRequest):
        return _walk_to(s, token, req)
    if isinstance(req, StopAndStandRequest):
        return _stop_and_stand(s, token, req)
    if isinstance(req, RotorAssistRequest):
        return _rotor_assist(s, token, req)
    if isinstance(req, LimbMoveRequest):
        return _limb_move(s, token, req)
    if isinstance(req, GripperRequest):
        return _gripper(s, token, req)
    if isinstance(req, CalibrateRequest):
        return _calibrate(s, token, req)
    if isinstance(req, ServoRebootRequest):
        return _servo_reboot(s, token, req)
    raise TypeError(f"not a companion request: {req!r}")




def _link(s: SupervisorStatus, ev: LinkChanged) -> Decision:
    flag = Faults.FC_LINK_LOST if ev.link == "fc" else Faults.GCS_LINK_LOST
    if ev.up:
        if not s.faults & flag:
            return Decision(s)
        return Decision(replace(s, faults=s.faults & ~flag), (Report(f"{ev.link} link back", 5),))
    if s.faults & flag:
        return Decision(s)
    s = replace(s, faults=s.faults | flag)
    if ev.link == "fc":
        if s.state in IN_AIR:
            return Decision(s, (Report("FC link lost in flight", 2),))
        s, acts = _failsafe_stop(s, "FC link lost", halt=False)
        return Decision(s, (*acts, Report("FC link lost: gait stopped, holding stance", 2)))
    if s.config.on_gcs_loss == "stand" and s.state not in IN_AIR:
        s, acts = _failsafe_stop(s, "GCS link lost", halt=False)
        return Decision(s, (*acts, Report("GCS link lost: gait stopped, holding stance", 2)))
    return Decision(s, (Report("GCS link lost: continuing", 4),))


def _servo_fault(s: SupervisorStatus, reason: str) -> Decision:
    first = not s.faults & Faults.SERVO_FAULT
    s = replace(s, faults=s.faults | Faults.SERVO_FAULT)
    if s.state in IN_AIR:
        return Decision(s, (Report(f"servo fault in flight: {reason}", 2),))
    if not first and (s.motion is None or s.motion.kind == "halt"):
        return Decision(s, (Report(f"servo fault: {reason}", 2),))
    s, acts = _failsafe_stop(s, f"servo fault: {reason}", halt=True)
    s = replace(s, state=_ground_state(s), legs_pose=Pose.MOVING, manip_leg=None)
    return Decision(s, (*acts, Report(f"servo fault: {reason}; safe stance", 2)))


def _motion_done(s: SupervisorStatus, ev: MotionDone) -> Decision:
    m = s.motion
    if m is None or m.token != ev.token:
        return Decision(s)          # a superseded or cancelled motion finishing: nothing owed
    acts: list[Action] = []
    if m.kind == "reboot":
        # a reboot changes no state: the legs stay where they are, the fault clears by itself
        if ev.ok:
            acts += [Ack(m.command_token, MavResult.ACCEPTED), Report(f"servo reboot done: {ev.reason}")]
        else:
            acts += [Ack(m.command_token, MavResult.FAILED, ev.reason), Report(f"servo reboot failed: {ev.reason}", 4)]
        return Decision(replace(s, motion=None), tuple(acts))
    if m.kind == "calibrate":
        # the executor reports only once the legs stand again, fit (and file) done or not
        if ev.ok:
            acts += [Ack(m.command_token, MavResult.ACCEPTED), Report("calibration done: standing")]
        else:
            acts += [Ack(m.command_token, MavResult.FAILED, ev.reason),
                     Report(f"calibration failed: {ev.reason}", 4)]
        return Decision(replace(s, motion=None, state=_ground_state(s), legs_pose=Pose.STANCE), tuple(acts))
    if not ev.ok:
        if s.state == S.ROTOR_WALKING:
            acts.append(SetRotorAssist(0.0))    # the walk did not happen or stopped: spin down
        if m.command_token is not None:
            acts.append(Ack(m.command_token, MavResult.FAILED, ev.reason))
        acts.append(Report(f"{m.kind} failed: {ev.reason}", 4))
        if m.kind == "limb":
            # the grasp mode refuses before moving: the leg is where it was; a grasp that
            # reached its target but did not take hold leaves the leg there, its gripper open
            back = s.manip_away or ev.reason.startswith(GRASP_MISSED)
            closed = s.grippers_closed
            if m.payload_kg > 0 and s.manip_leg is not None:
                closed = tuple(c and i != s.manip_leg for i, c in enumerate(closed))
            return Decision(replace(s, motion=None, state=S.GRASPING if back else _ground_state(s),
                                    manip_leg=s.manip_leg if back else None, manip_away=back,
                                    grippers_closed=closed,
                                    legs_pose=Pose.LIMB if back else Pose.STANCE), tuple(acts))
        return Decision(replace(s, motion=None, state=_ground_state(s), legs_pose=Pose.MOVING,
                                manip_leg=None), tuple(acts))
    if m.kind == "walk" and m.goal is not None:
        return _walk_to_leg_done(s, m, ev)
    if m.kind == "limb":
        acts.append(Ack(m.command_token, MavResult.ACCEPTED))
        if m.payload_kg > 0 and s.manip_leg is not None:
            leg = s.manip_leg
            closed = tuple(c or i == leg for i, c in enumerate(s.grippers_closed))
            acts.append(Report(f"leg {leg + 1} grasped its object ({m.payload_kg:.2f} kg declared): {ev.reason}"))
            return Decision(replace(s, motion=None, manip_away=True, grippers_closed=closed,
                                    payload_kg=m.payload_kg), tuple(acts))
        acts.append(Report(f"leg {s.manip_leg + 1} at target"))
        return Decision(replace(s, motion=None, manip_away=True), tuple(acts))
    # walk, turn, stop, pose, limb_return, halt: the legs are now in stance
    if s.state == S.ROTOR_WALKING:
        acts.append(SetRotorAssist(0.0))        # the gait stands: spin down, then disarm
    s = replace(s, motion=None, legs_pose=Pose.STANCE, manip_leg=None, manip_away=False)
    if m.then_takeoff_pose:
        d = _prepare_takeoff(replace(s, state=_ground_state(s)), m.token, None)
        return Decision(replace(d.status, motion=replace(d.status.motion, command_token=m.command_token)),
                        (*acts, *d.actions))
    if m.command_token is not None:
        acts.append(Ack(m.command_token, MavResult.ACCEPTED))
    done = {"walk": "walk done", "turn": "turn done", "stop": "stopped: standing",
            "pose": "ready for takeoff" if s.state == S.PREPARING_TAKEOFF else "standing",
            "limb_return": "leg back in stance", "halt": "safe stance reached",
            "startup": "safe stance reached after start-up"}[m.kind]
    acts.append(Report(done))
    return Decision(replace(s, state=_ground_state(s) if s.state not in IN_AIR else s.state),
                    tuple(acts))


class Supervisor:
    """A holder for :class:`SupervisorStatus` around :func:`step` (for the companion's loop)."""

    def __init__(self, config: SupervisorConfig | None = None):
        self.status = SupervisorStatus(config=config or SupervisorConfig())

    @property
    def state(self) -> S:
        return self.status.state

    def handle(self, event: Event) -> tuple[Action, ...]:
        decision = step(self.status, event)
        self.status = decision.status
        return decision.actions
