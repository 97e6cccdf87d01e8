"""Line keeping's requests, handed to the gait engine on the control thread.

:class:`companion.line_keeping.LineKeeper` (another thread) asks for a body offset since the walk
began (:meth:`TrimGate.request_trim`) and for per-cycle corrections
(:meth:`TrimGate.request_correction`); the latest request of each wins. Each tick
:meth:`TrimGate.apply` hands them to the engine while it walks:

- a trim becomes ``GaitEngine.trim`` less what the engine has handed over already, within the
  command's bounds (:func:`modes.walk.follow.trim_request`; a request beyond them is counted as
  saturated); a trim the rest of the cycle cannot take is refused by the engine, and smaller
  shares of the step toward it are tried (:data:`modes.walk.follow.TRIM_FALLBACK_SHARES`)
  before the present target is kept;
- a correction goes to ``GaitEngine.correct`` (the next cycle's step shifted, the body turned).

Every outcome is counted in the loop's :class:`~companion.leg_loop.rate_loop.LoopStats`.
"""

from __future__ import annotations

from companion.leg_loop.rate_loop import LoopStats
from modes.walk.engine import GaitEngine, GaitError
from modes.walk.follow import TRIM_FALLBACK_SHARES, trim_request


class TrimGate:
    def __init__(self, engine: GaitEngine, stats: LoopStats):
        self.engine, self.stats = engine, stats
        self._trim: tuple[float, float] | None = None          # latest request_trim, not yet applied
        self._correction: tuple[float, float] | None = None    # latest request_correction

    def request_trim(self, total_lateral_m: float, total_yaw_rad: float) -> None:
        """A body offset across the walking direction (m, right) and in yaw (rad) since the
        walk began. Any thread."""
        self._trim = (float(total_lateral_m), float(total_yaw_rad))

    def request_correction(self, lateral_m: float, heading_rad: float) -> None:
        """The next cycle's step shifted ``lateral_m`` right, the body turned ``heading_rad``.
        Any thread."""
        self._correction = (float(lateral_m), float(heading_rad))

    def apply(self) -> None:
        """Hand the latest requests to the engine (control thread); nothing unless walking."""
        self._apply_trim()
        self._apply_correction()

    def _apply_correction(self) -> None:
        req, self._correction = self._correction, None
        if req is None or self.engine.state != "walking":
            return
        try:
            self.engine.correct(*req)
        except GaitError:           # beyond the engine's bounds: the law clamps, so a bug if seen
            self.stats.corrections_refused += 1
            return
        self.stats.corrections += 1

    def _apply_trim(self) -> None:
        req, self._trim = self._trim, None
        if req is None or self.engine.state != "walking":
            return
        st = self.engine.trim_status
        if not st.available:
            return
        t = trim_request(*req, st.handed_lateral_m, st.handed_yaw_rad, st.max_lateral_m, st.max_yaw_rad)
        for share, yaw_share in TRIM_FALLBACK_SHARES:
            try:
                self.engine.trim(st.lateral_m + share * (t.lateral_m - st.lateral_m),
                                 st.yaw_rad + yaw_share * (t.yaw_rad - st.yaw_rad))
            except GaitError:
                self.stats.trims_refused += 1
                continue
            self.stats.trims += 1
            self.stats.trims_saturated += int(t.saturated)
            return
