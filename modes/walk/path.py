"""Path geometry on the ground, defined once: a polyline of (north, east) points in metres.

Used by the path follower and the line keeper (errors against the path) and by the
experiments' metrics (how far the body was off it). The error measure of the experiments,
:meth:`Polyline.cross_track_m`, is the paper's deviation to the side of the trajectory: the
distance to the nearest segment, with the first segment extended behind the start and the last
past the end (a body that rocks back behind the start line or stops past the end is not off the
path); the corners are not extended. Signs: a point right of the direction of travel is
positive (NED, seen from above).
"""

from __future__ import annotations

import math

import numpy as np


class Polyline:
    """An open path through two or more (north, east) points, consecutive points distinct.

    Raises:
        ValueError: fewer than two points, a repeated point, or a value that is not finite.
    """

    def __init__(self, points_ne_m):
        pts = np.asarray(points_ne_m, dtype=float)
        if pts.ndim != 2 or pts.shape[1] != 2 or len(pts) < 2:
            raise ValueError(f"a path needs at least two (north, east) points, got shape {pts.shape}")
        if not np.all(np.isfinite(pts)):
            raise ValueError("path points must be finite")
        seg = np.diff(pts, axis=0)
        lengths = np.linalg.norm(seg, axis=1)
        if np.any(lengths < 1e-6):
            raise ValueError("consecutive path points must differ")
        self.points = pts
        self.lengths = lengths
        self.units = seg / lengths[:, None]
        self.length_m = float(lengths.sum())
        # projection bounds per segment: the open ends extend, the corners do not
        self._lo = np.zeros(len(seg))
        self._hi = np.ones(len(seg))
        self._lo[0], self._hi[-1] = -np.inf, np.inf

    def bearing_rad(self, segment: int) -> float:
        """The bearing of ``segment`` (rad from north, clockwise seen from above)."""
        u = self.units[segment]
        return math.atan2(u[1], u[0])

    def segment_offsets(self, north_m: float, east_m: float, segment: int) -> tuple[float, float]:
        """(along, across) of a point against ``segment``'s line: metres from its start along
        it, and right of it (positive right of the direction of travel)."""
        rel = np.array([north_m, east_m]) - self.points[segment]
        u = self.units[segment]
        return float(rel @ u), float(u[0] * rel[1] - u[1] * rel[0])

    def _nearest(self, points_ne_m) -> tuple[np.ndarray, np.ndarray]:
        """Per point (N,): its distance to the path and its signed offset across (see the module)."""
        p = np.asarray(points_ne_m, dtype=float).reshape(-1, 2)[:, None, :]
        a = self.points[:-1][None]
        ab = (self.points[1:] - self.points[:-1])[None]
        t = np.clip(np.sum((p - a) * ab, axis=-1) / np.sum(ab * ab, axis=-1), self._lo, self._hi)
        rel = p - (a + t[..., None] * ab)
        dist = np.linalg.norm(rel, axis=-1)
        k = np.argmin(dist, axis=1)
        rows = np.arange(len(k))
        d = dist[rows, k]
        cross = ab[0, k, 0] * rel[rows, k, 1] - ab[0, k, 1] * rel[rows, k, 0]
        return d, np.where(cross < 0, -d, d)

    def cross_track_m(self, points_ne_m) -> np.ndarray:
        """Distance (N,) of each point across the path, m, >= 0 (the experiments' error)."""
        return self._nearest(points_ne_m)[0]

    def signed_lateral_m(self, points_ne_m) -> np.ndarray:
        """Signed offset (N,) across the path, m: positive right of the direction of travel."""
        return self._nearest(points_ne_m)[1]

    def along_m(self, north_m: float, east_m: float) -> float:
        """How far along the path a point is (m): the arc length at its nearest point, the open
        ends extended (negative behind the start, beyond :attr:`length_m` past the end)."""
        p = np.array([north_m, east_m])
        last = len(self.lengths) - 1
        best_s, best_d, s0 = 0.0, math.inf, 0.0
        for i, a in enumerate(self.points[:-1]):
            t = float((p - a) @ self.units[i])
            t = min(max(t, -math.inf if i == 0 else 0.0), math.inf if i == last else float(self.lengths[i]))
            di = float(np.linalg.norm(p - (a + t * self.units[i])))
            if di < best_d - 1e-12:
                best_d, best_s = di, s0 + t
            s0 += self.lengths[i]
        return best_s

    def arc_position(self, north_m: float, east_m: float) -> float:
        """Arc length (m) along the path of its nearest point to (north, east), ends not extended."""
        p = np.array([north_m, east_m])
        best_d, best_s, s0 = math.inf, 0.0, 0.0
        for i, a in enumerate(self.points[:-1]):
            n = self.lengths[i]
            t = min(n, max(0.0, float((p - a) @ self.units[i])))
            d = float(np.linalg.norm(p - (a + t * self.units[i])))
            if d < best_d:
                best_d, best_s = d, s0 + t
            s0 += n
        return best_s

    def point_at(self, s_m: float) -> np.ndarray:
        """The point ``s_m`` along the path (clamped to its ends)."""
        s = max(0.0, float(s_m))
        for i, a in enumerate(self.points[:-1]):
            if s <= self.lengths[i]:
                return a + self.units[i] * s
            s -= self.lengths[i]
        return self.points[-1].copy()
