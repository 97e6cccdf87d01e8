"""The supervisor's flight side: guarded flight commands (arm, takeoff), FC telemetry and its
transitions (lift-off, landing, touchdown, battery)."""

from __future__ import annotations

from dataclasses import replace

from foundation.protocol import (
    REFUSAL_STARTING_UP,
    Faults,
    MavResult,
)
from foundation.protocol import (
    SupervisorState as S,
)

from .common import (
    _cancel_active,
    _deny,
    _failsafe_stop,
    _starting_up,
)
from .grasp import after_disarm_state, carry_problem, carrying, landing_pose_of
from .vocabulary import (
    COPTER_MODE_LAND,
    GAIT_STATES,
    GROUND_IDLE,
    IN_AIR,
    LANDED_IN_AIR,
    LANDED_LANDING,
    LANDED_ON_GROUND,
    LANDED_TAKEOFF,
    MAV_CMD_COMPONENT_ARM_DISARM,
    MAV_CMD_NAV_LAND,
    MAV_CMD_NAV_TAKEOFF,
    Action,
    CommandFc,
    Decision,
    FcTelemetry,
    FlightCommand,
    ForwardToFc,
    MoveToPose,
    Pose,
    Report,
    SupervisorStatus,
)


def _flight_command(s: SupervisorStatus, ev: FlightCommand) -> Decision:
    arming = ev.command == MAV_CMD_COMPONENT_ARM_DISARM and ev.params[0] == 1.0
    takeoff = ev.command == MAV_CMD_NAV_TAKEOFF
    if not (arming or takeoff):               # disarm and everything else: straight through
        return Decision(s, (ForwardToFc(ev.token),))
    what = "arm" if arming else "takeoff"
    reason = None
    if s.state in GAIT_STATES and not (arming and s.rotor_assist > 0 and s.state == S.ROTOR_WALKING):
        reason = f"{what} refused: legs in a gait (STOP_AND_STAND with param1=1 first)"
    elif s.state == S.GRASPING and (why := carry_problem(s)) is not None:
        reason = f"{what} refused: {why}"
    elif s.state == S.CALIBRATING:
        reason = f"{what} refused: calibrating (STOP_AND_STAND aborts it)"
    elif s.state == S.PREPARING_TAKEOFF:
        reason = f"{what} refused: still preparing takeoff"
    elif _starting_up(s):
        reason = f"{what} refused: {REFUSAL_STARTING_UP}"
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
    elif state == S.GRASPING and in_air and carrying(s) and s.motion is None:
        # took off holding an object: the leg keeps it where it is, the other three are the gear
        s = replace(s, state=S.IN_FLIGHT, legs_pose=Pose.LIMB)
        acts.append(Report(f"in flight carrying {s.payload_kg:.2f} kg in gripper {s.manip_leg + 1}"))
    elif state in (S.WALKING, S.ROTOR_WALKING, S.GRASPING, S.CALIBRATING) and in_air:
        acts += [*_cancel_active(s, MavResult.FAILED, "lifted off"), MoveToPose(None, Pose.STANCE),
                 Report("lifted off while on the legs: gait stopped, landing-gear pose", 2)]
        s = replace(s, state=S.IN_FLIGHT, legs_pose=Pose.STANCE, motion=None, manip_leg=None)
    elif state == S.IN_FLIGHT and (fc.landed_state == LANDED_LANDING or fc.custom_mode == COPTER_MODE_LAND):
        s = replace(s, state=S.LANDING, legs_pose=Pose.PRESHAPED)
        held = f", leg {s.manip_leg + 1} keeps its object" if s.manip_leg is not None else ""
        acts += [MoveToPose(None, Pose.PRESHAPED), Report(f"landing: pre-shaping the legs for touchdown{held}")]
    elif state in IN_AIR and fc.landed_state == LANDED_ON_GROUND:
        d = _touchdown(s, "touchdown")
        s, acts = d.status, acts + list(d.actions)
    elif state == S.ON_GROUND and fc.armed:
        s = replace(s, state=S.ARMING)
        acts.append(Report("armed"))
    elif state in (S.ARMING, S.LANDED) and not fc.armed:
        s = replace(s, state=after_disarm_state(s))
        acts.append(Report("disarmed: on ground" if s.state == S.ON_GROUND
                           else f"disarmed: on ground, leg {s.manip_leg + 1} in manipulation"))
    return s, acts


def _touchdown(s: SupervisorStatus, text: str) -> Decision:
    # the legs go from the pre-shape to stance (the landing gear levels the body first, and says
    # what it found: LegsReport); no completion is awaited. A leg that carried an object down
    # stays in manipulation.
    return Decision(replace(s, state=S.LANDED, legs_pose=landing_pose_of(s)),
                    (MoveToPose(None, Pose.STANCE), Report(text)))


