"""The ground-pose estimate in MAVLink: out to the flight controller, external poses in.

The estimate (:class:`companion.estimator.PoseEstimate`, planar: north, east, yaw and their
rates) goes to the FC as ExternalNav input:

- :func:`to_vision_position_estimate` / :func:`encode_vision_position_estimate`:
  VISION_POSITION_ESTIMATE, position NED and Euler angles with a 21-float covariance;
- :func:`to_odometry` / :func:`encode_odometry`: ODOMETRY in MAV_FRAME_LOCAL_FRD (the pose
  frame ArduPilot reads it in; our world frame is NED-aligned) with the velocity in the body
  frame (MAV_FRAME_BODY_FRD).

The planar filter knows x, y and yaw; height, roll and pitch come from the caller with the
variances it gives. ``reset_counter`` is the estimator's (mod 256), so the FC knows when the
estimate jumped (a reset or a re-acquisition).

In: :func:`external_pose_from_mavlink` reads ATT_POS_MOCAP, VISION_POSITION_ESTIMATE and
ODOMETRY as ``(source, north, east, yaw)``; :func:`attitude_from_mavlink` reads ATTITUDE's yaw
and its Euler yaw rate. Another message raises :class:`companion.estimator.EstimatorError`.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from companion.estimator import EstimatorError, PoseEstimate, euler_yaw_rate
from foundation.quat import euler_frd, euler_to_quat

__all__ = ["attitude_from_mavlink", "encode_odometry", "encode_vision_position_estimate",
           "external_pose_from_mavlink", "to_odometry", "to_vision_position_estimate"]

# MAVLink enums used here (common.xml), spelled out so this module does not import pymavlink
MAV_FRAME_BODY_FRD = 12
MAV_FRAME_LOCAL_FRD = 20
MAV_FRAME_LOCAL_NED = 1
MAV_ESTIMATOR_TYPE_VIO = 3


def _upper_triangle(m: np.ndarray) -> list[float]:
    return [float(m[i, j]) for i in range(6) for j in range(i, 6)]


def _pose_cov6(est: PoseEstimate, down_var_m2: float, attitude_var_rad2: float) -> np.ndarray:
    """(6, 6) covariance of (x, y, z, roll, pitch, yaw) from the planar one."""
    c = np.zeros((6, 6))
    ix = [0, 1, 5]
    c[np.ix_(ix, ix)] = est.covariance[np.ix_([0, 1, 2], [0, 1, 2])]
    c[2, 2] = down_var_m2
    c[3, 3] = c[4, 4] = attitude_var_rad2
    return c


def to_vision_position_estimate(est: PoseEstimate, usec: int, *, down_m: float = 0.0,
                                roll_rad: float = 0.0, pitch_rad: float = 0.0,
                                down_var_m2: float = 1.0, attitude_var_rad2: float = 1.0
                                ) -> dict[str, Any]:
    """Fields of VISION_POSITION_ESTIMATE (pymavlink names) carrying ``est`` to the FC.

    Position NED (m) and Euler angles (rad); ``covariance`` is the upper-right triangle of the
    (x, y, z, roll, pitch, yaw) covariance, row-major (21 floats). The planar filter knows x, y
    and yaw; height, roll and pitch come from the caller (e.g. the FC's own attitude and the
    standing height) with the given variances. ``reset_counter`` is the estimator's (mod 256).

    Raises:
        EstimatorError: a negative usec or variance, or non-finite values.
    """
    _check_out(usec, down_m, roll_rad, pitch_rad, down_var_m2, attitude_var_rad2)
    return {"usec": int(usec), "x": est.north_m, "y": est.east_m, "z": float(down_m),
            "roll": float(roll_rad), "pitch": float(pitch_rad), "yaw": est.yaw_rad,
            "covariance": _upper_triangle(_pose_cov6(est, down_var_m2, attitude_var_rad2)),
            "reset_counter": est.reset_counter % 256}


def to_odometry(est: PoseEstimate, usec: int, *, down_m: float = 0.0, roll_rad: float = 0.0,
                pitch_rad: float = 0.0, down_var_m2: float = 1.0, attitude_var_rad2: float = 1.0,
                estimator_type: int = MAV_ESTIMATOR_TYPE_VIO, quality: int = 0) -> dict[str, Any]:
    """Fields of ODOMETRY (pymavlink names) carrying ``est`` to the FC.

    ``frame_id`` MAV_FRAME_LOCAL_FRD with zero heading offset (our world frame is NED-aligned,
    and LOCAL_FRD is the pose frame ArduPilot reads ODOMETRY in), ``child_frame_id``
    MAV_FRAME_BODY_FRD: the velocity is in the body frame (forward, right, down = 0), the
    yaw rate in yawspeed. Covariances as in :func:`to_vision_position_estimate`; the velocity
    one is (vx, vy, vz, rollspeed, pitchspeed, yawspeed), with vz and the roll/pitch rates
    given the same variances as height and attitude. ``quality`` 0 = unknown (MAVLink).

    Raises:
        EstimatorError: as :func:`to_vision_position_estimate`, or a quality outside -1..100.
    """
    _check_out(usec, down_m, roll_rad, pitch_rad, down_var_m2, attitude_var_rad2)
    if not -1 <= int(quality) <= 100:
        raise EstimatorError(f"quality must be -1..100, got {quality!r}")
    vx, vy = est.body_velocity_m_s()
    c, s = math.cos(est.yaw_rad), math.sin(est.yaw_rad)
    # body velocity = B v_ned; its covariance through the rotation (yaw uncertainty ignored)
    B = np.array([[c, s], [-s, c]])
    cv = np.zeros((6, 6))
    cv[:2, :2] = B @ est.covariance[3:5, 3:5] @ B.T
    cv[:2, 5] = B @ est.covariance[3:5, 5]
    cv[5, :2] = cv[:2, 5]
    cv[5, 5] = est.covariance[5, 5]
    cv[2, 2] = down_var_m2
    cv[3, 3] = cv[4, 4] = attitude_var_rad2
    return {"time_usec": int(usec), "frame_id": MAV_FRAME_LOCAL_FRD,
            "child_frame_id": MAV_FRAME_BODY_FRD, "x": est.north_m, "y": est.east_m,
            "z": float(down_m), "q": euler_to_quat(roll_rad, pitch_rad, est.yaw_rad).tolist(),
            "vx": vx, "vy": vy, "vz": 0.0, "rollspeed": 0.0, "pitchspeed": 0.0,
            "yawspeed": est.yaw_rate_rad_s,
            "pose_covariance": _upper_triangle(_pose_cov6(est, down_var_m2, attitude_var_rad2)),
            "velocity_covariance": _upper_triangle(cv),
            "reset_counter": est.reset_counter % 256, "estimator_type": int(estimator_type),
            "quality": int(quality)}


def _check_out(usec, *vals) -> None:
    if int(usec) < 0:
        raise EstimatorError(f"usec must be >= 0, got {usec!r}")
    if not all(math.isfinite(float(v)) for v in vals):
        raise EstimatorError(f"non-finite value in {vals!r}")
    if vals[-1] < 0 or vals[-2] < 0:
        raise EstimatorError("variances must be >= 0")


def encode_vision_position_estimate(mav, est: PoseEstimate, usec: int, **kw):
    """The VISION_POSITION_ESTIMATE message built by a pymavlink ``MAVLink`` object ``mav``
    (``mav.send(msg)`` sends it); keyword arguments as :func:`to_vision_position_estimate`."""
    return mav.vision_position_estimate_encode(**to_vision_position_estimate(est, usec, **kw))


def encode_odometry(mav, est: PoseEstimate, usec: int, **kw):
    """The ODOMETRY message built by a pymavlink ``MAVLink`` object; keywords as :func:`to_odometry`."""
    return mav.odometry_encode(**to_odometry(est, usec, **kw))


def external_pose_from_mavlink(msg) -> tuple[str, float, float, float]:
    """Read an external pose message: ``(source, north_m, east_m, yaw_rad)``.

    ATT_POS_MOCAP -> ``mocap``; VISION_POSITION_ESTIMATE -> ``vision``; ODOMETRY (pose frame
    LOCAL_NED or LOCAL_FRD, taken as NED-aligned) -> ``external_odometry``.

    Raises:
        EstimatorError: another message type, or ODOMETRY in another frame.
    """
    kind = msg.get_type()
    if kind == "ATT_POS_MOCAP":
        return "mocap", float(msg.x), float(msg.y), euler_frd(msg.q)[2]
    if kind == "VISION_POSITION_ESTIMATE":
        return "vision", float(msg.x), float(msg.y), float(msg.yaw)
    if kind == "ODOMETRY":
        if msg.frame_id not in (MAV_FRAME_LOCAL_NED, MAV_FRAME_LOCAL_FRD):
            raise EstimatorError(f"ODOMETRY in frame {msg.frame_id}: only LOCAL_NED (1) or LOCAL_FRD (20)")
        return "external_odometry", float(msg.x), float(msg.y), euler_frd(msg.q)[2]
    raise EstimatorError(f"not an external pose message: {kind}")


def attitude_from_mavlink(msg) -> tuple[float, float]:
    """``(yaw_rad, yaw_rate_rad_s)`` from an ATTITUDE message (Euler yaw rate of its body rates).

    Raises:
        EstimatorError: another message type.
    """
    if msg.get_type() != "ATTITUDE":
        raise EstimatorError(f"not ATTITUDE: {msg.get_type()}")
    return float(msg.yaw), euler_yaw_rate(msg.roll, msg.pitch, msg.pitchspeed, msg.yawspeed)
