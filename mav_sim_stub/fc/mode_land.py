"""LAND (ArduCopter ``mode_land.cpp``): brake to a stop horizontally and land there (the
stopping point, not where LAND began: entered at speed, the vehicle does not fly back),
descending at the landing speeds meanwhile; disarm once the land detector reports it landed.

Entered by a failsafe, LAND first holds position for :data:`LAND_PAUSE_S` (ArduCopter's
land-with-pause, LAND_WITH_DELAY_MS), then descends.
"""

from __future__ import annotations

import math

from mav_sim_stub.fc.mode import FlightMode, Mode

LAND_PAUSE_S = 4.0


class ModeLand(FlightMode):
    number = Mode.LAND

    def __init__(self, fc):
        super().__init__(fc)
        self.pause_until_s = -math.inf

    def enter(self):
        self.pause_until_s = -math.inf        # a failsafe sets it after entering LAND

    def pause(self, seconds: float = LAND_PAUSE_S) -> None:
        """Hold position for ``seconds`` before descending (a failsafe's landing)."""
        self.pause_until_s = self.fc.time_s + seconds

    def run(self, est, dt_s):
        return self.land_run(est, dt_s, None, self.pause_until_s)

    def is_landing(self) -> bool:
        return True

    def on_land_complete(self) -> None:
        if self.fc.armed:
            self.fc.disarm("Land complete")
