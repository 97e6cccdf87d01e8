"""A joint-space routine played by the leg loop: the onboard calibration's motions.

The calibrator (:class:`companion.onboard_calibration.OnboardCalibration`) hands the body a
routine (a :class:`companion.calibration.RoutinePlan`: joint targets over time that start and
end on the standing pose). :class:`RoutinePlayer` keeps its state on the control thread:

- a routine starts only while the body stands still; one that arrives while the legs settle
  into stance (a start-up return) waits up to ``ROUTINE_SETTLE_WAIT_S`` for them;
- while it plays, its joint targets replace the gait engine's (which stays standing, all feet
  planned in contact, so the leg odometry runs), and its progress is reported;
- a stop, halt or stand ends it (the body then returns the legs to stance from where the
  routine had them, or from the measured pose for a halt); the calibrator's own abort does the
  same and tells the calibrator once the legs stand.

Every end goes to the routine's ``on_done(token, ok, reason)`` callback, not to the component.
The playing routine is replaced, never mutated, so another thread may read :attr:`clock_pair`.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

# a routine that arrives while the legs settle into stance (a start-up return) waits this long
ROUTINE_SETTLE_WAIT_S = 10.0

STOP_REASONS = {"stop": "stopped", "halt": "halted", "stand": "sent to stance"}


class RoutinePlayer:
    """The routine state of one body (see the module doc).

    Args:
        clock: monotonic seconds.
        release: ``release(token)``: the body's running command is ``token``'s no more.
        progress: ``progress(token, fraction)``: the playing routine's progress.
    """

    def __init__(self, clock: Callable[[], float], release: Callable[[int], None],
                 progress: Callable[[int, float], None]):
        self.clock, self._release, self._progress = clock, release, progress
        self._playing = None        # (token, start time, plan, on_done)
        self._aborting: tuple[int, Callable, str] | None = None   # aborted, returning to stance
        self._waiting = None        # (routine item, deadline): waiting for the legs to stand

    @property
    def clock_pair(self) -> tuple[int, float] | None:
        """(token, start time) of the routine being played, or None."""
        r = self._playing
        return (r[0], r[1]) if r is not None else None

    def _joints_now(self) -> np.ndarray:
        r = self._playing
        return r[2].joints_at(self.clock() - r[1])

    def start(self, item, engine_state: str) -> bool:
        """A ``("routine", token, plan, on_done)`` item; True when it starts playing now."""
        _, token, plan, on_done = item
        if self._playing is None and engine_state == "moving":
            # the legs are still settling into stance (a start-up return): start from there
            self._waiting = (item, self.clock() + ROUTINE_SETTLE_WAIT_S)
            return False
        if self._playing is not None or engine_state != "standing":
            on_done(token, False, f"the body is not standing still ({engine_state})")
            return False
        self._playing = (token, self.clock(), plan, on_done)
        return True

    def interrupt(self, kind: str) -> np.ndarray | None:
        """A stop, halt or stand: whatever routine there is ends (its caller told). Returns
        the joints the playing routine had the legs at, or None if none was playing."""
        if self._aborting is not None:
            (token, on_done, reason), self._aborting = self._aborting, None
            on_done(token, False, reason)        # it was on its way back already
        q = None
        if self._playing is not None:
            q = self._joints_now()
            r, self._playing = self._playing, None
            self._release(r[0])
            r[3](r[0], False, STOP_REASONS[kind])
        if self._waiting is not None:
            (_, token, _, on_done), _ = self._waiting
            self._waiting = None
            on_done(token, False, "stopped before it started")
        return q

    def abort(self, token: int, reason: str) -> np.ndarray | None:
        """The calibrator aborts ``token``: the joints the routine had the legs at (the body
        returns them to stance from there, then calls :meth:`stood`), or None if it is not
        playing."""
        r = self._playing
        if r is None or r[0] != token:
            return None
        q = self._joints_now()
        self._playing = None
        self._aborting = (token, r[3], reason)
        return q

    def stood(self) -> None:
        """The legs stand again after an abort: its caller is told."""
        if self._aborting is not None:
            (token, on_done, reason), self._aborting = self._aborting, None
            self._release(token)
            on_done(token, False, reason)

    def waiting_tick(self, engine_state: str):
        """A routine waiting for the stance: its item once the legs stand (to start now), else
        None (it failed if the legs went elsewhere or the wait ran out)."""
        if self._waiting is None:
            return None
        item, deadline = self._waiting
        if engine_state == "standing":
            self._waiting = None
            return item
        if self.clock() > deadline or engine_state != "moving":
            self._waiting = None
            item[3](item[1], False, f"the legs did not settle into stance ({engine_state})")
        return None

    def goals(self) -> np.ndarray | None:
        """This tick's joint targets of the playing routine, or None; it ends here on the
        standing pose the engine holds."""
        r = self._playing
        if r is None:
            return None
        t = self.clock() - r[1]
        if t >= r[2].duration_s:
            self._playing = None
            self._release(r[0])
            r[3](r[0], True, "")
            return None
        self._progress(r[0], 0.95 * t / r[2].duration_s)
        return r[2].joints_at(t)
