"""The flight-mode base class, as ArduCopter's ``Mode`` (``mode.h`` / ``mode.cpp``).

Each flight mode is an object the firmware owns for its whole life (ArduCopter's
``copter.mode_land`` and friends): :meth:`FlightMode.enter` runs when the mode is entered
(ArduCopter's ``init()``; refusals raise :class:`~mav_sim_stub.fc.errors.CommandError`),
:meth:`FlightMode.run` once per FC loop while it is the current mode and returns the
controller's :class:`~mav_sim_stub.fc.control.Setpoint` (or None: landed and idle, the motors
at MOT_SPIN_ARM). The shared navigation state the modes hand to each other (the hold position
and heading, the position controller's target, a takeoff in progress) lives on the firmware, as ArduCopter
shares ``pos_control`` and ``wp_nav`` between its modes.

The helpers here are ArduCopter's base-class ones: flying to a position through the position
controller (:mod:`~mav_sim_stub.fc.pos_control`), and the landing run (``land_run_horizontal_control`` / ``land_run_vertical_control``) that LAND, RTL and
AUTO share.
"""

from __future__ import annotations

import math
from enum import IntEnum
from typing import TYPE_CHECKING

import numpy as np

from foundation.ardupilot import CopterMode
from mav_sim_stub.fc.control import Setpoint

if TYPE_CHECKING:
    from mav_sim_stub.fc.firmware import FlightController
    from mav_sim_stub.fc.sensors import Estimate


class Mode(IntEnum):
    """The ArduCopter modes the stub flies (custom_mode numbers of :class:`CopterMode`)."""

    STABILIZE = CopterMode.STABILIZE
    ALT_HOLD = CopterMode.ALT_HOLD
    AUTO = CopterMode.AUTO
    GUIDED = CopterMode.GUIDED
    LOITER = CopterMode.LOITER
    RTL = CopterMode.RTL
    LAND = CopterMode.LAND
    BRAKE = CopterMode.BRAKE
    GUIDED_NOGPS = CopterMode.GUIDED_NOGPS


class FlightMode:
    """One flight mode. Subclasses set the class attributes and override what they need.

    Class attributes (ArduCopter's ``Mode`` virtuals of the same meaning):
        number: the mode's :class:`Mode`.
        requires_position: ``requires_GPS()``: entering and arming need a position estimate.
        arming_allowed: ``allows_arming()`` from a ground station.
        guided_flag: HEARTBEAT base_mode carries MAV_MODE_FLAG_GUIDED_ENABLED.
    """

    number: Mode
    requires_position = False
    arming_allowed = False
    guided_flag = False

    def __init__(self, fc: FlightController):
        self.fc = fc

    @property
    def name(self) -> str:
        return self.number.name

    # -- life cycle
    def check_enter(self) -> None:
        """Refuse entry (raise CommandError) before anything changed. Default: accept."""

    def enter(self) -> None:
        """Set the mode's own state up; the firmware has already reset the shared hold target
        to the stopping point (position) and heading, and the position controller to the current
        position and velocity."""

    def run(self, est: Estimate, dt_s: float) -> Setpoint | None:
        """The setpoint for this loop, or None when landed and idle."""
        raise NotImplementedError

    def allows_arming(self) -> bool:
        return self.arming_allowed

    # -- what the land detector and telemetry ask of the current mode
    def is_taking_off(self) -> bool:
        return False

    def is_landing(self) -> bool:
        return False

    def on_land_complete(self) -> None:
        """The land detector declared the vehicle landed while this mode ran."""

    # -- shared helpers
    def position_setpoint(self, target_ned_m: np.ndarray, dt_s: float, yaw_rad: float | None = None) -> Setpoint:
        """Fly to a position: the position controller's target moves toward it (ArduCopter's
        input_pos_xyz) and the cascade tracks the target's position, velocity and acceleration."""
        fc = self.fc
        pc = fc.pos_control
        pos, vel, accel = pc.input_pos(target_ned_m, dt_s)
        return Setpoint(position_ned_m=pos, velocity_ned_m_s=vel, accel_ned_m_s2=accel, jerk_ned_m_s3=pc.jerk,
                        yaw_rad=fc.hold_yaw if yaw_rad is None else yaw_rad)

    def start_takeoff(self, target_z_ned_m: float) -> None:
        """Begin a climb to ``target_z_ned_m`` (NED down) above where the vehicle stands."""
        fc = self.fc
        fc.takeoff_z = target_z_ned_m
        fc.hold_pos = fc.est.position_ned_m.copy()
        fc.hold_yaw = fc.yaw_rad
        fc.pos_control.reset(fc.est.position_ned_m)
        fc.controller.reset()
        fc.set_land_complete(False)

    def land_run(self, est: Estimate, dt_s: float, xy_target: np.ndarray | None,
                 pause_until_s: float = -math.inf) -> Setpoint | None:
        """Descend at LAND_SPEED_HIGH (or WPNAV_SPEED_DN) down to LAND_ALT_LOW above home, then
        at LAND_SPEED. Horizontally: fly to ``xy_target`` (NED m), or with None brake to a stop
        and land there, as ArduCopter's land_run_horizontal_control (the target's velocity
        shaped to zero: the vehicle lands at its stopping point, it does not fly back to where
        the landing began). Before ``pause_until_s`` hold ``hold_pos`` (a failsafe's
        land-with-pause). None once landed."""
        fc = self.fc
        if fc.land_complete:
            return None
        if fc.time_s < pause_until_s:
            return self.position_setpoint(fc.hold_pos.copy(), dt_s)
        p = fc.params
        alt = fc.relative_alt_m()
        speed = p["LAND_SPEED"] / 100.0
        if alt > p["LAND_ALT_LOW"] / 100.0:
            speed = (p["LAND_SPEED_HIGH"] or p["WPNAV_SPEED_DN"]) / 100.0
        pc = fc.pos_control
        if xy_target is None:
            pc.input_vel_xy(0.0, 0.0, dt_s)
        else:
            pc.input_pos_xy(float(xy_target[0]), float(xy_target[1]), dt_s)
        pc.reset_z(est.position_ned_m[2], est.velocity_ned_m_s[2])    # vertical: the descent rate
        pos, vel, accel = pc.pos, pc.vel, pc.accel
        return Setpoint(position_ned_m=np.array([pos[0], pos[1], np.nan]),
                        velocity_ned_m_s=np.array([vel[0], vel[1], speed]),
                        accel_ned_m_s2=np.array([accel[0], accel[1], 0.0]),
                        jerk_ned_m_s3=np.array([pc.jerk[0], pc.jerk[1], 0.0]),
                        climb_rate_m_s=-speed, yaw_rad=fc.hold_yaw)
