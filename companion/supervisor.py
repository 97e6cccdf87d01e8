"""The supervisor: the companion's mode state machine, as pure logic.

:func:`step` takes the current :class:`SupervisorStatus` and one event (FC telemetry, a link
change, a servo fault, a finished motion, a companion command, a guarded flight command) and
returns a :class:`Decision`: the new status and the actions to carry out (start or stop the
gait, move the legs to a pose, open a gripper, forward a command to the FC, acknowledge or deny
with a reason, report). It does no I/O and keeps no hidden state, so every guard and failsafe
is tested by feeding events and reading actions.

States (numbers in :class:`foundation.protocol.SupervisorState`) along a mission::

    ON_GROUND -arm-> ARMING -liftoff-> IN_FLIGHT -descent-> LANDING -touchdown-> LANDED
        ^  |                                                                     | disarm
        |  +-- WALK/TURN --> WALKING (ROTOR_WALKING with rotor assist) ---done---+---> ON_GROUND
        |  +-- LIMB_MOVE --> GRASPING -- LIMB_MOVE p5=0 / STOP_AND_STAND --------+
        |  +-- STOP_AND_STAND p1=1 --> PREPARING_TAKEOFF -- legs in stance, grippers open
        |  +-- CALIBRATE --> CALIBRATING -- routine done, fit (and saved) / aborted ------+

Guards (each refusal is a DENIED ack whose reason the companion sends as STATUSTEXT):
no walking, turning or limb moves in the air or without FC telemetry; no walking with the
motors armed unless rotor assist is set; rotor assist is set before WALK (the executor then
switches the FC to GUIDED_NOGPS, arms and spins up before the gait starts, and spins down and
disarms after it stands: ``SetRotorAssist``), never above ``max_rotor_assist``, never with a low
battery; a failsafe on the ground cuts it (thrust 0, disarm) and stands; no
arming or takeoff with legs in a gait or a limb in manipulation, a gripper closed, the legs out
of the stance pose, a servo fault, or a low battery; no gripper action while walking (the
grippers are the feet). A new WALK or TURN while walking is handed to the gait engine, which
starts it only at its next safe hand-over point (all feet down); the old command ends
CANCELLED.

CALIBRATE (``StartCalibration``: the executor plays the body-shift routine, fits and saves, and
reports ``MotionDone`` once the legs stand again) is refused unless the robot stands idle on the
ground (FC says landed, disarmed, no gait, no limb in manipulation, no gripper closed, no fault,
legs in stance); the component adds the external-pose check the supervisor cannot see. While it
runs, walking, turning, limb moves, grippers, rotor assist, arming and takeoff are refused;
STOP_AND_STAND, a servo fault (halt), a lost FC link or a lift-off abort it: it ends FAILED and
the legs return to stance.

A restart that finds the legs out of stance (``StartupReturn``: the body brings them back from
the measured pose) refuses walking, arming and takeoff until that motion is done.

Failsafes: FC link lost on the ground -> stop the gait, stand, report; script/GCS link lost ->
``SupervisorConfig.on_gcs_loss`` ("continue" or "stand"); servo fault on the ground -> halt and
return to the safe stance leg by leg, refuse motion until cleared; low battery -> refuse
takeoff, and land (NAV_LAND to the FC) if flying.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from enum import Enum

from foundation.protocol import (
    FRAME_LOCAL_NED,
    LEG_NAMES,
    MAX_WALK_DISTANCE_M,
    PLAN_AUTO,
    WALK_TO_APPROACH_GAIT,
    WALK_TO_JOIN_M,
    WALK_TO_MAX_LEGS,
    CalibrateRequest,
    Faults,
    GripperRequest,
    GroundPose,
    LimbMoveRequest,
    MavResult,
    Request,
    RotorAssistRequest,
    StopAndStandRequest,
    TurnRequest,
    WalkRequest,
    WalkToRequest,
)
from foundation.protocol import (
    SupervisorState as S,
)

MAV_CMD_COMPONENT_ARM_DISARM = 400
MAV_CMD_NAV_TAKEOFF = 22
MAV_CMD_NAV_LAND = 21
GUARDED_FLIGHT_COMMANDS = frozenset({MAV_CMD_COMPONENT_ARM_DISARM, MAV_CMD_NAV_TAKEOFF})

LANDED_UNDEFINED, LANDED_ON_GROUND, LANDED_IN_AIR, LANDED_TAKEOFF, LANDED_LANDING = 0, 1, 2, 3, 4
COPTER_MODE_LAND = 9

GROUND_IDLE = frozenset({S.ON_GROUND, S.ARMING, S.LANDED})
IN_AIR = frozenset({S.IN_FLIGHT, S.LANDING})
GAIT_STATES = frozenset({S.WALKING, S.ROTOR_WALKING})


class Pose(Enum):
    """Where the legs are, as far as the supervisor knows."""

    STANCE = "stance"            # standing / landing-gear pose (tibias vertical)
    PRESHAPED = "preshaped"      # pre-shaped for touchdown
    GAIT = "gait"                # a gait or turn is running
    LIMB = "limb"                # one limb is away in manipulation
    MOVING = "moving"            # returning to stance after a stop or a fault


# ---------------------------------------------------------------------------------------------
# Configuration and status


@dataclass(frozen=True)
class SupervisorConfig:
    low_battery_pct: float = 25.0       # at or below: no takeoff; land if flying
    max_rotor_assist: float = 0.5       # largest weight fraction the rotors may carry
    default_rotor_assist: float = 0.4   # ROTOR_ASSIST with param1 NaN
    straight_canter_min_assist: float = 0.25   # canter_assisted walks only at or above this share
    straight_canter_when_assisted: bool = True  # WALK canter (p6 auto) with enough assist -> canter_assisted
    on_gcs_loss: str = "continue"       # "continue" or "stand"
    touchdown_feet: int = 3             # feet loaded (servo feedback) that confirm touchdown

    def __post_init__(self):
        if self.on_gcs_loss not in ("continue", "stand"):
            raise ValueError(f"on_gcs_loss must be 'continue' or 'stand', got {self.on_gcs_loss!r}")
        if not 0.0 <= self.max_rotor_assist < 1.0:
            raise ValueError(f"max_rotor_assist must be in [0, 1), got {self.max_rotor_assist!r}")
        if not 0.0 <= self.default_rotor_assist <= self.max_rotor_assist:
            raise ValueError(f"default_rotor_assist must be in [0, max_rotor_assist], got {self.default_rotor_assist!r}")
        if not 0.0 < self.straight_canter_min_assist < 1.0:
            raise ValueError(f"straight_canter_min_assist must be in (0, 1), got {self.straight_canter_min_assist!r}")
        if not 1 <= self.touchdown_feet <= 4:
            raise ValueError(f"touchdown_feet must be 1..4, got {self.touchdown_feet!r}")


@dataclass(frozen=True)
class FcTelemetry:
    """What the supervisor needs from the FC (HEARTBEAT, EXTENDED_SYS_STATE, BATTERY, ATTITUDE)."""

    armed: bool
    custom_mode: int = 0
    landed_state: int = LANDED_UNDEFINED
    battery_remaining_pct: float | None = None
    yaw_rad: float | None = None
    battery_failsafe: bool = False      # the FC says so (BATTERY_STATUS charge state LOW or worse)


@dataclass(frozen=True)
class WalkGoal:
    """A WALK_TO's target: the walk runs in legs (each a gait plan) until the ground estimate
    is within ``accept_m`` of it, at most ``WALK_TO_MAX_LEGS``."""

    north_m: float
    east_m: float
    accept_m: float
    origin: tuple[float, float]        # where the line to the target starts (NED)
    speed_fraction: float = 1.0
    leg: int = 1
    leg_start: tuple[float, float] = (0.0, 0.0)   # the estimate where this leg began (NED)
    leg_planned_m: float = 0.0                     # the distance this leg's plan walks


# WALK_TO learns how far a plan really takes the body (the estimate's progress along a leg over
# the plan's distance: slip, and the stance feet's creep) and plans the next legs by it, so
# fewer legs are needed for what is left. Learned from legs of at least STRIDE_LEARN_MIN_M (a
# shorter one is mostly its start and stop transitions), applied to legs as long, kept within
# STRIDE_RATIO_RANGE; each leg moves the estimate half way to what it saw.
STRIDE_LEARN_MIN_M = 0.15
STRIDE_RATIO_RANGE = (0.8, 1.25)


@dataclass(frozen=True)
class Motion:
    """The motion the executor is carrying out; it reports ``MotionDone(token)`` at its end."""

    token: int
    kind: str                    # walk | turn | stop | pose | limb | limb_return | halt | startup | calibrate
    command_token: int | None = None   # the companion command awaiting its final ack, if any
    then_takeoff_pose: bool = False
    gait: str | None = None            # walk: the gait the executor was given
    goal: WalkGoal | None = None       # walk: a WALK_TO's target


@dataclass(frozen=True)
class SupervisorStatus:
    state: S = S.ON_GROUND
    faults: Faults = Faults.NONE
    fc: FcTelemetry | None = None
    legs_pose: Pose = Pose.STANCE
    grippers_closed: tuple[bool, bool, bool, bool] = (False, False, False, False)
    rotor_assist: float = 0.0
    manip_leg: int | None = None
    manip_away: bool = False
    motion: Motion | None = None
    landing_commanded: bool = False
    next_internal_token: int = -1
    walk_to_end: tuple[float, float] | None = None   # the target the last WALK_TO reached (NED)
    stride_ratio: float = 1.0      # WALK_TO: the body's progress per metre of plan (learned)
    config: SupervisorConfig = field(default_factory=SupervisorConfig)


# ---------------------------------------------------------------------------------------------
# Events


@dataclass(frozen=True)
class FcUpdate:
    telemetry: FcTelemetry


@dataclass(frozen=True)
class LinkChanged:
    link: str        # "fc" or "gcs" (any script or ground station endpoint)
    up: bool


@dataclass(frozen=True)
class ServoFault:
    reason: str


@dataclass(frozen=True)
class ServoFaultCleared:
    pass


@dataclass(frozen=True)
class FeetLoaded:
    count: int       # feet whose servo load says they carry weight


@dataclass(frozen=True)
class MotionDone:
    token: int
    ok: bool = True
    reason: str = ""
    pose: GroundPose | None = None     # the ground estimate as it ended (the component adds it)


@dataclass(frozen=True)
class StartupReturn:
    """At start-up the body found the legs out of stance and brings them back from the measured
    pose (a restart mid-walk): nothing may walk, arm or take off until that motion is done."""


@dataclass(frozen=True)
class CommandReceived:
    token: int
    request: Request


@dataclass(frozen=True)
class FlightCommand:
    """A command addressed to the FC that the supervisor must allow first (arm, takeoff)."""

    token: int
    command: int
    params: tuple[float, ...]


Event = (FcUpdate | LinkChanged | ServoFault | ServoFaultCleared | FeetLoaded | MotionDone
         | CommandReceived | FlightCommand | StartupReturn)


# ---------------------------------------------------------------------------------------------
# Actions


@dataclass(frozen=True)
class Ack:
    token: int
    result: MavResult
    reason: str = ""
    progress: int = 0


@dataclass(frozen=True)
class Report:
    text: str
    severity: int = 6            # MAV_SEVERITY: 2 critical, 4 warning, 5 notice, 6 info


@dataclass(frozen=True)
class StartGait:
    token: int
    gait: str
    direction_rad: float         # body frame
    distance_m: float
    speed_fraction: float
    rotor_assist: float = 0.0    # share of the weight the rotors carry during this walk
    # a WALK_TO leg: the line to keep (start, target), NED; None: the walk's own line
    line_ne: tuple[tuple[float, float], tuple[float, float]] | None = None


@dataclass(frozen=True)
class StartTurn:
    token: int
    yaw_rad: float
    speed_fraction: float


@dataclass(frozen=True)
class StopGait:
    """Finish at the next safe hand-over point and stand; report MotionDone(token)."""

    token: int


@dataclass(frozen=True)
class HaltAndStand:
    """Freeze the joints, then return to stance leg by leg from the measured pose."""

    token: int


@dataclass(frozen=True)
class MoveToPose:
    token: int | None            # None: no MotionDone expected
    pose: Pose


@dataclass(frozen=True)
class SetGripper:
    leg_index: int
    grab: bool


@dataclass(frozen=True)
class MoveLimb:
    token: int
    leg_index: int
    target_body_m: tuple[float, float, float] | None   # None: back to stance


@dataclass(frozen=True)
class SetRotorAssist:
    """Rotors to carry ``weight_fraction`` of the weight (0 = spin down and disarm).

    The executor spins up before it starts a gait that follows this action (GUIDED_NOGPS, arm,
    ramp), and spins down after; ``cut`` (failsafe) drops the thrust to 0 and disarms at once.
    """

    weight_fraction: float       # 0 = off
    cut: bool = False


@dataclass(frozen=True)
class StartCalibration:
    """Play the calibration routine, fit, save if asked; report MotionDone(token) standing."""

    token: int
    request: CalibrateRequest


@dataclass(frozen=True)
class ForwardToFc:
    token: int


@dataclass(frozen=True)
class CommandFc:
    command: int
    params: tuple[float, ...] = (0, 0, 0, 0, 0, 0, 0)


Action = (Ack | Report | StartGait | StartTurn | StopGait | HaltAndStand | MoveToPose
          | SetGripper | MoveLimb | SetRotorAssist | StartCalibration | ForwardToFc | CommandFc)


@dataclass(frozen=True)
class Decision:
    status: SupervisorStatus
    actions: tuple[Action, ...] = ()

    @property
    def denied(self) -> Ack | None:
        for a in self.actions:
            if isinstance(a, Ack) and a.result == MavResult.DENIED:
                return a
        return None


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
    if isinstance(event, StartupReturn):
        tok, s = _new_token(s)
        return Decision(replace(s, legs_pose=Pose.MOVING, motion=Motion(tok, "startup")),
                        (MoveToPose(tok, Pose.STANCE),
                         Report("start-up: legs out of stance, returning from the measured pose", 4)))
    raise TypeError(f"not a supervisor event: {event!r}")


def _deny(s: SupervisorStatus, token: int, reason: str) -> Decision:
    """Refuse; the companion sends the reason as STATUSTEXT with the DENIED ack."""
    return Decision(s, (Ack(token, MavResult.DENIED, reason),))


def _ground_state(s: SupervisorStatus) -> S:
    return S.ARMING if s.fc is not None and s.fc.armed else S.ON_GROUND


def _new_token(s: SupervisorStatus) -> tuple[int, SupervisorStatus]:
    return s.next_internal_token, replace(s, next_internal_token=s.next_internal_token - 1)


def _cancel_active(s: SupervisorStatus, result: MavResult, reason: str) -> tuple[Action, ...]:
    m = s.motion
    if m is not None and m.command_token is not None:
        return (Ack(m.command_token, result, reason),)
    return ()


def _starting_up(s: SupervisorStatus) -> bool:
    return s.motion is not None and s.motion.kind == "startup"


def _motion_guard(s: SupervisorStatus, what: str) -> str | None:
    """Why a ground motion (walk, turn, limb move) may not start now, or None."""
    if _starting_up(s):
        return f"{what} refused: legs returning to stance after start-up"
    if s.faults & Faults.SERVO_FAULT:
        return f"{what} refused: servo fault (clear it first)"
    if s.faults & Faults.FC_LINK_LOST:
        return f"{what} refused: FC link lost, cannot confirm the robot is on the ground"
    if s.fc is None:
        return f"{what} refused: no FC telemetry yet"
    if s.state in IN_AIR or s.fc.landed_state in (LANDED_IN_AIR, LANDED_TAKEOFF, LANDED_LANDING):
        return f"{what} refused: in the air"
    if s.state == S.PREPARING_TAKEOFF:
        return f"{what} refused: preparing takeoff"
    return None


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
    raise TypeError(f"not a companion request: {req!r}")


def _calibrate(s: SupervisorStatus, token: int, req: CalibrateRequest) -> Decision:
    reason = _motion_guard(s, "calibration")
    if reason is None and s.state == S.CALIBRATING:
        reason = "calibration refused: already calibrating"
    if reason is None and s.state in GAIT_STATES:
        reason = "calibration refused: walking (STOP_AND_STAND first)"
    if reason is None and s.state == S.GRASPING:
        reason = f"calibration refused: leg {s.manip_leg + 1} is in manipulation (LIMB_MOVE with param5=0 first)"
    if reason is None and s.fc.landed_state != LANDED_ON_GROUND:
        reason = "calibration refused: the FC does not say landed (on four feet on the ground)"
    if reason is None and s.fc.armed:
        reason = "calibration refused: motors armed (disarm first)"
    if reason is None and s.faults & Faults.BATTERY_LOW:
        reason = ("calibration refused: battery low (a sagging supply weakens the servos the fit "
                  "relies on, and the routine must not end on a flat pack; charge first)")
    if reason is None and any(s.grippers_closed):
        closed = [i + 1 for i, c in enumerate(s.grippers_closed) if c]
        reason = f"calibration refused: gripper {closed} closed (the feet must stand on the ground)"
    if reason is None and (s.motion is not None or s.legs_pose != Pose.STANCE):
        reason = "calibration refused: the legs are not standing still in stance (wait for the motion to end)"
    if reason is None and req.pose_problem:
        reason = f"calibration refused: {req.pose_problem}"
    if reason is not None:
        return _deny(s, token, reason)
    text = (f"calibration: body-shift routine on four feet ({req.move_s:g} s moves, {req.hold_s:g} s holds), "
            + ("saving the result to calibration.toml" if req.save else "dry run, nothing saved"))
    return Decision(replace(s, state=S.CALIBRATING, legs_pose=Pose.GAIT,
                            motion=Motion(token, "calibrate", token)),
                    (Ack(token, MavResult.IN_PROGRESS), StartCalibration(token, req), Report(text)))


def _fmt_ne(ne: tuple[float, float]) -> str:
    return f"({ne[0]:.2f}, {ne[1]:.2f})"


def _walk_to(s: SupervisorStatus, token: int, req: WalkToRequest) -> Decision:
    """WALK_TO: the first leg is a local-frame WALK toward the target from the estimate's pose,
    keeping the line from the last WALK_TO's target when the body is near it (a path)."""
    reason = _motion_guard(s, "walk_to")
    p = req.pose
    if reason is None and p is None:
        reason = f"walk_to refused: {req.pose_problem or 'no ground-pose estimate'}"
    if reason is not None:
        return _deny(s, token, reason)
    target = (req.north_m, req.east_m)
    dn, de = req.north_m - p.north_m, req.east_m - p.east_m
    dist = math.hypot(dn, de)
    planned = _planned_distance(s, dist)
    if max(dist, planned) > MAX_WALK_DISTANCE_M:
        return _deny(s, token, f"walk_to refused: the target is {dist:.1f} m away (at most {MAX_WALK_DISTANCE_M:g} m)")
    if dist <= req.accept_m and s.state not in GAIT_STATES:
        d = _walk_or_turn(s, token, WalkRequest(max(dist, 1e-3), 0.0, req.gait, req.speed_fraction))
        if d.denied is not None:      # the same refusals as a walk (armed, gripper closed, ...)
            return d
        return Decision(replace(s, walk_to_end=target),
                        (Ack(token, MavResult.ACCEPTED),
                         Report(f"walk_to {_fmt_ne(target)}: already there ({dist * 100:.1f} cm, "
                                f"acceptance {req.accept_m * 100:.0f} cm)")))
    last = s.walk_to_end
    joined = last is not None and math.hypot(last[0] - p.north_m, last[1] - p.east_m) <= WALK_TO_JOIN_M
    origin = last if joined else (p.north_m, p.east_m)
    if math.hypot(target[0] - origin[0], target[1] - origin[1]) < 1e-3:
        origin = (p.north_m, p.east_m)
    walk = WalkRequest(max(planned, 1e-3), math.atan2(de, dn), req.gait, req.speed_fraction, FRAME_LOCAL_NED, req.plan)
    goal = WalkGoal(req.north_m, req.east_m, req.accept_m, origin, req.speed_fraction,
                    leg_start=(p.north_m, p.east_m), leg_planned_m=walk.distance_m)
    d = _walk_or_turn(s, token, walk, line_ne=(origin, target), goal=goal)
    if d.denied is not None:
        return d
    text = (f"walk_to {_fmt_ne(target)}: {dist:.2f} m from {_fmt_ne((p.north_m, p.east_m))}"
            + (f" on the path from {_fmt_ne(origin)}" if joined else "")
            + (f" ({planned:.2f} m planned: the body has made {s.stride_ratio:.2f} of the plan)"
               if planned != dist else ""))
    return Decision(d.status, (*d.actions, Report(text)))


