"""The ground-pose estimator: consistency, gating, dropout and re-acquisition, bad input,
the tuning file, and the MAVLink messages that forward the estimate to the FC.

The consistency test simulates the filter's own model (seeded): a constant-velocity truth
driven by the white acceleration the tuning assumes, measurements with the assumed noise, and
checks the normalised estimation error squared (NEES) against its chi-square bounds.
"""

from __future__ import annotations

import dataclasses
import functools
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import ardupilotmega as mavlink2
from scipy.stats import chi2

from companion.estimator import EstimatorError, GroundEstimator, PoseEstimate, wrap_angle_rad
from companion.odometry import LegOdometry, OdometryIncrement, fit_stance_motion
from companion.pose_messages import (
    attitude_from_mavlink,
    encode_odometry,
    encode_vision_position_estimate,
    external_pose_from_mavlink,
    to_odometry,
    to_vision_position_estimate,
)
from foundation.estimator_params import load_estimator
from foundation.params import ParamsError, default_params_dir, load_gait, load_robot
from modes.walk.engine import GaitEngine, WalkCommand
from modes.walk.kinematics import LegKinematics

PARAMS = load_estimator()


# ---- a simulated world that obeys the filter's model -------------------------------------------

def _twist_matrix(T: float, dyaw: float) -> np.ndarray:
    half = 0.5 * dyaw
    k = 1.0 if abs(half) < 1e-9 else half / math.sin(half)
    c, s = math.cos(half), math.sin(half)
    return np.array([[c * k / T, s * k / T, 0.0], [-s * k / T, c * k / T, 0.0], [0.0, 0.0, 1.0 / T]])


def _increment(t0: float, t1: float, twist: np.ndarray, cov: np.ndarray) -> OdometryIncrement:
    """The increment whose body twist is ``twist`` (the inverse of OdometryIncrement.body_twist)."""
    A = _twist_matrix(t1 - t0, twist[2] * (t1 - t0))
    d = np.linalg.solve(A, twist)
    return OdometryIncrement(t0, t1, float(d[0]), float(d[1]), float(d[2]), cov, (True,) * 4, 0.0)


def _body_twist(x: np.ndarray) -> np.ndarray:
    c, s = math.cos(x[2]), math.sin(x[2])
    return np.array([c * x[3] + s * x[4], -s * x[3] + c * x[4], x[5]])


class World:
    """Truth from the constant-velocity model with the tuned process noise; sensors with the
    tuned noise. ``odo_scale`` multiplies the odometry twist (a calibration error the filter
    does not know about); ``calm`` scales the truth's process noise down (for long runs that
    should stay at walking speeds)."""

    ODO_COV = np.diag([(0.5e-3) ** 2, (0.5e-3) ** 2, math.radians(0.05) ** 2])

    def __init__(self, seed: int, dt_s: float = 0.02, x0=(0.0, 0.0, 0.3, 0.1, 0.0, 0.0),
                 odo_scale: float = 1.0, calm: float = 1.0, params=PARAMS):
        self.rng = np.random.default_rng(seed)
        self.p = params
        self.dt = dt_s
        self.x = np.array(x0, dtype=float)
        self.t = 0.0
        self.odo_scale = odo_scale
        q2 = np.array([[dt_s ** 3 / 3, dt_s ** 2 / 2], [dt_s ** 2 / 2, dt_s]])
        self.L = np.linalg.cholesky(q2)
        pr = params.process
        self.q = (calm * pr.accel_noise_m_s2_per_rt_hz, calm * pr.accel_noise_m_s2_per_rt_hz,
                  calm * pr.yaw_accel_noise_rad_s2_per_rt_hz)

    def start_filter(self, yaw_sigma_rad: float | None = None) -> GroundEstimator:
        """A filter started from the truth plus an error drawn from its initial covariance."""
        ini = self.p.initial
        syaw = ini.yaw_sigma_rad if yaw_sigma_rad is None else yaw_sigma_rad
        n = self.rng.normal(size=6)
        est = GroundEstimator(self.p, self.t, self.x[0] + n[0] * ini.xy_sigma_m,
                              self.x[1] + n[1] * ini.xy_sigma_m, self.x[2] + n[2] * syaw,
                              yaw_sigma_rad=syaw)
        # the truth's velocity is drawn from the filter's prior (which starts at zero)
        self.x[3:5] = n[3:5] * ini.velocity_sigma_m_s
        self.x[5] = n[5] * ini.yaw_rate_sigma_rad_s
        return est

    def step(self) -> OdometryIncrement:
        t0 = self.t
        for i in range(3):
            w = self.L @ self.rng.normal(size=2) * self.q[i]
            self.x[i] += self.x[i + 3] * self.dt + w[0]
            self.x[i + 3] += w[1]
        self.x[2] = wrap_angle_rad(float(self.x[2]))
        self.t += self.dt
        z = _body_twist(self.x) * self.odo_scale
        A = _twist_matrix(self.dt, z[2] * self.dt)
        R = A @ self.ODO_COV @ A.T
        return _increment(t0, self.t, z + np.linalg.cholesky(R) @ self.rng.normal(size=3), self.ODO_COV)

    def yaw(self) -> float:
        return wrap_angle_rad(float(self.x[2] + self.rng.normal() * self.p.attitude.yaw_sigma_rad))

    def yaw_rate(self) -> float:
        return float(self.x[5] + self.rng.normal() * self.p.attitude.yaw_rate_sigma_rad_s)

    def mocap(self) -> tuple[float, float, float]:
        e = self.p.external
        n = self.rng.normal(size=3)
        return (float(self.x[0] + n[0] * e.mocap_xy_sigma_m), float(self.x[1] + n[1] * e.mocap_xy_sigma_m),
                wrap_angle_rad(float(self.x[2] + n[2] * e.mocap_yaw_sigma_rad)))

    def error(self, est: GroundEstimator) -> np.ndarray:
        e = est.estimate.state - self.x
        e[2] = wrap_angle_rad(float(e[2]))
        return e


