"""Small helpers of the supervisor's transitions: refusals, tokens, the motion guard, the failsafe stop."""

from __future__ import annotations

from dataclasses import replace

from foundation.protocol import (
    REFUSAL_SERVO_FAULT,
    REFUSAL_STARTING_UP,
    Faults,
    MavResult,
)
from foundation.protocol import (
    SupervisorState as S,
)

from .vocabulary import (
    GAIT_STATES,
    IN_AIR,
    LANDED_IN_AIR,
    LANDED_LANDING,
    LANDED_TAKEOFF,
    Ack,
    Action,
    Decision,
    HaltAndStand,
    Motion,
    Pose,
    SetRotorAssist,
    StopGait,
    SupervisorStatus,
)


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
        return f"{what} refused: {REFUSAL_STARTING_UP}"
    if s.faults & Faults.SERVO_FAULT:
        return f"{what} refused: {REFUSAL_SERVO_FAULT}"
    if s.faults & Faults.FC_LINK_LOST:
        return f"{what} refused: FC link lost, cannot confirm the robot is on the ground"
    if s.fc is None:
        return f"{what} refused: no FC telemetry yet"
    if s.state in IN_AIR or s.fc.landed_state in (LANDED_IN_AIR, LANDED_TAKEOFF, LANDED_LANDING):
        return f"{what} refused: in the air"
    if s.state == S.PREPARING_TAKEOFF:
        return f"{what} refused: preparing takeoff"
    return None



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


