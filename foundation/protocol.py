"""The companion's command protocol: what a MAVLink sender can ask of component 1/191.

This module is the single definition that the companion (decoding, :mod:`companion.component`)
and mission scripts (encoding, :mod:`morphogear.client`) share. docs/protocol.md
documents the same table for people.

Commands are ``COMMAND_LONG`` (or ``COMMAND_INT``) addressed to target 1/191. Their ids are the
project's MAVLink dialect's (``foundation/dialect/morphogear.xml``, ``MAV_CMD_MORPHOGEAR_*``, a
range of 61000-61099 no definition in mavlink/mavlink uses; docs/dialect.md says why):

=====  ===============  ==================================================================
id     name             params
=====  ===============  ==================================================================
61000  WALK             p1 distance_m (>0), p2 direction_deg, p3 gait (0 trot, 1 canter,
                        2 gallop, 3 canter_assisted: the canter's legs with a straight body,
                        only with rotor assist), p4 speed fraction (0/NaN = 1.0), p5 frame
                        (0/NaN body, 1 local NED: direction is a NED bearing), p6 canter plan
                        (0/NaN auto: a canter with enough rotor assist walks canter_assisted;
                        1 keep the gait as asked)
61001  STOP_AND_STAND   p1 0 = stand in place, 1 = prepare takeoff (stance, grippers open)
61002  TURN             p1 yaw_deg (positive clockwise from above), p2 speed fraction
61003  ROTOR_ASSIST     p1 weight fraction carried by the rotors (NaN: the default of
                        params_data/assist.toml), p2 enable (0/1); applies from the next WALK
61004  LIMB_MOVE        p1 leg 1..4, p2 x_m, p3 y_m, p4 z_m (body frame FRD, foot target),
                        p5 0 = return the leg to stance (p2..p4 ignored), 1 = move,
                        p6 grasp (0/NaN: none): > 0 is the declared mass (kg) of an object
                        the centre of whose top face p2..p4 give (body frame as the robot
                        stands): the leg puts its gripper on it and closes; ACCEPTED once the
                        gripper holds, FAILED if it closed on nothing (the leg stays at the
                        target, the gripper open again)
61005  CALIBRATE        hip-yaw zero calibration on four feet (the body-shift routine of
                        companion.calibration.ROUTINE_POSES, then the fit): p1 save (0 dry
                        run: fit and report only, 1 write the params folder's calibration.toml
                        with a timestamped backup; applied at the next start), p2 hold time s
                        per pose (0/NaN: 0.8), p3 move time s per pose (0/NaN: 1.2), p4 largest
                        accepted standard error deg (0/NaN: 0.5). Needs the robot standing on
                        the ground, disarmed, grippers open, no fault, and a fresh external pose
                        (mocap/vision); the result goes out as STATUSTEXT lines "calibration:"
61006  WALK_TO          walk to a point on the ground: p1 north_m, p2 east_m (local NED: the
                        FC's LOCAL_POSITION_NED frame, which the ground estimate shares), p3 gait
                        as WALK, p4 speed fraction, p5 acceptance radius m (0/NaN: 0.05; 0.01..1),
                        p6 canter plan as WALK. Walks the straight line from where the last
                        WALK_TO ended (if the body is within 0.25 m of it: a path's corners stay
                        on the path) or from the body, keeps the line on the estimate, then
                        walks on (at most 3 legs in all, the later ones trotting) until the estimate is within the
                        acceptance radius; FAILED with the distance left if not. Needs a ground
                        estimate (the FC says landed)
61007  SERVO_REBOOT     p1 servo id: reboot that servo (it clears a latched hardware error; its
                        torque comes back on after the boot), refused while a motion runs or
                        that servo's leg carries weight: its knee loaded, or the body resting on
                        the other knees and this leg not the one handed to manipulation
                        (allowed in the air, for that leg, or for a gripper)
211    DO_GRIPPER       p1 gripper instance 1..4 (= leg), p2 action 0 release, 1 grab
=====  ===============  ==================================================================

The ids of the release before the dialect (31010-31017: :data:`LEGACY_COMMANDS`) are still
accepted for one release: decoded as the new ones, acknowledged under the id they came with, and
reported once per id and session by a STATUSTEXT naming the new id (the component counts them).

Legs are numbered in params order: 1 right_front, 2 right_hind, 3 left_hind, 4 left_front.

MAVSDK's gripper plugin sends ``DO_GRIPPER`` to target component 0 (all components of system
1, checked against MAVSDK 4.1): the router intercepts it before it reaches the FC and the
companion answers it as 1/191, which MAVSDK accepts for a component-0 command.

Motion commands (WALK, WALK_TO, STOP_AND_STAND, TURN, LIMB_MOVE, CALIBRATE) follow MAVLink's long-running command
protocol: ``IN_PROGRESS`` acks with a progress percentage (at least every 0.5 s, which keeps
MAVSDK waiting), then one final ``ACCEPTED`` (done), ``FAILED`` (aborted, with a STATUSTEXT
reason) or ``CANCELLED`` (superseded or stopped). ROTOR_ASSIST is answered at once, DO_GRIPPER
when the gripper's servo shows the result (holding, or closed on nothing). Bad parameters get ``DENIED``, unknown ids ``UNSUPPORTED``; each refusal comes with a
STATUSTEXT giving the reason.

Size: a little over 600 lines: the ids, every command's decoder with its bounds, and the
status message, which the component, the client helpers and the dialect share.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import IntEnum, IntFlag

from foundation.errors import MorphoGearError

COMPANION_SYSID = 1
COMPANION_COMPID = 191

# the dialect's MAV_CMD_MORPHOGEAR_* (foundation/dialect/morphogear.xml; a test holds the two equal)
CMD_WALK = 61000
CMD_STOP_AND_STAND = 61001
CMD_TURN = 61002
CMD_ROTOR_ASSIST = 61003
CMD_LIMB_MOVE = 61004
CMD_CALIBRATE = 61005
CMD_WALK_TO = 61006
CMD_SERVO_REBOOT = 61007
CMD_DO_GRIPPER = 211      # MAV_CMD_DO_GRIPPER
DIALECT_COMMANDS = (CMD_WALK, CMD_STOP_AND_STAND, CMD_TURN, CMD_ROTOR_ASSIST, CMD_LIMB_MOVE,
                    CMD_CALIBRATE, CMD_WALK_TO, CMD_SERVO_REBOOT)
# deprecated: the ids before the dialect (31010-31014 are common.xml's MAV_CMD_USER_1..5, 31015-31017
# lay in common.xml's own range); accepted for one release, old id -> new id
LEGACY_COMMANDS = {31010 + i: cmd for i, cmd in enumerate(DIALECT_COMMANDS)}
COMPANION_COMMANDS = (*DIALECT_COMMANDS, CMD_DO_GRIPPER, *LEGACY_COMMANDS)
_NAMES = {CMD_WALK: "WALK", CMD_STOP_AND_STAND: "STOP_AND_STAND", CMD_TURN: "TURN",
          CMD_ROTOR_ASSIST: "ROTOR_ASSIST", CMD_LIMB_MOVE: "LIMB_MOVE",
          CMD_CALIBRATE: "CALIBRATE", CMD_WALK_TO: "WALK_TO", CMD_SERVO_REBOOT: "SERVO_REBOOT",
          CMD_DO_GRIPPER: "DO_GRIPPER"}
COMMAND_NAMES = {**_NAMES, **{old: _NAMES[new] for old, new in LEGACY_COMMANDS.items()}}
_LONG = (CMD_WALK, CMD_STOP_AND_STAND, CMD_TURN, CMD_LIMB_MOVE, CMD_CALIBRATE, CMD_WALK_TO, CMD_SERVO_REBOOT)
LONG_RUNNING = frozenset(_LONG) | frozenset(old for old, new in LEGACY_COMMANDS.items() if new in _LONG)


def canonical_command(command: int) -> int:
    """The dialect's id of ``command`` (a deprecated id maps to its new one; others unchanged)."""
    return LEGACY_COMMANDS.get(command, command)