def _run(seed: int, steps: int, dropout: tuple[float, float] = (math.inf, math.inf), **world_kw):
    """One seeded run: odometry every step (50 Hz), mocap every 2nd (25 Hz) outside the
    dropout, FC yaw and yaw rate every 5th (10 Hz). Returns NEES (steps,), pose NEES,
    the pose-covariance traces and the filter."""
    w = World(seed, **world_kw)
    est = w.start_filter()
    nees, nees_pose, trace = np.zeros(steps), np.zeros(steps), np.zeros(steps)
    for k in range(steps):
        est.update_odometry(w.step())
        if k % 5 == 0:
            est.update_yaw(w.t, w.yaw())
            est.update_yaw_rate(w.t, w.yaw_rate())
        if k % 2 == 0 and not dropout[0] <= w.t < dropout[1]:
            est.update_external_pose(w.t, *w.mocap())
        e, P = w.error(est), est.estimate.covariance
        nees[k] = e @ np.linalg.solve(P, e)
        nees_pose[k] = e[:3] @ np.linalg.solve(P[:3, :3], e[:3])
        trace[k] = P[0, 0] + P[1, 1]
    return nees, nees_pose, trace, est


@functools.cache
def _monte_carlo(runs: int = 50, steps: int = 120, dropout=(0.8, 1.6)):
    res = [_run(seed, steps, dropout) for seed in range(runs)]
    return (np.array([r[0] for r in res]), np.array([r[1] for r in res]),
            np.array([r[2] for r in res]), [r[3] for r in res])


# ---- consistency --------------------------------------------------------------------------------

@pytest.mark.parametrize("which, dim", [(0, 6), (1, 3)], ids=["full-state", "pose"])
def test_average_nees_is_inside_its_chi_square_interval(which, dim):
    """50 Monte-Carlo runs, 2.4 s each with the external source gone from 0.8 s to 1.6 s: the
    run-averaged NEES lies in the two-sided 95 % interval at (nearly) every step, and so does
    its average over time, dropout included."""
    nees = _monte_carlo()[which]
    runs = nees.shape[0]
    lo, hi = chi2.ppf([0.025, 0.975], runs * dim) / runs
    avg = nees.mean(axis=0)
    inside = np.mean((avg > lo) & (avg < hi))
    assert inside >= 0.9, f"only {inside:.0%} of steps inside [{lo:.2f}, {hi:.2f}]"
    assert lo < avg.mean() < hi
    dropout = avg[40:80]
    assert lo < dropout.mean() < hi


