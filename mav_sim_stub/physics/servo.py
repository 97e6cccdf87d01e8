"""Dynamixel MX position-servo model, and the seeded calibration-error and backlash draws.

The servo is expressed with MuJoCo's own actuators so that the physics can run many steps per
control tick without Python in the loop (that is what makes the lockstep runner fast):

* a position actuator with stiffness ``kp`` and damping ``kv``, its force clamped to the
  datasheet stall torque (``forcerange = +-stall``): the servo's PD loop saturating;
* joint damping ``stall / no_load_speed`` outside the clamp: the motor's back-EMF. Together
  they give the linear torque-speed curve of a DC servo: driving at full effort at speed w the
  joint gets ``stall * (1 - w / w_no_load)``, so no-load speed is the datasheet's;
* joint armature = rotor inertia reflected through the gear train (ratio^2 * J_rotor).

Gains. An MX(2.0) servo with its factory Position P gain reaches full PWM at an error of a
few degrees and has no I term, so a loaded leg sags a little; ``kp`` is set so that the clamp
is reached at :data:`SATURATION_ERROR_RAD` (4 deg), ``kv`` gives a damping ratio near 0.7 with
the armature alone.

Calibration error: each joint's zero sits ``offset`` away from where the kinematics think it
is; the physical joint settles at commanded + offset while the servo's encoder still reports
the commanded angle. Backlash: play between the servo horn and the link (after the encoder),
modelled as a second hinge in series, limited to +-play/2 with a little viscous friction; the servo
cannot see or correct it.

The experiments take these magnitudes, the servos' stiffness (:data:`SATURATION_ERROR_RAD`)
and damping (:data:`DAMPING_RATIO`) and the frame's mass split and centre of mass from ``params_data/sim_robot.toml``
(``foundation.sim_robot_params.load_sim_robot``), which ``morphogear identify`` fits to the paper's tables
(docs/identification.md); the constants here are the nominal values the file started from.

Magnitudes (nominal; docs/physics.md):
  * hip-yaw zero error sigma 1.0 deg, hip pitch / knee 0.5 deg: a horn on a 25-tooth spline
    can only be seated in 14.4 deg steps, so zeros are set by eye against printed brackets;
    1 deg at the hip yaw is a 4 mm foot error at the MorphoGear's 0.26 m reach;
  * play 0.5 deg total per joint: the MX datasheets' gear backlash is 20 arcmin (0.33 deg),
    plus a fraction of a degree in the printed-PLA bracket and horn screws.
  * by default the play is a live joint on the hip yaw only (``play_joints``): the yaw's load
    reverses within every stroke and the yaw steers the path, while hip pitch and knee carry
    the body's weight one way through the stance, so their play sits against one stop and is
    a 0.25 deg sag next to the servos' 2-4 deg of proportional sag. All twelve cost 25 % more
    physics time per step (measured by bench/sim_rtf.py); ``play_joints=LEG_JOINTS`` has them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from foundation.params import LEG_JOINTS, RobotParams

SATURATION_ERROR_RAD = math.radians(4.0)
DAMPING_RATIO = 0.7

# Gear ratio (ROBOTIS e-manual) and rotor inertia of the Maxon coreless motor inside (kg m^2).
GEAR_RATIO = {"MX-28": 193.0, "MX-64": 200.0, "MX-106": 225.0}
ROTOR_INERTIA_KG_M2 = {"MX-28": 1.0e-7, "MX-64": 3.0e-7, "MX-106": 4.5e-7}


@dataclass(frozen=True)
class ServoGains:
    """Per-joint servo constants, arrays (4, 3) for the legs and (4,) for the grippers."""

    kp_nm_rad: np.ndarray
    kv_nm_s_rad: np.ndarray
    stall_nm: np.ndarray
    back_emf_nm_s_rad: np.ndarray
    armature_kg_m2: np.ndarray
    gripper_kp_nm_rad: np.ndarray
    gripper_kv_nm_s_rad: np.ndarray
    gripper_stall_nm: np.ndarray
    gripper_back_emf_nm_s_rad: np.ndarray
    gripper_armature_kg_m2: np.ndarray


def _constants(model_name: str, robot: RobotParams, saturation_error_rad: float,
               damping_ratio: float) -> tuple[float, float, float, float, float]:
    m = robot.servo_models[model_name]
    if model_name not in GEAR_RATIO:
        raise ValueError(f"no gear ratio / rotor inertia known for servo model {model_name!r}")
    stall = m.stall_torque_nm
    back_emf = stall / m.max_speed_rad_s
    armature = GEAR_RATIO[model_name] ** 2 * ROTOR_INERTIA_KG_M2[model_name]
    kp = stall / saturation_error_rad
    kv = max(0.0, 2.0 * damping_ratio * math.sqrt(kp * armature) - back_emf)
    return kp, kv, stall, back_emf, armature


def servo_gains(robot: RobotParams, errors: JointErrors | None = None) -> ServoGains:
    """Gains and limits for every joint from the servo map and ``servo_models.toml``, with the
    stiffness and damping of ``errors`` (default: the nominal :data:`SATURATION_ERROR_RAD` and
    :data:`DAMPING_RATIO`).

    Raises:
        ValueError: a servo model without gear data.
    """
    sat = SATURATION_ERROR_RAD if errors is None else errors.saturation_error_rad
    zeta = DAMPING_RATIO if errors is None else errors.damping_ratio
    legs = np.zeros((5, len(robot.legs), 3))
    grip = np.zeros((5, len(robot.legs)))
    for i, leg in enumerate(robot.legs):
        for j, joint in enumerate(LEG_JOINTS):
            legs[:, i, j] = _constants(robot.servo(leg.name, joint).model, robot, sat, zeta)
        grip[:, i] = _constants(robot.servo(leg.name, "gripper").model, robot, sat, zeta)
    for a in (*legs, *grip):
        a.setflags(write=False)
    return ServoGains(*legs, *grip)


@dataclass(frozen=True)
class FingerGains:
    """One finger's share of a gripper servo, (4,) arrays (leg order), in finger units.

    The servo drives both fingers through a linkage of ``ratio`` finger radians per servo
    radian (``RobotParams.gripper.finger_ratio``). Power through the linkage is conserved, so a
    servo torque ``T`` at servo speed ``w`` is two fingers of torque ``T / (2 ratio)`` at speed
    ``ratio w``: each finger's stall torque is ``stall / (2 ratio)``, and its stiffness, damping,
    back-EMF and reflected inertia are the servo's over ``2 ratio^2``. The servo's present load
    is then ``ratio * (finger_a + finger_b) / stall`` of its own stall torque.
    """

    ratio: float
    kp_nm_rad: np.ndarray
    kv_nm_s_rad: np.ndarray
    stall_nm: np.ndarray
    back_emf_nm_s_rad: np.ndarray
    armature_kg_m2: np.ndarray


def finger_gains(gains: ServoGains, ratio: float) -> FingerGains:
    """Each finger's actuator constants from the gripper servo's (see :class:`FingerGains`).

    Raises:
        ValueError: a ratio that is not positive and finite.
    """
    if not (math.isfinite(ratio) and ratio > 0):
        raise ValueError(f"finger linkage ratio must be positive, got {ratio!r}")
    s = 1.0 / (2.0 * ratio * ratio)
    out = (gains.gripper_kp_nm_rad * s, gains.gripper_kv_nm_s_rad * s, gains.gripper_stall_nm / (2.0 * ratio),
           gains.gripper_back_emf_nm_s_rad * s, gains.gripper_armature_kg_m2 * s)
    for a in out:
        a.setflags(write=False)
    return FingerGains(ratio, *out)


@dataclass(frozen=True)
class JointErrors:
    """One physical robot as the world builds it: its joints' imperfections (radians, (4, 3)
    arrays, legs order; drawn per seed) and the constants of its servos and frame that are not
    drawn (the same for every robot of one :class:`ErrorModel`)."""

    zero_offset_rad: np.ndarray   # physical joint = commanded + offset
    play_rad: np.ndarray          # total backlash (the link moves +-play/2 about the horn)
    # the servos' stiffness: the position error at which a servo's torque saturates (kp = stall / it)
    saturation_error_rad: float = SATURATION_ERROR_RAD
    damping_ratio: float = DAMPING_RATIO          # the servos' kv, with the armature alone
    # (motors, arms, battery) shares of the frame's mass; None: model.FRAME_MASS_SHARE
    frame_mass_share: tuple[float, float, float] | None = None
    # the whole robot's centre of mass off the hips' centre, (forward, right) in the body
    # frame, m: the model moves the battery by this times the robot's mass over the battery's
    com_offset_m: tuple[float, float] = (0.0, 0.0)

    @classmethod
    def none(cls, n_legs: int = 4) -> JointErrors:
        return cls(np.zeros((n_legs, 3)), np.zeros((n_legs, 3)))


@dataclass(frozen=True)
class ErrorModel:
    """Magnitudes of the seeded calibration / backlash draws (radians), and the servo and frame
    constants every robot drawn from it shares.

    Raises (on construction):
        ValueError: a negative or non-finite magnitude, a spread outside [0, 1), a joint name
            that is not a leg joint, a non-positive stiffness or damping, mass shares that
            are negative or leave the plate nothing, a centre-of-mass offset that is not two
            finite numbers.
    """

    zero_sigma_rad: tuple[float, float, float] = (math.radians(1.0), math.radians(0.5), math.radians(0.5))
    play_rad: float = math.radians(0.5)
    play_spread: float = 0.4      # each joint's play uniform in play * [1 - s, 1 + s]
    play_joints: tuple[str, ...] = ("hip_yaw",)
    saturation_error_rad: float = SATURATION_ERROR_RAD
    damping_ratio: float = DAMPING_RATIO
    frame_mass_share: tuple[float, float, float] | None = None
    com_offset_m: tuple[float, float] = (0.0, 0.0)   # as JointErrors'

    def __post_init__(self):
        for name, v in (("zero_sigma_rad", self.zero_sigma_rad), ("play_rad", (self.play_rad,))):
            if any((not math.isfinite(x)) or x < 0 for x in v):
                raise ValueError(f"{name} must be finite and >= 0, got {v}")
        if not (0.0 <= self.play_spread < 1.0):
            raise ValueError(f"play_spread must be in [0, 1), got {self.play_spread}")
        bad = [j for j in self.play_joints if j not in LEG_JOINTS]
        if bad:
            raise ValueError(f"play_joints {bad} are not leg joints {LEG_JOINTS}")
        for name in ("saturation_error_rad", "damping_ratio"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be finite and > 0, got {v!r}")
        if self.frame_mass_share is not None:
            check_mass_share(self.frame_mass_share)
        check_com_offset(self.com_offset_m)

    def draw(self, seed: int, n_legs: int = 4) -> JointErrors:
        """One robot's joint errors, deterministic for ``seed``."""
        rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0xCA11B]))
        offset = rng.normal(0.0, 1.0, (n_legs, 3)) * np.asarray(self.zero_sigma_rad)
        play = self.play_rad * rng.uniform(1.0 - self.play_spread, 1.0 + self.play_spread, (n_legs, 3))
        play[:, [j not in self.play_joints for j in LEG_JOINTS]] = 0.0
        return JointErrors(offset, play, saturation_error_rad=self.saturation_error_rad,
                           damping_ratio=self.damping_ratio,
                           frame_mass_share=None if self.frame_mass_share is None else tuple(self.frame_mass_share),
                           com_offset_m=tuple(self.com_offset_m))


def check_com_offset(offset) -> tuple[float, float]:
    """``(forward, right)`` offset of the robot's centre of mass, m, checked.

    Raises:
        ValueError: not two finite numbers.
    """
    try:
        out = tuple(float(x) for x in offset)
    except (TypeError, ValueError):
        raise ValueError(f"com_offset_m must be (forward, right) in m, got {offset!r}") from None
    if len(out) != 2 or not all(math.isfinite(x) for x in out):
        raise ValueError(f"com_offset_m must be two finite numbers (forward, right) in m, got {offset!r}")
    return out


def check_mass_share(share) -> tuple[float, float, float]:
    """``(motors, arms, battery)`` shares of the frame's mass, checked.

    Raises:
        ValueError: not three finite shares >= 0, or a sum of 1 or more (the plate gets the rest).
    """
    s = tuple(float(x) for x in share)
    if len(s) != 3 or any(not math.isfinite(x) or x < 0 for x in s) or sum(s) >= 1.0:
        raise ValueError(f"frame mass share (motors, arms, battery) must be 3 shares >= 0 summing below 1, got {share!r}")
    return s

