"""CALIBRATE in the running companion: the hip-yaw routine on the robot, the fit, the file.

The way an autopilot runs an onboard calibration (ArduPilot's compass calibration: the ground
station starts it, the vehicle plays it, reports progress and the result, and saves it):
``CALIBRATE`` (:data:`foundation.protocol.CMD_CALIBRATE`) reaches the supervisor, which checks
that the robot stands idle on the ground (and the component, that the external pose is fresh);
its ``StartCalibration`` action comes here through the body (:meth:`OnboardCalibration.start`).

1. The body plays :class:`companion.calibration.RoutinePlan` (the held body poses of
   ``ROUTINE_POSES`` on four feet, back to standing at the end) at its 200 Hz rate, through the
   servo map the companion started with (calibrated: the joints it reads and writes are the
   kinematics' joints).
2. :meth:`OnboardCalibration.sample` (the router thread, every ``sample_period_s``) averages the
   end of every hold with :class:`companion.calibration.HoldAverager`: the measured joints, the
   ground-pose estimator's north, east and yaw (:class:`companion.ground_nav.GroundNav`, fusing
   the external pose, leg odometry and the FC's yaw) and the FC's roll and pitch. An external
   pose older than ``max_pose_age_s`` during the routine aborts it (the fit needs one). A sample
   is taken only while the legs are still (no joint moved faster than ``SETTLED_RAD_S`` over
   the last ``SETTLED_BASELINE_S``): on a loaded computer the real-time sim, and on the robot a
   body still swaying, can put the end of a hold's motion inside its window, and a foot seen
   mid-motion is not a foot standing still.
3. At the end the fit (:func:`companion.calibration.identify_hip_yaw`) runs on the holds, the
   corrections are weighed against the calibration in use (:func:`combine`), and every leg's
   correction and standard error goes out as a STATUSTEXT line starting ``calibration:``.
4. With ``save``: :func:`write_calibration` writes the params folder's ``calibration.toml``
   (the previous one kept as ``calibration.toml.bak-<UTC time>``). It applies at the **next
   start** of the companion: the servo map is folded into the driver's limits and every goal,
   and changing it under a loaded robot would step every hip by its correction at once.
   The fit is always relative to the calibration the companion runs with, so a second run
   before a restart measures the same errors again (and writes the same kind of result).

A stop, halt or fault aborts the routine (the supervisor ends the command FAILED); a fit that
cannot be trusted (:class:`CalibrationError`) or a write that fails ends it FAILED with the
reason. Nothing is written in any of these cases.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from companion.calibration import (
    CalibrationError,
    HoldAverager,
    RoutinePlan,
    RoutineTiming,
    combine,
    identify_hip_yaw,
    write_calibration,
)
from companion.supervisor import StartCalibration
from foundation.errors import MorphoGearError
from foundation.params import Calibration
from foundation.protocol import CALIBRATION_RETRYABLE, CALIBRATION_TEXT, CalibrateRequest

log = logging.getLogger(__name__)

SOURCE = "robot"
FIRST_SIGMA_RAD = math.radians(1.0)     # zeros set by eye (README: 1 deg is a careful job)
MIN_SAMPLES_PER_HOLD = 3
SETTLED_RAD_S = 0.02                    # 1.1 deg/s; the routine's moves peak near 0.25 rad/s
SETTLED_BASELINE_S = 0.2                # over 0.2 s, one encoder tick (0.0015 rad) is 0.0075 rad/s


class OnboardCalibrationError(MorphoGearError):
    """CALIBRATE could not start (the reason goes back in the FAILED ack)."""


@dataclass
class _Run:
    token: int
    request: CalibrateRequest
    plan: RoutinePlan
    holds: HoldAverager
    started_s: float
    aborting: bool = False
    unsettled: int = 0                  # samples skipped in a window because the legs moved


class OnboardCalibration:
    """The companion's CALIBRATE (see the module doc). Router thread, except ``_routine_done``.

    Args:
        body: the :class:`companion.body.Body` (plays the routine, gives the feedback).
        nav: the :class:`companion.ground_nav.GroundNav` (the pose, roll and pitch).
        component: the :class:`companion.component.CompanionComponent` (STATUSTEXT, motion_done).
        call_soon: runs a callable in the router thread (``Router.call_soon``).
        params_dir: where ``calibration.toml`` is written.
        path: the file written instead (default: ``params_dir/calibration.toml``).
        source: the written file's ``source`` (default "robot").
        applied: the calibration the companion started with (None: none).
        leg_names: the params' leg order.
    """

    def __init__(self, body, nav, component, call_soon: Callable[[Callable], None], *, params_dir: Path,
                 applied: Calibration | None, leg_names: tuple[str, ...], max_pose_age_s: float = 1.0,
                 path: Path | None = None, source: str = SOURCE, clock: Callable[[], float] = time.monotonic):
        self.body, self.nav, self.component = body, nav, component
        self.call_soon = call_soon
        self.path = Path(path) if path is not None else Path(params_dir) / "calibration.toml"
        self.source = source
        self.leg_names = tuple(leg_names)
        if applied is not None:
            self.current = np.array(applied.offsets_rad, dtype=float)
            self.current_sigma_rad = float(applied.hip_yaw_sigma_rad)
        else:
            self.current = np.zeros((len(self.leg_names), 3))
            self.current_sigma_rad = FIRST_SIGMA_RAD
        self.max_pose_age_s = max_pose_age_s
        self.clock = clock
        self.run: _Run | None = None
        self.saved: Path | None = None      # written by this process (applies at the next start)
        self.last_result: dict | None = None
        self._recent: list[tuple[float, np.ndarray]] = []   # (feedback time, legs) of the last ~0.2 s

    # ---- router thread ---------------------------------------------------------------------

    def start(self, action: StartCalibration) -> None:
        """Start the routine for ``action`` (the body's executor hands it here).

        Raises:
            OnboardCalibrationError, CalibrationError: already running, a bad timing.
        """
        if self.run is not None:
            raise OnboardCalibrationError("a calibration is already running")
        req = action.request
        timing = RoutineTiming(move_s=req.move_s, hold_s=req.hold_s, average_s=min(0.3, 0.75 * req.hold_s))
        plan = RoutinePlan(self.body.engine.kin, self.body.engine.standing_feet(), timing)
        self.run = _Run(action.token, req, plan, HoldAverager(plan.windows), self.clock())
        self._recent = []
        self.body.play_routine(action.token, plan, self._routine_done)
        log.info("calibration routine started: %d poses, %.1f s", len(plan.q), plan.duration_s)

    def sample(self) -> None:
        """Average the end of each hold (router's ``call_every``)."""
        run = self.run
        rc = self.body.routine_clock
        if run is None or run.aborting or rc is None or rc[0] != run.token:
            return
        now = self.clock()
        problem = self.nav.external_pose_problem(self.max_pose_age_s)
        if problem is not None:
            run.aborting = True
            self.body.abort_routine(run.token, f"aborted, nothing written: {problem}")
            return
        t = now - rc[1]
        fb = self.body.feedback
        est = self.nav.estimator
        if fb is None or est is None:
            return
        legs = np.asarray(fb.legs_rad, dtype=float)
        if not self._recent or fb.time_s > self._recent[-1][0]:
            self._recent = [r for r in self._recent if fb.time_s - r[0] <= 2 * SETTLED_BASELINE_S]
            self._recent.append((fb.time_s, legs))
        if not any(a <= t <= b for a, b in run.holds.windows):
            return
        old = [r for r in self._recent if fb.time_s - r[0] >= SETTLED_BASELINE_S]
        if not old:
            run.unsettled += 1
            return
        t0, q0 = old[-1]
        if float(np.max(np.abs(legs - q0))) / (fb.time_s - t0) > SETTLED_RAD_S:
            run.unsettled += 1
            return
        self.nav.process()              # the queued joint samples first: the filter in time order
        est.predict_to(now)
        e = est.estimate
        run.holds.add(t, legs, e.north_m, e.east_m, e.yaw_rad,
                      self.nav.roll_rad, self.nav.pitch_rad)

    def _finish(self, token: int, ok: bool, reason: str) -> None:
        run = self.run
        if run is None or run.token != token:
            return
        self.run = None
        if not ok:
            self.component.motion_done(token, False, reason or "routine aborted")
            return
        try:
            text = self._fit_and_save(run)
        except CalibrationError as exc:
            counts = run.holds.counts()
            self._say(f"samples per hold {min(counts)}..{max(counts)} (legs moving: {run.unsettled} skipped)", 4)
            more = f" {CALIBRATION_RETRYABLE}" if exc.retryable else ""
            self.component.motion_done(token, False, f"{exc} (nothing written){more}")
            return
        self.component.motion_done(token, True, text)

    def _say(self, text: str, severity: int = 6) -> None:
        self.component.statustext(CALIBRATION_TEXT + text, severity)

    def _fit_and_save(self, run: _Run) -> str:
        holds = run.holds.holds(min_samples=MIN_SAMPLES_PER_HOLD)
        kin = self.body.engine.kin
        fit = identify_hip_yaw(kin, holds, max_sigma_deg=run.request.max_sigma_deg)
        new = self.current.copy()
        new[:, 0], sigma1 = combine(self.current[:, 0], self.current_sigma_rad, fit)
        elapsed = self.clock() - run.started_s
        counts = run.holds.counts()
        self._say(f"{fit.holds} holds in {elapsed:.0f} s ({min(counts)}..{max(counts)} samples each, "
                  f"{run.unsettled} skipped: legs moving); feet spread {fit.spread_before_m * 1e3:.2f} mm -> "
                  f"{fit.spread_after_m * 1e3:.2f} mm")
        for i, name in enumerate(self.leg_names):
            self._say(f"{name} hip yaw {math.degrees(fit.correction_rad[i]):+.3f} +- "
                      f"{math.degrees(fit.sigma_rad[i]):.3f} deg, zero {math.degrees(self.current[i, 0]):+.3f} -> "
                      f"{math.degrees(new[i, 0]):+.3f} deg")
        self.last_result = {"correction_deg": np.degrees(fit.correction_rad).tolist(),
                            "sigma_deg": np.degrees(fit.sigma_rad).tolist(),
                            "current_hip_yaw_deg": np.degrees(self.current[:, 0]).tolist(),
                            "current_sigma_deg": math.degrees(self.current_sigma_rad),
                            "new_hip_yaw_deg": np.degrees(new[:, 0]).tolist(),
                            "new_sigma_deg": math.degrees(sigma1), "holds": fit.holds,
                            "spread_before_mm": fit.spread_before_m * 1e3, "spread_after_mm": fit.spread_after_m * 1e3,
                            "saved": None}
        if not run.request.save:
            self._say("dry run, nothing written")
            return "dry run"
        method = (f"onboard body-shift routine, {fit.holds} holds, estimator (external pose + leg odometry "
                  f"+ FC yaw), hip-yaw fit, sigma {math.degrees(float(fit.sigma_rad.max())):.2f} deg")
        backup = write_calibration(self.path, new, self.leg_names, source=self.source, method=method,
                                   hip_yaw_sigma_rad=sigma1,
                                   comment="hip pitch and knee not identified (see companion/calibration.py)")
        self.saved = self.path
        self.last_result["saved"] = str(self.path)
        self._say(f"saved {self.path}" + (f", previous kept as {backup.name}" if backup else "")
                  + "; applies at the next companion start", 5)
        return "saved"

    # ---- control thread --------------------------------------------------------------------

    def _routine_done(self, token: int, ok: bool, reason: str) -> None:
        self.call_soon(lambda: self._finish(token, ok, reason))