CALIBRATION_TEXT = "calibration: "   # prefix of the STATUSTEXT lines that carry CALIBRATE's result
# ends CALIBRATE's FAILED reason when the data, not the robot, was at fault (too noisy a fit, too
# few still holds): the same routine again may do (``morphogear calibrate --robot --retries``)
CALIBRATION_RETRYABLE = "(noisy data: a repeat may do)"

GAITS = ("trot", "canter", "gallop", "canter_assisted")
PLAN_AUTO = 0           # WALK p6: a canter with enough rotor assist walks canter_assisted
PLAN_AS_ASKED = 1       # WALK p6: walk the gait asked for
FRAME_BODY = 0
FRAME_LOCAL_NED = 1
LEG_NAMES = ("right_front", "right_hind", "left_hind", "left_front")

MAX_WALK_DISTANCE_M = 50.0
WALK_TO_ACCEPT_M = 0.05          # WALK_TO's default acceptance radius
WALK_TO_ACCEPT_RANGE_M = (0.01, 1.0)
WALK_TO_JOIN_M = 0.25            # a WALK_TO starts from the last one's target within this of it
WALK_TO_MAX_LEGS = 3             # the walk, then at most two short ones for what is left
# the short legs for what is left walk the trot, whatever the first leg's gait: the steadiest
# for a step or less (live, a one-cycle canter of 8 cm ended 2.5 cm *behind* where it began:
# its start and stop transitions on two feet outweigh so short a step)
WALK_TO_APPROACH_GAIT = "trot"

