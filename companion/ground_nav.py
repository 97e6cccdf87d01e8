"""The ground-pose estimator in the running companion: fed by the legs, the FC and mocap/vision,
forwarded to the FC, published to the ground station.

:class:`GroundNav` owns a :class:`companion.estimator.GroundEstimator` and a
:class:`companion.odometry.LegOdometry` and connects them to the live companion:

* **leg odometry** (body thread, 200 Hz): :meth:`on_joints` queues every servo feedback sample
  (the measured joints) with the gait engine's planned contacts, and the router thread runs
  them through the odometry and the filter (:meth:`process`); the FC's latest roll and pitch
  level the feet. Only on the ground: in the air the engine still says "standing" and the
  odometry would read zero motion, so it is not fused there.
* **the FC** (router thread, :meth:`on_fc_message`): ATTITUDE (yaw and the Euler yaw rate),
  LOCAL_POSITION_NED (where the filter starts, and restarts after every touchdown: the FC's
  own position, GPS or its ExternalNav dead reckoning in flight), EXTENDED_SYS_STATE (on the
  ground or not).
* **external pose** (router thread, :meth:`on_external_pose`): ATT_POS_MOCAP,
  VISION_POSITION_ESTIMATE or ODOMETRY from a script, the ground station or the FC link. The
  component consumes these when they come from a script or the GCS (they do not reach the FC:
  the FC gets one ExternalNav stream, the fused one, not two that disagree by their noise).
* **out** (router thread, :meth:`tick` at ``forward.rate_hz``): while on the ground, the
  estimate goes to the FC as VISION_POSITION_ESTIMATE (or ODOMETRY, ``forward.message``), so
  that an FC with ``VISO_TYPE 1`` and ``EK3_SRC1_POSXY 6`` (ArduPilot's ExternalNav) knows
  where the robot walked to when it takes off again; :meth:`named_values` gives the
  ``mg_pos_n``, ``mg_pos_e`` (m, NED), ``mg_pos_yaw`` (rad) and ``mg_pos_sig`` (m, the larger
  horizontal one-sigma) NAMED_VALUE_FLOATs the component publishes. NAMED_VALUE_FLOAT rather
  than a LOCAL_POSITION_NED from 1/191 because MAVSDK (and ground stations) take some
  messages from any component of system 1 as the vehicle's, and the FC's own
  LOCAL_POSITION_NED must stay the one they show.

* **line keeping** (router thread, :class:`LineKeeper` at ``CompanionConfig.body_trim_hz``,
  50 Hz by default): while a walk command runs, its straight line is the estimate's pose when
  it started plus the command's direction. At every keeper tick the estimate's cross-track and
  heading errors against that line are looked at. With ``line_keeping="cycles"`` (the
  default), :class:`modes.walk.follow.CycleCorrectionLaw` averages them over each gait cycle's
  settled window and asks :meth:`companion.body.Body.request_correction` for the next cycle's
  correction (``GaitEngine.correct``). With ``"ticks"`` the body trim is added, and ``"trim"``
  uses the trim alone: :class:`modes.walk.follow.BodyTrimController` feeds
  :meth:`companion.body.Body.request_trim`, and the engine shifts the body back within the
  cycle (``GaitEngine.trim``). Live, on a 1 m trot (``bench/line_keeping_live.py``), cycles
  gave 1.6-2.2 cm RMSE against 3.9-5.2 cm without it.

Why the FC's yaw is fused: the estimator's yaw then agrees with the heading the FC flies with,
so the position it is handed lives in the FC's own frame.
"""

from __future__ import annotations

import collections
import logging
import math
import time
from collections.abc import Callable

import numpy as np

from companion.estimator import (
    EstimatorError,
    GroundEstimator,
    encode_odometry,
    encode_vision_position_estimate,
    external_pose_from_mavlink,
)
from companion.odometry import LegOdometry
from foundation.errors import MorphoGearError
from foundation.estimator_params import EstimatorParams
from foundation.protocol import GroundPose
from modes.walk.follow import BodyTrimController, CycleCorrectionLaw, PathFollower
from modes.walk.kinematics import LegKinematics

