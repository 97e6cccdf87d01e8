"""The limb planner on its own: what it checks, which moves it plans, what it holds."""

import math

import numpy as np
import pytest

from modes.errors import GaitError, GaitReachError
from modes.grasp.limb import LimbCommand, LimbPlanner
from modes.walk.kinematics import KinematicsError, LegKinematics


@pytest.fixture
def planner(robot):
    kin = LegKinematics.from_params(robot)
    q_stand = kin.standing_joints(math.radians(25.0))

    def solve(feet, what):
        try:
            return kin.ik(feet)
        except KinematicsError as exc:
            raise GaitReachError(what, exc) from None

    speed = np.full((4, 3), 3.0)
    return LimbPlanner(kin.names, kin.mount_rad, kin.fk, solve, kin.fk(q_stand), speed, 0.005, 200, 0.05, kin.femur_m)


@pytest.mark.parametrize("cmd,words", [
    (LimbCommand(4, (0.3, 0.3, 0.3)), "leg index 4 must be 0..3"),
    (LimbCommand(0, (0.3, 0.3, 0.3), speed_fraction=0.0), "speed fraction"),
    (LimbCommand(0, (0.3, 0.3, 0.3), shift_m=0.2), "shift"),
])
def test_bad_values_are_refused_by_name(planner, cmd, words):
    with pytest.raises(GaitError, match=words):
        planner.check(cmd)


def test_out_shifts_the_body_then_lifts_the_limb_and_holds_it(planner):
    target = (0.36, 0.36, 0.28)
    plan = planner.plan(LimbCommand(0, target), None)
    shift, lift = plan.moves
    assert shift.n_ticks == 200                                  # all four feet blend together
    feet, q, contacts = shift.fn(shift.n_ticks - 1)
    assert q is None and contacts.all()
    m = np.array([math.cos(planner.mount_rad[0]), math.sin(planner.mount_rad[0])])
    assert np.allclose(feet[:, :2] - planner.standing_feet_m[:, :2], 0.05 * m)   # feet toward the limb
    feet, q, contacts = lift.fn(lift.n_ticks - 1)
    assert feet is None and list(contacts) == [False, True, True, True]
    assert np.allclose(planner.fk(q)[0], target, atol=1e-9)
    assert plan.hold.leg == 0 and np.allclose(plan.hold.joints_rad, q)
    assert plan.summary["duration_s"] == pytest.approx((shift.n_ticks + lift.n_ticks) * 0.005)
    # the lift stays inside the speeds the planner was given
    qs = np.array([lift.fn(k)[1] for k in range(lift.n_ticks)])
    assert np.abs(np.diff(qs, axis=0)).max() / 0.005 <= 3.0 + 1e-9


def test_back_to_stance_lowers_the_limb_then_unshifts(planner):
    out = planner.plan(LimbCommand(0, (0.36, 0.36, 0.28)), None)
    back = planner.plan(LimbCommand(0, None), out.hold)
    lower, unshift = back.moves
    assert back.hold is None
    _, q, contacts = lower.fn(lower.n_ticks - 1)
    assert contacts.all()
    feet, _, _ = unshift.fn(unshift.n_ticks - 1)
    assert np.allclose(feet, planner.standing_feet_m)
    assert planner.plan(LimbCommand(0, None), None).summary["already"] is True


def test_unreachable_or_malformed_targets(planner):
    with pytest.raises(GaitReachError, match="right_front: hip_pitch"):
        planner.plan(LimbCommand(0, (0.30, 0.30, 0.15)), None)
    with pytest.raises(GaitError, match="three finite"):
        planner.plan(LimbCommand(0, (0.3, float("nan"), 0.3)), None)