def test_clean_data_is_almost_never_gated():
    counts = [est.counters for est in _monte_carlo()[3]]
    for kind in ("odometry", "yaw", "yaw_rate", "mocap"):
        seen = sum(c[kind].accepted + c[kind].rejected for c in counts)
        rejected = sum(c[kind].rejected for c in counts)
        assert seen > 0
        # expected rate 1 - gate_probability = 0.1 %
        assert rejected / seen < 0.005, f"{kind}: {rejected}/{seen} gated"
        assert sum(c[kind].reacquired for c in counts) == 0


def test_position_covariance_grows_during_the_dropout_and_shrinks_after():
    trace = _monte_carlo()[2][0]              # one run, 50 Hz steps, mocap away 0.8-1.6 s
    before, during, after = trace[30:39], trace[41:79], trace[85:]
    assert np.all(np.diff(during) > 0.0)
    assert during[-1] > 20.0 * before.max()
    assert after.max() < 2.0 * before.max()


# ---- gating -------------------------------------------------------------------------------------

def _replay(seed: int, steps: int, wild: dict[int, str]):
    """A clean run; at the steps in ``wild`` one measurement of that kind is replaced by a wild
    one (kind) or left out ("-" + kind). Returns the filter and the results of the wild updates."""
    w = World(seed)
    est = w.start_filter()
    results = []
    for k in range(steps):
        inc = w.step()
        if wild.get(k) == "odometry":            # a slip: 5 cm sideways in 20 ms
            inc = dataclasses.replace(inc, dy_m=inc.dy_m + 0.05)
        if wild.get(k) != "-odometry":
            r = est.update_odometry(inc)
            if wild.get(k) == "odometry":
                results.append(r)
        if k % 5 == 0:
            yaw = w.yaw()
            if wild.get(k) != "-yaw":
                r = est.update_yaw(w.t, yaw + math.radians(40.0) if wild.get(k) == "yaw" else yaw)
                if wild.get(k) == "yaw":
                    results.append(r)
            est.update_yaw_rate(w.t, w.yaw_rate())
        if k % 2 == 0:
            n, e, y = w.mocap()
            if wild.get(k) == "mocap":
                n += 1.0
            if wild.get(k) != "-mocap":
                r = est.update_external_pose(w.t, n, e, y)
                if wild.get(k) == "mocap":
                    results.append(r)
    return est, results


@pytest.mark.parametrize("kind, step", [("mocap", 80), ("yaw", 80), ("odometry", 81)])
def test_one_wild_measurement_is_rejected_not_absorbed(kind, step):
    clean, _ = _replay(11, 120, {step: "-" + kind})
    est, results = _replay(11, 120, {step: kind})
    assert [r.status for r in results] == ["rejected"]
    assert results[0].nis > 10.0 * results[0].gate
    assert est.counters[kind].rejected == clean.counters[kind].rejected + 1
    # the wild value never touched the state: the run ends exactly where the one without it does
    assert np.allclose(est.estimate.state, clean.estimate.state, rtol=0.0, atol=1e-12)
    assert est.reset_counter == clean.reset_counter == 0


def test_a_source_that_returns_offset_after_a_long_dropout_is_reacquired():
    """Odometry 25 % long (a calibration error the filter cannot know): during 20 s without
    mocap the filter drifts far beyond its covariance. When mocap returns its innovations are
    huge but agree with each other: after ``reacquire_after`` of them the filter re-admits
    the source and converges to it."""
    w = World(5, x0=(0.0, 0.0, 0.3, 0.15, 0.05, 0.0), odo_scale=1.25, calm=0.01)
    est = w.start_filter()
    w.x[3:5] = (0.15, 0.05)
    for k in range(1100):                           # 2 s with mocap, 20 s without
        est.update_odometry(w.step())
        if k % 5 == 0:
            est.update_yaw(w.t, w.yaw())
            est.update_yaw_rate(w.t, w.yaw_rate())
        if k < 100 and k % 2 == 0:
            assert est.update_external_pose(w.t, *w.mocap()).accepted
    drift = w.error(est)[:2]
    sigma = math.sqrt(max(np.linalg.eigvalsh(est.estimate.covariance[:2, :2])))
    assert np.linalg.norm(drift) > 5.0 * sigma, "the scenario must leave the filter inconsistent"
    statuses = []
    for k in range(60):
        est.update_odometry(w.step())
        if k % 2 == 0:
            statuses.append(est.update_external_pose(w.t, *w.mocap()).status)
    n = PARAMS.gating.reacquire_after
    assert statuses[: n - 1] == ["rejected"] * (n - 1)
    assert statuses[n - 1] == "reacquired"
    assert statuses[-5:] == ["accepted"] * 5
    assert est.counters["mocap"].reacquired == 1
    assert est.reset_counter == 1, est.counters
    assert np.linalg.norm(w.error(est)[:2]) < 0.01


