"""The land detector (ArduCopter ``land_detector.cpp``): when the vehicle counts as landed.

Landed (``land_complete``) is declared after :data:`LAND_DETECT_S` of: at least two feet on the
ground, speed under :data:`LANDED_SPEED_M_S`, low thrust and no takeoff in progress. Low thrust
is ArduCopter's test for attitude targets that set the thrust themselves (rotor-assisted
walking, STABILIZE): the collective below ``get_non_takeoff_throttle()``, half the hover
throttle (MOT_THST_HOVER); for the stub's own position-controlled landings it is the collective
below 95 % of the weight (its controllers do not wind the throttle down to the lower limit on
touchdown as ArduCopter's do).

Landed is cleared when no foot touches for :data:`AIRBORNE_S`, or, for direct-thrust targets,
at once when the collective rises above the non-takeoff throttle (ArduCopter: "if throttle
output is high then clear landing flag"; rotor-assisted walking above about half the weight
reads as flying). The first touch of a landing records its vertical speed
(``touchdown_speed_m_s``, down-positive). On landing the current mode is told
(:meth:`~.mode.FlightMode.on_land_complete`: LAND, RTL and AUTO disarm).
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

from foundation.units import GRAVITY_M_S2

if TYPE_CHECKING:
    from mav_sim_stub.fc.firmware import FlightController
    from mav_sim_stub.fc.sensors import Estimate

LAND_DETECT_S = 0.5
LANDED_SPEED_M_S = 0.25
AIRBORNE_S = 0.2
POSITION_CONTROL_LOW_THRUST = 0.95      # of the weight: the stub's own landings


class LandDetector:
    """Landed state of one firmware; :meth:`update` once per FC loop."""

    def __init__(self, fc: FlightController, feet_in_contact: int):
        self.fc = fc
        self.land_complete = True
        self.touchdown_speed_m_s: float | None = None
        self._land_timer_s = 0.0
        self._air_timer_s = 0.0
        self._prev_contacts = feet_in_contact
        af = fc.airframe
        self._weight_n = af.mass_kg * GRAVITY_M_S2

    def non_takeoff_thrust_n(self) -> float:
        """ArduCopter's get_non_takeoff_throttle(), as collective thrust (N)."""
        af = self.fc.airframe
        return 0.5 * self.fc.params["MOT_THST_HOVER"] * af.rotor_count * af.max_thrust_n

    def update(self, est: Estimate, dt_s: float) -> None:
        fc = self.fc
        vn, ve, vd = est.velocity_ned_m_s.tolist()
        speed = math.sqrt(vn * vn + ve * ve + vd * vd)
        non_takeoff_n = self.non_takeoff_thrust_n()
        direct = fc.thrust_direct
        collective = fc.collective_n
        thrust_low = (not fc.armed) or collective < (
            non_takeoff_n if direct else POSITION_CONTROL_LOW_THRUST * self._weight_n)
        feet = est.feet_in_contact
        if feet >= 1 and self._prev_contacts == 0 and fc.armed \
                and self.touchdown_speed_m_s is None:   # the first touch, not a later bounce
            self.touchdown_speed_m_s = vd   # down-positive
        self._prev_contacts = feet
        if not self.land_complete:
            if feet >= 2 and speed < LANDED_SPEED_M_S and thrust_low and fc.takeoff_z is None:
                self._land_timer_s += dt_s
                if self._land_timer_s >= LAND_DETECT_S:
                    self.set_landed(True)
            else:
                self._land_timer_s = 0.0
        elif fc.armed and direct and collective > non_takeoff_n:
            self.set_landed(False)
        elif feet == 0:
            self._air_timer_s += dt_s
            if self._air_timer_s > AIRBORNE_S:
                self.set_landed(False)
        else:
            self._air_timer_s = 0.0

    def set_landed(self, landed: bool) -> None:
        """Set the landed state (the detector's verdict, or a mode's takeoff)."""
        self.land_complete = landed
        self._land_timer_s = 0.0
        self._air_timer_s = 0.0
        if landed:
            self.fc.flightmode.on_land_complete()
        else:
            self.touchdown_speed_m_s = None