def _planned_distance(s: SupervisorStatus, dist: float) -> float:
    """The plan's distance for a leg that must move the body ``dist`` (the learned ratio)."""
    return dist / s.stride_ratio if dist >= STRIDE_LEARN_MIN_M else dist


def _learn_stride(s: SupervisorStatus, g: WalkGoal, p: GroundPose) -> SupervisorStatus:
    if g.leg_planned_m < STRIDE_LEARN_MIN_M:
        return s
    ln, le = g.north_m - g.leg_start[0], g.east_m - g.leg_start[1]
    norm = math.hypot(ln, le)
    if norm < 1e-6:
        return s
    along = ((p.north_m - g.leg_start[0]) * ln + (p.east_m - g.leg_start[1]) * le) / norm
    seen = along / g.leg_planned_m
    lo, hi = STRIDE_RATIO_RANGE
    if not lo / 1.5 < seen < hi * 1.5:      # a leg cut short or thrown: nothing to learn from it
        return s
    return replace(s, stride_ratio=min(hi, max(lo, 0.5 * (s.stride_ratio + seen))))


def _walk_to_leg_done(s: SupervisorStatus, m: Motion, ev: MotionDone) -> Decision:
    """A WALK_TO leg stood: done within the acceptance radius, else one more leg, or FAILED."""
    g = m.goal
    target = (g.north_m, g.east_m)
    p = ev.pose
    if p is not None:
        s = _learn_stride(s, g, p)
        dn, de = g.north_m - p.north_m, g.east_m - p.east_m
        left = math.hypot(dn, de)
        if left <= g.accept_m:
            sigma = f", estimate +-{p.sigma_m * 100:.1f} cm" if math.isfinite(p.sigma_m) else ""
            end = (Ack(m.command_token, MavResult.ACCEPTED),
                   Report(f"walk_to done: {left * 100:.1f} cm from {_fmt_ne(target)} after "
                          f"{g.leg} leg{'s' if g.leg > 1 else ''}{sigma}"))
            s = replace(s, walk_to_end=target)
        elif g.leg < WALK_TO_MAX_LEGS:
            direction = math.remainder(math.atan2(de, dn) - p.yaw_rad, 2 * math.pi)
            line = ((p.north_m, p.east_m), target)
            planned = _planned_distance(s, left)
            goal = replace(g, leg=g.leg + 1, leg_start=(p.north_m, p.east_m), leg_planned_m=planned)
            return Decision(replace(s, motion=replace(m, gait=WALK_TO_APPROACH_GAIT, goal=goal)),
                            (StartGait(m.token, WALK_TO_APPROACH_GAIT, direction, planned, g.speed_fraction,
                                       rotor_assist=s.rotor_assist, line_ne=line),
                             Report(f"walk_to {_fmt_ne(target)}: {left * 100:.1f} cm to go from "
                                    f"{_fmt_ne((p.north_m, p.east_m))}, leg {g.leg + 1} of at most "
                                    f"{WALK_TO_MAX_LEGS}")))
        else:
            reason = (f"{left * 100:.1f} cm from {_fmt_ne(target)} after {g.leg} legs "
                      f"(acceptance {g.accept_m * 100:.0f} cm)")
            end = (Ack(m.command_token, MavResult.FAILED, reason), Report(f"walk_to failed: {reason}", 4))
    else:
        reason = "no ground-pose estimate as the walk ended: cannot tell where the target is"
        end = (Ack(m.command_token, MavResult.FAILED, reason), Report(f"walk_to failed: {reason}", 4))
    spin_down = (SetRotorAssist(0.0),) if s.state == S.ROTOR_WALKING else ()   # the legs stand
    return Decision(replace(s, motion=None, legs_pose=Pose.STANCE, state=_ground_state(s)), (*spin_down, *end))