def test_wild_values_that_disagree_are_never_reacquired():
    w = World(6)
    est = w.start_filter()
    rng = np.random.default_rng(60)
    for k in range(400):
        est.update_odometry(w.step())
        if k % 5 == 0:
            est.update_yaw(w.t, w.yaw())
        if k % 2 == 0:
            n, e, y = w.mocap()
            if k >= 100:                            # the source goes haywire: metres of scatter
                n, e = n + rng.uniform(-5, 5), e + rng.uniform(-5, 5)
            est.update_external_pose(w.t, n, e, y)
    c = est.counters["mocap"]
    assert c.reacquired == 0
    assert c.rejected >= 0.97 * 150
    assert np.linalg.norm(w.error(est)[:2]) < 0.05


# ---- bad input ----------------------------------------------------------------------------------

def test_non_finite_and_late_measurements_are_rejected_and_counted():
    w = World(2)
    est = w.start_filter()
    for _ in range(10):
        est.update_odometry(w.step())
    before = est.estimate
    assert est.update_external_pose(w.t, math.nan, 0.0, 0.0).status == "invalid"
    assert est.update_yaw(w.t, math.inf).status == "invalid"
    assert est.update_yaw_rate(math.nan, 0.0).status == "invalid"
    late = w.t - PARAMS.gating.max_lag_s - 0.01
    assert est.update_external_pose(late, *w.mocap()).status == "late"
    after = est.estimate
    assert np.array_equal(before.state, after.state) and after.time_s == before.time_s
    assert est.counters["mocap"].invalid == 1 and est.counters["mocap"].late == 1
    assert est.counters["yaw"].invalid == 1 and est.counters["yaw_rate"].invalid == 1
    # an increment over a vanishing interval implies an infinite velocity noise: invalid
    tiny = OdometryIncrement(0.0, 1e-160, 0.001, 0.0, 0.0, World.ODO_COV, (True,) * 4, 0.0)
    assert est.update_odometry(tiny).status == "invalid"
    assert est.counters["odometry"].invalid == 1
    # slightly late (inside max_lag_s) is applied at the filter's time
    r = est.update_external_pose(w.t - 0.5 * PARAMS.gating.max_lag_s, *w.mocap())
    assert r.status == "accepted" and est.time_s == w.t


def test_programming_errors_raise_typed_errors():
    est = World(0).start_filter()
    with pytest.raises(EstimatorError, match="sigma"):
        est.update_yaw(0.1, 0.0, sigma_rad=-0.01)
    with pytest.raises(EstimatorError, match="sigma"):
        est.update_external_pose(0.1, 0.0, 0.0, 0.0, xy_sigma_m=0.0)
    with pytest.raises(EstimatorError, match="unknown external source"):
        est.update_external_pose(0.1, 0.0, 0.0, 0.0, source="gps")
    bad = OdometryIncrement(0.0, 0.02, 0.0, 0.0, 0.0, np.diag([-1e-6, 1e-6, 1e-6]), (True,) * 4, 0.0)
    with pytest.raises(EstimatorError, match="negative variance"):
        est.update_odometry(bad)
    with pytest.raises(EstimatorError, match=r"\(3, 3\)"):
        est.update_odometry(dataclasses.replace(bad, covariance=np.eye(2)))
    with pytest.raises(EstimatorError, match="interval"):
        est.update_odometry(dataclasses.replace(bad, t1_s=0.0, covariance=np.eye(3)))
    with pytest.raises(EstimatorError, match="finite"):
        GroundEstimator(PARAMS, 0.0, math.nan, 0.0, 0.0)


