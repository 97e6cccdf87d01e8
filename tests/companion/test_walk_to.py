"""WALK_TO (61006; 31016 before the dialect): decoding, and the supervisor's legs toward a point on the ground."""

from __future__ import annotations

import math

import pytest

from companion.supervisor import (
    Ack,
    CommandReceived,
    FcTelemetry,
    FcUpdate,
    MotionDone,
    Pose,
    Report,
    SetRotorAssist,
    StartGait,
    SupervisorStatus,
)
from foundation import protocol as P
from foundation.protocol import GroundPose, MavResult, WalkToRequest
from foundation.protocol import SupervisorState as S
from tests.companion.test_supervisor import run

GROUND = FcTelemetry(armed=False, custom_mode=0, landed_state=1, battery_remaining_pct=90, yaw_rad=0.0)
AT_ORIGIN = GroundPose(0.0, 0.0, 0.0, 0.01)


def on_ground(yaw_rad=0.0):
    s, _ = run(SupervisorStatus(), FcUpdate(FcTelemetry(armed=False, custom_mode=0, landed_state=1,
                                                        battery_remaining_pct=90, yaw_rad=yaw_rad)))
    return s


def walk_to(n, e, pose=AT_ORIGIN, accept=0.05, problem=None):
    return WalkToRequest(n, e, "trot", 1.0, accept, pose=pose, pose_problem=problem)


def acks(acts, token):
    return [a for a in acts if isinstance(a, Ack) and a.token == token]


def gaits(acts):
    return [a for a in acts if isinstance(a, StartGait)]


# ---- decoding ---------------------------------------------------------------------------------

def test_walk_to_round_trips_and_defaults():
    req = WalkToRequest(1.5, -0.25, "gallop", 0.8, 0.03, P.PLAN_AS_ASKED)
    cmd, params = P.encode_request(req)
    assert cmd == P.CMD_WALK_TO == 61006
    assert P.decode_command(cmd, params) == req
    d = P.decode_command(P.CMD_WALK_TO, (1.0, 2.0, 0.0, math.nan, math.nan, math.nan, 0.0))
    assert (d.accept_m, d.speed_fraction, d.gait, d.plan) == (P.WALK_TO_ACCEPT_M, 1.0, "trot", P.PLAN_AUTO)
    assert P.CMD_WALK_TO in P.LONG_RUNNING and P.COMMAND_NAMES[P.CMD_WALK_TO] == "WALK_TO"


@pytest.mark.parametrize("params, words", [
    ((math.nan, 0, 0, 0, 0, 0, 0), "north"),
    ((0, math.inf, 0, 0, 0, 0, 0), "east"),
    ((0, 0, 5, 0, 0, 0, 0), "gait"),
    ((0, 0, 0, 0, 2.0, 0, 0), "acceptance radius"),
    ((0, 0, 0, 0, 0.001, 0, 0), "acceptance radius"),
    ((0, 0, 0, 0, 0, 3, 0), "canter plan"),
    ((0, 0, 0, 3.0, 0, 0, 0), "speed fraction"),
    ((2e4, 0, 0, 0, 0, 0, 0), "local position"),
])
def test_bad_walk_to_params_are_denied_with_the_reason(params, words):
    with pytest.raises(P.ProtocolError) as exc:
        P.decode_command(P.CMD_WALK_TO, params)
    assert exc.value.result == MavResult.DENIED and words in exc.value.reason


# ---- the supervisor -------------------------------------------------------------------------

def test_walks_the_bearing_from_the_estimate_in_the_body_frame():
    s = on_ground(yaw_rad=math.radians(30))
    pose = GroundPose(1.0, 1.0, math.radians(30), 0.01)
    s, acts = run(s, CommandReceived(1, walk_to(2.0, 2.0, pose)))      # 45 deg NED, 1.41 m
    assert acks(acts, 1) == [Ack(1, MavResult.IN_PROGRESS)]
    (g,) = gaits(acts)
    assert g.distance_m == pytest.approx(math.sqrt(2))
    assert g.direction_rad == pytest.approx(math.radians(15))
    assert g.line_ne == ((1.0, 1.0), (2.0, 2.0))
    assert s.state == S.WALKING and s.motion.goal.leg == 1


