"""Rotor assist while walking, as a pure controller: which thrust to ask of the FC, and when.

The companion never drives motors itself. It puts the FC in GUIDED_NOGPS and streams
SET_ATTITUDE_TARGET (ArduPilot's attitude-only guided control): a level attitude at the current
heading, and with ``GUID_OPTIONS`` bit 3 set the thrust field is the collective thrust as a
fraction of all rotors' maximum. The FC's own attitude controller then holds the body level
while the legs walk, and the rotors carry ``weight_fraction`` of the weight.

:class:`AssistRamp` is the hand-over schedule: spin up from 0 to the fraction over
``spin_up_s`` (the gait may start only once :meth:`AssistRamp.ready`), hold, and spin down over
``spin_down_s`` after the gait stops; a failsafe cuts to 0 at once. :func:`thrust_fraction`
turns a weight fraction into the FC's thrust field and refuses (typed error, never a clip) any
fraction at or above the lift-off cap.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from foundation.ardupilot import GUID_OPTIONS_THRUST_AS_THRUST
from foundation.errors import MorphoGearError
from foundation.units import GRAVITY_M_S2  # noqa: F401 (re-exported)

GUID_OPTIONS_DIRECT_THRUST = GUID_OPTIONS_THRUST_AS_THRUST   # thrust field is thrust, not climb rate


class AssistError(MorphoGearError, ValueError):
    """A rotor-assist request that must be refused (the reason says why)."""


def thrust_fraction(weight_fraction: float, *, mass_kg: float, rotor_count: int, max_thrust_n: float,
                    max_weight_fraction: float) -> float:
    """The SET_ATTITUDE_TARGET thrust (0..1 of all rotors' maximum) that carries
    ``weight_fraction`` of the robot's weight (linear rotor model: thrust = throttle x max).

    Raises:
        AssistError: a fraction that is not finite, negative, or above ``max_weight_fraction``
            (which itself must be below 1: the rotors must never lift the robot off).
    """
    if not 0.0 <= max_weight_fraction < 1.0:
        raise AssistError(f"max weight fraction {max_weight_fraction!r} must be in [0, 1)")
    if not (isinstance(weight_fraction, (int, float)) and math.isfinite(weight_fraction)) or weight_fraction < 0:
        raise AssistError(f"weight fraction must be a finite number >= 0, got {weight_fraction!r}")
    if weight_fraction > max_weight_fraction:
        raise AssistError(f"weight fraction {weight_fraction:.2f} above the limit {max_weight_fraction:.2f} "
                          "(the rotors must not lift the robot off)")
    thrust = weight_fraction * mass_kg * GRAVITY_M_S2 / (rotor_count * max_thrust_n)
    if thrust > 1.0:
        raise AssistError(f"weight fraction {weight_fraction:.2f} needs {thrust:.2f} of full thrust")
    return thrust


def level_quaternion(yaw_rad: float) -> tuple[float, float, float, float]:
    """Body -> NED quaternion (w, x, y, z) for roll = pitch = 0 at ``yaw_rad``."""
    return (math.cos(yaw_rad / 2.0), 0.0, 0.0, math.sin(yaw_rad / 2.0))


@dataclass
class AssistRamp:
    """Spin-up / hold / spin-down schedule of the weight fraction (pure: time in, fraction out).

    Phases: ``off`` -> :meth:`spin_up` -> ``up`` (ramping) -> ``hold`` -> :meth:`spin_down` ->
    ``down`` -> ``off``; :meth:`cut` goes to ``off`` at once (failsafe).
    """

    spin_up_s: float = 1.0
    spin_down_s: float = 1.0
    phase: str = "off"
    target: float = 0.0
    _from: float = 0.0
    _t0: float = 0.0

    def __post_init__(self):
        for name in ("spin_up_s", "spin_down_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise AssistError(f"{name} must be positive, got {v!r}")

    def spin_up(self, weight_fraction: float, now_s: float) -> None:
        self._from = self.fraction(now_s) if self.phase != "off" else 0.0
        self.target, self.phase, self._t0 = float(weight_fraction), "up", now_s

    def spin_down(self, now_s: float) -> None:
        if self.phase == "off":
            return
        self._from = self.fraction(now_s)
        self.phase, self._t0 = "down", now_s

    def cut(self) -> None:
        self.phase, self.target, self._from = "off", 0.0, 0.0

    def fraction(self, now_s: float) -> float:
        """The weight fraction to command now (updates the phase when a ramp ends)."""
        if self.phase == "off":
            return 0.0
        if self.phase == "hold":
            return self.target
        if self.phase == "up":
            a = (now_s - self._t0) / self.spin_up_s
            if a >= 1.0:
                self.phase = "hold"
                return self.target
            return self._from + (self.target - self._from) * max(a, 0.0)
        a = (now_s - self._t0) / self.spin_down_s
        if a >= 1.0:
            self.phase, self.target = "off", 0.0
            return 0.0
        return self._from * (1.0 - max(a, 0.0))

    def ready(self, now_s: float) -> bool:
        """True once the rotors carry the target fraction (the gait may start)."""
        self.fraction(now_s)
        return self.phase == "hold"

    def idle(self, now_s: float) -> bool:
        """True once spun down (the motors may be disarmed)."""
        self.fraction(now_s)
        return self.phase == "off"