def test_yaw_stays_wrapped_across_pi():
    """Turning through +-pi: the state stays in (-pi, pi] and measurements on the other side
    of the cut give small innovations (accepted, not gated)."""
    w = World(9, x0=(0.0, 0.0, math.pi - 0.2, 0.0, 0.0, 0.8))
    est = w.start_filter(yaw_sigma_rad=math.radians(2.0))
    w.x[5] = 0.8
    est.update_yaw_rate(0.0, 0.8, sigma_rad_s=0.01)
    yaws = []
    for k in range(100):
        est.update_odometry(w.step())
        if k % 2 == 0:
            assert est.update_external_pose(w.t, *w.mocap()).accepted
        yaws.append(est.estimate.yaw_rad)
        assert abs(w.error(est)[2]) < math.radians(1.0)
    yaws = np.array(yaws)
    assert np.all((yaws > -math.pi) & (yaws <= math.pi))
    assert yaws.min() < -2.5 and yaws.max() > 2.5           # it did cross the cut
    assert est.counters["mocap"].rejected == 0
    assert wrap_angle_rad(math.pi) == pytest.approx(math.pi)
    assert wrap_angle_rad(-math.pi) == pytest.approx(math.pi)
    assert np.allclose(wrap_angle_rad(np.array([3 * math.pi, -0.5])), [math.pi, -0.5])


# ---- the whole chain: gait engine -> joints -> leg odometry -> estimator ------------------------

def test_walking_with_noisy_servos_and_fc_yaw_only_tracks_the_planned_path():
    robot, gait = load_robot(), load_gait()
    kin = LegKinematics.from_params(robot)
    eng = GaitEngine(robot, gait)
    eng.command(WalkCommand("trot", math.radians(30.0), 0.42))
    odo = LegOdometry(kin, PARAMS.odometry)
    yaw0 = 0.7                                  # the body faces 40 deg east of north
    est = GroundEstimator(PARAMS, 0.0, 2.0, -1.0, yaw0, xy_sigma_m=0.001, yaw_sigma_rad=0.001)
    rng = np.random.default_rng(4)
    t, k, out = 0.0, 0, eng.tick()
    while out.state != "standing":
        q = out.joints_rad + rng.normal(0.0, math.radians(0.088 / math.sqrt(12)), (4, 3))
        for inc in odo.update(t, q, out.contacts):
            assert est.update_odometry(inc).accepted
        if k % 20 == 0:
            est.update_yaw(t, yaw0 + rng.normal() * PARAMS.attitude.yaw_sigma_rad)
        out, t, k = eng.tick(), t + 0.005, k + 1
    c, s = math.cos(yaw0), math.sin(yaw0)
    dx, dy = out.body_displacement_m
    truth = np.array([2.0 + c * dx - s * dy, -1.0 + s * dx + c * dy])
    e = est.estimate
    err = np.array([e.north_m, e.east_m]) - truth
    assert np.linalg.norm(err) < 0.01
    assert err @ np.linalg.solve(e.covariance[:2, :2], err) < chi2.ppf(0.997, 2)
    assert math.hypot(e.v_north_m_s, e.v_east_m_s) < 0.02     # standing again


def test_the_distance_noise_does_not_weight_an_increment_by_its_own_length():
    """The odometry's random walk in distance (``xy_sigma_m_per_rt_m``) must not give an
    increment a variance from its own length: a long one would then count less than a short
    one, and the noisy increments of a real walk (lockstep trot: 1.4 m forward and 0.4 m back
    in 20 ms increments for 1 m walked) come out short -- the filter 10-13 % short of the
    odometry it was fed. Here exact increments alternate 3 mm and 1 mm (0.1 m/s, 1 m in
    10 s): the filter must move by their sum (weighting each by its own length: 0.83 m)."""
    noise = PARAMS.odometry
    assert noise.xy_sigma_m_per_rt_m > 0.0
    feet = np.array([[0.3, 0.3], [-0.3, 0.3], [-0.3, -0.3], [0.3, -0.3]])
    est = GroundEstimator(PARAMS, 0.0, 0.0, 0.0, 0.0, xy_sigma_m=0.001, yaw_sigma_rad=0.001)
    dt, t, x = 0.02, 0.0, 0.0
    for k in range(550):                    # 10 s walking, 1 s standing
        d = (0.003 if k % 2 else 0.001) if k < 500 else 0.0
        inc = fit_stance_motion(feet - [x, 0.0], feet - [x + d, 0.0], np.ones(4, bool), noise, t, t + dt)
        assert est.update_odometry(inc).accepted
        if k % 5 == 0:
            est.update_yaw(t + dt, 0.0)
        t, x = t + dt, x + d
    assert x == pytest.approx(1.0)
    assert est.estimate.north_m == pytest.approx(x, rel=0.02)