def _walk_or_turn(s: SupervisorStatus, token: int, req: WalkRequest | TurnRequest,
                  line_ne=None, goal: WalkGoal | None = None) -> Decision:
    walk = isinstance(req, WalkRequest)
    what = "walk" if walk else "turn"
    reason = _motion_guard(s, what)
    if reason is None and s.state == S.CALIBRATING:
        reason = f"{what} refused: calibrating (STOP_AND_STAND aborts it)"
    if reason is None and s.state == S.GRASPING:
        reason = (f"{what} refused: leg {s.manip_leg + 1} is in manipulation "
                  "(LIMB_MOVE with param5=0 first)")
    if reason is None and any(s.grippers_closed):
        closed = [i + 1 for i, c in enumerate(s.grippers_closed) if c]
        reason = f"{what} refused: gripper {closed} closed (the grippers are the feet)"
    if reason is None and s.rotor_assist > 0 and s.faults & Faults.BATTERY_LOW:
        reason = f"{what} refused: battery low (no rotor assist; disable it to walk on the legs alone)"
    if reason is None and s.fc.armed and s.rotor_assist == 0:
        reason = f"{what} refused: motors armed without rotor assist (disarm, or set ROTOR_ASSIST)"
    direction = 0.0
    if reason is None and walk:
        direction = req.direction_rad
        if req.frame == FRAME_LOCAL_NED:
            if s.fc.yaw_rad is None:
                reason = "walk refused: local frame needs the heading (no ATTITUDE yet)"
            else:
                direction = math.remainder(req.direction_rad - s.fc.yaw_rad, 2 * math.pi)
    gait = req.gait if walk else None
    need = s.config.straight_canter_min_assist
    if reason is None and walk and gait == "canter_assisted" and s.rotor_assist < need:
        reason = (f"walk canter_assisted refused: its straight body leaves the two-foot support line, "
                  f"so the rotors must carry at least {need:.2f} of the weight (rotor assist is "
                  f"{s.rotor_assist:.2f}; ROTOR_ASSIST first)")
    if (reason is None and walk and gait == "canter" and req.plan == PLAN_AUTO
            and s.config.straight_canter_when_assisted and s.rotor_assist >= need):
        gait = "canter_assisted"        # the rotors hold the body: no need to zig-zag
    if reason is not None:
        return _deny(s, token, reason)
    actions: list[Action] = list(_cancel_active(s, MavResult.CANCELLED, f"superseded by a new {what}"))
    if walk:
        actions.append(StartGait(token, gait, direction, req.distance_m, req.speed_fraction,
                                 rotor_assist=s.rotor_assist, line_ne=line_ne))
        text = (f"walk {gait} {req.distance_m:.2f} m at {math.degrees(direction):.0f} deg body")
        if gait != req.gait:
            text += " (straight-body canter: the rotors hold it level)"
    else:
        actions.append(StartTurn(token, req.yaw_rad, req.speed_fraction))
        text = f"turn {math.degrees(req.yaw_rad):.0f} deg"
    if s.state in GAIT_STATES:
        text += " (after the safe hand-over)"
    state = S.ROTOR_WALKING if s.rotor_assist > 0 else S.WALKING
    if state == S.ROTOR_WALKING and s.state != S.ROTOR_WALKING:
        # the hand-over: the executor arms and spins up first, the gait starts once spun up
        actions.insert(0, SetRotorAssist(s.rotor_assist))
        text += f", rotors carrying {s.rotor_assist:.2f} of the weight"
    actions.insert(0, Ack(token, MavResult.IN_PROGRESS))
    actions.append(Report(text))
    return Decision(replace(s, state=state, legs_pose=Pose.GAIT,
                            motion=Motion(token, "walk" if walk else "turn", token, gait=gait, goal=goal)),
                    tuple(actions))


