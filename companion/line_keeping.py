"""Line keeping in the running companion: each walk held on its straight line by the ground estimate.

:class:`LineKeeper` runs in the router thread at ``ProgramConfig.body_trim_hz`` (50 Hz by
default). While a walk command runs, its straight line is the estimate's pose when it started
plus the command's direction (a WALK_TO leg keeps its own line, start to target). At every tick
the estimate's cross-track and heading errors against that line are looked at. With
``line_keeping="cycles"`` (the default), :class:`modes.walk.follow.CycleCorrectionLaw` averages
them over each gait cycle's settled window and asks :meth:`companion.body.Body.request_correction`
for the next cycle's correction (``GaitEngine.correct``). With ``"ticks"`` the body trim is
added, and ``"trim"`` uses the trim alone: :class:`modes.walk.follow.BodyTrimController` (gains
per gait, :data:`modes.walk.follow.TRIM_GAINS`) feeds :meth:`companion.body.Body.request_trim`,
and the engine shifts the body back within the cycle (``GaitEngine.trim``).
"""

from __future__ import annotations

import math
from collections.abc import Callable

from companion.ground_nav import GroundNav
from modes.walk.follow import BodyTrimController, CycleCorrectionLaw, PathFollower, trim_gains


class LineKeeper:
    """Line keeping in the running companion (see the module doc): per-cycle corrections
    (``GaitEngine.correct``, :class:`modes.walk.follow.CycleCorrectionLaw`, as the lockstep
    experiment's ``--closed-loop``) and, with ``trim``, the within-cycle body trim as well
    (``--closed-loop ticks``).

    Args:
        nav: the ground estimator (its estimate is the pose).
        engine: the gait engine (read only: ``status``, ``walk_direction_rad``, its bounds).
        submit: ``Body.request_trim`` (total lateral m, total yaw rad).
        correct: ``Body.request_correction`` (lateral m, heading rad), or None: no per-cycle
            corrections.
        trim: also trim within the cycle (default True).
        overrides: research overrides of the laws' gains: ``gain`` and ``integral_gain`` of the
            per-cycle law, the :class:`modes.walk.follow.BodyTrimController` gains of the trim
            (default: the gait's, :data:`modes.walk.follow.TRIM_GAINS`).
        line_source: () -> the running walk's own line ((start, target), NED) or None: a
            WALK_TO leg keeps that line (``Body.walk_line``), a WALK the one from where it began.
    """

    def __init__(self, nav: GroundNav, engine, submit: Callable[[float, float], None],
                 correct: Callable[[float, float], None] | None = None, trim: bool = True,
                 line_source: Callable[[], tuple | None] | None = None, overrides: dict | None = None):
        self.nav, self.engine, self.submit, self.correct = nav, engine, submit, correct
        self.line_source = line_source
        self._line_key = None
        self.trim = trim
        over = dict(overrides or {})
        self._law_gains = {k: over.pop(k) for k in ("gain", "integral_gain") if k in over}
        self._trim_overrides = over
        BodyTrimController(**trim_gains("trot", over))      # a bad override fails here, not mid-walk
        self.controller = BodyTrimController(**trim_gains(None, over))
        self._controller_gait: str | None = None
        self.law = CycleCorrectionLaw(**self._law_gains)
        self._line = None
        self._line_dir: float | None = None
        self.submitted = 0
        self.corrections = 0
        self.saturated = 0

    def tick(self) -> None:
        """Router's ``call_every``: the latest estimate against the walk's line while walking."""
        direction = self.engine.walk_direction_rad
        self.nav.process()          # the queued leg odometry, so the estimate is current
        est = self.nav.estimator
        if direction is None or est is None or not self.nav.on_ground:
            self._line, self._line_dir, self._line_key = None, None, None
            self.controller.reset()
            self.law.reset()
            return
        e = est.estimate
        own = self.line_source() if self.line_source is not None else None
        if self._line is None or self._line_dir != direction or self._line_key != own:
            # a WALK_TO leg keeps its own line (start to target, on past it: an overshoot is still
            # measured across the line); a WALK the line from where the body is as it starts (the
            # start transition is under way; it barely moves the body centre), along its direction
            (n0, e0), length = (own[0], math.dist(*own)) if own is not None else ((e.north_m, e.east_m), 0.0)
            if length >= 1e-3:
                u = ((own[1][0] - n0) / length, (own[1][1] - e0) / length)
            else:
                bearing = e.yaw_rad + direction
                u = (math.cos(bearing), math.sin(bearing))
            far = (n0 + (length + 100.0) * u[0], e0 + (length + 100.0) * u[1])
            self._line = PathFollower([(n0, e0), far], walk_direction_rad=direction)
            self._line_dir, self._line_key = direction, own
            self.controller.reset()
            self.law.reset()
        st = self.engine.status
        if st.state != "walking":
            return
        if st.gait != self._controller_gait:       # the trim's gains are the gait's
            self.controller = BodyTrimController(**trim_gains(st.gait, self._trim_overrides))
            self._controller_gait = st.gait
        err = self._line.errors(e.north_m, e.east_m, e.yaw_rad)
        if self.correct is not None:
            c = self.law.update(st.state, st.cycle, st.phase, st.gait, err.cross_m, err.heading_rad, e.time_s,
                                self.engine.max_lateral_m, self.engine.max_heading_rad)
            if c is not None:
                self.correct(c.lateral_m, c.heading_rad)
                self.corrections += 1
                self.saturated += int(c.saturated)
        if self.trim:
            self.submit(*self.controller.totals(e.time_s, err.cross_m, err.heading_rad))
            self.submitted += 1
