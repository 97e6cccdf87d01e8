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
from companion.servo.joint_map import JointServo, ServoMapArrays, build_joint_map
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
        self._ours = ServoMapArrays(self.joints)
        world = {js.servo_id: js for js in build_joint_map(world_robot, protocol)}
        self._world = ServoMapArrays(tuple(world[js.servo_id] for js in self.joints))   # the same order
        self.vehicle = vehicle
        self.clock = clock
        self._grip = np.array([js.joint_index == 3 for js in self.joints])
        self._last_flat = np.zeros(16)          # the last angles read, flat (legs raveled, grippers)
        self._pending: tuple | None = None      # (kind, request time, what was read)
        self.torque = True
        self.stats = {"cycles": 0, "retries": 0, "reads": 0}
        self._ids = frozenset(self._ours.ids)

    # ---- conversions through the two maps -----------------------------------------------------

    def _present_ticks(self, include_grippers: bool) -> tuple[np.ndarray, np.ndarray]:
        """(ticks in map order, which servos were read)."""
        legs, grips = self.vehicle.joint_positions()
        ticks = self._world.flat_to_ticks(np.concatenate((np.ravel(legs), grips)))
        return ticks, (np.ones(16, bool) if include_grippers else ~self._grip)

    def _feedback(self, sample: tuple[np.ndarray, np.ndarray], t: float) -> JointFeedback:
        ticks, read = sample
        flat = self._ours.ticks_to_flat(ticks)
        keep = np.zeros(16, bool)
        keep[self._ours.flat] = read
        self._last_flat = np.where(keep, flat, self._last_flat)
        return JointFeedback(time_s=t, legs_rad=self._last_flat[:12].reshape(4, 3).copy(),
                             grippers_rad=self._last_flat[12:].copy())

    def _health(self, ids) -> list[ServoHealth]:
        legs, grips = self.vehicle.joint_loads()
        loads = np.concatenate((np.ravel(legs), grips))[self._world.flat] * self._world.direction
        # the register reads the servo's own direction of turning
        return [ServoHealth(servo_id=sid, voltage_v=SUPPLY_V, temperature_c=TEMPERATURE_C,
                            load_fraction=float(max(-1.0, min(1.0, load))), hardware_error=0)
                for sid, load in zip(self._ours.ids, loads.tolist(), strict=True) if sid in ids]

    # ---- ServoBus ------------------------------------------------------------------------------

    def write_goals(self, legs_rad, grippers_rad) -> None:
        """Goals to the joints, as one SyncWrite. Raises ValueError, ServoLimitError (nothing moves)."""
        ticks = self._ours.goals_to_ticks(legs_rad, grippers_rad)
        self._drop_pending()
        flat = self._world.ticks_to_flat(ticks)
        self.vehicle.set_joint_targets(flat[:12].reshape(4, 3), flat[12:])
        self.last_ticks = ticks
        self.stats["cycles"] += 1

    @property
    def last_goals_ticks(self) -> dict[int, int]:
        """The last goals written, ticks per servo id (as the driver keeps them)."""
        t = getattr(self, "last_ticks", None)
        return {} if t is None else dict(zip(self._ours.ids, t.tolist(), strict=True))

    def read_feedback(self, include_grippers: bool = True) -> JointFeedback:
        self._drop_pending()
        self.stats["reads"] += 1
        return self._feedback(self._present_ticks(include_grippers), self.clock())

    def read_health(self, servo_ids: list[int] | None = None) -> list[ServoHealth]:
        self._drop_pending()
        return self._health(set(servo_ids) if servo_ids is not None else self._ids)

    def set_torque(self, enabled: bool) -> None:
        self.torque = bool(enabled)

    def reboot(self, servo_id: int) -> None:
        """Nothing latches in the lockstep world: a reboot is a pause (the body waits it out)."""
        self._drop_pending()
        self.stats["reboots"] = self.stats.get("reboots", 0) + 1

    def torque_on(self, servo_id: int) -> None:
        pass

    def close(self) -> None:
        self._pending = None

    # ---- SplitReads ----------------------------------------------------------------------------

    def _request(self, kind: str, sample) -> None:
        if self._pending is not None:
            raise ServoPortError(f"a {self._pending[0]} read is already pending: collect it first")
        self._pending = (kind, self.clock(), sample)

    def request_feedback(self, include_grippers: bool = True) -> None:
        self._request("positions", self._present_ticks(include_grippers))

    def collect_feedback(self) -> JointFeedback:
        _, t, ticks = self._take("positions")
        self.stats["reads"] += 1
        return self._feedback(ticks, t)

    def request_health(self, servo_ids: list[int] | None = None) -> None:
        self._request("health", self._health(set(servo_ids) if servo_ids is not None else self._ids))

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
