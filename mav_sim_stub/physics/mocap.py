"""A Vicon-like motion-capture source: the body pose at 100 Hz with sub-millimetre noise.

The paper tracked the robot with Vicon; its published figures are the body's path in the
floor plane. :class:`MocapSource` samples the MuJoCo body's truth pose (NED, FRD -> NED
quaternion) and adds white Gaussian noise: 0.3 mm per axis in position and 0.05 deg per axis in
attitude by default (a calibrated Vicon volume of a lab's size does better than 1 mm). It is
seeded, so a run is repeatable.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from foundation.quat import quat_multiply
from foundation.rates import MOCAP_HZ

from .frames import euler_frd


@dataclass(frozen=True)
class MocapPose:
    """One mocap sample: body origin NED (m), quaternion FRD -> NED, yaw (rad)."""

    time_s: float
    position_ned_m: np.ndarray
    quaternion_wxyz: np.ndarray

    @property
    def yaw_rad(self) -> float:
        return euler_frd(self.quaternion_wxyz)[2]


class MocapSource:
    """Samples a vehicle's pose with noise. Call :meth:`sample` at ``rate_hz``."""

    def __init__(self, pose_fn, *, rate_hz: float = MOCAP_HZ, position_sigma_m: float = 0.0003,
                 attitude_sigma_rad: float = math.radians(0.05), seed: int = 0):
        """
        Args:
            pose_fn: callable returning (time_s, position_ned_m (3,), quaternion_wxyz (4,)).
            rate_hz: sample rate (the runner checks it divides physics).
            position_sigma_m / attitude_sigma_rad: per-axis noise, >= 0.

        Raises:
            ValueError: a negative or non-finite noise level or rate.
        """
        for name, v in (("rate_hz", rate_hz), ("position_sigma_m", position_sigma_m),
                        ("attitude_sigma_rad", attitude_sigma_rad)):
            if not math.isfinite(v) or v < 0 or (name == "rate_hz" and v == 0):
                raise ValueError(f"mocap {name} must be finite and positive, got {v!r}")
        self._pose_fn = pose_fn
        self.rate_hz = float(rate_hz)
        self.position_sigma_m = float(position_sigma_m)
        self.attitude_sigma_rad = float(attitude_sigma_rad)
        self._rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0x71C0]))
        self._noise = np.zeros((0, 6))
        self._next = 0

    def _draw(self) -> np.ndarray:
        # Noise is drawn in blocks (one generator call per 512 samples), deterministic for the
        # seed, at a fraction of the per-sample cost.
        if self._next >= len(self._noise):
            self._noise = self._rng.normal(0.0, 1.0, (512, 6))
            self._noise[:, :3] *= self.position_sigma_m
            self._noise[:, 3:] *= 0.5 * self.attitude_sigma_rad
            self._next = 0
        n = self._noise[self._next]
        self._next += 1
        return n

    def sample(self) -> MocapPose:
        t, p, q = self._pose_fn()
        n = self._draw()
        p = np.asarray(p, dtype=float) + n[:3]
        dq = np.array([1.0, n[3], n[4], n[5]])
        q = quat_multiply(np.asarray(q, dtype=float), dq)
        return MocapPose(time_s=float(t), position_ned_m=p, quaternion_wxyz=q / math.sqrt(q @ q))


def vehicle_pose_fn(vehicle):
    """Adapter: a pose function for :class:`MocapSource` from a MujocoVehicle."""
    def fn():
        p, q = vehicle.pose_ned()
        return vehicle.time_s, p, q
    return fn
