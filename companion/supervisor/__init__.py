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

Grasping: a gripper's state is what the leg loop judges from its servo (``GripperChanged``,
kept in ``SupervisorStatus.grippers``, each verdict reported); LIMB_MOVE with param6 (the
object's declared mass) reaches, closes and ends ACCEPTED only if the gripper holds. A leg
holding a declared object within the payload limits, every other gripper open, may arm and
take off: it stays in manipulation through the flight and the landing (on the other three
legs), and the object's grip is watched in flight (a slip is a critical report).

Landing: LANDING pre-shapes the legs for touchdown (``MoveToPose(PRESHAPED)``: the leg loop's
landing gear extends them, finds each leg's touchdown from its servos and levels the body);
touchdown hands them back (``MoveToPose(STANCE)``: level, then stand); what the landing found
comes back as ``LegsReport``.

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

from foundation.protocol import (  # noqa: F401 (the requests it takes, as the module always offered them)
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
    ServoRebootRequest,
    StopAndStandRequest,
    TurnRequest,
    WalkRequest,
    WalkToRequest,
)
from foundation.protocol import SupervisorState as S  # noqa: F401

from .machine import Supervisor, step  # noqa: F401 (the state machine)
from .vocabulary import (  # noqa: F401 (the supervisor's vocabulary, re-exported)
    COPTER_MODE_LAND,
    GAIT_STATES,
    GRASP_MISSED,
    GROUND_IDLE,
    GUARDED_FLIGHT_COMMANDS,
    IN_AIR,
    LANDED_IN_AIR,
    LANDED_LANDING,
    LANDED_ON_GROUND,
    LANDED_TAKEOFF,
    LANDED_UNDEFINED,
    MAV_CMD_COMPONENT_ARM_DISARM,
    MAV_CMD_NAV_LAND,
    MAV_CMD_NAV_TAKEOFF,
    NO_GRIPPERS,
    STRIDE_LEARN_MIN_M,
    STRIDE_RATIO_RANGE,
    Ack,
    Action,
    CommandFc,
    CommandReceived,
    Decision,
    Event,
    FcTelemetry,
    FcUpdate,
    FeetLoaded,
    FlightCommand,
    ForwardToFc,
    GripperChanged,
    HaltAndStand,
    LegsReport,
    LinkChanged,
    Motion,
    MotionDone,
    MoveLimb,
    MoveToPose,
    Pose,
    RebootServo,
    Report,
    ServoFault,
    ServoFaultCleared,
    SetGripper,
    SetRotorAssist,
    StartCalibration,
    StartGait,
    StartTurn,
    StartupReturn,
    StopGait,
    SupervisorConfig,
    SupervisorStatus,
    WalkGoal,
)