log = logging.getLogger(__name__)

EXTERNAL_POSE_TYPES = frozenset({"ATT_POS_MOCAP", "VISION_POSITION_ESTIMATE", "ODOMETRY"})
MAV_LANDED_STATE_ON_GROUND = 1
NV_POS_N, NV_POS_E, NV_POS_YAW, NV_POS_SIGMA = "mg_pos_n", "mg_pos_e", "mg_pos_yaw", "mg_pos_sig"


class GroundNav:
    """The estimator wired to the companion's threads (see the module doc).

    Args:
        params: ``load_estimator()``.
        kinematics: the legs' forward kinematics.
        send: sends a pymavlink message as 1/191 (``CompanionComponent.send_message``).
        mav: the component's pymavlink ``MAVLink`` encoder.
        fc_sysid, fc_compid: whose ATTITUDE / LOCAL_POSITION_NED count.
        clock: monotonic seconds (the one clock every measurement is stamped with).
    """

    def __init__(self, params: EstimatorParams, kinematics: LegKinematics, send: Callable, mav, *,
                 fc_sysid: int = 1, fc_compid: int = 1, clock: Callable[[], float] = time.monotonic):
        self.params = params
        self.send, self.mav = send, mav
        self.fc_id = (fc_sysid, fc_compid)
        self.clock = clock
        self.odometry = LegOdometry(kinematics, params.odometry)
        self.estimator: GroundEstimator | None = None
        self.roll_rad = 0.0
        self.pitch_rad = 0.0
        self.fc_down_m = 0.0
        self._fc_local: tuple[float, float] | None = None
        self._fc_yaw: float | None = None
        self._landed_state: int | None = None
        self.on_ground = False
        self._was_on_ground = False
        self.forwarded = 0
        self.external_seen = 0
        self.external_bad = 0
        self.touchdown_resets = 0
        self.odometry_errors = 0
        self.last_external_s: float | None = None   # clock time of the last external pose accepted as valid
        # joint samples from the leg loop, processed in the router thread (deque: thread-safe
        # append/popleft, unbounded: the router drains it every forward tick)
        self._joints: collections.deque = collections.deque()

    # ---- body thread ---------------------------------------------------------------------------

    def on_joints(self, time_s: float, legs_rad: np.ndarray, contacts: np.ndarray) -> None:
        """One measured joint sample (4, 3) rad with the planned contacts (4,) bool.

        Called from the 200 Hz loop, so it only queues the sample (a few microseconds); the
        odometry and the filter update (up to 0.5 ms) run in :meth:`process`, in the router's
        thread, never inside a control tick.
        """
        self._joints.append((time_s, np.array(legs_rad, dtype=float), np.array(contacts, dtype=bool)))

    def process(self) -> None:
        """Run the queued joint samples through leg odometry into the filter, in order."""
        while True:
            try:
                time_s, legs_rad, contacts = self._joints.popleft()
            except IndexError:
                return
            est = self.estimator
            if est is None or not self.on_ground:
                self.odometry.reset()
                continue
            try:
                for inc in self.odometry.update(time_s, legs_rad, contacts, self.roll_rad, self.pitch_rad):
                    est.update_odometry(inc)
            except MorphoGearError as exc:      # never into the control loop: count, log, go on
                self.odometry_errors += 1
                self.odometry.reset()
                log.warning("leg odometry sample refused: %s", exc)

    # ---- router thread -------------------------------------------------------------------------

    def on_fc_message(self, msg) -> None:
        """Every message from the FC link (``CompanionComponent.fc_listeners``)."""
        t = msg.get_type()
        if t in EXTERNAL_POSE_TYPES:          # mocap/vision arriving over the FC link
            self.on_external_pose(msg, "fc")
            return
        if (msg.get_srcSystem(), msg.get_srcComponent()) != self.fc_id:
            return
        now = self.clock()
        if t == "ATTITUDE":
            self.roll_rad, self.pitch_rad = float(msg.roll), float(msg.pitch)
            self._fc_yaw = float(msg.yaw)
            if self.estimator is not None and self.on_ground:
                self.estimator.update_attitude(now, msg.roll, msg.pitch, msg.yaw, msg.rollspeed,
                                               msg.pitchspeed, msg.yawspeed)
        elif t == "LOCAL_POSITION_NED":
            self._fc_local = (float(msg.x), float(msg.y))
            self.fc_down_m = float(msg.z)
        elif t == "EXTENDED_SYS_STATE":
            self._landed_state = int(msg.landed_state)
        self._update_ground(now)

    def on_external_pose(self, msg, source: str) -> None:
        """ATT_POS_MOCAP / VISION_POSITION_ESTIMATE / ODOMETRY from ``source``."""
        self.external_seen += 1
        try:
            kind, n, e, yaw = external_pose_from_mavlink(msg)
        except EstimatorError as exc:
            self.external_bad += 1
            log.debug("external pose from %s refused: %s", source, exc)
            return
        self.last_external_s = self.clock()
        est = self.estimator
        if est is not None:
            est.update_external_pose(self.last_external_s, n, e, yaw, kind)

    def _update_ground(self, now: float) -> None:
        on = self._landed_state == MAV_LANDED_STATE_ON_GROUND
        if self.estimator is None:
            if on and self._fc_local is not None and self._fc_yaw is not None:
                self.estimator = GroundEstimator(self.params, now, *self._fc_local, self._fc_yaw)
                self._was_on_ground = True
        elif on and not self._was_on_ground:
            # touchdown: start again from where the FC thinks it landed
            if self._fc_local is not None and self._fc_yaw is not None:
                self.estimator.reset(now, *self._fc_local, self._fc_yaw)
                self.touchdown_resets += 1
            self.odometry.reset()
        self._was_on_ground = on
        self.on_ground = on and self.estimator is not None

    def tick(self) -> None:
        """Forward the estimate to the FC (while on the ground); router's ``call_every``."""
        self.process()
        est = self.estimator
        if est is None or not self.on_ground:
            return
        now = self.clock()
        est.predict_to(now)
        e = est.estimate
        usec = int(now * 1e6)
        kw = {"down_m": self.fc_down_m, "roll_rad": self.roll_rad, "pitch_rad": self.pitch_rad}
        if self.params.forward.message == "odometry":
            msg = encode_odometry(self.mav, e, usec, **kw)
        else:
            msg = encode_vision_position_estimate(self.mav, e, usec, **kw)
        self.send(msg)
        self.forwarded += 1

    def external_pose_problem(self, max_age_s: float = 1.0) -> str | None:
        """Why the external pose would not do for a calibration now (None: fresh, the filter
        running on the ground)."""
        if self.estimator is None or not self.on_ground:
            return "no ground-pose estimate (the FC does not say landed, or no LOCAL_POSITION_NED yet)"
        if self.last_external_s is None:
            return "no external pose (ATT_POS_MOCAP / VISION_POSITION_ESTIMATE / ODOMETRY) received: the fit needs one"
        age = self.clock() - self.last_external_s
        if age > max_age_s:
            return f"no fresh external pose (the last one is {age:.1f} s old, > {max_age_s:g} s): the fit needs one"
        return None

    def ground_pose(self) -> tuple[GroundPose | None, str | None]:
        """The estimate's pose now (router thread), or (None, why there is none): WALK_TO's
        start and each of its legs' end."""
        self.process()
        est = self.estimator
        if est is None or not self.on_ground:
            return None, "no ground-pose estimate (the FC does not say landed, or no LOCAL_POSITION_NED yet)"
        est.predict_to(self.clock())
        e = est.estimate
        return GroundPose(e.north_m, e.east_m, e.yaw_rad, e.xy_sigma_m), None

    def named_values(self) -> list[tuple[str, float]]:
        """(name, value) pairs for the telemetry; empty until the filter has started."""
        est = self.estimator
        if est is None:
            return []
        e = est.estimate
        return [(NV_POS_N, e.north_m), (NV_POS_E, e.east_m), (NV_POS_YAW, e.yaw_rad),
                (NV_POS_SIGMA, e.xy_sigma_m if math.isfinite(e.xy_sigma_m) else -1.0)]


