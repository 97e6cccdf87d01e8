"""GroundNav: the estimator wired to the companion (legs, FC messages, external pose in;
ExternalNav to the FC and NAMED_VALUE_FLOATs out), and the component's routing of poses."""

from __future__ import annotations

import math

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from companion.component import CompanionComponent
from companion.ground_nav import GroundNav
from foundation.estimator_params import load_estimator
from foundation.params import load_gait, load_robot
from modes.walk.engine import GaitEngine, WalkCommand
from modes.walk.kinematics import LegKinematics

FC = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
SCRIPT = mavlink.MAVLink(None, srcSystem=245, srcComponent=190)


def _decoded(enc, msg):
    """A message as it arrives: packed by ``enc`` and parsed again (source ids set)."""
    parser = mavlink.MAVLink(None)
    return parser.parse_buffer(msg.pack(enc))[0]


class Clock:
    t = 100.0

    def __call__(self):
        return self.t


def _nav():
    clock = Clock()
    sent = []
    comp_mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=191)
    nav = GroundNav(load_estimator(), LegKinematics.from_params(load_robot()), sent.append, comp_mav,
                    clock=clock)
    return nav, clock, sent


def _fc(nav, *, x=1.0, y=2.0, yaw=0.0, landed=1):
    nav.on_fc_message(_decoded(FC, FC.attitude_encode(0, 0.0, 0.0, yaw, 0.0, 0.0, 0.0)))
    nav.on_fc_message(_decoded(FC, FC.local_position_ned_encode(0, x, y, -0.3, 0.0, 0.0, 0.0)))
    nav.on_fc_message(_decoded(FC, FC.extended_sys_state_encode(0, landed)))


def test_starts_from_the_fc_tracks_the_legs_forwards_and_publishes():
    nav, clock, sent = _nav()
    nav.tick()
    assert sent == [] and nav.named_values() == []          # nothing before the FC has spoken
    _fc(nav)
    assert nav.on_ground and nav.estimator is not None
    robot, gait = load_robot(), load_gait()
    eng = GaitEngine(robot, gait)
    eng.command(WalkCommand("trot", 0.0, 0.42))
    out, k = eng.tick(), 0
    while out.state != "standing" or k < 10:
        nav.on_joints(clock.t, out.joints_rad, out.contacts)
        if k % 20 == 0:
            nav.on_fc_message(_decoded(FC, FC.attitude_encode(0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)))
            nav.tick()
        out, k = eng.tick(), k + 1
        clock.t += 0.005
    nav.tick()
    vpe = [m for m in sent if m.get_type() == "VISION_POSITION_ESTIMATE"]
    assert len(vpe) >= 0.9 * k / 20
    walked = out.body_displacement_m
    assert abs(vpe[-1].x - (1.0 + walked[0])) < 0.01 and abs(vpe[-1].y - 2.0) < 0.01
    assert abs(walked[0] - 0.42) < 0.01
    assert abs(vpe[-1].z + 0.3) < 1e-6        # the FC's own height goes back
    values = dict(nav.named_values())
    # the FC's start position is uncertain by params.initial; walking 0.42 m adds little to it
    start_sigma = nav.params.initial.xy_sigma_m
    assert values["mg_pos_n"] == vpe[-1].x and start_sigma <= values["mg_pos_sig"] < start_sigma + 0.02


def test_not_fused_or_forwarded_in_the_air_and_restarts_at_touchdown():
    nav, clock, sent = _nav()
    _fc(nav)
    nav.tick()
    assert len(sent) == 1
    _fc(nav, x=5.0, y=5.0, landed=2)                          # in the air
    eng = GaitEngine(load_robot(), load_gait())
    eng.command(WalkCommand("trot", 0.0, 0.42))   # the legs moving in the air are not odometry
    for _ in range(400):
        out = eng.tick()
        nav.on_joints(clock.t, out.joints_rad, out.contacts)
        clock.t += 0.005
    nav.tick()
    assert len(sent) == 1 and not nav.on_ground
    _fc(nav, x=7.0, y=-3.0, yaw=1.0, landed=1)                # touchdown somewhere else
    nav.tick()
    assert nav.touchdown_resets == 1
    assert np.allclose([sent[-1].x, sent[-1].y], [7.0, -3.0]) and abs(sent[-1].yaw - 1.0) < 1e-6


def test_external_pose_is_fused_and_bad_ones_are_counted():
    nav, clock, sent = _nav()
    _fc(nav)
    for _ in range(30):          # mocap says the robot stands 5 cm further north than the FC thought
        clock.t += 0.01
        nav.on_external_pose(_decoded(SCRIPT, SCRIPT.att_pos_mocap_encode(0, [1, 0, 0, 0], 1.05, 2.0, -0.3)), "scripts")
    nav.tick()
    assert abs(sent[-1].x - 1.05) < 0.005
    odo = SCRIPT.odometry_encode(0, 8, 12, 0.0, 0.0, 0.0, [1, 0, 0, 0], 0, 0, 0, 0, 0, 0,
                                 [math.nan] * 21, [math.nan] * 21, 0, 3, 0)
    nav.on_external_pose(_decoded(SCRIPT, odo), "scripts")   # frame 8: not a local frame
    assert nav.external_bad == 1
    assert nav.estimator.counters["mocap"].accepted >= 25