# refusals of a ground motion that pass by themselves (the reason's ending; the supervisor
# words them so): a servo fault the leg loop clears once feedback is back, the legs still
# returning to stance after start-up. A client may wait for the status and ask again.
REFUSAL_SERVO_FAULT = "servo fault (clear it first)"
REFUSAL_SERVO_FAULT_HOLDING = "servo fault (already holding safe stance)"   # a STOP_AND_STAND's
REFUSAL_STARTING_UP = "legs returning to stance after start-up"
PASSING_REFUSALS = (REFUSAL_SERVO_FAULT, REFUSAL_SERVO_FAULT_HOLDING, REFUSAL_STARTING_UP)

MAX_SPEED_FRACTION = 2.0
MAX_LIMB_REACH_M = 1.0       # coarse box check here; the grasp mode checks real reachability
PROGRESS_PERIOD_S = 0.5      # IN_PROGRESS keep-alive period (MAVSDK waits ~1.5 s per update)
DUPLICATE_WINDOW_S = 1.6     # MAVSDK retries 3 x 0.5 s: an identical latest command within this re-acks
# A long-running command's final ack can be lost too: MAVSDK then waits 3 x 0.5 s after the last
# IN_PROGRESS it heard and resends three times, 0.5 s apart, so its retries arrive up to ~2.5 s
# (plus the link's delay) after the final ack, and a mission's own retry after MAVSDK gave up
# about 3 s after. Within this long after its final ack, an identical command that is still the
# sender's latest companion command is answered with the same result and not run again.
DUPLICATE_AFTER_FINAL_S = 5.0
# param7 of the companion's own commands (all but DO_GRIPPER) may carry a request id (a whole number,
# 0 or NaN = none) that a sender keeps for the retries of one command: an identical command with the
# same nonzero id is a retry up to this long after its final ack (MAVSDK 4's mavlink_direct
# waits ~10 s for a final ack it missed, then gives up without resending); a new id is a new
# command, whatever the timing. morphogear.client.MorphoGearClient sets it.
REQUEST_ID_WINDOW_S = 60.0
MAX_REQUEST_ID = 2 ** 24        # float32 holds every whole number below this exactly

# NAMED_VALUE_FLOAT names published by the companion (at most 10 characters each)
NV_STATE = "mg_state"        # SupervisorState number
NV_FAULTS = "mg_faults"      # Faults bit mask
NV_PHASE = "mg_phase"        # gait phase 0..1
NV_WALKED = "mg_walked"      # m walked in the current/last command
NV_PROGRESS = "mg_prog"      # % of the active long-running command
NV_COMMAND = "mg_cmd"        # command id of the active long-running command (0 = none)


class MavResult(IntEnum):
    """MAV_RESULT values used in COMMAND_ACK."""

    ACCEPTED = 0
    TEMPORARILY_REJECTED = 1
    DENIED = 2
    UNSUPPORTED = 3
    FAILED = 4
    IN_PROGRESS = 5
    CANCELLED = 6


class SupervisorState(IntEnum):
    """The mode state machine's states; the number travels in MORPHOGEAR_STATUS's ``state`` (and the ``mg_state`` NAMED_VALUE_FLOAT)."""

    ON_GROUND = 1          # idle, standing, motors disarmed
    ARMING = 2             # motors armed on the ground (before takeoff)
    IN_FLIGHT = 3          # in the air, legs in the landing-gear pose
    LANDING = 4            # descending to land, legs pre-shaped
    LANDED = 5             # touched down, motors may still be armed
    WALKING = 6            # a gait (or a turn) is running
    GRASPING = 7           # one limb handed to manipulation
    ROTOR_WALKING = 8      # walking with the rotors carrying part of the weight
    PREPARING_TAKEOFF = 9  # legs returning to the landing pose, grippers opening
    CALIBRATING = 10       # CALIBRATE: the body-shift routine on four feet, then the fit


class Faults(IntFlag):
    """Active fault flags (published as ``mg_faults``)."""

    NONE = 0
    FC_LINK_LOST = 1
    GCS_LINK_LOST = 2
    SERVO_FAULT = 4
    BATTERY_LOW = 8