def _stop_and_stand(s: SupervisorStatus, token: int, req: StopAndStandRequest) -> Decision:
    if s.state in IN_AIR:
        return _deny(s, token, "stop and stand refused: in the air (legs stay in landing-gear pose)")
    if s.faults & Faults.SERVO_FAULT:
        return _deny(s, token, "stop and stand refused: servo fault (already holding safe stance)")
    if req.takeoff_pose and s.faults & Faults.BATTERY_LOW:
        return _deny(s, token, "prepare takeoff refused: battery low")
    if s.motion is not None and s.motion.kind in ("stop", "pose", "halt", "limb_return", "startup"):
        # already on its way to stance: answer when that ends
        acts = (*_cancel_active(s, MavResult.CANCELLED, "replaced by a new STOP_AND_STAND"),
                Ack(token, MavResult.IN_PROGRESS))
        takeoff = req.takeoff_pose or s.motion.then_takeoff_pose
        return Decision(replace(s, motion=replace(s.motion, command_token=token,
                                                  then_takeoff_pose=takeoff)), acts)
    motion = Motion(token, "stop", token, then_takeoff_pose=req.takeoff_pose)
    if s.state == S.CALIBRATING:
        acts = (*_cancel_active(s, MavResult.FAILED, "calibration aborted by STOP_AND_STAND, nothing written"),
                Ack(token, MavResult.IN_PROGRESS), StopGait(token),
                Report("calibration aborted: returning to stance", 4))
        return Decision(replace(s, state=_ground_state(s), motion=motion, legs_pose=Pose.MOVING), acts)
    if s.state in GAIT_STATES:
        acts = (*_cancel_active(s, MavResult.CANCELLED, "stopped by STOP_AND_STAND"),
                Ack(token, MavResult.IN_PROGRESS), StopGait(token), Report("stopping: stand"))
        return Decision(replace(s, motion=motion), acts)
    if s.state == S.GRASPING:
        acts = (*_cancel_active(s, MavResult.CANCELLED, "stopped by STOP_AND_STAND"),
                Ack(token, MavResult.IN_PROGRESS), MoveLimb(token, s.manip_leg, None),
                Report(f"returning leg {s.manip_leg + 1} to stance"))
        return Decision(replace(s, motion=motion), acts)
    if req.takeoff_pose:
        return _prepare_takeoff(s, token, token)
    if s.legs_pose == Pose.STANCE:
        return Decision(s, (Ack(token, MavResult.ACCEPTED), Report("standing")))
    acts = (Ack(token, MavResult.IN_PROGRESS), MoveToPose(token, Pose.STANCE))
    return Decision(replace(s, motion=Motion(token, "pose", token)), acts)