# ---- the tuning file ----------------------------------------------------------------------------

def _variant(tmp_path, old: str, new: str):
    text = (default_params_dir() / "estimator.toml").read_text()
    assert old in text
    p = tmp_path / "estimator.toml"
    p.write_text(text.replace(old, new, 1))
    return p


def test_default_tuning_loads_in_si_units():
    p = load_estimator()
    assert p.attitude.yaw_sigma_rad == pytest.approx(math.radians(2.0))
    assert p.process.yaw_accel_noise_rad_s2_per_rt_hz == pytest.approx(math.radians(60.0))
    assert p.odometry.yaw_sigma_rad_per_rt_m == pytest.approx(math.radians(3.0))
    assert p.gating.reacquire_after == 10
    with pytest.raises(dataclasses.FrozenInstanceError):
        p.gating.reacquire_after = 3


@pytest.mark.parametrize("old, new, key, why", [
    ("mocap_xy_sigma_m = 0.001", "mocap_xy_sigma_m = -0.001", "external.mocap_xy_sigma_m", "outside"),
    ("mocap_xy_sigma_m = 0.001", "mocap_xy_sigma_mm = 1.0", "external.mocap_xy_sigma_mm", "wrong unit"),
    ("gate_probability = 0.999", "gate_probability = 1.5", "gating.gate_probability", "outside"),
    ("reacquire_after = 10", "reacquire_after = 2.5", "gating.reacquire_after", "whole number"),
    ("max_lag_s = 0.05", "", "gating.max_lag_s", "missing key"),
    ("max_lag_s = 0.05", "max_lag_s = 0.05\nlag_fudge = 1", "gating.lag_fudge", "unknown key"),
    ("version = 1", "version = 2", "version", "unsupported version"),
    ("[attitude]", "[attitudes]", "attitudes", "unknown section"),
])
def test_bad_tuning_names_the_file_and_the_key(tmp_path, old, new, key, why):
    path = _variant(tmp_path, old, new)
    with pytest.raises(ParamsError, match=why) as info:
        load_estimator(path)
    assert info.value.key == key
    assert info.value.path == str(path)


# ---- MAVLink ------------------------------------------------------------------------------------

def _estimate(yaw_rad=0.5) -> PoseEstimate:
    cov = np.diag([0.01, 0.02, 0.003, 0.001, 0.002, 0.0004])
    cov[0, 1] = cov[1, 0] = 0.005
    cov[0, 2] = cov[2, 0] = 0.001
    return PoseEstimate(12.5, 1.5, -2.0, yaw_rad, 0.2, 0.1, 0.05, cov, reset_counter=3)


def _roundtrip(msg):
    mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=191)
    return mav.parse_char(msg.pack(mav))


def test_vision_position_estimate_carries_the_pose_and_its_covariance():
    est = _estimate()
    f = to_vision_position_estimate(est, 123_456_789, down_m=-0.4, roll_rad=0.01,
                                    pitch_rad=-0.02, down_var_m2=0.04, attitude_var_rad2=1e-4)
    assert (f["x"], f["y"], f["z"], f["yaw"]) == (1.5, -2.0, -0.4, 0.5)
    cov = f["covariance"]
    assert len(cov) == 21
    # upper-right triangle row-major of (x, y, z, roll, pitch, yaw)
    assert cov[0] == 0.01 and cov[1] == 0.005 and cov[5] == 0.001   # xx, xy, x-yaw
    assert cov[6] == 0.02 and cov[11] == 0.04 and cov[15] == 1e-4    # yy, zz, roll-roll
    assert cov[20] == 0.003                                           # yaw-yaw
    mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=191)
    back = _roundtrip(encode_vision_position_estimate(mav, est, 123_456_789, down_m=-0.4))
    assert back.get_type() == "VISION_POSITION_ESTIMATE"
    assert back.usec == 123_456_789 and back.reset_counter == 3
    assert back.x == pytest.approx(1.5) and back.yaw == pytest.approx(0.5)
    assert external_pose_from_mavlink(back) == ("vision", pytest.approx(1.5), pytest.approx(-2.0),
                                                pytest.approx(0.5))