class GripperState(IntEnum):
    """What a gripper is doing, as the companion judges it from the gripper servo's present
    position, load and current (no simulation-only signal): its telemetry and the status
    message carry one per leg."""
    UNKNOWN = 0         # no feedback yet (or the servo is faulted)
    OPEN = 1            # opened, or opening
    CLOSING = 2         # closing, not yet judged
    HOLDING = 3         # closed on something: stopped short of closed, under load
    EMPTY = 4           # closed on nothing: reached the closed position without load
    SLIPPED = 5         # was holding, then closed further or lost its load


class ProtocolError(MorphoGearError):
    """A companion command with bad parameters (``result`` DENIED) or an unknown id (UNSUPPORTED)."""

    def __init__(self, result: MavResult, reason: str):
        self.result = result
        self.reason = reason
        super().__init__(reason)


# ---------------------------------------------------------------------------------------------
# Requests (decoded commands)


@dataclass(frozen=True)
class WalkRequest:
    distance_m: float
    direction_rad: float        # in ``frame``: body (0 forward, +pi/2 right) or NED bearing
    gait: str
    speed_fraction: float
    frame: int = FRAME_BODY
    plan: int = PLAN_AUTO


@dataclass(frozen=True)
class GroundPose:
    """The ground estimate's planar pose (local NED) when a command arrives or a walk ends."""

    north_m: float
    east_m: float
    yaw_rad: float
    sigma_m: float              # the larger horizontal one-sigma (inf: not known)


@dataclass(frozen=True)
class WalkToRequest:
    north_m: float              # target, local NED
    east_m: float
    gait: str
    speed_fraction: float = 1.0
    accept_m: float = WALK_TO_ACCEPT_M
    plan: int = PLAN_AUTO
    # set by the companion (never decoded): the ground estimate's pose, or why there is none
    pose: GroundPose | None = None
    pose_problem: str | None = None


@dataclass(frozen=True)
class StopAndStandRequest:
    takeoff_pose: bool = False


@dataclass(frozen=True)
class TurnRequest:
    yaw_rad: float              # positive clockwise seen from above (NED yaw)
    speed_fraction: float = 1.0


@dataclass(frozen=True)
class RotorAssistRequest:
    weight_fraction: float | None   # None (param1 NaN): the default of params_data/assist.toml
    enabled: bool


MAX_DECLARED_PAYLOAD_KG = 20.0   # LIMB_MOVE p6's range; the supervisor holds it to what the robot may lift


@dataclass(frozen=True)
class LimbMoveRequest:
    leg_index: int                                    # 0..3, params leg order
    target_body_m: tuple[float, float, float] | None  # None: return the leg to stance
    payload_kg: float = 0.0         # > 0: grasp, at the target, an object declared this heavy


@dataclass(frozen=True)
class GripperRequest:
    leg_index: int              # 0..3
    grab: bool


@dataclass(frozen=True)
class CalibrateRequest:
    save: bool = False
    hold_s: float = 0.8
    move_s: float = 1.2
    max_sigma_deg: float = 0.5
    # set by the companion (never decoded): why its external pose would not do, e.g. none fresh
    pose_problem: str | None = None


MAX_CALIBRATION_HOLD_S = 10.0


@dataclass(frozen=True)
class ServoRebootRequest:
    servo_id: int               # 1..253, as the servo map names it


Request = (WalkRequest | WalkToRequest | StopAndStandRequest | TurnRequest | RotorAssistRequest
           | LimbMoveRequest | GripperRequest | CalibrateRequest | ServoRebootRequest)


# ---------------------------------------------------------------------------------------------
# MORPHOGEAR_STATUS (the dialect's status message, id 61000)

STATUS_RATE_HZ = 5.0            # MORPHOGEAR_STATUS, the companion's default rate
NAMED_VALUES_RATE_HZ = 1.0      # the NAMED_VALUE_FLOATs' default rate (0: off)
# MORPHOGEAR_MOTION: the gait engine's states, in the enum's order (modes.walk.commands.GaitOutput.state)
MOTIONS = ("standing", "starting", "walking", "stopping", "moving", "halted", "limb_moving", "limb")
UINT8_NONE = 255                # gait / motion: none, or a state the dialect does not name
LOAD_UNKNOWN = 32767            # joint_load: INT16_MAX, the servo's load not read yet
ESTIMATE_RUNNING = 1            # MORPHOGEAR_ESTIMATE_FLAGS
ESTIMATE_EXTERNAL_FRESH = 2
# a foot carries weight when its knee servo's |load| is above this share of the servo's maximum
# (the leg loop's touchdown threshold, companion.leg_loop.body.Body's load_threshold)
FOOT_LOAD_FRACTION = 0.08


