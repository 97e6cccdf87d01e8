"""MJCF of the MorphoGear, generated from ``params_data/`` at load time.

Change a link length, a mount angle, a rotor position or a mass in ``params_data/robot.toml`` and
the model follows. The tree (MuJoCo is z-up: world NWU, base FLU; see ``frames``)::

    base (free joint; plate, battery, 6 arms + motors, IMU site, 6 rotor sites)
      <leg>_hip      hinge <leg>_hip_yaw   (axis -z: positive = clockwise seen from above)
        <leg>_femur  hinge <leg>_hip_pitch (axis -y: positive raises the femur)
          <leg>_tibia hinge <leg>_knee     (axis -y, relative to the femur)
            foot sphere + <leg>_foot site at the tibia's end (= the kinematics' foot point)
            <leg>_finger_a / _b            the two-finger gripper: hinges at the foot's centre,
                                           ``finger_pivot_m`` either side of the tibia, about
                                           the tibia's z; open square to the tibia, closed
                                           tips together beyond the foot (robot.toml [gripper])
    obj_<name>   (free joint)  each object of the scene (:mod:`.scene`)

With backlash on, every leg joint gets a passive twin hinge ``<joint>_play`` on the same axis
in the same body, limited to +-play/2 (see ``servo``). Mass: the legs carry the masses in
``leg_geometry``; the rest of ``body.mass_kg`` is split over the frame as listed in
:data:`FRAME_MASS_SHARE` (motors with props and ESCs, arms, the 8000 mAh battery below the
plate, the plate with electronics), so the total is exactly ``body.mass_kg``.

Collision bits: the robot's geoms have contype 1 / conaffinity 0 and the ground (and each
terrain block) contype 0 / conaffinity 1, so the robot touches the ground but not itself;
fingers have contype 2, so they touch only what has conaffinity 2: the objects, which have
contype 1 / conaffinity 3 and so touch the ground, the robot, the fingers and each other. An
object's geom has priority 2 (the ground 1, the robot 0): its own friction decides every contact
it has, with the fingers and the ground alike, so the scene's friction is the object's surface.

The fingers: each is driven by its own position actuator carrying its share of the gripper
servo through the linkage (:func:`.servo.finger_gains`: stall torque over twice the ratio),
so an MX-28 gripper squeezes with its datasheet stall torque and no more.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from foundation.params import LEG_JOINTS, RobotParams

from .frames import flip_vec
from .scene import SceneObject
from .servo import (
    JointErrors,
    ServoGains,
    check_com_offset,
    check_mass_share,
    finger_gains,
    servo_gains,
)
from .terrain import Terrain

FRAME_MASS_SHARE = {"motors": 0.25, "arms": 0.07, "battery": 0.17}   # plate gets the rest
FOOT_MASS_KG = 0.02
FINGER_HALF_THICKNESS_M = 0.004   # in the plane the fingers close in
FINGER_HALF_HEIGHT_M = 0.01       # across it
PLAY_DAMPING_NM_S_RAD = 0.05     # viscous friction in a bracket's play (damping is implicit: free)
PLAY_ARMATURE_KG_M2 = 2e-4
PLAY_SOLREF = "0.004 1"           # stiff stops at the ends of the play
# Elliptic friction cones with a high impedance ratio: MuJoCo's soft contacts otherwise let a
# splayed foot creep outward under sustained side load (0.6 mm/s standing, measured); at
# 50 it drops to 0.06 mm/s at no extra cost per step.
IMPRATIO = 50.0


@dataclass(frozen=True)
class ModelSpec:
    """What the MJCF was built from: the XML and the physics timestep."""

    xml: str
    timestep_s: float
    backlash: bool
    live_grippers: bool = True


def _f(v) -> str:
    return " ".join(f"{x:.9g}" for x in np.atleast_1d(v))


def build_mjcf(robot: RobotParams, *, timestep_s: float, terrain: Terrain | None = None,
               errors: JointErrors | None = None, gains: ServoGains | None = None,
               welded_grippers_rad: np.ndarray | None = None,
               objects: tuple[SceneObject, ...] = ()) -> ModelSpec:
    """Generate the MorphoGear MJCF.

    Args:
        robot: validated robot params (``foundation.params.load_robot()``).
        timestep_s: physics step (``1 / rates.PHYSICS_HZ``).
        terrain: ground (default a plane).
        errors: calibration / backlash per joint; ``play_rad`` (the zero offsets act on the
            servo goals at run time; None or all-zero play = no play joints) and
            ``frame_mass_share`` (None: :data:`FRAME_MASS_SHARE`) and ``com_offset_m`` (the
            battery moved so that the robot's centre of mass sits that far forward and right
            of the hips' centre) matter here.
        gains: servo constants (default from the servo map).
        welded_grippers_rad: None = live fingers (two hinges and two position actuators per
            gripper); else (4,) gripper angles at which the fingers are welded to the tibia:
            8 DoF fewer, ~17 % less physics time per step, for runs that never grip (walking).
        objects: loose objects (:class:`.scene.SceneObject`), each resting on the terrain
            under its centre (raised by its ``lift_m``).

    Raises:
        ValueError: a non-positive timestep or play, a mass split that leaves the plate nothing, or
            a centre-of-mass offset without a battery to carry it.
    """
    if not (math.isfinite(timestep_s) and timestep_s > 0):
        raise ValueError(f"timestep must be positive, got {timestep_s!r}")
    terrain = terrain or Terrain()
    gains = gains or servo_gains(robot)
    play = None if errors is None else np.asarray(errors.play_rad, dtype=float)
    if play is not None and np.any(play < 0):
        raise ValueError("backlash play must be >= 0")
    if play is not None and not np.any(play > 0):
        play = None
    g = robot.leg_geometry
    gr = robot.gripper
    fingers = finger_gains(gains, gr.finger_ratio)
    b = robot.body
    rot = robot.rotors

    frame_kg = robot.frame_mass_kg
    share = FRAME_MASS_SHARE if errors is None or errors.frame_mass_share is None else dict(
        zip(("motors", "arms", "battery"), check_mass_share(errors.frame_mass_share), strict=True))
    motor_kg = frame_kg * share["motors"] / rot.count
    arm_kg = frame_kg * share["arms"] / rot.count
    battery_kg = frame_kg * share["battery"]
    plate_kg = frame_kg - rot.count * (motor_kg + arm_kg) - battery_kg
    # the battery carries the robot's centre-of-mass offset: moved by it times the robot's mass
    # over its own (every other part is symmetric about the hips' centre)
    com = (0.0, 0.0) if errors is None else check_com_offset(errors.com_offset_m)
    if any(com) and battery_kg <= 0:
        raise ValueError(f"a centre-of-mass offset {com} needs a battery to carry it (its share is 0)")
    battery_xy = (0.0, 0.0) if not any(com) else tuple(c * b.mass_kg / battery_kg for c in com)

    out: list[str] = []
    w = out.append
    w('<mujoco model="morphogear">')
    w('<compiler angle="radian" autolimits="true"/>')
    w(f'<option timestep="{timestep_s:.9g}" integrator="implicitfast" cone="elliptic" impratio="{IMPRATIO:g}"/>')
    w('<visual><global offwidth="1280" offheight="960"/><quality shadowsize="1024"/></visual>')
    w('<asset>')
    w('<texture name="grid" type="2d" builtin="checker" rgb1="0.82 0.82 0.80" rgb2="0.68 0.70 0.72" width="256" height="256"/>')
    w('<material name="ground" texture="grid" texrepeat="12 12" texuniform="true"/>')
    w('<material name="carbon" rgba="0.15 0.15 0.17 1"/>')
    w('<material name="pla" rgba="0.95 0.55 0.10 1"/>')
    w('<material name="block" texture="grid" texrepeat="8 8" texuniform="true" rgba="0.85 0.75 0.6 1"/>')
    w('<material name="servo" rgba="0.25 0.25 0.28 1"/>')
    w(terrain.mjcf_asset())
    w('</asset>')
    w('<default>')
    w('<geom contype="1" conaffinity="0" condim="3" friction="0.8 0.005 0.0001"/>')
    w('</default>')
    w('<worldbody>')
    w('<light name="sun" pos="0 0 5" dir="0 0 -1" directional="true"/>')
    w(terrain.mjcf_geom())
    w('<body name="base" pos="0 0 1">')
    w('<freejoint name="root"/>')
    w('<camera name="track" mode="trackcom" pos="1.6 -1.6 1.2" xyaxes="0.707 0.707 0 -0.35 0.35 0.87"/>')
    w(f'<site name="imu" pos="{_f(flip_vec(b.imu_position_m))}" size="0.01"/>')
    w(f'<geom name="plate" type="cylinder" size="{b.frame_radius_m:.6g} {b.frame_thickness_m / 2:.6g}" '
      f'mass="{plate_kg:.9g}" material="carbon"/>')
    batt = flip_vec(np.array([battery_xy[0], battery_xy[1], b.frame_thickness_m / 2 + 0.03]))
    w(f'<geom name="battery" type="box" pos="{_f(batt)}" '
      f'size="0.08 0.05 0.03" mass="{battery_kg:.9g}" rgba="0.2 0.3 0.6 1"/>')
    for i, p in enumerate(rot.positions_m()):
        pf = flip_vec(p)
        prop_r = rot.prop_diameter_in * 0.0254 / 2
        w(f'<geom name="arm{i + 1}" type="capsule" fromto="0 0 {pf[2]:.6g} {_f(pf)}" size="0.012" '
          f'mass="{arm_kg:.9g}" material="carbon"/>')
        w(f'<geom name="motor{i + 1}" type="cylinder" pos="{_f(pf)}" size="0.025 0.02" '
          f'mass="{motor_kg:.9g}" material="servo"/>')
        w(f'<geom name="prop{i + 1}" type="cylinder" pos="{_f(pf + np.array([0, 0, 0.025]))}" '
          f'size="{prop_r:.6g} 0.002" contype="0" conaffinity="0" mass="0" rgba="0.6 0.6 0.6 0.25"/>')
        w(f'<site name="rotor{i + 1}" pos="{_f(pf)}" size="0.01"/>')
    for li, leg in enumerate(robot.legs):
        n = leg.name
        hip = flip_vec(leg.hip_position_m)
        yaw_mj = -leg.mount_angle_rad        # clockwise mount angle -> rotation about +z up
        w(f'<body name="{n}_hip" pos="{_f(hip)}" euler="0 0 {yaw_mj:.12g}">')
        _joints(w, robot, n, li, 0, "0 0 -1", gains, play)
        w(f'<geom name="{n}_hip_link" type="box" pos="{g.hip_offset_m / 2:.6g} 0 0" '
          f'size="{g.hip_offset_m / 2:.6g} 0.02 0.025" mass="{g.hip_mass_kg:.9g}" material="servo"/>')
        w(f'<body name="{n}_femur" pos="{g.hip_offset_m:.9g} 0 0">')
        _joints(w, robot, n, li, 1, "0 -1 0", gains, play)
        w(f'<geom name="{n}_femur_link" type="capsule" fromto="0 0 0 {g.femur_m:.9g} 0 0" size="0.014" '
          f'mass="{g.femur_mass_kg:.9g}" material="carbon"/>')
        w(f'<body name="{n}_tibia" pos="{g.femur_m:.9g} 0 0">')
        _joints(w, robot, n, li, 2, "0 -1 0", gains, play)
        r = g.foot_radius_m
        w(f'<geom name="{n}_tibia_link" type="capsule" fromto="0 0 0 {g.tibia_m - 2 * r:.9g} 0 0" '
          f'size="0.011" mass="{max(g.tibia_mass_kg - FOOT_MASS_KG, 1e-4):.9g}" material="carbon"/>')
        w(f'<geom name="{n}_foot" type="sphere" pos="{g.tibia_m - r:.9g} 0 0" size="{r:.6g}" '
          f'mass="{FOOT_MASS_KG:.9g}" material="pla"/>')
        w(f'<site name="{n}_foot" pos="{g.tibia_m:.9g} 0 0" size="0.005"/>')
        for side, sgn in (("a", 1.0), ("b", -1.0)):
            # the finger's angle out from the tibia's axis: finger_open at joint 0, less the joint
            turned = 0.0 if welded_grippers_rad is None else fingers.ratio * (float(welded_grippers_rad[li]) - gr.open_rad)
            w(f'<body name="{n}_finger_{side}" pos="{g.tibia_m - r:.9g} {sgn * gr.finger_pivot_m:.9g} 0" '
              f'euler="0 0 {sgn * (gr.finger_open_rad - turned):.9g}">')
            if welded_grippers_rad is None:
                w(f'<joint name="{n}_finger_{side}" type="hinge" axis="0 0 {-sgn:g}" '
                  f'damping="{fingers.back_emf_nm_s_rad[li]:.6g}" armature="{fingers.armature_kg_m2[li]:.6g}"/>')
            w(f'<geom name="{n}_finger_{side}" type="box" pos="{gr.finger_length_m / 2:.6g} 0 0" '
              f'size="{gr.finger_length_m / 2:.6g} {FINGER_HALF_THICKNESS_M:.6g} {FINGER_HALF_HEIGHT_M:.6g}" '
              f'contype="2" conaffinity="0" mass="{gr.finger_mass_kg:.9g}" material="pla"/>')
            w('</body>')
        w('</body></body></body>')
    w('</body>')
    for o in objects:
        w(_object_body(o, terrain))
    w('</worldbody>')
    w('<actuator>')
    for i, spin in enumerate(rot.spin):
        k = -spin * rot.yaw_torque_per_thrust_m     # CCW prop (+1) yaws the body clockwise: -z up
        w(f'<general name="rotor{i + 1}" site="rotor{i + 1}" gear="0 0 1 0 0 {k:.9g}" dyntype="filter" '
          f'dynprm="{rot.motor_time_constant_s:.9g}" gainprm="{rot.max_thrust_n:.9g}" '
          f'ctrlrange="0 1" actrange="0 1"/>')
    for li, leg in enumerate(robot.legs):
        for j, joint in enumerate(LEG_JOINTS):
            s = gains.stall_nm[li, j]
            w(f'<position name="{leg.name}_{joint}" joint="{leg.name}_{joint}" '
              f'kp="{gains.kp_nm_rad[li, j]:.9g}" kv="{gains.kv_nm_s_rad[li, j]:.9g}" '
              f'forcerange="{-s:.9g} {s:.9g}"/>')
        for side in ("a", "b") if welded_grippers_rad is None else ():
            s = fingers.stall_nm[li]
            w(f'<position name="{leg.name}_finger_{side}" joint="{leg.name}_finger_{side}" '
              f'kp="{fingers.kp_nm_rad[li]:.9g}" kv="{fingers.kv_nm_s_rad[li]:.9g}" '
              f'forcerange="{-s:.9g} {s:.9g}"/>')
    w('</actuator>')
    w('</mujoco>')
    return ModelSpec(xml="\n".join(x for x in out if x), timestep_s=timestep_s, backlash=play is not None,
                     live_grippers=welded_grippers_rad is None)


OBJECT_RGBA = {"box": "0.20 0.55 0.85 1", "bar": "0.75 0.25 0.25 1", "cylinder": "0.30 0.70 0.35 1"}


def _object_body(o: SceneObject, terrain: Terrain) -> str:
    hx, hy, hz = o.half_extents_m
    z = terrain.height_at_m(o.north_m, -o.east_m) + o.lift_m + hz
    if o.kind == "cylinder":
        shape = f'type="cylinder" size="{hx:.6g} {hz:.6g}"'
    else:
        shape = f'type="box" size="{hx:.6g} {hy:.6g} {hz:.6g}"'
    return (f'<body name="obj_{o.name}" pos="{o.north_m:.9g} {-o.east_m:.9g} {z:.9g}" euler="0 0 {-o.yaw_rad:.9g}">'
            f'<freejoint name="obj_{o.name}"/>'
            f'<geom name="obj_{o.name}" {shape} mass="{o.mass_kg:.9g}" contype="1" conaffinity="3" condim="4" '
            f'priority="2" friction="{o.friction:.6g} 0.01 0.0001" rgba="{OBJECT_RGBA[o.kind]}"/></body>')


def _joints(w, robot: RobotParams, leg: str, li: int, j: int, axis: str, gains: ServoGains,
            play: np.ndarray | None) -> None:
    name = f"{leg}_{LEG_JOINTS[j]}"
    w(f'<joint name="{name}" type="hinge" axis="{axis}" damping="{gains.back_emf_nm_s_rad[li, j]:.9g}" '
      f'armature="{gains.armature_kg_m2[li, j]:.9g}"/>')
    if play is not None and play[li, j] > 0:
        h = 0.5 * float(play[li, j])
        w(f'<joint name="{name}_play" type="hinge" axis="{axis}" range="{-h:.9g} {h:.9g}" '
          f'damping="{PLAY_DAMPING_NM_S_RAD:.6g}" armature="{PLAY_ARMATURE_KG_M2:.6g}" '
          f'solreflimit="{PLAY_SOLREF}"/>')