def _prepare_takeoff(s: SupervisorStatus, token: int, command_token: int | None) -> Decision:
    acts: list[Action] = [Ack(command_token, MavResult.IN_PROGRESS)] if command_token is not None else []
    acts += [SetGripper(i, False) for i, c in enumerate(s.grippers_closed) if c]
    acts += [MoveToPose(token, Pose.STANCE), Report("preparing takeoff: stance, grippers open")]
    return Decision(replace(s, state=S.PREPARING_TAKEOFF, legs_pose=Pose.MOVING,
                            grippers_closed=(False, False, False, False),
                            motion=Motion(token, "pose", command_token)), tuple(acts))


def _rotor_assist(s: SupervisorStatus, token: int, req: RotorAssistRequest) -> Decision:
    frac = req.weight_fraction if req.weight_fraction is not None else s.config.default_rotor_assist
    frac = frac if req.enabled else 0.0
    if s.state in IN_AIR:
        return _deny(s, token, "rotor assist refused: in the air")
    if s.state == S.CALIBRATING:
        return _deny(s, token, "rotor assist refused: calibrating")
    if frac > s.config.max_rotor_assist:
        return _deny(s, token, f"rotor assist {frac:.2f} above the limit {s.config.max_rotor_assist:.2f}")
    if frac > 0 and s.faults & Faults.BATTERY_LOW:
        return _deny(s, token, "rotor assist refused: battery low")
    if frac > 0 and s.state == S.WALKING:
        return _deny(s, token, "rotor assist refused: already walking on the legs alone "
                               "(set it before WALK: the rotors spin up before the gait starts)")
    need = s.config.straight_canter_min_assist
    if (s.state == S.ROTOR_WALKING and s.motion is not None and s.motion.gait == "canter_assisted"
            and frac < need):
        return _deny(s, token, f"rotor assist {frac:.2f} refused: the straight-body canter is walking "
                               f"and needs at least {need:.2f} of the weight (STOP_AND_STAND first)")
    state = s.state
    acts: list[Action] = [Ack(token, MavResult.ACCEPTED)]
    if s.state == S.ROTOR_WALKING:        # a running assist: ramp to the new fraction, or down
        state = S.ROTOR_WALKING if frac > 0 else S.WALKING
        acts.append(SetRotorAssist(frac))
    if frac > 0:
        text = f"rotor assist {frac:.2f} of weight" + ("" if s.state in GAIT_STATES else " (from the next walk)")
    else:
        text = "rotor assist off"
    acts.append(Report(text))
    return Decision(replace(s, rotor_assist=frac, state=state), tuple(acts))