def test_refused_without_an_estimate_or_in_the_air():
    _, acts = run(on_ground(), CommandReceived(1, walk_to(1, 0, pose=None, problem="no ground-pose estimate (x)")))
    (a,) = acks(acts, 1)
    assert a.result == MavResult.DENIED and "no ground-pose estimate (x)" in a.reason
    s, _ = run(SupervisorStatus(), FcUpdate(FcTelemetry(armed=True, custom_mode=4, landed_state=2, yaw_rad=0.0)))
    _, acts = run(s, CommandReceived(2, walk_to(1, 0)))
    assert "in the air" in acks(acts, 2)[0].reason
    _, acts = run(on_ground(), CommandReceived(3, walk_to(60.0, 0)))
    assert "60.0 m away" in acks(acts, 3)[0].reason


def test_already_there_is_accepted_without_moving_but_not_past_the_guards():
    s, acts = run(on_ground(), CommandReceived(1, walk_to(0.02, 0.0)))
    assert acks(acts, 1) == [Ack(1, MavResult.ACCEPTED)] and not gaits(acts)
    assert s.walk_to_end == (0.02, 0.0) and s.state == S.ON_GROUND
    s = SupervisorStatus(grippers_closed=(True, False, False, False))
    s, _ = run(s, FcUpdate(GROUND))
    _, acts = run(s, CommandReceived(2, walk_to(0.02, 0.0)))
    assert acks(acts, 2)[0].result == MavResult.DENIED


def test_walks_on_until_within_the_acceptance_radius():
    s, _ = run(on_ground(), CommandReceived(1, walk_to(1.0, 0.0)))
    # the first leg stood 8 cm short and 1 cm to the right: a second leg for what is left
    s, acts = run(s, MotionDone(1, pose=GroundPose(0.92, 0.01, 0.0, 0.01)))
    assert not acks(acts, 1)
    (g,) = gaits(acts)
    assert g.token == 1 and g.distance_m == pytest.approx(math.hypot(0.08, 0.01))
    assert g.direction_rad == pytest.approx(math.atan2(-0.01, 0.08))
    assert g.line_ne == ((0.92, 0.01), (1.0, 0.0))
    assert s.state == S.WALKING and s.motion.goal.leg == 2
    assert any(isinstance(a, Report) and "8.1 cm to go from (0.92, 0.01), leg 2" in a.text for a in acts)
    s, acts = run(s, MotionDone(1, pose=GroundPose(0.99, 0.0, 0.0, 0.01)))
    assert acks(acts, 1) == [Ack(1, MavResult.ACCEPTED)] and not gaits(acts)
    assert s.state == S.ON_GROUND and s.legs_pose == Pose.STANCE and s.motion is None
    assert s.walk_to_end == (1.0, 0.0)
    assert any(isinstance(a, Report) and a.text.startswith("walk_to done: 1.0 cm") for a in acts)


def test_the_legs_for_what_is_left_trot_whatever_the_first_legs_gait():
    s, acts = run(on_ground(), CommandReceived(1, WalkToRequest(1.0, 0.0, "canter", 1.0, pose=AT_ORIGIN)))
    assert gaits(acts)[0].gait == "canter"
    s, acts = run(s, MotionDone(1, pose=GroundPose(0.8, 0.0, 0.0, 0.01)))
    assert gaits(acts)[0].gait == P.WALK_TO_APPROACH_GAIT == "trot" and s.motion.gait == "trot"


def test_fails_with_the_distance_left_after_the_last_leg():
    s, _ = run(on_ground(), CommandReceived(1, walk_to(1.0, 0.0)))
    for _ in range(P.WALK_TO_MAX_LEGS - 1):
        s, acts = run(s, MotionDone(1, pose=GroundPose(0.9, 0.0, 0.0, 0.01)))
        assert gaits(acts)
    s, acts = run(s, MotionDone(1, pose=GroundPose(0.9, 0.0, 0.0, 0.01)))
    (a,) = acks(acts, 1)
    assert a.result == MavResult.FAILED and "10.0 cm from (1.00, 0.00) after 3 legs" in a.reason
    assert s.state == S.ON_GROUND and s.walk_to_end is None and not gaits(acts)


def test_a_leg_that_ends_without_an_estimate_fails_the_command():
    s, _ = run(on_ground(), CommandReceived(1, walk_to(1.0, 0.0)))
    s, acts = run(s, MotionDone(1, pose=None))
    (a,) = acks(acts, 1)
    assert a.result == MavResult.FAILED and "no ground-pose estimate" in a.reason


