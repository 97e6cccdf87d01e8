"""The ground-pose estimator: where the robot is on the floor while it stands and walks.

An extended Kalman filter (``filterpy.kalman.ExtendedKalmanFilter``) over the body's planar
pose and velocity in the world frame (NED, see :mod:`foundation.params`)::

    x = [north_m, east_m, yaw_rad, v_north_m_s, v_east_m_s, yaw_rate_rad_s]

yaw wrapped to (-pi, pi] after every step, angle innovations wrapped too. It fuses

* leg odometry (:mod:`companion.odometry`): each increment is turned into the body-frame twist
  it implies over its interval and used as a **measurement** of the state's velocity and yaw
  rate (``h(x) = [R(yaw)^T v, yaw_rate]``), not as the prediction's input. Why: (1) an
  increment can then be gated like any other measurement, so one bad servo read or a slipping
  foot is rejected and counted instead of being absorbed into the pose; (2) the prediction is
  the same time-driven constant-velocity model whichever sources are present, so odometry
  gaps (fewer than two stance feet, a servo fault) need no special case; (3) the velocity the
  FC gets in ODOMETRY is a filtered state, not a raw difference. The price: the filter treats
  successive increments as independent, while the foot noise of one stance phase actually
  telescopes, so the pose covariance from odometry alone is conservative;
* the flight controller's yaw (ATTITUDE.yaw, NED) and yaw rate (the Euler yaw rate from the
  body rates of ATTITUDE), each a scalar measurement;
* external pose (north, east, yaw) from motion capture or vision (ATT_POS_MOCAP,
  VISION_POSITION_ESTIMATE, ODOMETRY), each source with its own noise.

The process model is a constant velocity driven by continuous white acceleration (the
discretisation of ``filterpy.common.Q_continuous_white_noise``), so a prediction split into several intervals
gives the same covariance as one (measurements arrive asynchronously: odometry at 50 Hz,
mocap at 100 Hz, FC attitude at its stream rate).

Bad input and outliers (every one counted per measurement type, see :attr:`counters`):

* a non-finite value is rejected as ``invalid``; a measurement older than the filter by more
  than ``max_lag_s`` is rejected as ``late`` (newer ones predict the filter forward; slightly
  older ones are applied at the filter's time); a wrong shape or a negative or non-finite
  noise level raises :class:`EstimatorError` (a programming error, not data);
* **gating**: the innovation's squared Mahalanobis distance ``y^T S^-1 y`` is compared with the
  chi-square quantile ``gate_probability`` for the measurement's dimension; beyond it the
  measurement is ``rejected`` and the state is untouched;
* **re-acquisition** (so that a source coming back after a long dropout, during which the
  filter drifted further than its covariance admits, is not locked out forever): after
  ``reacquire_after`` consecutive rejections of one type that agree with each other, the filter
  concludes that it, not the source, is wrong: it inflates its covariance by ``dx dx^T`` with
  ``dx = H^+ y`` (so the innovation covariance grows by ``y y^T`` and the distance drops below
  1), applies the newest measurement, and bumps :attr:`reset_counter` (forwarded in
  VISION_POSITION_ESTIMATE and ODOMETRY so the FC knows the estimate jumped). "Agree" means:
  the run's innovations follow a straight line in time within the measurement noise (a
  weighted least-squares line per component, its whitened residual inside the chi-square gate
  for its degrees of freedom). A line, not a constant, because a filter that has drifted keeps
  drifting (a biased odometry) while the run builds up, so its innovations ramp; comparing them
  with a constant would lock the source out exactly when it is needed. Wild values that
  scatter never build such a run, so they stay rejected; a source that is consistently offset
  (or drifting smoothly) is, by design, eventually believed. Any accepted measurement of the
  type ends the run.

While the external source is away the filter runs on odometry and FC yaw; its position
covariance grows (odometry scale error and white foot noise), which the tests check.

The MAVLink messages around it (an estimate out to the FC as VISION_POSITION_ESTIMATE or
ODOMETRY, external poses and ATTITUDE in) are :mod:`companion.pose_messages`.

Use (one clock for every time; the methods take a lock, so the leg loop and the MAVLink thread
may call them concurrently)::

    params = load_estimator()
    est = GroundEstimator(params, now_s, north_m, east_m, yaw_rad)   # e.g. at touchdown
    odo = LegOdometry(kinematics, params.odometry)
    # leg loop, every tick: measured joints, the gait engine's planned contacts and the
    # latest FC roll/pitch (levels the feet; see LegOdometry.update)
    for inc in odo.update(now_s, feedback.legs_rad, out.contacts, roll_rad, pitch_rad):
        est.update_odometry(inc)
    # MAVLink thread
    est.update_attitude(now_s, m.roll, m.pitch, m.yaw, m.rollspeed, m.pitchspeed, m.yawspeed)
    source, n, e, yaw = pose_messages.external_pose_from_mavlink(m)   # ATT_POS_MOCAP, VISION_..., ODOMETRY
    est.update_external_pose(now_s, n, e, yaw, source)
    # lockstep runner with mav_sim_stub.physics.mocap: p = mocap.sample()
    est.update_external_pose(p.time_s, p.position_ned_m[0], p.position_ned_m[1], p.yaw_rad)
    # forward to the FC at its rate
    est.predict_to(now_s)
    mav.send(pose_messages.encode_vision_position_estimate(mav, est.estimate, usec, down_m=fc_down_m))

The estimate is only meaningful on the ground: reset it (:meth:`GroundEstimator.reset`, which
also bumps the reset counter the FC sees) at touchdown from the FC's position.

The leg odometry that feeds it is :mod:`companion.odometry`, its params
:mod:`foundation.estimator_params`.
"""