def test_odometry_message_has_body_frame_velocity_and_the_yaw_in_its_quaternion():
    est = _estimate(yaw_rad=math.pi / 2)            # facing east: v_east is forward
    f = to_odometry(est, 5_000_000)
    assert f["vx"] == pytest.approx(0.1) and f["vy"] == pytest.approx(-0.2)
    assert f["yawspeed"] == 0.05
    assert f["frame_id"] == mavlink2.MAV_FRAME_LOCAL_FRD
    assert f["child_frame_id"] == mavlink2.MAV_FRAME_BODY_FRD
    # velocity covariance rotated into the body frame: forward = east here
    assert f["velocity_covariance"][0] == pytest.approx(0.002)
    assert f["velocity_covariance"][6] == pytest.approx(0.001)
    mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=191)
    back = _roundtrip(encode_odometry(mav, est, 5_000_000))
    assert back.get_type() == "ODOMETRY"
    source, n, e, yaw = external_pose_from_mavlink(back)
    assert source == "external_odometry"
    assert (n, e, yaw) == (pytest.approx(1.5), pytest.approx(-2.0), pytest.approx(math.pi / 2))
    with pytest.raises(EstimatorError, match="quality"):
        to_odometry(est, 0, quality=101)
    with pytest.raises(EstimatorError, match="usec"):
        to_vision_position_estimate(est, -1)


def test_incoming_mocap_and_attitude_messages_are_read():
    mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    yaw = -2.5
    q = [math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)]
    mocap = _roundtrip(mav.att_pos_mocap_encode(1, q, 3.0, 4.0, -0.3))
    assert external_pose_from_mavlink(mocap) == ("mocap", pytest.approx(3.0), pytest.approx(4.0),
                                                 pytest.approx(yaw, abs=1e-6))
    att = _roundtrip(mav.attitude_encode(1000, 0.0, 0.0, 1.2, 0.0, 0.0, 0.3))
    assert attitude_from_mavlink(att) == (pytest.approx(1.2), pytest.approx(0.3))
    tilted = _roundtrip(mav.attitude_encode(1000, 0.3, 0.0, 1.2, 0.0, 0.2, 0.3))
    assert attitude_from_mavlink(tilted)[1] == pytest.approx(0.2 * math.sin(0.3) + 0.3 * math.cos(0.3), rel=1e-5)
    with pytest.raises(EstimatorError, match="not an external pose"):
        external_pose_from_mavlink(att)
    with pytest.raises(EstimatorError, match="not ATTITUDE"):
        attitude_from_mavlink(mocap)