def _mask(bits: tuple[bool, ...]) -> int:
    return sum(1 << i for i, b in enumerate(bits) if b)


def _nan(v) -> float:
    """A field value as a float; None (how MAVSDK's JSON carries NaN) is NaN."""
    return math.nan if v is None else float(v)


@dataclass(frozen=True)
class CompanionStatus:
    """One MORPHOGEAR_STATUS, in SI units: what the companion publishes about itself.

    Joints are (4, 3): legs in params order, hip yaw, hip pitch, knee; NaN where not known.
    """

    time_s: float                                   # the companion's monotonic clock (ms on the wire, wraps at 2^32 ms)
    state: SupervisorState
    faults: Faults
    motion: str | None                              # a MOTIONS name, None: one the dialect does not name
    gait: str | None                                # a GAITS name, None: no gait
    phase: float                                    # 0..1
    cycle: int
    cycles_total: int
    walked_m: float
    command: int                                    # running long-running command's id, 0: none
    progress_pct: int
    joints_rad: tuple[tuple[float, float, float], ...]
    joint_loads: tuple[tuple[float, float, float], ...]   # signed fraction of the servo's maximum
    grippers_rad: tuple[float, float, float, float]
    grippers: tuple[GripperState, GripperState, GripperState, GripperState]
    feet_in_contact: tuple[bool, bool, bool, bool]  # planned stance
    feet_loaded: tuple[bool, bool, bool, bool]      # knee load says the foot carries weight
    ground: GroundPose | None                       # None: no ground estimate running
    external_pose_fresh: bool

    def fields(self) -> dict:
        """The message's fields by their dialect names (what the generated encoder takes).

        Raises:
            ValueError: a value the message cannot carry (a load beyond +-32 of the maximum, a
                negative count), never clipped.
        """
        def load(v: float) -> int:
            if not math.isfinite(v):
                return LOAD_UNKNOWN
            d = round(v * 1000.0)
            if not -32767 <= d < LOAD_UNKNOWN:
                raise ValueError(f"servo load {v:g} of its maximum does not fit MORPHOGEAR_STATUS.joint_load")
            return int(d)

        g = self.ground
        return {
            "time_boot_ms": int(round(self.time_s * 1000.0)) & 0xFFFFFFFF,
            "state": int(self.state), "faults": int(self.faults),
            "motion": MOTIONS.index(self.motion) if self.motion in MOTIONS else UINT8_NONE,
            "gait": GAITS.index(self.gait) if self.gait in GAITS else UINT8_NONE,
            "phase": float(self.phase), "cycle": int(self.cycle), "cycles_total": int(self.cycles_total),
            "walked": float(self.walked_m), "command": int(self.command), "progress": int(self.progress_pct),
            "joint_position": [float(q) for leg in self.joints_rad for q in leg],
            "joint_load": [load(v) for leg in self.joint_loads for v in leg],
            "gripper_position": [float(q) for q in self.grippers_rad],
            "gripper_state": [int(s) for s in self.grippers],
            "foot_contact": _mask(self.feet_in_contact), "foot_loaded": _mask(self.feet_loaded),
            "ground_north": g.north_m if g else math.nan, "ground_east": g.east_m if g else math.nan,
            "ground_yaw": g.yaw_rad if g else math.nan,
            "ground_sigma": g.sigma_m if g and math.isfinite(g.sigma_m) else math.nan,
            "estimate_flags": (ESTIMATE_RUNNING if g else 0) | (ESTIMATE_EXTERNAL_FRESH if self.external_pose_fresh else 0),
        }

    @classmethod
    def from_fields(cls, f) -> CompanionStatus:
        """From a decoded message's fields: a pymavlink message's ``to_dict()`` or MAVSDK
        ``mavlink_direct``'s JSON (where NaN arrives as null).

        Raises:
            ProtocolError: a field missing, or a state or gripper value the dialect does not define.
        """
        try:
            q = [_nan(v) for v in f["joint_position"]]
            loads = [math.nan if v is None or int(v) == LOAD_UNKNOWN else int(v) / 1000.0 for v in f["joint_load"]]
            flags, contact, loaded = int(f["estimate_flags"]), int(f["foot_contact"]), int(f["foot_loaded"])
            motion, gait = int(f["motion"]), int(f["gait"])
            ground = None
            if flags & ESTIMATE_RUNNING:
                sigma = _nan(f["ground_sigma"])
                ground = GroundPose(_nan(f["ground_north"]), _nan(f["ground_east"]), _nan(f["ground_yaw"]),
                                    sigma if math.isfinite(sigma) else math.inf)
            return cls(time_s=int(f["time_boot_ms"]) / 1000.0, state=SupervisorState(int(f["state"])),
                       faults=Faults(int(f["faults"])),
                       motion=MOTIONS[motion] if motion < len(MOTIONS) else None,
                       gait=GAITS[gait] if gait < len(GAITS) else None,
                       phase=_nan(f["phase"]), cycle=int(f["cycle"]), cycles_total=int(f["cycles_total"]),
                       walked_m=_nan(f["walked"]), command=int(f["command"]), progress_pct=int(f["progress"]),
                       joints_rad=tuple(tuple(q[3 * i:3 * i + 3]) for i in range(4)),
                       joint_loads=tuple(tuple(loads[3 * i:3 * i + 3]) for i in range(4)),
                       grippers_rad=tuple(_nan(v) for v in f["gripper_position"]),
                       grippers=tuple(GripperState(int(v)) for v in f["gripper_state"]),
                       feet_in_contact=tuple(bool(contact >> i & 1) for i in range(4)),
                       feet_loaded=tuple(bool(loaded >> i & 1) for i in range(4)),
                       ground=ground, external_pose_fresh=bool(flags & ESTIMATE_EXTERNAL_FRESH))
        except KeyError as exc:
            raise ProtocolError(MavResult.FAILED, f"MORPHOGEAR_STATUS without field {exc}") from None
        except ValueError as exc:
            raise ProtocolError(MavResult.FAILED, f"MORPHOGEAR_STATUS: {exc}") from None


