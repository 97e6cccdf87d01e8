"""Grasp detection from the gripper servo alone: holding, closed on nothing, slipped.

:class:`GripperJudge` follows one gripper through its commands and its servo's readings (present
position, present load or current as a fraction of the servo's maximum) and says what the
gripper is doing as a :class:`foundation.protocol.GripperState`:

* a grab starts ``CLOSING`` toward the closed angle;
* once the servo has stopped (two position reads within ``still``, after it has turned at
  least ``judge_after`` from where it began), the stop is judged: within ``closed_tolerance`` of
  closed with a small load is ``EMPTY`` (the fingertips met); at least ``min_short`` short of
  closed with a load of ``hold_load`` or more is ``HOLDING`` (something keeps the fingers apart
  and the servo pushes on it). Holding, the goal moves to where the servo stopped plus the
  squeeze, so the servo presses with part of its stall torque instead of stalling;
* holding, a servo that turns ``slip`` further toward closed than where the object settled
  (the furthest it got in the first ``hold_settle_s``), or whose load stays under
  ``release_load`` for ``release_s``, has lost its object: ``SLIPPED``;
* a release is ``OPEN`` (opening or open).

No verdict within ``timeout`` of the grab is judged on what the servo said last. Every change
comes back as a :class:`GripperChange` with the reason in words (the companion's STATUSTEXT).
The judge is pure: readings in, changes out, no clock of its own. Angles are the gripper
servo's (rad, the joint convention of ``robot.toml [gripper]``), times in seconds.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from foundation.grasp_params import GraspDetect
from foundation.protocol import GripperState


@dataclass(frozen=True)
class GripperChange:
    """A gripper's new state, why, and what its servo read (position rad, load fraction or None)."""

    leg_index: int
    state: GripperState
    reason: str
    position_rad: float | None = None
    load_fraction: float | None = None