def test_concurrent_callers_are_serialised():
    """The leg loop and the MAVLink thread may call at once: nothing is lost or torn."""
    import threading

    est = GroundEstimator(PARAMS, 0.0, 0.0, 0.0, 0.0)
    cov = World.ODO_COV

    def legs():
        for k in range(300):
            est.update_odometry(_increment(k * 0.005, (k + 1) * 0.005, np.zeros(3), cov))

    def fc():
        for k in range(300):
            est.update_yaw(k * 0.005, 0.0)
            assert est.estimate.time_s >= 0.0

    threads = [threading.Thread(target=legs), threading.Thread(target=fc)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    c = est.counters
    assert c["odometry"].total == 300 and c["yaw"].total == 300
    assert np.all(np.isfinite(est.estimate.covariance))


def test_mujoco_walk_with_a_mocap_dropout_stays_inside_its_covariance_and_recovers():
    """The companion's own program trots the lockstep MuJoCo robot 0.42 m; its estimator gets
    the servos' encoder angles (levelled by the FC's roll and pitch), the planned contacts, the
    FC's yaw and a 50 Hz mocap, which is gone from 1.5 s to 6 s after the walk starts. The
    simulated feet slip, which odometry cannot see: the error must stay inside three sigmas of
    the filter's covariance, and the returning mocap must pull the estimate back."""
    pytest.importorskip("mujoco")
    from companion.program import CompanionParams, ProgramConfig
    from foundation import protocol as P
    from foundation.params import default_params_dir
    from mav_sim_stub.fc.params_store import FcParams
    from mav_sim_stub.lockstep import LockstepSim, MocapConfig
    from mav_sim_stub.physics import MujocoVehicle, StartPose

    robot, gait = load_robot(), load_gait()
    stand = StartPose.standing(robot, gait.common.theta1_init_rad)
    vehicle = MujocoVehicle(robot, StartPose(legs_rad=stand.legs_rad, grippers_rad=np.full(4, robot.gripper.open_rad)),
                            live_grippers=False)
    start = 2.0             # the walk starts here (the FC heard, a settle)
    mocap = MocapConfig(rate_hz=100, send_rate_hz=50, seed=3, dropouts_s=((start + 1.5, start + 6.0),))
    sim = LockstepSim(CompanionParams.load(default_params_dir()), ProgramConfig(body_trim_hz=0.0), vehicle,
                      world_robot=robot, fc_params=FcParams.load(), mocap=mocap)
    worst = {"ratio": 0.0, "err_m": 0.0}

    def watch(s):
        est = s.program.nav.estimator
        t = s.time_s
        if est is None or not start + 1.5 <= t < start + 6.0:
            return
        est.predict_to(t)
        e = est.estimate
        p = s.vehicle.pose_ned()[0]
        err = math.hypot(e.north_m - p[0], e.east_m - p[1])
        worst["err_m"] = max(worst["err_m"], err)
        worst["ratio"] = max(worst["ratio"], err / e.xy_sigma_m)

    sim.observers.append(watch)
    sim.client.wait_for_fc()
    sim.run_until(lambda: sim.time_s >= start, 5.0)
    p0 = sim.vehicle.pose_ned()[0].copy()
    sim.client.send(P.WalkRequest(0.42, 0.0, "trot", 1.0), timeout_s=60.0)
    sim.run_until(lambda: sim.time_s >= start + 7.0, 10.0)      # the mocap is back for a while
    walked = float(np.linalg.norm(sim.vehicle.pose_ned()[0][:2] - p0[:2]))
    assert walked > 0.3
    assert 0.002 < worst["err_m"] < 0.2 * walked      # odometry alone: some drift, bounded
    assert worst["ratio"] < 3.0
    est = sim.program.nav.estimator
    est.predict_to(sim.time_s)
    p = sim.vehicle.pose_ned()[0]
    assert math.hypot(est.estimate.north_m - p[0], est.estimate.east_m - p[1]) < 0.005
    c = est.counters
    assert c["odometry"].rejection_rate < 0.05
    assert c["mocap"].accepted > 100
    sim.close()


_MEASUREMENT = st.tuples(
    st.sampled_from(["odometry", "yaw", "yaw_rate", "mocap", "vision"]),
    st.floats(0.0, 0.2),                                       # time step, s
    st.lists(st.floats(-50.0, 50.0), min_size=3, max_size=3),   # values (wild ones too)
)


@settings(max_examples=40, deadline=None)
@given(st.lists(_MEASUREMENT, min_size=1, max_size=40))
def test_any_sequence_of_measurements_keeps_the_filter_well_formed(seq):
    """Whatever arrives (in range or wild, in any order and spacing), the covariance stays
    symmetric positive definite, the yaw wrapped, the state finite, and every measurement is
    counted exactly once."""
    est = GroundEstimator(PARAMS, 0.0, 0.0, 0.0, 0.0)
    t = 0.0
    for kind, dt, (a, b, c) in seq:
        t0, t = t, t + dt
        if kind == "odometry":
            if t > t0:
                est.update_odometry(OdometryIncrement(t0, t, a * 0.01, b * 0.01, c * 0.01,
                                                      World.ODO_COV, (True,) * 4, 0.0))
        elif kind == "yaw":
            est.update_yaw(t, a)
        elif kind == "yaw_rate":
            est.update_yaw_rate(t, b)
        else:
            est.update_external_pose(t, a, b, c, source=kind)
        e = est.estimate
        assert np.all(np.isfinite(e.state))
        assert -math.pi < e.yaw_rad <= math.pi
        assert np.allclose(e.covariance, e.covariance.T)
        assert np.linalg.eigvalsh(e.covariance)[0] > 0.0
    times = np.cumsum([dt for _, dt, _ in seq])
    before = np.concatenate([[0.0], times[:-1]])
    sent = sum(1 for (kind, _, _), t1, t0 in zip(seq, times, before, strict=True)
               if kind != "odometry" or t1 > t0)
    assert sum(c.total for c in est.counters.values()) == sent
