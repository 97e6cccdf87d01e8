"""Rotor-assisted walking in lockstep: the FC stub and the gait engine on one MuJoCo world.

:class:`AssistDriver` wraps a :class:`mav_sim_stub.physics.gait_driver.GaitDriver` as the
lockstep controller and plays the companion's part of the hand-over, in process: FC to
GUIDED_NOGPS, arm, spin the rotors up to the assist fraction (SET_ATTITUDE_TARGET handed to
``fc.handle``: level at the current heading, thrust per :func:`modes.stabilise.assist.
thrust_fraction`, GUID_OPTIONS bit 3 set so the thrust is a direct thrust fraction) at
``stream_rate_hz``, start the gait only once spun up, spin down after the gait stands, then
disarm. The :class:`mav_sim_stub.physics.LockstepRunner` steps the FC at its 400 Hz loop
between the 200 Hz gait ticks (``LockstepRunner(vehicle, fc=fc)``).

:class:`EnergyMeter` integrates the FC battery model's terminal power (V x I) after every FC
step, split into the walk window (first gait command to standing again) and the rest.
"""

from __future__ import annotations

import math

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from foundation.ardupilot import thrust_is_thrust
from mav_sim_stub.physics.lockstep import ControlOutput
from modes.stabilise.assist import GRAVITY_M_S2, AssistRamp, level_quaternion, thrust_fraction

MODE_GUIDED_NOGPS = 20


class AssistDriver:
    """Lockstep controller: rotor assist around a gait driver (see module docstring).

    Args:
        gait_driver: the GaitDriver (its own settle time still applies before the walk).
        fc: the FlightController flying the same vehicle (GUID_OPTIONS must have bit 3).
        weight_fraction: share of the weight the rotors carry during the walk (0 = no assist:
            the FC is never armed and this is the plain gait driver).
        max_weight_fraction: refusal limit (below 1).
        spin_up_s, spin_down_s: ramp times; stream_rate_hz: SET_ATTITUDE_TARGET rate.

    Raises:
        AssistError: a fraction above the limit, bad ramp times.
        ValueError: GUID_OPTIONS without bit 3 (the thrust would be a climb-rate demand).
    """

    def __init__(self, gait_driver, fc, weight_fraction: float, *, max_weight_fraction: float,
                 spin_up_s: float = 1.0, spin_down_s: float = 1.0, stream_rate_hz: float = 20.0):
        af = fc.airframe
        self.thrust_per_fraction = af.mass_kg * GRAVITY_M_S2 / (af.rotor_count * af.max_thrust_n)
        thrust_fraction(weight_fraction, mass_kg=af.mass_kg, rotor_count=af.rotor_count,
                        max_thrust_n=af.max_thrust_n, max_weight_fraction=max_weight_fraction)
        if weight_fraction > 0 and not thrust_is_thrust(fc.params.int("GUID_OPTIONS")):
            raise ValueError("rotor assist needs GUID_OPTIONS bit 3 (direct thrust) on the FC")
        self.driver = gait_driver
        self.fc = fc
        self.weight_fraction = float(weight_fraction)
        self.ramp = AssistRamp(spin_up_s, spin_down_s)
        self._period_s = 1.0 / stream_rate_hz
        self._next_send_s = 0.0
        self._enc = mavlink.MAVLink(None, srcSystem=1, srcComponent=191)
        self._dec = mavlink.MAVLink(None)
        self.phase = "idle" if weight_fraction > 0 else "walk"
        self.walk_start_s: float | None = None
        self.walk_end_s: float | None = None
        self.sent = 0
        self._stand = gait_driver.engine.standing_joints()
        self._grips = gait_driver._grips

    @property
    def walking(self) -> bool:
        """True from the first gait command until the gait stands again."""
        return self.walk_start_s is not None and self.walk_end_s is None

    def _send(self, now_s: float) -> None:
        frac = self.ramp.fraction(now_s)
        q = level_quaternion(self.fc.yaw_rad)
        msg = self._enc.set_attitude_target_encode(int(now_s * 1000), 1, 1, 0b0000_0111, q, 0, 0, 0,
                                                   frac * self.thrust_per_fraction)
        self.fc.handle(self._dec.decode(bytearray(msg.pack(self._enc))))   # as off the wire
        self.sent += 1

    def _stream(self, now_s: float) -> None:
        if now_s + 1e-9 >= self._next_send_s:
            self._send(now_s)
            self._next_send_s = now_s + self._period_s
        self.fc.outgoing()          # nobody listens in lockstep: drop the FC's messages

    def tick(self, time_s: float) -> ControlOutput:
        fc = self.fc
        if self.phase == "idle":
            fc.set_mode(MODE_GUIDED_NOGPS)
            fc.arm()
            self.ramp.spin_up(self.weight_fraction, time_s)
            self.phase = "spin_up"
        if self.phase == "spin_up":
            self._stream(time_s)
            if self.ramp.ready(time_s) and time_s >= self.driver._settle_s - 1e-9:
                self.phase = "walk"
            else:
                return ControlOutput(self._stand, self._grips)
        if self.phase == "walk":
            if self.weight_fraction > 0:
                self._stream(time_s)
            out = self.driver.tick(time_s)
            if self.walk_start_s is None and self.driver.walk_start_s is not None:
                self.walk_start_s = self.driver.walk_start_s
            if not out.done:
                return out
            self.walk_end_s = time_s
            if self.weight_fraction == 0:
                return out
            self.ramp.spin_down(time_s)
            self.phase = "spin_down"
        if self.phase == "spin_down":
            self._stream(time_s)
            if self.ramp.idle(time_s):
                self._send(time_s)          # thrust 0 before disarming
                fc.disarm("rotor assist done")
                fc.outgoing()
                self.phase = "done"
                return ControlOutput(self._stand, self._grips, done=True)
            return ControlOutput(self._stand, self._grips)
        return ControlOutput(self._stand, self._grips, done=True)


class EnergyMeter:
    """Battery energy (Wh) from the FC battery model, integrated after each FC step."""

    def __init__(self, window_fn):
        self._window = window_fn        # () -> True while the walk runs
        self.walk_wh = 0.0
        self.total_wh = 0.0
        self.walk_s = 0.0
        self.peak_thrust_n = 0.0
        self.walk_thrust_ns = 0.0           # rotor thrust integrated over the walk window (N s)
        self.landed_throughout = True       # the FC's landed detector never saw a lift-off

    def __call__(self, fc, dt_s: float) -> None:
        r = fc.battery.reading()
        e = r.voltage_v * r.current_a * dt_s / 3600.0
        self.total_wh += e
        if self._window():
            self.walk_wh += e
            self.walk_s += dt_s
        thrust = float(np.sum(fc.vehicle.rotor_thrust_n()))
        if self._window():
            self.walk_thrust_ns += thrust * dt_s
        self.peak_thrust_n = max(self.peak_thrust_n, thrust)
        self.landed_throughout = self.landed_throughout and fc.land_complete


def roll_pitch_rad(q_wxyz) -> tuple[float, float]:
    """Roll and pitch (rad) of a body -> NED quaternion."""
    w, x, y, z = (float(v) for v in q_wxyz)
    roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))
    return roll, pitch
