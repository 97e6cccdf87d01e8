"""The paper's gait equations (1)-(6), as plain functions of angles and lengths.

The MorphoGear paper designs its trot and canter from a handful of closed-form relations;
the plans (:mod:`modes.walk.stance`, :mod:`modes.walk.plan`) call these and nothing else for
them, so each equation is written once. Eq. 7-10 (the planar two-link inverse kinematics)
live in :meth:`modes.walk.kinematics.LegKinematics.ik_leg_frame`.

Trot (support legs fixed on the ground, the body carried by their hip yaw ``theta0``):

* eq. 1, :func:`trot_base_compression_m`: a hip-yaw rotation ``theta0`` about a fixed foot
  compresses the base by ``2 (1 - cos theta0) l``, ``l`` the horizontal hip-to-foot distance;
* eq. 2, :func:`femur_shortening_m`: raising the femur by ``xi`` from ``theta1_init``
  shortens its horizontal projection by ``(cos theta1_init - cos(theta1_init + xi)) l_F``;
* eq. 3 sets the two equal with ``l = l_F cos theta1_init``, and eq. 4 solves it:
  :func:`trot_lift_angle_rad`, ``xi = arccos((2 cos theta0 - 1) cos theta1_init) - theta1_init``;
  :func:`trot_body_lift_m` is the height the body rises when the hip pitch grows by ``xi``.

Canter (every foot on a closed loop: a straight ground segment, then an Archimedes spiral):

* eq. 5, :func:`canter_height_m`: ``H = l_F sin theta1_init + l_T``, the hip-pitch axis above
  the foot in the standing pose (tibia vertical);
* eq. 6, :func:`canter_segment_start_m`: ``x0 = sqrt((l_F + l_T)^2 - H^2)``, where the ground
  segment begins: the fully stretched leg, measured along the leg from the point under the
  hip-pitch axis, where the segment ends (246 mm at theta1_init = 30 deg).

Angles in radians, lengths in metres.
"""

from __future__ import annotations

import math


def trot_base_compression_m(theta0_rad: float, reach_m: float) -> float:
    """Paper eq. 1: compression ``2 (1 - cos theta0) l`` of the base by a hip-yaw rotation
    ``theta0`` of the two opposite support legs about their fixed feet, ``l = reach_m``."""
    return 2.0 * (1.0 - math.cos(theta0_rad)) * reach_m


def femur_shortening_m(xi_rad: float, theta1_init_rad: float, femur_m: float) -> float:
    """Paper eq. 2: how much the femur's horizontal projection shortens when the hip pitch
    grows by ``xi`` from ``theta1_init``: ``(cos theta1_init - cos(theta1_init + xi)) l_F``."""
    return (math.cos(theta1_init_rad) - math.cos(theta1_init_rad + xi_rad)) * femur_m


def trot_lift_angle_rad(theta0_rad: float, theta1_init_rad: float) -> float:
    """Paper eq. 4: ``xi = arccos((2 cos theta0 - 1) cos theta1_init) - theta1_init``.

    The extra hip pitch that makes eq. 2 (the femur's shortened projection) equal eq. 1 (the
    base compression) for ``l = l_F cos(theta1_init)`` (eq. 3).

    Raises:
        ValueError: if theta0 is so large that no lift angle exists ((2 cos theta0 - 1) < -1).
    """
    c = (2.0 * math.cos(theta0_rad) - 1.0) * math.cos(theta1_init_rad)
    if not -1.0 <= c <= 1.0:
        raise ValueError(f"no trot lift angle for hip yaw {math.degrees(theta0_rad):.1f} deg")
    return math.acos(c) - theta1_init_rad


def trot_body_lift_m(theta0_rad: float, theta1_init_rad: float, femur_m: float) -> float:
    """Height (m, up positive) the body rises when the hip pitch grows by eq. 4's ``xi`` for
    the hip yaw ``theta0``, the tibia vertical: ``l_F (sin(theta1_init + xi) - sin theta1_init)``.

    Raises:
        ValueError: as :func:`trot_lift_angle_rad`.
    """
    xi = trot_lift_angle_rad(theta0_rad, theta1_init_rad)
    return femur_m * (math.sin(theta1_init_rad + xi) - math.sin(theta1_init_rad))


def canter_height_m(theta1_init_rad: float, femur_m: float, tibia_m: float) -> float:
    """Paper eq. 5: ``H = l_F sin(theta1_init) + l_T``, the hip-pitch axis above the foot."""
    return femur_m * math.sin(theta1_init_rad) + tibia_m


def canter_segment_start_m(theta1_init_rad: float, femur_m: float, tibia_m: float) -> float:
    """Paper eq. 6: ``x0 = sqrt((l_F + l_T)^2 - H^2)``, the start of the canter's ground
    segment: the horizontal distance, along the leg, from the point under the hip-pitch axis
    (the segment's end, x = 0) to the foot of the fully stretched leg at the height H of eq. 5.
    H never exceeds the stretched leg (sin <= 1); at theta1_init = 90 deg the segment is empty.
    """
    h = canter_height_m(theta1_init_rad, femur_m, tibia_m)
    return math.sqrt(max((femur_m + tibia_m) ** 2 - h * h, 0.0))   # max: rounding at 90 deg only
