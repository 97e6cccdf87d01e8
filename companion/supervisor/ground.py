"""The supervisor's ground commands: walk, turn, WALK_TO (its legs and learned stride), stop and
stand, takeoff preparation, rotor assist, limb moves, grippers, calibration."""

from __future__ import annotations

import math
from dataclasses import replace

from foundation.protocol import (
    FRAME_LOCAL_NED,
    LEG_NAMES,
    MAX_WALK_DISTANCE_M,
    PLAN_AUTO,
    REFUSAL_SERVO_FAULT_HOLDING,
    WALK_TO_APPROACH_GAIT,
    WALK_TO_JOIN_M,
    WALK_TO_MAX_LEGS,
    CalibrateRequest,
    Faults,
    GripperRequest,
    GroundPose,
    LimbMoveRequest,
    MavResult,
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
    _cancel_active,
    _deny,
    _ground_state,
    _motion_guard,
)
from .vocabulary import (
    GAIT_STATES,
    IN_AIR,
    LANDED_ON_GROUND,
    STRIDE_LEARN_MIN_M,
    STRIDE_RATIO_RANGE,
    Ack,
    Action,
    Decision,
    Motion,
    MotionDone,
    MoveLimb,
    MoveToPose,
    Pose,
    RebootServo,
    Report,
    SetGripper,
    SetRotorAssist,
    StartCalibration,
    StartGait,
    StartTurn,
    StopGait,
    SupervisorStatus,
    WalkGoal,
)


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
        return _deny(s, token, f"stop and stand refused: {REFUSAL_SERVO_FAULT_HOLDING}")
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
    acts += [Ack(t, MavResult.CANCELLED, "grippers opened for takeoff") for t in s.gripper_tokens if t is not None]
    acts += [MoveToPose(token, Pose.STANCE), Report("preparing takeoff: stance, grippers open")]
    return Decision(replace(s, state=S.PREPARING_TAKEOFF, legs_pose=Pose.MOVING,
                            grippers_closed=(False, False, False, False), gripper_tokens=(None,) * 4,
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
        if s.state == S.GRASPING and s.manip_leg == leg and s.payload_kg > 0:
            return _deny(s, token, f"limb return refused: gripper {leg + 1} holds its {s.payload_kg:.2f} kg "
                                   "object (put it down and release it first: DO_GRIPPER release)")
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
    grasp = req.payload_kg > 0
    if reason is None and grasp and req.payload_kg > s.config.max_payload_kg:
        reason = (f"grasp refused: the declared {req.payload_kg:.2f} kg is over the {s.config.max_payload_kg:.2f} kg "
                  "one leg may lift (a heavier object tips the robot over the feet beside it)")
    if reason is None and grasp and s.grippers_closed[leg]:
        reason = f"grasp refused: gripper {leg + 1} is closed (release it first)"
    if reason is not None:
        return _deny(s, token, reason)
    x, y, z = req.target_body_m
    what = (f"leg {leg + 1} ({LEG_NAMES[leg]}) to grasp a {req.payload_kg:.2f} kg object at "
            if grasp else f"leg {leg + 1} ({LEG_NAMES[leg]}) to ")
    acts = (*_cancel_active(s, MavResult.CANCELLED, "superseded by a new limb move"),
            Ack(token, MavResult.IN_PROGRESS), MoveLimb(token, leg, req.target_body_m, grasp_kg=req.payload_kg),
            Report(f"{what}({x:.3f}, {y:.3f}, {z:.3f}) m body"))
    return Decision(replace(s, state=S.GRASPING, manip_leg=leg, legs_pose=Pose.LIMB,
                            motion=Motion(token, "limb", token, payload_kg=req.payload_kg)), acts)


def _gripper(s: SupervisorStatus, token: int, req: GripperRequest) -> Decision:
    if s.state in GAIT_STATES:
        return _deny(s, token, "gripper refused: walking (the grippers are the feet)")
    if s.state == S.CALIBRATING:
        return _deny(s, token, "gripper refused: calibrating (the grippers are the feet)")
    if s.state == S.PREPARING_TAKEOFF and req.grab:
        return _deny(s, token, "gripper grab refused: preparing takeoff")
    if s.faults & Faults.SERVO_FAULT:
        return _deny(s, token, "gripper refused: servo fault")
    leg = req.leg_index
    closed = list(s.grippers_closed)
    closed[leg] = req.grab
    text = f"gripper {leg + 1} {'grab' if req.grab else 'release'}"
    payload = s.payload_kg
    if not req.grab and leg == s.manip_leg and payload > 0:
        text += f" (lets go of the {payload:.2f} kg object{' in flight' if s.state in IN_AIR else ''})"
        payload = 0.0
    acts: list[Action] = []
    pending = list(s.gripper_tokens)
    if pending[leg] is not None:
        acts.append(Ack(pending[leg], MavResult.CANCELLED, f"superseded by gripper {leg + 1} "
                                                          f"{'grab' if req.grab else 'release'}"))
    # a grab is answered once the servo shows what it closed on (grasp.gripper_changed: ACCEPTED
    # holding, FAILED closed on nothing), with no IN_PROGRESS first: MAVSDK's gripper plugin
    # takes the first ack for the answer, and the verdict comes within its retries (the servo
    # closes in about 0.3 s); a release is done as commanded (the gripper opens)
    pending[leg] = token if req.grab else None
    acts += ([] if req.grab else [Ack(token, MavResult.ACCEPTED)]) + [SetGripper(leg, req.grab), Report(text)]
    return Decision(replace(s, grippers_closed=tuple(closed), payload_kg=payload, gripper_tokens=tuple(pending)),
                    tuple(acts))




def _servo_reboot(s: SupervisorStatus, token: int, req: ServoRebootRequest) -> Decision:
    """SERVO_REBOOT: refused while any motion runs (a walk, a turn, a return to stance, a
    calibration); the leg loop refuses it for a servo whose leg carries weight."""
    if s.motion is not None:
        return _deny(s, token, f"servo reboot refused: a motion is running ({s.motion.kind})")
    if s.state in GAIT_STATES or s.state in (S.CALIBRATING, S.PREPARING_TAKEOFF):
        return _deny(s, token, f"servo reboot refused: {s.state.name.lower().replace('_', ' ')}")
    return Decision(replace(s, motion=Motion(token, "reboot", token)),
                    (Ack(token, MavResult.IN_PROGRESS), RebootServo(token, req.servo_id),
                     Report(f"rebooting servo {req.servo_id}")))
