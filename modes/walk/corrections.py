"""Per-cycle corrections: how large a correction each cycle of a command can take.

A correction (:meth:`modes.walk.engine.GaitEngine.correct`) re-plans the next cycle at a cycle
boundary: its step shifted ``lateral_m`` across the walking direction and the body turned by
``heading_rad`` over it, starting from where the last cycle left the feet. Such a cycle is
planned online, so before a command starts the engine checks what it can take: the
corrected cycle at each corner of the bounds (+-lateral, +-heading), after a nominal cycle,
must keep every foot in reach and every joint inside its limits. A command takes the
largest share of the engine's limits (:data:`CORRECTION_SHARES`) that passes; a plan that
spends the legs' whole reach (the paper's canter segment, eq. 6, from the fully stretched
leg) takes none. The joints' speeds in a corrected cycle are not part of the check.
"""

from __future__ import annotations

import math

import numpy as np

from modes.errors import GaitError, GaitReachError
from modes.walk.kinematics import KinematicsError, LegKinematics
from modes.walk.steps import StepPlan

# shares of the engine's correction limits a command is checked for, in this order
CORRECTION_SHARES = (1.0, 0.75, 0.5, 0.25)


def corrected_step(nominal_m: np.ndarray, lateral_m: float) -> np.ndarray:
    """The step ``nominal_m`` (2,) shifted ``lateral_m`` to the right of its direction."""
    u = nominal_m / max(float(np.linalg.norm(nominal_m)), 1e-12)
    return nominal_m + lateral_m * np.array([-u[1], u[0]])


def check(kin: LegKinematics, sp: StepPlan, lateral_m: float, heading_rad: float, what: str) -> GaitError | None:
    """Whether every cycle of ``sp`` a correction can reach (a whole step after a whole step,
    the partial step after the last whole one) stays in reach and limits with corrections at
    the corners of (+-lateral_m, +-heading_rad); the error, or None."""
    after = []
    if sp.full_cycles > 1:
        after.append(sp.plans[0])
    if len(sp.plans) > 1:
        after.append(sp.plans[1])
    start_xy = sp.plans[0].end_feet()[:, :2]
    for nominal in after:
        for lat, hd in ((lateral_m, heading_rad), (-lateral_m, -heading_rad),
                        (lateral_m, -heading_rad), (-lateral_m, heading_rad)):
            plan = nominal.replan(corrected_step(nominal.step, lat), hd, start_xy)
            try:
                kin.ik(plan.samples(sp.ticks)[0])
            except KinematicsError as exc:
                return GaitReachError(f"{what}: correction {lat * 100:+.1f} cm / {math.degrees(hd):+.1f} deg", exc)
    return None


def largest_share(kin: LegKinematics, sp: StepPlan, limits: tuple[float, float],
                  what: str) -> tuple[tuple[float, float], GaitError | None]:
    """The largest share of ``limits`` (lateral m, heading rad) every correctable cycle of
    ``sp`` takes, as bounds ((0, 0) if none), and the error of the first share refused."""
    error = None
    for share in CORRECTION_SHARES:
        bounds = (share * limits[0], share * limits[1])
        err = check(kin, sp, *bounds, what)
        if err is None:
            return bounds, error
        error = error or err
    return (0.0, 0.0), error
