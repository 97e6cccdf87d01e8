"""The swing side of a gait cycle: where a lifted foot goes between lift-off and touchdown.

A swing runs from where the foot's stance ended (``lo``) to where its next stance begins
(``td``), both in the body frame, over ``sigma`` in [0, 1] with a cosine timing (the foot
leaves and lands at rest). Three shapes, as :class:`modes.walk.schedule.AxisRole` names them:

* ``arc``: straight over the ground, lifted on a half sine of ``height_m``;
* ``lift``: the same, used for the trot's front/rear pair lifted in place while the support
  pair carries the body (it travels with the body, so its chord is short);
* ``spiral``: the paper's upper part of the canter loop, an Archimedes spiral
  ``r = r0 + (r1 - r0) theta / pi`` from ``lo`` (theta = 0) to ``td`` (theta = pi), centred
  on the chord and squashed vertically by ``squash``.

Lengths in metres, body frame (z down: a lift is a height above the stance plane, up positive).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from modes.walk.stance import profile

# spiral radius growth: r0 = half (1 - k), r1 = half (1 + k) for half the chord
SPIRAL_GROWTH = 0.3


@dataclass(frozen=True)
class SwingShape:
    """A swing's shape: ``kind`` (arc | lift | spiral), the arc's or lift's ``height_m`` and
    the spiral's vertical ``squash``."""

    kind: str
    height_m: float
    squash: float


def swing_point(shape: SwingShape, lo: tuple[float, float], td: tuple[float, float], sigma: float,
                travel_m: float) -> tuple[tuple[float, float], float]:
    """Horizontal position (x, y) and height above the stance plane of a swing foot at sigma.

    ``travel_m`` is how far the foot moves over the ground during the swing (the body moves
    under it too); a foot that travels is always lifted, even if it stays put in the body frame.
    """
    s = profile(sigma, "smooth")
    cx, cy = td[0] - lo[0], td[1] - lo[1]
    chord = math.hypot(cx, cy)
    if shape.kind in ("arc", "lift") or chord < 1e-3:
        height = shape.height_m if shape.kind != "spiral" else 0.5 * shape.squash * travel_m
        if travel_m < 1e-6 and chord < 1e-6:
            height = 0.0
        return (lo[0] + cx * s, lo[1] + cy * s), height * math.sin(math.pi * sigma)
    # Archimedes spiral r = r0 + (r1 - r0) theta / pi from lo (theta = 0) to td (theta = pi),
    # centred on the segment, squashed vertically (the paper's upper part of the loop).
    ex, ey = cx / chord, cy / chord
    half = 0.5 * chord
    k = SPIRAL_GROWTH
    r0, r1 = half * (1.0 - k), half * (1.0 + k)
    ox, oy = lo[0] + ex * (half - k * half), lo[1] + ey * (half - k * half)
    theta = math.pi * s
    r = r0 + (r1 - r0) * theta / math.pi
    return (ox - ex * r * math.cos(theta), oy - ey * r * math.cos(theta)), shape.squash * r * math.sin(theta)
