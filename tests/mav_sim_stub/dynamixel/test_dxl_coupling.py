"""Joint coupling between the emulated bus and a body: driver goals reach the physics and back."""

import math

import numpy as np
import pytest

from companion.servo.driver import DynamixelBus
from mav_sim_stub.dynamixel import DynamixelBusEmulator, JointStateBackend
from mav_sim_stub.dynamixel.coupling import JointCoupling

pytestmark = pytest.mark.timeout(30)


class LaggingJoints:
    """A stand-in body (unit-test neighbour): each joint moves halfway to its target per step."""

    def __init__(self):
        self.legs = np.zeros((4, 3))
        self.grips = np.zeros(4)
        self.targets = (np.zeros((4, 3)), np.zeros(4))

    def set_joint_targets(self, legs_rad, grippers_rad):
        self.targets = (np.array(legs_rad), np.array(grippers_rad))

    def joint_positions(self):
        self.legs += 0.5 * (self.targets[0] - self.legs)
        self.grips += 0.5 * (self.targets[1] - self.grips)
        return self.legs.copy(), self.grips.copy()


def test_goals_round_trip_through_the_physics(robot):
    emu = DynamixelBusEmulator.from_robot(robot, wire_time=False,
                                          backend=JointStateBackend([s.id for s in robot.servos]))
    emu.start()
    try:
        coupling = JointCoupling(robot, emu)
        body = LaggingJoints()
        legs = np.array([[0.2, math.radians(-25), math.radians(-65)]] * 4)
        grips = np.full(4, math.radians(30))
        with DynamixelBus(robot, emu.path, latency_timer_ms=16.0) as bus:
            bus.write_goals(legs, grips)
            bus.read_feedback()                        # fence the SyncWrite
            got_legs, got_grips = coupling.goals_rad()
            np.testing.assert_allclose(got_legs, legs, atol=2 * math.pi / 4096)
            np.testing.assert_allclose(got_grips, grips, atol=2 * math.pi / 4096)
            assert coupling.torque_mask()[0].all()
            coupling.step(body)
            fb = bus.read_feedback()
            np.testing.assert_allclose(fb.legs_rad, 0.5 * legs, atol=2 * math.pi / 4096)
            for _ in range(20):
                coupling.step(body)
            fb = bus.read_feedback()
            np.testing.assert_allclose(fb.legs_rad, legs, atol=2 * math.pi / 4096)
            np.testing.assert_allclose(fb.grippers_rad, grips, atol=2 * math.pi / 4096)
        with pytest.raises(ValueError):
            coupling.set_joint_states(np.zeros((4, 2)), np.zeros(4))
    finally:
        emu.stop()


def test_coupling_needs_a_joint_state_backend(robot):
    emu = DynamixelBusEmulator.from_robot(robot, wire_time=False)
    with pytest.raises(TypeError):
        JointCoupling(robot, emu)