from __future__ import annotations

import functools
import math
import threading
from dataclasses import dataclass, field, replace

import numpy as np
from filterpy.kalman import ExtendedKalmanFilter
from scipy.stats import chi2

from companion.odometry import OdometryIncrement
from foundation.errors import MorphoGearError
from foundation.estimator_params import EstimatorParams
from foundation.quat import wrap_angle as wrap_angle_rad

__all__ = ["KINDS", "EstimatorError", "GroundEstimator", "PoseEstimate", "SourceCounters",
           "UpdateResult", "euler_yaw_rate", "wrap_angle_rad"]

STATE = ("north_m", "east_m", "yaw_rad", "v_north_m_s", "v_east_m_s", "yaw_rate_rad_s")
# time constant of the recent odometry speed that scales the odometry's distance noise
_ODO_SPEED_TAU_S = 0.1
KINDS = ("odometry", "yaw", "yaw_rate", "mocap", "vision", "external_odometry")
_EXTERNAL = ("mocap", "vision", "external_odometry")


class EstimatorError(MorphoGearError, ValueError):
    """A call the estimator refuses: wrong shape, negative or non-finite noise, unknown source."""


@dataclass(frozen=True)
class PoseEstimate:
    """The filter's state at ``time_s``: NED position (m), yaw (rad, (-pi, pi]), NED velocity
    (m/s), yaw rate (rad/s) and the (6, 6) covariance in that order (:data:`STATE`)."""

    time_s: float
    north_m: float
    east_m: float
    yaw_rad: float
    v_north_m_s: float
    v_east_m_s: float
    yaw_rate_rad_s: float
    covariance: np.ndarray = field(repr=False)
    reset_counter: int = 0

    @property
    def state(self) -> np.ndarray:
        return np.array([self.north_m, self.east_m, self.yaw_rad, self.v_north_m_s,
                         self.v_east_m_s, self.yaw_rate_rad_s])

    @property
    def xy_sigma_m(self) -> float:
        """Square root of the larger eigenvalue of the horizontal position covariance."""
        return math.sqrt(float(np.linalg.eigvalsh(self.covariance[:2, :2])[-1]))

    @property
    def yaw_sigma_rad(self) -> float:
        return math.sqrt(float(self.covariance[2, 2]))

    def body_velocity_m_s(self) -> tuple[float, float]:
        """Velocity in the body frame: (forward, right), m/s."""
        c, s = math.cos(self.yaw_rad), math.sin(self.yaw_rad)
        return (c * self.v_north_m_s + s * self.v_east_m_s,
                -s * self.v_north_m_s + c * self.v_east_m_s)


