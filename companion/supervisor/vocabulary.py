"""The supervisor's vocabulary: its configuration, its status, the events it takes and the
actions it returns (frozen dataclasses, no logic), and the constants its guards use."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import Enum

from foundation.ardupilot import CopterMode
from foundation.protocol import (
    CalibrateRequest,
    Faults,
    GripperState,
    GroundPose,
    MavResult,
    Request,
)
from foundation.protocol import (
    SupervisorState as S,
)

MAV_CMD_COMPONENT_ARM_DISARM = 400
MAV_CMD_NAV_TAKEOFF = 22
MAV_CMD_NAV_LAND = 21
GUARDED_FLIGHT_COMMANDS = frozenset({MAV_CMD_COMPONENT_ARM_DISARM, MAV_CMD_NAV_TAKEOFF})

LANDED_UNDEFINED, LANDED_ON_GROUND, LANDED_IN_AIR, LANDED_TAKEOFF, LANDED_LANDING = 0, 1, 2, 3, 4
COPTER_MODE_LAND = int(CopterMode.LAND)

GROUND_IDLE = frozenset({S.ON_GROUND, S.ARMING, S.LANDED})
IN_AIR = frozenset({S.IN_FLIGHT, S.LANDING})
GAIT_STATES = frozenset({S.WALKING, S.ROTOR_WALKING})

# A LIMB_MOVE with a grasp whose leg reached its target but whose gripper did not take hold
# ends FAILED with a reason that begins with this (the leg is then away at the target)
GRASP_MISSED = "grasp: "
NO_GRIPPERS = (GripperState.UNKNOWN,) * 4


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
    # a held object may be carried into the air up to this declared mass (params_data/grasp.toml)
    max_payload_kg: float = 0.5
    # ... and while the hover thrust with it stays at or under this share of the rotors' full
    # thrust (ArduCopter's MOT_THST_HOVER upper bound); the robot's own mass and full thrust
    max_hover_throttle: float = 0.6875
    robot_mass_kg: float = 10.4
    full_thrust_n: float = 252.0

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
        for name in ("max_payload_kg", "robot_mass_kg", "full_thrust_n"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and v >= 0 and v == v):
                raise ValueError(f"{name} must be a number >= 0, got {v!r}")
        if not 0.0 < self.max_hover_throttle <= 1.0:
            raise ValueError(f"max_hover_throttle must be in (0, 1], got {self.max_hover_throttle!r}")

    def hover_throttle(self, payload_kg: float) -> float:
        """The rotors' share of full thrust that hovers the robot with ``payload_kg`` more."""
        if self.full_thrust_n <= 0:
            return math.inf
        return (self.robot_mass_kg + payload_kg) * 9.80665 / self.full_thrust_n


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
    payload_kg: float = 0.0            # limb: a grasp at the target of an object declared this heavy
    then_takeoff_pose: bool = False
    gait: str | None = None            # walk: the gait the executor was given
    goal: WalkGoal | None = None       # walk: a WALK_TO's target


@dataclass(frozen=True)
class SupervisorStatus:
    state: S = S.ON_GROUND
    faults: Faults = Faults.NONE
    fc: FcTelemetry | None = None
    legs_pose: Pose = Pose.STANCE
    grippers_closed: tuple[bool, bool, bool, bool] = (False, False, False, False)   # commanded
    grippers: tuple[GripperState, ...] = NO_GRIPPERS   # as the leg loop judges them from the servos
    # per gripper: the DO_GRIPPER grab awaiting the servo's verdict (its final ack), or None
    gripper_tokens: tuple[int | None, ...] = (None, None, None, None)
    payload_kg: float = 0.0        # declared mass of the object the manipulating leg holds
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


@dataclass(frozen=True)
class GripperChanged:
    """The leg loop's judgement of a gripper changed (from its servo's position and load)."""

    leg_index: int
    state: GripperState
    reason: str


@dataclass(frozen=True)
class LegsReport:
    """Something the leg loop found that the operator must hear (what a landing found)."""

    text: str
    severity: int = 6


Event = (FcUpdate | LinkChanged | ServoFault | ServoFaultCleared | FeetLoaded | MotionDone
         | CommandReceived | FlightCommand | StartupReturn | GripperChanged | LegsReport)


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
    """Move one limb's foot to ``target_body_m`` (body frame), or back to stance (None). With
    ``grasp_kg`` > 0 the target is an object's centre in the body frame as it stands: the leg
    puts its gripper's grasp centre there, closes, and ends with MotionDone ok only if the
    gripper holds (a miss: ok False, reason beginning with :data:`GRASP_MISSED`)."""

    token: int
    leg_index: int
    target_body_m: tuple[float, float, float] | None   # None: back to stance
    grasp_kg: float = 0.0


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
class RebootServo:
    """Reboot one servo (clears its latched hardware error); ends with MotionDone(token)."""

    token: int
    servo_id: int


@dataclass(frozen=True)
class ForwardToFc:
    token: int


@dataclass(frozen=True)
class CommandFc:
    command: int
    params: tuple[float, ...] = (0, 0, 0, 0, 0, 0, 0)


Action = (Ack | Report | StartGait | StartTurn | StopGait | HaltAndStand | MoveToPose
          | SetGripper | MoveLimb | SetRotorAssist | StartCalibration | RebootServo | ForwardToFc | CommandFc)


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