def _finite(name: str, value: float) -> float:
    if not math.isfinite(value):
        raise ProtocolError(MavResult.DENIED, f"{name} must be a finite number, got {value!r}")
    return float(value)


def _flag(name: str, value: float) -> bool:
    if value not in (0.0, 1.0):
        raise ProtocolError(MavResult.DENIED, f"{name} must be 0 or 1, got {value:g}")
    return value == 1.0


def _leg(value: float) -> int:
    if value not in (1.0, 2.0, 3.0, 4.0):
        raise ProtocolError(MavResult.DENIED, f"leg/gripper must be 1..4, got {value:g}")
    return int(value) - 1


def _speed(value: float) -> float:
    if math.isnan(value) or value == 0.0:     # MAVLink convention: NaN/0 = use the default
        return 1.0
    value = _finite("speed fraction", value)
    if value == 0.0:
        return 1.0
    if not 0.0 < value <= MAX_SPEED_FRACTION:
        raise ProtocolError(MavResult.DENIED,
                            f"speed fraction {value:g} outside (0, {MAX_SPEED_FRACTION:g}]")
    return value


def decode_command(command: int, params: tuple[float, ...]) -> Request:
    """Turn a command id and its 7 params into a typed request (a deprecated id,
    :data:`LEGACY_COMMANDS`, decodes as its new one).

    Raises:
        ProtocolError: UNSUPPORTED for an id the companion does not know, DENIED (with the
            reason) for a parameter out of range, NaN where a value is required, or a wrong
            enum value. Nothing is clipped.
    """
    if len(params) != 7:
        raise ProtocolError(MavResult.DENIED, f"expected 7 params, got {len(params)}")
    p1, p2, p3, p4, p5, _p6, p7 = (float(p) for p in params)
    command = canonical_command(int(command))
    if command != CMD_DO_GRIPPER and command in COMPANION_COMMANDS and p7 != 0.0 and not math.isnan(p7) \
            and not (p7.is_integer() and 0 < p7 < MAX_REQUEST_ID):
        raise ProtocolError(MavResult.DENIED, f"request id (param7) {p7:g} is not a whole number "
                                              f"in 1..{MAX_REQUEST_ID - 1} (0 or NaN for none)")
    if command == CMD_WALK:
        dist = _finite("distance", p1)
        if not 0.0 < dist <= MAX_WALK_DISTANCE_M:
            raise ProtocolError(MavResult.DENIED,
                                f"walk distance {dist:g} m outside (0, {MAX_WALK_DISTANCE_M:g}]")
        direction = _finite("direction", p2)
        if not -360.0 <= direction <= 360.0:
            raise ProtocolError(MavResult.DENIED, f"direction {direction:g} deg outside -360..360")
        if p3 not in (0.0, 1.0, 2.0, 3.0):
            raise ProtocolError(MavResult.DENIED,
                                f"gait must be 0 trot, 1 canter, 2 gallop, 3 canter_assisted; got {p3:g}")
        p5 = FRAME_BODY if math.isnan(p5) else p5
        if p5 not in (FRAME_BODY, FRAME_LOCAL_NED):
            raise ProtocolError(MavResult.DENIED, f"frame must be 0 body or 1 local NED; got {p5:g}")
        plan = PLAN_AUTO if math.isnan(_p6) else _p6
        if plan not in (PLAN_AUTO, PLAN_AS_ASKED):
            raise ProtocolError(MavResult.DENIED, f"canter plan (param6) must be 0 auto or 1 as asked; got {plan:g}")
        return WalkRequest(distance_m=dist, direction_rad=math.radians(direction),
                           gait=GAITS[int(p3)], speed_fraction=_speed(p4), frame=int(p5), plan=int(plan))
    if command == CMD_WALK_TO:
        north, east = _finite("north (param1)", p1), _finite("east (param2)", p2)
        if max(abs(north), abs(east)) > 1e4:
            raise ProtocolError(MavResult.DENIED, f"target ({north:g}, {east:g}) m is not a local position")
        if p3 not in (0.0, 1.0, 2.0, 3.0):
            raise ProtocolError(MavResult.DENIED,
                                f"gait must be 0 trot, 1 canter, 2 gallop, 3 canter_assisted; got {p3:g}")
        accept = WALK_TO_ACCEPT_M if math.isnan(p5) or p5 == 0.0 else _finite("acceptance radius (param5)", p5)
        lo, hi = WALK_TO_ACCEPT_RANGE_M
        if not lo <= accept <= hi:
            raise ProtocolError(MavResult.DENIED, f"acceptance radius {accept:g} m outside [{lo:g}, {hi:g}]")
        plan = PLAN_AUTO if math.isnan(_p6) else _p6
        if plan not in (PLAN_AUTO, PLAN_AS_ASKED):
            raise ProtocolError(MavResult.DENIED, f"canter plan (param6) must be 0 auto or 1 as asked; got {plan:g}")
        return WalkToRequest(north_m=north, east_m=east, gait=GAITS[int(p3)], speed_fraction=_speed(p4),
                             accept_m=accept, plan=int(plan))
    if command == CMD_STOP_AND_STAND:
        return StopAndStandRequest(takeoff_pose=_flag("takeoff pose (param1)", p1))
    if command == CMD_TURN:
        yaw = _finite("yaw", p1)
        if yaw == 0.0 or not -360.0 <= yaw <= 360.0:
            raise ProtocolError(MavResult.DENIED, f"turn {yaw:g} deg: must be nonzero, within -360..360")
        return TurnRequest(yaw_rad=math.radians(yaw), speed_fraction=_speed(p2))
    if command == CMD_ROTOR_ASSIST:
        if math.isnan(p1):          # MAVLink convention: NaN = use the default
            return RotorAssistRequest(weight_fraction=None, enabled=_flag("enable (param2)", p2))
        frac = _finite("weight fraction", p1)
        if not 0.0 <= frac < 1.0:
            raise ProtocolError(MavResult.DENIED, f"weight fraction {frac:g} outside [0, 1)")
        return RotorAssistRequest(weight_fraction=frac, enabled=_flag("enable (param2)", p2))
    if command == CMD_LIMB_MOVE:
        leg = _leg(p1)
        if not _flag("move (param5)", p5):
            return LimbMoveRequest(leg_index=leg, target_body_m=None)
        xyz = tuple(_finite(n, v) for n, v in (("x", p2), ("y", p3), ("z", p4)))
        if any(abs(v) > MAX_LIMB_REACH_M for v in xyz):
            raise ProtocolError(MavResult.DENIED,
                                f"limb target {xyz} m outside the +-{MAX_LIMB_REACH_M:g} m box")
        payload = 0.0 if math.isnan(_p6) else _finite("grasp payload (param6)", _p6)
        if not 0.0 <= payload <= MAX_DECLARED_PAYLOAD_KG:
            raise ProtocolError(MavResult.DENIED, f"grasp payload (param6) {payload:g} kg outside "
                                                  f"[0, {MAX_DECLARED_PAYLOAD_KG:g}] (0: no grasp)")
        return LimbMoveRequest(leg_index=leg, target_body_m=xyz, payload_kg=payload)
    if command == CMD_CALIBRATE:
        d = CalibrateRequest()
        vals = []
        for name, v, default, lo, hi in (("hold time (param2)", p2, d.hold_s, 0.3, MAX_CALIBRATION_HOLD_S),
                                         ("move time (param3)", p3, d.move_s, 0.3, MAX_CALIBRATION_HOLD_S),
                                         ("max sigma (param4)", p4, d.max_sigma_deg, 0.01, 5.0)):
            if math.isnan(v) or v == 0.0:
                vals.append(default)
                continue
            v = _finite(name, v)
            if not lo <= v <= hi:
                raise ProtocolError(MavResult.DENIED, f"{name} {v:g} outside [{lo:g}, {hi:g}]")
            vals.append(v)
        return CalibrateRequest(_flag("save (param1)", p1), *vals)
    if command == CMD_SERVO_REBOOT:
        sid = _finite("servo id (param1)", p1)
        if not (sid.is_integer() and 1 <= sid <= 253):
            raise ProtocolError(MavResult.DENIED, f"servo id {sid:g} is not a whole number in 1..253")
        return ServoRebootRequest(servo_id=int(sid))
    if command == CMD_DO_GRIPPER:
        leg = _leg(p1)
        if p2 not in (0.0, 1.0):
            raise ProtocolError(MavResult.DENIED, f"gripper action must be 0 release or 1 grab; got {p2:g}")
        return GripperRequest(leg_index=leg, grab=p2 == 1.0)
    raise ProtocolError(MavResult.UNSUPPORTED, f"command {command} is not a companion command")


