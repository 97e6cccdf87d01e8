"""Coupling the emulated bus to the simulated body: goals out to the physics, joint states back.

The real-time runner owns a :class:`~mav_sim_stub.fc.vehicle.Vehicle` (MuJoCo) and an emulator
built with a :class:`~mav_sim_stub.dynamixel.backend.JointStateBackend`. Each physics step it
calls :meth:`JointCoupling.step`: the goal registers the companion wrote become the vehicle's
joint targets (servos with torque off keep their last target; see ``torque_mask``), and the
vehicle's joint positions become what the servos report. Conversions use the params' servo map
(direction, zero offset), the same map the companion's driver uses, so a joint angle survives
the round trip companion -> bus -> physics -> bus -> companion to within one tick.
"""

from __future__ import annotations

import numpy as np

from companion.servo.joint_map import build_joint_map
from foundation.params import RobotParams
from mav_sim_stub.dynamixel.backend import JointStateBackend
from mav_sim_stub.dynamixel.emulator import DynamixelBusEmulator


class JointCoupling:
    """Joint-space view of an emulated bus for one robot.

    Raises:
        TypeError: if the emulator's backend does not take joint states from outside.
        KeyError: if a servo of the map is not on the emulated bus.
    """

    def __init__(self, robot: RobotParams, emulator: DynamixelBusEmulator):
        if not isinstance(emulator.backend, JointStateBackend):
            raise TypeError("couple an emulator built with a JointStateBackend "
                            "(DynamixelBusEmulator.from_robot(robot, backend=JointStateBackend(ids)))")
        self.emulator = emulator
        self.joints = build_joint_map(robot, emulator.protocol)
        for js in self.joints:
            emulator.servo(js.servo_id)

    def goals_rad(self) -> tuple[np.ndarray, np.ndarray]:
        """Goal positions as joint angles: legs (4, 3), grippers (4,), radians."""
        legs = np.zeros((4, 3))
        grips = np.zeros(4)
        for js in self.joints:
            q = js.to_joint_rad(self.emulator.goal_ticks(js.servo_id))
            if js.joint_index == 3:
                grips[js.leg_index] = q
            else:
                legs[js.leg_index, js.joint_index] = q
        return legs, grips

    def torque_mask(self) -> tuple[np.ndarray, np.ndarray]:
        """Which joints have torque on: legs (4, 3), grippers (4,), booleans."""
        legs = np.zeros((4, 3), dtype=bool)
        grips = np.zeros(4, dtype=bool)
        for js in self.joints:
            on = self.emulator.torque_enabled(js.servo_id)
            if js.joint_index == 3:
                grips[js.leg_index] = on
            else:
                legs[js.leg_index, js.joint_index] = on
        return legs, grips

    def set_joint_states(self, legs_rad, grippers_rad, loads=None) -> None:
        """Measured joint angles (legs (4, 3), grippers (4,), radians) become present positions;
        ``loads`` (legs (4, 3), grippers (4,), signed fractions of the stall torque, as
        :meth:`mav_sim_stub.physics.world.MujocoVehicle.joint_loads` gives them) the present
        load/current registers (in the servo's own direction of turning).

        Raises:
            ValueError: for wrong shapes or non-finite angles.
        """
        legs = np.asarray(legs_rad, dtype=float)
        grips = np.asarray(grippers_rad, dtype=float)
        if legs.shape != (4, 3) or grips.shape != (4,):
            raise ValueError(f"expected (4, 3) and (4,), got {legs.shape} and {grips.shape}")
        if not (np.all(np.isfinite(legs)) and np.all(np.isfinite(grips))):
            raise ValueError("joint states must be finite")
        load_legs, load_grips = (np.zeros((4, 3)), np.zeros(4)) if loads is None else loads
        for js in self.joints:
            if js.joint_index == 3:
                q, load = grips[js.leg_index], load_grips[js.leg_index]
            else:
                q, load = legs[js.leg_index, js.joint_index], load_legs[js.leg_index, js.joint_index]
            self.emulator.set_present_ticks(js.servo_id, js.to_ticks(float(q)),
                                            load_fraction=float(max(-1.0, min(1.0, js.direction * load))))

    def step(self, vehicle) -> None:
        """Goals to ``vehicle.set_joint_targets``, ``vehicle.joint_positions()`` back to the bus."""
        vehicle.set_joint_targets(*self.goals_rad())
        self.set_joint_states(*vehicle.joint_positions())
