"""ArduCopter's numbers that more than one floor relies on: flight-mode numbers, the
GUID_OPTIONS bit for SET_ATTITUDE_TARGET thrust, the landed states, the forced-arm magic.

The values are ArduCopter's (its ``mode.h`` Number enum, ``ModeGuided::Option`` and MAVLink's
MAV_LANDED_STATE); the FC stub implements a subset of the modes
(:class:`mav_sim_stub.fc.mode.Mode`), the companion and the params checks use the rest of
this table by name instead of repeating literals.
"""

from __future__ import annotations

from enum import IntEnum


class CopterMode(IntEnum):
    """ArduCopter flight-mode numbers (HEARTBEAT ``custom_mode``, DO_SET_MODE param2)."""

    STABILIZE = 0
    ACRO = 1
    ALT_HOLD = 2
    AUTO = 3
    GUIDED = 4
    LOITER = 5
    RTL = 6
    CIRCLE = 7
    LAND = 9
    POSHOLD = 16
    BRAKE = 17
    GUIDED_NOGPS = 20
    SMART_RTL = 21


# GUID_OPTIONS bit 3 (ArduCopter's ModeGuided::Option::SetAttitudeTarget_ThrustAsThrust): the
# thrust field of SET_ATTITUDE_TARGET is a collective thrust fraction 0..1 instead of a
# climb-rate demand (0.5 = hold altitude).
GUID_OPTIONS_THRUST_AS_THRUST = 1 << 3


def thrust_is_thrust(guid_options: int) -> bool:
    """Whether a GUID_OPTIONS value makes SET_ATTITUDE_TARGET thrust a direct thrust fraction."""
    return bool(int(guid_options) & GUID_OPTIONS_THRUST_AS_THRUST)


class LandedState(IntEnum):
    """MAV_LANDED_STATE as EXTENDED_SYS_STATE reports it."""

    UNDEFINED = 0
    ON_GROUND = 1
    IN_AIR = 2
    TAKEOFF = 3
    LANDING = 4


# MAV_CMD_COMPONENT_ARM_DISARM param2 that skips the prearm checks (and allows a disarm in flight)
FORCE_ARM_MAGIC = 21196
