"""Ground for the MuJoCo world: a flat plane (default) or a seeded heightfield with bumps.

The heightfield is what the landing mission meets on uneven ground: smooth Gaussian bumps of a
chosen height scattered over a square patch, with a flat pad of ``clear_radius_m`` around the
origin so that a robot spawned standing there starts on level ground.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Terrain:
    """Ground description (SI). ``kind`` is ``"plane"`` or ``"bumps"``.

    Raises (on construction):
        ValueError: an unknown kind or a non-positive / non-finite size.
    """

    kind: str = "plane"
    friction: float = 0.8            # sliding friction foot-floor (rubber-tipped foot on lab floor)
    size_m: float = 6.0              # half-width of the heightfield patch
    bump_height_m: float = 0.04
    bump_radius_m: float = 0.12
    bump_count: int = 60
    clear_radius_m: float = 0.5
    resolution_m: float = 0.02
    seed: int = 0

    def __post_init__(self):
        if self.kind not in ("plane", "bumps"):
            raise ValueError(f"terrain kind must be 'plane' or 'bumps', got {self.kind!r}")
        for name in ("friction", "size_m", "bump_radius_m", "resolution_m"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"terrain {name} must be positive and finite, got {v!r}")
        for name in ("bump_height_m", "clear_radius_m"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"terrain {name} must be >= 0 and finite, got {v!r}")
        if self.bump_count < 0:
            raise ValueError(f"bump_count must be >= 0, got {self.bump_count}")

    @property
    def grid_n(self) -> int:
        return int(round(2 * self.size_m / self.resolution_m)) + 1

    def heights_m(self) -> np.ndarray:
        """Heightfield (n, n), row = y from -size to +size, column = x (MuJoCo's layout)."""
        n = self.grid_n
        axis = np.linspace(-self.size_m, self.size_m, n)
        x, y = np.meshgrid(axis, axis)
        h = np.zeros((n, n))
        rng = np.random.default_rng(np.random.SeedSequence([int(self.seed), 0x7E44]))
        placed = 0
        while placed < self.bump_count:
            cx, cy = rng.uniform(-self.size_m * 0.9, self.size_m * 0.9, 2)
            if math.hypot(cx, cy) < self.clear_radius_m + 2 * self.bump_radius_m:
                continue
            amp = self.bump_height_m * rng.uniform(0.5, 1.0)
            h += amp * np.exp(-((x - cx) ** 2 + (y - cy) ** 2) / (2 * self.bump_radius_m ** 2))
            placed += 1
        return h

    def height_at_m(self, x_m: float, y_m: float) -> float:
        """Ground height (z up) at a world point (MuJoCo frame), bilinear in the grid."""
        if self.kind == "plane":
            return 0.0
        h = self._cached()
        n = self.grid_n
        fx = (x_m + self.size_m) / self.resolution_m
        fy = (y_m + self.size_m) / self.resolution_m
        if not (0 <= fx <= n - 1 and 0 <= fy <= n - 1):
            raise ValueError(f"point ({x_m:.2f}, {y_m:.2f}) m is outside the terrain patch (+-{self.size_m} m)")
        i0, j0 = min(int(fy), n - 2), min(int(fx), n - 2)
        ty, tx = fy - i0, fx - j0
        return float((1 - ty) * ((1 - tx) * h[i0, j0] + tx * h[i0, j0 + 1])
                     + ty * ((1 - tx) * h[i0 + 1, j0] + tx * h[i0 + 1, j0 + 1]))

    def _cached(self) -> np.ndarray:
        cache = self.__dict__.get("_h")
        if cache is None:
            cache = self.heights_m()
            object.__setattr__(self, "_h", cache)
        return cache

    def mjcf_asset(self) -> str:
        if self.kind == "plane":
            return ""
        top = max(float(self._cached().max()), 1e-3)
        n = self.grid_n
        return (f'<hfield name="terrain" nrow="{n}" ncol="{n}" '
                f'size="{self.size_m} {self.size_m} {top} 0.05"/>')

    def mjcf_geom(self) -> str:
        # priority 1: the ground's friction decides every contact with it (MuJoCo would otherwise
        # take the larger of the two geoms' frictions, and the robot's defaults would win).
        common = (f'contype="0" conaffinity="1" condim="3" priority="1" friction="{self.friction} 0.005 0.0001" '
                  'material="ground"')
        if self.kind == "plane":
            return f'<geom name="ground" type="plane" size="0 0 0.05" {common}/>'
        return f'<geom name="ground" type="hfield" hfield="terrain" {common}/>'

    def fill_model(self, model) -> None:
        """Copy the heights into a compiled model's hfield data (normalised 0..1, as MuJoCo wants)."""
        if self.kind == "plane":
            return
        h = self._cached()
        top = model.hfield_size[0, 2]
        model.hfield_data[:] = (h / top).ravel()
