"""The lockstep runner: scripted joint motion moves the body, runs are deterministic, falls and
refusals end the run with a reason."""

from __future__ import annotations

import math

import numpy as np
import pytest

from foundation.params import load_robot
from mav_sim_stub.physics import (
    ErrorModel,
    LockstepRunner,
    MujocoVehicle,
    ScriptedController,
    StartPose,
)

THETA1 = math.radians(30)


@pytest.fixture(scope="module")
def robot():
    return load_robot()


def _sway(v):
    q0 = v.kin.standing_joints(THETA1)

    def fn(t):
        q = q0.copy()
        q[:, 0] = math.radians(10) * math.sin(2 * math.pi * 0.5 * t)   # all hips yaw together
        return q
    return fn


def test_scripted_run_records_mocap_at_100_hz_and_turns_the_body(robot):
    v = MujocoVehicle(robot, StartPose.standing(robot, THETA1))
    log = LockstepRunner(v).run(ScriptedController(_sway(v), np.full(4, robot.gripper.closed_rad), 1.0), 5.0)
    assert log.status == "completed", log.reason
    dt = np.diff(log.mocap_time_s[:-1])
    np.testing.assert_allclose(dt, 0.01, atol=1e-9)
    # yawing all four hips about fixed feet turns the body the other way (up to ~10 deg)
    assert np.max(np.abs(log.mocap_yaw_rad)) > math.radians(3)


def test_runs_are_deterministic_for_a_seed(robot):
    def once():
        v = MujocoVehicle(robot, StartPose.standing(robot, THETA1), errors=ErrorModel().draw(2), play_seed=1)
        return LockstepRunner(v, mocap_seed=3).run(
            ScriptedController(_sway(v), np.full(4, robot.gripper.closed_rad), 0.6), 5.0)

    a, b = once(), once()
    assert np.array_equal(a.mocap_ned_m, b.mocap_ned_m)


def test_torque_off_ends_the_run_as_fallen(robot):
    v = MujocoVehicle(robot, StartPose.standing(robot, THETA1))
    v.set_torque(False)
    log = LockstepRunner(v).run(
        ScriptedController(lambda t: v.kin.standing_joints(THETA1), np.zeros(4), 10.0), 10.0)
    assert log.status == "fell"
    assert "fell" in log.reason and log.sim_time_s < 3.0


def test_an_out_of_limit_goal_ends_the_run_as_refused(robot):
    v = MujocoVehicle(robot, StartPose.standing(robot, THETA1))

    def fn(t):
        q = v.kin.standing_joints(THETA1)
        q[0, 0] = math.radians(40) if t > 0.1 else 0.0
        return q
    log = LockstepRunner(v).run(ScriptedController(fn, np.zeros(4), 1.0), 2.0)
    assert log.status == "refused" and "right_front.hip_yaw" in log.reason


def test_timeout_is_reported(robot):
    v = MujocoVehicle(robot, StartPose.standing(robot, THETA1))
    log = LockstepRunner(v).run(ScriptedController(lambda t: v.kin.standing_joints(THETA1),
                                                   np.zeros(4), 100.0), 0.2)
    assert log.status == "timeout"
