"""The supervisor's grasping side: the grippers' judged states, DO_GRIPPER and LIMB_MOVE acked by
what the servo showed, takeoff with a held object, the grip watched in flight, the landing."""

from __future__ import annotations

import pytest

from companion.supervisor import (
    GRASP_MISSED,
    Ack,
    CommandReceived,
    FcTelemetry,
    FcUpdate,
    FlightCommand,
    ForwardToFc,
    GripperChanged,
    LegsReport,
    MotionDone,
    MoveLimb,
    MoveToPose,
    Pose,
    Report,
    SupervisorConfig,
    SupervisorStatus,
    step,
)
from foundation.protocol import GripperRequest, GripperState, LimbMoveRequest, MavResult
from foundation.protocol import SupervisorState as S

GROUND = FcTelemetry(armed=False, custom_mode=0, landed_state=1, battery_remaining_pct=90, yaw_rad=0.0)
ARMED = FcTelemetry(armed=True, custom_mode=4, landed_state=1, battery_remaining_pct=90, yaw_rad=0.0)
AIR = FcTelemetry(armed=True, custom_mode=4, landed_state=2, battery_remaining_pct=90, yaw_rad=0.0)
LANDING = FcTelemetry(armed=True, custom_mode=9, landed_state=4, battery_remaining_pct=90, yaw_rad=0.0)
LANDED = FcTelemetry(armed=True, custom_mode=9, landed_state=1, battery_remaining_pct=90, yaw_rad=0.0)
ARM = (1.0, 0, 0, 0, 0, 0, 0)
TOP = (0.42, 0.3, 0.25)


def run(s, *events):
    acts = []
    for e in events:
        d = step(s, e)
        s = d.status
        acts.extend(d.actions)
    return s, acts


def on_ground(**config):
    s, _ = run(SupervisorStatus(config=SupervisorConfig(**config)), FcUpdate(GROUND))
    return s


def acks(acts, token):
    return [a for a in acts if isinstance(a, Ack) and a.token == token]


def texts(acts):
    return [a.text for a in acts if isinstance(a, Report)]


def holding(s, leg=0, kg=0.3, token=1):
    """A LIMB_MOVE grasp of a kg object by leg that the servo judged holding."""
    s, acts = run(s, CommandReceived(token, LimbMoveRequest(leg, TOP, payload_kg=kg)))
    assert MoveLimb(token, leg, TOP, grasp_kg=kg) in acts
    s, acts = run(s, GripperChanged(leg, GripperState.CLOSING, "closing"),
                  GripperChanged(leg, GripperState.HOLDING, "holding: stopped 12.0 deg short of closed, load 0.95"),
                  MotionDone(token, True, "holding"))
    assert acks(acts, token) == [Ack(token, MavResult.ACCEPTED)]
    return s


# ---- DO_GRIPPER: the ack is what the servo showed ------------------------------------------


def test_a_grab_is_answered_only_once_the_servo_shows_it_holds():
    s, acts = run(on_ground(), CommandReceived(1, GripperRequest(2, True)))
    assert acks(acts, 1) == []          # no IN_PROGRESS: MAVSDK's gripper plugin would take it for the answer
    s, acts = run(s, GripperChanged(2, GripperState.CLOSING, "closing"))
    assert acks(acts, 1) == [] and s.grippers[2] == GripperState.CLOSING
    s, acts = run(s, GripperChanged(2, GripperState.HOLDING, "holding: stopped 5.0 deg short of closed"))
    assert acks(acts, 1) == [Ack(1, MavResult.ACCEPTED, "gripper 3 holding: stopped 5.0 deg short of closed")]
    assert s.grippers[2] == GripperState.HOLDING and s.gripper_tokens == (None,) * 4
    assert any("gripper 3: holding" in t for t in texts(acts))


def test_a_grab_that_closes_on_nothing_fails_with_the_servos_reason():
    s, _ = run(on_ground(), CommandReceived(1, GripperRequest(0, True)))
    s, acts = run(s, GripperChanged(0, GripperState.EMPTY, "closed on nothing: stopped 0.4 deg from closed"))
    (ack,) = acks(acts, 1)
    assert ack.result == MavResult.FAILED and "closed on nothing" in ack.reason
    assert s.grippers_closed[0]             # it is closed all the same: takeoff still refused
    _, acts = run(s, FlightCommand(9, 400, ARM))
    assert "gripper [1] closed" in acks(acts, 9)[0].reason


def test_a_release_before_the_verdict_cancels_the_grab_and_is_accepted_itself():
    s, _ = run(on_ground(), CommandReceived(1, GripperRequest(1, True)))
    s, acts = run(s, CommandReceived(2, GripperRequest(1, False)))
    assert acks(acts, 1)[0].result == MavResult.CANCELLED
    assert acks(acts, 2) == [Ack(2, MavResult.ACCEPTED)]
    # the judge's OPEN that follows acks nothing more
    s, acts = run(s, GripperChanged(1, GripperState.OPEN, "opening"))
    assert not [a for a in acts if isinstance(a, Ack)]