def _limb_move(s: SupervisorStatus, token: int, req: LimbMoveRequest) -> Decision:
    leg = req.leg_index
    if req.target_body_m is None:
        if s.state == S.GRASPING and s.manip_leg == leg:
            acts = (*_cancel_active(s, MavResult.CANCELLED, "limb returned to stance"),
                    Ack(token, MavResult.IN_PROGRESS), MoveLimb(token, leg, None))
            return Decision(replace(s, motion=Motion(token, "limb_return", token)), acts)
        if s.state == S.GRASPING:
            return _deny(s, token, f"leg {leg + 1} is not in manipulation (leg {s.manip_leg + 1} is)")
        return Decision(s, (Ack(token, MavResult.ACCEPTED), Report(f"leg {leg + 1} already in stance")))
    reason = _motion_guard(s, "limb move")
    if reason is None and s.state == S.CALIBRATING:
        reason = "limb move refused: calibrating (STOP_AND_STAND aborts it)"
    if reason is None and s.state in GAIT_STATES:
        reason = "limb move refused: walking (STOP_AND_STAND first)"
    if reason is None and s.state == S.GRASPING and s.manip_leg != leg:
        reason = f"limb move refused: leg {s.manip_leg + 1} is already in manipulation"
    if reason is None and s.fc.armed:
        reason = "limb move refused: motors armed"
    if reason is not None:
        return _deny(s, token, reason)
    x, y, z = req.target_body_m
    acts = (*_cancel_active(s, MavResult.CANCELLED, "superseded by a new limb move"),
            Ack(token, MavResult.IN_PROGRESS), MoveLimb(token, leg, req.target_body_m),
            Report(f"leg {leg + 1} ({LEG_NAMES[leg]}) to ({x:.3f}, {y:.3f}, {z:.3f}) m body"))
    return Decision(replace(s, state=S.GRASPING, manip_leg=leg, legs_pose=Pose.LIMB,
                            motion=Motion(token, "limb", token)), acts)


