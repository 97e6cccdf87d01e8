"""The servo bus of the lockstep runner: the companion's ServoBus on the MuJoCo joints, in process.

:class:`InProcessServoBus` implements :class:`companion.servo.interfaces.ServoBus` and
:class:`~companion.servo.interfaces.SplitReads` as the Dynamixel driver does, without the
bytes: goals go through the companion's servo map (its calibration folded in) to whole
encoder ticks and are refused beyond the joints' limits exactly as the driver refuses them
(:func:`companion.servo.joint_map.goals_to_ticks`); the ticks become the world's joint targets
through the servos' own map (the nominal one: the servos know nothing of the calibration),
as the real-time sim's emulator coupling does; present positions come back the same way,
whole ticks, so the companion sees what an encoder reports. The read schedule is the
driver's: a split read's request samples the joints (the servos sample once the instruction
packet has arrived, 0.26 ms for 12 servos at 1 Mbps: less than one physics step, so at the
request) and its collect, a control period later, returns them stamped with the request's
time; a read without the grippers reports their last read angles. Health reads give the servos' present load (the
actuator's output torque over its stall torque), the supply voltage and a temperature.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from companion.servo.faults import ServoPortError
from companion.servo.interfaces import JointFeedback, ServoHealth
from companion.servo.joint_map import JointServo, build_joint_map, goals_to_ticks
from foundation import control_table as ct
from foundation.params import RobotParams

SUPPLY_V = 12.0
TEMPERATURE_C = 35.0


class InProcessServoBus:
    """The 16 servos of ``robot`` on ``vehicle``'s joints (see the module doc).

    Args:
        companion_robot: the params the companion runs on (calibration folded into its map).
        world_robot: the params the servos were set up with (the nominal map).
        vehicle: the world (``set_joint_targets``, ``joint_positions``, ``joint_loads``).
        clock: the simulated clock (s).
    """

    def __init__(self, companion_robot: RobotParams, world_robot: RobotParams, vehicle,
                 clock: Callable[[], float]):
        protocol = companion_robot.bus.protocol
        self.joints: tuple[JointServo, ...] = build_joint_map(companion_robot, protocol)
        self._world = {js.servo_id: js for js in build_joint_map(world_robot, protocol)}
        self.vehicle = vehicle
        self.clock = clock
        self._legs = [js for js in self.joints if js.joint_index != 3]
        self._grips = [js for js in self.joints if js.joint_index == 3]
        self._last_grippers_rad = np.zeros(4)
        self._pending: tuple | None = None      # (kind, request time, what was read)
        self.torque = True
        self.stats = {"cycles": 0, "retries": 0, "reads": 0}
        self.last_goals_ticks: dict[int, int] = {}

    # ---- conversions through the two maps -----------------------------------------------------

    def _present_ticks(self, joints) -> dict[int, int]:
        legs, grips = self.vehicle.joint_positions()
        out = {}
        for js in joints:
            w = self._world[js.servo_id]
            q = grips[w.leg_index] if w.joint_index == 3 else legs[w.leg_index, w.joint_index]
            out[js.servo_id] = min(ct.TICKS_PER_REV - 1, max(0, w.to_ticks(float(q))))
        return out

    def _feedback(self, ticks: dict[int, int], t: float) -> JointFeedback:
        legs = np.zeros((4, 3))
        grips = self._last_grippers_rad.copy()
        for js in self.joints:
            if js.servo_id not in ticks:
                continue
            q = js.to_joint_rad(ticks[js.servo_id])
            if js.joint_index == 3:
                grips[js.leg_index] = q
            else:
                legs[js.leg_index, js.joint_index] = q
        self._last_grippers_rad = grips.copy()
        return JointFeedback(time_s=t, legs_rad=legs, grippers_rad=grips)

    def _health(self, ids) -> list[ServoHealth]:
        legs, grips = self.vehicle.joint_loads()
        out = []
        for js in self.joints:
            if js.servo_id not in ids:
                continue
            w = self._world[js.servo_id]
            load = grips[w.leg_index] if w.joint_index == 3 else legs[w.leg_index, w.joint_index]
            # the register reads the servo's own direction of turning
            out.append(ServoHealth(servo_id=js.servo_id, voltage_v=SUPPLY_V, temperature_c=TEMPERATURE_C,
                                   load_fraction=float(max(-1.0, min(1.0, w.direction * load))),
                                   hardware_error=0))
        return out

    # ---- ServoBus ------------------------------------------------------------------------------

    def write_goals(self, legs_rad, grippers_rad) -> None:
        """Goals to the joints, as one SyncWrite. Raises ValueError, ServoLimitError (nothing moves)."""
        ticks = goals_to_ticks(self.joints, legs_rad, grippers_rad)
        self._drop_pending()
        legs = np.zeros((4, 3))
        grips = np.zeros(4)
        for sid, t in ticks.items():
            w = self._world[sid]
            q = w.to_joint_rad(t)
            if w.joint_index == 3:
                grips[w.leg_index] = q
            else:
                legs[w.leg_index, w.joint_index] = q
        self.vehicle.set_joint_targets(legs, grips)
        self.last_goals_ticks = ticks
        self.stats["cycles"] += 1

    def read_feedback(self, include_grippers: bool = True) -> JointFeedback:
        self._drop_pending()
        self.stats["reads"] += 1
        joints = self.joints if include_grippers else self._legs
        return self._feedback(self._present_ticks(joints), self.clock())

    def read_health(self, servo_ids: list[int] | None = None) -> list[ServoHealth]:
        self._drop_pending()
        return self._health(set(servo_ids) if servo_ids is not None else {js.servo_id for js in self.joints})

    def set_torque(self, enabled: bool) -> None:
        self.torque = bool(enabled)

    def close(self) -> None:
        self._pending = None

    # ---- SplitReads ----------------------------------------------------------------------------

    def _request(self, kind: str, sample) -> None:
        if self._pending is not None:
            raise ServoPortError(f"a {self._pending[0]} read is already pending: collect it first")
        self._pending = (kind, self.clock(), sample)

    def request_feedback(self, include_grippers: bool = True) -> None:
        self._request("positions", self._present_ticks(self.joints if include_grippers else self._legs))

    def collect_feedback(self) -> JointFeedback:
        _, t, ticks = self._take("positions")
        self.stats["reads"] += 1
        return self._feedback(ticks, t)

    def request_health(self, servo_ids: list[int] | None = None) -> None:
        ids = set(servo_ids) if servo_ids is not None else {js.servo_id for js in self.joints}
        self._request("health", self._health(ids))

    def collect_health(self) -> list[ServoHealth]:
        return self._take("health")[2]

    def _take(self, kind: str):
        if self._pending is None or self._pending[0] != kind:
            raise ServoPortError(f"no {kind} read is pending"
                                 + (f" (a {self._pending[0]} read is)" if self._pending else ""))
        p, self._pending = self._pending, None
        return p

    def _drop_pending(self) -> None:
        self._pending = None
