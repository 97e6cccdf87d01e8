"""Ground for the MuJoCo world: a flat plane (default) or a seeded heightfield with bumps, and
raised blocks on it.

The heightfield is what the walking experiments meet on uneven ground: smooth Gaussian bumps of
a chosen height scattered over a square patch, with a flat pad of ``clear_radius_m`` around the
origin so that a robot spawned standing there starts on level ground.

A :class:`Block` is a box whose top face is ground: a step (a platform ``height_m`` high), or a
ramp (its top tilted ``slope_rad`` about its length axis). Blocks collide as the ground does
(contype 0 / conaffinity 1, the ground's friction), and the world counts a foot on a block as a
foot on the ground.

**Patchy grip** (``friction_patch_sigma`` > 0): the grip a foot finds varies over the floor
(dust, the floor's texture, the state of the rubber tip where it lands). The friction under a
foot is then ``friction * exp(friction_patch_sigma * z(x, y))``, with ``z`` a seeded field of
independent standard normals, one per square tile of ``friction_patch_m`` a side; the world sets each foot's friction from the point under it before every
step (:meth:`Terrain.friction_at`). A foot's stance stays on one point, so each footfall meets
a grip of its own, and a step of 0.21 m lands on a tile other than the last.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from foundation.sim_robot_params import FRICTION_PATCH_SIGMA_MAX


@dataclass(frozen=True)
class Block:
    """A raised piece of ground: a box whose top face is ground. Positions in the world's NED.

    ``north_m``/``east_m``/``height_m`` place the centre of the top face (``height_m`` above the
    ground plane); the face is ``length_m`` along ``yaw_rad`` (0: north) by ``width_m`` across;
    ``slope_rad`` tilts it about its length axis, rising toward its right (east at yaw 0). The
    box reaches down below the ground plane, so a ramp has no gap under its low edge.

    Raises (on construction):
        ValueError: a non-finite value, a non-positive size or height, a slope of 45 deg or more.
    """

    name: str
    north_m: float
    east_m: float
    length_m: float
    width_m: float
    height_m: float
    slope_rad: float = 0.0
    yaw_rad: float = 0.0

    def __post_init__(self):
        for k in ("north_m", "east_m", "slope_rad", "yaw_rad"):
            if not math.isfinite(getattr(self, k)):
                raise ValueError(f"block {self.name!r}: {k} must be finite, got {getattr(self, k)!r}")
        for k in ("length_m", "width_m", "height_m"):
            v = getattr(self, k)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"block {self.name!r}: {k} must be positive, got {v!r}")
        if abs(self.slope_rad) >= math.radians(45.0):
            raise ValueError(f"block {self.name!r}: slope {math.degrees(self.slope_rad):.1f} deg must be under 45 deg")

    def rotation_nwu(self) -> np.ndarray:
        """Box frame -> MuJoCo world (NWU): yaw about up, then the slope about the length axis."""
        cy, sy = math.cos(-self.yaw_rad), math.sin(-self.yaw_rad)
        rz = np.array([[cy, -sy, 0.0], [sy, cy, 0.0], [0.0, 0.0, 1.0]])
        # the box's +y is west-ish (NWU); rising to the right (east) is a negative turn about x
        cs, ss = math.cos(-self.slope_rad), math.sin(-self.slope_rad)
        rx = np.array([[1.0, 0.0, 0.0], [0.0, cs, -ss], [0.0, ss, cs]])
        return rz @ rx

    @property
    def half_thickness_m(self) -> float:
        """Half the box's depth: down from the top face to below the ground under its low edge."""
        return 0.5 * (self.height_m + 0.5 * self.width_m * math.sin(abs(self.slope_rad)) + 0.1)

    def top_centre_nwu(self) -> np.ndarray:
        return np.array([self.north_m, -self.east_m, self.height_m])

    def centre_nwu(self) -> np.ndarray:
        return self.top_centre_nwu() - self.rotation_nwu() @ np.array([0.0, 0.0, self.half_thickness_m])

    def top_height_at_m(self, x_m: float, y_m: float) -> float | None:
        """Height (z up) of the top face over a MuJoCo-world point, or None off the face."""
        r = self.rotation_nwu()
        n = r[:, 2]
        c = self.top_centre_nwu()
        z = c[2] - (n[0] * (x_m - c[0]) + n[1] * (y_m - c[1])) / n[2]
        u = r.T @ (np.array([x_m, y_m, z]) - c)
        if abs(u[0]) <= 0.5 * self.length_m and abs(u[1]) <= 0.5 * self.width_m:
            return float(z)
        return None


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
    blocks: tuple[Block, ...] = ()
    friction_patch_sigma: float = 0.0    # log-normal spread of the grip over the floor (0: uniform)
    friction_patch_m: float = 0.1        # the spacing of its grid
    friction_patch_seed: int = 0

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
        if not (math.isfinite(self.friction_patch_sigma) and 0.0 <= self.friction_patch_sigma <= FRICTION_PATCH_SIGMA_MAX):
            raise ValueError(f"terrain friction_patch_sigma must be in [0, {FRICTION_PATCH_SIGMA_MAX:g}], "
                             f"got {self.friction_patch_sigma!r}")
        if not (math.isfinite(self.friction_patch_m) and 0.005 <= self.friction_patch_m <= self.size_m):
            raise ValueError(f"terrain friction_patch_m must be in [0.005, size_m], got {self.friction_patch_m!r}")
        names = [b.name for b in self.blocks]
        if len(set(names)) != len(names):
            raise ValueError(f"block names must be distinct, got {names}")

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
        """Ground height (z up) at a world point (MuJoCo frame): the heightfield (bilinear in
        the grid) or a block's top face, whichever is higher.

        Raises:
            ValueError: a point outside the heightfield's patch.
        """
        base = self._base_height_m(x_m, y_m)
        tops = [h for b in self.blocks if (h := b.top_height_at_m(x_m, y_m)) is not None]
        return max([base, *tops])

    def _base_height_m(self, x_m: float, y_m: float) -> float:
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

    @property
    def patchy(self) -> bool:
        """Whether the grip varies over the floor (``friction_patch_sigma`` > 0)."""
        return self.friction_patch_sigma > 0.0

    @property
    def _patch_count(self) -> int:
        """Tiles along each side of the patch field."""
        return int(math.ceil(2 * self.size_m / self.friction_patch_m))

    def friction_at(self, xy_m: np.ndarray) -> np.ndarray:
        """The sliding friction at MuJoCo-world points ``xy_m`` (k, 2): the floor's ``friction``,
        times the patch field's log-normal factor when the grip is patchy. The tiles cover the
        ``size_m`` patch; a point beyond it takes its edge tile's grip.
        """
        xy = np.asarray(xy_m, dtype=float).reshape(-1, 2)
        if not self.patchy:
            return np.full(len(xy), self.friction)
        z = self.__dict__.get("_z")
        if z is None:
            n = self._patch_count
            rng = np.random.default_rng(np.random.SeedSequence([int(self.friction_patch_seed), 0xF41C]))
            z = rng.standard_normal((n, n))
            object.__setattr__(self, "_z", z)
        n = z.shape[0]
        ij = np.clip(((xy + self.size_m) / self.friction_patch_m).astype(int), 0, n - 1)
        zz = z[ij[:, 0], ij[:, 1]]
        return self.friction * np.exp(self.friction_patch_sigma * zz)

    def patch_tiles(self, xy_m: np.ndarray) -> tuple:
        """The grip tile under each point of ``xy_m`` (k, 2), as :meth:`friction_at` finds it:
        one flat tuple (i0, j0, i1, j1, ...). Points on the same tiles meet the same grip, so a
        caller that keeps the last tuple asks :meth:`friction_at` again only when a point crosses
        onto another tile."""
        n = self._patch_count
        size, tile = self.size_m, self.friction_patch_m
        return tuple(min(max(int((v + size) / tile), 0), n - 1)
                     for v in np.asarray(xy_m, dtype=float).ravel().tolist())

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
            ground = f'<geom name="ground" type="plane" size="0 0 0.05" {common}/>'
        else:
            ground = f'<geom name="ground" type="hfield" hfield="terrain" {common}/>'
        block = common.replace('material="ground"', 'material="block"')
        return "\n".join([ground, *(self._block_geom(b, block) for b in self.blocks)])

    @staticmethod
    def _block_geom(b: Block, common: str) -> str:
        q = _quat_wxyz(b.rotation_nwu())
        c = b.centre_nwu()
        return (f'<geom name="block_{b.name}" type="box" pos="{c[0]:.6g} {c[1]:.6g} {c[2]:.6g}" '
                f'quat="{q[0]:.9g} {q[1]:.9g} {q[2]:.9g} {q[3]:.9g}" '
                f'size="{b.length_m / 2:.6g} {b.width_m / 2:.6g} {b.half_thickness_m:.6g}" {common}/>')

    def ground_geom_names(self) -> tuple[str, ...]:
        """The MJCF geoms that are ground: the plane or heightfield, and each block."""
        return ("ground", *(f"block_{b.name}" for b in self.blocks))

    def fill_model(self, model) -> None:
        """Copy the heights into a compiled model's hfield data (normalised 0..1, as MuJoCo wants)."""
        if self.kind == "plane":
            return
        h = self._cached()
        top = model.hfield_size[0, 2]
        model.hfield_data[:] = (h / top).ravel()



def _quat_wxyz(r: np.ndarray) -> np.ndarray:
    """Unit quaternion (w, x, y, z) of a rotation matrix (MuJoCo's own conversion)."""
    import mujoco

    q = np.zeros(4)
    mujoco.mju_mat2Quat(q, np.ascontiguousarray(r, dtype=float).ravel())
    return q