@dataclass(frozen=True)
class UpdateResult:
    """What one measurement did: ``status`` is accepted | rejected | reacquired | invalid | late;
    ``nis`` the squared Mahalanobis distance of its innovation (NaN when not computed) and
    ``gate`` the chi-square threshold it was compared with."""

    kind: str
    status: str
    nis: float = math.nan
    gate: float = math.nan

    @property
    def accepted(self) -> bool:
        return self.status in ("accepted", "reacquired")


@dataclass(frozen=True)
class SourceCounters:
    """Per measurement type: how many were accepted, gated out, re-admitted, invalid, late."""

    accepted: int = 0
    rejected: int = 0
    reacquired: int = 0
    invalid: int = 0
    late: int = 0

    @property
    def total(self) -> int:
        return self.accepted + self.rejected + self.reacquired + self.invalid + self.late

    @property
    def rejection_rate(self) -> float:
        seen = self.accepted + self.rejected + self.reacquired
        return self.rejected / seen if seen else 0.0


@dataclass
class _Rejected:
    time_s: float
    y: np.ndarray
    R: np.ndarray


def _positive(name: str, v: float) -> float:
    v = float(v)
    if not (math.isfinite(v) and v > 0.0):
        raise EstimatorError(f"{name} must be finite and positive, got {v!r}")
    return v


def _locked(method):
    @functools.wraps(method)
    def wrapper(self, *args, **kwargs):
        with self._lock:
            return method(self, *args, **kwargs)

    return wrapper


