"""The EKF's horizontal position source (ArduPilot's EK3_SRC1_POSXY and AP_VisualOdom).

EK3_SRC1_POSXY 3 takes the stub's GPS-like sensor; 6 (ExternalNav) takes the latest
VISION_POSITION_ESTIMATE / ODOMETRY (LOCAL_NED or LOCAL_FRD frame) / ATT_POS_MOCAP, as it comes
(as the stub takes the GPS: an idealised EKF), dead-reckoned with the velocity estimate between
messages; before the first one it is where the EKF started (its origin). Height, velocity and
attitude stay the stub's own (EK3_SRC1_POSZ baro, VELXY from the IMU, yaw from the compass).
ExternalNav counts as fresh for :data:`EXTNAV_TIMEOUT_S` (ArduPilot asks for at least 4 Hz).
With VISO_TYPE 0 the messages are not consumed (counted in ``ignored``); a non-finite position
or another frame is dropped and counted; a change of ``reset_counter`` is counted as a reset.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from mav_sim_stub.fc.sensors import Estimate

EXTNAV_TIMEOUT_S = 0.5
POSXY_GPS, POSXY_EXTNAV = 3, 6
MAV_FRAME_LOCAL_NED, MAV_FRAME_LOCAL_FRD = 1, 20


class ExternalNav:
    """ExternalNav state of one firmware. ``count_drop(key)`` counts a refused message."""

    def __init__(self, start_ne_m: np.ndarray, count_drop):
        self._nav_ne = np.array(start_ne_m[:2], dtype=float)
        self._pending: tuple[float, float] | None = None
        self._reset_counter: int | None = None
        self._count_drop = count_drop
        self.time_s: float | None = None        # FC time of the latest one taken
        self.received = 0
        self.resets = 0
        self.ignored = 0                        # messages while VISO_TYPE is 0

    def fresh(self, now_s: float) -> bool:
        return self.time_s is not None and now_s - self.time_s <= EXTNAV_TIMEOUT_S

    def position_source(self, est: Estimate, dt_s: float, use_extnav: bool) -> Estimate:
        """The estimate with the horizontal position from the configured source."""
        if not use_extnav:
            self._nav_ne = est.position_ned_m[:2].copy()
            return est
        self._nav_ne = self._nav_ne + est.velocity_ned_m_s[:2] * dt_s
        if self._pending is not None:
            self._nav_ne = np.array(self._pending)
            self._pending = None
        pos = est.position_ned_m.copy()
        pos[:2] = self._nav_ne
        return replace(est, position_ned_m=pos)

    def receive(self, kind: str, north_m: float, east_m: float, reset_counter: int | None,
                now_s: float, enabled: bool) -> None:
        """One external position (``enabled``: VISO_TYPE is not 0)."""
        if not enabled:
            # not consumed, as ArduPilot without visual odometry; counted apart from `dropped`
            # (which feeds SYS_STATUS errors): the companion forwards its estimate regardless
            self.ignored += 1
            return
        if not (math.isfinite(north_m) and math.isfinite(east_m)):
            self._count_drop(f"extnav_invalid:{kind}")
            return
        if reset_counter is not None:
            if self._reset_counter is not None and reset_counter != self._reset_counter:
                self.resets += 1
            self._reset_counter = reset_counter
        self._pending = (float(north_m), float(east_m))
        self.time_s = now_s
        self.received += 1

    # -- the three messages
    def vision_position_estimate(self, msg, now_s: float, enabled: bool) -> None:
        self.receive("VISION_POSITION_ESTIMATE", msg.x, msg.y, int(msg.reset_counter), now_s, enabled)

    def odometry(self, msg, now_s: float, enabled: bool) -> None:
        if msg.frame_id not in (MAV_FRAME_LOCAL_NED, MAV_FRAME_LOCAL_FRD):
            self._count_drop(f"extnav_frame:{msg.frame_id}")
            return
        self.receive("ODOMETRY", msg.x, msg.y, int(msg.reset_counter), now_s, enabled)

    def att_pos_mocap(self, msg, now_s: float, enabled: bool) -> None:
        self.receive("ATT_POS_MOCAP", msg.x, msg.y, None, now_s, enabled)
