"""Leg odometry: the body's planar motion from the measured joints of the feet in stance.

A foot in stance is fixed in the world, so between two joint samples the body has moved by the
rigid motion that carries the stance feet's new body-frame positions back onto their old ones.
:func:`fit_stance_motion` finds that motion as a least-squares 2-D rigid fit (Kabsch/Umeyama on
the horizontal components, at least two feet) and returns it as an :class:`OdometryIncrement`:
``dx_m, dy_m`` (the body origin's displacement in the body frame at the first sample, FRD: x
forward, y right) and ``dyaw_rad`` (clockwise seen from above, as NED yaw), with a covariance.

Geometry: with body poses ``T0, T1`` (world <- body) and a stance foot ``p = T0 f0 = T1 f1``,
``f0 = D f1`` with ``D = T0^-1 T1 = (R(dyaw), d)``. So ``D`` is the fit of ``f1 -> f0``, which is
the inverse of the rigid motion that best maps the old feet onto the new ones (for a rigid
least-squares fit the two are exact inverses).

Noise model (tuning in ``params_data/estimator.toml``, section ``[odometry]``):

* each foot position carries white noise ``foot_sigma_m`` per horizontal axis and sample, so a
  foot's old-to-new difference has variance ``2 foot_sigma_m^2`` per axis; when the fit's own
  residual variance (sum of squared residuals over ``2n - 3`` degrees of freedom) is larger,
  that is used instead, so a fit whose feet disagree (a slip, a late touchdown, backlash)
  reports a larger covariance;
* the linearised least-squares covariance ``sigma^2 (J^T J)^-1`` of (dx, dy, dyaw) follows, plus
  errors that grow with the distance walked (hip-yaw calibration, backlash, slip: the paper's
  sideways drift) modelled as a random walk in distance: ``xy_sigma_m_per_rt_m^2 * |d|`` and
  ``yaw_sigma_deg_per_rt_m^2 * |d|`` per increment of length ``|d|``, so that the variance
  summed over a walk grows with its length however finely it is cut into increments (the
  increment carries these per-metre variances in ``per_metre_var``: the estimator scales them
  by the recent odometry speed instead of the increment's own length, which would weight a
  short increment over a long one and bias the walked distance short);
* with three or more stance feet, a foot whose residual exceeds ``slip_gate_sigma`` times its
  expected spread is dropped as slipping and the fit is repeated (counted in ``slipped_feet``).

:class:`LegOdometry` is the stateful front end for the 200 Hz leg loop: feed it every measured
joint sample with the planned contacts; it fits over windows of ``interval_s`` (fewer, less
noisy increments than one per 5 ms tick; feet must be in stance at every sample of a window)
and returns the increments to hand to :meth:`companion.estimator.GroundEstimator.update_odometry`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from foundation.errors import MorphoGearError
from foundation.estimator_params import OdometryNoise
from modes.walk.kinematics import LegKinematics

__all__ = ["LegOdometry", "OdometryCounters", "OdometryError", "OdometryIncrement",
           "fit_stance_motion", "level_rotation"]

_MIN_SPREAD_M = 0.01      # stance feet closer than this together cannot fix a rotation


class OdometryError(MorphoGearError, ValueError):
    """Bad input to the leg odometry (wrong shape, non-finite value, time going backwards)."""


@dataclass(frozen=True)
class OdometryIncrement:
    """The body's planar motion between two joint samples, from the stance feet.

    ``dx_m, dy_m``: displacement of the body origin, body frame at ``t0_s`` (x forward, y right);
    ``dyaw_rad``: yaw change (clockwise from above positive); ``covariance``: (3, 3) of
    (dx_m, dy_m, dyaw_rad) in m^2, m rad, rad^2.
    """

    t0_s: float
    t1_s: float
    dx_m: float
    dy_m: float
    dyaw_rad: float
    covariance: np.ndarray = field(repr=False)
    stance: tuple[bool, ...]        # feet used in the fit (after slip rejection)
    residual_rms_m: float           # rms horizontal residual of the used feet
    slipped_feet: tuple[int, ...] = ()
    # the variances per metre walked (dx, dy, dyaw) that ``covariance`` includes times the
    # increment's own length hypot(dx, dy) (the noise model's random walk in distance); the
    # estimator swaps that length for the recent odometry speed (GroundEstimator.update_odometry)
    per_metre_var: tuple[float, float, float] = (0.0, 0.0, 0.0)

    @property
    def duration_s(self) -> float:
        return self.t1_s - self.t0_s

    def body_twist(self) -> tuple[np.ndarray, np.ndarray]:
        """Mean body-frame velocity over the interval, assuming a constant twist.

        Returns ``(z, cov)``: z = (forward_m_s, right_m_s, yaw_rate_rad_s) in the body frame at
        the interval's midpoint, cov (3, 3) its covariance.

        A constant body twist (v, w) over T moves the origin by ``d = R(wT/2) v T sinc(wT/2)``
        in the start frame; this inverts it (exact for a constant twist, first-order otherwise).

        Raises:
            OdometryError: if the interval is not positive.
        """
        T = self.duration_s
        if not T > 0.0:
            raise OdometryError(f"odometry increment over a non-positive interval ({T!r} s)")
        half = 0.5 * self.dyaw_rad
        scale = 1.0 if abs(half) < 1e-9 else half / math.sin(half)
        c, s = math.cos(half), math.sin(half)
        # A maps (dx, dy, dyaw) -> twist; the dyaw column's effect on (vx, vy) is second order
        # for the small yaw steps of a 5-20 ms window and is left out of the Jacobian.
        A = np.array([[c * scale / T, s * scale / T, 0.0],
                      [-s * scale / T, c * scale / T, 0.0],
                      [0.0, 0.0, 1.0 / T]])
        z = A @ np.array([self.dx_m, self.dy_m, self.dyaw_rad])
        return z, A @ self.covariance @ A.T


def _check_feet(name: str, feet: np.ndarray) -> np.ndarray:
    arr = np.asarray(feet, dtype=float)
    if arr.ndim != 2 or arr.shape[1] not in (2, 3):
        raise OdometryError(f"{name}: expected feet of shape (n, 3) or (n, 2), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise OdometryError(f"{name}: non-finite foot position")
    return arr[:, :2]


def _rigid_fit(src: np.ndarray, dst: np.ndarray) -> tuple[float, np.ndarray]:
    """Least-squares (theta, t) with dst ~ R(theta) src + t (2-D Kabsch)."""
    cs, cd = src.mean(axis=0), dst.mean(axis=0)
    a, b = src - cs, dst - cd
    dot = float(np.sum(a * b))
    cross = float(np.sum(a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]))
    theta = math.atan2(cross, dot)
    c, s = math.cos(theta), math.sin(theta)
    R = np.array([[c, -s], [s, c]])
    return theta, cd - R @ cs


def fit_stance_motion(feet_prev_m: np.ndarray, feet_now_m: np.ndarray, stance: np.ndarray,
                      noise: OdometryNoise, t0_s: float = 0.0, t1_s: float = 0.0
                      ) -> OdometryIncrement | None:
    """The body's motion between two samples from the feet in ``stance`` at both.

    Args:
        feet_prev_m, feet_now_m: foot positions (n, 3) (or (n, 2)) in the body frame at the two
            samples (``LegKinematics.fk`` of the measured joints), metres.
        stance: (n,) bool, feet in stance at both samples (and in between).
        noise: the odometry noise model.
        t0_s, t1_s: the sample times (carried into the increment).

    Returns:
        The increment, or None with fewer than ``noise.min_stance_feet`` usable feet (after
        slip rejection) or stance feet too close together to fix a rotation.

    Raises:
        OdometryError: mismatched shapes or non-finite values.
    """
    f0 = _check_feet("feet_prev_m", feet_prev_m)
    f1 = _check_feet("feet_now_m", feet_now_m)
    mask = np.asarray(stance)
    if f0.shape != f1.shape or mask.shape != (len(f0),):
        raise OdometryError(f"shapes differ: feet {f0.shape} vs {f1.shape}, stance {mask.shape}")
    if mask.dtype != bool:
        raise OdometryError(f"stance must be booleans, got dtype {mask.dtype}")
    use = mask.copy()
    slipped: list[int] = []
    diff_var = 2.0 * noise.foot_sigma_m ** 2
    while True:
        idx = np.flatnonzero(use)
        n = len(idx)
        if n < max(2, noise.min_stance_feet):
            return None
        src, dst = f1[idx], f0[idx]
        if np.max(np.linalg.norm(src - src.mean(axis=0), axis=1)) < _MIN_SPREAD_M:
            return None
        theta, t = _rigid_fit(src, dst)
        c, s = math.cos(theta), math.sin(theta)
        R = np.array([[c, -s], [s, c]])
        res = src @ R.T + t - dst
        err = np.linalg.norm(res, axis=1)
        worst = int(np.argmax(err))
        # a 2-D residual's norm has a Rayleigh spread; its scale is sqrt(diff_var)
        if n >= 3 and err[worst] > noise.slip_gate_sigma * math.sqrt(diff_var):
            use[idx[worst]] = False
            slipped.append(int(idx[worst]))
            continue
        break
    dof = 2 * n - 3
    res_var = float(np.sum(res * res)) / dof
    sigma2 = max(diff_var, res_var)
    g = src[:, ::-1] * np.array([-1.0, 1.0]) @ R.T          # d(R src)/d theta = R [-y, x]
    JtJ = np.zeros((3, 3))
    JtJ[0, 0] = JtJ[1, 1] = n
    JtJ[0, 2] = JtJ[2, 0] = float(g[:, 0].sum())
    JtJ[1, 2] = JtJ[2, 1] = float(g[:, 1].sum())
    JtJ[2, 2] = float(np.sum(g * g))
    cov = sigma2 * np.linalg.inv(JtJ)
    dist = math.hypot(float(t[0]), float(t[1]))
    per_m = (noise.xy_sigma_m_per_rt_m ** 2, noise.xy_sigma_m_per_rt_m ** 2, noise.yaw_sigma_rad_per_rt_m ** 2)
    cov[0, 0] += per_m[0] * dist
    cov[1, 1] += per_m[1] * dist
    cov[2, 2] += per_m[2] * dist
    cov = 0.5 * (cov + cov.T)
    cov.setflags(write=False)
    return OdometryIncrement(t0_s=float(t0_s), t1_s=float(t1_s), dx_m=float(t[0]),
                             dy_m=float(t[1]), dyaw_rad=float(theta), covariance=cov,
                             stance=tuple(bool(v) for v in use),
                             residual_rms_m=math.sqrt(float(np.sum(res * res)) / n),
                             slipped_feet=tuple(slipped), per_metre_var=per_m)


def level_rotation(roll_rad: float, pitch_rad: float) -> np.ndarray:
    """(3, 3) rotation from the body frame (FRD) to the level heading frame: ``Ry(pitch) Rx(roll)``
    of the aerospace ZYX Euler angles (the body-to-NED rotation without its yaw)."""
    cr, sr = math.cos(roll_rad), math.sin(roll_rad)
    cp, sp = math.cos(pitch_rad), math.sin(pitch_rad)
    return np.array([[cp, sp * sr, sp * cr], [0.0, cr, -sr], [-sp, cp * sr, cp * cr]])


@dataclass(frozen=True)
class OdometryCounters:
    """What :class:`LegOdometry` has seen: samples fed, increments out, and why none."""

    samples: int = 0
    increments: int = 0
    too_few_feet: int = 0        # windows that ended with fewer than min_stance_feet
    invalid_samples: int = 0     # non-finite joints or time not increasing (rejected)
    slipped_feet: int = 0


@dataclass(frozen=True)
class _Sample:
    time_s: float
    feet_m: np.ndarray
    contacts: np.ndarray


class LegOdometry:
    """Turns the leg loop's measured joints and planned contacts into odometry increments.

    Args:
        kinematics: the legs' forward kinematics.
        noise: the odometry noise model (``load_estimator().odometry``).

    Call :meth:`update` with every joint sample. A window starts at a sample and grows while at
    least ``min_stance_feet`` feet stay in stance at every sample; it is fitted when it spans
    ``interval_s`` (every sample when 0), or cut at the last sample before the stance set would
    fall below the minimum.
    """

    def __init__(self, kinematics: LegKinematics, noise: OdometryNoise):
        self.kin = kinematics
        self.noise = noise
        self._n = len(kinematics.names)
        self._anchor: _Sample | None = None
        self._prev: _Sample | None = None
        self._common: np.ndarray | None = None
        self._counts = OdometryCounters()

    @property
    def counters(self) -> OdometryCounters:
        return self._counts

    def _count(self, **inc: int) -> None:
        c = self._counts
        self._counts = OdometryCounters(**{k: getattr(c, k) + inc.get(k, 0)
                                           for k in c.__dataclass_fields__})

    def reset(self) -> None:
        """Forget the current window (after a fault, a flight, a manual move)."""
        self._anchor = self._prev = self._common = None

    def _fit(self, a: _Sample, b: _Sample, common: np.ndarray) -> OdometryIncrement | None:
        inc = fit_stance_motion(a.feet_m, b.feet_m, common, self.noise, a.time_s, b.time_s)
        if inc is None:
            self._count(too_few_feet=1)
        else:
            self._count(increments=1, slipped_feet=len(inc.slipped_feet))
        return inc

    def update(self, time_s: float, legs_rad: np.ndarray, contacts: np.ndarray,
               roll_rad: float = 0.0, pitch_rad: float = 0.0) -> list[OdometryIncrement]:
        """Feed one sample: measured joints (4, 3) in radians and planned contacts (4,) bool,
        optionally the body's roll and pitch (rad, the FC's ATTITUDE).

        With roll and pitch the feet are first turned into the level heading frame (body frame
        with the tilt removed, yaw kept), so a body that rocks on its feet (a trot tilts a
        degree or two) does not read as horizontal motion: at 0.4 m below the hips one degree
        of tilt moves a foot 7 mm in the body frame. The increments are then in the level
        heading frame, which is what the planar filter's "body frame" means.

        Returns the increments completed by this sample (usually none or one; two when a
        window is cut and the next one completes at once).

        A non-finite joint or a time not after the previous sample is rejected: counted in
        ``invalid_samples``, the window restarts and nothing is returned.

        Raises:
            OdometryError: wrong shapes or a non-boolean contact vector.
        """
        q = np.asarray(legs_rad, dtype=float)
        c = np.asarray(contacts)
        if q.shape != (self._n, 3):
            raise OdometryError(f"legs_rad: expected shape ({self._n}, 3), got {q.shape}")
        if c.shape != (self._n,) or c.dtype != bool:
            raise OdometryError(f"contacts: expected ({self._n},) booleans, got {c.shape} {c.dtype}")
        self._count(samples=1)
        t = float(time_s)
        if (not np.all(np.isfinite(q)) or not math.isfinite(t)
                or not (math.isfinite(roll_rad) and math.isfinite(pitch_rad))
                or (self._prev is not None and t <= self._prev.time_s)):
            self._count(invalid_samples=1)
            self.reset()
            return []
        feet = self.kin.fk(q)
        if roll_rad or pitch_rad:
            feet = feet @ level_rotation(roll_rad, pitch_rad).T
        cur = _Sample(t, feet, c.copy())
        out: list[OdometryIncrement] = []
        if self._anchor is None:
            self._anchor, self._prev, self._common = cur, cur, c.copy()
            return out
        need = max(2, self.noise.min_stance_feet)
        common = self._common & c
        if int(common.sum()) < need:
            # this sample cannot extend the window: close it at the previous sample
            if self._prev is not self._anchor:
                inc = self._fit(self._anchor, self._prev, self._common)
                if inc is not None:
                    out.append(inc)
            else:
                self._count(too_few_feet=1)
            self._anchor = self._prev
            common = self._anchor.contacts & c
            if int(common.sum()) < need:
                self._anchor, self._prev, self._common = cur, cur, c.copy()
                return out
        self._common, self._prev = common, cur
        if t - self._anchor.time_s >= self.noise.interval_s - 1e-9:
            inc = self._fit(self._anchor, cur, common)
            if inc is not None:
                out.append(inc)
            self._anchor, self._common = cur, c.copy()
        return out
