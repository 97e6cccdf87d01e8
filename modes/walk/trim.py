"""The within-cycle body trim: a small planar offset of the body against its feet.

The trim is a lateral shift across the walking direction and a yaw about the body centre,
applied to every planned foot (stance and swing) each tick, so the stance feet push the body.
It approaches its target no faster than its rates (servo speed), and at each cycle boundary
the trim reached is handed over into the next cycle's plan (that plan starts from where the
trimmed feet are and re-centres them), so it returns to zero without any foot moving and
never runs out of reach. :class:`BodyTrim` holds that state; the functions here check what
a cycle can take before the engine lets a trim through.

Body frame FRD; ``lateral_m`` is to the right of the walking direction, ``yaw_rad`` clockwise
seen from above. Lengths in metres, angles in radians.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from foundation.params import LEG_JOINTS
from modes.errors import GaitError, GaitReachError, GaitSpeedError
from modes.walk.kinematics import KinematicsError, LegKinematics

# shares (lateral, yaw) of the engine's trim bounds a command is checked for, in this order: the
# first it takes is its bounds. The lateral trim counters the sway, so its share is given up
# last; the trot's hip yaws sweep close to their limits and leave little for a yaw trim (the
# trot takes (1, 0.25))
TRIM_SHARES = ((1.0, 1.0), (1.0, 0.75), (1.0, 0.5), (1.0, 0.35), (1.0, 0.25), (1.0, 0.0),
               (0.75, 0.0), (0.5, 0.0), (0.25, 0.0))


@dataclass(frozen=True)
class TrimStatus:
    """The within-cycle body trim (see :meth:`modes.walk.engine.GaitEngine.trim`), relative to
    the walking direction: ``lateral_m`` right of it, ``yaw_rad`` clockwise from above."""

    lateral_m: float                # applied this tick, relative to the present cycle's plan
    yaw_rad: float
    target_lateral_m: float
    target_yaw_rad: float
    handed_lateral_m: float         # handed over into the plans at cycle boundaries, this command
    handed_yaw_rad: float
    max_lateral_m: float            # the bounds the present command was checked for (0: none:
    max_yaw_rad: float              # not walking, turning, or no reach to spare)

    @property
    def available(self) -> bool:
        return self.max_lateral_m > 0.0 or self.max_yaw_rad > 0.0

    @property
    def total_lateral_m(self) -> float:
        """Body offset across the walking direction since the command began (handed + now)."""
        return self.handed_lateral_m + self.lateral_m

    @property
    def total_yaw_rad(self) -> float:
        return self.handed_yaw_rad + self.yaw_rad


def apply_trim(feet: np.ndarray, step: np.ndarray, lateral_m, yaw_rad) -> np.ndarray:
    """Feet (..., 4, 3), body frame, with the body trimmed ``lateral_m`` right of the walking
    direction (``step``'s) and turned ``yaw_rad`` clockwise: the feet go ``lateral_m`` left and
    turn by ``-yaw_rad`` about the body centre. The trims may be arrays broadcasting against
    ``feet[..., 0]``."""
    u = np.asarray(step, dtype=float) / max(float(np.linalg.norm(step)), 1e-12)
    nx, ny = -float(u[1]), float(u[0])
    c, sn = np.cos(yaw_rad), np.sin(yaw_rad)
    out = np.array(feet, dtype=float)
    x, y = out[..., 0].copy(), out[..., 1].copy()
    out[..., 0] = c * x + sn * y - lateral_m * nx
    out[..., 1] = -sn * x + c * y - lateral_m * ny
    return out


class BodyTrim:
    """The trim's bounds, rates and state: the trim applied now, its target and what was
    handed over into the plans this command (each a (lateral m, yaw rad) pair).

    Args:
        dt_s: the control period.
    """

    def __init__(self, dt_s: float):
        self.dt_s = dt_s
        # bounds (every command is checked for them) and rates (per second; the servo margin
        # left beside the gait's own joint speeds is checked too)
        self.max_lateral_m = 0.03
        self.max_yaw_rad = math.radians(3.0)
        self.rate_lateral_m_s = 0.10
        self.rate_yaw_rad_s = math.radians(10.0)
        self.now = (0.0, 0.0)
        self.target = (0.0, 0.0)
        self.handed = (0.0, 0.0)
        self.dropped = 0        # hand-overs whose left-over target no longer fit the new cycle

    def reset(self) -> None:
        """A new command: no trim, no target, nothing handed over."""
        self.now = self.target = self.handed = (0.0, 0.0)

    def check_value(self, lateral_m: float, yaw_rad: float) -> None:
        """Raise GaitError for a value beyond +-max_lateral_m / +-max_yaw_rad or not finite."""
        for name, v, lim in (("lateral", lateral_m, self.max_lateral_m), ("yaw", yaw_rad, self.max_yaw_rad)):
            if not math.isfinite(v) or abs(v) > lim + 1e-12:
                raise GaitError(f"trim: {name} {v!r} is outside +-{lim:.4f}")

    def advance(self) -> tuple[float, float]:
        """Move the trim one tick toward its target and return it: both axes along the
        straight line to the target, at the binding axis' rate, so the trim stays between
        targets that were checked, never at a mix of them."""
        (lat, yaw), (lat_g, yaw_g) = self.now, self.target
        d_lat, d_yaw = lat_g - lat, yaw_g - yaw
        share = 1.0
        if abs(d_lat) > 0.0:
            share = min(share, self.rate_lateral_m_s * self.dt_s / abs(d_lat))
        if abs(d_yaw) > 0.0:
            share = min(share, self.rate_yaw_rad_s * self.dt_s / abs(d_yaw))
        self.now = (lat_g, yaw_g) if share >= 1.0 else (lat + share * d_lat, yaw + share * d_yaw)
        return self.now

    def hand_over(self) -> None:
        """At a cycle boundary: the trim reached goes into the next plan; the target is reduced
        by it and the trim restarts from zero."""
        (lat_t, yaw_t), (lat_g, yaw_g), (lat_h, yaw_h) = self.now, self.target, self.handed
        self.handed = (lat_h + lat_t, yaw_h + yaw_t)
        self.target = (lat_g - lat_t, yaw_g - yaw_t)
        self.now = (0.0, 0.0)

    def status(self, bounds: tuple[float, float]) -> TrimStatus:
        return TrimStatus(*self.now, *self.target, *self.handed, *bounds)


def check_cycle(kin: LegKinematics, feet: np.ndarray, step: np.ndarray, what: str, L: float, Y: float,
                trim: BodyTrim, max_speed_rad_s: np.ndarray) -> GaitError | None:
    """Whether a cycle of a plan takes trims up to (L, Y): every foot target inside reach and
    limits with the trim at each corner of the bounds, and the joints within their servos'
    speed with the trim sweeping between the bounds at its full rates. Returns the error (kept
    for :meth:`GaitEngine.trim` to raise) or None. ``feet``: the cycle's (ticks, 4, 3)."""
    ticks = len(feet)
    t = np.arange(ticks) * trim.dt_s

    def tri(amp, rate):     # a triangle wave between the bounds at the full rate
        if amp <= 0.0 or rate <= 0.0:
            return np.zeros(ticks)
        x = (t / (4.0 * amp / rate)) % 1.0
        return amp * np.where(x < 0.5, 4.0 * x - 1.0, 3.0 - 4.0 * x)

    cases = [(np.full(ticks, a), np.full(ticks, b)) for a, b in ((L, Y), (-L, -Y), (L, -Y), (-L, Y))]
    cases.append((tri(L, trim.rate_lateral_m_s), tri(Y, trim.rate_yaw_rad_s)))
    for i, (lat, yaw) in enumerate(cases):
        try:
            q = kin.ik(apply_trim(feet, step, lat[:, None], yaw[:, None]))
        except KinematicsError as exc:
            return GaitReachError(f"{what}: trim +-{L * 100:.1f} cm / +-{math.degrees(Y):.1f} deg", exc)
        if i == len(cases) - 1:
            speed = np.abs(np.diff(q, axis=0)) / trim.dt_s
            ratio = speed / max_speed_rad_s[None]
            if np.any(ratio > 1.0):
                _, leg, j = (int(v) for v in np.unravel_index(np.argmax(ratio), ratio.shape))
                return GaitSpeedError(kin.names[leg], LEG_JOINTS[j], float(np.max(speed[:, leg, j])),
                                      float(max_speed_rad_s[leg, j]), f"{what}: trim at full rate")
    return None


def largest_share(kin: LegKinematics, feet: np.ndarray, step: np.ndarray, what: str, trim: BodyTrim,
                  max_speed_rad_s: np.ndarray) -> tuple[tuple[float, float], GaitError | None]:
    """The largest share (:data:`TRIM_SHARES`) of the trim's bounds a cycle takes, as
    (lateral m, yaw rad) bounds ((0, 0) if none), and the error of the first share refused."""
    bounds, error = (0.0, 0.0), None
    for share_l, share_y in TRIM_SHARES:
        b = (share_l * trim.max_lateral_m, share_y * trim.max_yaw_rad)
        err = check_cycle(kin, feet, step, what, *b, trim, max_speed_rad_s)
        if err is None:
            return b, error
        error = error or err
    return bounds, error


def check_rest(kin: LegKinematics, rest_feet: np.ndarray, step: np.ndarray, lateral_m: float,
               yaw_rad: float) -> None:
    """Raise GaitReachError if the trim would put a foot of the rest of a cycle (n, 4, 3) out
    of reach or a joint out of its limits."""
    try:
        kin.ik(apply_trim(rest_feet, step, lateral_m, yaw_rad))
    except KinematicsError as exc:
        raise GaitReachError(f"trim {lateral_m * 100:+.2f} cm / {math.degrees(yaw_rad):+.2f} deg", exc) from None