def _gripper(s: SupervisorStatus, token: int, req: GripperRequest) -> Decision:
    if s.state in GAIT_STATES:
        return _deny(s, token, "gripper refused: walking (the grippers are the feet)")
    if s.state == S.CALIBRATING:
        return _deny(s, token, "gripper refused: calibrating (the grippers are the feet)")
    if s.state == S.PREPARING_TAKEOFF and req.grab:
        return _deny(s, token, "gripper grab refused: preparing takeoff")
    if s.faults & Faults.SERVO_FAULT:
        return _deny(s, token, "gripper refused: servo fault")
    closed = list(s.grippers_closed)
    closed[req.leg_index] = req.grab
    text = f"gripper {req.leg_index + 1} {'grab' if req.grab else 'release'}"
    return Decision(replace(s, grippers_closed=tuple(closed)),
                    (Ack(token, MavResult.ACCEPTED), SetGripper(req.leg_index, req.grab), Report(text)))


def _flight_command(s: SupervisorStatus, ev: FlightCommand) -> Decision:
    arming = ev.command == MAV_CMD_COMPONENT_ARM_DISARM and ev.params[0] == 1.0
    takeoff = ev.command == MAV_CMD_NAV_TAKEOFF
    if not (arming or takeoff):               # disarm and everything else: straight through
        return Decision(s, (ForwardToFc(ev.token),))
    what = "arm" if arming else "takeoff"
    reason = None
    if s.state in GAIT_STATES and not (arming and s.rotor_assist > 0 and s.state == S.ROTOR_WALKING):
        reason = f"{what} refused: legs in a gait (STOP_AND_STAND with param1=1 first)"
    elif s.state == S.GRASPING:
        reason = f"{what} refused: leg {s.manip_leg + 1} is in manipulation"
    elif s.state == S.CALIBRATING:
        reason = f"{what} refused: calibrating (STOP_AND_STAND aborts it)"
    elif s.state == S.PREPARING_TAKEOFF:
        reason = f"{what} refused: still preparing takeoff"
    elif _starting_up(s):
        reason = f"{what} refused: legs returning to stance after start-up"
    elif s.faults & Faults.SERVO_FAULT:
        reason = f"{what} refused: servo fault"
    elif s.faults & Faults.BATTERY_LOW:
        pct = s.fc.battery_remaining_pct if s.fc else None
        fs = " (FC battery failsafe)" if s.fc is not None and s.fc.battery_failsafe else ""
        reason = (f"{what} refused: battery low ({pct:.0f}%){fs}" if pct is not None
                  else f"{what} refused: battery low{fs}")
    elif s.state in GROUND_IDLE and any(s.grippers_closed):
        closed = [i + 1 for i, c in enumerate(s.grippers_closed) if c]
        reason = f"{what} refused: gripper {closed} closed on the ground (release it first)"
    elif takeoff and s.state in GROUND_IDLE and s.legs_pose != Pose.STANCE:
        reason = "takeoff refused: legs not in the stance pose (STOP_AND_STAND with param1=1)"
    if reason is not None:
        return _deny(s, ev.token, reason)
    return Decision(s, (ForwardToFc(ev.token),))