def test_component_consumes_script_poses_only_with_a_listener():
    comp = CompanionComponent()
    mocap = _decoded(SCRIPT, SCRIPT.att_pos_mocap_encode(0, [1, 0, 0, 0], 1.0, 0.0, 0.0))
    assert comp.intercept(mocap, "scripts") is False           # no estimator: routed as before
    got = []
    comp.pose_listeners.append(lambda m, s: got.append((m.get_type(), s)))
    assert comp.intercept(mocap, "scripts") is True            # to the estimator, not the FC
    assert comp.intercept(mocap, "fc") is False                # FC-link poses: fc_listeners
    assert got == [("ATT_POS_MOCAP", "scripts")]
    assert np.isfinite(mocap.x)


def test_line_keeper_trims_back_across_the_walks_line_only_while_walking():
    from companion.line_keeping import LineKeeper
    from modes.walk.follow import trim_request

    nav, clock, sent = _nav()
    _fc(nav, x=1.0, y=2.0, yaw=0.0)
    eng = GaitEngine(load_robot(), load_gait())
    asked = []
    keeper = LineKeeper(nav, eng, lambda lat, yaw: asked.append((lat, yaw, eng.status.state)))
    keeper.tick()
    assert asked == [] and keeper._line is None           # standing: nothing to keep
    eng.command(WalkCommand("gallop", 0.0, 0.42))
    while eng.tick().state != "walking":
        keeper.tick()                                     # the line is taken as the walk starts
    assert asked == [] and keeper._line is not None
    for _ in range(40):          # the mocap has the body 3 cm right (east) of its line, heading north
        clock.t += 0.01
        nav.on_external_pose(_decoded(SCRIPT, SCRIPT.att_pos_mocap_encode(0, [1, 0, 0, 0], 1.05, 2.03, -0.3)), "scripts")
        eng.tick()
        keeper.tick()
    lat, yaw, _ = asked[-1]
    assert -0.035 < lat < -0.01 and abs(yaw) < 0.01            # back to the left
    st = eng.trim_status
    t = trim_request(lat, yaw, st.handed_lateral_m, st.handed_yaw_rad, st.max_lateral_m, st.max_yaw_rad)
    eng.trim(t.lateral_m, t.yaw_rad)                         # what Body.request_trim does next tick
    eng.stop()                   # at the next hand-over point
    while eng.tick().state != "standing":
        keeper.tick()
    keeper.tick()
    assert {state for *_, state in asked} == {"walking"} and keeper._line is None


def test_line_keeper_corrects_each_next_cycle_back_across_the_line():
    from companion.line_keeping import LineKeeper

    nav, clock, sent = _nav()
    _fc(nav, x=1.0, y=2.0, yaw=0.0)
    eng = GaitEngine(load_robot(), load_gait())
    corrections, trims = [], []
    keeper = LineKeeper(nav, eng, lambda lat, yaw: trims.append(lat),
                        correct=lambda lat, head: corrections.append((eng.status.cycle, lat, head)), trim=False)
    eng.command(WalkCommand("gallop", 0.0, 0.84))
    while eng.tick().state != "walking":
        keeper.tick()
    cycles_seen = set()
    while eng.status.state == "walking" and len(cycles_seen) < 3:
        clock.t += 0.005        # the mocap has the body 2 cm right (east) of its line, heading north
        nav.on_external_pose(_decoded(SCRIPT, SCRIPT.att_pos_mocap_encode(0, [1, 0, 0, 0], 1.05, 2.02, -0.3)), "scripts")
        eng.tick()
        keeper.tick()
        cycles_seen.add(eng.status.cycle)
    assert trims == []                                         # trim=False: corrections only
    assert corrections, "no per-cycle correction in three cycles"
    assert len({c for c, *_ in corrections}) == len(corrections)   # one a cycle
    for _cycle, lat, head in corrections:
        assert -eng.max_lateral_m <= lat < -0.005 and abs(head) < 0.01   # back to the left, within bounds
    eng.correct(*corrections[-1][1:])                             # what Body.request_correction does


def test_ground_pose_for_walk_to_and_its_problem_before_landing():
    nav, clock, _ = _nav()
    pose, problem = nav.ground_pose()
    assert pose is None and "no ground-pose estimate" in problem
    _fc(nav, x=1.0, y=2.0, yaw=0.3)
    pose, problem = nav.ground_pose()
    assert problem is None
    assert (pose.north_m, pose.east_m) == (1.0, 2.0) and abs(pose.yaw_rad - 0.3) < 1e-6
    assert math.isfinite(pose.sigma_m) and pose.sigma_m > 0


def test_line_keeper_keeps_a_walk_to_legs_own_line():
    """A WALK_TO leg's line (Body.walk_line) is kept, not the one from where the body began:
    the mocap has the body at east 2.03, the leg's line runs north along east 2.05, so the
    trim goes right; a plain walk from the same spot keeps its own line (no trim to speak of)."""
    from companion.line_keeping import LineKeeper

    results = {}
    for name, line in (("walk_to", ((1.0, 2.05), (3.0, 2.05))), ("walk", None)):
        nav, clock, _ = _nav()
        _fc(nav, x=1.0, y=2.03, yaw=0.0)
        eng = GaitEngine(load_robot(), load_gait())
        asked = []
        keeper = LineKeeper(nav, eng, lambda lat, yaw, asked=asked: asked.append(lat), line_source=lambda line=line: line)
        eng.command(WalkCommand("gallop", 0.0, 0.42))
        while eng.tick().state != "walking":
            keeper.tick()
        for _ in range(40):
            clock.t += 0.01
            nav.on_external_pose(_decoded(SCRIPT, SCRIPT.att_pos_mocap_encode(0, [1, 0, 0, 0], 1.05, 2.03, -0.3)),
                                 "scripts")
            eng.tick()
            keeper.tick()
        results[name] = asked[-1]
    assert 0.01 < results["walk_to"] < 0.025, results
    assert abs(results["walk"]) < 0.005, results