class GroundEstimator:
    """The planar EKF. All times are seconds on one monotonic clock (the companion's).

    Args:
        params: the tuning (:func:`foundation.estimator_params.load_estimator`).
        time_s: time of the initial pose.
        north_m, east_m, yaw_rad: the initial pose (e.g. the FC's local position at touchdown,
            or the first external pose).
        xy_sigma_m, yaw_sigma_rad: its uncertainty (default: ``params.initial``); the velocity
            starts at zero with ``params.initial`` uncertainties.

    Raises:
        EstimatorError: non-finite pose or time, non-positive sigma.
    """

    def __init__(self, params: EstimatorParams, time_s: float, north_m: float = 0.0,
                 east_m: float = 0.0, yaw_rad: float = 0.0, *, xy_sigma_m: float | None = None,
                 yaw_sigma_rad: float | None = None):
        self.params = params
        self._lock = threading.RLock()
        self._q_xy = params.process.accel_noise_m_s2_per_rt_hz ** 2
        self._q_yaw = params.process.yaw_accel_noise_rad_s2_per_rt_hz ** 2
        self._gate = {m: float(chi2.ppf(params.gating.gate_probability, m)) for m in (1, 2, 3)}
        self._ekf = ExtendedKalmanFilter(dim_x=6, dim_z=3)
        self._counts = {k: SourceCounters() for k in KINDS}
        self._rejected: dict[str, list[_Rejected]] = {k: [] for k in KINDS}
        self.reset_counter = 0
        self.reset(time_s, north_m, east_m, yaw_rad, xy_sigma_m=xy_sigma_m,
                   yaw_sigma_rad=yaw_sigma_rad, count=False)

    # ---- state -------------------------------------------------------------------------------

    @_locked
    def reset(self, time_s: float, north_m: float, east_m: float, yaw_rad: float, *,
              xy_sigma_m: float | None = None, yaw_sigma_rad: float | None = None,
              count: bool = True) -> None:
        """Restart from a pose (velocity zero); bumps :attr:`reset_counter` unless ``count`` is
        False. Counters are kept.

        Raises:
            EstimatorError: non-finite pose or time, non-positive sigma.
        """
        vals = (time_s, north_m, east_m, yaw_rad)
        if not all(math.isfinite(float(v)) for v in vals):
            raise EstimatorError(f"initial pose and time must be finite, got {vals!r}")
        ini = self.params.initial
        sxy = _positive("xy_sigma_m", ini.xy_sigma_m if xy_sigma_m is None else xy_sigma_m)
        syaw = _positive("yaw_sigma_rad", ini.yaw_sigma_rad if yaw_sigma_rad is None else yaw_sigma_rad)
        self._ekf.x = np.array([[north_m], [east_m], [wrap_angle_rad(yaw_rad)], [0.0], [0.0], [0.0]],
                               dtype=float)
        self._ekf.P = np.diag([sxy ** 2, sxy ** 2, syaw ** 2, ini.velocity_sigma_m_s ** 2,
                               ini.velocity_sigma_m_s ** 2, ini.yaw_rate_sigma_rad_s ** 2])
        self.time_s = float(time_s)
        self._odo_speed = 0.0
        for k in KINDS:
            self._rejected[k].clear()
        if count:
            self.reset_counter += 1

    @property
    @_locked
    def estimate(self) -> PoseEstimate:
        """The current state (at :attr:`time_s`; call :meth:`predict_to` for a later time)."""
        x = self._ekf.x[:, 0]
        cov = self._ekf.P.copy()
        cov.setflags(write=False)
        return PoseEstimate(self.time_s, float(x[0]), float(x[1]), float(x[2]), float(x[3]),
                            float(x[4]), float(x[5]), cov, self.reset_counter)

    @property
    @_locked
    def counters(self) -> dict[str, SourceCounters]:
        """Per measurement type (:data:`KINDS`), a snapshot of the counters."""
        return dict(self._counts)

    def _count(self, kind: str, status: str) -> None:
        c = self._counts[kind]
        self._counts[kind] = SourceCounters(**{**c.__dict__, status: getattr(c, status) + 1})

    # ---- prediction ----------------------------------------------------------------------------

    @_locked
    def predict_to(self, time_s: float) -> None:
        """Advance the state to ``time_s`` with the constant-velocity model (no-op if not later).

        Raises:
            EstimatorError: a non-finite time.
        """
        t = float(time_s)
        if not math.isfinite(t):
            raise EstimatorError(f"time must be finite, got {time_s!r}")
        dt = t - self.time_s
        if dt <= 0.0:
            return
        F = np.eye(6)
        F[0, 3] = F[1, 4] = F[2, 5] = dt
        # the per-axis block of filterpy.common.Q_continuous_white_noise(2, dt, q), written out
        # (it is the same matrix; building it through block_diag costs more than the update)
        q3, q2, q1 = dt ** 3 / 3.0, dt ** 2 / 2.0, dt
        Q = np.zeros((6, 6))
        for i, q in ((0, self._q_xy), (1, self._q_xy), (2, self._q_yaw)):
            Q[i, i], Q[i, i + 3], Q[i + 3, i], Q[i + 3, i + 3] = q3 * q, q2 * q, q2 * q, q1 * q
        self._ekf.F, self._ekf.Q = F, Q
        self._ekf.predict()
        self._ekf.x[2, 0] = wrap_angle_rad(float(self._ekf.x[2, 0]))
        self.time_s = t

    # ---- generic update ----------------------------------------------------------------------

    def _update(self, kind: str, time_s: float, z: np.ndarray, R: np.ndarray, hx, H_fn,
                angle_rows: tuple[int, ...]) -> UpdateResult:
        if not (np.isfinite(z).all() and np.isfinite(R).all() and math.isfinite(float(time_s))):
            self._count(kind, "invalid")
            return UpdateResult(kind, "invalid")
        if time_s < self.time_s - self.params.gating.max_lag_s:
            self._count(kind, "late")
            return UpdateResult(kind, "late")
        self.predict_to(time_s)
        ekf = self._ekf
        zc = z.reshape(-1, 1)

        def residual(a, b):
            y = a - b
            for r in angle_rows:
                y[r, 0] = wrap_angle_rad(float(y[r, 0]))
            return y

        # one filterpy update computes the innovation y, its covariance S and S^-1; the gate
        # looks at them afterwards and, for a measurement it refuses, the prior comes back
        x0, P0 = ekf.x, ekf.P
        ekf.update(zc, H_fn, hx, R=R, residual=residual)
        y = ekf.y
        nis = float(y[:, 0] @ ekf.SI @ y[:, 0])
        gate = self._gate[len(z)]
        status = "accepted"
        if nis > gate:
            ekf.x, ekf.P = x0, P0
            window = self._rejected[kind]
            window.append(_Rejected(self.time_s, y[:, 0].copy(), R))
            if not self._consistent(window):
                window[:] = window[-1:]
            if len(window) < self.params.gating.reacquire_after:
                self._count(kind, "rejected")
                return UpdateResult(kind, "rejected", nis, gate)
            dx = np.linalg.pinv(H_fn(x0)) @ y
            ekf.P = P0 + dx @ dx.T
            status = "reacquired"
            self.reset_counter += 1
            ekf.update(zc, H_fn, hx, R=R, residual=residual)
        self._rejected[kind].clear()
        ekf.x[2, 0] = wrap_angle_rad(float(ekf.x[2, 0]))
        ekf.P = 0.5 * (ekf.P + ekf.P.T)
        self._count(kind, status)
        return UpdateResult(kind, status, nis, gate)

    def _consistent(self, window: list[_Rejected]) -> bool:
        """Do the run's innovations follow a straight line in time within their noise?"""
        n, m = len(window), len(window[0].y)
        if n < 3:
            return True
        t_mean = sum(r.time_s for r in window) / n
        rows, rhs = [], []
        for r in window:
            W = np.linalg.inv(np.linalg.cholesky(r.R))      # whitening: W R W^T = I
            rows.append(np.hstack([W, (r.time_s - t_mean) * W]))
            rhs.append(W @ r.y)
        A, b = np.vstack(rows), np.concatenate(rhs)
        coef, *_ = np.linalg.lstsq(A, b, rcond=None)
        res = b - A @ coef
        dof = (n - 2) * m
        return float(res @ res) <= float(chi2.ppf(self.params.gating.gate_probability, dof))

    # ---- measurements ------------------------------------------------------------------------

    @_locked
    def update_odometry(self, inc: OdometryIncrement) -> UpdateResult:
        """Fuse one leg-odometry increment as a body-frame velocity and yaw-rate measurement
        at ``inc.t1_s`` (see the module doc for why it is a measurement).

        Raises:
            EstimatorError: a non-positive interval or a covariance that is not (3, 3),
                symmetric and positive semi-definite.
        """
        if not inc.duration_s > 0.0:
            raise EstimatorError(f"odometry increment over a non-positive interval ({inc.duration_s!r} s)")
        cov = np.asarray(inc.covariance, dtype=float)
        if (cov.shape != (3, 3) or not np.isfinite(cov).all()
                or np.abs(cov - cov.T).max() > 1e-9 * (np.abs(cov).max() + 1e-300)):
            raise EstimatorError(f"odometry covariance must be a finite symmetric (3, 3), got {cov!r}")
        if (np.diag(cov) < 0.0).any():
            raise EstimatorError(f"odometry covariance has a negative variance: {np.diag(cov)!r}")
        per_m = np.asarray(inc.per_metre_var, dtype=float)
        own = math.hypot(inc.dx_m, inc.dy_m)
        if per_m.any() and np.isfinite(per_m).all() and math.isfinite(own):
            # The random walk in distance is scaled by the recent odometry speed (an average
            # over the increments before this one), not by this increment's own length: a
            # variance that grows with the measured value trusts a short increment more than a
            # long one, and the noisy 20 ms increments of a trot (forward and back) then add
            # up short (lockstep 1 m trot: the filter 10-13 % short, the odometry 5-8 %).
            recent = self._odo_speed * inc.duration_s
            cov = cov + np.diag(per_m * (recent - own))
            cov[np.diag_indices(3)] = np.maximum(np.diag(cov), 0.0)
            inc = replace(inc, covariance=cov)
            if inc.duration_s >= 1e-3:
                a = 1.0 - math.exp(-inc.duration_s / _ODO_SPEED_TAU_S)
                self._odo_speed += a * (own / inc.duration_s - self._odo_speed)
        with np.errstate(over="ignore", invalid="ignore"):
            z, R = inc.body_twist()      # a microsecond interval can overflow: counted invalid

        def hx(x):
            c, s = math.cos(x[2, 0]), math.sin(x[2, 0])
            vn, ve = x[3, 0], x[4, 0]
            return np.array([[c * vn + s * ve], [-s * vn + c * ve], [x[5, 0]]])

        def H_fn(x):
            c, s = math.cos(x[2, 0]), math.sin(x[2, 0])
            vn, ve = x[3, 0], x[4, 0]
            H = np.zeros((3, 6))
            H[0, 2], H[0, 3], H[0, 4] = -s * vn + c * ve, c, s
            H[1, 2], H[1, 3], H[1, 4] = -c * vn - s * ve, -s, c
            H[2, 5] = 1.0
            return H

        return self._update("odometry", inc.t1_s, z, R, hx, H_fn, ())

    @_locked
    def update_yaw(self, time_s: float, yaw_rad: float, sigma_rad: float | None = None) -> UpdateResult:
        """Fuse the FC's yaw (ATTITUDE.yaw, NED, rad); noise ``params.attitude`` unless given.

        Raises:
            EstimatorError: a non-positive or non-finite sigma.
        """
        s = _positive("sigma_rad", self.params.attitude.yaw_sigma_rad if sigma_rad is None else sigma_rad)
        H = np.zeros((1, 6))
        H[0, 2] = 1.0
        return self._update("yaw", time_s, np.array([float(yaw_rad)]), np.array([[s * s]]),
                            lambda x: x[2:3], lambda x: H, (0,))

    @_locked
    def update_yaw_rate(self, time_s: float, yaw_rate_rad_s: float,
                        sigma_rad_s: float | None = None) -> UpdateResult:
        """Fuse a yaw rate (rad/s, NED, the Euler yaw rate); noise ``params.attitude`` unless given.

        Raises:
            EstimatorError: a non-positive or non-finite sigma.
        """
        s = _positive("sigma_rad_s", self.params.attitude.yaw_rate_sigma_rad_s
                      if sigma_rad_s is None else sigma_rad_s)
        H = np.zeros((1, 6))
        H[0, 5] = 1.0
        return self._update("yaw_rate", time_s, np.array([float(yaw_rate_rad_s)]),
                            np.array([[s * s]]), lambda x: x[5:6], lambda x: H, ())

    @_locked
    def update_attitude(self, time_s: float, roll_rad: float, pitch_rad: float, yaw_rad: float,
                        rollspeed_rad_s: float, pitchspeed_rad_s: float, yawspeed_rad_s: float
                        ) -> tuple[UpdateResult, UpdateResult]:
        """Fuse one ATTITUDE message: its yaw and the Euler yaw rate of its body rates,
        ``(q sin(roll) + r cos(roll)) / cos(pitch)``."""
        rate = euler_yaw_rate(roll_rad, pitch_rad, pitchspeed_rad_s, yawspeed_rad_s)
        del rollspeed_rad_s     # does not enter the yaw rate
        return self.update_yaw(time_s, yaw_rad), self.update_yaw_rate(time_s, rate)

    @_locked
    def update_external_pose(self, time_s: float, north_m: float, east_m: float, yaw_rad: float,
                             source: str = "mocap", xy_sigma_m: float | None = None,
                             yaw_sigma_rad: float | None = None) -> UpdateResult:
        """Fuse an external pose (NED position, yaw) from ``source`` (mocap | vision |
        external_odometry); noise from ``params.external`` unless given (external_odometry
        uses the vision noise).

        Raises:
            EstimatorError: an unknown source, a non-positive or non-finite sigma.
        """
        if source not in _EXTERNAL:
            raise EstimatorError(f"unknown external source {source!r} (one of {', '.join(_EXTERNAL)})")
        ext = self.params.external
        base_xy, base_yaw = ((ext.mocap_xy_sigma_m, ext.mocap_yaw_sigma_rad) if source == "mocap"
                             else (ext.vision_xy_sigma_m, ext.vision_yaw_sigma_rad))
        sxy = _positive("xy_sigma_m", base_xy if xy_sigma_m is None else xy_sigma_m)
        syaw = _positive("yaw_sigma_rad", base_yaw if yaw_sigma_rad is None else yaw_sigma_rad)
        H = np.zeros((3, 6))
        H[0, 0] = H[1, 1] = H[2, 2] = 1.0
        R = np.diag([sxy * sxy, sxy * sxy, syaw * syaw])
        z = np.array([float(north_m), float(east_m), float(yaw_rad)])
        return self._update(source, time_s, z, R, lambda x: x[0:3], lambda x: H, (2,))


def euler_yaw_rate(roll_rad: float, pitch_rad: float, pitchspeed_rad_s: float,
                   yawspeed_rad_s: float) -> float:
    """Rate of the NED Euler yaw from body rates q, r (rad/s): (q sin(roll) + r cos(roll)) / cos(pitch)."""
    return ((pitchspeed_rad_s * math.sin(roll_rad) + yawspeed_rad_s * math.cos(roll_rad))
            / math.cos(pitch_rad))