def encode_request(req: Request) -> tuple[int, tuple[float, ...]]:
    """The command id and 7 params that :func:`decode_command` turns back into ``req``."""
    nan = 0.0
    if isinstance(req, WalkRequest):
        return CMD_WALK, (req.distance_m, math.degrees(req.direction_rad), float(GAITS.index(req.gait)),
                          req.speed_fraction, float(req.frame), float(req.plan), nan)
    if isinstance(req, WalkToRequest):
        return CMD_WALK_TO, (req.north_m, req.east_m, float(GAITS.index(req.gait)), req.speed_fraction,
                             req.accept_m, float(req.plan), nan)
    if isinstance(req, StopAndStandRequest):
        return CMD_STOP_AND_STAND, (1.0 if req.takeoff_pose else 0.0, 0, 0, 0, 0, 0, 0)
    if isinstance(req, TurnRequest):
        return CMD_TURN, (math.degrees(req.yaw_rad), req.speed_fraction, 0, 0, 0, 0, 0)
    if isinstance(req, RotorAssistRequest):
        frac = math.nan if req.weight_fraction is None else req.weight_fraction
        return CMD_ROTOR_ASSIST, (frac, 1.0 if req.enabled else 0.0, 0, 0, 0, 0, 0)
    if isinstance(req, LimbMoveRequest):
        if req.target_body_m is None:
            return CMD_LIMB_MOVE, (req.leg_index + 1.0, 0, 0, 0, 0.0, 0, 0)
        x, y, z = req.target_body_m
        return CMD_LIMB_MOVE, (req.leg_index + 1.0, x, y, z, 1.0, req.payload_kg, 0)
    if isinstance(req, CalibrateRequest):
        return CMD_CALIBRATE, (1.0 if req.save else 0.0, req.hold_s, req.move_s, req.max_sigma_deg, 0, 0, 0)
    if isinstance(req, GripperRequest):
        return CMD_DO_GRIPPER, (req.leg_index + 1.0, 1.0 if req.grab else 0.0, 0, 0, 0, 0, 0)
    if isinstance(req, ServoRebootRequest):
        return CMD_SERVO_REBOOT, (float(req.servo_id), 0, 0, 0, 0, 0, 0)
    raise TypeError(f"not a companion request: {req!r}")


STATUSTEXT_CHUNK_BYTES = 50


class StatusTextAssembler:
    """STATUSTEXTs back into whole texts: MAVLink 2 sends a text longer than 50 bytes in chunks
    of one ``id`` (non-zero), numbered by ``chunk_seq``, the last one shorter than 50 bytes (an
    empty one when the text fills its chunks exactly); ``id`` 0 is a text of one message."""

    def __init__(self):
        self._chunks: dict[int, list[str]] = {}

    def add(self, text: str | bytes, chunk_id: int = 0) -> str | None:
        """One STATUSTEXT's text and id; the whole text once complete, else None."""
        if isinstance(text, (bytes, bytearray)):
            text = bytes(text).decode("utf-8", errors="replace")
        text = text.rstrip("\0")
        if not chunk_id:
            return text
        parts = self._chunks.setdefault(int(chunk_id), [])
        parts.append(text)
        if len(text.encode()) < STATUSTEXT_CHUNK_BYTES:
            return "".join(self._chunks.pop(int(chunk_id)))
        return None
