"""Supervisor tests: feed events, read the actions. Every guard refuses with a reason; every
failsafe fires on a cut link or an injected servo fault."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from companion.supervisor import (
    Ack,
    CommandFc,
    CommandReceived,
    FcTelemetry,
    FcUpdate,
    FeetLoaded,
    FlightCommand,
    ForwardToFc,
    HaltAndStand,
    LinkChanged,
    MotionDone,
    MoveLimb,
    MoveToPose,
    Pose,
    Report,
    ServoFault,
    ServoFaultCleared,
    SetGripper,
    SetRotorAssist,
    StartGait,
    StartTurn,
    StartupReturn,
    StopGait,
    SupervisorConfig,
    SupervisorStatus,
    step,
)
from foundation.protocol import (
    Faults,
    GripperRequest,
    LimbMoveRequest,
    MavResult,
    RotorAssistRequest,
    StopAndStandRequest,
    TurnRequest,
    WalkRequest,
)
from foundation.protocol import SupervisorState as S

GROUND = FcTelemetry(armed=False, custom_mode=0, landed_state=1, battery_remaining_pct=90, yaw_rad=0.0)
ARMED = FcTelemetry(armed=True, custom_mode=4, landed_state=1, battery_remaining_pct=90, yaw_rad=0.0)
AIR = FcTelemetry(armed=True, custom_mode=4, landed_state=2, battery_remaining_pct=90, yaw_rad=0.0)
WALK = WalkRequest(distance_m=1.0, direction_rad=0.0, gait="trot", speed_fraction=1.0)
ARM = (1.0, 0, 0, 0, 0, 0, 0)


def run(s, *events):
    acts = []
    for e in events:
        d = step(s, e)
        s = d.status
        acts.extend(d.actions)
    return s, acts


def on_ground(config=None):
    s, _ = run(SupervisorStatus(config=config or SupervisorConfig()), FcUpdate(GROUND))
    return s


def acks(acts, token=None):
    return [a for a in acts if isinstance(a, Ack) and (token is None or a.token == token)]


def denied(acts, token):
    a = acks(acts, token)
    assert len(a) == 1 and a[0].result == MavResult.DENIED, acts
    return a[0].reason


def walking():
    s, acts = run(on_ground(), CommandReceived(1, WALK))
    assert s.state == S.WALKING
    return s


# ---- guards ---------------------------------------------------------------------------------


def test_walk_starts_gait_and_finishes_with_final_ack():
    s, acts = run(on_ground(), CommandReceived(1, WALK))
    assert acks(acts, 1)[0].result == MavResult.IN_PROGRESS
    gait = [a for a in acts if isinstance(a, StartGait)]
    assert gait == [StartGait(1, "trot", 0.0, 1.0, 1.0)]
    s, acts = run(s, MotionDone(1))
    assert s.state == S.ON_GROUND and s.legs_pose == Pose.STANCE
    assert acks(acts, 1) == [Ack(1, MavResult.ACCEPTED)]


def test_no_walking_in_the_air():
    s, _ = run(on_ground(), FcUpdate(ARMED), FcUpdate(AIR))
    assert s.state == S.IN_FLIGHT
    for req in (WALK, TurnRequest(math.radians(90)), LimbMoveRequest(0, (0.3, 0.3, 0.3))):
        _, acts = run(s, CommandReceived(7, req))
        assert "in the air" in denied(acts, 7)
        assert not any(isinstance(a, (StartGait, StartTurn, MoveLimb)) for a in acts)


def test_walk_refused_without_fc_telemetry():
    _, acts = run(SupervisorStatus(), CommandReceived(1, WALK))
    assert "no FC telemetry" in denied(acts, 1)


def test_walk_refused_when_armed_without_rotor_assist_and_allowed_with_it():
    s, _ = run(on_ground(), FcUpdate(ARMED))
    _, acts = run(s, CommandReceived(2, WALK))
    assert "armed without rotor assist" in denied(acts, 2)
    s, acts = run(s, CommandReceived(3, RotorAssistRequest(0.3, True)), CommandReceived(4, WALK))
    assert acks(acts, 3)[0].result == MavResult.ACCEPTED
    assert s.state == S.ROTOR_WALKING


def test_rotor_assisted_walk_hands_over_spin_up_first_spin_down_after():
    # set on the ground: only remembered (no motor action until a walk)
    s, acts = run(on_ground(), CommandReceived(1, RotorAssistRequest(0.3, True)))
    assert acks(acts, 1) == [Ack(1, MavResult.ACCEPTED)]
    assert not any(isinstance(a, SetRotorAssist) for a in acts) and s.rotor_assist == 0.3
    # the walk: spin up (the executor arms, GUIDED_NOGPS, ramps) before the gait starts
    s, acts = run(s, CommandReceived(2, WALK))
    kinds = [type(a) for a in acts]
    assert s.state == S.ROTOR_WALKING
    assert kinds.index(SetRotorAssist) < kinds.index(StartGait)
    assert SetRotorAssist(0.3) in acts
    # the gait stands: spin down (then the executor disarms); the intent stays for the next walk
    s, acts = run(s, FcUpdate(ARMED), MotionDone(2))
    assert SetRotorAssist(0.0) in acts and Ack(2, MavResult.ACCEPTED) in acts
    assert s.state == S.ARMING and s.rotor_assist == 0.3
    s, _ = run(s, FcUpdate(GROUND))
    assert s.state == S.ON_GROUND
    # refusals with reasons
    _, acts = run(on_ground(), CommandReceived(3, RotorAssistRequest(0.9, True)))
    assert "above the limit" in denied(acts, 3)
    _, acts = run(walking(), CommandReceived(4, RotorAssistRequest(0.3, True)))
    assert "before WALK" in denied(acts, 4)
    # param1 NaN: the configured default
    s, _ = run(on_ground(), CommandReceived(5, RotorAssistRequest(None, True)))
    assert s.rotor_assist == SupervisorConfig().default_rotor_assist


@pytest.mark.parametrize("fault", [LinkChanged("fc", False), ServoFault("servo 3 overload"),
                                   FcUpdate(FcTelemetry(armed=True, custom_mode=20, landed_state=1,
                                                        battery_remaining_pct=20.0, yaw_rad=0.0))])
def test_failsafe_cuts_rotor_assist_and_stands(fault):
    s, _ = run(on_ground(), CommandReceived(1, RotorAssistRequest(0.4, True)), CommandReceived(2, WALK),
               FcUpdate(FcTelemetry(armed=True, custom_mode=20, landed_state=1, battery_remaining_pct=90, yaw_rad=0.0)))
    assert s.state == S.ROTOR_WALKING
    s, acts = run(s, fault)
    cut = acts.index(SetRotorAssist(0.0, cut=True))      # before the legs do anything else
    assert all(not isinstance(a, (StopGait, HaltAndStand)) for a in acts[:cut])
    assert any(isinstance(a, (StopGait, HaltAndStand)) for a in acts)
    assert any(isinstance(a, Ack) and a.token == 2 and a.result == MavResult.FAILED for a in acts)
    assert s.state != S.ROTOR_WALKING
    # and the next assisted walk is refused while the fault lasts
    _, acts = run(s, CommandReceived(5, WALK))
    assert denied(acts, 5)


def test_grippers_are_feet_while_walking():
    _, acts = run(walking(), CommandReceived(2, GripperRequest(0, True)))
    assert "walking" in denied(acts, 2)
    s, acts = run(on_ground(), CommandReceived(3, GripperRequest(1, True)))
    assert SetGripper(1, True) in acts and s.grippers_closed == (False, True, False, False)
    _, acts = run(s, CommandReceived(4, WALK))
    assert "closed" in denied(acts, 4)


def test_no_takeoff_with_legs_in_a_gait():
    s = walking()
    for cmd, params in ((400, ARM), (22, (0, 0, 0, 0, 0, 0, 5.0))):
        _, acts = run(s, FlightCommand(9, cmd, params))
        assert "gait" in denied(acts, 9)
        assert not any(isinstance(a, ForwardToFc) for a in acts)


def test_no_takeoff_with_a_gripper_closed_on_the_ground():
    s, _ = run(on_ground(), CommandReceived(1, GripperRequest(2, True)))
    _, acts = run(s, FlightCommand(9, 400, ARM))
    assert "gripper [3] closed" in denied(acts, 9)
    s, acts = run(s, CommandReceived(2, GripperRequest(2, False)), FlightCommand(10, 400, ARM))
    assert ForwardToFc(10) in acts


def test_disarm_and_other_flight_commands_pass_through_even_when_walking():
    s = walking()
    _, acts = run(s, FlightCommand(5, 400, (0, 0, 0, 0, 0, 0, 0)))
    assert acts == [ForwardToFc(5)]
    _, acts = run(s, FlightCommand(6, 176, (1, 4, 0, 0, 0, 0, 0)))
    assert acts == [ForwardToFc(6)]


def test_low_battery_refuses_takeoff_and_lands_when_flying():
    low = FcTelemetry(armed=False, landed_state=1, battery_remaining_pct=12)
    s, acts = run(on_ground(), FcUpdate(low))
    assert s.faults & Faults.BATTERY_LOW
    _, acts = run(s, FlightCommand(9, 400, ARM))
    assert "battery low (12%)" in denied(acts, 9)
    s, _ = run(on_ground(), FcUpdate(ARMED), FcUpdate(AIR))
    low_air = FcTelemetry(armed=True, custom_mode=4, landed_state=2, battery_remaining_pct=10)
    s, acts = run(s, FcUpdate(low_air), FcUpdate(low_air))
    assert [a for a in acts if isinstance(a, CommandFc)] == [CommandFc(21)]   # once


def test_gait_change_mid_walk_goes_through_the_handover_and_cancels_the_old_command():
    s, acts = run(walking(), CommandReceived(2, WalkRequest(0.5, 0.0, "canter", 1.0)))
    assert Ack(1, MavResult.CANCELLED, "superseded by a new walk") in acts
    assert StartGait(2, "canter", 0.0, 0.5, 1.0) in acts
    assert s.state == S.WALKING and s.motion.token == 2
    s, acts = run(s, MotionDone(1))                 # stale token: nothing owed
    assert acts == [] and s.state == S.WALKING


def test_walk_in_local_frame_uses_the_heading():
    s, _ = run(on_ground(), FcUpdate(FcTelemetry(armed=False, landed_state=1, yaw_rad=math.radians(90))))
    _, acts = run(s, CommandReceived(1, WalkRequest(1.0, math.radians(90), "trot", 1.0, frame=1)))
    (g,) = [a for a in acts if isinstance(a, StartGait)]
    assert g.direction_rad == pytest.approx(0.0)
    s, _ = run(s, FcUpdate(FcTelemetry(armed=False, landed_state=1)))
    _, acts = run(s, CommandReceived(2, WalkRequest(1.0, 0.0, "trot", 1.0, frame=1)))
    assert "heading" in denied(acts, 2)


def test_prepare_takeoff_from_walking_then_takeoff_is_allowed():
    s, _ = run(walking(), CommandReceived(2, GripperRequest(0, False)))
    s, acts = run(s, CommandReceived(3, StopAndStandRequest(takeoff_pose=True)))
    assert StopGait(3) in acts and Ack(1, MavResult.CANCELLED, "stopped by STOP_AND_STAND") in acts
    _, acts_t = run(s, FlightCommand(9, 22, (0, 0, 0, 0, 0, 0, 5)))
    assert "gait" in denied(acts_t, 9)
    s, acts = run(s, MotionDone(3))
    assert s.state == S.PREPARING_TAKEOFF
    (pose,) = [a for a in acts if isinstance(a, MoveToPose)]
    s, acts = run(s, MotionDone(pose.token))
    assert s.state == S.ON_GROUND and acks(acts, 3) == [Ack(3, MavResult.ACCEPTED)]
    _, acts = run(s, FlightCommand(10, 22, (0, 0, 0, 0, 0, 0, 5)))
    assert acts == [ForwardToFc(10)]


def test_limb_manipulation_guards():
    s, acts = run(on_ground(), CommandReceived(1, LimbMoveRequest(0, (0.35, 0.2, 0.2))))
    assert s.state == S.GRASPING and MoveLimb(1, 0, (0.35, 0.2, 0.2)) in acts
    s, acts = run(s, MotionDone(1))
    assert acks(acts, 1) == [Ack(1, MavResult.ACCEPTED)]
    for token, req in ((2, WALK), (3, LimbMoveRequest(1, (0.3, 0.1, 0.2)))):
        _, acts = run(s, CommandReceived(token, req))
        assert "leg 1" in denied(acts, token)
    _, acts = run(s, FlightCommand(4, 400, ARM))
    assert "manipulation" in denied(acts, 4)
    s, acts = run(s, CommandReceived(5, LimbMoveRequest(0, None)), MotionDone(5))
    assert s.state == S.ON_GROUND and Ack(5, MavResult.ACCEPTED) in acts


def test_unreachable_limb_target_fails_and_returns_to_ground():
    s, _ = run(on_ground(), CommandReceived(1, LimbMoveRequest(2, (0.9, 0.9, 0.9))))
    s, acts = run(s, MotionDone(1, ok=False, reason="target out of reach"))
    assert Ack(1, MavResult.FAILED, "target out of reach") in acts
    assert s.state == S.ON_GROUND and s.manip_leg is None


# ---- flight sequence ------------------------------------------------------------------------


def test_flight_sequence_with_touchdown_from_feet():
    s, acts = run(on_ground(), FlightCommand(1, 400, ARM))
    assert acts == [ForwardToFc(1)]
    s, _ = run(s, FcUpdate(ARMED))
    assert s.state == S.ARMING
    s, _ = run(s, FcUpdate(AIR))
    assert s.state == S.IN_FLIGHT
    s, acts = run(s, FcUpdate(FcTelemetry(armed=True, custom_mode=9, landed_state=4)))
    assert s.state == S.LANDING and MoveToPose(None, Pose.PRESHAPED) in acts
    s, _ = run(s, FeetLoaded(2))
    assert s.state == S.LANDING
    s, acts = run(s, FeetLoaded(3))
    assert s.state == S.LANDED and MoveToPose(None, Pose.STANCE) in acts
    s, _ = run(s, FcUpdate(FcTelemetry(armed=False, custom_mode=9, landed_state=1)))
    assert s.state == S.ON_GROUND


def test_touchdown_from_extended_sys_state():
    s, _ = run(on_ground(), FcUpdate(ARMED), FcUpdate(AIR),
               FcUpdate(FcTelemetry(armed=True, custom_mode=9, landed_state=4)),
               FcUpdate(FcTelemetry(armed=True, custom_mode=9, landed_state=1)))
    assert s.state == S.LANDED


# ---- failsafes ------------------------------------------------------------------------------


def test_fc_link_lost_stops_gait_and_refuses_motion_until_back():
    s, acts = run(walking(), LinkChanged("fc", False))
    assert any(isinstance(a, StopGait) for a in acts)
    assert Ack(1, MavResult.FAILED, "FC link lost") in acts
    assert s.faults & Faults.FC_LINK_LOST
    (stop,) = [a for a in acts if isinstance(a, StopGait)]
    s, _ = run(s, MotionDone(stop.token))
    assert s.state == S.ON_GROUND
    _, acts = run(s, CommandReceived(2, WALK))
    assert "FC link lost" in denied(acts, 2)
    s, _ = run(s, LinkChanged("fc", True))
    _, acts = run(s, CommandReceived(3, WALK))
    assert acks(acts, 3)[0].result == MavResult.IN_PROGRESS


@pytest.mark.parametrize("policy, stops", [("continue", False), ("stand", True)])
def test_gcs_link_loss_is_configurable(policy, stops):
    s, _ = run(on_ground(SupervisorConfig(on_gcs_loss=policy)), CommandReceived(1, WALK))
    s, acts = run(s, LinkChanged("gcs", False))
    assert any(isinstance(a, StopGait) for a in acts) == stops
    assert s.faults & Faults.GCS_LINK_LOST


def test_servo_fault_halts_to_safe_stance_and_blocks_motion_until_cleared():
    s, acts = run(walking(), ServoFault("servo 7 overload"))
    assert any(isinstance(a, HaltAndStand) for a in acts)
    assert Ack(1, MavResult.FAILED, "servo fault: servo 7 overload") in acts
    assert s.state == S.ON_GROUND
    for token, req in ((2, WALK), (3, GripperRequest(0, True))):
        _, acts = run(s, CommandReceived(token, req))
        assert "servo fault" in denied(acts, token)
    _, acts = run(s, FlightCommand(4, 400, ARM))
    assert "servo fault" in denied(acts, 4)
    s, _ = run(s, ServoFaultCleared(), CommandReceived(5, WALK))
    assert s.state == S.WALKING


def test_liftoff_while_walking_stops_the_gait():
    s, acts = run(on_ground(), FcUpdate(ARMED), CommandReceived(1, RotorAssistRequest(0.4, True)),
                  CommandReceived(2, WALK), FcUpdate(AIR))
    assert s.state == S.IN_FLIGHT
    assert Ack(2, MavResult.FAILED, "lifted off") in acts


def test_bad_config_is_refused():
    with pytest.raises(ValueError):
        SupervisorConfig(on_gcs_loss="panic")
    with pytest.raises(TypeError):
        step(SupervisorStatus(), "walk please")


# ---- invariants over random event sequences -------------------------------------------------

LOW = FcTelemetry(armed=False, landed_state=1, battery_remaining_pct=10.0)
LANDING = FcTelemetry(armed=True, custom_mode=9, landed_state=4)
# a vocabulary of events; "finish"/"fail" end whatever motion is running, commands get fresh tokens
_VOCAB = [
    FcUpdate(GROUND), FcUpdate(GROUND), FcUpdate(ARMED), FcUpdate(AIR), FcUpdate(LANDING), FcUpdate(LOW),
    FcUpdate(FcTelemetry(armed=False, landed_state=0)), FcUpdate(FcTelemetry(armed=False, landed_state=4)),
    WALK, WALK, TurnRequest(1.0), StopAndStandRequest(False), StopAndStandRequest(True),
    RotorAssistRequest(0.3, True), RotorAssistRequest(0.0, False), RotorAssistRequest(0.7, True),
    LimbMoveRequest(1, (0.3, 0.2, 0.2)), LimbMoveRequest(1, None), LimbMoveRequest(2, (0.3, 0.2, 0.2)),
    GripperRequest(0, True), GripperRequest(0, False), GripperRequest(3, True),
    ("flight", 400), ("flight", 22), ("flight", 400), "finish", "finish", "fail",
    LinkChanged("fc", False), LinkChanged("fc", True), LinkChanged("gcs", False), LinkChanged("gcs", True),
    ServoFault("x"), ServoFaultCleared(), FeetLoaded(3), StartupReturn(),
]


def _materialize(item, s, token):
    if item == "finish" or item == "fail":
        return MotionDone(s.motion.token, ok=item == "finish", reason="x") if s.motion else None
    if isinstance(item, tuple):
        return FlightCommand(token, item[1], ARM if item[1] == 400 else (0, 0, 0, 0, 0, 0, 5.0))
    if isinstance(item, (WalkRequest, TurnRequest, StopAndStandRequest, RotorAssistRequest,
                         LimbMoveRequest, GripperRequest)):
        return CommandReceived(token, item)
    return item


@settings(max_examples=600, deadline=None)
@given(st.lists(st.sampled_from(_VOCAB), max_size=40))
def test_guards_hold_for_any_event_sequence(items):
    s = SupervisorStatus()
    final_acks: set[int] = set()
    for token, item in enumerate([FcUpdate(GROUND), *items], start=1):
        e = _materialize(item, s, token)
        if e is None:
            continue
        before = s
        d = step(s, e)
        s = d.status
        for a in d.actions:
            starting_up = before.motion is not None and before.motion.kind == "startup"
            if isinstance(a, (StartGait, StartTurn)) or (isinstance(a, MoveLimb) and a.target_body_m):
                assert not starting_up
                assert before.fc is not None and before.fc.landed_state not in (2, 3, 4)
                assert before.state not in (S.IN_FLIGHT, S.LANDING, S.PREPARING_TAKEOFF)
                assert not before.faults & (Faults.SERVO_FAULT | Faults.FC_LINK_LOST)
                assert not any(before.grippers_closed) or isinstance(a, MoveLimb)
                if not isinstance(a, MoveLimb):          # armed motors only with rotor assist
                    assert not before.fc.armed or before.rotor_assist > 0
            if isinstance(a, ForwardToFc) and isinstance(e, FlightCommand) and (e.command == 22 or e.params[0] == 1):
                assert not starting_up
            if isinstance(a, ForwardToFc) and isinstance(e, FlightCommand):
                assert before.state not in (S.WALKING, S.GRASPING, S.PREPARING_TAKEOFF)
                assert not any(before.grippers_closed) or before.state not in (S.ON_GROUND, S.ARMING, S.LANDED)
                assert not before.faults & (Faults.SERVO_FAULT | Faults.BATTERY_LOW)
                if e.command == 22 and before.state in (S.ON_GROUND, S.ARMING, S.LANDED):
                    assert before.legs_pose == Pose.STANCE      # in the air it is the FC's business
            if isinstance(a, SetGripper):
                assert before.state not in (S.WALKING, S.ROTOR_WALKING)
            if isinstance(a, SetRotorAssist) and a.weight_fraction > 0:
                assert a.weight_fraction <= before.config.max_rotor_assist
                assert not before.faults & (Faults.SERVO_FAULT | Faults.FC_LINK_LOST | Faults.BATTERY_LOW)
            if isinstance(a, Ack):
                assert a.result != MavResult.DENIED or a.reason      # every refusal says why
                assert a.token not in final_acks                     # nothing after a final ack
                if a.result != MavResult.IN_PROGRESS:
                    final_acks.add(a.token)
        if s.state in (S.WALKING, S.ROTOR_WALKING):
            assert s.motion is not None
        if s.state == S.ROTOR_WALKING:
            assert s.rotor_assist > 0
        if before.state == S.ROTOR_WALKING and s.state not in (S.ROTOR_WALKING, S.IN_FLIGHT):
            assert any(isinstance(a, SetRotorAssist) and a.weight_fraction == 0 for a in d.actions)


def test_restart_out_of_stance_refuses_walk_arm_and_takeoff_until_the_legs_are_back():
    """Found by the kill-and-restart drill: the restarted companion's supervisor believed the
    legs stood while the body was still bringing them back from a mid-walk pose."""
    s, acts = run(on_ground(), StartupReturn())
    (move,) = [a for a in acts if isinstance(a, MoveToPose)]
    assert s.legs_pose == Pose.MOVING and move.pose == Pose.STANCE
    assert "returning from the measured pose" in " ".join(a.text for a in acts if hasattr(a, "text"))
    s, acts = run(s, CommandReceived(1, WALK))
    assert "returning to stance after start-up" in denied(acts, 1)
    s, acts = run(s, FlightCommand(2, 400, ARM))
    assert "arm refused: legs returning to stance" in denied(acts, 2)
    s, acts = run(s, FlightCommand(3, 22, (0, 0, 0, 0, 0, 0, 3.0)))
    assert "takeoff refused" in denied(acts, 3)
    s, acts = run(s, CommandReceived(4, StopAndStandRequest(False)))      # waits for the return
    assert acks(acts, 4) == [Ack(4, MavResult.IN_PROGRESS)]
    s, acts = run(s, MotionDone(move.token))
    assert acks(acts, 4) == [Ack(4, MavResult.ACCEPTED)]
    assert s.legs_pose == Pose.STANCE and s.motion is None
    assert "safe stance reached after start-up" in [a.text for a in acts if hasattr(a, "text")]
    s, acts = run(s, FlightCommand(5, 400, ARM))
    assert [a for a in acts if isinstance(a, ForwardToFc)] == [ForwardToFc(5)]


def test_walk_refused_when_the_fc_says_not_on_the_ground():
    s, _ = run(on_ground(), FcUpdate(FcTelemetry(armed=False, landed_state=4)))
    assert s.state == S.ON_GROUND          # the supervisor never saw a flight
    _, acts = run(s, CommandReceived(1, WALK))
    assert "in the air" in denied(acts, 1)


def test_touchdown_and_disarm_in_one_update_end_on_ground():
    s, _ = run(on_ground(), FcUpdate(ARMED), FcUpdate(AIR))
    s, acts = run(s, FcUpdate(GROUND))
    assert s.state == S.ON_GROUND and MoveToPose(None, Pose.STANCE) in acts
    _, acts = run(s, FlightCommand(3, 22, (0, 0, 0, 0, 0, 0, 5)))
    assert acts == [ForwardToFc(3)]


def test_stop_and_stand_paths():
    # already standing: done at once
    _, acts = run(on_ground(), CommandReceived(1, StopAndStandRequest()))
    assert acks(acts, 1) == [Ack(1, MavResult.ACCEPTED)]
    # grasping: the limb comes back, then the command ends
    s, _ = run(on_ground(), CommandReceived(2, LimbMoveRequest(3, (0.3, -0.2, 0.2))), MotionDone(2))
    s, acts = run(s, CommandReceived(3, StopAndStandRequest()))
    assert MoveLimb(3, 3, None) in acts
    s, acts = run(s, MotionDone(3))
    assert s.state == S.ON_GROUND and Ack(3, MavResult.ACCEPTED) in acts
    # in the air: refused
    s, _ = run(on_ground(), FcUpdate(ARMED), FcUpdate(AIR))
    _, acts = run(s, CommandReceived(4, StopAndStandRequest()))
    assert "in the air" in denied(acts, 4)


def test_second_stop_while_stopping_takes_over_the_ack():
    s, acts = run(walking(), CommandReceived(2, StopAndStandRequest()))
    s, acts = run(s, CommandReceived(3, StopAndStandRequest(takeoff_pose=True)))
    assert Ack(2, MavResult.CANCELLED, "replaced by a new STOP_AND_STAND") in acts
    s, acts = run(s, MotionDone(2))                 # the executor's stop (token 2) ends
    assert s.state == S.PREPARING_TAKEOFF
    (pose,) = [a for a in acts if isinstance(a, MoveToPose)]
    s, acts = run(s, MotionDone(pose.token))
    assert acks(acts, 3) == [Ack(3, MavResult.ACCEPTED)] and s.state == S.ON_GROUND


def test_rotor_assist_switches_between_walking_states():
    s, _ = run(on_ground(), FcUpdate(ARMED), CommandReceived(1, RotorAssistRequest(0.3, True)),
               CommandReceived(2, WALK))
    assert s.state == S.ROTOR_WALKING
    s, acts = run(s, CommandReceived(3, RotorAssistRequest(0.0, False)))
    assert s.state == S.WALKING and any(getattr(a, "weight_fraction", None) == 0.0 for a in acts)
    _, acts = run(s, FcUpdate(AIR), CommandReceived(4, RotorAssistRequest(0.2, True)))
    assert "in the air" in denied(acts, 4)


def test_one_final_ack_when_two_failsafes_hit_the_same_command():
    """Found by the property test: a stand interrupted by an FC-link loss and then a servo fault
    got FAILED twice for the same command."""
    s = on_ground()
    s, _ = run(s, ServoFault("x"), ServoFaultCleared())
    s, acts = run(s, CommandReceived(4, StopAndStandRequest(takeoff_pose=False)),
                  LinkChanged("fc", False), ServoFault("x"))
    finals = [a for a in acks(acts, 4) if a.result != MavResult.IN_PROGRESS]
    assert len(finals) == 1 and finals[0].result == MavResult.FAILED and "FC link lost" in finals[0].reason


# ---- the straight-body canter (canter_assisted) -------------------------------------------

CANTER = WalkRequest(distance_m=1.0, direction_rad=0.0, gait="canter", speed_fraction=1.0)
ARMED_NOGPS = FcTelemetry(armed=True, custom_mode=20, landed_state=1, battery_remaining_pct=90, yaw_rad=0.0)


def _gait_of(acts):
    (g,) = [a for a in acts if isinstance(a, StartGait)]
    return g


@pytest.mark.parametrize("assist,gait", [(0.0, "canter"), (0.2, "canter"), (0.25, "canter_assisted"),
                                         (0.4, "canter_assisted")])
def test_canter_with_enough_assist_walks_the_straight_body_plan(assist, gait):
    s = on_ground(SupervisorConfig(straight_canter_min_assist=0.25))
    if assist:
        s, _ = run(s, CommandReceived(1, RotorAssistRequest(assist, True)))
    s, acts = run(s, CommandReceived(2, CANTER))
    g = _gait_of(acts)
    assert g.gait == gait and g.rotor_assist == assist and s.motion.gait == gait
    if gait == "canter_assisted":
        assert any(isinstance(a, Report) and "straight-body canter" in a.text for a in acts)


def test_canter_as_asked_keeps_the_papers_plan_and_auto_can_be_switched_off():
    s, _ = run(on_ground(), CommandReceived(1, RotorAssistRequest(0.4, True)))
    _, acts = run(s, CommandReceived(2, WalkRequest(1.0, 0.0, "canter", 1.0, plan=1)))
    assert _gait_of(acts).gait == "canter"
    s, _ = run(on_ground(SupervisorConfig(straight_canter_when_assisted=False)),
               CommandReceived(1, RotorAssistRequest(0.4, True)))
    _, acts = run(s, CommandReceived(2, CANTER))
    assert _gait_of(acts).gait == "canter"


def test_straight_canter_asked_for_without_enough_assist_is_denied():
    req = WalkRequest(1.0, 0.0, "canter_assisted", 1.0)
    _, acts = run(on_ground(), CommandReceived(1, req))
    reason = denied(acts, 1)
    assert "at least 0.25 of the weight" in reason and "rotor assist is 0.00" in reason
    assert not any(isinstance(a, (StartGait, SetRotorAssist)) for a in acts)
    s, _ = run(on_ground(), CommandReceived(2, RotorAssistRequest(0.3, True)))
    s, acts = run(s, CommandReceived(3, req))
    assert _gait_of(acts).gait == "canter_assisted" and s.state == S.ROTOR_WALKING


def test_assist_cannot_drop_below_the_minimum_under_a_straight_canter():
    s, _ = run(on_ground(), CommandReceived(1, RotorAssistRequest(0.4, True)), CommandReceived(2, CANTER),
               FcUpdate(ARMED_NOGPS))
    assert s.motion.gait == "canter_assisted"
    for frac, enabled in ((0.1, True), (0.4, False)):
        _, acts = run(s, CommandReceived(3, RotorAssistRequest(frac, enabled)))
        assert "straight-body canter is walking" in denied(acts, 3)
        assert not any(isinstance(a, SetRotorAssist) for a in acts)
    s2, acts = run(s, CommandReceived(4, RotorAssistRequest(0.3, True)))     # still above: allowed
    assert SetRotorAssist(0.3) in acts and s2.state == S.ROTOR_WALKING
    # the paper's canter under assist may still drop it (the legs carry that plan alone)
    s, _ = run(on_ground(), CommandReceived(1, RotorAssistRequest(0.4, True)),
               CommandReceived(2, WalkRequest(1.0, 0.0, "canter", 1.0, plan=1)), FcUpdate(ARMED_NOGPS))
    _, acts = run(s, CommandReceived(3, RotorAssistRequest(0.0, False)))
    assert SetRotorAssist(0.0) in acts


def test_bad_straight_canter_minimum_refused():
    with pytest.raises(ValueError, match="straight_canter_min_assist"):
        SupervisorConfig(straight_canter_min_assist=0.0)


def test_the_fcs_battery_failsafe_counts_as_low_battery_and_stops_a_walk_once():
    """Fault drill (issue 9): a voltage sag trips the FC's battery failsafe (BATTERY_STATUS
    charge state LOW) long before the remaining capacity, which the FC integrates from current,
    reaches the companion's 25 %. The companion must take the FC's word for it: refuse takeoff,
    and stop a walk on the legs at the next safe point when it turns low."""
    sag = FcTelemetry(armed=False, landed_state=1, battery_remaining_pct=97, yaw_rad=0.0, battery_failsafe=True)
    s, acts = run(walking(), FcUpdate(sag))
    assert s.faults & Faults.BATTERY_LOW
    assert any(isinstance(a, StopGait) for a in acts)
    assert Ack(1, MavResult.FAILED, "battery low (FC battery failsafe, 97%)") in acts
    assert any(isinstance(a, Report) and a.text == "battery low: gait stopped, standing" for a in acts)
    s, acts = run(s, FcUpdate(sag))                         # still low: nothing more
    assert not any(isinstance(a, StopGait) for a in acts)
    s, _ = run(s, MotionDone(s.motion.token))
    _, acts = run(s, FlightCommand(9, 400, ARM))
    assert "battery low (97%) (FC battery failsafe)" in denied(acts, 9)
    # a walk after the stop is the operator's call (e.g. to where the pack can be changed)
    s, acts = run(s, CommandReceived(3, WalkRequest(0.5, 0.0, "trot", 1.0)))
    assert any(isinstance(a, StartGait) for a in acts)


def test_path_following_under_rotor_assist_re_aims_without_a_second_spin_up():
    """A follower on the ground (a script steering by the mg_pos estimate) re-aims the walk with a
    new WALK every so often. Under rotor assist that is legal: the new walk supersedes the old one
    at the safe hand-over and the rotors stay up (no second spin-up, no disarm in between)."""
    s, _ = run(on_ground(), CommandReceived(1, RotorAssistRequest(0.4, True)), CommandReceived(2, CANTER),
               FcUpdate(ARMED_NOGPS))
    assert s.state == S.ROTOR_WALKING and s.motion.gait == "canter_assisted"
    s, acts = run(s, CommandReceived(3, WalkRequest(0.8, math.radians(-2.0), "canter", 1.0)))
    assert s.state == S.ROTOR_WALKING and _gait_of(acts).rotor_assist == 0.4
    assert _gait_of(acts).gait == "canter_assisted" and not any(isinstance(a, SetRotorAssist) for a in acts)
    assert Ack(2, MavResult.CANCELLED, "superseded by a new walk") in acts
    # a re-aimed straight-body canter still needs its share: refused with the reason, rotors kept
    s2, _ = run(on_ground(), CommandReceived(1, RotorAssistRequest(0.2, True)), CommandReceived(2, WALK),
                FcUpdate(ARMED_NOGPS))
    _, acts = run(s2, CommandReceived(3, WalkRequest(0.8, 0.0, "canter_assisted", 1.0)))
    assert "at least 0.25 of the weight" in denied(acts, 3)
    assert not any(isinstance(a, SetRotorAssist) for a in acts)


def test_servo_reboot_runs_on_the_ground_or_in_the_air_and_is_refused_while_anything_moves():
    from companion.supervisor import RebootServo, ServoFault, ServoFaultCleared
    from foundation.protocol import ServoRebootRequest

    s, acts = run(on_ground(), ServoFault("hardware error on servo 4: overheating"))
    assert s.faults & Faults.SERVO_FAULT
    s, acts = run(s, MotionDone(next(a.token for a in acts if isinstance(a, HaltAndStand)), True, ""))
    s, acts = run(s, CommandReceived(9, ServoRebootRequest(4)))          # with the fault: that is its use
    assert RebootServo(9, 4) in acts and acks(acts, 9)[0].result == MavResult.IN_PROGRESS
    s, acts = run(s, CommandReceived(10, ServoRebootRequest(5)))
    assert "a motion is running (reboot)" in denied(acts, 10)
    s, acts = run(s, MotionDone(9, True, "servo 4 (right_front.gripper) rebooted, torque on"), ServoFaultCleared())
    assert acks(acts, 9)[0].result == MavResult.ACCEPTED and not s.faults & Faults.SERVO_FAULT
    assert s.state == S.ON_GROUND and s.motion is None
    s, acts = run(s, CommandReceived(11, ServoRebootRequest(2)), MotionDone(11, False, "its leg carries weight"))
    assert acks(acts, 11)[-1].result == MavResult.FAILED and "carries weight" in acks(acts, 11)[-1].reason
    w = walking()
    _, acts = run(w, CommandReceived(12, ServoRebootRequest(4)))
    assert "motion is running" in denied(acts, 12)


def test_servo_reboot_decodes_a_servo_id_and_refuses_anything_else():
    from foundation.protocol import (
        CMD_SERVO_REBOOT,
        ProtocolError,
        ServoRebootRequest,
        decode_command,
        encode_request,
    )

    assert decode_command(*encode_request(ServoRebootRequest(12))) == ServoRebootRequest(12)
    for bad in (0.0, 254.0, 3.5, float("nan")):
        with pytest.raises(ProtocolError):
            decode_command(CMD_SERVO_REBOOT, (bad, 0, 0, 0, 0, 0, 0))
