"""Leg kinematics: FK/IK round trips, known poses, limits enforced with typed errors."""

import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from modes.walk.kinematics import JointLimitError, LegKinematics, UnreachableError


@pytest.fixture(scope="module")
def kin(robot):
    return LegKinematics.from_params(robot)


def test_standing_pose_puts_tibia_vertical(kin):
    q = kin.standing_joints(math.radians(25))
    feet = kin.fk_leg_frame(q)
    knees = kin.knee_leg_frame(q)
    # tibia vertical: knee and foot share x, y
    assert np.allclose(feet[:, :2], knees[:, :2], atol=1e-12)
    # height = paper eq. 5 below the hip-pitch axis
    assert np.allclose(feet[:, 2], 0.155 * math.sin(math.radians(25)) + 0.275)
    assert np.allclose(feet[:, 0], 0.095 + 0.155 * math.cos(math.radians(25)))


def test_legs_point_along_their_mounts(kin, robot):
    q = kin.standing_joints(math.radians(25))
    feet = kin.fk(q)
    for i, leg in enumerate(robot.legs):
        ang = math.atan2(feet[i, 1], feet[i, 0])
        assert math.isclose(ang, leg.mount_angle_rad, abs_tol=1e-12)
    assert np.all(feet[:, 2] > 0.3)  # below the body (z down)


def test_positive_yaw_turns_clockwise_seen_from_above(kin):
    q = kin.standing_joints(math.radians(25))
    q[0, 0] = math.radians(10)
    p = kin.fk_leg_frame(q)[0]
    assert p[1] > 0  # leg x rotates toward leg y (right in FRD = clockwise from above)


joint = st.tuples(st.floats(-0.5, 0.5), st.floats(-1.5, 0.5), st.floats(-1.5, -0.05))


@settings(max_examples=300, deadline=None)
@given(st.lists(joint, min_size=4, max_size=4))
def test_ik_of_fk_is_identity_inside_limits(kin, qs):
    q = np.array(qs)
    q[:, 0] = np.clip(q[:, 0], kin.lower_rad[0], kin.upper_rad[0])
    reach = kin.fk_leg_frame(q) @ np.array([1.0, 0.0, 0.0]) / np.cos(q[:, 0])
    assume(np.all(reach > 0.01))   # the foot in front of the yaw axis (else yaw is +-pi away)
    q2 = kin.ik(kin.fk(q))
    assert np.allclose(q2, q, atol=1e-9)


point = st.tuples(st.floats(0.13, 0.42), st.floats(-0.45, 0.45), st.floats(-0.2, 0.4))


@settings(max_examples=300, deadline=None)
@given(point)
def test_fk_of_ik_is_identity_over_workspace(kin, p):
    rho, yaw, up = p
    # a point in the leg plane at distance rho from the yaw axis, reach-limited
    target = np.zeros((4, 3))
    target[:, 0] = (0.095 + rho) * math.cos(yaw)
    target[:, 1] = (0.095 + rho) * math.sin(yaw)
    target[:, 2] = 0.33 - up * 0.5
    try:
        q = kin.ik_leg_frame(target, check_limits=False)
    except UnreachableError:
        d = math.hypot(rho, target[0, 2])
        assert d > 0.43 - 1e-9 or d < 0.12 + 1e-9
        return
    assert np.allclose(kin.fk_leg_frame(q), target, atol=1e-9)


def test_unreachable_target_names_leg(kin):
    feet = kin.fk(kin.standing_joints(0.5))
    feet[2] = [-0.9, -0.9, 0.3]
    with pytest.raises(UnreachableError) as info:
        kin.ik(feet)
    assert info.value.leg == "left_hind" and "beyond the stretched leg" in str(info.value)


def test_target_outside_yaw_limit_is_refused_not_clipped(kin):
    q = kin.standing_joints(0.5)
    q[1, 0] = math.radians(40)          # yaw 40 deg > 30 deg limit
    feet = kin.fk(q)
    with pytest.raises(JointLimitError) as info:
        kin.ik(feet)
    e = info.value
    assert (e.leg, e.joint) == ("right_hind", "hip_yaw")
    assert math.isclose(math.degrees(e.value_rad), 40.0) and math.isclose(math.degrees(e.hi_rad), 30.0)
    assert "outside its limits" in str(e)


def test_knee_branch_is_explicit(robot):
    import dataclasses

    pos = dataclasses.replace(robot, leg_geometry=dataclasses.replace(robot.leg_geometry, knee_branch="positive"))
    kin_p = LegKinematics.from_params(pos)
    kin_n = LegKinematics.from_params(robot)
    feet = kin_n.fk(kin_n.standing_joints(0.5))
    qn = kin_n.ik(feet)
    qp = kin_p.ik(feet, check_limits=False)
    assert np.all(qn[:, 2] < 0) and np.all(qp[:, 2] > 0)
    assert np.allclose(kin_p.fk(qp), feet, atol=1e-9)


def test_nan_target_refused(kin):
    feet = kin.fk(kin.standing_joints(0.5))
    feet[0, 0] = float("nan")
    with pytest.raises(UnreachableError, match="not finite"):
        kin.ik(feet)