class GripperJudge:
    """One gripper's state from its servo readings (see the module doc).

    Args:
        leg_index: which leg's gripper (for the changes it reports).
        detect: the thresholds (``foundation.params.GraspParams.detect``).
        open_rad, closed_rad: the servo's open and closed angles.
        squeeze_rad: holding, the goal is this far past where the servo stopped.

    Raises:
        ValueError: equal open and closed angles, or a squeeze not under ``min_short`` (the
            holding goal would pass the closed angle).
    """

    def __init__(self, leg_index: int, detect: GraspDetect, open_rad: float, closed_rad: float,
                 squeeze_rad: float):
        if open_rad == closed_rad:
            raise ValueError("the gripper's open and closed angles must differ")
        if not 0.0 <= squeeze_rad < detect.min_short_rad:
            raise ValueError(f"squeeze {math.degrees(squeeze_rad):.1f} deg must be in [0, min_short "
                             f"{math.degrees(detect.min_short_rad):.1f} deg)")
        self.leg_index = leg_index
        self.p = detect
        self.open_rad, self.closed_rad = float(open_rad), float(closed_rad)
        self._sense = 1.0 if closed_rad > open_rad else -1.0     # +: closing turns the servo up
        self.squeeze_rad = float(squeeze_rad)
        self.state = GripperState.UNKNOWN
        self.goal_rad = self.open_rad
        self._t0: float | None = None           # when the grab began
        self._start: float | None = None        # where it began (first position read after it)
        self._last: float | None = None         # the last position read
        self._load: float | None = None         # the last load read (|fraction|) since the grab
        self._hold_at: float | None = None      # where the servo stopped on the object
        self._held_t: float | None = None       # when the hold was judged
        self._low_since: float | None = None    # holding: since when the load has been low
        self.position_rad: float | None = None

    # ---- what the judge wants to hear -----------------------------------------------------

    @property
    def wants_readings(self) -> bool:
        """Closing or holding: its position and load should be read often."""
        return self.state in (GripperState.CLOSING, GripperState.HOLDING)

    def _toward_closed(self, a: float, b: float) -> float:
        """How far b is past a toward closed (rad)."""
        return self._sense * (b - a)

    def _short_rad(self, pos: float) -> float:
        return self._toward_closed(pos, self.closed_rad)

    def _change(self, state: GripperState, reason: str) -> GripperChange:
        self.state = state
        return GripperChange(self.leg_index, state, reason, self.position_rad, self._load)

    # ---- commands -----------------------------------------------------------------------------

    def grab(self, t_s: float) -> GripperChange:
        """Begin closing (a grab). Returns the CLOSING change."""
        self.goal_rad = self.closed_rad
        self._t0, self._start, self._load = t_s, None, None
        self._hold_at = self._low_since = None
        return self._change(GripperState.CLOSING, "closing")

    def start_open(self) -> None:
        """At start-up: the goal is open, the state unknown until the first position read (which
        reports OPEN)."""
        self.goal_rad = self.open_rad
        self._t0 = self._start = self._hold_at = self._low_since = None
        self._load = None
        self.state = GripperState.UNKNOWN

    def release(self) -> GripperChange:
        """Open (a release). Returns the OPEN change."""
        self.goal_rad = self.open_rad
        self._t0 = self._start = self._hold_at = self._low_since = None
        self._load = None
        return self._change(GripperState.OPEN, "opening")

    def fault(self, reason: str) -> GripperChange | None:
        """The servo cannot be read: UNKNOWN (once)."""
        if self.state == GripperState.UNKNOWN:
            return None
        return self._change(GripperState.UNKNOWN, reason)

    # ---- readings -----------------------------------------------------------------------------

    def on_position(self, t_s: float, position_rad: float) -> GripperChange | None:
        """A present-position read; a change if it decides one."""
        pos = float(position_rad)
        prev, self._last = self._last, pos
        self.position_rad = pos
        st = self.state
        if st == GripperState.UNKNOWN and self._t0 is None:
            if self.goal_rad == self.open_rad:
                return self._change(GripperState.OPEN, "open")
            return None
        if st == GripperState.CLOSING:
            if self._start is None:
                self._start = pos
                return None
            still = prev is not None and abs(pos - prev) <= self.p.still_rad
            travelled = self._toward_closed(self._start, pos)
            started_near = self._short_rad(self._start) < self.p.judge_after_rad
            if still and (travelled >= self.p.judge_after_rad or started_near):
                verdict = self._judge(t_s, pos, final=False)
                if verdict is not None:
                    return verdict
            if self._t0 is not None and t_s - self._t0 >= self.p.timeout_s:
                return self._judge(t_s, pos, final=True)
            return None
        if st == GripperState.HOLDING and self._hold_at is not None:
            if self._held_t is not None and t_s - self._held_t < self.p.hold_settle_s:
                # settling between the fingers: the hold is where the servo has got to
                if self._toward_closed(self._hold_at, pos) > 0.0:
                    self._hold_at = pos
                    self.goal_rad = pos + self._sense * self.squeeze_rad
                return None
            further = self._toward_closed(self._hold_at, pos)
            if further >= self.p.slip_rad:
                return self._change(GripperState.SLIPPED,
                                    f"slipped: closed {math.degrees(further):.1f} deg further than where it held")
        return None

    def on_load(self, t_s: float, load_fraction: float) -> GripperChange | None:
        """A present-load (or current) read, signed fraction of the servo's maximum."""
        load = abs(float(load_fraction))
        self._load = load
        if self.state == GripperState.HOLDING:
            if load < self.p.release_load_fraction:
                if self._low_since is None:
                    self._low_since = t_s
                elif t_s - self._low_since >= self.p.release_s:
                    return self._change(GripperState.SLIPPED,
                                        f"slipped: the load fell to {load:.2f} (holding takes "
                                        f"{self.p.release_load_fraction:.2f} or more)")
            else:
                self._low_since = None
        return None

    # ---- the verdict --------------------------------------------------------------------------

    def _judge(self, t_s: float, pos: float, final: bool) -> GripperChange | None:
        short = self._short_rad(pos)
        load = self._load
        short_deg = math.degrees(short)
        if short <= self.p.closed_tolerance_rad:
            if load is not None and load >= self.p.empty_load_fraction and not final:
                return None         # pressed at closed: wait for a settled load
            return self._change(GripperState.EMPTY,
                                f"closed on nothing: stopped {short_deg:.1f} deg from closed"
                                + (f", load {load:.2f}" if load is not None else ""))
        if short >= self.p.min_short_rad:
            if load is not None and load >= self.p.hold_load_fraction:
                return self._hold(pos, f"holding: stopped {short_deg:.1f} deg short of closed, load {load:.2f}", t_s)
            if final:
                return self._hold(pos, f"holding: stopped {short_deg:.1f} deg short of closed"
                                  + (f" (load only {load:.2f})" if load is not None else " (no load read)"), t_s)
            return None             # stopped short: wait for its load
        if final:
            return self._change(GripperState.EMPTY,
                                f"closed on nothing it could hold: stopped {short_deg:.1f} deg from closed, "
                                f"between {math.degrees(self.p.closed_tolerance_rad):.1f} and "
                                f"{math.degrees(self.p.min_short_rad):.1f} deg")
        return None

    def _hold(self, pos: float, reason: str, t_s: float | None = None) -> GripperChange:
        self._hold_at = pos
        self._held_t = t_s
        self._low_since = None
        # the squeeze is less than the shortfall that makes a hold (foundation.grasp_params.load_grasp
        # checks it), so this goal lies between open and closed
        self.goal_rad = pos + self._sense * self.squeeze_rad
        return self._change(GripperState.HOLDING, reason)