def _fc_update(s: SupervisorStatus, fc: FcTelemetry) -> Decision:
    acts: list[Action] = []
    faults = s.faults
    pct = fc.battery_remaining_pct
    # the FC's own battery failsafe counts too: a voltage sag shows there before the remaining
    # capacity (integrated current) reaches the companion's threshold
    low = (pct is not None and pct <= s.config.low_battery_pct) or fc.battery_failsafe
    pct_text = f"{pct:.0f}%" if pct is not None else "unknown %"
    why = f"FC battery failsafe, {pct_text}" if fc.battery_failsafe else pct_text
    if low and not faults & Faults.BATTERY_LOW:
        faults |= Faults.BATTERY_LOW
        acts.append(Report(f"battery low ({why}): no takeoff", 4))
    elif not low and faults & Faults.BATTERY_LOW:
        faults &= ~Faults.BATTERY_LOW
        acts.append(Report("battery ok", 5))
    newly_low = low and not s.faults & Faults.BATTERY_LOW
    s = replace(s, fc=fc, faults=faults)
    if low and s.state == S.ROTOR_WALKING:
        s, more = _failsafe_stop(s, f"battery low ({why})", halt=False)
        acts += [*more, Report("battery low: rotor assist cut, gait stopped, standing", 2)]
    elif newly_low and s.state == S.CALIBRATING:
        s, more = _failsafe_stop(s, f"battery low ({why}): calibration aborted, nothing written", halt=False)
        acts += [*more, Report("battery low: calibration aborted, returning to stance", 2)]
    elif newly_low and s.state == S.WALKING:
        # on the legs alone: stop at the next safe point and stand (once, when it turns low;
        # a new WALK is the operator's call, e.g. to walk to where the pack can be changed)
        s, more = _failsafe_stop(s, f"battery low ({why})", halt=False)
        acts += [*more, Report("battery low: gait stopped, standing", 2)]
    for _ in range(4):          # settle: one telemetry change may pass several states
        before = s.state
        s, more = _fc_transition(s, fc)
        acts += more
        if s.state == before:
            break
        acts.append(Report(f"state {s.state.name}"))   # every state passed, not only the last
    if low and s.state in IN_AIR and not s.landing_commanded and fc.custom_mode != COPTER_MODE_LAND:
        s = replace(s, landing_commanded=True)
        acts += [CommandFc(MAV_CMD_NAV_LAND), Report("battery low in flight: landing", 2)]
    if s.state not in IN_AIR and s.landing_commanded:
        s = replace(s, landing_commanded=False)
    return Decision(s, tuple(acts))


def _fc_transition(s: SupervisorStatus, fc: FcTelemetry) -> tuple[SupervisorStatus, list[Action]]:
    acts: list[Action] = []
    in_air = fc.landed_state in (LANDED_IN_AIR, LANDED_TAKEOFF)
    state = s.state

    if state in (S.ON_GROUND, S.ARMING, S.LANDED, S.PREPARING_TAKEOFF) and in_air:
        s = replace(s, state=S.IN_FLIGHT, legs_pose=Pose.STANCE)
        acts.append(Report("in flight"))
    elif state in (S.WALKING, S.ROTOR_WALKING, S.GRASPING, S.CALIBRATING) and in_air:
        acts += [*_cancel_active(s, MavResult.FAILED, "lifted off"), MoveToPose(None, Pose.STANCE),
                 Report("lifted off while on the legs: gait stopped, landing-gear pose", 2)]
        s = replace(s, state=S.IN_FLIGHT, legs_pose=Pose.STANCE, motion=None, manip_leg=None)
    elif state == S.IN_FLIGHT and (fc.landed_state == LANDED_LANDING or fc.custom_mode == COPTER_MODE_LAND):
        s = replace(s, state=S.LANDING, legs_pose=Pose.PRESHAPED)
        acts += [MoveToPose(None, Pose.PRESHAPED), Report("landing: legs pre-shaped")]
    elif state in IN_AIR and fc.landed_state == LANDED_ON_GROUND:
        d = _touchdown(s, "touchdown")
        s, acts = d.status, acts + list(d.actions)
    elif state == S.ON_GROUND and fc.armed:
        s = replace(s, state=S.ARMING)
        acts.append(Report("armed"))
    elif state in (S.ARMING, S.LANDED) and not fc.armed:
        s = replace(s, state=S.ON_GROUND)
        acts.append(Report("disarmed: on ground"))
    return s, acts


def _touchdown(s: SupervisorStatus, text: str) -> Decision:
    # the legs go from the pre-shape to stance under load; no completion is awaited
    return Decision(replace(s, state=S.LANDED, legs_pose=Pose.STANCE),
                    (MoveToPose(None, Pose.STANCE), Report(text)))


def _failsafe_stop(s: SupervisorStatus, why: str, halt: bool) -> tuple[SupervisorStatus, list[Action]]:
    """On the ground: stop what the legs do and return to stance. Cancels the active command;
    a running rotor assist is cut (thrust 0, disarm) at once."""
    acts: list[Action] = list(_cancel_active(s, MavResult.FAILED, why))
    if acts and s.motion is not None:
        # the command got its final ack: the motion may go on, but nothing more is owed for it
        s = replace(s, motion=replace(s.motion, command_token=None))
    if s.state == S.ROTOR_WALKING:
        acts.insert(0, SetRotorAssist(0.0, cut=True))
        s = replace(s, state=S.WALKING)
    if s.state in GAIT_STATES or s.state in (S.GRASPING, S.PREPARING_TAKEOFF, S.CALIBRATING) or halt:
        tok, s = _new_token(s)
        acts.append(HaltAndStand(tok) if halt else StopGait(tok))
        s = replace(s, motion=Motion(tok, "halt" if halt else "stop"))
        if s.state in (S.GRASPING, S.PREPARING_TAKEOFF, S.CALIBRATING):
            s = replace(s, state=_ground_state(s), manip_leg=None, legs_pose=Pose.MOVING)
    return s, acts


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
            # the grasp mode refuses before moving: the leg is where it was
            back = s.manip_away
            return Decision(replace(s, motion=None, state=S.GRASPING if back else _ground_state(s),
                                    manip_leg=s.manip_leg if back else None,
                                    legs_pose=Pose.LIMB if back else Pose.STANCE), tuple(acts))
        return Decision(replace(s, motion=None, state=_ground_state(s), legs_pose=Pose.MOVING,
                                manip_leg=None), tuple(acts))
    if m.kind == "walk" and m.goal is not None:
        return _walk_to_leg_done(s, m, ev)
    if m.kind == "limb":
        acts.append(Ack(m.command_token, MavResult.ACCEPTED))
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