class LineKeeper:
    """Line keeping in the running companion (see the module doc): per-cycle corrections
    (``GaitEngine.correct``, :class:`modes.walk.follow.CycleCorrectionLaw`, as the lockstep
    experiment's ``--closed-loop``) and, with ``trim``, the within-cycle body trim as well
    (``--closed-loop ticks``).

    Args:
        nav: the ground estimator (its estimate is the pose).
        engine: the gait engine (read only: ``status``, ``walk_direction_rad``, its bounds).
        submit: ``Body.request_trim`` (total lateral m, total yaw rad).
        correct: ``Body.request_correction`` (lateral m, heading rad), or None: no per-cycle
            corrections.
        trim: also trim within the cycle (default True).
        controller: the trim law (default :class:`modes.walk.follow.BodyTrimController`).
        line_source: () -> the running walk's own line ((start, target), NED) or None: a
            WALK_TO leg keeps that line (``Body.walk_line``), a WALK the one from where it began.
    """

    def __init__(self, nav: GroundNav, engine, submit: Callable[[float, float], None], controller=None,
                 correct: Callable[[float, float], None] | None = None, trim: bool = True,
                 line_source: Callable[[], tuple | None] | None = None):
        self.nav, self.engine, self.submit, self.correct = nav, engine, submit, correct
        self.line_source = line_source
        self._line_key = None
        self.trim = trim
        self.controller = controller or BodyTrimController(k_cross=1.0, k_rate=0.2)
        self.law = CycleCorrectionLaw()
        self._line = None
        self._line_dir: float | None = None
        self.submitted = 0
        self.corrections = 0
        self.saturated = 0

    def tick(self) -> None:
        """Router's ``call_every``: the latest estimate against the walk's line while walking."""
        direction = self.engine.walk_direction_rad
        self.nav.process()          # the queued leg odometry, so the estimate is current
        est = self.nav.estimator
        if direction is None or est is None or not self.nav.on_ground:
            self._line, self._line_dir, self._line_key = None, None, None
            self.controller.reset()
            self.law.reset()
            return
        e = est.estimate
        own = self.line_source() if self.line_source is not None else None
        if self._line is None or self._line_dir != direction or self._line_key != own:
            # a WALK_TO leg keeps its own line (start to target, on past it: an overshoot is still
            # measured across the line); a WALK the line from where the body is as it starts (the
            # start transition is under way; it barely moves the body centre), along its direction
            (n0, e0), length = (own[0], math.dist(*own)) if own is not None else ((e.north_m, e.east_m), 0.0)
            if length >= 1e-3:
                u = ((own[1][0] - n0) / length, (own[1][1] - e0) / length)
            else:
                bearing = e.yaw_rad + direction
                u = (math.cos(bearing), math.sin(bearing))
            far = (n0 + (length + 100.0) * u[0], e0 + (length + 100.0) * u[1])
            self._line = PathFollower([(n0, e0), far], walk_direction_rad=direction)
            self._line_dir, self._line_key = direction, own
            self.controller.reset()
            self.law.reset()
        st = self.engine.status
        if st.state != "walking":
            return
        err = self._line.errors(e.north_m, e.east_m, e.yaw_rad)
        if self.correct is not None:
            c = self.law.update(st.state, st.cycle, st.phase, st.gait, err.cross_m, err.heading_rad, e.time_s,
                                self.engine.max_lateral_m, self.engine.max_heading_rad)
            if c is not None:
                self.correct(c.lateral_m, c.heading_rad)
                self.corrections += 1
                self.saturated += int(c.saturated)
        if self.trim:
            self.submit(*self.controller.totals(e.time_s, err.cross_m, err.heading_rad))
            self.submitted += 1
