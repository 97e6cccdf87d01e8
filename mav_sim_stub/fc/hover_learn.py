"""Hover-throttle learning, as ArduCopter does it (MOT_HOVER_LEARN, MOT_THST_HOVER).

ArduCopter's vertical controller feeds forward the throttle it expects to hover with,
``MOT_THST_HOVER``; with ``MOT_HOVER_LEARN`` 1 (learn) or 2 (learn and save) it keeps that value
a first-order filter of the throttle it actually flies with, time constant
:data:`THST_HOVER_TC_S` (10 s), held within :data:`THST_HOVER_MIN` .. :data:`THST_HOVER_MAX`
(0.125 .. 0.6875), but only while it truly hovers: armed and not landed, in a mode that controls
the throttle itself (not a manual-throttle one), with no climb or descent asked, climbing or
sinking slower than 0.6 m/s, and roll and pitch within 5 deg.

The stub does the same: the vehicle then flies with the mass it carries as its hover throttle
shows it (``FlightController`` gives the cascade the mass ``MOT_THST_HOVER`` implies), so an
object the legs pick up makes the learnt hover throttle rise over some tens of seconds in
flight, as a real ArduCopter's would. Pure: the caller says whether the vehicle hovers.
"""

from __future__ import annotations

import math

THST_HOVER_TC_S = 10.0
THST_HOVER_MIN = 0.125
THST_HOVER_MAX = 0.6875
MAX_CLIMB_M_S = 0.6           # |vertical speed| under this (ArduCopter: 60 cm/s)
MAX_LEAN_RAD = math.radians(5.0)
LEARN_OFF, LEARN, LEARN_AND_SAVE = 0, 1, 2


def hovering(armed: bool, landed: bool, manual_throttle: bool, climb_asked_m_s: float,
             climb_m_s: float, roll_rad: float, pitch_rad: float) -> bool:
    """Whether the throttle now is a hover throttle (see the module doc)."""
    return (armed and not landed and not manual_throttle and abs(climb_asked_m_s) < 1e-6
            and abs(climb_m_s) < MAX_CLIMB_M_S and abs(roll_rad) < MAX_LEAN_RAD and abs(pitch_rad) < MAX_LEAN_RAD)


def learn(hover: float, throttle: float, dt_s: float) -> float:
    """``MOT_THST_HOVER`` after ``dt_s`` s more of hovering at ``throttle`` (0..1).

    Raises:
        ValueError: a non-positive or non-finite ``dt_s``, a non-finite throttle.
    """
    if not (math.isfinite(dt_s) and dt_s > 0):
        raise ValueError(f"dt must be a positive number of seconds, got {dt_s!r}")
    if not math.isfinite(throttle):
        raise ValueError(f"throttle must be finite, got {throttle!r}")
    h = hover + dt_s / (dt_s + THST_HOVER_TC_S) * (throttle - hover)
    return min(THST_HOVER_MAX, max(THST_HOVER_MIN, h))
