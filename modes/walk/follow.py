"""Path following on the ground: per-cycle corrections that keep the body on a commanded path.

:class:`PathFollower` is a pure controller. Once per gait cycle it takes the estimated planar
pose of the body (world frame, NED: north, east, yaw) and the path (a polyline of waypoints in
the same frame), and returns the correction for the next cycle, as
:meth:`modes.walk.engine.GaitEngine.correct` takes it: a lateral shift of the step (right of the
walking direction, m) and a heading change (rad, clockwise from above).

:class:`BodyTrimController` is the within-cycle part: at the pose rate it turns the same errors
into a body trim (:meth:`modes.walk.engine.GaitEngine.trim`), a PD law on the cross-track error
and a P law on the heading, so the stance feet push the body back while a cycle is still under
way (the body sways off the path within each cycle as it rocks on its two-foot supports).

The per-cycle law: the cross-track error ``e`` (right of the path, m) and the heading error ``h`` (body
yaw minus the path's bearing offset by the walking direction) are driven to zero with
``lateral = -k_e e`` and ``heading = -k_h h``, each limited to what the engine allows per cycle
(the limit is a property of the actuator, like a servo's speed; the follower reports when it
saturates). A waypoint is passed when the along-track distance comes within ``reach_tolerance_m`` of its
segment's length.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from foundation.quat import wrap_angle
from modes.walk.path import Polyline


@dataclass(frozen=True)
class PathErrors:
    segment: int
    along_m: float            # along the current segment from its start
    cross_m: float            # right of the path (positive = right of the direction of travel)
    heading_rad: float        # body yaw minus the yaw that keeps the walking direction on the path
    remaining_m: float        # to the end of the path


@dataclass(frozen=True)
class Correction:
    lateral_m: float
    heading_rad: float
    saturated: bool


class PathFollower:
    """Keeps the body on a polyline path.

    Args:
        waypoints_ne_m: (N, 2) north/east points, N >= 2; consecutive points distinct.
        walk_direction_rad: the walking direction in the body frame (0 forward); the body keeps
            the yaw at which that direction points along the path (no turning for corners: the
            robot is symmetric, it changes its walking direction instead).
        k_cross, k_heading: gains per cycle (fraction of the error removed per cycle).
        max_lateral_m, max_heading_rad: the engine's per-cycle limits.
        reach_tolerance_m: a waypoint counts as reached this close before it (the body moves
            in whole steps, so it rarely lands on a corner exactly).

    Raises:
        ValueError: fewer than two waypoints, repeated points, non-finite values or gains.
    """

    def __init__(self, waypoints_ne_m, walk_direction_rad: float = 0.0, k_cross: float = 0.8,
                 k_heading: float = 0.8, max_lateral_m: float = 0.03,
                 max_heading_rad: float = math.radians(3.0), reach_tolerance_m: float = 0.05):
        self.path = Polyline(waypoints_ne_m)
        for name, v in (("k_cross", k_cross), ("k_heading", k_heading)):
            if not (math.isfinite(v) and 0.0 <= v <= 2.0):
                raise ValueError(f"{name} must be in [0, 2], got {v!r}")
        self.points, self.lengths, self.units = self.path.points, self.path.lengths, self.path.units
        self.walk_direction_rad = float(walk_direction_rad)
        self.k_cross, self.k_heading = float(k_cross), float(k_heading)
        self.max_lateral_m, self.max_heading_rad = float(max_lateral_m), float(max_heading_rad)
        self.reach_tolerance_m = float(reach_tolerance_m)
        self.segment = 0
        self.saturations = 0

    def bearing_rad(self, segment: int | None = None) -> float:
        return self.path.bearing_rad(self.segment if segment is None else segment)

    def errors(self, north_m: float, east_m: float, yaw_rad: float) -> PathErrors:
        """Errors against the current segment (advancing past reached waypoints)."""
        while True:
            along, cross = self.path.segment_offsets(north_m, east_m, self.segment)
            if along < self.lengths[self.segment] - self.reach_tolerance_m or self.segment == len(self.units) - 1:
                break
            self.segment += 1
        want_yaw = self.bearing_rad() - self.walk_direction_rad
        remaining = float(self.lengths[self.segment] - along + self.lengths[self.segment + 1:].sum())
        return PathErrors(self.segment, along, cross, wrap_angle(yaw_rad - want_yaw), remaining)

    def walk_direction_for_segment(self, yaw_rad: float) -> float:
        """Body-frame direction that points along the current segment at body yaw ``yaw_rad``."""
        return wrap_angle(self.bearing_rad() - yaw_rad)

    def correction(self, north_m: float, east_m: float, yaw_rad: float) -> Correction:
        """The correction for the next cycle from the estimated pose."""
        e = self.errors(north_m, east_m, yaw_rad)
        lat = -self.k_cross * e.cross_m
        hd = -self.k_heading * e.heading_rad
        sat = abs(lat) > self.max_lateral_m or abs(hd) > self.max_heading_rad
        if sat:
            self.saturations += 1
        lat = max(-self.max_lateral_m, min(self.max_lateral_m, lat))
        hd = max(-self.max_heading_rad, min(self.max_heading_rad, hd))
        return Correction(lat, hd, sat)


@dataclass(frozen=True)
class Trim:
    lateral_m: float          # body trim right of the walking direction, relative to the cycle plan
    yaw_rad: float
    saturated: bool


# Where in a cycle the body has settled where the cycle puts it (measured in the lockstep
# experiment, seed 0, 7 trials): the trot makes its whole step in the second support half (the
# first pair's stance barely moves the body: its swing feet drag), so the settled position is the
# late part of the cycle -- the whole-cycle mean lags a step behind (RMSE 4.1 cm; the late window
# gives 2.6 cm); the gallop moves continuously and sways, so the whole cycle's mean is the better
# measure (2.6 cm; a late window gave 3.1 cm). Canter as the gallop.
CORRECTION_WINDOWS = {"trot": (0.55, 0.95), "canter": (0.0, 0.8), "gallop": (0.0, 0.8)}
# The integral term of CycleCorrectionLaw, per gait: the gallop's steady bias goes with it (RMSE
# 2.6 -> 2.1 cm); the trot is unchanged by it (2.6 / 10.0 -> 2.7 / 9.7 cm; right angle 3.5 / 11.1
# -> 3.4 / 10.5); the canter, whose plan zig-zags by 10 cm, gets worse (4.5 / 9.9 -> 5.0 / 11.1).
INTEGRAL_GAINS = {"trot": 0.3, "canter": 0.0, "gallop": 0.3}
# BodyTrimController gains per gait (line keeping with the trim, ``--line-keeping ticks``): the
# cross-track rate term is what helps; the trot takes the most of it, the gallop and the canter
# less (docs/decisions.md has the measurements). The straight-body canter uses the canter's.
TRIM_GAINS = {"trot": {"k_cross": 1.0, "k_rate": 0.3}, "canter": {"k_cross": 1.0, "k_rate": 0.2},
              "gallop": {"k_cross": 1.0, "k_rate": 0.2}}
# A trim the rest of the cycle cannot take (the engine refuses it): less of the step from the
# present trim toward it is tried, then the lateral step without the yaw step (the yaw trim costs
# the trot's hip yaws most of their reach), then the present target is kept. Pairs of (share of
# the lateral step, share of the yaw step), tried in order.
TRIM_FALLBACK_SHARES = ((1.0, 1.0), (0.5, 0.5), (0.25, 0.25), (1.0, 0.0), (0.5, 0.0))


def trim_gains(gait: str | None, overrides: dict | None = None) -> dict:
    """The :class:`BodyTrimController` gains for ``gait`` (a variant takes its base gait's:
    ``canter_assisted`` the canter's), with ``overrides`` on top (research)."""
    base = "canter" if gait == "canter_assisted" else gait
    return {**TRIM_GAINS.get(base, {}), **(overrides or {})}


class CycleCorrectionLaw:
    """The per-cycle law behind ``GaitEngine.correct``: while walking, average the signed
    cross-track offset (m, right of the path) and the heading error (rad) over a window of each
    gait cycle (:data:`CORRECTION_WINDOWS`: where the body has settled; it sways within a cycle)
    and, at the window's end, return the correction for the next cycle: the offset plus
    ``integral_gain`` (default :data:`INTEGRAL_GAINS` of the gait) times the sum of this
    command's offsets so far, across (a PI law per cycle; the sum starts again with every
    command), and the heading error, turned out. A correction beyond the engine's bounds comes
    back at the bound with ``saturated`` set (the caller counts it), as an actuator saturates.

    Pure: the lockstep experiment feeds it from the mocap at every tick, the running companion
    (``companion.line_keeping.LineKeeper``) from the ground estimate at its own rate.
    """

    def __init__(self, gain: float = 1.0, integral_gain: float | None = None, windows: dict | None = None):
        if not (math.isfinite(gain) and gain >= 0.0):
            raise ValueError(f"gain must be finite and >= 0, got {gain!r}")
        self.gain = gain
        self.integral_gain = integral_gain
        self.windows = dict(CORRECTION_WINDOWS) if windows is None else dict(windows)
        self.reset()

    def reset(self) -> None:
        """A new command (or not walking): forget this command's cycles."""
        self._cycle, self._done, self._lat, self._yaw, self._sum = -1, False, [], [], 0.0
        self._last_t = None

    def update(self, state: str, cycle: int, phase: float, gait: str, cross_m: float | None,
               heading_rad: float | None, time_s: float | None, max_lateral_m: float,
               max_heading_rad: float) -> Correction | None:
        """One look at the walk (``cross_m`` etc. None: no fresh pose). Returns the cycle's
        correction at its window's end, else None."""
        if state != "walking":
            self.reset()
            return None
        if cycle != self._cycle:
            self._cycle, self._done, self._lat, self._yaw = cycle, False, [], []
        lo, hi = self.windows.get(gait, (0.0, 0.8))
        if cross_m is not None and time_s != self._last_t and lo <= phase <= hi:
            self._last_t = time_s
            self._lat.append(float(cross_m))
            self._yaw.append(float(heading_rad))
        if self._done or phase < hi or not self._lat:
            return None
        e = float(np.mean(self._lat))
        ki = INTEGRAL_GAINS.get(gait, 0.0) if self.integral_gain is None else self.integral_gain
        lat = -self.gain * e - ki * (self._sum + e)
        head = -self.gain * float(np.mean(self._yaw))
        saturated = abs(lat) > max_lateral_m or abs(head) > max_heading_rad
        self._sum += e      # kept growing while saturated: stopping it (anti-wind-up) gave 2.2 cm, not 2.1
        self._done = True
        return Correction(lateral_m=max(-max_lateral_m, min(max_lateral_m, lat)),
                          heading_rad=max(-max_heading_rad, min(max_heading_rad, head)), saturated=saturated)


class BodyTrimController:
    """The within-cycle body trim from the pose: ``total = -k_cross e - k_rate de/dt`` across the
    walking direction and ``-k_heading h`` in yaw, as body offsets since the walk began; the
    engine is asked for ``total - handed`` (what earlier cycle boundaries handed over into the
    plans, :attr:`modes.walk.trim.TrimStatus.handed_lateral_m`), limited to the engine's trim
    bounds (the follower reports when it saturates). ``de/dt`` is the pose-to-pose difference,
    low-passed with ``rate_tau_s``.

    Args:
        k_cross: per metre of cross-track error (1 = put the body back by all of it).
        k_rate: seconds (damping on the cross-track rate).
        k_heading: per radian of heading error.
        max_lateral_m, max_yaw_rad: the engine's trim bounds.

    Raises:
        ValueError: a gain or bound that is negative or not finite.
    """

    def __init__(self, k_cross: float = 1.0, k_rate: float = 0.2, k_heading: float = 0.5,
                 max_lateral_m: float = 0.03, max_yaw_rad: float = math.radians(3.0),
                 rate_tau_s: float = 0.03):
        for name, v in (("k_cross", k_cross), ("k_rate", k_rate), ("k_heading", k_heading),
                        ("max_lateral_m", max_lateral_m), ("max_yaw_rad", max_yaw_rad),
                        ("rate_tau_s", rate_tau_s)):
            if not (math.isfinite(v) and v >= 0.0):
                raise ValueError(f"{name} must be finite and >= 0, got {v!r}")
        self.k_cross, self.k_rate, self.k_heading = float(k_cross), float(k_rate), float(k_heading)
        self.max_lateral_m, self.max_yaw_rad = float(max_lateral_m), float(max_yaw_rad)
        self.rate_tau_s = float(rate_tau_s)
        self.saturations = 0
        self.updates = 0
        self.reset()

    def reset(self) -> None:
        """Forget the rate estimate (a new walk)."""
        self._last: tuple[float, float] | None = None
        self._rate = 0.0

    def totals(self, time_s: float, cross_m: float, heading_rad: float) -> tuple[float, float]:
        """The body offsets (lateral m, yaw rad) wanted since the walk began, unbounded."""
        if self._last is not None and time_s > self._last[0]:
            dt = time_s - self._last[0]
            a = dt / (dt + self.rate_tau_s)
            self._rate += a * ((cross_m - self._last[1]) / dt - self._rate)
        self._last = (time_s, cross_m)
        return (-self.k_cross * cross_m - self.k_rate * self._rate, -self.k_heading * heading_rad)

    def update(self, time_s: float, cross_m: float, heading_rad: float,
               handed_lateral_m: float = 0.0, handed_yaw_rad: float = 0.0) -> Trim:
        """The trim for the engine from the errors of a pose at ``time_s`` (see the class)."""
        t = trim_request(*self.totals(time_s, cross_m, heading_rad), handed_lateral_m, handed_yaw_rad,
                         self.max_lateral_m, self.max_yaw_rad)
        self.updates += 1
        self.saturations += int(t.saturated)
        return t


def trim_request(total_lateral_m: float, total_yaw_rad: float, handed_lateral_m: float,
                 handed_yaw_rad: float, max_lateral_m: float, max_yaw_rad: float) -> Trim:
    """What to ask the engine for (``GaitEngine.trim``) to hold the body at a total offset:
    the total less what was handed over, limited to the bounds (``saturated`` says so)."""
    lat = total_lateral_m - handed_lateral_m
    yaw = total_yaw_rad - handed_yaw_rad
    sat = abs(lat) > max_lateral_m or abs(yaw) > max_yaw_rad
    return Trim(max(-max_lateral_m, min(max_lateral_m, lat)), max(-max_yaw_rad, min(max_yaw_rad, yaw)), sat)
