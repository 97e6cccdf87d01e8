"""A calibrated companion's goals at its joint limits are goals the world's servos take."""

from __future__ import annotations

import numpy as np

from companion.servo.joint_map import build_joint_map
from foundation.params import Calibration, apply_calibration, load_robot
from mav_sim_stub.experiments.trial import calibrated_goal_limit_shift_rad


def test_a_joint_at_its_limit_through_the_calibrated_map_is_inside_the_shifted_world_limits():
    robot = load_robot()
    offsets = np.radians([[-0.419, 0.2, -0.1], [-0.536, -0.3, 0.25], [0.913, 0.1, 0.0], [0.109, -0.2, 0.3]])
    cal = Calibration(path="", source="test", created_utc="", method="test", hip_yaw_sigma_rad=0.0,
                      offsets_rad=offsets)
    companion_map = build_joint_map(apply_calibration(robot, cal), robot.bus.protocol)
    world_map = {(js.leg_index, js.joint_index): js for js in build_joint_map(robot, robot.bus.protocol)}
    shift = calibrated_goal_limit_shift_rad(cal)
    tick_rad = 2 * np.pi / 4096
    outside_unshifted = 0
    for js in companion_map:
        if js.joint_index == 3:
            continue
        w = world_map[(js.leg_index, js.joint_index)]
        for limit in (js.lower_rad, js.upper_rad):
            # the companion's goal at its limit, as ticks on the wire, as the world's goal
            goal = w.to_joint_rad(js.to_ticks(limit))
            lo = w.lower_rad + shift[js.leg_index, js.joint_index]
            hi = w.upper_rad + shift[js.leg_index, js.joint_index]
            assert lo - tick_rad <= goal <= hi + tick_rad
            outside_unshifted += not (w.lower_rad - tick_rad <= goal <= w.upper_rad + tick_rad)
    assert outside_unshifted >= 8          # without the shift the world refused half of them
