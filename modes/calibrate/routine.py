"""The calibration routine: slow body shifts on four feet, held, as joint targets over time.

The hip-yaw calibration (:mod:`companion.calibration` fits, :mod:`companion.onboard_calibration`
runs it) needs the body moved slowly through held poses with every foot on the ground: a foot
that stays put in the world shows a zero error as an apparent motion. This module is only the
motion: the poses (:data:`ROUTINE_POSES`: forward, back, sideways, turned and combinations,
each followed by the standing pose, so the routine ends where it began and needs no room), the
feet that put the body there (:func:`routine_feet`), the timing (:class:`RoutineTiming`) and
the joint targets the leg loop plays (:class:`RoutinePlan`). It lives with the other pure
controllers so that the leg loop, which plays it, needs nothing of the fit.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from foundation.errors import MorphoGearError
from modes.walk.kinematics import LegKinematics

__all__ = ["ROUTINE_POSES", "CalibrationError", "RoutinePlan", "RoutineTiming", "routine_feet"]


class CalibrationError(MorphoGearError, ValueError):
    """The calibration cannot be trusted (or cannot be written); nothing was written.
    ``retryable``: the data was at fault (noise, too few still holds), not the robot or the file,
    so playing the routine again may succeed."""

    def __init__(self, message: str, *, retryable: bool = False):
        super().__init__(message)
        self.retryable = retryable


# body poses (forward m, right m, yaw rad) relative to standing, each held with all feet down;
# every excursion returns to the standing pose (0, 0, 0) so the routine ends where it began
_D, _A = 0.07, math.radians(10.0)
_EXCURSIONS = [(_D, 0.0, 0.0), (-_D, 0.0, 0.0), (0.0, _D, 0.0), (0.0, -_D, 0.0), (0.0, 0.0, _A),
               (0.0, 0.0, -_A), (0.05, 0.05, math.radians(7)), (-0.05, 0.05, -math.radians(7)),
               (0.05, -0.05, -math.radians(7)), (-0.05, -0.05, math.radians(7))]
ROUTINE_POSES: tuple[tuple[float, float, float], ...] = ((0.0, 0.0, 0.0),) + tuple(
    p for e in _EXCURSIONS for p in (e, (0.0, 0.0, 0.0)))


def routine_feet(standing_feet_m: np.ndarray, pose: tuple[float, float, float]) -> np.ndarray:
    """Body-frame foot targets (4, 3) that put the body at ``pose`` (forward, right, yaw) over
    feet that stay where they are when standing."""
    x, y, psi = pose
    c, s = math.cos(psi), math.sin(psi)
    f = np.array(standing_feet_m, dtype=float).copy()
    rel = f[:, :2] - np.array([x, y])
    f[:, 0] = c * rel[:, 0] + s * rel[:, 1]
    f[:, 1] = -s * rel[:, 0] + c * rel[:, 1]
    return f


@dataclass(frozen=True)
class RoutineTiming:
    """How the routine is played (s). The defaults are what ``morphogear calibrate --sim`` and
    the companion's CALIBRATE use; 21 poses take ``settle + 20 (move + hold)`` = 40.5 s."""

    settle_s: float = 0.5
    move_s: float = 1.2          # standing -> pose, cosine profile (slow: the feet must not creep)
    hold_s: float = 0.8
    average_s: float = 0.3       # the end of each hold is averaged (the body has settled)

    def __post_init__(self):
        for name in ("settle_s", "move_s", "hold_s", "average_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise CalibrationError(f"routine {name} must be positive, got {v!r}")
        if self.average_s > self.hold_s or self.average_s > self.settle_s:
            raise CalibrationError(f"routine average_s {self.average_s:g} s must fit in the hold "
                                   f"({self.hold_s:g} s) and the settle ({self.settle_s:g} s)")


class RoutinePlan:
    """The held poses of :data:`ROUTINE_POSES` as joint targets over time, on four feet.

    ``joints_at(t)`` gives the true joint angles (4, 3) wanted ``t`` s after the start (the
    kinematics' solution of :func:`routine_feet`; a caller that drives the servos through a
    calibration subtracts it, the companion's calibrated servo map needs nothing);
    ``hold_window(k)`` is the averaging window of hold ``k``. It starts and ends on the
    standing pose. The companion's CALIBRATE (:mod:`companion.onboard_calibration`) plans it, the
    leg loop plays it (:meth:`companion.leg_loop.body.Body.play_routine`).
    """

    def __init__(self, kin: LegKinematics, standing_feet_m: np.ndarray, timing: RoutineTiming | None = None,
                 poses=ROUTINE_POSES):
        self.timing = timing or RoutineTiming()
        self.q = [kin.ik(routine_feet(standing_feet_m, p)) for p in poses]

    def hold_window(self, k: int) -> tuple[float, float]:
        """(start, end) of the averaging window of hold ``k`` (s)."""
        t = self.timing
        end = t.settle_s if k == 0 else t.settle_s + k * (t.move_s + t.hold_s)
        return end - t.average_s, end

    @property
    def windows(self) -> list[tuple[float, float]]:
        return [self.hold_window(k) for k in range(len(self.q))]

    @property
    def duration_s(self) -> float:
        t = self.timing
        return t.settle_s + (len(self.q) - 1) * (t.move_s + t.hold_s)

    def joints_at(self, time_s: float) -> np.ndarray:
        t = self.timing
        if time_s < t.settle_s:
            return self.q[0]
        if time_s >= self.duration_s - 1e-9:
            return self.q[-1]
        k, tau = divmod(time_s - t.settle_s, t.move_s + t.hold_s)
        k = min(int(k), len(self.q) - 2)
        w = 0.5 - 0.5 * math.cos(math.pi * min(1.0, tau / t.move_s))
        return self.q[k] + (self.q[k + 1] - self.q[k]) * w