def test_the_next_waypoint_keeps_the_path_from_the_last_target():
    s, _ = run(on_ground(), CommandReceived(1, walk_to(1.0, 0.0)))
    s, _ = run(s, MotionDone(1, pose=GroundPose(0.97, 0.02, 0.0, 0.01)))
    # the corner: the line to the next waypoint starts at the last target, not at the body
    s, acts = run(s, CommandReceived(2, walk_to(1.0, 1.0, pose=GroundPose(0.97, 0.02, 0.0, 0.01))))
    (g,) = gaits(acts)
    assert g.line_ne == ((1.0, 0.0), (1.0, 1.0))
    assert any(isinstance(a, Report) and "on the path from (1.00, 0.00)" in a.text for a in acts)
    # far from it (walked elsewhere since): the line starts at the body
    s, _ = run(s, MotionDone(2, pose=GroundPose(1.0, 0.99, 0.0, 0.01)))
    _, acts = run(s, CommandReceived(3, walk_to(0.0, 0.0, pose=GroundPose(0.5, 3.0, 0.0, 0.01))))
    assert gaits(acts)[0].line_ne == ((0.5, 3.0), (0.0, 0.0))


def test_a_new_walk_to_supersedes_the_running_one():
    s, _ = run(on_ground(), CommandReceived(1, walk_to(1.0, 0.0)))
    s, acts = run(s, CommandReceived(2, walk_to(0.0, 1.0, pose=GroundPose(0.3, 0.0, 0.0, 0.01))))
    assert acks(acts, 1)[0].result == MavResult.CANCELLED
    assert gaits(acts)[0].token == 2 and s.motion.goal.north_m == 0.0
    s, acts = run(s, MotionDone(1, pose=GroundPose(0.3, 0.0, 0.0, 0.01)))    # the old plan: nothing owed
    assert not acts


def test_rotor_assisted_walk_to_spins_down_only_at_the_end():
    s, _ = run(on_ground(), CommandReceived(9, P.RotorAssistRequest(0.4, True)))
    s, acts = run(s, CommandReceived(1, walk_to(1.0, 0.0)))
    assert s.state == S.ROTOR_WALKING and isinstance(acts[1], SetRotorAssist)
    s, acts = run(s, MotionDone(1, pose=GroundPose(0.9, 0.0, 0.0, 0.01)))
    assert not any(isinstance(a, SetRotorAssist) for a in acts) and gaits(acts)[0].rotor_assist == 0.4
    s, acts = run(s, MotionDone(1, pose=GroundPose(0.98, 0.0, 0.0, 0.01)))
    assert SetRotorAssist(0.0) in acts and acks(acts, 1)[0].result == MavResult.ACCEPTED


def test_learns_how_far_a_plan_takes_the_body_and_plans_the_next_leg_by_it():
    from companion.supervisor import STRIDE_LEARN_MIN_M

    s, _ = run(on_ground(), CommandReceived(1, walk_to(1.0, 0.0)))
    assert s.stride_ratio == 1.0
    # the plan of 1 m moved the body 0.90 m along (and 2 cm aside): 0.9 seen, half way there
    s, acts = run(s, MotionDone(1, pose=GroundPose(0.90, 0.02, 0.0, 0.01)))
    assert s.stride_ratio == pytest.approx(0.95)
    assert gaits(acts)[0].distance_m == pytest.approx(math.hypot(0.10, 0.02))   # short: as it is
    s, _ = run(s, MotionDone(1, pose=GroundPose(0.99, 0.0, 0.0, 0.01)))
    # the next waypoint, 1 m on: planned 1 / 0.95 m, and said so
    s, acts = run(s, CommandReceived(2, walk_to(1.0, 1.0, pose=GroundPose(0.99, 0.0, 0.0, 0.01))))
    (g,) = gaits(acts)
    assert g.distance_m == pytest.approx(math.hypot(0.01, 1.0) / 0.95)
    assert any(isinstance(a, Report) and "of the plan" in a.text for a in acts)
    # a leg thrown off (0.3 of its plan) or too short teaches nothing
    s2, _ = run(s, MotionDone(2, pose=GroundPose(1.0, 0.3, 0.0, 0.01)))
    assert s2.stride_ratio == pytest.approx(0.95)
    assert STRIDE_LEARN_MIN_M > 0.1