def test_the_verdict_of_one_gripper_does_not_end_anothers_grab():
    s, _ = run(on_ground(), CommandReceived(1, GripperRequest(0, True)), CommandReceived(2, GripperRequest(3, True)))
    s, acts = run(s, GripperChanged(3, GripperState.HOLDING, "holding"))
    assert acks(acts, 1) == [] and acks(acts, 2)[0].result == MavResult.ACCEPTED
    assert s.gripper_tokens == (1, None, None, None)


# ---- LIMB_MOVE grasp -----------------------------------------------------------------------


def test_a_grasp_that_misses_fails_and_leaves_the_leg_at_the_target_gripper_open():
    s, _ = run(on_ground(), CommandReceived(1, LimbMoveRequest(0, TOP, payload_kg=0.3)))
    s, acts = run(s, MotionDone(1, False, f"{GRASP_MISSED}gripper 1 closed on nothing; opened again"))
    assert acks(acts, 1)[0].result == MavResult.FAILED
    assert s.state == S.GRASPING and s.manip_leg == 0 and s.manip_away and s.payload_kg == 0
    assert not s.grippers_closed[0]


@pytest.mark.parametrize("kg,words", [(0.8, "over the 0.50 kg")])
def test_a_grasp_declared_too_heavy_is_denied(kg, words):
    _, acts = run(on_ground(), CommandReceived(1, LimbMoveRequest(0, TOP, payload_kg=kg)))
    (ack,) = acks(acts, 1)
    assert ack.result == MavResult.DENIED and words in ack.reason


def test_the_held_object_keeps_the_leg_until_it_is_released():
    s = holding(on_ground())
    assert s.payload_kg == 0.3 and s.grippers_closed[0]
    _, acts = run(s, CommandReceived(5, LimbMoveRequest(0, None)))
    assert "holds its 0.30 kg object" in acks(acts, 5)[0].reason


# ---- takeoff with a held object, the grip watched in flight, the landing -------------------


def test_takeoff_holding_a_declared_object_with_the_other_grippers_open_is_allowed():
    s = holding(on_ground())
    s, acts = run(s, FlightCommand(9, 400, ARM))
    assert ForwardToFc(9) in acts
    s, acts = run(s, FcUpdate(ARMED), FcUpdate(AIR))
    assert s.state == S.IN_FLIGHT and s.legs_pose == Pose.LIMB and s.manip_leg == 0
    assert any("carrying 0.30 kg in gripper 1" in t for t in texts(acts))
    # the other legs do not move: no stance pose was commanded at liftoff
    assert not [a for a in acts if isinstance(a, MoveToPose)]


@pytest.mark.parametrize("why,setup", [
    ("not open", lambda s: run(s, CommandReceived(7, GripperRequest(2, True)))[0]),
    ("does not hold", lambda s: run(s, GripperChanged(0, GripperState.SLIPPED, "slipped"))[0]),
])
def test_takeoff_with_an_object_is_refused_for_a_reason(why, setup):
    s = setup(holding(on_ground()))
    _, acts = run(s, FlightCommand(9, 400, ARM))
    assert why in acks(acts, 9)[0].reason


def test_takeoff_is_refused_when_the_hover_throttle_with_the_object_is_over_the_limit():
    # a robot near its thrust limit: 10.4 kg on 150 N hovers at 0.68; + 0.3 kg is over 0.6875
    s = holding(on_ground(full_thrust_n=150.0))
    _, acts = run(s, FlightCommand(9, 400, ARM))
    assert "hovers at 0.70 of full thrust" in acks(acts, 9)[0].reason


def test_a_slip_in_flight_is_a_critical_report_and_drops_the_payload():
    s = holding(on_ground())
    s, _ = run(s, FlightCommand(9, 400, ARM), FcUpdate(ARMED), FcUpdate(AIR))
    s, acts = run(s, GripperChanged(0, GripperState.SLIPPED, "slipped: closed 2.5 deg further"))
    lost = [a for a in acts if isinstance(a, Report) and "lost its 0.30 kg object" in a.text]
    assert lost and lost[0].severity == 2 and "in flight" in lost[0].text
    assert s.payload_kg == 0.0


def test_landing_with_the_object_pre_shapes_the_other_legs_and_keeps_the_leg_in_manipulation():
    s = holding(on_ground())
    s, _ = run(s, FlightCommand(9, 400, ARM), FcUpdate(ARMED), FcUpdate(AIR))
    s, acts = run(s, FcUpdate(LANDING))
    assert MoveToPose(None, Pose.PRESHAPED) in acts
    assert any("leg 1 keeps its object" in t for t in texts(acts))
    s, acts = run(s, FcUpdate(LANDED), LegsReport("landed: level on flat ground, tilt 0.4 deg; standing"))
    assert s.state == S.LANDED and s.legs_pose == Pose.LIMB
    assert any(t.startswith("landed: level") for t in texts(acts))
    s, acts = run(s, FcUpdate(GROUND))
    assert s.state == S.GRASPING and s.manip_leg == 0
    # put it down: release, then the leg may return
    s, acts = run(s, CommandReceived(11, GripperRequest(0, False)))
    assert acks(acts, 11) == [Ack(11, MavResult.ACCEPTED)] and s.payload_kg == 0
    s, acts = run(s, CommandReceived(12, LimbMoveRequest(0, None)))
    assert MoveLimb(12, 0, None) in acts
