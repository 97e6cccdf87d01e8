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

The estimate also keeps each walk on its line (:mod:`companion.line_keeping`).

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

from companion.estimator import EstimatorError, GroundEstimator
from companion.odometry import LegOdometry
from companion.pose_messages import (
    encode_odometry,
    encode_vision_position_estimate,
    external_pose_from_mavlink,
)
from foundation.errors import MorphoGearError
from foundation.estimator_params import EstimatorParams
from foundation.protocol import GroundPose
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

